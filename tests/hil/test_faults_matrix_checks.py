"""The fault matrix's own checks on crafted inputs: each must say False where the rule it
guards is broken, not only True on the runs that keep it (the matrix cases only ever feed
them passing runs, so a weakened check would go unnoticed there).

`_reenabled_explicitly(s, after_t)`: after a fault at `after_t`, the drive's first RUNNING
DriveStatus (its transmitted frames on the plant bus) comes after an accepted ENABLE
DriveControl (the drive-side receiver's `controls`, recorded on acceptance).
"""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import pytest

from hil.faults.bus import RX, TX
from hil.faults.matrix import _reenabled_explicitly
from hil.faults.session import ID_STATUS
from protocol.codec import (
    PROTOCOL_VERSION,
    DriveRequest,
    DriveState,
    DriveStatus,
    encode_drive_status,
)

T_FAULT = 1.0
ENABLE, CLEAR = int(DriveRequest.ENABLE), int(DriveRequest.CLEAR_FAULT)


def _status(t: float, state: DriveState, direction: str = TX) -> tuple[float, str, int, bytes]:
    """One DriveStatus frame in a FaultyBus trace (time, direction, id, data); fields not
    named here are 0, so the helper does not depend on the frame's other contents."""
    fields: dict[str, Any] = dict.fromkeys(DriveStatus._fields, 0)
    fields |= {"protocol_version": PROTOCOL_VERSION, "session_low": 1, "state": int(state)}
    return (t, direction, ID_STATUS, encode_drive_status(DriveStatus(**fields)))


def _session(controls: list[tuple[float, int]], statuses: list[tuple[float, str, int, bytes]],
             other_drive_controls: list[tuple[float, int]] | None = None) -> Any:
    """What the check reads of a Session: the drive receivers' controls and the plant bus trace."""
    rx = [SimpleNamespace(controls=controls)]
    if other_drive_controls is not None:  # a second drive instance (plant_rx[-1] is the newest)
        rx.append(SimpleNamespace(controls=other_drive_controls))
    return SimpleNamespace(plant_rx=rx, plant_bus=SimpleNamespace(trace=statuses))


FAULTED = [_status(0.5, DriveState.RUNNING), _status(T_FAULT, DriveState.FAULT)]


def test_running_after_clear_fault_then_enable_passes() -> None:
    s = _session([(0.1, ENABLE), (1.1, CLEAR), (1.2, ENABLE)],
                 [*FAULTED, _status(1.15, DriveState.READY), _status(1.25, DriveState.RUNNING)])
    assert _reenabled_explicitly(s, T_FAULT) is True


@pytest.mark.parametrize(
    ("why", "controls", "statuses"),
    [
        ("running before the ENABLE (CLEAR_FAULT enabled it)",
         [(1.1, CLEAR), (1.2, ENABLE)], [_status(1.15, DriveState.RUNNING), _status(1.25, DriveState.RUNNING)]),
        ("running with no ENABLE at all",
         [(1.1, CLEAR)], [_status(1.15, DriveState.READY), _status(1.25, DriveState.RUNNING)]),
        ("the only ENABLE is from before the fault",
         [(0.1, ENABLE), (1.1, CLEAR)], [_status(1.25, DriveState.RUNNING)]),
        ("a DISABLE, not an ENABLE, before running",
         [(1.1, CLEAR), (1.2, int(DriveRequest.DISABLE))], [_status(1.25, DriveState.RUNNING)]),
        ("ENABLE accepted but the drive never runs again",
         [(1.1, CLEAR), (1.2, ENABLE)], [_status(1.15, DriveState.READY), _status(1.25, DriveState.READY)]),
        ("the only RUNNING after the ENABLE was received, not sent, by the plant bus",
         [(1.1, CLEAR), (1.2, ENABLE)], [_status(1.25, DriveState.RUNNING, RX)]),
    ],
)
def test_broken_rule_fails(why: str, controls: list[tuple[float, int]],
                           statuses: list[tuple[float, str, int, bytes]]) -> None:
    assert _reenabled_explicitly(_session(controls, [*FAULTED, *statuses]), T_FAULT) is False, why


def test_reads_the_named_drive_instance() -> None:
    """After a drive reboot the newest instance (plant_rx[-1]) must have had the ENABLE."""
    statuses = [*FAULTED, _status(1.25, DriveState.RUNNING)]
    old_had_it = _session([(1.2, ENABLE)], statuses, other_drive_controls=[(1.1, CLEAR)])
    assert _reenabled_explicitly(old_had_it, T_FAULT) is False
    assert _reenabled_explicitly(old_had_it, T_FAULT, plant_index=0) is True
