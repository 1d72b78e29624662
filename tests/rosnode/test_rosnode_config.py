"""rosnode.config: the parameter table and what it reads into (no ROS needed)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from common.errors import ConfigError
from rosnode.config import NodeConfig, config_from_params, parameter_table


def test_defaults_read_back_from_the_table() -> None:
    table = parameter_table()
    names = [n for n, _, _ in table]
    assert len(names) == len(set(names))
    cfg = config_from_params({n: d for n, d, _ in table})
    assert cfg == NodeConfig()


def test_every_table_row_reaches_the_config() -> None:
    base = config_from_params({})
    for name, default, _ in parameter_table():
        if name in ("mode", "publish_clock"):
            continue
        if isinstance(default, bool):
            new: object = not default
        elif isinstance(default, float):
            new = 0.25 if math.isnan(default) else default * 1.5 if default else 0.5
        else:
            new = "other"
        vals = {name: new}
        if name.endswith("_limits"):
            vals[name.replace("has_", "max_").replace("_limits", "")] = 1.0
        try:
            cfg = config_from_params(vals)
        except ConfigError:
            continue  # out of its range: the value is read (and checked), which is the point
        assert cfg != base, f"{name} does not reach NodeConfig"


def test_lockstep_publishes_the_clock_by_default() -> None:
    assert config_from_params({"mode": "lockstep"}).publish_clock
    assert not config_from_params({"mode": "realtime"}).publish_clock
    assert not config_from_params({"mode": "lockstep", "publish_clock": False}).publish_clock


@pytest.mark.parametrize(("values", "field"), [
    ({"mode": "fast"}, "mode"),
    ({"poll_rate_hz": 100.0}, "poll_rate_hz"),
    ({"odom_rate_hz": 10.0}, "odom_rate_hz"),
    ({"diagnostics_rate_hz": 50.0}, "diagnostics_rate_hz"),
    ({"odom_topic": ""}, "odom_topic"),
    ({"cmd_vel_timeout": -1.0}, "cmd_vel_timeout"),
    ({"linear.x.has_velocity_limits": True}, "linear.x.max_velocity"),
    ({"angular.z.has_jerk_limits": True}, "angular.z.max_jerk"),
    ({"path.corner_radius_m": 0.0}, "path.corner_radius_m"),
    ({"poll_rate_hz": "fast"}, "poll_rate_hz"),
    ({"publish_clock": 1}, "publish_clock"),
])
def test_bad_values_name_the_parameter(values: dict[str, object], field: str) -> None:
    with pytest.raises(ConfigError) as ei:
        config_from_params(values)  # type: ignore[arg-type]
    assert ei.value.field == field


def test_integers_are_taken_for_numbers() -> None:
    assert config_from_params({"odom_rate_hz": 50}).odom_rate_hz == 50.0


def test_docs_list_every_parameter() -> None:
    import re
    from pathlib import Path

    from rosnode.config import parameter_rows

    text = (Path(__file__).resolve().parents[2] / "docs" / "ROS.md").read_text(encoding="utf-8")
    m = re.search(r"<!-- params:begin -->\n(.*?)<!-- params:end -->", text, re.S)
    assert m, "docs/ROS.md has no params table markers"
    assert m.group(1).splitlines() == parameter_rows(), "docs/ROS.md's parameter table is stale: paste parameter_rows()"


def test_ros_md_names_every_key_of_the_json_summary() -> None:
    """`ddmr ros --json` prints rosnode.run.RunSummary: docs/ROS.md "What it prints" names
    each of its keys and each of the node's counters."""
    import dataclasses
    import re

    from rosnode.node import NodeCounters
    from rosnode.run import RunSummary

    text = (Path(__file__).resolve().parents[2] / "docs" / "ROS.md").read_text(encoding="utf-8")
    m = re.search(r"^## What it prints\n(.*?)^## ", text, flags=re.M | re.S)
    assert m, "docs/ROS.md has no section `What it prints`"
    named = set(re.findall(r"`([a-z_0-9]+)`", m.group(1)))
    keys = {f.name for f in dataclasses.fields(RunSummary)}
    counters = set(NodeCounters.__slots__) | {"cmd_vel_timeouts"}
    assert keys - named == set() and counters - named - {"odom_first_s", "odom_last_s"} == set()
    assert "`odom_first_s`/`odom_last_s`" in m.group(1)
