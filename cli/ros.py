"""`ddmr ros`: the robot as a ROS 2 node (rclpy): nav_msgs/Path and cmd_vel in; odom,
joint_states, diagnostics (and /clock in lockstep) out. Thin: rosnode does the work.

The robot stands still until a Path or a cmd_vel arrives. DDS stays on this machine
(ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST unless --allow-network). ROS parameters can also
be given after `--`: `ddmr ros --scenario paper-a -- --ros-args -p odom_rate_hz:=50`.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from dataclasses import asdict, replace
from typing import Any

from cli.argtypes import in_range, node_id
from cli.busargs import add_bus_arguments, spec_from_args
from cli.exitcodes import CHECK_FAILED, OK
from protocol.codec import DEFAULT_NODE_ID

MODES = ("realtime", "lockstep")


def _cmd_ros(args: argparse.Namespace) -> int:
    from common.errors import ConfigError
    from rosnode.rosenv import import_rclpy, keep_dds_local
    from rosnode.run import run_node
    from rosnode.wiring import check_pace, open_host
    from sim.scenario import load_scenario

    ros_args = list(args.ros_args or [])
    if ros_args and ros_args[0] != "--":
        raise ConfigError("arguments", " ".join(ros_args), "ROS arguments after a bare --")
    ros_args = ros_args[1:]
    check_pace(mode=args.mode, target=args.target, real_time_factor=args.real_time_factor)
    keep_dds_local(allow_network=args.allow_network)  # refused before anything is opened
    sc = load_scenario(args.scenario)
    spec = spec_from_args(args)
    import_rclpy()
    recorder = None
    if args.mcap is not None:
        from rosnode.record import RunRecorder

        # opened before anything runs: an unwritable path is refused first, and the
        # handshake is in the file
        recorder = RunRecorder(args.mcap, node_id=args.node_id, lockstep=args.mode == "lockstep")
    stop = threading.Event()

    def handler(signum: int, frame: object) -> None:
        stop.set()

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        with open_host(scenario=sc, spec=spec, mode=args.mode, target=args.target, node_id=args.node_id,
                       duration_s=args.duration, tap=None if recorder is None else recorder.on_frame,
                       real_time_factor=args.real_time_factor) as (host, what):
            print(f"ddmr ros: {what}; scenario {sc.name}; SIGINT/SIGTERM stops the robot and the node",
                  file=sys.stderr)
            summary = run_node(scenario=sc, host=host,
                               overrides={"scenario": args.scenario, "bus": what, "mode": args.mode},
                               duration_s=args.duration, stop=stop, ros_args=ros_args,
                               domain_id=None if args.domain_id is None else int(args.domain_id),
                               allow_network=args.allow_network, recorder=recorder)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        counts = recorder.close() if recorder is not None else None  # also when the run failed
    if counts is not None:
        summary = replace(summary, mcap_messages=counts)
    if args.json:
        json.dump(asdict(summary), sys.stdout, sort_keys=True, default=str)
        print()
    else:
        c: dict[str, Any] = summary.counters
        print(f"ddmr ros: {summary.end_reason} after {summary.wall_time_s:.1f} s; odom {c.get('odom_published')} "
              f"at {summary.odom_rate_hz:.1f} Hz; paths followed {c.get('paths_followed')}, refused "
              f"{sum(dict(c.get('paths_refused') or {}).values())}; cmd_vel {c.get('cmd_vel_received')} + "
              f"{c.get('cmd_vel_unstamped_received')} unstamped, timeouts {c.get('cmd_vel_timeouts')}; "
              f"robot {'at rest' if summary.stopped_cleanly else 'NOT at rest'} at the end")
        if counts is not None:
            print(f"ddmr ros: {args.mcap}: {sum(counts.values())} messages on {len(counts)} topics")
    return OK if summary.stopped_cleanly else CHECK_FAILED


def real_time_factor(text: str) -> float:
    """--real-time-factor: 0, or a factor in hil.plant_node's allowed range."""
    from common.errors import ConfigError
    from hil.plant_node import check_real_time_factor

    try:
        v = float(text)
        check_real_time_factor("--real-time-factor", v)
    except (ValueError, ConfigError) as exc:
        allowed = exc.allowed if isinstance(exc, ConfigError) else "a number"
        raise argparse.ArgumentTypeError(f"{text!r} must be {allowed}") from None
    return v


def register(subparsers: Any) -> None:
    p = subparsers.add_parser("ros", help="the robot as a ROS 2 node: Path and cmd_vel in, odom out (rclpy)",
                              description=__doc__)
    p.add_argument("--scenario", required=True, metavar="NAME|PATH",
                   help="shipped scenario name or a .toml path: the robot (plant and gains) and its rates")
    p.add_argument("--duration", type=in_range(0.001, 1e6, unit="seconds"), default=None, metavar="S",
                   help="stop after S seconds (wall time in realtime; controller time in lockstep, which starts with the "
                   "first command); default: "
                   "until SIGINT/SIGTERM")
    p.add_argument("--mode", choices=MODES, default="realtime",
                   help="realtime: the loop on the wall clock; lockstep: simulated time, published on /clock")
    p.add_argument("--real-time-factor", type=real_time_factor, default=None, metavar="R",
                   help="lockstep on the emulator: at most R seconds of controller time per wall-clock second "
                   "(default 1: a simulator's real time for nodes on timers, such as teleop or Nav2; 0: as fast as "
                   "the CPU goes)")
    p.add_argument("--target", choices=("emulator", "board"), default="emulator",
                   help="emulator (default): the whole HIL loop on this machine (plant emulator + controller "
                   "node); board: the controller board is on the bus, run only the host side")
    add_bus_arguments(p)
    p.add_argument("--node-id", type=node_id, default=DEFAULT_NODE_ID, metavar="0..63",
                   help="the controller's CAN node ID (frame ID = node_id << 5 | cmd_id; default %(default)s)")
    p.add_argument("--domain-id", type=in_range(0, 232, unit="a ROS domain ID", integer=True), default=None,
                   metavar="0..232", help="ROS_DOMAIN_ID for this node (default: the environment's, else 0)")
    p.add_argument("--allow-network", action="store_true",
                   help="let DDS use the network: accept ROS_AUTOMATIC_DISCOVERY_RANGE other than LOCALHOST, "
                   "ROS_STATIC_PEERS and Fast DDS profile files (default: refused, exit 2)")
    p.add_argument("--mcap", default=None, metavar="FILE.mcap",
                   help="record the run as MCAP in ROS 2 message encoding: the node's topics, every controller "
                   "state (/ddmr/state, /eso, /reference), the CAN frames (/can) and the wheel voltages and encoder "
                   "counts decoded from them (docs/ROS.md)")
    p.add_argument("--json", action="store_true", help="print the run's summary as one JSON object")
    p.add_argument("ros_args", nargs=argparse.REMAINDER, metavar="-- ROS_ARGS",
                   help="after --: arguments for rclpy, e.g. --ros-args -p odom_rate_hz:=50 -r __ns:=/robot1")
    p.set_defaults(func=_cmd_ros)
