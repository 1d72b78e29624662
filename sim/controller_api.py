"""The boundary every controller implements: float (sim), fixed point (firmware_model via hil).

The closed loop (sim.closed_loop) and the HIL controller node drive any object of this
shape, so the float reference, the baseline and the firmware model run the same loop.
See docs/ALGORITHM.md for the exact per-tick sequence.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

ENCODER_MODULUS = 1 << 24  # encoder counts cross the boundary as uint24, as the CAN frame carries them


@dataclass(frozen=True, kw_only=True)
class RefSample:
    """Reference robot sample at one tick: COM pose and its velocity inputs."""

    x_m: float
    y_m: float
    theta_rad: float
    v_mps: float
    w_radps: float


@dataclass(kw_only=True)
class Telemetry:
    """What a controller exposes for logging after each step (floats, in SI units)."""

    v_meas_mps: float = 0.0
    w_meas_radps: float = 0.0
    v_cmd_mps: float = 0.0  # v_p of the kinematic controller
    w_cmd_radps: float = 0.0  # w_p
    f0hat_v_mps2: float = 0.0  # ESO x2hat, channel 1 (0 for the baseline)
    f0hat_w_radps2: float = 0.0  # ESO x2hat, channel 2
    x_odo_m: float = 0.0  # odometry COM pose
    y_odo_m: float = 0.0
    theta_odo_rad: float = 0.0
    saturated: bool = False


class Controller(Protocol):
    """A wheel-voltage controller running at the inner rate with its own outer-loop schedule."""

    name: str

    def reset(self, *, pose0: tuple[float, float, float], enc_r0: int, enc_l0: int) -> None:
        """Start from a known COM pose (x [m], y [m], theta [rad]) and the current counts."""
        ...

    def step(self, enc_r: int, enc_l: int, ref: RefSample) -> tuple[float, float]:
        """One inner tick: uint24 counts in, (u_r, u_l) [V] out. `ref` is the reference at
        this tick; the controller reads it only on its outer ticks (k mod N == 0)."""
        ...

    def telemetry(self) -> Telemetry:
        """Values of the last step, for logging (never used by the loop itself)."""
        ...
