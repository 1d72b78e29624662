"""The bus flags every bus-using command shares: --bus, --interface, --channel, --bitrate.

Thin: hil.bus.resolve_bus_spec does the resolution (flags, then python-can's environment
and config files, then auto); this module only declares the flags and their help.
"""

from __future__ import annotations

import argparse
from typing import Any

from hil.bus import BUS_KINDS, INTERFACES, BusSpec, resolve_bus_spec


def _bitrate(text: str) -> int:
    try:
        return int(text, 10)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer number of bit/s") from None


def add_bus_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group(
        "CAN bus",
        "Without --bus/--interface, python-can's own configuration is used when there is one "
        "(CAN_INTERFACE, CAN_CHANNEL, CAN_BITRATE, CAN_CONFIG, or the [default] section of "
        "~/can.conf, ~/.canrc, can.ini); otherwise auto.",
    )
    g.add_argument("--bus", choices=BUS_KINDS, default=None,
                   help="auto (default): SocketCAN on vcan0 (or --channel) if up, else the in-process "
                   "virtual bus; virtual/socketcan: the same as --interface virtual/socketcan")
    g.add_argument("--interface", default=None, metavar="NAME",
                   help="any python-can interface: " + ", ".join(INTERFACES))
    g.add_argument("--channel", default=None,
                   help="the interface's channel (socketcan: can0, vcan0 (default); pcan: PCAN_USBBUS1; "
                   "slcan: a serial port; kvaser/vector: a number)")
    g.add_argument("--bitrate", type=_bitrate, default=None, metavar="BIT/S",
                   help="nominal bit rate, e.g. 500000 or 1000000; socketcan takes it from `ip link` "
                   "and checks this against it")


def spec_from_args(args: Any) -> BusSpec:
    return resolve_bus_spec(bus=args.bus, interface=args.interface, channel=args.channel, bitrate=args.bitrate)
