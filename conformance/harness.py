"""The battery's event loop: the harness's controller on the board's bus, the 10 Hz frames
going, commands at a chosen rate, the drive's frames handled as they come."""

from __future__ import annotations

import time
from collections.abc import Callable

from conformance.boards import Board
from conformance.peer import Controller
from protocol.codec import DriveDiagnostics, DriveRequest, DriveState, DriveStatus, new_session

CMD_PERIOD_S = 0.004  # the harness's command rate while a case runs the drive (250 Hz; ZOH holds between)
REQUEST_RETRY_S = 0.1  # a state request repeated until the state changes, as the controller does


class Harness:
    def __init__(self, board: Board, *, quick: bool = False) -> None:
        if board.bus is None:
            raise RuntimeError("start the board first")
        self.board = board
        self.quick = quick
        self.ctl = Controller(board.bus, node_id=board.node_id, session=new_session())
        self._next_cmd = 0.0

    # --- the loop -------------------------------------------------------------------------

    def run(self, duration_s: float, *, cmd: tuple[int, int] | None = None,
            until: Callable[[], bool] | None = None, every_s: float = CMD_PERIOD_S) -> bool:
        """Serve the bus for duration_s (sending `cmd` every `every_s` while a drive session
        is known); returns True as soon as `until()` holds."""
        end = time.monotonic() + duration_s
        ctl = self.ctl
        while True:
            now = time.monotonic()
            ctl.housekeeping(now)
            if cmd is not None and ctl.drive_session and now >= self._next_cmd:
                ctl.command(*cmd)
                self._next_cmd = now + every_s
            if until is not None and until():
                return True
            if now >= end:
                return False
            nxt = min(end, self._next_cmd) if cmd is not None else end
            ctl.pump(min(max(nxt - now, 0.0), 0.005))

    def statuses_since(self, t_s: float) -> list[DriveStatus]:
        return [s.msg for s in self.ctl.log.statuses if s.t_s > t_s]  # type: ignore[misc]

    def status_time(self, pred: Callable[[DriveStatus], bool], since_s: float) -> float | None:
        for s in self.ctl.log.statuses:
            if s.t_s > since_s and pred(s.msg):  # type: ignore[arg-type]
                return s.t_s
        return None

    def wait_status(self, pred: Callable[[DriveStatus], bool], *, since_s: float, timeout_s: float,
                    cmd: tuple[int, int] | None = None) -> DriveStatus | None:
        """The first DriveStatus after since_s for which pred holds (None: none in timeout_s)."""
        found: list[DriveStatus] = []

        def hit() -> bool:
            for st in self.statuses_since(since_s):
                if pred(st):
                    found.append(st)
                    return True
            return False

        self.run(timeout_s, cmd=cmd, until=hit)
        return found[0] if found else None

    def fresh_diag(self, *, cmd: tuple[int, int] | None = None, timeout_s: float = 0.6) -> DriveDiagnostics | None:
        """The first DriveDiagnostics sent after now (the drive sends them at 10 Hz)."""
        t0 = time.time()
        log = self.ctl.log
        self.run(timeout_s, cmd=cmd, until=lambda: bool(log.diagnostics) and log.diagnostics[-1].t_s > t0)
        d = log.last_diag()
        return d if log.diagnostics and log.diagnostics[-1].t_s > t0 else None

    def state(self) -> DriveState | None:
        return self.ctl.drive_state()

    def request_until(self, req: DriveRequest, state: DriveState, *, timeout_s: float = 1.0,
                      cmd: tuple[int, int] | None = None) -> bool:
        """Send `req` (again every REQUEST_RETRY_S) until a DriveStatus reports `state`."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            t0 = time.time()
            self.ctl.request(req)
            if self.wait_status(lambda s: s.state == state, since_s=t0, timeout_s=REQUEST_RETRY_S, cmd=cmd):
                return True
        return False

    def ensure_running(self, cmd: tuple[int, int]) -> bool:
        """FAULT -> CLEAR_FAULT, READY -> ENABLE, until RUNNING; then `cmd` for a few periods."""
        if not self.ctl.drive_session:
            return False
        if self.state() is None:
            self.wait_status(lambda s: True, since_s=0.0, timeout_s=0.5)
        for _ in range(3):
            st = self.state()
            if st == DriveState.RUNNING:
                self.run(0.02, cmd=cmd)
                return True
            if st == DriveState.FAULT:
                self.request_until(DriveRequest.CLEAR_FAULT, DriveState.READY)
            elif st == DriveState.READY:
                self.request_until(DriveRequest.ENABLE, DriveState.RUNNING, cmd=cmd)
            else:
                self.wait_status(lambda s: s.state == DriveState.READY, since_s=time.time(), timeout_s=1.0)
        return self.state() == DriveState.RUNNING
