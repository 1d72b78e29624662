"""A tiny progress display on stderr for multi-second runs (CLI only; the library takes callbacks)."""

from __future__ import annotations

import sys
import time


class StderrProgress:
    """Callable(fraction) printing "label  42%" on one stderr line, at most ~5 times a second."""

    def __init__(self, label: str) -> None:
        self.label = label
        self._last = 0.0
        self._tty = sys.stderr.isatty()

    def __call__(self, fraction: float) -> None:
        now = time.monotonic()
        if fraction < 1.0 and now - self._last < 0.2:
            return
        self._last = now
        end = "\n" if fraction >= 1.0 or not self._tty else ""
        if not self._tty and fraction < 1.0 and fraction > 0.0:
            return  # not a terminal: print only start and end lines
        sys.stderr.write(f"\r{self.label} {fraction * 100:3.0f}%{end}")
        sys.stderr.flush()

    def relabel(self, label: str) -> StderrProgress:
        self.label = label
        return self
