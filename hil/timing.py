"""Wall-clock timing of the HIL loop: period jitter, command-to-feedback latency, deadlines,
and the realtime policy a node's loop runs under.

Bookkeeping (no bus): nodes record monotonic timestamps, these classes turn them into the
figures the runner reports (p50/p99/max in microseconds). Nothing here asserts a timing;
the bench prints the figures.

Scheduling (`RealtimePolicy`, `realtime_section`): a CPython loop at 1 kHz on
a shared machine misses its deadlines for four reasons, each with its remedy here:
- the OS runs other work first: SCHED_FIFO priority where the OS grants it (root or
  CAP_SYS_NICE; the report says whether it was granted) and CPU affinity (one CPU:
  threads that share an interpreter hand the GIL over without a cross-CPU wake-up);
- a timed wait wakes late (timer slack, a loaded run queue): wait on the event until
  `spin_s` before the absolute deadline, then poll without blocking (busy-wait tail);
- the cyclic garbage collector stops the world for milliseconds once the run has made a
  few hundred thousand objects: collected before the loop, frozen, disabled during it;
- another Python thread holds the GIL for the interpreter's 5 ms switch interval:
  shortened to 1 ms while the loop runs (both nodes share one interpreter on the
  virtual bus).
Deadlines are absolute (t0 + k T, never "now + T"), so a late tick does not shift the next.
"""

from __future__ import annotations

import contextlib
import gc
import os
import sys
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

COUNTER_MODULUS = 16  # the E2E rolling counter is 4 bits wide


@dataclass(frozen=True, kw_only=True)
class DurationStats:
    """Distribution of a set of durations [us]; all zeros (count 0) when nothing was measured."""

    count: int = 0
    mean_us: float = 0.0
    p50_us: float = 0.0
    p99_us: float = 0.0
    max_us: float = 0.0

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def duration_stats(durations_s: list[float] | np.ndarray) -> DurationStats:
    """p50/p99/max/mean of durations given in seconds, reported in microseconds."""
    arr = np.asarray(durations_s, dtype=float)
    if arr.size == 0:
        return DurationStats()
    us = arr * 1e6
    return DurationStats(
        count=int(us.size),
        mean_us=float(us.mean()),
        p50_us=float(np.percentile(us, 50)),
        p99_us=float(np.percentile(us, 99)),
        max_us=float(us.max()),
    )


class PeriodRecorder:
    """Intervals between successive events of one loop (e.g. commands sent, plant ticks)."""

    __slots__ = ("_last_s", "intervals_s")

    def __init__(self) -> None:
        self._last_s: float | None = None
        self.intervals_s: list[float] = []

    def reset(self) -> None:
        self._last_s = None
        self.intervals_s.clear()

    def mark(self, t_s: float) -> None:
        if self._last_s is not None:
            self.intervals_s.append(t_s - self._last_s)
        self._last_s = t_s

    def stats(self) -> DurationStats:
        return duration_stats(self.intervals_s)

    def error_stats(self, period_s: float) -> DurationStats:
        """Distribution of |interval - period_s|: the period error."""
        return duration_stats(np.abs(np.asarray(self.intervals_s, dtype=float) - period_s))


class EchoLatencyTracker:
    """Command-to-feedback latency through the 4-bit counter the drive echoes back.

    The sender notes when it sent the command with counter c; the first feedback frame
    that echoes c closes that measurement. A counter value is reused every 16 commands,
    so only the most recent send of each value is kept, and an echo is matched once.
    """

    __slots__ = ("_sent_s", "latencies_s")

    def __init__(self) -> None:
        self._sent_s: list[float | None] = [None] * COUNTER_MODULUS
        self.latencies_s: list[float] = []

    def reset(self) -> None:
        self._sent_s = [None] * COUNTER_MODULUS
        self.latencies_s.clear()

    def sent(self, counter: int, t_s: float) -> None:
        self._sent_s[counter % COUNTER_MODULUS] = t_s

    def echoed(self, counter: int, t_s: float) -> float | None:
        """Record the echo of `counter` at t_s; returns the latency [s] or None if unmatched."""
        idx = counter % COUNTER_MODULUS
        t_sent = self._sent_s[idx]
        if t_sent is None:
            return None
        self._sent_s[idx] = None
        lat = t_s - t_sent
        self.latencies_s.append(lat)
        return lat

    def stats(self) -> DurationStats:
        return duration_stats(self.latencies_s)


# --- realtime policy -------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class RealtimePolicy:
    """How a realtime loop is scheduled. `RealtimePolicy()` is the tuned loop; `plain()`
    the loop without any of it (the bench runs both to show the difference)."""

    rt_priority: int | None = 10  # SCHED_FIFO priority 1..99 (None: keep the OS default)
    # pin to this CPU; None: the last CPU allowed when there are several (`pin` True), else
    # leave the affinity. Threads sharing one interpreter hand the GIL over faster on one
    # CPU (no cross-CPU wake-up): measured ~70 against ~120 us from feedback sent to received
    cpu: int | None = None
    pin: bool = True
    pause_gc: bool = True  # collect + freeze before the loop, no collection during it
    spin_s: float = 300e-6  # busy-wait tail before an absolute deadline [s]
    switch_interval_s: float | None = 1e-3  # GIL switch interval during the loop (None: keep 5 ms)

    @staticmethod
    def plain() -> RealtimePolicy:
        return RealtimePolicy(rt_priority=None, cpu=None, pin=False, pause_gc=False, spin_s=0.0, switch_interval_s=None)

    @property
    def tuned(self) -> bool:
        return self != RealtimePolicy.plain()


@dataclass(kw_only=True)
class RealtimeReport:
    """What the OS granted; goes into the summary (`realtime`)."""

    policy: str = "plain"
    sched: str = "SCHED_OTHER"  # what the loop's threads ran under
    rt_priority_granted: bool = False
    rt_refused: str = ""  # why SCHED_FIFO was not granted ("" when granted or not asked for)
    cpu_affinity: list[int] | None = None  # the CPUs the loop may run on (None: not known)
    pinned: bool = False
    gc_paused: bool = False
    spin_us: float = 0.0
    switch_interval_us: float = field(default_factory=lambda: sys.getswitchinterval() * 1e6)

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)

    def line(self) -> str:
        """One line for a summary: e.g. "SCHED_FIFO 10, CPUs [1] (pinned), gc paused, spin 300 us"."""
        sched = self.sched + ("" if self.rt_priority_granted or not self.rt_refused else f" (SCHED_FIFO refused: {self.rt_refused})")
        cpus = f"CPUs {self.cpu_affinity}" + (" (pinned)" if self.pinned else "") if self.cpu_affinity is not None else "CPUs n/a"
        return (f"{self.policy}: {sched}, {cpus}, gc {'paused' if self.gc_paused else 'on'}, "
                f"spin {self.spin_us:.0f} us, GIL switch {self.switch_interval_us:.0f} us")


@contextlib.contextmanager
def gc_frozen() -> Iterator[None]:
    """Collect once, then freeze what exists out of the block's collections (collection
    stays on for what the block allocates). For lockstep runs: they have no rate, but their
    nodes time out on a wall clock, and a full collection over a large host process (a test
    session, ~300k objects: 150-280 ms measured) must not become a feedback timeout."""
    gc.collect()
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()


@contextlib.contextmanager
def realtime_section(policy: RealtimePolicy) -> Iterator[RealtimeReport]:
    """Apply `policy` to the calling thread (and so to every thread it starts: Linux threads
    inherit the scheduling policy and affinity) for the duration of the block; everything is
    restored afterwards. Never raises for what the OS refuses: the report says so."""
    rep = RealtimeReport(policy="tuned" if policy.tuned else "plain", spin_us=policy.spin_s * 1e6)
    restore: list[Callable[[], object]] = []
    if policy.rt_priority is not None:
        if hasattr(os, "sched_setscheduler"):
            try:
                old_pol, old_par = os.sched_getscheduler(0), os.sched_getparam(0)
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(policy.rt_priority))
                rep.sched, rep.rt_priority_granted = f"SCHED_FIFO {policy.rt_priority}", True
                restore.append(lambda: os.sched_setscheduler(0, old_pol, old_par))
            except (OSError, ValueError) as exc:
                rep.rt_refused = exc.strerror or str(exc) if isinstance(exc, OSError) else str(exc)
        else:
            rep.rt_refused = "no sched_setscheduler on this OS"
    if hasattr(os, "sched_getaffinity"):
        old_cpus = os.sched_getaffinity(0)
        cpu = policy.cpu if policy.cpu is not None else (max(old_cpus) if policy.pin and len(old_cpus) > 1 else None)
        if cpu is not None and cpu in old_cpus:
            try:
                os.sched_setaffinity(0, {cpu})
                rep.pinned = True
                restore.append(lambda: os.sched_setaffinity(0, old_cpus))
            except OSError:
                pass
        rep.cpu_affinity = sorted(os.sched_getaffinity(0))
    if policy.pause_gc:
        was_enabled = gc.isenabled()
        gc.collect()
        gc.freeze()  # what exists now is never scanned again by this run's collections
        gc.disable()
        rep.gc_paused = True

        def gc_back() -> None:
            gc.unfreeze()
            if was_enabled:
                gc.enable()

        restore.append(gc_back)
    if policy.switch_interval_s is not None:
        old_iv = sys.getswitchinterval()
        sys.setswitchinterval(policy.switch_interval_s)
        restore.append(lambda: sys.setswitchinterval(old_iv))
    rep.switch_interval_us = sys.getswitchinterval() * 1e6
    try:
        yield rep
    finally:
        for fn in reversed(restore):
            with contextlib.suppress(OSError):
                fn()
