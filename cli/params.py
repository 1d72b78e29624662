"""`ddmr params get|set|push`: thin CLI over hil.host_link, the host side of the controller's
parameter service (docs/PROTOCOL.md "Host link and parameter service").

get: the 50 words (active, or --staged) by name, and the set's signature. set: stage
NAME=VALUE words (each against its bounds), --commit takes the staged set. push: stage and
commit a scenario's whole quantised set (the words `ddmr hil run` runs on). A controller
that does not answer, or refuses, exits 1 with the reason; a bad name or value exits 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from cli.argtypes import in_range, node_id
from cli.busargs import add_bus_arguments, spec_from_args
from cli.exitcodes import CHECK_FAILED, OK
from common.errors import ConfigError
from protocol.codec import DEFAULT_NODE_ID


def _parse_assignments(items: list[str]) -> list[tuple[int, int]]:
    from firmware_model.params import PARAM_IDS, PARAMS

    out: list[tuple[int, int]] = []
    for item in items:
        name, sep, text = item.partition("=")
        if not sep:
            raise ConfigError("NAME=VALUE", item, "a parameter name, '=', an integer word")
        if name not in PARAM_IDS:
            raise ConfigError("NAME", name, f"one of the {len(PARAMS)} parameter names (`ddmr params get` lists them)")
        try:
            value = int(text, 0)
        except ValueError:
            raise ConfigError(name, text, "an integer (decimal, or 0x... hex)") from None
        pid = PARAM_IDS[name]
        _, _, lo, hi = PARAMS[pid]
        if not lo <= value <= hi:
            raise ConfigError(name, value, f"[{lo}, {hi}]")
        out.append((pid, value))
    return out


def _words_table(words: list[int]) -> list[dict[str, Any]]:
    from firmware_model.params import PARAMS

    return [{"id": i, "name": name, "value": w, "lo": lo, "hi": hi} for (i, name, lo, hi), w in zip(PARAMS, words, strict=True)]


def _run(args: argparse.Namespace, action: Any) -> int:
    from hil.bus import host_filters, open_bus
    from hil.host_link import HostLink, HostLinkError

    spec = spec_from_args(args)
    bus, desc = open_bus(spec.interface, spec.channel, bitrate=spec.bitrate, options=dict(spec.options),
                         can_filters=host_filters(args.node_id))
    try:
        link = HostLink(bus, node_id=args.node_id, reply_timeout_s=args.reply_timeout)
        try:
            link.connect(timeout_s=args.timeout)
            out = action(link)
        except HostLinkError as exc:
            print(f"ddmr params {args.params_command}: {exc}", file=sys.stderr)
            return CHECK_FAILED
    finally:
        bus.shutdown()
    out = {"bus": desc, "node_id": args.node_id, "requests": link.requests, "retries": link.retries_used} | out
    if args.json:
        json.dump(out, sys.stdout, sort_keys=True)
        print()
    else:
        for row in out.get("words", []):
            print(f"{row['id']:2d} {row['name']:<18s} {row['value']:>12d}   [{row['lo']}, {row['hi']}]")
        for key in ("written", "signature"):
            if key in out:
                v = out[key]
                print(f"{key}: {f'0x{v:08x}' if key == 'signature' and v is not None else v}")
    return OK


def _get(args: argparse.Namespace) -> int:
    from firmware_model.params import params_crc

    def action(link: Any) -> dict[str, Any]:
        words = link.read_all(staged=args.staged)
        return {"staged": args.staged, "words": _words_table(words), "signature": params_crc(words)}

    return _run(args, action)


def _set(args: argparse.Namespace) -> int:
    todo = _parse_assignments(args.assignments)

    def action(link: Any) -> dict[str, Any]:
        for pid, value in todo:
            link.write(pid, value)
        out: dict[str, Any] = {"written": len(todo), "committed": False, "signature": None}
        if args.commit:
            staged = link.read_all(staged=True)
            out |= {"committed": True, "signature": link.commit(staged)}
        return out

    return _run(args, action)


def _push(args: argparse.Namespace) -> int:
    from firmware.fixed_controller import fixed_config
    from firmware_model.params import config_to_words
    from sim.scenario import load_scenario

    words = config_to_words(fixed_config(load_scenario(args.scenario)))

    def action(link: Any) -> dict[str, Any]:
        res = link.push(words)
        return {"scenario": args.scenario, "written": res.written, "committed": True, "signature": res.signature,
                "elapsed_s": res.elapsed_s}

    return _run(args, action)


def _common(p: argparse.ArgumentParser) -> None:
    add_bus_arguments(p)
    p.add_argument("--node-id", type=node_id, default=DEFAULT_NODE_ID, metavar="0..63",
                   help="the robot's node ID (default %(default)s)")
    p.add_argument("--timeout", type=in_range(0.1, 600, unit="s"), default=5.0, metavar="S",
                   help="wait this long for the controller's answer to the host's hello (default %(default)s)")
    p.add_argument("--reply-timeout", type=in_range(0.005, 10, unit="s"), default=0.1, metavar="S",
                   help="a request not answered within S is sent again, 5 times at most (default %(default)s)")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("params", help="the controller's parameter set over CAN: read, stage, commit")
    sub = parser.add_subparsers(dest="params_command", required=True)
    g = sub.add_parser("get", help="read the 50 words by name, and the set's CRC-32 signature")
    _common(g)
    g.add_argument("--staged", action="store_true", help="the staged words, not the active ones")
    g.set_defaults(func=_get)
    s = sub.add_parser("set", help="stage words (each checked against its bounds); --commit takes the staged set")
    _common(s)
    s.add_argument("assignments", nargs="+", metavar="NAME=VALUE", help="e.g. k1_q21=4194304 (see `ddmr params get`)")
    s.add_argument("--commit", action="store_true",
                   help="commit the staged set with its CRC-32 (refused while the controller runs its drive)")
    s.set_defaults(func=_set)
    p = sub.add_parser("push", help="stage and commit a scenario's whole parameter set (only differing words are sent)")
    _common(p)
    p.add_argument("scenario", metavar="NAME|PATH", help="shipped scenario name or a .toml path")
    p.set_defaults(func=_push)
