"""`ddmr` entry point: dispatches to one subcommand module each.

Each module in SUBCOMMANDS exposes `register(subparsers)`, which adds its parser and
sets `func` (args -> exit code). Errors meant for users (sim.errors.DdmrError) are
printed as one line on stderr with exit code 2, never as a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import re
import sys
from collections.abc import Sequence

from sim.errors import DdmrError

# Order here is the order in `ddmr --help`.
SUBCOMMANDS: tuple[str, ...] = (
    "sim.cli_sim",
    "hil.cli.vcan",
    "hil.cli.protocol",
    "hil.cli.hil",
    "hil.cli.demo",
    "sim.cli_sweep",
    "hil.cli.montecarlo",
    "hil.cli.bench",
    "hil.cli.compare",
    "hil.cli.faults",
)


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        self.print_usage(sys.stderr)
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="ddmr", description=__doc__.splitlines()[0] if __doc__ else None)
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name in SUBCOMMANDS:
        importlib.import_module(name).register(sub)
    return parser


_NEGATIVE_VALUE = re.compile(r"^-(\d|\.\d)[0-9.eE+:-]*$")


def join_negative_values(argv: Sequence[str]) -> list[str]:
    """`--alpha -45:45` -> `--alpha=-45:45`: argparse takes a token that starts with '-'
    and is not a plain number for an option, so a negative range would be "expected one
    argument". Stops at a bare `--` (what follows is someone else's command line)."""
    out = list(argv)
    i = 0
    while i < len(out) - 1:
        tok = out[i]
        if tok == "--":
            break
        if tok.startswith("--") and "=" not in tok and _NEGATIVE_VALUE.match(out[i + 1]):
            out[i : i + 2] = [f"{tok}={out[i + 1]}"]
        i += 1
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(join_negative_values(sys.argv[1:] if argv is None else argv))
    try:
        rc = args.func(args)
    except DdmrError as exc:
        print(f"ddmr {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"ddmr {args.command}: interrupted", file=sys.stderr)
        return 130
    return int(rc or 0)


if __name__ == "__main__":
    sys.exit(main())
