"""Residual errors of the protocol-3 E2E check under random corruption, measured on many frames.

`corruption_trials(n)` takes genuine frames of every message in mid-stream (a bus monitor
that knows both sessions has just accepted the frame before, n = k - 1), XORs each with a
random non-zero 64-bit mask (the random_corruption fault), and counts what got through
each layer: the CRC-16 alone (over the frame, the freshness value with the candidate n'
the receiver takes from the corrupted counter bits, and the data ID; a session frame:
with n 0 and either fold a monitor checks), then the receiver (the counter window, the
version, the session rules), then the nodes' plausibility checks (feedback count jump,
command voltage). No nodes, no bus: the receive path only, so 10^5 frames take seconds.
`ddmr faults --crc-trials N` prints it (a benchmark, not a CI test).
"""

from __future__ import annotations

import math
import random
from dataclasses import asdict, dataclass
from typing import Any

from protocol.codec import (
    COUNTER_BITS,
    MESSAGE_SPECS,
    PROTOCOL_VERSION,
    SESSION_CMDS,
    SPEC_BY_CMD,
    ControllerHeartbeat,
    ControllerHostSession,
    ControllerSession,
    ControllerStatus,
    DriveConstants,
    DriveControl,
    DriveDiagnostics,
    DriveIdentity,
    DriveSession,
    DriveStatus,
    EncoderFeedback,
    HostSession,
    ParamRequest,
    ParamResponse,
    RefSample,
    StateEso,
    StateHeading,
    StatePose,
    StateWheels,
    VelocitySetpoint,
    WheelVoltageCmd,
    encode,
    wrap_diff,
)
from protocol.crc16 import e2e_crc_v3
from protocol.e2e import E2EReceiver, default_window

P_CRC = 2.0**-16
S_DRIVE, S_CTRL, S_HOST = 5, 7, 9  # the sessions the monitor knows
SESSIONS = {"Drive": S_DRIVE, "Controller": S_CTRL, "Host": S_HOST}


@dataclass(frozen=True, kw_only=True)
class CorruptionTrials:
    frames: int
    passed_crc: int  # the CRC-16 alone let these through
    passed_crc_expected: float  # 2^-16 per CRC a frame is checked against (a session frame: 2 folds)
    accepted_by_e2e: int  # ... and the counter window took them (newer than the last)
    applied_after_plausibility: int  # ... and the node's plausibility check too
    per_message_passed_crc: dict[str, int]
    # accepted by the receiver, per message (a session frame accepted with a corrupted, greater
    # session is learnt: the safe stop of a controller reboot, and a link that stays refused
    # until the receiver reboots)
    per_message_accepted: dict[str, int]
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
        return DriveStatus(c8, PROTOCOL_VERSION, S_DRIVE, 2, 0, 1)
    if name == "DriveDiagnostics":
        return DriveDiagnostics(c8, 0, 0, 0, 0, 0)
    if name == "ControllerHeartbeat":
        return ControllerHeartbeat(c8, PROTOCOL_VERSION, S_CTRL, 1, 0, 0)
    if name == "DriveSession":
        return DriveSession(c8, PROTOCOL_VERSION, S_DRIVE)
    if name == "ControllerSession":
        return ControllerSession(c8, PROTOCOL_VERSION, S_CTRL)
    if name == "DriveIdentity":
        return DriveIdentity(c8, PROTOCOL_VERSION, 0x0400, 0, 50)
    if name == "DriveConstants":
        return DriveConstants(c8, 65536, 24000)
    if name == "HostSession":
        return HostSession(c8, PROTOCOL_VERSION, S_HOST)
    if name == "ControllerHostSession":
        return ControllerHostSession(c8, PROTOCOL_VERSION, S_CTRL)
    if name == "ParamRequest":
        return ParamRequest(k % 16, 0, k % 50, rng.randint(-(1 << 31), (1 << 31) - 1))
    if name == "ParamResponse":
        return ParamResponse(k % 16, 0, 0, k % 50, rng.randint(-(1 << 31), (1 << 31) - 1))
    if name == "ControllerStatus":
        return ControllerStatus(c8, 1, 0, rng.getrandbits(32))
    if name == "RefSample":
        return RefSample(c8, k % 5, k % 32, rng.randint(-(1 << 31), (1 << 31) - 1))
    if name == "VelocitySetpoint":
        return VelocitySetpoint(c8, rng.randint(-32768, 32767), rng.randint(-32768, 32767))
    if name == "StatePose":
        return StatePose(c8, rng.randint(-(1 << 19), (1 << 19) - 1), rng.randint(-(1 << 19), (1 << 19) - 1))
    if name == "StateHeading":
        return StateHeading(c8, rng.getrandbits(16), k & 0xFFFF, k % 4, k & 1, (k >> 1) & 1)
    if name == "StateWheels":
        return StateWheels(c8, rng.getrandbits(16), rng.getrandbits(16), k & 0xFF)
    if name == "StateEso":
        return StateEso(c8, rng.randint(-32768, 32767), rng.randint(-32768, 32767))
    if name != "DriveControl":
        raise ValueError(f"no genuine {name} frame: add it here")
    return DriveControl(c12, 1, k)


def _pair(cmd: int) -> tuple[int, int]:
    """The sessions of the message's sender and receiver."""
    spec = SPEC_BY_CMD[cmd]
    return SESSIONS[spec.sender], SESSIONS[spec.receiver]


def _fv(cmd: int, sender: str, n: int) -> tuple[int, int, int]:
    """The freshness value a genuine frame of the pair carries (session frames: n 0, folded
    with the peer's session, as after the handshake)."""
    s_tx, s_rx = _pair(cmd)
    return (0, s_tx, s_rx) if cmd in SESSION_CMDS else (n, s_tx, s_rx)


def _crc_passes(arb: int, cmd: int, sender: str, bad: bytes, last_n: int) -> bool:
    """Whether the corrupted frame passes the CRC-16 the monitor checks it with: a data frame
    with the candidate n' its counter bits give (from last_n, the default window), a session
    frame with its session field, n 0 and either fold (the other node's session, or 0)."""
    got = bad[0] | bad[1] << 8
    s_tx, s_rx = _pair(cmd)
    if cmd in SESSION_CMDS:
        s = int.from_bytes(bad[4:8], "little")
        return any(e2e_crc_v3(arb, bad, 0, s, fold) == got for fold in (s_rx, 0))
    mask = (1 << COUNTER_BITS[cmd]) - 1
    counter = (bad[2] | bad[3] << 8) & mask
    delta = (counter - last_n) & mask
    if delta == 0:
        cand = last_n
    elif delta <= default_window(cmd):
        cand = last_n + delta
    else:
        cand = last_n - ((last_n - counter) & mask)
    return cand >= 0 and e2e_crc_v3(arb, bad, cand, s_tx, s_rx) == got


def corruption_trials(n: int, *, seed: int = 11, supply_v: float = 24.0, max_counts_per_period: float = 333.8) -> CorruptionTrials:
    """n random multi-bit corruptions spread over every message (see the module doc)."""
    rng = random.Random(seed)
    specs = list(MESSAGE_SPECS)
    passed: dict[str, int] = {s.name: 0 for s in specs}
    taken: dict[str, int] = {s.name: 0 for s in specs}
    accepted = applied = 0
    expected = 0.0
    lim_mv = math.floor(supply_v * 1.05 * 1000.0)
    for i in range(n):
        spec = specs[i % len(specs)]
        name, cmd = spec.name, int(spec.cmd_id)
        k = 1000 + rng.randrange(2000)
        expected += P_CRC * (2 if cmd in SESSION_CMDS else 1)
        rx = E2EReceiver.for_monitor()
        rx.sessions.update(SESSIONS)  # as after a handshake it saw
        before = _genuine(name, k - 1, rng)
        prev_arb, prev = encode(before, fv=_fv(cmd, spec.sender, k - 1))
        rx.resync_to(prev_arb, k - 1)  # the stream is at n k - 2: the frame before is the next
        rx.classify(prev_arb, prev)  # the frame before: the receiver is in mid-stream
        arb, data = encode(_genuine(name, k, rng), fv=_fv(cmd, spec.sender, k))
        mask = 0
        while mask == 0:
            mask = rng.getrandbits(64)
        bad = (int.from_bytes(data, "little") ^ mask).to_bytes(8, "little")
        if not _crc_passes(arb, cmd, spec.sender, bad, k - 1):
            continue
        passed[name] += 1
        res = rx.classify(arb, bad)
        if res.message is None:
            continue
        accepted += 1
        taken[name] += 1
        m = res.message
        if isinstance(m, EncoderFeedback) and isinstance(before, EncoderFeedback):
            lim = max_counts_per_period * (res.lost + 1)  # the controller's bound over the gap
            if abs(wrap_diff(m.enc_r, before.enc_r, 65536)) > lim or abs(wrap_diff(m.enc_l, before.enc_l, 65536)) > lim:
                continue
        elif isinstance(m, WheelVoltageCmd) and (abs(m.u_r_mv) > lim_mv or abs(m.u_l_mv) > lim_mv):
            continue
        applied += 1
    return CorruptionTrials(
        frames=n, passed_crc=sum(passed.values()), passed_crc_expected=expected, accepted_by_e2e=accepted,
        applied_after_plausibility=applied, per_message_passed_crc=passed, per_message_accepted=taken, seed=seed,
    )
