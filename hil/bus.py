"""The bus adapter: open a python-can bus (SocketCAN vcan or the in-process virtual bus),
acceptance filters for each node, and the glue between can.Message and hil.protocol.

Frame packing stays in hil.protocol (pure functions); this is the only module of the
protocol layer that touches python-can or sockets.
"""

from __future__ import annotations

import socket
from dataclasses import dataclass
from pathlib import Path

import can
import can.typechecking

from hil.protocol.codec import (
    CMD_ID_MAX,
    CONTROLLER_TX_CMDS,
    DEFAULT_NODE_ID,
    DRIVE_TX_CMDS,
    Message,
    encode,
    frame_id,
)
from hil.protocol.e2e import E2EReceiver, RxResult
from sim.errors import ConfigError, DdmrError

BUS_KINDS: tuple[str, ...] = ("auto", "virtual", "socketcan")
DEFAULT_CHANNEL = "vcan0"
DEFAULT_VIRTUAL_CHANNEL = "ddmr"  # the in-process bus every node of one process shares
_ARPHRD_CAN = 280  # /sys/class/net/<ch>/type of a CAN interface
_IFF_UP = 0x1

CanFilter = can.typechecking.CanFilter  # python-can's {"can_id", "can_mask", "extended"}


class BusUnavailableError(DdmrError):
    """`--bus socketcan` was asked for but the channel cannot be used."""


@dataclass(frozen=True, kw_only=True)
class VcanStatus:
    up: bool
    reason: str  # why not (or "up"), for the message `--bus auto` prints


def vcan_status(channel: str = DEFAULT_CHANNEL) -> VcanStatus:
    """Whether `channel` is a CAN interface that is up and a raw CAN socket binds to it."""
    sysdir = Path("/sys/class/net") / channel
    if not sysdir.exists():
        return VcanStatus(up=False, reason=f"{sysdir} does not exist")
    try:
        if int((sysdir / "type").read_text()) != _ARPHRD_CAN:
            return VcanStatus(up=False, reason=f"{channel} is not a CAN interface")
        if not int((sysdir / "flags").read_text(), 16) & _IFF_UP:
            return VcanStatus(up=False, reason=f"{channel} is down (ip link set up {channel})")
    except (OSError, ValueError) as exc:
        return VcanStatus(up=False, reason=f"cannot read {sysdir}: {exc}")
    if not hasattr(socket, "AF_CAN"):
        return VcanStatus(up=False, reason="this Python has no AF_CAN")
    try:
        with socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW) as s:
            s.bind((channel,))
    except OSError as exc:
        return VcanStatus(up=False, reason=f"a CAN_RAW socket on {channel} fails: {exc}")
    return VcanStatus(up=True, reason="up")


def vcan_is_up(channel: str = DEFAULT_CHANNEL) -> bool:
    return vcan_status(channel).up


def resolve_bus_kind(kind: str, channel: str = DEFAULT_CHANNEL) -> tuple[str, str]:
    """("virtual" | "socketcan", why): what `kind` means on this machine right now."""
    if kind not in BUS_KINDS:
        raise ConfigError("bus", kind, " | ".join(BUS_KINDS))
    if kind == "virtual":
        return "virtual", "requested"
    status = vcan_status(channel)
    if kind == "socketcan":
        if not status.up:
            raise BusUnavailableError(
                f"--bus socketcan: {channel} is not usable ({status.reason}); bring it up "
                f"(`ddmr vcan up --channel {channel}`), run inside a VM with vcan "
                "(`ddmr vcan run -- ...`), or use --bus virtual"
            )
        return "socketcan", "requested"
    if status.up:
        return "socketcan", f"{channel} is up"
    return "virtual", f"{channel} is not up: {status.reason}"


def open_bus(
    kind: str = "auto",
    channel: str = DEFAULT_CHANNEL,
    *,
    can_filters: list[CanFilter] | None = None,
    virtual_channel: str = DEFAULT_VIRTUAL_CHANNEL,
    receive_own_messages: bool = False,
) -> tuple[can.BusABC, str]:
    """Open a bus; returns it and a one-line description saying which transport and why.

    `auto` uses SocketCAN on `channel` when it is up, else python-can's in-process
    `virtual` bus on `virtual_channel` (only nodes of the same process see it). The caller
    owns the bus: close it with `bus.shutdown()` (or use it as a context manager).
    """
    resolved, why = resolve_bus_kind(kind, channel)
    if resolved == "socketcan":
        bus = can.Bus(
            interface="socketcan",
            channel=channel,
            can_filters=can_filters,
            receive_own_messages=receive_own_messages,
        )
        return bus, f"socketcan {channel} ({why})"
    bus = can.Bus(
        interface="virtual",
        channel=virtual_channel,
        can_filters=can_filters,
        receive_own_messages=receive_own_messages,
    )
    detail = "" if kind == "virtual" else f"; {why}, falling back"
    return bus, f"virtual '{virtual_channel}' (python-can in-process bus{detail})"


def bus_kind(bus: can.BusABC) -> str:
    """"socketcan", "virtual" or the python-can interface class name, for summaries."""
    name = type(bus).__name__
    return {"SocketcanBus": "socketcan", "VirtualBus": "virtual"}.get(name, name)


# --- acceptance filters --------------------------------------------------------------


def _exact_filters(node_id: int, cmd_ids: frozenset[int]) -> list[CanFilter]:
    return [
        {"can_id": frame_id(node_id, cmd), "can_mask": 0x7FF, "extended": False} for cmd in sorted(cmd_ids)
    ]


def controller_filters(node_id: int = DEFAULT_NODE_ID) -> list[CanFilter]:
    """What the controller receives: the drive's EncoderFeedback and DriveStatus, standard IDs only."""
    return _exact_filters(node_id, DRIVE_TX_CMDS)


def drive_filters(node_id: int = DEFAULT_NODE_ID) -> list[CanFilter]:
    """What the drive receives: WheelVoltageCmd, DriveControl, ControllerHeartbeat."""
    return _exact_filters(node_id, CONTROLLER_TX_CMDS)


def node_filters(node_id: int = DEFAULT_NODE_ID) -> list[CanFilter]:
    """Every ID of one node (both directions): a monitor's or logger's filter."""
    return [{"can_id": frame_id(node_id, 0), "can_mask": 0x7FF & ~CMD_ID_MAX, "extended": False}]


# --- can.Message <-> protocol --------------------------------------------------------


def to_can_message(msg: Message, *, node_id: int = DEFAULT_NODE_ID) -> can.Message:
    """A python-can frame (standard ID, DLC 8) carrying the sealed message."""
    arbitration_id, data = encode(msg, node_id=node_id)
    return can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False)


def classify_message(rx: E2EReceiver, frame: can.Message) -> RxResult:
    """Run one received python-can frame through an E2E receiver (never raises)."""
    return rx.classify(
        frame.arbitration_id,
        frame.data,
        is_extended_id=frame.is_extended_id,
        is_remote_frame=frame.is_remote_frame,
        is_error_frame=frame.is_error_frame,
        is_fd=frame.is_fd,
    )
