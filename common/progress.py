"""A tiny progress display on stderr for multi-second runs (CLI only; the library takes callbacks)."""

from __future__ import annotations

import sys
import time


class StderrProgress:
    """Callable(fraction) showing "label  42%".

    On a terminal: one line redrawn at most ~5 times a second. Without one (a log file, CI,
    a VM console): a new line only when the text changed and `quiet_s` passed since the
    last one, plus the first and the final line, so a long run leaves a few lines that
    each say something new (never a column of identical "0%").
    """

    def __init__(self, label: str, *, quiet_s: float = 10.0) -> None:
        self.label = label
        self.quiet_s = quiet_s
        self._last = 0.0
        self._tty = sys.stderr.isatty()
        self._last_text: str | None = None

    def __call__(self, fraction: float) -> None:
        now = time.monotonic()
        done = fraction >= 1.0
        text = f"{self.label} {fraction * 100:3.0f}%"
        if self._tty:
            if not done and now - self._last < 0.2:
                return
            self._last = now
            sys.stderr.write(f"\r{text}" + ("\n" if done else ""))
        else:
            if text == self._last_text:
                return
            if not done and self._last_text is not None and now - self._last < self.quiet_s:
                return
            self._last = now
            sys.stderr.write(text + "\n")
        self._last_text = text
        sys.stderr.flush()

    def relabel(self, label: str) -> StderrProgress:
        self.label = label
        return self
