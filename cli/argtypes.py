"""argparse `type=` converters shared by several `ddmr` commands (bad values: exit 2, one line)."""

from __future__ import annotations

import argparse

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
