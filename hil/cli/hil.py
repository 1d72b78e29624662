"""`ddmr hil run|plant|controller`: thin CLI over hil.runner, hil.plant_node, hil.controller_node.

`run` connects both nodes (lockstep or realtime) over the chosen bus and writes bus.log,
summary.json and the trajectory; `plant` runs the drive emulator alone (against someone's
own controller), `controller` the controller alone (against a real drive board).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import signal
import sys
import threading
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

from hil.bus import BUS_KINDS, DEFAULT_CHANNEL, DEFAULT_VIRTUAL_CHANNEL, open_bus, resolve_bus_kind
from hil.cli.argtypes import node_id
from hil.cli.exitcodes import CHECK_FAILED, OK
from hil.protocol.codec import DEFAULT_NODE_ID
from hil.runlog import TrajectoryLog, jsonable
from sim.errors import ConfigError
from sim.progress import StderrProgress

MODES = ("lockstep", "realtime")
CONTROLLERS = ("fixed", "float", "baseline")
SUMMARY_KEYS: tuple[str, ...] = (
    "bus", "mode", "scenario", "controller", "steps", "rms_position_error_m", "mean_abs_du_v", "matches_inprocess",
    "frames_sent", "frames_received", "crc_errors", "counter_errors", "timeouts", "deadline_misses",
    "loop_period_p99_us", "latency_p99_us",
)


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not 0.0 < v < float("inf"):
        raise argparse.ArgumentTypeError(f"{text!r} must be a positive finite number")
    return v


def default_out_dir(scenario: str, mode: str, controller: str) -> Path:
    return Path("out") / f"hil-{Path(scenario).stem}-{mode}-{controller}"


@contextlib.contextmanager
def _stop_on_signals(stop: threading.Event) -> Iterator[None]:
    """SIGTERM and SIGINT end a node's run cleanly (its stats and record are still
    written); the previous handlers come back afterwards. Only the main thread can."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: object) -> None:
        stop.set()

    old = {sig: signal.signal(sig, handler) for sig in (signal.SIGTERM, signal.SIGINT)}
    try:
        yield
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)


def _record_sink(args: argparse.Namespace, columns: tuple[str, ...]) -> TrajectoryLog | None:
    """--record FILE.npz: stream FILE.csv as the node runs, FILE.npz when it ends."""
    if args.record is None:
        return None
    path = Path(args.record)
    if path.suffix != ".npz":
        raise ConfigError("--record", args.record, "a path ending in .npz")
    try:
        return TrajectoryLog(path.parent, columns, stem=path.stem)
    except OSError as exc:
        raise ConfigError("--record", args.record, f"a writable path ({exc.strerror})") from None


def _write_node_outputs(args: argparse.Namespace, sink: TrajectoryLog | None, stats: dict[str, Any]) -> None:
    if sink is not None:
        sink.close()
    if args.stats is not None:
        Path(args.stats).write_text(json.dumps(jsonable(stats), indent=2) + "\n", encoding="utf-8")


def _mm(v: object) -> str:
    return "n/a" if not isinstance(v, (int, float)) else f"{v * 1000:.3f} mm"


def format_summary(s: dict[str, Any]) -> str:
    """The few lines `ddmr hil run` prints (also used by `ddmr demo`)."""
    lines = [
        f"hil {s['mode']} over {s['bus_detail']}: {s['scenario']}, controller {s['controller']}, "
        f"{s['steps']}/{s['steps_planned']} steps in {s['wall_time_s']:.2f} s ({s['cycles_per_s']:.0f} cycles/s)",
        f"  tracking RMS {_mm(s.get('rms_position_error_m'))} (after 5 s; in-process reference "
        f"{_mm(s.get('inprocess_rms_position_error_m'))})"
        + (f"; mean |du| {s['mean_abs_du_v']:.3f} V" if s.get("mean_abs_du_v") is not None else ""),
    ]
    if s["mode"] == "lockstep":
        first = s.get("first_mismatch_step")
        lines.append(
            f"  matches in-process fixed-wire run: {s.get('matches_inprocess')}"
            + (f" (first difference at step {first})" if first is not None else "")
        )
    lines.append(
        f"  frames sent {s['frames_sent']}, received {s['frames_received']}, logged {s.get('frames_logged')}; "
        f"CRC errors {s['crc_errors']}, counter errors {s['counter_errors']}, timeouts {s['timeouts']}, "
        f"watchdog trips {s['watchdog_trips']}"
    )
    lines.append(
        f"  loop period p50/p99/max {s['loop_period_p50_us']:.0f}/{s['loop_period_p99_us']:.0f}/"
        f"{s['loop_period_max_us']:.0f} us, command-to-feedback latency p50/p99 "
        f"{s['latency_p50_us']:.0f}/{s['latency_p99_us']:.0f} us, deadline misses {s['deadline_misses']}"
        + (f" (emulator overruns {s['plant_overruns']})" if s["mode"] == "realtime" else "")
    )
    loads = ", ".join(
        f"{b['bitrate_bps'] // 1000} kbit/s {100 * b['load_nominal']:.1f} % ({100 * b['load_worst_case_stuffing']:.1f} % worst-case stuffing)"
        for b in s["busload"]
    )
    lines.append(f"  bus load at {s['inner_hz']} Hz: {loads}")
    if "paths" in s:
        lines.append(f"  wrote {Path(s['paths']['summary']).parent}/ (bus.log, summary.json, trajectory.csv/.npz)")
    return "\n".join(lines)


# --- ddmr hil run ----------------------------------------------------------------------


def _cmd_run(args: argparse.Namespace) -> int:
    from hil.runner import HilRunConfig, run_hil

    out = Path(args.out) if args.out is not None else default_out_dir(args.scenario, args.mode, args.controller)
    cfg = HilRunConfig(
        scenario=args.scenario, bus=args.bus, channel=args.channel, mode=args.mode,
        duration_s=args.duration, controller=args.controller, out_dir=out,
        inprocess_controller=args.inprocess_controller, node_id=args.node_id,
    )
    kind, why = resolve_bus_kind(args.bus, args.channel)
    print(f"ddmr hil: bus {kind} ({why})", file=sys.stderr)
    stop = threading.Event()  # SIGINT/SIGTERM end the run early: summary marked incomplete
    with _stop_on_signals(stop):
        res = run_hil(cfg, progress=StderrProgress(f"hil {args.mode}"), stop=stop)
    s = res.summary
    if args.json:
        json.dump(jsonable(s), sys.stdout, sort_keys=True)
        print()
    else:
        print(format_summary(s))
    failed = check_failures(s)
    if failed:
        print(f"ddmr hil run: check failed: {'; '.join(failed)}", file=sys.stderr)
    return CHECK_FAILED if failed else OK


# the link's error counters: any of them above 0 fails the run's check (deadline misses and
# plant overruns are timing figures of the host, reported but not counted as link errors)
ERROR_COUNTERS: tuple[str, ...] = (
    "crc_errors", "counter_errors", "dlc_errors", "implausible_frames", "timeouts", "safe_stops", "watchdog_trips",
)


def check_failures(s: dict[str, Any]) -> list[str]:
    """Why a `hil run` summary fails its check (empty: it passed)."""
    why: list[str] = []
    if not s.get("complete"):
        why.append(f"incomplete ({s.get('steps')}/{s.get('steps_planned')} steps, end_reason {s.get('end_reason')!r})")
    if s.get("matches_inprocess") is False:
        why.append(
            f"matches_inprocess false (first difference at step {s.get('first_mismatch_step')} "
            f"against the in-process {s.get('inprocess_controller')} run)"
        )
    errors = [f"{k} {s[k]}" for k in ERROR_COUNTERS if s.get(k)]
    if errors:
        why.append("link errors counted: " + ", ".join(errors))
    return why


# --- ddmr hil plant / controller ------------------------------------------------------------


def _open_node_bus(args: argparse.Namespace, role: str) -> Any:
    bus, desc = open_bus(args.bus, args.channel, virtual_channel=args.virtual_channel)
    print(f"ddmr hil {role}: {desc}", file=sys.stderr)
    if desc.startswith("virtual"):
        print(f"ddmr hil {role}: note: the virtual bus reaches only nodes in this process", file=sys.stderr)
    return bus


def _cmd_plant(args: argparse.Namespace) -> int:
    from hil.plant_node import PLANT_COLUMNS, PlantNode, PlantNodeConfig
    from hil.runner import NodeTimeouts
    from sim.scenario import load_scenario

    sc = load_scenario(args.scenario)
    dflt = NodeTimeouts.for_mode(args.mode, inner_hz=sc.rates.inner_hz)
    lost = dflt.controller_lost_timeout_s if args.controller_lost_timeout is None else args.controller_lost_timeout
    if lost < 0:
        raise ConfigError("--controller-lost-timeout", lost, "0 (off) or a positive number of seconds")
    cfg = PlantNodeConfig(
        mode=args.mode,
        watchdog_timeout_s=dflt.watchdog_timeout_s if args.watchdog_timeout is None else args.watchdog_timeout,
        controller_lost_timeout_s=None if lost == 0 else lost, exit_on_disable=args.exit_on_disable,
        node_id=args.node_id,
    )
    cfg.validate()
    stop = threading.Event()
    timer = threading.Timer(args.duration, stop.set) if args.duration is not None else None
    sink = _record_sink(args, PLANT_COLUMNS)
    bus = _open_node_bus(args, "plant")
    try:
        node = PlantNode(sc, bus, replace(cfg, record=False), sink=sink)
        if timer is not None:
            timer.start()
        with _stop_on_signals(stop):  # also while the outputs are written
            stats = node.run(stop)
            bus.shutdown()
            _write_node_outputs(args, sink, stats.as_dict())
    finally:
        if timer is not None:
            timer.cancel()
        bus.shutdown()
    print(
        f"ddmr hil plant: {stats.samples} samples, {stats.commands_applied} commands applied, "
        f"rx {stats.rx}, watchdog trips {stats.watchdog_trips}, final state {stats.final_state}",
        file=sys.stderr,
    )
    return 0


def _cmd_controller(args: argparse.Namespace) -> int:
    from hil.controller_node import (
        CONTROLLER_COLUMNS,
        ControllerNode,
        ControllerNodeConfig,
        make_node_controller,
    )
    from hil.runner import NodeTimeouts
    from sim.scenario import load_scenario

    sc = load_scenario(args.scenario)
    dflt = NodeTimeouts.for_mode(args.mode, inner_hz=sc.rates.inner_hz)
    dur = sc.duration_s if args.duration is None else args.duration
    if not dur <= 3600.0:  # round(1e308 * inner_hz) would overflow
        raise ConfigError("--duration", dur, "a number of seconds in (0, 3600]")
    cfg = ControllerNodeConfig(
        mode=args.mode, n_steps=max(1, round(dur * sc.rates.inner_hz)),
        feedback_timeout_s=args.feedback_timeout if args.feedback_timeout is not None else dflt.feedback_timeout_s,
        safe_stop_after_s=args.safe_stop_after if args.safe_stop_after is not None else dflt.safe_stop_after_s,
        startup_timeout_s=args.startup_timeout, node_id=args.node_id,
    )
    cfg.validate()
    ctrl = make_node_controller(args.controller, sc)
    stop = threading.Event()
    sink = _record_sink(args, CONTROLLER_COLUMNS)
    bus = _open_node_bus(args, "controller")
    try:
        node = ControllerNode(sc, bus, ctrl, replace(cfg, record=False), sink=sink)
        with _stop_on_signals(stop):  # also while the outputs are written
            stats = node.run(stop)
            bus.shutdown()
            _write_node_outputs(args, sink, stats.as_dict())
    finally:
        bus.shutdown()
    if args.json:
        json.dump(jsonable(stats.as_dict()), sys.stdout, sort_keys=True)
        print()
    else:
        lat = stats.latency or {}
        print(
            f"ddmr hil controller: {stats.steps}/{cfg.n_steps} steps ({stats.end_reason}), "
            f"feedback timeouts {stats.fb_timeouts}, safe stops {stats.safe_stops}, "
            f"latency p99 {lat.get('p99_us', 0.0):.0f} us, drive {stats.drive_state}"
        )
    return 0 if stats.end_reason == "completed" else 1


# --- parsers --------------------------------------------------------------------------


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", default="paper-a", metavar="NAME|PATH", help="shipped scenario name or a .toml path")
    p.add_argument("--bus", choices=BUS_KINDS, default="auto", help="auto: vcan0 if up, else the in-process virtual bus")
    p.add_argument("--channel", default=DEFAULT_CHANNEL, help="SocketCAN interface (default vcan0)")
    p.add_argument("--mode", choices=MODES, default="lockstep", help="lockstep: one step per frame pair; realtime: wall-clock inner rate")
    p.add_argument("--node-id", type=node_id, default=DEFAULT_NODE_ID, metavar="0..63",
                   help="the drive's CAN node ID (frame ID = node_id << 5 | cmd_id; default %(default)s)")


def _node_io(p: argparse.ArgumentParser) -> None:
    p.add_argument("--virtual-channel", default=DEFAULT_VIRTUAL_CHANNEL, help=argparse.SUPPRESS)
    p.add_argument("--record", default=None, metavar="FILE.npz", help="write this node's per-tick record")
    p.add_argument("--stats", default=None, metavar="FILE.json", help="write this node's statistics")


def register(subparsers: Any) -> None:
    hil = subparsers.add_parser("hil", help="hardware-in-the-loop over CAN: run, plant, controller", description=__doc__)
    sub = hil.add_subparsers(dest="hil_command", required=True)

    run = sub.add_parser("run", help="controller node + plant emulator over a CAN bus")
    _common(run)
    run.add_argument("--duration", type=_positive, default=None, metavar="S", help="override the scenario's duration")
    run.add_argument("--controller", choices=CONTROLLERS, default="fixed", help="fixed: firmware model; float: sim eso-smc")
    run.add_argument("--out", default=None, metavar="DIR", help="output directory (default out/hil-SCENARIO-MODE-CONTROLLER)")
    run.add_argument(
        "--inprocess-controller", choices=CONTROLLERS, default=None,
        help="controller of the in-process run that lockstep is checked against (default: --controller)",
    )
    run.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    run.set_defaults(func=_cmd_run)

    plant = sub.add_parser("plant", help="the drive-board emulator alone (serves until SIGINT/SIGTERM)")
    _common(plant)
    plant.add_argument(
        "--watchdog-timeout", type=_positive, default=None, metavar="S",
        help="no command for S while RUNNING -> FAULT (default: 0.05 realtime, 2 lockstep)",
    )
    plant.add_argument(
        "--controller-lost-timeout", type=float, default=None, metavar="S",
        help="no controller heartbeat for S -> FAULT; 0 disables (default: 0.5 realtime, 5 lockstep)",
    )
    plant.add_argument("--duration", type=_positive, default=None, metavar="S", help="stop after S seconds of wall time")
    plant.add_argument("--exit-on-disable", action="store_true", help="exit after the controller disables the drive")
    _node_io(plant)
    plant.set_defaults(func=_cmd_plant)

    ctl = sub.add_parser("controller", help="the controller node alone (against a drive board or emulator)")
    _common(ctl)
    ctl.add_argument("--controller", choices=CONTROLLERS, default="fixed", help="fixed: firmware model; float: sim eso-smc")
    ctl.add_argument("--duration", type=_positive, default=None, metavar="S", help="steps to run, in seconds (default: the scenario's)")
    ctl.add_argument("--feedback-timeout", type=_positive, default=None, metavar="S", help="no feedback for S -> HOLD (default: 3 inner periods realtime, 0.5 lockstep)")
    ctl.add_argument("--safe-stop-after", type=_positive, default=None, metavar="S", help="HOLD for S -> SAFE_STOP, 0 V commands (default: 0.025 realtime, 1.5 lockstep)")
    ctl.add_argument("--startup-timeout", type=_positive, default=5.0, metavar="S", help="give up when the drive is not RUNNING after S (default %(default)s)")
    ctl.add_argument("--json", action="store_true", help="print the statistics as one JSON object")
    _node_io(ctl)
    ctl.set_defaults(func=_cmd_controller)

