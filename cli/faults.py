"""`ddmr faults`: run the fault matrix (thin; see hil.faults.matrix) and write its table."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from cli.busargs import add_bus_arguments, spec_from_args
from common.errors import ConfigError
from common.jsonutil import jsonable
from common.progress import StderrProgress


def _crc_trials(args: argparse.Namespace) -> int:
    from hil.faults.crcbench import corruption_trials

    n = args.crc_trials
    if not 1 <= n <= 100_000_000:
        raise ConfigError("--crc-trials", n, "an integer in [1, 100000000]")
    r = corruption_trials(n, seed=args.seed)
    if args.json:
        print(json.dumps(jsonable(r.as_dict()), sort_keys=True))
        return 0
    print(f"{r.frames} random multi-bit corruptions (seed {r.seed}), spread over every message:")
    print(f"  passed the CRC-16 alone: {r.passed_crc} (expected {r.passed_crc_expected:.2f}: 2^-16 per CRC checked, two folds for a session frame)")
    print(f"  ... and the counter window: {r.accepted_by_e2e}")
    print(f"  ... and the plausibility checks (would be applied): {r.applied_after_plausibility}")
    print(f"  per message past the CRC: {r.per_message_passed_crc}")
    print(f"  per message accepted by the receiver: {r.per_message_accepted}")
    return 0


def _cmd(args: argparse.Namespace) -> int:
    from hil.faults.matrix import CASES, MatrixConfig, report_markdown, run_matrix

    if args.crc_trials is not None:
        return _crc_trials(args)

    only = tuple(args.only or ())
    for name in only:
        if name not in CASES:
            raise ConfigError("--only", name, f"one of {', '.join(CASES)}")
    if not 0 <= args.seed < 2**32:
        raise ConfigError("--seed", args.seed, "an integer in [0, 2^32)")
    out = Path(args.out) if args.out is not None else Path("out") / "faults"
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError("--out", str(out), f"a directory that can be created ({exc.strerror})") from None
    spec = spec_from_args(args)
    if spec.options:
        raise ConfigError("python-can config", dict(spec.options), "interface, channel and bitrate only (ddmr faults)")
    cfg = MatrixConfig(bus=spec.interface, channel=spec.channel or "vcan0", bitrate=spec.bitrate, quick=args.quick,
                       seed=args.seed, only=only, drive=args.drive)
    report = run_matrix(cfg, progress=StderrProgress("faults"))
    md = report_markdown(report)
    (out / "faults.md").write_text(md, encoding="utf-8")
    (out / "faults.json").write_text(json.dumps(jsonable(report), indent=2, sort_keys=True) + "\n", encoding="utf-8")
    if args.json:
        print(json.dumps(jsonable(report), sort_keys=True))
    else:
        print(md.rstrip())
        print(f"\nwrote {out}/faults.md and faults.json")
    return 0 if report["all_passed"] else 1


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "faults", help="run the fault matrix (loss, corruption, outages, restarts, babble, send failures)",
        description="Inject every fault of docs/FAULTS.md into a HIL session and check its asserted bound. "
        "Exit 0 only if every bound held.",
    )
    add_bus_arguments(p)
    p.add_argument("--out", default=None, metavar="DIR", help="where faults.md / faults.json go (default out/faults)")
    p.add_argument("--json", action="store_true", help="print the report as one JSON object")
    p.add_argument("--quick", action="store_true", help="shorter runs (1.5 s realtime, 2,000 corrupted frames)")
    p.add_argument("--seed", type=int, default=6, help="seed of every injected fault (default 6)")
    p.add_argument("--only", action="append", metavar="NAME", help="run only this case (repeatable)")
    p.add_argument("--drive", choices=("python", "c"), default="python",
                   help="the drive under test: the emulator's Python protocol logic, or c (the C drive-side kit "
                        "behind the same emulator physics; default %(default)s)")
    p.add_argument("--crc-trials", type=int, default=None, metavar="N",
                   help="instead of the matrix: N random corruptions through the receive checks (a benchmark)")
    p.set_defaults(func=_cmd)
