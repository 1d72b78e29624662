"""Write docs/CLI.md from the `ddmr` argparse parsers and the exit-code table.

    python -m cli.docgen --write   # regenerate docs/CLI.md
    python -m cli.docgen --check   # exit 1 (with a diff) when docs/CLI.md is stale

The usage lines are formatted at a fixed width, so the file does not depend on the
terminal. tests/cli/test_cli_docs.py runs the check.
"""

from __future__ import annotations

import argparse
import difflib
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path

from cli.exitcodes import CHECKS, EXIT_MEANINGS
from cli.main import build_parser

ROOT = Path(__file__).resolve().parents[1]
CLI_MD = ROOT / "docs" / "CLI.md"
WIDTH = 92
REGENERATE = "python -m cli.docgen --write"


def _subparsers(p: argparse.ArgumentParser) -> argparse._SubParsersAction[argparse.ArgumentParser] | None:
    for a in p._actions:
        if isinstance(a, argparse._SubParsersAction):
            return a
    return None


def walk(p: argparse.ArgumentParser, path: tuple[str, ...] = ()) -> Iterator[tuple[tuple[str, ...], argparse.ArgumentParser, str]]:
    """(command path, its parser, its one-line help) for every leaf command, in --help order."""
    sub = _subparsers(p)
    if sub is None:
        return
    helps = {a.dest: a.help or "" for a in sub._choices_actions}
    for name, child in sub.choices.items():
        if _subparsers(child) is None:
            yield (*path, name), child, helps.get(name, "")
        else:
            yield from walk(child, (*path, name))


def leaf_commands() -> dict[str, argparse.ArgumentParser]:
    """'hil run' -> its parser, for every leaf command."""
    return {" ".join(path): parser for path, parser, _ in walk(build_parser())}


def usage(p: argparse.ArgumentParser) -> str:
    fmt = argparse.HelpFormatter(p.prog, width=WIDTH)
    fmt.add_usage(p.usage, p._actions, p._mutually_exclusive_groups, prefix="")
    return fmt.format_help().strip()


def _cell(text: str) -> str:
    return " ".join(text.split()).replace("|", "\\|")


def _option_rows(p: argparse.ArgumentParser) -> list[str]:
    fmt = argparse.HelpFormatter(p.prog, width=WIDTH)
    rows = []
    for a in p._actions:
        if isinstance(a, argparse._HelpAction) or a.help == argparse.SUPPRESS:
            continue
        names = ", ".join(a.option_strings) if a.option_strings else (a.metavar if isinstance(a.metavar, str) else a.dest)
        if a.option_strings and a.nargs != 0:
            metavar = a.metavar if isinstance(a.metavar, str) else None
            if a.choices is not None and metavar is None:
                metavar = "|".join(str(c) for c in a.choices)
            names += " " + (metavar or a.dest.upper())
        default = "" if a.default in (None, False, argparse.SUPPRESS) or a.required else f"`{a.default}`"
        if a.required:
            default = "required"
        helptext = fmt._expand_help(a) if a.help else ""
        if isinstance(a, argparse._AppendAction):
            helptext += " (repeatable)" if "repeatable" not in helptext else ""
        rows.append(f"| `{_cell(names)}` | {_cell(default)} | {_cell(helptext)} |")
    return rows


def render() -> str:
    L = [
        "# Command-line reference: `ddmr`",
        "",
        f"Generated from the argparse parsers by `{REGENERATE}`; do not edit by hand",
        "(`tests/cli/test_cli_docs.py` fails when this file and the parsers disagree).",
        "Angles on the command line are in degrees where the option says `[deg]`",
        "(`ddmr sweep --alpha`); every file and JSON key ending in `_rad` is in radians.",
        "What each command writes: [OUTPUTS.md](OUTPUTS.md).",
        "",
        "## Exit codes",
        "",
        "| code | meaning |",
        "|---:|---|",
        *(f"| {code} | {_cell(text)} |" for code, text in EXIT_MEANINGS),
        "",
        "What exit code 1 (a check failed) means per command; `-` means the command makes no",
        "check and exits 0 whenever it ran:",
        "",
        "| command | exit 1 means |",
        "|---|---|",
    ]
    leaves = list(walk(build_parser()))
    for path, _, _ in leaves:
        L.append(f"| `ddmr {' '.join(path)}` | {_cell(CHECKS.get(' '.join(path)) or '-')} |")
    L.append("")
    for path, p, helptext in leaves:
        L += [f"## `ddmr {' '.join(path)}`", "", _cell(helptext).replace("\\|", "|") + ".", ""]
        if p.description and p.description != helptext:
            desc = p.description.strip()
            if desc.startswith('"""') or "\n\n" in desc:
                desc = desc.split("\n\n")[0]
            L += [" ".join(desc.split()), ""]
        L += ["```", usage(p), "```", ""]
        rows = _option_rows(p)
        if rows:
            L += ["| option | default | meaning |", "|---|---|---|", *rows, ""]
    return "\n".join(L).rstrip() + "\n"


def check(path: Path = CLI_MD) -> list[str]:
    """The diff between the file and what render() writes (empty: up to date)."""
    want = render()
    have = path.read_text(encoding="utf-8") if path.exists() else ""
    if have == want:
        return []
    return list(difflib.unified_diff(have.splitlines(), want.splitlines(), str(path), "generated", lineterm="", n=1))


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(allow_abbrev=False, prog="python -m cli.docgen", description=__doc__.splitlines()[0] if __doc__ else None)
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument("--write", action="store_true", help="regenerate docs/CLI.md")
    g.add_argument("--check", action="store_true", help="exit 1 when docs/CLI.md is stale")
    args = ap.parse_args(argv)
    if args.write:
        CLI_MD.write_text(render(), encoding="utf-8")
        print(f"wrote {CLI_MD.relative_to(ROOT)}")
        return 0
    diff = check()
    if diff:
        print("\n".join(diff[:80]))
        print(f"docs/CLI.md is stale: run `{REGENERATE}`", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
