"""`ddmr montecarlo` end to end (serial scheduler: the Dask path is tests/studies/montecarlo),
its files, the replay of a worst case by `ddmr sim`, and its one-line errors."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from cli.main import main

REL_TOL = 1e-9  # batch vs scalar (tests/sim/test_batch.py)


def test_montecarlo_cli_writes_report_and_replayable_worst_cases(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "mc"
    rc = main(["montecarlo", "--spec", "motor-supply", "--samples", "12", "--duration", "0.6", "--scheduler", "serial",
               "--chunk", "5", "--out", str(out), "--json", "--fixed-worst", "1", "--fixed-random", "1",
               "--serial-check", "all", "--worst", "2"])
    assert rc == 0
    s = json.loads(capsys.readouterr().out)
    assert s["n_samples"] == 12 and s["n_chunks"] == 3 and s["identical_to_serial"] is True
    assert s["serial_checked_samples"] == 12
    for c in ("eso-smc", "baseline"):
        fr = s["controllers"][c]["failure_rates"]
        assert set(fr) == {"rms_above_1cm", "saturated_over_0_5s", "diverged", "any"}
        for v in fr.values():
            lo, hi = v["ci95"]
            assert 0.0 <= lo <= v["rate"] <= hi <= 1.0 and v["count"] == round(v["rate"] * 12)
        assert {e["param"] for e in s["controllers"][c]["sensitivity"]} == {"robot.M1_nm_per_v", "robot.M2_nms_per_rad", "drive.supply_v"}
        assert len(s["worst"][c]) == 2
        rep = s["worst_replay"][c]
        assert rep["relative_difference"] <= REL_TOL
    assert s["fixed_point"]["n_samples"] == 2 and s["fixed_point"]["min_headroom_bits"] is not None
    for name in ("montecarlo.json", "montecarlo.md", "montecarlo.npz", "mc_hist.png", "mc_scatter.png"):
        assert (out / name).is_file(), name
    md = (out / "montecarlo.md").read_text()
    assert "| eso-smc |" in md and "Worst case replayed" in md
    # the worst eso-smc file through `ddmr sim`, as a user would replay it
    w = s["worst"]["eso-smc"][0]
    assert main(["sim", "--scenario", str(out / w["file"]), "--controller", "eso-smc", "--json"]) == 0
    sim = json.loads(capsys.readouterr().out)
    assert abs(sim["rms_position_error_m"] - w["rms_position_error_m"]) <= REL_TOL * w["rms_position_error_m"]


@pytest.mark.parametrize(
    ("args", "field"),
    [
        (["--samples", "0"], "--samples"),
        (["--scheduler", "bogus"], "--scheduler"),
        (["--spec", "nope"], "--spec"),
        (["--serial-check", "x"], "--serial-check"),
        (["--chunk", "0"], "--chunk"),
        (["--workers", "0"], "--workers"),
        (["--duration", "-1"], "--duration"),
        (["--fixed-worst", "all"], "--fixed-worst"),
    ],
)
def test_montecarlo_bad_arguments_exit_2_with_one_line(args: list[str], field: str, capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["montecarlo", "--spec", "motor-supply", "--scheduler", "serial", *args])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count("\n") == 1 and field in err and "Traceback" not in err


def test_montecarlo_seed_option_replaces_the_spec_seed(capsys: pytest.CaptureFixture[str]) -> None:
    """--seed draws the samples from that seed, not the spec's: every sample's values (all
    four are listed as worst cases) are the draw of the spec with the given seed, and they
    differ from the spec seed's draw."""
    import dataclasses

    from studies.montecarlo.sampling import draw
    from studies.montecarlo.spec import load_spec

    spec = load_spec("motor-supply")
    seed = spec.seed + 10
    n = 4
    rc = main(["montecarlo", "--spec", "motor-supply", "--samples", str(n), "--duration", "0.05",
               "--scheduler", "serial", "--controller", "eso-smc", "--seed", str(seed), "--worst", str(n),
               "--fixed-worst", "0", "--fixed-random", "0", "--serial-check", "0", "--json"])
    assert rc == 0
    s = json.loads(capsys.readouterr().out)
    assert s["seed"] == seed
    given, own = draw(dataclasses.replace(spec, seed=seed), n), draw(spec, n)
    rows = {w["sample"]: w["values"] for w in s["worst"]["eso-smc"]}
    assert sorted(rows) == list(range(n))
    for i, values in rows.items():
        assert values == given.row(i)
        assert values != own.row(i)
