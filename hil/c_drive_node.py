"""The plant emulator with the drive-side protocol kit in C (firmware.c_drive) as its protocol
logic: `ddmr hil run --drive c`, in lockstep or realtime.

`CDrivePlantNode` keeps hil.plant_node.PlantNode's physics (the `sim` plant, the encoder
counts, the record) and its bus loop, and hands every received frame, every housekeeping
call, every drive period and every lockstep plant step to the C kit: what is accepted,
which voltage is held, the state machine, the watchdogs and every byte sent are the C's.
The kit sends through the host port straight onto the node's bus, so a failed send (ENOBUFS,
ENETDOWN while bus-off) is the kit's to count and react to.

Clocks: in lockstep the kit's `now` is the node clock in microseconds (wrapped to uint32),
handed in by every call. In realtime the kit runs on the host port's own monotonic clock
(CLOCK_MONOTONIC in microseconds, read through the port's `now`, as a board reads its
timer), and the node's loop is the board's period timer: every inner period it integrates
the physics of the period just ended, piecewise over the instants the kit's held voltage
changed, then calls the kit's period (sample, watchdogs, EncoderFeedback). The watchdogs
therefore count wall time, as on a board, with two allowances for the host stalling the
emulator (an MCU's timer and receive interrupt would not have stalled): before each
housekeeping call the node hands the kit every frame already queued, and a gap between two
reads of the kit's clock longer than 2 periods + 1 ms holds that clock for the excess (the
host port does it at the read, so the clock never runs backwards; counted, `clock_holds` /
`clock_held_s`), as the Python emulator's drive clock (its tick count) pauses with it. The loop's own lateness is counted as `overruns` and `tick_lateness` as for
the Python emulator.
"""

from __future__ import annotations

import errno
import time
from collections.abc import Callable
from dataclasses import dataclass

import can

from firmware import c_drive
from hil.faults.tracking import TrackingReceiver
from hil.plant_node import PlantNode, PlantNodeConfig, PlantStats, drive_voltage_from_mv
from hil.runlog import TrajectoryLog
from protocol.codec import (
    ClearRefusal,
    CmdId,
    DriveState,
    check_fault_causes,
    decode_controller_session,
    decode_drive_control,
    frame_id,
)
from protocol.e2e import E2EReceiver, RxCounters, RxStatus
from sim.scenario import Scenario

TICK_HZ = 1_000_000  # the kit's `now`: microseconds
_W_STATE, _W_FAULT_FLAGS, _W_U_R, _W_U_L, _W_STARTED, _W_SAMPLE_COUNT, _W_CAUSES, _W_REFUSAL, _W_STORED = (
    c_drive.WORD_NAMES.index(n)
    for n in ("state", "fault_flags", "u_r_mv", "u_l_mv", "started", "sample_count", "fault_causes", "clear_refusal",
              "stored_node_id")
)
_N_RX = len(c_drive.RX_COUNTER_NAMES)
_C_APPLIED = _N_RX + c_drive.STAT_NAMES.index("commands_applied")
# the kit's rejection codes (ddmr_drive_status_t) are -RxStatus
_REJECTED = {-int(st): st for st in RxStatus if st not in (RxStatus.OK, RxStatus.SKIP)}


@dataclass(kw_only=True)
class CDriveStats(PlantStats):
    """PlantStats plus the realtime clock holds (the host stalled the emulator)."""

    clock_holds: int = 0  # gaps between reads of the kit's clock longer than the stall threshold
    clock_held_s: float = 0.0  # time taken off the kit's clock for them


class CDrivePlantNode(PlantNode):
    """PlantNode whose protocol side is the C kit (ddmr_drive.c)."""

    def __init__(
        self,
        scenario: Scenario,
        bus: can.BusABC,
        config: PlantNodeConfig | None = None,
        *,
        clock: Callable[[], float] = time.perf_counter,
        sink: TrajectoryLog | None = None,
        store_node_id: Callable[[int], bool] | None = None,
    ) -> None:
        super().__init__(scenario, bus, config, clock=clock, sink=sink, store_node_id=store_node_id)
        cfg = self.config
        self.lockstep = cfg.mode == "lockstep"
        self.kit_config = c_drive.kit_config_for(
            watchdog_timeout_s=cfg.watchdog_timeout_s, controller_lost_timeout_s=cfg.controller_lost_timeout_s,
            status_period_s=cfg.status_period_s, max_cmd_mv=self.max_cmd_mv, tick_hz=TICK_HZ,
            node_id=cfg.node_id, session=self.session, lockstep=self.lockstep, self_test=cfg.self_test,
            firmware_version=cfg.firmware_version, hardware_revision=cfg.hardware_revision,
            counts_per_rev=self.counts_per_rev, supply_mv=self.supply_mv,
        )
        self.kit = c_drive.CDrive(
            # through self.plant: a restarted board may be handed the robot's running physics
            c_drive.host_library(), self.kit_config, read_encoders=lambda: self.plant.encoder_counts(),
            advance=self._kit_advance if self.lockstep else None,
        )
        self.kit.send_through(self._kit_send)
        # the host port's NVM stores what the kit hands it; without a store of ours it refuses,
        # as the Python drive does
        self.kit.set_store_rc(0 if store_node_id is not None else -1)
        self._stored_node_id = -1  # the host port's last stored ID as last seen
        if not self.lockstep:
            self.kit.use_monotonic()
            # a gap between two reads of the kit's clock longer than this is the host
            # stalling the emulator (the loop calls the kit at least every 1 ms and every
            # period): the port holds the clock for the excess
            self.kit.set_stall_hold(round((2.0 * self.dt_s + 0.001) * TICK_HZ))
        self._id_cmd = frame_id(cfg.node_id, CmdId.WHEEL_VOLTAGE_CMD)
        self._id_control = frame_id(cfg.node_id, CmdId.DRIVE_CONTROL)
        self._id_session = frame_id(cfg.node_id, CmdId.CONTROLLER_SESSION)
        self.stats = CDriveStats(session=self.session)
        self._tracker: TrackingReceiver | None = None
        self._kit_u = (0, 0)  # realtime: the kit's held voltage as last seen
        self._applied = 0  # the kit's commands_applied as last seen

    def _tick(self, now_s: float) -> int:
        """The kit's `now` in lockstep (in realtime the port's clock is used instead)."""
        return int(now_s * TICK_HZ) & 0xFFFFFFFF

    def _kit_send(self, arbitration_id: int, data: bytes) -> int:
        """The host port's send(): onto the bus now; the result is the kit's to handle."""
        msg = can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False)
        try:
            self.bus.send(msg)
        except can.CanError as exc:
            if getattr(exc, "error_code", None) == errno.ENETDOWN:  # SocketCAN: the interface is bus-off
                return c_drive.SEND_BUS_OFF
            return c_drive.SEND_FAILED
        return 0

    def _kit_advance(self, u_r_mv: int, u_l_mv: int) -> None:
        """The kit's lockstep plant step: one inner period holding its voltage (clamped by
        the H-bridge as the Python drive does)."""
        self.u_mv = (u_r_mv, u_l_mv)
        self.plant.advance(
            drive_voltage_from_mv(u_r_mv, self.supply_v), drive_voltage_from_mv(u_l_mv, self.supply_v), self.dt_s
        )

    def _after_kit(self, now_s: float) -> None:
        """Mirror the kit's state for the loop and the record (the kit sent its frames)."""
        samples_before = self.stats.samples
        w, counts = self.kit.snapshot()  # raw arrays: this runs on every poll of the loop
        state = DriveState(w[_W_STATE])
        if state == DriveState.FAULT and self.state != DriveState.FAULT:
            # stamped now, after the kit call that faulted it, not at now_s (taken before the
            # call): a call may send a frame before it faults (a poll sends its due RUNNING
            # status, then trips the watchdog), and a FAULT stamped before that frame went out
            # would put a RUNNING status after the FAULT (a matrix run under load saw it)
            self.stats.fault_log.append((self.clock(), w[_W_FAULT_FLAGS]))
        was_running = self.state == DriveState.RUNNING
        self.state = state
        self.fault_flags = w[_W_FAULT_FLAGS]
        self.fault_causes = w[_W_CAUSES]
        if w[_W_STORED] != self._stored_node_id:
            self._stored_node_id = w[_W_STORED]
            if self.store_node_id is not None:
                self.store_node_id(self._stored_node_id)  # the kit stored it: the board reboots on it
        self.clear_refusal = ClearRefusal(w[_W_REFUSAL])
        u = (w[_W_U_R], w[_W_U_L])
        if self.lockstep:
            self.u_mv = u
        elif u != self._kit_u:
            self._close_segment(now_s, u)  # the H-bridge output changes at this instant
            self._kit_u = u
        self.started = bool(w[_W_STARTED])
        self.sample_count = w[_W_SAMPLE_COUNT]
        applied = counts[_C_APPLIED]
        if applied != self._applied:
            self._applied = applied
            self._fresh_cmd = True
        st = self.stats
        for i, name in enumerate(c_drive.STAT_NAMES, start=_N_RX):  # live: a harness reads them mid-run
            setattr(st, name, counts[i])
        for _ in range(self.stats.samples - samples_before):
            self._record_row()
        if was_running and state == DriveState.READY and self.config.exit_on_disable and self._stop is not None:
            self._stop.set()

    def _record_row(self) -> None:
        if not (self.config.record or self.sink is not None):
            return
        p = self.plant
        raw_r, raw_l = p.encoder_counts()
        enc_r, enc_l = (raw_r - self._enc0[0]) % (1 << 24), (raw_l - self._enc0[1]) % (1 << 24)
        f1, f2 = p.f0_true()
        row = (p.t_s, p.x, p.y, p.th, p.v, p.w, float(enc_r), float(enc_l), f1, f2,
               float(self.u_mv[0]), float(self.u_mv[1]), float(self.state))
        if self.config.record:
            self.rows.append(row)
            self.row_times.append(self.clock())
        if self.sink is not None:
            self.sink.append(row)

    # --- the PlantNode hooks, now the kit's ------------------------------------------

    def boot(self, now_s: float) -> None:
        self._enc0 = self.plant.encoder_counts()
        self.kit.boot(self._tick(now_s))  # realtime: also the sample-0 EncoderFeedback
        self._after_kit(now_s)
        if self._physics_on and not self.lockstep:
            self._record_row()  # its sample, on a robot that already moves (as PlantNode records it)
        self._next_status_s = now_s

    def _drain(self) -> None:
        """Realtime: hand the kit every frame already queued before its housekeeping. On a
        board the receive interrupt has taken each frame when it arrived; an emulator the
        host stalled finds them queued, and polling first would trip the watchdog on
        commands that did arrive in time."""
        while (msg := self.bus.recv(timeout=0.0)) is not None:
            self.handle(msg, self.clock())

    def power_ok(self, now_s: float) -> None:
        self.kit.power_ok(self._tick(now_s))
        self._after_kit(now_s)

    def can_status(self, can_state: int, now_s: float) -> None:
        self.kit.can_status(can_state, 0, 0, self._tick(now_s))
        self._after_kit(now_s)

    def board_faults(self, causes: int, now_s: float) -> None:
        self.kit.board_faults(check_fault_causes(causes), self._tick(now_s))
        self._after_kit(now_s)

    def send_status(self, now_s: float, *, periodic: bool = False) -> None:
        """The loop's housekeeping call: the kit decides whether a status is due."""
        if not self.lockstep:
            self._drain()
        self.kit.poll(self._tick(now_s))
        self._after_kit(now_s)
        self._next_status_s = now_s + 0.001

    def check_watchdog(self, now_s: float) -> None:
        """Lockstep: the kit's housekeeping now (the loop wakes when the watchdog is due).
        Realtime: nothing here; the kit is polled every 1 ms by send_status and at every
        period, as a board's main loop and timer do (a poll per loop turn costs ~10 us of
        ctypes on a host, far more under emulation)."""
        if self.lockstep:
            self.kit.poll(self._tick(now_s))
            self._after_kit(now_s)

    def handle(self, msg: can.Message, now_s: float) -> None:
        flags = (
            (c_drive.FLAG_EXT if msg.is_extended_id else 0) | (c_drive.FLAG_RTR if msg.is_remote_frame else 0)
            | (c_drive.FLAG_ERR if msg.is_error_frame else 0) | (c_drive.FLAG_FD if msg.is_fd else 0)
        )
        data = bytes(msg.data or b"")[: msg.dlc]
        # the accounting's view on arrival, before the kit acts on the frame (and the peer answers)
        t_rx = time.perf_counter()
        suspect = self._tracker is not None and self._tracker.is_suspect(msg.arbitration_id, data)
        rc = self.kit.rx(msg.arbitration_id, data, self._tick(now_s), flags=flags, dlc=msg.dlc)
        if rc == 0 and msg.arbitration_id == self._id_cmd and not msg.is_extended_id:
            self.last_cmd_tick = self._drive_ticks(now_s)  # lockstep: when _poll wakes for the watchdog
        if self._tracker is not None:
            self._observe(msg, data, rc, t_rx, suspect)
        self._after_kit(now_s)

    def _observe(self, msg: can.Message, data: bytes, rc: int, t_rx: float, suspect: bool) -> None:
        """Report the kit's verdict on one frame to the fault harness's accounting."""
        assert self._tracker is not None
        tr = self._tracker
        if rc == 0 or rc == c_drive.E_IMPLAUSIBLE:
            # accepted by E2E (the accounting needs DriveControl decoded, and a session frame
            # told apart: it changes no output, a replayed one is a refresh or an old hello)
            message: object = True
            if msg.arbitration_id == self._id_control:
                message = decode_drive_control(data)
            elif msg.arbitration_id == self._id_session:
                message = decode_controller_session(data)
            tr.observe(msg.arbitration_id, data, RxStatus.OK, message, at_s=t_rx, suspect=suspect)
            if rc == c_drive.E_IMPLAUSIBLE:
                tr.observe_implausible(msg.arbitration_id)
        else:
            tr.observe(msg.arbitration_id, data, _REJECTED.get(rc, RxStatus.NOT_DATA), None, suspect=suspect)

    # --- realtime: the node loop is the board's period timer -------------------------

    def _realtime_begin(self) -> None:
        pass  # the kit sends its first feedback at its first period

    def _period_elapsed(self, due_s: float, now_s: float) -> None:
        """PlantNode's realtime loop times the ticks; here the kit samples, watches and sends."""
        self._close_period(due_s)  # the kit's voltage changes are its segments (_after_kit)
        self._drain()
        self.kit.poll(0)  # housekeeping first, as ddmr_drive_period is called after the main loop's poll
        self.kit.period(0)  # the kit samples the counts of the period just integrated and sends them
        self._after_kit(now_s)
        self._read_holds()
        if self._physics_on and not self.started:
            self._record_row()  # a period of the moving robot before the kit's t = 0 (PlantNode records it too)

    # --- what a fault harness reads (hil.faults.session.DriveNode) ------------------

    def track_rx(self, tracker: E2EReceiver) -> None:
        """Account every verdict of the kit with `tracker` (it classifies nothing itself)."""
        assert isinstance(tracker, TrackingReceiver)
        self._tracker = tracker

    def rx_counters(self) -> RxCounters:
        """The kit's receive counters."""
        rx = self.kit.rx_counters()
        return RxCounters(**rx)

    def _read_holds(self) -> None:
        """The port's clock holds into the stats (read every period: the fault harness
        snapshots the stats around each stall)."""
        assert isinstance(self.stats, CDriveStats)
        holds, held = self.kit.holds()
        self.stats.clock_holds, self.stats.clock_held_s = holds, held / TICK_HZ

    def finish(self) -> PlantStats:
        self._read_holds()
        st = super().finish()
        ks = self.kit.stats()
        for name in c_drive.STAT_NAMES:
            setattr(st, name, ks[name])
        rc = self.rx_counters()
        st.rx = {**rc.as_dict(), "accepted": rc.accepted, "rejected": rc.rejected, "received": rc.received}
        st.final_state = self.state.name
        return st
