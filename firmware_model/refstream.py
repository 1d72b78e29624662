"""The reference a controller takes from a host over CAN (protocol RefSample /
VelocitySetpoint), integer only: what the board does between the bus and `set_reference`.

Trajectory mode: the host sends, for each outer tick j, the reference sample in the
controller's own formats (x_r, y_r Q11.20, th_r BAM32 as uint32, v_r, w_r Q7.24), five frames stamped
j mod 32. A part is filed under the absolute tick it names in the window [j_now - 16,
j_now + 15] (j_now: the next outer tick); a stamp behind j_now is late (dropped, counted).
At outer tick j the complete sample j is taken as it is, so a host that sends exactly what
the in-process reference computes gives the in-process run bit for bit. A missing sample
(not all five parts in time) is extrapolated: the reference robot moves on for one outer
period at its last (v_r, w_r) (counted, `extrapolated` in the state frame); after
REF_TIMEOUT_TICKS missing in a row the controller stops the robot (STOPPING).

Velocity mode (as cmd_vel): (v, w) setpoints in mm/s and mrad/s. The controller integrates
its own reference robot: each outer tick the pose moves one period at the current (v_r,
w_r), then (v_r, w_r) move towards the setpoint by at most ACCEL_MPS2 / ALPHA_RADPS2 x T.
No setpoint for VEL_TIMEOUT_TICKS: the setpoint becomes 0 (STOPPING); a setpoint of (0, 0) is
a stop too.

STOPPING: the velocity ramp towards (0, 0) along the current path; the robot keeps
tracking the reference (a controlled stop, not a brake) and the mode becomes IDLE once
both are 0. IDLE: the reference holds its pose (at start: the robot's own start pose).

The reference robot is the one the in-process reference integrates (sim.reference: the
COM point of a robot with the same d, alpha): x' = (v - w d sin a) cos th - w d cos a sin th,
y' = (v - w d sin a) sin th + w d cos a cos th, th' = w; here forward Euler at the outer rate.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

from firmware_model.errors import FixedConfigError
from firmware_model.fixed_config import FixedConfig
from firmware_model.qmath import q_mul_rnd
from firmware_model.qtrig import q30_cos, q30_sin

REF_PARTS = 5  # x_r, y_r, th_r, v_r, w_r
REF_SLOTS = 32  # the stamp is the outer tick mod 32
REF_EARLY_MAX = 15  # a part at most 15 outer ticks ahead of the next tick
REF_TIMEOUT_TICKS = 10  # missing samples in a row -> STOPPING (100 ms at 100 Hz)
VEL_TIMEOUT_TICKS = 50  # no VelocitySetpoint for 50 outer ticks -> STOPPING (500 ms at 100 Hz)
ACCEL_MPS2 = 1.0  # the controller's own ramp limits (velocity mode and stopping)
ALPHA_RADPS2 = 2.0
VW_MAX_Q24 = 1 << 28  # |v_r|, |w_r| taken up to 16 m/s, 16 rad/s (clamped): every product stays in int64
OUTER_HZ_MIN, OUTER_HZ_MAX = 10, 10_000  # the stream's outer rates (the heading step's product bound)
_I32_MAX = (1 << 31) - 1
_I32_MIN = -(1 << 31)
_MASK32 = 0xFFFFFFFF
_ALL = (1 << REF_PARTS) - 1


class RefMode(IntEnum):
    IDLE = 0
    TRAJECTORY = 1
    VELOCITY = 2
    STOPPING = 3


@dataclass(frozen=True, kw_only=True)
class RefStreamConfig:
    """Integer constants of the stream (C: fm_refstream_cfg_t), from the controller's config."""

    inv16hz_q32: int  # 2^32 / (16 outer_hz): a Q7.24 speed times this >> 32 is the Q11.20 step
    th_step_q32: int  # 2^8 2^32 / (2 pi outer_hz): a Q7.24 yaw rate times this >> 32 is the BAM32 step
    dsa_q30: int  # d sin(alpha), Q1.30 m
    dca_q30: int  # d cos(alpha), Q1.30 m
    dv_q24: int  # ACCEL_MPS2 / outer_hz, Q7.24
    dw_q24: int  # ALPHA_RADPS2 / outer_hz, Q7.24
    mmps_q44: int  # 2^44 / 1000: mm/s (or mrad/s) times this >> 20 is Q7.24


INV_2PI_Q48 = 44798133900177  # round(2^48 / (2 pi)): the one irrational constant, as a literal (C: the same)
MMPS_Q44 = 17592186044  # round(2^44 / 1000)
_ACCEL_Q24 = 1 << 24  # ACCEL_MPS2 in Q7.24
_ALPHA_Q24 = 2 << 24  # ALPHA_RADPS2 in Q7.24


def refstream_config(cfg: FixedConfig) -> RefStreamConfig:
    """The constants for a controller configuration (outer_hz, d, alpha), integer only (C:
    `fm_refstream_config`): each a rounded integer division, exact in both."""
    hz = cfg.outer_hz
    if not OUTER_HZ_MIN <= hz <= OUTER_HZ_MAX:
        raise FixedConfigError("rates.outer_hz", hz, f"an integer in [{OUTER_HZ_MIN}, {OUTER_HZ_MAX}] for a reference "
                               "over CAN (the heading step's product must fit int64)")
    return RefStreamConfig(
        inv16hz_q32=((1 << 32) + 8 * hz) // (16 * hz),
        th_step_q32=(INV_2PI_Q48 + (hz << 7)) // (hz << 8),
        dsa_q30=q_mul_rnd(cfg.d_q30, q30_sin(cfg.alpha_bam), 30),
        dca_q30=q_mul_rnd(cfg.d_q30, q30_cos(cfg.alpha_bam), 30),
        dv_q24=(_ACCEL_Q24 + hz // 2) // hz,
        dw_q24=(_ALPHA_Q24 + hz // 2) // hz,
        mmps_q44=MMPS_Q44,
    )


def _sat32(x: int) -> int:
    return _I32_MIN if x < _I32_MIN else _I32_MAX if x > _I32_MAX else x


def _clamp_vw(x: int) -> int:
    return -VW_MAX_Q24 if x < -VW_MAX_Q24 else VW_MAX_Q24 if x > VW_MAX_Q24 else x


def _toward(x: int, target: int, step: int) -> int:
    d = target - x
    if d > step:
        d = step
    elif d < -step:
        d = -step
    return x + d


class RefStream:
    """The controller's reference source between the host link and the tick.

    C: `fm_refstream_t`; `fm_ref_part()`, `fm_ref_velocity()`, `fm_ref_next()`."""

    __slots__ = (
        "_slot_j", "_slot_mask", "_slot_val", "bad_part", "cfg", "extrapolated", "late", "missing",
        "missing_run", "mode", "stops", "th_r", "v_r", "v_set", "vel_age", "w_r", "w_set", "x_r", "y_r",
    )

    def __init__(self, cfg: RefStreamConfig) -> None:
        self.cfg = cfg
        self._slot_j = [-1] * REF_SLOTS
        self._slot_mask = [0] * REF_SLOTS
        self._slot_val = [[0] * REF_PARTS for _ in range(REF_SLOTS)]
        self.reset(0, 0, 0)

    def reset(self, x_q20: int, y_q20: int, th_bam: int) -> None:
        """IDLE at the robot's start pose (the reference holds it until a stream begins)."""
        for i in range(REF_SLOTS):
            self._slot_j[i] = -1
            self._slot_mask[i] = 0
        self.mode = RefMode.IDLE
        self.x_r, self.y_r, self.th_r = x_q20, y_q20, th_bam & _MASK32
        self.v_r = self.w_r = 0
        self.v_set = self.w_set = 0
        self.vel_age = 0
        self.missing = self.missing_run = self.late = self.bad_part = self.stops = 0
        self.extrapolated = False

    # --- frames (between ticks) -------------------------------------------------------

    def on_part(self, part: int, stamp: int, value: int, j_next: int) -> bool:
        """File one RefSample part; j_next is the next outer tick's index. False: refused
        (a part number over 4, or a stamp outside the window: late)."""
        if not 0 <= part < REF_PARTS:
            self.bad_part += 1
            return False
        d = (stamp - j_next) % REF_SLOTS
        if d > REF_EARLY_MAX:  # names a tick before j_next
            self.late += 1
            return False
        j = j_next + d
        i = j % REF_SLOTS
        if self._slot_j[i] != j:
            self._slot_j[i] = j
            self._slot_mask[i] = 0
        self._slot_val[i][part] = value
        self._slot_mask[i] |= 1 << part
        return True

    def on_velocity(self, v_mmps: int, w_mradps: int) -> None:
        """A VelocitySetpoint: velocity mode from the current reference on; (0, 0) is a stop
        (STOPPING, then IDLE; IDLE and STOPPING stay as they are). Samples the trajectory
        stream had queued are dropped: the last stream to arrive wins."""
        for i in range(REF_SLOTS):  # the velocity stream replaces what the trajectory stream had queued
            self._slot_j[i] = -1
            self._slot_mask[i] = 0
        k = self.cfg.mmps_q44
        self.v_set = _clamp_vw((v_mmps * k + (1 << 19)) >> 20)
        self.w_set = _clamp_vw((w_mradps * k + (1 << 19)) >> 20)
        self.vel_age = 0
        if self.v_set == 0 and self.w_set == 0:  # a stop asked for: ramp down, then IDLE
            if self.mode in (RefMode.TRAJECTORY, RefMode.VELOCITY):
                self._stop()
        elif self.mode != RefMode.VELOCITY:
            self.mode = RefMode.VELOCITY
            self.missing_run = 0

    def has_sample(self, j: int) -> bool:
        """All five parts of outer tick j's sample are in."""
        i = j % REF_SLOTS
        return self._slot_j[i] == j and self._slot_mask[i] == _ALL

    # --- the outer tick ---------------------------------------------------------------

    def _advance(self) -> None:
        """The reference robot one outer period on at (v_r, w_r) (forward Euler)."""
        c = self.cfg
        ce, se = q30_cos(self.th_r), q30_sin(self.th_r)
        q = self.v_r - q_mul_rnd(self.w_r, c.dsa_q30, 30)  # Q7.24
        wd = q_mul_rnd(self.w_r, c.dca_q30, 30)
        xd = q_mul_rnd(q, ce, 30) - q_mul_rnd(wd, se, 30)  # Q7.24 m/s
        yd = q_mul_rnd(q, se, 30) + q_mul_rnd(wd, ce, 30)
        self.x_r = _sat32(self.x_r + q_mul_rnd(xd, c.inv16hz_q32, 32))
        self.y_r = _sat32(self.y_r + q_mul_rnd(yd, c.inv16hz_q32, 32))
        self.th_r = (self.th_r + q_mul_rnd(self.w_r, c.th_step_q32, 32)) & _MASK32

    def _stop(self) -> None:
        self.mode = RefMode.STOPPING
        self.stops += 1

    def _ramp(self, v_target: int, w_target: int) -> None:
        self.v_r = _toward(self.v_r, v_target, self.cfg.dv_q24)
        self.w_r = _toward(self.w_r, w_target, self.cfg.dw_q24)

    def next(self, j: int) -> tuple[int, int, int, int, int]:
        """The reference for outer tick j: (x_r, y_r Q11.20, th_r BAM32 as uint32, v_r, w_r Q7.24)."""
        i = j % REF_SLOTS
        self.extrapolated = False
        if self._slot_j[i] == j and self._slot_mask[i] == _ALL:
            v = self._slot_val[i]
            self.x_r, self.y_r, self.th_r = v[0], v[1], v[2] & _MASK32
            self.v_r, self.w_r = _clamp_vw(v[3]), _clamp_vw(v[4])
            self.mode = RefMode.TRAJECTORY
            self.missing_run = 0
        elif self.mode == RefMode.TRAJECTORY:
            self.missing += 1
            self.missing_run += 1
            self.extrapolated = True
            self._advance()
            if self.missing_run >= REF_TIMEOUT_TICKS:
                self._stop()
        elif self.mode == RefMode.VELOCITY:
            self._advance()
            self.vel_age += 1
            if self.vel_age > VEL_TIMEOUT_TICKS:
                self._stop()
                self._ramp(0, 0)
            else:
                self._ramp(self.v_set, self.w_set)
        elif self.mode == RefMode.STOPPING:
            self._advance()
            self._ramp(0, 0)
            if self.v_r == 0 and self.w_r == 0:
                self.mode = RefMode.IDLE
        self._slot_j[i] = -1  # taken, incomplete or stale: free (parts are filed at j_next or later only)
        self._slot_mask[i] = 0
        return self.x_r, self.y_r, self.th_r, self.v_r, self.w_r


# --- the state frames' words (C: fm_state_words) ----------------------------------------


def mm_from_q20(x_q20: int) -> int:
    """Q11.20 m -> mm, round half up, saturated to int20 (+/-524.287 m)."""
    mm = (x_q20 * 1000 + (1 << 19)) >> 20
    return max(-(1 << 19), min((1 << 19) - 1, mm))


def bam16_from_bam32(th_bam: int) -> int:
    return (((th_bam & _MASK32) + (1 << 15)) >> 16) & 0xFFFF


def milli_sat16(x_q: int, frac: int) -> int:
    """A Q.frac value in milli-units, round half up, saturated to int16."""
    m = (x_q * 1000 + (1 << (frac - 1))) >> frac
    return max(-32768, min(32767, m))
