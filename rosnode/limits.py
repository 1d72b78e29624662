"""Velocity, acceleration and jerk limits on cmd_vel, and the cmd_vel timeout.

The arithmetic is diff_drive_controller's (ROS 2 Jazzy, `speed_limiter.cpp`), one limiter
per channel (linear x, angular z): jerk first, then acceleration, then velocity, each only
when its `has_*_limits` flag is set, each from the last two commands sent (v0, v1) and the
command period dt. min_* left as NaN means -max_* (as there); a flag set without its max
is refused (diff_drive_controller throws). Pure Python: no ROS needed.

The timeout is diff_drive_controller's too: a command older than `cmd_vel_timeout_s`
(from its header stamp; a zero stamp counts as its arrival time) is replaced by zero, and
that zero goes through the limiter, so the robot comes to a stop within the acceleration
and jerk limits rather than at once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from common.errors import ConfigError


@dataclass(frozen=True, kw_only=True)
class ChannelLimits:
    """One channel's limits (diff_drive_controller's `linear.x.*` or `angular.z.*`).

    Units are the channel's: m/s, m/s^2, m/s^3 (linear) or rad/s, rad/s^2, rad/s^3 (angular).
    """

    has_velocity_limits: bool = False
    has_acceleration_limits: bool = False
    has_jerk_limits: bool = False
    max_velocity: float = math.nan
    min_velocity: float = math.nan  # NaN: -max_velocity
    max_acceleration: float = math.nan
    min_acceleration: float = math.nan  # NaN: -max_acceleration
    max_jerk: float = math.nan
    min_jerk: float = math.nan  # NaN: -max_jerk

    def validate(self, prefix: str) -> None:
        """A set flag needs a finite max (and a min <= max); errors name `prefix.field`."""
        for flag, kind in ((self.has_velocity_limits, "velocity"), (self.has_acceleration_limits, "acceleration"),
                           (self.has_jerk_limits, "jerk")):
            if not flag:
                continue
            hi = getattr(self, f"max_{kind}")
            lo = getattr(self, f"min_{kind}")
            if not math.isfinite(hi):
                raise ConfigError(f"{prefix}.max_{kind}", hi,
                                  f"a finite number (has_{kind}_limits is true; diff_drive_controller refuses it too)")
            if not (math.isnan(lo) or (math.isfinite(lo) and lo <= hi)):
                raise ConfigError(f"{prefix}.min_{kind}", lo, f"NaN (meaning -max_{kind}) or a number <= {hi:g}")
            if kind != "velocity" and not (hi >= 0.0 and (math.isnan(lo) or lo <= 0.0)):
                # a rate bound that excludes 0 would never let the command settle
                raise ConfigError(f"{prefix}.max_{kind}", hi, f"max_{kind} >= 0 >= min_{kind}")

    def bounds(self, kind: str) -> tuple[float, float]:
        """(min, max) of `kind` ("velocity", "acceleration", "jerk"), min defaulted to -max."""
        hi = float(getattr(self, f"max_{kind}"))
        lo = float(getattr(self, f"min_{kind}"))
        return (-hi if math.isnan(lo) else lo), hi


def _clamp(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else hi if v > hi else v


class SpeedLimiter:
    """One channel's limiter; `limit()` is diff_drive_controller's SpeedLimiter::limit.

    Holds no history itself: the caller passes the last two commands (CommandLimiter does).
    """

    __slots__ = ("_acc", "_jerk", "_vel", "has_acc", "has_jerk", "has_vel")

    def __init__(self, lim: ChannelLimits, prefix: str) -> None:
        lim.validate(prefix)
        self.has_vel = lim.has_velocity_limits
        self.has_acc = lim.has_acceleration_limits
        self.has_jerk = lim.has_jerk_limits
        self._vel = lim.bounds("velocity") if self.has_vel else (0.0, 0.0)
        self._acc = lim.bounds("acceleration") if self.has_acc else (0.0, 0.0)
        self._jerk = lim.bounds("jerk") if self.has_jerk else (0.0, 0.0)

    def limit(self, v: float, v0: float, v1: float, dt_s: float) -> float:
        """v limited by jerk (from v0, v1), then acceleration (from v0), then velocity."""
        if self.has_jerk:
            dv, dv0 = v - v0, v0 - v1
            dt2 = 2.0 * dt_s * dt_s
            v = v0 + dv0 + _clamp(dv - dv0, self._jerk[0] * dt2, self._jerk[1] * dt2)
        if self.has_acc:
            v = v0 + _clamp(v - v0, self._acc[0] * dt_s, self._acc[1] * dt_s)
        if self.has_vel:
            v = _clamp(v, self._vel[0], self._vel[1])
        return v


@dataclass(frozen=True, kw_only=True)
class CommandLimits:
    """What the node applies to cmd_vel (ROS parameters `cmd_vel_timeout`, `linear.x.*`, `angular.z.*`)."""

    linear: ChannelLimits = ChannelLimits()  # [m/s, m/s^2, m/s^3]
    angular: ChannelLimits = ChannelLimits()  # [rad/s, rad/s^2, rad/s^3]
    cmd_vel_timeout_s: float = 0.5  # diff_drive_controller's default

    def validate(self) -> None:
        self.linear.validate("linear.x")
        self.angular.validate("angular.z")
        if not 0.0 < self.cmd_vel_timeout_s <= 60.0:
            raise ConfigError("cmd_vel_timeout", self.cmd_vel_timeout_s, "a number of seconds in (0, 60]")


class CommandLimiter:
    """The last command received, its timeout and both channels' limiters, stepped once per
    command period. Allocated once; `reset()` forgets the history (a stop, a path taking over)."""

    __slots__ = (
        "_ang", "_lin", "last_rx_s", "limited_steps", "timeout_s", "timeouts", "v0_mps", "v1_mps", "v_in_mps",
        "w0_radps", "w1_radps", "w_in_radps",
    )

    def __init__(self, limits: CommandLimits) -> None:
        limits.validate()
        self._lin = SpeedLimiter(limits.linear, "linear.x")
        self._ang = SpeedLimiter(limits.angular, "angular.z")
        self.timeout_s = limits.cmd_vel_timeout_s
        self.timeouts = 0  # commands that went stale (counted once each)
        self.limited_steps = 0  # steps whose output differed from the input (saturation)
        self.reset()

    def reset(self) -> None:
        self.v_in_mps = self.w_in_radps = 0.0
        self.v0_mps = self.v1_mps = 0.0  # last two outputs (diff_drive_controller's previous_commands_)
        self.w0_radps = self.w1_radps = 0.0
        self.last_rx_s = -math.inf  # stamp of the last command (no command yet: stale)

    def command(self, v_mps: float, w_radps: float, stamp_s: float) -> None:
        """A cmd_vel arrived: its x and z (the rest of the Twist is ignored, as there)."""
        self.v_in_mps, self.w_in_radps = v_mps, w_radps
        self.last_rx_s = stamp_s

    def active(self, now_s: float) -> bool:
        """True while the last command is fresh or the robot is still coming to rest."""
        return self.fresh(now_s) or self.v0_mps != 0.0 or self.w0_radps != 0.0

    def fresh(self, now_s: float) -> bool:
        return now_s - self.last_rx_s <= self.timeout_s

    def step(self, now_s: float, dt_s: float) -> tuple[float, float]:
        """The limited (v [m/s], w [rad/s]) to send now."""
        if not self.fresh(now_s) and (self.v_in_mps != 0.0 or self.w_in_radps != 0.0):
            self.timeouts += 1
            self.v_in_mps = self.w_in_radps = 0.0
        v = self._lin.limit(self.v_in_mps, self.v0_mps, self.v1_mps, dt_s)
        w = self._ang.limit(self.w_in_radps, self.w0_radps, self.w1_radps, dt_s)
        if v != self.v_in_mps or w != self.w_in_radps:
            self.limited_steps += 1
        # settle exactly: without it a jerk-limited approach to 0 can leave a tiny residue
        if self.v_in_mps == 0.0 and abs(v) < 1e-9:
            v = 0.0
        if self.w_in_radps == 0.0 and abs(w) < 1e-9:
            w = 0.0
        self.v1_mps, self.v0_mps = self.v0_mps, v
        self.w1_radps, self.w0_radps = self.w0_radps, w
        return v, w
