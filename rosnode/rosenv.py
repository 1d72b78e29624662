"""Before rclpy starts: DDS kept on this machine, and rclpy found (or a clear error).

DDS discovers peers by UDP multicast on every interface unless told otherwise. The node
sets ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST when it is unset (Jazzy's variable: discovery
only among processes on this host) and refuses any other value, a static peer list, or a
Fast DDS profile file of the user's (which can open any transport) unless the caller
passes allow_network=True (`ddmr ros --allow-network`).

The Jazzy wheels from the package index need no sourcing: their `ros_wheels_bootstrapper`
.pth re-executes the interpreter once at start-up with LD_LIBRARY_PATH pointing at the
wheels' shared libraries (nothing else: AMENT_PREFIX_PATH and RMW_IMPLEMENTATION may stay
unset, rmw_fastrtps_cpp is the default). An interpreter started without site (`-S`)
skips that and rclpy's C extension cannot load; the error says so.
"""

from __future__ import annotations

import os
from collections.abc import MutableMapping
from types import ModuleType

from common.errors import DdmrError

DISCOVERY_VAR = "ROS_AUTOMATIC_DISCOVERY_RANGE"
LOCALHOST = "LOCALHOST"
# variables that can take DDS off this host even with the range at LOCALHOST
NETWORK_VARS: tuple[str, ...] = ("ROS_STATIC_PEERS", "FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")
INSTALL_HINT = "pip install -e '.[ros]' -c constraints.txt"
BOOTSTRAP_VAR = "_ROS_WHEELS_BOOTSTRAP_COMPLETE"


class RosEnvError(DdmrError):
    """ROS is missing or its environment would let DDS leave this machine."""


def keep_dds_local(env: MutableMapping[str, str] | None = None, *, allow_network: bool = False) -> str:
    """Set ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST where unset; refuse a wider setting
    (unless allow_network). Returns the range in force. Call before rclpy.init."""
    e = os.environ if env is None else env
    cur = e.get(DISCOVERY_VAR, "")
    if cur == "":
        e[DISCOVERY_VAR] = LOCALHOST
        cur = LOCALHOST
    if allow_network:
        return cur
    if cur != LOCALHOST:
        raise RosEnvError(f"{DISCOVERY_VAR} = {cur!r} is invalid: allowed {LOCALHOST!r} (or unset): DDS stays on "
                          "this machine unless --allow-network is given")
    for var in NETWORK_VARS:
        if e.get(var, ""):
            raise RosEnvError(f"{var} = {e[var]!r} is invalid: allowed unset: it can take DDS off this machine; "
                              "unset it or pass --allow-network")
    return cur


def import_rclpy() -> ModuleType:
    """rclpy, or RosEnvError saying how to install it."""
    try:
        import rclpy
    except ImportError as exc:
        text = str(exc)
        if ".so" in text and not os.environ.get(BOOTSTRAP_VAR):
            raise RosEnvError(f"rclpy is installed but its libraries did not load ({text.splitlines()[0]}): the "
                              "ROS wheels set LD_LIBRARY_PATH from a .pth file at interpreter start-up; run Python "
                              "with site enabled (no -S)") from None
        raise RosEnvError(f"ROS 2 (rclpy) is not installed ({text.splitlines()[0] if text else exc!r}); "
                          f"install the extra: {INSTALL_HINT}") from None
    return rclpy


def ros_available() -> bool:
    """True when rclpy and the message packages import (tests skip on False)."""
    try:
        import diagnostic_msgs.msg  # noqa: F401
        import geometry_msgs.msg  # noqa: F401
        import nav_msgs.msg  # noqa: F401
        import rclpy  # noqa: F401
        import rosgraph_msgs.msg  # noqa: F401
        import sensor_msgs.msg  # noqa: F401
    except ImportError:
        return False
    return True
