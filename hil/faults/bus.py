"""`FaultyBus`: a python-can bus wrapper that injects the faults a real CAN bus produces.

It sits between a node and its real bus (virtual or socketcan) and applies, per direction
(`tx`: what the node sends, `rx`: what it receives), a `DirectionFaults` recipe:

- drop a fraction of frames; burst loss (every matching frame for `burst_s` seconds or
  `burst_frames` frames, starting at the n-th matching frame: 100 ms of silence);
- delay + jitter (FIFO order kept: a bus or gateway delays, it does not reorder);
- duplicate; reorder (a frame is held and delivered after the next one: it arrives stale);
- corruption: 1 or 2 flipped data bits (CRC-8 catches every one, docs/PROTOCOL.md), or a
  random multi-bit XOR mask (passes CRC-8 with probability 1/256: measured, not hidden);
  by default the corrupted copy is followed by the good frame (the wire's retransmission),
  so the loop goes on and only the receiver's checks stand between the copy and the plant;
- replay: with `replay_p`, a frame is followed by a copy of an older frame of its ID,
  1 to `replay_age_max` frames old (a recorded frame re-sent: it passes every CRC), ages
  in the `replay_wrap_band` frames below each multiple of 4096 left out, and for the IDs in
  `replay_8bit_ids` the ages that are 129-255 above a multiple of 256 (the window of an
  8-bit counter takes those for newer); with `replay_band_p` an age is drawn from exactly
  those bands instead (12-bit: the 4 below and each multiple of 4096; 8-bit: 129-255
  above each multiple of 256), where protocol 2's freshness had its residual. The history
  outlives node restarts (`mark_reboot`), so a frame recorded before a reboot of either
  node can be replayed after it (`replayed_across_reboot`);
- tx only: send failures (`send()` raises can.CanOperationError with errno ENOBUFS, as
  python-can's socketcan does when the kernel queue is full) and babbling (frames with
  foreign IDs sent at `babble_hz`, random DLC 0-8 and data, some extended);
- tx only: bus-off at the n-th matching frame for `bus_off_s`: what SocketCAN does to a
  node whose controller went bus-off: an error frame with CAN_ERR_BUSOFF is delivered to
  it, every send raises CanOperationError (ENETDOWN), nothing reaches it; then an error
  frame with CAN_ERR_RESTARTED and normal service.

Everything random comes from `random.Random` streams seeded from the session seed, one per
direction and arbitration ID (`stream_seed`): the n-th frame of an ID gets the same fault
decisions for the same seed whatever else went over the bus. One stream per direction, as
this had, interleaved the 10 Hz frames (DriveStatus, DriveDiagnostics, ControllerHeartbeat:
sent on the wall clock even in lockstep) with the inner-rate ones, so a slow host, sending
more of them per step, changed which commands and feedback frames of a lockstep case were
faulted. `decisions` logs, per (direction, ID), what each matching frame got (`Decision`). `counts` says what was injected;
`suspects` holds (id, bytes) of every corrupted copy and every frame delivered stale, so a
receiver-side tracker (hil.faults.tracking) can count any that was ever accepted.
`replay_log` says, for each (id, bytes) a replay or duplicate recipe sent, which of its sends
in send order were copies (replayed or duplicated: True) and which the genuine frame (False),
so a receiver can tell which arrival of identical bytes was the copy: the same bytes can
go out as a replay before the receiver has read the genuine frame (a receiver that lags
its queue), and an 8-bit counter that wraps with unchanged content makes a genuine frame
byte-identical to an older one; a receiver gets the sends of one ID in send order, so the
n-th arrival of those bytes is the n-th send (hil.faults.tracking).

No threads: delayed frames are released from inside the node's own `send`/`recv` calls
(`recv` never sleeps past the next release). The wrapper owns the inner bus by default
(`shutdown()` closes it). Acceptance filters go to the inner bus (kernel-side on socketcan).
"""

from __future__ import annotations

import collections
import errno
import heapq
import itertools
import math
import random
import time
from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Any

import can

from common.errors import ConfigError
from protocol.codec import COUNTER_BITS
from protocol.e2e import CAN_ERR_BUSOFF, CAN_ERR_RESTARTED

TX = "tx"
RX = "rx"
FrameKey = tuple[int, bytes]  # (arbitration_id, data bytes)
BABBLE_MAX_PER_CALL = 20  # a node stalled for a while does not emit a thousand frames at once
REORDER_HOLD_MAX_S = 0.01  # a held frame is released after this even if no frame follows


@dataclass(frozen=True, kw_only=True)
class DirectionFaults:
    """What to do to the frames of one direction. Probabilities are per matching frame."""

    only_ids: frozenset[int] | None = None  # apply to these arbitration IDs; None: every frame
    drop_p: float = 0.0
    delay_s: float = 0.0  # every matching frame is delayed by this ...
    jitter_s: float = 0.0  # ... plus a uniform [0, jitter_s] extra
    duplicate_p: float = 0.0
    reorder_p: float = 0.0  # held and delivered after the next matching frame
    corrupt_p: float = 0.0
    # how many distinct data bits one corruption flips, drawn from these; 0: a random
    # non-zero XOR mask over every data byte (multi-bit)
    corrupt_bits: tuple[int, ...] = (1,)
    corrupt_retransmit: bool = True  # the good frame follows its corrupted copy
    burst_at_frame: int | None = None  # burst loss starts at this matching frame (0-based)
    burst_s: float = 0.0  # and lasts this long (wall clock) ...
    burst_frames: int = 0  # ... or this many matching frames (whichever is set; both: either)
    send_fail_p: float = 0.0  # tx only: send() raises CanOperationError(ENOBUFS)
    babble_hz: float = 0.0  # tx only: foreign-ID frames per second sent alongside
    replay_p: float = 0.0  # an older frame of the same ID re-sent after this one
    replay_age_max: int = 1000  # ... 1 to this many frames of that ID old (uniform)
    # ages within this many frames below a multiple of 4096 are not drawn: the residual
    # band of the 12-bit counters' freshness time bound (docs/PROTOCOL.md), 0: any age
    replay_wrap_band: int = 0
    # IDs with an 8-bit E2E counter and the plain window (protocol 2's 10 Hz frames): ages
    # whose residue mod 256 is 129-255 are not drawn for them (they look 1-127 ahead)
    replay_8bit_ids: frozenset[int] | None = None
    # probability that a replay's age is drawn from protocol 2's residual bands (see the
    # module docstring) when the history reaches one
    replay_band_p: float = 0.0
    bus_off_at_frame: int | None = None  # tx only: the node goes bus-off at this matching frame
    bus_off_s: float = 0.0  # ... for this long (wall clock)

    def validate(self, prefix: str = "faults") -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            name = f"{prefix}.{f.name}"
            if f.name in ("only_ids", "replay_8bit_ids"):
                if v is not None and not all(isinstance(i, int) and 0 <= i < (1 << 29) for i in v):
                    raise ConfigError(name, v, "None or a set of arbitration IDs in [0, 2^29)")
            elif f.name.endswith("_p"):
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and 0.0 <= v <= 1.0):
                    raise ConfigError(name, v, "a probability in [0, 1]")
            elif f.name == "replay_wrap_band":
                if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= 64:
                    raise ConfigError(name, v, "an integer in [0, 64]")
            elif f.name == "replay_age_max":
                if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= 100_000:
                    raise ConfigError(name, v, "an integer in [1, 100000]")
            elif f.name in ("delay_s", "jitter_s", "burst_s", "bus_off_s"):
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and 0.0 <= v <= 60.0):
                    raise ConfigError(name, v, "a number of seconds in [0, 60]")
            elif f.name == "babble_hz":
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and 0.0 <= v <= 100_000.0):
                    raise ConfigError(name, v, "a rate in [0, 100000] Hz")
            elif f.name == "corrupt_bits":
                if not isinstance(v, tuple) or not v or any(isinstance(b, bool) or b not in (0, 1, 2, 3) for b in v):
                    raise ConfigError(name, v, "a non-empty tuple of 0 (random mask), 1, 2 or 3")
            elif f.name in ("burst_at_frame", "burst_frames", "bus_off_at_frame"):
                if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < 0):
                    raise ConfigError(name, v, "a non-negative integer" + (" or None" if f.name != "burst_frames" else ""))

    @property
    def has_burst(self) -> bool:
        return self.burst_at_frame is not None and (self.burst_s > 0.0 or self.burst_frames > 0)


# protocol 2's freshness residual (docs/PROTOCOL.md of version 2): a 12-bit stream's replay
# 4092-4095 frames old (mod 4096) fell inside the time bound's slack, and exact multiples of
# 4096 were told only by the counter (a repeat); an 8-bit stream's 129-255 old (mod 256)
# looked newer to the plain window
BAND_12BIT = 4


def in_former_band(bits: int, age: int) -> bool:
    """Whether a replay `age` frames old lies in protocol 2's residual band for a stream with
    `bits`-bit counters."""
    if bits >= 12:
        r = age % 4096
        return r == 0 or r >= 4096 - BAND_12BIT
    return age % 256 > 128


def former_bands(bits: int, history: int) -> list[int]:
    """Every age 1..history in protocol 2's residual band (empty when the history is shorter)."""
    if bits >= 12:
        return [a for m in range(4096, history + 1, 4096) for a in range(m - BAND_12BIT, m + 1)]
    return [a for a in range(129, history + 1) if in_former_band(bits, a)]


@dataclass(slots=True)
class FaultCounts:
    """What one direction of a FaultyBus did. `frames` counts matching frames offered."""

    frames: int = 0  # frames the recipe applied to (only_ids)
    delivered: int = 0  # frames handed on (copies and late frames included)
    dropped: int = 0
    burst_dropped: int = 0
    delayed: int = 0
    duplicated: int = 0
    reordered: int = 0
    corrupted: int = 0  # corrupted copies delivered
    send_failures: int = 0
    babbled: int = 0
    severed: int = 0  # frames swallowed while the node was cut off (sever())
    replayed: int = 0  # old frames re-sent
    replay_age_max_seen: int = 0
    replayed_wrapped: int = 0  # ... 2048 or more frames old (a 12-bit counter wraps into its window)
    replayed_8bit: int = 0  # ... of replay_8bit_ids
    replay_8bit_age_max_seen: int = 0
    replayed_former_band: int = 0  # ... with an age in protocol 2's residual bands
    replayed_across_reboot: int = 0  # ... recorded before the latest reboot of either node
    bus_off_dropped: int = 0  # frames lost (either way) while bus-off
    bus_off_send_errors: int = 0
    error_frames: int = 0  # error frames delivered to the node (bus-off, restarted)
    bus_off_start_s: float | None = None
    bus_off_end_s: float | None = None
    burst_start_s: float | None = None
    burst_end_s: float | None = None

    def as_dict(self) -> dict[str, Any]:
        return {f: getattr(self, f) for f in self.__slots__}


@dataclass(frozen=True, slots=True)
class Decision:
    """What the fault pipeline did to one matching frame (FaultyBus.decisions). `send_failed`
    ends the record (nothing else was drawn); `burst` means dropped by a burst (no draw)."""

    send_failed: bool = False
    burst: bool = False
    dropped: bool = False
    corrupt_mask: int = 0  # XOR mask of the corrupted copy over the data bytes (little-endian); 0: none
    duplicated: bool = False
    replay_age: int = 0  # frames of its ID the replayed copy is old; 0: none
    delay_s: float = 0.0  # delay + jitter drawn
    reordered: bool = False


def stream_seed(seed: int | str, direction: str, arbitration_id: int, is_extended_id: bool) -> str:
    """The seed of one direction's random stream for one arbitration ID."""
    return f"{seed}-{direction}-{'x' if is_extended_id else 's'}{arbitration_id:x}"


class _Direction:
    """Per-direction state: the recipe, its RNG streams (one per ID), its counters, a held
    (reordered) frame."""

    __slots__ = ("burst_left", "burst_until_s", "counts", "faults", "held", "held_deadline_s",
                 "history", "last_release_s", "name", "rngs", "seed", "seen")

    def __init__(self, faults: DirectionFaults | None, seed: int | str, name: str) -> None:
        self.faults = faults or DirectionFaults()
        self.seed = seed
        self.name = name
        self.rngs: dict[tuple[bool, int], random.Random] = {}
        self.counts = FaultCounts()
        self.seen = 0
        self.burst_until_s: float | None = None
        self.burst_left = 0
        self.held: can.Message | None = None
        self.held_deadline_s = 0.0
        self.last_release_s = 0.0
        # replay sources per ID: (reboot epoch when sent, frame)
        self.history: dict[int, collections.deque[tuple[int, can.Message]]] = {}

    def rng(self, msg: can.Message) -> random.Random:
        """The random stream of `msg`'s arbitration ID in this direction."""
        key = (bool(msg.is_extended_id), msg.arbitration_id)
        r = self.rngs.get(key)
        if r is None:
            r = self.rngs[key] = random.Random(stream_seed(self.seed, self.name, key[1], key[0]))
        return r


def _copy(msg: can.Message, data: bytes | bytearray | None = None) -> can.Message:
    return can.Message(
        timestamp=msg.timestamp, arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id,
        is_remote_frame=msg.is_remote_frame, is_error_frame=msg.is_error_frame, is_fd=msg.is_fd,
        dlc=msg.dlc if data is None else len(data), data=bytes(msg.data) if data is None else bytes(data),
        channel=msg.channel, check=False,
    )


def key_of(msg: can.Message) -> FrameKey:
    return (msg.arbitration_id, bytes(msg.data[: msg.dlc]) if msg.data is not None else b"")


def corrupt_data(data: bytes, rng: random.Random, bits: int) -> bytes:
    """`data` with `bits` (1 to 3) distinct bits flipped, or (bits = 0) XORed with a
    random non-zero mask over all its bytes. Empty data comes back unchanged."""
    n = len(data) * 8
    if n == 0:
        return data
    v = int.from_bytes(data, "little")
    if bits == 0:
        mask = 0
        while mask == 0:
            mask = rng.getrandbits(n)
    else:
        mask = 0
        for pos in rng.sample(range(n), min(bits, n)):
            mask |= 1 << pos
    return (v ^ mask).to_bytes(len(data), "little")


def _babble_frame(rng: random.Random, own_node_ids: frozenset[int]) -> can.Message:
    """A frame no ddmr receiver of `own_node_ids` accepts: another node's standard ID or
    an extended ID, random DLC 0-8 and data, now and then a remote frame."""
    if rng.random() < 0.2:
        arb, ext = rng.getrandbits(29), True
    else:
        while True:
            arb = rng.getrandbits(11)
            if (arb >> 5) not in own_node_ids:
                break
        ext = False
    dlc = rng.randrange(9)
    remote = rng.random() < 0.05
    data = b"" if remote else rng.randbytes(dlc)
    return can.Message(arbitration_id=arb, is_extended_id=ext, is_remote_frame=remote, dlc=dlc, data=data, check=False)


class FaultyBus(can.BusABC):
    """Wrap `inner`; inject `tx` faults into what the node sends, `rx` into what it receives."""

    def __init__(
        self,
        inner: can.BusABC,
        *,
        tx: DirectionFaults | None = None,
        rx: DirectionFaults | None = None,
        seed: int | str = 0,
        own_node_ids: frozenset[int] = frozenset({1}),
        owns_inner: bool = True,
        trace_ids: frozenset[int] = frozenset(),
        clock: Callable[[], float] = time.perf_counter,
    ) -> None:
        for name, f in ((TX, tx), (RX, rx)):
            if f is not None:
                f.validate(f"faults.{name}")
        if rx is not None and (rx.send_fail_p or rx.babble_hz):
            raise ConfigError("faults.rx", "send_fail_p/babble_hz", "tx-only faults set on the tx side")
        self.inner = inner
        self.owns_inner = owns_inner
        self.clock = clock
        self.own_node_ids = own_node_ids
        self._dir = {TX: _Direction(tx, seed, TX), RX: _Direction(rx, seed, RX)}
        self._babble_rng = random.Random(f"{seed}-babble")
        self._babble_t0: float | None = None
        self._seq = itertools.count()
        self._txq: list[tuple[float, int, can.Message]] = []
        self._rxq: list[tuple[float, int, can.Message]] = []
        self.suspects: set[FrameKey] = set()  # corrupted copies, frames delivered stale
        self.replay_log: dict[FrameKey, list[bool]] = {}  # per bytes: replayed copy? per send
        # per (direction, arbitration ID): what each matching frame got, in its stream's order
        self.decisions: dict[tuple[str, int], list[Decision]] = {}
        self.severed = False
        self.epoch = 0  # node reboots seen (mark_reboot): the replay history's reboot stamp
        self.bus_off_until_s: float | None = None
        # (t, direction, arbitration_id, data) of delivered frames with these IDs
        self.trace_ids = trace_ids
        self.trace: list[tuple[float, str, int, bytes]] = []
        self.channel_info = f"faulty({getattr(inner, 'channel_info', '?')})"
        super().__init__(channel=self.channel_info, can_filters=None)

    # --- configuration -------------------------------------------------------------

    @property
    def tx_counts(self) -> FaultCounts:
        return self._dir[TX].counts

    @property
    def rx_counts(self) -> FaultCounts:
        return self._dir[RX].counts

    def set_faults(self, *, tx: DirectionFaults | None = None, rx: DirectionFaults | None = None) -> None:
        """Swap a direction's recipe mid-run (counters and RNG carry on)."""
        for name, f in ((TX, tx), (RX, rx)):
            if f is not None:
                f.validate(f"faults.{name}")
                d = self._dir[name]
                d.faults, d.seen, d.burst_until_s, d.burst_left = f, 0, None, 0

    def sever(self) -> None:
        """Cut the node off the bus (a kill, a pulled connector): nothing it sends reaches
        the bus, nothing reaches it; queued frames are lost."""
        self.severed = True
        self._txq.clear()
        self._rxq.clear()
        for d in self._dir.values():
            d.held = None

    def heal(self) -> None:
        self.severed = False

    def mark_reboot(self) -> None:
        """A node on the bus (this one or its peer) rebooted: frames recorded so far are from
        before it (`replayed_across_reboot` counts their replays)."""
        self.epoch += 1

    def _apply_filters(self, filters: Any) -> None:
        self.inner.set_filters(filters)  # kernel-side on socketcan

    # --- the fault pipeline --------------------------------------------------------

    def _matches(self, d: _Direction, msg: can.Message) -> bool:
        ids = d.faults.only_ids
        return ids is None or msg.arbitration_id in ids

    def _pipeline(self, name: str, msg: can.Message, now: float) -> list[tuple[float, can.Message]]:
        """The deliveries (release time, frame) one offered frame turns into."""
        d = self._dir[name]
        out: list[tuple[float, can.Message]] = []
        if d.held is not None and now >= d.held_deadline_s:
            out.append((now, self._release_held(d, stale=False)))
        if not self._matches(d, msg):
            out.append((now, msg))
            return out
        f, c, rng = d.faults, d.counts, d.rng(msg)
        c.frames += 1
        index = d.seen
        d.seen += 1
        if f.has_burst and f.burst_at_frame is not None and index == f.burst_at_frame:
            d.burst_until_s = now + f.burst_s if f.burst_s > 0.0 else None
            d.burst_left = f.burst_frames if f.burst_frames > 0 else -1
            c.burst_start_s = now
        if f.has_burst and c.burst_start_s is not None and c.burst_end_s is None:
            by_time = d.burst_until_s is not None and now < d.burst_until_s
            by_count = d.burst_left > 0
            if by_time or by_count:
                d.burst_left -= 1
                c.burst_dropped += 1
                self._decided(name, msg, Decision(burst=True))
                return out
            c.burst_end_s = now
        if f.drop_p and rng.random() < f.drop_p:
            c.dropped += 1
            self._decided(name, msg, Decision(dropped=True))
            return out
        copies = [msg]
        mask = 0
        if f.corrupt_p and rng.random() < f.corrupt_p and msg.data is not None and msg.dlc > 0:
            bits = f.corrupt_bits[0] if len(f.corrupt_bits) == 1 else rng.choice(f.corrupt_bits)
            good = bytes(msg.data[: msg.dlc])
            bad = _copy(msg, corrupt_data(good, rng, bits))
            mask = int.from_bytes(good, "little") ^ int.from_bytes(bytes(bad.data), "little")
            c.corrupted += 1
            self.suspects.add(key_of(bad))
            copies = [bad, msg] if f.corrupt_retransmit else [bad]
        duplicated = bool(f.duplicate_p) and rng.random() < f.duplicate_p
        if duplicated:
            c.duplicated += 1
            copies.append(_copy(copies[-1]))
        age = 0
        if f.replay_p:
            hist = d.history.setdefault(msg.arbitration_id, collections.deque(maxlen=f.replay_age_max))
            if hist and rng.random() < f.replay_p:
                short = f.replay_8bit_ids is not None and msg.arbitration_id in f.replay_8bit_ids
                bits = COUNTER_BITS.get(msg.arbitration_id & 0x1F, 12)
                band = former_bands(bits, len(hist)) if f.replay_band_p else []
                if f.replay_band_p and band and rng.random() < f.replay_band_p:
                    age = band[rng.randrange(len(band))]
                else:
                    age = rng.randint(1, len(hist))
                    while (f.replay_wrap_band and age % 4096 >= 4096 - f.replay_wrap_band) or (
                        short and age % 256 > 128
                    ):
                        age = rng.randint(1, len(hist))
                epoch, src = hist[-age]
                old = _copy(src)
                c.replayed += 1
                c.replayed_former_band += in_former_band(bits, age)
                c.replayed_across_reboot += epoch < self.epoch
                c.replay_age_max_seen = max(c.replay_age_max_seen, age)
                c.replayed_wrapped += age >= 2048
                if short:
                    c.replayed_8bit += 1
                    c.replay_8bit_age_max_seen = max(c.replay_8bit_age_max_seen, age)
                copies.append(old)
            hist.append((self.epoch, _copy(msg)))
        if f.replay_p or f.duplicate_p:
            # in send order: these copies leave now, in this order (no delay in these recipes);
            # a duplicate is logged like a replay, so that a receiver can tell which arrival of
            # the two identical frames was the copy (and the matrix count every copy exactly)
            for m in copies:
                self.replay_log.setdefault(key_of(m), []).append(m is not msg)
        release = now
        delay_s = 0.0
        if f.delay_s or f.jitter_s:
            c.delayed += 1
            delay_s = f.delay_s + f.jitter_s * rng.random()
            release = max(now + delay_s, d.last_release_s)
        d.last_release_s = release
        # drawn whether or not a frame is held, so that this ID's stream does not depend on
        # what the other IDs left held
        reorder = bool(f.reorder_p) and rng.random() < f.reorder_p
        if d.held is not None:
            # a newer frame went ahead of the held one, which now follows it: stale
            copies.append(self._release_held(d, stale=d.held.arbitration_id == msg.arbitration_id))
            reorder = False
        elif reorder:
            c.reordered += 1
            d.held = copies.pop()  # the good frame waits for the next one
            d.held_deadline_s = now + REORDER_HOLD_MAX_S
        self._decided(name, msg, Decision(corrupt_mask=mask, duplicated=duplicated, replay_age=age,
                                          delay_s=delay_s, reordered=reorder))
        out.extend((release, m) for m in copies)
        return out

    def _decided(self, name: str, msg: can.Message, decision: Decision) -> None:
        self.decisions.setdefault((name, msg.arbitration_id), []).append(decision)

    def _release_held(self, d: _Direction, *, stale: bool) -> can.Message:
        """The held frame; `stale`: a newer frame of its ID went ahead (a suspect)."""
        m = d.held
        assert m is not None
        d.held = None
        if stale:
            self.suspects.add(key_of(m))
        return m

    # --- service (delayed frames, babble, held frames) ------------------------------

    def _error_frame(self, err_class: int, now: float) -> None:
        """Deliver a SocketCAN error frame (CAN_ERR_FLAG set) to the node."""
        m = can.Message(arbitration_id=err_class, is_error_frame=True, is_extended_id=False, dlc=8, data=bytes(8),
                        timestamp=now, check=False)
        self._dir[TX].counts.error_frames += 1
        heapq.heappush(self._rxq, (now, next(self._seq), m))

    def _service(self, now: float) -> None:
        if self.severed:
            return
        if self.bus_off_until_s is not None and now >= self.bus_off_until_s:
            self.bus_off_until_s = None
            c = self._dir[TX].counts
            c.bus_off_end_s = now
            # whatever reached the wire while this node was off it, it never heard
            while self.inner.recv(timeout=0.0) is not None:
                c.bus_off_dropped += 1
            self._error_frame(CAN_ERR_RESTARTED, now)
        for name in (TX, RX):
            d = self._dir[name]
            if d.held is not None and now >= d.held_deadline_s:
                q = self._txq if name == TX else self._rxq
                heapq.heappush(q, (now, next(self._seq), self._release_held(d, stale=False)))
        while self._txq and self._txq[0][0] <= now:
            self._inner_send(heapq.heappop(self._txq)[2], now)
        hz = self._dir[TX].faults.babble_hz
        if hz > 0.0:
            if self._babble_t0 is None:
                self._babble_t0 = now
            c = self._dir[TX].counts
            due = int((now - self._babble_t0) * hz) - c.babbled
            for _ in range(min(due, BABBLE_MAX_PER_CALL)):
                frame = _babble_frame(self._babble_rng, self.own_node_ids)
                try:
                    self.inner.send(frame)
                except can.CanError:
                    pass  # a babbler does not care
                c.babbled += 1

    def _next_event_s(self) -> float | None:
        ts = [q[0][0] for q in (self._txq, self._rxq) if q]
        ts += [d.held_deadline_s for d in self._dir.values() if d.held is not None]
        hz = self._dir[TX].faults.babble_hz
        if hz > 0.0 and self._babble_t0 is not None:
            ts.append(self._babble_t0 + (self._dir[TX].counts.babbled + 1) / hz)
        return min(ts) if ts else None

    def _inner_send(self, msg: can.Message, now: float) -> None:
        self._dir[TX].counts.delivered += 1
        if msg.arbitration_id in self.trace_ids:
            self.trace.append((now, TX, msg.arbitration_id, bytes(msg.data)))
        try:
            self.inner.send(msg)
        except can.CanError:
            pass  # a frame released late has no sender left to tell; counted as delivered

    # --- BusABC --------------------------------------------------------------------

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        now = self.clock()
        self._service(now)
        d = self._dir[TX]
        if self.severed:
            d.counts.severed += 1
            return
        f = d.faults
        if (f.bus_off_at_frame is not None and self.bus_off_until_s is None and d.counts.bus_off_start_s is None
                and self._matches(d, msg) and d.seen >= f.bus_off_at_frame):
            self.bus_off_until_s = now + f.bus_off_s
            d.counts.bus_off_start_s = now
            self._txq.clear()
            self._rxq.clear()
            self._error_frame(CAN_ERR_BUSOFF, now)
        if self.bus_off_until_s is not None:
            d.counts.bus_off_send_errors += 1
            raise can.CanOperationError(
                f"Failed to transmit: [Errno {errno.ENETDOWN}] Network is down (injected bus-off)",
                error_code=errno.ENETDOWN,
            )
        if f.send_fail_p and self._matches(d, msg) and d.rng(msg).random() < f.send_fail_p:
            d.counts.send_failures += 1
            self._decided(TX, msg, Decision(send_failed=True))
            raise can.CanOperationError(
                f"Failed to transmit: [Errno {errno.ENOBUFS}] No buffer space available (injected)",
                error_code=errno.ENOBUFS,
            )
        for release, m in self._pipeline(TX, msg, now):
            if release <= now and not self._txq:
                self._inner_send(m, now)
            else:
                heapq.heappush(self._txq, (release, next(self._seq), m))

    def _on_rx(self, msg: can.Message, now: float) -> None:
        d = self._dir[RX]
        if self.severed:
            d.counts.severed += 1
            return
        if self.bus_off_until_s is not None:  # off the bus: it hears nothing
            self._dir[TX].counts.bus_off_dropped += 1
            return
        for release, m in self._pipeline(RX, msg, now):
            heapq.heappush(self._rxq, (release, next(self._seq), m))

    def _pop_rx(self, now: float) -> can.Message:
        m = heapq.heappop(self._rxq)[2]
        self._dir[RX].counts.delivered += 1
        if m.arbitration_id in self.trace_ids:
            self.trace.append((now, RX, m.arbitration_id, bytes(m.data)))
        return m

    def recv(self, timeout: float | None = None) -> can.Message | None:
        clock = self.clock
        end = None if timeout is None else clock() + timeout
        while True:
            now = clock()
            self._service(now)
            if self._rxq and self._rxq[0][0] <= now:
                return self._pop_rx(now)
            remaining = None if end is None else end - now
            nxt = self._next_event_s()
            waits = [w for w in (remaining, None if nxt is None else nxt - now) if w is not None]
            wait = max(0.0, min(waits)) if waits else None
            msg = self.inner.recv(timeout=wait)
            if msg is not None:
                self._on_rx(msg, clock())
                continue
            if remaining is not None and remaining <= 0.0:
                return None

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self.recv(timeout), True  # not reached: recv is overridden

    def shutdown(self) -> None:
        if self._is_shutdown:
            return
        super().shutdown()
        if self.owns_inner:
            self.inner.shutdown()

    def counts(self) -> dict[str, dict[str, Any]]:
        return {TX: self.tx_counts.as_dict(), RX: self.rx_counts.as_dict()}
