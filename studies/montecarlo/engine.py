"""The Monte Carlo run: samples -> chunks -> sim.batch on an Executor -> per-sample figures.

`run_chunk` is a pure function of (spec, a slice of the samples, controllers): it groups
the slice's lanes by trajectory choice, runs each group as one sim.batch call per
controller and scatters the figures back in sample order. A lane's arithmetic does not
depend on which other lanes share its batch (every operation is elementwise), so the
figures are the same bit for bit whatever the chunk size, the number of workers or the
scheduler; `run_montecarlo` checks that on a subset by re-running it in this process as
one chunk (`identical_to_serial`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from common.errors import ConfigError
from sim.batch import resolve_engine, run_batch
from sim.controllers import CONTROLLER_NAMES
from studies.executor import Executor
from studies.montecarlo.cases import batch_inputs, group_scenario, groups
from studies.montecarlo.sampling import Samples, draw
from studies.montecarlo.spec import MAX_SAMPLES, UncertaintySpec

F64 = NDArray[np.float64]
ProgressFn = Callable[[float], None]

# per-sample figures taken from sim.batch.BatchResult (same names)
FIGURES: tuple[str, ...] = (
    "rms_position_error_m", "max_position_error_m", "settling_time_s", "max_abs_voltage_v",
    "time_saturated_s", "diverged", "diverged_at_s",
)
OPTIONAL_FIGURES: tuple[str, ...] = ("mean_abs_du_v",)  # when sim.batch provides them
MAX_CHUNK = 100_000


def auto_chunk(n: int, workers: int, engine: str = "numpy") -> int:
    """Samples per task when not given. numpy: two tasks per worker (load balance) but at
    least 100 (its per-tick cost is ~0.5 ms + ~1.6 us per case: small batches waste it) and
    at most 5000 (memory, progress). numba: no per-tick overhead, so eight tasks per worker
    (lanes that diverge early or run another trajectory make tasks unequal; more of them
    keep both workers busy to the end), at least 20."""
    per_worker, lo = (8, 20) if engine == "numba" else (2, 100)
    return max(1, min(n, max(lo, min(5000, -(-n // (per_worker * max(1, workers)))))))


def run_chunk(spec: UncertaintySpec, samples: Samples, controllers: tuple[str, ...],
              engine: str = "auto") -> dict[str, dict[str, np.ndarray]]:
    """Per-sample figures of one chunk: {controller: {figure: array of samples.n}}, on the
    sim.batch engine `engine`."""
    out: dict[str, dict[str, np.ndarray]] = {}
    n = samples.n
    steps = 0
    for ctl in controllers:
        figs: dict[str, np.ndarray] = {}
        for g, lanes in groups(spec, samples):
            sc = group_scenario(spec, g)
            vals = {k: v[lanes] for k, v in samples.values.items()}
            cases, params = batch_inputs(spec, sc, vals, lanes.size)
            res = run_batch(sc, cases, controller=ctl, params=params, engine=engine)
            steps += res.robot_steps
            for name in (*FIGURES, *OPTIONAL_FIGURES):
                arr = getattr(res, name, None)
                if arr is None:
                    continue
                if name not in figs:
                    figs[name] = np.zeros(n, dtype=np.asarray(arr).dtype)
                figs[name][lanes] = arr
        out[ctl] = figs
    out["_robot_steps"] = {"n": np.array([steps])}
    return out


@dataclass(frozen=True, kw_only=True)
class McResult:
    """Per-sample figures (arrays of N per controller) and everything needed to report them."""

    spec: UncertaintySpec
    samples: Samples
    controllers: tuple[str, ...]
    figures: dict[str, dict[str, np.ndarray]]
    chunk: int
    n_chunks: int
    executor: str
    n_workers: int
    wall_time_s: float
    robot_steps: int
    batch_engine: str = "numpy"  # the sim.batch engine every chunk ran on
    serial_checked: int = 0
    identical_to_serial: bool | None = None
    mismatched_figures: tuple[str, ...] = ()
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def n(self) -> int:
        return self.samples.n

    @property
    def robot_steps_per_s(self) -> float:
        return self.robot_steps / self.wall_time_s if self.wall_time_s > 0 else math.inf


def _merge(parts: list[dict[str, dict[str, np.ndarray]]], controllers: tuple[str, ...]) -> tuple[dict[str, dict[str, np.ndarray]], int]:
    figs = {c: {k: np.concatenate([p[c][k] for p in parts]) for k in parts[0][c]} for c in controllers}
    steps = int(sum(int(p["_robot_steps"]["n"][0]) for p in parts))
    return figs, steps


def check_run_args(n: int, chunk: int, controllers: tuple[str, ...]) -> None:
    if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= MAX_SAMPLES:
        raise ConfigError("--samples", n, f"an integer in [1, {MAX_SAMPLES}]")
    if isinstance(chunk, bool) or not isinstance(chunk, int) or not 1 <= chunk <= MAX_CHUNK:
        raise ConfigError("--chunk", chunk, f"an integer in [1, {MAX_CHUNK}] (samples per task)")
    if not controllers or any(c not in CONTROLLER_NAMES for c in controllers):
        raise ConfigError("--controller", ",".join(controllers), f"one of {', '.join(CONTROLLER_NAMES)} or both")


def run_montecarlo(
    spec: UncertaintySpec,
    *,
    n: int | None = None,
    controllers: tuple[str, ...] = CONTROLLER_NAMES,
    executor: Executor,
    chunk: int | None = None,
    serial_check: int = 0,
    progress: ProgressFn | None = None,
    engine: str = "auto",
) -> McResult:
    """Draw n samples (default: the spec's), run them in chunks on `executor` (entered),
    then re-run `serial_check` of them (a seeded random subset; all if >= n) here as one
    chunk and compare bit for bit. `engine` (sim.batch's; auto: numba when installed) is
    resolved here, so every chunk and the serial check run the same one."""
    engine = resolve_engine(engine)
    n = spec.samples if n is None else n
    chunk = auto_chunk(n, executor.workers, engine) if chunk is None else chunk
    check_run_args(n, chunk, controllers)
    samples = draw(spec, n)
    bounds = [(lo, min(lo + chunk, n)) for lo in range(0, n, chunk)]
    if engine == "numba":
        # compile here first (writes numba's cache), then every worker loads it, outside the timing
        from sim.batch_numba import warm_up

        warm_up()
        executor.run_on_workers(warm_up)
    t0 = time.perf_counter()
    parts = executor.map(
        run_chunk, [(spec, samples.slice(lo, hi), controllers, engine) for lo, hi in bounds],
        weights=[hi - lo for lo, hi in bounds], progress=progress,
    )
    wall = time.perf_counter() - t0
    figs, steps = _merge(parts, controllers)
    checked, same = 0, None
    bad: tuple[str, ...] = ()
    if serial_check > 0:
        if serial_check >= n:
            idx = np.arange(n)
        else:
            idx = np.sort(np.random.default_rng(spec.seed + 1).choice(n, size=serial_check, replace=False))
        sub = Samples(n=idx.size, values={k: v[idx] for k, v in samples.values.items()})
        ref = run_chunk(spec, sub, controllers, engine)
        mism = []
        for c in controllers:
            for k, arr in figs[c].items():
                if not np.array_equal(arr[idx], ref[c][k], equal_nan=arr.dtype.kind == "f"):
                    mism.append(f"{c}.{k}")
        checked, same, bad = int(idx.size), not mism, tuple(mism)
    if progress is not None:
        progress(1.0)
    return McResult(
        spec=spec, samples=samples, controllers=controllers, figures=figs, chunk=chunk,
        n_chunks=len(bounds), executor=executor.label, n_workers=executor.workers, wall_time_s=wall,
        robot_steps=steps, serial_checked=checked, identical_to_serial=same, mismatched_figures=bad,
        batch_engine=engine,
    )


def replay_sample(doc: dict[str, Any], source: str, controller: str) -> dict[str, Any]:
    """Run one sample's scenario document through the scalar simulator (what `ddmr sim`
    does with its file) and return its sim.metrics figures."""
    from common.errors import SimulationDiverged
    from sim.closed_loop import simulate
    from sim.controllers import make_controller
    from sim.metrics import compute_metrics
    from sim.scenario import parse_scenario

    sc = parse_scenario(doc, source)
    try:
        m = compute_metrics(simulate(sc, make_controller(controller, sc)))
    except SimulationDiverged as exc:
        return {"diverged": True, "diverged_at_s": exc.t_s}
    return {"diverged": False, "rms_position_error_m": m.rms_position_error_m,
            "max_abs_voltage_v": m.max_abs_voltage_v, "time_saturated_s": m.time_saturated_s}
