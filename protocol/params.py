"""Protocol timing parameters shared by both nodes (rates, timeouts, bit rate), and the
nodes' rules the spec prints: timeouts per mode, the drive's command margin, the
controller's feedback plausibility bound and version refusal."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from common.errors import ConfigError


@dataclass(frozen=True, kw_only=True)
class ProtocolParams:
    """Rates and timeouts of the ddmr CAN protocol; the spec (docs/PROTOCOL.md) prints these."""

    inner_hz: int = 1000  # WheelVoltageCmd and EncoderFeedback rate = the controller's inner rate
    status_hz: int = 10  # DriveStatus (drive heartbeat)
    heartbeat_hz: int = 10  # ControllerHeartbeat
    # Drive watchdog: no accepted WheelVoltageCmd for this long while RUNNING -> 0 V (brake),
    # FAULT with WATCHDOG latched. 50 inner periods: survives scheduling hiccups of a
    # desktop OS, still stops a 1 m/s robot within ~5 cm of held command.
    watchdog_timeout_ms: int = 50
    # No ControllerHeartbeat for this long while RUNNING -> FAULT with CONTROLLER_LOST; 0 disables.
    controller_lost_timeout_ms: int = 500
    bitrate_bps: int = 1_000_000  # 500_000 also fits 1 kHz (docs/PROTOCOL.md, bus load)

    def validate(self, prefix: str = "protocol") -> None:
        limits = {
            "inner_hz": (1, 10_000),
            "status_hz": (1, 1000),
            "heartbeat_hz": (1, 1000),
            "watchdog_timeout_ms": (1, 60_000),
            "controller_lost_timeout_ms": (0, 60_000),
            "bitrate_bps": (10_000, 1_000_000),
        }
        for name, (lo, hi) in limits.items():
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
                raise ConfigError(f"{prefix}.{name}", v, f"an integer in [{lo}, {hi}]")


# The bit rates `ddmr protocol export --bitrate` writes for: CiA 301's (10, 20, 50, 125, 250,
# 500, 800, 1000 kbit/s) within the DBC's Baudrate attribute (125000..1000000; below it the
# loop does not fit even at 500 Hz) that both board clocks of protocol.bittiming divide
# exactly (170 MHz FDCAN, 42 MHz bxCAN: 800 kbit/s divides neither).
EXPORT_BITRATES_BPS: tuple[int, ...] = (125_000, 250_000, 500_000, 1_000_000)


def check_export_bitrate(bitrate_bps: int, *, field: str = "bitrate_bps") -> None:
    if isinstance(bitrate_bps, bool) or bitrate_bps not in EXPORT_BITRATES_BPS:
        raise ConfigError(field, bitrate_bps, "one of " + ", ".join(map(str, EXPORT_BITRATES_BPS)) + " bit/s "
                          "(CiA 301's rates the DBC's Baudrate range and both board clocks, 170 MHz FDCAN and "
                          "42 MHz bxCAN, take)")


# the drive rejects |u| above supply x (1 + this) as implausible (hil.plant_node's default)
DRIVE_CMD_MARGIN_FRAC = 0.05
# the controller's feedback plausibility margin over the no-load speed (hil.controller_node)
FEEDBACK_PLAUSIBILITY_MARGIN = 2.0
# wrong-version announce frames, with no valid DriveStatus, before the controller refuses
VERSION_REFUSE_FRAMES = 3
# the controller gives up when the drive is not RUNNING this long after start-up [s]
STARTUP_TIMEOUT_S = 5.0
# A controller clears a communication fault (CLEAR_FAULT) on its own at most this often in any
# window; past that the fault waits for an operator, as a hardware fault always does
AUTO_CLEAR_MAX = 5
AUTO_CLEAR_WINDOW_S = 10.0


def timeout_ticks(timeout_s: float, tick_hz: int) -> int:
    """A drive timeout in whole ticks of its clock: a watchdog trips when the ticks elapsed
    since the last accepted frame exceed this (the C kit's `elapsed > watchdog_ticks`, the
    Python emulator's likewise). floor(timeout x rate), with the float product's last-bit
    error taken off first (0.05 x 1000 must be 50, not 49 or 50.000000000000007 rounding
    either way)."""
    x = timeout_s * tick_hz
    n = round(x)
    return n if abs(x - n) <= 1e-9 * max(1.0, abs(x)) else math.floor(x)


def max_feedback_counts_per_period(scenario: Any, margin: float | None) -> float | None:
    """The plausibility bound on one wheel's count change per drive period [counts]:
    margin x omega_max x CPR / (2 pi) x T with omega_max = supply_v M1 / M2, the wheel
    speed at which the motor's torque M1 u - M2 omega vanishes at full supply (no-load
    speed). None: no check. `scenario`: a sim.scenario.Scenario (read by attribute: the
    protocol does not import the simulator)."""
    if margin is None:
        return None
    r, d = scenario.robot, scenario.drive
    if r.M2_nms_per_rad <= 0.0:
        return None  # no back-EMF: no speed bound from the motor model
    omega_max = d.supply_v * r.M1_nm_per_v / r.M2_nms_per_rad
    return float(margin * omega_max * d.encoder_cpr / (2.0 * math.pi) * scenario.rates.inner_dt_s)



@dataclass(frozen=True, kw_only=True)
class NodeTimeouts:
    """Watchdog and feedback timeouts; mode defaults from `for_mode`."""

    watchdog_timeout_s: float  # drive: no accepted command -> FAULT (WATCHDOG)
    controller_lost_timeout_s: float  # drive: no controller heartbeat -> FAULT (CONTROLLER_LOST)
    feedback_timeout_s: float  # controller: no fresh feedback -> HOLD
    safe_stop_after_s: float  # controller: feedback missing -> 0 V

    @staticmethod
    def for_mode(mode: str, *, inner_hz: int = 1000) -> NodeTimeouts:
        if mode == "lockstep":
            # lockstep has no rate: only a stalled node times out (a loaded CI machine,
            # Python under QEMU is ~15-20x slower), so these are generous wall-clock limits
            return NodeTimeouts(
                watchdog_timeout_s=2.0, controller_lost_timeout_s=5.0,
                feedback_timeout_s=0.5, safe_stop_after_s=1.5,
            )
        # realtime: the protocol's own limits (ProtocolParams: watchdog 50 ms, controller
        # lost 500 ms); the controller HOLDs after 3 missed periods, commands 0 V after 25 ms
        p = ProtocolParams()
        return NodeTimeouts(
            watchdog_timeout_s=p.watchdog_timeout_ms / 1000.0,
            controller_lost_timeout_s=p.controller_lost_timeout_ms / 1000.0,
            feedback_timeout_s=3.0 / inner_hz, safe_stop_after_s=0.025,
        )
