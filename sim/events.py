"""Disturbance events as the plant sees them: segments of constant overrides, and the external force.

A scenario's `[[events]]` (sim.scenario.Event) become a list of *segments*: from each
segment's start time on, the plant runs with that segment's overrides of the load, the
rolling friction, the traction, the floor's slope and the push force. A push gives two
segment boundaries (its start and its end). The three plant engines (sim.plant, the
numpy and the numba batch) apply a segment at the first RK4 substep that starts at or
after its time (1e-9 s tolerance, as the load step), and derive the dynamics from it
with the same expressions as from the scenario; a scenario without events has no
segment but the first and runs the plant's original arithmetic (no added terms).

The forces (docs/ALGORITHM.md, the plant's events):
- push: force_n at direction from the heading (body frame, constant over the push) on
  the *COM point* (the dynamics' d, alpha: the body and load's centre of mass, P_o when
  unloaded). By virtual power on V = (v, w) (no side slip): F_v = F_long, M_w = d
  (cos a F_lat - sin a F_long). A sideways push through P_o is taken by the wheels.
- slope: the floor tilts by angle towards a world direction (downhill). Gravity's
  component along the floor, g sin(angle), acts on every mass: on the wheels at P_o and
  on the body and load at the COM point, F_v = m g_long, M_w = (m1 + ml) d (cos a g_lat -
  sin a g_long), (g_long, g_lat) = g sin(angle) (cos, sin)(direction - theta) at each
  substep's starting heading (held over the substep: h w < 1e-3 rad). The normal loads
  (rolling friction, traction) scale by cos(angle); no load transfer (the model has no
  COM height).
The body accelerations gain F_v / m and M_w / J (external_accel: the one copy of this
arithmetic, called with floats or lanes).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from sim.scenario import Event

SEGMENT_TOL_S = 1e-9  # a segment applies at the first substep with t >= its start - this


@dataclass(frozen=True, kw_only=True)
class Segment:
    """The overrides in force from t_s on (None: the scenario's own value)."""

    t_s: float
    load: tuple[float, float, float] | None = None  # (ml_kg, d_m, alpha_rad)
    mu: float | None = None
    traction_mu: float | None = None
    slope_rad: float = 0.0
    slope_dir_rad: float = 0.0  # world frame, downhill
    push_n: float = 0.0
    push_dir_rad: float = 0.0  # from the heading

    @property
    def push_body_n(self) -> tuple[float, float]:
        """(F_long, F_lat): the push in the body frame (x forward, y to the left)."""
        if self.push_n == 0.0:
            return 0.0, 0.0
        return self.push_n * math.cos(self.push_dir_rad), self.push_n * math.sin(self.push_dir_rad)


def segments(events: tuple[Event, ...]) -> tuple[Segment, ...]:
    """The segments of a scenario's events, the first from t = 0 (no overrides); one per
    event and one per push's end, in time order (a push's end before an event at that time)."""
    changes: list[tuple[float, str, Event]] = []
    for ev in events:
        changes.append((ev.t_s, ev.kind, ev))
        if ev.kind == "push":
            changes.append((ev.t_s + ev.duration_s, "push-end", ev))
    changes.sort(key=lambda c: c[0])  # stable: file order (and a push's end after its start) at one time
    cur = Segment(t_s=0.0)
    out = [cur]
    for t, kind, ev in changes:
        kw: dict[str, Any] = {k: getattr(cur, k) for k in Segment.__dataclass_fields__}
        kw["t_s"] = t
        if kind == "load":
            kw["load"] = (ev.ml_kg, ev.d_m, ev.alpha_rad)
        elif kind == "friction":
            kw["mu"] = ev.mu
            if ev.traction_mu is not None:
                kw["traction_mu"] = ev.traction_mu
        elif kind == "slope":
            kw["slope_rad"], kw["slope_dir_rad"] = ev.angle_rad, ev.direction_rad
        elif kind == "push":
            kw["push_n"], kw["push_dir_rad"] = ev.force_n, ev.direction_rad
        else:
            kw["push_n"], kw["push_dir_rad"] = 0.0, 0.0
        cur = Segment(**kw)
        out.append(cur)
    return tuple(out)


def external_accel(f_long: Any, f_lat: Any, g_slope: Any, c: Any, s: Any, m: Any, mb: Any, dsa: Any, dca: Any,
                   j: Any) -> tuple[Any, Any]:
    """(vdot, wdot) the push and the slope add: f_long, f_lat the push in the body frame [N];
    g_slope = g sin(angle) and (c, s) = (cos, sin)(downhill direction - heading) ((1, 0)
    without a slope); m the mass, mb = m1 + ml the mass at the COM point, (dsa, dca) = d
    (sin a, cos a) of the COM point, j the inertia J."""
    gl = g_slope * c
    gt = g_slope * s
    fv = f_long + m * gl
    fw = dca * (f_lat + mb * gt) - dsa * (f_long + mb * gl)
    return fv / m, fw / j


def describe(ev: Event) -> str:
    """One event in words and file units (`ddmr scenario check`, plots)."""
    deg = math.degrees
    if ev.kind == "load":
        return f"load {ev.ml_kg:g} kg at d = {ev.d_m:g} m, alpha = {deg(ev.alpha_rad):g} deg"
    if ev.kind == "push":
        return f"push {ev.force_n:g} N at {deg(ev.direction_rad):g} deg from the heading for {ev.duration_s:g} s"
    if ev.kind == "slope":
        return f"slope {deg(ev.angle_rad):g} deg, downhill towards {deg(ev.direction_rad):g} deg (world)"
    tmu = "" if ev.traction_mu is None else f", traction_mu {ev.traction_mu:g}"
    return f"friction mu {ev.mu:g}{tmu}"


def file_values(ev: Event) -> dict[str, object]:
    """The event's keys as the scenario file gives them (degrees), kind's keys only."""
    deg = math.degrees
    out: dict[str, object] = {"t_s": ev.t_s, "kind": ev.kind}
    if ev.kind == "load":
        out.update(ml_kg=ev.ml_kg, d_m=ev.d_m, alpha_deg=round(deg(ev.alpha_rad), 9))
    elif ev.kind == "push":
        out.update(force_n=ev.force_n, direction_deg=round(deg(ev.direction_rad), 9), duration_s=ev.duration_s)
    elif ev.kind == "slope":
        out.update(angle_deg=round(deg(ev.angle_rad), 9), direction_deg=round(deg(ev.direction_rad), 9))
    else:
        out["mu"] = ev.mu
        if ev.traction_mu is not None:
            out["traction_mu"] = ev.traction_mu
    return out

