"""Fixed point against float on the same closed loop (`ddmr compare`'s library).

Runs sim.closed_loop.simulate three times on one scenario: the float eso-smc controller,
the firmware model (firmware.fixed_controller, instrumented), and the float controller again
with the start pose moved by 1 um. The third run is the floor: with quantised encoders
any sub-count difference between two plants shifts count transitions by a tick, which
moves the voltages for that tick whatever the arithmetic; fixed-vs-float deviations
at the floor's size are that, not quantisation error (the report says which, per run).
Results are plain objects; `report_markdown` formats them; verify.compare_plots draws them
and writes the report (`write_report`): the plots depend on the result, never the reverse.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from firmware.fixed_controller import FixedPointController
from firmware_model import qformats as qf
from firmware_model.signals import SIGNALS
from sim.closed_loop import SimResult, simulate
from sim.controllers import make_controller
from sim.metrics import compute_metrics
from sim.scenario import Scenario

ProgressFn = Callable[[float], None]
FLOOR_SHIFT_M = 1e-6  # start-pose shift of the floor run
BAM_LSB_RAD = 2.0 * math.pi / 2**32

# (name, unit, SimResult field, LSB of the firmware's format for that quantity)
COMPARED_SIGNALS: tuple[tuple[str, str, str, float], ...] = (
    ("x (plant)", "m", "x_m", 2.0**-qf.FRAC_POS),
    ("y (plant)", "m", "y_m", 2.0**-qf.FRAC_POS),
    ("theta (plant)", "rad", "theta_rad", BAM_LSB_RAD),
    ("v (plant)", "m/s", "v_mps", 2.0**-qf.FRAC_VEL),
    ("w (plant)", "rad/s", "w_radps", 2.0**-qf.FRAC_VEL),
    ("u_r", "V", "u_r_v", 2.0**-qf.FRAC_VOLT),
    ("u_l", "V", "u_l_v", 2.0**-qf.FRAC_VOLT),
    ("v_cmd (v_p)", "m/s", "v_cmd_mps", 2.0**-qf.FRAC_VEL),
    ("w_cmd (w_p)", "rad/s", "w_cmd_radps", 2.0**-qf.FRAC_VEL),
    ("v_meas", "m/s", "v_meas_mps", 2.0**-qf.FRAC_VEL),
    ("w_meas", "rad/s", "w_meas_radps", 2.0**-qf.FRAC_VEL),
    ("x_odo", "m", "x_odo_m", 2.0**-qf.FRAC_POS),
    ("y_odo", "m", "y_odo_m", 2.0**-qf.FRAC_POS),
    ("theta_odo", "rad", "theta_odo_rad", BAM_LSB_RAD),
    ("f0hat_v (x2hat)", "m/s^2", "f0hat_v_mps2", 2.0**-qf.FRAC_ACC),
    ("f0hat_w (x2hat)", "rad/s^2", "f0hat_w_radps2", 2.0**-qf.FRAC_ACC),
)


@dataclass(frozen=True, kw_only=True)
class SignalDeviation:
    """|fixed - float| of one logged signal over the run."""

    name: str
    unit: str
    lsb: float  # one LSB of the firmware's format for this quantity
    max_abs: float
    rms: float
    floor_max_abs: float  # the same figure for float vs float shifted by 1 um

    @property
    def max_lsb(self) -> float:
        return self.max_abs / self.lsb

    @property
    def rms_lsb(self) -> float:
        return self.rms / self.lsb


@dataclass(frozen=True, kw_only=True)
class HeadroomRow:
    """Range of one firmware signal over the fixed run and its unused magnitude bits."""

    name: str
    unit: str
    q_format: str
    min_value: float
    max_value: float
    headroom_bits: int  # -1: a binary angle that wraps by design
    saturations: int


@dataclass(frozen=True, kw_only=True)
class CompareResult:
    scenario: Scenario
    float_run: SimResult
    fixed_run: SimResult
    floor_run: SimResult
    deviations: tuple[SignalDeviation, ...]
    headroom: tuple[HeadroomRow, ...]
    position_deviation_m: np.ndarray  # per tick, fixed vs float
    floor_position_deviation_m: np.ndarray
    voltage_deviation_v: np.ndarray  # per tick, max over both wheels
    max_position_deviation_m: float
    rms_position_deviation_m: float
    max_voltage_deviation_v: float
    rms_voltage_deviation_v: float
    float_rms_position_error_m: float  # sim.metrics window (t >= 5 s)
    fixed_rms_position_error_m: float
    float_mean_abs_du_v: float  # chatter, sim.metrics window
    fixed_mean_abs_du_v: float
    saturation_events: int  # fixed run: ticks whose wheel voltage was clamped to the supply
    float_saturation_ticks: int
    overflow_events: int  # fixed run: arithmetic saturations (a value left its Q format)
    encoder_mismatch_ticks: int  # ticks whose counts differ between float and fixed plants
    floor_max_position_deviation_m: float
    floor_max_voltage_deviation_v: float

    def summary(self) -> dict[str, object]:
        """The --json object."""
        ratio = self.fixed_rms_position_error_m / self.float_rms_position_error_m if self.float_rms_position_error_m else math.nan
        return {
            "scenario": self.scenario.name,
            "duration_s": float(self.float_run.t_s[-1] + self.scenario.rates.inner_dt_s),
            "max_position_deviation_m": self.max_position_deviation_m,
            "rms_position_deviation_m": self.rms_position_deviation_m,
            "max_voltage_deviation_v": self.max_voltage_deviation_v,
            "rms_voltage_deviation_v": self.rms_voltage_deviation_v,
            "float_rms_position_error_m": self.float_rms_position_error_m,
            "fixed_rms_position_error_m": self.fixed_rms_position_error_m,
            "fixed_over_float_rms_error": ratio,
            "float_mean_abs_du_v": self.float_mean_abs_du_v,
            "fixed_mean_abs_du_v": self.fixed_mean_abs_du_v,
            "saturation_events": self.saturation_events,
            "float_saturation_ticks": self.float_saturation_ticks,
            "overflow_events": self.overflow_events,
            "encoder_mismatch_ticks": self.encoder_mismatch_ticks,
            "floor_max_position_deviation_m": self.floor_max_position_deviation_m,
            "floor_max_voltage_deviation_v": self.floor_max_voltage_deviation_v,
            "signals": {
                d.name: {"unit": d.unit, "max": d.max_abs, "rms": d.rms, "max_lsb": d.max_lsb, "rms_lsb": d.rms_lsb}
                for d in self.deviations
            },
            "min_headroom_bits": min((h.headroom_bits for h in self.headroom if h.headroom_bits >= 0), default=None),
            "targets": [{"target": t, "pass": ok} for _, t, ok in compare_targets(self)],
        }


def _dev(a: np.ndarray, b: np.ndarray, *, angle: bool = False) -> np.ndarray:
    d = a - b
    if angle:
        d = (d + math.pi) % (2.0 * math.pi) - math.pi
    return np.abs(d)


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


def _headroom(fx: FixedPointController) -> tuple[HeadroomRow, ...]:
    from firmware_model.instrument import InstrumentedFmController

    fm = fx.fm
    assert isinstance(fm, InstrumentedFmController)
    rows = []
    for i, (name, unit, word, frac, _s, _slot) in enumerate(SIGNALS):
        fmt = f"int64 Q{63 - frac}.{frac}" if word == 64 else f"Q{31 - frac}.{frac}"
        if name == "e_th":
            fmt, scale = "BAM32 (signed)", BAM_LSB_RAD
        else:
            scale = 2.0**-frac
        rows.append(
            HeadroomRow(
                name=name, unit=unit if name != "e_th" else "rad", q_format=fmt,
                min_value=fm.sig_min[i] * scale if fm.n_steps else 0.0,
                max_value=fm.sig_max[i] * scale if fm.n_steps else 0.0,
                headroom_bits=fm.headroom_bits(i), saturations=fm.diag.counts[i],
            )
        )
    return tuple(rows)


def compare(scenario: Scenario, *, duration_s: float | None = None, progress: ProgressFn | None = None) -> CompareResult:
    """Float vs fixed (and the 1 um floor run) on the scenario's closed loop."""

    def part(i: int) -> ProgressFn | None:
        if progress is None:
            return None
        p = progress
        return lambda f: p((i + f) / 3.0)

    float_run = simulate(scenario, make_controller("eso-smc", scenario), duration_s=duration_s, progress=part(0))
    fx = FixedPointController(scenario, instrumented=True)
    fixed_run = simulate(scenario, fx, duration_s=duration_s, progress=part(1))
    ini = scenario.initial
    shifted = dataclasses.replace(scenario, initial=dataclasses.replace(ini, x_m=ini.x_m + FLOOR_SHIFT_M))
    floor_run = simulate(shifted, make_controller("eso-smc", shifted), duration_s=duration_s, progress=part(2))

    pos = np.hypot(fixed_run.x_m - float_run.x_m, fixed_run.y_m - float_run.y_m)
    floor_pos = np.hypot(floor_run.x_m - float_run.x_m, floor_run.y_m - float_run.y_m)
    volt = np.maximum(_dev(fixed_run.u_r_v, float_run.u_r_v), _dev(fixed_run.u_l_v, float_run.u_l_v))
    floor_volt = np.maximum(_dev(floor_run.u_r_v, float_run.u_r_v), _dev(floor_run.u_l_v, float_run.u_l_v))
    devs = []
    for name, unit, attr, lsb in COMPARED_SIGNALS:
        angle = attr.startswith("theta")
        d = _dev(getattr(fixed_run, attr), getattr(float_run, attr), angle=angle)
        fd = _dev(getattr(floor_run, attr), getattr(float_run, attr), angle=angle)
        devs.append(
            SignalDeviation(name=name, unit=unit, lsb=lsb, max_abs=float(d.max()), rms=_rms(d), floor_max_abs=float(fd.max()))
        )
    mf = compute_metrics(float_run)
    mx = compute_metrics(fixed_run)
    mismatch = (fixed_run.enc_r != float_run.enc_r) | (fixed_run.enc_l != float_run.enc_l)
    return CompareResult(
        scenario=scenario, float_run=float_run, fixed_run=fixed_run, floor_run=floor_run,
        deviations=tuple(devs), headroom=_headroom(fx),
        position_deviation_m=pos, floor_position_deviation_m=floor_pos, voltage_deviation_v=volt,
        max_position_deviation_m=float(pos.max()), rms_position_deviation_m=_rms(pos),
        max_voltage_deviation_v=float(volt.max()), rms_voltage_deviation_v=_rms(volt),
        float_rms_position_error_m=mf.rms_position_error_m, fixed_rms_position_error_m=mx.rms_position_error_m,
        float_mean_abs_du_v=mf.mean_abs_du_v, fixed_mean_abs_du_v=mx.mean_abs_du_v,
        saturation_events=int(np.count_nonzero(fixed_run.saturated)),
        float_saturation_ticks=int(np.count_nonzero(float_run.saturated)),
        overflow_events=fx.fm.diag.total, encoder_mismatch_ticks=int(np.count_nonzero(mismatch)),
        floor_max_position_deviation_m=float(floor_pos.max()), floor_max_voltage_deviation_v=float(floor_volt.max()),
    )


# Stated targets of the fixed-point model (README, docs/FIXED_POINT.md).
TARGET_MAX_POSITION_DEVIATION_M = 1e-3
TARGET_RMS_RATIO = 0.10  # fixed tracking RMS within 10 % of the float's
FLOOR_FACTOR = 1.5  # a deviation up to this x the floor run's counts as the floor's size


def _window_text(r: CompareResult) -> str:
    """The metrics window the tracking RMS used (sim.metrics: t >= 5 s, all of a shorter run)."""
    from sim.metrics import TRANSIENT_S

    t_last = float(r.float_run.t_s[-1])
    return f"t >= {TRANSIENT_S:g} s" if TRANSIENT_S <= t_last else f"t = 0-{t_last:g} s, a run shorter than {TRANSIENT_S:g} s"


def rms_error_floor_m(r: CompareResult) -> float:
    """The absolute floor of the RMS target: the floor run's max position deviation.

    Two runs on the same reference have tracking errors that differ, tick by tick, by at
    most the distance between their robots, so their tracking RMS values differ by at most
    the largest such distance (Minkowski). The floor run (float against itself, start moved
    by 1 um) measures that distance for a perturbation no arithmetic causes: a fixed-vs-float
    RMS difference within it is the closed loop's sensitivity, not quantisation. On a robot
    that tracks to a few um the 10 % ratio alone would fail on that noise."""
    return r.floor_max_position_deviation_m


def compare_targets(r: CompareResult, *, max_position_deviation_m: float = TARGET_MAX_POSITION_DEVIATION_M
                    ) -> list[tuple[str, str, bool]]:
    """Pass/fail against the stated targets, computed from the run: (summary key, text, passed).
    compare.md prints these, and `ddmr compare` exits 1 on any that fails (its
    --max-position-deviation-mm replaces the first target)."""
    f, x = r.float_rms_position_error_m, r.fixed_rms_position_error_m
    ratio = abs(x / f - 1.0) if f > 0 else math.inf
    floor = rms_error_floor_m(r)
    within_ratio = ratio <= TARGET_RMS_RATIO
    within_floor = abs(x - f) <= floor
    verdict = ("within the ratio" if within_ratio else
               "within the floor" if within_floor else "outside both")
    return [
        ("max_position_deviation", f"max position deviation {r.max_position_deviation_m * 1e3:.4f} mm <= "
         f"{max_position_deviation_m * 1e3:g} mm", r.max_position_deviation_m <= max_position_deviation_m),
        ("fixed_over_float_rms_error", f"fixed tracking RMS within {TARGET_RMS_RATIO:.0%} of float, or within the "
         f"floor run's max position deviation {floor * 1e3:.4f} mm of it: {x * 1e3:.4f} vs {f * 1e3:.4f} mm "
         f"({ratio:.2%}, difference {abs(x - f) * 1e3:.4f} mm; {verdict})", within_ratio or within_floor),
        ("overflow_events", f"no overflow events: {r.overflow_events}", r.overflow_events == 0),
    ]


def _voltage_explanation(r: CompareResult) -> list[str]:
    """What the voltage deviation is, from this run's own figures (never a fixed number)."""
    dv, floor = r.max_voltage_deviation_v, r.floor_max_voltage_deviation_v
    head = (f"The largest wheel-voltage deviation is {dv:.2f} V; the floor run (float against itself, "
            f"start moved by 1 um) reaches {floor:.2f} V.")
    if dv <= FLOOR_FACTOR * floor:
        return [head, "That is the floor's size: once the two plants differ by a fraction of a count, count",
                "transitions fall a tick apart and the velocity estimate, hence the voltage, differs for that",
                "tick, whatever the arithmetic" + (
                    f" (with {r.saturation_events} fixed / {r.float_saturation_ticks} float ticks at the "
                    "supply, a one-tick difference can span the whole supply range)." if r.saturation_events else ".")]
    return [head, f"That is more than {FLOOR_FACTOR:g}x the floor: count timing alone does not explain it;",
            "see the per-signal table and the headroom below."]


def report_markdown(r: CompareResult, figures: list[Path] | None = None) -> str:
    """The report: headline figures, per-signal deviations, headroom and saturation counts."""
    s = r.summary()
    lines = [
        f"# Fixed point vs float: {r.scenario.name}",
        "",
        r.scenario.description,
        "",
        "| figure | value |",
        "|---|---|",
        f"| max position deviation (fixed vs float) | {r.max_position_deviation_m * 1e3:.4f} mm |",
        f"| RMS position deviation | {r.rms_position_deviation_m * 1e3:.4f} mm |",
        f"| max / RMS wheel-voltage deviation | {r.max_voltage_deviation_v:.3f} V / {r.rms_voltage_deviation_v:.3f} V |",
        f"| float tracking RMS error ({_window_text(r)}) | {r.float_rms_position_error_m * 1e3:.4f} mm |",
        f"| fixed tracking RMS error ({_window_text(r)}) | {r.fixed_rms_position_error_m * 1e3:.4f} mm |",
        f"| fixed / float tracking RMS | {s['fixed_over_float_rms_error']:.5f} |",
        f"| supply saturation ticks (fixed / float) | {r.saturation_events} / {r.float_saturation_ticks} |",
        f"| overflow events (arithmetic saturations) | {r.overflow_events} |",
        f"| ticks with different encoder counts | {r.encoder_mismatch_ticks} of {r.float_run.t_s.size} |",
        f"| floor: float vs float with x0 + 1 um, max position / voltage deviation | "
        f"{r.floor_max_position_deviation_m * 1e3:.4f} mm / {r.floor_max_voltage_deviation_v:.3f} V |",
        "",
        *_voltage_explanation(r),
        "",
        "Targets:",
        "",
        *[f"- {'PASS' if ok else 'FAIL'}: {text}" for _, text, ok in compare_targets(r)],
        "",
        "## Per-signal deviation (|fixed - float| over the run)",
        "",
        "| signal | unit | max | RMS | LSB | max [LSB] | RMS [LSB] | floor max |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for d in r.deviations:
        lines.append(
            f"| {d.name} | {d.unit} | {d.max_abs:.4g} | {d.rms:.4g} | {d.lsb:.3g} | {d.max_lsb:.4g} | {d.rms_lsb:.4g} | {d.floor_max_abs:.4g} |"
        )
    lines += [
        "",
        "## Headroom and saturation counts (fixed run, instrumented)",
        "",
        "| signal | unit | format | min | max | headroom [bits] | saturations |",
        "|---|---|---|---|---|---|---|",
    ]
    for h in r.headroom:
        hb = "wraps" if h.headroom_bits < 0 else str(h.headroom_bits)
        lines.append(f"| {h.name} | {h.unit} | {h.q_format} | {h.min_value:.6g} | {h.max_value:.6g} | {hb} | {h.saturations} |")
    if figures:
        lines += ["", "## Figures", ""]
        lines += [f"![{p.stem}]({p.name})" for p in figures]
    return "\n".join(lines) + "\n"
