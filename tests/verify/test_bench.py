"""verify.bench / `ddmr bench`: every figure is present and meaningful, or null with a reason.

No timing assertion anywhere (the machine is shared): only keys, signs, finiteness,
consistency with the modules the figures come from, and honest reporting of what failed.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Any

import pytest

from cli.main import main
from common.errors import ConfigError
from protocol.busload import bus_load, max_inner_rate_hz, protocol_streams
from verify.bench import (
    REQUIRED_KEYS,
    BenchConfig,
    bench_busload,
    machine_info,
    markdown,
    run_bench,
)


@pytest.fixture(scope="module")
def quick_json() -> dict[str, Any]:
    """One real `ddmr bench --quick --json` run shared by the assertions below."""
    import contextlib
    import io

    buf = io.StringIO()
    err = io.StringIO()
    with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(err):
        rc = main(["bench", "--quick", "--json"])
    assert rc == 0
    out: dict[str, Any] = json.loads(buf.getvalue())
    out["_stderr"] = err.getvalue()
    return out


def _positive(v: object) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0


def test_quick_run_has_every_required_key(quick_json: dict[str, Any]) -> None:
    for k in REQUIRED_KEYS:
        assert k in quick_json, k
        v = quick_json[k]
        # a figure is a positive finite number, or null with the reason in `missing`
        assert _positive(v) or (v is None and k in quick_json["missing"]), (k, v)
    assert quick_json["quick"] is True
    assert "100%" in quick_json["_stderr"]


def test_landed_pieces_are_measured(quick_json: dict[str, Any]) -> None:
    """The firmware model, codec, runner and bus-load modules are in the tree: they must
    produce figures, not missing entries."""
    for k in ("inner_step_us", "outer_step_us", "float_inner_step_us", "encode_us", "decode_us",
              "cantools_encode_us", "lockstep_cycles_per_s_virtual", "bus_load_1mbit_pct",
              "max_inner_rate_hz_1mbit"):
        assert _positive(quick_json[k]), (k, quick_json["missing"].get(k))
    s = quick_json["sections"]
    assert quick_json["inner_fixed_over_float"] == pytest.approx(
        s["steps"]["inner_step_us"] / s["steps"]["float_inner_step_us"])
    assert quick_json["cantools_over_fast_encode"] == pytest.approx(
        s["codec"]["cantools_encode_us"] / s["codec"]["encode_us"])


def test_machine_description(quick_json: dict[str, Any]) -> None:
    m = quick_json["machine"]
    assert m["cpu_cores"] >= 1
    assert m["python"].count(".") == 2
    assert m["numpy"] and m["cpu_model"]
    assert machine_info().keys() | {"load_average_end_1_5_15"} == m.keys()  # the end load is added after the run


def test_vcan_is_labelled(quick_json: dict[str, Any]) -> None:
    lc = quick_json["sections"]["lockstep_vcan"]
    assert lc["label"] in ("native", "VM", "unavailable")
    if lc["label"] == "unavailable":
        assert quick_json["lockstep_cycles_per_s_vcan"] is None
        assert "vcan" in quick_json["missing"]["lockstep_cycles_per_s_vcan"]
        assert "--vcan-vm" in lc["reason"]  # the VM is not booted unless asked
    else:
        assert _positive(quick_json["lockstep_cycles_per_s_vcan"])


def test_realtime_rows_at_1x_2x_plain_and_tuned(quick_json: dict[str, Any]) -> None:
    rows = quick_json["sections"]["realtime"]
    assert [(r["multiplier"], r["scheduling"]) for r in rows] == [(1, "plain"), (1, "tuned"), (2, "plain"), (2, "tuned")]
    base = rows[0]["inner_hz"]
    for r in rows:
        assert r["inner_hz"] == base * r["multiplier"]
        assert r["steps"] > 0
        assert r["loop_period_p50_us"] <= r["loop_period_p99_us"] <= r["loop_period_max_us"]
        assert 0 <= r["period_error_p50_us"] <= r["period_error_p99_us"] <= r["period_error_max_us"]
        assert isinstance(r["deadline_misses"], int) and r["deadline_misses"] >= 0
        assert r["deadline_miss_pct"] == pytest.approx(100.0 * r["deadline_misses"] / r["steps"])
        tag = f"{r['multiplier']}x_{r['scheduling']}"
        assert quick_json[f"realtime_{tag}_deadline_misses"] == r["deadline_misses"]
        # what the OS granted is reported, whichever it was
        rt = r["realtime"]
        assert rt["policy"] == r["scheduling"]
        if r["scheduling"] == "plain":
            assert not rt["rt_priority_granted"] and not rt["gc_paused"] and rt["spin_us"] == 0
        else:
            assert rt["gc_paused"] and rt["spin_us"] > 0
            assert rt["rt_priority_granted"] == rt["sched"].startswith("SCHED_FIFO")
            assert rt["rt_priority_granted"] or rt["rt_refused"]
    assert quick_json["realtime_rt_priority_granted"] == rows[1]["realtime"]["rt_priority_granted"]


def test_bus_load_figures_come_from_the_protocol_module(quick_json: dict[str, Any]) -> None:
    hz = quick_json["bus_load_inner_hz"]
    want = 100.0 * bus_load(protocol_streams(inner_hz=hz), bitrate_bps=1_000_000).worst_fraction
    assert quick_json["bus_load_1mbit_pct"] == pytest.approx(want)
    assert quick_json["max_inner_rate_hz_1mbit"] == max_inner_rate_hz(bitrate_bps=1_000_000)
    assert quick_json["max_inner_rate_hz_500kbit"] == max_inner_rate_hz(bitrate_bps=500_000)
    # the physical limit: the highest allowed rate loads the bus to at most 100 %
    top = bus_load(protocol_streams(inner_hz=quick_json["max_inner_rate_hz_1mbit"]), bitrate_bps=1_000_000)
    assert top.worst_fraction <= 1.0
    rows = bench_busload([1000, 4000], 100)["rows"]
    assert {(r["inner_hz"], r["bitrate_bps"]) for r in rows} == {(1000, 500_000), (1000, 1_000_000),
                                                                 (4000, 500_000), (4000, 1_000_000)}


def test_batch_throughput_rows(quick_json: dict[str, Any]) -> None:
    b = quick_json["sections"]["batch"]
    assert [r["n"] for r in b["rows"]] == [1, 100, 10_000]
    for r in b["rows"]:
        assert _positive(r["robot_steps_per_s"])
        assert r["speedup_vs_scalar"] == pytest.approx(r["robot_steps_per_s"] / b["scalar_robot_steps_per_s"])
    assert _positive(quick_json["batch_robot_steps_per_s_n10000"])


def test_dask_scaling_rows(quick_json: dict[str, Any]) -> None:
    """1 and 2 worker processes on a real LocalCluster ran the same chunks (no timing asserted)."""
    d = quick_json["sections"]["dask"]
    assert [r["workers"] for r in d["rows"]] == [1, 2]
    for r in d["rows"]:
        assert _positive(r["robot_steps_per_s"]) and r["chunks"] == d["rows"][0]["chunks"]
        assert quick_json[f"dask_{r['workers']}_workers_robot_steps_per_s"] == r["robot_steps_per_s"]
    assert quick_json["dask_2_over_1_workers_speedup"] == pytest.approx(
        d["rows"][1]["robot_steps_per_s"] / d["rows"][0]["robot_steps_per_s"])


def test_failures_are_reported_not_faked() -> None:
    """With a scenario that does not exist, every scenario-based section fails: their figures
    are null and `missing` says why; the bus load (scenario-free) is still measured."""
    rep = run_bench(BenchConfig.quick_config(scenario="no-such-scenario"))
    d = rep.as_dict()
    for k in ("inner_step_us", "outer_step_us", "float_inner_step_us", "lockstep_cycles_per_s_virtual"):
        assert d[k] is None
        assert k in d["missing"]
    for section in ("steps", "lockstep_virtual", "realtime", "batch"):
        assert "no-such-scenario" in d["missing"][section]
    assert _positive(d["bus_load_1mbit_pct"]) and _positive(d["encode_us"])
    md = markdown(rep)
    assert "### Missing" in md and "no-such-scenario" in md


def test_config_validation() -> None:
    with pytest.raises(ConfigError, match="repeats"):
        BenchConfig(repeats=0).validate()
    with pytest.raises(ConfigError, match="realtime_duration_s"):
        BenchConfig(realtime_duration_s=float("nan")).validate()


def test_markdown_out_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    md_path = tmp_path / "perf.md"
    assert main(["bench", "--quick", "--markdown", "--markdown-out", str(md_path)]) == 0
    printed = capsys.readouterr().out
    md = md_path.read_text(encoding="utf-8")
    for head in ("### Controller step", "### Protocol codec", "### HIL lockstep", "### HIL realtime",
                 "### Bus load", "### Batch float simulator"):
        assert head in md and head in printed
    assert "**--quick run**" in md


def test_markdown_out_unwritable(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "no-such-dir" / "perf.md"
    assert main(["bench", "--quick", "--json", "--markdown-out", str(bad)]) == 2
    assert "--markdown-out" in capsys.readouterr().err


def test_markdown_out_replaces_only_the_marked_block(tmp_path: Path) -> None:
    from cli.bench import BEGIN, END, splice_markdown

    doc = tmp_path / "PERF.md"
    doc.write_text(f"# intro\n\n{BEGIN}\n\nold tables\n\n{END}\n\n## prose kept\n", encoding="utf-8")
    out = splice_markdown(doc, "Measured X UTC.\n\n| new |\n")
    assert out == f"# intro\n\n{BEGIN}\n\nMeasured X UTC.\n\n| new |\n\n{END}\n\n## prose kept\n"
    assert splice_markdown(tmp_path / "absent.md", "whole\n") == "whole\n"
    (tmp_path / "plain.md").write_text("no markers\n", encoding="utf-8")
    assert splice_markdown(tmp_path / "plain.md", "whole\n") == "whole\n"


def test_performance_md_block_is_the_bench_output_with_date_and_load() -> None:
    from cli.bench import BEGIN, END

    text = (Path(__file__).resolve().parents[2] / "docs" / "PERFORMANCE.md").read_text(encoding="utf-8")
    assert text.count(BEGIN) == 1 and text.count(END) == 1
    block = text.split(BEGIN, 1)[1].split(END, 1)[0].strip()
    assert re.match(r"Measured \d{4}-\d\d-\d\d \d\d:\d\d UTC\. Machine: .*load average \[.*\] at start, \[.*\] at the end", block)
