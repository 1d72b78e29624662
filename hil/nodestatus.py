"""The live status line of `ddmr hil controller`: what a person at the bench watches.

`StatusLine(node)` reads a running ControllerNode's public state (its stats, receiver
counters, last command) from another thread and formats one line: controller and drive
state, steps, the loop period since the previous line, deadline misses, feedback
timeouts, CRC and counter errors, the last voltages. `StatusPrinter` redraws it on a
terminal a few times a second (carriage return, no scrolling) from a daemon thread that
never touches the bus.
"""

from __future__ import annotations

import sys
import threading
import time
from typing import TextIO

from hil.controller_node import ControllerNode
from protocol.codec import ControllerState, DriveState, volts_from_mv


class StatusLine:
    """Formats the node's state; the period is averaged since the previous call."""

    def __init__(self, node: ControllerNode) -> None:
        self.node = node
        self._clock = time.perf_counter
        self._last_t = self._clock()
        self._last_steps = 0

    def __call__(self) -> str:
        n = self.node
        s = n.stats
        now = self._clock()
        steps = s.steps
        d_steps, d_t = steps - self._last_steps, now - self._last_t
        self._last_steps, self._last_t = steps, now
        period = f"{1e6 * d_t / d_steps:6.0f} us" if d_steps > 0 else "     - us"
        drive = DriveState(n.drive_state).name if n.drive_state is not None else "-"
        c = n.rx.counters
        u_r, u_l = (volts_from_mv(v) for v in n.last_mv)
        return (
            f"{ControllerState(n.state).name:9s} drive {drive:7s} step {steps}/{n.config.n_steps}  "
            f"period {period}  misses {s.deadline_misses}  timeouts {s.fb_timeouts}  "
            f"crc {c.bad_crc}  counter {c.counter_errors}  drive faults {s.drive_faults}  "
            f"u_r {u_r:+7.3f} V  u_l {u_l:+7.3f} V"
        )


class StatusPrinter:
    """Redraws a StatusLine every `interval_s` on `stream` until `stop()` (then a newline)."""

    def __init__(self, line: StatusLine, *, stream: TextIO | None = None, interval_s: float = 0.25) -> None:
        self.line = line
        self.stream = stream if stream is not None else sys.stderr
        self.interval_s = interval_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="hil-status", daemon=True)

    def start(self) -> StatusPrinter:
        self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.wait(self.interval_s):
            self.stream.write("\r" + self.line() + "\x1b[K")  # erase what a longer line left
            self.stream.flush()

    def stop(self) -> None:
        if self._thread.is_alive():
            self._stop.set()
            self._thread.join(timeout=2.0)
            self.stream.write("\r" + self.line() + "\x1b[K\n")
            self.stream.flush()
