"""sim.route: the blended path's geometry, the jerk-limited profile within every limit,
route_point axle vs load, timed files and their errors, and a route through every engine
(scalar, numpy and numba batch) with the same bits."""

from __future__ import annotations

import dataclasses
import math
from itertools import pairwise
from pathlib import Path

import numpy as np
import pytest

from common.errors import ConfigError
from sim.batch import LoadCases, numba_available, run_batch
from sim.closed_loop import simulate
from sim.controllers import make_controller
from sim.reference import build_reference, velocity_profile
from sim.route import (
    CLOTHOID_SHARE,
    RouteLimits,
    build_path,
    build_profile,
    corner_blend,
    profile_state,
    table_velocity,
)
from sim.scenario import SCENARIO_DIR, Scenario, load_scenario

LIM = RouteLimits(v_max_mps=0.8, a_max_mps2=0.5, j_max_mps3=1.0, a_lat_max_mps2=0.3, w_max_radps=1.0)
# an aisle, a U-turn (two left 90-degree corners 1 m apart), a right turn into a bay
AISLE = ((0.0, 0.0), (5.0, 0.0), (5.0, 1.0), (2.0, 1.0), (2.0, 2.5))
RADIUS_M = 0.3


def _turns(points: tuple[tuple[float, float], ...]) -> float:
    hd = [math.atan2(b[1] - a[1], b[0] - a[0]) for a, b in pairwise(points)]
    return sum((b - a + math.pi) % (2 * math.pi) - math.pi for a, b in pairwise(hd))


def _dist_to_segment(p: tuple[float, float], a: tuple[float, float], b: tuple[float, float]) -> float:
    ax, ay, bx, by = *a, *b
    t = max(0.0, min(1.0, ((p[0] - ax) * (bx - ax) + (p[1] - ay) * (by - ay)) / ((bx - ax) ** 2 + (by - ay) ** 2)))
    return math.hypot(p[0] - ax - t * (bx - ax), p[1] - ay - t * (by - ay))


def test_path_is_curvature_continuous_on_the_legs_and_turns_as_the_waypoints() -> None:
    path = build_path(AISLE, RADIUS_M, "t:trajectory")
    pcs = path.pieces
    for a, b in pairwise(pcs):
        k_end = a.k0_per_m + a.dk_per_m2 * a.length_m
        assert k_end == pytest.approx(b.k0_per_m, abs=1e-9)  # curvature continuous
        assert a.s0_m + a.length_m == pytest.approx(b.s0_m, abs=1e-12)
        end = path.point(b.s0_m - 1e-12)
        assert math.hypot(end[0] - b.x0_m, end[1] - b.y0_m) < 1e-9  # position continuous
    assert pcs[0].k0_per_m == 0.0 and pcs[-1].k0_per_m + pcs[-1].dk_per_m2 * pcs[-1].length_m == 0.0
    turn = sum(p.k0_per_m * p.length_m + 0.5 * p.dk_per_m2 * p.length_m**2 for p in pcs)
    assert turn == pytest.approx(_turns(AISLE), abs=1e-9) and turn == pytest.approx(math.pi / 2, abs=1e-9)
    # every straight lies on its leg, ends exactly at the first and last waypoints
    legs = list(pairwise(AISLE))
    for p in pcs:
        if p.corner < 0:
            for s in (p.s0_m, p.s0_m + p.length_m):
                assert min(_dist_to_segment(path.point(s), a, b) for a, b in legs) < 1e-9
    assert path.point(0.0) == pytest.approx(AISLE[0], abs=1e-12)
    assert path.point(path.length_m) == pytest.approx(AISLE[-1], abs=1e-9)
    # the blend cuts each corner by no more than its geometry allows: the path stays within
    # (R + shift) (1/cos(turn/2) - 1) + shift of the polyline, ~0.13 m for R = 0.3 m and 90 deg
    xs, ys = path.sample(0.005)
    far = max(min(_dist_to_segment((x, y), a, b) for a, b in legs) for x, y in zip(xs, ys, strict=True))
    assert 0.05 < far < 0.14
    assert max(abs(p.k0_per_m) for p in pcs) == pytest.approx(1.0 / RADIUS_M)


def test_blend_tangent_length_matches_the_clothoid_series() -> None:
    # the classical series of a symmetric clothoid-arc-clothoid (shift p, abscissa k of the
    # arc's centre): T = (R + p) tan(turn / 2) + k, truncated after the terms below (~1e-5)
    r = 1.0
    lc, la, tl = corner_blend(math.pi / 2, r)
    assert lc == pytest.approx(CLOTHOID_SHARE * math.pi / 2)
    assert la == pytest.approx((1.0 - CLOTHOID_SHARE) * math.pi / 2)
    p = lc**2 / (24 * r) - lc**4 / (2688 * r**3)
    k = lc / 2 - lc**3 / (240 * r**2)
    assert tl == pytest.approx((r + p) * math.tan(math.pi / 4) + k, abs=2e-5)


def test_u_turn_fits_with_its_short_leg_and_a_too_short_one_names_the_waypoint() -> None:
    _, _, tl = corner_blend(math.pi / 2, RADIUS_M)
    ok = ((0.0, 0.0), (3.0, 0.0), (3.0, 2.0 * tl + 1e-6), (0.0, 2.0 * tl + 1e-6))
    path = build_path(ok, RADIUS_M, "t:trajectory")
    assert path.point(path.length_m)[0] == pytest.approx(0.0, abs=1e-9)
    assert sum(p.k0_per_m * p.length_m + 0.5 * p.dk_per_m2 * p.length_m**2 for p in path.pieces) == pytest.approx(math.pi)
    short = ((0.0, 0.0), (3.0, 0.0), (3.0, 0.8), (0.0, 0.8))
    with pytest.raises(ConfigError) as ei:
        build_path(short, RADIUS_M, "f.toml:trajectory")
    msg = str(ei.value)
    assert "f.toml:trajectory.points_m[1]" in msg and "waypoint 1" in msg
    assert f"needs {tl:.3f} m" in msg and "0.400 m available" in msg
    with pytest.raises(ConfigError, match=r"points_m\[1\].*at most 170"):
        build_path(((0.0, 0.0), (2.0, 0.0), (0.0, 0.01)), RADIUS_M, "f.toml:trajectory")
    with pytest.raises(ConfigError, match=r"points_m\[2\]"):
        build_path(((0.0, 0.0), (2.0, 0.0), (2.0, 0.0)), RADIUS_M, "f.toml:trajectory")


def test_profile_keeps_every_limit_is_continuous_and_rests_at_both_ends() -> None:
    path = build_path(AISLE, RADIUS_M, "t:trajectory")
    tab = build_profile(path, LIM, RADIUS_M)
    vel = table_velocity(tab)
    ts = np.arange(0.0, tab.duration_s + 1.0, 0.002)
    st = np.array([profile_state(tab, float(t)) for t in ts])
    s, v, a, j = st.T
    vw = np.array([vel(float(t)) for t in ts])
    np.testing.assert_array_equal(vw[:, 0], np.where(ts < tab.duration_s, v, 0.0))
    kap = np.array([path.curvature(float(x)) for x in np.clip(s, 0.0, path.length_m)])
    tol = 1e-9
    assert v.max() <= LIM.v_max_mps + tol and v.min() >= -tol
    assert np.abs(a).max() <= LIM.a_max_mps2 + tol and np.abs(j).max() <= LIM.j_max_mps3 + tol
    assert (v**2 * np.abs(kap)).max() <= LIM.a_lat_max_mps2 + 1e-6
    assert (v * np.abs(kap)).max() <= LIM.w_max_radps + 1e-6
    assert np.abs(vw[:, 1]).max() <= LIM.w_max_radps + 1e-6
    assert v.max() == pytest.approx(LIM.v_max_mps)  # the aisle reaches top speed
    assert np.all(np.diff(s) >= -1e-12)  # monotone arc length
    assert s[-1] == pytest.approx(path.length_m, abs=1e-9)
    # continuity: over 2 ms, v moves at most a_max dt and a at most j_max dt (no jumps)
    assert np.abs(np.diff(v)).max() <= LIM.a_max_mps2 * 0.002 * (1 + 1e-6)
    assert np.abs(np.diff(a)).max() <= LIM.j_max_mps3 * 0.002 * (1 + 1e-6)
    assert vel(0.0) == (0.0, 0.0) and vel(tab.duration_s) == (0.0, 0.0) and vel(tab.duration_s + 5.0) == (0.0, 0.0)
    assert abs(a[0]) < tol and abs(a[-1]) < tol


def _scenario(tmp_path: Path, trajectory: str, *, load: str = "d_m = 0.08\nalpha_deg = 180.0\nml_kg = 6.0",
              duration_s: float = 3.0, name: str = "probe") -> Path:
    text = (SCENARIO_DIR / "warehouse-aisle.toml").read_text(encoding="utf-8")
    head, _, _ = text.partition("[load]")
    head = head.replace("duration_s = 22.0", f"duration_s = {duration_s}")
    p = tmp_path / f"{name}.toml"
    p.write_text(f"{head}[load]\n{load}\n\n[initial]\nx_m = 0.0\ny_m = 0.0\ntheta0_deg = 0.0\nv_mps = 0.0\n"
                 f"w_radps = 0.0\n\n[trajectory]\n{trajectory}\n", encoding="utf-8")
    return p


SHORT = ('kind = "path"\npoints_m = [[0.0, 0.0], [0.6, 0.0], [0.6, 0.6]]\nv_max_mps = 0.6\na_max_mps2 = 1.0\n'
         "j_max_mps3 = 5.0\na_lat_max_mps2 = 2.0\nw_max_radps = 4.0\ncorner_radius_m = 0.15")


def _axle(sc: Scenario, x: np.ndarray, y: np.ndarray, th: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    d, al = sc.load.d_m, sc.load.alpha_rad
    return x - d * np.cos(th + al), y - d * np.sin(th + al)


def _off_path(path_xy: tuple[np.ndarray, np.ndarray], x: np.ndarray, y: np.ndarray) -> float:
    """Largest distance of the points (x, y) from the polyline through path_xy (1 mm chords:
    a chord is within R (1 - cos(1 mm / 2R)) < 1e-6 m of the arc it spans)."""
    px, py = path_xy
    ax, ay, dx, dy = px[:-1], py[:-1], np.diff(px), np.diff(py)
    l2 = np.maximum(dx * dx + dy * dy, 1e-300)
    worst = 0.0
    for a, b in zip(x[::5], y[::5], strict=True):
        t = np.clip(((a - ax) * dx + (b - ay) * dy) / l2, 0.0, 1.0)
        worst = max(worst, float(np.min(np.hypot(a - ax - t * dx, b - ay - t * dy))))
    return worst


def test_route_point_axle_puts_the_axle_on_the_path_and_load_the_tracked_point(tmp_path: Path) -> None:
    sc = load_scenario(_scenario(tmp_path, SHORT))
    route = sc.trajectory.route
    assert route is not None and route.path is not None
    dur = route.table.duration_s
    ref = build_reference(sc, int(dur / sc.rates.inner_dt_s) + 50)
    ax, ay = _axle(sc, ref.x_m, ref.y_m, ref.theta_rad)
    blended = route.path.sample(0.001)
    assert (ax[0], ay[0]) == pytest.approx((0.0, 0.0), abs=1e-12)
    assert (ref.x_m[0], ref.y_m[0]) == pytest.approx((-0.08, 0.0), abs=1e-12)  # the tote behind the axle
    assert _off_path(blended, ax, ay) < 1e-4  # RK4 on the exact (v, kappa v) table
    assert (ax[-1], ay[-1]) == pytest.approx((0.6, 0.6), abs=1e-4)
    assert _off_path(blended, ref.x_m, ref.y_m) > 0.02  # the tote itself swings off the path
    # the load point: the tote ahead of the axle, the waypoints are its own
    ahead = load_scenario(_scenario(tmp_path, SHORT + '\nroute_point = "load"',
                                    load="d_m = 0.1\nalpha_deg = 20.0\nml_kg = 6.0", name="ahead"))
    r2 = ahead.trajectory.route
    assert r2 is not None and r2.path is not None
    assert (ahead.trajectory.x0_m, ahead.trajectory.y0_m) == (0.0, 0.0)
    ref2 = build_reference(ahead, int(r2.table.duration_s / ahead.rates.inner_dt_s) + 50)
    assert _off_path(r2.path.sample(0.001), ref2.x_m, ref2.y_m) < 2e-3
    assert (ref2.x_m[-1], ref2.y_m[-1]) == pytest.approx((0.6, 0.6), abs=2e-3)
    vw = np.array([velocity_profile(ahead.trajectory)(float(t)) for t in np.arange(0.0, r2.table.duration_s, 0.01)])
    assert vw[:, 0].min() > -1e-6 and np.abs(vw[:, 1]).max() > 0.5  # it turns, forward


@pytest.mark.parametrize(("load", "dca"), [("d_m = 0.08\nalpha_deg = 180.0", "-0.080"),
                                            ("d_m = 0.1\nalpha_deg = 90.0", "0.000")])
def test_load_point_behind_or_beside_the_axle_is_refused(tmp_path: Path, load: str, dca: str) -> None:
    with pytest.raises(ConfigError) as ei:
        load_scenario(_scenario(tmp_path, SHORT + '\nroute_point = "load"', load=load + "\nml_kg = 6.0"))
    msg = str(ei.value)
    assert "probe.toml:trajectory.route_point" in msg and f"here {dca} m" in msg and "unstable" in msg


def _timed(tmp_path: Path, rows: list[str], extra: str = "") -> Path:
    (tmp_path / "traj.csv").write_text("\n".join(rows) + "\n", encoding="utf-8")
    return _scenario(tmp_path, 'kind = "timed"\nfile = "traj.csv"\nv_max_mps = 0.8\na_max_mps2 = 0.5\n'
                     f"a_lat_max_mps2 = 0.5\nw_max_radps = 1.5{extra}")


def _arc_rows(n: int = 61) -> list[str]:
    """A quarter circle of radius 1 m in 6 s, starting and ending at rest (smoothstep in time)."""
    out = ["t_s,x_m,y_m"]
    for i in range(n):
        t = 6.0 * i / (n - 1)
        u = t / 6.0
        phi = 0.5 * math.pi * (3 * u * u - 2 * u**3)
        out.append(f"{t:.4f},{math.sin(phi):.6f},{1.0 - math.cos(phi):.6f}")
    return out


def test_timed_file_is_followed_and_its_start_pose_derived(tmp_path: Path) -> None:
    sc = load_scenario(_timed(tmp_path, _arc_rows()))
    tr = sc.trajectory
    assert tr.kind == "timed" and tr.route is not None
    assert tr.theta0_rad == pytest.approx(0.0, abs=2e-3)  # the first chord: half the first row's turn
    ref = build_reference(sc, int(6.0 / sc.rates.inner_dt_s))
    ax, ay = _axle(sc, ref.x_m, ref.y_m, ref.theta_rad)
    k = np.arange(0, ref.t_s.size, 100)
    phi = 0.5 * math.pi * (3 * (ref.t_s[k] / 6.0) ** 2 - 2 * (ref.t_s[k] / 6.0) ** 3)
    err = np.hypot(ax[k] - np.sin(phi), ay[k] - (1.0 - np.cos(phi)))
    assert err.max() < 0.01  # natural spline through the rows, (v, w) linear between 5 ms samples
    assert ref.theta_rad[-1] == pytest.approx(math.pi / 2, abs=0.02)


@pytest.mark.parametrize(
    ("rows", "match"),
    [
        (["t_s,x_m,y_m", "0,0,0", "1,0.1,0", "1,0.2,0"], r"traj.csv:row 4.*t_s increasing"),
        (["t_s,x_m,y_m", "0,0,0", "1,1.0,0", "2,2.0,0"], r"traj.csv:row 2.*speed 1 .*v_max_mps = 0.8"),
        (["0,0,0", "1,0.1,0", "2,2.0,0", "3,2.1,0"], r"traj.csv:row 1.*acceleration .*a_max_mps2 = 0.5"),
        (["t_s,x_m,y_m", "0,0,0", "1,0.1"], r"traj.csv:row 3.*3 finite numbers"),
        (["t_s,x_m,y_m", "0,0,0", "1,abc,0"], r"traj.csv:row 3.*3 numbers"),
        (["t_s,x_m,y_m", "0.5,0,0", "1,0.1,0"], r"traj.csv:row 2.*t_s = 0"),
        (["t_s,x_m,y_m", "0,0,0"], r"traj.csv.*at least 2 rows"),
    ],
)
def test_timed_file_errors_name_the_row_and_the_limit(tmp_path: Path, rows: list[str], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        load_scenario(_timed(tmp_path, rows))


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        ("points_m = [[0.0, 0.0]]", r"probe.toml:trajectory.points_m = .*2 to 1000"),
        ('points_m = [[0.0, 0.0], [1.0, "a"]]', r"trajectory.points_m\[1\]"),
        ('file = "nope.csv"', r"trajectory.points_m.*either points_m"),
        ("x0_m = 1.0", r"trajectory.x0_m.*no such key"),
        ("v_max_mps = 9.0", r"trajectory.v_max_mps = 9.0.*\[0.01, 5.0\]"),
        ('route_point = "com"', r"trajectory.route_point.*axle, load"),
    ],
)
def test_bad_path_keys_name_the_key_and_the_range(tmp_path: Path, edit: str, match: str) -> None:
    key = edit.split(" = ")[0]
    lines = [ln for ln in SHORT.splitlines() if not ln.startswith(f"{key} = ") or key == "file"]
    with pytest.raises(ConfigError, match=match):
        load_scenario(_scenario(tmp_path, "\n".join([*lines, edit])))


def test_path_from_a_csv_file_with_a_header(tmp_path: Path) -> None:
    (tmp_path / "route.csv").write_text("x_m,y_m\n0,0\n0.6,0\n0.6,0.6\n", encoding="utf-8")
    text = SHORT.replace("points_m = [[0.0, 0.0], [0.6, 0.0], [0.6, 0.6]]", 'file = "route.csv"')
    sc = load_scenario(_scenario(tmp_path, text))
    inline = load_scenario(_scenario(tmp_path, SHORT, name="inline"))
    assert sc.trajectory.route is not None and inline.trajectory.route is not None
    assert sc.trajectory.route.table == inline.trajectory.route.table
    (tmp_path / "route.csv").write_text("x_m,y_m\n0,0\n0.6\n", encoding="utf-8")
    with pytest.raises(ConfigError, match=r"route.csv:row 3"):
        load_scenario(_scenario(tmp_path, text))


ENGINES = ("numpy", "numba") if numba_available() else ("numpy",)


def test_batch_engines_match_the_scalar_sim_on_a_path(tmp_path: Path) -> None:
    controller = "eso-smc"  # the reference is the controller's input: one controller covers the route
    sc = load_scenario(_scenario(tmp_path, SHORT))
    assert sc.trajectory.route is not None
    dur = sc.trajectory.route.table.duration_s + 0.2  # through the corner to the end of the route, at rest
    assert dur < 3.0
    cases = [(0.08, math.pi, 6.0), (0.05, 0.5, 2.0)]
    scalar = []
    for d, al, ml in cases:
        one = dataclasses.replace(sc, load=dataclasses.replace(sc.load, d_m=d, alpha_rad=al, ml_kg=ml))
        scalar.append(simulate(one, make_controller(controller, one), duration_s=dur))
    lc = LoadCases.from_lists([c[0] for c in cases], [c[1] for c in cases], [c[2] for c in cases])
    for engine in ENGINES:
        br = run_batch(sc, lc, controller=controller, duration_s=dur, record=True, engine=engine)
        tr = br.trace
        assert tr is not None and br.engine == engine
        for i, r in enumerate(scalar):
            np.testing.assert_array_equal(tr.enc_r[:, i], r.enc_r)
            np.testing.assert_array_equal(tr.enc_l[:, i], r.enc_l)
            for name in ("x_ref_m", "y_ref_m"):  # the reference: the same table, the same bits
                np.testing.assert_array_equal(getattr(tr, name)[:, i], getattr(r, name), err_msg=name)
            for name in ("x_m", "y_m", "u_r_v", "u_l_v"):
                if engine == "numba":
                    np.testing.assert_array_equal(getattr(tr, name)[:, i], getattr(r, name), err_msg=name)
                else:
                    np.testing.assert_allclose(getattr(tr, name)[:, i], getattr(r, name), rtol=0, atol=1e-9)
    assert np.abs(np.diff(scalar[0].theta_ref_rad)).sum() > 1.5  # the reference really turned


def test_scenario_check_reports_the_route() -> None:
    from sim.feasibility import analyse

    f = analyse(load_scenario("warehouse-aisle"))
    r = f.route
    assert r is not None
    assert r["length_m"] == pytest.approx(10.07, abs=0.01)
    assert r["peak_speed_mps"] == pytest.approx(0.8) and r["peak_accel_mps2"] == pytest.approx(0.5)
    assert r["peak_curvature_per_m"] == pytest.approx(1.0 / RADIUS_M)
    assert r["peak_yaw_rate_radps"] == pytest.approx(1.0, abs=1e-6)
    assert f.feasible and f.demanded_voltage_v < 0.5 * f.supply_v and not f.warnings
