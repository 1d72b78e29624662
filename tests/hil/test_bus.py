"""hil.bus on real python-can buses: one back-to-back test class on the virtual bus,
subclassed for SocketCAN vcan0 (marked vcan, skipped where vcan0 is down)."""

from __future__ import annotations

import shutil
import subprocess
import sys
import uuid
from pathlib import Path

import can
import pytest
from v3peer import V3Peer, make_pair

from common.errors import ConfigError
from hil.bus import (
    BusUnavailableError,
    bus_kind,
    classify_message,
    controller_filters,
    drive_filters,
    node_filters,
    open_bus,
    resolve_bus_kind,
    to_can_message,
    vcan_is_up,
    vcan_status,
)
from protocol.codec import (
    PROTOCOL_VERSION,
    CmdId,
    ControllerHeartbeat,
    ControllerSession,
    DriveControl,
    DriveSession,
    DriveStatus,
    EncoderFeedback,
    WheelVoltageCmd,
    frame_id,
)
from protocol.e2e import E2EReceiver, RxStatus

VCAN_UP = vcan_is_up("vcan0")
TIMEOUT_S = 1.0


class TestBackToBackVirtual:
    """Two nodes on one bus: the drive side and the controller side."""

    KIND = "virtual"

    def setup_method(self) -> None:
        self.virtual_channel = f"ddmr-b2b-{uuid.uuid4().hex[:10]}"

    def _open(self, **kw: object) -> can.BusABC:
        bus, desc = open_bus(self.KIND, "vcan0", virtual_channel=self.virtual_channel, **kw)  # type: ignore[arg-type]
        assert bus_kind(bus) == self.KIND and self.KIND in desc
        return bus

    def _drain(self, bus: can.BusABC, timeout_s: float = 0.05) -> list[can.Message]:
        out = []
        while (msg := bus.recv(timeout=timeout_s)) is not None:
            out.append(msg)
        return out

    def test_feedback_round_trip_is_accepted(self) -> None:
        with self._open() as drive, self._open(can_filters=controller_filters()) as ctrl:
            d, c = V3Peer(drive, "Drive", 5), V3Peer(ctrl, "Controller", 7)
            make_pair(d, c)  # the session frames pass the controller's filters too
            n = d.rx.take_n(CmdId.ENCODER_FEEDBACK)
            assert n == 0
            sent = EncoderFeedback(n, 3, 0xABCD, 0x0001)
            drive.send(to_can_message(sent, fv=d.rx.fv(n)))
            got = ctrl.recv(timeout=TIMEOUT_S)
            assert got is not None
            assert got.arbitration_id == 0x029 and not got.is_extended_id and got.dlc == 8
            res = classify_message(c.rx, got)
            assert res.status is RxStatus.OK and res.message == sent and res.n == 0
            # the same bytes to a controller of another session: its CRC fails there
            other = V3Peer(ctrl, "Controller", 8)
            other.rx.sessions["Drive"] = 5
            assert classify_message(other.rx, got).status is RxStatus.BAD_CRC

    def test_controller_filter_passes_only_its_drive_frames(self) -> None:
        with self._open() as other, self._open(can_filters=controller_filters(node_id=1)) as ctrl:
            wanted = [
                to_can_message(EncoderFeedback(0, 0, 1, 2)), to_can_message(DriveStatus(0, PROTOCOL_VERSION, 5, 1, 0, 0)),
                to_can_message(DriveSession(0, PROTOCOL_VERSION, 5)),
            ]
            unwanted = [
                to_can_message(WheelVoltageCmd(0, True, 0, 1, 1)),  # the other direction
                to_can_message(ControllerHeartbeat(0, PROTOCOL_VERSION, 7, 1, 0, 0)),
                to_can_message(ControllerSession(0, PROTOCOL_VERSION, 7)),
                to_can_message(EncoderFeedback(0, 0, 1, 2), node_id=2),  # another drive
                can.Message(arbitration_id=0x029, data=bytes(8), is_extended_id=True),  # babbling 29-bit
                can.Message(arbitration_id=0x7FF, data=bytes(8), is_extended_id=False),
            ]
            for m in unwanted[:2] + wanted[:1] + unwanted[2:] + wanted[1:]:
                other.send(m)
            got = self._drain(ctrl, timeout_s=0.2)
            assert [(m.arbitration_id, m.is_extended_id) for m in got] == [(0x029, False), (0x021, False), (0x025, False)]

    def test_drive_filter_passes_only_commands_to_it(self) -> None:
        with self._open() as other, self._open(can_filters=drive_filters(node_id=3)) as drive:
            for m in [
                to_can_message(WheelVoltageCmd(0, True, 0, 1, 1), node_id=3),
                to_can_message(WheelVoltageCmd(0, True, 0, 1, 1), node_id=1),
                to_can_message(DriveControl(0, 1, 5), node_id=3),
                to_can_message(EncoderFeedback(0, 0, 1, 2), node_id=3),
                to_can_message(DriveSession(0, PROTOCOL_VERSION, 5), node_id=3),
                to_can_message(ControllerHeartbeat(0, PROTOCOL_VERSION, 7, 1, 0, 0), node_id=3),
                to_can_message(ControllerSession(0, PROTOCOL_VERSION, 7), node_id=3),
            ]:
                other.send(m)
            got = [m.arbitration_id for m in self._drain(drive, timeout_s=0.2)]
            assert got == [frame_id(3, 0x0C), frame_id(3, 0x02), frame_id(3, 0x03), frame_id(3, 0x06)]

    def test_monitor_filter_sees_both_directions_of_one_node(self) -> None:
        with self._open() as a, self._open(can_filters=node_filters(node_id=1)) as mon:
            a.send(to_can_message(WheelVoltageCmd(0, True, 0, 1, 1)))
            a.send(to_can_message(EncoderFeedback(0, 0, 1, 2), node_id=4))
            a.send(to_can_message(EncoderFeedback(0, 0, 1, 2)))
            assert [m.arbitration_id for m in self._drain(mon, timeout_s=0.2)] == [0x02C, 0x029]

    def test_lockstep_exchange_of_200_periods_has_no_errors(self) -> None:
        with self._open(can_filters=drive_filters()) as drive, self._open(can_filters=controller_filters()) as ctrl:
            dp, cp = V3Peer(drive, "Drive", 50), V3Peer(ctrl, "Controller", 70)
            make_pair(dp, cp)
            drive_rx, ctrl_rx = dp.rx, cp.rx
            ok0 = (drive_rx.counters.ok, ctrl_rx.counters.ok)  # the session frames
            enc = 0
            for k in range(200):
                n = ctrl_rx.take_n(CmdId.WHEEL_VOLTAGE_CMD)
                assert n == k
                ctrl.send(to_can_message(WheelVoltageCmd(k % 4096, True, 0, 100 * k, -100 * k), fv=ctrl_rx.fv(k)))
                cmd_frame = drive.recv(timeout=TIMEOUT_S)
                assert cmd_frame is not None
                cmd = classify_message(drive_rx, cmd_frame).message
                assert isinstance(cmd, WheelVoltageCmd) and cmd.u_r_mv == 100 * k
                enc = (enc + 20_000) % (1 << 16)  # wraps many times
                fb_n = drive_rx.take_n(CmdId.ENCODER_FEEDBACK)
                assert fb_n == k
                fb_msg = EncoderFeedback(k % 4096, cmd.counter & 0xF, enc, (1 << 16) - 1 - enc)
                drive.send(to_can_message(fb_msg, fv=drive_rx.fv(k)))
                fb_frame = ctrl.recv(timeout=TIMEOUT_S)
                assert fb_frame is not None
                fb = classify_message(ctrl_rx, fb_frame).message
                assert isinstance(fb, EncoderFeedback) and fb.cmd_counter_echo == k % 16 and fb.enc_r == enc
            assert (drive_rx.counters.ok - ok0[0], ctrl_rx.counters.ok - ok0[1]) == (200, 200)
            assert drive_rx.counters.rejected == ctrl_rx.counters.rejected == 0

    def test_sender_does_not_receive_its_own_frames(self) -> None:
        with self._open() as a, self._open() as b:
            a.send(to_can_message(DriveControl(0, 1, 5)))
            assert b.recv(timeout=TIMEOUT_S) is not None
            assert a.recv(timeout=0.05) is None


@pytest.mark.vcan
@pytest.mark.skipif(not VCAN_UP, reason="vcan0 is not up (`ddmr vcan run -- pytest -m vcan`)")
class TestBackToBackSocketcan(TestBackToBackVirtual):
    KIND = "socketcan"


# --- open_bus / vcan_status ------------------------------------------------------------


def test_vcan_status_of_a_missing_interface() -> None:
    st = vcan_status("ddmrnope0")
    assert not st.up and "does not exist" in st.reason
    assert not vcan_is_up("ddmrnope0")


@pytest.mark.skipif(not Path("/sys/class/net/lo").exists(), reason="no loopback interface")
def test_vcan_status_of_a_non_can_interface() -> None:
    st = vcan_status("lo")
    assert not st.up and "not a CAN interface" in st.reason


def test_auto_falls_back_to_virtual_and_says_why(virtual_channel: str) -> None:
    channel = "ddmrnope0"  # never up: the fallback path runs on every machine
    bus, desc = open_bus("auto", channel, virtual_channel=virtual_channel)
    try:
        assert bus_kind(bus) == "virtual"
        assert desc.startswith(f"virtual '{virtual_channel}'")
        assert f"{channel} is not up" in desc and "falling back" in desc
    finally:
        bus.shutdown()
    assert resolve_bus_kind("auto", channel)[0] == "virtual"


@pytest.mark.skipif(VCAN_UP, reason="vcan0 is up here")
def test_auto_on_this_machine_without_vcan_uses_virtual(virtual_channel: str) -> None:
    bus, desc = open_bus("auto", virtual_channel=virtual_channel)
    with bus:
        assert bus_kind(bus) == "virtual" and "vcan0 is not up" in desc


@pytest.mark.vcan
@pytest.mark.skipif(not VCAN_UP, reason="vcan0 is not up")
def test_auto_uses_vcan0_when_up() -> None:
    bus, desc = open_bus("auto")
    with bus:
        assert bus_kind(bus) == "socketcan" and desc.startswith("socketcan vcan0")


def test_socketcan_on_a_missing_channel_raises_a_user_error() -> None:
    with pytest.raises(BusUnavailableError) as exc:
        open_bus("socketcan", "ddmrnope0")
    assert "ddmrnope0" in str(exc.value) and "--interface virtual" in str(exc.value)


def test_unknown_bus_kind_is_a_config_error() -> None:
    with pytest.raises(ConfigError) as exc:
        open_bus("nosuchcan")
    assert exc.value.field == "bus" and "pcan" in str(exc.value)


def test_classify_message_flags_remote_and_error_frames() -> None:
    rx = E2EReceiver.for_controller()
    rtr = can.Message(arbitration_id=0x029, is_remote_frame=True, dlc=8, is_extended_id=False)
    err = can.Message(arbitration_id=0x029, is_error_frame=True, is_extended_id=False)
    assert classify_message(rx, rtr).status is RxStatus.NOT_DATA
    assert classify_message(rx, err).status is RxStatus.ERROR_FRAME
    assert rx.counters.not_data == 1 and rx.counters.error_frames == 1


# --- the conftest fixture itself ---------------------------------------------------------

_LEAKY = '''
import can

KEEP = []

def test_leaks_a_referenced_bus():
    KEEP.append(can.Bus(interface="virtual", channel="leak-a"))

def test_leaks_an_unreferenced_bus():
    can.Bus(interface="virtual", channel="leak-b")

def test_closes_its_bus():
    with can.Bus(interface="virtual", channel="ok"):
        pass
'''


def test_conftest_fails_tests_that_leave_a_bus_open(tmp_path: Path) -> None:
    shutil.copyfile(Path(__file__).resolve().parents[1] / "busleak.py", tmp_path / "busleak.py")
    (tmp_path / "conftest.py").write_text("from busleak import no_bus_left_open, virtual_channel  # noqa: F401\n")
    (tmp_path / "test_leaky.py").write_text(_LEAKY)
    res = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-o", "addopts=", str(tmp_path)],
        capture_output=True, text=True, cwd=tmp_path,
    )
    out = res.stdout + res.stderr
    assert res.returncode == 1, out
    # the fixture fails in teardown, so pytest reports the two leaky tests as errors
    assert "3 passed, 2 errors" in out, out
    assert "ERROR test_leaky.py::test_leaks_a_referenced_bus" in out, out
    assert "ERROR test_leaky.py::test_leaks_an_unreferenced_bus" in out, out
    assert "test_closes_its_bus" not in out.split("short test summary")[-1], out
