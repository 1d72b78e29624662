"""The fault matrix's own checks on crafted inputs: each must say False where the rule it
guards is broken, not only True on the runs that keep it (the matrix cases only ever feed
them passing runs, so a weakened check would go unnoticed there).

`_reenabled_explicitly(s, after_t)`: after a fault at `after_t`, the drive's first RUNNING
DriveStatus (its transmitted frames on the plant bus) comes after an accepted ENABLE
DriveControl (the drive-side receiver's `controls`, recorded on acceptance).

`_watchdog_checks(s, t_stop, ...)`'s `zero_volts_while_no_command`: every drive period that
began after the first FAULT DriveStatus, until the commands come back, held 0 V.
"""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from hil.faults.bus import RX, TX
from hil.faults.matrix import _reenabled_explicitly, _watchdog_checks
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


def _drive_rows(rows: list[tuple[float, int]]) -> Any:
    """A Session whose one drive recorded samples (time, held voltage on both wheels [mV]) and
    sent FAULTED's statuses; what `_watchdog_checks` reads of it."""
    plant = SimpleNamespace(row_times=[t for t, _ in rows])
    held = np.array([float(u) for _, u in rows])

    def plant_rows() -> dict[str, np.ndarray]:
        return {"t_s": np.array(plant.row_times), "u_r_held_mv": held, "u_l_held_mv": held}

    return SimpleNamespace(plant=plant, plants=[plant], plant_rows=plant_rows, plant_bus=SimpleNamespace(trace=FAULTED))


def _zero_volts(rows: list[tuple[float, int]]) -> bool:
    checks, _figures, _age = _watchdog_checks(_drive_rows(rows), 0.9, 50.0, 1.5)
    return checks["zero_volts_while_no_command"]


AFTER = [(1.0 + 0.001 * k, 0) for k in range(4, 40)]  # 1 ms periods at 0 V, from 3 ms after the FAULT


def test_the_period_the_fault_fell_in_may_hold_its_voltage_however_long() -> None:
    """A loaded host stretched the period the fault fell in to 2.8 ms (a CI run under a CPU
    hog): its sample, 2.8 ms after the FAULT, still holds the voltage from before it."""
    assert _zero_volts([(0.999, 6301), (1.0028, 6301), *AFTER]) is True


@pytest.mark.parametrize(("why", "rows"), [
    ("a period that began after the FAULT held a voltage", [(0.999, 6301), (1.0028, 0), (1.0035, 12), *AFTER]),
    ("voltage later in the window", [(0.999, 6301), (1.0028, 0), *AFTER[:12], (AFTER[12][0], 500), *AFTER[13:]]),
    ("no sample of a whole period after the FAULT", [(0.999, 6301), (1.0028, 6301)]),
])
def test_voltage_after_the_fault_fails(why: str, rows: list[tuple[float, int]]) -> None:
    assert _zero_volts(rows) is False, why
