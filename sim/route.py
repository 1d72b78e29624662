"""User routes: waypoints blended into a curvature-continuous path, timed along it; timed files.

A route ends as the same thing every other trajectory kind is: the reference robot's start
pose and its velocity inputs (v_r(t), w_r(t)), here a table of polynomial phases
(`VelocityTable`) that sim.reference, sim.batch and sim.batch_numba evaluate with the same
arithmetic (`table_velocity`), so nothing downstream knows routes exist.

Geometry (`build_path`): straight legs between the waypoints; each corner a symmetric
clothoid - arc - clothoid blend (kappa(s) piecewise linear in arc length, so curvature is
continuous), its arc of radius corner_radius_m, the two clothoids taking CLOTHOID_SHARE of
the turn. A clothoid's end point is a Fresnel integral, evaluated by Gauss-Legendre
quadrature (`_clothoid_end`). A corner may use at most half of each leg it shares.

Time parameterisation (`build_profile`): the path is cut into pieces of constant speed cap
(a straight: v_max; a corner: min(v_max, sqrt(a_lat_max R), w_max R), the arc's cap, over
the whole corner, which bounds v^2 |kappa| and v |kappa| on its clothoids too). Speed
changes are jerk-limited S-curves with a = 0 at both ends (so a = 0 at every piece
boundary and a(t) is continuous); an S-curve from u to w covers D(u, w) = (u + w)/2 T(|w - u|).
A forward then a backward pass bounds the boundary speeds (rest at both ends), and each
piece then runs up to the highest peak that fits its length. Evaluation at any t is exact:
the table's phases are polynomials (t0, s0, v0, a0, jerk).

route_point = "load" (the waypoints are for the tracked point, not the axle): the
reference robot's heading obeys the offset point's zero dynamics th' = v_p sin(phi - th) /
(d cos alpha), integrated here (RK4, SAMPLE_DT_S) and tabulated with (v, w) linear between
samples. They are stable only for d cos alpha > 0 going forward (the load ahead of the
axle); behind it, or near the axle line, the loader refuses the route.

`kind = "timed"` files (t_s, x_m, y_m rows): a natural cubic spline through the rows in
time gives the route point's velocity and acceleration; (v, w) are sampled from it every
SAMPLE_DT_S and interpolated linearly, as for the load point.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from itertools import pairwise
from pathlib import Path

import numpy as np

from common.errors import ConfigError

ROUTE_KINDS: tuple[str, ...] = ("path", "timed")  # trajectory kinds whose start pose comes from the route
ROUTE_POINTS: tuple[str, ...] = ("axle", "load")
# Share of a corner's turn the two clothoids take (the arc takes the rest).
CLOTHOID_SHARE = 0.5
# A sharper corner than this has no blend that fits; a U-turn is two 90-degree corners.
MAX_TURN_DEG = 170.0
J_MAX_DEFAULT_MPS3 = 2.0  # when [trajectory] j_max_mps3 is left out
# Spacing of the sampled (v, w) tables of load-point routes and timed files.
SAMPLE_DT_S = 0.005
# Sampled tables hold one row per SAMPLE_DT_S: a route longer than this is refused.
MAX_SAMPLED_S = 3600.0
# route_point = "load" needs d cos(alpha) at least this (the zero dynamics' time constant
# is d cos(alpha) / v; below it w = v sin(phi - th) / (d cos alpha) grows without bound).
LOAD_MIN_DCA_M = 0.02
_GL_X, _GL_W = np.polynomial.legendre.leggauss(16)
_GL_NODES = tuple(float(x) for x in _GL_X)
_GL_WEIGHTS = tuple(float(w) for w in _GL_W)
_BISECT_STEPS = 80


@dataclass(frozen=True, kw_only=True)
class RouteLimits:
    v_max_mps: float
    a_max_mps2: float
    j_max_mps3: float
    a_lat_max_mps2: float
    w_max_radps: float


@dataclass(frozen=True, kw_only=True)
class PathPiece:
    """One piece of the blended path: kappa(s) = k0 + dk (s - s0) for s0 <= s < s0 + length."""

    s0_m: float
    length_m: float
    x0_m: float
    y0_m: float
    th0_rad: float  # tangent heading at s0
    k0_per_m: float
    dk_per_m2: float
    corner: int  # the waypoint index of the corner it belongs to, -1 for a straight


@dataclass(frozen=True, kw_only=True)
class Path2D:
    waypoints: tuple[tuple[float, float], ...]
    pieces: tuple[PathPiece, ...]
    length_m: float

    def _piece(self, s: float) -> PathPiece:
        i = bisect.bisect_right([p.s0_m for p in self.pieces], s) - 1
        return self.pieces[min(max(i, 0), len(self.pieces) - 1)]

    def heading(self, s: float) -> float:
        p = self._piece(s)
        u = min(max(s - p.s0_m, 0.0), p.length_m)
        return p.th0_rad + p.k0_per_m * u + 0.5 * p.dk_per_m2 * u * u

    def curvature(self, s: float) -> float:
        p = self._piece(s)
        u = min(max(s - p.s0_m, 0.0), p.length_m)
        return p.k0_per_m + p.dk_per_m2 * u

    def point(self, s: float) -> tuple[float, float]:
        p = self._piece(s)
        u = min(max(s - p.s0_m, 0.0), p.length_m)
        dx, dy = _integrate_heading(p.th0_rad, p.k0_per_m, p.dk_per_m2, u)
        return p.x0_m + dx, p.y0_m + dy

    def sample(self, step_m: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
        """(x, y) of the blended path every step_m of arc length (plots, tests)."""
        n = max(2, math.ceil(self.length_m / step_m) + 1)
        pts = [self.point(float(s)) for s in np.linspace(0.0, self.length_m, n)]
        a = np.asarray(pts)
        return a[:, 0], a[:, 1]


@dataclass(frozen=True, kw_only=True)
class VelocityTable:
    """(v(t), w(t)) as polynomial phases: row i holds for phases[i][0] <= t < phases[i+1][0].

    A phase row is (t0, s0, v0, a0, jerk, w0, wdot): with tau = t - t0,
    v = v0 + tau (a0 + jerk tau / 2), s = s0 + tau (v0 + tau (a0 / 2 + tau jerk / 6)),
    w = kappa(s) v + (w0 + wdot tau), kappa(s) = k0 + dk (s - s0') from the row of
    `kappa` (s0', k0, dk) that holds at s. The last phase row is the rest after the end
    (all zero but t0, s0). Path routes on the axle fill kappa and leave w0 = wdot = 0;
    sampled tables (load point, timed files) have jerk = 0 and kappa = ((0, 0, 0),).
    """

    phases: tuple[tuple[float, float, float, float, float, float, float], ...]
    kappa: tuple[tuple[float, float, float], ...]
    duration_s: float
    length_m: float

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """The two tables as float64 arrays (sim.batch_numba's kernel takes these)."""
        return np.asarray(self.phases, dtype=np.float64), np.asarray(self.kappa, dtype=np.float64)


def table_velocity(tab: VelocityTable) -> Callable[[float], tuple[float, float]]:
    """(v_r(t), w_r(t)) of a table. sim.batch_numba.table_vel repeats this arithmetic."""
    ph = tab.phases
    t0s = [r[0] for r in ph]
    kp = tab.kappa
    s0s = [r[0] for r in kp]

    def vel(t: float) -> tuple[float, float]:
        i = bisect.bisect_right(t0s, t) - 1
        if i < 0:
            i = 0
        t0, s0, v0, a0, jk, w0, wd = ph[i]
        tau = t - t0
        v = v0 + tau * (a0 + 0.5 * jk * tau)
        s = s0 + tau * (v0 + tau * (0.5 * a0 + tau * jk / 6.0))
        j = bisect.bisect_right(s0s, s) - 1
        if j < 0:
            j = 0
        ks, k0, dk = kp[j]
        kap = k0 + dk * (s - ks)
        return v, kap * v + (w0 + wd * tau)

    return vel


# --- geometry ----------------------------------------------------------------------------


def _integrate_heading(th0: float, k0: float, dk: float, u: float) -> tuple[float, float]:
    """(dx, dy) = integral over [0, u] of (cos, sin)(th0 + k0 s + dk s^2 / 2) ds."""
    if u <= 0.0:
        return 0.0, 0.0
    if dk == 0.0 and k0 == 0.0:
        return u * math.cos(th0), u * math.sin(th0)
    if dk == 0.0:
        th1 = th0 + k0 * u
        return (math.sin(th1) - math.sin(th0)) / k0, (math.cos(th0) - math.cos(th1)) / k0
    # Fresnel-type integral: composite 16-point Gauss-Legendre, panels of at most 0.1 rad of turn
    turn = abs(k0) * u + 0.5 * abs(dk) * u * u
    n = max(1, math.ceil(turn / 0.1))
    h = u / n
    sx = sy = 0.0
    for p in range(n):
        a = p * h
        for x, wt in zip(_GL_NODES, _GL_WEIGHTS, strict=True):
            s = a + 0.5 * h * (x + 1.0)
            th = th0 + k0 * s + 0.5 * dk * s * s
            sx += wt * math.cos(th)
            sy += wt * math.sin(th)
    return 0.5 * h * sx, 0.5 * h * sy


def _clothoid_end(length_m: float, radius_m: float) -> tuple[float, float]:
    """End point of a clothoid from curvature 0 to 1/radius over length (start at the origin, heading 0)."""
    return _integrate_heading(0.0, 0.0, 1.0 / (radius_m * length_m), length_m)


def corner_blend(turn_rad: float, radius_m: float) -> tuple[float, float, float]:
    """(clothoid length, arc length, tangent length) of the blend of a corner turning |turn_rad|."""
    a = abs(turn_rad)
    th_c = 0.5 * CLOTHOID_SHARE * a
    lc = 2.0 * radius_m * th_c
    la = radius_m * (a - 2.0 * th_c)
    xc, yc = _clothoid_end(lc, radius_m)
    # the arc's centre lies on the corner's bisector: (kx, R + p) from the blend's start
    kx = xc - radius_m * math.sin(th_c)
    ry = yc + radius_m * math.cos(th_c)
    return lc, la, kx + ry * math.tan(0.5 * a)


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def build_path(points: tuple[tuple[float, float], ...], radius_m: float, where: str) -> Path2D:
    """The blended path through `points` (errors name `where`, e.g. "file.toml:trajectory")."""
    n = len(points)
    legs: list[tuple[float, float, float]] = []  # (length, heading, index of its start)
    for i in range(n - 1):
        dx, dy = points[i + 1][0] - points[i][0], points[i + 1][1] - points[i][1]
        ln = math.hypot(dx, dy)
        if ln < 1e-6:
            raise ConfigError(f"{where}.points_m[{i + 1}]", list(points[i + 1]),
                              f"a waypoint at least 1e-6 m from the one before (waypoint {i})")
        legs.append((ln, math.atan2(dy, dx), i))
    turns = [0.0] + [_wrap(legs[i][1] - legs[i - 1][1]) for i in range(1, n - 1)] + [0.0]
    tan_len = [0.0] * n
    blends: list[tuple[float, float]] = [(0.0, 0.0)] * n
    for i in range(1, n - 1):
        if abs(turns[i]) > math.radians(MAX_TURN_DEG):
            raise ConfigError(f"{where}.points_m[{i}]", list(points[i]),
                              f"a turn of at most {MAX_TURN_DEG:g} deg (this corner turns "
                              f"{math.degrees(abs(turns[i])):.1f} deg); make a U-turn from two 90-degree corners")
        if abs(turns[i]) < 1e-9:
            continue
        lc, la, tl = corner_blend(turns[i], radius_m)
        avail = 0.5 * min(legs[i - 1][0], legs[i][0])
        if tl > avail:
            raise ConfigError(
                f"{where}.points_m[{i}]", list(points[i]),
                f"a corner whose blend fits half of each leg it shares: waypoint {i} "
                f"(turn {math.degrees(turns[i]):.1f} deg, corner_radius_m {radius_m:g}) needs {tl:.3f} m "
                f"of each leg, {avail:.3f} m available; move the waypoints apart or lower corner_radius_m")
        tan_len[i] = tl
        blends[i] = (lc, la)
    pieces: list[PathPiece] = []
    s = 0.0

    def add(ln: float, x: float, y: float, th: float, k0: float, dk: float, corner: int) -> None:
        nonlocal s
        if ln > 1e-12:
            pieces.append(PathPiece(s0_m=s, length_m=ln, x0_m=x, y0_m=y, th0_rad=th,
                                    k0_per_m=k0, dk_per_m2=dk, corner=corner))
            s += ln

    for i, (ln, hd, _) in enumerate(legs):
        c, sn = math.cos(hd), math.sin(hd)
        a0, a1 = tan_len[i], tan_len[i + 1]
        x0, y0 = points[i][0] + a0 * c, points[i][1] + a0 * sn
        add(ln - a0 - a1, x0, y0, hd, 0.0, 0.0, -1)
        j = i + 1
        if j < n - 1 and tan_len[j] > 0.0:
            lc, la = blends[j]
            sg = 1.0 if turns[j] > 0 else -1.0
            k = sg / radius_m
            x, y = points[j][0] - a1 * c, points[j][1] - a1 * sn
            th = hd
            for plen, k0, dk in ((lc, 0.0, k / lc), (la, k, 0.0), (lc, k, -k / lc)):
                add(plen, x, y, th, k0, dk, j)
                dx, dy = _integrate_heading(th, k0, dk, plen)
                x, y = x + dx, y + dy
                th = th + k0 * plen + 0.5 * dk * plen * plen
    return Path2D(waypoints=tuple(points), pieces=tuple(pieces), length_m=s)


# --- time parameterisation ----------------------------------------------------------------


def scurve_time_s(dv: float, lim: RouteLimits) -> float:
    """Duration of a jerk-limited speed change by dv >= 0 from a = 0 to a = 0."""
    a, j = lim.a_max_mps2, lim.j_max_mps3
    if dv <= a * a / j:
        return 2.0 * math.sqrt(dv / j)
    return dv / a + a / j


def scurve_dist_m(u: float, w: float, lim: RouteLimits) -> float:
    """D(u, w): distance of the S-curve from speed u to w (point-symmetric: the mean speed times T)."""
    return 0.5 * (u + w) * scurve_time_s(abs(w - u), lim)


def _scurve_phases(u: float, w: float, lim: RouteLimits) -> list[tuple[float, float]]:
    """(duration, jerk) phases of the S-curve from u to w."""
    dv = abs(w - u)
    if dv <= 0.0:
        return []
    sg = 1.0 if w > u else -1.0
    a, j = lim.a_max_mps2, lim.j_max_mps3
    if dv <= a * a / j:
        ta = math.sqrt(dv / j)
        return [(ta, sg * j), (ta, -sg * j)]
    t1 = a / j
    return [(t1, sg * j), (dv / a - t1, 0.0), (t1, -sg * j)]


def _reach(u: float, hi: float, length: float, lim: RouteLimits) -> float:
    """The highest w in [u, hi] with D(u, w) <= length."""
    if scurve_dist_m(u, hi, lim) <= length:
        return hi
    lo = u
    for _ in range(_BISECT_STEPS):
        mid = 0.5 * (lo + hi)
        if scurve_dist_m(u, mid, lim) <= length:
            lo = mid
        else:
            hi = mid
    return lo


def _peak(u: float, w: float, cap: float, length: float, lim: RouteLimits) -> float:
    """The highest p in [max(u, w), cap] with D(u, p) + D(p, w) <= length."""
    lo = max(u, w)

    def fits(p: float) -> bool:
        return scurve_dist_m(u, p, lim) + scurve_dist_m(p, w, lim) <= length

    if fits(cap):
        return cap
    hi = cap
    for _ in range(_BISECT_STEPS):
        mid = 0.5 * (lo + hi)
        if fits(mid):
            lo = mid
        else:
            hi = mid
    return lo


@dataclass(frozen=True, kw_only=True)
class SpeedPiece:
    length_m: float
    cap_mps: float


def speed_pieces(path: Path2D, lim: RouteLimits, radius_m: float) -> list[SpeedPiece]:
    """A straight (cap v_max) or a whole corner (cap of its arc) per piece."""
    arc_cap = min(lim.v_max_mps, math.sqrt(lim.a_lat_max_mps2 * radius_m), lim.w_max_radps * radius_m)
    out: list[SpeedPiece] = []
    prev = -2
    for p in path.pieces:
        cap = lim.v_max_mps if p.corner < 0 else arc_cap
        if p.corner >= 0 and p.corner == prev:
            last = out[-1]
            out[-1] = SpeedPiece(length_m=last.length_m + p.length_m, cap_mps=cap)
        else:
            out.append(SpeedPiece(length_m=p.length_m, cap_mps=cap))
        prev = p.corner
    return out


def build_profile(path: Path2D, lim: RouteLimits, radius_m: float) -> VelocityTable:
    """The jerk-limited speed profile along the path (module docstring) as a phase table."""
    pcs = speed_pieces(path, lim, radius_m)
    m = len(pcs)
    b = [0.0] * (m + 1)
    for i in range(1, m):
        b[i] = min(pcs[i - 1].cap_mps, pcs[i].cap_mps)
    for i in range(m):  # forward: what accelerating from b[i] reaches
        b[i + 1] = _reach(b[i], b[i + 1], pcs[i].length_m, lim) if b[i + 1] > b[i] else b[i + 1]
    for i in range(m - 1, -1, -1):  # backward: what braking to b[i + 1] allows
        b[i] = _reach(b[i + 1], b[i], pcs[i].length_m, lim) if b[i] > b[i + 1] else b[i]
    seq: list[tuple[float, float]] = []  # (duration, jerk); None-jerk cruise encoded with jerk 0
    cruise: list[tuple[int, float]] = []  # (index into seq, speed) of each cruise phase
    for i, pc in enumerate(pcs):
        u, w = b[i], b[i + 1]
        p = _peak(u, w, pc.cap_mps, pc.length_m, lim)
        seq += _scurve_phases(u, p, lim)
        rest = pc.length_m - scurve_dist_m(u, p, lim) - scurve_dist_m(p, w, lim)
        if rest > 0.0 and p > 0.0:
            cruise.append((len(seq), p))
            seq.append((rest / p, 0.0))
        seq += _scurve_phases(p, w, lim)
    rows: list[tuple[float, float, float, float, float, float, float]] = []
    t = s = v = a = 0.0
    for dur, jk in seq:
        if dur <= 0.0:
            continue
        rows.append((t, s, v, a, jk, 0.0, 0.0))
        s = s + dur * (v + dur * (0.5 * a + dur * jk / 6.0))
        v = v + dur * (a + 0.5 * jk * dur)
        a = a + jk * dur
        t = t + dur
        if abs(a) < 1e-9 * lim.a_max_mps2:
            a = 0.0  # an S-curve ends at a = 0 exactly (float rounding of the jerk phases aside)
        v = max(v, 0.0)
    rows.append((t, s, 0.0, 0.0, 0.0, 0.0, 0.0))
    kappa = tuple((p.s0_m, p.k0_per_m, p.dk_per_m2) for p in path.pieces) or ((0.0, 0.0, 0.0),)
    return VelocityTable(phases=tuple(rows), kappa=kappa, duration_s=t, length_m=path.length_m)


def profile_state(tab: VelocityTable, t: float) -> tuple[float, float, float, float]:
    """(s, v, a, jerk) of a phase table at t (tests and reports)."""
    t0s = [r[0] for r in tab.phases]
    i = max(0, bisect.bisect_right(t0s, t) - 1)
    t0, s0, v0, a0, jk, _, _ = tab.phases[i]
    tau = t - t0
    return (s0 + tau * (v0 + tau * (0.5 * a0 + tau * jk / 6.0)), v0 + tau * (a0 + 0.5 * jk * tau),
            a0 + jk * tau, jk)


# --- sampled tables: the load point, timed files -------------------------------------------


PointVelocity = Callable[[float], tuple[float, float, float, float]]  # t -> (x', y', x'', y'')


def _sampled_table(vw: list[tuple[float, float]], ts: list[float], length_m: float) -> VelocityTable:
    rows: list[tuple[float, float, float, float, float, float, float]] = []
    for k in range(len(ts) - 1):
        dt = ts[k + 1] - ts[k]
        (v0, w0), (v1, w1) = vw[k], vw[k + 1]
        rows.append((ts[k], 0.0, v0, (v1 - v0) / dt, 0.0, w0, (w1 - w0) / dt))
    rows.append((ts[-1], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    return VelocityTable(phases=tuple(rows), kappa=((0.0, 0.0, 0.0),), duration_s=ts[-1], length_m=length_m)


def _grid(t_end: float) -> list[float]:
    n = max(1, math.ceil(t_end / SAMPLE_DT_S - 1e-9))
    return [min(k * SAMPLE_DT_S, t_end) for k in range(n)] + [t_end]


def check_load_point(d_m: float, alpha_rad: float, where: str) -> None:
    """route_point = "load" is refused when the offset point's zero dynamics are unstable."""
    dca = d_m * math.cos(alpha_rad)
    if dca < LOAD_MIN_DCA_M:
        raise ConfigError(
            f"{where}.route_point", "load",
            f'"axle" for this load: "load" needs d cos(alpha) >= {LOAD_MIN_DCA_M:g} m (the load ahead of the '
            f"axle), here {dca:.3f} m; behind the axle going forward the heading's zero dynamics are "
            "unstable, and near the axle line w = v sin(phi - theta) / (d cos alpha) has no bound")


def load_point_table(pdot: PointVelocity, t_end: float, th0: float, d_m: float, alpha_rad: float,
                     length_m: float) -> VelocityTable:
    """(v, w) of the reference robot whose tracked point moves with velocity pdot(t): the
    heading's zero dynamics th' = (-sin th x' + cos th y') / dca integrated by RK4 at
    SAMPLE_DT_S / 4, (v, w) sampled every SAMPLE_DT_S."""
    dca, dsa = d_m * math.cos(alpha_rad), d_m * math.sin(alpha_rad)

    def vw(t: float, th: float) -> tuple[float, float]:
        xd, yd, _, _ = pdot(t)
        c, s = math.cos(th), math.sin(th)
        w = (-s * xd + c * yd) / dca
        return c * xd + s * yd + w * dsa, w

    ts = _grid(t_end)
    out: list[tuple[float, float]] = []
    th = th0
    for k, t in enumerate(ts):
        out.append(vw(t, th))
        if k == len(ts) - 1:
            break
        n_sub = 4
        h = (ts[k + 1] - t) / n_sub
        for j in range(n_sub):
            tj = t + j * h
            k1 = vw(tj, th)[1]
            k2 = vw(tj + 0.5 * h, th + 0.5 * h * k1)[1]
            k3 = vw(tj + 0.5 * h, th + 0.5 * h * k2)[1]
            k4 = vw(tj + h, th + h * k3)[1]
            th = th + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return _sampled_table(out, ts, length_m)


def path_point_velocity(path: Path2D, tab: VelocityTable) -> PointVelocity:
    """The path point's world velocity at t under a phase table (x'' and y'' from v' and kappa)."""

    def pv(t: float) -> tuple[float, float, float, float]:
        s, v, a, _ = profile_state(tab, t)
        s = min(max(s, 0.0), path.length_m)
        if t >= tab.duration_s:
            v = a = 0.0
        ph, k = path.heading(s), path.curvature(s)
        c, sn = math.cos(ph), math.sin(ph)
        return v * c, v * sn, a * c - v * v * k * sn, a * sn + v * v * k * c

    return pv


# --- timed files --------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class CubicSpline2D:
    """Natural cubic spline x(t), y(t) through the rows (second derivatives at the knots)."""

    t: tuple[float, ...]
    x: tuple[float, ...]
    y: tuple[float, ...]
    mx: tuple[float, ...]
    my: tuple[float, ...]

    def eval(self, t: float) -> tuple[float, float, float, float, float, float]:
        """(x, y, x', y', x'', y'') at t (clamped to the rows' span)."""
        ts = self.t
        t = min(max(t, ts[0]), ts[-1])
        i = min(max(bisect.bisect_right(ts, t) - 1, 0), len(ts) - 2)
        h = ts[i + 1] - ts[i]
        a, b = (ts[i + 1] - t) / h, (t - ts[i]) / h
        out: list[float] = []
        for q, m in ((self.x, self.mx), (self.y, self.my)):
            p = a * q[i] + b * q[i + 1] + ((a**3 - a) * m[i] + (b**3 - b) * m[i + 1]) * h * h / 6.0
            d1 = (q[i + 1] - q[i]) / h + ((1.0 - 3.0 * a * a) * m[i] + (3.0 * b * b - 1.0) * m[i + 1]) * h / 6.0
            d2 = a * m[i] + b * m[i + 1]
            out += [p, d1, d2]
        return out[0], out[3], out[1], out[4], out[2], out[5]


def _natural_m(t: list[float], q: list[float]) -> list[float]:
    """Second derivatives of the natural cubic spline (Thomas algorithm; M = 0 at both ends)."""
    n = len(t)
    if n < 3:
        return [0.0] * n
    sub, dia, sup, rhs = [0.0] * n, [1.0] * n, [0.0] * n, [0.0] * n
    for i in range(1, n - 1):
        h0, h1 = t[i] - t[i - 1], t[i + 1] - t[i]
        sub[i], dia[i], sup[i] = h0 / 6.0, (h0 + h1) / 3.0, h1 / 6.0
        rhs[i] = (q[i + 1] - q[i]) / h1 - (q[i] - q[i - 1]) / h0
    for i in range(1, n):
        f = sub[i] / dia[i - 1]
        dia[i] -= f * sup[i - 1]
        rhs[i] -= f * rhs[i - 1]
    m = [0.0] * n
    m[-1] = rhs[-1] / dia[-1]
    for i in range(n - 2, -1, -1):
        m[i] = (rhs[i] - sup[i] * m[i + 1]) / dia[i]
    return m


def read_csv_rows(path: Path, n_cols: int, names: str) -> list[tuple[int, list[float]]]:
    """(line number, values) of a CSV file of `n_cols` numbers a row; an optional header line."""
    if not path.is_file():
        raise ConfigError(str(path), "<missing>", f"an existing CSV file with rows {names}")
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except UnicodeDecodeError:
        raise ConfigError(path.name, "<binary>", f"a UTF-8 CSV file with rows {names}") from None
    rows: list[tuple[int, list[float]]] = []
    for ln, text in enumerate(lines, start=1):
        cells = [c.strip() for c in text.split(",")]
        if not text.strip() or text.lstrip().startswith("#"):
            continue
        try:
            vals = [float(c) for c in cells]
        except ValueError:
            if not rows and ln == 1:
                continue  # the header
            raise ConfigError(f"{path.name}:row {ln}", text, f"{n_cols} numbers {names}") from None
        if len(vals) != n_cols or not all(math.isfinite(v) and abs(v) <= 1e4 for v in vals):
            raise ConfigError(f"{path.name}:row {ln}", text, f"{n_cols} finite numbers {names}, each in [-1e4, 1e4]")
        rows.append((ln, vals))
    return rows


@dataclass(frozen=True, kw_only=True)
class TimedRoute:
    spline: CubicSpline2D
    lines: tuple[int, ...]  # file line of each row
    duration_s: float
    length_m: float  # polyline length through the rows


def build_timed(path: Path, lim: RouteLimits) -> TimedRoute:
    """A timed file's spline, checked row by row against the limits (errors name the row)."""
    rows = read_csv_rows(path, 3, "t_s,x_m,y_m")
    name = path.name
    if len(rows) < 2:
        raise ConfigError(name, f"{len(rows)} rows", "at least 2 rows t_s,x_m,y_m")
    if rows[0][1][0] != 0.0:
        raise ConfigError(f"{name}:row {rows[0][0]}", rows[0][1][0], "t_s = 0 in the first row")
    for (_, a), (ln, b) in pairwise(rows):
        if not b[0] > a[0] + 1e-6:
            raise ConfigError(f"{name}:row {ln}", b[0], f"t_s increasing: more than the row before's {a[0]:g} s + 1e-6")
    if rows[-1][1][0] > MAX_SAMPLED_S:
        raise ConfigError(f"{name}:row {rows[-1][0]}", rows[-1][1][0], f"t_s at most {MAX_SAMPLED_S:g}")
    t = [r[1][0] for r in rows]
    x = [r[1][1] for r in rows]
    y = [r[1][2] for r in rows]
    sp = CubicSpline2D(t=tuple(t), x=tuple(x), y=tuple(y), mx=tuple(_natural_m(t, x)), my=tuple(_natural_m(t, y)))
    lines = tuple(r[0] for r in rows)
    # checked at each row and at the quarter points between rows; a violation names the row before
    for i in range(len(t) - 1):
        for f in (0.0, 0.25, 0.5, 0.75):
            tt = t[i] + f * (t[i + 1] - t[i])
            _, _, xd, yd, xdd, ydd = sp.eval(tt)
            v = math.hypot(xd, yd)
            at = (xd * xdd + yd * ydd) / v if v > 1e-9 else math.hypot(xdd, ydd)
            cross = xd * ydd - yd * xdd
            alat = abs(cross) / v if v > 1e-9 else 0.0
            w = abs(cross) / (v * v) if v > 1e-3 else 0.0
            for val, lim_v, what, key in ((v, lim.v_max_mps, "speed", "v_max_mps"),
                                          (abs(at), lim.a_max_mps2, "acceleration", "a_max_mps2"),
                                          (alat, lim.a_lat_max_mps2, "lateral acceleration", "a_lat_max_mps2"),
                                          (w, lim.w_max_radps, "yaw rate (speed x curvature)", "w_max_radps")):
                if val > lim_v * (1.0 + 1e-9):
                    raise ConfigError(
                        f"{name}:row {lines[i]}", f"{what} {val:.4g} at t = {tt:.3f} s",
                        f"at most trajectory.{key} = {lim_v:g} (the spline through the rows; move rows apart in time)")
    length = sum(math.hypot(x[i + 1] - x[i], y[i + 1] - y[i]) for i in range(len(t) - 1))
    return TimedRoute(spline=sp, lines=lines, duration_s=t[-1], length_m=length)


def timed_point_velocity(tr: TimedRoute) -> PointVelocity:
    def pv(t: float) -> tuple[float, float, float, float]:
        _, _, xd, yd, xdd, ydd = tr.spline.eval(t)
        return xd, yd, xdd, ydd

    return pv


def first_heading(xs: tuple[float, ...], ys: tuple[float, ...]) -> float:
    """Direction of the first displacement from the first row (the start heading at rest)."""
    for i in range(1, len(xs)):
        dx, dy = xs[i] - xs[0], ys[i] - ys[0]
        if math.hypot(dx, dy) > 1e-9:
            return math.atan2(dy, dx)
    return 0.0


def axle_point_table(pdot: PointVelocity, t_end: float, length_m: float) -> VelocityTable:
    """(v, w) of a unicycle (the axle point) moving with pdot(t): v = |p'|, w = (p' x p'') / |p'|^2
    (0 below 1 mm/s, where the heading is held)."""
    ts = _grid(t_end)
    out: list[tuple[float, float]] = []
    for t in ts:
        xd, yd, xdd, ydd = pdot(t)
        v = math.hypot(xd, yd)
        out.append((v, (xd * ydd - yd * xdd) / (v * v) if v > 1e-3 else 0.0))
    return _sampled_table(out, ts, length_m)


# --- what sim.scenario keeps ----------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class Route:
    """A route as sim.scenario keeps it: the table the reference evaluates, its start pose
    (the reference robot's COM point) and what plots and `ddmr scenario check` show."""

    table: VelocityTable
    x0_m: float
    y0_m: float
    theta0_rad: float
    waypoints: tuple[tuple[float, float], ...]  # the path's waypoints or the timed rows (x, y)
    path: Path2D | None = field(default=None)  # the blended path (kind = "path")
    route_point: str = "axle"

    def drawn_path(self) -> tuple[np.ndarray, np.ndarray]:
        """(x, y) of the route the waypoints describe: the blended path or the timed rows."""
        if self.path is not None:
            return self.path.sample()
        a = np.asarray(self.waypoints)
        return a[:, 0], a[:, 1]

    def peak_curvature_per_m(self) -> float:
        if self.path is not None:
            return max((max(abs(p.k0_per_m), abs(p.k0_per_m + p.dk_per_m2 * p.length_m)) for p in self.path.pieces),
                       default=0.0)
        vel = table_velocity(self.table)
        best = 0.0
        for r in self.table.phases:
            v, w = vel(r[0])
            if v > 1e-3:
                best = max(best, abs(w) / v)
        return best


def route_figures(route: Route) -> dict[str, object]:
    """Length, duration and peaks of a route (`ddmr scenario check`): the speed and
    acceleration of its (v, w) table at the phase ends (extremes of a phase's linear a and
    monotone v), the path's curvature, the yaw rate on a 1 ms sampling."""
    ph = route.table.phases
    v_pk = a_pk = 0.0
    for r, nxt in pairwise(ph):
        dur = nxt[0] - r[0]
        v_end = r[2] + dur * (r[3] + 0.5 * r[4] * dur)
        v_pk = max(v_pk, abs(r[2]), abs(v_end))
        a_pk = max(a_pk, abs(r[3]), abs(r[3] + r[4] * dur))
    vel = table_velocity(route.table)
    n = max(2, int(route.table.duration_s / 0.001) + 1)
    w_pk = max(abs(vel(float(t))[1]) for t in np.linspace(0.0, route.table.duration_s, n))
    return {"route_point": route.route_point, "length_m": route.table.length_m,
            "duration_s": route.table.duration_s, "waypoints": len(route.waypoints), "peak_speed_mps": v_pk,
            "peak_accel_mps2": a_pk, "peak_curvature_per_m": route.peak_curvature_per_m(), "peak_yaw_rate_radps": w_pk}


def axle_start(x_m: float, y_m: float, th: float, d_m: float, alpha_rad: float) -> tuple[float, float, float]:
    """The COM-point pose of a robot whose axle midpoint P_o is at (x, y) with heading th
    (S(q)'s offset: COM = P_o + d (cos(th + alpha), sin(th + alpha)))."""
    return x_m + d_m * math.cos(th + alpha_rad), y_m + d_m * math.sin(th + alpha_rad), th


def path_route(points: tuple[tuple[float, float], ...], lim: RouteLimits, radius_m: float, route_point: str,
               d_m: float, alpha_rad: float, where: str) -> Route:
    path = build_path(points, radius_m, where)
    prof = build_profile(path, lim, radius_m)
    th0 = path.pieces[0].th0_rad
    x, y = points[0]
    if route_point == "axle" or d_m < 1e-9:
        x0, y0, t0 = axle_start(x, y, th0, d_m, alpha_rad)
        return Route(table=prof, x0_m=x0, y0_m=y0, theta0_rad=t0, waypoints=points, path=path, route_point=route_point)
    check_load_point(d_m, alpha_rad, where)
    if prof.duration_s > MAX_SAMPLED_S:
        raise ConfigError(f"{where}.route_point", "load",
                          f"a route of at most {MAX_SAMPLED_S:g} s for the load point (this one takes "
                          f"{prof.duration_s:.0f} s)")
    tab = load_point_table(path_point_velocity(path, prof), prof.duration_s, th0, d_m, alpha_rad, path.length_m)
    return Route(table=tab, x0_m=x, y0_m=y, theta0_rad=th0, waypoints=points, path=path, route_point=route_point)


def timed_route(file: Path, lim: RouteLimits, route_point: str, d_m: float, alpha_rad: float, where: str) -> Route:
    tr = build_timed(file, lim)
    sp = tr.spline
    th0 = first_heading(sp.x, sp.y)
    pts = tuple(zip(sp.x, sp.y, strict=True))
    pv = timed_point_velocity(tr)
    if route_point == "axle" or d_m < 1e-9:
        x0, y0, t0 = axle_start(sp.x[0], sp.y[0], th0, d_m, alpha_rad)
        return Route(table=axle_point_table(pv, tr.duration_s, tr.length_m), x0_m=x0, y0_m=y0, theta0_rad=t0,
                     waypoints=pts, route_point=route_point)
    check_load_point(d_m, alpha_rad, where)
    tab = load_point_table(pv, tr.duration_s, th0, d_m, alpha_rad, tr.length_m)
    return Route(table=tab, x0_m=sp.x[0], y0_m=sp.y[0], theta0_rad=th0, waypoints=pts, route_point=route_point)
