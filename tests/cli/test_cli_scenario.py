"""`ddmr scenario new/check`, misplaced and near-miss keys, near-miss flags with the subcommand's usage."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from cli.main import main

ROOT = Path(__file__).resolve().parents[2]
BOX = str(ROOT / "sim" / "scenarios" / "examples" / "box-12v.toml")  # the newcomer's robot (docs/SCENARIOS.md)


def _ddmr(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "cli.main", *args], cwd=ROOT, capture_output=True, text=True)


def test_new_then_check(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["scenario", "new"]) == 0
    text = capsys.readouterr().out
    p = tmp_path / "mine.toml"
    p.write_text(text, encoding="utf-8")
    assert main(["scenario", "check", str(p), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["feasible"] is True and out["warnings"] == []
    assert out["b0"] == pytest.approx([1.159, 8.231], rel=1e-3)
    assert out["top_wheel_speed_radps"] == pytest.approx(16.0)
    assert out["demanded_wheel_speed_radps"] == pytest.approx(4.163, rel=1e-3)


def test_check_box_12v_text_and_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["scenario", "check", BOX]) == 0
    text = capsys.readouterr().out
    assert "verdict: feasible" in text
    assert "inner rate for this encoder: 200 Hz" in text
    assert text.count("warning: ") == 2
    assert main(["scenario", "check", BOX, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert {"feasible", "warnings", "b0", "top_wheel_speed_radps", "demanded_wheel_speed_radps"} <= set(out)
    assert out["top_wheel_speed_radps"] == pytest.approx(8.0)


def test_check_infeasible_exits_1(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    main(["scenario", "new", "--from", BOX])
    p = tmp_path / "slow.toml"
    p.write_text(capsys.readouterr().out.replace("supply_v = 12.0", "supply_v = 6.0"), encoding="utf-8")
    assert main(["scenario", "check", str(p), "--json"]) == 1
    out = json.loads(capsys.readouterr().out)
    assert out["feasible"] is False
    assert any(w.startswith("infeasible trajectory") for w in out["warnings"])


def _with(tmp_path: Path, old: str, new: str) -> Path:
    text = Path(BOX).read_text()
    assert old in text
    p = tmp_path / "bad.toml"
    p.write_text(text.replace(old, new), encoding="utf-8")
    return p


@pytest.mark.parametrize(
    ("old", "new", "needle"),
    [
        ("[drive]\nsupply_v = 12.0", "supply_v = 12.0\n[drive]", "supply_v belongs in [drive]"),
        ("I1_kgm2 = 0.18", "I1_kgm2 = 0.18\nencoder_cpr = 8192", "encoder_cpr belongs in [drive]"),
        ("m1_kg = 6.0", "m1_kgs = 6.0", "did you mean m1_kg"),
        ("[drive]", "[eso]\nbeta1_per_s = 300.0\n[drive]", "did you mean [gains.eso]"),
        ("I1_kgm2 = 0.18", "I1_kgm2 = 0.18\nM1_nm_per_v = 0.64", "not both"),
        ("gear_ratio = 30.0\n", "", "motor.gear_ratio = '<missing>'"),
    ],
)
def test_bad_keys_say_where(tmp_path: Path, old: str, new: str, needle: str) -> None:
    r = _ddmr("scenario", "check", str(_with(tmp_path, old, new)))
    assert r.returncode == 2
    assert needle in r.stderr
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize(
    ("args", "usage", "hint"),
    [
        (["sim", "--scenario", "paper-a", "--durration", "1"], "usage: ddmr sim ", "did you mean --duration?"),
        (["study", "rates", "--out", "x", "--cprr", "5"], "usage: ddmr study rates ", "did you mean --cpr?"),
        (["hil", "run", "--scenaro", "paper-a"], "usage: ddmr hil run ", "did you mean --scenario?"),
        (["scenario", "check", "paper-a", "--jsn"], "usage: ddmr scenario check ", "did you mean --json?"),
        (["scenaro", "new"], "usage: ddmr ", "did you mean scenario?"),
    ],
)
def test_bad_flags_print_the_subcommands_usage(args: list[str], usage: str, hint: str) -> None:
    r = _ddmr(*args)
    assert r.returncode == 2
    assert r.stderr.startswith(usage)
    assert hint in r.stderr


def test_sim_prints_and_records_the_warnings(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sim", "--scenario", BOX, "--duration", "6", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert any(w.startswith("poor encoder/rate pairing") for w in out["warnings"])
    assert main(["sim", "--scenario", BOX, "--duration", "6"]) == 0
    text = capsys.readouterr().out
    assert text.count("\nwarning: ") == len(out["warnings"])
    assert main(["sim", "--scenario", "paper-a", "--duration", "6", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["warnings"] == []


def test_a_reader_that_goes_away_is_exit_141_without_a_traceback() -> None:
    """`ddmr scenario check paper-a | head -0`: the pipe's read end is closed before ddmr
    writes, so its first print meets EPIPE."""
    proc = subprocess.Popen([sys.executable, "-m", "cli.main", "scenario", "check", "paper-a"], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.close()
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) == 141
    assert "Traceback" not in err and "BrokenPipe" not in err, err
