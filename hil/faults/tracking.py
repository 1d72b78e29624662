"""Receiver-side accounting for the fault matrix: which frames a node actually accepted.

`TrackingReceiver` is an `E2EReceiver` (same checks, same counters) that also counts,
among the frames it *accepted*, the ones that must never be used:

- `applied_bad`: frames whose (id, bytes) is among a FaultyBus's `suspects` (corrupted
  copies, frames delivered stale after a newer one), or whose arrival is a replayed copy
  by the FaultyBus's `replay_log` (the n-th arrival of some bytes here is the n-th send of
  them: the bus keeps the send order of an ID). Deciding replays by the bytes alone, as
  this did, took a genuine frame the receiver read after the bus had already re-sent a
  copy of it (the 1 "applied" replay at seeds 6-8 of the full replay case), and a genuine
  8-bit-counter frame repeating the bytes of a replayed one 256 frames older;
- `applied_twice`: a frame identical to the previous accepted frame of its ID (a
  duplicate that got through).

A frame the node takes back with `reject_implausible` (its plausibility check) is not
applied: its `applied_bad` / `applied_twice` count is undone and it is counted as
`implausible_bad` (a suspect caught by the check) or `implausible_genuine` (a genuine
frame rejected: a false alarm, must stay 0).

It also logs the accepted DriveControl requests (time, request), so the matrix can see
that a drive ran again only after an explicit ENABLE. `install_tracking(node, suspects)`
swaps it into a PlantNode or ControllerNode (both read `node.rx` on every frame).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable

from protocol.codec import ControllerSession, DriveControl, DriveSession, FrameData
from protocol.crc8 import e2e_crc as v1_crc8
from protocol.crc16 import e2e_crc16
from protocol.e2e import E2EReceiver, RxResult, RxStatus

FrameKey = tuple[int, bytes]


def _past_crc(arbitration_id: int, data: FrameData | None, status: RxStatus) -> bool:
    """Did a classified frame get past the CRC-16? Every status after the CRC check but one:
    WRONG_VERSION is also what an announce frame that failed the CRC-16 gets when its byte 0
    happens to be a protocol-1 CRC-8 of it (1 in 256 corrupted announce frames; docs/PROTOCOL.md),
    a CRC failure, not a miss. Counting those as misses made the residual-error check depend on
    how many 10 Hz announce frames a run had, i.e. on how slow the host ran it."""
    if status in (RxStatus.BAD_CRC, RxStatus.UNKNOWN_ID, RxStatus.WRONG_DLC):
        return False
    if status == RxStatus.WRONG_VERSION and data is not None and len(data) >= 8:
        # WRONG_VERSION comes after a failed CRC-16 when an old version's CRC matches: the
        # protocol-1 CRC-8 (1 in 256 corrupted frames) or protocol 2's Profile 5 CRC-16
        return v1_crc8(arbitration_id, data) != data[0] and e2e_crc16(arbitration_id, data) != data[0] | data[1] << 8
    return True


class TrackingReceiver(E2EReceiver):
    __slots__ = (
        "_arrived", "_clock", "_counted", "_prev", "applied_bad", "applied_bad_by_id", "applied_twice", "controls",
        "implausible_bad", "implausible_genuine", "replay_log", "status_by_id", "suspects", "suspects_by_id",
        "suspects_crc_as_version_by_id", "suspects_past_crc", "suspects_seen",
    )

    def __init__(
        self,
        *,
        node_id: int,
        cmd_ids: Iterable[int],
        suspects: set[FrameKey],
        replay_log: dict[FrameKey, list[bool]] | None = None,
        clock: Callable[[], float] = time.perf_counter,
        role: str | None = None,
    ) -> None:
        super().__init__(node_id=node_id, cmd_ids=cmd_ids, role=role)
        self.suspects = suspects  # shared with the FaultyBus: it keeps adding to it
        self.replay_log = replay_log if replay_log is not None else {}  # likewise
        self._arrived: dict[FrameKey, int] = {}  # arrivals here per (id, bytes) of the log
        self.applied_bad = 0
        self.applied_bad_by_id: dict[int, int] = {}  # arbitration ID -> applied_bad frames
        self.applied_twice = 0
        self.controls: list[tuple[float, int]] = []
        self.implausible_bad = 0
        self.implausible_genuine = 0
        self.suspects_seen = 0  # suspect frames (corrupted copies, stale, replays, duplicates) classified here
        self.suspects_by_id: dict[int, int] = {}  # ... per arbitration ID
        # (arbitration ID, status) -> frames classified here: the per-message view of the counters
        self.status_by_id: dict[tuple[int, RxStatus], int] = {}
        self.suspects_past_crc = 0  # ... of which the CRC did not catch (other checks had to)
        # ... caught by the CRC, counted as a protocol-1 peer (_past_crc), per arbitration ID
        self.suspects_crc_as_version_by_id: dict[int, int] = {}
        self._prev: dict[int, bytes] = {}
        # (id, counted applied_bad, counted applied_twice, previous bytes) of the last accepted frame
        self._counted: tuple[int, bool, bool, bytes | None] | None = None
        self._clock = clock

    def classify(
        self,
        arbitration_id: int,
        data: FrameData | None,
        *,
        is_extended_id: bool = False,
        is_remote_frame: bool = False,
        is_error_frame: bool = False,
        is_fd: bool = False,
        window: int | None = None,
        now_ticks: int | None = None,
    ) -> RxResult:
        res = super().classify(
            arbitration_id, data, is_extended_id=is_extended_id, is_remote_frame=is_remote_frame,
            is_error_frame=is_error_frame, is_fd=is_fd, window=window, now_ticks=now_ticks,
        )
        self.observe(arbitration_id, data, res.status, res.message)
        return res

    @property
    def suspects_crc_as_version(self) -> int:
        """Suspects the CRC caught but counted as a protocol-1 peer, all IDs."""
        return sum(self.suspects_crc_as_version_by_id.values())

    def is_suspect(self, arbitration_id: int, data: FrameData | None) -> bool:
        """Whether the frame arriving now is a suspect (call once per arrival: it records
        the arrival): a corrupted or stale copy, or a replayed or duplicated copy by the
        replay log. Assumes this receiver gets every send of the logged bytes (a replay or
        duplicate recipe with no loss before it, as those cases have)."""
        if data is None:
            return False
        key = (arbitration_id, bytes(data))
        if key in self.suspects:
            return True
        log = self.replay_log.get(key)
        if log is None:
            return False
        n = self._arrived.get(key, 0)
        self._arrived[key] = n + 1
        return n < len(log) and log[n]

    def observe(
        self, arbitration_id: int, data: FrameData | None, status: RxStatus, message: object | None,
        *, at_s: float | None = None, suspect: bool | None = None,
    ) -> None:
        """Account one frame some receiver classified (this one, or a node's own, e.g. the
        C drive kit's): `message` is the decoded message when it was accepted, else None;
        `at_s` the perf_counter time it arrived and `suspect` its `is_suspect` on arrival
        (None: taken now; a node that acts before it reports must take both on arrival)."""
        self._counted = None
        if suspect is None:
            suspect = self.is_suspect(arbitration_id, data)
        sk = (arbitration_id, status)
        self.status_by_id[sk] = self.status_by_id.get(sk, 0) + 1
        if suspect:
            self.suspects_seen += 1
            self.suspects_by_id[arbitration_id] = self.suspects_by_id.get(arbitration_id, 0) + 1
            past = _past_crc(arbitration_id, data, status)
            self.suspects_past_crc += past
            if not past and status == RxStatus.WRONG_VERSION:
                d = self.suspects_crc_as_version_by_id
                d[arbitration_id] = d.get(arbitration_id, 0) + 1
        if message is not None and data is not None and not isinstance(message, (DriveSession, ControllerSession)):
            # a session frame the receiver took changes no output: a replayed one is either a
            # refresh of what the node knows or an old hello it answers (harmless); one that
            # taught a node a wrong session would stop its data, which every case's checks see
            b = bytes(data)
            bad = suspect
            prev = self._prev.get(arbitration_id)
            twice = prev == b
            self.applied_bad += bad
            if bad:
                self.applied_bad_by_id[arbitration_id] = self.applied_bad_by_id.get(arbitration_id, 0) + 1
            self.applied_twice += twice
            self._prev[arbitration_id] = b
            self._counted = (arbitration_id, bad, twice, prev)
            if isinstance(message, DriveControl):
                self.controls.append((self._clock() if at_s is None else at_s, message.request))

    def reject_implausible(self, arbitration_id: int) -> bool:
        if not super().reject_implausible(arbitration_id):
            return False
        self.observe_implausible(arbitration_id)
        return True

    def observe_implausible(self, arbitration_id: int) -> None:
        """The frame just observed as accepted failed the node's plausibility check: undo
        its applied_bad / applied_twice and count it as implausible_bad or _genuine."""
        u = self._counted
        self._counted = None
        if u is not None and u[0] == arbitration_id:
            _, bad, twice, prev = u
            self.applied_bad -= bad
            if bad:
                self.applied_bad_by_id[arbitration_id] -= 1
            self.applied_twice -= twice
            if prev is None:
                self._prev.pop(arbitration_id, None)
            else:
                self._prev[arbitration_id] = prev
            if bad:
                self.implausible_bad += 1
            else:
                self.implausible_genuine += 1


def tracking_for(
    old: E2EReceiver, suspects: set[FrameKey], replay_log: dict[FrameKey, list[bool]] | None = None,
) -> TrackingReceiver:
    """A TrackingReceiver for the same IDs, role and sessions as `old` (a node's receiver
    before its first frame: its own session)."""
    cmd_ids = [a & 0x1F for a in old.arbitration_ids]
    tr = TrackingReceiver(
        node_id=old.node_id, cmd_ids=cmd_ids, suspects=suspects, replay_log=replay_log, role=old.role,
    )
    tr.sessions = dict(old.sessions)
    return tr


def install_tracking(
    node: object, suspects: set[FrameKey], replay_log: dict[FrameKey, list[bool]] | None = None,
) -> TrackingReceiver:
    """Give a node a TrackingReceiver: a drive node through its `track_rx` (hil.faults.session.
    DriveNode: the Python emulator classifies with it, the C kit reports its verdicts to it),
    a ControllerNode by replacing `node.rx` (an E2EReceiver, untouched so far). The node's
    acceptance filters stay as installed."""
    old: E2EReceiver = getattr(node, "rx")  # noqa: B009 - PlantNode and ControllerNode alike
    tr = tracking_for(old, suspects, replay_log)
    track = getattr(node, "track_rx", None)
    if track is not None:
        track(tr)
    else:
        setattr(node, "rx", tr)  # noqa: B010
    return tr
