"""The fixed-point firmware model over Monte Carlo samples: headroom and overflow per sample.

A sample is its scenario document (studies.montecarlo.cases.sample_document); the firmware
model (firmware.fixed_controller, instrumented) runs it through sim.closed_loop.simulate and
reports, per signal of firmware_model.signals, the unused magnitude bits over the run
and the saturations (values that left their Q format), as `ddmr compare` does for one
scenario. A sample the quantizer rejects, or whose fixed-point loop diverges, is reported
as such rather than dropped. Pure function of its arguments, so it runs on Dask workers.
"""

from __future__ import annotations

from typing import Any, TypedDict

from common.errors import ConfigError, SimulationDiverged
from firmware.fixed_controller import FixedPointController
from firmware_model.signals import SIGNALS
from sim.closed_loop import simulate
from sim.scenario import parse_scenario


def fixed_point_sample(doc: dict[str, Any], source: str) -> dict[str, Any]:
    """{"headroom_bits": [...], "saturations": [...], "overflow_events": n} for one sample
    (headroom -1: a binary angle that wraps by design), or {"rejected": reason}."""
    sc = parse_scenario(doc, source)
    try:
        fx = FixedPointController(sc, instrumented=True)
    except ConfigError as exc:
        return {"rejected": str(exc)}
    try:
        simulate(sc, fx)
    except SimulationDiverged as exc:
        return {"rejected": f"fixed-point loop diverged: {exc}"}
    fm = fx.fm
    return {
        "headroom_bits": [fm.headroom_bits(i) for i in range(len(SIGNALS))],  # type: ignore[attr-defined]
        "saturations": [int(fm.diag.counts[i]) for i in range(len(SIGNALS))],
        "overflow_events": int(fm.diag.total),
    }


class SignalSummary(TypedDict):
    """One signal's row of the aggregate: typed, so the sort key's arithmetic is checked."""

    name: str
    min_headroom_bits: int | None  # least headroom over the samples; None: wraps by design
    worst_sample: int | None  # the sample that had it
    saturations: int  # summed over the samples


def aggregate(samples: list[int], results: list[dict[str, Any]], *, n_worst: int, n_random: int) -> dict[str, Any]:
    """Per signal: the least headroom over the samples (and which sample), total saturations."""
    ok = [(s, r) for s, r in zip(samples, results, strict=True) if "rejected" not in r]
    signals: list[SignalSummary] = []
    for i, sig in enumerate(SIGNALS):
        rows: list[tuple[int, int]] = [(int(r["headroom_bits"][i]), s) for s, r in ok
                                       if r["headroom_bits"][i] >= 0]
        hb, ws = min(rows) if rows else (None, None)
        signals.append(SignalSummary(name=sig[0], min_headroom_bits=hb, worst_sample=ws,
                                     saturations=sum(int(r["saturations"][i]) for _s, r in ok)))
    signals.sort(key=lambda x: (x["min_headroom_bits"] is None, x["min_headroom_bits"] or 0, -x["saturations"]))
    least = next((x for x in signals if x["min_headroom_bits"] is not None), None)
    return {
        "n_samples": len(samples), "n_worst": n_worst, "n_random": n_random, "samples": samples,
        "min_headroom_bits": least["min_headroom_bits"] if least else None,
        "min_headroom_signal": least["name"] if least else None,
        "overflow_events": sum(r["overflow_events"] for _s, r in ok),
        "samples_with_overflow": sum(1 for _s, r in ok if r["overflow_events"] > 0),
        "rejected": sum(1 for r in results if "rejected" in r),
        "rejections": [{"sample": s, "reason": r["rejected"]} for s, r in zip(samples, results, strict=True) if "rejected" in r],
        "signals": signals[:12],  # the tightest; the rest have more headroom
    }
