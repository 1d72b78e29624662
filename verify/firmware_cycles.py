"""`ddmr firmware cycles`: estimated Cortex-M4 cycles of every tick of whole runs.

`ddmr firmware report` prices the first 300 ticks of paper-a; the worst tick of a robot
can come later (a push, a blocked wheel, a ramp). Here each shipped scenario's whole run
of the firmware model is recorded as an integer trace, compiled into a replay image of
its own (BUILD/cycles-<scenario>-<preset>), replayed in QEMU, checked bit-exact, and every
tick priced from the same QEMU run's translation-block log (firmware.m4bench.replay_costs_blocks, the
same cycle model as the report, equal to its per-instruction figures tick for tick).
Ticks 0 and 1 (the start) are left out, as in the report.
"""

from __future__ import annotations

import concurrent.futures
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from firmware import cbuild, cgen, m4bench
from verify.firmware_report import FirmwareError, _write_if_changed

PRESETS = ("default", "paper")  # a scenario's own gains, and Table 1's (`[gains] preset = "paper"`)


@dataclass(frozen=True, kw_only=True)
class ScenarioCycles:
    """One scenario's whole run: the worst and mean inner and outer tick, where they are,
    and where the worst inner tick's cycles go (per function; inlined callees count as
    their caller)."""

    scenario: str
    preset: str
    ticks: int
    bit_exact: bool
    inner_worst_cycles: int
    inner_worst_tick: int
    inner_mean_cycles: float
    outer_worst_cycles: int
    outer_worst_tick: int
    outer_mean_cycles: float
    inner_worst_by_function: dict[str, int]
    inner_mean_by_function: dict[str, float]


def scenario_cycles(name: str, preset: str, build_dir: Path | None = None) -> ScenarioCycles:
    from firmware.c_controller import record_closed_loop
    from sim.scenario import load_scenario
    from verify.results import preset_file

    sc = load_scenario(name)
    root = cbuild.artefacts(build_dir).build_dir / f"cycles-{name}-{preset}"
    with tempfile.TemporaryDirectory(prefix="ddmr-cycles-") as tmp:
        src = name if preset == "default" else str(preset_file(name, preset, Path(tmp)))
        tr = record_closed_loop(src, sc.duration_s)
    _write_if_changed(root / "m4" / "trace_replay.c", cgen.render_trace_c(tr))
    elf = root / "m4" / "fm_m4_replay.elf"
    try:
        cbuild.build((str(elf),), build_dir=root)
        rc, text, costs = m4bench.replay_costs_blocks(elf)  # one QEMU run: the verdict and the costs
    except (cbuild.FirmwareBuildError, m4bench.M4Error) as exc:
        raise FirmwareError(str(exc)) from exc
    inner, outer = m4bench.split_ticks(costs, sc.rates.inner_hz // sc.rates.outer_hz)
    wi = max(inner, key=lambda c: c.cycles)
    wo = max(outer, key=lambda c: c.cycles)
    return ScenarioCycles(
        scenario=name, preset=preset, ticks=len(costs),
        bit_exact=rc == 0 and f"ticks {len(tr.enc)} mismatches 0" in text and len(costs) == len(tr.enc),
        inner_worst_cycles=wi.cycles, inner_worst_tick=wi.tick,
        inner_mean_cycles=round(sum(c.cycles for c in inner) / len(inner), 1),
        outer_worst_cycles=wo.cycles, outer_worst_tick=wo.tick,
        outer_mean_cycles=round(sum(c.cycles for c in outer) / len(outer), 1),
        inner_worst_by_function=dict(wi.by_function),
        inner_mean_by_function=m4bench.mean_by_function(inner),
    )


def _job(args: tuple[str, str, Path | None]) -> ScenarioCycles:
    return scenario_cycles(*args)


def all_cycles(scenarios: Sequence[str], presets: Sequence[str], *, build_dir: Path | None = None, jobs: int = 2,
               progress: Callable[[ScenarioCycles, int, int], None] | None = None) -> list[ScenarioCycles]:
    """Every (scenario, preset), `jobs` at a time (each is a model run, a build, a QEMU
    replay and its log's parse); in the order asked for."""
    work = [(s, p, build_dir) for s in scenarios for p in presets]
    out: dict[tuple[str, str], ScenarioCycles] = {}
    with concurrent.futures.ProcessPoolExecutor(max_workers=max(1, jobs)) as ex:
        futs = [ex.submit(_job, w) for w in work]
        for fut in concurrent.futures.as_completed(futs):
            r = fut.result()
            out[(r.scenario, r.preset)] = r
            if progress is not None:
                progress(r, len(out), len(work))
    return [out[(s, p)] for s, p, _ in work]


def summary(rows: Sequence[ScenarioCycles]) -> dict[str, Any]:
    """The worst inner and outer tick over all rows, where it is, and every row."""
    wi = max(rows, key=lambda r: r.inner_worst_cycles)
    wo = max(rows, key=lambda r: r.outer_worst_cycles)
    return {
        "inner_tick_cycles_worst": wi.inner_worst_cycles,
        "inner_tick_worst_at": {"scenario": wi.scenario, "preset": wi.preset, "tick": wi.inner_worst_tick},
        "outer_tick_cycles_worst": wo.outer_worst_cycles,
        "outer_tick_worst_at": {"scenario": wo.scenario, "preset": wo.preset, "tick": wo.outer_worst_tick},
        "all_bit_exact": all(r.bit_exact for r in rows),
        "runs": [asdict(r) for r in rows],
    }
