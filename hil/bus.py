"""The bus adapter: open a python-can bus on any python-can interface (SocketCAN, PCAN,
Kvaser, slcan, Vector, gs_usb, the in-process virtual bus, ...), acceptance filters for
each node, and the glue between can.Message and protocol.

Which bus: `resolve_bus_spec` turns the command line (`--bus`, `--interface`, `--channel`,
`--bitrate`) into a `BusSpec`. With no interface flag it honours python-can's own
configuration the way `can.Bus()` does: `CAN_INTERFACE` / `CAN_CHANNEL` / `CAN_BITRATE` /
`CAN_CONFIG` in the environment, then the `[default]` section of python-can's config files
(`~/can.conf`, `~/.canrc`, `can.ini`, ... as `can.util.CONFIG_FILES` lists them); with
none of those, `auto`: SocketCAN on vcan0 when it is up, else the virtual bus. Values from
the configuration (channel, bit rate, other bus options) apply only when it names the same
interface as the one chosen, or none. Everything that was used is in the spec, so a
summary can say which interface, channel and bit rate a run had.

Frame packing stays in protocol (pure functions); this is the only module of the
protocol layer that touches python-can or sockets.
"""

from __future__ import annotations

import configparser
import contextlib
import json
import logging
import os
import re
import shutil
import socket
import subprocess
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import can.typechecking

from common.errors import ConfigError, DdmrError
from protocol.codec import (
    CMD_ID_MAX,
    CONTROLLER_HOST_TX_CMDS,
    CONTROLLER_TX_CMDS,
    DEFAULT_NODE_ID,
    DRIVE_TX_CMDS,
    HOST_TX_CMDS,
    Freshness,
    Message,
    encode,
    frame_id,
)
from protocol.e2e import E2EReceiver, RxResult

BUS_KINDS: tuple[str, ...] = ("auto", "virtual", "socketcan")  # the `--bus` shorthands
INTERFACES: tuple[str, ...] = tuple(sorted(can.VALID_INTERFACES))  # what `--interface` takes
DEFAULT_CHANNEL = "vcan0"
DEFAULT_VIRTUAL_CHANNEL = "ddmr"  # the in-process bus every node of one process shares
BITRATE_MIN_BPS = 5_000  # classic CAN nominal bit rates a controller accepts
BITRATE_MAX_BPS = 1_000_000
EXAMPLE_BITRATE_BPS = 500_000  # named in advice when no --bitrate was given
_ARPHRD_CAN = 280  # /sys/class/net/<ch>/type of a CAN interface
_IFF_UP = 0x1
# bus options of a config file that this module sets itself (never taken from a file)
_OWN_OPTIONS = frozenset({"interface", "bustype", "channel", "bitrate", "can_filters", "receive_own_messages"})

CanFilter = can.typechecking.CanFilter  # python-can's {"can_id", "can_mask", "extended"}


class BusUnavailableError(DdmrError):
    """The requested interface or channel cannot be used (driver missing, channel down, ...)."""


@dataclass(frozen=True, kw_only=True)
class VcanStatus:
    up: bool
    reason: str  # why not (or "up"), for the message `--bus auto` prints
    exists: bool = False
    virtual: bool = False  # a vcan/vxcan device (no hardware, no bit rate)


@dataclass(frozen=True, kw_only=True)
class BusSpec:
    """One bus as resolved: what `open_bus` opens and what a summary reports."""

    interface: str  # a python-can interface name, or "auto" (vcan0 if up, else virtual)
    channel: str | None = None  # None: the interface's default (socketcan: vcan0)
    bitrate: int | None = None  # [bit/s]; None: the interface's (socketcan: as `ip link` set it)
    source: str = "default"  # where the interface came from: "--interface", "CAN_INTERFACE", a file
    options: tuple[tuple[str, Any], ...] = field(default_factory=tuple)  # further can.Bus kwargs

    def as_dict(self) -> dict[str, Any]:
        return {"interface": self.interface, "channel": self.channel, "bitrate": self.bitrate,
                "source": self.source, "options": dict(self.options)}

    def node_args(self) -> list[str]:
        """The command-line flags that make a node process resolve this same bus."""
        args = ["--interface", self.interface]
        if self.channel is not None:
            args += ["--channel", self.channel]
        if self.bitrate is not None:
            args += ["--bitrate", str(self.bitrate)]
        return args


def check_bitrate(name: str, value: object) -> int:
    """A classic CAN bit rate [bit/s] from a flag, environment or file value."""
    try:
        v = int(str(value), 10) if not isinstance(value, int) or isinstance(value, bool) else value
    except ValueError:
        v = None
    if v is None or not BITRATE_MIN_BPS <= v <= BITRATE_MAX_BPS:
        raise ConfigError(name, value, f"an integer bit rate in [{BITRATE_MIN_BPS}, {BITRATE_MAX_BPS}] bit/s")
    return v


def check_interface(name: str, value: object) -> str:
    if value not in can.VALID_INTERFACES:
        raise ConfigError(name, value, f"a python-can interface: {', '.join(INTERFACES)}")
    return str(value)


def python_can_config(
    *, environ: Mapping[str, str] | None = None, config_files: Sequence[str | Path] | None = None,
) -> tuple[dict[str, Any], dict[str, str]]:
    """python-can's configuration as `can.Bus()` would merge it: `can.rc`, then the
    environment (CAN_INTERFACE, CAN_CHANNEL, CAN_BITRATE, the JSON of CAN_CONFIG), then the
    `[default]` section of the config files (later files override earlier ones). Returns
    (values, where each value came from). `bustype` is read as `interface`."""
    env = os.environ if environ is None else environ
    values: dict[str, Any] = {}
    origin: dict[str, str] = {}

    def take(cfg: Mapping[str, Any], where: str) -> None:
        cfg = dict(cfg)
        if "bustype" in cfg and not cfg.get("interface"):
            cfg["interface"] = cfg.pop("bustype")
        cfg.pop("bustype", None)
        for k, v in cfg.items():
            if k not in values and v not in (None, ""):
                values[k] = v
                origin[k] = where

    take(can.rc, "can.rc")
    for key, var in (("interface", "CAN_INTERFACE"), ("channel", "CAN_CHANNEL"), ("bitrate", "CAN_BITRATE")):
        if env.get(var):
            take({key: env[var]}, var)
    if env.get("CAN_CONFIG"):
        try:
            js = json.loads(env["CAN_CONFIG"])
        except json.JSONDecodeError as exc:
            raise ConfigError("CAN_CONFIG", env["CAN_CONFIG"], f"a JSON object ({exc.msg})") from None
        if not isinstance(js, dict):
            raise ConfigError("CAN_CONFIG", env["CAN_CONFIG"], "a JSON object")
        take(js, "CAN_CONFIG")
    files = can.util.CONFIG_FILES if config_files is None else config_files
    for path in reversed([os.path.expanduser(str(f)) for f in files]):  # the last file read wins
        one = configparser.ConfigParser()
        one.optionxform = str  # type: ignore[assignment,method-assign]  # keep the keys' case
        try:
            read = one.read(path, encoding="utf-8")
        except configparser.Error as exc:
            raise ConfigError(f"python-can config file {path}", str(exc).splitlines()[0], "an INI file") from None
        if read and one.has_section("default"):
            take({k: can.util.cast_from_string(v) for k, v in one.items("default")}, f"config file {path}")
    return values, origin


def resolve_bus_spec(
    *, bus: str | None = None, interface: str | None = None, channel: str | None = None,
    bitrate: int | None = None, environ: Mapping[str, str] | None = None,
    config_files: Sequence[str | Path] | None = None,
) -> BusSpec:
    """The bus a command line asks for (see the module docstring for the order)."""
    if bus is not None and bus not in BUS_KINDS:
        raise ConfigError("--bus", bus, " | ".join(BUS_KINDS))
    if interface is not None:
        check_interface("--interface", interface)
        if bus not in (None, "auto", interface):
            raise ConfigError("--bus", bus, f"left out or {interface!r} together with --interface {interface}")
    if bitrate is not None:
        bitrate = check_bitrate("--bitrate", bitrate)
    chosen, source = interface, "--interface"
    if chosen is None and bus is not None:
        chosen, source = bus, "--bus"
    cfg: dict[str, Any] = {}
    origin: dict[str, str] = {}
    if chosen is None or chosen != "auto":
        cfg, origin = python_can_config(environ=environ, config_files=config_files)
    if chosen is None:
        if "interface" in cfg:
            chosen = check_interface(origin["interface"], cfg["interface"])
            source = origin["interface"]
        else:
            chosen, source = "auto", "default"
    same = cfg.get("interface") in (None, chosen)  # the configuration describes this interface
    if channel is None and same and "channel" in cfg:
        channel = str(cfg["channel"])
    if bitrate is None and same and "bitrate" in cfg:
        bitrate = check_bitrate(origin["bitrate"], cfg["bitrate"])
    options = tuple(sorted((k, v) for k, v in cfg.items() if k not in _OWN_OPTIONS)) if same else ()
    if chosen in ("auto", "virtual"):
        options = ()
    return BusSpec(interface=chosen, channel=channel, bitrate=bitrate, source=source, options=options)


def vcan_status(channel: str = DEFAULT_CHANNEL) -> VcanStatus:
    """Whether `channel` is a CAN interface that is up and a raw CAN socket binds to it."""
    sysdir = Path("/sys/class/net") / channel
    if not sysdir.exists():
        return VcanStatus(up=False, reason=f"{sysdir} does not exist")
    virtual = "/virtual/" in str(sysdir.resolve())
    try:
        if int((sysdir / "type").read_text()) != _ARPHRD_CAN:
            return VcanStatus(up=False, exists=True, reason=f"{channel} is not a CAN interface")
        if not int((sysdir / "flags").read_text(), 16) & _IFF_UP:
            how = f"ip link set up {channel}" if virtual else f"sudo ip link set {channel} up type can bitrate N"
            return VcanStatus(up=False, exists=True, virtual=virtual, reason=f"{channel} is down ({how})")
    except (OSError, ValueError) as exc:
        return VcanStatus(up=False, exists=True, virtual=virtual, reason=f"cannot read {sysdir}: {exc}")
    if not hasattr(socket, "AF_CAN"):
        return VcanStatus(up=False, exists=True, virtual=virtual, reason="this Python has no AF_CAN")
    try:
        with socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW) as s:
            s.bind((channel,))
    except OSError as exc:
        return VcanStatus(up=False, exists=True, virtual=virtual, reason=f"a CAN_RAW socket on {channel} fails: {exc}")
    return VcanStatus(up=True, exists=True, virtual=virtual, reason="up")


def vcan_is_up(channel: str = DEFAULT_CHANNEL) -> bool:
    return vcan_status(channel).up


def socketcan_bitrate(channel: str) -> int | None:
    """The bit rate the kernel runs `channel` at (`ip -details -json link show`); None for
    vcan, a down interface without bit timing, or no `ip` command."""
    ip = shutil.which("ip")
    if ip is None:
        return None
    try:
        out = subprocess.run([ip, "-details", "-json", "link", "show", channel], capture_output=True,
                             text=True, timeout=5.0, check=False).stdout
        info = json.loads(out)[0]["linkinfo"]["info_data"]["bittiming"]["bitrate"]
    except (OSError, subprocess.SubprocessError, ValueError, LookupError, TypeError):
        return None
    return int(info) if isinstance(info, int) else None


def socketcan_advice(channel: str, status: VcanStatus, bitrate: int | None = None) -> str:
    """How to make `channel` usable: a virtual can (vcan) is created by `ddmr vcan up`; a real
    adapter's interface is given its bit rate and brought up with `ip link`."""
    br = bitrate or EXAMPLE_BITRATE_BPS
    real = (f"`sudo ip link set {channel} down; sudo ip link set {channel} up type can bitrate {br}`"
            " (the bus's bit rate; every node on it must use the same)")
    if status.exists and not status.virtual:
        return f"bring the adapter's interface up: {real}"
    if status.exists or channel.startswith(("vcan", "vxcan")):
        return (f"bring it up (`ddmr vcan up --channel {channel}`), run inside a VM with vcan "
                "(`ddmr vcan run -- ...`), or use --interface virtual")
    return (f"for a USB-CAN adapter on SocketCAN check it is plugged in and its driver loaded "
            f"(`ip -details link show` lists CAN interfaces), then {real}; or use --interface virtual")


def resolve_bus_kind(kind: str, channel: str | None = DEFAULT_CHANNEL) -> tuple[str, str]:
    """(interface, why): what `kind` ("auto" or a python-can interface) means on this
    machine right now; socketcan is checked to be up."""
    if kind not in BUS_KINDS and kind not in can.VALID_INTERFACES:
        raise ConfigError("bus", kind, f"auto or a python-can interface: {', '.join(INTERFACES)}")
    if kind not in ("auto", "socketcan"):
        return kind, "requested"
    ch = channel or DEFAULT_CHANNEL
    status = vcan_status(ch)
    if kind == "socketcan":
        if not status.up:
            raise BusUnavailableError(f"--interface socketcan: {ch} is not usable ({status.reason}); "
                                      + socketcan_advice(ch, status))
        return "socketcan", "requested"
    if status.up:
        return "socketcan", f"{ch} is up"
    return "virtual", f"{ch} is not up: {status.reason}"


class _Capture(logging.Handler):
    """python-can logs why a driver did not load (a warning at import): kept for the error line."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.lines: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        msg = record.getMessage()
        if "uptime" not in msg:  # pcan's note about timestamps says nothing about the failure
            self.lines.append(msg)


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) <= 300 else text[:297] + "..."


def python_can_extra(interface: str) -> tuple[str, list[str], list[str]] | None:
    """python-can's pip extra for `interface` (its own metadata, so that the name follows the
    installed python-can): (extra, its packages, those of them not installed); None when
    python-can has no extra of that name (a vendor library, or nothing to install)."""
    import importlib.metadata as md

    extra = interface.replace("_", "-").lower()
    try:
        requires = md.requires("python-can") or []
    except md.PackageNotFoundError:
        return None
    packages: list[str] = []
    for req in requires:
        spec, _, marker = req.partition(";")
        m = re.match(r"[A-Za-z0-9][A-Za-z0-9._-]*", spec.strip())
        if f'extra == "{extra}"' in marker and m:
            packages.append(m.group(0))
    if not packages:
        return None
    missing: list[str] = []
    for pkg in packages:
        try:
            md.distribution(pkg)
        except md.PackageNotFoundError:
            missing.append(pkg)
    return extra, packages, missing


def _extra_hint(interface: str) -> str:
    """What to install for a python-can interface that would not open."""
    found = python_can_extra(interface)
    if found is None:
        return ""
    extra, packages, missing = found
    if missing:
        return (f"; python-can's {extra} extra is not installed ({', '.join(missing)}): pip install "
                f"'python-can[{extra}]'; a native library the error names comes from the adapter's vendor")
    return (f"; python-can's {extra} extra ({', '.join(packages)}) is installed: the adapter vendor's own driver "
            "or the device is what is missing")


def open_bus(
    kind: str = "auto",
    channel: str | None = DEFAULT_CHANNEL,
    *,
    bitrate: int | None = None,
    options: Mapping[str, Any] | None = None,
    can_filters: list[CanFilter] | None = None,
    virtual_channel: str = DEFAULT_VIRTUAL_CHANNEL,
    receive_own_messages: bool = False,
) -> tuple[can.BusABC, str]:
    """Open a bus; returns it and a one-line description saying which transport and why.

    `kind` is "auto" or a python-can interface name. `auto` uses SocketCAN on `channel`
    when it is up, else python-can's in-process `virtual` bus on `virtual_channel` (only
    nodes of the same process see it). Any other interface opens `channel` (None: the
    interface's default) at `bitrate` with `options`; a missing driver, an unknown
    channel or a refused bit rate raises BusUnavailableError with one line saying which.
    The caller owns the bus: close it with `bus.shutdown()` (or use it as a context manager).
    """
    resolved, why = resolve_bus_kind(kind, channel)
    if resolved == "virtual":
        bus = can.Bus(interface="virtual", channel=virtual_channel, can_filters=can_filters,
                      receive_own_messages=receive_own_messages, ignore_config=True)
        detail = "" if kind == "virtual" else f"; {why}, falling back"
        return bus, f"virtual '{virtual_channel}' (python-can in-process bus{detail})"
    ch = (channel or DEFAULT_CHANNEL) if resolved == "socketcan" else channel
    kwargs: dict[str, Any] = dict(options or {})
    if resolved == "socketcan":
        # SocketCAN takes its bit rate from the kernel (`ip link ... bitrate`), not from
        # python-can: check the one asked for against the one the interface runs at
        actual = socketcan_bitrate(ch) if ch is not None else None
        if bitrate is not None and actual is not None and actual != bitrate:
            raise BusUnavailableError(
                f"--bitrate {bitrate}: {ch} runs at {actual} bit/s; set it with "
                f"`sudo ip link set {ch} down; sudo ip link set {ch} up type can bitrate {bitrate}`"
            )
    elif bitrate is not None:
        kwargs["bitrate"] = bitrate
    capture = _Capture()
    log = logging.getLogger("can")
    log.addHandler(capture)
    try:
        bus = can.Bus(interface=resolved, channel=ch, can_filters=can_filters,
                      receive_own_messages=receive_own_messages, ignore_config=True, **kwargs)
    except Exception as exc:  # drivers raise anything (OSError, NameError, TypeError, ...)
        where = f"--interface {resolved} " + (f"--channel {ch}" if ch is not None else "(its default channel)")
        if ch is None and isinstance(exc, TypeError) and "channel" in str(exc):
            raise BusUnavailableError(f"{where}: this interface needs a channel: give --channel "
                                      "(or CAN_CHANNEL / a python-can config file)") from None
        hint = f" ({capture.lines[0]})" if capture.lines and capture.lines[0] not in str(exc) else ""
        raise BusUnavailableError(f"{where}: cannot open the bus: {_one_line(exc)}{hint}{_extra_hint(resolved)}") from None
    finally:
        log.removeHandler(capture)
    rate = f" at {bitrate} bit/s" if bitrate is not None else ""
    return bus, f"{resolved} {ch}{rate} ({why})"


@contextlib.contextmanager
def tap_spec(spec: BusSpec, on_frame: Callable[[can.Message], None]) -> Iterator[None]:
    """A second, unfiltered handle on the bus of `spec` whose every frame goes to `on_frame`
    (from a python-can Notifier thread) until the block ends (a recorder's tap)."""
    bus, _ = open_spec(spec)
    notifier = can.Notifier(bus, [on_frame], timeout=0.05)
    try:
        yield
    finally:
        notifier.stop()
        bus.shutdown()


def open_spec(spec: BusSpec, **kw: Any) -> tuple[can.BusABC, str]:
    """`open_bus` for a resolved BusSpec (virtual: its channel, when it names one, is the
    in-process channel, before any `virtual_channel` default the caller passes)."""
    if spec.interface == "virtual" and spec.channel is not None:
        kw["virtual_channel"] = spec.channel
    return open_bus(spec.interface, spec.channel, bitrate=spec.bitrate, options=dict(spec.options), **kw)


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
    """What the controller receives: the drive's frames and the host link's (HostSession,
    ParamRequest), standard IDs only."""
    return _exact_filters(node_id, DRIVE_TX_CMDS | HOST_TX_CMDS)


def host_filters(node_id: int = DEFAULT_NODE_ID) -> list[CanFilter]:
    """What a host receives on the host link: ControllerHostSession, ParamResponse, ControllerStatus."""
    return _exact_filters(node_id, CONTROLLER_HOST_TX_CMDS)


def drive_filters(node_id: int = DEFAULT_NODE_ID) -> list[CanFilter]:
    """What the drive receives: WheelVoltageCmd, DriveControl, ControllerHeartbeat."""
    return _exact_filters(node_id, CONTROLLER_TX_CMDS)


def node_filters(node_id: int = DEFAULT_NODE_ID) -> list[CanFilter]:
    """Every ID of one node (both directions): a monitor's or logger's filter."""
    return [{"can_id": frame_id(node_id, 0), "can_mask": 0x7FF & ~CMD_ID_MAX, "extended": False}]


# --- can.Message <-> protocol --------------------------------------------------------


def to_can_message(msg: Message, *, node_id: int = DEFAULT_NODE_ID, fv: Freshness | None = None) -> can.Message:
    """A python-can frame (standard ID, DLC 8) carrying the message sealed with the
    freshness value `fv` (codec.encode's default without it: outside any session pair)."""
    arbitration_id, data = encode(msg, node_id=node_id, fv=fv)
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
