"""fm_config_check (C) and firmware_model.config.check_config (its mirror): every field
range-checked with the same code, a refused configuration leaves the motors at 0 V with
FM_BAD_CONFIG in both twins, and the quantizer never builds what the C refuses."""

from __future__ import annotations

import dataclasses
import random
import re
import subprocess
from pathlib import Path

import pytest

from firmware import cbind, cbuild, ctrace
from firmware.fixed_controller import fixed_config, quantizer_accepts
from firmware_model.config import PAPER_PARAMS, FixedConfig, Scale, quantize_config
from firmware_model.config_check import CONFIG_CHECKS, check_config, describe_config_error
from firmware_model.controller import FmController, Status
from firmware_model.errors import FixedConfigError
from sim.scenario import list_scenarios, load_scenario

ROOT = Path(__file__).resolve().parents[2]
GOOD = quantize_config(PAPER_PARAMS)
BAD_SHIFT = Scale(mant=1 << 30, lsh=0, rsh=0)  # the review's case: fal rounds by rsh - 1


@pytest.fixture(scope="module")
def lib() -> object:
    return cbind.load_library(cbuild.build(("host",)).host_lib)


def _one_bad(code: int) -> FixedConfig:
    """GOOD with only the field of `code` pushed just outside its range."""
    name = next(n for c, n, _ in CONFIG_CHECKS if c == code)
    v = getattr(GOOD, name)
    if isinstance(v, Scale):
        bad: object = BAD_SHIFT if name.endswith("dinv") else Scale(mant=v.mant, lsh=8, rsh=0)
    elif name == "inner_per_outer":
        bad = 0
    elif name == "t_q31":
        bad = v + 1
    elif name in ("d_q30", "pll_a_q30", "pll_b_q30"):
        bad = (1 << 30) + 1
    elif name in ("eso_delta_q24", "smc_delta_q24", "b0v_q24", "b0w_q24", "outer_hz"):
        bad = 0
    elif name == "supply_q21":
        bad = (511 << 21) + 1
    elif name.startswith("inv_b0"):
        bad = v + (v >> 4)  # 1/b0 off by 6 %
    else:
        bad = -1
    return dataclasses.replace(GOOD, **{name: bad})


def test_the_header_enum_and_the_python_table_agree() -> None:
    text = (ROOT / "firmware" / "include" / "fm_controller.h").read_text()
    enum = text[text.index("FM_CFG_OK = 0"):text.index("} fm_cfg_err_t;")]
    c_codes = {m[0].lower(): int(m[1]) for m in re.findall(r"FM_CFG_(\w+) = (\d+)", enum) if m[0] != "OK"}
    assert c_codes == {name: code for code, name, _ in CONFIG_CHECKS}
    # every field of the config struct but the two that take any value is checked
    fields = {f.name for f in dataclasses.fields(FixedConfig)}
    assert fields - set(c_codes) == {"alpha_bam", "est_pll"}


@pytest.mark.parametrize("name", list_scenarios())
def test_every_shipped_scenario_quantizes_to_a_config_the_c_accepts(lib: object, name: str) -> None:
    sc = load_scenario(name)
    if quantizer_accepts(sc) is not None:
        pytest.skip(f"{name}: the quantizer refuses it ({quantizer_accepts(sc)})")
    cfg = fixed_config(sc)
    assert check_config(cfg) == 0
    assert cbind.config_check(lib, cfg) == 0  # type: ignore[arg-type]


@pytest.mark.parametrize("code", [c for c, _, _ in CONFIG_CHECKS])
def test_each_field_out_of_range_is_named_by_both_twins(lib: object, code: int) -> None:
    bad = _one_bad(code)
    assert check_config(bad) == code
    assert cbind.config_check(lib, bad) == code  # type: ignore[arg-type]
    assert describe_config_error(code).startswith("fm_config_t.")


def test_a_refused_config_idles_both_twins_at_zero_volts(lib: object) -> None:
    bad = dataclasses.replace(GOOD, inner_per_outer=0)  # the review's other case
    c = cbind.CController(lib, bad)  # type: ignore[arg-type]
    m = FmController(bad)
    assert c.init_result == m.cfg_err == 1
    ref = (0, 0, 0, 1 << 24, 0)
    for k in range(5):
        assert c.outer_due() == (m.outer_count == 0)
        for fm in (c, m):
            if fm.outer_due():
                fm.set_reference(*ref)
        sc_ = c.step(100 * k, 50 * k)
        sm = m.step(100 * k, 50 * k)
        assert sc_ == sm == Status.BAD_CONFIG
        assert (c.u_r, c.u_l) == (m.u_r, m.u_l) == (0, 0)
        assert c.state_words() == cbind.model_state_words(m)


def test_the_replay_runner_reports_a_refused_config_and_idles(tmp_path: Path) -> None:
    bad = dataclasses.replace(GOOD, eso_dinv=BAD_SHIFT)
    tr = ctrace.Trace(cfg=bad, reset=ctrace.Reset(x0_q20=0, y0_q20=0, th0_frac48=0, th0_turns=0, enc_r0=0, enc_l0=0),
                      enc=((10, 10), (20, 30)), refs=((0, 0, 0, 0, 0), (0, 0, 0, 0, 0)))
    art = cbuild.build(("host",))
    for exe in (art.host_replay, art.host_replay_san):
        res = subprocess.run([str(exe)], input=ctrace.render_text(tr), capture_output=True, text=True, timeout=60)
        assert res.returncode == 0, res.stderr
        assert "fm_config_check 17" in res.stderr
        out = ctrace.parse_runner_output(res.stdout)
        assert out == ctrace.model_outputs(tr)
        assert [(u_r, u_l, st) for u_r, u_l, st, _ in out] == [(0, 0, int(Status.BAD_CONFIG))] * 2


def test_random_configs_get_the_same_verdict_from_c_and_python(lib: object) -> None:
    rnd = random.Random(26)
    edges = (-(1 << 31), -1, 0, 1, (1 << 30) - 1, 1 << 30, (1 << 30) + 1, (1 << 31) - 1)
    seen = set()
    for _ in range(3000):
        changes: dict[str, object] = {}
        for _code, name, _ in rnd.sample(CONFIG_CHECKS, rnd.randint(1, 3)):
            v = getattr(GOOD, name)
            if isinstance(v, Scale):
                changes[name] = Scale(mant=rnd.choice((*edges[4:], v.mant)), lsh=rnd.choice((0, 0, 1, 7, 8, 255)),
                                      rsh=rnd.choice((0, 1, v.rsh, 62, 63, 255)))
            elif name in ("inner_per_outer", "outer_hz"):
                changes[name] = rnd.choice((0, 1, v, 65535, 65536, (1 << 31) - 1))
            else:
                changes[name] = rnd.choice((*edges, v, v + 1, v - 1))
        cfg = dataclasses.replace(GOOD, **changes)
        py = check_config(cfg)
        assert cbind.config_check(lib, cfg) == py, changes  # type: ignore[arg-type]
        seen.add(py)
    assert len(seen) > 20  # the draw reached most of the checks


def test_the_quantizer_refuses_rates_the_c_would_refuse() -> None:
    p = dataclasses.replace(PAPER_PARAMS, inner_hz=70_000, outer_hz=1)
    with pytest.raises(FixedConfigError, match="inner_per_outer <= 65535"):
        quantize_config(p)
