"""Errors of the vcan helper: each says what is missing and the exact command that fixes it."""

from __future__ import annotations

from common.errors import DdmrError


class VcanError(DdmrError):
    """The vcan helper cannot do what was asked (tool, kernel package or VM missing or broken)."""


class MissingToolsError(VcanError):
    """Host programs the VM runner needs are not installed; names the apt packages to install."""

    def __init__(self, missing: dict[str, str]) -> None:
        # missing: program name -> Debian package that provides it
        self.missing = dict(missing)
        packages = sorted(set(missing.values()))
        progs = ", ".join(sorted(missing))
        super().__init__(
            f"missing host tools: {progs}; install them with "
            f"`apt-get install --no-install-recommends {' '.join(packages)}` "
            f"(or `ddmr vcan setup` as root)"
        )
