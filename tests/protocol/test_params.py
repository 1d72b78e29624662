"""ProtocolParams: defaults and validation."""

from __future__ import annotations

import pytest

from common.errors import ConfigError
from protocol.params import ProtocolParams


def test_defaults_validate() -> None:
    p = ProtocolParams()
    p.validate()
    assert (p.inner_hz, p.status_hz, p.heartbeat_hz, p.watchdog_timeout_ms, p.bitrate_bps) == (1000, 10, 10, 50, 1_000_000)


@pytest.mark.parametrize(
    ("field", "value"),
    [("inner_hz", 0), ("watchdog_timeout_ms", 0), ("controller_lost_timeout_ms", -1), ("bitrate_bps", 2_000_000),
     ("status_hz", 1.5), ("heartbeat_hz", True)],
)
def test_out_of_range_fields_are_named(field: str, value: object) -> None:
    with pytest.raises(ConfigError) as exc:
        ProtocolParams(**{field: value}).validate()  # type: ignore[arg-type]
    assert exc.value.field == f"protocol.{field}"
