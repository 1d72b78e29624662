"""`python -m cli.twin_bench [--steps N]`: time the fixed-point twin's inner and outer
step in CPython (firmware_model.bench) and print the table docs/FIRMWARE.md quotes."""

from __future__ import annotations

import argparse

from firmware_model.bench import measure, table_row


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(allow_abbrev=False, prog="python -m cli.twin_bench", description="time the fixed-point twin's steps in CPython")
    ap.add_argument("--steps", type=int, default=20000)
    args = ap.parse_args(argv)
    typical = measure(args.steps, jerky=False)
    worst = measure(args.steps, jerky=True)
    print("| step | samples | median [us] | mean [us] | p99 [us] |")
    print("|---|---|---|---|---|")
    print(table_row("inner, drive A (smooth counts)", typical[0]))
    print(table_row("outer, drive A (inner + kinematic law)", typical[1]))
    print(table_row("inner, drive B (alternating 400-count steps)", worst[0]))
    print(table_row("outer, drive B", worst[1]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
