"""The numba engine of sim.batch: one compiled loop per lane over all ticks (optional extra `fast`).

sim.batch sets a run up (the same _BatchPlant / _BatchReference / _BatchController
construction, so every derived constant is computed by the same numpy code) and hands
the per-lane values to `run_lanes`, which runs lane by lane, tick by tick, every
operation in the numpy path's order (no fastmath: no reassociation, no fused
multiply-add). Lanes are independent, so running them one after another instead of in
lockstep changes no bit.

Where the two engines differ: numpy's tanh and power (SIMD implementations) differ from
libm's by an ulp on some arguments; this engine calls libm, as the scalar simulator
does. cos, sin, sqrt, hypot, fmod, floor and the arithmetic agree bit for bit.
tests/sim/test_batch_numba.py states what that means for encoder counts and traces.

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

from sim import rotation as rot
from sim.controller_api import ENCODER_MODULUS
from sim.metrics import SETTLE_THRESHOLD_M

AVAILABLE = numba is not None

# per-lane float parameters: columns of `fp` (N x len(FP))
FP: tuple[str, ...] = (
    # plant (true robot)
    "r", "b", "M1", "M2", "dg", "ca", "sa", "x0", "y0", "th0", "v0", "w0", "load_step",
    "rf_r_L", "rf_l_L", "rm_L", "rJ_L", "bm_L", "bp_L",
    "rf_r_U", "rf_l_U", "rm_U", "rJ_U", "bm_U", "bp_U",
    # reference robot and trajectory
    "rx0", "ry0", "rth0", "tv", "tw", "tamp", "tperiod",
    # controller (nominal robot, gains, estimator)
    "cr", "cb", "cal", "lim", "cpr", "rpc", "mpc", "xo0", "yo0", "tho0", "pll_a", "pll_b",
    "b01", "b02", "beta1", "beta2", "esig", "edel", "elin", "ssig", "sdel", "slin",
    "h1", "h2", "h3", "ilim", "kp", "ki", "k1", "k2", "k3",
)
DYN = ("rf_r", "rf_l", "rm", "rJ", "bm", "bp")  # the load-dependent dynamics, _L loaded, _U unloaded
# scalar floats of `gf`
GF: tuple[str, ...] = ("dt", "outer_dt", "h", "hh", "h6", "fric_eps", "dist_amp", "dist_om", "dist_t0",
                       "ref_h", "win_start")
# scalar ints of `gi`
GI: tuple[str, ...] = ("n_ticks", "n_sub", "ref_sub", "n_inner", "baseline", "pll", "traj", "record")
TRAJ_KINDS = ("circle", "line", "figure8")

_KERNEL: Any = None
COMPILE_S: float | None = None  # seconds the first call of this process took to compile or load
SETTLE_M = SETTLE_THRESHOLD_M


def _inline(fn: Any) -> Any:
    """numba.njit(inline="always") for the kernel's helpers (plain functions without numba)."""
    return numba.njit(inline="always")(fn) if numba is not None else fn


MOD = ENCODER_MODULUS
HALF = ENCODER_MODULUS // 2
TWO_PI = 2.0 * math.pi
SMALL = rot.SMALL_ANGLE_RAD
S3, S5, S7, S9 = rot.S3, rot.S5, rot.S7, rot.S9
C2, C4, C6, C8, C10 = rot.C2, rot.C4, rot.C6, rot.C8, rot.C10
ix = {name: i for i, name in enumerate(FP)}
gx = {name: i for i, name in enumerate(GF)}
gix = {name: i for i, name in enumerate(GI)}
# column indices (numba freezes module globals as compile-time constants)
(P_R, P_B, P_M1, P_M2, P_DG, P_CA, P_SA, P_X0, P_Y0, P_TH0, P_V0, P_W0, P_LS) = (
    ix[k] for k in ("r", "b", "M1", "M2", "dg", "ca", "sa", "x0", "y0", "th0", "v0", "w0", "load_step"))
P_DYN_L = ix["rf_r_L"]
P_DYN_U = ix["rf_r_U"]
(P_RX0, P_RY0, P_RTH0, P_TV, P_TW, P_TAMP, P_TPER) = (
    ix[k] for k in ("rx0", "ry0", "rth0", "tv", "tw", "tamp", "tperiod"))
(P_CR, P_CB, P_CAL, P_LIM, P_CPR, P_RPC, P_MPC, P_XO0, P_YO0, P_THO0, P_PA, P_PB) = (
    ix[k] for k in ("cr", "cb", "cal", "lim", "cpr", "rpc", "mpc", "xo0", "yo0", "tho0", "pll_a", "pll_b"))
(P_B01, P_B02, P_BETA1, P_BETA2, P_ESIG, P_EDEL, P_ELIN, P_SSIG, P_SDEL, P_SLIN) = (
    ix[k] for k in ("b01", "b02", "beta1", "beta2", "esig", "edel", "elin", "ssig", "sdel", "slin"))
(P_H1, P_H2, P_H3, P_ILIM, P_KP, P_KI, P_K1, P_K2, P_K3) = (
    ix[k] for k in ("h1", "h2", "h3", "ilim", "kp", "ki", "k1", "k2", "k3"))
(G_DT, G_ODT, G_H, G_HH, G_H6, G_EPS, G_DAMP, G_DOM, G_DT0, G_RH, G_WIN) = (gx[k] for k in GF)
(I_NT, I_NSUB, I_RSUB, I_NIN, I_BASE, I_PLL, I_TRAJ, I_REC) = (gix[k] for k in GI)



@_inline
def small_cos_sin(d: float) -> tuple[float, float]:  # sim.rotation.small_cos_sin
    if abs(d) <= SMALL:
        z = d * d
        return (1.0 + z * (C2 + z * (C4 + z * (C6 + z * (C8 + z * C10)))),
                d + d * z * (S3 + z * (S5 + z * (S7 + z * S9))))
    return math.cos(d), math.sin(d)


@_inline
def rotate(c: float, s: float, d: float) -> tuple[float, float]:
    cd, sd = small_cos_sin(d)
    return c * cd - s * sd, s * cd + c * sd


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
def vel(kind: int, v: float, w: float, a: float, period: float, t: float) -> tuple[float, float]:  # sim.reference.velocity_profile / batch._velocity_lanes
    if kind == 0:
        return v, w
    if kind == 1:
        return v, 0.0
    om = TWO_PI / period
    dx = a * om * math.cos(om * t)
    dy = a * om * math.cos(2.0 * om * t)
    ddx = -a * om * om * math.sin(om * t)
    ddy = -2.0 * a * om * om * math.sin(2.0 * om * t)
    sp2 = dx * dx + dy * dy
    return math.sqrt(sp2), (dx * ddy - dy * ddx) / sp2


@_inline
def accel(t: float, v: float, w: float, u_r: float, u_l: float, r: float, b: float, M1: float, M2: float,
          rf_r: float, rf_l: float, rm: float, rJ: float, bm: float, bp: float, eps: float, damp: float,
          dom: float, dt0: float) -> tuple[float, float]:
    om_r = (v + b * w) / r
    om_l = (v - b * w) / r
    tq_r = M1 * u_r - M2 * om_r - rf_r * tanh(om_r / eps)
    tq_l = M1 * u_l - M2 * om_l - rf_l * tanh(om_l / eps)
    if t >= dt0:
        tau = dom * (t - dt0)
        tq_r = tq_r - damp * math.sin(tau)
        tq_l = tq_l - damp * math.sin(2.0 * tau)
    return (tq_r + tq_l) / rm, (bm * tq_r + bp * tq_l) / rJ

def _run_lanes(lo: int, hi: int, fp: Any, delay: Any, gf: Any, gi: Any, out_f: Any, out_i: Any, diverged: Any,
               ring: Any, rec_f: Any, rec_i: Any, rec_b: Any) -> None:
    """Lanes lo..hi-1 over all ticks: sim.batch.run_batch's loop, one lane at a time."""
    dt = gf[G_DT]
    outer_dt = gf[G_ODT]
    h = gf[G_H]
    hh = gf[G_HH]
    h6 = gf[G_H6]
    eps = gf[G_EPS]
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
    for i in range(lo, hi):
        p = fp[i]
        # --- plant state and parameters
        r = p[P_R]
        b = p[P_B]
        M1 = p[P_M1]
        M2 = p[P_M2]
        dg = p[P_DG]
        ca = p[P_CA]
        sa = p[P_SA]
        x = p[P_X0]
        y = p[P_Y0]
        th = p[P_TH0]
        v = p[P_V0]
        w = p[P_W0]
        pr = 0.0
        pl = 0.0
        t_pl = 0.0
        ls = p[P_LS]
        loaded = ls != ls  # NaN: loaded from t = 0
        o = P_DYN_L if loaded else P_DYN_U
        rf_r, rf_l, rm, rJ, bm, bp = p[o], p[o + 1], p[o + 2], p[o + 3], p[o + 4], p[o + 5]
        # --- reference
        rx = p[P_RX0]
        ry = p[P_RY0]
        rth = p[P_RTH0]
        tv, tw, tamp, tper = p[P_TV], p[P_TW], p[P_TAMP], p[P_TPER]
        # --- controller
        cr = p[P_CR]
        cb = p[P_CB]
        cd = dg
        cal = p[P_CAL]
        lim = p[P_LIM]
        cpr = p[P_CPR]
        rpc = p[P_RPC]
        mpc = p[P_MPC]
        xo = p[P_XO0]
        yo = p[P_YO0]
        tho = p[P_THO0]
        pll_a = p[P_PA]
        pll_b = p[P_PB]
        b01 = p[P_B01]
        b02 = p[P_B02]
        v_p = 0.0
        w_p = 0.0
        vdot_p = 0.0
        wdot_p = 0.0
        cu_r = 0.0
        cu_l = 0.0
        sat_prev = False
        q_r = 0.0
        q_l = 0.0
        omc_r = 0.0
        omc_l = 0.0
        x1v = 0.0
        x2v = 0.0
        x1w = 0.0
        x2w = 0.0
        int_v = 0.0
        int_w = 0.0
        int_r = 0.0
        int_l = 0.0
        eso_started = False
        enc_r = counts(pr, cpr)
        enc_l = counts(pl, cpr)
        prev_r = enc_r
        prev_l = enc_l
        dly = delay[i]
        rlen = dly + 1
        for j in range(rlen):
            ring[0, j] = enc_r
            ring[1, j] = enc_l
        # --- metrics
        sum_sq = 0.0
        max_err = 0.0
        max_u = 0.0
        sum_du = 0.0
        u_prev_r = 0.0
        u_prev_l = 0.0
        last_above = -1
        n_sat = 0
        div = False
        div_at = math.nan
        for k in range(n_ticks):
            enc_r = counts(pr, cpr)
            enc_l = counts(pl, cpr)
            if dly > 0:
                ring[0, k % rlen] = enc_r
                ring[1, k % rlen] = enc_l
                slot = max(k - dly, 0) % rlen
                enc_r = ring[0, slot]
                enc_l = ring[1, slot]
            v_r, w_r = vel(traj, tv, tw, tamp, tper, k * dt)
            # ---- controller step (sim.batch._BatchController.step)
            if k == 0:
                dc_r = 0
                dc_l = 0
            else:
                dc_r = cdelta(enc_r, prev_r)
                dc_l = cdelta(enc_l, prev_l)
            prev_r = enc_r
            prev_l = enc_l
            if pll:
                if k == 1:
                    q_r = 0.0
                    q_l = 0.0
                    omc_r = float(dc_r)
                    omc_l = float(dc_l)
                elif k >= 2:
                    q = q_r - dc_r + omc_r
                    e = -q
                    q_r = q + pll_a * e
                    omc_r = omc_r + pll_b * e
                    q = q_l - dc_l + omc_l
                    e = -q
                    q_l = q + pll_a * e
                    omc_l = omc_l + pll_b * e
                om_r = omc_r * rpc / dt
                om_l = omc_l * rpc / dt
            else:
                om_r = dc_r * rpc / dt
                om_l = dc_l * rpc / dt
            v_meas = cr * (om_r + om_l) / 2.0
            w_meas = cr * (om_r - om_l) / (2.0 * cb)
            ds = mpc * (dc_r + dc_l) / 2.0
            dth = mpc * (dc_r - dc_l) / (2.0 * cb)
            mid = tho + dth / 2.0
            xo = xo + ds * math.cos(mid)
            yo = yo + ds * math.sin(mid)
            tho = tho + dth
            if k % n_inner == 0:
                cth = tho
                ph = cth + cal
                cx = xo + cd * math.cos(ph)
                cy = yo + cd * math.sin(ph)
                c = math.cos(cth)
                s = math.sin(cth)
                dx = rx - cx
                dy = ry - cy
                e_x = c * dx + s * dy
                e_y = -s * dx + c * dy
                wr = np.fmod(rth - cth + math.pi, TWO_PI)
                if wr <= 0.0:
                    wr = wr + TWO_PI
                e_th = wr - math.pi
                ex = e_x + cd * (1.0 - math.cos(e_th))
                ey = e_y - cd * math.sin(e_th)
                v_new = p[P_K1] * ex + v_r * math.cos(e_th)
                w_new = w_r + p[P_K2] * v_r * ey + p[P_K3] * v_r * math.sin(e_th)
                if k == 0:
                    vdot_p = 0.0
                    wdot_p = 0.0
                else:
                    vdot_p = (v_new - v_p) / outer_dt
                    wdot_p = (w_new - w_p) / outer_dt
                v_p = v_new
                w_p = w_new
            if k == 0:
                cu_r = 0.0
                cu_l = 0.0
                sat_prev = False
            else:
                if not baseline:
                    if not eso_started:
                        x1v = v_meas
                        x1w = w_meas
                        x2v = 0.0
                        x2w = 0.0
                        eso_started = True
                    else:
                        beta1 = p[P_BETA1]
                        beta2 = p[P_BETA2]
                        e1 = x1v - v_meas
                        x1v = x1v + dt * (x2v - beta1 * e1 + b01 * (cu_r + cu_l))
                        x2v = x2v + dt * (-beta2 * fal(e1, p[P_ESIG], p[P_EDEL], p[P_ELIN]))
                        e1 = x1w - w_meas
                        x1w = x1w + dt * (x2w - beta1 * e1 + b02 * (cu_r - cu_l))
                        x2w = x2w + dt * (-beta2 * fal(e1, p[P_ESIG], p[P_EDEL], p[P_ELIN]))
                    ssig = p[P_SSIG]
                    sdel = p[P_SDEL]
                    slin = p[P_SLIN]
                    ilim = p[P_ILIM]
                    h1 = p[P_H1]
                    h2 = p[P_H2]
                    h3 = p[P_H3]
                    eps_v = v_p - v_meas
                    f = fal(eps_v, ssig, sdel, slin)
                    if not sat_prev:
                        int_v = int_v + dt * f
                    int_v = clip(int_v, -ilim, ilim)
                    sv = eps_v + h1 * int_v
                    u1 = (vdot_p - x2v + h1 * f + h2 * sv + h3 * sign(sv)) / b01
                    eps_w = w_p - w_meas
                    f = fal(eps_w, ssig, sdel, slin)
                    if not sat_prev:
                        int_w = int_w + dt * f
                    int_w = clip(int_w, -ilim, ilim)
                    sw = eps_w + h1 * int_w
                    u2 = (wdot_p - x2w + h1 * f + h2 * sw + h3 * sign(sw)) / b02
                    ur = (u1 + u2) / 2.0
                    ul = (u1 - u2) / 2.0
                else:
                    e_r = (v_p + cb * w_p) / cr - om_r
                    e_l = (v_p - cb * w_p) / cr - om_l
                    if not sat_prev:
                        int_r = int_r + dt * e_r
                        int_l = int_l + dt * e_l
                    ur = p[P_KP] * e_r + p[P_KI] * int_r
                    ul = p[P_KP] * e_l + p[P_KI] * int_l
                sat_prev = (ur > lim) | (ur < -lim) | (ul > lim) | (ul < -lim)
                cu_r = clip(ur, -lim, lim)
                cu_l = clip(ul, -lim, lim)
            u_r = cu_r
            u_l = cu_l
            # ---- divergence, metrics (sim.batch.run_batch)
            if not math.isfinite(u_r + u_l + v + w):
                if not div:
                    div = True
                    div_at = k * dt
                u_r = 0.0
                u_l = 0.0
            err = math.hypot(x - rx, y - ry)
            if k * dt >= win_start - 1e-12:
                sum_sq += err * err
                if max_err == max_err and (err != err or err > max_err):
                    max_err = err
                if k >= 1:
                    sum_du += abs(u_r - u_prev_r) + abs(u_l - u_prev_l)
            u_prev_r = u_r
            u_prev_l = u_l
            if err >= SETTLE_M:
                last_above = k
            au = max(abs(u_r), abs(u_l))
            if au > max_u:
                max_u = au
            if sat_prev:
                n_sat += 1
            if record:
                rec_f[0, k, i] = x
                rec_f[1, k, i] = y
                rec_f[2, k, i] = th
                rec_f[3, k, i] = v
                rec_f[4, k, i] = w
                rec_f[5, k, i] = rx
                rec_f[6, k, i] = ry
                rec_f[7, k, i] = u_r
                rec_f[8, k, i] = u_l
                rec_i[0, k, i] = enc_r
                rec_i[1, k, i] = enc_l
                rec_b[k, i] = sat_prev
            # ---- plant over [t_k, t_k + T) (sim.batch._BatchPlant.advance)
            for _ in range(n_sub):
                if not loaded and t_pl >= ls - 1e-9:
                    loaded = True
                    o = P_DYN_L
                    rf_r, rf_l, rm, rJ, bm, bp = p[o], p[o + 1], p[o + 2], p[o + 3], p[o + 4], p[o + 5]
                a1v, a1w = accel(t_pl, v, w, u_r, u_l, r, b, M1, M2, rf_r, rf_l, rm, rJ, bm, bp, eps, damp, dom, dt0)
                v2 = v + hh * a1v
                w2 = w + hh * a1w
                a2v, a2w = accel(t_pl + 0.5 * h, v2, w2, u_r, u_l, r, b, M1, M2, rf_r, rf_l, rm, rJ, bm, bp,
                                 eps, damp, dom, dt0)
                v3 = v + hh * a2v
                w3 = w + hh * a2w
                a3v, a3w = accel(t_pl + 0.5 * h, v3, w3, u_r, u_l, r, b, M1, M2, rf_r, rf_l, rm, rJ, bm, bp,
                                 eps, damp, dom, dt0)
                v4 = v + h * a3v
                w4 = w + h * a3w
                a4v, a4w = accel(t_pl + h, v4, w4, u_r, u_l, r, b, M1, M2, rf_r, rf_l, rm, rJ, bm, bp,
                                 eps, damp, dom, dt0)
                c1 = math.cos(th)
                s1 = math.sin(th)
                c2, s2 = rotate(c1, s1, hh * w)
                c3, s3 = rotate(c1, s1, hh * w2)
                c4, s4 = rotate(c1, s1, h * w3)
                dw1 = dg * w
                dw2 = dg * w2
                dw3 = dg * w3
                dw4 = dg * w4
                kx = (v * c1 - dw1 * (s1 * ca + c1 * sa)) + 2.0 * (v2 * c2 - dw2 * (s2 * ca + c2 * sa)) \
                    + 2.0 * (v3 * c3 - dw3 * (s3 * ca + c3 * sa)) + (v4 * c4 - dw4 * (s4 * ca + c4 * sa))
                ky = (v * s1 + dw1 * (c1 * ca - s1 * sa)) + 2.0 * (v2 * s2 + dw2 * (c2 * ca - s2 * sa)) \
                    + 2.0 * (v3 * s3 + dw3 * (c3 * ca - s3 * sa)) + (v4 * s4 + dw4 * (c4 * ca - s4 * sa))
                kv = v + 2.0 * v2 + 2.0 * v3 + v4
                kw = w + 2.0 * w2 + 2.0 * w3 + w4
                x = x + h6 * kx
                y = y + h6 * ky
                th = th + h6 * kw
                pr = pr + h6 * (kv + b * kw) / r
                pl = pl + h6 * (kv - b * kw) / r
                v = v + h6 * (a1v + 2.0 * a2v + 2.0 * a3v + a4v)
                w = w + h6 * (a1w + 2.0 * a2w + 2.0 * a3w + a4w)
                t_pl += h
            # ---- reference over [t_k, t_k + T) (sim.batch._BatchReference.advance)
            t0 = k * dt
            for jj in range(ref_sub):
                t = t0 + jj * rh
                v1r, w1r = vel(traj, tv, tw, tamp, tper, t)
                v2r, w2r = vel(traj, tv, tw, tamp, tper, t + 0.5 * rh)
                v4r, w4r = vel(traj, tv, tw, tamp, tper, t + rh)
                c1 = math.cos(rth)
                s1 = math.sin(rth)
                c2, s2 = rotate(c1, s1, 0.5 * rh * w1r)
                c3, s3 = rotate(c1, s1, 0.5 * rh * w2r)
                c4, s4 = rotate(c1, s1, rh * w2r)
                dw = dg * w1r
                x1 = v1r * c1 - dw * (s1 * ca + c1 * sa)
                y1 = v1r * s1 + dw * (c1 * ca - s1 * sa)
                dw = dg * w2r
                x2 = v2r * c2 - dw * (s2 * ca + c2 * sa)
                y2 = v2r * s2 + dw * (c2 * ca - s2 * sa)
                x3 = v2r * c3 - dw * (s3 * ca + c3 * sa)
                y3 = v2r * s3 + dw * (c3 * ca - s3 * sa)
                dw = dg * w4r
                x4 = v4r * c4 - dw * (s4 * ca + c4 * sa)
                y4 = v4r * s4 + dw * (c4 * ca - s4 * sa)
                rx = rx + rh / 6.0 * (x1 + 2.0 * x2 + 2.0 * x3 + x4)
                ry = ry + rh / 6.0 * (y1 + 2.0 * y2 + 2.0 * y3 + y4)
                rth = rth + rh / 6.0 * (w1r + 4.0 * w2r + w4r)
            if div:  # sim.batch._freeze: a diverged lane rests at zero
                x = 0.0
                y = 0.0
                th = 0.0
                v = 0.0
                w = 0.0
                pr = 0.0
                pl = 0.0
                xo = 0.0
                yo = 0.0
                tho = 0.0
                v_p = 0.0
                w_p = 0.0
                vdot_p = 0.0
                wdot_p = 0.0
                cu_r = 0.0
                cu_l = 0.0
                q_r = 0.0
                q_l = 0.0
                omc_r = 0.0
                omc_l = 0.0
                x1v = 0.0
                x2v = 0.0
                x1w = 0.0
                x2w = 0.0
                int_v = 0.0
                int_w = 0.0
                int_r = 0.0
                int_l = 0.0
        out_f[0, i] = sum_sq
        out_f[1, i] = max_err
        out_f[2, i] = max_u
        out_f[3, i] = sum_du
        out_f[4, i] = div_at
        out_i[0, i] = last_above
        out_i[1, i] = n_sat
        diverged[i] = div





def kernel() -> Any:
    """The compiled kernel (compiled, or loaded from numba's cache, on first use)."""
    global _KERNEL
    if _KERNEL is None:
        if numba is None:
            raise ImportError("numba is not installed (pip install ddmr-hil[fast])")
        src = _run_lanes
        try:
            _KERNEL = numba.njit(cache=True, nogil=True)(src)
        except RuntimeError:  # no writable cache location at all: compile per process
            _KERNEL = numba.njit(nogil=True)(src)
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
          np.zeros((5, n)), np.zeros((2, n), dtype=np.int64), np.zeros(n, dtype=np.bool_),
          np.zeros((2, 1), dtype=np.int64), np.zeros((9, 1, 1)), np.zeros((2, 1, 1), dtype=np.int64),
          np.zeros((1, 1), dtype=np.bool_))
        COMPILE_S = time.perf_counter() - t0
    return COMPILE_S
