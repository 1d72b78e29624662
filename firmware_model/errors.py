"""The firmware model's own exception (build time only; step functions never raise).

FixedConfigError derives from ValueError and carries (field, value, allowed) exactly like
common.errors.ConfigError, so hil can re-raise it as a ConfigError without parsing text;
firmware_model itself never imports sim.
"""

from __future__ import annotations


class FixedConfigError(ValueError):
    """A parameter does not fit its fixed-point format (or the fixed-point model's support)."""

    def __init__(self, field: str, value: object, allowed: str) -> None:
        self.field = field
        self.value = value
        self.allowed = allowed
        super().__init__(f"{field} = {value!r} is invalid: allowed {allowed}")
