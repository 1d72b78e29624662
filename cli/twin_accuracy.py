"""`python -m cli.twin_accuracy [--write FILE]`: the fixed-point twin's Q formats and their
accuracy against float (firmware_model.accuracy), printed or written into a markdown file."""

from __future__ import annotations

import argparse
from pathlib import Path

from firmware_model.accuracy import accuracy_table, format_table, replace_block


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(allow_abbrev=False, prog="python -m cli.twin_accuracy", description="the fixed-point twin's Q formats and their accuracy")
    ap.add_argument("--write", type=Path, help="update the tables in this markdown file")
    args = ap.parse_args(argv)
    acc = accuracy_table()
    fmt = format_table()
    if args.write:
        text = args.write.read_text()
        text = replace_block(text, "formats", fmt)
        text = replace_block(text, "accuracy", acc)
        args.write.write_text(text)
        print(f"updated {args.write}")
    print(fmt)
    print()
    print(acc)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
