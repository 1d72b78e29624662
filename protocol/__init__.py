"""The ddmr CAN protocol: DBC (source of truth), fast codec, E2E receiver, bus load, export.

A leaf the motor-board team can take alone: it needs the standard library, numpy,
cantools and `common` only. Pure functions: nothing here opens a socket (hil.bus does).
See docs/PROTOCOL.md.
"""

from __future__ import annotations

from pathlib import Path

DBC_PATH: Path = Path(__file__).with_name("ddmr.dbc")
