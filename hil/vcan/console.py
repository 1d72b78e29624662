"""Cut the command's output out of the VM's serial console stream, and read its exit status.

Everything before the BEGIN marker is boot noise (firmware, kernel, /init) and is kept only
for error reports; bytes between BEGIN and END are the command's and are forwarded as they
arrive; END carries the exit status. The nonce in the markers is random per run, so a command
that prints marker-like text cannot end its own stream.
"""

from __future__ import annotations

import re

from hil.vcan.guest import begin_marker, end_marker_prefix, fail_marker_prefix

_BOOT_LOG_LIMIT_BYTES = 64 * 1024


def _partial_suffix_len(buf: bytes, token: bytes) -> int:
    """Length of the longest suffix of buf that is a proper prefix of token."""
    for n in range(min(len(buf), len(token) - 1), 0, -1):
        if buf.endswith(token[:n]):
            return n
    return 0


class ConsoleDemux:
    """Feed console bytes in; get back the bytes that belong to the command's output."""

    __slots__ = (
        "_begin",
        "_begin_re",
        "_end",
        "_end_re",
        "_fail",
        "_pending",
        "boot_log",
        "failure",
        "rc",
        "started",
    )

    def __init__(self, nonce: str) -> None:
        self._begin = begin_marker(nonce).encode()
        self._end = end_marker_prefix(nonce).encode()
        self._begin_re = re.compile(re.escape(self._begin) + rb"\r?\n")
        self._end_re = re.compile(re.escape(self._end) + rb"(\d+)@@")
        self._fail = re.compile(re.escape(fail_marker_prefix().encode()) + rb"(.*?)@@")
        self.reset()

    def reset(self) -> None:
        self._pending = b""
        self.boot_log = bytearray()
        self.started = False  # BEGIN seen: the command is running
        self.rc: int | None = None  # END seen: the command's exit status
        self.failure: str | None = None  # /init reported a setup failure

    @property
    def finished(self) -> bool:
        return self.rc is not None

    def feed(self, chunk: bytes) -> bytes:
        """Consume `chunk`; return the part of the command's output that is now certain."""
        if self.finished:
            return b""
        buf = self._pending + chunk
        self._pending = b""
        if not self.started:
            m = self._begin_re.search(buf)
            if m is None:
                i = buf.find(self._begin)
                keep = len(buf) - i if i >= 0 else _partial_suffix_len(buf, self._begin)
                self._log(buf[: len(buf) - keep])
                self._pending = buf[len(buf) - keep :]
                fail = self._fail.search(bytes(self.boot_log))
                if fail and self.failure is None:
                    self.failure = fail.group(1).decode("utf-8", "replace")
                return b""
            self._log(buf[: m.start()])
            self.started = True
            buf = buf[m.end() :]
        return self._scan_running(buf)

    def _scan_running(self, buf: bytes) -> bytes:
        i = buf.find(self._end)
        if i >= 0:
            m = self._end_re.match(buf, i)
            if m:
                self.rc = int(m.group(1))
                return buf[:i]
            self._pending = buf[i:]  # END marker split across reads
            return buf[:i]
        keep = _partial_suffix_len(buf, self._end)
        self._pending = buf[len(buf) - keep :]
        return buf[: len(buf) - keep]

    def flush(self) -> bytes:
        """At end of stream: whatever was held back (a partial marker that never completed)."""
        rest, self._pending = self._pending, b""
        if not self.started:
            self._log(rest)
            return b""
        return rest

    def _log(self, data: bytes) -> None:
        self.boot_log += data
        if len(self.boot_log) > _BOOT_LOG_LIMIT_BYTES:
            del self.boot_log[: len(self.boot_log) - _BOOT_LOG_LIMIT_BYTES]
