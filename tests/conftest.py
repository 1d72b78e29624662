"""Session-wide fixtures: the network guard, the bus-leak check, the C firmware built once.

The network guard (tests/netguard/sitecustomize.py): every test runs with an audit hook that refuses IP traffic to anything but loopback, in
this process and, through PYTHONPATH, in every Python process it starts; a refusal
anywhere fails the test that caused it (read from the shared log after each test).

The bus-leak check (tests/busleak.py): every test fails that leaves a python-can bus open.

`art`, `lib`: the C firmware built once per session (real gcc, real make) and loaded.
"""

from __future__ import annotations

import ctypes
import os
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest

from firmware import cbind, cbuild

_GUARD_DIR = Path(__file__).resolve().parent / "netguard"
_fd, _LOG = tempfile.mkstemp(prefix="ddmr-netguard-", suffix=".log")
os.close(_fd)
os.environ["DDMR_NET_GUARD_LOG"] = _LOG
os.environ["PYTHONPATH"] = os.pathsep.join(
    [str(_GUARD_DIR), *([os.environ["PYTHONPATH"]] if os.environ.get("PYTHONPATH") else [])]
)
sys.path.insert(0, str(_GUARD_DIR))
import sitecustomize as netguard  # noqa: E402  (the guard; its folder was just put on the path)
from busleak import no_bus_left_open, virtual_channel  # noqa: E402, F401  (fixtures for every test)

netguard.install()


guard_log_size = netguard.log_size
guard_refusals_since = netguard.refusals_since


_checked = [0]  # log offset up to which refusals were reported


def _report(phase: str) -> None:
    size = guard_log_size()
    if size < _checked[0]:  # guard_forget() ran: the test checked its own refusals
        _checked[0] = size
        return
    refused = guard_refusals_since(_checked[0])
    _checked[0] = size
    if refused:
        more = f" (+{len(refused) - 5} more)" if len(refused) > 5 else ""
        pytest.fail(f"network guard ({phase}): " + "; ".join(refused[:5]) + more, pytrace=False)


@pytest.hookimpl(wrapper=True)
def pytest_runtest_call(item: pytest.Item) -> Iterator[None]:
    _checked[0] = guard_log_size()
    result = yield
    _report("test")  # the test itself fails, even when its code swallowed the error
    return result


@pytest.fixture(autouse=True)
def _no_network() -> Iterator[None]:
    """What fixtures' set-up and teardown refused (an error of the test)."""
    _report("set-up")
    yield
    _report("teardown")


def pytest_unconfigure(config: pytest.Config) -> None:
    try:
        os.unlink(_LOG)
    except OSError:
        pass



@pytest.fixture(scope="session")
def art() -> cbuild.Artefacts:
    return cbuild.build(("host",))


@pytest.fixture(scope="session")
def lib(art: cbuild.Artefacts) -> ctypes.CDLL:
    return cbind.load_library(art.host_lib)
