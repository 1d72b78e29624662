"""sim.batch with per-case CaseParams against the scalar loop on the equivalent scenario files.

Each case's values (true robot, supply, counts/rev, load placement, feedback delay,
trajectory speed) are written into a scenario file ([plant_robot], [drive], [load_step],
[trajectory]) and run by sim.closed_loop.simulate; the batch runs all cases at once.
Tolerances as tests/sim/test_batch.py (and why they are not zero); the numba engine bit for bit.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from common.errors import ConfigError
from sim.batch import CaseParams, LoadCases, numba_available, run_batch
from sim.closed_loop import simulate
from sim.controllers import make_controller
from sim.plant import Plant
from sim.scenario import load_scenario

ENGINES = ("numpy", "numba") if numba_available() else ("numpy",)
POS_TOL_M = 1e-9
U_TOL_V = 1e-9

# (m1 kg, M1 N m/V, supply V, cpr, load placed s or None, delay ticks, speed scale)
ROWS = [
    (3.0, 0.55, 20.0, 16384, 0.3, 2, 1.2),
    (4.3, 0.70, 26.0, 65536, None, 0, 0.8),
    (3.6, 0.64, 24.0, 4096, 0.05, 5, 1.0),
]


def _file(tmp_path: Path, i: int, kind: str) -> Path:
    m1, M1, sup, cpr, placed, delay, s = ROWS[i]
    traj = (
        f'kind = "circle"\nx0_m = 3.0\ny0_m = 1.0\ntheta0_deg = 0.0\nv_mps = {0.4 * s!r}\nw_radps = {0.6 * s!r}\n'
        if kind == "circle"
        else f'kind = "figure8"\nx0_m = 0.0\ny0_m = 0.0\ntheta0_deg = 45.0\namplitude_m = 1.5\nperiod_s = {20.0 / s!r}\n'
    )
    text = (
        f'name = "case{i}"\ndescription = "test"\nduration_s = 1.0\n'
        f"[load]\nd_m = 0.05\nalpha_deg = 30.0\nml_kg = 2.0\n"
        f"[initial]\nx_m = 3.0\ny_m = 0.8\ntheta0_deg = 15.0\nv_mps = 0.3\nw_radps = 0.5\n"
        f"[trajectory]\n{traj}"
        f"[plant_robot]\nm1_kg = {m1!r}\nM1_nm_per_v = {M1!r}\n"
        f"[drive]\nsupply_v = {sup!r}\nencoder_cpr = {cpr}\nfeedback_delay_ticks = {delay}\n"
        + (f"[load_step]\nt_s = {placed!r}\n" if placed is not None else "")
    )
    path = tmp_path / f"case{i}.toml"
    path.write_text(text, encoding="utf-8")
    return path


@pytest.mark.parametrize("kind", ["circle", "figure8"])
@pytest.mark.parametrize("controller", ["eso-smc", "baseline"])
def test_case_params_match_scalar_files(tmp_path: Path, kind: str, controller: str) -> None:
    files = [_file(tmp_path, i, kind) for i in range(len(ROWS))]
    base = load_scenario(files[0])
    n = len(ROWS)
    cols = list(zip(*ROWS, strict=True))
    s = np.array(cols[6])
    traj = {"v_mps": 0.4 * s, "w_radps": 0.6 * s} if kind == "circle" else {"period_s": 20.0 / s}
    params = CaseParams(
        plant_robot={"m1_kg": np.array(cols[0]), "M1_nm_per_v": np.array(cols[1])},
        supply_v=np.array(cols[2]), encoder_cpr=np.array(cols[3], dtype=np.int64),
        load_step_s=np.array([math.nan if p is None else p for p in cols[4]]),
        feedback_delay_ticks=np.array(cols[5], dtype=np.int64), trajectory=traj,
    )
    cases = LoadCases.from_lists([0.05] * n, [math.radians(30.0)] * n, [2.0] * n)
    scalar = []
    for f in files:
        sc = load_scenario(f)
        scalar.append(simulate(sc, make_controller(controller, sc)))
    for engine in ENGINES:
        br = run_batch(base, cases, controller=controller, params=params, record=True, engine=engine)
        tr = br.trace
        assert tr is not None
        for i, res in enumerate(scalar):
            np.testing.assert_array_equal(tr.enc_r[:, i], res.enc_r)
            np.testing.assert_array_equal(tr.enc_l[:, i], res.enc_l)
            assert np.max(np.abs(tr.u_r_v[:, i] - res.u_r_v)) <= U_TOL_V
            assert np.max(np.abs(tr.x_m[:, i] - res.x_m)) <= POS_TOL_M
            assert np.max(np.abs(tr.y_ref_m[:, i] - res.y_ref_m)) <= POS_TOL_M
            if engine == "numba":
                for name in ("u_r_v", "u_l_v", "x_m", "y_m", "x_ref_m", "y_ref_m"):
                    np.testing.assert_array_equal(getattr(tr, name)[:, i], getattr(res, name), err_msg=name)


def test_feedback_delay_shifts_counts(tmp_path: Path) -> None:
    """The delayed plant reports, at tick k, the counts the undelayed one reported at k - D."""
    sc0 = load_scenario(_file(tmp_path, 1, "circle"))
    sc3 = load_scenario(_file(tmp_path, 2, "circle"))  # delay 5
    import dataclasses

    sc_d0 = dataclasses.replace(sc3, drive=dataclasses.replace(sc3.drive, feedback_delay_ticks=0))
    seen = []
    for sc in (sc_d0, sc3):
        p = Plant(sc)
        out = []
        for _ in range(20):
            out.append(p.encoder_counts())
            p.advance(3.0, 2.0, sc.rates.inner_dt_s)
        seen.append(out)
    assert seen[1][:6] == [seen[0][0]] * 6
    assert seen[1][5:] == seen[0][:15]
    assert sc0.drive.feedback_delay_ticks == 0


def test_plant_robot_section(tmp_path: Path) -> None:
    sc = load_scenario(_file(tmp_path, 0, "circle"))
    assert sc.plant_robot is not None and sc.plant_robot.m1_kg == 3.0
    assert sc.robot.m1_kg == 3.6  # the controllers' nominal model is untouched
    assert sc.plant_robot.r_m == sc.robot.r_m  # keys left out keep [robot]'s
    bad = tmp_path / "bad.toml"
    bad.write_text(_file(tmp_path, 0, "circle").read_text().replace("m1_kg = 3.0", "m1_kg = -1.0"))
    with pytest.raises(ConfigError, match=r"plant_robot\.m1_kg"):
        load_scenario(bad)
    bad.write_text(_file(tmp_path, 0, "circle").read_text().replace("m1_kg = 3.0", "mass = 1.0"))
    with pytest.raises(ConfigError, match=r"plant_robot\.mass"):
        load_scenario(bad)


def test_case_params_shape_error() -> None:
    sc = load_scenario("paper-a")
    cases = LoadCases.from_lists([0.05, 0.05], [0.0, 0.0], [1.0, 1.0])
    with pytest.raises(ConfigError, match="supply_v"):
        run_batch(sc, cases, duration_s=0.01, params=CaseParams(supply_v=np.array([24.0])))
