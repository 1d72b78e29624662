"""Fail unless a junit XML file records at least one executed test and (optionally) no
skips, or only allow-listed skips that a later pass ran.

usage: python .ci/check_junit.py FILE [--no-skips] [--label TEXT]
       python .ci/check_junit.py FILE --allowed-skips LIST --ran-in A.xml[,B.xml] [--label TEXT]

LIST has one `test-id glob | reason substring` per line (# comments): a skipped test is
allowed only if a line matches its `classname::name` and its skip message, and only if
one of the --ran-in reports executed it (a skip nothing checks later is a failure).
"""

from __future__ import annotations

import fnmatch
import sys
import xml.etree.ElementTree as ET


def _cases(path: str) -> tuple[ET.Element, list[ET.Element]]:
    root = ET.parse(path).getroot()
    return root, list(root.iter("testcase"))


def _ident(case: ET.Element) -> str:
    return f"{case.get('classname')}::{case.get('name')}"


def _allowed(path: str) -> list[tuple[str, str]]:
    out = []
    with open(path, encoding="utf-8") as fh:
        for line in fh:
            line = line.split("#", 1)[0].strip()
            if line:
                pattern, _, reason = line.partition("|")
                out.append((pattern.strip(), reason.strip()))
    return out


def _executed(paths: list[str]) -> set[str]:
    done: set[str] = set()
    for p in paths:
        _, cases = _cases(p)
        for c in cases:
            if c.find("skipped") is None and c.find("failure") is None and c.find("error") is None:
                done.add(_ident(c))
    return done


def main(argv: list[str]) -> int:
    path = argv[0]
    no_skips = "--no-skips" in argv
    label = argv[argv.index("--label") + 1] if "--label" in argv else path
    allowed_file = argv[argv.index("--allowed-skips") + 1] if "--allowed-skips" in argv else None
    ran_in = argv[argv.index("--ran-in") + 1].split(",") if "--ran-in" in argv else []
    try:
        root, cases = _cases(path)
        later = _executed(ran_in)
        allowed = _allowed(allowed_file) if allowed_file else None
    except (OSError, ET.ParseError) as exc:
        print(f"{label}: cannot read a report or list: {exc}")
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
    if (no_skips or allowed is not None) and skipped:
        bad = 0
        for case in cases:
            sk = case.find("skipped")
            if sk is None:
                continue
            ident, msg = _ident(case), sk.get("message") or ""
            listed = allowed is not None and any(
                fnmatch.fnmatchcase(ident, pat) and reason in msg for pat, reason in allowed
            )
            if listed and ident in later:
                continue
            bad += 1
            why = "not allow-listed" if not listed else "allow-listed but no later pass executed it"
            print(f"  skipped ({why}): {ident}: {msg}")
        if bad:
            print(f"{label}: {bad} skip(s) nothing checks")
            return 1
        print(f"{label}: all {skipped} skips allow-listed and executed by a later pass")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
