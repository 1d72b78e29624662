"""Integer traces for the C firmware's test harnesses (host trace runner, QEMU replay).

A `Trace` holds exactly what crosses the firmware boundary as integers: the quantised
configuration, the reset arguments and, per inner tick, the counts and the reference
words (the reference only matters on outer ticks). `model_outputs` replays a trace through
firmware_model.controller and gives, per tick, (u_r, u_l, status, digest of every state
word) — what the C harnesses print — so a C run is compared word for word. Standard
library only; host side.
"""

from __future__ import annotations

import dataclasses
import random
from dataclasses import dataclass

from firmware.cbind import config_words, model_state_words, words_digest
from firmware_model.config import PAPER_PARAMS, FixedConfig, quantize_config
from firmware_model.controller import FmController

Ref = tuple[int, int, int, int, int]  # x_r Q11.20, y_r Q11.20, th_r BAM32, v_r Q7.24, w_r Q7.24
NO_REF: Ref = (0, 0, 0, 0, 0)


@dataclass(frozen=True, kw_only=True)
class Reset:
    x0_q20: int
    y0_q20: int
    th0_frac48: int
    th0_turns: int
    enc_r0: int
    enc_l0: int


@dataclass(frozen=True, kw_only=True)
class Trace:
    cfg: FixedConfig
    reset: Reset
    enc: tuple[tuple[int, int], ...]  # per tick (enc_r, enc_l) as uint32 words
    refs: tuple[Ref, ...]  # per tick; read only where an outer tick is due


TickOut = tuple[int, int, int, int]  # u_r, u_l, status, digest


def model_outputs(tr: Trace) -> list[TickOut]:
    fm = FmController(tr.cfg)
    r = tr.reset
    fm.reset(
        x0_q20=r.x0_q20, y0_q20=r.y0_q20, th0_frac48=r.th0_frac48, th0_turns=r.th0_turns,
        enc_r0=r.enc_r0, enc_l0=r.enc_l0,
    )
    out: list[TickOut] = []
    for (er, el), ref in zip(tr.enc, tr.refs, strict=True):
        if fm.outer_due():
            fm.set_reference(*ref)
        st = fm.step(er, el)
        out.append((fm.u_r, fm.u_l, int(st), words_digest(model_state_words(fm))))
    return out


def outer_refs(tr: Trace) -> list[Ref]:
    """The reference words the controller latches, in order (one per outer tick)."""
    n = tr.cfg.inner_per_outer
    return [ref for k, ref in enumerate(tr.refs) if k % n == 0]


def render_text(tr: Trace) -> str:
    """Input of the host trace runner (firmware/port/host/fm_replay_main.c)."""
    r = tr.reset
    lines = [" ".join(str(w) for w in config_words(tr.cfg))]
    lines.append(f"{r.x0_q20} {r.y0_q20} {r.th0_frac48} {r.th0_turns} {r.enc_r0} {r.enc_l0}")
    lines.append(str(len(tr.enc)))
    for (er, el), ref in zip(tr.enc, tr.refs, strict=True):
        lines.append(f"{er} {el} {ref[0]} {ref[1]} {ref[2]} {ref[3]} {ref[4]}")
    return "\n".join(lines) + "\n"


def parse_runner_output(text: str) -> list[TickOut]:
    out: list[TickOut] = []
    for line in text.splitlines():
        a, b, c, d = line.split()
        out.append((int(a), int(b), int(c), int(d, 16)))
    return out


def extreme_trace(seed: int = 12) -> Trace:
    """4,000 ticks at the edges: counts that jump +/- 2^23 and that are not uint24 (every
    97th tick), reference words at int32/uint32 extremes, the start pose at its extremes,
    512 counts per revolution (the tests, the sanitizer and optimisation-level replays).
    It reaches the saturating (OVERFLOW) and the BAD_INPUT branches."""
    rnd = random.Random(seed)
    edges = [-(1 << 31), -(1 << 31) + 1, -1, 0, 1, (1 << 31) - 1]
    cfg = quantize_config(dataclasses.replace(PAPER_PARAMS, encoder_cpr=512))
    enc, refs = [], []
    er = el = 0
    for k in range(4000):
        if k % 97 == 0:
            w = (rnd.getrandbits(32), rnd.getrandbits(32))  # not uint24: BAD_INPUT
        else:
            er = (er + rnd.choice([rnd.randint(-500, 500), -(1 << 23), (1 << 23) - 1])) & 0xFFFFFF
            el = (el + rnd.choice([rnd.randint(-500, 500), -(1 << 23), (1 << 23) - 1])) & 0xFFFFFF
            w = (er, el)
        enc.append(w)
        pick = rnd.choice(edges) if k % 3 else rnd.randint(-(1 << 31), (1 << 31) - 1)
        refs.append((pick, rnd.choice(edges), rnd.choice([0x80000000, 0x7FFFFFFF, rnd.getrandbits(32)]),
                     rnd.choice(edges), rnd.randint(-(1 << 31), (1 << 31) - 1)))
    reset = Reset(x0_q20=-(1 << 31), y0_q20=(1 << 31) - 1, th0_frac48=(1 << 48) - 3,
                  th0_turns=(1 << 31) - 1, enc_r0=0xFFFFFF, enc_l0=0)
    return Trace(cfg=cfg, reset=reset, enc=tuple(enc), refs=tuple(refs))
