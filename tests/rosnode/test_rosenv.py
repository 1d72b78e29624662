"""rosnode.rosenv: DDS kept on this machine; a clear error without rclpy."""

from __future__ import annotations

import sys

import pytest

from rosnode.rosenv import INSTALL_HINT, RosEnvError, import_rclpy, keep_dds_local


def test_unset_range_becomes_localhost() -> None:
    env: dict[str, str] = {}
    assert keep_dds_local(env) == "LOCALHOST"
    assert env == {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    env = {"ROS_AUTOMATIC_DISCOVERY_RANGE": ""}
    assert keep_dds_local(env) == "LOCALHOST" and env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"


@pytest.mark.parametrize("value", ["SUBNET", "SYSTEM_DEFAULT", "OFF", "localhost"])
def test_any_other_range_is_refused_unless_allowed(value: str) -> None:
    env = {"ROS_AUTOMATIC_DISCOVERY_RANGE": value}
    with pytest.raises(RosEnvError, match="--allow-network"):
        keep_dds_local(env)
    assert keep_dds_local(env, allow_network=True) == value


@pytest.mark.parametrize("var", ["ROS_STATIC_PEERS", "FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE"])
def test_peers_and_profiles_are_refused_unless_allowed(var: str) -> None:
    env = {var: "192.0.2.1"}
    with pytest.raises(RosEnvError, match=var):
        keep_dds_local(env)
    assert keep_dds_local(dict(env), allow_network=True) == "LOCALHOST"


def test_missing_rclpy_names_the_install_command(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "rclpy", None)  # import rclpy -> ImportError
    with pytest.raises(RosEnvError) as ei:
        import_rclpy()
    assert INSTALL_HINT in str(ei.value)
