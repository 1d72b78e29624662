"""Host stalls of one node: a blocking sleep in the node's own loop (the `host_stall` case).

`StallingBus` wraps the bus a node talks to. Right after the node has sent the n-th frame
of its loop's periodic message (the drive: EncoderFeedback, the controller: WheelVoltageCmd)
for an n in the plan, the node's own thread sleeps: its loop stands still there, between
one period's send and the next period's work, as if the host OS had descheduled it. The
other node runs on (`time.sleep` releases the GIL), the bus keeps queueing what it sends.

Why a sleep in the loop and not SIGSTOP/SIGCONT of a node process: the nodes of the fault
matrix run as threads of one process on the in-process virtual bus (SIGSTOP would stop
both), the stall then sits at a known point of the loop (after the period's frame went
out: no half-sent period), and its length is what `time.sleep` gives (measured and
reported: a sleep never returns early, on a loaded host it returns late). A SIGSTOP of a
node process stops it at whatever instruction it was in; the protocol's bounds are the
same (both are a node that does nothing for S ms), the process form needs the
cross-process bus.

The wrapper does not own the inner bus (the session closes it); filters pass through.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import can

from common.errors import ConfigError

MAX_STALL_S = 10.0


@dataclass(frozen=True, kw_only=True)
class StallPlan:
    """Stalls of one node: after its `at_frames[i]`-th sent frame of `ident` (1-based),
    its thread sleeps `stall_s[i]` seconds."""

    ident: int  # the arbitration ID of the node's periodic frame
    at_frames: tuple[int, ...]
    stall_s: tuple[float, ...]

    def validate(self, prefix: str = "stall") -> None:
        if isinstance(self.ident, bool) or not isinstance(self.ident, int) or not 0 <= self.ident < 0x800:
            raise ConfigError(f"{prefix}.ident", self.ident, "a standard arbitration ID in [0, 0x7FF]")
        if len(self.at_frames) != len(self.stall_s):
            raise ConfigError(f"{prefix}.stall_s", self.stall_s, f"one stall per frame of at_frames ({len(self.at_frames)})")
        prev = 0
        for n in self.at_frames:
            if isinstance(n, bool) or not isinstance(n, int) or n <= prev:
                raise ConfigError(f"{prefix}.at_frames", self.at_frames, "strictly increasing integers >= 1")
            prev = n
        for s in self.stall_s:
            if isinstance(s, bool) or not isinstance(s, (int, float)) or not (math.isfinite(s) and 0.0 < s <= MAX_STALL_S):
                raise ConfigError(f"{prefix}.stall_s", self.stall_s, f"seconds in (0, {MAX_STALL_S:g}]")


@dataclass(frozen=True, kw_only=True)
class StallRecord:
    """One stall as it happened: requested length, and the perf_counter times the node's
    thread went to sleep and woke up again."""

    frame: int
    requested_s: float
    start_s: float
    end_s: float

    @property
    def actual_s(self) -> float:
        return self.end_s - self.start_s


class StallingBus(can.BusABC):
    """`inner` with `plan`'s stalls in the sending node's thread. `on_stall(frame, stall_s)`
    is called in that thread just before it sleeps (the case takes its snapshot there);
    `stalls` lists what happened."""

    def __init__(
        self, inner: can.BusABC, plan: StallPlan, *, on_stall: Callable[[int, float], None] | None = None,
        clock: Callable[[], float] = time.perf_counter,
    ) -> None:
        plan.validate()
        self.inner = inner
        self.plan = plan
        self.on_stall = on_stall
        self.clock = clock
        self.sent = 0  # frames of plan.ident sent so far
        self.stalls: list[StallRecord] = []
        self._due = dict(zip(plan.at_frames, plan.stall_s, strict=True))
        self.channel_info = f"stalling({getattr(inner, 'channel_info', '?')})"
        super().__init__(channel=self.channel_info, can_filters=None)

    def _apply_filters(self, filters: Any) -> None:
        self.inner.set_filters(filters)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.inner.send(msg, timeout)
        if msg.arbitration_id != self.plan.ident:
            return
        self.sent += 1
        stall = self._due.get(self.sent)
        if stall is None:
            return
        if self.on_stall is not None:
            self.on_stall(self.sent, stall)
        t0 = self.clock()
        time.sleep(stall)  # the node's loop stands still here; the GIL is released
        self.stalls.append(StallRecord(frame=self.sent, requested_s=stall, start_s=t0, end_s=self.clock()))

    def recv(self, timeout: float | None = None) -> can.Message | None:
        return self.inner.recv(timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self.inner.recv(timeout), True

    def shutdown(self) -> None:
        super().shutdown()  # the inner bus is the session's to close
