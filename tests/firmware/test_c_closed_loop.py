"""Bit-exact closed loops: the C firmware and firmware_model side by side for 20 s of each
paper scenario (every output millivolt word, status and state word, every tick)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from firmware.c_controller import LockstepController, lockstep_closed_loop
from sim.closed_loop import simulate
from sim.controller_api import RefSample
from sim.scenario import Scenario, load_scenario


@pytest.mark.parametrize("scenario", ["paper-a", "paper-b", "figure8"])
def test_closed_loop_bit_exact(scenario: str) -> None:
    lc = lockstep_closed_loop(scenario, 20.0)
    assert lc.ticks == 20000
    assert lc.mismatched_ticks == 0, lc.first_mismatch


UTURN = Path(__file__).resolve().parents[1] / "hil" / "data" / "uturn-short.toml"


def test_closed_loop_bit_exact_on_a_whole_route() -> None:
    """A route (kind path: two 90-degree corners, the U-turn, from rest to rest) reaches the
    C as reference samples like any trajectory: every word matches the model's, the whole
    route long."""
    lc = lockstep_closed_loop(str(UTURN), 10.5)
    assert lc.ticks == 10500
    assert lc.mismatched_ticks == 0, lc.first_mismatch


STALLED = Path(__file__).resolve().parents[1] / "data" / "stalled-drive.toml"


class _RecordingLockstep(LockstepController):
    """The lockstep pair, recording the C's two SMC integrals (Q4.27) after every tick."""

    def __init__(self, scenario: Scenario) -> None:
        super().__init__(scenario)
        self.c_integrals: list[tuple[int, int]] = []

    def step(self, enc_r: int, enc_l: int, ref: RefSample) -> tuple[float, float]:
        u = super().step(enc_r, enc_l, ref)
        fm = self.c.fm
        self.c_integrals.append((fm.smc_v.integ, fm.smc_w.integ))  # type: ignore[attr-defined]
        return u


@pytest.mark.parametrize("w_sign", [1, -1])
def test_closed_loop_bit_exact_with_the_integrals_at_their_clamp(w_sign: int) -> None:
    """No shipped scenario reaches the SMC integral's clamp; tests/data/stalled-drive.toml
    (the plant's motor at 1 % torque) holds both integrals there from tick ~600 (I_w at
    -limit when its circle turns right): the C's own integrals reach the clamp, stay,
    never pass it, and every word matches the model's."""
    sc = load_scenario(STALLED)
    sc = dataclasses.replace(
        sc, trajectory=dataclasses.replace(sc.trajectory, w_radps=w_sign * sc.trajectory.w_radps))
    lc = _RecordingLockstep(sc)
    simulate(sc, lc)
    lim = lc.c.config.ilim_q27
    assert lc.ticks == 1000
    assert lc.mismatched_ticks == 0, lc.first_mismatch
    for ch, sign in ((0, 1), (1, w_sign)):
        seq = [r[ch] for r in lc.c_integrals]
        assert max(abs(i) for i in seq) == lim
        first = seq.index(sign * lim)
        assert all(i == sign * lim for i in seq[first:]) and len(seq) - first > 300


def test_closed_loop_bit_exact_with_a_boundary_layer() -> None:
    """gains.smc.boundary_layer (phi = 2 mm/s, so that s is inside the layer on some ticks
    and outside on others): every word of the C matches the model's, both branches taken."""
    sc = load_scenario("paper-a")
    sc = dataclasses.replace(sc, gains=dataclasses.replace(
        sc.gains, smc=dataclasses.replace(sc.gains.smc, boundary_layer=0.002)))
    lc = _RecordingS(sc)
    simulate(sc, lc, duration_s=3.0)
    assert lc.ticks == 3000
    assert lc.mismatched_ticks == 0, lc.first_mismatch
    bl = lc.c.config.bl_q24
    assert bl == round(0.002 * 2**24)
    inside = sum(abs(s) <= bl for s in lc.c_s)
    assert 100 < inside < len(lc.c_s) - 100


class _RecordingS(LockstepController):
    """The lockstep pair, recording the C's two sliding variables s (Q7.24) after every tick."""

    def __init__(self, scenario: Scenario) -> None:
        super().__init__(scenario)
        self.c_s: list[int] = []

    def step(self, enc_r: int, enc_l: int, ref: RefSample) -> tuple[float, float]:
        u = super().step(enc_r, enc_l, ref)
        fm = self.c.fm
        self.c_s += [fm.smc_v.s, fm.smc_w.s]  # type: ignore[attr-defined]
        return u


def test_closed_loop_bit_exact_held_back_at_the_supply() -> None:
    """warehouse-blocked's 500 N against the robot from 3 s to 4.5 s puts both wheels at the
    supply (the saturation freeze of the SMC integral on every such tick): every word of
    the C still matches the model's."""
    sc = load_scenario("warehouse-blocked")
    lc = LockstepController(sc)
    res = simulate(sc, lc, duration_s=5.0)
    assert lc.ticks == 5000
    assert lc.mismatched_ticks == 0, lc.first_mismatch
    assert int(res.saturated.sum()) > 1000
