"""Run a list of independent chunks serially, on a local Dask cluster, or on a running one.

`scheduler`: "serial" (this process, no Dask), "local" (a dask.distributed LocalCluster of
`workers` single-threaded worker processes on this machine, started and stopped here), or
the address of a running Dask scheduler ("tcp://host:8786"; its workers need this package
importable, e.g. `pip install ddmr-hil` on each). Results come back in chunk order
whatever order they finish in, so what the caller assembles never depends on the
scheduler or the worker count.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable, Sequence
from types import TracebackType
from typing import Any

from common.errors import ConfigError

ProgressFn = Callable[[float], None]
SCHEDULER_HELP = "serial, local, or the address of a running Dask scheduler (tcp://host:8786)"
MAX_WORKERS = 256


def check_scheduler(text: str) -> str:
    if text in ("serial", "local") or ("://" in text and len(text.split("://", 1)[1]) > 0):
        return text
    raise ConfigError("--scheduler", text, SCHEDULER_HELP)


def default_workers() -> int:
    return max(1, min(os.cpu_count() or 1, MAX_WORKERS))


class Executor:
    """Context manager: `map(fn, args_list, weights, progress)` -> [fn(*args) ...] in order."""

    def __init__(self, scheduler: str = "local", workers: int | None = None, *, connect_timeout_s: float = 10.0) -> None:
        self.connect_timeout_s = connect_timeout_s
        self.scheduler = check_scheduler(scheduler)
        if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)
                                    or not 1 <= workers <= MAX_WORKERS):
            raise ConfigError("--workers", workers, f"an integer in [1, {MAX_WORKERS}]")
        if workers is not None and "://" in self.scheduler:
            raise ConfigError("--workers", workers, "not given with a scheduler address (the cluster has its own workers)")
        self.workers = default_workers() if workers is None else workers
        self._client: Any = None
        self._cluster: Any = None

    def __enter__(self) -> Executor:
        if self.scheduler == "serial":
            self.workers = 1
            return self
        from dask.distributed import Client, LocalCluster

        if self.scheduler == "local":
            self._cluster = LocalCluster(
                n_workers=self.workers, threads_per_worker=1, processes=True,
                host="127.0.0.1", dashboard_address=None, silence_logs=logging.ERROR,  # loopback only
            )
            self._client = Client(self._cluster)
        else:
            try:
                self._client = Client(self.scheduler, timeout=self.connect_timeout_s)
            except (OSError, TimeoutError, ValueError) as exc:
                raise ConfigError("--scheduler", self.scheduler, f"{SCHEDULER_HELP}; connecting failed: {exc}") from None
            self.workers = len(self._client.scheduler_info().get("workers", {}))
        return self

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None, tb: TracebackType | None) -> None:
        if self._client is not None:
            self._client.close()
        if self._cluster is not None:
            self._cluster.close()
        self._client = self._cluster = None

    @property
    def label(self) -> str:
        if self.scheduler == "serial":
            return "serial (this process)"
        if self.scheduler == "local":
            return f"local Dask cluster, {self.workers} worker processes"
        return f"Dask scheduler {self.scheduler}, {self.workers} workers"

    def run_on_workers(self, fn: Callable[[], Any]) -> None:
        """fn() once in every worker process (Client.run), or here when serial: one-time set-up
        (imports, the numba kernel) that must not land inside a timed or balanced map."""
        if self._client is None:
            fn()
        else:
            self._client.run(fn)

    def map(
        self,
        fn: Callable[..., Any],
        args_list: Sequence[tuple[Any, ...]],
        *,
        weights: Sequence[float] | None = None,
        progress: ProgressFn | None = None,
    ) -> list[Any]:
        """fn(*args) for each args, results in the order of args_list. `weights` (e.g. the
        samples per chunk) make the progress fraction count work, not chunks."""
        w = list(weights) if weights is not None else [1.0] * len(args_list)
        total = sum(w) or 1.0
        done = 0.0
        out: list[Any] = [None] * len(args_list)
        if self._client is None:
            for i, args in enumerate(args_list):
                out[i] = fn(*args)
                done += w[i]
                if progress is not None:
                    progress(min(done / total, 0.999))
            return out
        from dask.distributed import as_completed

        futures = [self._client.submit(fn, *args, pure=False) for args in args_list]
        index = {f.key: i for i, f in enumerate(futures)}
        for fut in as_completed(futures):
            i = index[fut.key]
            out[i] = fut.result()
            done += w[i]
            if progress is not None:
                progress(min(done / total, 0.999))
        return out
