"""`ddmr params` as a process against a real controller node on the host-only Unix hub
(hil.unixbus): get, set (a refused word, a commit), push, and the exit codes."""

from __future__ import annotations

import contextlib
import json
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest

from firmware.fixed_controller import fixed_config
from firmware_model.params import PARAM_IDS, config_to_words, params_crc
from hil.controller_node import ControllerNode, ControllerNodeConfig, make_node_controller
from hil.unixbus import HubThread, UnixHubBus
from sim.scenario import load_scenario

REPO = Path(__file__).resolve().parents[2]


@contextlib.contextmanager
def controller_on_hub(tmp_path: Path) -> Iterator[tuple[ControllerNode, str]]:
    path = str(tmp_path / "hub.sock")
    with HubThread(path):
        bus = UnixHubBus(path)
        sc = load_scenario("paper-a")
        node = ControllerNode(sc, bus, make_node_controller("fixed", sc), ControllerNodeConfig(startup_timeout_s=120.0))
        stop = threading.Event()
        t = threading.Thread(target=node.run, args=(stop,), daemon=True)
        t.start()
        try:
            yield node, path
        finally:
            stop.set()
            t.join(timeout=10.0)
            bus.shutdown()


def ddmr(path: str, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "cli.main", "params", *args, "--interface", "unix_hub", "--channel", path, "--json"],
        capture_output=True, text=True, cwd=REPO, timeout=120,
    )


def test_get_set_commit_and_push(tmp_path: Path) -> None:
    with controller_on_hub(tmp_path) as (node, path):
        r = ddmr(path, "get")
        assert r.returncode == 0, r.stderr
        out = json.loads(r.stdout)
        words = [row["value"] for row in out["words"]]
        assert words == config_to_words(fixed_config(load_scenario("paper-a")))
        assert out["signature"] == node.params.stats.signature
        k1 = words[PARAM_IDS["k1_q21"]]
        r = ddmr(path, "set", f"k1_q21={k1 + 1000}", "--commit")
        assert r.returncode == 0, r.stderr
        out = json.loads(r.stdout)
        want = list(words)
        want[PARAM_IDS["k1_q21"]] = k1 + 1000
        assert out["committed"] and out["signature"] == params_crc(want) == node.params.stats.signature
        assert node.controller.config.k1_q21 == k1 + 1000  # type: ignore[attr-defined]
        r = ddmr(path, "push", "paper-b")
        assert r.returncode == 0, r.stderr
        want = config_to_words(fixed_config(load_scenario("paper-b")))
        assert json.loads(r.stdout)["signature"] == params_crc(want) == node.stats.param_signature


def test_bad_input_exits_2_and_a_refusal_exits_1(tmp_path: Path) -> None:
    with controller_on_hub(tmp_path) as (node, path):
        r = ddmr(path, "set", "no_such=1")
        assert r.returncode == 2 and "NAME" in r.stderr and "no_such" in r.stderr and "Traceback" not in r.stderr
        r = ddmr(path, "set", "kv.lsh=9")
        assert r.returncode == 2 and "kv.lsh" in r.stderr and "[0, 7]" in r.stderr
        # each word in range, the pair refused by the controller's configuration check (code 3: kv)
        r = ddmr(path, "set", "kv.lsh=3", "kv.rsh=5", "--commit")
        assert r.returncode == 1 and "configuration check (code 3)" in r.stderr, r.stderr
        assert node.params.stats.commits == 0


@pytest.mark.timeout(60)
def test_no_controller_exits_1_with_the_reason(tmp_path: Path) -> None:
    path = str(tmp_path / "hub.sock")
    with HubThread(path):
        r = subprocess.run(
            [sys.executable, "-m", "cli.main", "params", "get", "--interface", "unix_hub", "--channel", path,
             "--timeout", "0.5"], capture_output=True, text=True, cwd=REPO, timeout=60,
        )
    assert r.returncode == 1 and "no controller answered" in r.stderr and "Traceback" not in r.stderr
