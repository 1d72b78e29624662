"""Fixtures for tests/firmware: the C firmware built once per session (real gcc, real make)."""

from __future__ import annotations

import ctypes

import pytest

from firmware_model import cbind, cbuild


@pytest.fixture(scope="session")
def art() -> cbuild.Artefacts:
    return cbuild.build(("host",))


@pytest.fixture(scope="session")
def lib(art: cbuild.Artefacts) -> ctypes.CDLL:
    return cbind.load_library(art.host_lib)
