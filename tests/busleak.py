"""Fixtures that fail any test that leaves a python-can bus open (tests/conftest.py takes
them for every test; tests/hil/test_bus.py proves them in a pytest of their own).

Three checks, none of which patches python-can:
1. virtual buses: python-can's registry of in-process channels
   (`can.interfaces.virtual.channels`, one queue per open VirtualBus) must not have grown;
2. any interface: python-can logs "... was not properly shut down" when an open bus is
   garbage collected; that warning during the test fails it;
3. when the socketcan interface has been imported (vcan runs), a gc scan for BusABC
   instances created during the test and still open (skipped otherwise: it costs ~10 ms).
"""

from __future__ import annotations

import gc
import logging
import sys
import uuid
from collections.abc import Iterator

import can
import pytest
from can.interfaces import virtual as can_virtual


def _virtual_open() -> dict[object, int]:
    with can_virtual.channels_lock:
        return {ch: len(queues) for ch, queues in can_virtual.channels.items()}


def _scan_needed() -> bool:
    return "can.interfaces.socketcan" in sys.modules


def _open_buses() -> dict[int, can.BusABC]:
    return {
        id(o): o
        for o in gc.get_objects()
        if isinstance(o, can.BusABC) and not getattr(o, "_is_shutdown", True)
    }


class _LeakLog(logging.Handler):
    def __init__(self) -> None:
        super().__init__(level=logging.WARNING)
        self.leaks: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        if "not properly shut down" in record.getMessage():
            self.leaks.append(record.getMessage())


def bus_leaks(before_virtual: dict[object, int], before_ids: set[int], handler: _LeakLog) -> list[str]:
    """Descriptions of the buses leaked since the 'before' snapshots (shuts down what it can)."""
    leaks = list(handler.leaks)
    for ch, n in _virtual_open().items():
        if n > before_virtual.get(ch, 0):
            leaks.append(f"{n - before_virtual.get(ch, 0)} virtual bus(es) on channel {ch!r}")
    if _scan_needed():
        for key, bus in _open_buses().items():
            if key not in before_ids:
                leaks.append(f"{type(bus).__name__}({bus.channel_info})")
                bus.shutdown()  # do not let the leak spill into the next test
    return leaks


@pytest.fixture(autouse=True)
def no_bus_left_open() -> Iterator[None]:
    before_virtual = _virtual_open()
    before_ids = set(_open_buses()) if _scan_needed() else set()
    handler = _LeakLog()
    logger = logging.getLogger("can")
    logger.addHandler(handler)
    try:
        yield
        leaks = bus_leaks(before_virtual, before_ids, handler)
        if leaks:
            pytest.fail(f"test left python-can bus(es) open: {leaks}", pytrace=False)
    finally:
        logger.removeHandler(handler)


@pytest.fixture
def virtual_channel() -> str:
    """A virtual-bus channel name no other test uses (python-can virtual buses are process-global)."""
    return f"ddmr-test-{uuid.uuid4().hex[:12]}"
