"""Receiver-side accounting for the fault matrix: which frames a node actually accepted.

`TrackingReceiver` is an `E2EReceiver` (same checks, same counters) that also counts,
among the frames it *accepted*, the ones that must never be used:

- `applied_bad`: frames whose (id, bytes) is among a FaultyBus's `suspects` (corrupted
  copies, frames delivered stale after a newer one);
- `applied_twice`: a frame identical to the previous accepted frame of its ID (a
  duplicate that got through).

It also logs the accepted DriveControl requests (time, request), so the matrix can see
that a drive ran again only after an explicit ENABLE. `install_tracking(node, suspects)`
swaps it into a PlantNode or ControllerNode (both read `node.rx` on every frame).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable

from hil.protocol.codec import DriveControl, FrameData
from hil.protocol.e2e import E2EReceiver, RxResult

FrameKey = tuple[int, bytes]


class TrackingReceiver(E2EReceiver):
    __slots__ = ("_clock", "_prev", "applied_bad", "applied_twice", "controls", "suspects")

    def __init__(
        self,
        *,
        node_id: int,
        cmd_ids: Iterable[int],
        max_counter_delta: int,
        suspects: set[FrameKey],
        clock: Callable[[], float] = time.perf_counter,
    ) -> None:
        super().__init__(node_id=node_id, cmd_ids=cmd_ids, max_counter_delta=max_counter_delta)
        self.suspects = suspects  # shared with the FaultyBus: it keeps adding to it
        self.applied_bad = 0
        self.applied_twice = 0
        self.controls: list[tuple[float, int]] = []
        self._prev: dict[int, bytes] = {}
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
    ) -> RxResult:
        res = super().classify(
            arbitration_id, data, is_extended_id=is_extended_id, is_remote_frame=is_remote_frame,
            is_error_frame=is_error_frame, is_fd=is_fd,
        )
        if res.message is not None and data is not None:
            b = bytes(data)
            if (arbitration_id, b) in self.suspects:
                self.applied_bad += 1
            if self._prev.get(arbitration_id) == b:
                self.applied_twice += 1
            self._prev[arbitration_id] = b
            if isinstance(res.message, DriveControl):
                self.controls.append((self._clock(), res.message.request))
        return res


def install_tracking(node: object, suspects: set[FrameKey]) -> TrackingReceiver:
    """Replace `node.rx` (an E2EReceiver, untouched so far) by a TrackingReceiver for the
    same IDs; the node's acceptance filters stay as installed."""
    old: E2EReceiver = getattr(node, "rx")  # noqa: B009 - PlantNode and ControllerNode alike
    cmd_ids = [a & 0x1F for a in old.arbitration_ids]
    tr = TrackingReceiver(
        node_id=old.node_id, cmd_ids=cmd_ids, max_counter_delta=old.max_counter_delta, suspects=suspects
    )
    setattr(node, "rx", tr)  # noqa: B010
    return tr
