"""Check docs/OUTPUTS.md against what the commands really write.

    python -m cli.outputs_doc --check   # run every command briefly, compare, exit 1 on drift
    python -m cli.outputs_doc --write   # same, and add a TODO row for every undocumented key

Each documented output in docs/OUTPUTS.md is a markdown table preceded by a marker line:
`<!-- keys: ID -->` (JSON keys, dotted: `metrics.rms_position_error_m`, `busload[].bitrate_bps`
for the objects of a list) or `<!-- names: ID -->` (file names or CSV/NPZ columns, compared
whole). In a key cell, a segment `{name}` stands for any one key (e.g. a signal's name), and a
last segment `<ID>` pulls in every row of table ID under that prefix (shared blocks such as
the receiver counters). A row whose meaning says "only when" / "only with" need not appear
in the short runs made here. Every actual key must match a row, every row must match a key,
and no row may keep a TODO. tests/cli/test_outputs_doc.py runs the check.
"""

from __future__ import annotations

import argparse
import contextlib
import fnmatch
import io
import json
import re
import sys
import tempfile
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
OUTPUTS_MD = ROOT / "docs" / "OUTPUTS.md"
REGENERATE = "python -m cli.outputs_doc --write"
_MARKER = re.compile(r"^<!-- (keys|names): ([a-z0-9-]+) -->\s*$")
_CONDITIONAL = ("only when", "only with", "only if", "only for")


# --- what the commands write ----------------------------------------------------------------


def flatten(obj: Any, prefix: str = "") -> set[str]:
    """Dotted keys of a JSON value, intermediate objects included; `k[]` for a list of objects."""
    out: set[str] = set()
    if isinstance(obj, dict):
        for k, v in obj.items():
            key = f"{prefix}.{k}" if prefix else str(k)
            out.add(key)
            out |= flatten(v, key)
    elif isinstance(obj, list):
        for v in obj:
            if isinstance(v, dict):
                out |= flatten(v, prefix + "[]")
    return out


def _ddmr(argv: list[str]) -> tuple[int, str]:
    """Run `ddmr ARGV` in this process; (exit code, stdout)."""
    from cli.main import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = main(argv)
        except SystemExit as exc:  # argparse
            rc = int(exc.code or 0)
    if rc not in (0, 1):
        raise RuntimeError(f"`ddmr {' '.join(argv)}` exited {rc}: {err.getvalue().strip()[-500:]}")
    return rc, out.getvalue()


def _files(d: Path) -> set[str]:
    return {str(p.relative_to(d)) for p in d.rglob("*") if p.is_file()}


def _json(path: Path) -> Any:
    return json.loads(path.read_text(encoding="utf-8"))


def _npz(path: Path) -> set[str]:
    import numpy as np

    with np.load(path) as z:
        return set(z.files)


def _csv(path: Path) -> set[str]:
    return set(path.read_text(encoding="utf-8").splitlines()[0].split(","))


def collect(work: Path, progress: Callable[[str], None] = lambda _s: None) -> dict[str, set[str]]:
    """Run every command briefly under work/; output ID -> the keys/names it wrote."""
    got: dict[str, set[str]] = {}

    def add(key: str, values: Iterable[str]) -> None:
        got.setdefault(key, set()).update(values)

    progress("sim")
    for sc in ("paper-a", "disturbance", "load-step", "warehouse-push"):
        d = work / f"sim-{sc}"
        _, out = _ddmr(["sim", "--scenario", sc, "--duration", "0.2", "--out", str(d), "--json"])
        add("sim-summary", flatten(json.loads(out)) | flatten(_json(d / "summary.json")))
        add("sim-timeseries", _npz(d / "timeseries.npz"))
        add("sim-files", _files(d))

    progress("paper")
    d = work / "paper"
    _ddmr(["paper", "--out", str(d)])
    add("paper-files", _files(d))

    progress("study rates")
    d = work / "rates"
    _ddmr(["study", "rates", "--out", str(d), "--inner-hz", "100", "1000", "--cpr", "65536", "--duration", "0.5"])
    add("rates-json", flatten(_json(d / "rates.json")))
    add("rates-files", _files(d))

    progress("hil run")
    for mode in ("lockstep", "realtime"):
        d = work / f"hil-{mode}"
        _, out = _ddmr(["hil", "run", "--bus", "virtual", "--mode", mode, "--duration", "0.2", "--out", str(d), "--json"])
        add("hil-summary", flatten(json.loads(out)) | flatten(_json(d / "summary.json")))
        s = _json(d / "summary.json")
        add("plant-stats", flatten(s["plant_stats"]))
        add("controller-stats", flatten(s["controller_stats"]))
        add("hil-trajectory", _csv(d / "trajectory.csv") | _npz(d / "trajectory.npz"))
        add("plant-record", _csv(d / "plant.csv") | _npz(d / "plant.npz"))
        add("controller-record", _csv(d / "controller.csv") | _npz(d / "controller.npz"))
        add("hil-files", _files(d))

    progress("log inspect")
    d = work / "log-inspect"
    _, out = _ddmr(["log", "inspect", str(work / "hil-lockstep" / "bus.log"), "--json", "--out", str(d)])
    add("log-inspect", flatten(json.loads(out)) | flatten(_json(d / "inspect.json")))
    add("log-inspect-files", _files(d))

    progress("compare")
    d = work / "compare"
    _, out = _ddmr(["compare", "--scenario", "paper-a", "--duration", "0.2", "--out", str(d), "--json"])
    add("compare-summary", flatten(json.loads(out)))
    add("compare-files", _files(d))

    progress("demo")
    d = work / "demo"
    _, out = _ddmr(["demo", "--bus", "virtual", "--duration", "0.2", "--out", str(d), "--json"])
    add("demo-summary", flatten(json.loads(out)))

    progress("sweep")
    d = work / "sweep"
    _, out = _ddmr(["sweep", "--n", "2", "--duration", "0.2", "--out", str(d), "--json"])
    add("sweep-summary", flatten(json.loads(out)) | flatten(_json(d / "sweep.json")))
    add("sweep-npz", _npz(d / "sweep.npz"))
    add("sweep-files", _files(d))

    progress("tune")
    from dataclasses import replace

    from sim.scenario import load_scenario
    from sim.template import scenario_toml

    src = work / "tune-paper-a.toml"  # ddmr tune has no --duration: a short copy of paper-a
    src.write_text(scenario_toml(replace(load_scenario("paper-a"), duration_s=0.3)), encoding="utf-8")
    d = work / "tune"
    _, out = _ddmr(["tune", "--scenario", str(src), "--population", "4", "--generations", "1", "--out", str(d), "--json"])
    add("tune-summary", flatten(json.loads(out)) | flatten(_json(d / "tune.json")))
    add("tune-files", _files(d))
    other = work / "apply-to.toml"
    other.write_text(src.read_text(encoding="utf-8"), encoding="utf-8")
    _, out = _ddmr(["tune", "--apply", json.loads(out)["tuned_scenario"], "--to", str(other), "--json"])
    add("tune-apply-json", flatten(json.loads(out)))

    progress("protocol")
    _, out = _ddmr(["protocol", "busload", "--json"])
    add("busload-json", flatten(json.loads(out)))
    d = work / "export"
    _ddmr(["protocol", "export", "--out", str(d)])
    add("export-files", _files(d))

    progress("faults")
    d = work / "faults"
    _, out = _ddmr(["faults", "--quick", "--only", "loss_5pct", "--only", "plant_restart", "--out", str(d), "--json"])
    add("faults-report", flatten(json.loads(out)) | flatten(_json(d / "faults.json")))
    add("faults-files", _files(d))

    progress("conformance")
    _, out = _ddmr(["conformance", "--quick", "--only", "counter_wrap", "--json"])
    add("conformance-report", flatten(json.loads(out)))

    progress("bench")
    md = work / "bench.md"
    _, out = _ddmr(["bench", "--quick", "--json", "--markdown-out", str(md)])
    add("bench-report", flatten(json.loads(out)))
    return got


# --- what docs/OUTPUTS.md says ----------------------------------------------------------------


@dataclass(frozen=True)
class Row:
    key: str
    unit: str
    meaning: str
    line: int

    @property
    def conditional(self) -> bool:
        return any(c in self.meaning.lower() for c in _CONDITIONAL)


@dataclass(frozen=True)
class Table:
    kind: str  # "keys" or "names"
    ident: str
    rows: tuple[Row, ...]
    end_line: int  # index of the line after the table's last row


def parse(text: str) -> dict[str, Table]:
    lines = text.splitlines()
    tables: dict[str, Table] = {}
    i = 0
    while i < len(lines):
        m = _MARKER.match(lines[i])
        i += 1
        if not m:
            continue
        while i < len(lines) and not lines[i].startswith("|"):
            i += 1
        rows = []
        j = i + 2  # header and separator
        while j < len(lines) and lines[j].startswith("|"):
            cells = [c.strip() for c in re.split(r"(?<!\\)\|", lines[j])[1:-1]]
            key = cells[0].strip("`") if cells else ""
            rows.append(Row(key=key, unit=cells[1] if len(cells) > 1 else "",
                            meaning=cells[2] if len(cells) > 2 else "", line=j + 1))
            j += 1
        tables[m.group(2)] = Table(kind=m.group(1), ident=m.group(2), rows=tuple(rows), end_line=j)
        i = j
    return tables


def _segments(key: str) -> list[str]:
    return key.split(".")


def expand(
    tables: dict[str, Table], ident: str, _seen: tuple[str, ...] = (), _cond: bool = False,
) -> list[tuple[str, Row, bool]]:
    """(pattern, row, conditional) for the table's rows, every `<ID>` reference replaced by
    that table's rows (conditional when the referencing row is)."""
    if ident in _seen:
        raise ValueError(f"docs/OUTPUTS.md: table {ident} includes itself ({' -> '.join(_seen)})")
    out: list[tuple[str, Row, bool]] = []
    for row in tables[ident].rows:
        cond = _cond or row.conditional
        m = re.fullmatch(r"(.*?)\.?<([a-z0-9-]+)>", row.key)
        if m is None:
            out.append((row.key, row, cond))
            continue
        prefix, ref = m.group(1), m.group(2)
        if ref not in tables:
            raise ValueError(f"docs/OUTPUTS.md line {row.line}: `{row.key}` names no table `{ref}`")
        if prefix:
            out.append((prefix, row, cond))
        out += [(f"{prefix}.{k}" if prefix else k, r, c) for k, r, c in expand(tables, ref, (*_seen, ident), cond)]
    return out


def _match(pattern: str, key: str, kind: str) -> bool:
    if kind == "names":
        return fnmatch.fnmatchcase(key, pattern)
    ps, ks = _segments(pattern), _segments(key)
    if len(ps) != len(ks):
        return False
    for p, k in zip(ps, ks, strict=True):
        if p == k:
            continue
        pm = re.fullmatch(r"\{[^}]*\}(\[\])?", p)
        if pm is None or (pm.group(1) or "") != ("[]" if k.endswith("[]") else ""):
            return False
    return True


def problems(got: dict[str, set[str]], text: str) -> tuple[list[str], dict[str, list[str]]]:
    """(one message per drift, table ID -> undocumented keys)."""
    tables = parse(text)
    msgs: list[str] = []
    missing: dict[str, list[str]] = {}
    for ident in sorted(got):
        if ident not in tables:
            msgs.append(f"docs/OUTPUTS.md has no table `<!-- keys: {ident} -->` (or names:) for this output")
            continue
        t = tables[ident]
        pats = expand(tables, ident)
        for key in sorted(got[ident]):
            if not any(_match(p, key, t.kind) for p, _, _ in pats):
                missing.setdefault(ident, []).append(key)
                msgs.append(
                    f"docs/OUTPUTS.md table `{ident}`: `{key}` is written but not documented; add the row "
                    f"| `{key}` | unit | meaning |  (or run `{REGENERATE}` to add a TODO row)"
                )
        for p, row, cond in pats:
            if not cond and not any(_match(p, k, t.kind) for k in got[ident]):
                msgs.append(
                    f"docs/OUTPUTS.md line {row.line} (table `{ident}`): `{p}` is documented but no longer "
                    "written; delete the row (or say 'only when ...' in its meaning)"
                )
    for t in tables.values():
        for row in t.rows:
            if "TODO" in row.unit or "TODO" in row.meaning or not row.meaning:
                msgs.append(f"docs/OUTPUTS.md line {row.line} (table `{t.ident}`): `{row.key}` needs its unit and meaning")
    return msgs, missing


def add_todo_rows(text: str, missing: dict[str, list[str]]) -> str:
    lines = text.splitlines()
    tables = parse(text)
    for ident in sorted(missing, key=lambda i: -tables[i].end_line):  # bottom-up keeps line numbers valid
        t = tables[ident]
        lines[t.end_line:t.end_line] = [f"| `{k}` | TODO | TODO |" for k in missing[ident]]
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(allow_abbrev=False, prog="python -m cli.outputs_doc", description=__doc__.splitlines()[0] if __doc__ else None)
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument("--check", action="store_true", help="exit 1 when docs/OUTPUTS.md and the outputs differ")
    g.add_argument("--write", action="store_true", help="also add a TODO row for each undocumented key")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="ddmr-outputs-") as tmp:
        got = collect(Path(tmp), progress=lambda s: print(f"outputs_doc: running ddmr {s}", file=sys.stderr))
    text = OUTPUTS_MD.read_text(encoding="utf-8")
    msgs, missing = problems(got, text)
    if args.write and missing:
        OUTPUTS_MD.write_text(add_todo_rows(text, missing), encoding="utf-8")
        print(f"added {sum(map(len, missing.values()))} TODO rows to docs/OUTPUTS.md: fill in unit and meaning", file=sys.stderr)
    for m in msgs:
        print(m)
    return 1 if msgs else 0


if __name__ == "__main__":
    sys.exit(main())
