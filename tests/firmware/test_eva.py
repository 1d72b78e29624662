"""Frama-C Eva proves the controller's integer code free of runtime errors (firmware.eva):
0 alarms over every quantizer configuration, start and tick input of the harness; the only
unproven properties are the two documented contract postconditions, which the exhaustive
checker firmware/proof/fm_contract_check.c verifies; and the check can fail (a fal without
its |e| clamp gives alarms)."""

from __future__ import annotations

import shutil
import subprocess
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from firmware import eva

pytestmark = pytest.mark.skipif(shutil.which("frama-c") is None, reason="frama-c not installed")

# Measured 92.2 % (Frama-C 25, 24 ticks, precision 1); the rest is mostly fm_config_check's
# refusals, unreachable with the harness's in-range configurations.
COVERAGE_FLOOR_PCT = 90.0

# The contract postconditions Eva uses but cannot prove (see fm_qsqrt.c / fm_qsqrt.h).
EXPECTED_UNPROVEN = ("function isqrt_u32_hi: postcondition", "function q29_root4_q24: postcondition")


# Measured (Frama-C 25, 2-core machine): params 92.6 % (6 requests, 4 ticks; fm_config_check's
# refusals and the motors-off tick of a refused configuration stay unreached, since only
# a committed configuration is bound); drive 98.6 % (the unbounded step loop).
PARAMS_COVERAGE_FLOOR_PCT = 90.0
DRIVE_COVERAGE_FLOOR_PCT = 97.0
REFSTREAM_COVERAGE_FLOOR_PCT = 95.0  # 98.7 % measured


@pytest.fixture(scope="module")
def all_results() -> dict[str, eva.EvaResult]:
    """Every target at once, two at a time (each frama-c is one process, one core)."""
    with ThreadPoolExecutor(max_workers=2) as pool:
        futures = {t: pool.submit(eva.run_eva, target=t) for t in ("drive", "core", "params", "refstream")}
        return {t: f.result() for t, f in futures.items()}


@pytest.fixture(scope="module")
def result(all_results: dict[str, eva.EvaResult]) -> eva.EvaResult:
    return all_results["core"]


@pytest.mark.slow
def test_no_alarm(result: eva.EvaResult) -> None:
    assert result.alarms == 0, "\n".join(result.alarm_lines)
    assert result.alarm_lines == ()
    assert result.ticks == eva.DEFAULT_TICKS and result.precision == eva.DEFAULT_PRECISION
    assert result.frama_c_version


@pytest.mark.slow
def test_functions_and_coverage(result: eva.EvaResult) -> None:
    for name in ("fm_init", "fm_reset", "fm_tick", "fm_step", "fm_outer", "fm_eso_update", "fm_smc_update",
                 "fm_pll_update", "q29_fal_q24", "q29_root4_q24", "isqrt_u64", "isqrt_u64_body",
                 "isqrt_u32_hi", "fm_clz32", "fm_clz64", "q30_sin", "q30_cos", "q30_sin_quarter"):
        assert name in result.functions_analysed, name
    assert result.coverage_pct >= COVERAGE_FLOOR_PCT


@pytest.mark.slow
def test_only_the_documented_hypotheses(result: eva.EvaResult) -> None:
    """Every other ACSL property (requires, asserts, the other ensures) is proven valid."""
    assert len(result.unproven) == len(EXPECTED_UNPROVEN), result.unproven
    for want in EXPECTED_UNPROVEN:
        assert any(want in line and "status unknown" in line for line in result.unproven), (want, result.unproven)


@pytest.mark.slow
def test_broken_fal_is_caught(tmp_path: Path) -> None:
    """The same harness over a fal whose |e| is a plain negation (no q32_sat_abs): Eva must
    flag -INT32_MIN (2 ticks reach the SMC's fal)."""
    src = (eva.FIRMWARE_DIR / "src" / "fm_qfal.c").read_text(encoding="utf-8")
    clamp = "int32_t m = q32_sat_abs(e);"
    assert clamp in src
    broken = tmp_path / "fm_qfal_broken.c"
    broken.write_text(src.replace(clamp, "int32_t m = e < 0 ? -e : e;"), encoding="utf-8")
    res = eva.run_eva(ticks=2, replace_sources={"src/fm_qfal.c": broken})
    assert res.alarms > 0
    assert any("fm_qfal_broken.c" in line and "signed overflow" in line for line in res.alarm_lines), res.alarm_lines


def test_bad_arguments() -> None:
    with pytest.raises(eva.EvaError):
        eva.run_eva(ticks=0)
    with pytest.raises(eva.EvaError, match="not core sources"):
        eva.run_eva(replace_sources={"src/nope.c": Path("x.c")})
    with pytest.raises(eva.EvaError, match="target"):
        eva.run_eva(target="nope")
    with pytest.raises(eva.EvaError):
        eva.run_eva(target="drive", ticks=-1)
    with pytest.raises(eva.EvaError, match="not core sources"):
        eva.run_eva(target="drive", replace_sources={"src/fm_qfal.c": Path("x.c")})


@pytest.mark.slow
def test_params_no_alarm(all_results: dict[str, eva.EvaResult]) -> None:
    """fm_params_init from any harness configuration, 6 requests of any kind with any
    arguments, then the committed configuration bound and 4 ticks run with it: 0 alarms,
    and the only unproven properties are among the documented contract postconditions."""
    res = all_results["params"]
    assert res.target == "params" and res.ticks == eva.DEFAULT_PARAM_TICKS
    assert res.alarms == 0, "\n".join(res.alarm_lines)
    for name in ("fm_params_init", "fm_params_read", "fm_params_write", "fm_params_discard", "fm_params_commit",
                 "fm_params_crc", "fm_param_bounds", "fm_config_to_words", "fm_config_from_words",
                 "fm_config_check", "fm_init", "fm_tick", "fm_smc_update", "q29_fal_q24"):
        assert name in res.functions_analysed, name
    assert res.coverage_pct >= PARAMS_COVERAGE_FLOOR_PCT
    for line in res.unproven:
        assert "status unknown" in line and any(w in line for w in EXPECTED_UNPROVEN), res.unproven


@pytest.mark.slow
def test_drive_no_alarm(all_results: dict[str, eva.EvaResult]) -> None:
    """The drive kit over any config init accepts, any port results and any sequence of
    steps (any frame, any CAN status, fault causes, poll, period): 0 alarms, nothing unproven."""
    res = all_results["drive"]
    assert res.target == "drive" and res.ticks == 0 and res.precision == eva.DRIVE_PRECISION
    assert res.alarms == 0, "\n".join(res.alarm_lines)
    assert res.unproven == ()
    for name in ("ddmr_drive_init", "ddmr_drive_boot", "ddmr_drive_rx", "ddmr_drive_poll", "ddmr_drive_period",
                 "ddmr_drive_can_status", "ddmr_drive_board_faults", "ddmr_drive_power_ok", "on_session",
                 "on_control", "on_command", "on_error_frame", "send_status", "send_identity", "send_feedback",
                 "go_bus_off", "ddmr_e2e_check", "ddmr_e2e_check_fresh", "ddmr_e2e_session_rx", "ddmr_crc16"):
        assert name in res.functions_analysed, name
    assert res.coverage_pct >= DRIVE_COVERAGE_FLOOR_PCT


@pytest.mark.slow
def test_refstream_no_alarm(all_results: dict[str, eva.EvaResult]) -> None:
    """The reference stream: the constants of any configuration, a reset at any pose, then 12
    operations of any kind with any arguments: 0 alarms, nothing unproven."""
    res = all_results["refstream"]
    assert res.target == "refstream" and res.ticks == eva.DEFAULT_REF_OPS
    assert res.alarms == 0, "\n".join(res.alarm_lines)
    assert res.unproven == ()
    for name in ("fm_refstream_config", "fm_ref_reset", "fm_ref_part", "fm_ref_velocity", "fm_ref_has_sample",
                 "fm_ref_next", "advance", "ramp", "toward", "clamp_vw", "q30_sin", "q30_cos"):
        assert name in res.functions_analysed, name
    assert res.coverage_pct >= REFSTREAM_COVERAGE_FLOOR_PCT


@pytest.mark.slow
def test_a_refstream_without_its_speed_clamp_is_caught(tmp_path: Path) -> None:
    """The same harness over a stream that takes a sample's yaw rate unclamped: the heading
    step's int64 product overflows for a host's extreme word, and Eva must say so."""
    src = (eva.FIRMWARE_DIR / "src" / "fm_refstream.c").read_text(encoding="utf-8")
    clamp = "rs->w_r = clamp_vw(v[4]);"
    assert src.count(clamp) == 1
    broken = tmp_path / "fm_refstream_broken.c"
    broken.write_text(src.replace(clamp, "rs->w_r = v[4];"), encoding="utf-8")
    res = eva.run_eva(target="refstream", ticks=7, replace_sources={"src/fm_refstream.c": broken})  # 5 parts + a tick
    assert any("fm_refstream_broken.c" in line and "overflow" in line for line in res.alarm_lines), res.alarm_lines


@pytest.mark.slow
def test_broken_drive_is_caught(tmp_path: Path) -> None:
    """The drive harness (one step) over a kit whose DriveIdentity watchdog-ms division uses
    tick_hz - 1: Eva must flag the division by zero (tick_hz = 1 is a valid config, and one
    ControllerSession frame completes the handshake that sends the DriveIdentity)."""
    src = (eva.FIRMWARE_DIR / "src" / "ddmr_drive.c").read_text(encoding="utf-8")
    div = "(d->cfg.tick_hz / 2u)) / d->cfg.tick_hz;"
    assert src.count(div) == 1
    broken = tmp_path / "ddmr_drive_broken.c"
    broken.write_text(src.replace(div, "(d->cfg.tick_hz / 2u)) / (d->cfg.tick_hz - 1u);"), encoding="utf-8")
    res = eva.run_eva(target="drive", ticks=1, replace_sources={"src/ddmr_drive.c": broken})
    assert res.alarms > 0
    assert any("ddmr_drive_broken.c" in line and "division by zero" in line for line in res.alarm_lines), (
        res.alarm_lines
    )


def _contract_check(tmp_path: Path, mode: str) -> subprocess.CompletedProcess[str]:
    """Build proof/fm_contract_check.c (gcc -Werror, -O2) and run one of its exhaustive checks."""
    exe = tmp_path / "fm_contract_check"
    build = subprocess.run(
        ["gcc", "-std=c99", "-pedantic", "-Wall", "-Wextra", "-Wconversion", "-Wsign-conversion", "-Wshadow",
         "-Werror", "-O2", "-Iinclude", "-o", str(exe), "proof/fm_contract_check.c"],
        cwd=eva.FIRMWARE_DIR, capture_output=True, text=True, check=False,
    )
    assert build.returncode == 0, build.stderr
    return subprocess.run([str(exe), mode], capture_output=True, text=True, check=False, timeout=240)


@pytest.mark.slow
def test_isqrt_u32_hi_contract_exhaustive(tmp_path: Path) -> None:
    """isqrt_u32_hi's ensures (floor sqrt, in [2^15, 2^16)) over all 3 2^30 inputs (~15 s)."""
    run = _contract_check(tmp_path, "hi")
    assert run.returncode == 0 and run.stdout.strip() == "ok hi max=65535", run.stdout


@pytest.mark.slow
def test_root4_contract_and_monotone_exhaustive(tmp_path: Path) -> None:
    """q29_root4_q24's ensures (<= 1805811301) and monotonicity over all 2^31 inputs (~10 s)."""
    run = _contract_check(tmp_path, "root4")
    assert run.returncode == 0 and run.stdout.strip() == "ok root4 max=1805811301", run.stdout
