"""`ddmr hil run --mcap`: the run as MCAP with ROS 2 messages, read back by the two readers a
user has (the mcap library with its ROS 2 decoder, and rosbags), and by `ddmr log inspect`."""

from __future__ import annotations

import math
import subprocess
import sys
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hil.runner import HilRunConfig, run_hil
from logtools.inspect import inspect_log, read_frames

REPO = Path(__file__).resolve().parents[2]
TOPICS = {"/odom", "/ground_truth", "/reference", "/joint_states", "/encoder_counts", "/wheel_voltages", "/eso",
          "/diagnostics", "/can"}


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, object]]:
    out = tmp_path_factory.mktemp("mcap")
    res = run_hil(HilRunConfig(scenario="warehouse-push", duration_s=0.4, bus="virtual", out_dir=out,
                               mcap=out / "run.mcap"))
    assert res.summary["complete"] and res.summary["matches_inprocess"]
    return out, res.summary


def test_the_mcap_reader_decodes_every_topic_as_ros2(run: tuple[Path, dict[str, object]]) -> None:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    out, summary = run
    with np.load(out / "trajectory.npz") as z:
        traj = {k: z[k] for k in z.files}
    n = traj["t_s"].size
    seen: Counter[str] = Counter()
    odom_x: list[float] = []
    theta: list[float] = []
    with (out / "run.mcap").open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        for schema, channel, _msg, dec in reader.iter_decoded_messages():
            assert schema is not None and schema.encoding == "ros2msg" and channel.message_encoding == "cdr"
            seen[channel.topic] += 1
            if channel.topic == "/odom":
                odom_x.append(dec.pose.pose.position.x)
                q = dec.pose.pose.orientation
                theta.append(2.0 * math.atan2(q.z, q.w))
    counts: Any = summary["mcap_messages"]
    assert set(seen) == TOPICS and seen == Counter(counts)
    for topic in TOPICS - {"/diagnostics", "/can"}:
        assert seen[topic] == n, topic
    assert odom_x == traj["x_odo_m"].tolist()  # float64 as it was
    wrapped = (np.asarray(theta) - traj["theta_odo_rad"] + math.pi) % (2 * math.pi) - math.pi
    assert np.max(np.abs(wrapped)) < 1e-12
    assert seen["/can"] == len(read_frames(out / "bus.log"))


def test_rosbags_reads_it_with_the_can_frames(run: tuple[Path, dict[str, object]]) -> None:
    from rosbags.highlevel import AnyReader

    out, _ = run
    bus = read_frames(out / "bus.log")
    got = []
    with AnyReader([out / "run.mcap"]) as ar:
        conns = [c for c in ar.connections if c.topic == "/can"]
        assert conns and conns[0].msgtype == "can_msgs/msg/Frame"
        for conn, _t, raw in ar.messages(connections=conns):
            m: Any = ar.deserialize(raw, conn.msgtype)
            got.append((int(m.id), bytes(m.data[: m.dlc])))
    assert got == [(f.arbitration_id, f.data) for f in bus]


def test_log_inspect_reads_the_mcap_as_the_bus_log(run: tuple[Path, dict[str, object]]) -> None:
    out, _ = run
    a = inspect_log(out / "bus.log").as_dict()
    b = inspect_log(out / "run.mcap").as_dict()
    a.pop("path"), b.pop("path")
    # every verdict and count the same; the timing figures to 1e-5 (bus.log stamps are absolute
    # float seconds, the MCAP's integer ns from the first frame)
    assert _same(a, b), [k for k in a if not _same(a[k], b[k])]
    assert b["clean"] and b["frames"] == a["frames"] > 0 and b["valid_frames"] == a["valid_frames"]


def _same(x: object, y: object) -> bool:
    if isinstance(x, float) and isinstance(y, float):
        return math.isclose(x, y, rel_tol=1e-5, abs_tol=1e-6)  # the log: absolute float seconds
    if isinstance(x, dict) and isinstance(y, dict):
        return x.keys() == y.keys() and all(_same(x[k], y[k]) for k in x)
    if isinstance(x, (list, tuple)) and isinstance(y, (list, tuple)):
        return len(x) == len(y) and all(_same(p, q) for p, q in zip(x, y, strict=True))
    return x == y


def test_an_unwritable_mcap_path_is_refused_before_the_run(tmp_path: Path) -> None:
    (tmp_path / "file").write_text("not a directory")
    r = subprocess.run([sys.executable, "-m", "cli.main", "hil", "run", "--bus", "virtual", "--duration", "0.05",
                        "--out", str(tmp_path / "run"), "--mcap", str(tmp_path / "file" / "x.mcap"), "--json",
                        "--no-plots"], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert r.returncode == 2 and "--mcap" in r.stderr and "writable" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "run" / "bus.log").exists()  # refused before anything ran
    with pytest.raises(Exception, match="output directory"):
        HilRunConfig(mcap=tmp_path / "x.mcap").validate()


def test_the_packed_cdr_is_rosbags_own_byte_for_byte() -> None:
    """hil.mcaplog.can_frame_cdr / float64x2_cdr / int32x2_cdr (the recorder's fast path)
    against rosbags' serialiser, over random frames, stamps and values."""
    import random

    from hil.mcaplog import (
        CAN_FRAME_MSG,
        CanFrame,
        can_frame_cdr,
        float64x2_cdr,
        int32x2_cdr,
        typestore,
    )

    ts = typestore()
    T = ts.types
    layout = T["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0)
    rng = random.Random(5)
    for _ in range(300):
        fr = CanFrame(0.0, rng.randrange(1 << 29), bytes(rng.randrange(256) for _ in range(rng.randrange(9))),
                      rng.randrange(16), rng.random() < 0.5, rng.random() < 0.5, rng.random() < 0.5)
        t_ns = rng.randrange((1 << 31) * 1_000_000_000)
        data = np.zeros(8, dtype=np.uint8)
        data[: len(fr.data)] = np.frombuffer(fr.data, dtype=np.uint8)
        msg = T[CAN_FRAME_MSG](
            header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](
                sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000), frame_id="can"),
            id=fr.arbitration_id, is_rtr=fr.is_remote_frame, is_extended=fr.is_extended_id,
            is_error=fr.is_error_frame, dlc=fr.dlc, data=data)
        assert can_frame_cdr(t_ns, fr) == bytes(ts.serialize_cdr(msg, CAN_FRAME_MSG))
        a, b = rng.uniform(-30, 30), rng.uniform(-30, 30)
        assert float64x2_cdr(a, b) == bytes(ts.serialize_cdr(T["std_msgs/msg/Float64MultiArray"](
            layout=layout, data=np.array([a, b])), "std_msgs/msg/Float64MultiArray"))
        i, j = rng.randrange(-(1 << 31), 1 << 31), rng.randrange(65536)
        assert int32x2_cdr(i, j) == bytes(ts.serialize_cdr(T["std_msgs/msg/Int32MultiArray"](
            layout=layout, data=np.array([i, j], dtype=np.int32)), "std_msgs/msg/Int32MultiArray"))
