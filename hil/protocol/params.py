"""Protocol timing parameters shared by both nodes (rates, timeouts, bit rate)."""

from __future__ import annotations

from dataclasses import dataclass

from sim.errors import ConfigError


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
