"""The trace runner built with -fsanitize=undefined,address, and plain at -O0, -O2, -Os and
-O3, replays a recorded 20 s closed loop and an extreme trace: exit 0 (any UBSan/ASan
finding aborts it with a non-zero status), and every tick's outputs and state digest equal
the model's at every optimisation level."""

from __future__ import annotations

import subprocess

import pytest

from firmware import cbuild, ctrace
from firmware.c_controller import record_closed_loop


@pytest.fixture(scope="module")
def traces() -> dict[str, tuple[ctrace.Trace, list[ctrace.TickOut]]]:
    """Each trace with the model's per-tick outputs (computed once for both variants)."""
    out = {}
    for name, tr in (("paper-a", record_closed_loop("paper-a", 20.0)), ("extreme", ctrace.extreme_trace())):
        out[name] = (tr, ctrace.model_outputs(tr))
    return out


@pytest.mark.parametrize("variant", ["O2", "san", "O0", "Os", "O3"])
@pytest.mark.parametrize("name", ["paper-a", "extreme"])
def test_trace_runner_bit_exact(
    art: cbuild.Artefacts, traces: dict[str, tuple[ctrace.Trace, list[ctrace.TickOut]]], variant: str, name: str
) -> None:
    tr, want = traces[name]
    if variant == "san":
        exe = art.host_replay_san
    else:
        exe = cbuild.build(("opt",)).host_replay_at(variant)
    res = subprocess.run([str(exe)], input=ctrace.render_text(tr), capture_output=True, text=True, check=False)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "runtime error" not in res.stderr and "AddressSanitizer" not in res.stderr
    got = ctrace.parse_runner_output(res.stdout)
    assert len(got) == len(tr.enc)
    bad = [k for k, (g, w) in enumerate(zip(got, want, strict=True)) if g != w]
    assert bad == [], (bad[:5], got[bad[0]], want[bad[0]])
    if name == "extreme":  # the trace does reach the saturating and bad-input branches
        assert {s for _, _, s, _ in got} >= {2, 3}  # OVERFLOW, BAD_INPUT
