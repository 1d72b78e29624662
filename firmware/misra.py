"""MISRA C:2012 check of the controller core and the drive-side protocol kit (cppcheck's
misra addon), against the deviation record firmware/misra_deviations.txt.

Why a record and not a clean sheet: the firmware is C99 integer code written to mirror the
Python twin expression by expression (Q-format shifts of signed values, early returns,
one bounded recursion in the kit), so some MISRA rules are broken on purpose. Each such
rule is accepted once per file, with its reason, in a cppcheck suppressions list; the
test (tests/firmware/test_misra.py) holds the code to it: no finding outside the record,
and no entry in the record that matches nothing any more.

Scope: firmware/src/fm_*.c and firmware/src/ddmr_drive.c, with the headers they include
(firmware/include/fm_*.h, ddmr_drive*.h). Not the ports (firmware/port/), and not the
generated protocol C: ddmr_e2e.h, which the kit includes, is exported into a temporary
directory for the run and its findings are suppressed in the record as generated code.

`run_misra()` runs cppcheck twice at once, without and with the suppressions, so that
the count of suppressed findings is cppcheck's own (the difference of the two passes),
not a re-implementation of its matching.

Rule texts: MISRA's are not shipped, and without a rule-texts file the addon gives every
finding the same message, which cppcheck then reports once per line (it drops a message
identical to one already reported on that line): a second rule broken on a line would be
hidden, in the full pass, behind the first. So the addon is handed a placeholder
rule-texts file (one invented rule, 99.99): every real rule then gets its own message
("misra violation R0N with no text ..."), and only a rule broken twice on one line still
counts once. Every output (the protocol export, cppcheck's
dump and ctu files) goes to a temporary directory outside the tree, so parallel test
workers never share a file.
"""

from __future__ import annotations

import fnmatch
import json
import re
import shutil
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from collections import Counter
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

from common.errors import DdmrError

REPO = Path(__file__).resolve().parents[1]
FIRMWARE_DIR = REPO / "firmware"
DEVIATIONS = FIRMWARE_DIR / "misra_deviations.txt"
# The Cortex-M4 targets' data model (ILP32, 4-byte wchar_t): the essential-type rules
# (10.x) judge the widths the MCU has, not the host's LP64.
PLATFORM = "arm32-wchar_t4"
DEFAULT_TIMEOUT_S = 180.0
# The placeholder rule-texts file (see the module docstring): its one rule is invented, so
# no MISRA text is reproduced, and every real rule gets a message of its own ("misra
# violation 1007 with no text in the supplied rule-texts-file" for 10.7).
RULE_TEXTS_PLACEHOLDER = (
    "Appendix A Summary of guidelines\n"
    "Rule 99.99 Advisory\n"
    "No rule texts are shipped: a finding names its rule by number.\n"
)
# cppcheck analyses without the system headers, taking <stdint.h>'s macros from its std.cfg,
# which spells INT64_MIN as -9223372036854775808: an unsigned literal (7.2, 10.4 findings
# that the C library's signed (-9223372036854775807LL - 1) does not have). This header,
# force-included into every file, restores the library's definition; its own findings (the
# #undef) are the check's, not the code's, and are left out of both passes.
STDINT_SHIM = (
    "/* firmware/misra.py: the C library's INT64_MIN for cppcheck (see STDINT_SHIM there). */\n"
    "#undef INT64_MIN\n"
    "#define INT64_MIN (-9223372036854775807LL - 1)\n"
)
# Frama-C's analysis-only branches (#if defined(__FRAMAC__): never compiled) are not
# firmware: the check leaves that configuration out (-U), as the compilers do.
UNDEFINED_MACROS = ("__FRAMAC__",)
# cppcheck ids that mean the analysis itself failed or is incomplete, never a finding to
# record: a syntax error, a crash, an #error, a macro cppcheck cannot expand.
FATAL_IDS = frozenset({
    "syntaxError", "internalError", "internalAstError", "cppcheckError", "preprocessorErrorDirective",
    "unknownMacro", "misra-config",
})
_ADDON_FAILED = re.compile(r"Did not find addon|Failed to execute addon|Bailing out from analysis")


class MisraError(DdmrError):
    """cppcheck or its misra addon is missing, failed, or could not analyse a file: the
    check has no verdict (the message is cppcheck's own)."""


@dataclass(frozen=True)
class Finding:
    """One cppcheck report: `rule` is its id (misra-c2012-R.N, or a cppcheck check's own
    id such as unassignedVariable), `file` as cppcheck names it (repo-relative in the tree)."""

    rule: str
    file: str
    line: int
    column: int
    message: str

    def __str__(self) -> str:
        return f"{self.file}:{self.line}:{self.column}: {self.rule}"


@dataclass(frozen=True)
class Deviation:
    """One entry of a suppressions list, `rule:file[:line]` (`file` a glob, `*` any text
    including '/'; `rule` an id or `*`), matched as cppcheck 2.10 matches it.
    `list_line` is its line in the list, for error messages."""

    rule: str
    file: str | None
    line: int | None
    list_line: int

    def matches(self, finding: Finding) -> bool:
        if self.rule not in ("*", finding.rule):
            return False
        if self.file is not None and not fnmatch.fnmatchcase(finding.file, self.file):
            return False
        return self.line is None or self.line == finding.line

    def __str__(self) -> str:
        parts = [self.rule, *([self.file] if self.file is not None else []),
                 *([str(self.line)] if self.line is not None else [])]
        return ":".join(parts)


@dataclass(frozen=True)
class MisraResult:
    """What one `run_misra()` found.

    findings: reports not covered by the deviation list (0 is a pass);
    suppressed: reports the list covers (all findings - findings);
    by_rule: every report before suppression, counted per id;
    files: the C files given to cppcheck (headers are analysed through them);
    seconds: wall time of the whole check (export and both passes);
    unsuppressed_lines: `file:line:col: id` of each finding, for a failure message;
    all_findings: every report before suppression (for the stale-entry check).
    """

    findings: int
    suppressed: int
    by_rule: dict[str, int]
    files: tuple[str, ...]
    cppcheck_version: str
    seconds: float
    unsuppressed_lines: tuple[str, ...]
    all_findings: tuple[Finding, ...] = field(default=(), repr=False)


def scope_sources() -> tuple[Path, ...]:
    """The C files the record covers: the controller core and the drive kit."""
    src = FIRMWARE_DIR / "src"
    return (*sorted(src.glob("fm_*.c")), src / "ddmr_drive.c")


def load_deviations(path: Path) -> tuple[Deviation, ...]:
    """Parse a cppcheck suppressions list (blank lines and `#` or `//` comments skipped).
    Raises MisraError on a malformed entry, naming its line."""
    out: list[Deviation] = []
    for no, raw in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
        text = raw.strip()
        if text == "#":
            raise MisraError(f"{path}:{no}: cppcheck 2.10 does not read a lone '#' as a comment: write '# ...'")
        if not text or text.startswith(("#", "//")):
            continue
        parts = text.split(":")
        if len(parts) > 3 or not parts[0] or any(not p for p in parts[1:]):
            raise MisraError(f"{path}:{no}: {text!r} is not rule[:file[:line]]")
        line: int | None = None
        if len(parts) == 3:
            if not parts[2].isdigit():
                raise MisraError(f"{path}:{no}: line {parts[2]!r} of {text!r} is not a number")
            line = int(parts[2])
        out.append(Deviation(parts[0], parts[1] if len(parts) > 1 else None, line, no))
    return tuple(out)


def deviation_counts(result: MisraResult, deviations: Sequence[Deviation]) -> list[tuple[Deviation, int]]:
    """How many of the run's findings (before suppression) each entry matches; an entry
    with 0 is stale (the code it excused changed)."""
    return [(d, sum(1 for f in result.all_findings if d.matches(f))) for d in deviations]


def stale_deviations(result: MisraResult, deviations: Sequence[Deviation]) -> tuple[Deviation, ...]:
    """The entries that match no finding of the run."""
    return tuple(d for d, n in deviation_counts(result, deviations) if n == 0)


def _rel(path: Path) -> str:
    """A source's name for cppcheck: repo-relative inside the tree (the list's entries are
    written so), absolute elsewhere (a test's tmp_path file)."""
    p = path.resolve()
    try:
        return str(p.relative_to(REPO))
    except ValueError:
        return str(p)


def write_addon_config(out_dir: Path) -> Path:
    """misra.json in out_dir: cppcheck's addon description running the installed misra.py
    with the placeholder rule texts (also in out_dir). Returns the JSON's path."""
    texts = out_dir / "misra_rule_texts.txt"
    texts.write_text(RULE_TEXTS_PLACEHOLDER, encoding="utf-8")
    cfg = out_dir / "misra.json"
    cfg.write_text(json.dumps({"script": "misra.py", "args": [f"--rule-texts={texts}"]}), encoding="utf-8")
    return cfg


def cppcheck_command(sources: Sequence[str], *, protocol_dir: Path, build_dir: Path, addon: Path,
                     shim: Path, suppressions: Path | None, executable: str = "cppcheck") -> list[str]:
    """The cppcheck invocation (run from the repository root): C99, the misra addon (as
    `addon`, write_addon_config's JSON) and the style checks on the MCU's data model, the
    Makefile's include path plus the exported protocol headers, STDINT_SHIM (`shim`)
    force-included and its own findings dropped."""
    return [
        executable, f"--addon={addon}", "--std=c99", "--enable=style", f"--platform={PLATFORM}",
        *(f"-U{m}" for m in UNDEFINED_MACROS), f"--include={shim}", f"--suppress=*:{shim}",
        "--quiet", "--xml", "--xml-version=2", f"--cppcheck-build-dir={build_dir}",
        *([f"--suppressions-list={suppressions}"] if suppressions is not None else []),
        "-Ifirmware/include", "-Ifirmware/port/replay", f"-I{protocol_dir}",
        *sources,
    ]


def _parse(xml_text: str, what: str) -> tuple[str, list[Finding]]:
    """(cppcheck version, findings) of a --xml-version=2 report; MisraError for a report
    that is not one or that says the analysis failed."""
    try:
        root = ET.fromstring(xml_text)
    except ET.ParseError as exc:
        raise MisraError(f"{what}: no XML report ({exc}): {xml_text.strip()[-400:]!r}") from exc
    ver = root.find("cppcheck")
    version = ver.get("version", "?") if ver is not None else "?"
    out: list[Finding] = []
    for err in root.iter("error"):
        rule = err.get("id", "?")
        loc = err.find("location")
        f = Finding(
            rule=rule,
            file=loc.get("file", "?") if loc is not None else "?",
            line=int(loc.get("line", "0")) if loc is not None else 0,
            column=int(loc.get("column", "0")) if loc is not None else 0,
            message=err.get("msg", ""),
        )
        if rule in FATAL_IDS:
            raise MisraError(f"{what}: cppcheck could not analyse {f}: {f.message}")
        out.append(f)
    return version, out


def _run_pass(cmd: list[str], timeout_s: float, what: str) -> tuple[str, list[Finding]]:
    try:
        res = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=timeout_s, check=False)
    except subprocess.TimeoutExpired as exc:
        raise MisraError(f"{what}: cppcheck took more than {timeout_s:g} s") from exc
    except OSError as exc:
        raise MisraError(f"{what}: cannot run {cmd[0]}: {exc}") from exc
    # --xml writes the report to stderr; progress and addon messages go to stdout
    m = _ADDON_FAILED.search(res.stdout) or _ADDON_FAILED.search(res.stderr)
    if res.returncode != 0 or m is not None:
        tail = " | ".join((res.stdout.strip() + "\n" + res.stderr.strip()).strip().splitlines()[-8:])
        raise MisraError(f"{what}: cppcheck failed (exit {res.returncode}): {tail}")
    return _parse(res.stderr, what)


def run_misra(*, deviations: Path | None = None, timeout_s: float = DEFAULT_TIMEOUT_S,
              sources: Sequence[Path] | None = None, extra_sources: Sequence[Path] = (),
              executable: str = "cppcheck") -> MisraResult:
    """Check `sources` (default: the record's scope, `scope_sources()`) plus
    `extra_sources` against the suppressions list `deviations` (default: the shipped
    firmware/misra_deviations.txt). Raises MisraError when cppcheck is not installed,
    fails, times out (each pass gets timeout_s) or cannot analyse a file."""
    t0 = time.monotonic()
    if shutil.which(executable) is None:
        raise MisraError(f"{executable} not found (apt-get install cppcheck: it ships the misra addon)")
    dev_path = (DEVIATIONS if deviations is None else deviations).resolve()
    if not dev_path.is_file():
        raise MisraError(f"deviation list {dev_path} does not exist")
    load_deviations(dev_path)  # a malformed entry fails here, named, not inside cppcheck
    names = tuple(_rel(p) for p in (*(scope_sources() if sources is None else sources), *extra_sources))
    if not names:
        raise MisraError("no source files to check")
    for n in names:
        if not (REPO / n).is_file():
            raise MisraError(f"source {n} does not exist")
    from protocol.export import export  # the generated C the kit includes (ddmr_e2e.h)

    with tempfile.TemporaryDirectory(prefix="ddmr-misra-") as tmp:
        tmp_dir = Path(tmp)
        proto = tmp_dir / "protocol"
        export(proto)
        addon = write_addon_config(tmp_dir)
        shim = tmp_dir / "misra_stdint_shim.h"
        shim.write_text(STDINT_SHIM, encoding="utf-8")
        passes = {"all": None, "with deviations": dev_path}
        cmds = {}
        for what, supp in passes.items():
            build = tmp_dir / ("build-" + what.replace(" ", "-"))
            build.mkdir()
            cmds[what] = cppcheck_command(names, protocol_dir=proto, build_dir=build, addon=addon,
                                          shim=shim, suppressions=supp, executable=executable)
        with ThreadPoolExecutor(max_workers=len(cmds)) as pool:
            futures = {what: pool.submit(_run_pass, cmd, timeout_s, what) for what, cmd in cmds.items()}
            results = {what: fut.result() for what, fut in futures.items()}
    version, everything = results["all"]
    _, left = results["with deviations"]
    if Counter(left) - Counter(everything):
        extra = sorted(str(f) for f in (Counter(left) - Counter(everything)).elements())
        raise MisraError(f"the suppressed pass reported what the full pass did not: {extra[:5]}")
    by_rule = dict(sorted(Counter(f.rule for f in everything).items(), key=lambda kv: _rule_key(kv[0])))
    return MisraResult(
        findings=len(left),
        suppressed=len(everything) - len(left),
        by_rule=by_rule,
        files=names,
        cppcheck_version=version,
        seconds=time.monotonic() - t0,
        unsuppressed_lines=tuple(sorted(str(f) for f in left)),
        all_findings=tuple(sorted(everything, key=lambda f: (f.file, f.line, f.column, f.rule))),
    )


def _rule_key(rule: str) -> tuple[int, tuple[int, ...], str]:
    """misra-c2012-R.N in rule order (2.5 before 10.1), other cppcheck ids after them."""
    m = re.fullmatch(r"misra-c2012-(\d+)\.(\d+)", rule)
    return (0, (int(m.group(1)), int(m.group(2))), "") if m else (1, (), rule)


def summary(result: MisraResult, deviations: Sequence[Deviation] = ()) -> str:
    """A plain-text report: the figures, the findings by rule, each entry's matches."""
    lines = [
        f"cppcheck {result.cppcheck_version}, misra addon, {len(result.files)} files, {result.seconds:.1f} s: "
        f"{sum(result.by_rule.values())} findings, {result.suppressed} deviated, {result.findings} not",
        "by rule: " + ", ".join(f"{r.removeprefix('misra-c2012-')} {n}" for r, n in result.by_rule.items()),
    ]
    lines += [f"  {n:4d}  {d}" for d, n in deviation_counts(result, deviations)]
    lines += [f"NOT DEVIATED: {s}" for s in result.unsuppressed_lines]
    return "\n".join(lines)


def main() -> int:
    """`python3 -m firmware.misra`: the check with the shipped list; exit 1 on a finding
    outside it or a stale entry (no options: the command line's parsing lives in cli/)."""
    try:
        res = run_misra()
    except MisraError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    devs = load_deviations(DEVIATIONS)
    print(summary(res, devs))
    stale = stale_deviations(res, devs)
    for d in stale:
        print(f"STALE: {DEVIATIONS.name}:{d.list_line}: {d} matches no finding")
    return 1 if res.findings or stale else 0


if __name__ == "__main__":
    raise SystemExit(main())
