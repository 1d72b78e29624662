"""Fail unless a junit XML file records at least one executed test and (optionally) no skips.

usage: python .ci/check_junit.py FILE [--no-skips] [--label TEXT]
"""

from __future__ import annotations

import sys
import xml.etree.ElementTree as ET


def main(argv: list[str]) -> int:
    path = argv[0]
    no_skips = "--no-skips" in argv
    label = argv[argv.index("--label") + 1] if "--label" in argv else path
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as exc:
        print(f"{label}: no readable junit report at {path}: {exc}")
        return 1
    suites = [root] if root.tag == "testsuite" else list(root.iter("testsuite"))
    tests = sum(int(s.get("tests", 0)) for s in suites)
    skipped = sum(int(s.get("skipped", 0)) for s in suites)
    failed = sum(int(s.get("failures", 0)) + int(s.get("errors", 0)) for s in suites)
    ran = tests - skipped
    print(f"{label}: {tests} collected, {ran} executed, {skipped} skipped, {failed} failed/errors")
    if ran <= 0:
        print(f"{label}: no test executed")
        return 1
    if failed:
        return 1
    if no_skips and skipped:
        for case in root.iter("testcase"):
            sk = case.find("skipped")
            if sk is not None:
                print(f"  skipped: {case.get('classname')}::{case.get('name')}: {sk.get('message')}")
        print(f"{label}: {skipped} test(s) skipped where none may be")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
