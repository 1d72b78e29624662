"""The freshness bound of protocol 3, computed exactly (`ddmr protocol freshness-bound`).

A receiver checks a data frame's CRC with the candidate n' its counter gives; a recorded
frame was sealed with its own n (and, if a node rebooted since, other sessions). The CRC
is affine in its data, so the recorded frame passes iff the CRC's linear part maps the
difference of the freshness values to 0 (same session) or the session difference's image
equals the n difference's (across a reboot): whatever the payload and the data ID.

Same session: n ^ n' has its wire bits (12 or 8) equal, so the difference lies in bits
bits..31. The passing differences are the kernel of the linear map GF(2)^(32 - bits) ->
GF(2)^16, found by Gaussian elimination: exact over all 2^(32 - bits) - 1 differences (the
test enumerates the 12-bit case's 2^20 as well). A pattern u (in wrap units) is hit by a
replay m wraps old only if m = (x ^ u) - x for some x; the smallest positive such m is
2^(h+1) - u (h the top bit of u: x has that bit 0 and every other bit of u set), so every
replay younger than min over the kernel of that many wraps is rejected with certainty.

Across one reboot with the session + 1 (a board's NVM counter): S ^ (S + 1) = 2^j - 1
(j = 1..32, the carry length). The replay passes iff L_n(n ^ n') = L_S(2^j - 1), an affine
coset of the kernel; its smallest element (the kernel in reduced echelon form) is the
smallest n ^ n' that can collide, so no frame is accepted while both counts are below the
largest power of two not above it.

Outside those bounds (older replays; sessions further apart, as wall-clock sessions are)
a replay in the window passes with probability 2^-16 per frame (|kernel| / 2^(32 - bits)).
"""

from __future__ import annotations

import random
from dataclasses import asdict, dataclass, field
from typing import Any

from common.errors import ConfigError
from protocol.codec import (
    COUNTER_BITS,
    CmdId,
    WheelVoltageCmd,
    encode,
)
from protocol.crc16 import e2e_crc_v3
from protocol.params import ProtocolParams

CRC_BITS = 16
FV_BITS = 32  # n and each session are 32 bits
_ZERO = bytes(8)
_DID = 0x02C  # any: the linear part does not depend on the data ID


def _lin(n: int = 0, s_sender: int = 0, s_receiver: int = 0) -> int:
    """The CRC's linear part applied to a freshness-value difference."""
    return e2e_crc_v3(_DID, _ZERO, n, s_sender, s_receiver) ^ e2e_crc_v3(_DID, _ZERO, 0, 0, 0)


def _eliminate(columns: list[int]) -> tuple[dict[int, tuple[int, int]], list[int]]:
    """Gaussian elimination over GF(2) of the columns: (pivot bit of the image -> (image,
    combination of columns)), and the combinations whose image is 0 (the kernel)."""
    pivots: dict[int, tuple[int, int]] = {}
    kernel: list[int] = []
    for i, col in enumerate(columns):
        img, comb = col, 1 << i
        for bit in sorted(pivots, reverse=True):
            if img >> bit & 1:
                img ^= pivots[bit][0]
                comb ^= pivots[bit][1]
        if img:
            pivots[img.bit_length() - 1] = (img, comb)
        else:
            kernel.append(comb)
    return pivots, kernel


def _kernel_basis(columns: list[int]) -> list[int]:
    """A basis of {x : XOR of columns[i] over the bits i of x == 0}, reduced so that each
    vector's top bit is set in no other (reduced echelon form by top bit)."""
    return _reduce(_eliminate(columns)[1])


def _reduce(basis: list[int]) -> list[int]:
    out: list[int] = []
    for v in sorted(basis, reverse=True):
        for w in out:
            if v >> (w.bit_length() - 1) & 1:
                v ^= w
        if v:
            out = [w ^ v if w >> (v.bit_length() - 1) & 1 else w for w in out]
            out.append(v)
            out.sort(reverse=True)
    return out


def _span(basis: list[int]) -> list[int]:
    vals = [0]
    for v in basis:
        vals += [x ^ v for x in vals]
    return vals[1:]


def _solve(columns: list[int], target: int) -> int | None:
    """Some x with XOR of columns over the bits of x == target, or None."""
    pivots = _eliminate(columns)[0]
    x = 0
    for bit in sorted(pivots, reverse=True):
        if target >> bit & 1:
            target ^= pivots[bit][0]
            x ^= pivots[bit][1]
    return None if target else x


def _min_in_coset(p: int, basis: list[int]) -> int:
    """The smallest p ^ k over the span k of a reduced basis (greedy from the top bit)."""
    for v in basis:
        if p >> (v.bit_length() - 1) & 1:
            p ^= v
    return p


@dataclass(frozen=True, kw_only=True)
class InSessionBound:
    """Replays of the same session pair on a stream with `counter_bits` wire bits."""

    counter_bits: int
    differences: int  # 2^(32 - bits) - 1 possible n ^ n' (in whole wraps)
    passing: int  # of them the CRC does not see (the kernel)
    min_wraps: int  # the smallest replay age, in counter wraps, that any of them can hit
    certain_below_frames: int  # min_wraps x 2^bits: every younger replay is rejected
    rate_hz: float  # the stream's rate the time figure is for
    certain_below_s: float
    residual_per_frame: float  # passing / 2^(32 - bits): older in-window replays


@dataclass(frozen=True, kw_only=True)
class CrossRebootBound:
    """A frame recorded before a reboot with the session + 1, replayed after it."""

    counter_bits: int
    rebooted: str  # "sender", "receiver" or "both" (each + 1)
    min_xor: int  # smallest n ^ n' that can pass
    certain_below_frames: int  # largest power of two <= min_xor: both counts below it
    rate_hz: float
    certain_below_s: float


@dataclass(frozen=True, kw_only=True)
class ReplayMeasurement:
    """In-window replays actually tried against an E2EReceiver (`--measure-frames`)."""

    frames: int
    seed: int
    min_age: int
    max_age: int
    in_window_replays: int  # replays whose counter landed in the window (only the CRC tells)
    accepted: int


@dataclass(frozen=True, kw_only=True)
class FreshnessBound:
    in_session: tuple[InSessionBound, ...]
    cross_reboot: tuple[CrossRebootBound, ...]
    measurement: ReplayMeasurement | None = None
    command: str = "ddmr protocol freshness-bound"
    notes: tuple[str, ...] = field(default=())

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def duration_text(seconds: float) -> str:
    """A duration as the proof prints it: 65.5 s, 17.5 min, 23.5 h."""
    if seconds < 120.0:
        return f"{seconds:.1f} s"
    if seconds < 7200.0:
        return f"{seconds / 60.0:.1f} min"
    return f"{seconds / 3600.0:.1f} h"


def _rate_for_bits(bits: int, p: ProtocolParams) -> float:
    # the 12-bit streams (WheelVoltageCmd, EncoderFeedback) run at the inner rate, the 8-bit
    # ones (DriveStatus, DriveDiagnostics, ControllerHeartbeat) at the status rate
    return float(p.inner_hz if bits == 12 else p.status_hz)


def in_session_bound(counter_bits: int, *, rate_hz: float) -> InSessionBound:
    if counter_bits not in (8, 12):
        raise ConfigError("counter_bits", counter_bits, "8 or 12")
    k = FV_BITS - counter_bits
    cols = [_lin(n=1 << (counter_bits + i)) for i in range(k)]
    kernel = _span(_kernel_basis(cols))
    min_wraps = min((1 << u.bit_length()) - u for u in kernel)
    frames = min_wraps << counter_bits
    return InSessionBound(
        counter_bits=counter_bits, differences=(1 << k) - 1, passing=len(kernel), min_wraps=min_wraps,
        certain_below_frames=frames, rate_hz=rate_hz, certain_below_s=frames / rate_hz,
        residual_per_frame=len(kernel) / (1 << k),
    )


def cross_reboot_bound(counter_bits: int, rebooted: str, *, rate_hz: float) -> CrossRebootBound:
    if counter_bits not in (8, 12):
        raise ConfigError("counter_bits", counter_bits, "8 or 12")
    if rebooted not in ("sender", "receiver", "both"):
        raise ConfigError("rebooted", rebooted, "'sender', 'receiver' or 'both'")
    k = FV_BITS - counter_bits
    cols = [_lin(n=1 << (counter_bits + i)) for i in range(k)]
    basis = _kernel_basis(cols)
    carries = [(1 << j) - 1 for j in range(1, FV_BITS + 1)]  # S ^ (S + 1)
    if rebooted == "sender":
        targets = [_lin(s_sender=c) for c in carries]
    elif rebooted == "receiver":
        targets = [_lin(s_receiver=c) for c in carries]
    else:
        targets = [_lin(s_sender=a, s_receiver=b) for a in carries for b in carries]
    best: int | None = None
    for t in targets:
        x = _solve(cols, t)
        if x is None:
            continue
        m = _min_in_coset(x, basis) << counter_bits
        best = m if best is None else min(best, m)
    min_xor = best if best is not None else 1 << FV_BITS
    certain = 1 << (min_xor.bit_length() - 1)
    return CrossRebootBound(counter_bits=counter_bits, rebooted=rebooted, min_xor=min_xor,
                            certain_below_frames=certain, rate_hz=rate_hz, certain_below_s=certain / rate_hz)


def measure_replays(frames: int, *, seed: int = 1, min_age: int = 2049, max_age: int = 20000) -> ReplayMeasurement:
    """`frames` genuine WheelVoltageCmd frames through a drive's E2EReceiver, after each one
    frame of a random age in [min_age, max_age] replayed; counted when its counter lands
    in the window (where only the CRC over n can refuse it)."""
    from protocol.e2e import ACCEPTED_STATUSES, E2EReceiver

    if isinstance(frames, bool) or not isinstance(frames, int) or not 0 <= frames <= 10_000_000:
        raise ConfigError("--measure-frames", frames, "an integer in [0, 10000000]")
    rng = random.Random(seed)
    d = E2EReceiver.for_drive(session=5)
    c = E2EReceiver.for_controller(session=6)
    queue = [(d, c, d.session_message(0))]  # the handshake, as the nodes run it
    while queue:
        src, dst, (msg, fv) = queue.pop(0)
        if dst.classify(*encode(msg, fv=fv)).reply:
            queue.append((dst, src, dst.session_message(0, reply=True)))
    cmd = CmdId.WHEEL_VOLTAGE_CMD
    mask, half = (1 << COUNTER_BITS[cmd]) - 1, (1 << (COUNTER_BITS[cmd] - 1)) - 1
    log: list[bytes] = []
    tried = accepted = 0
    for i in range(frames):
        n = c.take_n(cmd)
        assert n is not None
        arb, f = encode(WheelVoltageCmd(n & mask, True, 0, rng.randint(-24000, 24000), rng.randint(-24000, 24000)),
                        fv=c.fv(n))
        if d.classify(arb, f).status not in ACCEPTED_STATUSES:
            raise AssertionError(f"genuine frame {i} refused")
        log.append(f)
        if i >= min_age:
            old = log[i - rng.randint(min_age, min(i, max_age))]
            delta = ((old[2] | old[3] << 8) - (f[2] | f[3] << 8)) & mask
            if 1 <= delta <= half:
                tried += 1
                if d.classify(arb, old).status in ACCEPTED_STATUSES:
                    accepted += 1
                    d.reject_implausible(arb)  # back to the genuine stream's state
    return ReplayMeasurement(frames=frames, seed=seed, min_age=min_age, max_age=max_age, in_window_replays=tried,
                             accepted=accepted)


def freshness_bound(*, params: ProtocolParams | None = None, measure_frames: int = 0, seed: int = 1) -> FreshnessBound:
    """Every figure the freshness proof in docs/PROTOCOL.md states."""
    p = params or ProtocolParams()
    in_session = tuple(in_session_bound(b, rate_hz=_rate_for_bits(b, p)) for b in (12, 8))
    cross = tuple(cross_reboot_bound(b, who, rate_hz=_rate_for_bits(b, p))
                  for b in (12, 8) for who in ("sender", "receiver", "both"))
    return FreshnessBound(
        in_session=in_session, cross_reboot=cross,
        measurement=measure_replays(measure_frames, seed=seed) if measure_frames else None,
        notes=(
            "in_session: every same-session replay younger than certain_below_frames is rejected by the CRC "
            "over n with certainty; older in-window ones pass with probability residual_per_frame",
            "cross_reboot: sessions + 1 (a board's NVM counter); no frame recorded before the reboot passes "
            "while both counts are below certain_below_frames; sessions further apart (wall-clock sessions) "
            "have the 2^-16 CRC residual",
        ),
    )
