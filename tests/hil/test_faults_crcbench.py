"""hil.faults.crcbench: its CRC layer is the check the monitor makes (protocol 3: the
freshness value with the candidate n', the session frames' folds), frame by frame."""

from __future__ import annotations

import random

import pytest

from hil.faults.crcbench import SESSIONS, _crc_passes, _fv, _genuine, corruption_trials
from protocol.codec import MESSAGE_SPECS, encode
from protocol.crc8 import e2e_crc as v1_crc8
from protocol.e2e import E2EReceiver, RxStatus


@pytest.mark.parametrize("spec", MESSAGE_SPECS, ids=[s.name for s in MESSAGE_SPECS])
def test_the_crc_layer_agrees_with_the_monitor(spec: object) -> None:
    rng = random.Random(spec.name)  # type: ignore[attr-defined]
    name, cmd, sender = spec.name, int(spec.cmd_id), spec.sender  # type: ignore[attr-defined]
    for k in (1000, 2047, 2048, 2999):
        for ahead in (1, 2, 100, 3000, 4096):
            rx = E2EReceiver.for_monitor()
            rx.sessions.update(SESSIONS)
            arb, prev = encode(_genuine(name, k - 1, rng), fv=_fv(cmd, sender, k - 1))
            rx.resync_to(arb, k - 1)
            assert rx.classify(arb, prev).accepted
            _, frame = encode(_genuine(name, k - 1 + ahead, rng), fv=_fv(cmd, sender, k - 1 + ahead))
            flipped = bytearray(frame)
            flipped[rng.randrange(2, 8)] ^= 1 << rng.randrange(8)
            for f in (frame, bytes(flipped)):
                passes = _crc_passes(arb, cmd, sender, f, k - 1)
                status = rx.classify(arb, f).status
                # a data frame from further ahead than the window carries another n' than its own
                if status is RxStatus.WRONG_VERSION and not passes:
                    # caught by the CRC-16, but its byte 0 is its protocol-1 CRC-8 by chance (1 in
                    # 256 corrupted heartbeats: counted as a wrong version, PROTOCOL.md)
                    assert v1_crc8(arb, f) == f[0], (name, k, ahead)
                    continue
                assert passes == (status is not RxStatus.BAD_CRC), (name, k, ahead, status)
                rx.reject_implausible(arb)  # back to the stream after the frame before


def test_crc_trials_accounting_covers_every_message() -> None:
    r = corruption_trials(1600, seed=2)
    assert len(r.per_message_passed_crc) == len(MESSAGE_SPECS) == 21
    assert r.applied_after_plausibility <= r.accepted_by_e2e <= r.passed_crc <= 1600
    assert sum(r.per_message_accepted.values()) == r.accepted_by_e2e
