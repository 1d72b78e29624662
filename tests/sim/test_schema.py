"""sim.schema against the code: docs/SCENARIOS.md is current, every key the loader takes is
documented, and every documented range and default is the one the loader enforces."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import pytest

try:
    import tomllib
except ImportError:  # pragma: no cover - Python 3.10
    import tomli as tomllib  # type: ignore[no-redef]

from common.errors import ConfigError
from sim.params import DEFAULT_GAIN_PRESET, GAIN_PRESETS
from sim.scenario import _TOP_KEYS, load_scenario
from sim.schema import SECTIONS, KeySpec, SectionSpec, default_of, markdown

ROOT = Path(__file__).resolve().parents[2]


def test_docs_file_is_generated_from_the_table() -> None:
    text = (ROOT / "docs" / "SCENARIOS.md").read_text(encoding="utf-8")
    assert text == markdown(), "run: python -m cli.schema_doc --write docs/SCENARIOS.md"


def test_every_dataclass_field_is_documented_with_its_default() -> None:
    for sec in SECTIONS:
        if sec.params_class is None:
            continue
        names = [f.name for f in dataclasses.fields(sec.params_class)]
        assert names == [k.key for k in sec.keys], sec.name
        for f in dataclasses.fields(sec.params_class):
            k = next(k for k in sec.keys if k.key == f.name)
            if f.default is dataclasses.MISSING:
                assert k.required, f"{sec.name}.{k.key}"
            else:  # the dataclasses' defaults are the paper preset's (Table 1)
                assert default_of(sec, k, preset="paper") == f.default
                if sec.name.startswith("gains."):
                    group = getattr(GAIN_PRESETS[DEFAULT_GAIN_PRESET], sec.name.removeprefix("gains."))
                    assert default_of(sec, k) == getattr(group, f.name)


def test_top_level_tables_are_the_documented_sections() -> None:
    documented = {k.key for k in SECTIONS[0].keys} | {s.name.split(".")[0] for s in SECTIONS[1:]}
    assert documented == _TOP_KEYS


def _toml_value(v: object) -> str:
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, float) and v.is_integer() and abs(v) < 1e15:
        return f"{v:.1f}"
    return repr(v)


def _dump(doc: dict[str, Any]) -> str:
    """A minimal TOML writer for scenario documents (top-level keys, tables, gains.* tables)."""
    flat = [f"{k} = {_toml_value(v)}" for k, v in doc.items() if not isinstance(v, (dict, list))]
    tables: list[tuple[str, dict[str, Any]]] = []
    for k, v in doc.items():
        if isinstance(v, dict):
            subs = {sk: sv for sk, sv in v.items() if isinstance(sv, dict)}
            tables.append((k, {sk: sv for sk, sv in v.items() if not isinstance(sv, dict)}))
            tables += [(f"{k}.{sk}", sv) for sk, sv in subs.items()]
    out = flat
    for name, tbl in tables:
        out.append(f"[{name}]")
        out += [f"{k} = {_toml_value(v)}" for k, v in tbl.items()]
    for k, v in doc.items():  # arrays of tables ([[events]]); a list of numbers stays inline
        if isinstance(v, list) and v and all(isinstance(e, dict) for e in v):
            for tbl in v:
                out.append(f"[[{k}]]")
                out += [f"{ek} = {_toml_value(ev)}" for ek, ev in tbl.items()]
    return "\n".join(out) + "\n"


# one valid event of each kind: the probes set one key of it
_EVENTS = {
    "load": {"t_s": 8.0, "kind": "load", "ml_kg": 2.0, "d_m": 0.05, "alpha_deg": 30.0},
    "push": {"t_s": 8.0, "kind": "push", "force_n": 10.0, "direction_deg": 0.0, "duration_s": 0.5},
    "slope": {"t_s": 8.0, "kind": "slope", "angle_deg": 2.0, "direction_deg": 0.0},
    "friction": {"t_s": 8.0, "kind": "friction", "mu": 0.02},
}


_MOTOR = {"torque_constant_nm_per_a": 0.05, "back_emf_v_per_radps": 0.05,
          "winding_resistance_ohm": 2.34375, "gear_ratio": 30.0}


def _doc_with(sec: SectionSpec, key: KeySpec, value: object) -> str:
    """figure8 (or paper-a for circle/line keys, warehouse-aisle for route keys) with one key set to value."""
    base = "figure8" if not key.kinds or "figure8" in key.kinds else "paper-a"
    if key.kinds and "path" in key.kinds:
        base = "warehouse-aisle"
    doc: dict[str, Any] = tomllib.loads((ROOT / "sim" / "scenarios" / f"{base}.toml").read_text())
    if base == "warehouse-aisle":
        # legs long enough for the largest corner_radius_m (100 m: a 90-degree blend needs 142 m of each)
        doc["trajectory"]["points_m"] = [[0.0, 0.0], [300.0, 0.0], [300.0, 300.0]]
    if sec.name == "motor" or key.key == "current_limit_a":  # the current limit needs the datasheet
        doc["motor"] = dict(_MOTOR)
    if sec.name == "disturbance":
        doc["disturbance"] = {"kind": "wheel-torque-sine", "amplitude_nm": 0.3, "frequency_hz": 0.5, "start_s": 8.0}
    if sec.name == "":
        doc[key.key] = value
        return _dump(doc)
    if sec.array:
        ev = dict(_EVENTS[key.kinds[0] if key.kinds else "push"])
        ev[key.key] = value
        doc[sec.name] = [ev]
        return _dump(doc)
    tbl = doc
    for part in sec.name.split("."):
        tbl = tbl.setdefault(part, {})
    tbl[key.key] = value
    if sec.name == "estimator" and key.key == "bandwidth_radps":
        tbl["kind"] = "count-difference"  # the PLL's own guard (inner_hz / 2): test_pll_bandwidth_guard
    return _dump(doc)


def _loads(tmp_path: Path, text: str) -> Any:
    p = tmp_path / "probe.toml"
    p.write_text(text, encoding="utf-8")
    return load_scenario(p)


def _probe_cases() -> list[tuple[SectionSpec, KeySpec]]:
    # rates.outer_hz / inner_hz must also divide each other: test_rates_must_divide checks them
    return [(s, k) for s in SECTIONS for k in s.keys
            if k.lo is not None and not (s.name == "rates" and k.key in ("outer_hz", "inner_hz"))]


@pytest.mark.parametrize(("sec", "key"), _probe_cases(), ids=lambda x: getattr(x, "key", None) or getattr(x, "name", ""))
def test_documented_range_is_enforced(tmp_path: Path, sec: SectionSpec, key: KeySpec) -> None:
    assert key.lo is not None
    hi = 20.0 if key.hi_is_duration else key.hi
    assert hi is not None
    lo = key.lo
    if key.integer:
        inside: list[object] = [int(lo), int(hi)]
        outside: list[object] = [int(lo) - 1, int(hi) + 1]
    else:
        eps_lo = max(abs(lo), 1.0) * 1e-6
        eps_hi = max(abs(hi), 1.0) * 1e-6
        inside = [lo + (eps_lo if key.lo_open else 0.0), hi]
        outside = [lo if key.lo_open else lo - eps_lo, hi + eps_hi, math.nan]
    for v in inside:
        try:
            _loads(tmp_path, _doc_with(sec, key, v))
        except ConfigError as exc:  # a datasheet extreme may convert to an M1/M2 out of range
            assert sec.name == "motor" and exc.field.endswith(("M1_nm_per_v", "M2_nms_per_rad")), exc
    for v in outside:
        with pytest.raises(ConfigError) as ei:
            _loads(tmp_path, _doc_with(sec, key, v))
        assert key.key in str(ei.value)


def test_rates_must_divide(tmp_path: Path) -> None:
    sec = next(s for s in SECTIONS if s.name == "rates")
    key = next(k for k in sec.keys if k.key == "inner_hz")
    with pytest.raises(ConfigError, match="multiple of outer_hz"):
        _loads(tmp_path, _doc_with(sec, key, 1050))
    assert _loads(tmp_path, _doc_with(sec, key, 100_000)).rates.inner_hz == 100_000


def test_pll_bandwidth_guard(tmp_path: Path) -> None:
    sec = next(s for s in SECTIONS if s.name == "estimator")
    key = next(k for k in sec.keys if k.key == "bandwidth_radps")
    doc = _doc_with(sec, key, 500.0).replace('kind = "count-difference"', 'kind = "pll"')
    assert _loads(tmp_path, doc).estimator.bandwidth_radps == 500.0  # inner 1000 Hz: at most 500
    with pytest.raises(ConfigError, match="bandwidth_radps"):
        _loads(tmp_path, doc.replace("bandwidth_radps = 500.0", "bandwidth_radps = 501.0"))


def test_the_counter_widths_are_the_simulators_and_the_wires() -> None:
    """SCENARIOS.md's sign conventions name both widths: the uint24 the simulators wrap the
    counts to and the EncoderFeedback fields' width in the codec's layout."""
    from protocol.codec import LAYOUTS, CmdId
    from sim.controller_api import ENCODER_MODULUS
    from sim.schema import markdown

    text = " ".join(markdown().split())
    assert ENCODER_MODULUS == 1 << 24
    assert "is 24 bits wide in the simulators and the controller (uint24, sim.encoder)" in text
    widths = {name: bits for name, _start, bits, _signed in LAYOUTS[CmdId.ENCODER_FEEDBACK]}
    assert widths["enc_r"] == widths["enc_l"] == 16
    assert "EncoderFeedback carries its low 16 bits (`enc_r`, `enc_l`: 16-bit fields" in text
    assert f"less than {1 << 15} counts between two accepted frames" in text
