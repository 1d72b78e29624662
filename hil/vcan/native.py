"""vcan on the host's own kernel: is a channel usable, and bringing one up (modprobe + ip link)."""

from __future__ import annotations

import enum
import errno
import os
import shutil
import socket
import subprocess
from dataclasses import dataclass
from pathlib import Path

_IFF_UP = 0x1
_ARPHRD_CAN = 280


class NativeVcanStatus(enum.IntEnum):
    """Outcome of bring_up_native; also the exit code of `ddmr vcan up`."""

    UP = 0
    FAILED = 1
    NEED_ROOT = 3
    NO_KERNEL_CAN = 4  # kernel without CAN or without the vcan module: use `ddmr vcan run`


@dataclass(frozen=True, kw_only=True)
class NativeVcanResult:
    status: NativeVcanStatus
    message: str


def kernel_has_can() -> bool:
    """True when this kernel lets us open a CAN_RAW socket (it may autoload can.ko / can-raw.ko)."""
    if not hasattr(socket, "AF_CAN"):
        return False
    try:
        s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except OSError:
        return False
    s.close()
    return True


def kernel_can_errno() -> int | None:
    """The errno socket(AF_CAN) fails with (97 = EAFNOSUPPORT: no CAN in the kernel), or None."""
    try:
        s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except OSError as exc:
        return exc.errno
    s.close()
    return None


def native_vcan_available(channel: str = "vcan0") -> bool:
    """True when `channel` exists, is a CAN interface, is up, and a raw CAN socket binds to it."""
    sysdir = Path("/sys/class/net") / channel
    try:
        if int((sysdir / "type").read_text()) != _ARPHRD_CAN:
            return False
        if not int((sysdir / "flags").read_text(), 16) & _IFF_UP:
            return False
    except (OSError, ValueError):
        return False
    try:
        with socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW) as s:
            s.bind((channel,))
    except OSError:
        return False
    return True


def _no_kernel_can_message(channel: str, detail: str) -> str:
    return (
        f"{detail}; {channel} cannot be brought up on this machine. "
        f"Run the command in a throwaway VM with real vcan instead: `ddmr vcan run -- CMD ...`"
    )


def _run(cmd: list[str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(cmd, capture_output=True, text=True, check=False)


def bring_up_native(channel: str = "vcan0") -> NativeVcanResult:
    """Make `channel` a vcan interface that is up, where the host kernel allows it."""
    if native_vcan_available(channel):
        return NativeVcanResult(
            status=NativeVcanStatus.UP, message=f"{channel} is up (native vcan)"
        )
    root = os.geteuid() == 0
    modprobe = shutil.which("modprobe")
    if not kernel_has_can() and root and modprobe:
        _run([modprobe, "can"])
        _run([modprobe, "can_raw"])
    if not kernel_has_can():
        err = kernel_can_errno()
        why = f"errno {err}: {os.strerror(err)}" if err is not None else "no AF_CAN in Python"
        hint = (
            ""
            if err != errno.EAFNOSUPPORT
            else " (kernel built without CONFIG_CAN or can.ko missing)"
        )
        return NativeVcanResult(
            status=NativeVcanStatus.NO_KERNEL_CAN,
            message=_no_kernel_can_message(
                channel, f"this kernel has no SocketCAN: socket(AF_CAN) fails with {why}{hint}"
            ),
        )
    if not root:
        return NativeVcanResult(
            status=NativeVcanStatus.NEED_ROOT,
            message=(
                f"bringing up {channel} needs root: run `sudo ddmr vcan up --channel {channel}`, or "
                f"`sudo modprobe vcan && sudo ip link add dev {channel} type vcan && sudo ip link set up {channel}`"
            ),
        )
    ip = shutil.which("ip")
    if ip is None:
        return NativeVcanResult(
            status=NativeVcanStatus.FAILED,
            message="`ip` not found: install it with `apt-get install --no-install-recommends iproute2`",
        )
    if modprobe:
        _run([modprobe, "vcan"])
    if not (Path("/sys/class/net") / channel).exists():
        res = _run([ip, "link", "add", "dev", channel, "type", "vcan"])
        if res.returncode != 0:
            text = (res.stderr or res.stdout).strip()
            if "Unknown device type" in text or "not supported" in text.lower():
                return NativeVcanResult(
                    status=NativeVcanStatus.NO_KERNEL_CAN,
                    message=_no_kernel_can_message(
                        channel,
                        f"the kernel has CAN but no vcan module (`ip link add` says: {text})",
                    ),
                )
            return NativeVcanResult(
                status=NativeVcanStatus.FAILED,
                message=f"`ip link add dev {channel} type vcan` failed: {text}",
            )
    res = _run([ip, "link", "set", "up", channel])
    if res.returncode != 0:
        return NativeVcanResult(
            status=NativeVcanStatus.FAILED,
            message=f"`ip link set up {channel}` failed: {(res.stderr or res.stdout).strip()}",
        )
    if native_vcan_available(channel):
        return NativeVcanResult(
            status=NativeVcanStatus.UP, message=f"{channel} is up (native vcan, brought up now)"
        )
    return NativeVcanResult(
        status=NativeVcanStatus.FAILED,
        message=f"{channel} was set up but a CAN socket cannot bind to it",
    )
