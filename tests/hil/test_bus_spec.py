"""Which bus a command line gets (hil.bus.resolve_bus_spec), python-can's environment and
config files honoured when no flag is given, and the one-line errors of every interface
path that can fail here (missing driver, missing channel, unknown interface, bad bit rate,
a down or missing SocketCAN interface). End to end through `ddmr` in a subprocess with its
own HOME and environment, so the real python-can config lookup runs."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import uuid
from pathlib import Path

import pytest

from common.errors import ConfigError
from hil.bus import (
    BusSpec,
    BusUnavailableError,
    VcanStatus,
    bus_kind,
    open_spec,
    python_can_config,
    resolve_bus_spec,
    socketcan_advice,
    vcan_is_up,
)

NO_FILES: list[str] = []
ENV_KEYS = ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG")


def test_no_flag_no_config_is_auto() -> None:
    s = resolve_bus_spec(environ={}, config_files=NO_FILES)
    assert (s.interface, s.channel, s.bitrate, s.source) == ("auto", None, None, "default")


def test_environment_is_honoured_without_flags() -> None:
    env = {"CAN_INTERFACE": "pcan", "CAN_CHANNEL": "PCAN_USBBUS2", "CAN_BITRATE": "250000"}
    s = resolve_bus_spec(environ=env, config_files=NO_FILES)
    assert (s.interface, s.channel, s.bitrate, s.source) == ("pcan", "PCAN_USBBUS2", 250_000, "CAN_INTERFACE")
    assert s.node_args() == ["--interface", "pcan", "--channel", "PCAN_USBBUS2", "--bitrate", "250000"]


def test_can_config_json_and_extra_options() -> None:
    env = {"CAN_CONFIG": json.dumps({"interface": "kvaser", "channel": 0, "bitrate": 1_000_000, "fd": False})}
    s = resolve_bus_spec(environ=env, config_files=NO_FILES)
    assert (s.interface, s.channel, s.bitrate, s.source) == ("kvaser", "0", 1_000_000, "CAN_CONFIG")
    assert dict(s.options) == {"fd": False}


def test_config_file_is_honoured_and_later_files_override(tmp_path: Path) -> None:
    a, b = tmp_path / "a.conf", tmp_path / "b.ini"
    a.write_text("[default]\ninterface = slcan\nchannel = /dev/ttyACM0\nbitrate = 500000\n", encoding="utf-8")
    b.write_text("[default]\nchannel = /dev/ttyACM1\n", encoding="utf-8")
    s = resolve_bus_spec(environ={}, config_files=[a, b])
    assert (s.interface, s.channel, s.bitrate) == ("slcan", "/dev/ttyACM1", 500_000)
    assert s.source == f"config file {a}"
    # the environment comes before the files, as in python-can
    s2 = resolve_bus_spec(environ={"CAN_BITRATE": "125000"}, config_files=[a])
    assert s2.bitrate == 125_000 and s2.interface == "slcan"
    vals, origin = python_can_config(environ={}, config_files=[a, b])
    assert origin["channel"] == f"config file {b}" and vals["bitrate"] == 500_000


def test_flags_win_and_config_of_another_interface_is_not_mixed_in(tmp_path: Path) -> None:
    env = {"CAN_INTERFACE": "pcan", "CAN_CHANNEL": "PCAN_USBBUS1", "CAN_BITRATE": "250000"}
    s = resolve_bus_spec(interface="socketcan", environ=env, config_files=NO_FILES)
    assert (s.interface, s.channel, s.bitrate, s.source) == ("socketcan", None, None, "--interface")
    s = resolve_bus_spec(interface="pcan", channel="PCAN_USBBUS3", environ=env, config_files=NO_FILES)
    assert (s.channel, s.bitrate) == ("PCAN_USBBUS3", 250_000)  # same interface: its bit rate applies
    s = resolve_bus_spec(bus="virtual", environ=env, config_files=NO_FILES)
    assert (s.interface, s.source) == ("virtual", "--bus")
    # an explicit --bus auto ignores python-can's configuration
    assert resolve_bus_spec(bus="auto", environ=env, config_files=NO_FILES).interface == "auto"


@pytest.mark.parametrize("kw,field", [
    (dict(interface="nosuchcan"), "--interface"),
    (dict(bitrate=12), "--bitrate"),
    (dict(bitrate=2_000_000), "--bitrate"),
    (dict(bus="virtual", interface="socketcan"), "--bus"),
    (dict(bus="pcan"), "--bus"),
    (dict(environ={"CAN_INTERFACE": "nosuchcan"}), "CAN_INTERFACE"),
    (dict(environ={"CAN_BITRATE": "fast"}), "CAN_BITRATE"),
    (dict(environ={"CAN_CONFIG": "{not json"}), "CAN_CONFIG"),
])
def test_bad_values_name_their_source(kw: dict[str, object], field: str) -> None:
    kw.setdefault("environ", {})
    with pytest.raises(ConfigError) as exc:
        resolve_bus_spec(config_files=NO_FILES, **kw)  # type: ignore[arg-type]
    assert exc.value.field == field


def test_virtual_spec_opens_the_named_in_process_channel() -> None:
    ch = f"ddmr-spec-{uuid.uuid4().hex[:8]}"
    a, desc = open_spec(BusSpec(interface="virtual", channel=ch))
    b, _ = open_spec(BusSpec(interface="virtual", channel=ch))
    try:
        assert bus_kind(a) == "virtual" and ch in desc
        import can

        a.send(can.Message(arbitration_id=0x29, data=bytes(8), is_extended_id=False))
        got = b.recv(timeout=1.0)
        assert got is not None and got.arbitration_id == 0x29
    finally:
        a.shutdown()
        b.shutdown()


def test_missing_driver_and_missing_channel_are_one_line_errors() -> None:
    with pytest.raises(BusUnavailableError) as exc:
        open_spec(BusSpec(interface="pcan"))  # no PCAN-Basic library on this machine
    assert "--interface pcan" in str(exc.value) and "\n" not in str(exc.value)
    with pytest.raises(BusUnavailableError) as exc:
        open_spec(BusSpec(interface="slcan"))
    assert "needs a channel" in str(exc.value)


def test_real_interface_advice_is_ip_link_not_vcan() -> None:
    real = socketcan_advice("can0", VcanStatus(up=False, exists=True, virtual=False, reason="down"), 250_000)
    assert "ip link set can0 up type can bitrate 250000" in real and "ddmr vcan up" not in real
    vcan = socketcan_advice("vcan3", VcanStatus(up=False, exists=True, virtual=True, reason="down"))
    assert "ddmr vcan up --channel vcan3" in vcan
    missing = socketcan_advice("can1", VcanStatus(up=False, reason="missing"))
    assert "plugged in" in missing and "bitrate" in missing and "ddmr vcan up" not in missing


# --- end to end: `ddmr` in a subprocess with its own HOME / environment ---------------


def _ddmr(args: list[str], *, home: Path, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    e = {k: v for k, v in os.environ.items() if k not in ENV_KEYS}
    e.update(HOME=str(home), **(env or {}))
    return subprocess.run([sys.executable, "-m", "cli.main", *args], capture_output=True, text=True,
                          timeout=900, env=e, cwd=home)  # Python under the VM is ~13x slower


def test_python_can_config_file_in_home_is_used(tmp_path: Path) -> None:
    ch = f"from-canrc-{uuid.uuid4().hex[:6]}"
    (tmp_path / ".canrc").write_text(f"[default]\ninterface = virtual\nchannel = {ch}\n", encoding="utf-8")
    p = _ddmr(["hil", "plant", "--duration", "0.2"], home=tmp_path)
    assert p.returncode == 0, p.stderr
    assert f"virtual '{ch}'" in p.stderr and f"interface from config file {tmp_path / '.canrc'}" in p.stderr


def test_environment_is_used_by_hil_run_and_reported(tmp_path: Path) -> None:
    p = _ddmr(["hil", "run", "--duration", "0.2", "--json", "--out", str(tmp_path / "o")], home=tmp_path,
              env={"CAN_INTERFACE": "virtual"})
    assert p.returncode == 0, p.stderr
    s = json.loads(p.stdout)
    assert s["interface"] == "virtual" and s["channel"] and s["bitrate"] is None
    assert "interface from CAN_INTERFACE" in p.stderr


def test_hil_run_interface_virtual_json(tmp_path: Path) -> None:
    p = _ddmr(["hil", "run", "--interface", "virtual", "--duration", "0.2", "--json", "--out", str(tmp_path / "o")],
              home=tmp_path)
    assert p.returncode == 0, p.stderr
    s = json.loads(p.stdout)
    assert (s["bus"], s["interface"], s["complete"]) == ("virtual", "virtual", True)
    assert s["bus_detail"].startswith(f"virtual {s['channel']}")


@pytest.mark.parametrize("args,env,needle", [
    (["hil", "plant", "--interface", "pcan"], {}, "--interface pcan"),
    (["hil", "controller", "--interface", "slcan"], {}, "needs a channel"),
    (["hil", "plant", "--interface", "nosuchcan"], {}, "--interface = 'nosuchcan'"),
    (["hil", "plant"], {"CAN_INTERFACE": "nosuchcan"}, "CAN_INTERFACE = 'nosuchcan'"),
    (["hil", "run", "--bitrate", "12"], {}, "--bitrate = 12"),
    (["faults", "--interface", "virtual", "--bitrate", "fast"], {}, "--bitrate"),
    (["hil", "plant", "--interface", "socketcan", "--channel", "ddmrcan9"], {}, "ip link set ddmrcan9 up type can bitrate"),
])
def test_cli_bus_errors_are_one_line_exit_2(tmp_path: Path, args: list[str], env: dict[str, str], needle: str) -> None:
    p = _ddmr(args, home=tmp_path, env=env)
    assert p.returncode == 2, (p.returncode, p.stderr)
    errors = [line for line in p.stderr.splitlines() if "error" in line]
    assert len(errors) == 1 and needle in errors[0], p.stderr
    assert "Traceback" not in p.stderr


# --- SocketCAN over vcan0 (in the VM: `ddmr vcan run -- python -m pytest -m vcan ...`) ----

vcan = pytest.mark.skipif(not vcan_is_up("vcan0"), reason="vcan0 is not up (`ddmr vcan run -- python -m pytest -m vcan`)")


@pytest.mark.vcan
@vcan
def test_socketcan_vcan0_via_interface_flag(tmp_path: Path) -> None:
    p = _ddmr(["hil", "run", "--interface", "socketcan", "--channel", "vcan0", "--duration", "0.05", "--json",
               "--no-plots", "--out", str(tmp_path / "o")], home=tmp_path)
    assert p.returncode == 0, p.stderr
    s = json.loads(p.stdout)
    assert (s["interface"], s["channel"], s["bitrate"], s["complete"]) == ("socketcan", "vcan0", None, True)
    assert s["bus_detail"].startswith("socketcan vcan0")


@pytest.mark.vcan
@vcan
def test_socketcan_vcan0_from_the_environment(tmp_path: Path) -> None:
    p = _ddmr(["hil", "plant", "--duration", "0.2"], home=tmp_path,
              env={"CAN_INTERFACE": "socketcan", "CAN_CHANNEL": "vcan0"})
    assert p.returncode == 0, p.stderr
    assert "socketcan vcan0" in p.stderr and "interface from CAN_INTERFACE" in p.stderr


@pytest.mark.vcan
@vcan
def test_socketcan_bitrate_on_vcan_is_not_refused() -> None:
    """vcan has no bit timing: the kernel reports none, so a --bitrate cannot be checked."""
    bus, desc = open_spec(BusSpec(interface="socketcan", channel="vcan0", bitrate=500_000))
    with bus:
        assert bus_kind(bus) == "socketcan" and "vcan0" in desc
