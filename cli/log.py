"""`ddmr log inspect FILE`: thin CLI over logtools.inspect (and logtools.plots for --out)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from cli.exitcodes import CHECK_FAILED, OK
from common.errors import ConfigError
from common.jsonutil import jsonable


def _cmd_inspect(args: argparse.Namespace) -> int:
    from logtools.inspect import InspectConfig, format_report, inspect_log

    cfg = InspectConfig(node_id=args.node_id, gap_factor=args.gap_factor, timing=args.timing)
    cfg.validate()
    out = Path(args.out) if args.out is not None else None
    if out is not None:
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ConfigError("--out", str(out), f"a directory that can be created ({exc.strerror})") from None
    r = inspect_log(args.file, cfg)
    d = r.as_dict()
    if out is not None:
        from logtools.plots import plot_all

        d["plots"] = [str(p) for p in plot_all(r, out)]
        (out / "inspect.json").write_text(json.dumps(jsonable(d), indent=2, sort_keys=True) + "\n", encoding="utf-8")
    if args.json:
        print(json.dumps(jsonable(d), sort_keys=True))
    else:
        print(format_report(r))
        if out is not None:
            print(f"  wrote {out}/inspect.json" + "".join(f", {Path(p).name}" for p in d["plots"]))
    return OK if r.clean else CHECK_FAILED


def register(subparsers: Any) -> None:
    p = subparsers.add_parser("log", help="inspect CAN logs (candump -L, python-can .log/.asc/.blf/.csv/.trc, a run's MCAP)",
                              description=__doc__)
    sub = p.add_subparsers(dest="log_command", required=True)
    ins = sub.add_parser(
        "inspect", help="check, decode and time every frame of a CAN log",
        description=(
            "Read a CAN log (what `candump -L` writes, or python-can's .log/.asc/.blf/.csv/.trc; the /can topic of an MCAP file, `ddmr hil run --mcap`; a HIL run's "
            "bus.log) and, for one node: check every frame with the protocol's E2E receiver (both sessions "
            "learnt from the session frames, CRC over the freshness value, DLC, unknown ID, rolling counter: "
            "repeats, jumps, skips and the frames lost; a log that starts mid-pair cannot be CRC-checked: "
            "record from before the nodes boot), decode the accepted "
            "ones with the DBC, find gaps and outages per message, cycle-time and latency statistics, "
            "drive and controller state transitions (watchdog trips; each fault's class, hardware or "
            "communication) and DriveControl requests, every clear request (CLEAR_FAULT, OPERATOR_CLEAR) with "
            "the drive's answer (refusals with their reason), the drive's DriveIdentity and DriveConstants "
            "(the last of each and every change). "
            "Exit 0 when frames of the node were seen, every one valid, with no counter gap, no cycle-time gap "
            "in a realtime log (a lockstep log has no fixed period: its gaps are listed, not findings) "
            "and no finding (an identity or constants change without a reboot, a hardware fault left on a "
            "bare CLEAR_FAULT, CLEAR_FAULTs beyond the controller's retry limit); 1 when something was "
            "found or nothing of the node was seen; 2 when the file cannot be read."
        ),
    )
    ins.add_argument("file", metavar="FILE", help="the log file")
    ins.add_argument("--out", default=None, metavar="DIR",
                     help="write inspect.json and plots (voltages.png, counts.png, cycle_times.png) to DIR")
    ins.add_argument("--json", action="store_true", help="print the report as one JSON object")
    ins.add_argument("--node-id", type=int, default=1, metavar="N", help="the node whose frames are checked (default 1)")
    ins.add_argument("--gap-factor", type=float, default=3.0, metavar="F",
                     help="an interval longer than F x the message's median cycle time is a gap (default 3)")
    ins.add_argument("--timing", choices=("auto", "lockstep", "realtime"), default="auto",
                     help="realtime: cycle-time gaps are findings; lockstep: listed only (no fixed period); auto "
                     "(default): lockstep when the drive's DriveIdentity announces a saturated watchdog (255 ms, "
                     "as the lockstep emulator and C node do), else realtime")
    ins.set_defaults(func=_cmd_inspect)


