"""Accuracy of the fixed-point functions against double references, and the format table.

`python -m cli.twin_accuracy` prints both markdown tables; with `--write PATH` it
replaces the blocks between `<!-- formats:begin/end -->` and `<!-- accuracy:begin/end -->`
in PATH (docs/FIXED_POINT.md). Host-side (floats, math, random with a fixed seed).
Inputs: curated edges (0, +/-1 LSB, format limits, delta +/- 1 LSB, quadrant points)
plus uniform random samples over each function's whole input domain.
"""

from __future__ import annotations

import math
import random
import re
from collections.abc import Callable, Iterable

from firmware_model import qformats as qf
from firmware_model.config import make_scale
from firmware_model.qfal import q29_fal_q24
from firmware_model.qsqrt import isqrt_u64, q29_root4_q24
from firmware_model.qtrig import q30_cos, q30_sin
from firmware_model.signals import SIGNALS

N_RANDOM = 200_000
SEED = 20240531
I32_MAX = (1 << 31) - 1


def _max_err(f: Callable[[int], float], ref: Callable[[int], float], xs: Iterable[int]) -> tuple[float, float, int]:
    """(max |f - ref| in LSB, RMS in LSB, number of inputs)."""
    worst = 0.0
    sq = 0.0
    n = 0
    for x in xs:
        e = abs(f(x) - ref(x))
        worst = max(worst, e)
        sq += e * e
        n += 1
    return worst, math.sqrt(sq / n), n


def _fal_consts(delta: float) -> tuple[int, int, int]:
    d = math.floor(delta * 2**24 + 0.5)
    sc = make_scale("delta", (d / 2**24) ** -0.75 * 2**5, max_lsh=0)
    return d, sc.mant, sc.rsh


def accuracy_rows() -> list[tuple[str, str, str, str, float, float, int]]:
    """(function, input domain, output format, reference, max LSB, rms LSB, n)."""
    rng = random.Random(SEED)
    rows: list[tuple[str, str, str, str, float, float, int]] = []

    def r32(lo: int, hi: int) -> list[int]:
        return [rng.randint(lo, hi) for _ in range(N_RANDOM)]

    # isqrt_u64: exact integer square root
    xs = [0, 1, 2, 3, 4, (1 << 32) - 1, 1 << 32, (1 << 64) - 1, ((1 << 32) - 1) ** 2] + [
        rng.randint(0, (1 << 64) - 1) for _ in range(N_RANDOM // 4)
    ]
    w, r, n = _max_err(lambda x: float(isqrt_u64(x)), lambda x: float(math.isqrt(x)), xs)
    rows.append(("isqrt_u64", "[0, 2^64)", "uint32", "math.isqrt (exact)", w, r, n))
    # q29_root4_q24
    xs = [0, 1, 2, 15, 16, 17, 1 << 24, I32_MAX] + r32(0, I32_MAX) + [rng.randint(0, 1 << 20) for _ in range(N_RANDOM // 4)]
    w, r, n = _max_err(lambda m: float(q29_root4_q24(m)), lambda m: (m / 2**24) ** 0.25 * 2**29, xs)
    rows.append(("q29_root4_q24 (m^0.25)", "Q7.24 [0, 128)", "Q2.29", "double pow", w, r, n))
    # fal for both deltas of Table 1
    for name, delta in (("ESO", 0.01), ("SMC", 0.05)):
        d, mant, rsh = _fal_consts(delta)
        dl = d / 2**24

        def ref(e: int, dl: float = dl) -> float:
            x = e / 2**24
            if abs(x) <= dl:
                return x * dl**-0.75 * 2**29
            return math.copysign(abs(x) ** 0.25, x) * 2**29

        edges = [0, 1, -1, d, -d, d + 1, -d - 1, d - 1, I32_MAX, -I32_MAX, -(1 << 31)]
        lin = [rng.randint(-d, d) for _ in range(N_RANDOM // 2)]
        xs = edges + lin + r32(-(1 << 31), I32_MAX)
        def fx(e: int, d: int = d, mant: int = mant, rsh: int = rsh) -> float:
            return float(q29_fal_q24(e, d, mant, rsh))

        w, r, n = _max_err(fx, ref, xs)
        rows.append((f"q29_fal_q24, delta = {delta} ({name})", "Q7.24 whole int32", "Q2.29", "double fal", w, r, n))
        jump = max(
            abs((q29_fal_q24(s * (d + 1), d, mant, rsh) - q29_fal_q24(s * d, d, mant, rsh)) - (ref(s * (d + 1)) - ref(s * d)))
            for s in (1, -1)
        )
        rows.append((f"fal jump at abs(e) = delta = {delta}", "delta, delta + 1 LSB", "Q2.29", "double slope", jump, jump, 2))
    # sin / cos over the whole circle
    angles = list(range(0, 1 << 32, 99991)) + [k << 28 for k in range(16)] + [
        (k << 20) + dd for k in range(0, 4096, 64) for dd in (-(1 << 19), -1, 0, 1, (1 << 19) - 1)
    ]
    angles += [rng.randint(0, (1 << 32) - 1) for _ in range(N_RANDOM // 2)]
    to_rad = 2.0 * math.pi / 2**32
    w, r, n = _max_err(lambda a: float(q30_sin(a)), lambda a: math.sin((a & 0xFFFFFFFF) * to_rad) * 2**30, angles)
    rows.append(("q30_sin", "BAM32 full turn", "Q1.30", "math.sin", w, r, n))
    w, r, n = _max_err(lambda a: float(q30_cos(a)), lambda a: math.cos((a & 0xFFFFFFFF) * to_rad) * 2**30, angles)
    rows.append(("q30_cos", "BAM32 full turn", "Q1.30", "math.cos", w, r, n))
    m90 = max(abs(q30_sin(-(1 << 30)) + 2**30), abs(q30_cos(-(1 << 30))), abs(q30_cos(3 << 30)))
    rows.append(("sin/cos at -90 deg", "-2^30 and 3 2^30", "Q1.30", "exact (-1, 0)", float(m90), float(m90), 3))
    return rows


def accuracy_table() -> str:
    lines = [
        "| function | input domain | output | reference | max error [LSB] | RMS error [LSB] | inputs |",
        "|---|---|---|---|---|---|---|",
    ]
    for fn, dom, out, ref, w, r, n in accuracy_rows():
        lines.append(f"| {fn} | {dom} | {out} | {ref} | {w:.3f} | {r:.3f} | {n} |")
    return "\n".join(lines)


def _fmt(word: int, frac: int) -> str:
    if word == 64:
        return f"int64 Q{63 - frac}.{frac}"
    return f"Q{31 - frac}.{frac}"


def format_table() -> str:
    """Every instrumented signal: unit, Q format, representable range and resolution."""
    lines = [
        "| signal | unit | Q format | range | resolution |",
        "|---|---|---|---|---|",
    ]
    for name, unit, word, frac, _s, _slot in SIGNALS:
        hi = 2.0 ** (word - 1 - frac)
        lines.append(f"| {name} | {unit} | {_fmt(word, frac)} | +/- {hi:.6g} | {2.0**-frac:.3g} |")
    extra = [
        ("x_r, y_r (reference input)", "m", 32, qf.FRAC_POS),
        ("theta_r, heading for trig (BAM32)", "rad", 32, 31),
        ("v_r, w_r (reference input)", "m/s, rad/s", 32, qf.FRAC_VEL),
        ("heading accumulator th_frac (+ turns)", "turn", 64, qf.FRAC_TURN_ACC),
        ("sin, cos", "-", 32, qf.FRAC_TRIG),
    ]
    for name, unit, word, frac in extra:
        hi = 2.0 ** (word - 1 - frac)
        res = 2.0**-frac
        if "BAM" in name:
            lines.append(f"| {name} | {unit} | uint32 binary angle | one turn (wraps) | {2 * math.pi / 2**32:.3g} rad |")
            continue
        lines.append(f"| {name} | {unit} | {_fmt(word, frac)} | +/- {hi:.6g} | {res:.3g} |")
    return "\n".join(lines)


def replace_block(text: str, tag: str, body: str) -> str:
    pat = re.compile(rf"(<!-- {tag}:begin -->\n).*?(<!-- {tag}:end -->)", re.S)
    if not pat.search(text):
        raise SystemExit(f"no <!-- {tag}:begin --> ... <!-- {tag}:end --> block")
    return pat.sub(lambda m: m.group(1) + body + "\n" + m.group(2), text)
