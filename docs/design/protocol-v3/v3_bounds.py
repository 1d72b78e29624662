"""Figures of docs/design/protocol-v3/PLAN.md section 2 for the v3 freshness prototype (hil/protocol/freshness_v3.py).

python3 docs/design/protocol-v3/v3_bounds.py exact          exhaustive in-session collision sets (12 and 8 bits)
python3 docs/design/protocol-v3/v3_bounds.py cross          a frame of session S replayed into session S + 1 (the
                                               NVM counter +1, sender or receiver rebooted)
python3 docs/design/protocol-v3/v3_bounds.py measure S N    N genuine frames, one replay of age 2049..20000
                                               after each, counted when it lands in the window
"""

from __future__ import annotations

import random
import sys

import numpy as np

from hil.protocol.freshness_v3 import V3Endpoint, V3Status, v3_crc


def exact() -> None:
    # linear CRC: a same-session replay with candidate n' passes iff CRC_lin(n' ^ n) == 0
    zero = bytes(8)
    base = v3_crc(0x021, zero, 0, 0, 0)
    for bits in (12, 8):
        k = 32 - bits
        lin = np.zeros(1, dtype=np.uint16)
        for i in range(k):
            lin = np.concatenate((lin, lin ^ np.uint16(v3_crc(0x021, zero, 1 << (bits + i), 0, 0) ^ base)))
        undetected = np.nonzero(lin == 0)[0][1:]
        x = np.arange(1 << k, dtype=np.int64)
        m_min = min(int(m[m > 0].min()) for m in ((x ^ int(u)) - x for u in undetected))
        print(f"{bits}-bit counter: {len(undetected)} of {2**k - 1} differences pass; smallest wrap count that "
              f"can pass {m_min}: every same-session replay younger than {m_min << bits} frames is refused")


def cross() -> None:
    # S ^ (S + 1) = 2^j - 1; the replay passes iff CRC_lin(n ^ n') == CRC_lin(S ^ (S + 1))
    zero = bytes(8)
    base = v3_crc(0x02C, zero, 0, 0, 0)
    for nbits in (20, 24):
        table: dict[int, list[int]] = {}
        for x in range(1 << (nbits - 12)):
            table.setdefault(v3_crc(0x02C, zero, x << 12, 0, 0) ^ base, []).append(x << 12)
        for field in (1, 2):  # the sender's session, the receiver's
            hits = []
            for j in range(1, 33):
                ds = (1 << j) - 1
                d = v3_crc(0x02C, zero, 0, ds if field == 1 else 0, ds if field == 2 else 0) ^ base
                hits += table.get(d, [])
            who = "sender" if field == 1 else "receiver"
            print(f"{who} rebooted, n, n' < 2^{nbits}: {len(hits)} colliding patterns of {32 << (nbits - 12)}; "
                  f"smallest n ^ n' {min(hits, default=None)}")


def measure(seed: int, n: int) -> None:
    cmd = 0x02C
    rng = random.Random(seed)
    d = V3Endpoint(5, bits={cmd: 12}, announce_id=0x25, peer_announce_id=0x26)
    c = V3Endpoint(6, bits={cmd: 12}, announce_id=0x26, peer_announce_id=0x25)
    d.peer_s, c.peer_s = 6, 5
    log: list[bytes] = []
    tried = accepted = 0
    for i in range(n):
        f = c.seal(cmd, bytes((0, 0)) + rng.getrandbits(32).to_bytes(4, "little"))
        assert f is not None and d.receive(cmd, f)[0] == V3Status.OK
        log.append(f)
        if i >= 2049:
            old = log[i - rng.randint(2049, min(i, 20000))]
            delta = ((old[2] | old[3] << 8) - (f[2] | f[3] << 8)) & 0xFFF
            if 1 <= delta <= 2047:
                tried += 1
                if d.receive(cmd, old)[0] in (V3Status.OK, V3Status.SKIP):
                    accepted += 1
                    d.last[cmd] = i  # back to the genuine stream
    print(f"in-window replays {tried}, accepted {accepted}")


if __name__ == "__main__":
    if sys.argv[1:2] == ["exact"]:
        exact()
    elif sys.argv[1:2] == ["cross"]:
        cross()
    else:
        measure(int(sys.argv[2]), int(sys.argv[3]))
