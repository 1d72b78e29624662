"""The v3 freshness PROTOTYPE (hil/protocol/freshness_v3.py): replays of any age, exact
multiples of 4096 and 256, and frames recorded before a reboot of either node are refused;
every genuine frame is accepted. Deterministic (fixed bodies, no random draw)."""

from __future__ import annotations

from hil.protocol.freshness_v3 import V3Endpoint, V3Status

CMD, FB, HB, ST = 0x02C, 0x029, 0x023, 0x021  # 12-bit: CMD, FB; 8-bit: HB, ST
D_ANN, C_ANN = 0x025, 0x026  # announce IDs of the prototype (cmd 5 drive, 6 controller)
BITS = {CMD: 12, FB: 12, HB: 8, ST: 8}
ACCEPTED = (V3Status.OK, V3Status.SKIP)


def _pair(s_drive: int, s_ctrl: int) -> tuple[V3Endpoint, V3Endpoint]:
    d = V3Endpoint(s_drive, bits=BITS, announce_id=D_ANN, peer_announce_id=C_ANN)
    c = V3Endpoint(s_ctrl, bits=BITS, announce_id=C_ANN, peer_announce_id=D_ANN)
    return d, c


def _handshake(a: V3Endpoint, b: V3Endpoint) -> int:
    """Announces exchanged as the nodes would (periodic hello, answers at once) until both
    know each other; returns the number of announce frames sent."""
    a_id, b_id = a.announce_id, b.announce_id
    queue = [(a, b, a.announce(0))]
    sent = 1
    while queue and sent < 20:
        src, dst, frame = queue.pop(0)
        st, _ = dst.receive(a_id if src is a else b_id, frame)
        if st == V3Status.ANNOUNCE:  # a node answers a hello or a new peer session at once
            queue.append((dst, src, dst.announce(0, reply=bool(dst.hello_from))))
            sent += 1
        if a.peer_s == b.s and b.peer_s == a.s and not queue:
            break
    assert a.peer_s == b.s and b.peer_s == a.s, "handshake did not complete"
    return sent


def _body(i: int, bits: int) -> bytes:
    # the counter bits are overwritten by seal(); the rest varies with the frame
    return bytes((0, (i * 16) & 0xF0 if bits == 12 else i & 0xFF, i & 0xFF, (i >> 8) & 0xFF, 0x5A, 0xA5))


def _stream(tx: V3Endpoint, rx: V3Endpoint, ident: int, count: int, log: list[bytes]) -> None:
    for i in range(count):
        f = tx.seal(ident, _body(i, BITS[ident]))
        assert f is not None
        st, _n = rx.receive(ident, f)
        assert st == V3Status.OK, (ident, i, st)
        log.append(f)


def test_handshake_from_cold_and_data_only_after_it() -> None:
    d, c = _pair(1000, 2000)
    assert d.seal(FB, bytes(6)) is None  # no peer known: nothing to send
    assert _handshake(d, c) <= 4


def test_replays_of_every_age_including_multiples_of_the_counter_range_are_refused() -> None:
    d, c = _pair(7, 9)
    _handshake(d, c)
    log: list[bytes] = []
    ages = sorted({1, 2, 3, 4, 5, 127, 128, 129, 200, 255, 256, 257, 2047, 2048, 2049, 4091, 4092, 4093, 4094,
                   4095, 4096, 4097, 8188, 8191, 8192, 12288})
    in_window = 0
    for i in range(13000):
        f = c.seal(CMD, _body(i, 12))
        assert f is not None
        assert d.receive(CMD, f)[0] == V3Status.OK
        log.append(f)
        for age in ages:
            if age <= i:
                old = log[i - age]
                delta = ((old[2] | old[3] << 8) - (f[2] | f[3] << 8)) & 0xFFF
                in_window += 1 <= delta <= 2047
                st, _ = d.receive(CMD, old)
                assert st not in ACCEPTED, (i, age, st)
    # ages 2049..4095 below the current frame and the multiples of 4096 land in the window
    assert in_window > 50_000


def test_8bit_streams_refuse_replays_129_to_255_and_multiples_of_256() -> None:
    d, c = _pair(3, 4)
    _handshake(d, c)
    log: list[bytes] = []
    for i in range(1500):
        f = d.seal(ST, _body(i, 8))
        assert f is not None
        assert c.receive(ST, f)[0] == V3Status.OK
        log.append(f)
        for age in (1, 128, 129, 200, 255, 256, 512, 1024):
            if age <= i:
                assert c.receive(ST, log[i - age])[0] not in ACCEPTED, (i, age)


def test_frames_recorded_before_a_reboot_of_either_node_are_refused_after_it() -> None:
    d, c = _pair(10, 20)
    _handshake(d, c)
    old_cmd: list[bytes] = []
    old_fb: list[bytes] = []
    _stream(c, d, CMD, 5000, old_cmd)
    _stream(d, c, FB, 5000, old_fb)
    old_ann = [d.announce(1), c.announce(1)]
    # the drive reboots: a new, greater session; the controller keeps its state
    d.reset()
    d.renew(11)
    assert d.s == 11
    _handshake(d, c)
    new_cmd: list[bytes] = []
    new_fb: list[bytes] = []
    _stream(c, d, CMD, 100, new_cmd)
    _stream(d, c, FB, 100, new_fb)
    for f in old_cmd:
        assert d.receive(CMD, f)[0] not in ACCEPTED
    for f in old_fb:
        assert c.receive(FB, f)[0] not in ACCEPTED
    # the old announces teach nothing: the known sessions stay
    assert d.receive(C_ANN, old_ann[1])[0] not in (V3Status.ANNOUNCE,)
    assert c.receive(D_ANN, old_ann[0])[0] not in (V3Status.ANNOUNCE,)
    assert d.peer_s == 20 and c.peer_s == 11
    # the controller reboots too: the frames of both earlier sessions are refused
    c.reset()
    c.renew(21)
    _handshake(c, d)
    _stream(c, d, CMD, 10, [])
    for f in old_cmd + new_cmd:
        assert d.receive(CMD, f)[0] not in ACCEPTED
    for f in old_fb + new_fb:
        assert c.receive(FB, f)[0] not in ACCEPTED


def test_old_announce_replayed_to_a_freshly_booted_node_teaches_it_nothing() -> None:
    d, c = _pair(50, 60)
    _handshake(d, c)
    old_c_ann = c.announce(3)  # folded with the drive's session 50
    c.reset()
    c.renew(61)
    old_hello = c.announce(0)  # a hello of session 61 (folded with 0)
    _handshake(c, d)
    c.reset()
    c.renew(62)  # the controller boots again
    d.reset()
    d.renew(51)  # ... and so does the drive: both fresh
    assert d.receive(C_ANN, old_c_ann)[0] == V3Status.BAD_CRC  # folded with the drive's old session
    assert d.receive(C_ANN, old_hello)[0] == V3Status.ANNOUNCE  # answered once, nothing learnt
    assert d.peer_s == 0
    assert d.seal(CMD, bytes(6)) is None
    _handshake(d, c)  # the real peers still find each other
    assert d.peer_s == 62 and c.peer_s == 51


def test_in_session_replays_younger_than_257_counter_wraps_are_refused_with_certainty() -> None:
    """The CRC is linear: a replayed frame of the same session passes iff the CRC of the FV
    difference n' ^ n (bits 12..31 set only) is 0. Exhaustive over the 2^20 differences:
    15 pass, and none is x ^ (x + m) for a wrap count m < 257 (m = 257 at x = 0xfeff), so
    every replay younger than 257 * 4096 frames (17.5 min at 1 kHz) is refused for certain."""
    import numpy as np

    from hil.protocol.freshness_v3 import v3_crc

    zero = bytes(8)
    base = v3_crc(CMD, zero, 0, 0, 0)
    lin = np.zeros(1, dtype=np.uint16)
    for i in range(20):
        lin = np.concatenate((lin, lin ^ np.uint16(v3_crc(CMD, zero, 1 << (12 + i), 0, 0) ^ base)))
    undetected = np.nonzero(lin == 0)[0][1:]
    assert len(undetected) == 15
    x = np.arange(1 << 20, dtype=np.int64)
    m_min = min(int(m[m > 0].min()) for m in ((x ^ int(u)) - x for u in undetected))
    assert m_min == 257


def test_outages_longer_than_the_counter_sizes_resync_explicitly() -> None:
    d, c = _pair(70, 80)
    _handshake(d, c)
    _stream(c, d, CMD, 10, [])
    _stream(d, c, FB, 10, [])
    # 5000 commands lost (more than the 12-bit counter sizes): the next one is refused,
    # whatever its counter bits say, until an accepted ENABLE names the next n
    for _ in range(5000):
        c.seal(CMD, bytes(6))
    f = c.seal(CMD, bytes(6))
    assert f is not None and d.receive(CMD, f)[0] not in ACCEPTED
    assert d.resync_to(CMD, c.next_n(CMD))
    assert not d.resync_to(CMD, 3)  # never backwards
    f = c.seal(CMD, bytes(6))
    assert f is not None and d.receive(CMD, f)[0] == V3Status.OK
    # 5000 feedback frames lost: the controller renews its session; the drive restarts its
    # streams for the new pair and the controller takes them from n = 0
    for _ in range(5000):
        d.seal(FB, bytes(6))
    c.renew(81)
    _handshake(c, d)
    f = d.seal(FB, bytes(6))
    assert f is not None and c.receive(FB, f) == (V3Status.OK, 0)
