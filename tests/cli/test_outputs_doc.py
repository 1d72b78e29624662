"""docs/OUTPUTS.md documents exactly the keys, columns and files the commands write.

The commands really run (briefly: 0.2 s simulations, a 2-case quick fault matrix, a quick
bench); a failure names the table and the key, and how to fix it."""

from __future__ import annotations

from pathlib import Path

import pytest

from cli import outputs_doc
from cli.outputs_doc import add_todo_rows, flatten, problems


@pytest.fixture(scope="module")
def written(tmp_path_factory: pytest.TempPathFactory) -> dict[str, set[str]]:
    return outputs_doc.collect(tmp_path_factory.mktemp("outputs"))


def test_outputs_md_matches_what_the_commands_write(written: dict[str, set[str]]) -> None:
    msgs, _ = problems(written, outputs_doc.OUTPUTS_MD.read_text(encoding="utf-8"))
    assert msgs == [], "\n".join(msgs)


def test_every_output_has_a_table(written: dict[str, set[str]]) -> None:
    tables = outputs_doc.parse(outputs_doc.OUTPUTS_MD.read_text(encoding="utf-8"))
    assert set(written) <= set(tables)
    assert {"sim-summary", "hil-summary", "compare-summary", "faults-report", "bench-report", "sweep-summary"} <= set(written)


DOC = """
<!-- keys: grp -->
| key | unit | meaning |
|---|---|---|
| `p50_us` | us | median |

<!-- keys: out -->
| key | unit | meaning |
|---|---|---|
| `a` | m | a distance |
| `lat.<grp>` | - | latency |
| `sig` | - | signals |
| `sig.{name}` | - | one signal |
| `opt` | - | only when asked |
"""


def test_checker_names_an_undocumented_key_and_how_to_fix_it() -> None:
    msgs, missing = problems({"out": {"a", "lat", "lat.p50_us", "sig", "sig.x", "new_key"}, "grp": {"p50_us"}}, DOC)
    assert missing == {"out": ["new_key"]}
    assert len(msgs) == 1 and "`new_key` is written but not documented" in msgs[0] and "--write" in msgs[0]


def test_checker_names_a_stale_row_but_not_a_conditional_one() -> None:
    msgs, _ = problems({"out": {"a", "lat", "lat.p50_us", "sig", "sig.x"}, "grp": {"p50_us"}}, DOC)
    assert msgs == []
    msgs, _ = problems({"out": {"lat", "lat.p50_us", "sig", "sig.x"}, "grp": {"p50_us"}}, DOC)
    assert len(msgs) == 1 and "`a` is documented but no longer written" in msgs[0]


def test_write_adds_todo_rows_that_the_check_then_rejects() -> None:
    got = {"out": {"a", "lat", "lat.p50_us", "sig", "sig.x", "new_key"}, "grp": {"p50_us"}}
    _, missing = problems(got, DOC)
    text = add_todo_rows(DOC, missing)
    assert "| `new_key` | TODO | TODO |" in text
    msgs, missing = problems(got, text)
    assert missing == {} and len(msgs) == 1 and "needs its unit and meaning" in msgs[0]


def test_flatten_marks_lists_of_objects() -> None:
    assert flatten({"a": {"b": 1}, "rows": [{"x": 1}, {"y": 2}], "v": [1, 2]}) == {"a", "a.b", "rows", "rows[].x", "rows[].y", "v"}


def test_outputs_md_is_linked_from_the_cli_reference() -> None:
    assert "OUTPUTS.md" in (Path(outputs_doc.ROOT) / "docs" / "CLI.md").read_text(encoding="utf-8")
