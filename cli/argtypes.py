"""argparse `type=` converters shared by several `ddmr` commands (bad values: exit 2, one line)."""

from __future__ import annotations

import argparse
from collections.abc import Callable

from protocol.codec import NODE_ID_MAX


def node_id(text: str) -> int:
    """--node-id: the drive's CAN node ID, 0..NODE_ID_MAX (ID = node_id << 5 | cmd_id)."""
    try:
        v = int(text, 10)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer in [0, {NODE_ID_MAX}]") from None
    if not 0 <= v <= NODE_ID_MAX:
        raise argparse.ArgumentTypeError(f"{v} is not an integer in [0, {NODE_ID_MAX}]")
    return v


def in_range(lo: float, hi: float, *, unit: str, integer: bool = False) -> Callable[[str], float]:
    """A converter for a number in [lo, hi] (`unit` names it in the message: "seconds")."""

    def convert(text: str) -> float:
        try:
            v: float = int(text, 10) if integer else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not {'an integer' if integer else 'a number'}") from None
        if not lo <= v <= hi:
            a, b = (f"{int(lo)}", f"{int(hi)}") if integer else (f"{lo:g}", f"{hi:g}")
            raise argparse.ArgumentTypeError(f"{text!r} must be {unit} in [{a}, {b}]")
        return v

    return convert
