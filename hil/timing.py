"""Wall-clock timing of the HIL loop: period jitter, command-to-feedback latency, deadlines.

Pure bookkeeping (no bus, no threads): nodes record monotonic timestamps, these classes
turn them into the figures the runner reports (p50/p99/max in microseconds). Nothing
here asserts a timing; tests print the figures (COMMON.md: no timing assertions).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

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
