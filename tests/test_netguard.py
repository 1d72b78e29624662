"""The network guard itself (tests/netguard/sitecustomize.py, installed by conftest.py):
it refuses IP traffic to anything but loopback in the test process and in its children,
and what it refuses is logged so a test that swallowed the error still fails."""

from __future__ import annotations

import socket
import subprocess
import sys

import pytest
import sitecustomize as netguard  # tests/netguard, put on the path by tests/conftest.py


# the verdict alone, on a stand-in socket object: no socket is opened for these addresses
@pytest.mark.parametrize(("event", "family", "address", "allowed"), [
    ("socket.bind", socket.AF_INET, ("127.0.0.1", 0), True),
    ("socket.bind", socket.AF_INET, ("127.8.9.10", 0), True),
    ("socket.connect", socket.AF_INET6, ("::1", 8786, 0, 0), True),
    ("socket.connect", socket.AF_INET, ("localhost", 8786), True),
    ("socket.connect", socket.AF_INET6, ("::ffff:127.0.0.1", 1, 0, 0), True),
    ("socket.bind", socket.AF_INET, ("", 5000), False),  # all interfaces
    ("socket.bind", socket.AF_INET, ("0.0.0.0", 5000), False),
    ("socket.bind", socket.AF_INET6, ("::", 5000, 0, 0), False),
    ("socket.sendto", socket.AF_INET, ("239.74.163.2", 43113), False),  # udp_multicast's group
    ("socket.connect", socket.AF_INET, ("8.8.8.8", 80), False),
    ("socket.connect", socket.AF_INET, ("192.168.1.7", 80), False),
    ("socket.connect", socket.AF_INET, ("example.com", 80), False),  # names are not resolved
    ("socket.sendmsg", socket.AF_INET6, ("ff02::1", 9, 0, 0), False),
    ("socket.connect", socket.AF_UNIX, "/tmp/bus.sock", True),  # not IP
])
def test_verdict(event: str, family: int, address: object, allowed: bool) -> None:
    class Sock:
        pass

    s = Sock()
    s.family = family  # type: ignore[attr-defined]
    assert (netguard.verdict(event, (s, address)) is None) == allowed


def test_refuses_a_real_socket_in_this_process_and_logs_it() -> None:
    """A bind to an address that is not this host's (TEST-NET-1): refused by the guard; were
    the guard broken, the kernel would refuse it too (EADDRNOTAVAIL, another error), so
    this test sends nothing and binds nothing whatever happens."""
    offset = netguard.log_size()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        with pytest.raises(netguard.NetworkGuardError, match="only loopback"):
            s.bind(("192.0.2.1", 0))
        s.bind(("127.0.0.1", 0))  # loopback still works
    refused = netguard.refusals_since(offset)
    netguard.forget()
    assert len(refused) == 1 and "socket.bind to ('192.0.2.1', 0)" in refused[0]


def test_udp_multicast_bus_is_refused() -> None:
    """The bus that used to carry the process-kill cases: its set-up never gets a socket
    onto the host's interface. Run in a child inside a loopback-only network namespace, so
    that a broken guard still could not put its group join on the host's network."""
    code = ("import can\n"
            "try:\n    can.Bus(interface='udp_multicast', channel='239.74.163.2', port=43113)\n"
            "except Exception as e:\n    print('refused', type(e).__name__)\nelse:\n    print('opened')\n")
    offset = netguard.log_size()
    out = subprocess.run(["unshare", "-n", "sh", "-c", 'ip link set lo up && exec "$@"', "sh", sys.executable,
                          "-c", code], capture_output=True, text=True, timeout=120)
    if out.returncode != 0 and "unshare" in out.stderr:
        pytest.skip(f"no network namespace here (needs root): {out.stderr.strip()[:120]}")
    refused = netguard.refusals_since(offset)
    netguard.forget()
    assert out.stdout.startswith("refused"), out.stdout + out.stderr
    assert refused, "udp_multicast set up a socket the guard did not see"


def test_child_processes_carry_the_guard() -> None:
    offset = netguard.log_size()
    code = ("import socket\n"
            "s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)\n"
            "try:\n    s.connect(('192.0.2.1', 9))\nexcept OSError as e:\n    print(type(e).__name__)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    refused = netguard.refusals_since(offset)
    netguard.forget()
    assert out.stdout.strip() == "NetworkGuardError", out.stderr
    assert len(refused) == 1 and "192.0.2.1" in refused[0]


def test_a_test_that_swallows_the_refusal_still_fails(tmp_path) -> None:
    """The conftest's fixture fails a test from the log, not from the exception."""
    import os
    from pathlib import Path

    tests_dir = Path(__file__).resolve().parent
    (tmp_path / "test_sneaky.py").write_text(
        "import socket\n\n\ndef test_sneaky():\n"
        "    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)\n"
        "    try:\n        s.connect(('192.0.2.1', 9))\n"
        "    except OSError:\n        pass\n    s.close()\n\n\n"
        "def test_loopback_is_fine():\n"
        "    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:\n"
        "        s.sendto(b'x', ('127.0.0.1', 9))\n", encoding="utf-8")
    env = dict(os.environ, PYTHONPATH=str(tests_dir))
    out = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "conftest", "-p", "no:cacheprovider",
                          "--rootdir", str(tmp_path), str(tmp_path / "test_sneaky.py")],
                         capture_output=True, text=True, timeout=120, env=env, cwd=tmp_path)
    assert "1 failed, 1 passed" in out.stdout, out.stdout + out.stderr
    assert "network guard (test): pid" in out.stdout and "192.0.2.1" in out.stdout
