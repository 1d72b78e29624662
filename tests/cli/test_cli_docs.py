"""docs/CLI.md, the README's CLI table and every `ddmr ...` line in the docs agree with the
parsers; the exit codes are the documented ones (real runs, no mocks)."""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from cli import docgen
from cli.exitcodes import CHECKS, EXIT_MEANINGS

ROOT = Path(__file__).resolve().parents[2]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def test_cli_md_is_generated_from_the_parsers() -> None:
    diff = docgen.check()
    assert not diff, "docs/CLI.md is stale; run `python -m cli.docgen --write`:\n" + "\n".join(diff[:60])


def test_every_command_has_an_exit_code_entry() -> None:
    leaves = set(docgen.leaf_commands())
    assert leaves - set(CHECKS) == set(), f"add these commands to cli/exitcodes.py CHECKS: {sorted(leaves - set(CHECKS))}"
    assert set(CHECKS) - leaves == set(), f"CHECKS names commands that do not exist: {sorted(set(CHECKS) - leaves)}"
    assert [c for c, _ in EXIT_MEANINGS][:3] == [0, 1, 2]


def test_every_option_has_help() -> None:
    missing = [
        f"ddmr {cmd} {'/'.join(a.option_strings) or a.dest}"
        for cmd, p in docgen.leaf_commands().items()
        for a in p._actions
        if not isinstance(a, argparse._HelpAction) and not a.help
    ]
    assert missing == [], f"options without help= (docs/CLI.md would say nothing): {missing}"


# --- `ddmr ...` invocations quoted in README.md and docs/*.md ---------------------------

_STOP = {"--", "&&", "||", ";", "|", "<", ">", "#", "2>&1"}


def _invocations(text: str) -> list[str]:
    spans = re.findall(r"`(ddmr [^`]+)`", text)
    blocks = re.findall(r"```[a-z]*\n(.*?)```", text, flags=re.S)
    lines = [ln.strip().removeprefix("$ ") for b in blocks for ln in b.splitlines()]
    return spans + [ln for ln in lines if ln.startswith("ddmr ")]


def _tokens(inv: str) -> list[str]:
    return inv.replace("\\|", "|").split()[1:]


def _resolve(tokens: list[str]) -> tuple[list[str], list[str]]:
    """(leaf command paths the tokens name, the remaining tokens)."""
    root = docgen.build_parser()
    frontier: list[tuple[str, argparse.ArgumentParser]] = [("", root)]
    i = 0
    while i < len(tokens):
        subs = [(path, docgen._subparsers(p)) for path, p in frontier]
        if any(s is None for _, s in subs):
            break
        names = tokens[i].split("|")
        nxt = []
        for path, s in subs:
            assert s is not None
            for n in names:
                if n not in s.choices:
                    return [], tokens  # not a command path: reported by the caller
                nxt.append((f"{path} {n}".strip(), s.choices[n]))
        frontier = nxt
        i += 1
    leaves = [path for path, p in frontier if docgen._subparsers(p) is None]
    return leaves, tokens[i:]


def _flags(rest: list[str]) -> list[str]:
    out = []
    for t in rest:
        if t in _STOP or t.startswith("#"):
            break
        m = re.match(r"^[\[(]*(--[a-z][a-z0-9-]*)", t)
        if m:
            out.append(m.group(1))
    return out


def _doc_invocations() -> list[tuple[str, str]]:
    return [(doc.name, inv) for doc in DOCS for inv in _invocations(doc.read_text(encoding="utf-8"))]


def test_docs_quote_only_real_commands_and_options() -> None:
    leaves = docgen.leaf_commands()
    bad = []
    for doc, inv in _doc_invocations():
        toks = _tokens(inv)
        paths, rest = _resolve(toks)
        if not paths:
            if toks and toks[0] in {a.split()[0] for a in leaves}:
                continue  # a group named alone (`ddmr hil plant ...`, `ddmr vcan`)
            bad.append(f"{doc}: `{inv}`: no such command")
            continue
        for path in paths:
            known = {s for a in leaves[path]._actions for s in a.option_strings}
            bad += [f"{doc}: `{inv}`: ddmr {path} has no option {f}" for f in _flags(rest) if f not in known]
    assert bad == [], "\n".join(bad)


def _readme_cli_rows() -> list[str]:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    section = text.split("\n## The CLI\n", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"^\| `(ddmr [^`]+)`", section, flags=re.M)


def test_readme_cli_table_shows_required_options_bare_and_optional_ones_bracketed() -> None:
    rows = _readme_cli_rows()
    assert rows, "README's '## The CLI' table has no `ddmr ...` rows"
    leaves = docgen.leaf_commands()
    top = {path.split()[0] for path in leaves}
    named = {_tokens(r)[0].split("|")[0] for r in rows}
    assert top - named == set(), f"README's CLI table has no row for: {sorted(top - named)}"
    bad = []
    for row in rows:
        toks = _tokens(row)
        paths, rest = _resolve(toks)
        for path in paths:
            for a in leaves[path]._actions:
                for tok in rest:
                    m = re.match(r"^(\[?)(--[a-z][a-z0-9-]*)", tok)
                    if m and m.group(2) in a.option_strings and bool(m.group(1)) == a.required:
                        bad.append(f"`{row}`: {m.group(2)} is {'required' if a.required else 'optional'}")
            required = [a.option_strings[0] for a in leaves[path]._actions if a.required and a.option_strings]
            bad += [f"`{row}`: required {r} not shown" for r in required if r not in _flags(rest)]
    assert bad == [], "\n".join(bad)


# --- exit codes, from real runs -----------------------------------------------------------


def _ddmr(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "cli.main", *args], cwd=cwd, capture_output=True, text=True, timeout=300,
        # the repo first, and whatever was there (the network guard's folder) kept
        env={**__import__("os").environ,
             "PYTHONPATH": __import__("os").pathsep.join([str(ROOT), __import__("os").environ.get("PYTHONPATH", "")])},
    )


def test_hil_run_exits_0_when_it_matches_and_1_with_one_line_when_forced_to_mismatch(tmp_path: Path) -> None:
    ok = _ddmr("hil", "run", "--bus", "virtual", "--duration", "0.1", "--out", str(tmp_path / "ok"), "--json", cwd=tmp_path)
    assert ok.returncode == 0, ok.stderr
    assert json.loads(ok.stdout)["matches_inprocess"] is True
    # the wire run (firmware model) checked against an in-process run of the float controller:
    # a genuine mismatch, found by the same comparison a broken link would fail
    bad = _ddmr(
        "hil", "run", "--bus", "virtual", "--duration", "0.1", "--out", str(tmp_path / "bad"),
        "--inprocess-controller", "float", "--json", cwd=tmp_path,
    )
    assert bad.returncode == 1, bad.stderr
    s = json.loads(bad.stdout)
    assert s["matches_inprocess"] is False and s["inprocess_controller"] == "float"
    why = [ln for ln in bad.stderr.splitlines() if "check failed" in ln]
    assert len(why) == 1 and "matches_inprocess false" in why[0] and "first difference at step" in why[0], bad.stderr
    assert json.loads((tmp_path / "bad" / "summary.json").read_text())["matches_inprocess"] is False


def test_compare_exits_1_above_its_target(tmp_path: Path) -> None:
    args = ("compare", "--scenario", "paper-a", "--duration", "0.2", "--out", str(tmp_path / "c"))
    ok = _ddmr(*args, cwd=tmp_path)
    assert ok.returncode == 0, ok.stderr
    tight = _ddmr(*args, "--max-position-deviation-mm", "0.0001", cwd=tmp_path)
    assert tight.returncode == 1, tight.stderr
    assert "check failed: max_position_deviation" in tight.stderr


@pytest.mark.parametrize(
    "args",
    [
        ("hil", "run", "--node-id", "64"),
        ("hil", "run", "--node-id", "-1"),
        ("hil", "plant", "--node-id", "x"),
        ("hil", "controller", "--node-id", "99"),
        ("protocol", "export", "--out", "x", "--node-id", "64"),
        ("compare", "--scenario", "paper-a", "--max-position-deviation-mm", "-1"),
    ],
)
def test_bad_input_exits_2_with_one_line(args: tuple[str, ...], tmp_path: Path) -> None:
    res = _ddmr(*args, cwd=tmp_path)
    assert res.returncode == 2, res.stderr
    errors = [ln for ln in res.stderr.splitlines() if "error:" in ln]
    assert len(errors) == 1 and "Traceback" not in res.stderr, res.stderr


def test_node_id_reaches_the_wire(tmp_path: Path) -> None:
    res = _ddmr("hil", "run", "--bus", "virtual", "--duration", "0.05", "--node-id", "63", "--out", str(tmp_path / "h"), cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    ids = {int(ln.split()[2].split("#")[0], 16) for ln in (tmp_path / "h" / "bus.log").read_text().splitlines()}
    assert ids and {i >> 5 for i in ids} == {63}


def _logical_lines(text: str) -> list[str]:
    joined = re.sub(r"\\\n\s*", " ", text)
    return [" ".join(ln.split()) for ln in joined.splitlines() if ln.strip() and not ln.strip().startswith("#")]


def test_vcan_md_quotes_the_ci_script_as_it_is() -> None:
    vcan = (ROOT / "docs" / "VCAN.md").read_text(encoding="utf-8")
    block = re.search(r"## For CI.*?```sh\n(.*?)```", vcan, flags=re.S)
    assert block, "docs/VCAN.md has no ```sh block under '## For CI'"
    ci = _logical_lines((ROOT / ".ci" / "run").read_text(encoding="utf-8"))
    for line in _logical_lines(block.group(1)):
        assert any(line in c for c in ci), f"docs/VCAN.md quotes `{line}`, which .ci/run does not run"


# docs describe the product as it is; history belongs in git.
HISTORY_PHRASES = ("today", "this change", "found and fixed", "as of this note", "nobody here", "notes §", "notes section")
HISTORY_EXEMPT: set[str] = set()


def test_docs_carry_no_development_history() -> None:
    bad = []
    for doc in DOCS:
        if doc.name in HISTORY_EXEMPT:
            continue
        for n, line in enumerate(doc.read_text(encoding="utf-8").splitlines(), 1):
            low = line.lower()
            bad += [f"{doc.name}:{n}: '{p}': {line.strip()}" for p in HISTORY_PHRASES if p in low]
            if re.search(r"\bNOTES\b", line):
                bad.append(f"{doc.name}:{n}: names NOTES, a file the repository does not have")
    assert bad == [], "\n".join(bad)
