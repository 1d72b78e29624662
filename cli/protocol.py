"""`ddmr protocol export|busload|freshness-bound`: thin CLI over protocol.export,
protocol.busload and protocol.freshness."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from cli.argtypes import in_range, node_id
from common.errors import ConfigError
from protocol.busload import IDENTITY_EVERY, busload_table
from protocol.codec import DEFAULT_NODE_ID
from protocol.export import export
from protocol.freshness import duration_text, freshness_bound
from protocol.params import EXPORT_BITRATES_BPS, ProtocolParams, check_export_bitrate


def _export(args: argparse.Namespace) -> int:
    scenario = None
    if args.scenario is not None:
        from sim.scenario import load_scenario

        scenario = load_scenario(args.scenario)
    out = Path(args.out)
    check_export_bitrate(args.bitrate, field="--bitrate")  # before anything is written: exit 2, nothing written
    try:
        paths = export(out, node_id=args.node_id, scenario=scenario, bitrate_bps=args.bitrate)
        paths += _copy_drive_kit(out)
    except OSError as exc:
        raise ConfigError("--out", args.out, f"a writable directory ({exc.strerror})") from None
    for p in paths:
        print(p)
    return 0


# what a motor board takes besides the protocol files: the drive kit and its blank port
# (firmware/), so that the whole bundle comes from one export
DRIVE_KIT_FILES = ("include/ddmr_drive.h", "include/ddmr_drive_port.h", "src/ddmr_drive.c",
                   "port/blank/ddmr_drive_port_blank.c")


def _copy_drive_kit(out: Path) -> list[Path]:
    import shutil

    from firmware.cbuild import FIRMWARE_DIR

    copied = []
    for rel in DRIVE_KIT_FILES:
        dst = out / Path(rel).name
        shutil.copyfile(FIRMWARE_DIR / rel, dst)
        copied.append(dst)
    return copied


def _busload(args: argparse.Namespace) -> int:
    params = ProtocolParams(inner_hz=args.inner_hz, status_hz=args.heartbeat_hz, heartbeat_hz=args.heartbeat_hz)
    params.validate()
    rows = busload_table(inner_hz=params.inner_hz, heartbeat_hz=params.status_hz)
    if args.json:
        out = {
            "inner_hz": params.inner_hz,
            "heartbeat_hz": params.status_hz,
            "bitrates": [
                {
                    "bitrate_bps": r.bitrate_bps,
                    "frames_per_s": r.load.frames_per_s,
                    "load_nominal": round(r.load.nominal_fraction, 6),
                    "load_worst_case": round(r.load.worst_fraction, 6),
                    "frame_time_worst_us": r.frame_time_worst_us,
                    "max_inner_hz": r.max_inner_hz,
                    "max_inner_hz_multiple_of_100": r.max_inner_hz_multiple,
                }
                for r in rows
            ],
        }
        json.dump(out, sys.stdout)
        print()
        return 0
    print(f"inner rate {params.inner_hz} Hz (command + feedback), status, diagnostics, heartbeat and the two session "
          f"frames {params.status_hz} Hz x 5, identity and constants {params.status_hz / IDENTITY_EVERY:g} Hz x 2")
    for r in rows:
        print(
            f"{r.bitrate_bps // 1000:5d} kbit/s: load {100 * r.load.nominal_fraction:5.1f} % nominal, "
            f"{100 * r.load.worst_fraction:5.1f} % worst-case stuffing; frame {r.frame_time_worst_us:.0f} us; "
            f"max inner rate {r.max_inner_hz} Hz ({r.max_inner_hz_multiple} Hz as a multiple of 100 Hz)"
        )
    return 0


def _freshness_bound(args: argparse.Namespace) -> int:
    b = freshness_bound(measure_frames=args.measure_frames, seed=args.seed)
    if args.json:
        json.dump(b.as_dict(), sys.stdout)
        print()
        return 0
    print("same session (the CRC over n; exact over every difference of n above the wire bits):")
    for s in b.in_session:
        print(f"  {s.counter_bits:2d}-bit streams: {s.passing} of {s.differences} differences pass; none of fewer than "
              f"{s.min_wraps} wraps: every replay younger than {s.certain_below_frames} frames "
              f"({duration_text(s.certain_below_s)} at {s.rate_hz:g} Hz) is rejected; older in-window ones pass with "
              f"probability {s.residual_per_frame:.2e} per frame")
    print("across a reboot with the session + 1 (first colliding n ^ n'; no collision while both counts are below):")
    for c in b.cross_reboot:
        print(f"  {c.counter_bits:2d}-bit streams, {c.rebooted:8s} rebooted: n ^ n' >= {c.min_xor}; certain below "
              f"{c.certain_below_frames} frames ({duration_text(c.certain_below_s)} at {c.rate_hz:g} Hz)")
    m = b.measurement
    if m is not None:
        print(f"measured: {m.frames} genuine frames, {m.in_window_replays} in-window replays of ages {m.min_age}.."
              f"{m.max_age} (seed {m.seed}), {m.accepted} accepted")
    return 0


def _set_node_id(args: argparse.Namespace) -> int:
    from conformance.nodeid import set_node_id
    from hil.bus import open_bus

    bus, desc = open_bus(args.interface, args.channel, bitrate=args.bitrate)
    try:
        res = set_node_id(bus, node_id=args.node_id, new_node_id=args.new_node_id, timeout_s=args.timeout,
                          wait_s=args.wait)
    finally:
        bus.shutdown()
    if args.json:
        print(json.dumps(res.as_dict(), sort_keys=True))
    else:
        print(f"ddmr protocol set-node-id on {desc}: node {res.node_id} -> {res.new_node_id}: {res.reason}")
    return 0 if res.changed else 1


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("protocol", help="CAN protocol: export the DBC, C code and spec; bus load; freshness bound")
    sub = parser.add_subparsers(dest="protocol_command", required=True)
    ex = sub.add_parser("export", help="write what a motor board takes: ddmr.dbc, ddmr.h/.c, ddmr_e2e.h/.c, "
                                       "PROTOCOL.md, ddmr_bit_timing.h and the drive kit (ddmr_drive.h/.c, "
                                       "ddmr_drive_port.h, the blank port)")
    ex.add_argument("--out", required=True, help="output directory (created)")
    # range-checked by export() itself (ConfigError naming node_id: exit 2)
    ex.add_argument("--node-id", type=int, default=DEFAULT_NODE_ID, metavar="0..63",
                    help="drive node ID the DBC's frame IDs are written for (default %(default)s)")
    ex.add_argument("--scenario", metavar="NAME|PATH", default=None,
                    help="stamp this scenario's supply, counts/rev and rates into the spec (the DBC takes only its inner period)")
    ex.add_argument("--bitrate", type=int, default=ProtocolParams().bitrate_bps, metavar="BPS",
                    help="the bus's bit rate, one of " + ", ".join(map(str, EXPORT_BITRATES_BPS)) + " (CiA 301's "
                         "rates within the DBC's Baudrate range that both board clocks divide): the DBC's Baudrate "
                         "attribute, the spec's bus-load figures, and ddmr_bit_timing.h (prescaler and segments for "
                         "a 170 MHz FDCAN and a 42 MHz bxCAN clock) follow it (default %(default)s)")
    ex.set_defaults(func=_export)
    bl = sub.add_parser("busload", help="bus load at 500 kbit/s and 1 Mbit/s, worst-case stuffing")
    bl.add_argument("--inner-hz", type=int, default=1000, help="command/feedback rate (default %(default)s)")
    bl.add_argument("--heartbeat-hz", type=int, default=10, help="each heartbeat's rate (default %(default)s)")
    bl.add_argument("--json", action="store_true", help="print one JSON object")
    bl.set_defaults(func=_busload)
    fb = sub.add_parser("freshness-bound",
                        help="the replay bounds of the freshness proof in PROTOCOL.md, computed exactly")
    fb.add_argument("--json", action="store_true", help="print one JSON object")
    fb.add_argument("--measure-frames", type=int, default=0, metavar="N",
                    help="also replay one old frame (age 2049..20000) after each of N genuine WheelVoltageCmd "
                         "frames through the drive's receiver and count those accepted (default 0: off; "
                         "400000 takes about 10 s)")
    fb.add_argument("--seed", type=int, default=1, help="seed of --measure-frames (default %(default)s)")
    fb.set_defaults(func=_freshness_bound)
    sn = sub.add_parser("set-node-id", help="give a drive on a bus a new node ID (DriveControl SET_NODE_ID, the "
                        "drive READY); exit 0 once it booted on the new ID")
    sn.add_argument("--interface", required=True, metavar="NAME",
                    help="python-can interface of the bus the drive is on (socketcan, a vendor adapter, ...)")
    sn.add_argument("--channel", default=None, help="the interface's channel (e.g. can0)")
    sn.add_argument("--bitrate", type=in_range(10_000, 1_000_000, unit="bit/s", integer=True), default=None,
                    metavar="BPS", help="for adapters that take one")
    sn.add_argument("--node-id", type=node_id, required=True, help="the drive's node ID now (0..63)")
    sn.add_argument("--new-node-id", type=node_id, required=True, help="the node ID to give it (0..63)")
    sn.add_argument("--timeout", type=in_range(0.1, 600, unit="s"), default=5.0, metavar="S",
                    help="wait this long for the drive's handshake and status (default %(default)s)")
    sn.add_argument("--wait", type=in_range(0.1, 600, unit="s"), default=10.0, metavar="S",
                    help="wait this long for its boot on the new ID after the request (default %(default)s)")
    sn.add_argument("--json", action="store_true", help="print one JSON object")
    sn.set_defaults(func=_set_node_id)
