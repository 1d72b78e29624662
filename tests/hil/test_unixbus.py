"""hil.unixbus: the host-only cross-process bus (a hub on a Unix-domain socket) keeps CAN
semantics: one order for every receiver, no echo of one's own frames, a killed client
leaves the bus usable, a client that does not read never stalls the others."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
from collections.abc import Iterator
from pathlib import Path

import can
import pytest

from hil.unixbus import INTERFACE, HubError, HubThread, UnixHubBus, pack_frame, unpack_frame


@pytest.fixture
def hub(tmp_path: Path) -> Iterator[HubThread]:
    with HubThread(tmp_path / "bus.sock") as h:
        yield h


def _msg(ident: int, data: bytes = b"\x01\x02\x03\x04\x05\x06\x07\x08") -> can.Message:
    return can.Message(arbitration_id=ident, data=data, is_extended_id=False)


@pytest.mark.parametrize("msg", [
    _msg(0x7FF),
    can.Message(arbitration_id=0x1ABCDEF0, data=b"", is_extended_id=True),
    can.Message(arbitration_id=0x123, is_remote_frame=True, dlc=6, is_extended_id=False),
    can.Message(arbitration_id=0x20000004, is_error_frame=True, data=bytes(8)),
    can.Message(arbitration_id=0x100, is_fd=True, bitrate_switch=True, data=bytes(range(64)), is_extended_id=False),
])
def test_pack_unpack_round_trip(msg: can.Message) -> None:
    back = unpack_frame(pack_frame(msg, 12.5))
    assert back.timestamp == 12.5
    assert back.equals(msg, timestamp_delta=None, check_channel=False, check_direction=False)


@pytest.mark.parametrize("packet", [b"", b"H\x00", b"F" + bytes(5), pack_frame(_msg(1))[:-1]])
def test_unpack_rejects_what_is_not_a_frame(packet: bytes) -> None:
    with pytest.raises(ValueError):
        unpack_frame(packet)


def test_interface_is_registered_with_python_can(hub: HubThread) -> None:
    assert INTERFACE in can.VALID_INTERFACES
    with can.Bus(interface=INTERFACE, channel=hub.path) as a, UnixHubBus(hub.path) as b:
        a.send(_msg(0x42))
        got = b.recv(5.0)
        assert got is not None and got.arbitration_id == 0x42


def test_every_receiver_sees_every_other_senders_frames_in_one_order(hub: HubThread) -> None:
    buses = [UnixHubBus(hub.path) for _ in range(3)]
    try:
        for i in range(50):  # two senders interleaved
            buses[0].send(_msg(0x100 + i))
            buses[1].send(_msg(0x200 + i))
        seen: list[list[tuple[int, float]]] = []
        for b, n in ((buses[0], 50), (buses[1], 50), (buses[2], 100)):
            got = [b.recv(5.0) for _ in range(n)]
            assert all(m is not None for m in got)
            seen.append([(m.arbitration_id, m.timestamp) for m in got if m is not None])
            assert b.recv(0.05) is None  # nothing more: no echo of its own frames
        assert [i for i, _ in seen[0]] == [0x200 + i for i in range(50)]
        assert [i for i, _ in seen[1]] == [0x100 + i for i in range(50)]
        # the third sees both senders, each in send order, and the hub's one order of both
        # (same stamps, same interleaving) as the other two see their parts of it
        ids = [i for i, _ in seen[2]]
        assert [i for i in ids if i < 0x200] == [0x100 + i for i in range(50)]
        assert [i for i in ids if i >= 0x200] == [0x200 + i for i in range(50)]
        assert [s for s in seen[2] if s[0] >= 0x200] == seen[0]
        stamps = [t for _, t in seen[2]]
        assert stamps == sorted(stamps)
    finally:
        for b in buses:
            b.shutdown()


def test_receive_own_messages_echoes_in_bus_order(hub: HubThread) -> None:
    with UnixHubBus(hub.path, receive_own_messages=True) as a, UnixHubBus(hub.path) as b:
        a.send(_msg(1))
        b.send(_msg(2))
        a.send(_msg(3))
        got = [a.recv(5.0) for _ in range(3)]
        assert sorted(m.arbitration_id for m in got if m is not None) == [1, 2, 3]


def test_filters_apply(hub: HubThread) -> None:
    flt = [{"can_id": 0x10, "can_mask": 0x7FF, "extended": False}]
    with UnixHubBus(hub.path, can_filters=flt) as rx, UnixHubBus(hub.path) as tx:
        tx.send(_msg(0x11))
        tx.send(_msg(0x10))
        got = rx.recv(5.0)
        assert got is not None and got.arbitration_id == 0x10


def test_a_killed_process_leaves_the_bus_usable(hub: HubThread) -> None:
    child = textwrap.dedent(f"""
        import can, sys, time
        from hil.unixbus import UnixHubBus
        b = UnixHubBus({hub.path!r})
        b.send(can.Message(arbitration_id=0x300, data=b"up", is_extended_id=False))
        while True:
            m = b.recv(1.0)
            if m is not None:
                b.send(can.Message(arbitration_id=0x301, data=bytes(m.data), is_extended_id=False))
    """)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(Path(__file__).resolve().parents[2]),
                                                       os.environ.get("PYTHONPATH", "")]))
    with UnixHubBus(hub.path) as a, UnixHubBus(hub.path) as b:
        p = subprocess.Popen([sys.executable, "-c", child], env=env)
        try:
            up = a.recv(30.0)
            assert up is not None and up.arbitration_id == 0x300
            assert b.recv(5.0) is not None
            a.send(_msg(0x10, b"ping"))
            echo = a.recv(10.0)
            assert echo is not None and (echo.arbitration_id, bytes(echo.data)) == (0x301, b"ping")
            assert b.recv(5.0) is not None and b.recv(5.0) is not None  # a's ping, the echo
            assert hub.stats.clients_now == 3
        finally:
            p.send_signal(signal.SIGKILL)
            p.wait(timeout=30)
        t_end = time.monotonic() + 10.0
        while hub.stats.clients_now != 2 and time.monotonic() < t_end:
            time.sleep(0.01)
        assert hub.stats.clients_now == 2  # the hub noticed the dead client
        a.send(_msg(0x20))
        got = b.recv(5.0)
        assert got is not None and got.arbitration_id == 0x20


def test_a_client_that_does_not_read_never_stalls_the_others(hub: HubThread) -> None:
    """A stopped process's socket fills up: the hub drops its copies (counted) and goes on
    delivering every frame to the reader, as a CAN controller's receive FIFO overflows
    for a slow node alone."""
    with UnixHubBus(hub.path) as tx, UnixHubBus(hub.path) as rx, UnixHubBus(hub.path) as _asleep:
        n = 5_000  # far more than one socket buffer holds
        got = []
        for i in range(n):
            tx.send(_msg(i & 0x7FF, i.to_bytes(8, "little")))
            m = rx.recv(10.0)
            got.append(int.from_bytes(bytes(m.data), "little") if m is not None else -1)
        assert got == list(range(n))  # the reader lost nothing, in order
        # the hub hands the last frame to the reader before it tries the sleeper's socket:
        # its counts settle a moment after the reader has that frame
        t_end = time.monotonic() + 10.0
        while hub.stats.deliveries + hub.stats.dropped_full < 2 * n and time.monotonic() < t_end:
            time.sleep(0.01)
        assert hub.stats.dropped_full > 0  # the sleeper's copies were dropped and counted
        assert hub.stats.deliveries + hub.stats.dropped_full == 2 * n


def test_bad_packets_are_counted_not_forwarded(hub: HubThread) -> None:
    with UnixHubBus(hub.path) as rx:
        raw = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        raw.connect(hub.path)
        raw.send(b"junk")
        raw.send(b"F" + bytes(3))
        raw.send(pack_frame(_msg(0x55)))
        got = rx.recv(5.0)
        raw.close()
        assert got is not None and got.arbitration_id == 0x55
        assert hub.stats.bad_packets == 2


def test_no_hub_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(HubError, match=r"no hub listens there .*ddmr hil hub --channel"):
        UnixHubBus(tmp_path / "nothing.sock")
    with pytest.raises(HubError, match="needs --channel"):
        UnixHubBus(None)
    with pytest.raises(HubError, match="Unix socket path of 1 to 107 bytes"):
        UnixHubBus("/tmp/" + "x" * 200)


def test_a_second_hub_on_the_same_path_is_refused_a_stale_file_is_replaced(tmp_path: Path) -> None:
    path = tmp_path / "bus.sock"
    with HubThread(path):
        with pytest.raises(HubError, match="a hub already runs there"):
            HubThread(path)
    stale = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    stale.bind(str(path))  # a socket file nobody listens on: what a killed hub leaves
    stale.close()
    with HubThread(path) as h, UnixHubBus(h.path) as a, UnixHubBus(h.path) as b:
        a.send(_msg(7))
        assert b.recv(5.0) is not None
    assert not path.exists()  # the hub removes its file


def test_the_hub_going_away_is_an_error_not_silence(tmp_path: Path) -> None:
    h = HubThread(tmp_path / "bus.sock")
    b = UnixHubBus(h.path)
    try:
        h.close()
        with pytest.raises(can.CanOperationError, match="the hub closed the bus"):
            b.recv(5.0)
    finally:
        b.shutdown()


def _ddmr(args: list[str], **kw: object) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "cli.main", *args], text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, **kw)  # type: ignore[call-overload]


def test_nodes_started_by_hand_meet_on_a_hub_started_by_hand(tmp_path: Path) -> None:
    """`ddmr hil hub`, then the drive emulator and the controller as two more processes
    on `--interface unix_hub`: a lockstep run on the host with no vcan and no network."""
    sock = str(tmp_path / "bus.sock")
    hub = _ddmr(["hil", "hub", "--channel", sock, "--json"])
    plant = ctl = None
    try:
        t_end = time.monotonic() + 60.0
        while not os.path.exists(sock) and time.monotonic() < t_end:
            time.sleep(0.05)
        bus = ["--interface", "unix_hub", "--channel", sock, "--mode", "lockstep"]
        plant = _ddmr(["hil", "plant", *bus, "--exit-on-disable"])
        ctl = _ddmr(["hil", "controller", *bus, "--duration", "0.2", "--json", "--startup-timeout", "60"])
        out, err = ctl.communicate(timeout=240)
        assert ctl.returncode == 0, err
        stats = __import__("json").loads(out)
        assert stats["steps"] == 200 and stats["end_reason"] == "completed"
        plant.wait(timeout=60)
        assert plant.returncode == 0
    finally:
        for p in (ctl, plant):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait()
        hub.send_signal(signal.SIGTERM)
        hub_out, hub_err = hub.communicate(timeout=60)
    assert hub.returncode == 0, hub_err
    counts = __import__("json").loads(hub_out)
    assert counts["clients_seen"] >= 2 and counts["frames_in"] >= 400 and counts["bad_packets"] == 0


def test_hub_cli_refuses_a_bad_path_in_one_line(tmp_path: Path) -> None:
    p = _ddmr(["hil", "hub", "--channel", str(tmp_path / ("x" * 200))])
    _out, err = p.communicate(timeout=60)
    assert p.returncode == 2 and "Traceback" not in err
    assert "a Unix socket path of 1 to 107 bytes" in err


def test_hil_run_on_unix_hub_runs_both_nodes_as_processes_and_matches(tmp_path: Path) -> None:
    p = _ddmr(["hil", "run", "--interface", "unix_hub", "--duration", "0.2", "--out", str(tmp_path), "--json",
               "--no-plots"])
    out, err = p.communicate(timeout=300)
    assert p.returncode == 0, err
    s = __import__("json").loads(out)
    assert s["bus"] == "unix_hub" and s["matches_inprocess"] is True and s["steps"] == 200
    assert "Unix-socket hub of this run" in s["bus_detail"]
    assert (tmp_path / "plant_stats.json").exists() and (tmp_path / "controller_stats.json").exists()
    assert not (tmp_path / "bus.sock").exists()  # the run's hub is gone with the run


def test_hil_run_push_gains_with_node_processes(tmp_path: Path) -> None:
    """--push-gains with both nodes as processes: the controller process boots on the factory
    set and waits (`--factory-params --await-params`), the runner is the host on the hub."""
    from firmware.fixed_controller import fixed_config
    from firmware_model.params import config_to_words, params_crc
    from sim.scenario import load_scenario

    sc = "sim/scenarios/examples/box-12v-tuned.toml"
    p = _ddmr(["hil", "run", "--interface", "unix_hub", "--scenario", sc, "--duration", "0.2", "--out",
               str(tmp_path), "--json", "--no-plots", "--push-gains"])
    out, err = p.communicate(timeout=300)
    assert p.returncode == 0, err
    s = __import__("json").loads(out)
    want = params_crc(config_to_words(fixed_config(load_scenario(sc))))
    assert s["gains_pushed"] is True and s["param_signature"] == s["param_push"]["signature"] == want
    assert s["matches_inprocess"] is True and s["steps"] == 200


def test_hil_run_reference_host_with_node_processes_and_pushed_gains(tmp_path: Path) -> None:
    """`ddmr hil run --reference host --push-gains` with both nodes as processes: the runner is
    the one host on the hub, pushing the gains, then streaming the reference (the controller
    process: `--reference host`); the lockstep run is the in-process one bit for bit."""
    sc = "sim/scenarios/examples/box-12v-tuned.toml"
    p = _ddmr(["hil", "run", "--interface", "unix_hub", "--scenario", sc, "--duration", "0.3", "--out",
               str(tmp_path), "--json", "--no-plots", "--push-gains", "--reference", "host"])
    out, err = p.communicate(timeout=300)
    assert p.returncode == 0, err
    s = __import__("json").loads(out)
    assert s["gains_pushed"] is True and s["reference"] == "host"
    assert s["matches_inprocess"] is True and s["steps"] == 300
    cs = s["controller_stats"]
    assert cs["ref_samples"] == 30 and cs["ref_missing"] == 0 and cs["state_frames"] == 120
    assert s["reference_host"]["states"] == 30 and s["reference_host"]["rx_rejected"] == 0


def test_a_socket_that_never_takes_the_client_is_a_clear_error(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A listener that is no hub (it never sends the hub's 'A'): the bus does not open, and
    the error says why, instead of a bus that silently misses frames."""
    from hil import unixbus

    monkeypatch.setattr(unixbus, "JOIN_TIMEOUT_S", 0.2)
    path = tmp_path / "not-a-hub.sock"
    srv = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    try:
        srv.bind(str(path))
        srv.listen(4)
        with pytest.raises(HubError, match=r"did not take the connection within 0\.2 s"):
            UnixHubBus(str(path))
    finally:
        srv.close()
