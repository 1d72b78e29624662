"""The plant emulator with the drive-side protocol kit in C (hil.c_drive) as its protocol
logic: `ddmr hil run --drive c`.

`CDrivePlantNode` keeps hil.plant_node.PlantNode's physics (the `sim` plant, the encoder
counts, the record) and its bus loop, and hands every received frame, every housekeeping
call and every lockstep plant step to the C kit: what is accepted, which voltage is held,
the state machine, the watchdogs and every byte sent are the C's. Lockstep only (the kit's
realtime path, ddmr_drive_period, is exercised by tests/firmware/test_drive_kit.py). The
kit's clock is the node clock in microseconds, wrapped to uint32.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import can

from hil import c_drive
from hil.plant_node import PlantNode, PlantNodeConfig, PlantStats, drive_voltage_from_mv
from hil.protocol.codec import CmdId, DriveState, frame_id
from hil.runlog import TrajectoryLog
from sim.errors import ConfigError
from sim.scenario import Scenario

TICK_HZ = 1_000_000  # the kit's `now`: microseconds of the node clock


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
    ) -> None:
        super().__init__(scenario, bus, config, clock=clock, sink=sink)
        if self.config.mode != "lockstep":
            raise ConfigError("plant.mode", self.config.mode, "lockstep (the C drive kit runs lockstep only)")
        cfg = self.config
        self.kit_config = c_drive.kit_config_for(
            watchdog_timeout_s=cfg.watchdog_timeout_s, controller_lost_timeout_s=cfg.controller_lost_timeout_s,
            status_period_s=cfg.status_period_s, max_cmd_mv=self.max_cmd_mv, tick_hz=TICK_HZ,
            node_id=cfg.node_id, boot_id=self.boot_id, lockstep=True,
        )
        self.kit = c_drive.CDrive(
            c_drive.host_library(), self.kit_config, read_encoders=self.plant.encoder_counts, advance=self._kit_advance
        )
        self._id_cmd = frame_id(cfg.node_id, CmdId.WHEEL_VOLTAGE_CMD)

    def _tick(self, now_s: float) -> int:
        return int(now_s * TICK_HZ) & 0xFFFFFFFF

    def _kit_advance(self, u_r_mv: int, u_l_mv: int) -> None:
        """The kit's lockstep plant step: one inner period holding its voltage (clamped by
        the H-bridge as the Python drive does)."""
        self.u_mv = (u_r_mv, u_l_mv)
        self.plant.advance(
            drive_voltage_from_mv(u_r_mv, self.supply_v), drive_voltage_from_mv(u_l_mv, self.supply_v), self.dt_s
        )

    def _after_kit(self, now_s: float) -> None:
        """Send what the kit queued, mirror its state for the loop and the record."""
        samples_before = self.stats.samples
        for f in self.kit.take():
            self._send(f.arbitration_id, f.data)
        w = self.kit.words()
        state = DriveState(w["state"])
        if state == DriveState.FAULT and self.state != DriveState.FAULT:
            self.stats.fault_log.append((now_s, w["fault_flags"]))
        was_running = self.state == DriveState.RUNNING
        self.state = state
        self.fault_flags = w["fault_flags"]
        self.u_mv = (w["u_r_mv"], w["u_l_mv"])
        self.started = bool(w["started"])
        self.sample_count = w["sample_count"]
        ks = self.kit.stats()
        self.stats.samples = ks["samples"]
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
        if self.sink is not None:
            self.sink.append(row)

    # --- the PlantNode hooks, now the kit's ------------------------------------------

    def boot(self, now_s: float) -> None:
        self._enc0 = self.plant.encoder_counts()
        self.kit.boot(self._tick(now_s))
        self._after_kit(now_s)
        self._next_status_s = now_s

    def send_status(self, now_s: float) -> None:
        """The loop's housekeeping call: the kit decides whether a status is due."""
        self.kit.poll(self._tick(now_s))
        self._after_kit(now_s)
        self._next_status_s = now_s + 0.001

    def check_watchdog(self, now_s: float) -> None:
        self.kit.poll(self._tick(now_s))
        self._after_kit(now_s)

    def handle(self, msg: can.Message, now_s: float) -> None:
        flags = (
            (c_drive.FLAG_EXT if msg.is_extended_id else 0) | (c_drive.FLAG_RTR if msg.is_remote_frame else 0)
            | (c_drive.FLAG_ERR if msg.is_error_frame else 0) | (c_drive.FLAG_FD if msg.is_fd else 0)
        )
        data = bytes(msg.data or b"")[: msg.dlc]
        rc = self.kit.rx(msg.arbitration_id, data, self._tick(now_s), flags=flags, dlc=msg.dlc)
        if rc == 0 and msg.arbitration_id == self._id_cmd and not msg.is_extended_id:
            self.last_cmd_s = now_s
        self._after_kit(now_s)

    def finish(self) -> PlantStats:
        st = super().finish()
        ks = self.kit.stats()
        # the kit's counts; frames_sent / send_errors stay the bus's (the kit's host port
        # queues, this node sends)
        for name in c_drive.STAT_NAMES:
            if name not in ("frames_sent", "send_errors"):
                setattr(st, name, ks[name])
        rx = self.kit.rx_counters()
        accepted = rx["ok"] + rx["counter_skip"]
        rejected = sum(rx[k] for k in (
            "counter_repeat", "counter_stale", "bad_crc", "wrong_dlc", "unknown_id", "not_data", "wrong_version",
            "wrong_session", "error_frames", "implausible",
        ))
        st.rx = {**rx, "accepted": accepted, "rejected": rejected, "received": accepted + rejected}
        st.final_state = self.state.name
        return st
