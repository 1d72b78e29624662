"""What a HIL run leaves on disk: bus traffic (candump .log), summary.json, the trajectory.

- `BusRecorder` is a python-can Listener on a sniffer bus (like `candump -L`): every
  frame goes through python-can's own writer, chosen by the file suffix (`can.Logger`:
  .log -> CanutilsLogWriter, .asc, .blf ...), and the file is flushed at least every
  `flush_every_s`, so a run killed with SIGKILL leaves a log that parses up to the last
  flush.
- `TrajectoryLog` appends rows to a CSV (flushed every `flush_every_rows` rows) and
  writes an .npz of the whole run on `close()`; the nodes stream their per-tick records
  through one each (plant.csv, controller.csv), the runner writes trajectory.csv/.npz.
- `write_summary` writes summary.json atomically (temp file + rename): a reader sees
  the old or the new file, never half of one. `complete: false` marks an interrupted run.
"""

from __future__ import annotations

import contextlib
import json
import os
import threading
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import can
import numpy as np

from common.jsonutil import jsonable

LOG_NAME = "bus.log"
SUMMARY_NAME = "summary.json"


class BusRecorder(can.Listener):
    """Writes every received frame to `path` with python-can's writer for its suffix.

    `log_channel` is the interface name written on each line (e.g. "vcan0"); the
    in-process virtual bus's channel is a generated name that means nothing in a log.
    Thread-safe: a Notifier thread calls `on_message_received`, the runner `stop()`.
    """

    def __init__(self, path: str | Path, *, log_channel: str, flush_every_s: float = 0.2) -> None:
        self.path = Path(path)
        self.log_channel = log_channel
        self.flush_every_s = flush_every_s
        self._writer: Any = can.Logger(str(self.path))
        self._lock = threading.Lock()
        self._last_flush_s = time.monotonic()
        self.frames = 0
        self._stopped = False

    def on_message_received(self, msg: can.Message) -> None:
        copy = can.Message(
            timestamp=msg.timestamp,
            arbitration_id=msg.arbitration_id,
            is_extended_id=msg.is_extended_id,
            is_remote_frame=msg.is_remote_frame,
            is_error_frame=msg.is_error_frame,
            is_fd=msg.is_fd,
            dlc=msg.dlc,
            data=msg.data,
            channel=self.log_channel,
            is_rx=True,
            check=False,
        )
        with self._lock:
            if self._stopped:
                return
            self._writer.on_message_received(copy)
            self.frames += 1
            now = time.monotonic()
            if now - self._last_flush_s >= self.flush_every_s:
                self._flush_locked()
                self._last_flush_s = now

    def _flush_locked(self) -> None:
        f = getattr(self._writer, "file", None)
        if f is not None and not f.closed:
            f.flush()

    def flush(self) -> None:
        with self._lock:
            if not self._stopped:
                self._flush_locked()

    def stop(self) -> None:
        with self._lock:
            if self._stopped:
                return
            self._stopped = True
            self._writer.stop()


class TrajectoryLog:
    """Rows of named float columns: a CSV written as it goes, an .npz at the end."""

    def __init__(
        self, out_dir: str | Path, columns: Sequence[str], *, stem: str = "trajectory", flush_every_rows: int = 500
    ) -> None:
        self.out_dir = Path(out_dir)
        self.columns = tuple(columns)
        self.flush_every_rows = flush_every_rows
        self.csv_path = self.out_dir / f"{stem}.csv"
        self.npz_path = self.out_dir / f"{stem}.npz"
        self._rows: list[tuple[float, ...]] = []
        self._csv = open(self.csv_path, "w", encoding="utf-8")
        self._csv.write(",".join(self.columns) + "\n")
        self._pending = 0

    def append(self, row: Sequence[float]) -> None:
        vals = tuple(float(v) for v in row)
        self._rows.append(vals)
        self._csv.write(",".join(repr(v) for v in vals) + "\n")
        self._pending += 1
        if self._pending >= self.flush_every_rows:
            self._csv.flush()
            self._pending = 0

    def extend(self, rows: Sequence[Sequence[float]]) -> None:
        for row in rows:
            self.append(row)

    def arrays(self) -> dict[str, np.ndarray]:
        data = np.asarray(self._rows, dtype=float).reshape(-1, len(self.columns))
        return {name: data[:, i].copy() for i, name in enumerate(self.columns)}

    def close(self) -> None:
        if self._csv.closed:
            return
        self._csv.close()
        np.savez(self.npz_path, **self.arrays())  # type: ignore[arg-type]



def write_summary(out_dir: str | Path, summary: Mapping[str, Any]) -> Path:
    """Write summary.json atomically; returns its path."""
    path = Path(out_dir) / SUMMARY_NAME
    tmp = path.with_suffix(".json.tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        json.dump(jsonable(summary), f, indent=2, sort_keys=True)
        f.write("\n")
        f.flush()
        with contextlib.suppress(OSError):
            os.fsync(f.fileno())
    os.replace(tmp, path)
    return path
