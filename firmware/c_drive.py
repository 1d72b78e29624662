"""ctypes binding of the drive-side protocol kit in C (firmware/include/ddmr_drive.h).

`ensure_built()` exports the protocol C (what `ddmr protocol export` writes: the kit takes its
CRC-16 and counter window from ddmr_e2e.c) into the build directory and runs `make drive`.
`CDrive` is one kit instance behind the host port (firmware/port/host/ddmr_drive_host.c):
frames the kit sends are queued there and taken with `take()`; the encoder counts are set
with `set_encoders()` or read through a callback, and in lockstep the plant step is a
callback too (the plant emulator's physics, hil.c_drive_node). Time is the `now` each call
is handed, or, after `use_monotonic()`, the port's own CLOCK_MONOTONIC.
"""

from __future__ import annotations

import ctypes
import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any, NamedTuple

from common.errors import ConfigError, DdmrError
from firmware import cbuild
from protocol.params import timeout_ticks

# ddmr_frame_t.flags
FLAG_EXT = 0x01
FLAG_RTR = 0x02
FLAG_ERR = 0x04
FLAG_FD = 0x08

# ddmr_drive_status_t: 0 accepted, negative = -protocol.e2e.RxStatus, and these two
E_ARG = -1
E_IMPLAUSIBLE = -11
SEND_FAILED = -1
SEND_BUS_OFF = -2

RX_COUNTER_NAMES: tuple[str, ...] = (
    "ok", "counter_skip", "counter_repeat", "counter_stale", "bad_crc", "wrong_dlc", "unknown_id", "not_data",
    "wrong_version", "wrong_session", "error_frames", "lost_frames", "implausible", "bus_off", "error_passive",
    "bus_restarted", "peer_reboots",
)
STAT_NAMES: tuple[str, ...] = (
    "samples", "frames_sent", "frames_received", "send_errors", "commands_applied", "implausible_cmds",
    "watchdog_trips", "controller_lost_trips", "controller_reboots", "bus_off_events", "hardware_faults",
    "clear_refusals", "node_id_stores",
)
WORD_NAMES: tuple[str, ...] = (
    "state", "fault_flags", "u_r_mv", "u_l_mv", "echo", "sample_count", "started", "bus_off", "controller_state",
    "n_advance", "adv_u_r_mv", "adv_u_l_mv", "dropped", "can_state", "fault_causes", "clear_refusal",
    "stored_node_id",
)
_QUEUE = 64

ReadCb = ctypes.CFUNCTYPE(None, ctypes.POINTER(ctypes.c_uint32), ctypes.POINTER(ctypes.c_uint32))
AdvanceCb = ctypes.CFUNCTYPE(None, ctypes.c_int32, ctypes.c_int32)
SendCb = ctypes.CFUNCTYPE(ctypes.c_int32, ctypes.c_uint32, ctypes.POINTER(ctypes.c_uint8))


class DriveKitUnavailable(DdmrError):
    """The drive kit's host library could not be built or loaded."""


@dataclass(frozen=True, kw_only=True)
class DriveKitConfig:
    """ddmr_drive_config_t (ticks of the board's `now`)."""

    node_id: int = 1
    session: int = 1  # 1..2^32 - 1, strictly greater at every boot (0: refused by the kit)
    lockstep: bool = True
    tick_hz: int = 1000  # ticks per second of `now`
    watchdog_ticks: int = 50  # FAULT when now - last command > this while RUNNING
    controller_lost_ticks: int | None = 500  # None: no heartbeat timeout
    status_ticks: int = 100
    max_cmd_mv: int | None = 25200  # None: no plausibility check
    self_test: bool = False  # boot stays INIT until power_ok()
    # DriveIdentity / DriveConstants
    firmware_version: int = 0x0400
    hardware_revision: int = 0
    counts_per_rev: int = 65536
    supply_mv: int = 24000


class SentFrame(NamedTuple):
    arbitration_id: int
    data: bytes


def ensure_built(build_dir: Path | None = None) -> cbuild.Artefacts:
    """Export the protocol C next to the build and `make drive` (only what changed)."""
    try:
        return cbuild.build_with_protocol("drive", build_dir=build_dir)
    except (OSError, cbuild.FirmwareBuildError) as exc:
        raise DriveKitUnavailable(f"building the drive kit: {exc}") from exc


def library_path(art: cbuild.Artefacts, *, ubsan: bool = False) -> Path:
    return art.build_dir / "host" / ("libddmr_drive_ubsan.so" if ubsan else "libddmr_drive.so")


def load_library(path: Path) -> ctypes.CDLL:
    lib = ctypes.CDLL(str(path))
    u32, i32, vp = ctypes.c_uint32, ctypes.c_int32, ctypes.c_void_p
    lib.ddmr_host_drive_size.argtypes = ()
    lib.ddmr_host_drive_size.restype = ctypes.c_size_t
    lib.ddmr_host_drive_init.argtypes = (vp, u32, u32, u32, u32, u32, u32, u32, u32, i32, ReadCb, AdvanceCb)
    lib.ddmr_host_drive_init.restype = i32
    lib.ddmr_host_drive_set_encoders.argtypes = (vp, u32, u32)
    lib.ddmr_host_drive_set_encoders.restype = None
    lib.ddmr_host_drive_use_monotonic.argtypes = (vp, u32)
    lib.ddmr_host_drive_use_monotonic.restype = None
    lib.ddmr_host_drive_set_send_cb.argtypes = (vp, SendCb)
    lib.ddmr_host_drive_set_send_cb.restype = None
    lib.ddmr_host_drive_set_self_test.argtypes = (vp, u32)
    lib.ddmr_host_drive_set_self_test.restype = None
    lib.ddmr_host_drive_set_identity.argtypes = (vp, u32, u32, u32, u32)
    lib.ddmr_host_drive_set_identity.restype = i32
    lib.ddmr_host_drive_power_ok.argtypes = (vp, u32)
    lib.ddmr_host_drive_power_ok.restype = None
    lib.ddmr_host_drive_can_status.argtypes = (vp, u32, u32, u32, u32)
    lib.ddmr_host_drive_can_status.restype = None
    lib.ddmr_host_drive_board_faults.argtypes = (vp, u32, u32)
    lib.ddmr_host_drive_board_faults.restype = i32
    lib.ddmr_host_drive_set_store_rc.argtypes = (vp, i32)
    lib.ddmr_host_drive_set_store_rc.restype = None
    lib.ddmr_host_drive_set_stall_hold.argtypes = (vp, u32)
    lib.ddmr_host_drive_set_stall_hold.restype = None
    lib.ddmr_host_drive_holds.argtypes = (vp, ctypes.POINTER(u32), ctypes.POINTER(u32))
    lib.ddmr_host_drive_holds.restype = None
    lib.ddmr_host_drive_now.argtypes = (vp,)
    lib.ddmr_host_drive_now.restype = u32
    lib.ddmr_host_drive_set_send_rc.argtypes = (vp, i32)
    lib.ddmr_host_drive_set_send_rc.restype = None
    lib.ddmr_host_drive_take.argtypes = (vp, ctypes.POINTER(u32), ctypes.POINTER(ctypes.c_uint8), u32)
    lib.ddmr_host_drive_take.restype = u32
    lib.ddmr_host_drive_rx.argtypes = (vp, u32, u32, u32, ctypes.c_char_p, u32)
    lib.ddmr_host_drive_rx.restype = i32
    for name in ("boot", "poll", "period"):
        f = getattr(lib, f"ddmr_host_drive_{name}")
        f.argtypes = (vp, u32)
        f.restype = None
    lib.ddmr_host_drive_words.argtypes = (vp, ctypes.POINTER(i32))
    lib.ddmr_host_drive_words.restype = None
    lib.ddmr_host_drive_counters.argtypes = (vp, ctypes.POINTER(u32))
    lib.ddmr_host_drive_counters.restype = None
    return lib


@lru_cache(maxsize=2)
def host_library(*, ubsan: bool = False) -> ctypes.CDLL:
    try:
        return load_library(library_path(ensure_built(), ubsan=ubsan))
    except OSError as exc:
        raise DriveKitUnavailable(f"loading the drive kit: {exc}") from exc


class CDrive:
    """One ddmr_drive_t behind the host port."""

    def __init__(
        self,
        lib: ctypes.CDLL,
        config: DriveKitConfig,
        *,
        read_encoders: Callable[[], tuple[int, int]] | None = None,
        advance: Callable[[int, int], None] | None = None,
    ) -> None:
        if isinstance(config.session, bool) or not isinstance(config.session, int) or not 1 <= config.session <= 0xFFFFFFFF:
            # the kit refuses 0 too; a larger value would be cut to 32 bits by ctypes
            raise ConfigError("drive_kit.session", config.session, "an integer in [1, 4294967295]")
        self.lib = lib
        self.config = config
        self._buf = ctypes.create_string_buffer(int(lib.ddmr_host_drive_size()))
        self._h = ctypes.cast(self._buf, ctypes.c_void_p)
        self._read_cb = ReadCb(self._read_trampoline) if read_encoders is not None else ReadCb()
        self._adv_cb = AdvanceCb(self._advance_trampoline) if advance is not None else AdvanceCb()
        self._read = read_encoders
        self._advance = advance
        c = config
        lost = c.controller_lost_ticks
        rc = lib.ddmr_host_drive_init(
            self._h, c.node_id, c.session, int(c.lockstep), c.tick_hz, c.watchdog_ticks, int(lost is not None),
            0 if lost is None else lost, c.status_ticks, -1 if c.max_cmd_mv is None else c.max_cmd_mv,
            self._read_cb, self._adv_cb,
        )
        if rc != 0:
            raise DriveKitUnavailable(f"ddmr_drive_init refused the configuration {config} (status {rc})")
        if c.self_test:  # not among the host init's arguments: set before the boot
            lib.ddmr_host_drive_set_self_test(self._h, 1)
        if lib.ddmr_host_drive_set_identity(self._h, c.firmware_version, c.hardware_revision, c.counts_per_rev,
                                            c.supply_mv) != 0:
            raise DriveKitUnavailable(f"the kit refused the identity in {config}")
        self._ids = (ctypes.c_uint32 * _QUEUE)()
        self._data = (ctypes.c_uint8 * (8 * _QUEUE))()
        self._words = (ctypes.c_int32 * len(WORD_NAMES))()
        self._counts = (ctypes.c_uint32 * (len(RX_COUNTER_NAMES) + len(STAT_NAMES)))()

    def _read_trampoline(self, r: Any, l_: Any) -> None:
        assert self._read is not None
        enc_r, enc_l = self._read()
        r[0] = enc_r & 0xFFFFFFFF
        l_[0] = enc_l & 0xFFFFFFFF

    def _advance_trampoline(self, u_r_mv: int, u_l_mv: int) -> None:
        assert self._advance is not None
        self._advance(u_r_mv, u_l_mv)

    def set_encoders(self, enc_r: int, enc_l: int) -> None:
        self.lib.ddmr_host_drive_set_encoders(self._h, enc_r & 0xFFFFFFFF, enc_l & 0xFFFFFFFF)

    def use_monotonic(self, on: bool = True) -> None:
        """Run the kit on the host port's clock (CLOCK_MONOTONIC at tick_hz, read through
        the port's `now`): every call then ignores the `now` it is handed."""
        self.lib.ddmr_host_drive_use_monotonic(self._h, int(on))

    def send_through(self, send: Callable[[int, bytes], int]) -> None:
        """Hand every frame the kit sends to `send(id, data)` at once (instead of queuing
        it for `take()`); what it returns (0, SEND_FAILED, SEND_BUS_OFF) is the port's
        send() result, so the kit counts the failures and reacts to bus-off itself."""
        def tramp(ident: int, data: Any) -> int:
            return send(int(ident), ctypes.string_at(data, 8))

        self._send_cb = SendCb(tramp)  # kept alive as long as the kit
        self.lib.ddmr_host_drive_set_send_cb(self._h, self._send_cb)

    def power_ok(self, now: int) -> None:
        """The board's self-test passed: INIT -> READY (after a boot with the self-test)."""
        self.lib.ddmr_host_drive_power_ok(self._h, now & 0xFFFFFFFF)

    def can_status(self, can_state: int, tec: int, rec: int, now: int) -> None:
        """The CAN controller's state from its status register (CanState), with its error
        counters."""
        self.lib.ddmr_host_drive_can_status(self._h, can_state, tec, rec, now & 0xFFFFFFFF)

    def board_faults(self, causes: int, now: int) -> int:
        """The hardware fault causes present now (FaultFlag hardware bits): a new one latches
        and faults the drive; 0, or E_ARG for a bit outside protocol.codec.HARDWARE_FAULTS."""
        return int(self.lib.ddmr_host_drive_board_faults(self._h, causes & 0xFFFFFFFF, now & 0xFFFFFFFF))

    def set_store_rc(self, rc: int) -> None:
        """What the port's store_node_id returns from now on (0: stored, the default)."""
        self.lib.ddmr_host_drive_set_store_rc(self._h, rc)

    def set_stall_hold(self, ticks: int) -> None:
        """Every read of the port's clock that finds more than `ticks` since the read before
        holds the clock for the excess (the host stalled the emulator; an MCU's timer would
        have stood still with it): the kit's clock never runs backwards. 0: off."""
        self.lib.ddmr_host_drive_set_stall_hold(self._h, ticks & 0xFFFFFFFF)

    def holds(self) -> tuple[int, int]:
        """(how often the port's clock was held, the ticks taken off it in all)."""
        n, held = ctypes.c_uint32(0), ctypes.c_uint32(0)
        self.lib.ddmr_host_drive_holds(self._h, ctypes.byref(n), ctypes.byref(held))
        return int(n.value), int(held.value)

    def now(self) -> int:
        """The host port's clock [ticks of tick_hz, wrapping at 2^32]."""
        return int(self.lib.ddmr_host_drive_now(self._h))

    def set_send_rc(self, rc: int) -> None:
        self.lib.ddmr_host_drive_set_send_rc(self._h, rc)

    def boot(self, now: int) -> None:
        self.lib.ddmr_host_drive_boot(self._h, now & 0xFFFFFFFF)

    def poll(self, now: int) -> None:
        self.lib.ddmr_host_drive_poll(self._h, now & 0xFFFFFFFF)

    def period(self, now: int) -> None:
        self.lib.ddmr_host_drive_period(self._h, now & 0xFFFFFFFF)

    def rx(self, arbitration_id: int, data: bytes, now: int, *, flags: int = 0, dlc: int | None = None) -> int:
        n = len(data) if dlc is None else dlc
        buf = bytes(data[:8]).ljust(8, b"\0")
        return int(self.lib.ddmr_host_drive_rx(self._h, arbitration_id & 0xFFFFFFFF, n, flags, buf, now & 0xFFFFFFFF))

    def take(self) -> list[SentFrame]:
        n = int(self.lib.ddmr_host_drive_take(self._h, self._ids, self._data, _QUEUE))
        raw = bytes(self._data)
        return [SentFrame(int(self._ids[i]), raw[8 * i : 8 * i + 8]) for i in range(n)]

    def snapshot(self) -> tuple[Any, Any]:
        """The raw word and counter arrays (WORD_NAMES; RX_COUNTER_NAMES then STAT_NAMES),
        refreshed: the node's per-call mirror, without building dicts."""
        self.lib.ddmr_host_drive_words(self._h, self._words)
        self.lib.ddmr_host_drive_counters(self._h, self._counts)
        return self._words, self._counts

    def words(self) -> dict[str, int]:
        self.lib.ddmr_host_drive_words(self._h, self._words)
        return dict(zip(WORD_NAMES, self._words, strict=True))

    def rx_counters(self) -> dict[str, int]:
        self.lib.ddmr_host_drive_counters(self._h, self._counts)
        return dict(zip(RX_COUNTER_NAMES, self._counts[: len(RX_COUNTER_NAMES)], strict=True))

    def stats(self) -> dict[str, int]:
        self.lib.ddmr_host_drive_counters(self._h, self._counts)
        return dict(zip(STAT_NAMES, self._counts[len(RX_COUNTER_NAMES) :], strict=True))


def kit_config_for(
    *, watchdog_timeout_s: float, controller_lost_timeout_s: float | None, status_period_s: float,
    max_cmd_mv: int | None, tick_hz: int, node_id: int, session: int, lockstep: bool, self_test: bool = False,
    firmware_version: int = 0x0400, hardware_revision: int = 0, counts_per_rev: int = 65536, supply_mv: int = 24000,
) -> DriveKitConfig:
    """The kit configuration that behaves as a PlantNodeConfig on a `tick_hz` clock: both
    trip when the elapsed ticks exceed protocol.params.timeout_ticks(timeout, tick_hz) (the
    emulator counts its own ticks the same way); the status goes out when elapsed * T >=
    period, in the kit after ceil(period * tick_hz) ticks. (Exact when T is a power of two;
    tests use 1024 Hz.)"""
    lost = None if controller_lost_timeout_s is None else timeout_ticks(controller_lost_timeout_s, tick_hz)
    return DriveKitConfig(
        node_id=node_id, session=session, lockstep=lockstep, tick_hz=tick_hz,
        watchdog_ticks=timeout_ticks(watchdog_timeout_s, tick_hz), controller_lost_ticks=lost,
        status_ticks=max(1, math.ceil(status_period_s * tick_hz)), max_cmd_mv=max_cmd_mv, self_test=self_test,
        firmware_version=firmware_version, hardware_revision=hardware_revision, counts_per_rev=counts_per_rev,
        supply_mv=supply_mv,
    )
