"""Bad input everywhere (issue 6): scenario files, CLI arguments, the fixed-point quantizer.

Every case runs the real `ddmr` CLI in a subprocess (`python -m cli.main`) and asserts
exit code 2, no traceback, nothing on stdout, and exactly one `error:` line on stderr that
names the field, the value and the allowed range. Each case is picked to fail at
validation, before any simulation or bus run starts, so the table stays fast.
The library half checks sim.scenario.load_scenario and firmware_model's quantizer on
inputs tests/sim/test_scenario.py and tests/firmware_model/test_config.py do not cover.
"""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys
from pathlib import Path

import pytest

from common.errors import ConfigError
from firmware.fixed_controller import fixed_config, float_params
from firmware_model.config import FloatParams, quantize_config
from firmware_model.errors import FixedConfigError
from sim.scenario import SCENARIO_DIR, load_scenario

PAPER_A = (SCENARIO_DIR / "paper-a.toml").read_text()


def _paper(old: str, new: str) -> str:
    assert old in PAPER_A, old
    return PAPER_A.replace(old, new, 1)


# Crafted scenario files (name -> text, bytes, or None for a directory of that name).
FILES: dict[str, str | bytes | None] = {
    "empty.toml": "",
    "nottoml.toml": "name = [unclosed\n",
    "binary.toml": b"\xff\xfe\x00\x80name",
    "adir.toml": None,
    "adir": None,
    "nan.toml": _paper("d_m = 0.05", "d_m = nan"),
    "neginf.toml": _paper("x_m = 3.0", "x_m = -inf"),
    "bigdur.toml": _paper("duration_s = 20.0", "duration_s = 1e400"),  # TOML reads it as inf
    "wrongtype.toml": _paper("ml_kg = 2.0", 'ml_kg = "two"'),
    "date.toml": _paper("d_m = 0.05", "d_m = 1979-05-27"),
    "missing.toml": _paper("ml_kg = 2.0\n", ""),
    "unknown.toml": _paper("ml_kg = 2.0", "ml_kg = 2.0\nmass_kg = 3"),
    "range.toml": _paper("alpha_deg = 30.0", "alpha_deg = 181.0"),
    "notable.toml": _paper("[load]\nd_m = 0.05\nalpha_deg = 30.0\nml_kg = 2.0\n", "load = 5\n"),
    "eso_nan.toml": PAPER_A + "\n[gains.eso]\nbeta1_per_s = nan\n",
    "smc_bool.toml": PAPER_A + "\n[gains.smc]\nh1 = true\n",
    "supply_inf.toml": PAPER_A + "\n[drive]\nsupply_v = inf\n",
    "cpr_float.toml": PAPER_A + "\n[drive]\nencoder_cpr = 4096.0\n",
    "substeps_i64.toml": PAPER_A + "\n[rates]\nplant_substeps = 9223372036854775807\n",
    "beta1_fixed.toml": PAPER_A + "\n[gains.eso]\nbeta1_per_s = 40000.0\n",  # fine for sim, not Q15.16
}


@pytest.fixture(scope="module")
def work(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The crafted files plus `file`, a regular file used where a directory is expected."""
    d = tmp_path_factory.mktemp("bad_input")
    for name, content in FILES.items():
        p = d / name
        if content is None:
            p.mkdir()
        elif isinstance(content, bytes):
            p.write_bytes(content)
        else:
            p.write_text(content)
    (d / "file").write_text("not a directory\n")
    return d


def ddmr(args: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "cli.main", *args], cwd=cwd, capture_output=True, text=True, timeout=120
    )


def assert_user_error(p: subprocess.CompletedProcess[str], needles: tuple[str, ...]) -> None:
    assert "Traceback" not in p.stderr, p.stderr
    assert p.returncode == 2, (p.returncode, p.stderr)
    assert p.stdout == "", p.stdout
    errors = [ln for ln in p.stderr.splitlines() if "error:" in ln]
    assert len(errors) == 1, p.stderr
    for n in needles:
        assert n in errors[0], (n, errors[0])


# (argv, strings the error line must contain: field, value, allowed range)
Case = tuple[list[str], tuple[str, ...]]

SCENARIO_FILE_CASES: list[Case] = [
    (["sim", "--scenario", "empty.toml"], ("empty.toml:name", "'<missing>'", "required: a string")),
    (["sim", "--scenario", "nottoml.toml"], ("nottoml.toml", "line 1", "valid TOML")),
    (["sim", "--scenario", "binary.toml"], ("binary.toml", "'<binary>'", "a UTF-8 TOML file")),
    (["sim", "--scenario", "adir.toml"], ("scenario", "'adir.toml'", "an existing .toml file")),
    (["sim", "--scenario", "adir"], ("scenario", "'adir'", "one of disturbance, figure8")),
    (["sim", "--scenario", "no-such-scenario"], ("scenario", "'no-such-scenario'", "or a path to a .toml file")),
    (["sim", "--scenario", "nosuch.toml"], ("scenario", "'nosuch.toml'", "an existing .toml file")),
    (["sim", "--scenario", "nan.toml"], ("nan.toml:load.d_m", "= nan", "a finite number in [0.0, 1.0]")),
    (["sim", "--scenario", "neginf.toml"], ("initial.x_m", "= -inf", "[-10000.0, 10000.0]")),
    (["sim", "--scenario", "bigdur.toml"], ("bigdur.toml:duration_s", "= inf", "[0.01, 3600.0]")),
    (["sim", "--scenario", "wrongtype.toml"], ("load.ml_kg", "'two'", "[0.0, 1000.0]")),
    (["sim", "--scenario", "date.toml"], ("load.d_m", "datetime.date(1979, 5, 27)", "[0.0, 1.0]")),
    (["sim", "--scenario", "missing.toml"], ("load.ml_kg", "'<missing>'", "[0.0, 1000.0]")),
    (["sim", "--scenario", "unknown.toml"], ("load.mass_kg", "= 3", "known keys: alpha_deg, d_m, ml_kg")),
    (["sim", "--scenario", "range.toml"], ("load.alpha_deg", "181.0", "[-180.0, 180.0]")),
    (["sim", "--scenario", "notable.toml"], ("notable.toml:load", "= 5", "a TOML table")),
    (["sim", "--scenario", "eso_nan.toml"], ("gains.eso.beta1_per_s", "= nan", "(0.0, 100000.0]")),
    (["sim", "--scenario", "smc_bool.toml"], ("gains.smc.h1", "True", "(0.0, 10000.0]")),
    (["sim", "--scenario", "supply_inf.toml"], ("drive.supply_v", "= inf", "(0.0, 1000.0]")),
    (["sim", "--scenario", "cpr_float.toml"], ("drive.encoder_cpr", "4096.0", "an integer in [16, 4194304]")),
    (["sim", "--scenario", "substeps_i64.toml"], ("rates.plant_substeps", "9223372036854775807", "[1, 100]")),
    (["compare", "--scenario", "empty.toml"], ("empty.toml:name", "'<missing>'", "required")),
    (["compare", "--scenario", "beta1_fixed.toml", "--duration", "0.02", "--out", "cmp"],
     ("gains.eso.beta1_per_s", "40000.0", "[0, 32767.9999847] (Q15.16")),
    (["hil", "run", "--scenario", "beta1_fixed.toml", "--duration", "0.02", "--out", "h"],
     ("gains.eso.beta1_per_s", "40000.0", "[0, 32767.9999847] (Q15.16")),
    (["hil", "run", "--scenario", "no-such-scenario", "--duration", "0.02"], ("scenario", "'no-such-scenario'", "paper-a")),
    (["hil", "run", "--scenario", "nan.toml", "--duration", "0.02"], ("load.d_m", "nan", "[0.0, 1.0]")),
    (["sweep", "--scenario", "adir.toml", "--n", "2", "--duration", "0.02"], ("scenario", "'adir.toml'", "an existing .toml")),
    (["study", "rates", "--out", "st", "--scenario", "nottoml.toml"], ("nottoml.toml", "valid TOML")),
    (["bench", "--scenario", "no-such-scenario", "--quick", "--repeats", "1"], ("scenario", "'no-such-scenario'", "paper-a")),
]

# --duration at the numeric extremes, for every command whose --duration is a plain float.
FLOAT_DURATION_CMDS = [
    ["sim", "--scenario", "paper-a"],
    ["compare", "--scenario", "paper-a"],
    ["sweep", "--n", "2"],
    ["study", "rates", "--out", "st"],
]
DURATION_CASES: list[Case] = []
for _cmd in FLOAT_DURATION_CMDS:
    for _text, _shown in (("-1", "-1.0"), ("0", "0.0"), ("nan", "nan"), ("inf", "inf"), ("-inf", "-inf"), ("1e308", "1e+308")):
        # the --flag=value form: argparse would read a bare "-inf" as an option
        DURATION_CASES.append(([*_cmd, f"--duration={_text}"], ("--duration", _shown, "seconds in [0.01, 3600]")))
    DURATION_CASES.append(([*_cmd, "--duration", "abc"], ("--duration", "'abc'", "float")))
for _sub in ("run", "controller"):  # hil run/controller: argparse's positive finite number
    for _text in ("-1", "0", "nan", "inf", "-inf"):
        DURATION_CASES.append((["hil", _sub, f"--duration={_text}"], ("--duration", f"'{_text}'", "a positive finite number")))
DURATION_CASES += [
    (["hil", "run", "--duration", "1e308"], ("duration", "1e+308", "[0.001, 3600]")),
    (["hil", "controller", "--duration", "1e308"], ("--duration", "1e+308", "(0, 3600]")),
    (["hil", "run", "--duration", "abc"], ("--duration", "'abc'", "not a number")),
]

FLAG_CASES: list[Case] = [
    # sim / compare / hil run
    (["sim", "--scenario", "paper-a", "--controller", "pid"], ("--controller", "'pid'", "'eso-smc', 'baseline'")),
    (["sim", "--scenario", "paper-a", "--duration", "0.02", "--out", "file/x"], ("--out", "'file/x'", "a directory that can be created")),
    (["hil", "run", "--duration", "0.02", "--out", "file/x"], ("out", "'file/x'", "a directory that can be created")),
    (["hil", "run", "--mode", "fast"], ("--mode", "'fast'", "'lockstep', 'realtime'")),
    (["hil", "run", "--bus", "serial"], ("--bus", "'serial'", "'auto'")),
    # hil plant / controller timeouts (validated before the bus opens)
    (["hil", "plant", "--controller-lost-timeout", "nan"], ("controller_lost_timeout_s", "nan", "[0.001, 3600]")),
    (["hil", "plant", "--controller-lost-timeout", "inf"], ("controller_lost_timeout_s", "inf", "[0.001, 3600]")),
    (["hil", "plant", "--controller-lost-timeout", "-1"], ("--controller-lost-timeout", "-1.0", "0 (off) or a positive")),
    (["hil", "plant", "--watchdog-timeout", "1e308"], ("watchdog_timeout_s", "1e+308", "[0.001, 3600.0]")),
    (["hil", "plant", "--watchdog-timeout", "0"], ("--watchdog-timeout", "'0'", "a positive finite number")),
    (["hil", "controller", "--feedback-timeout", "1e308", "--duration", "0.01"], ("feedback_timeout_s", "1e+308", "[0.0001, 60.0]")),
    (["hil", "controller", "--safe-stop-after", "nan"], ("--safe-stop-after", "'nan'", "a positive finite number")),
    (["hil", "controller", "--startup-timeout", "1e308", "--duration", "0.01"], ("startup_timeout_s", "1e+308", "[0.01, 3600.0]")),
    # sweep: bad ranges and grid sizes
    (["sweep", "--d", "0:2", "--n", "2"], ("--d", "'0:2'", "0 <= A <= B <= 1 [m]")),
    (["sweep", "--d", "0.1:0.05", "--n", "2"], ("--d", "'0.1:0.05'", "0 <= A <= B <= 1 [m]")),
    (["sweep", "--d", "nan:0.1", "--n", "2"], ("--d", "'nan:0.1'", "0 <= A <= B <= 1 [m]")),
    (["sweep", "--d", "0:inf", "--n", "2"], ("--d", "'0:inf'", "0 <= A <= B <= 1 [m]")),
    (["sweep", "--d", "0:0.1:3", "--n", "2"], ("--d", "'0:0.1:3'", "A:B or A")),
    (["sweep", "--d", "abc", "--n", "2"], ("--d", "'abc'", "A:B or A")),
    (["sweep", "--d=", "--n", "2"], ("--d", "''", "A:B or A")),
    (["sweep", "--alpha=-200:0", "--n", "2"], ("--alpha", "'-200:0'", "-180 <= A <= B <= 180 [deg]")),
    (["sweep", "--ml=-1:2", "--n", "2"], ("--ml", "'-1:2'", "0 <= A <= B <= 1000 [kg]")),
    (["sweep", "--n", "0"], ("--n", "= 0", "an integer in [1, 100]")),
    (["sweep", "--n", "-3"], ("--n", "-3", "an integer in [1, 100]")),
    (["sweep", "--n", "100000"], ("--n", "100000", "an integer in [1, 100]")),
    (["sweep", "--n", "2.5"], ("--n", "'2.5'", "int")),
    (["sweep", "--n", "2", "--duration", "0.02", "--out", "file/x"], ("--out", "'file/x'", "a directory that can be created")),
    # study rates
    (["study", "rates", "--out", "st", "--inner-hz", "0"], ("--inner-hz", "= 0", "a positive multiple of the outer rate 100 Hz")),
    (["study", "rates", "--out", "st", "--inner-hz", "-100"], ("--inner-hz", "-100", "a positive multiple of the outer rate")),
    (["study", "rates", "--out", "st", "--inner-hz", "150"], ("--inner-hz", "150", "a positive multiple of the outer rate")),
    (["study", "rates", "--out", "st", "--inner-hz", "100000000"], ("rates.inner_hz", "100000000", "[1, 100000]")),
    (["study", "rates", "--out", "st", "--inner-hz", "abc"], ("--inner-hz", "'abc'", "int")),
    (["study", "rates", "--out", "st", "--cpr", "0"], ("--cpr", "= 0", "an integer in [16, 4194304]")),
    (["study", "rates", "--out", "st", "--cpr", "99999999"], ("--cpr", "99999999", "[16, 4194304]")),
    (["study", "rates", "--out", "file/x", "--inner-hz", "1000", "--cpr", "4096", "--duration", "0.02"],
     ("--out", "'file/x'", "a directory that can be created")),
    # protocol
    (["protocol", "export", "--out", "file/sub"], ("--out", "'file/sub'", "a writable directory")),
    (["protocol", "export", "--out", "file"], ("--out", "'file'", "a writable directory")),
    (["protocol", "export", "--out", "pe", "--node-id", "64"], ("node_id", "64", "an integer in [0, 63]")),
    (["protocol", "export", "--out", "pe", "--node-id", "-1"], ("node_id", "-1", "an integer in [0, 63]")),
    (["hil", "run", "--node-id", "64"], ("--node-id", "64", "an integer in [0, 63]")),
    (["hil", "plant", "--node-id", "-1"], ("--node-id", "-1", "an integer in [0, 63]")),
    (["compare", "--scenario", "paper-a", "--max-position-deviation-mm", "nan"], ("--max-position-deviation-mm", "nan", ">= 0")),
    (["protocol", "export", "--out", "pe", "--node-id", "abc"], ("--node-id", "'abc'", "int")),
    (["protocol", "busload", "--inner-hz", "0"], ("protocol.inner_hz", "= 0", "an integer in [1, 10000]")),
    (["protocol", "busload", "--inner-hz", "99999999"], ("protocol.inner_hz", "99999999", "[1, 10000]")),
    (["protocol", "busload", "--heartbeat-hz", "-3"], ("protocol.status_hz", "-3", "an integer in [1, 1000]")),
    (["protocol", "freshness-bound", "--measure-frames", "-1"], ("--measure-frames", "-1", "an integer in [0, 10000000]")),
    (["protocol", "freshness-bound", "--measure-frames", "99999999"], ("--measure-frames", "99999999", "[0, 10000000]")),
    (["protocol", "freshness-bound", "--measure-frames", "x"], ("--measure-frames", "'x'", "int")),
    # faults (checked before the matrix runs)
    (["faults", "--seed", "-1"], ("--seed", "-1", "an integer in [0, 2^32)")),
    (["faults", "--seed", str(2**32)], ("--seed", str(2**32), "an integer in [0, 2^32)")),
    (["faults", "--seed", "1.5"], ("--seed", "'1.5'", "int")),
    (["faults", "--only", "no_such_fault"], ("--only", "'no_such_fault'", "one of loss_5pct")),
    (["faults", "--only", "loss_5pct", "--out", "file/x"], ("--out", "'file/x'", "a directory that can be created")),
    # bench
    (["bench", "--repeats", "0"], ("repeats", "= 0", "an integer in [1, 1000]")),
    (["bench", "--repeats", "-5"], ("repeats", "-5", "an integer in [1, 1000]")),
    (["bench", "--quick", "--repeats", "1001"], ("repeats", "1001", "an integer in [1, 1000]")),
    (["bench", "--repeats", "abc"], ("--repeats", "'abc'", "int")),
    (["bench", "--quick", "--markdown-out", "no-such-dir/x.md"], ("--markdown-out", "'no-such-dir/x.md'", "a file in an existing directory")),
    # vcan run (checked before anything is run or booted)
    (["vcan", "run", "--timeout", "-1", "--", "true"], ("--timeout", "-1.0", "seconds > 0")),
    (["vcan", "run", "--timeout", "0", "--", "true"], ("--timeout", "0.0", "seconds > 0")),
    (["vcan", "run", "--timeout", "nan", "--", "true"], ("--timeout", "nan", "seconds > 0")),
    (["vcan", "run", "--timeout", "inf", "--", "true"], ("--timeout", "inf", "a finite number of seconds > 0")),
    (["vcan", "run", "--timeout", "abc", "--", "true"], ("--timeout", "'abc'", "float")),
    (["vcan", "run", "--timeout", "5"], ("CMD", "''", "a command after `--`")),
    (["vcan", "run", "--env", "1BAD", "--", "true"], ("--env", "'1BAD'", "NAME or NAME=VALUE")),
    (["vcan", "run", "--channel", "bad name!", "--", "true"], ("channel", "'bad name!'", "max 15 chars")),
    # demo
    (["demo", "--out", "file/x"], ("--out", "'file/x'", "a directory that can be created")),
]


def _ids(cases: list[Case]) -> list[str]:
    return [" ".join(argv) for argv, _ in cases]


@pytest.mark.parametrize(("argv", "needles"), SCENARIO_FILE_CASES, ids=_ids(SCENARIO_FILE_CASES))
def test_bad_scenario_file_via_cli(work: Path, argv: list[str], needles: tuple[str, ...]) -> None:
    assert_user_error(ddmr(argv, work), needles)


@pytest.mark.parametrize(("argv", "needles"), DURATION_CASES, ids=_ids(DURATION_CASES))
def test_duration_extremes_via_cli(work: Path, argv: list[str], needles: tuple[str, ...]) -> None:
    assert_user_error(ddmr(argv, work), needles)


@pytest.mark.parametrize(("argv", "needles"), FLAG_CASES, ids=_ids(FLAG_CASES))
def test_bad_flag_via_cli(work: Path, argv: list[str], needles: tuple[str, ...]) -> None:
    assert_user_error(ddmr(argv, work), needles)


def test_failed_validation_writes_nothing(work: Path) -> None:
    """A rejected run must not leave a half-made output directory behind."""
    p = ddmr(["study", "rates", "--out", "st-nothing", "--inner-hz", "150"], work)
    assert_user_error(p, ("--inner-hz", "150"))
    assert not (work / "st-nothing").exists()


# --- library level: sim.scenario.load_scenario ------------------------------------------------


@pytest.mark.parametrize(
    ("text", "field", "value_text", "allowed_text"),
    [
        ("", "bad.toml:name", "<missing>", "required: a string"),
        ('name = 5\n' + PAPER_A.split("\n", 4)[4], "bad.toml:name", "5", "a string"),
        ("gains = 5\n" + PAPER_A, "bad.toml:gains", "5", "a TOML table"),
        (_paper("[load]\nd_m = 0.05\nalpha_deg = 30.0\nml_kg = 2.0\n", "load = [1, 2]\n"), "bad.toml:load", "[1, 2]", "a TOML table"),
        (_paper('kind = "circle"', "kind = 3"), "bad.toml:trajectory.kind", "3", "one of circle, line, figure8"),
        (_paper("v_mps = 0.4", "v_mps = -inf"), "bad.toml:trajectory.v_mps", "-inf", "[0.01, 5.0]"),
        (_paper("theta0_deg = 15.0", "theta0_deg = true"), "bad.toml:initial.theta0_deg", "True", "[-360.0, 360.0]"),
        (_paper("d_m = 0.05", "d_m = 1979-05-27T07:32:00Z"), "bad.toml:load.d_m", "datetime", "[0.0, 1.0]"),
        (PAPER_A + "\n[gains.eso]\nbeta1_per_s = nan\n", "bad.toml:gains.eso.beta1_per_s", "nan", "(0.0, 100000.0]"),
        (PAPER_A + "\n[gains.kinematic]\nk1_per_s = -inf\n", "bad.toml:gains.kinematic.k1_per_s", "-inf", "(0.0, 1000.0]"),
        (PAPER_A + '\n[gains.smc]\nh3 = "0.1"\n', "bad.toml:gains.smc.h3", "'0.1'", "[0.0, 1000.0]"),
        (PAPER_A + "\n[gains.baseline]\nkp_v_per_radps = [3.0]\n", "bad.toml:gains.baseline.kp_v_per_radps", "[3.0]", "[0.0, 1000.0]"),
        (PAPER_A + "\n[robot]\nr_m = inf\n", "bad.toml:robot.r_m", "inf", "(0.0, 2.0]"),
        (PAPER_A + "\n[robot]\nmu = -0.0001\n", "bad.toml:robot.mu", "-0.0001", "[0.0, 1.0]"),
        (PAPER_A + "\n[rates]\nouter_hz = 0\n", "bad.toml:rates.outer_hz", "0", "[1, 10000]"),
        (PAPER_A + "\n[rates]\ninner_hz = true\n", "bad.toml:rates.inner_hz", "True", "an integer in [1, 100000]"),
        (PAPER_A + "\n[drive]\nencoder_cpr = 4194305\n", "bad.toml:drive.encoder_cpr", "4194305", "[16, 4194304]"),
        (PAPER_A + "\n[drive]\nfriction_smoothing_radps = 0.0\n", "bad.toml:drive.friction_smoothing_radps", "0.0", "(0.0, 10.0]"),
        (PAPER_A + "\n[drive]\nsupply_v = nan\n", "bad.toml:drive.supply_v", "nan", "(0.0, 1000.0]"),
        (PAPER_A + '\n[disturbance]\nkind = "wheel-torque-sine"\namplitude_nm = 1.0\nfrequency_hz = inf\nstart_s = 0.0\n',
         "bad.toml:disturbance.frequency_hz", "inf", "[0.0, 1000.0]"),
        (PAPER_A + '\n[disturbance]\nkind = "step"\n', "bad.toml:disturbance.kind", "'step'", "one of wheel-torque-sine"),
        (PAPER_A + "\n[load_step]\n", "bad.toml:load_step.t_s", "<missing>", "[0.0, 20.0]"),
    ],
)
def test_load_scenario_names_field_value_and_range(
    tmp_path: Path, text: str, field: str, value_text: str, allowed_text: str
) -> None:
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(ConfigError) as ei:
        load_scenario(p)
    err = ei.value
    assert err.field == field
    msg = str(err)
    assert field in msg and value_text in msg and allowed_text in msg, msg


def test_load_scenario_directory_binary_and_missing_path(tmp_path: Path) -> None:
    d = tmp_path / "dir.toml"
    d.mkdir()
    with pytest.raises(ConfigError, match=r"scenario = '.*dir\.toml' is invalid: allowed an existing \.toml file"):
        load_scenario(d)
    b = tmp_path / "bin.toml"
    b.write_bytes(b"name = \"\xff\"\n")
    with pytest.raises(ConfigError, match=r"bin\.toml = '<binary>' is invalid: allowed a UTF-8 TOML file"):
        load_scenario(b)
    with pytest.raises(ConfigError, match=r"allowed an existing \.toml file"):
        load_scenario(tmp_path / "absent.toml")


# --- library level: the fixed-point quantizer ---------------------------------------------------

PAPER_FP: FloatParams = float_params(load_scenario("paper-a"))


@pytest.mark.parametrize(
    ("name", "value", "path", "allowed_text"),
    [
        ("alpha_rad", math.nan, "load.alpha_rad", "a finite angle"),
        ("alpha_rad", math.inf, "load.alpha_rad", "a finite angle"),
        ("alpha_rad", -math.inf, "load.alpha_rad", "a finite angle"),
        ("r_m", math.nan, "robot.r_m", "> 0"),
        ("r_m", math.inf, "robot.r_m", "> 0"),
        ("r_m", 1e300, "robot.r_m", "between 2^-31 and 2^38"),
        ("b_m", 0.0, "robot.b_m", "> 0"),
        ("b_m", math.inf, "robot.b_m", "> 0"),
        ("encoder_cpr", 0, "drive.encoder_cpr", "> 0"),
        ("supply_v", math.nan, "drive.supply_v", "[0, 511]"),
        ("supply_v", -1.0, "drive.supply_v", "[0, 511]"),
        ("k1_per_s", -1.0, "gains.kinematic.k1_per_s", "[0, 1023.99999952]"),
        ("k3_per_m", math.inf, "gains.kinematic.k3_per_m", "[0, 1023.99999952]"),
        ("h3", 1e4, "gains.smc.h3", "[0, 2047.99999905] (Q11.20"),
        ("eso_delta", math.inf, "gains.eso.delta", "[0.0001, 10]"),
        ("b0_v", math.nan, "nominal_b0[0] (from robot.*)", "> 0"),
        ("b0_w", math.inf, "nominal_b0[1] (from robot.*)", "> 0"),
        ("b0_v", 1e-12, "nominal_b0[0] (from robot.*)", "1/b0_v = 1e+12 in [0, 127.99999994]"),
        ("inner_hz", 0, "rates.inner_hz", "an integer >= 2"),
    ],
)
def test_quantizer_rejects_unfit_values_naming_them(name: str, value: float, path: str, allowed_text: str) -> None:
    with pytest.raises(FixedConfigError) as ei:
        quantize_config(dataclasses.replace(PAPER_FP, **{name: value}))  # type: ignore[arg-type]
    err = ei.value
    assert err.field == path
    msg = str(err)
    assert path in msg and repr(value) in msg and allowed_text in msg, msg


@pytest.mark.parametrize(
    ("section", "key", "value", "path", "allowed_text"),
    [
        ("gains.smc", "h1", "5000.0", "gains.smc.h1", "(Q10.21"),
        ("gains.smc", "integral_limit", "20.0", "gains.smc.integral_limit", "(Q4.27"),
        ("gains.eso", "beta2_per_s2", "5e6", "gains.eso.beta2_per_s2", "beta2 T"),
        ("gains.eso", "sigma", "0.5", "gains.eso.sigma", "sigma = 0.25 only"),
        ("drive", "supply_v", "600.0", "drive.supply_v", "[0, 511]"),
        ("robot", "M1_nm_per_v", "0.001", "nominal_b0[0] (from robot.*)", "1/b0_v"),
    ],
)
def test_scenario_legal_but_unfit_for_fixed_point_is_a_config_error(
    tmp_path: Path, section: str, key: str, value: str, path: str, allowed_text: str
) -> None:
    """Values sim accepts but the firmware's Q formats cannot hold: ConfigError, not a wrap."""
    p = tmp_path / "fx.toml"
    p.write_text(PAPER_A + f"\n[{section}]\n{key} = {value}\n")
    sc = load_scenario(p)  # legal for the float reference
    with pytest.raises(ConfigError) as ei:
        fixed_config(sc)
    assert ei.value.field == path
    msg = str(ei.value)
    assert path in msg and allowed_text in msg and "fixed-point firmware" in msg, msg
