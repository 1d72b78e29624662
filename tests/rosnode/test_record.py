"""rosnode.record (`ddmr ros --mcap`): a lockstep run of the node following a Path over ROS,
recorded, read back by the mcap library's ROS 2 decoder, by rosbags and by `ddmr log
inspect`; and a file cut short (a run that died) still read up to the cut."""

from __future__ import annotations

import math
import subprocess
import sys
from collections import Counter
from pathlib import Path
from typing import Any

import pytest
from rospeer import ROS_SKIP, NodeThread, Peer, RecordingHost

from hil.host_loop import HostLoop
from logtools.inspect import inspect_log
from protocol.codec import CmdId, decode_encoder_feedback, decode_wheel_voltage_cmd, frame_id
from rosnode.path_timing import PathParams, RobotPose, time_path
from rosnode.record import STATE_TOPIC, RunRecorder
from sim.scenario import load_scenario

pytestmark = [pytest.mark.ros, ROS_SKIP]

REPO = Path(__file__).resolve().parents[2]
SC = load_scenario("warehouse-aisle")
NODE = 1
ODOM_FRAME, BASE_FRAME = "world", "chassis"  # not the defaults: the recorder must take the node's


def _route() -> list[tuple[float, float]]:
    ini = SC.initial
    d, al = SC.load.d_m, SC.load.alpha_rad
    x, y, th = ini.x_m - d * math.cos(ini.theta_rad + al), ini.y_m - d * math.sin(ini.theta_rad + al), ini.theta_rad
    c, s = math.cos(th), math.sin(th)
    p1 = (x + 1.0 * c, y + 1.0 * s)  # 1 m ahead, then 0.6 m to the left: one corner (as test_run)
    return [(x, y), p1, (p1[0] - 0.6 * s, p1[1] + 0.6 * c)]


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory, domain_id: int) -> tuple[Path, Any, RecordingHost, list[tuple[float, float]]]:
    path = tmp_path_factory.mktemp("rosmcap") / "run.mcap"
    rec = RunRecorder(path, node_id=NODE, lockstep=True)
    peer = Peer(domain_id)
    pts = _route()
    try:
        with HostLoop(SC, mode="lockstep", duration_s=120.0, tap=rec.on_frame) as loop:
            host = RecordingHost(loop.host)
            nt = NodeThread(scenario=SC, host=host, overrides={"scenario": SC.name, "mode": "lockstep", "bus": "virtual",
                                                               "odom_frame_id": ODOM_FRAME, "base_frame_id": BASE_FRAME},
                            duration_s=None, domain_id=domain_id, recorder=rec)
            try:
                peer.wait_matched()
                peer.pub_path.publish(peer.path(pts, frame_id=ODOM_FRAME))
                peer.spin_until(lambda: nt.node.counters.paths_completed == 1, 120.0, "the path to end")
            finally:
                summary = nt.join()
    finally:
        rec.close()
        peer.close()
    assert summary.stopped_cleanly
    return path, summary, host, pts


def _decoded(path: Path) -> list[tuple[str, int, Any]]:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    out = []
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        for schema, channel, msg, dec in reader.iter_decoded_messages(log_time_order=False):
            assert schema is not None and schema.encoding == "ros2msg" and channel.message_encoding == "cdr"
            out.append((channel.topic, msg.log_time, dec))
    return out


def test_every_topic_decodes_as_ros2_with_the_counts_the_node_made(recorded: Any) -> None:
    path, summary, host, _ = recorded
    msgs = _decoded(path)
    seen = Counter(t for t, _, _ in msgs)
    c = summary.counters
    assert {"/odom", "/joint_states", "/diagnostics", "/clock", "/plan", STATE_TOPIC, "/eso", "/reference", "/can",
            "/wheel_voltages", "/encoder_counts"} <= set(seen)
    assert seen["/plan"] == c["paths_received"] == 1
    assert seen["/odom"] == seen["/joint_states"] == c["odom_published"] > 50
    assert seen["/clock"] == c["clock_published"] == seen[STATE_TOPIC] == seen["/eso"] == c["states"]
    assert seen["/diagnostics"] == c["diagnostics_published"]
    # the full-rate state is every state the node read, as the host decoded it, in order
    states = [(m.pose.pose.position.x, m.pose.pose.position.y, m.twist.twist.linear.x)
              for t, _, m in msgs if t == STATE_TOPIC]
    assert states == [(st.x_m, st.y_m, st.v_mps) for st in host.states]
    # the node's frame parameters, not the recorder's defaults, on the state as on /odom
    assert {(m.header.frame_id, m.child_frame_id) for t, _, m in msgs if t in (STATE_TOPIC, "/odom")} == {
        (ODOM_FRAME, BASE_FRAME)}
    assert {m.header.frame_id for t, _, m in msgs if t in ("/eso", "/reference")} == {ODOM_FRAME}
    stamps = [lt for t, lt, _ in msgs if t == STATE_TOPIC]
    assert stamps == [round(st.t_s * 1e9) for st in host.states]  # controller time in lockstep


def test_the_reference_is_the_timed_path_sample_of_each_tick(recorded: Any) -> None:
    path, _, _, pts = recorded
    ini = SC.initial
    timed = time_path(pts, pose=RobotPose(x_m=ini.x_m, y_m=ini.y_m, theta_rad=ini.theta_rad), scenario=SC,
                      params=PathParams())
    dt = SC.rates.outer_dt_s
    msgs = _decoded(path)
    refs = [(lt, m) for t, lt, m in msgs if t == "/reference"]
    # one per state the node read on the path's ticks (it reads fewer than every tick when
    # its polls fall behind on a loaded host: each then takes the newest state)
    on_path = [lt for t, lt, _ in msgs if t == STATE_TOPIC and round(lt * 1e-9 / dt) < len(timed.samples)]
    assert len(refs) == len(on_path) > 50 and [lt for lt, _ in refs] == on_path
    for lt, m in refs:
        s = timed.samples[round(lt * 1e-9 / dt)]  # the path started at outer tick 0
        q = m.pose.orientation
        assert (m.pose.position.x, m.pose.position.y) == (s.x_m, s.y_m)
        assert abs(math.remainder(2.0 * math.atan2(q.z, q.w) - s.theta_rad, 2 * math.pi)) < 1e-12


def test_rosbags_reads_the_can_frames_and_the_decoded_topics_match_them(recorded: Any) -> None:
    from rosbags.highlevel import AnyReader

    path, _, _, _ = recorded
    frames: list[tuple[int, bytes]] = []
    volts: list[tuple[float, float]] = []
    counts: list[tuple[int, int]] = []
    with AnyReader([path]) as ar:
        for conn, _t, raw in ar.messages():
            m: Any = ar.deserialize(raw, conn.msgtype)
            if conn.topic == "/can":
                assert conn.msgtype == "can_msgs/msg/Frame"
                frames.append((int(m.id), bytes(m.data[: m.dlc])))
            elif conn.topic == "/wheel_voltages":
                volts.append((float(m.data[0]), float(m.data[1])))
            elif conn.topic == "/encoder_counts":
                counts.append((int(m.data[0]), int(m.data[1])))
    cmd_id, fb_id = frame_id(NODE, CmdId.WHEEL_VOLTAGE_CMD), frame_id(NODE, CmdId.ENCODER_FEEDBACK)
    want_v = [(c.u_r_mv / 1000.0, c.u_l_mv / 1000.0) for c in (decode_wheel_voltage_cmd(d) for i, d in frames if i == cmd_id)]
    want_c = [(f.enc_r, f.enc_l) for f in (decode_encoder_feedback(d) for i, d in frames if i == fb_id)]
    assert len(want_v) > 1000 and len(want_c) > 1000
    # AnyReader yields in log-time order; frames of one controller time keep the written order
    assert sorted(volts) == sorted(want_v) and sorted(counts) == sorted(want_c)
    assert any(abs(u) > 0.5 for v in volts for u in v)  # the robot was driven


def test_log_inspect_reads_it_clean(recorded: Any) -> None:
    path, _, _, _ = recorded
    r = inspect_log(path).as_dict()
    assert r["clean"] and r["frames"] > 2000 and r["valid_frames"] == r["frames"]


def test_a_file_cut_short_is_read_up_to_the_cut(recorded: Any, tmp_path: Path) -> None:
    """The file of a run that died before close(): no summary, the last chunk cut."""
    path, _, _, _ = recorded
    whole = inspect_log(path).as_dict()["frames"]
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    part = inspect_log(cut).as_dict()["frames"]
    assert 0.25 * whole < part < whole


def test_an_unwritable_mcap_path_exits_2_before_the_run(tmp_path: Path) -> None:
    (tmp_path / "file").write_text("not a directory")
    r = subprocess.run([sys.executable, "-m", "cli.main", "ros", "--scenario", "paper-a", "--duration", "1",
                        "--bus", "virtual", "--mcap", str(tmp_path / "file" / "x.mcap")],
                       capture_output=True, text=True, cwd=REPO, timeout=120)
    assert r.returncode == 2 and "--mcap" in r.stderr and "writable" in r.stderr and "Traceback" not in r.stderr
    assert "HIL loop" not in r.stderr  # refused before anything ran


def test_rclpy_messages_are_recorded_field_for_field() -> None:
    """from_rclpy: the rosbags message serialises to bytes rclpy reads back equal to the
    original (nested messages, sequences of messages, arrays, a `byte` field)."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from geometry_msgs.msg import PoseStamped, TwistStamped
    from nav_msgs.msg import Odometry
    from nav_msgs.msg import Path as RosPath
    from rclpy.serialization import deserialize_message
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState

    from hil.mcaplog import typestore
    from rosnode.record import from_rclpy, ros_type_name

    ts = typestore()
    js = JointState(name=["l", "r"], position=[1.5, 2.5], velocity=[3.0, -4.0])
    od = Odometry(child_frame_id="base_link")
    od.pose.pose.position.x, od.pose.covariance[35], od.twist.twist.angular.z = 1.25, 7.0, -0.5
    path = RosPath(poses=[PoseStamped(), PoseStamped()])
    path.header.frame_id, path.poses[1].pose.position.y = "odom", 2.0
    diag = DiagnosticArray(status=[DiagnosticStatus(level=b"\x02", name="x", values=[KeyValue(key="a", value="b")])])
    clock = Clock()
    clock.clock.sec, clock.clock.nanosec = 5, 10_000_000
    tw = TwistStamped()
    tw.twist.linear.x = 0.3
    for msg in (js, od, path, diag, clock, tw):
        raw = bytes(ts.serialize_cdr(from_rclpy(ts, msg), ros_type_name(msg)))
        assert deserialize_message(raw, type(msg)) == msg, ros_type_name(msg)
