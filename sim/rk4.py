"""One RK4 substep of the plant's and the reference robot's pose (scalar floats or numpy lanes).

sim.plant and sim.reference call these with floats and math's cos/sin; sim.batch with numpy
lanes and np.cos/np.sin (the same expression trees, so the numpy engine repeats the scalar
operation order by construction); sim.batch_numba compiles `rotate` and `qdot` and repeats
the substeps' order in its kernel.

S(q) V's pose rows are evaluated with the load offset expanded (`qdot`: d sin a and d cos a
per robot, so a stage needs only the (cos, sin) of its heading), and the stages' (cos, sin)
come from the first stage's by a small rotation (`rotate`): a stage heading is th + a with
(cos th, sin th) known and a = (h/2) w or h w tiny (h = 0.25 ms: |a| < 1e-3 at 4 rad/s).
Rotating by a costs a few multiplies, a libm cos/sin pair ~8 ns, and the batch simulator
evaluates millions of stages per second (docs/MONTECARLO.md).

For |a| <= ROT_MAX_RAD the Taylor polynomials below are exact to below half an ulp of 1
(truncation a^8/8! = 2.5e-21 at 0.01 rad); the rotated pair then differs from
libm(cos(th + a)) by a few ulps. Past ROT_MAX_RAD (a diverging lane, a wheel at
> 80 rad/s) the stage heading goes to libm instead. The operation order here is the
contract the batch engines keep to stay bit-equal to the scalar simulator.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

ROT_MAX_RAD = 0.01
C2 = 0.5
C4 = 1.0 / 24.0
C6 = 1.0 / 720.0
S3 = 1.0 / 6.0
S5 = 1.0 / 120.0
S7 = 1.0 / 5040.0


def rotate(c: float, s: float, a: float, th_a: float) -> tuple[float, float]:
    """(cos th_a, sin th_a) for th_a = th + a, given (c, s) = (cos th, sin th)."""
    if abs(a) <= ROT_MAX_RAD:
        a2 = a * a
        ca = 1.0 - a2 * (C2 - a2 * (C4 - a2 * C6))
        sa = a * (1.0 - a2 * (S3 - a2 * (S5 - a2 * S7)))
        return c * ca - s * sa, s * ca + c * sa
    return math.cos(th_a), math.sin(th_a)


def qdot(c: Any, s: Any, v: Any, w: Any, dsa: Any, dca: Any) -> tuple[Any, Any]:
    """(xdot, ydot) = S(q) V's pose rows from the heading's (cos, sin): x' = (v - w d sin a)
    cos th - w d cos a sin th, y' = (v - w d sin a) sin th + w d cos a cos th."""
    q = v - dsa * w
    return q * c - dca * w * s, q * s + dca * w * c


def _pose_stages(x: Any, y: Any, th: Any, v: Any, w: Any, v2: Any, w2: Any, v3: Any, w3: Any, v4: Any, w4: Any,
                 h: float, dsa: Any, dca: Any, cos: Callable[[Any], Any], sin: Callable[[Any], Any],
                 rot: Callable[..., tuple[Any, Any]]) -> tuple[Any, Any, Any, Any, Any]:
    """The pose part of one RK4 step from the four stages' body velocities: (x, y, th) after
    h, and the stage sums kv, kw the wheel angles integrate (the one copy of this arithmetic:
    a rolling and a slipping plant step share its bits)."""
    hh = 0.5 * h
    h6 = h / 6.0
    c1, s1 = cos(th), sin(th)
    c2, s2 = rot(c1, s1, hh * w, th + hh * w)
    c3, s3 = rot(c1, s1, hh * w2, th + hh * w2)
    c4, s4 = rot(c1, s1, h * w3, th + h * w3)
    x1, y1 = qdot(c1, s1, v, w, dsa, dca)
    x2, y2 = qdot(c2, s2, v2, w2, dsa, dca)
    x3, y3 = qdot(c3, s3, v3, w3, dsa, dca)
    x4, y4 = qdot(c4, s4, v4, w4, dsa, dca)
    kv = v + 2.0 * v2 + 2.0 * v3 + v4
    kw = w + 2.0 * w2 + 2.0 * w3 + w4
    return (x + h6 * (x1 + 2.0 * x2 + 2.0 * x3 + x4),
            y + h6 * (y1 + 2.0 * y2 + 2.0 * y3 + y4),
            th + h6 * kw, kv, kw)


AccelFn = Callable[[float, Any, Any, Any, Any], tuple[Any, Any]]


def plant_substep(x: Any, y: Any, th: Any, v: Any, w: Any, pr: Any, pl: Any, t: float, h: float,
                  acc: AccelFn, u_r: Any, u_l: Any, b: Any, inv_r: Any, dsa: Any, dca: Any,
                  cos: Callable[[Any], Any], sin: Callable[[Any], Any], rot: Callable[..., tuple[Any, Any]],
                  ) -> tuple[Any, Any, Any, Any, Any, Any, Any]:
    """The plant state (x, y, th, v, w, phi_r, phi_l) after one RK4 step of h from t under
    the held voltages; acc(t, v, w, u_r, u_l) -> (vdot, wdot)."""
    hh = 0.5 * h
    h6 = h / 6.0
    a1v, a1w = acc(t, v, w, u_r, u_l)
    v2 = v + hh * a1v
    w2 = w + hh * a1w
    a2v, a2w = acc(t + 0.5 * h, v2, w2, u_r, u_l)
    v3 = v + hh * a2v
    w3 = w + hh * a2w
    a3v, a3w = acc(t + 0.5 * h, v3, w3, u_r, u_l)
    v4 = v + h * a3v
    w4 = w + h * a3w
    a4v, a4w = acc(t + h, v4, w4, u_r, u_l)
    xn, yn, thn, kv, kw = _pose_stages(x, y, th, v, w, v2, w2, v3, w3, v4, w4, h, dsa, dca, cos, sin, rot)
    return (xn, yn, thn,
            v + h6 * (a1v + 2.0 * a2v + 2.0 * a3v + a4v),
            w + h6 * (a1w + 2.0 * a2w + 2.0 * a3w + a4w),
            pr + h6 * (kv + b * kw) * inv_r,
            pl + h6 * (kv - b * kw) * inv_r)


def reference_substep(x: Any, y: Any, th: Any, v1: Any, w1: Any, v2: Any, w2: Any, v4: Any, w4: Any,
                      h: float, dsa: Any, dca: Any, cos: Callable[[Any], Any], sin: Callable[[Any], Any],
                      rot: Callable[..., tuple[Any, Any]]) -> tuple[Any, Any, Any]:
    """The reference robot's (x, y, th) after one RK4 step of h: (v1, w1) at t, (v2, w2) at
    t + h/2 (both middle stages), (v4, w4) at t + h."""
    c1, s1 = cos(th), sin(th)
    x1, y1 = qdot(c1, s1, v1, w1, dsa, dca)
    c2, s2 = rot(c1, s1, 0.5 * h * w1, th + 0.5 * h * w1)
    x2, y2 = qdot(c2, s2, v2, w2, dsa, dca)
    c3, s3 = rot(c1, s1, 0.5 * h * w2, th + 0.5 * h * w2)
    x3, y3 = qdot(c3, s3, v2, w2, dsa, dca)
    c4, s4 = rot(c1, s1, h * w2, th + h * w2)
    x4, y4 = qdot(c4, s4, v4, w4, dsa, dca)
    return (x + h / 6.0 * (x1 + 2.0 * x2 + 2.0 * x3 + x4),
            y + h / 6.0 * (y1 + 2.0 * y2 + 2.0 * y3 + y4),
            th + h / 6.0 * (w1 + 4.0 * w2 + w4))


AccelWheelsFn = Callable[[float, Any, Any, Any, Any, Any, Any], tuple[Any, Any, Any, Any]]


def plant_substep_wheels(x: Any, y: Any, th: Any, v: Any, w: Any, pr: Any, pl: Any, om_r: Any, om_l: Any,
                         t: float, h: float, acc: AccelWheelsFn, u_r: Any, u_l: Any, b: Any, inv_r: Any,
                         dsa: Any, dca: Any, slip_r: Any, slip_l: Any,
                         cos: Callable[[Any], Any], sin: Callable[[Any], Any], rot: Callable[..., tuple[Any, Any]],
                         pick: Callable[[Any, Any, Any], Any],
                         ) -> tuple[Any, Any, Any, Any, Any, Any, Any, Any, Any]:
    """plant_substep with the wheel speeds (om_r, om_l) as states of the slipping wheels:
    acc(t, v, w, om_r, om_l, u_r, u_l) -> (vdot, wdot, om_r dot, om_l dot), a rolling wheel's
    speed taken from (v, w) inside acc. A slipping wheel's angle integrates its own speed, a
    rolling one's (v +/- b w) / r exactly as plant_substep does; pick(c, a, b) is a if c
    else b (np.where over lanes). Every rolling-wheel operation is plant_substep's, in its
    order, so a run whose wheels never slip has plant_substep's bits."""
    hh = 0.5 * h
    h6 = h / 6.0
    a1v, a1w, a1r, a1l = acc(t, v, w, om_r, om_l, u_r, u_l)
    v2 = v + hh * a1v
    w2 = w + hh * a1w
    r2 = om_r + hh * a1r
    l2 = om_l + hh * a1l
    a2v, a2w, a2r, a2l = acc(t + 0.5 * h, v2, w2, r2, l2, u_r, u_l)
    v3 = v + hh * a2v
    w3 = w + hh * a2w
    r3 = om_r + hh * a2r
    l3 = om_l + hh * a2l
    a3v, a3w, a3r, a3l = acc(t + 0.5 * h, v3, w3, r3, l3, u_r, u_l)
    v4 = v + h * a3v
    w4 = w + h * a3w
    r4 = om_r + h * a3r
    l4 = om_l + h * a3l
    a4v, a4w, a4r, a4l = acc(t + h, v4, w4, r4, l4, u_r, u_l)
    xn, yn, thn, kv, kw = _pose_stages(x, y, th, v, w, v2, w2, v3, w3, v4, w4, h, dsa, dca, cos, sin, rot)
    return (xn, yn, thn,
            v + h6 * (a1v + 2.0 * a2v + 2.0 * a3v + a4v),
            w + h6 * (a1w + 2.0 * a2w + 2.0 * a3w + a4w),
            pick(slip_r, pr + h6 * (om_r + 2.0 * r2 + 2.0 * r3 + r4), pr + h6 * (kv + b * kw) * inv_r),
            pick(slip_l, pl + h6 * (om_l + 2.0 * l2 + 2.0 * l3 + l4), pl + h6 * (kv - b * kw) * inv_r),
            om_r + h6 * (a1r + 2.0 * a2r + 2.0 * a3r + a4r),
            om_l + h6 * (a1l + 2.0 * a2l + 2.0 * a3l + a4l))
