"""sim.toml_edit: values rewritten in a scenario file's own text, its comments kept."""

from __future__ import annotations

import sys

import pytest

from sim.toml_edit import TomlEditError, set_values

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

TEXT = """# my robot: measured on the bench
name = "tote"  # the warehouse one

[gains.eso]
# tuned by hand
beta1_per_s = 300.0   # was 200
beta2_per_s2 = 1000.0

[drive]
supply_v = 24.0
"""


def test_a_value_changes_and_every_comment_stays() -> None:
    out = set_values(TEXT, {("gains.eso", "beta1_per_s"): 412.5, ("", "name"): "tote-tuned"})
    assert out.splitlines()[0] == "# my robot: measured on the bench"
    assert 'name = "tote-tuned"  # the warehouse one' in out
    assert "beta1_per_s = 412.5   # was 200" in out and "# tuned by hand" in out
    assert out.replace("412.5", "300.0").replace("tote-tuned", "tote") == TEXT


def test_a_missing_key_joins_its_table_and_a_missing_table_is_appended() -> None:
    v = 1.0 / 3.0
    out = set_values(TEXT, {("gains.eso", "delta"): v, ("gains.smc", "h1"): 25.0, ("gains.smc", "h3"): 1e-05})
    doc = tomllib.loads(out)
    assert doc["gains"]["eso"] == {"beta1_per_s": 300.0, "beta2_per_s2": 1000.0, "delta": v}  # bit for bit
    assert doc["gains"]["smc"] == {"h1": 25.0, "h3": 1e-05}
    assert out.index("delta = ") < out.index("[drive]")  # inside [gains.eso], not after [drive]


def test_a_layout_it_cannot_edit_is_an_error_not_a_wrong_file() -> None:
    for layout in ('name = "x"\ngains.eso.beta1_per_s = 300.0\n', '[gains]\neso = {beta1_per_s = 300.0}\n'):
        with pytest.raises(TomlEditError, match=r"not TOML|did not set gains\.eso\.beta1_per_s"):
            set_values(layout, {("gains.eso", "beta1_per_s"): 400.0})
