"""A stand-in for hil.host_node.HostNode with the same API, for the node's tests.

The robot is kinematic: in trajectory mode it sits exactly on each reference sample (one
per outer tick), in velocity mode it moves with the last commanded (v, w), and without a
command for 0.1 s (the host's 10 Hz rule) or after stop() it decelerates at
STOP_DECEL_MPS2 / STOP_DECEL_RADPS2 to rest. Time: outer ticks of the wall clock since the
start (realtime), or one tick per poll() (lockstep: the fastest simulated time).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

from sim.controller_api import RefSample
from sim.scenario import Scenario

STOP_DECEL_MPS2 = 1.0
STOP_DECEL_RADPS2 = 3.0
VELOCITY_HOLD_S = 0.1


@dataclass(kw_only=True)
class FakeState:
    outer_index: int
    t_s: float
    x_m: float
    y_m: float
    theta_rad: float
    v_mps: float = 0.0
    w_radps: float = 0.0
    wheel_pos_r_rad: float = 0.0
    wheel_pos_l_rad: float = 0.0
    omega_r_radps: float = 0.0
    omega_l_radps: float = 0.0
    f0hat_v_mps2: float = 0.0
    f0hat_w_radps2: float = 0.0
    saturated: bool = False
    mode: str = "idle"
    ref_missing: int = 0
    extrapolated: bool = False


def _toward(x: float, target: float, step: float) -> float:
    return target if abs(target - x) <= step else x + math.copysign(step, target - x)


class FakeHost:
    def __init__(self, scenario: Scenario, *, lockstep: bool = False, pose: tuple[float, float, float] | None = None):
        self.sc = scenario
        self.dt = scenario.rates.outer_dt_s
        self.lockstep = lockstep
        self.t0 = time.monotonic()
        x, y, th = pose if pose is not None else (scenario.initial.x_m, scenario.initial.y_m, scenario.initial.theta_rad)
        self._st = FakeState(outer_index=0, t_s=0.0, x_m=x, y_m=y, theta_rad=th)
        self.samples: list[RefSample] = []
        self.follow_start = 0
        self.cmd = (0.0, 0.0)
        self.cmd_index = 0
        self.calls: list[tuple[str, int]] = []  # (what, outer index): follow, set_velocity, stop
        self.published: list[FakeState] = []
        self.polls = 0

    @property
    def state(self) -> FakeState | None:
        return None if self._st.outer_index == 0 else self._st

    def diagnostics(self) -> dict[str, int | str]:
        return {"drive_state": "RUNNING", "crc_errors": 0, "counter_errors": 0, "watchdog_trips": 0}

    def poll(self, timeout_s: float = 0.0) -> None:
        self.polls += 1
        target = self._st.outer_index + 1 if self.lockstep else int((time.monotonic() - self.t0) / self.dt)
        while self._st.outer_index < target:
            self._tick()

    def follow(self, samples: Sequence[RefSample], *, start_outer: int | None = None) -> int:
        self.samples = list(samples)
        self.follow_start = self._st.outer_index + 1 if start_outer is None else start_outer
        self._st.mode = "trajectory"
        self.calls.append(("follow", self._st.outer_index))
        return self.follow_start

    def set_velocity(self, v_mps: float, w_radps: float) -> None:
        self.cmd = (v_mps, w_radps)
        self.cmd_index = self._st.outer_index
        self._st.mode = "velocity"
        self.calls.append(("set_velocity", self._st.outer_index))

    def stop(self) -> None:
        if self._st.mode != "idle":
            self._st.mode = "stopping"
        self.calls.append(("stop", self._st.outer_index))

    def _move(self, v: float, w: float) -> None:
        s, d, al = self._st, self.sc.load.d_m, self.sc.load.alpha_rad
        ax, ay = s.x_m - d * math.cos(s.theta_rad + al), s.y_m - d * math.sin(s.theta_rad + al)
        th_mid = s.theta_rad + 0.5 * w * self.dt
        ax += v * math.cos(th_mid) * self.dt
        ay += v * math.sin(th_mid) * self.dt
        s.theta_rad += w * self.dt
        s.x_m, s.y_m = ax + d * math.cos(s.theta_rad + al), ay + d * math.sin(s.theta_rad + al)
        s.v_mps, s.w_radps = v, w

    def _tick(self) -> None:
        s = self._st
        s.outer_index += 1
        s.t_s = s.outer_index * self.dt
        if s.mode == "trajectory":
            k = s.outer_index - self.follow_start
            if 0 <= k < len(self.samples):
                r = self.samples[k]
                s.x_m, s.y_m, s.theta_rad, s.v_mps, s.w_radps = r.x_m, r.y_m, r.theta_rad, r.v_mps, r.w_radps
            elif k >= len(self.samples):
                s.v_mps = s.w_radps = 0.0
                s.mode = "idle"
        elif s.mode == "velocity":
            if (s.outer_index - self.cmd_index) * self.dt > VELOCITY_HOLD_S:
                s.mode = "stopping"
            else:
                self._move(*self.cmd)
        if s.mode == "stopping":
            v = _toward(s.v_mps, 0.0, STOP_DECEL_MPS2 * self.dt)
            w = _toward(s.w_radps, 0.0, STOP_DECEL_RADPS2 * self.dt)
            self._move(v, w)
            if v == 0.0 and w == 0.0:
                s.mode = "idle"
        r, b = self.sc.robot.r_m, self.sc.robot.b_m
        s.omega_r_radps = (s.v_mps + b * s.w_radps) / r
        s.omega_l_radps = (s.v_mps - b * s.w_radps) / r
        s.wheel_pos_r_rad += s.omega_r_radps * self.dt
        s.wheel_pos_l_rad += s.omega_l_radps * self.dt
        self.published.append(FakeState(**s.__dict__))
