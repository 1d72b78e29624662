"""`ddmr hil run|plant|controller|hub`: thin CLI over hil.runner, hil.plant_node,
hil.controller_node, hil.unixbus.

`run` connects both nodes (lockstep or realtime) over the chosen bus and writes bus.log,
summary.json and the trajectory; `plant` runs the drive emulator alone (against someone's
own controller), `controller` the controller alone (against a real drive board); `hub`
serves the host-only Unix-socket bus (`--interface unix_hub`) for nodes started by hand.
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

from cli.argtypes import node_id
from cli.busargs import add_bus_arguments, spec_from_args
from cli.exitcodes import CHECK_FAILED, OK
from common.errors import ConfigError
from common.progress import StderrProgress
from hil.bus import DEFAULT_VIRTUAL_CHANNEL, open_spec, resolve_bus_kind
from hil.runlog import TrajectoryLog, jsonable
from hil.timing import RealtimePolicy, RealtimeReport, realtime_section
from protocol.codec import DEFAULT_NODE_ID

MODES = ("lockstep", "realtime")
CONTROLLERS = ("fixed", "float", "baseline", "c")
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
        f"  tracking RMS {_mm(s.get('rms_position_error_m'))} ({_window(s)}; in-process reference "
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
    if s["mode"] == "realtime":
        rt = s.get("realtime")
        lines.append(
            f"  period error p99 {s.get('period_error_p99_us', 0.0):.0f} us, deadline misses "
            f"{s.get('deadline_miss_pct') or 0.0:.2f} %; scheduling "
            + (RealtimeReport(**rt).line() if isinstance(rt, dict) else "not reported")
        )
    loads = ", ".join(
        f"{b['bitrate_bps'] // 1000} kbit/s {100 * b['load_nominal']:.1f} % ({100 * b['load_worst_case_stuffing']:.1f} % worst-case stuffing)"
        for b in s["busload"]
    )
    lines.append(f"  bus load at {s['inner_hz']} Hz: {loads}")
    for text, ok in hil_targets(s):
        lines.append(f"  {'PASS' if ok else 'FAIL'}: {text}")
    for w in s.get("warnings") or []:
        lines.append(f"  warning: {w}")
    if "paths" in s:
        pngs = " and xy/errors/voltages/timing.png" if "plot_xy" in s["paths"] else ""
        lines.append(f"  wrote {Path(s['paths']['summary']).parent}/ (bus.log, summary.json, trajectory.csv/.npz{pngs})")
    return "\n".join(lines)


# The paper's targets (README): tracking RMS after the transient < 1 mm, settling < 4 s.
TARGET_RMS_M = 1e-3
TARGET_SETTLE_S = 4.0


def _window(s: dict[str, Any]) -> str:
    m = s.get("metrics") or {}
    if "window_start_s" not in m:
        return "no samples"
    return f"t = {m['window_start_s']:g}-{m['window_end_s']:g} s"


def hil_targets(s: dict[str, Any]) -> list[tuple[str, bool]]:
    """Pass/fail of a run against the stated targets, computed from its summary."""
    out: list[tuple[str, bool]] = []
    rms = s.get("rms_position_error_m")
    if isinstance(rms, (int, float)):
        out.append((f"tracking RMS {rms * 1e3:.3f} mm < {TARGET_RMS_M * 1e3:g} mm ({_window(s)})", rms < TARGET_RMS_M))
    settle = s.get("settling_time_s")
    m = s.get("metrics") or {}
    end = m.get("window_end_s")
    if settle is not None:
        out.append((f"settles (error < 1 cm from then on) at {settle:.2f} s < {TARGET_SETTLE_S:g} s",
                    settle < TARGET_SETTLE_S))
    elif end is not None:
        out.append((f"settles < {TARGET_SETTLE_S:g} s: never within the {end:g} s run", False))
    if s.get("mode") == "lockstep" and "matches_inprocess" in s:
        out.append(("voltage and encoder sequences identical to the in-process run", bool(s["matches_inprocess"])))
    return out


# --- ddmr hil run ----------------------------------------------------------------------


def _cmd_run(args: argparse.Namespace) -> int:
    from hil.runner import HilRunConfig, run_hil

    out = Path(args.out) if args.out is not None else default_out_dir(args.scenario, args.mode, args.controller)
    spec = spec_from_args(args)
    cfg = HilRunConfig(
        scenario=args.scenario, bus=spec.interface, channel=spec.channel, bitrate=spec.bitrate,
        bus_options=spec.options, mode=args.mode, duration_s=args.duration, controller=args.controller, out_dir=out,
        realtime=policy_from_args(args), plots=not args.no_plots,
        inprocess_controller=args.inprocess_controller, node_id=args.node_id, drive=args.drive,
        push_gains=args.push_gains, mcap=Path(args.mcap) if args.mcap is not None else None,
        reference=args.reference,
    )
    kind, why = resolve_bus_kind(spec.interface, spec.channel)
    print(f"ddmr hil: bus {kind} ({why}; interface from {spec.source})", file=sys.stderr)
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


def policy_from_args(args: argparse.Namespace) -> RealtimePolicy:
    """--scheduling / --rt-priority / --cpu as a RealtimePolicy (realtime mode only)."""
    if args.scheduling == "plain":
        return RealtimePolicy.plain()
    if args.rt_priority is not None and not 0 <= args.rt_priority <= 99:
        raise ConfigError("--rt-priority", args.rt_priority, "0 (no SCHED_FIFO) or a priority in [1, 99]")
    pol = RealtimePolicy()
    if args.rt_priority is not None:
        pol = replace(pol, rt_priority=args.rt_priority or None)
    if args.cpu is not None:
        import os

        allowed = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
        if args.cpu not in allowed:
            raise ConfigError("--cpu", args.cpu, f"one of the CPUs this process may use: {allowed}")
        pol = replace(pol, cpu=args.cpu)
    return pol


def _node_section(args: argparse.Namespace) -> Any:
    """The realtime policy around a node's run (realtime mode; lockstep: nothing changes)."""
    pol = policy_from_args(args) if args.mode == "realtime" else RealtimePolicy.plain()
    return realtime_section(pol)


def _open_node_bus(args: argparse.Namespace, role: str) -> Any:
    spec = spec_from_args(args)
    bus, desc = open_spec(spec, virtual_channel=args.virtual_channel)
    print(f"ddmr hil {role}: {desc}; interface from {spec.source}", file=sys.stderr)
    if desc.startswith("virtual"):
        print(f"ddmr hil {role}: note: the virtual bus reaches only nodes in this process", file=sys.stderr)
    return bus


def _cmd_plant(args: argparse.Namespace) -> int:
    from hil.plant_node import PLANT_COLUMNS, PlantNode, PlantNodeConfig
    from protocol.params import NodeTimeouts
    from sim.scenario import load_scenario

    sc = load_scenario(args.scenario)
    dflt = NodeTimeouts.for_mode(args.mode, inner_hz=sc.rates.inner_hz)
    lost = dflt.controller_lost_timeout_s if args.controller_lost_timeout is None else args.controller_lost_timeout
    if lost < 0:
        raise ConfigError("--controller-lost-timeout", lost, "0 (off) or a positive number of seconds")
    pol = policy_from_args(args)
    cfg = PlantNodeConfig(
        mode=args.mode,
        watchdog_timeout_s=dflt.watchdog_timeout_s if args.watchdog_timeout is None else args.watchdog_timeout,
        controller_lost_timeout_s=None if lost == 0 else lost, exit_on_disable=args.exit_on_disable,
        spin_s=pol.spin_s if args.mode == "realtime" else 0.0,
        node_id=args.node_id,
    )
    cfg.validate()
    stop = threading.Event()
    timer = threading.Timer(args.duration, stop.set) if args.duration is not None else None
    sink = _record_sink(args, PLANT_COLUMNS)
    bus = _open_node_bus(args, "plant")
    try:
        plant_cls = PlantNode
        if args.drive == "c":
            from hil.c_drive_node import CDrivePlantNode

            plant_cls = CDrivePlantNode
        node = plant_cls(sc, bus, replace(cfg, record=False), sink=sink)
        if timer is not None:
            timer.start()
        with _stop_on_signals(stop):  # also while the outputs are written
            with _node_section(args) as rt:
                stats = node.run(stop)
            bus.shutdown()
            _write_node_outputs(args, sink, stats.as_dict() | {"realtime": rt.as_dict()})
    finally:
        if timer is not None:
            timer.cancel()
        bus.shutdown()
    if args.mode == "realtime":
        print(f"ddmr hil plant: realtime {rt.line()}", file=sys.stderr)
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
    from protocol.params import NodeTimeouts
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
        operator_clear_at_start=args.operator_clear, await_params=args.await_params,
        reference=args.reference, await_reference=True if args.reference == "host" else None,
    )
    cfg.validate()
    ctrl = make_node_controller(args.controller, sc)
    if args.factory_params:
        from hil.runner import PARAM_CONTROLLERS, factory_config

        if args.controller not in PARAM_CONTROLLERS:
            raise ConfigError("--factory-params", args.controller,
                              f"a controller with a parameter set: {', '.join(PARAM_CONTROLLERS)}")
        ctrl.bind_config(factory_config())  # type: ignore[attr-defined]
    stop = threading.Event()
    sink = _record_sink(args, CONTROLLER_COLUMNS)
    bus = _open_node_bus(args, "controller")
    status = None
    try:
        node = ControllerNode(sc, bus, ctrl, replace(cfg, record=False), sink=sink)
        if sys.stderr.isatty() and not args.no_status:
            from hil.nodestatus import StatusLine, StatusPrinter

            # started before the realtime section: the printer stays an ordinary thread
            status = StatusPrinter(StatusLine(node)).start()
        with _stop_on_signals(stop):  # also while the outputs are written
            with _node_section(args) as rt:
                stats = node.run(stop)
            if status is not None:
                status.stop()
            bus.shutdown()
            _write_node_outputs(args, sink, stats.as_dict() | {"realtime": rt.as_dict()})
    finally:
        if status is not None:
            status.stop()
        bus.shutdown()
    if args.mode == "realtime":
        print(f"ddmr hil controller: realtime {rt.line()}", file=sys.stderr)
    if args.json:
        json.dump(jsonable(stats.as_dict() | {"realtime": rt.as_dict()}), sys.stdout, sort_keys=True)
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


def _cmd_hub(args: argparse.Namespace) -> int:
    from hil.unixbus import HubThread

    stop = threading.Event()
    with _stop_on_signals(stop), HubThread(args.channel) as hub:
        print(f"ddmr hil hub: serving {hub.path} (--interface unix_hub --channel {hub.path}); "
              "SIGINT/SIGTERM stops it", file=sys.stderr)
        stop.wait(args.duration)
    st = hub.stats
    line = {"channel": hub.path, "clients_seen": st.clients_seen, "frames_in": st.frames_in,
            "deliveries": st.deliveries, "dropped_full": st.dropped_full, "bad_packets": st.bad_packets}
    if args.json:
        json.dump(line, sys.stdout, sort_keys=True)
        print()
    else:
        print(", ".join(f"{k} {v}" for k, v in line.items()))
    return OK


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", default="paper-a", metavar="NAME|PATH", help="shipped scenario name or a .toml path")
    add_bus_arguments(p)
    p.add_argument("--mode", choices=MODES, default="lockstep",
                   help="lockstep: one plant period per command, no wall clock; realtime: the inner rate on the wall clock")
    p.add_argument("--node-id", type=node_id, default=DEFAULT_NODE_ID, metavar="0..63",
                   help="the drive's CAN node ID (frame ID = node_id << 5 | cmd_id; default %(default)s)")


def _scheduling(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("realtime scheduling (--mode realtime)")
    g.add_argument("--scheduling", choices=("tuned", "plain"), default="tuned",
                   help="tuned (default): SCHED_FIFO where the OS allows, one CPU, garbage collection "
                   "paused, a 300 us busy-wait tail before each tick, 1 ms GIL switch interval; "
                   "plain: none of it (for comparison)")
    g.add_argument("--rt-priority", type=int, default=None, metavar="P",
                   help="SCHED_FIFO priority 1-99 (default 10); 0: do not ask for SCHED_FIFO")
    g.add_argument("--cpu", type=int, default=None, metavar="N",
                   help="pin to CPU N (default: the last CPU this process may use)")


def _node_io(p: argparse.ArgumentParser) -> None:
    p.add_argument("--virtual-channel", default=DEFAULT_VIRTUAL_CHANNEL, help=argparse.SUPPRESS)
    p.add_argument("--record", default=None, metavar="FILE.npz", help="write this node's per-tick record")
    p.add_argument("--stats", default=None, metavar="FILE.json", help="write this node's statistics")


def register(subparsers: Any) -> None:
    hil = subparsers.add_parser("hil", help="hardware-in-the-loop over CAN: run, plant, controller, hub", description=__doc__)
    sub = hil.add_subparsers(dest="hil_command", required=True)

    run = sub.add_parser("run", help="controller node + plant emulator over a CAN bus")
    _common(run)
    _scheduling(run)
    run.add_argument("--duration", type=_positive, default=None, metavar="S", help="override the scenario's duration")
    run.add_argument(
        "--controller", choices=(*CONTROLLERS, "c-node"), default="fixed",
        help="fixed: firmware model; float: sim eso-smc; c: the C firmware in the Python node; "
        "c-node: the SocketCAN C node (--bus socketcan); for c and c-node the in-process reference is fixed",
    )
    run.add_argument("--out", default=None, metavar="DIR", help="output directory (default out/hil-SCENARIO-MODE-CONTROLLER)")
    run.add_argument(
        "--inprocess-controller", choices=CONTROLLERS, default=None,
        help="controller of the in-process run that lockstep is checked against (default: --controller)",
    )
    run.add_argument(
        "--drive", choices=("python", "c"), default="python",
        help="the plant emulator's protocol logic: python, or c (the C drive-side kit, hil.c_drive_node)",
    )
    run.add_argument(
        "--push-gains", action="store_true",
        help="the controller boots with the board's factory parameter set (the paper's) and waits; a host on "
        "the bus pushes the scenario's words over the host link and commits them before the drive is enabled "
        "(fixed, c)",
    )
    run.add_argument(
        "--reference", choices=("scenario", "host"), default="scenario",
        help="scenario: the controller computes the scenario's reference itself; host: a third node on the bus "
        "streams it (RefSample frames, one sample per outer tick) and hears the state stream (fixed, c)",
    )
    run.add_argument(
        "--mcap", default=None, metavar="FILE.mcap",
        help="also write the run as MCAP with ROS 2 messages (odometry, reference, wheel states, voltages, "
        "encoder counts, ESO estimates, diagnostics, every CAN frame): Foxglove, PlotJuggler, rosbags",
    )
    run.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    run.add_argument("--no-plots", action="store_true", help="skip xy/errors/voltages/timing.png")
    run.set_defaults(func=_cmd_run)

    plant = sub.add_parser("plant", help="the drive-board emulator alone (serves until SIGINT/SIGTERM)")
    _common(plant)
    _scheduling(plant)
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
    plant.add_argument(
        "--drive", choices=("python", "c"), default="python",
        help="the emulator's protocol logic: python, or c (the C drive-side kit, hil.c_drive_node)",
    )
    _node_io(plant)
    plant.set_defaults(func=_cmd_plant)

    ctl = sub.add_parser("controller", help="the controller node alone (against a drive board or emulator)")
    _common(ctl)
    _scheduling(ctl)
    ctl.add_argument("--controller", choices=CONTROLLERS, default="fixed", help="fixed: firmware model; float: sim eso-smc")
    ctl.add_argument("--duration", type=_positive, default=None, metavar="S", help="steps to run, in seconds (default: the scenario's)")
    ctl.add_argument("--feedback-timeout", type=_positive, default=None, metavar="S", help="no feedback for S -> HOLD (default: 3 inner periods realtime, 0.5 lockstep)")
    ctl.add_argument("--safe-stop-after", type=_positive, default=None, metavar="S", help="HOLD for S -> SAFE_STOP, 0 V commands (default: 0.025 realtime, 1.5 lockstep)")
    ctl.add_argument("--startup-timeout", type=_positive, default=5.0, metavar="S", help="give up when the drive is not RUNNING after S (default %(default)s)")
    ctl.add_argument("--operator-clear", action="store_true",
                     help="the operator clears a hardware fault the drive reports at start-up (OPERATOR_CLEAR; "
                     "the drive refuses it while the cause holds). Without it such a drive is never enabled")
    ctl.add_argument("--factory-params", action="store_true",
                     help="boot with the board's factory parameter set (the paper's), not the scenario's (fixed, c)")
    ctl.add_argument("--await-params", action="store_true",
                     help="enable the drive only after a host committed a parameter set on the host link")
    ctl.add_argument("--reference", choices=("scenario", "host"), default="scenario",
                     help="host: take the reference from a host on the bus (RefSample / VelocitySetpoint) and "
                     "send the state stream; the drive is enabled once the host's stream began (fixed, c)")
    ctl.add_argument("--json", action="store_true", help="print the statistics as one JSON object")
    ctl.add_argument("--no-status", action="store_true",
                     help="no live status line (it is drawn on stderr only when stderr is a terminal)")
    _node_io(ctl)
    ctl.set_defaults(func=_cmd_controller)

    hub = sub.add_parser("hub", help="serve the host-only cross-process bus (--interface unix_hub) until SIGINT/SIGTERM")
    hub.add_argument("--channel", required=True, metavar="PATH",
                     help="the hub's Unix socket file; nodes open it with --interface unix_hub --channel PATH")
    hub.add_argument("--duration", type=_positive, default=None, metavar="S", help="stop after S seconds of wall time")
    hub.add_argument("--json", action="store_true", help="print the hub's counts as one JSON object at exit")
    hub.set_defaults(func=_cmd_hub)

