"""The fast codec against hand-built byte vectors and, bit for bit, against cantools; sealing
with the protocol-3 freshness value."""

from __future__ import annotations

import math
import random
from typing import Any

import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common.errors import ConfigError
from protocol import DBC_PATH
from protocol.codec import (
    DEFAULT_NODE_ID,
    LAYOUTS,
    MESSAGE_SPECS,
    SPEC_BY_CMD,
    CmdId,
    ControllerHeartbeat,
    ControllerHostSession,
    ControllerSession,
    DriveControl,
    DriveDiagnostics,
    DriveSession,
    DriveStatus,
    EncoderFeedback,
    HostSession,
    Message,
    MessageSpec,
    RollingCounter,
    WheelVoltageCmd,
    decode,
    encode,
    frame_id,
    mv_from_volts,
    split_frame_id,
    volts_from_mv,
    wrap_diff,
)
from protocol.crc16 import crc16, e2e_crc_v3, fv_bytes

DB = cantools.database.load_file(str(DBC_PATH), strict=True)
FIELD_TO_SIGNAL = {"u_r_mv": "u_r", "u_l_mv": "u_l"}


def _signal(field: str) -> str:
    return FIELD_TO_SIGNAL.get(field, field)


# body = bytes 2..7 (hand-built from the DBC layout); bytes 0-1 the CRC over the body, the
# default freshness value (n = the counter, both sessions 0; session frames: n 0, their own
# session, fold 0: a hello) and the data ID
VECTORS: list[tuple[str, Message, int, str]] = [
    ("wvc_typical", WheelVoltageCmd(5, True, 0, 10000, -10000), 1, "05 10 1027 F0D8"),
    ("wvc_extremes", WheelVoltageCmd(4095, False, 7, 32767, -32768), 1, "FF EF FF7F 0080"),
    ("wvc_zero", WheelVoltageCmd(0, False, 0, 0, 0), 1, "00 00 0000 0000"),
    ("wvc_node5", WheelVoltageCmd(0x321, True, 0, -1, 1), 5, "21 13 FFFF 0100"),
    ("fb_typical", EncoderFeedback(0xABC, 0xD, 0x1234, 0xFFFF), 1, "BC DA 3412 FFFF"),
    ("fb_one", EncoderFeedback(0, 0, 0, 1), 1, "00 00 0000 0100"),
    ("status_fault", DriveStatus(1, 4, 0x5A, 3, 0x201, 255, 2), 1, "01 04 5A 13 A0 FF"),
    ("status_node63", DriveStatus(255, 4, 1, 2, 0x3FF, 0, 3), 63, "FF 04 01 F2 FF 00"),
    ("diag", DriveDiagnostics(7, 1, 2, 3, 4, 5), 1, "07 01 02 03 04 05"),
    ("ctrl_hb", ControllerHeartbeat(9, 3, 0x77, 3, 0x30, 0x40), 1, "09 03 77 03 30 40"),
    ("control_clear", DriveControl(0xFFF, 3, 0x12345678), 1, "FF 3F 78563412"),
    ("control_enable", DriveControl(1, 1, 0xFFFF_FFFF), 1, "01 10 FFFFFFFF"),
    ("drive_session", DriveSession(0x42, 3, 0x0A0B0C0D), 1, "42 03 0D0C0B0A"),
    ("controller_session", ControllerSession(0xFF, 3, 1), 1, "FF 03 01000000"),
]
CMD_OF = {WheelVoltageCmd: 0x0C, EncoderFeedback: 0x09, DriveStatus: 0x01, DriveDiagnostics: 0x04,
          ControllerHeartbeat: 0x03, DriveControl: 0x02, DriveSession: 0x05, ControllerSession: 0x06}


def _default_fv(msg: Message) -> tuple[int, int, int]:
    if isinstance(msg, DriveSession | ControllerSession | HostSession | ControllerHostSession):
        return (0, msg.session, 0)
    return (int(msg[0]), 0, 0)


@pytest.mark.parametrize(("msg", "node_id", "body_hex"), [v[1:] for v in VECTORS], ids=[v[0] for v in VECTORS])
def test_byte_vectors(msg: Message, node_id: int, body_hex: str) -> None:
    body = bytes.fromhex(body_hex.replace(" ", ""))
    spec = SPEC_BY_CMD[CMD_OF[type(msg)]]
    arb = (node_id << 5) | spec.cmd_id
    c = crc16(body + fv_bytes(*_default_fv(msg)) + bytes([arb & 0xFF, arb >> 8]))
    expected = bytes([c & 0xFF, c >> 8]) + body
    assert encode(msg, node_id=node_id) == (arb, expected)
    assert spec.decode(expected) == msg
    assert decode(arb, expected) == msg


@pytest.mark.parametrize("spec", MESSAGE_SPECS, ids=[s.name for s in MESSAGE_SPECS])
def test_sealing_with_a_freshness_value(spec: MessageSpec) -> None:
    """`fv` = (n, sender session, receiver session) goes into the CRC and nowhere else: the
    body is the same, the CRC is e2e_crc_v3 of it, and every field of fv changes it."""
    rng = random.Random(spec.name)
    for _ in range(50):
        raw = {s.name: 0 for s in DB.get_message_by_name(spec.name).signals}
        msg = _to_msg(spec, raw | _random_fields(spec, rng))
        n, s_tx, s_rx = rng.getrandbits(32), rng.randrange(1, 1 << 32), rng.randrange(1 << 32)
        arb, frame = encode(msg, fv=(n, s_tx, s_rx))
        _, plain = encode(msg)
        assert frame[2:] == plain[2:]
        assert frame[0] | frame[1] << 8 == e2e_crc_v3(arb, frame, n, s_tx, s_rx)
        for other in ((n ^ 1 << 20, s_tx, s_rx), (n, s_tx ^ 1, s_rx), (n, s_tx, s_rx ^ 1)):
            assert encode(msg, fv=other)[1][:2] != frame[:2]


def _random_fields(spec: MessageSpec, rng: random.Random) -> dict[str, int]:
    out = {}
    for s in DB.get_message_by_name(spec.name).signals:
        if s.name != "crc":
            lo, hi = (-(1 << (s.length - 1)), (1 << (s.length - 1)) - 1) if s.is_signed else (0, (1 << s.length) - 1)
            out[s.name] = rng.randint(lo, hi)
    return out


@pytest.mark.parametrize(
    ("fv", "field"),
    [((1 << 32, 1, 1), "WheelVoltageCmd.fv.n"), ((-1, 1, 1), "WheelVoltageCmd.fv.n"),
     ((0, 1 << 32, 1), "WheelVoltageCmd.fv.s_sender"), ((0, 1, -1), "WheelVoltageCmd.fv.s_receiver"),
     ((0, True, 1), "WheelVoltageCmd.fv.s_sender")],
)
def test_a_freshness_value_out_of_range_names_its_field(fv: tuple[int, int, int], field: str) -> None:
    with pytest.raises(ConfigError) as exc:
        encode(WheelVoltageCmd(0, True, 0, 0, 0), fv=fv)
    assert exc.value.field == field


def test_dbc_and_codec_describe_the_same_messages() -> None:
    assert sorted(m.name for m in DB.messages) == sorted(s.name for s in MESSAGE_SPECS)
    for spec in MESSAGE_SPECS:
        m = DB.get_message_by_name(spec.name)
        assert m.frame_id == frame_id(DEFAULT_NODE_ID, spec.cmd_id)
        assert m.length == 8 and not m.is_extended_frame
        assert m.senders == [spec.sender]
        # the same signals at the same bits (a field added later sits last in the tuple, so
        # that every older positional construction still means what it meant)
        assert sorted(f for f, *_ in LAYOUTS[spec.cmd_id]) == sorted(spec.type._fields)
        assert sorted((s.start, s.name, s.length, s.is_signed) for s in m.signals) == [
            (0, "crc", 16, False), *sorted((start, _signal(f), length, signed) for f, start, length, signed in LAYOUTS[spec.cmd_id])
        ]
        counter = "sample_count" if spec.name == "EncoderFeedback" else "counter"
        assert m.get_signal_by_name("crc").start == 0 and m.get_signal_by_name("crc").length == 16
        assert m.get_signal_by_name(counter).start == 16  # byte 2: the Profile 5 counter position
        assert all(s.byte_order == "little_endian" for s in m.signals)
    assert DB.get_message_by_name("WheelVoltageCmd").get_signal_by_name("u_r").scale == 0.001


def _raw_strategy(spec: MessageSpec) -> st.SearchStrategy[dict[str, int]]:
    m = DB.get_message_by_name(spec.name)
    parts = {}
    for s in m.signals:
        lo, hi = (-(1 << (s.length - 1)), (1 << (s.length - 1)) - 1) if s.is_signed else (0, (1 << s.length) - 1)
        parts[s.name] = st.integers(lo, hi)
    return st.fixed_dictionaries(parts)


def _to_msg(spec: MessageSpec, raw: dict[str, int]) -> Any:
    values = [raw[_signal(f)] for f in spec.type._fields]
    if spec.type is WheelVoltageCmd:
        values[1] = bool(values[1])
    return spec.type(*values)


@pytest.mark.parametrize("spec", MESSAGE_SPECS, ids=[s.name for s in MESSAGE_SPECS])
@settings(max_examples=300, deadline=None)
@given(data=st.data())
def test_codec_encode_matches_cantools_decode(spec: MessageSpec, data: st.DataObject) -> None:
    raw = data.draw(_raw_strategy(spec))
    msg = _to_msg(spec, raw)
    arb, frame = encode(msg)
    got = DB.decode_message(arb, frame, decode_choices=False, scaling=False)
    for f in spec.type._fields:
        assert got[_signal(f)] == int(getattr(msg, f)), f
    assert got["crc"] == frame[0] | (frame[1] << 8) == e2e_crc_v3(arb, frame, *_default_fv(msg))


@pytest.mark.parametrize("spec", MESSAGE_SPECS, ids=[s.name for s in MESSAGE_SPECS])
@settings(max_examples=300, deadline=None)
@given(data=st.data())
def test_cantools_encode_matches_codec(spec: MessageSpec, data: st.DataObject) -> None:
    raw = data.draw(_raw_strategy(spec))
    m = DB.get_message_by_name(spec.name)
    frame = m.encode(raw, scaling=False, strict=True)
    msg = spec.decode(frame)
    assert msg == _to_msg(spec, raw)
    sealed = spec.encode(msg)
    assert sealed[2:] == frame[2:]  # everything but the CRC bytes (cantools took a random one)
    assert frame[0] | (frame[1] << 8) == raw["crc"]


@settings(max_examples=300, deadline=None)
@given(st.integers(-32768, 32767), st.integers(-32768, 32767))
def test_scaled_voltages_match_cantools(u_r: int, u_l: int) -> None:
    arb, frame = encode(WheelVoltageCmd(0, True, 0, u_r, u_l))
    got = DB.decode_message(arb, frame, decode_choices=False)
    assert got["u_r"] == volts_from_mv(u_r) and got["u_l"] == volts_from_mv(u_l)


@pytest.mark.parametrize(
    ("msg", "field"),
    [
        (WheelVoltageCmd(4096, True, 0, 0, 0), "WheelVoltageCmd.counter"),
        (WheelVoltageCmd(0, True, 8, 0, 0), "WheelVoltageCmd.mode"),
        (WheelVoltageCmd(0, True, 0, 32768, 0), "WheelVoltageCmd.u_r_mv"),
        (WheelVoltageCmd(0, True, 0, 0, -32769), "WheelVoltageCmd.u_l_mv"),
        (EncoderFeedback(0, 16, 0, 0), "EncoderFeedback.cmd_counter_echo"),
        (EncoderFeedback(4096, 0, 0, 0), "EncoderFeedback.sample_count"),
        (EncoderFeedback(0, 0, 1 << 16, 0), "EncoderFeedback.enc_r"),
        (EncoderFeedback(0, 0, 0, -1), "EncoderFeedback.enc_l"),
        (DriveStatus(0, 3, 1, 0, 1024, 0), "DriveStatus.fault_flags"),
        (DriveStatus(0, 4, 1, 0, 0, 0, 4), "DriveStatus.clear_refusal"),
        (DriveStatus(0, 3, 1, 16, 0, 0), "DriveStatus.state"),
        (DriveStatus(0, 3, 256, 0, 0, 0), "DriveStatus.session_low"),
        (DriveStatus(0, 256, 1, 0, 0, 0), "DriveStatus.protocol_version"),
        (DriveDiagnostics(0, 0, 0, 0, 0, 256), "DriveDiagnostics.rx_session_errors"),
        (ControllerHeartbeat(0, 3, 1, 0, 0, -1), "ControllerHeartbeat.deadline_misses"),
        (DriveControl(-1, 0, 1), "DriveControl.counter"),
        (DriveControl(0, 16, 1), "DriveControl.request"),
        (DriveControl(0, 0, 1 << 32), "DriveControl.cmd_next"),
        (DriveSession(256, 3, 1), "DriveSession.counter"),
        (DriveSession(0, 3, 1 << 32), "DriveSession.session"),
        (ControllerSession(0, 3, -1), "ControllerSession.session"),
    ],
)
def test_encode_rejects_out_of_range_fields(msg: Message, field: str) -> None:
    with pytest.raises(ConfigError) as exc:
        encode(msg)
    assert exc.value.field == field


def test_frame_id_layout_and_errors() -> None:
    assert frame_id(1, CmdId.WHEEL_VOLTAGE_CMD) == 0x02C
    assert frame_id(63, 31) == 0x7FF
    assert split_frame_id(0x7FF) == (63, 31) and split_frame_id(0x029) == (1, 9)
    for bad in ((64, 1), (-1, 1), (1, 32), (True, 1)):
        with pytest.raises(ConfigError):
            frame_id(*bad)


def test_decode_unknown_cmd_is_none() -> None:
    assert decode(0x020, bytes(8)) is None  # cmd 0 is unused
    assert decode(0x03F, bytes(8)) is None


@pytest.mark.parametrize(
    ("u_v", "mv"),
    [(0.0, 0), (1.0, 1000), (-1.0, -1000), (24.0, 24000), (-24.0, -24000), (0.0004, 0), (-0.0004, 0),
     (0.0006, 1), (-0.0006, -1), (32.767, 32767), (40.0, 32767), (-40.0, -32767), (-32.768, -32767),
     (math.inf, 32767), (-math.inf, -32767), (math.nan, 0)],
)
def test_mv_from_volts_rounds_and_saturates(u_v: float, mv: int) -> None:
    assert mv_from_volts(u_v) == mv


@settings(max_examples=1000, deadline=None)
@given(st.floats(-40.0, 40.0, allow_nan=False))
def test_mv_from_volts_is_nearest_and_odd(u_v: float) -> None:
    mv = mv_from_volts(u_v)
    assert mv_from_volts(-u_v) == -mv
    if abs(u_v) < 32.7:
        assert abs(mv - u_v * 1000.0) <= 0.5 + 1e-9
    assert -32767 <= mv <= 32767


def test_rolling_counter_wraps_and_resets() -> None:
    c = RollingCounter(4)
    assert [c.take() for _ in range(18)] == [*range(16), 0, 1]
    c.reset()
    assert c.take() == 0
    c12 = RollingCounter(12)
    assert [c12.take() for _ in range(4098)][-3:] == [4095, 0, 1]


@pytest.mark.parametrize(("new", "old", "diff"), [(5, 3, 2), (3, 5, -2), (1, 65535, 2), (65535, 1, -2),
                                                  (32767, 0, 32767), (32768, 0, -32768)])
def test_wrap_diff_of_16_bit_counts(new: int, old: int, diff: int) -> None:
    assert wrap_diff(new, old, 1 << 16) == diff
