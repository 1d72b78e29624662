"""The MISRA C:2012 record (firmware/misra_deviations.txt) holds: cppcheck's misra addon
finds nothing in the controller core and the drive kit that the record does not accept,
and the record accepts nothing that is not there any more (a stale entry would hide the
next violation of its rule in its file). And the check can fail: without the record it
reports every finding, and a planted `goto` (rule 15.1) is reported under its rule, with
and without the shipped record.

cppcheck (Debian's package ships the misra addon) must be installed: without it these
tests fail with MisraError's message rather than skip, since a skipped check is no check.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from firmware.misra import (
    DEVIATIONS,
    Deviation,
    Finding,
    MisraError,
    MisraResult,
    load_deviations,
    run_misra,
    scope_sources,
    stale_deviations,
)

GOTO_C = """\
int misra_goto_probe(int x);

int misra_goto_probe(int x)
{
    int y = x;
    if (y > 0) {
        goto done;
    }
    y = 1;
done:
    return y;
}
"""


@pytest.fixture(scope="module")
def shipped() -> MisraResult:
    """One check of the scope against the shipped record, shared by the tests below."""
    return run_misra()


def test_shipped_record_leaves_no_finding(shipped: MisraResult) -> None:
    assert shipped.findings == 0, "MISRA findings outside firmware/misra_deviations.txt:\n" + "\n".join(
        shipped.unsuppressed_lines)
    assert shipped.suppressed == sum(shipped.by_rule.values()) > 0
    assert set(shipped.files) == {str(p.relative_to(DEVIATIONS.parents[1])) for p in scope_sources()}
    assert "firmware/src/ddmr_drive.c" in shipped.files and "firmware/src/fm_controller.c" in shipped.files
    assert shipped.cppcheck_version
    assert shipped.seconds < 120.0  # two passes at once: about 6-10 s on this machine


def test_every_deviation_matches_a_finding(shipped: MisraResult) -> None:
    devs = load_deviations(DEVIATIONS)
    assert devs, "the record has no entries"
    stale = stale_deviations(shipped, devs)
    assert not stale, "entries that match no finding any more (delete them): " + ", ".join(
        f"line {d.list_line}: {d}" for d in stale)


def test_record_is_per_file_and_rule() -> None:
    """Per-line entries break on every edit above them: the record has none, and every
    entry names a rule and a file of the scope (or, for generated code, a glob)."""
    for d in load_deviations(DEVIATIONS):
        assert d.line is None, f"line {d.list_line}: {d} is a per-line entry"
        assert d.file is not None, f"line {d.list_line}: {d} names no file"
        if d.rule == "*":
            assert d.file.startswith("*/"), f"line {d.list_line}: only generated files are suppressed whole"
        else:
            assert (DEVIATIONS.parents[1] / d.file).is_file(), f"line {d.list_line}: {d.file} does not exist"


def test_without_the_record_every_finding_is_reported(tmp_path: Path) -> None:
    empty = tmp_path / "none.txt"
    empty.write_text("# no deviations\n")
    res = run_misra(deviations=empty)
    assert res.suppressed == 0
    assert res.findings == sum(res.by_rule.values()) > 0
    assert len(res.unsuppressed_lines) == res.findings
    assert res.by_rule.get("misra-c2012-17.2", 0) > 0  # the kit's bounded recursion, for one


def test_a_goto_is_reported_under_rule_15_1(tmp_path: Path) -> None:
    src = tmp_path / "probe.c"
    src.write_text(GOTO_C)
    empty = tmp_path / "none.txt"
    empty.write_text("")
    res = run_misra(deviations=empty, sources=[src])
    assert res.files == (str(src.resolve()),)
    assert res.by_rule.get("misra-c2012-15.1") == 1
    assert any(line.endswith("misra-c2012-15.1") and ":7:" in line for line in res.unsuppressed_lines), \
        res.unsuppressed_lines


def test_the_record_does_not_hide_a_new_violation(tmp_path: Path) -> None:
    """The shipped record with the scope plus the probe: only the probe's findings remain."""
    src = tmp_path / "probe.c"
    src.write_text(GOTO_C)
    res = run_misra(extra_sources=[src])
    assert res.findings >= 1
    assert all(line.startswith(str(src.resolve())) for line in res.unsuppressed_lines), res.unsuppressed_lines
    assert any(line.endswith("misra-c2012-15.1") for line in res.unsuppressed_lines)


def test_cppcheck_missing_or_failing_is_an_error(tmp_path: Path) -> None:
    with pytest.raises(MisraError, match="not found"):
        run_misra(executable="cppcheck-not-installed-here")
    bad = tmp_path / "bad.c"
    bad.write_text("int f(int x) { return x +; }\n")
    with pytest.raises(MisraError, match="syntax"):
        run_misra(sources=[bad])
    lone = tmp_path / "lone.txt"
    lone.write_text("#\nmisra-c2012-15.5:firmware/src/ddmr_drive.c\n")
    with pytest.raises(MisraError, match="lone"):
        run_misra(deviations=lone)


def test_deviation_matching_follows_cppcheck() -> None:
    f = Finding("misra-c2012-15.5", "firmware/src/ddmr_drive.c", 37, 9, "")
    assert Deviation("misra-c2012-15.5", "firmware/src/ddmr_drive.c", None, 1).matches(f)
    assert Deviation("misra-c2012-15.5", "firmware/src/ddmr_drive.c", 37, 1).matches(f)
    assert not Deviation("misra-c2012-15.5", "firmware/src/ddmr_drive.c", 38, 1).matches(f)
    assert not Deviation("misra-c2012-15.7", "firmware/src/ddmr_drive.c", None, 1).matches(f)
    assert Deviation("*", "*/ddmr_drive.c", None, 1).matches(f)
    assert not Deviation("*", "*/ddmr_e2e.h", None, 1).matches(f)
    assert Deviation("misra-c2012-15.5", None, None, 1).matches(f)
