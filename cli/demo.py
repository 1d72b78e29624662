"""`ddmr demo`: the README's main job in one command.

1. The HIL loop in lockstep on the auto bus (vcan0 when it is up, else python-can's
   in-process virtual bus): the fixed-point firmware model drives the plant emulator over
   CAN, and the run is checked bit for bit against the in-process run.
2. The fixed-vs-float comparison (verify.compare) on the same scenario.
Prints a short summary and the output paths. Library code does the work.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from cli.argtypes import in_range
from common.errors import ConfigError
from common.jsonutil import jsonable
from common.progress import StderrProgress
from hil.bus import BUS_KINDS, DEFAULT_CHANNEL, resolve_bus_kind

DEMO_SCENARIO = "paper-a"
DEMO_DURATION_S = 8.0  # past the 5 s transient the metrics skip (README: what it costs in wall time)


def _cmd(args: argparse.Namespace) -> int:
    from cli.hil import format_summary
    from hil.runner import HilRunConfig, run_hil
    from sim.scenario import load_scenario
    from verify.compare import compare
    from verify.compare_plots import write_report

    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError("--out", str(out), f"a directory that can be created ({exc.strerror})") from None
    kind, why = resolve_bus_kind(args.bus, args.channel)
    print(f"ddmr demo: bus {kind} ({why})", file=sys.stderr)
    hil = run_hil(
        HilRunConfig(
            scenario=args.scenario, bus=args.bus, channel=args.channel, mode="lockstep",
            duration_s=args.duration, controller="fixed", out_dir=out / "hil", plots=True,
        ),
        progress=StderrProgress("demo: hil lockstep"),
    )
    sc = load_scenario(args.scenario)
    cmp = compare(sc, duration_s=args.duration, progress=StderrProgress("demo: fixed vs float"))
    written = write_report(cmp, out / "compare")
    s = hil.summary
    c = cmp.summary()
    if args.json:
        json.dump(jsonable({"hil": s, "compare": c, "compare_report": str(written[0])}), sys.stdout, sort_keys=True)
        print()
    else:
        print(format_summary(s))
        print(
            f"fixed vs float ({c['scenario']}, {c['duration_s']:.1f} s): tracking RMS "
            f"{_mm(c['float_rms_position_error_m'])} float, {_mm(c['fixed_rms_position_error_m'])} fixed; "
            f"max position deviation {_mm(c['max_position_deviation_m'])}, max voltage deviation "
            f"{float(c['max_voltage_deviation_v']):.3f} V, overflow events {c['overflow_events']}"  # type: ignore[arg-type]
        )
        print(f"  report {written[0]}")
    ok = bool(s["complete"]) and s.get("matches_inprocess") is True
    return 0 if ok else 1


def _mm(v: Any) -> str:
    return f"{float(v) * 1000:.3f} mm"


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "demo",
        help="HIL lockstep over CAN (vcan0 or the virtual bus) + fixed-vs-float comparison",
        description=__doc__.splitlines()[0] if __doc__ else None,
    )
    p.add_argument("--scenario", default=DEMO_SCENARIO, metavar="NAME|PATH", help="shipped scenario name or a .toml path")
    p.add_argument("--bus", choices=BUS_KINDS, default="auto", help="auto: vcan0 if up, else the in-process virtual bus")
    p.add_argument("--channel", default=DEFAULT_CHANNEL, help="SocketCAN interface (default vcan0)")
    p.add_argument("--duration", type=in_range(0.01, 3600.0, unit="seconds"), default=DEMO_DURATION_S, metavar="S", help="seconds of the HIL run and the comparison")
    p.add_argument("--out", default="out/demo", metavar="DIR", help="output directory (default out/demo)")
    p.add_argument("--json", action="store_true", help="print one JSON object {hil, compare}")
    p.set_defaults(func=_cmd)
