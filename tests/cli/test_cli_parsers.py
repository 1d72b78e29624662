"""Every `ddmr` parser: no prefix matching of long options, a "did you mean" for a misspelt
flag, and a missing python-can driver named with the extra that installs it."""

from __future__ import annotations

import argparse
import re
from collections.abc import Iterator
from pathlib import Path

import pytest

from cli.main import build_parser, main
from hil.bus import python_can_extra

CLI = Path(__file__).resolve().parents[2] / "cli"


def _walk(parser: argparse.ArgumentParser) -> Iterator[argparse.ArgumentParser]:
    yield parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in dict.fromkeys(action.choices.values()):  # aliases map to the same parser
                yield from _walk(sub)


def test_no_parser_takes_a_prefix_for_a_flag() -> None:
    parsers = list(_walk(build_parser()))
    assert len(parsers) > 30  # every subcommand, nested ones included
    assert [p.prog for p in parsers if p.allow_abbrev] == []
    # the module-level tools of cli/ build their own parser
    for path in sorted(CLI.glob("*.py")):
        for call in re.findall(r"argparse\.ArgumentParser\(([^)]*)\)", path.read_text()):
            assert "allow_abbrev=False" in call, f"{path.name}: ArgumentParser({call})"


def test_a_prefix_is_not_a_flag_and_a_misspelt_flag_gets_a_hint(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as ex:
        main(["sim", "--scenario", "line", "--duratio", "0.1"])
    assert ex.value.code == 2
    err = capsys.readouterr().err
    assert "unrecognized arguments: --duratio 0.1 (--duratio: did you mean --duration?)" in err
    # a misspelt required flag: argparse says the flag is missing; the hint names the near miss
    with pytest.raises(SystemExit) as ex:
        main(["sim", "--scenaro", "line"])
    assert ex.value.code == 2
    err = capsys.readouterr().err
    assert "the following arguments are required: --scenario (--scenaro: did you mean --scenario?)" in err
    with pytest.raises(SystemExit):
        main(["hil", "run", "--scenaro=line"])
    assert "(--scenaro: did you mean --scenario?)" in capsys.readouterr().err


def test_a_missing_python_can_driver_names_its_extra(capsys: pytest.CaptureFixture[str]) -> None:
    """--interface pcan on a machine without PEAK's driver: exit 2, one line, the extra named."""
    found = python_can_extra("pcan")
    assert found is not None and found[0] == "pcan"  # python-can's own metadata has the extra
    rc = main(["protocol", "set-node-id", "--interface", "pcan", "--channel", "PCAN_USBBUS1",
               "--node-id", "1", "--new-node-id", "2", "--timeout", "0.1"])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "Traceback" not in err
    assert "--interface pcan --channel PCAN_USBBUS1: cannot open the bus" in err
    _, packages, missing = found
    if missing:
        assert f"python-can's pcan extra is not installed ({', '.join(missing)}): pip install 'python-can[pcan]'" in err
    else:
        assert f"python-can's pcan extra ({', '.join(packages)}) is installed" in err
    assert python_can_extra("socketcan") is None  # in python-can itself: nothing to install
