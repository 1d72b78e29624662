"""Step cost of the firmware model in CPython: `python -m cli.twin_bench [--steps N]`.

Prints microseconds per inner step (ticks without the kinematic controller) and per outer
step (ticks with it), median / mean / p99, for a synthetic drive (wheels accelerating,
turning, counts wrapping) against a moving reference. Standard library only; no asserts.
Drive B alternates 400-count steps so the velocity errors are large (fal power branches).
"""

from __future__ import annotations

import statistics
import time

from firmware_model.config import PAPER_PARAMS, quantize_config
from firmware_model.controller import FmController


def _track(n: int, jerky: bool) -> list[tuple[int, int]]:
    out = []
    pr = (1 << 24) - 3000
    pl = 5
    for k in range(n):
        if jerky:  # alternating big count steps: every velocity error is outside delta
            pr += 400 if k % 2 else 0
            pl += 0 if k % 2 else 400
        else:
            pr += 30 + (k % 17)
            pl += 25 + (k % 11)
        out.append((pr & 0xFFFFFF, pl & 0xFFFFFF))
    return out


def measure(n_steps: int, *, jerky: bool) -> tuple[list[float], list[float]]:
    """(inner-only tick times, outer tick times) in microseconds."""
    fm = FmController(quantize_config(PAPER_PARAMS))
    track = _track(n_steps, jerky)
    fm.reset(x0_q20=3 << 20, y0_q20=838861, th0_frac48=0, th0_turns=0, enc_r0=track[0][0], enc_l0=track[0][1])
    inner: list[float] = []
    outer: list[float] = []
    clock = time.perf_counter_ns
    for k, (r, l) in enumerate(track):
        due = fm.outer_due()
        if due:
            fm.set_reference((3 << 20) + 400 * k, 1 << 20, (k * 26000) & 0xFFFFFFFF, 6710886, 10066330)
        t0 = clock()
        fm.step(r, l)
        dt = (clock() - t0) / 1000.0
        if k >= 100:  # skip start-up ticks
            (outer if due else inner).append(dt)
    return inner, outer


def table_row(label: str, xs: list[float]) -> str:
    xs_sorted = sorted(xs)
    p99 = xs_sorted[int(0.99 * (len(xs_sorted) - 1))]
    return f"| {label} | {len(xs)} | {statistics.median(xs):.1f} | {statistics.fmean(xs):.1f} | {p99:.1f} |"
