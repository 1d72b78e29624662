"""Tracking metrics from a SimResult (issue 2): pure functions of the arrays, no simulation."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from sim.closed_loop import SimResult
from sim.scenario import Event

SETTLE_THRESHOLD_M = 0.01  # settling: position error stays below 1 cm from then on
TRANSIENT_S = 5.0  # "after the transient" window starts here
RECOVERY_FINE_M = 0.001  # an event's second recovery threshold (1 mm)
EVENT_INTEGRAL_S = 2.0  # an event's integral of the position error covers this long after it
EVENT_WINDOW_S = 5.0  # an event's peak and recovery look at most this long after it


@dataclass(frozen=True, kw_only=True)
class Metrics:
    scenario: str
    controller: str
    window_start_s: float  # RMS/max figures use t in [window_start_s, window_end_s]
    window_end_s: float
    rms_position_error_m: float
    max_position_error_m: float
    # first time after which the position error stays below 1 cm; None if it never does
    settling_time_s: float | None
    # inner loop: commanded V_p vs the plant's true V, as wheel-rim speed error
    # sqrt(mean(e_v^2 + b^2 e_w^2)) [m/s], and per channel
    rms_velocity_error: float
    rms_v_error_mps: float
    rms_w_error_radps: float
    # ESO estimate x2hat vs the plant's true f0 (None for a controller without an ESO)
    rms_f0_error_v_mps2: float | None
    rms_f0_error_w_radps2: float | None
    rms_f0_v_mps2: float  # size of the true f0, for scale
    rms_f0_w_radps2: float
    max_abs_voltage_v: float
    # chatter: mean over both wheels and the window's ticks of |u[k] - u[k-1]| [V]
    mean_abs_du_v: float
    # the same steps' RMS, and the strongest line of their spectrum (du_spectrum): a limit
    # cycle shows as a line well above the broadband quantisation noise
    du_rms_v: float
    du_peak_hz: float
    du_peak_v: float
    # time either wheel voltage sat at the supply over the whole run, not the window: a
    # start-up that saturates is what a user must see (studies.tune counts the window's)
    time_saturated_s: float
    sim_duration_s: float
    wall_time_s: float

    def to_dict(self) -> dict[str, object]:
        return asdict(self)


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if x.size else 0.0


def settling_time_s(t_s: np.ndarray, err_m: np.ndarray, threshold_m: float = SETTLE_THRESHOLD_M) -> float | None:
    """First sample time after which err stays below threshold; None if the last sample is above."""
    above = np.nonzero(err_m >= threshold_m)[0]
    if above.size == 0:
        return float(t_s[0])
    last = int(above[-1])
    if last == t_s.size - 1:
        return None
    return float(t_s[last + 1])


def mean_abs_du_v(u_r_v: np.ndarray, u_l_v: np.ndarray, in_window: np.ndarray) -> float:
    """Mean over both wheels and the ticks k >= 1 with in_window[k] of |u[k] - u[k-1]| [V]."""
    w = in_window[1:]
    steps = np.concatenate([np.abs(np.diff(u_r_v))[w], np.abs(np.diff(u_l_v))[w]])
    return float(steps.mean()) if steps.size else 0.0


def line_amplitudes_v(du: np.ndarray) -> np.ndarray:
    """Per DFT bin k (frequency k / (N T)), the amplitude of a sinusoid in the N steps du:
    mean removed, Hann window, 2 |X_k| / sum(window) (exact for a sinusoid on a bin)."""
    win = np.hanning(du.size)
    return np.asarray(2.0 * np.abs(np.fft.rfft((du - du.mean()) * win)) / win.sum())


def du_spectrum(u_r_v: np.ndarray, u_l_v: np.ndarray, in_window: np.ndarray, dt_s: float) -> tuple[float, float, float]:
    """(du_rms_v, du_peak_hz, du_peak_v) of the voltage steps du[k] = u[k] - u[k-1] over the
    ticks k >= 1 with in_window[k], both wheels.

    The line: the strongest bin of each wheel's line_amplitudes_v, DC left out; the larger
    of the two wheels'. (0, 0) with fewer than 16 steps."""
    w = in_window[1:]
    steps = [np.diff(u_r_v)[w], np.diff(u_l_v)[w]]
    both = np.concatenate(steps)
    rms = float(np.sqrt(np.mean(np.square(both)))) if both.size else 0.0
    peak_hz = peak_v = 0.0
    for du in steps:
        if du.size < 16:
            continue
        amp = line_amplitudes_v(du)
        amp[0] = 0.0
        i = int(np.argmax(amp))
        if amp[i] > peak_v:
            peak_hz, peak_v = float(i / (du.size * dt_s)), float(amp[i])
    return rms, peak_hz, peak_v


@dataclass(frozen=True, kw_only=True)
class EventMetrics:
    """Disturbance rejection after one scenario event (sim.scenario.Event).

    The event's window runs from its time to the next later event's, at most 5 s
    (EVENT_WINDOW_S), and not past the run's end: the route's own tracking error in that
    window counts too.
    Recovery: the time from the event until the position error stays below the threshold
    for the rest of the window (0 if it never reaches it; None if it is still above it at
    the window's last tick). The integral is the sum of error x tick over the ticks in
    [t_s, t_s + 2 s) of the run (it does not stop at the next event). Every figure is None
    when the run ends before the event.
    """

    index: int  # position in the scenario's [[events]]
    t_s: float
    kind: str
    window_end_s: float | None  # last tick of the window
    peak_position_error_m: float | None
    recovery_1cm_s: float | None
    recovery_1mm_s: float | None
    integral_position_error_2s_m_s: float | None


def _recovery_s(t: np.ndarray, err: np.ndarray, t0: float, threshold_m: float) -> float | None:
    above = np.nonzero(err >= threshold_m)[0]
    if above.size == 0:
        return 0.0
    last = int(above[-1])
    if last == t.size - 1:
        return None
    return float(t[last + 1] - t0)


def event_metrics(t_s: np.ndarray, err_m: np.ndarray, events: tuple[Event, ...], dt_s: float) -> list[EventMetrics]:
    """EventMetrics of each event on the position error err_m sampled at t_s (tick dt_s)."""
    out: list[EventMetrics] = []
    t_end = float(t_s[-1]) if t_s.size else -math.inf
    for i, ev in enumerate(events):
        t0 = ev.t_s
        later = [e.t_s for e in events if e.t_s > t0]
        nxt = min([*later, t0 + EVENT_WINDOW_S])
        win = (t_s >= t0 - 1e-12) & (t_s < nxt - 1e-12)
        if t0 > t_end + 1e-12 or not np.any(win):
            out.append(EventMetrics(index=i, t_s=t0, kind=ev.kind, window_end_s=None, peak_position_error_m=None,
                                    recovery_1cm_s=None, recovery_1mm_s=None, integral_position_error_2s_m_s=None))
            continue
        tw, ew = t_s[win], err_m[win]
        two = (t_s >= t0 - 1e-12) & (t_s < t0 + EVENT_INTEGRAL_S - 1e-12)
        out.append(EventMetrics(
            index=i, t_s=t0, kind=ev.kind, window_end_s=float(tw[-1]),
            peak_position_error_m=float(ew.max()),
            recovery_1cm_s=_recovery_s(tw, ew, t0, SETTLE_THRESHOLD_M),
            recovery_1mm_s=_recovery_s(tw, ew, t0, RECOVERY_FINE_M),
            integral_position_error_2s_m_s=float(err_m[two].sum() * dt_s),
        ))
    return out


def result_event_metrics(result: SimResult) -> list[EventMetrics]:
    """event_metrics of a closed-loop run."""
    return event_metrics(result.t_s, result.position_error_m, result.scenario.events, result.scenario.rates.inner_dt_s)


def compute_metrics(
    result: SimResult, *, window_s: tuple[float, float] | None = None
) -> Metrics:
    """Metrics over t >= 5 s (or over window_s = (start, end) if given)."""
    t = result.t_s
    dt = result.scenario.rates.inner_dt_s
    start, end = window_s if window_s is not None else (TRANSIENT_S, math.inf)
    if start > t[-1]:  # a run shorter than the transient: use all of it
        start = float(t[0])
    m = (t >= start - 1e-12) & (t <= end + 1e-12)
    err = result.position_error_m
    b = result.scenario.robot.b_m
    ev = (result.v_cmd_mps - result.v_mps)[m]
    ew = (result.w_cmd_radps - result.w_radps)[m]
    has_eso = bool(np.any(result.f0hat_v_mps2 != 0.0) or np.any(result.f0hat_w_radps2 != 0.0))
    f1 = result.f0_true_v_mps2[m]
    f2 = result.f0_true_w_radps2[m]
    u = np.maximum(np.abs(result.u_r_v), np.abs(result.u_l_v))
    du_rms, du_hz, du_v = du_spectrum(result.u_r_v, result.u_l_v, m, dt)
    return Metrics(
        scenario=result.scenario.name,
        controller=result.controller,
        window_start_s=float(t[m][0]),
        window_end_s=float(t[m][-1]),
        rms_position_error_m=_rms(err[m]),
        max_position_error_m=float(err[m].max()),
        settling_time_s=settling_time_s(t, err),
        rms_velocity_error=float(np.sqrt(np.mean(ev**2 + (b * ew) ** 2))),
        rms_v_error_mps=_rms(ev),
        rms_w_error_radps=_rms(ew),
        rms_f0_error_v_mps2=_rms(result.f0hat_v_mps2[m] - f1) if has_eso else None,
        rms_f0_error_w_radps2=_rms(result.f0hat_w_radps2[m] - f2) if has_eso else None,
        rms_f0_v_mps2=_rms(f1),
        rms_f0_w_radps2=_rms(f2),
        max_abs_voltage_v=float(u.max()),
        mean_abs_du_v=mean_abs_du_v(result.u_r_v, result.u_l_v, m),
        du_rms_v=du_rms, du_peak_hz=du_hz, du_peak_v=du_v,
        time_saturated_s=float(np.count_nonzero(result.saturated) * dt),
        sim_duration_s=float(t.size * dt),
        wall_time_s=result.wall_time_s,
    )
