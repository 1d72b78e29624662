"""The HIL runner: connect a controller node and the plant emulator over a CAN bus.

- `--bus virtual`: both nodes in this process, one thread each, each with its own
  python-can Bus on one in-process virtual channel (a fresh channel name per run).
- `--interface socketcan --channel vcan0` (or any other python-can interface): each node
  in its own OS process (`python -m cli.main hil plant|controller --interface ...`),
  the runner only records the bus and merges what the nodes wrote. The interface's driver
  must let several processes open one channel (SocketCAN does).
- `--bus auto`: socketcan when the channel is up, else virtual (the summary says which
  interface, channel and bit rate were used).

Every run writes bus.log (candump format, from a sniffer bus, like `candump -L`),
summary.json and trajectory.csv/.npz. The in-process reference (`run_inprocess`) is the
same per-tick sequence as sim.closed_loop with one difference the wire forces: the
voltages pass through the protocol's 1 mV quantisation (codec.mv_from_volts and the
drive's drive_voltage_from_mv) before the plant holds them. `matches_inprocess` is true
only when the HIL run's encoder and voltage sequences equal the reference's exactly.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import numpy as np

from common.errors import ConfigError, DdmrError
from firmware_model.config import PAPER_PARAMS, FixedConfig, quantize_config
from hil.bus import (
    BusSpec,
    check_bitrate,
    host_filters,
    node_filters,
    open_bus,
    resolve_bus_kind,
    socketcan_bitrate,
)
from hil.controller_node import (
    CONTROLLER_COLUMNS,
    CONTROLLER_KINDS,
    REFERENCES,
    ControllerNode,
    ControllerNodeConfig,
    make_node_controller,
)
from hil.host_link import HostLink, PushResult
from hil.host_node import HostNode
from hil.plant_node import PLANT_COLUMNS, PlantNode, PlantNodeConfig, drive_voltage_from_mv
from hil.runlog import LOG_NAME, BusRecorder, TrajectoryLog, write_summary
from hil.timing import RealtimePolicy, RealtimeReport, gc_frozen, realtime_section
from hil.unixbus import INTERFACE as UNIX_HUB
from hil.unixbus import HubThread, hub_listening
from hil.unixbus import default_path as default_hub_path
from protocol.busload import busload_table
from protocol.codec import DEFAULT_NODE_ID, NODE_ID_MAX, mv_from_volts
from protocol.params import AUTO_CLEAR_MAX, AUTO_CLEAR_WINDOW_S, NodeTimeouts
from sim.closed_loop import SimResult
from sim.metrics import compute_metrics
from sim.params import check_int, check_range
from sim.plant import Plant
from sim.reference import build_reference
from sim.scenario import Scenario, load_scenario

MODES: tuple[str, ...] = ("lockstep", "realtime")
ProgressFn = Callable[[float], None]


class NodeProcessError(DdmrError):
    """A node process (socketcan transport) failed."""


@dataclass(frozen=True, kw_only=True)
class HilRunConfig:
    scenario: str | Path = "paper-a"
    bus: str = "auto"  # "auto" or a python-can interface name
    channel: str | None = None  # None: the interface's default (socketcan: vcan0)
    bitrate: int | None = None  # [bit/s]; None: the interface's (socketcan: set by `ip link`)
    bus_options: tuple[tuple[str, Any], ...] = ()  # further can.Bus keyword arguments
    mode: str = "lockstep"
    duration_s: float | None = None  # None: the scenario's
    controller: str = "fixed"
    out_dir: Path | None = None  # None: nothing written (no log, no summary)
    timeouts: NodeTimeouts | None = None  # None: NodeTimeouts.for_mode(mode)
    inprocess_reference: bool = True
    # realtime mode: how the loops are scheduled (hil.timing; plain() = no tuning)
    realtime: RealtimePolicy = field(default_factory=RealtimePolicy)
    inprocess_controller: str | None = None  # None: the same as controller
    node_id: int = DEFAULT_NODE_ID  # the drive's CAN node ID (frame ID = node_id << 5 | cmd_id)
    plots: bool = False  # with out_dir: xy/errors/voltages/timing PNGs (hil.plots_hil); `ddmr hil run` sets it
    drive: str = "python"  # the emulator's protocol logic: python, or c (the C drive kit, hil.c_drive_node)
    # the controller boots with the board's factory set (the paper's, FM_CONFIG_PAPER) and waits;
    # a host on the bus pushes the scenario's parameter words over the host link and commits
    # them before the drive is enabled (hil.host_link)
    push_gains: bool = False
    # write the run as MCAP (ROS 2 messages: odometry, reference, wheels, ESO, diagnostics, the
    # bus log's frames; hil.mcaplog) to this path after the run
    mcap: Path | None = None
    # where the controller's reference comes from: "scenario" (computed in the controller node,
    # as in-process) or "host" (a third node streams it over the bus: hil.host_node)
    reference: str = "scenario"

    def validate(self) -> None:
        if self.mode not in MODES:
            raise ConfigError("mode", self.mode, f"one of {', '.join(MODES)}")
        if self.controller not in RUN_CONTROLLERS:
            raise ConfigError("controller", self.controller, f"one of {', '.join(RUN_CONTROLLERS)}")
        if self.inprocess_controller is not None and self.inprocess_controller not in CONTROLLER_KINDS:
            raise ConfigError("inprocess_controller", self.inprocess_controller, f"None or one of {', '.join(CONTROLLER_KINDS)}")
        check_int("node_id", self.node_id, 0, NODE_ID_MAX)
        check_range("duration", self.duration_s, 0.001, 3600, optional=True)
        if self.bitrate is not None:
            check_bitrate("bitrate", self.bitrate)
        if self.drive not in DRIVES:
            raise ConfigError("drive", self.drive, f"one of {', '.join(DRIVES)}")
        if self.mcap is not None and self.out_dir is None:
            raise ConfigError("mcap", str(self.mcap), "with an output directory (the run's bus log goes into it)")
        if self.reference not in REFERENCES:
            raise ConfigError("reference", self.reference, f"one of {', '.join(REFERENCES)}")
        if self.reference == "host" and self.controller not in REF_HOST_CONTROLLERS:
            raise ConfigError("reference", self.controller,
                              f"host with a fixed-point controller: {', '.join(REF_HOST_CONTROLLERS)} (the host sends "
                              "the reference in its Q formats)")
        if self.push_gains and self.controller not in PARAM_CONTROLLERS:
            raise ConfigError("push_gains", self.controller,
                              f"a controller with a parameter set: {', '.join(PARAM_CONTROLLERS)}")


# the plant emulator's protocol logic: its own Python, or the C drive-side kit (firmware/)
DRIVES: tuple[str, ...] = ("python", "c")

# "c-node": the SocketCAN C controller node (hil.c_node) in place of the Python node process.
RUN_CONTROLLERS: tuple[str, ...] = (*CONTROLLER_KINDS, "c-node")


# the controllers with the board's parameter set (the float ones have none to push)
PARAM_CONTROLLERS: tuple[str, ...] = ("fixed", "c", "c-node")
# the controllers that take the reference from a host (its words are the fixed-point ones)
REF_HOST_CONTROLLERS: tuple[str, ...] = ("fixed", "c", "c-node")


def factory_config() -> FixedConfig:
    """The parameter set a controller board boots with: the paper's robot (FM_CONFIG_PAPER)."""
    return quantize_config(PAPER_PARAMS)


def inprocess_kind(controller: str) -> str:
    """The in-process reference's controller: the C firmware's is the Python model."""
    return "fixed" if controller in ("c", "c-node") else controller


@dataclass(frozen=True, kw_only=True)
class HilResult:
    summary: dict[str, Any]
    result: SimResult | None  # the HIL run as a SimResult (plots, metrics); None if no sample
    reference: SimResult | None  # the in-process quantised run
    paths: dict[str, Path] = field(default_factory=dict)


@dataclass(frozen=True, kw_only=True)
class NodeRecords:
    """What the two nodes produced: per-sample plant rows, per-step controller rows, stats."""

    plant: dict[str, np.ndarray]
    controller: dict[str, np.ndarray]
    plant_stats: dict[str, Any]
    controller_stats: dict[str, Any]
    # command-to-feedback latencies [s] when the controller ran in this process, for plots
    latency_s: np.ndarray | None = None
    push: PushResult | None = None  # push_gains: what the host did on the host link
    host: dict[str, Any] | None = None  # reference host: what the host node sent and heard


# --- the in-process reference ---------------------------------------------------------


def run_inprocess(scenario: Scenario, controller_kind: str, n_steps: int) -> NodeRecords:
    """The HIL sequence without a bus: counts at t_k -> controller -> 1 mV wire
    quantisation -> drive clamp -> plant holds it over [t_k, t_k + T)."""
    ctrl = make_node_controller(controller_kind, scenario)
    plant = Plant(scenario)
    refs = build_reference(scenario, n_steps).samples()
    dt = scenario.rates.inner_dt_s
    supply = scenario.drive.supply_v
    ini = scenario.initial
    p_rows: list[tuple[float, ...]] = []
    c_rows: list[tuple[float, ...]] = []
    held = (0, 0)
    for k in range(n_steps):
        enc_r, enc_l = plant.encoder_counts()
        f1, f2 = plant.f0_true()
        p_rows.append((
            plant.t_s, plant.x, plant.y, plant.th, plant.v, plant.w, float(enc_r), float(enc_l),
            f1, f2, float(held[0]), float(held[1]), 2.0,
        ))
        if k == 0:
            ctrl.reset(pose0=(ini.x_m, ini.y_m, ini.theta_rad), enc_r0=enc_r, enc_l0=enc_l)
        u_r, u_l = ctrl.step(enc_r, enc_l, refs[k])
        mv = (mv_from_volts(u_r), mv_from_volts(u_l))
        tel = ctrl.telemetry()
        c_rows.append((
            float(k), k * dt, float(enc_r), float(enc_l), float(mv[0]), float(mv[1]), u_r, u_l,
            tel.v_cmd_mps, tel.w_cmd_radps, tel.v_meas_mps, tel.w_meas_radps, tel.x_odo_m,
            tel.y_odo_m, tel.theta_odo_rad, tel.f0hat_v_mps2, tel.f0hat_w_radps2, float(tel.saturated),
        ))
        held = mv
        plant.advance(drive_voltage_from_mv(mv[0], supply), drive_voltage_from_mv(mv[1], supply), dt)
    return NodeRecords(
        plant=_columns(p_rows, PLANT_COLUMNS), controller=_columns(c_rows, CONTROLLER_COLUMNS),
        plant_stats={}, controller_stats={"steps": n_steps},
    )


def _columns(rows: list[tuple[float, ...]], names: tuple[str, ...]) -> dict[str, np.ndarray]:
    data = np.asarray(rows, dtype=float).reshape(-1, len(names))
    return {n: data[:, i].copy() for i, n in enumerate(names)}


def to_sim_result(scenario: Scenario, controller_name: str, rec: NodeRecords, n_steps: int, wall_time_s: float) -> SimResult:
    """Join plant sample j with controller step j (exact in lockstep; in realtime the
    controller's j-th step answers the j-th feedback it accepted) and the reference."""
    p, c = rec.plant, rec.controller
    n = min(n_steps, p["t_s"].size, c["k"].size)
    if n == 0:
        raise DdmrError("the HIL run produced no samples (did the drive ever reach RUNNING?)")
    refs = build_reference(scenario, n)
    dt = scenario.rates.inner_dt_s
    f = np.float64

    def col(d: dict[str, np.ndarray], k: str) -> np.ndarray:
        return np.asarray(d[k][:n], dtype=f)

    return SimResult(
        scenario=scenario, controller=controller_name, t_s=np.arange(n, dtype=f) * dt,
        x_m=col(p, "x_m"), y_m=col(p, "y_m"), theta_rad=col(p, "theta_rad"),
        v_mps=col(p, "v_mps"), w_radps=col(p, "w_radps"),
        x_ref_m=refs.x_m[:n], y_ref_m=refs.y_m[:n], theta_ref_rad=refs.theta_rad[:n],
        v_ref_mps=refs.v_mps[:n], w_ref_radps=refs.w_radps[:n],
        v_cmd_mps=col(c, "v_cmd_mps"), w_cmd_radps=col(c, "w_cmd_radps"),
        v_meas_mps=col(c, "v_meas_mps"), w_meas_radps=col(c, "w_meas_radps"),
        x_odo_m=col(c, "x_odo_m"), y_odo_m=col(c, "y_odo_m"), theta_odo_rad=col(c, "theta_odo_rad"),
        f0hat_v_mps2=col(c, "f0hat_v_mps2"), f0hat_w_radps2=col(c, "f0hat_w_radps2"),
        enc_r=c["enc_r"][:n].astype(np.int64), enc_l=c["enc_l"][:n].astype(np.int64),
        u_r_v=c["u_r_mv"][:n] * 0.001, u_l_v=c["u_l_mv"][:n] * 0.001,
        saturated=c["saturated"][:n] > 0.5,
        f0_true_v_mps2=col(p, "f0_true_v_mps2"), f0_true_w_radps2=col(p, "f0_true_w_radps2"),
        wall_time_s=wall_time_s,
    )


def compare_sequences(hil: NodeRecords, ref: NodeRecords, n_steps: int) -> tuple[bool, int | None]:
    """(identical, first differing step): counts the controller received and mV it sent,
    and the counts the drive sampled, against the in-process run."""
    pairs = (
        (hil.controller, ref.controller, ("enc_r", "enc_l", "u_r_mv", "u_l_mv")),
        (hil.plant, ref.plant, ("enc_r", "enc_l")),
    )
    first: int | None = None
    for a, b, keys in pairs:
        for k in keys:
            x, y = a[k][:n_steps], b[k][:n_steps]
            m = min(x.size, y.size)
            diff = np.nonzero(x[:m] != y[:m])[0]
            if m < n_steps:  # a run that stopped early differs where it stopped
                diff = np.append(diff, m)
            if diff.size:
                first = min(first, int(diff[0])) if first is not None else int(diff[0])
    return first is None, first


# --- transports -----------------------------------------------------------------------


def _run_threads(
    scenario: Scenario, cfg: HilRunConfig, timeouts: NodeTimeouts, n_steps: int, vchannel: str,
    progress: ProgressFn | None, stop: threading.Event, out_dir: Path | None,
) -> NodeRecords:
    """Both nodes in this process, each with its own Bus on one virtual channel; with an
    out_dir each streams its record to plant.csv / controller.csv as it goes."""
    plant_bus, _ = open_bus("virtual", virtual_channel=vchannel)
    try:
        ctrl_bus, _ = open_bus("virtual", virtual_channel=vchannel)
    except BaseException:
        plant_bus.shutdown()
        raise
    sinks: list[TrajectoryLog] = []
    try:
        if out_dir is not None:
            sinks = [TrajectoryLog(out_dir, PLANT_COLUMNS, stem="plant"),
                     TrajectoryLog(out_dir, CONTROLLER_COLUMNS, stem="controller")]
        plant_cls = PlantNode
        if cfg.drive == "c":
            from hil.c_drive_node import CDrivePlantNode

            plant_cls = CDrivePlantNode
        plant = plant_cls(scenario, plant_bus, PlantNodeConfig(
            mode=cfg.mode, watchdog_timeout_s=timeouts.watchdog_timeout_s,
            spin_s=cfg.realtime.spin_s if cfg.mode == "realtime" else 0.0,
            controller_lost_timeout_s=timeouts.controller_lost_timeout_s, node_id=cfg.node_id,
        ), sink=sinks[0] if sinks else None)
        controller = make_node_controller(cfg.controller, scenario)
        if cfg.push_gains:
            controller.bind_config(factory_config())  # type: ignore[attr-defined]
        ctrl = ControllerNode(
            scenario, ctrl_bus, controller,
            ControllerNodeConfig(
                mode=cfg.mode, n_steps=n_steps, feedback_timeout_s=timeouts.feedback_timeout_s,
                safe_stop_after_s=timeouts.safe_stop_after_s, node_id=cfg.node_id, await_params=cfg.push_gains,
                reference=cfg.reference, await_reference=True if cfg.reference == "host" else None,
            ),
            sink=sinks[1] if sinks else None,
        )
        plant_stop = threading.Event()
        errors: list[BaseException] = []
        pushed: list[PushResult] = []
        hosted: list[dict[str, Any]] = []
        host_stop = threading.Event()

        def guarded(fn: Callable[[], object]) -> Callable[[], None]:
            def body() -> None:
                try:
                    fn()
                except BaseException as exc:  # re-raised in the main thread
                    errors.append(exc)
                    stop.set()
            return body

        t_plant = threading.Thread(target=guarded(lambda: plant.run(plant_stop)), name="hil-plant", daemon=True)
        t_ctrl = threading.Thread(target=guarded(lambda: ctrl.run(stop)), name="hil-controller", daemon=True)
        t_plant.start()
        t_ctrl.start()
        t_host: threading.Thread | None = None
        if cfg.reference == "host":
            t_host = threading.Thread(target=guarded(lambda: hosted.append(run_reference_host(
                scenario, n_steps=n_steps, node_id=cfg.node_id, interface="virtual", virtual_channel=vchannel,
                push=cfg.push_gains, stop=host_stop, pushed=pushed))), name="hil-host", daemon=True)
            t_host.start()
        elif cfg.push_gains:
            t_host = threading.Thread(target=guarded(lambda: pushed.append(push_scenario_gains(
                scenario, node_id=cfg.node_id, interface="virtual", virtual_channel=vchannel))),
                name="hil-host", daemon=True)
            t_host.start()
        try:
            while t_ctrl.is_alive():
                t_ctrl.join(timeout=0.2)
                if progress is not None:
                    progress(min(ctrl.stats.steps / n_steps, 0.999))
        finally:
            stop.set()
            t_ctrl.join(timeout=5.0)
            time.sleep(0.02)  # let the drive answer the DISABLE before it stops
            plant_stop.set()
            host_stop.set()
            t_plant.join(timeout=5.0)
            if t_host is not None:
                t_host.join(timeout=5.0)
        if errors:
            raise errors[0]
        return NodeRecords(
            plant=plant.record_arrays(), controller=ctrl.record_arrays(),
            plant_stats=plant.stats.as_dict(), controller_stats=ctrl.stats.as_dict(),
            # the node keeps its raw latency samples in its EchoLatencyTracker (hil.timing)
            latency_s=np.asarray(list(ctrl._latency.latencies_s), dtype=float),
            push=pushed[0] if pushed else None, host=hosted[0] if hosted else None,
        )
    finally:
        for sink in sinks:
            sink.close()
        plant_bus.shutdown()
        ctrl_bus.shutdown()


def _write_mcap(path: Path, scenario: Scenario, result: SimResult, rec: NodeRecords, log: Path | None,
                summary: dict[str, Any]) -> Path:
    from hil.mcaplog import read_bus_log, write_run_mcap

    faults = {k: summary.get(k) for k in ("crc_errors", "counter_errors", "dlc_errors", "implausible_frames",
                                          "timeouts", "safe_stops", "watchdog_trips", "deadline_misses")}
    counts = write_run_mcap(
        path, result.arrays(), encoder_cpr=int(scenario.drive.encoder_cpr), drive_state=rec.plant.get("state"),
        frames=read_bus_log(log) if log is not None and log.is_file() else None, fault_counts=faults,
    )
    summary["mcap_messages"] = counts
    return path


def push_scenario_gains(
    scenario: Scenario, *, node_id: int, interface: str, channel: str | None = None, virtual_channel: str | None = None,
    bitrate: int | None = None, options: dict[str, Any] | None = None, timeout_s: float = 60.0,
) -> PushResult:
    """A host on the bus: connects to the controller's host link and pushes the scenario's
    parameter words (firmware.fixed_controller's quantisation, the words the in-process
    reference runs on)."""
    from firmware.fixed_controller import fixed_config
    from firmware_model.params import config_to_words

    words = config_to_words(fixed_config(scenario))
    bus, _ = open_bus(interface, channel, bitrate=bitrate, options=options or {},
                      virtual_channel=virtual_channel or "", can_filters=host_filters(node_id))
    try:
        link = HostLink(bus, node_id=node_id)
        link.connect(timeout_s=timeout_s)
        return link.push(words)
    finally:
        bus.shutdown()


def reference_samples(scenario: Scenario, n_steps: int) -> list[Any]:
    """The scenario's reference at every outer tick of an n_steps run (and one beyond): the
    in-process reference's samples at k = j N, the ones its controller reads."""
    n = scenario.rates.inner_hz // scenario.rates.outer_hz
    n_outer = n_steps // n + 2
    return build_reference(scenario, n_outer * n).samples()[::n]


def run_reference_host(
    scenario: Scenario, *, n_steps: int, node_id: int, interface: str, stop: threading.Event,
    channel: str | None = None, virtual_channel: str | None = None, bitrate: int | None = None,
    options: dict[str, Any] | None = None, push: bool = False, pushed: list[PushResult] | None = None,
    timeout_s: float = 60.0,
) -> dict[str, Any]:
    """The third node of `--reference host`: connects to the controller's host link, pushes
    the scenario's gains first when asked, then streams the scenario's reference (one sample
    per outer tick, from outer tick 0) ahead of the controller until `stop`. Returns what it
    sent and heard (the summary's `reference_host`)."""
    bus, _ = open_bus(interface, channel, bitrate=bitrate, options=options or {},
                      virtual_channel=virtual_channel or "", can_filters=host_filters(node_id))
    try:
        host = HostNode(bus, scenario, node_id=node_id)
        host.connect(timeout_s=timeout_s)
        if push:
            from firmware.fixed_controller import fixed_config
            from firmware_model.params import config_to_words

            res = host.push(config_to_words(fixed_config(scenario)))
            if pushed is not None:
                pushed.append(res)
        host.follow(reference_samples(scenario, n_steps), start_outer=0)
        while not stop.is_set():
            host.poll(0.005)
        st = host.state
        return {**host.diagnostics(), "last_outer_index": None if st is None else st.outer_index,
                "stream_done": host.stream_done}
    finally:
        bus.shutdown()


def policy_args(policy: RealtimePolicy, role: str) -> list[str]:
    """The node flags for a realtime policy (the node process applies it to itself). Two
    processes share no GIL: the drive pins to the first CPU, the controller to the last."""
    if not policy.tuned:
        return ["--scheduling", "plain"]
    args = ["--scheduling", "tuned", "--rt-priority", str(policy.rt_priority or 0)]
    cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    if policy.cpu is not None:
        args += ["--cpu", str(policy.cpu)]
    elif policy.pin and len(cpus) > 1:
        args += ["--cpu", str(cpus[0] if role == "plant" else cpus[-1])]
    return args


def node_command(
    role: str, *, scenario: str, spec: BusSpec, mode: str, out_dir: Path, extra: list[str],
    policy: RealtimePolicy | None = None,
) -> list[str]:
    """The command line that runs one node in its own process (any non-virtual interface)."""
    return [
        sys.executable, "-m", "cli.main", "hil", role, "--scenario", scenario,
        *spec.node_args(), "--mode", mode, *(policy_args(policy, role) if policy is not None else []),
        "--record", str(out_dir / f"{role}.npz"), "--stats", str(out_dir / f"{role}_stats.json"),
        *extra,
    ]


def _run_processes(
    scenario_arg: str, scenario: Scenario, cfg: HilRunConfig, timeouts: NodeTimeouts, n_steps: int,
    out_dir: Path, progress: ProgressFn | None, stop: threading.Event, frames_seen: Callable[[], int],
    spec: BusSpec,
) -> NodeRecords:
    """Each node in its own OS process on `spec`'s bus; they write their records to out_dir."""
    dur = n_steps * scenario.rates.inner_dt_s
    plant_extra = [
        "--exit-on-disable", "--node-id", str(cfg.node_id), "--drive", cfg.drive,
        "--watchdog-timeout", repr(timeouts.watchdog_timeout_s),
        "--controller-lost-timeout", repr(timeouts.controller_lost_timeout_s),
    ]
    plant_cmd = node_command("plant", scenario=scenario_arg, spec=spec, mode=cfg.mode, out_dir=out_dir,
                             extra=plant_extra, policy=cfg.realtime)
    ctrl_cmd = node_command(
        "controller", scenario=scenario_arg, spec=spec, mode=cfg.mode, out_dir=out_dir, policy=cfg.realtime,
        extra=[
            "--duration", repr(dur), "--controller", cfg.controller, "--node-id", str(cfg.node_id),
            "--feedback-timeout", repr(timeouts.feedback_timeout_s),
            "--safe-stop-after", repr(timeouts.safe_stop_after_s),
            # the drive is a process starting at the same time (Python under QEMU: seconds)
            "--startup-timeout", "120",
            *(["--factory-params", "--await-params"] if cfg.push_gains else []),
            *(["--reference", "host"] if cfg.reference == "host" else []),
        ],
    )
    if cfg.controller == "c-node":
        from hil import c_node

        # push_gains: the node boots on the factory set (the setup file's words) and waits
        c_node.write_setup(scenario, n_steps, out_dir / "c_node_setup.txt", factory_params=cfg.push_gains)
        ctrl_cmd = c_node.command(
            c_node.ensure_built(), channel=spec.channel or "vcan0", mode=cfg.mode, out_dir=out_dir, n_steps=n_steps,
            extra=["--feedback-timeout", repr(timeouts.feedback_timeout_s),
                   "--safe-stop-after", repr(timeouts.safe_stop_after_s), "--startup-timeout", "120",
                   "--max-auto-clears", str(AUTO_CLEAR_MAX), "--auto-clear-window", repr(AUTO_CLEAR_WINDOW_S),
                   *(["--await-params", "1"] if cfg.push_gains else []),
                   *(["--reference", "host"] if cfg.reference == "host" else [])],
        )
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    logs = [open(out_dir / f"{r}.stderr.log", "w", encoding="utf-8") for r in ("plant", "controller")]
    pushed: list[PushResult] = []
    hosted: list[dict[str, Any]] = []
    host_stop = threading.Event()
    t_host: threading.Thread | None = None
    push_errors: list[BaseException] = []
    plant_p = subprocess.Popen(plant_cmd, stdout=subprocess.DEVNULL, stderr=logs[0], env=env)
    ctrl_p: subprocess.Popen[bytes] | None = None
    try:
        ctrl_p = subprocess.Popen(ctrl_cmd, stdout=subprocess.DEVNULL, stderr=logs[1], env=env)
        if cfg.push_gains or cfg.reference == "host":
            def host() -> None:
                try:
                    if cfg.reference == "host":
                        hosted.append(run_reference_host(
                            scenario, n_steps=n_steps, node_id=cfg.node_id, interface=spec.interface,
                            channel=spec.channel, bitrate=spec.bitrate, options=dict(spec.options),
                            push=cfg.push_gains, stop=host_stop, pushed=pushed, timeout_s=120.0))
                    else:
                        pushed.append(push_scenario_gains(
                            scenario, node_id=cfg.node_id, interface=spec.interface, channel=spec.channel,
                            bitrate=spec.bitrate, options=dict(spec.options), timeout_s=120.0))
                except BaseException as exc:  # reported after the run: the controller times out
                    push_errors.append(exc)
            t_host = threading.Thread(target=host, name="hil-host", daemon=True)
            t_host.start()
        interrupted = False
        while ctrl_p.poll() is None:
            if stop.is_set() and not interrupted:
                ctrl_p.send_signal(signal.SIGINT)  # once: it ends the run and writes its stats
                interrupted = True
            time.sleep(0.2)
            if progress is not None:  # one command + one feedback per step on the bus
                progress(min(frames_seen() / (2.0 * n_steps), 0.999))
        try:  # the controller's DISABLE ends the drive's session (--exit-on-disable)
            plant_p.wait(timeout=10.0)
        except subprocess.TimeoutExpired:
            plant_p.send_signal(signal.SIGTERM)
            plant_p.wait(timeout=10.0)
    finally:
        host_stop.set()
        if t_host is not None:
            t_host.join(timeout=5.0)
        for p in (ctrl_p, plant_p):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait()
        for f in logs:
            f.close()
    if stop.is_set() and not all((out_dir / f"{r}_stats.json").is_file() for r in ("plant", "controller")):
        # stopped before a node got going (it died of the signal): an empty, incomplete run
        return NodeRecords(
            plant={c: np.zeros(0) for c in PLANT_COLUMNS}, controller={c: np.zeros(0) for c in CONTROLLER_COLUMNS},
            plant_stats={}, controller_stats={"steps": 0, "end_reason": "stopped"},
        )
    if push_errors and not stop.is_set():
        raise push_errors[0]
    if ctrl_p.returncode != 0 and not stop.is_set():  # a stopped run exits 1: incomplete, not failed
        err = (out_dir / "controller.stderr.log").read_text(encoding="utf-8", errors="replace").strip()
        raise NodeProcessError(f"controller process exited with {ctrl_p.returncode}: {err[-2000:]}")

    def load(role: str) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        with np.load(out_dir / f"{role}.npz") as z:
            arrays = {k: z[k] for k in z.files}
        stats = json.loads((out_dir / f"{role}_stats.json").read_text(encoding="utf-8"))
        return arrays, stats

    pa, ps = load("plant")
    if cfg.controller == "c-node":
        from hil import c_node

        ca, cs = c_node.load_records(out_dir)
    else:
        ca, cs = load("controller")
    return NodeRecords(plant=pa, controller=ca, plant_stats=ps, controller_stats=cs,
                       push=pushed[0] if pushed else None, host=hosted[0] if hosted else None)


# --- the run --------------------------------------------------------------------------


def _drain(recorder: BusRecorder, *, quiet_s: float = 0.15, limit_s: float = 10.0) -> None:
    """Wait until the sniffer has logged nothing new for quiet_s: the nodes are done, but
    its notifier thread may still be behind (slow hosts, Python under QEMU)."""
    t_end = time.monotonic() + limit_s
    last = -1
    while recorder.frames != last and time.monotonic() < t_end:
        last = recorder.frames
        time.sleep(quiet_s)


def _busload_summary(scenario: Scenario) -> list[dict[str, Any]]:
    rows = busload_table(inner_hz=float(scenario.rates.inner_hz), outer_hz=scenario.rates.outer_hz)
    return [
        {
            "bitrate_bps": r.bitrate_bps,
            "frames_per_s": r.load.frames_per_s,
            "load_nominal": r.load.nominal_fraction,
            "load_worst_case_stuffing": r.load.worst_fraction,
            "max_inner_hz": r.max_inner_hz,
        }
        for r in rows
    ]


def _stat(d: dict[str, Any] | None, key: str) -> float:
    return float(d.get(key, 0.0)) if d else 0.0


def run_hil(cfg: HilRunConfig, *, progress: ProgressFn | None = None, stop: threading.Event | None = None) -> HilResult:
    """Run one HIL session; writes bus.log, summary.json, trajectory.* when cfg.out_dir is set."""
    cfg.validate()
    scenario = load_scenario(cfg.scenario)
    timeouts = cfg.timeouts or NodeTimeouts.for_mode(cfg.mode, inner_hz=scenario.rates.inner_hz)
    dt = scenario.rates.inner_dt_s
    dur = scenario.duration_s if cfg.duration_s is None else float(cfg.duration_s)
    n_steps = max(1, round(dur / dt))
    kind, why = resolve_bus_kind(cfg.bus, cfg.channel)
    if kind == "virtual" and cfg.controller == "c-node":
        raise ConfigError("controller", "c-node", "with --bus socketcan (the C node is a separate process on vcan)")
    channel = cfg.channel if cfg.channel is not None or kind != "socketcan" else "vcan0"
    stop = stop or threading.Event()
    out_dir = Path(cfg.out_dir) if cfg.out_dir is not None else None
    if kind != "virtual" and out_dir is None:
        raise ConfigError("out", None, "an output directory (the node processes write their records there)")
    if out_dir is not None:
        try:
            out_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ConfigError("out", str(out_dir), f"a directory that can be created ({exc.strerror})") from None
    if cfg.mcap is not None:  # before the run: a path that cannot be written loses no run
        try:
            Path(cfg.mcap).parent.mkdir(parents=True, exist_ok=True)
            Path(cfg.mcap).touch()
        except OSError as exc:
            raise ConfigError("--mcap", str(cfg.mcap), f"a writable file path ({exc.strerror})") from None
    hub: HubThread | None = None
    if kind == UNIX_HUB:  # both nodes are processes on the host: this one keeps their hub
        assert out_dir is not None
        channel = channel if channel is not None else default_hub_path(out_dir)
        if not hub_listening(channel):
            hub = HubThread(channel)
            why = "host-only Unix-socket hub of this run"
        else:
            why = "host-only Unix-socket hub already running"
    spec = BusSpec(interface=kind, channel=channel, bitrate=cfg.bitrate, options=cfg.bus_options)
    # what the bus runs at: the one asked for, or what the kernel says (socketcan)
    bitrate = cfg.bitrate if cfg.bitrate is not None or kind != "socketcan" else socketcan_bitrate(channel or "vcan0")
    vchannel = f"ddmr-hil-{uuid.uuid4().hex[:10]}"
    log_channel = str(channel) if kind != "virtual" and channel is not None else f"{kind}0"
    paths: dict[str, Path] = {}
    summary: dict[str, Any] = {
        "complete": False, "scenario": scenario.name, "scenario_source": scenario.source,
        "bus": kind, "bus_detail": f"{kind} {channel if kind != 'virtual' else vchannel}"
        + (f" at {bitrate} bit/s" if bitrate is not None else "") + f" ({why})",
        "interface": kind, "channel": channel if kind != "virtual" else vchannel, "bitrate": bitrate,
        "mode": cfg.mode, "controller": cfg.controller, "drive": cfg.drive, "node_id": cfg.node_id, "duration_s": n_steps * dt, "steps_planned": n_steps,
        "inner_hz": scenario.rates.inner_hz, "outer_hz": scenario.rates.outer_hz,
        "encoder_cpr": scenario.drive.encoder_cpr, "timeouts": timeouts.__dict__,
    }

    sniffer: can.BusABC | None = None
    notifier: can.Notifier | None = None
    recorder: BusRecorder | None = None
    # realtime in-process: the policy covers this thread and every thread started under it
    # (the node threads and the sniffer's, which share the GIL with them, inherit the
    # scheduling class); node processes apply it to themselves (their stats report it)
    in_process = kind == "virtual"
    policy = cfg.realtime if cfg.mode == "realtime" and in_process else RealtimePolicy.plain()
    rt_stack = contextlib.ExitStack()
    rt: RealtimeReport | None = None
    t_wall = time.perf_counter()
    try:
        rt = rt_stack.enter_context(realtime_section(policy))
        if in_process and cfg.mode == "lockstep":
            # lockstep's nodes time out on a wall clock: no full collection over the host
            rt_stack.enter_context(gc_frozen())
        if out_dir is not None:
            # the log is the run's node (both directions, every cmd id, so injected frames
            # show), kernel-filtered: foreign traffic (another robot, a flood) neither costs
            # this process CPU nor turns frames_not_logged into a meaningless difference
            sniffer, _ = open_bus(kind, channel, bitrate=cfg.bitrate, options=dict(cfg.bus_options),
                                  virtual_channel=vchannel, can_filters=node_filters(cfg.node_id))
            recorder = BusRecorder(out_dir / LOG_NAME, log_channel=log_channel)
            paths["log"] = recorder.path
            notifier = can.Notifier(sniffer, [recorder], timeout=0.05)
        if in_process:
            rec = _run_threads(scenario, cfg, timeouts, n_steps, vchannel, progress, stop, out_dir)
        else:
            assert out_dir is not None
            rec = _run_processes(
                str(cfg.scenario), scenario, cfg, timeouts, n_steps, out_dir, progress, stop,
                frames_seen=lambda: recorder.frames if recorder is not None else 0, spec=spec,
            )
        wall = time.perf_counter() - t_wall
        if recorder is not None:
            _drain(recorder)
    except BaseException:
        summary["error"] = repr(sys.exc_info()[1])
        if out_dir is not None:
            paths["summary"] = write_summary(out_dir, summary)
        raise
    finally:
        if notifier is not None:
            notifier.stop()
        if recorder is not None:
            recorder.stop()
        if sniffer is not None:
            sniffer.shutdown()
        if hub is not None:
            hub.close()
        rt_stack.close()
    if progress is not None:
        progress(1.0)

    n_rows = min(rec.plant["t_s"].size, rec.controller["k"].size)
    result = to_sim_result(scenario, cfg.controller, rec, n_steps, wall) if n_rows else None
    metrics = compute_metrics(result) if result is not None else None
    ps, cs = rec.plant_stats, rec.controller_stats
    prx, crx = ps.get("rx") or {}, cs.get("rx") or {}
    steps = int(cs.get("steps", 0))
    summary.update(
        steps=steps, wall_time_s=wall, cycles_per_s=steps / wall if wall > 0 else 0.0,
        rms_position_error_m=metrics.rms_position_error_m if metrics else None,
        max_position_error_m=metrics.max_position_error_m if metrics else None,
        settling_time_s=metrics.settling_time_s if metrics else None,
        mean_abs_du_v=metrics.mean_abs_du_v if metrics else None,
        metrics=metrics.to_dict() if metrics else None,
        frames_sent=int(ps.get("frames_sent", 0)) + int(cs.get("frames_sent", 0)),
        frames_received=int(ps.get("frames_received", 0)) + int(cs.get("frames_received", 0)),
        frames_logged=recorder.frames if recorder is not None else None,
        frames_not_logged=(
            int(ps.get("frames_sent", 0)) + int(cs.get("frames_sent", 0)) - recorder.frames
            if recorder is not None else None
        ),
        crc_errors=int(prx.get("bad_crc", 0)) + int(crx.get("bad_crc", 0)),
        counter_errors=sum(int(d.get(k, 0)) for d in (prx, crx) for k in ("counter_skip", "counter_repeat", "counter_stale")),
        dlc_errors=int(prx.get("wrong_dlc", 0)) + int(crx.get("wrong_dlc", 0)),
        unknown_id_frames=int(prx.get("unknown_id", 0)) + int(crx.get("unknown_id", 0)),
        # passed E2E, rejected by a node's plausibility check (count jump / voltage beyond supply)
        implausible_frames=int(prx.get("implausible", 0)) + int(crx.get("implausible", 0)),
        implausible_feedback=int(cs.get("implausible_feedback", 0)),
        implausible_cmds=int(ps.get("implausible_cmds", 0)),
        timeouts=int(cs.get("fb_timeouts", 0)),
        safe_stops=int(cs.get("safe_stops", 0)),
        watchdog_trips=int(ps.get("watchdog_trips", 0)),
        # the loop's deadline: the command answering feedback k reaches the drive before
        # t_{k+1} (drive-side count); lockstep has no wall-clock deadline (0)
        deadline_misses=int(ps.get("deadline_misses", 0)),
        controller_deadline_misses=int(cs.get("deadline_misses", 0)),
        plant_overruns=int(ps.get("overruns", 0)),
        loop_period_p50_us=_stat(cs.get("loop_period"), "p50_us"),
        loop_period_p99_us=_stat(cs.get("loop_period"), "p99_us"),
        loop_period_max_us=_stat(cs.get("loop_period"), "max_us"),
        latency_p50_us=_stat(cs.get("latency"), "p50_us"),
        latency_p99_us=_stat(cs.get("latency"), "p99_us"),
        latency_max_us=_stat(cs.get("latency"), "max_us"),
        # |interval - T| between successive commands: how well the loop holds its period
        period_error_p50_us=_stat(cs.get("loop_period_error"), "p50_us"),
        period_error_p99_us=_stat(cs.get("loop_period_error"), "p99_us"),
        period_error_max_us=_stat(cs.get("loop_period_error"), "max_us"),
        deadline_miss_pct=100.0 * int(ps.get("deadline_misses", 0)) / steps if steps else None,
        plant_tick_lateness_p99_us=_stat(ps.get("tick_lateness"), "p99_us"),
        # how the realtime loops were scheduled and what the OS granted (None: lockstep)
        realtime=(rt.as_dict() if in_process else cs.get("realtime")) if cfg.mode == "realtime" and rt else None,
        busload=_busload_summary(scenario),
        plant_stats=ps, controller_stats=cs,
        end_reason=cs.get("end_reason", ""),
    )
    # push_gains: the set the host committed and the one the controller reports bound
    summary["gains_pushed"] = rec.push is not None
    summary["param_push"] = rec.push.as_dict() if rec.push is not None else None
    summary["param_signature"] = cs.get("param_signature")
    summary["reference"] = cfg.reference
    summary["reference_host"] = rec.host
    from sim.feasibility import analyse, limit_warnings, run_warnings

    summary["warnings"] = (
        run_warnings(scenario, t_s=result.t_s, saturated=result.saturated, window_start_s=metrics.window_start_s)
        if result is not None and metrics is not None else list(analyse(scenario).warnings)
    )
    plim = ps.get("limits") or {}
    if plim:  # the drive emulator's plant (hil.plant_node.PlantStats.limits)
        summary["warnings"] += limit_warnings(
            scenario, (plim["time_current_limited_r_s"], plim["time_current_limited_l_s"]),
            (plim["time_slipping_r_s"], plim["time_slipping_l_s"]))
    reference: SimResult | None = None
    n_ref = min(n_steps, steps)  # a stopped run is compared over the steps it made
    if cfg.inprocess_reference and n_ref > 0:
        # The C firmware's reference is the Python model: matching it is the bit-exact claim.
        ref_kind = cfg.inprocess_controller or inprocess_kind(cfg.controller)
        summary["inprocess_controller"] = ref_kind
        ref = run_inprocess(scenario, ref_kind, n_ref)
        reference = to_sim_result(scenario, ref_kind, ref, n_ref, 0.0)
        summary["inprocess_rms_position_error_m"] = compute_metrics(reference).rms_position_error_m
        if cfg.mode == "lockstep":
            same, first = compare_sequences(rec, ref, n_ref)
            summary["matches_inprocess"] = same and steps == n_steps
            summary["first_mismatch_step"] = first
    summary["complete"] = steps == n_steps and summary["end_reason"] == "completed"

    if out_dir is not None:
        if result is not None:
            arrays = result.arrays()
            traj = TrajectoryLog(out_dir, list(arrays))
            traj.extend(np.column_stack([np.asarray(v, dtype=float) for v in arrays.values()]).tolist())
            traj.close()
            paths["trajectory_csv"] = out_dir / "trajectory.csv"
            paths["trajectory_npz"] = out_dir / "trajectory.npz"
        if result is not None and cfg.mcap is not None:
            paths["mcap"] = _write_mcap(Path(cfg.mcap), scenario, result, rec, paths.get("log"), summary)
        if result is not None and cfg.plots:
            from hil.plots_hil import plot_hil_run

            paths.update(plot_hil_run(result, reference, out_dir, mode=cfg.mode,
                                      t_rx_s=rec.controller["t_rx_s"], latency_s=rec.latency_s))
        summary["paths"] = {k: str(v) for k, v in paths.items()} | {"summary": str(out_dir / "summary.json")}
        paths["summary"] = write_summary(out_dir, summary)
    return HilResult(summary=summary, result=result, reference=reference, paths=paths)
