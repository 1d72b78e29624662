"""The numba engine of sim.batch: one compiled loop over all ticks (optional extra `fast`).

sim.batch sets a run up (the same _BatchPlant / _BatchReference / _BatchController
construction, so every derived constant is computed by the same numpy code) and hands
the per-lane values to `_run_lanes`, which steps blocks of LANE_BLOCK lanes tick by tick,
every operation in the numpy path's order (no fastmath: no reassociation, no fused
multiply-add). Lanes are independent, so how they are grouped changes no bit.

Speed (docs/PERFORMANCE.md): each phase of a tick (counts, PLL, odometry, the ESO, the SMC,
the metrics; each RK4 stage of each plant substep) is a loop over the block's lanes, so
that LLVM vectorises the arithmetic (SIMD lanes compute exactly what scalar code does: the
same IEEE operations, no contraction). libm's calls (cos, sin, tanh, pow, hypot) cannot be
vectorised without changing bits, so they run in scalar loops of their own, and the
branches that avoid them (tanh = +-1 past |x| >= 22, rk4.rotate's small angle) are taken
per lane: a vector loop counts the lanes that need libm and a scalar loop calls it for
those only. Keep each vector loop to a few arrays: past ~10 LLVM gives up on the alias
checks and leaves the loop scalar. The SIMD only ever covers +, -, *, /, compares and
selects. numba's SVML (icc_rt with an SVML-patched llvmlite) would vectorise the libm loops
with its own cos and sin, other bits: it is off in the pip wheels this project installs,
and tests/sim's bit-equality tests would catch it where it is on.

Where the two engines differ: numpy's tanh and power (SIMD implementations) differ from
libm's by an ulp on some arguments; this engine calls libm, as the scalar simulator
does. cos, sin, sqrt, hypot, fmod, floor and the arithmetic agree bit for bit.
tests/sim/test_batch_numba.py states what that means for encoder counts and traces.

Events (sim.events): the numpy set-up gives each segment's per-lane dynamics (`seg_d`) and
its push and slope (`seg_s`); the kernel applies them in `events_due`, compiled apart so
that a run without events steps the same small loop as before.

Compilation (~seconds) happens once per process, cached on disk (numba's cache=True:
beside this file, or in the user's cache directory when the install is read-only).
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

try:  # the optional extra: pip install ddmr-hil[fast]
    import numba
except ImportError:  # pragma: no cover - exercised where numba is absent
    numba = None  # type: ignore[assignment]

from sim import events, rk4
from sim.controller_api import ENCODER_MODULUS
from sim.metrics import SETTLE_THRESHOLD_M

AVAILABLE = numba is not None

# per-lane float parameters: columns of `fp` (N x len(FP))
FP: tuple[str, ...] = (
    # plant (true robot)
    "r", "ir", "b", "M1", "M2", "dg", "ag", "dsg", "dcg", "x0", "y0", "th0", "v0", "w0", "load_step",
    "tq_max", "inv_iw",
    # reference robot and trajectory
    "rx0", "ry0", "rth0", "tv", "tw", "tamp", "tperiod",
    # controller (nominal robot, gains, estimator)
    "cr", "cb", "cal", "lim", "cpr", "rpc", "mpc", "xo0", "yo0", "tho0", "pll_a", "pll_b",
    "b01", "b02", "beta1", "beta2", "esig", "edel", "elin", "ssig", "sdel", "slin",
    "h1", "h2", "h3", "ilim", "kp", "ki", "k1", "k2", "k3", "bl", "h3bl",
)
# the dynamics a load and the events change (irm = 1/(r m), irJ = 1/(r J), rmr/rml = r mu_t N; then the
# external force's m, J, m1 + ml, d sin a, d cos a): per segment and lane, columns of `seg_d`, the
# loaded robot's in 0..NDYN-1, the unloaded's in NDYN..2 NDYN-1, g sin(slope) in 2 NDYN
DYN = ("rf_r", "rf_l", "irm", "irJ", "bm", "bp", "rmr", "rml", "m", "J", "mb", "dsa", "dca")
NDYN = len(DYN)
D_GS = 2 * NDYN
# scalar floats of `gf`
GF: tuple[str, ...] = ("dt", "outer_dt", "h", "hh", "h6", "inv_eps", "dist_amp", "dist_om", "dist_t0",
                       "ref_h", "win_start")
# scalar ints of `gi`
GI: tuple[str, ...] = ("n_ticks", "n_sub", "ref_sub", "n_inner", "baseline", "pll", "traj", "record", "shared",
                       "ilim", "traction", "events")
# rows of the kernel's per-lane outputs: out_f sum_sq, max_err, max_u, sum_du, div_at, sum_du2;
# out_i last_above, n_sat, then the substeps limited (ilim r/l, slip r/l). The kernel runs
# without bounds checks: every caller sizes them from these.
N_OUT_F = 6
N_OUT_I = 6
TRAJ_KINDS = ("circle", "line", "figure8", "table")  # "table": sim.route's phase table (kinds path, timed)
NO_TABLE_PHASES = np.zeros((1, 7))  # the kernel's table arguments when the trajectory has none
NO_TABLE_KAPPA = np.zeros((1, 3))


def traj_code(kind: str) -> int:
    """The kernel's trajectory code of a sim.scenario trajectory kind."""
    return TRAJ_KINDS.index("table" if kind in ("path", "timed") else kind)

_KERNEL: Any = None
COMPILE_S: float | None = None  # seconds the first call of this process took to compile or load
SETTLE_M = SETTLE_THRESHOLD_M
LANE_BLOCK = 128  # lanes stepped together, tick by tick: the vector loops' length (16 left them mostly scalar)


def _inline(fn: Any) -> Any:
    """numba.njit(inline="always") for the kernel's helpers (plain functions without numba)."""
    return numba.njit(inline="always", error_model="numpy")(fn) if numba is not None else fn


MOD = ENCODER_MODULUS
HALF = ENCODER_MODULUS // 2
TWO_PI = 2.0 * math.pi
ix = {name: i for i, name in enumerate(FP)}
gx = {name: i for i, name in enumerate(GF)}
gix = {name: i for i, name in enumerate(GI)}
# column indices (numba freezes module globals as compile-time constants)
(P_R, P_IR, P_B, P_M1, P_M2, P_DG, P_AG, P_DSG, P_DCG, P_X0, P_Y0, P_TH0, P_V0, P_W0, P_LS, P_TQMAX, P_IIW) = (
    ix[k] for k in ("r", "ir", "b", "M1", "M2", "dg", "ag", "dsg", "dcg", "x0", "y0", "th0", "v0", "w0", "load_step",
                    "tq_max", "inv_iw"))
(P_RX0, P_RY0, P_RTH0, P_TV, P_TW, P_TAMP, P_TPER) = (
    ix[k] for k in ("rx0", "ry0", "rth0", "tv", "tw", "tamp", "tperiod"))
(P_CR, P_CB, P_CAL, P_LIM, P_CPR, P_RPC, P_MPC, P_XO0, P_YO0, P_THO0, P_PA, P_PB) = (
    ix[k] for k in ("cr", "cb", "cal", "lim", "cpr", "rpc", "mpc", "xo0", "yo0", "tho0", "pll_a", "pll_b"))
(P_B01, P_B02, P_BETA1, P_BETA2, P_ESIG, P_EDEL, P_ELIN, P_SSIG, P_SDEL, P_SLIN) = (
    ix[k] for k in ("b01", "b02", "beta1", "beta2", "esig", "edel", "elin", "ssig", "sdel", "slin"))
(P_H1, P_H2, P_H3, P_ILIM, P_KP, P_KI, P_K1, P_K2, P_K3, P_BL, P_H3BL) = (
    ix[k] for k in ("h1", "h2", "h3", "ilim", "kp", "ki", "k1", "k2", "k3", "bl", "h3bl"))
(G_DT, G_ODT, G_H, G_HH, G_H6, G_EPS, G_DAMP, G_DOM, G_DT0, G_RH, G_WIN) = (gx[k] for k in GF)
(I_NT, I_NSUB, I_RSUB, I_NIN, I_BASE, I_PLL, I_TRAJ, I_REC, I_SHARED, I_ILIM, I_TRAC, I_EV) = (gix[k] for k in GI)



qdot = _inline(rk4.qdot)  # S(q) V from the heading's (cos, sin)
external_accel = _inline(events.external_accel)  # the push's and the slope's accelerations
rotate = _inline(rk4.rotate)  # a stage heading's (cos, sin) from the first's


@_inline
def pose_stages(x: float, y: float, th: float, v: float, w: float, v2: float, w2: float, v3: float, w3: float,
                v4: float, w4: float, h: float, dsa: float, dca: float) -> tuple[float, float, float, float, float]:
    """sim.rk4._pose_stages with math's cos/sin and rotate, operation for operation."""
    hh = 0.5 * h
    h6 = h / 6.0
    c1, s1 = math.cos(th), math.sin(th)
    c2, s2 = rotate(c1, s1, hh * w, th + hh * w)
    c3, s3 = rotate(c1, s1, hh * w2, th + hh * w2)
    c4, s4 = rotate(c1, s1, h * w3, th + h * w3)
    x1, y1 = qdot(c1, s1, v, w, dsa, dca)
    x2, y2 = qdot(c2, s2, v2, w2, dsa, dca)
    x3, y3 = qdot(c3, s3, v3, w3, dsa, dca)
    x4, y4 = qdot(c4, s4, v4, w4, dsa, dca)
    kv = v + 2.0 * v2 + 2.0 * v3 + v4
    kw = w + 2.0 * w2 + 2.0 * w3 + w4
    return (x + h6 * (x1 + 2.0 * x2 + 2.0 * x3 + x4), y + h6 * (y1 + 2.0 * y2 + 2.0 * y3 + y4),
            th + h6 * kw, kv, kw)


@_inline
def tanh(x: float) -> float:
    # libm's tanh is exactly +-1.0 for |x| >= 22 (the correctly rounded value; glibc
    # and musl return the constant there): skip the call on most friction evaluations
    if abs(x) >= 22.0:
        return math.copysign(1.0, x)
    return math.tanh(x)


@_inline
def fal(e: float, sigma: float, delta: float, lin: float) -> float:  # sim.batch._fal
    if e >= -delta and e <= delta:
        return e / lin
    out = abs(e) ** sigma
    if e < 0.0:
        out = -out
    return out


@_inline
def fal_lanes(m: int, e_a: Any, out: Any, pb: Any, c_sig: int, c_del: int, c_lin: int) -> None:
    """out[j] = fal(e_a[j], ...) for lanes 0..m-1 with the block's parameter rows c_sig,
    c_del, c_lin: e / lin in a vector loop, then the lanes past delta through pow."""
    slow = 0
    for j in range(m):
        e = e_a[j]
        delta = pb[c_del, j]
        out[j] = e / pb[c_lin, j]
        if not (e >= -delta and e <= delta):
            slow += 1
    if slow:
        for j in range(m):
            e = e_a[j]
            delta = pb[c_del, j]
            if not (e >= -delta and e <= delta):
                out[j] = fal(e, pb[c_sig, j], delta, pb[c_lin, j])


@_inline
def sign(x: float) -> float:  # np.sign
    if x > 0.0:
        return 1.0
    if x < 0.0:
        return -1.0
    return x  # 0.0, -0.0 or NaN


@_inline
def clip(x: float, lo: float, hi: float) -> float:  # np.clip (NaN stays NaN)
    if x > hi:
        return hi
    if x < lo:
        return lo
    return x


@_inline
def switching(s: float, h3: float, bl: float, h3bl: float) -> float:  # sim.smc.SmcChannel.switching
    if bl > 0.0:
        return h3bl * clip(s, -bl, bl)
    return h3 * sign(s)


@_inline
def smc_lanes(m: int, eps_a: Any, f_a: Any, int_a: Any, dot_p: Any, x2: Any, sat_prev: Any, pb: Any, c_b0: int,
              dt: float, out: Any) -> None:
    """One SMC channel (sim.smc.SmcChannel.update) for lanes 0..m-1: eps_a the velocity error,
    f_a its fal, int_a the integral (frozen on lanes that saturated last tick, then clamped),
    dot_p the reference acceleration, x2 the ESO's disturbance estimate, c_b0 the row of the
    channel's b0; out the channel's voltage."""
    for j in range(m):
        ilim = pb[P_ILIM, j]
        h1 = pb[P_H1, j]
        f = f_a[j]
        i = int_a[j]
        if not sat_prev[j]:
            i = i + dt * f
        i = clip(i, -ilim, ilim)
        int_a[j] = i
        s = eps_a[j] + h1 * i
        sw = switching(s, pb[P_H3, j], pb[P_BL, j], pb[P_H3BL, j])
        out[j] = (dot_p[j] - x2[j] + h1 * f + pb[P_H2, j] * s + sw) / pb[c_b0, j]


@_inline
def counts(phi: float, cpr: float) -> int:  # sim.batch._counts
    c = np.int64(np.floor(phi * cpr / TWO_PI)) % MOD
    return c + MOD if c < 0 else c


@_inline
def cdelta(now: int, prev: int) -> int:  # sim.batch._delta
    d = (now - prev + HALF) % MOD
    if d < 0:
        d += MOD
    return d - HALF


@_inline
def row_at(col0: Any, x: float) -> int:  # bisect.bisect_right(col0, x) - 1, at least 0
    lo = 0
    hi = col0.shape[0] - 1
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if col0[mid, 0] <= x:
            lo = mid
        else:
            hi = mid - 1
    return lo


@_inline
def table_vel(tph: Any, tkp: Any, t: float) -> tuple[float, float]:  # sim.route.table_velocity
    i = row_at(tph, t)
    tau = t - tph[i, 0]
    v0 = tph[i, 2]
    a0 = tph[i, 3]
    jk = tph[i, 4]
    v = v0 + tau * (a0 + 0.5 * jk * tau)
    s = tph[i, 1] + tau * (v0 + tau * (0.5 * a0 + tau * jk / 6.0))
    j = row_at(tkp, s)
    kap = tkp[j, 1] + tkp[j, 2] * (s - tkp[j, 0])
    return v, kap * v + (tph[i, 5] + tph[i, 6] * tau)


@_inline
def vel(kind: int, v: float, w: float, a: float, period: float, tph: Any, tkp: Any,
        t: float) -> tuple[float, float]:  # sim.reference.velocity_profile / batch._velocity_lanes
    if kind == 0:
        return v, w
    if kind == 1:
        return v, 0.0
    if kind == 3:
        return table_vel(tph, tkp, t)
    om = TWO_PI / period
    dx = a * om * math.cos(om * t)
    dy = a * om * math.cos(2.0 * om * t)
    ddx = -a * om * om * math.sin(om * t)
    ddy = -2.0 * a * om * om * math.sin(2.0 * om * t)
    sp2 = dx * dx + dy * dy
    return math.sqrt(sp2), (dx * ddy - dy * ddx) / sp2


@_inline
def accel(t: float, v: float, w: float, u_r: float, u_l: float, ir: float, b: float, M1: float, M2: float,
          rf_r: float, rf_l: float, irm: float, irJ: float, bm: float, bp: float, ieps: float, damp: float,
          dom: float, dt0: float) -> tuple[float, float]:
    om_r = (v + b * w) * ir
    om_l = (v - b * w) * ir
    tq_r = M1 * u_r - M2 * om_r - rf_r * tanh(om_r * ieps)
    tq_l = M1 * u_l - M2 * om_l - rf_l * tanh(om_l * ieps)
    if t >= dt0:
        tau = dom * (t - dt0)
        tq_r = tq_r - damp * math.sin(tau)
        tq_l = tq_l - damp * math.sin(2.0 * tau)
    return (tq_r + tq_l) * irm, (bm * tq_r + bp * tq_l) * irJ


@_inline
def torques(t: float, om_r: float, om_l: float, u_r: float, u_l: float, M1: float, M2: float, tqmax: float,
            rf_r: float, rf_l: float, ieps: float, damp: float, dom: float, dt0: float) -> tuple[float, float]:
    """sim.plant.Plant._torques (tqmax = inf without a current limit: the clamp is then a no-op)."""
    tm_r = clip(M1 * u_r - M2 * om_r, -tqmax, tqmax)
    tm_l = clip(M1 * u_l - M2 * om_l, -tqmax, tqmax)
    tq_r = tm_r - rf_r * tanh(om_r * ieps)
    tq_l = tm_l - rf_l * tanh(om_l * ieps)
    if t >= dt0:
        tau = dom * (t - dt0)
        tq_r = tq_r - damp * math.sin(tau)
        tq_l = tq_l - damp * math.sin(2.0 * tau)
    return tq_r, tq_l


@_inline
def accel_wheels(t: float, v: float, w: float, om_r: float, om_l: float, u_r: float, u_l: float, slip_r: bool,
                 slip_l: bool, sdir_r: float, sdir_l: float, ir: float, b: float, M1: float, M2: float,
                 tqmax: float, rf_r: float, rf_l: float, irm: float, irJ: float, bm: float, bp: float, rmr: float,
                 rml: float, iiw: float, ieps: float, damp: float, dom: float,
                 dt0: float) -> tuple[float, float, float, float]:
    """sim.plant.Plant._accel_wheels."""
    if not slip_r:
        om_r = (v + b * w) * ir
    if not slip_l:
        om_l = (v - b * w) * ir
    tq_r, tq_l = torques(t, om_r, om_l, u_r, u_l, M1, M2, tqmax, rf_r, rf_l, ieps, damp, dom, dt0)
    ar = 0.0
    al = 0.0
    if slip_r:
        g = rmr * sdir_r
        ar = (tq_r - g) * iiw
        tq_r = g
    if slip_l:
        g = rml * sdir_l
        al = (tq_l - g) * iiw
        tq_l = g
    return (tq_r + tq_l) * irm, (bm * tq_r + bp * tq_l) * irJ, ar, al


ROT_MAX_RAD = rk4.ROT_MAX_RAD
(RC2, RC4, RC6, RS3, RS5, RS7) = (rk4.C2, rk4.C4, rk4.C6, rk4.S3, rk4.S5, rk4.S7)


@_inline
def rot_small(c: float, s: float, a: float) -> tuple[float, float]:
    """sim.rk4.rotate's small-angle branch (|a| <= ROT_MAX_RAD), operation for operation."""
    a2 = a * a
    ca = 1.0 - a2 * (RC2 - a2 * (RC4 - a2 * RC6))
    sa = a * (1.0 - a2 * (RS3 - a2 * (RS5 - a2 * RS7)))
    return c * ca - s * sa, s * ca + c * sa


@_inline
def disturbance(t: float, damp: float, dom: float, dt0: float) -> tuple[bool, float, float]:
    """accel's disturbance torques at t (the same for every lane: computed once per stage)."""
    if t >= dt0:
        tau = dom * (t - dt0)
        return True, damp * math.sin(tau), damp * math.sin(2.0 * tau)
    return False, 0.0, 0.0


@_inline
def stage_args(m: int, vs: Any, ws: Any, u_r: Any, u_l: Any, pb: Any, ieps: float, tm_r: Any, tm_l: Any, ta_r: Any,
               ta_l: Any, tn_r: Any, tn_l: Any) -> int:
    """accel's first half for lanes 0..m-1 at the stage velocities (vs, ws), one vector loop:
    the motor torques M1 u - M2 om, friction's tanh arguments om / eps and tanh's value where
    it is +-1 (|x| >= 22, as `tanh`); returns how many arguments need libm's tanh (tanh_fix)."""
    slow = 0
    for j in range(m):
        b = pb[P_B, j]
        ir = pb[P_IR, j]
        M1 = pb[P_M1, j]
        M2 = pb[P_M2, j]
        om_r = (vs[j] + b * ws[j]) * ir
        om_l = (vs[j] - b * ws[j]) * ir
        tm_r[j] = M1 * u_r[j] - M2 * om_r
        tm_l[j] = M1 * u_l[j] - M2 * om_l
        xr = om_r * ieps
        xl = om_l * ieps
        ta_r[j] = xr
        ta_l[j] = xl
        tn_r[j] = math.copysign(1.0, xr)
        tn_l[j] = math.copysign(1.0, xl)
        if not abs(xr) >= 22.0:
            slow += 1
        if not abs(xl) >= 22.0:
            slow += 1
    return slow


@_inline
def tanh_fix(m: int, ta_r: Any, ta_l: Any, tn_r: Any, tn_l: Any) -> None:
    """`tanh`'s libm branch for the arguments stage_args left (|x| < 22 or NaN)."""
    for j in range(m):
        if not abs(ta_r[j]) >= 22.0:
            tn_r[j] = math.tanh(ta_r[j])
        if not abs(ta_l[j]) >= 22.0:
            tn_l[j] = math.tanh(ta_l[j])


@_inline
def stage_accel(m: int, dyn: Any, tm_r: Any, tm_l: Any, tn_r: Any, tn_l: Any, dist: bool, d_r: float, d_l: float,
                has_ev: bool, ev_v: Any, ev_w: Any, av: Any, aw: Any, v1: Any, w1: Any, c: float, vn: Any,
                wn: Any) -> None:
    """accel's second half (plus the events' accelerations) into (av, aw), and the next
    stage's velocities v1 + c a, one vector loop over lanes 0..m-1."""
    for j in range(m):
        tq_r = tm_r[j] - dyn[0, j] * tn_r[j]
        tq_l = tm_l[j] - dyn[1, j] * tn_l[j]
        if dist:
            tq_r = tq_r - d_r
            tq_l = tq_l - d_l
        a_v = (tq_r + tq_l) * dyn[2, j]
        a_w = (dyn[4, j] * tq_r + dyn[5, j] * tq_l) * dyn[3, j]
        if has_ev:
            a_v = a_v + ev_v[j]
            a_w = a_w + ev_w[j]
        av[j] = a_v
        aw[j] = a_w
        vn[j] = v1[j] + c * a_v
        wn[j] = w1[j] + c * a_w


def _events_due(j: int, i: int, t: float, th: float, seg: Any, loaded: Any, dyn: Any, seg_t: Any, seg_d: Any,
                seg_s: Any) -> tuple[float, float]:
    """sim.plant.Plant._next_segments and _external for block lane j (lane i) at a substep's
    start t: the segments whose time has come (their dynamics into dyn[:, j]), then the push's
    and the slope's accelerations. A function of its own (not inlined): the kernel's
    substep loop stays as small as without events."""
    n_seg = seg_t.shape[0]
    sj = seg[j]
    if sj + 1 < n_seg and t >= seg_t[sj + 1]:
        while sj + 1 < n_seg and t >= seg_t[sj + 1]:
            sj += 1
        seg[j] = sj
        o = 0 if loaded[j] else NDYN
        for q in range(NDYN):
            dyn[q, j] = seg_d[sj, i, o + q]
    c_e = 1.0
    s_e = 0.0
    if seg_s[sj, 3] != 0.0:
        c_e = math.cos(seg_s[sj, 2] - th)
        s_e = math.sin(seg_s[sj, 2] - th)
    return external_accel(seg_s[sj, 0], seg_s[sj, 1], seg_d[sj, i, D_GS], c_e, s_e,
                          dyn[8, j], dyn[10, j], dyn[11, j], dyn[12, j], dyn[9, j])


events_due = numba.njit(cache=True, nogil=True, error_model="numpy")(_events_due) if numba is not None else _events_due


def _run_lanes(lo: int, hi: int, fp: Any, delay: Any, gf: Any, gi: Any, out_f: Any, out_i: Any, diverged: Any,
               ring: Any, rec_f: Any, rec_i: Any, rec_b: Any, tph: Any, tkp: Any, seg_t: Any, seg_d: Any,
               seg_s: Any) -> None:
    """Lanes lo..hi-1 over all ticks: sim.batch.run_batch's loop, in blocks of LANE_BLOCK
    lanes stepped tick by tick (each lane's arithmetic is the same as alone: lanes only
    share the loops, each phase of a tick one or a few loops over the block's lanes, vector
    loops for the arithmetic and scalar ones for libm; see the module's docstring). The
    limited plant (current limit, traction) steps lane by lane. seg_t: each segment's start
    (sim.events, less the tolerance), seg_d its per-lane dynamics (DYN), seg_s its push and
    slope."""
    dt = gf[G_DT]
    outer_dt = gf[G_ODT]
    h = gf[G_H]
    hh = gf[G_HH]
    h6 = gf[G_H6]
    ieps = gf[G_EPS]
    damp = gf[G_DAMP]
    dom = gf[G_DOM]
    dt0 = gf[G_DT0]
    rh = gf[G_RH]
    win_start = gf[G_WIN]
    n_ticks = gi[I_NT]
    n_sub = gi[I_NSUB]
    ref_sub = gi[I_RSUB]
    n_inner = gi[I_NIN]
    baseline = gi[I_BASE] != 0
    pll = gi[I_PLL] != 0
    traj = gi[I_TRAJ]
    record = gi[I_REC] != 0
    shared = gi[I_SHARED] != 0
    has_ilim = gi[I_ILIM] != 0
    traction = gi[I_TRAC] != 0
    has_ev = gi[I_EV] != 0
    limited = has_ilim or traction
    B = LANE_BLOCK
    # per-lane state of one block
    x = np.empty(B)
    y = np.empty(B)
    th = np.empty(B)
    v = np.empty(B)
    w = np.empty(B)
    pr = np.empty(B)
    pl = np.empty(B)
    loaded = np.empty(B, dtype=np.bool_)
    dyn = np.empty((NDYN, B))  # quantities in rows, lanes contiguous (vector loops)
    seg = np.empty(B, dtype=np.int64)  # each lane's segment (sim.events)
    slip_r = np.empty(B, dtype=np.bool_)  # limits (sim.plant): slipping wheels, their speeds, F's direction
    slip_l = np.empty(B, dtype=np.bool_)
    omw_r = np.empty(B)
    omw_l = np.empty(B)
    sdir_r = np.empty(B)
    sdir_l = np.empty(B)
    n_ilr = np.empty(B, dtype=np.int64)
    n_ill = np.empty(B, dtype=np.int64)
    n_slr = np.empty(B, dtype=np.int64)
    n_sll = np.empty(B, dtype=np.int64)
    rx = np.empty(B)
    ry = np.empty(B)
    rth = np.empty(B)
    xo = np.empty(B)
    yo = np.empty(B)
    tho = np.empty(B)
    v_p = np.empty(B)
    w_p = np.empty(B)
    vdot_p = np.empty(B)
    wdot_p = np.empty(B)
    cu_r = np.empty(B)
    cu_l = np.empty(B)
    sat_prev = np.empty(B, dtype=np.bool_)
    q_r = np.empty(B)
    q_l = np.empty(B)
    omc_r = np.empty(B)
    omc_l = np.empty(B)
    x1v = np.empty(B)
    x2v = np.empty(B)
    x1w = np.empty(B)
    x2w = np.empty(B)
    int_v = np.empty(B)
    int_w = np.empty(B)
    int_r = np.empty(B)
    int_l = np.empty(B)
    prev_r = np.empty(B, dtype=np.int64)
    prev_l = np.empty(B, dtype=np.int64)
    sum_sq = np.empty(B)
    max_err = np.empty(B)
    max_u = np.empty(B)
    sum_du = np.empty(B)
    sum_du2 = np.empty(B)
    u_prev_r = np.empty(B)
    u_prev_l = np.empty(B)
    last_above = np.empty(B, dtype=np.int64)
    n_sat = np.empty(B, dtype=np.int64)
    div = np.empty(B, dtype=np.bool_)
    div_at = np.empty(B)
    u_r = np.empty(B)
    u_l = np.empty(B)
    pb = np.empty((len(FP), B))  # the block's per-lane parameters, lanes contiguous (vector loops)
    ev_v = np.zeros(B)  # the push's and the slope's accelerations of the substep (events)
    ev_w = np.zeros(B)
    # the vector substep's stage values (plant_stage_*), one row per quantity
    v2a = np.empty(B)
    w2a = np.empty(B)
    v3a = np.empty(B)
    w3a = np.empty(B)
    v4a = np.empty(B)
    w4a = np.empty(B)
    acc1v = np.empty(B)
    acc1w = np.empty(B)
    acc2v = np.empty(B)
    acc2w = np.empty(B)
    acc3v = np.empty(B)
    acc3w = np.empty(B)
    acc4v = np.empty(B)
    acc4w = np.empty(B)
    tm_r = np.empty(B)
    tm_l = np.empty(B)
    ta_r = np.empty(B)
    ta_l = np.empty(B)
    tn_r = np.empty(B)
    tn_l = np.empty(B)
    c1a = np.empty(B)
    s1a = np.empty(B)
    c2a = np.empty(B)
    s2a = np.empty(B)
    c3a = np.empty(B)
    s3a = np.empty(B)
    c4a = np.empty(B)
    s4a = np.empty(B)
    # the controller step's per-lane values between its vector and its libm loops
    enc_ra = np.empty(B, dtype=np.int64)
    enc_la = np.empty(B, dtype=np.int64)
    dcr_a = np.empty(B, dtype=np.int64)
    dcl_a = np.empty(B, dtype=np.int64)
    vm_a = np.empty(B)
    wm_a = np.empty(B)
    omr_a = np.empty(B)
    oml_a = np.empty(B)
    ds_a = np.empty(B)
    dth_a = np.empty(B)
    mid_a = np.empty(B)
    err_a = np.empty(B)
    e1v_a = np.empty(B)
    e1w_a = np.empty(B)
    epv_a = np.empty(B)
    epw_a = np.empty(B)
    fe1v = np.empty(B)
    fe1w = np.empty(B)
    fv_a = np.empty(B)
    fw_a = np.empty(B)
    u1_a = np.empty(B)
    u2_a = np.empty(B)
    junk_v = np.empty(B)
    junk_w = np.empty(B)
    rlen = ring.shape[2]
    for i0 in range(lo, hi, B):
        m = min(B, hi - i0)
        for col in range(len(FP)):
            for j in range(m):
                pb[col, j] = fp[i0 + j, col]
        for j in range(m):
            i = i0 + j
            x[j] = fp[i, P_X0]
            y[j] = fp[i, P_Y0]
            th[j] = fp[i, P_TH0]
            v[j] = fp[i, P_V0]
            w[j] = fp[i, P_W0]
            pr[j] = 0.0
            pl[j] = 0.0
            ls = fp[i, P_LS]
            loaded[j] = ls != ls  # NaN: loaded from t = 0
            seg[j] = 0
            o = 0 if loaded[j] else NDYN
            for q in range(NDYN):
                dyn[q, j] = seg_d[0, i0 + j, o + q]
            slip_r[j] = False
            slip_l[j] = False
            omw_r[j] = 0.0
            omw_l[j] = 0.0
            sdir_r[j] = 0.0
            sdir_l[j] = 0.0
            n_ilr[j] = 0
            n_ill[j] = 0
            n_slr[j] = 0
            n_sll[j] = 0
            rx[j] = fp[i, P_RX0]
            ry[j] = fp[i, P_RY0]
            rth[j] = fp[i, P_RTH0]
            xo[j] = fp[i, P_XO0]
            yo[j] = fp[i, P_YO0]
            tho[j] = fp[i, P_THO0]
            v_p[j] = 0.0
            w_p[j] = 0.0
            vdot_p[j] = 0.0
            wdot_p[j] = 0.0
            cu_r[j] = 0.0
            cu_l[j] = 0.0
            sat_prev[j] = False
            q_r[j] = 0.0
            q_l[j] = 0.0
            omc_r[j] = 0.0
            omc_l[j] = 0.0
            x1v[j] = 0.0
            x2v[j] = 0.0
            x1w[j] = 0.0
            x2w[j] = 0.0
            int_v[j] = 0.0
            int_w[j] = 0.0
            int_r[j] = 0.0
            int_l[j] = 0.0
            cpr = fp[i, P_CPR]
            enc_r = counts(0.0, cpr)
            enc_l = counts(0.0, cpr)
            prev_r[j] = enc_r
            prev_l[j] = enc_l
            for q in range(rlen):
                ring[j, 0, q] = enc_r
                ring[j, 1, q] = enc_l
            sum_sq[j] = 0.0
            max_err[j] = 0.0
            max_u[j] = 0.0
            sum_du[j] = 0.0
            sum_du2[j] = 0.0
            u_prev_r[j] = 0.0
            u_prev_l[j] = 0.0
            last_above[j] = -1
            n_sat[j] = 0
            div[j] = False
            div_at[j] = math.nan
        n_unl = 0  # the block's lanes not loaded yet (a load step to come)
        for j in range(m):
            if not loaded[j]:
                n_unl += 1
        blk_dly = False  # a lane of the block with a feedback delay
        for j in range(m):
            if delay[i0 + j] > 0:
                blk_dly = True
        t_pl = 0.0
        for k in range(n_ticks):
            # ---- counts, controller step (sim.batch._BatchController.step), metrics: the
            # lanes' arithmetic in vector loops, libm's calls (cos, sin, hypot, pow) in scalar ones
            kdt = k * dt
            for j in range(m):
                cpr = pb[P_CPR, j]
                enc_ra[j] = counts(pr[j], cpr)
                enc_la[j] = counts(pl[j], cpr)
            if blk_dly:
                for j in range(m):
                    dly = delay[i0 + j]
                    if dly > 0:
                        dl1 = dly + 1
                        ring[j, 0, k % dl1] = enc_ra[j]
                        ring[j, 1, k % dl1] = enc_la[j]
                        slot = max(k - dly, 0) % dl1
                        enc_ra[j] = ring[j, 0, slot]
                        enc_la[j] = ring[j, 1, slot]
            for j in range(m):  # the count deltas (sim.encoder.count_delta); a few arrays a loop, so
                enc_r = enc_ra[j]  # that LLVM vectorises each (past ~10 its alias checks give up)
                enc_l = enc_la[j]
                if k == 0:
                    dcr_a[j] = 0
                    dcl_a[j] = 0
                else:
                    dcr_a[j] = cdelta(enc_r, prev_r[j])
                    dcl_a[j] = cdelta(enc_l, prev_l[j])
                prev_r[j] = enc_r
                prev_l[j] = enc_l
            if pll:
                for j in range(m):
                    dc_r = dcr_a[j]
                    dc_l = dcl_a[j]
                    if k == 1:
                        q_r[j] = 0.0
                        q_l[j] = 0.0
                        omc_r[j] = float(dc_r)
                        omc_l[j] = float(dc_l)
                    elif k >= 2:
                        pll_a = pb[P_PA, j]
                        pll_b = pb[P_PB, j]
                        q = q_r[j] - dc_r + omc_r[j]
                        e = -q
                        q_r[j] = q + pll_a * e
                        omc_r[j] = omc_r[j] + pll_b * e
                        q = q_l[j] - dc_l + omc_l[j]
                        e = -q
                        q_l[j] = q + pll_a * e
                        omc_l[j] = omc_l[j] + pll_b * e
                for j in range(m):
                    rpc = pb[P_RPC, j]
                    omr_a[j] = omc_r[j] * rpc / dt
                    oml_a[j] = omc_l[j] * rpc / dt
            else:
                for j in range(m):
                    rpc = pb[P_RPC, j]
                    omr_a[j] = dcr_a[j] * rpc / dt
                    oml_a[j] = dcl_a[j] * rpc / dt
            for j in range(m):
                cr = pb[P_CR, j]
                cb = pb[P_CB, j]
                om_r = omr_a[j]
                om_l = oml_a[j]
                vm_a[j] = cr * (om_r + om_l) / 2.0
                wm_a[j] = cr * (om_r - om_l) / (2.0 * cb)
            for j in range(m):
                cb = pb[P_CB, j]
                mpc = pb[P_MPC, j]
                dc_r = dcr_a[j]
                dc_l = dcl_a[j]
                ds_a[j] = mpc * (dc_r + dc_l) / 2.0
                dth = mpc * (dc_r - dc_l) / (2.0 * cb)
                dth_a[j] = dth
                mid_a[j] = tho[j] + dth / 2.0
            for j in range(m):  # odometry's and the error's libm calls
                ds = ds_a[j]
                mid = mid_a[j]
                xo[j] = xo[j] + ds * math.cos(mid)
                yo[j] = yo[j] + ds * math.sin(mid)
                tho[j] = tho[j] + dth_a[j]
                err_a[j] = math.hypot(x[j] - rx[j], y[j] - ry[j])
            if k % n_inner == 0:  # the kinematic law (outer tick)
                v_r = 0.0
                w_r = 0.0
                if shared:  # one trajectory: its velocity computed once
                    v_r, w_r = vel(traj, pb[P_TV, 0], pb[P_TW, 0], pb[P_TAMP, 0], pb[P_TPER, 0], tph, tkp, kdt)
                for j in range(m):
                    if not shared:
                        v_r, w_r = vel(traj, pb[P_TV, j], pb[P_TW, j], pb[P_TAMP, j], pb[P_TPER, j], tph, tkp, kdt)
                    cd = pb[P_DG, j]
                    cth = tho[j]
                    ph = cth + pb[P_CAL, j]
                    cx = xo[j] + cd * math.cos(ph)
                    cy = yo[j] + cd * math.sin(ph)
                    c = math.cos(cth)
                    s = math.sin(cth)
                    dx = rx[j] - cx
                    dy = ry[j] - cy
                    e_x = c * dx + s * dy
                    e_y = -s * dx + c * dy
                    wr = np.fmod(rth[j] - cth + math.pi, TWO_PI)
                    if wr <= 0.0:
                        wr = wr + TWO_PI
                    e_th = wr - math.pi
                    ex = e_x + cd * (1.0 - math.cos(e_th))
                    ey = e_y - cd * math.sin(e_th)
                    v_new = pb[P_K1, j] * ex + v_r * math.cos(e_th)
                    w_new = w_r + pb[P_K2, j] * v_r * ey + pb[P_K3, j] * v_r * math.sin(e_th)
                    if k == 0:
                        vdot_p[j] = 0.0
                        wdot_p[j] = 0.0
                    else:
                        vdot_p[j] = (v_new - v_p[j]) / outer_dt
                        wdot_p[j] = (w_new - w_p[j]) / outer_dt
                    v_p[j] = v_new
                    w_p[j] = w_new
            if k == 0:
                for j in range(m):
                    cu_r[j] = 0.0
                    cu_l[j] = 0.0
                    sat_prev[j] = False
            elif not baseline:
                for j in range(m):  # the ESO's first half, the SMC's errors
                    v_meas = vm_a[j]
                    w_meas = wm_a[j]
                    if k == 1:  # the ESO starts on the first measurement
                        x1v[j] = v_meas
                        x1w[j] = w_meas
                        x2v[j] = 0.0
                        x2w[j] = 0.0
                    else:
                        beta1 = pb[P_BETA1, j]
                        e1 = x1v[j] - v_meas
                        e1v_a[j] = e1
                        x1v[j] = x1v[j] + dt * (x2v[j] - beta1 * e1 + pb[P_B01, j] * (cu_r[j] + cu_l[j]))
                        e1 = x1w[j] - w_meas
                        e1w_a[j] = e1
                        x1w[j] = x1w[j] + dt * (x2w[j] - beta1 * e1 + pb[P_B02, j] * (cu_r[j] - cu_l[j]))
                    epv_a[j] = v_p[j] - v_meas
                    epw_a[j] = w_p[j] - w_meas
                if k >= 2:  # fal: the linear part a vector loop, libm's pow past delta a scalar one
                    fal_lanes(m, e1v_a, fe1v, pb, P_ESIG, P_EDEL, P_ELIN)
                    fal_lanes(m, e1w_a, fe1w, pb, P_ESIG, P_EDEL, P_ELIN)
                fal_lanes(m, epv_a, fv_a, pb, P_SSIG, P_SDEL, P_SLIN)
                fal_lanes(m, epw_a, fw_a, pb, P_SSIG, P_SDEL, P_SLIN)
                if k >= 2:
                    for j in range(m):  # the ESO's second half
                        beta2 = pb[P_BETA2, j]
                        x2v[j] = x2v[j] + dt * (-beta2 * fe1v[j])
                        x2w[j] = x2w[j] + dt * (-beta2 * fe1w[j])
                smc_lanes(m, epv_a, fv_a, int_v, vdot_p, x2v, sat_prev, pb, P_B01, dt, u1_a)  # the SMC, channel v
                smc_lanes(m, epw_a, fw_a, int_w, wdot_p, x2w, sat_prev, pb, P_B02, dt, u2_a)  # channel w
                for j in range(m):  # the wheels' voltages, the saturation
                    u1 = u1_a[j]
                    u2 = u2_a[j]
                    ur = (u1 + u2) / 2.0
                    ul = (u1 - u2) / 2.0
                    lim = pb[P_LIM, j]
                    sat_prev[j] = (ur > lim) | (ur < -lim) | (ul > lim) | (ul < -lim)
                    cu_r[j] = clip(ur, -lim, lim)
                    cu_l[j] = clip(ul, -lim, lim)
            else:
                for j in range(m):
                    cr = pb[P_CR, j]
                    cb = pb[P_CB, j]
                    e_r = (v_p[j] + cb * w_p[j]) / cr - omr_a[j]
                    e_l = (v_p[j] - cb * w_p[j]) / cr - oml_a[j]
                    if not sat_prev[j]:
                        int_r[j] = int_r[j] + dt * e_r
                        int_l[j] = int_l[j] + dt * e_l
                    ur = pb[P_KP, j] * e_r + pb[P_KI, j] * int_r[j]
                    ul = pb[P_KP, j] * e_l + pb[P_KI, j] * int_l[j]
                    lim = pb[P_LIM, j]
                    sat_prev[j] = (ur > lim) | (ur < -lim) | (ul > lim) | (ul < -lim)
                    cu_r[j] = clip(ur, -lim, lim)
                    cu_l[j] = clip(ul, -lim, lim)
            # ---- divergence, metrics (sim.batch.run_batch)
            in_win = kdt >= win_start - 1e-12
            for j in range(m):  # divergence: non-finite voltages or velocities stop the lane
                ujr = cu_r[j]
                ujl = cu_l[j]
                if not math.isfinite(ujr + ujl + v[j] + w[j]):
                    if not div[j]:
                        div[j] = True
                        div_at[j] = kdt
                    ujr = 0.0
                    ujl = 0.0
                u_r[j] = ujr
                u_l[j] = ujl
            if in_win:
                for j in range(m):
                    err = err_a[j]
                    sum_sq[j] += err * err
                    me = max_err[j]
                    if me == me and (err != err or err > me):
                        max_err[j] = err
                if k >= 1:
                    for j in range(m):
                        du_r = u_r[j] - u_prev_r[j]
                        du_l = u_l[j] - u_prev_l[j]
                        sum_du[j] += abs(du_r) + abs(du_l)
                        sum_du2[j] += du_r * du_r + du_l * du_l
            for j in range(m):
                ujr = u_r[j]
                ujl = u_l[j]
                u_prev_r[j] = ujr
                u_prev_l[j] = ujl
                au = max(abs(ujr), abs(ujl))
                if au > max_u[j]:
                    max_u[j] = au
            for j in range(m):
                if err_a[j] >= SETTLE_M:
                    last_above[j] = k
                if sat_prev[j]:
                    n_sat[j] += 1
            if record:
                for j in range(m):
                    i = i0 + j
                    rec_f[0, k, i] = x[j]
                    rec_f[1, k, i] = y[j]
                    rec_f[2, k, i] = th[j]
                    rec_f[3, k, i] = v[j]
                    rec_f[4, k, i] = w[j]
                    rec_f[5, k, i] = rx[j]
                    rec_f[6, k, i] = ry[j]
                    rec_f[7, k, i] = u_r[j]
                    rec_f[8, k, i] = u_l[j]
                    rec_i[0, k, i] = enc_ra[j]
                    rec_i[1, k, i] = enc_la[j]
                    rec_b[k, i] = sat_prev[j]
            # ---- plant over [t_k, t_k + T) (sim.batch._BatchPlant.advance)
            for _ in range(n_sub):
                if n_unl > 0 or has_ev:  # each lane's dynamics at the substep's start: load step, events
                    for j in range(m):
                        i = i0 + j
                        if not loaded[j] and t_pl >= fp[i, P_LS] - 1e-9:
                            loaded[j] = True
                            n_unl -= 1
                            for q in range(NDYN):
                                dyn[q, j] = seg_d[seg[j], i0 + j, q]
                        if has_ev:
                            ev_v[j], ev_w[j] = events_due(j, i0 + j, t_pl, th[j], seg, loaded, dyn, seg_t, seg_d,
                                                          seg_s)
                if not limited:
                    # sim.rk4.plant_substep with accel over the block, each stage a few loops over the lanes
                    # (vector loops; libm's tanh, cos and sin in scalar loops of their own)
                    t2 = t_pl + 0.5 * h
                    t4 = t_pl + h
                    if stage_args(m, v, w, u_r, u_l, pb, ieps, tm_r, tm_l, ta_r, ta_l, tn_r, tn_l):
                        tanh_fix(m, ta_r, ta_l, tn_r, tn_l)
                    dist, d_r, d_l = disturbance(t_pl, damp, dom, dt0)
                    stage_accel(m, dyn, tm_r, tm_l, tn_r, tn_l, dist, d_r, d_l, has_ev, ev_v, ev_w, acc1v, acc1w,
                                v, w, hh, v2a, w2a)
                    if stage_args(m, v2a, w2a, u_r, u_l, pb, ieps, tm_r, tm_l, ta_r, ta_l, tn_r, tn_l):
                        tanh_fix(m, ta_r, ta_l, tn_r, tn_l)
                    dist, d_r, d_l = disturbance(t2, damp, dom, dt0)
                    stage_accel(m, dyn, tm_r, tm_l, tn_r, tn_l, dist, d_r, d_l, has_ev, ev_v, ev_w, acc2v, acc2w,
                                v, w, hh, v3a, w3a)
                    if stage_args(m, v3a, w3a, u_r, u_l, pb, ieps, tm_r, tm_l, ta_r, ta_l, tn_r, tn_l):
                        tanh_fix(m, ta_r, ta_l, tn_r, tn_l)
                    stage_accel(m, dyn, tm_r, tm_l, tn_r, tn_l, dist, d_r, d_l, has_ev, ev_v, ev_w, acc3v, acc3w,
                                v, w, h, v4a, w4a)
                    if stage_args(m, v4a, w4a, u_r, u_l, pb, ieps, tm_r, tm_l, ta_r, ta_l, tn_r, tn_l):
                        tanh_fix(m, ta_r, ta_l, tn_r, tn_l)
                    dist, d_r, d_l = disturbance(t4, damp, dom, dt0)
                    stage_accel(m, dyn, tm_r, tm_l, tn_r, tn_l, dist, d_r, d_l, has_ev, ev_v, ev_w, acc4v, acc4w,
                                v, w, h, junk_v, junk_w)
                    # the pose (sim.rk4._pose_stages, operation for operation): the stage headings' (cos, sin)
                    for j in range(m):
                        c1a[j] = math.cos(th[j])
                        s1a[j] = math.sin(th[j])
                    nrot = 0
                    for j in range(m):
                        c = c1a[j]
                        s = s1a[j]
                        a = hh * w[j]
                        c2a[j], s2a[j] = rot_small(c, s, a)
                        if not abs(a) <= ROT_MAX_RAD:
                            nrot += 1
                        a = hh * w2a[j]
                        c3a[j], s3a[j] = rot_small(c, s, a)
                        if not abs(a) <= ROT_MAX_RAD:
                            nrot += 1
                        a = h * w3a[j]
                        c4a[j], s4a[j] = rot_small(c, s, a)
                        if not abs(a) <= ROT_MAX_RAD:
                            nrot += 1
                    if nrot:  # rk4.rotate's libm branch
                        for j in range(m):
                            c2a[j], s2a[j] = rotate(c1a[j], s1a[j], hh * w[j], th[j] + hh * w[j])
                            c3a[j], s3a[j] = rotate(c1a[j], s1a[j], hh * w2a[j], th[j] + hh * w2a[j])
                            c4a[j], s4a[j] = rotate(c1a[j], s1a[j], h * w3a[j], th[j] + h * w3a[j])
                    for j in range(m):  # (a few arrays a loop: past that LLVM does not vectorise it)
                        dsg = pb[P_DSG, j]
                        dcg = pb[P_DCG, j]
                        x1, y1 = qdot(c1a[j], s1a[j], v[j], w[j], dsg, dcg)
                        x2, y2 = qdot(c2a[j], s2a[j], v2a[j], w2a[j], dsg, dcg)
                        x3, y3 = qdot(c3a[j], s3a[j], v3a[j], w3a[j], dsg, dcg)
                        x4, y4 = qdot(c4a[j], s4a[j], v4a[j], w4a[j], dsg, dcg)
                        x[j] = x[j] + h6 * (x1 + 2.0 * x2 + 2.0 * x3 + x4)
                        y[j] = y[j] + h6 * (y1 + 2.0 * y2 + 2.0 * y3 + y4)
                    for j in range(m):
                        kv = v[j] + 2.0 * v2a[j] + 2.0 * v3a[j] + v4a[j]
                        kw = w[j] + 2.0 * w2a[j] + 2.0 * w3a[j] + w4a[j]
                        th[j] = th[j] + h6 * kw
                        b = pb[P_B, j]
                        ir = pb[P_IR, j]
                        pr[j] = pr[j] + h6 * (kv + b * kw) * ir
                        pl[j] = pl[j] + h6 * (kv - b * kw) * ir
                    for j in range(m):
                        v[j] = v[j] + h6 * (acc1v[j] + 2.0 * acc2v[j] + 2.0 * acc3v[j] + acc4v[j])
                        w[j] = w[j] + h6 * (acc1w[j] + 2.0 * acc2w[j] + 2.0 * acc3w[j] + acc4w[j])
                    t_pl += h
                    continue
                for j in range(m):  # sim.plant.Plant._advance_limited, operation for operation
                    i = i0 + j
                    av = ev_v[j]
                    aw = ev_w[j]
                    ir = fp[i, P_IR]
                    b = fp[i, P_B]
                    M1 = fp[i, P_M1]
                    M2 = fp[i, P_M2]
                    dsg = fp[i, P_DSG]
                    dcg = fp[i, P_DCG]
                    rf_r = dyn[0, j]
                    rf_l = dyn[1, j]
                    irm = dyn[2, j]
                    irJ = dyn[3, j]
                    bm = dyn[4, j]
                    bp = dyn[5, j]
                    ur = u_r[j]
                    ul = u_l[j]
                    v1 = v[j]
                    w1 = w[j]
                    th1 = th[j]
                    tqmax = fp[i, P_TQMAX]
                    iiw = fp[i, P_IIW]
                    rmr = dyn[6, j]
                    rml = dyn[7, j]
                    roll_r = (v1 + b * w1) * ir
                    roll_l = (v1 - b * w1) * ir
                    o_r = omw_r[j] if slip_r[j] else roll_r
                    o_l = omw_l[j] if slip_l[j] else roll_l
                    if traction:
                        tq_r, tq_l = torques(t_pl, o_r, o_l, ur, ul, M1, M2, tqmax, rf_r, rf_l, ieps, damp, dom,
                                             dt0)
                        if not slip_r[j] and abs(tq_r) > rmr:
                            slip_r[j] = True
                            omw_r[j] = roll_r
                            sdir_r[j] = math.copysign(1.0, tq_r)
                        if not slip_l[j] and abs(tq_l) > rml:
                            slip_l[j] = True
                            omw_l[j] = roll_l
                            sdir_l[j] = math.copysign(1.0, tq_l)
                        if slip_r[j]:
                            n_slr[j] += 1
                        if slip_l[j]:
                            n_sll[j] += 1
                    if has_ilim:
                        if abs(M1 * ur - M2 * o_r) > tqmax:
                            n_ilr[j] += 1
                        if abs(M1 * ul - M2 * o_l) > tqmax:
                            n_ill[j] += 1
                    sr = slip_r[j]
                    sl = slip_l[j]
                    dr_ = sdir_r[j]
                    dl_ = sdir_l[j]
                    or1 = omw_r[j]
                    ol1 = omw_l[j]
                    a1v, a1w, a1r, a1l = accel_wheels(t_pl, v1, w1, or1, ol1, ur, ul, sr, sl, dr_, dl_, ir, b, M1, M2,
                                                      tqmax, rf_r, rf_l, irm, irJ, bm, bp, rmr, rml, iiw, ieps,
                                                      damp, dom, dt0)
                    if has_ev:
                        a1v = a1v + av
                        a1w = a1w + aw
                    v2 = v1 + hh * a1v
                    w2 = w1 + hh * a1w
                    or2 = or1 + hh * a1r
                    ol2 = ol1 + hh * a1l
                    a2v, a2w, a2r, a2l = accel_wheels(t_pl + 0.5 * h, v2, w2, or2, ol2, ur, ul, sr, sl, dr_, dl_, ir,
                                                      b, M1, M2, tqmax, rf_r, rf_l, irm, irJ, bm, bp, rmr, rml,
                                                      iiw, ieps, damp, dom, dt0)
                    if has_ev:
                        a2v = a2v + av
                        a2w = a2w + aw
                    v3 = v1 + hh * a2v
                    w3 = w1 + hh * a2w
                    or3 = or1 + hh * a2r
                    ol3 = ol1 + hh * a2l
                    a3v, a3w, a3r, a3l = accel_wheels(t_pl + 0.5 * h, v3, w3, or3, ol3, ur, ul, sr, sl, dr_, dl_, ir,
                                                      b, M1, M2, tqmax, rf_r, rf_l, irm, irJ, bm, bp, rmr, rml,
                                                      iiw, ieps, damp, dom, dt0)
                    if has_ev:
                        a3v = a3v + av
                        a3w = a3w + aw
                    v4 = v1 + h * a3v
                    w4 = w1 + h * a3w
                    or4 = or1 + h * a3r
                    ol4 = ol1 + h * a3l
                    a4v, a4w, a4r, a4l = accel_wheels(t_pl + h, v4, w4, or4, ol4, ur, ul, sr, sl, dr_, dl_, ir, b,
                                                      M1, M2, tqmax, rf_r, rf_l, irm, irJ, bm, bp, rmr, rml, iiw,
                                                      ieps, damp, dom, dt0)
                    if has_ev:
                        a4v = a4v + av
                        a4w = a4w + aw
                    # sim.rk4.plant_substep_wheels's pose and wheels
                    x[j], y[j], th[j], kv, kw = pose_stages(x[j], y[j], th1, v1, w1, v2, w2, v3, w3, v4, w4, h,
                                                            dsg, dcg)
                    vn = v1 + h6 * (a1v + 2.0 * a2v + 2.0 * a3v + a4v)
                    wn = w1 + h6 * (a1w + 2.0 * a2w + 2.0 * a3w + a4w)
                    v[j] = vn
                    w[j] = wn
                    if sr:
                        pr[j] = pr[j] + h6 * (or1 + 2.0 * or2 + 2.0 * or3 + or4)
                    else:
                        pr[j] = pr[j] + h6 * (kv + b * kw) * ir
                    if sl:
                        pl[j] = pl[j] + h6 * (ol1 + 2.0 * ol2 + 2.0 * ol3 + ol4)
                    else:
                        pl[j] = pl[j] + h6 * (kv - b * kw) * ir
                    omw_r[j] = or1 + h6 * (a1r + 2.0 * a2r + 2.0 * a3r + a4r)
                    omw_l[j] = ol1 + h6 * (a1l + 2.0 * a2l + 2.0 * a3l + a4l)
                    if traction:  # sim.plant.Plant._leave_modes
                        rr = fp[i, P_R]
                        if sr and (rr * omw_r[j] - (vn + b * wn)) * dr_ <= 0.0:
                            slip_r[j] = False
                        if sl and (rr * omw_l[j] - (vn - b * wn)) * dl_ <= 0.0:
                            slip_l[j] = False
                t_pl += h
            # ---- reference over [t_k, t_k + T) (sim.batch._BatchReference.advance)
            t0 = k * dt
            for jj in range(ref_sub):
                t = t0 + jj * rh
                if shared:  # one trajectory for all lanes: one heading, its cos/sin computed once
                    i = i0
                    tv, tw, tamp, tper = fp[i, P_TV], fp[i, P_TW], fp[i, P_TAMP], fp[i, P_TPER]
                    v1r, w1r = vel(traj, tv, tw, tamp, tper, tph, tkp, t)
                    v2r, w2r = vel(traj, tv, tw, tamp, tper, tph, tkp, t + 0.5 * rh)
                    v4r, w4r = vel(traj, tv, tw, tamp, tper, tph, tkp, t + rh)
                    th1 = rth[0]
                    c1 = math.cos(th1)
                    s1 = math.sin(th1)
                    c2, s2 = rotate(c1, s1, 0.5 * rh * w1r, th1 + 0.5 * rh * w1r)
                    c3, s3 = rotate(c1, s1, 0.5 * rh * w2r, th1 + 0.5 * rh * w2r)
                    c4, s4 = rotate(c1, s1, rh * w2r, th1 + rh * w2r)
                    rh6 = rh / 6.0
                    for j in range(m):  # a vector loop over the lanes
                        dsa = pb[P_DSG, j]
                        dca = pb[P_DCG, j]
                        x1, y1 = qdot(c1, s1, v1r, w1r, dsa, dca)
                        x2, y2 = qdot(c2, s2, v2r, w2r, dsa, dca)
                        x3, y3 = qdot(c3, s3, v2r, w2r, dsa, dca)
                        x4, y4 = qdot(c4, s4, v4r, w4r, dsa, dca)
                        rx[j] = rx[j] + rh6 * (x1 + 2.0 * x2 + 2.0 * x3 + x4)
                        ry[j] = ry[j] + rh6 * (y1 + 2.0 * y2 + 2.0 * y3 + y4)
                        rth[j] = rth[j] + rh6 * (w1r + 4.0 * w2r + w4r)
                    continue
                for j in range(m):
                    i = i0 + j
                    dsa = fp[i, P_DSG]
                    dca = fp[i, P_DCG]
                    tv, tw, tamp, tper = fp[i, P_TV], fp[i, P_TW], fp[i, P_TAMP], fp[i, P_TPER]
                    v1r, w1r = vel(traj, tv, tw, tamp, tper, tph, tkp, t)
                    v2r, w2r = vel(traj, tv, tw, tamp, tper, tph, tkp, t + 0.5 * rh)
                    v4r, w4r = vel(traj, tv, tw, tamp, tper, tph, tkp, t + rh)
                    th1 = rth[j]
                    c1 = math.cos(th1)
                    s1 = math.sin(th1)
                    x1, y1 = qdot(c1, s1, v1r, w1r, dsa, dca)
                    c2, s2 = rotate(c1, s1, 0.5 * rh * w1r, th1 + 0.5 * rh * w1r)
                    x2, y2 = qdot(c2, s2, v2r, w2r, dsa, dca)
                    c3, s3 = rotate(c1, s1, 0.5 * rh * w2r, th1 + 0.5 * rh * w2r)
                    x3, y3 = qdot(c3, s3, v2r, w2r, dsa, dca)
                    c4, s4 = rotate(c1, s1, rh * w2r, th1 + rh * w2r)
                    x4, y4 = qdot(c4, s4, v4r, w4r, dsa, dca)
                    rx[j] = rx[j] + rh / 6.0 * (x1 + 2.0 * x2 + 2.0 * x3 + x4)
                    ry[j] = ry[j] + rh / 6.0 * (y1 + 2.0 * y2 + 2.0 * y3 + y4)
                    rth[j] = rth[j] + rh / 6.0 * (w1r + 4.0 * w2r + w4r)
            n_div = 0
            for j in range(m):
                if div[j]:
                    n_div += 1
            for j in range(m if n_div > 0 else 0):
                if div[j]:  # sim.batch._freeze: a diverged lane rests at zero
                    x[j] = 0.0
                    y[j] = 0.0
                    th[j] = 0.0
                    v[j] = 0.0
                    w[j] = 0.0
                    pr[j] = 0.0
                    pl[j] = 0.0
                    slip_r[j] = False
                    slip_l[j] = False
                    omw_r[j] = 0.0
                    omw_l[j] = 0.0
                    sdir_r[j] = 0.0
                    sdir_l[j] = 0.0
                    xo[j] = 0.0
                    yo[j] = 0.0
                    tho[j] = 0.0
                    v_p[j] = 0.0
                    w_p[j] = 0.0
                    vdot_p[j] = 0.0
                    wdot_p[j] = 0.0
                    cu_r[j] = 0.0
                    cu_l[j] = 0.0
                    q_r[j] = 0.0
                    q_l[j] = 0.0
                    omc_r[j] = 0.0
                    omc_l[j] = 0.0
                    x1v[j] = 0.0
                    x2v[j] = 0.0
                    x1w[j] = 0.0
                    x2w[j] = 0.0
                    int_v[j] = 0.0
                    int_w[j] = 0.0
                    int_r[j] = 0.0
                    int_l[j] = 0.0
        for j in range(m):
            i = i0 + j
            out_f[0, i] = sum_sq[j]
            out_f[1, i] = max_err[j]
            out_f[2, i] = max_u[j]
            out_f[3, i] = sum_du[j]
            out_f[4, i] = div_at[j]
            out_f[5, i] = sum_du2[j]
            out_i[0, i] = last_above[j]
            out_i[1, i] = n_sat[j]
            out_i[2, i] = n_ilr[j]
            out_i[3, i] = n_ill[j]
            out_i[4, i] = n_slr[j]
            out_i[5, i] = n_sll[j]
            diverged[i] = div[j]


def kernel() -> Any:
    """The compiled kernel (compiled, or loaded from numba's cache, on first use)."""
    global _KERNEL
    if _KERNEL is None:
        if numba is None:
            raise ImportError("numba is not installed (pip install ddmr-hil[fast])")
        src = _run_lanes
        try:
            _KERNEL = numba.njit(cache=True, nogil=True, error_model="numpy")(src)
        except RuntimeError:  # no writable cache location at all: compile per process
            _KERNEL = numba.njit(nogil=True, error_model="numpy")(src)
    return _KERNEL


def warm_up() -> float:
    """Compile (or load from cache) with a one-lane, one-tick call; seconds taken (once per
    process; later calls return the first figure)."""
    global COMPILE_S
    if COMPILE_S is None:
        t0 = time.perf_counter()
        k = kernel()
        n = 1
        fp = np.ones((n, len(FP)))
        k(0, n, fp, np.zeros(n, dtype=np.int64), np.ones(len(GF)), np.ones(len(GI), dtype=np.int64),
          np.zeros((N_OUT_F, n)), np.zeros((N_OUT_I, n), dtype=np.int64), np.zeros(n, dtype=np.bool_),
          np.zeros((LANE_BLOCK, 2, 1), dtype=np.int64), np.zeros((9, 1, 1)), np.zeros((2, 1, 1), dtype=np.int64),
          np.zeros((1, 1), dtype=np.bool_), NO_TABLE_PHASES, NO_TABLE_KAPPA, np.zeros(1),
          np.ones((1, n, 2 * NDYN + 1)), np.zeros((1, 4)))
        COMPILE_S = time.perf_counter() - t0
    return COMPILE_S
