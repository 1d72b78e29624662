"""The shape of the host side the node drives (hil.host_node.HostNode), as Protocols.

The node is handed a host object rather than building one, so it runs against the real
HostNode either way: the plant emulator's HIL loop on this machine (hil.host_loop.HostLoop,
also what the tests run), or a real bus with the controller board on it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, Protocol

from sim.controller_api import RefSample


class RobotStateLike(Protocol):
    """hil.host_node.RobotState (a frozen dataclass: read-only members), the controller's
    latest state at the outer rate."""

    @property
    def outer_index(self) -> int: ...

    @property
    def t_s(self) -> float: ...  # controller time = outer_index * outer period

    @property
    def x_m(self) -> float: ...  # odometry pose of the COM point

    @property
    def y_m(self) -> float: ...

    @property
    def theta_rad(self) -> float: ...

    @property
    def v_mps(self) -> float: ...  # measured

    @property
    def w_radps(self) -> float: ...

    @property
    def wheel_pos_r_rad(self) -> float: ...

    @property
    def wheel_pos_l_rad(self) -> float: ...

    @property
    def omega_r_radps(self) -> float: ...

    @property
    def omega_l_radps(self) -> float: ...

    @property
    def f0hat_v_mps2(self) -> float: ...  # the ESO's estimates

    @property
    def f0hat_w_radps2(self) -> float: ...

    @property
    def saturated(self) -> bool: ...

    @property
    def mode(self) -> str: ...  # idle | trajectory | velocity | stopping

    @property
    def ref_missing(self) -> int: ...  # reference samples the controller missed

    @property
    def controller(self) -> str: ...  # init | running | hold | safe_stop

    @property
    def drive(self) -> str: ...  # init | ready | running | fault (as the controller last heard it)

    @property
    def drive_fault(self) -> bool: ...  # the drive reports fault flags


class HostLike(Protocol):
    """hil.host_node.HostNode's API as the node uses it."""

    def poll(self, timeout_s: float = 0.0) -> None: ...

    def follow(self, samples: Sequence[RefSample], *, start_outer: int | None = None) -> int: ...

    def set_velocity(self, v_mps: float, w_radps: float) -> None: ...

    def stop(self) -> None: ...

    @property
    def state(self) -> RobotStateLike | None: ...

    def diagnostics(self) -> Mapping[str, Any]: ...
