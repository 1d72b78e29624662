"""`ddmr bench`: what the system costs, measured on this machine, against the physical limit.

Sections (each a function returning a dict; `run_bench` runs them all and never fakes a
figure: a piece that is not importable or fails is reported as null with the reason in
`missing`):

- machine: CPU model, cores, load average (the machine may be shared), Python, numpy,
  python-can, cantools versions;
- steps: firmware model (firmware_model.FmController) microseconds per inner tick and per
  outer tick (the tick that also runs the kinematic law), and the float reference
  controller (sim.controllers.EsoSmcController) on the same encoder sequence, same run;
- codec: encode/decode microseconds per frame, the fast codec (protocol.codec) vs
  cantools on the same DBC, same run;
- lockstep: HIL control cycles per second over the in-process virtual bus, and over real
  SocketCAN vcan0 natively or (only with vcan_vm=True) inside the QEMU VM of hil.vcan;
- realtime: HIL loop period p50/p99/max, period error p99 (|interval - T|) and deadline
  misses at the default inner rate and at 2x it (20 s each), each rate twice in the same
  run: scheduling "plain" (no tuning: before) and "tuned" (hil.timing.RealtimePolicy:
  after), and whether the OS granted SCHED_FIFO;
- busload: bus load of the chosen rates with worst-case bit stuffing at 500 kbit/s and
  1 Mbit/s, and the highest inner rate each bit rate allows (protocol.busload);
- batch: sim.batch throughput in robot-steps per second for N = 1, 100, 10,000 cases vs the
  scalar simulator (sim.closed_loop.simulate), on each engine installed (numpy; numba with
  the extra `fast`, and its kernel's compile and cache-load time);
- dask: the same chunked batch workload on a LocalCluster of 1 and of 2 worker processes
  (the engine of `ddmr montecarlo`) and the 2-over-1 speedup.

Timing method: per-call times from time.perf_counter_ns with the timer's own median
cost subtracted (step benchmarks), or a loop of calls divided by its count (codec);
medians over `repeats` repeats. Nothing here asserts a time.
"""

from __future__ import annotations

import math
import os
import platform
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from common.errors import ConfigError

ProgressFn = Callable[[str, float], None]

REQUIRED_KEYS: tuple[str, ...] = (
    "inner_step_us",
    "outer_step_us",
    "float_inner_step_us",
    "encode_us",
    "decode_us",
    "cantools_encode_us",
    "lockstep_cycles_per_s_virtual",
    "bus_load_1mbit_pct",
    "max_inner_rate_hz_1mbit",
)


@dataclass(frozen=True, kw_only=True)
class BenchConfig:
    """What to run and for how long. `quick` shrinks every run (CI smoke use)."""

    quick: bool = False
    scenario: str = "paper-a"
    repeats: int = 7
    step_ticks: int = 1000  # encoder sequence length replayed by the step benchmarks
    codec_calls: int = 20_000  # calls per repeat in the codec benchmarks
    lockstep_duration_s: float = 2.0
    realtime_duration_s: float = 20.0
    realtime_multipliers: tuple[int, ...] = (1, 2)
    realtime_schedulings: tuple[str, ...] = ("plain", "tuned")  # before / after
    vcan_vm: bool = False  # boot the QEMU VM for the vcan figure when vcan is not native
    vm_lockstep_duration_s: float = 0.5  # simulated seconds in the VM (~30 cycles/s there)
    batch_runs: tuple[tuple[int, float], ...] = ((1, 1.0), (100, 1.0), (10_000, 0.2))  # (N, duration s)
    # runs per (engine, N); the fastest counts: one run of N = 10,000 lasts ~1 s, and on this
    # shared VM single runs of the same code landed 30 % apart within minutes
    batch_repeats: int = 3
    # Dask scaling: chunks x cases per chunk x simulated s, on a LocalCluster of 1 then 2 workers
    dask_chunks: tuple[int, int, float] = (8, 2500, 0.3)
    dask_rounds: int = 3  # timed maps per worker count, alternating 1 and 2 workers; the fastest counts

    @staticmethod
    def quick_config(**changes: Any) -> BenchConfig:
        base: dict[str, Any] = dict(
            quick=True, repeats=3, step_ticks=300, codec_calls=2000, lockstep_duration_s=0.3,
            realtime_duration_s=0.3, vm_lockstep_duration_s=0.2,
            batch_runs=((1, 0.05), (100, 0.05), (10_000, 0.01)), batch_repeats=1,
            dask_chunks=(4, 500, 0.02), dask_rounds=1,
        )
        base.update(changes)
        return BenchConfig(**base)

    def validate(self) -> None:
        for name, hi in (("repeats", 1000), ("batch_repeats", 20), ("dask_rounds", 20)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= hi:
                raise ConfigError(name, v, f"an integer in [1, {hi}]")
        for name in ("lockstep_duration_s", "realtime_duration_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.01 <= v <= 600.0):
                raise ConfigError(name, v, "seconds in [0.01, 600]")
        if not self.realtime_multipliers or any(m < 1 for m in self.realtime_multipliers):
            raise ConfigError("realtime_multipliers", self.realtime_multipliers, "integers >= 1")
        if not self.realtime_schedulings or any(s not in ("plain", "tuned") for s in self.realtime_schedulings):
            raise ConfigError("realtime_schedulings", self.realtime_schedulings, "a tuple of 'plain' and/or 'tuned'")


@dataclass(kw_only=True)
class BenchReport:
    """The flat figures (REQUIRED_KEYS and more), per-section details, and what is missing."""

    figures: dict[str, Any] = field(default_factory=dict)
    sections: dict[str, Any] = field(default_factory=dict)
    missing: dict[str, str] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        out = dict(self.figures)
        for k in REQUIRED_KEYS:
            out.setdefault(k, None)
        out["missing"] = self.missing
        out["sections"] = self.sections
        return out


# --- helpers --------------------------------------------------------------------------


def _median(xs: list[float]) -> float:
    return float(statistics.median(xs))


def _timer_overhead_ns(n: int = 2000) -> float:
    pc = time.perf_counter_ns
    d = []
    for _ in range(n):
        t0 = pc()
        t1 = pc()
        d.append(t1 - t0)
    return _median([float(x) for x in d])


def _loop_us(fn: Callable[[], object], calls: int, repeats: int) -> float:
    """Median over repeats of (time of `calls` calls) / calls [us]."""
    per: list[float] = []
    for _ in range(repeats):
        t0 = time.perf_counter_ns()
        for _ in range(calls):
            fn()
        per.append((time.perf_counter_ns() - t0) / calls / 1000.0)
    return _median(per)


def _pkg_version(name: str) -> str | None:
    try:
        from importlib.metadata import version

        return version(name)
    except Exception:
        return None


# --- sections -------------------------------------------------------------------------


def machine_info() -> dict[str, Any]:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text(encoding="utf-8").splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        load = [round(x, 2) for x in os.getloadavg()]
    except OSError:
        load = None
    import numpy as np

    return {
        "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()),
        "cpu_model": cpu,
        "cpu_cores": os.cpu_count(),
        "cpu_affinity": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "load_average_1_5_15": load,
        "platform": platform.platform(),
        "python": platform.python_version(),
        "python_implementation": platform.python_implementation(),
        "numpy": np.__version__,
        "python_can": _pkg_version("python-can"),
        "cantools": _pkg_version("cantools"),
    }


def _sequence(scenario_name: str, n_ticks: int) -> tuple[Any, list[int], list[int], list[Any]]:
    """A realistic encoder/reference sequence: the float closed loop's own run."""
    from sim.closed_loop import simulate
    from sim.controllers import EsoSmcController
    from sim.reference import build_reference
    from sim.scenario import load_scenario

    sc = load_scenario(scenario_name)
    dur = n_ticks * sc.rates.inner_dt_s
    res = simulate(sc, EsoSmcController(sc), duration_s=dur)
    refs = build_reference(sc, res.enc_r.size).samples()
    return sc, res.enc_r.tolist(), res.enc_l.tolist(), refs


def bench_steps(cfg: BenchConfig) -> dict[str, Any]:
    """Per-tick cost of the firmware model and of the float controller on one sequence."""
    sc, er, el, refs = _sequence(cfg.scenario, cfg.step_ticks)
    from sim.controllers import EsoSmcController

    ini = sc.initial
    pose0 = (ini.x_m, ini.y_m, ini.theta_rad)
    n_per = sc.rates.inner_per_outer
    n = len(er)
    ovh = _timer_overhead_ns()
    pc = time.perf_counter_ns

    def split(durs: list[int]) -> tuple[float, float]:
        inner = [float(d) for k, d in enumerate(durs) if k % n_per != 0 and k > 0]
        outer = [float(d) for k, d in enumerate(durs) if k % n_per == 0 and k > 0]
        return (max(0.0, _median(inner) - ovh) / 1000.0, max(0.0, _median(outer) - ovh) / 1000.0)

    out: dict[str, Any] = {"ticks": n, "repeats": cfg.repeats, "timer_overhead_ns": ovh,
                           "inner_per_outer": n_per, "scenario": sc.name}
    # float reference controller: step(enc_r, enc_l, RefSample)
    fi, fo = [], []
    for _ in range(cfg.repeats):
        ctl = EsoSmcController(sc)
        ctl.reset(pose0=pose0, enc_r0=er[0], enc_l0=el[0])
        durs = [0] * n
        step = ctl.step
        for k in range(n):
            a, b, r = er[k], el[k], refs[k]
            t0 = pc()
            step(a, b, r)
            durs[k] = pc() - t0
        i_us, o_us = split(durs)
        fi.append(i_us)
        fo.append(o_us)
    out["float_inner_step_us"] = _median(fi)
    out["float_outer_step_us"] = _median(fo)

    # firmware model: set_reference (on outer ticks) + step, integers in and out
    from firmware.fixed_controller import FixedPointController
    from firmware_model import qformats as qf
    from firmware_model.boundary import angle_to_bam, to_q32

    qrefs = [
        (to_q32(r.x_m, qf.FRAC_POS), to_q32(r.y_m, qf.FRAC_POS), angle_to_bam(r.theta_rad),
         to_q32(r.v_mps, qf.FRAC_VEL), to_q32(r.w_radps, qf.FRAC_VEL))
        for r in refs
    ]
    xi, xo = [], []
    for _ in range(cfg.repeats):
        fpc = FixedPointController(sc)
        fpc.reset(pose0=pose0, enc_r0=er[0], enc_l0=el[0])
        fm = fpc.fm
        durs = [0] * n
        fstep, due, setref = fm.step, fm.outer_due, fm.set_reference
        for k in range(n):
            a, b = er[k], el[k]
            if due():
                q = qrefs[k]
                t0 = pc()
                setref(*q)
                fstep(a, b)
                durs[k] = pc() - t0
            else:
                t0 = pc()
                fstep(a, b)
                durs[k] = pc() - t0
        i_us, o_us = split(durs)
        xi.append(i_us)
        xo.append(o_us)
    out["inner_step_us"] = _median(xi)
    out["outer_step_us"] = _median(xo)
    out["inner_fixed_over_float"] = out["inner_step_us"] / out["float_inner_step_us"]
    out["outer_fixed_over_float"] = out["outer_step_us"] / out["float_outer_step_us"]
    out["per_repeat_inner_step_us"] = xi
    out["per_repeat_float_inner_step_us"] = fi
    return out


def bench_codec(cfg: BenchConfig) -> dict[str, Any]:
    """The two inner-rate frames: WheelVoltageCmd encode (CRC sealed), EncoderFeedback decode."""
    import cantools

    from protocol import DBC_PATH
    from protocol.codec import (
        EncoderFeedback,
        WheelVoltageCmd,
        decode_encoder_feedback,
        encode_encoder_feedback,
        encode_wheel_voltage_cmd,
    )

    db = cantools.database.load_file(str(DBC_PATH), strict=True)
    assert isinstance(db, cantools.database.can.Database)
    cmd_m = db.get_message_by_name("WheelVoltageCmd")
    fb_m = db.get_message_by_name("EncoderFeedback")
    cmd = WheelVoltageCmd(7, True, 0, 12345, -23456)
    fb = EncoderFeedback(3, 7, 0x1234, 0xABCD)
    fb_frame = encode_encoder_feedback(fb)
    raw_cmd = cmd_m.decode(encode_wheel_voltage_cmd(cmd), decode_choices=False, scaling=False)
    calls, rep = cfg.codec_calls, cfg.repeats
    ctcalls = max(1, calls // 5)  # cantools is much slower; fewer calls keep the run short
    out: dict[str, Any] = {
        "encode_us": _loop_us(lambda: encode_wheel_voltage_cmd(cmd), calls, rep),
        "decode_us": _loop_us(lambda: decode_encoder_feedback(fb_frame), calls, rep),
        "cantools_encode_us": _loop_us(lambda: cmd_m.encode(raw_cmd, scaling=False, strict=True), ctcalls, rep),
        "cantools_decode_us": _loop_us(
            lambda: fb_m.decode(fb_frame, decode_choices=False, scaling=False), ctcalls, rep
        ),
        "calls_per_repeat": calls,
        "cantools_calls_per_repeat": ctcalls,
        "note": "fast encode computes the CRC-16 (Profile 5) seal; cantools encode packs the raw signals "
        "only (CRC given), so the encode ratio understates the fast path's advantage",
    }
    out["cantools_over_fast_encode"] = out["cantools_encode_us"] / out["encode_us"]
    out["cantools_over_fast_decode"] = out["cantools_decode_us"] / out["decode_us"]
    return out


def _hil_figures(summary: dict[str, Any]) -> dict[str, Any]:
    keys = ("steps", "complete", "end_reason", "wall_time_s", "cycles_per_s", "deadline_misses",
            "controller_deadline_misses", "plant_overruns", "timeouts", "safe_stops", "watchdog_trips",
            "loop_period_p50_us", "loop_period_p99_us", "loop_period_max_us", "latency_p50_us",
            "latency_p99_us", "latency_max_us", "bus", "inner_hz", "crc_errors", "counter_errors",
            "period_error_p50_us", "period_error_p99_us", "period_error_max_us", "deadline_miss_pct",
            "plant_tick_lateness_p99_us", "realtime")
    return {k: summary.get(k) for k in keys}


def bench_lockstep_virtual(cfg: BenchConfig) -> dict[str, Any]:
    from hil.runner import HilRunConfig, run_hil

    r = run_hil(HilRunConfig(scenario=cfg.scenario, bus="virtual", mode="lockstep",
                             duration_s=cfg.lockstep_duration_s, inprocess_reference=False))
    return {"transport": "virtual (python-can in-process, one thread per node)", **_hil_figures(r.summary)}


def bench_lockstep_vcan(cfg: BenchConfig) -> dict[str, Any]:
    """vcan0 natively if up (or can be brought up); else the QEMU VM only if cfg.vcan_vm."""
    from hil.bus import vcan_status

    st = vcan_status()
    if st.up:
        from hil.runner import HilRunConfig, run_hil

        with tempfile.TemporaryDirectory(prefix="ddmr-bench-") as tmp:
            r = run_hil(HilRunConfig(scenario=cfg.scenario, bus="socketcan", mode="lockstep",
                                     duration_s=cfg.lockstep_duration_s, out_dir=Path(tmp),
                                     inprocess_reference=False))
        return {"label": "native", "transport": "socketcan vcan0 (host kernel), one process per node",
                **_hil_figures(r.summary)}
    if not cfg.vcan_vm:
        return {"label": "unavailable", "reason": f"vcan0 not up natively ({st.reason}); "
                "pass --vcan-vm to measure it inside the QEMU VM (hil.vcan)"}
    import json

    from hil.vcan import guest_environment, run_vm

    repo = Path(__file__).resolve().parent.parent
    dur = cfg.vm_lockstep_duration_s
    with tempfile.TemporaryDirectory(prefix="ddmr-bench-vm-", dir="/tmp") as tmp:
        cmd = [sys.executable, "-m", "cli.main", "hil", "run", "--bus", "socketcan", "--mode", "lockstep",
               "--scenario", cfg.scenario, "--duration", f"{dur:g}", "--out", tmp]
        # the guest's console goes to stderr: stdout carries only this command's own output (--json)
        res = run_vm(cmd, cwd=str(repo), env=guest_environment(os.environ), timeout_s=600.0,
                     out=sys.stderr.buffer, stdout_is_tty=False, progress=lambda m: print(m, file=sys.stderr))
        summ = Path(tmp) / "summary.json"
        # exit 1: the run completed its steps but a check failed (e.g. feedback timeouts on a
        # loaded host); its throughput is still measured, the summary's counters say why
        if res.rc not in (0, 1) or not summ.is_file():
            why = res.failure or ("timed out" if res.timed_out else f"exit {res.rc}")
            return {"label": "unavailable", "reason": f"VM run failed: {why}"}
        s = json.loads(summ.read_text(encoding="utf-8"))
    return {"label": "VM", "transport": "socketcan vcan0 inside a QEMU TCG guest (Python there is ~15-20x slower), one process per node",
            "vm_boot_s": res.boot_s, "vm_command_s": res.command_s, "exit_status": res.rc, **_hil_figures(s)}


def _rate_scenario(scenario_name: str, inner_hz: int, tmp: Path) -> Path:
    """The scenario file with [rates] inner_hz replaced (a temp copy)."""
    from sim.scenario import SCENARIO_DIR, load_scenario

    sc = load_scenario(scenario_name)
    src = Path(sc.source) if Path(sc.source).is_file() else SCENARIO_DIR / sc.source
    text = src.read_text(encoding="utf-8")
    if "[rates]" in text:
        raise ConfigError("scenario", scenario_name, "a scenario without its own [rates] table (bench rewrites it)")
    rt = sc.rates
    path = tmp / f"{sc.name}-{inner_hz}hz.toml"
    path.write_text(
        text + f"\n[rates]\ninner_hz = {inner_hz}\nouter_hz = {rt.outer_hz}\nplant_substeps = {rt.plant_substeps}\n",
        encoding="utf-8",
    )
    load_scenario(path)  # validate
    return path


def bench_realtime(cfg: BenchConfig) -> list[dict[str, Any]]:
    """One realtime run per (rate, scheduling), plain first: before and after on the same
    machine in the same minute, as close to a fair comparison as a shared machine allows."""
    from hil.runner import HilRunConfig, run_hil
    from hil.timing import RealtimePolicy
    from sim.scenario import load_scenario

    base_hz = load_scenario(cfg.scenario).rates.inner_hz
    rows = []
    with tempfile.TemporaryDirectory(prefix="ddmr-bench-rt-") as tmp:
        for mult in cfg.realtime_multipliers:
            hz = base_hz * mult
            path = _rate_scenario(cfg.scenario, hz, Path(tmp))
            for sched in cfg.realtime_schedulings:
                policy = RealtimePolicy.plain() if sched == "plain" else RealtimePolicy()
                r = run_hil(HilRunConfig(scenario=path, bus="virtual", mode="realtime", realtime=policy,
                                         duration_s=cfg.realtime_duration_s, inprocess_reference=False))
                row = {"multiplier": mult, "inner_hz": hz, "period_us": 1e6 / hz, "scheduling": sched,
                       **_hil_figures(r.summary)}
                rt = row.get("realtime") or {}
                row["rt_priority_granted"] = rt.get("rt_priority_granted")
                row["sched"] = rt.get("sched")
                rows.append(row)
    return rows


def bench_busload(inner_rates_hz: list[int], outer_hz: int) -> dict[str, Any]:
    from protocol.busload import busload_table

    out: dict[str, Any] = {"rows": []}
    for hz in inner_rates_hz:
        for row in busload_table(inner_hz=float(hz), outer_hz=outer_hz):
            out["rows"].append({
                "inner_hz": hz, "bitrate_bps": row.bitrate_bps,
                "frames_per_s": row.load.frames_per_s,
                "load_nominal_pct": 100.0 * row.load.nominal_fraction,
                "load_worst_pct": 100.0 * row.load.worst_fraction,
                "frame_time_worst_us": row.frame_time_worst_us,
                "max_inner_hz": row.max_inner_hz,
                "max_inner_hz_multiple_of_outer": row.max_inner_hz_multiple,
            })
    return out


def bench_batch(cfg: BenchConfig) -> dict[str, Any]:
    """Each batch size on each engine installed (numpy always, numba with the extra `fast`);
    `rows` are the engine run_batch's engine="auto" picks. The numba kernel's compile time
    is measured in a fresh process with an empty cache, and its load from that cache in a
    second one (not in --quick); `numba_first_call_s` is what this process paid."""
    import numpy as np

    from sim.batch import LoadCases, numba_available, resolve_engine, run_batch
    from sim.closed_loop import simulate
    from sim.controllers import EsoSmcController
    from sim.scenario import load_scenario

    sc = load_scenario(cfg.scenario)
    dur_scalar = max(d for _, d in cfg.batch_runs)
    res = simulate(sc, EsoSmcController(sc), duration_s=dur_scalar)
    scalar = res.t_s.size / res.wall_time_s
    engines = ("numpy", "numba") if numba_available() else ("numpy",)
    out: dict[str, Any] = {"scalar_robot_steps_per_s": scalar, "scalar_duration_s": dur_scalar,
                           "controller": "eso-smc", "engine_auto": resolve_engine("auto"),
                           "engines_installed": list(engines)}
    if "numba" in engines:
        from sim.batch_numba import warm_up

        out["numba_first_call_s"] = warm_up()
        if not cfg.quick:
            out.update(numba_compile_times())
    by_engine: dict[str, list[dict[str, Any]]] = {}
    for engine in engines:
        rows = []
        rng = np.random.default_rng(0)  # the same cases on every engine
        for n, dur in cfg.batch_runs:
            cases = LoadCases(d_m=rng.uniform(0.0, 0.15, n), alpha_rad=rng.uniform(-math.pi / 2, math.pi / 2, n),
                              ml_kg=rng.uniform(0.0, 5.0, n))
            walls = []
            for _ in range(cfg.batch_repeats):
                br = run_batch(sc, cases, controller="eso-smc", duration_s=dur, engine=engine)
                walls.append(br.wall_time_s)
            wall = min(walls)
            rate = br.robot_steps / wall
            rows.append({"n": n, "duration_s": dur, "ticks": br.n_ticks, "wall_s": wall, "walls_s": walls,
                         "robot_steps_per_s": rate, "us_per_tick": 1e6 * wall / br.n_ticks,
                         "speedup_vs_scalar": rate / scalar, "engine": engine})
        by_engine[engine] = rows
    out["rows"] = by_engine[out["engine_auto"]]
    out["engines"] = by_engine
    return out


def numba_compile_times() -> dict[str, float]:
    """sim.batch_numba's kernel compiled in a fresh process into an empty cache directory,
    then loaded from it by a second process (seconds of warm_up, imports excluded)."""
    import json
    import subprocess

    code = "from sim.batch_numba import warm_up; print(warm_up())"
    root = str(Path(__file__).resolve().parents[1])
    with tempfile.TemporaryDirectory() as tmp:
        env = {**os.environ, "NUMBA_CACHE_DIR": tmp, "PYTHONPATH": root + os.pathsep + os.environ.get("PYTHONPATH", "")}
        times = []
        for _ in range(2):
            done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                                  timeout=600, check=True)
            times.append(float(json.loads(done.stdout.strip().splitlines()[-1])))
    return {"numba_compile_s": times[0], "numba_cache_load_s": times[1]}


def batch_chunk(scenario: str, n: int, seed: int, duration_s: float) -> int:
    """One Dask task of the scaling figure: n random load cases through sim.batch; robot-steps."""
    import numpy as np

    from sim.batch import LoadCases, run_batch
    from sim.scenario import load_scenario

    rng = np.random.default_rng(seed)
    cases = LoadCases(d_m=rng.uniform(0.0, 0.15, n), alpha_rad=rng.uniform(-math.pi / 2, math.pi / 2, n),
                      ml_kg=rng.uniform(0.0, 5.0, n))
    return run_batch(load_scenario(scenario), cases, controller="eso-smc", duration_s=duration_s).robot_steps


def bench_dask(cfg: BenchConfig) -> dict[str, Any]:
    """The same chunked batch workload on a LocalCluster of 1 and of 2 worker processes
    (studies.executor, the engine of `ddmr montecarlo`); wall time of the map only,
    after a warm-up task per worker (imports), so cluster start-up is not counted. Both
    clusters stay up and the timed maps alternate, 1 worker then 2, dask_rounds times: on a
    shared machine the other tenants' load drifts within seconds (single maps gave 1.5x to
    2.4x here), and alternating exposes both counts to the same drift; each count's fastest
    map is its figure (as timeit takes the minimum), every map's wall time is kept."""
    from contextlib import ExitStack

    from sim.batch import resolve_engine
    from studies.executor import Executor

    chunks, n, dur = cfg.dask_chunks
    engine = resolve_engine("auto")
    if engine == "numba":  # compile once here (numba's cache); the workers then load it
        from sim.batch_numba import warm_up

        warm_up()
    walls: dict[int, list[float]] = {1: [], 2: []}
    steps = 0
    with ExitStack() as stack:
        exs = {w: stack.enter_context(Executor("local", w)) for w in (1, 2)}
        for w, ex in exs.items():
            if engine == "numba":
                ex.run_on_workers(warm_up)  # on every worker, not wherever the warm-up tasks land
            ex.map(batch_chunk, [(cfg.scenario, 10, 99, 0.005)] * w)
        for _ in range(cfg.dask_rounds):
            for w, ex in exs.items():
                t0 = time.perf_counter()
                steps = sum(ex.map(batch_chunk, [(cfg.scenario, n, i, dur) for i in range(chunks)]))
                walls[w].append(time.perf_counter() - t0)
    rows: list[dict[str, Any]] = [
        {"workers": w, "chunks": chunks, "cases_per_chunk": n, "duration_s": dur, "rounds": cfg.dask_rounds,
         "walls_s": walls[w], "wall_s": min(walls[w]), "robot_steps_per_s": steps / min(walls[w])} for w in (1, 2)]
    speedup = float(rows[1]["robot_steps_per_s"]) / float(rows[0]["robot_steps_per_s"])
    return {"rows": rows, "speedup_2_over_1": speedup,
            "cpu_cores": os.cpu_count(), "engine": engine}


# --- the whole bench ------------------------------------------------------------------


def run_bench(cfg: BenchConfig, *, progress: ProgressFn | None = None) -> BenchReport:
    cfg.validate()
    rep = BenchReport()
    f = rep.figures

    def run(name: str, fn: Callable[[], Any], frac: float) -> Any:
        if progress is not None:
            progress(name, frac)
        try:
            val = fn()
        except (ImportError, AttributeError) as exc:  # a piece not landed (or renamed) yet
            rep.missing[name] = f"not available: {exc}"
            return None
        except Exception as exc:  # measured nothing: say why, keep the other sections
            rep.missing[name] = f"failed: {type(exc).__name__}: {exc}"
            return None
        rep.sections[name] = val
        return val

    f["machine"] = machine_info()
    f["quick"] = cfg.quick
    steps = run("steps", lambda: bench_steps(cfg), 0.0)
    if steps is not None:
        for k in ("inner_step_us", "outer_step_us", "float_inner_step_us", "float_outer_step_us",
                  "inner_fixed_over_float", "outer_fixed_over_float"):
            f[k] = steps[k]
    codec = run("codec", lambda: bench_codec(cfg), 0.15)
    if codec is not None:
        for k in ("encode_us", "decode_us", "cantools_encode_us", "cantools_decode_us",
                  "cantools_over_fast_encode", "cantools_over_fast_decode"):
            f[k] = codec[k]
    lv = run("lockstep_virtual", lambda: bench_lockstep_virtual(cfg), 0.25)
    if lv is not None:
        f["lockstep_cycles_per_s_virtual"] = lv["cycles_per_s"]
    lc = run("lockstep_vcan", lambda: bench_lockstep_vcan(cfg), 0.35)
    if lc is not None:
        f["lockstep_vcan_label"] = lc["label"]
        f["lockstep_cycles_per_s_vcan"] = lc.get("cycles_per_s")
        if lc.get("cycles_per_s") is None:
            rep.missing["lockstep_cycles_per_s_vcan"] = lc.get("reason", "no figure")
    rt = run("realtime", lambda: bench_realtime(cfg), 0.45)
    if rt is not None:
        for row in rt:
            tag = f"{row['multiplier']}x_{row['scheduling']}"
            for k in ("loop_period_p50_us", "loop_period_p99_us", "loop_period_max_us", "period_error_p99_us",
                      "deadline_misses", "deadline_miss_pct"):
                f[f"realtime_{tag}_{k}"] = row.get(k)
            if row["scheduling"] == "tuned":
                f["realtime_rt_priority_granted"] = row.get("rt_priority_granted")
                f["realtime_sched"] = row.get("sched")
    inner_hz, outer_hz = 1000, 100
    try:
        from sim.scenario import load_scenario

        rates = load_scenario(cfg.scenario).rates
        inner_hz, outer_hz = rates.inner_hz, rates.outer_hz
    except Exception as exc:
        rep.missing["scenario_rates"] = f"failed: {exc}; bus load at 1000/100 Hz"
    bl = run("busload", lambda: bench_busload([inner_hz * m for m in cfg.realtime_multipliers], outer_hz), 0.8)
    if bl is not None:
        for row in bl["rows"]:
            if row["inner_hz"] != inner_hz:
                continue
            br_tag = {1_000_000: "1mbit", 500_000: "500kbit"}.get(row["bitrate_bps"])
            if br_tag is not None:
                f[f"bus_load_{br_tag}_pct"] = row["load_worst_pct"]
                f[f"max_inner_rate_hz_{br_tag}"] = row["max_inner_hz"]
        f["bus_load_inner_hz"] = inner_hz
    bb = run("batch", lambda: bench_batch(cfg), 0.85)
    if bb is not None:
        f["scalar_sim_robot_steps_per_s"] = bb["scalar_robot_steps_per_s"]
        for row in bb["rows"]:
            f[f"batch_robot_steps_per_s_n{row['n']}"] = row["robot_steps_per_s"]
        f["batch_engine"] = bb["engine_auto"]
        for engine, rows in bb["engines"].items():
            for row in rows:
                f[f"batch_{engine}_robot_steps_per_s_n{row['n']}"] = row["robot_steps_per_s"]
        for key in ("numba_first_call_s", "numba_compile_s", "numba_cache_load_s"):
            if key in bb:
                f[f"batch_{key}"] = bb[key]
    bd = run("dask", lambda: bench_dask(cfg), 0.92)
    if bd is not None:
        for row in bd["rows"]:
            f[f"dask_{row['workers']}_workers_robot_steps_per_s"] = row["robot_steps_per_s"]
        f["dask_2_over_1_workers_speedup"] = bd["speedup_2_over_1"]
    for k in REQUIRED_KEYS:
        if f.get(k) is None and k not in rep.missing:
            rep.missing[k] = "its section produced no figure (see the section's entry in missing)"
    try:  # the load the figures ran under, not only the load they started under
        f["machine"]["load_average_end_1_5_15"] = [round(x, 2) for x in os.getloadavg()]
    except OSError:
        f["machine"]["load_average_end_1_5_15"] = None
    if progress is not None:
        progress("done", 1.0)
    return rep


# --- markdown -------------------------------------------------------------------------


def _fmt(v: Any, spec: str = ".2f") -> str:
    if v is None:
        return "n/a"
    if isinstance(v, float) and not math.isfinite(v):
        return "n/a"
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        return format(v, spec)
    return str(v)


def markdown(rep: BenchReport) -> str:
    f = rep.figures
    s = rep.sections
    m = f.get("machine", {})
    L: list[str] = []
    L.append(f"Measured {m.get('date_utc')} UTC. Machine: {m.get('cpu_model')}, {m.get('cpu_cores')} cores "
             f"(load average {m.get('load_average_1_5_15')} at start, {m.get('load_average_end_1_5_15')} at the end; "
             f"shared with other jobs), {m.get('platform')}; Python {m.get('python')}, "
             f"numpy {m.get('numpy')}, python-can {m.get('python_can')}, cantools {m.get('cantools')}."
             + (" **--quick run** (short runs, few repeats)." if f.get("quick") else ""))
    L.append("")
    if "steps" in s:
        st = s["steps"]
        L += ["### Controller step (medians of per-call times over "
              f"{st['repeats']} replays of {st['ticks']} ticks of {st['scenario']}, timer overhead "
              f"{st['timer_overhead_ns']:.0f} ns subtracted)", "",
              "| controller | inner tick [us] | outer tick [us] |", "|---|---|---|",
              f"| firmware model (integer, firmware_model.FmController) | {_fmt(st['inner_step_us'])} | {_fmt(st['outer_step_us'])} |",
              f"| float reference (sim EsoSmcController) | {_fmt(st['float_inner_step_us'])} | {_fmt(st['float_outer_step_us'])} |",
              f"| ratio fixed / float | {_fmt(st['inner_fixed_over_float'])} | {_fmt(st['outer_fixed_over_float'])} |", ""]
    if "codec" in s:
        c = s["codec"]
        L += ["### Protocol codec (per frame, median of loop means)", "",
              "| operation | fast codec [us] | cantools [us] | cantools / fast |", "|---|---|---|---|",
              f"| encode WheelVoltageCmd | {_fmt(c['encode_us'], '.3f')} | {_fmt(c['cantools_encode_us'], '.3f')} | {_fmt(c['cantools_over_fast_encode'], '.1f')} |",
              f"| decode EncoderFeedback | {_fmt(c['decode_us'], '.3f')} | {_fmt(c['cantools_decode_us'], '.3f')} | {_fmt(c['cantools_over_fast_decode'], '.1f')} |",
              "", f"({c['note']}.)", ""]
    L += ["### HIL lockstep throughput (controller: firmware model)", "",
          "| transport | label | control cycles/s | steps |", "|---|---|---|---|"]
    if "lockstep_virtual" in s:
        lv = s["lockstep_virtual"]
        L.append(f"| {lv['transport']} | in-process | {_fmt(lv['cycles_per_s'], '.0f')} | {lv['steps']} |")
    else:
        L.append(f"| virtual | missing | n/a ({rep.missing.get('lockstep_virtual')}) | |")
    if "lockstep_vcan" in s:
        lc = s["lockstep_vcan"]
        if lc.get("cycles_per_s") is not None:
            label = lc["label"]
            if lc.get("exit_status"):  # completed, but `ddmr hil run` there reported a failed check
                errs = ", ".join(f"{k} {lc[k]}" for k in ("timeouts", "crc_errors", "counter_errors", "safe_stops",
                                                          "watchdog_trips") if lc.get(k))
                label += f" (run's check failed, exit {lc['exit_status']}: {errs or 'see its summary'})"
            L.append(f"| {lc['transport']} | {label} | {_fmt(lc['cycles_per_s'], '.0f')} | {lc['steps']} |")
        else:
            L.append(f"| socketcan vcan0 | {lc['label']} | n/a: {lc.get('reason')} | |")
    else:
        L.append(f"| socketcan vcan0 | missing | n/a ({rep.missing.get('lockstep_vcan')}) | |")
    L.append("")
    if "realtime" in s:
        dur = s["realtime"][0].get("steps", 0) / max(s["realtime"][0]["inner_hz"], 1)
        L += [f"### HIL realtime loop (virtual bus, {dur:g} s per row; period measured at the controller, deadline at the drive)", "",
              "plain: no tuning (before); tuned: hil.timing.RealtimePolicy (after). Period error = |interval - T|.", "",
              "| inner rate | scheduling | OS granted | period p50 / p99 / max [us] | period error p99 [us] | deadline misses | controller misses | plant overruns | steps | complete |",
              "|---|---|---|---|---|---|---|---|---|---|"]
        for row in s["realtime"]:
            miss = row.get("deadline_misses")
            pct = row.get("deadline_miss_pct")
            L.append(f"| {row['inner_hz']} Hz | {row['scheduling']} | {row.get('sched')} | {_fmt(row['loop_period_p50_us'], '.0f')} / "
                     f"{_fmt(row['loop_period_p99_us'], '.0f')} / {_fmt(row['loop_period_max_us'], '.0f')} "
                     f"| {_fmt(row.get('period_error_p99_us'), '.0f')} "
                     f"| {miss} ({_fmt(pct, '.2f')} %) | {row.get('controller_deadline_misses')} | {row.get('plant_overruns')} "
                     f"| {row.get('steps')} | {row.get('complete')} |")
        L.append("")
    if "busload" in s:
        L += ["### Bus load (command + feedback at the inner rate, the five 10 Hz frames: status, diagnostics, heartbeat, two session frames; 8-byte standard frames)", "",
              "| inner rate | bit rate | frames/s | load nominal | load worst-case stuffing | highest inner rate (100 % worst case) | same, multiple of outer |",
              "|---|---|---|---|---|---|---|"]
        for row in s["busload"]["rows"]:
            L.append(f"| {row['inner_hz']} Hz | {row['bitrate_bps'] // 1000} kbit/s | {row['frames_per_s']:.0f} "
                     f"| {row['load_nominal_pct']:.1f} % | {row['load_worst_pct']:.1f} % | {row['max_inner_hz']} Hz "
                     f"| {row['max_inner_hz_multiple_of_outer']} Hz |")
        L.append("")
    if "batch" in s:
        b = s["batch"]
        L += [f"### Batch float simulator (sim.batch, {b['controller']}) vs scalar (sim.closed_loop.simulate)", "",
              f"Scalar simulator: {b['scalar_robot_steps_per_s']:,.0f} robot-steps/s ({b['scalar_duration_s']:g} s run). "
              f"Engines installed: {', '.join(b['engines_installed'])}; engine=\"auto\" runs {b['engine_auto']}.", ""]
        if "numba_first_call_s" in b:
            comp = (f" Kernel compile in a fresh process, empty cache: {b['numba_compile_s']:.1f} s; load from "
                    f"that cache: {b['numba_cache_load_s']:.2f} s." if "numba_compile_s" in b else "")
            L += [f"numba kernel, first call of this process (compile or cache load): {b['numba_first_call_s']:.2f} s.{comp}", ""]
        reps = len(next(iter(b["engines"].values()))[0].get("walls_s", [0]))
        L += [f"Each row: the fastest of {reps} run(s) (every run's wall time is in the JSON, `walls_s`).", "",
              "| engine | N cases | simulated s | ticks | wall [s] | us per tick (all N) | robot-steps/s | vs scalar |",
              "|---|---|---|---|---|---|---|---|"]
        for engine, rows in b["engines"].items():
            for row in rows:
                L.append(f"| {engine} | {row['n']:,} | {row['duration_s']:g} | {row['ticks']} | {row['wall_s']:.2f} "
                         f"| {row['us_per_tick']:,.0f} | {row['robot_steps_per_s']:,.0f} | {row['speedup_vs_scalar']:.2f}x |")
        L.append("")
    if "dask" in s:
        d = s["dask"]
        L += ["### Batch simulator on Dask (studies.executor, LocalCluster)", "",
              f"{d['rows'][0]['chunks']} chunks of {d['rows'][0]['cases_per_chunk']:,} cases x "
              f"{d['rows'][0]['duration_s']:g} s (batch engine {d['engine']}), on {d['cpu_cores']} cores, "
              f"{d['rows'][0]['rounds']} timed maps per worker count alternating 1 and 2 workers, the fastest "
              f"counted; 2 workers over 1: {d['speedup_2_over_1']:.2f}x.", "",
              "| workers | wall, fastest [s] | every map's wall [s] | robot-steps/s |", "|---|---|---|---|"]
        for row in d["rows"]:
            L.append(f"| {row['workers']} | {row['wall_s']:.2f} | {', '.join(f'{x:.2f}' for x in row['walls_s'])} "
                     f"| {row['robot_steps_per_s']:,.0f} |")
        L.append("")
    if rep.missing:
        L += ["### Missing", ""] + [f"- {k}: {v}" for k, v in rep.missing.items()] + [""]
    return "\n".join(L)
