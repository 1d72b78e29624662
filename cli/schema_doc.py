"""`python -m cli.schema_doc --write docs/SCENARIOS.md`: the scenario file reference,
generated from sim.schema (a developer's tool, not a `ddmr` subcommand)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from sim.schema import markdown


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(allow_abbrev=False, prog="python -m cli.schema_doc", description="write docs/SCENARIOS.md")
    ap.add_argument("--write", metavar="FILE", default=None, help="write here instead of stdout")
    args = ap.parse_args(argv)
    text = markdown()
    if args.write:
        Path(args.write).write_text(text, encoding="utf-8")
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
