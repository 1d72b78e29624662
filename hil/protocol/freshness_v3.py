"""PROTOTYPE of protocol v3 freshness (issue 21 section 2): reference semantics, NOT wired
into the codec, the nodes or the C. The nodes still speak protocol 2 (docs/PROTOCOL.md).

What it shows, as code the next person can lift into hil/protocol/e2e.py and codec.py:

- Session S (32 bits) per node, strictly increasing over the node's life (a board: an NVM
  counter incremented and written before the first frame; also renewed, never reused,
  when the node must restart a peer's streams it can no longer size).
- Per outgoing message a count n (32 bits) that restarts at 0 whenever the node's pair
  (own S, peer S) changes; the wire keeps today's low 12 or 8 bits of n.
- CRC data: Profile 5 CRC-16 over bytes 2..7, then FV = S_sender << 32 | n (8 bytes, little
  endian), then S_receiver as the sender knows it (4 bytes), then the data ID. (sender, n,
  S_sender, S_receiver) never repeats, so a recorded frame is never valid again.
- Receiver: per message the full n of the last accepted frame, L (-1 after a pair change);
  delta from the wire bits as in protocol 2; candidate n' = L + delta (delta 1..window),
  L (delta 0) or the newest older value with those bits (otherwise); the CRC is checked
  with n'. A replay of any age, or one recorded before a reboot of either node, carries
  another FV: accepted only if CRC-16 passes by chance, 2^-16 per frame in the window.
- Handshake: an announce frame per direction (counter, version 3, own S in bytes 4..7)
  whose CRC folds the peer's S as the sender has learnt it since its boot, or 0 ("hello").
  A node learns a peer's S only from an announce folded with its own current S (a
  challenge it issued after its boot), so an old announce replayed to a freshly booted
  node teaches it nothing; a hello with a greater S drops the known peer (it rebooted)
  and is answered with one announce folded with the hello's S.
"""

from __future__ import annotations

from enum import IntEnum

from hil.protocol.crc16 import CRC16_INIT, CRC16_TABLE

PROTOCOL_VERSION_V3 = 3
S_MASK = 0xFFFF_FFFF


def v3_crc(data_id: int, data: bytes | bytearray, n: int, s_sender: int, s_receiver: int) -> int:
    """CRC-16/CCITT-FALSE over bytes 2..7, FV = s_sender << 32 | n (LE), s_receiver (LE),
    data ID low, high. n and the sessions are taken mod 2^32."""
    table = CRC16_TABLE
    crc = CRC16_INIT
    tail = ((n & S_MASK) | (s_sender & S_MASK) << 32).to_bytes(8, "little") + (s_receiver & S_MASK).to_bytes(4, "little")
    for b in bytes(data[2:8]) + tail + bytes((data_id & 0xFF, (data_id >> 8) & 0xFF)):
        crc = ((crc << 8) & 0xFF00) ^ table[(crc >> 8) ^ b]
    return crc


class V3Status(IntEnum):
    OK = 0
    SKIP = 1
    REPEAT = 2
    STALE = 3
    BAD_CRC = 4
    WRONG_VERSION = 8
    WRONG_SESSION = 9  # no peer session known: nothing from the peer is accepted
    ANNOUNCE = 11  # an announce taken (new peer S learnt, or a hello answered, or a refresh)


class V3Endpoint:
    """One node's freshness state for one peer: its own session, the peer's as learnt, the
    per-message send counts and the receive reference. Data bodies are bytes 2..7 with the
    low `bits` of n in the counter position (byte 2 bit 0), as in protocol 2."""

    __slots__ = ("announce_id", "bits", "hello_from", "last", "peer_announce_id", "peer_s", "s", "tx_n")

    def __init__(self, s: int, *, bits: dict[int, int], announce_id: int, peer_announce_id: int) -> None:
        if not 1 <= s <= S_MASK:
            raise ValueError(f"session s: {s} not in 1..{S_MASK}")
        self.s = s
        self.bits = bits  # counter bits per data ID this endpoint sends or receives
        self.announce_id = announce_id
        self.peer_announce_id = peer_announce_id
        self.peer_s = 0  # learnt from an announce folded with self.s; 0: none
        self.tx_n: dict[int, int] = {}
        self.last: dict[int, int] = {}  # data ID -> n of the last accepted frame (-1: none)
        self.hello_from = 0  # S of a hello to answer with one announce folded with it

    def reset(self) -> None:
        """A boot keeps nothing but the session (which the caller renews)."""
        self.peer_s = 0
        self.tx_n.clear()
        self.last.clear()
        self.hello_from = 0

    def _pair_changed(self) -> None:
        self.tx_n.clear()
        self.last.clear()

    def renew(self, s: int) -> None:
        """A new own session without a reboot (e.g. the controller after an outage longer
        than the sample count sizes): strictly greater; every stream restarts."""
        if s <= self.s:
            raise ValueError(f"session s: {s} not greater than the current {self.s}")
        self.s = s & S_MASK
        self._pair_changed()

    def resync_to(self, data_id: int, n_next: int) -> bool:
        """Explicit resync of one received stream to the n its sender names for its next
        frame, from a frame this endpoint accepted (the drive: DriveControl ENABLE carries the
        next WheelVoltageCmd's n after a command outage longer than the counter sizes).
        Never backwards: False (nothing changed) if n_next is not beyond the reference."""
        if n_next - 1 <= self.last.get(data_id, -1) or n_next > S_MASK:
            return False
        self.last[data_id] = n_next - 1
        return True

    def next_n(self, data_id: int) -> int:
        """The n the next frame of data_id will carry (what an ENABLE names)."""
        return self.tx_n.get(data_id, 0)

    # --- send ---------------------------------------------------------------------------

    def announce(self, counter: int, *, reply: bool = False) -> bytes:
        """The announce frame; `reply`: the one answer to a pending hello."""
        # a known peer session always wins: a pending hello may be an old one replayed
        fold = self.peer_s or (self.hello_from if reply else 0)
        if reply:
            self.hello_from = 0
        body = bytes((counter & 0xFF, PROTOCOL_VERSION_V3)) + self.s.to_bytes(4, "little")
        raw = b"\0\0" + body
        crc = v3_crc(self.announce_id, raw, 0, self.s, fold)
        return bytes((crc & 0xFF, crc >> 8)) + body

    def seal(self, data_id: int, body: bytes) -> bytes | None:
        """A data frame with the next n in its counter bits; None while no peer session is
        known (nothing the peer could check)."""
        if not self.peer_s:
            return None
        n = self.tx_n.get(data_id, 0)
        self.tx_n[data_id] = n + 1
        mask = (1 << self.bits[data_id]) - 1
        word = int.from_bytes(body[:2], "little")
        word = (word & ~mask) | (n & mask)
        raw = b"\0\0" + word.to_bytes(2, "little") + bytes(body[2:6])
        crc = v3_crc(data_id, raw, n, self.s, self.peer_s)
        return bytes((crc & 0xFF, crc >> 8)) + raw[2:]

    # --- receive ------------------------------------------------------------------------

    def receive(self, data_id: int, data: bytes, *, window: int | None = None) -> tuple[V3Status, int | None]:
        """Classify one 8-byte frame; returns (status, n of an accepted data frame)."""
        if data_id == self.peer_announce_id:
            return self._announce(data)
        if not self.peer_s:
            return V3Status.WRONG_SESSION, None
        bits = self.bits[data_id]
        mask = (1 << bits) - 1
        half = (1 << (bits - 1)) - 1
        w = half if window is None else min(window, half)
        last = self.last.get(data_id, -1)
        counter = (data[2] | data[3] << 8) & mask
        delta = (counter - last) & mask
        if delta == 0:
            cand = last
        elif delta <= w:
            cand = last + delta
        else:
            cand = last - ((last - counter) & mask)  # the newest older n with these bits
        if cand < 0 or v3_crc(data_id, data, cand, self.peer_s, self.s) != (data[0] | data[1] << 8):
            return V3Status.BAD_CRC, None
        if delta == 0:
            return V3Status.REPEAT, None
        if delta > w:
            return V3Status.STALE, None
        self.last[data_id] = cand
        return (V3Status.OK if delta == 1 else V3Status.SKIP), cand

    def _announce(self, data: bytes) -> tuple[V3Status, int | None]:
        got = data[0] | data[1] << 8
        s = int.from_bytes(data[4:8], "little")
        aid = self.peer_announce_id
        if v3_crc(aid, data, 0, s, self.s) == got:  # folded with our session: a fresh answer
            if data[3] != PROTOCOL_VERSION_V3:
                return V3Status.WRONG_VERSION, None
            if s == self.peer_s:
                return V3Status.REPEAT, None
            if s < self.peer_s:
                return V3Status.STALE, None  # an older session of the peer, replayed
            self.peer_s = s
            self.hello_from = 0
            self._pair_changed()
            return V3Status.ANNOUNCE, None
        if v3_crc(aid, data, 0, s, 0) == got:  # a hello: the peer knows no session of ours
            if data[3] != PROTOCOL_VERSION_V3:
                return V3Status.WRONG_VERSION, None
            if s > self.peer_s:
                if self.peer_s:  # the peer rebooted: its earlier session is over
                    self.peer_s = 0
                    self._pair_changed()
                self.hello_from = s
                return V3Status.ANNOUNCE, None
            return V3Status.STALE, None
        return V3Status.BAD_CRC, None
