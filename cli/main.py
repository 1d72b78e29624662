"""`ddmr` entry point: dispatches to one subcommand module each.

Each module in SUBCOMMANDS exposes `register(subparsers)`, which adds its parser and
sets `func` (args -> exit code). Errors meant for users (common.errors.DdmrError) are
printed as one line on stderr with exit code 2, never as a traceback.
"""

from __future__ import annotations

import argparse
import difflib
import importlib
import os
import re
import sys
from collections.abc import Sequence
from typing import Any, NoReturn

from cli.exitcodes import BROKEN_PIPE
from common.errors import DdmrError

# Order here is the order in `ddmr --help`.
SUBCOMMANDS: tuple[str, ...] = (
    "cli.sim",
    "cli.scenario",
    "cli.tune",
    "cli.vcan",
    "cli.protocol",
    "cli.hil",
    "cli.ros",
    "cli.params",
    "cli.demo",
    "cli.sweep",
    "cli.montecarlo",
    "cli.bench",
    "cli.compare",
    "cli.results",
    "cli.faults",
    "cli.conformance",
    "cli.firmware",
    "cli.log",
)


class _Parser(argparse.ArgumentParser):
    """Every `ddmr` parser (subparsers inherit the class): no prefix matching of long options
    (`--generation` must not be taken for another flag it starts), and one error hook that
    adds "did you mean" for a misspelt subcommand, choice or flag."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs["allow_abbrev"] = False
        super().__init__(*args, **kwargs)
        self._seen_args: list[str] = []

    def parse_known_args(self, args: Sequence[str] | None = None, namespace: Any = None) -> Any:  # type: ignore[override]
        # the tokens this parser saw (a subparser is handed the rest of the line), for error()
        self._seen_args = list(sys.argv[1:] if args is None else args)
        return super().parse_known_args(args, namespace)

    def _flag_hints(self) -> list[str]:
        """A near-miss of one of this parser's long options for each unknown flag it saw
        (a leaf parser only: a parent sees its subcommands' flags too)."""
        if any(isinstance(a, argparse._SubParsersAction) for a in self._actions):
            return []
        flags = sorted({s for a in self._actions for s in a.option_strings if s.startswith("--")})
        hints = []
        for tok in self._seen_args:
            if tok == "--":
                break  # what follows is someone else's command line
            name = tok.split("=", 1)[0]
            if tok.startswith("--") and name not in flags:
                close = difflib.get_close_matches(name, flags, n=2, cutoff=0.6)
                if close:
                    hints.append(f"{name}: did you mean {' or '.join(close)}?")
        return hints

    def error(self, message: str) -> NoReturn:
        m = re.search(r"invalid choice: '([^']*)' \(choose from (.*)\)", message)
        if m:
            choices = [c.strip(" '") for c in m.group(2).split(",")]
            close = difflib.get_close_matches(m.group(1), choices, n=2, cutoff=0.6)
            if close:
                message += f"; did you mean {' or '.join(close)}?"
        hints = self._flag_hints()
        if hints:
            message += f" ({'; '.join(hints)})"
        self.print_usage(sys.stderr)
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="ddmr", description=__doc__.splitlines()[0] if __doc__ else None)
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name in SUBCOMMANDS:
        importlib.import_module(name).register(sub)
    return parser


def _chosen_parser(parser: argparse.ArgumentParser, args: argparse.Namespace) -> argparse.ArgumentParser:
    """The deepest subcommand parser the arguments selected (e.g. the one of `ddmr hil run`)."""
    while True:
        subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        if not subs:
            return parser
        name = getattr(args, subs[0].dest, None)
        if name is None or name not in subs[0].choices:
            return parser
        parser = subs[0].choices[name]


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
    args, extras = parser.parse_known_args(join_negative_values(sys.argv[1:] if argv is None else argv))
    if extras:
        # the subcommand's own usage, not ddmr's (argparse reports extras at the top level)
        _chosen_parser(parser, args).error(f"unrecognized arguments: {' '.join(extras)}")
    try:
        rc = args.func(args)
    except DdmrError as exc:
        print(f"ddmr {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"ddmr {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # the reader went away (`| head`): no traceback, and none at exit when Python flushes
        # stdout again (the Python docs' recipe: point stdout at devnull)
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return BROKEN_PIPE
    return int(rc or 0)


if __name__ == "__main__":
    sys.exit(main())
