"""The test session's network guard, carried into every child Python process.

tests/conftest.py puts this folder first on PYTHONPATH and names a log file in
DDMR_NET_GUARD_LOG, so every Python process the tests start (node processes, `ddmr`
subprocesses, Dask workers) imports this module at start-up and installs the same audit
hook (PEP 578) as the test process. The hook refuses, with NetworkGuardError, any bind,
connect, sendto or sendmsg of an IPv4/IPv6 socket to an address that is not loopback
(127.0.0.0/8, ::1, "localhost"): binding to all interfaces ("", 0.0.0.0, ::) is refused
too, since that is how a socket listens on, and multicasts to, the host's network. Each
refusal is also appended to the log (one line: pid, event, address), which conftest.py reads
after every test: a test whose code swallowed the error still fails.

Unix-domain, CAN and netlink sockets are not IP and pass. .ci/run also runs the tests in a
network namespace with only `lo`, so a regression cannot reach a network past this hook.
"""

from __future__ import annotations

import ipaddress
import os
import socket
import sys
import threading

ENV_LOG = "DDMR_NET_GUARD_LOG"
_EVENTS = frozenset({"socket.bind", "socket.connect", "socket.sendto", "socket.sendmsg"})
_IP_FAMILIES = (socket.AF_INET, socket.AF_INET6)
_busy = threading.local()


class NetworkGuardError(OSError):
    """A test tried to use a network other than loopback."""


def is_loopback(host: object) -> bool:
    if not isinstance(host, str):
        return False
    name = host.split("%", 1)[0]  # an IPv6 scope
    if name.lower() == "localhost":
        return True
    try:
        ip = ipaddress.ip_address(name)
    except ValueError:  # a host name other than localhost: refused, not resolved
        return False
    mapped = getattr(ip, "ipv4_mapped", None)
    return bool(ip.is_loopback or (mapped is not None and mapped.is_loopback))


def verdict(event: str, args: tuple[object, ...]) -> str | None:
    """None when the call is allowed, else a one-line description of the refusal."""
    if event not in _EVENTS or len(args) < 2:
        return None
    sock, address = args[0], args[1]
    if getattr(sock, "family", None) not in _IP_FAMILIES:
        return None
    if address is None and event == "socket.sendmsg":  # a connected socket: its connect was checked
        return None
    host = address[0] if isinstance(address, tuple) and address else address
    if is_loopback(host):
        return None
    return f"pid {os.getpid()}: {event} to {address!r}: only loopback (127.0.0.0/8, ::1) is allowed in tests"


def _hook(event: str, args: tuple[object, ...]) -> None:
    if event not in _EVENTS or getattr(_busy, "on", False):
        return
    why = verdict(event, args)
    if why is None:
        return
    _busy.on = True  # the log write below must not re-enter the hook
    try:
        path = os.environ.get(ENV_LOG)
        if path:
            with open(path, "a", encoding="utf-8") as f:
                f.write(why + "\n")
    finally:
        _busy.on = False
    raise NetworkGuardError(why)


def log_size() -> int:
    path = os.environ.get(ENV_LOG)
    return os.path.getsize(path) if path and os.path.exists(path) else 0


def refusals_since(offset: int) -> list[str]:
    path = os.environ.get(ENV_LOG)
    if not path or not os.path.exists(path):
        return []
    with open(path, encoding="utf-8") as f:
        f.seek(offset)
        return [line.rstrip("\n") for line in f if line.strip()]


def forget() -> None:
    """For the guard's own tests: the refusals they caused on purpose are not failures."""
    path = os.environ.get(ENV_LOG)
    if path:
        open(path, "w", encoding="utf-8").close()


def install() -> None:
    if not getattr(sys, "_ddmr_net_guard", False):
        sys.addaudithook(_hook)
        sys._ddmr_net_guard = True  # type: ignore[attr-defined]


if os.environ.get(ENV_LOG):
    install()
