"""studies.montecarlo.engine/executor/cases: chunking, a real LocalCluster, replay files.

The engine's promise is bit-for-bit independence of chunking, worker count and scheduler:
asserted with np.array_equal (NaN == NaN), never a tolerance. A replayed sample goes
through the scalar simulator, which differs from the batch by libm-vs-numpy ulps only
(tests/sim/test_batch.py states why): relative 1e-9 on the RMS.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from common.errors import ConfigError
from sim.scenario import load_scenario, parse_scenario
from studies.executor import Executor
from studies.montecarlo.cases import dump_toml, sample_document
from studies.montecarlo.engine import replay_sample, run_chunk, run_montecarlo
from studies.montecarlo.sampling import draw
from studies.montecarlo.spec import load_spec

REL_TOL = 1e-9


def _spec(duration_s: float = 0.3):  # type: ignore[no-untyped-def]
    sp = load_spec("uncertain-robot")
    # placed_s up to 10 s would be past a short run: placements inside it instead
    placed = dataclasses.replace(sp.dist("load.placed_s"), hi=duration_s / 2)  # type: ignore[type-var]
    dists = tuple(placed if d.param == "load.placed_s" else d for d in sp.dists)
    return dataclasses.replace(sp, duration_s=duration_s, dists=dists)


def _same(a: dict, b: dict) -> None:  # type: ignore[type-arg]
    assert a.keys() == b.keys()
    for c in a:
        for k in a[c]:
            x, y = a[c][k], b[c][k]
            assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), (c, k)


def test_chunking_does_not_change_a_bit() -> None:
    spec = _spec()
    with Executor("serial") as ex:
        a = run_montecarlo(spec, n=24, executor=ex, chunk=5)
        b = run_montecarlo(spec, n=24, executor=ex, chunk=24, serial_check=24)
    _same(a.figures, b.figures)
    assert b.identical_to_serial is True and b.serial_checked == 24
    assert a.n_chunks == 5 and b.n_chunks == 1
    # a lane's figures do not depend on its neighbours: one sample alone gives the same
    s = draw(spec, 24)
    one = run_chunk(spec, s.slice(7, 8), ("eso-smc",))
    for k, v in one["eso-smc"].items():
        assert np.array_equal(v, a.figures["eso-smc"][k][7:8], equal_nan=v.dtype.kind == "f"), k


@pytest.mark.slow
def test_local_cluster_with_two_worker_processes_matches_serial() -> None:
    spec = _spec()
    with Executor("serial") as ex:
        ref = run_montecarlo(spec, n=24, executor=ex, chunk=24)
    with Executor("local", workers=2) as ex:
        assert ex.workers == 2 and ex._client is not None
        info = ex._client.scheduler_info()["workers"]
        assert len(info) == 2
        pids = set(ex._client.run(lambda: __import__("os").getpid()).values())
        assert len(pids) == 2 and __import__("os").getpid() not in pids  # real worker processes
        got = run_montecarlo(spec, n=24, executor=ex, chunk=4, serial_check=6)
        seen: list[float] = []
        again = ex.map(run_chunk, [(spec, draw(spec, 24).slice(0, 3), ("baseline",))], progress=seen.append)
    _same(ref.figures, got.figures)
    assert got.identical_to_serial is True and got.n_workers == 2 and got.n_chunks == 6
    assert seen and np.array_equal(again[0]["baseline"]["rms_position_error_m"], ref.figures["baseline"]["rms_position_error_m"][:3])


def test_executor_rejects_bad_arguments() -> None:
    with pytest.raises(ConfigError, match="--scheduler"):
        Executor("nowhere")
    with pytest.raises(ConfigError, match="--workers"):
        Executor("local", workers=0)
    with pytest.raises(ConfigError, match="--workers"):
        Executor("tcp://127.0.0.1:1", workers=2)
    with pytest.raises(ConfigError, match="connecting failed"), Executor("tcp://127.0.0.1:1", connect_timeout_s=1.0):
        pass


def test_sample_file_replays_the_batch_figures(tmp_path: Path) -> None:
    spec = _spec(1.0)
    s = draw(spec, 6)
    figs = run_chunk(spec, s, ("eso-smc", "baseline"))
    for i in (0, 3):
        doc = sample_document(spec, s.row(i), name=f"s{i}", description="replay test")
        path = tmp_path / f"s{i}.toml"
        path.write_text(dump_toml(doc, header="a header\nline two"), encoding="utf-8")
        sc = load_scenario(path)
        assert sc.plant_robot is not None and sc.plant_robot.m1_kg == s.values["robot.m1_kg"][i]
        assert sc.drive.feedback_delay_ticks == int(s.values["timing.feedback_delay_ticks"][i])
        assert parse_scenario(doc, "x") == dataclasses.replace(sc, source="x")
        for c in ("eso-smc", "baseline"):
            r = replay_sample(doc, f"s{i}", c)
            b = float(figs[c]["rms_position_error_m"][i])
            assert r["diverged"] is False
            assert abs(r["rms_position_error_m"] - b) <= REL_TOL * b, (i, c)
            assert r["time_saturated_s"] == float(figs[c]["time_saturated_s"][i])
