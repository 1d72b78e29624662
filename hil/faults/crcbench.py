"""Residual errors of the v2 E2E check under random corruption, measured on many frames.

`corruption_trials(n)` takes genuine frames of every message in mid-stream (each receiver
has just accepted the frame before), XORs each with a random non-zero 64-bit mask (the
random_corruption fault), and counts what got through each layer: the CRC-16 alone, then
the counter window (the frame must also look newer), then the nodes' plausibility checks
(feedback count jump, command voltage). No nodes, no bus: the receive path only, so 10^5
frames take seconds. `ddmr faults --crc-trials N` prints it (a benchmark, not a CI test).
"""

from __future__ import annotations

import math
import random
from dataclasses import asdict, dataclass
from typing import Any

from hil.protocol.codec import (
    MESSAGE_SPECS,
    PROTOCOL_VERSION,
    ControllerHeartbeat,
    DriveControl,
    DriveDiagnostics,
    DriveStatus,
    EncoderFeedback,
    WheelVoltageCmd,
    encode,
    wrap_diff,
)
from hil.protocol.crc16 import e2e_crc16
from hil.protocol.e2e import E2EReceiver

P_CRC = 2.0**-16


@dataclass(frozen=True, kw_only=True)
class CorruptionTrials:
    frames: int
    passed_crc: int  # the CRC-16 alone let these through
    passed_crc_expected: float  # frames x 2^-16
    accepted_by_e2e: int  # ... and the counter window took them (newer than the last)
    applied_after_plausibility: int  # ... and the node's plausibility check too
    per_message_passed_crc: dict[str, int]
    seed: int

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def _genuine(name: str, k: int, rng: random.Random) -> Any:
    c12, c8 = k % 4096, k % 256
    if name == "WheelVoltageCmd":
        return WheelVoltageCmd(c12, True, 0, rng.randint(-24000, 24000), rng.randint(-24000, 24000))
    if name == "EncoderFeedback":
        return EncoderFeedback(c12, k % 16, (100 * k) % 65536, (90 * k) % 65536)
    if name == "DriveStatus":
        return DriveStatus(c8, PROTOCOL_VERSION, 5, 2, 0, 1)
    if name == "DriveDiagnostics":
        return DriveDiagnostics(c8, 0, 0, 0, 0, 0)
    if name == "ControllerHeartbeat":
        return ControllerHeartbeat(c8, PROTOCOL_VERSION, 7, 1, 0, 0)
    return DriveControl(c12, 1, 7, 5)


def corruption_trials(n: int, *, seed: int = 11, supply_v: float = 24.0, max_counts_per_period: float = 333.8) -> CorruptionTrials:
    """n random multi-bit corruptions spread over the six messages (see the module doc)."""
    rng = random.Random(seed)
    names = [s.name for s in MESSAGE_SPECS]
    passed: dict[str, int] = {nm: 0 for nm in names}
    accepted = applied = 0
    lim_mv = math.floor(supply_v * 1.05 * 1000.0)
    for i in range(n):
        name = names[i % len(names)]
        k = 1000 + rng.randrange(2000)
        rx = E2EReceiver.for_monitor()
        rx.boots.update({"Drive": 5, "Controller": 7})
        before = _genuine(name, k - 1, rng)
        prev_arb, prev = encode(before)
        rx.classify(prev_arb, prev)  # the frame before: the receiver is in mid-stream
        arb, data = encode(_genuine(name, k, rng))
        mask = 0
        while mask == 0:
            mask = rng.getrandbits(64)
        bad = (int.from_bytes(data, "little") ^ mask).to_bytes(8, "little")
        crc_ok = (bad[0] | (bad[1] << 8)) == _crc(arb, bad)
        if not crc_ok:
            continue
        passed[name] += 1
        res = rx.classify(arb, bad)
        if res.message is None:
            continue
        accepted += 1
        m = res.message
        if isinstance(m, EncoderFeedback) and isinstance(before, EncoderFeedback):
            lim = max_counts_per_period * (res.lost + 1)  # the controller's bound over the gap
            if abs(wrap_diff(m.enc_r, before.enc_r, 65536)) > lim or abs(wrap_diff(m.enc_l, before.enc_l, 65536)) > lim:
                continue
        elif isinstance(m, WheelVoltageCmd) and (abs(m.u_r_mv) > lim_mv or abs(m.u_l_mv) > lim_mv):
            continue
        applied += 1
    return CorruptionTrials(
        frames=n, passed_crc=sum(passed.values()), passed_crc_expected=n * P_CRC, accepted_by_e2e=accepted,
        applied_after_plausibility=applied, per_message_passed_crc=passed, seed=seed,
    )


def _crc(arb: int, data: bytes) -> int:
    return e2e_crc16(arb, data)
