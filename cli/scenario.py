"""`ddmr scenario new`, `ddmr scenario check`: thin argument parsing over sim.template and sim.feasibility."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from common.jsonutil import jsonable

DEFAULT_BASE = "paper-a"


def _cmd_new(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from sim.scenario import load_scenario
    from sim.template import scenario_toml

    sc = load_scenario(args.base or DEFAULT_BASE)
    if args.base is None:
        sc = replace(sc, name="my-robot", description="The paper's robot (paper-a) as a starting point: edit every value")
    sys.stdout.write(scenario_toml(sc))
    return 0


def _limits_line(f: Any, sc: Any) -> str:
    ilim = sc.drive.current_limit_a
    mu = sc.true_robot.traction_mu
    amps = ("current: no [motor] to convert the torque" if f.demanded_current_a is None
            else f"{f.demanded_current_a:.2f} A per motor")
    return (f"  limits: the trajectory needs {amps} (drive.current_limit_a: "
            f"{'off' if ilim is None else f'{ilim:g} A'}) and a ground force up to {f.demanded_traction_mu:.3f} x "
            f"the wheel's normal load (traction_mu: {'off' if mu is None else f'{mu:g}'})")


def _fmt_line(f: Any, sc: Any) -> list[str]:
    b01, b02 = f.b0
    verdict = "feasible" if f.feasible else "INFEASIBLE"
    return [
        f"{sc.name} ({sc.source}): valid",
        f"  nominal b0: b01 = {b01:.4g} (m/s^2)/V, b02 = {b02:.4g} (rad/s^2)/V"
        + (f"; M1 = {sc.robot.M1_nm_per_v:.4g} N m/V, M2 = {sc.robot.M2_nms_per_rad:.4g} N m s/rad from [motor]"
           if sc.motor is not None else ""),
        f"  at the {f.supply_v:g} V supply: top wheel speed {f.top_wheel_speed_radps:.2f} rad/s "
        f"({f.top_speed_mps:.2f} m/s at the rim), top acceleration {f.top_accel_mps2:.2f} m/s^2",
        f"  the trajectory demands: {f.demanded_wheel_speed_radps:.2f} rad/s per wheel, "
        f"{f.demanded_accel_mps2:.2f} m/s^2, {f.demanded_voltage_v:.2f} V (exact inverse dynamics, loaded)",
        f"  encoder: {sc.drive.encoder_cpr} counts/rev at {sc.rates.inner_hz} Hz = {f.count_step_mps * 1e3:.1f} mm/s "
        f"per count step; inner rate for this encoder: {f.recommended_inner_hz} Hz",
        _limits_line(f, sc),
    ] + _route_lines(f) + _event_lines(sc) + [
        f"  verdict: {verdict}",
    ] + [f"  warning: {w}" for w in f.warnings]


def _route_lines(f: Any) -> list[str]:
    r = f.route
    if r is None:
        return []
    return [
        f"  route ({r['waypoints']} points for the {r['route_point']}): {r['length_m']:.2f} m in {r['duration_s']:.2f} s, "
        f"peak speed {r['peak_speed_mps']:.3f} m/s, acceleration {r['peak_accel_mps2']:.3f} m/s^2, "
        f"curvature {r['peak_curvature_per_m']:.3f} 1/m, yaw rate {r['peak_yaw_rate_radps']:.3f} rad/s; "
        f"needs {f.demanded_voltage_v:.2f} V of the {f.supply_v:g} V supply",
    ]


def _event_lines(sc: Any) -> list[str]:
    from sim.events import describe

    if not sc.events:
        return []
    return [f"  events ({len(sc.events)}; the figures above are without them):"] + [
        f"    [{i}] t = {e.t_s:g} s: {describe(e)}" for i, e in enumerate(sc.events)]


def _cmd_check(args: argparse.Namespace) -> int:
    from sim.feasibility import analyse
    from sim.scenario import load_scenario

    sc = load_scenario(args.file)
    f = analyse(sc)
    if args.json:
        from sim.events import file_values

        events = [file_values(e) for e in sc.events]
        print(json.dumps(jsonable({**f.to_dict(), "source": sc.source, "inner_hz": sc.rates.inner_hz,
                                   "events": events})))
    else:
        print("\n".join(_fmt_line(f, sc)))
    return 0 if f.feasible else 1


def register(subparsers: Any) -> None:
    p = subparsers.add_parser("scenario", help="write a scenario template; check a scenario file (docs/SCENARIOS.md)")
    sub = p.add_subparsers(dest="scenario_command", required=True)
    q = sub.add_parser("new", help="print a commented template with every key (redirect it to a .toml file)")
    q.add_argument("--from", dest="base", default=None, metavar="NAME|PATH",
                   help=f"start from this scenario's values (default: {DEFAULT_BASE}, the paper's robot)")
    q.set_defaults(func=_cmd_new)
    q = sub.add_parser("check", help="validate a scenario; derived figures, feasibility, the inner rate the encoder calls for")
    q.add_argument("file", metavar="FILE", help="a .toml path or a shipped scenario name")
    q.add_argument("--json", action="store_true", help="print one JSON object (feasible, warnings, b0, ...)")
    q.set_defaults(func=_cmd_check)
