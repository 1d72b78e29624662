"""Exception types of the float reference.

Every message names the field, the value and the allowed range, so a user can fix a
scenario file or a command line without reading the code.
"""

from __future__ import annotations


class DdmrError(Exception):
    """Base class for every error the project reports to a user (the CLI prints it, exit 2)."""


class ConfigError(DdmrError, ValueError):
    """A parameter, scenario field or CLI argument is missing, of the wrong type or out of range."""

    def __init__(self, field: str, value: object, allowed: str) -> None:
        self.field = field
        self.value = value
        self.allowed = allowed
        super().__init__(f"{field} = {value!r} is invalid: allowed {allowed}")


class SimulationDiverged(DdmrError):
    """The closed loop blew up (non-finite voltages or state), e.g. an ESO sampled too slowly."""

    def __init__(self, t_s: float, what: str) -> None:
        self.t_s = t_s
        self.what = what
        super().__init__(f"simulation diverged at t = {t_s:.4f} s: {what}")
