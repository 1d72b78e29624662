"""The trace runner built with -fsanitize=undefined,address (and plain) replays a recorded
20 s closed loop and an extreme trace: exit 0 (any UBSan/ASan finding aborts it with a
non-zero status), and every tick's outputs and state digest equal the model's."""

from __future__ import annotations

import dataclasses
import random
import subprocess

import pytest

from firmware import cbuild, ctrace
from firmware.c_controller import record_closed_loop
from firmware_model.config import PAPER_PARAMS, quantize_config


def _extreme_trace() -> ctrace.Trace:
    rnd = random.Random(12)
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
    reset = ctrace.Reset(x0_q20=-(1 << 31), y0_q20=(1 << 31) - 1, th0_frac48=(1 << 48) - 3,
                         th0_turns=(1 << 31) - 1, enc_r0=0xFFFFFF, enc_l0=0)
    return ctrace.Trace(cfg=cfg, reset=reset, enc=tuple(enc), refs=tuple(refs))


@pytest.fixture(scope="module")
def traces() -> dict[str, tuple[ctrace.Trace, list[ctrace.TickOut]]]:
    """Each trace with the model's per-tick outputs (computed once for both variants)."""
    out = {}
    for name, tr in (("paper-a", record_closed_loop("paper-a", 20.0)), ("extreme", _extreme_trace())):
        out[name] = (tr, ctrace.model_outputs(tr))
    return out


@pytest.mark.parametrize("variant", ["plain", "san"])
@pytest.mark.parametrize("name", ["paper-a", "extreme"])
def test_trace_runner_bit_exact(
    art: cbuild.Artefacts, traces: dict[str, tuple[ctrace.Trace, list[ctrace.TickOut]]], variant: str, name: str
) -> None:
    tr, want = traces[name]
    exe = art.host_replay_san if variant == "san" else art.host_replay
    res = subprocess.run([str(exe)], input=ctrace.render_text(tr), capture_output=True, text=True, check=False)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "runtime error" not in res.stderr and "AddressSanitizer" not in res.stderr
    got = ctrace.parse_runner_output(res.stdout)
    assert len(got) == len(tr.enc)
    bad = [k for k, (g, w) in enumerate(zip(got, want, strict=True)) if g != w]
    assert bad == [], (bad[:5], got[bad[0]], want[bad[0]])
    if name == "extreme":  # the trace does reach the saturating and bad-input branches
        assert {s for _, _, s, _ in got} >= {2, 3}  # OVERFLOW, BAD_INPUT
