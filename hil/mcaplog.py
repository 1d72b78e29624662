"""A HIL run as an MCAP file in ROS 2 message encoding (what Foxglove, PlotJuggler and
rosbags open), and the raw CAN frames read back out of one (`ddmr log inspect FILE.mcap`).

`write_run_mcap(path, arrays, ...)` writes, one message per inner tick on the robot's time
(t = k T from the run's first sample; log and publish time alike):
  /odom            nav_msgs/msg/Odometry      the controller's odometry (pose, measured v, w)
  /ground_truth    nav_msgs/msg/Odometry      the plant's pose and speeds
  /reference       geometry_msgs/msg/PoseStamped  the reference pose
  /joint_states    sensor_msgs/msg/JointState wheel angles from the counts, applied voltages as effort
  /encoder_counts  std_msgs/msg/Int32MultiArray  [right, left] as the controller read them
  /wheel_voltages  std_msgs/msg/Float64MultiArray  [u_r, u_l] commanded [V]
  /eso             geometry_msgs/msg/Vector3Stamped  x, y: the ESO's disturbance estimates f0_v, f0_w
  /diagnostics     diagnostic_msgs/msg/DiagnosticArray  the drive's state at every change, and
                   the run's fault counters at the end
  /can             can_msgs/msg/Frame         every frame of the run's bus log, on the log's
                   own clock from its first frame (wall time: in lockstep it is not the
                   robot's time, which the drive advances per command)
Schemas are the ROS 2 Jazzy definitions (rosbags' type store; can_msgs/msg/Frame as
ros2_socketcan publishes it), stored in the file, so no ROS install is needed to read it.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from common.errors import ConfigError

FRAME_ID_ODOM = "odom"
CHILD_FRAME = "base_link"
WHEEL_JOINTS = ("right_wheel_joint", "left_wheel_joint")
CAN_FRAME_MSG = "can_msgs/msg/Frame"
# ros2_socketcan's can_msgs/msg/Frame (the message a ROS 2 CAN bridge publishes)
CAN_FRAME_DEF = (
    "std_msgs/Header header\nuint32 id\nbool is_rtr\nbool is_extended\nbool is_error\nuint8 dlc\nuint8[8] data\n"
)
_SEP = "=" * 80
_DRIVE_STATES = ("INIT", "READY", "RUNNING", "FAULT")


class CanFrame(NamedTuple):
    t_s: float  # the log's own clock
    arbitration_id: int
    data: bytes
    dlc: int
    is_extended_id: bool = False
    is_remote_frame: bool = False
    is_error_frame: bool = False


def read_bus_log(path: str | Path) -> list[CanFrame]:
    """The frames of a run's bus.log (candump -L, hil.runlog.BusRecorder), in file order."""
    import can

    out: list[CanFrame] = []
    with can.LogReader(str(path)) as reader:
        for m in reader:
            out.append(CanFrame(float(m.timestamp), int(m.arbitration_id),
                                bytes(m.data[: m.dlc]) if m.data is not None else b"", int(m.dlc),
                                bool(m.is_extended_id), bool(m.is_remote_frame), bool(m.is_error_frame)))
    return out


def _typestore() -> Any:
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    ts.register(get_types_from_msg(CAN_FRAME_DEF, CAN_FRAME_MSG))
    return ts


def _msgdef(ts: Any, name: str) -> str:
    """The ros2msg schema text of `name` with its dependencies (rosbags writes the ROS 1
    builtins `time` / `duration`; ROS 2 readers want builtin_interfaces' messages)."""
    text: str = ts.generate_msgdef(name)[0]
    for builtin, full in (("time", "builtin_interfaces/Time"), ("duration", "builtin_interfaces/Duration")):
        new = re.sub(rf"^{builtin}(\[\d*\])? ", _with_type(full), text, flags=re.M)
        if new != text:
            text = new + f"\n{_SEP}\nMSG: {full}\nint32 sec\nuint32 nanosec\n"
    return text


def _with_type(full: str) -> Callable[[re.Match[str]], str]:
    def sub(m: re.Match[str]) -> str:
        return full + (m.group(1) or "") + " "
    return sub


def _stamp(ts: Any, t_ns: int) -> Any:
    return ts.types["builtin_interfaces/msg/Time"](sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000)


class _Out:
    """The MCAP writer with one channel per topic (schemas registered once)."""

    def __init__(self, f: Any, ts: Any) -> None:
        from mcap.writer import Writer

        self.ts = ts
        self.w = Writer(f)
        self.w.start(profile="ros2", library="ddmr-hil")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, tuple[int, str]] = {}
        self.counts: dict[str, int] = {}

    def channel(self, topic: str, msgtype: str) -> None:
        if msgtype not in self._schemas:
            self._schemas[msgtype] = self.w.register_schema(
                name=msgtype, encoding="ros2msg", data=_msgdef(self.ts, msgtype).encode())
        cid = self.w.register_channel(topic=topic, message_encoding="cdr", schema_id=self._schemas[msgtype])
        self._channels[topic] = (cid, msgtype)
        self.counts[topic] = 0

    def put(self, topic: str, t_ns: int, msg: Any) -> None:
        cid, msgtype = self._channels[topic]
        data = bytes(self.ts.serialize_cdr(msg, msgtype))
        self.w.add_message(channel_id=cid, log_time=t_ns, publish_time=t_ns, data=data)
        self.counts[topic] += 1

    def finish(self) -> None:
        self.w.finish()


def write_run_mcap(
    path: str | Path, arrays: Mapping[str, np.ndarray], *, encoder_cpr: int, drive_state: np.ndarray | None = None,
    frames: list[CanFrame] | None = None, fault_counts: Mapping[str, Any] | None = None,
) -> dict[str, int]:
    """Write the run (`SimResult.arrays()` of a HIL run) as MCAP; messages per topic."""
    p = Path(path)
    ts = _typestore()
    T = ts.types
    hdr, pose_t, point, quat = (T["std_msgs/msg/Header"], T["geometry_msgs/msg/Pose"], T["geometry_msgs/msg/Point"],
                                T["geometry_msgs/msg/Quaternion"])
    vec3, twist_t = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Twist"]
    odom_t = T["nav_msgs/msg/Odometry"]
    pwc, twc = T["geometry_msgs/msg/PoseWithCovariance"], T["geometry_msgs/msg/TwistWithCovariance"]
    layout = T["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0)
    zeros36 = np.zeros(36, dtype=np.float64)
    topics = (("/odom", "nav_msgs/msg/Odometry"), ("/ground_truth", "nav_msgs/msg/Odometry"),
              ("/reference", "geometry_msgs/msg/PoseStamped"), ("/joint_states", "sensor_msgs/msg/JointState"),
              ("/encoder_counts", "std_msgs/msg/Int32MultiArray"), ("/wheel_voltages", "std_msgs/msg/Float64MultiArray"),
              ("/eso", "geometry_msgs/msg/Vector3Stamped"), ("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray"))

    def pose(x: float, y: float, th: float) -> Any:
        return pose_t(position=point(x=float(x), y=float(y), z=0.0),
                      orientation=quat(x=0.0, y=0.0, z=math.sin(th / 2.0), w=math.cos(th / 2.0)))

    def odom(h: Any, x: float, y: float, th: float, v: float, w: float) -> Any:
        return odom_t(header=h, child_frame_id=CHILD_FRAME, pose=pwc(pose=pose(x, y, th), covariance=zeros36),
                      twist=twc(twist=twist_t(linear=vec3(x=float(v), y=0.0, z=0.0), angular=vec3(x=0.0, y=0.0, z=float(w))),
                                covariance=zeros36))

    def diag(h: Any, level: int, message: str, values: Mapping[str, Any]) -> Any:
        kv = T["diagnostic_msgs/msg/KeyValue"]
        st = T["diagnostic_msgs/msg/DiagnosticStatus"](
            level=int(level), name="ddmr/drive", message=message, hardware_id="ddmr-hil",
            values=[kv(key=str(k), value=str(v)) for k, v in values.items()])
        return T["diagnostic_msgs/msg/DiagnosticArray"](header=h, status=[st])

    t_s = np.asarray(arrays["t_s"], dtype=float)
    rad_per_count = 2.0 * math.pi / float(encoder_cpr)
    try:
        f = p.open("wb")
    except OSError as exc:
        raise ConfigError("--mcap", str(path), f"a writable file path ({exc.strerror})") from None
    with f:
        out = _Out(f, ts)
        for topic, msgtype in topics:
            out.channel(topic, msgtype)
        if frames:
            out.channel("/can", CAN_FRAME_MSG)
        a = {k: np.asarray(v) for k, v in arrays.items()}
        last_state = None
        for k in range(t_s.size):
            t_ns = round(float(t_s[k] - t_s[0]) * 1e9)
            h = hdr(stamp=_stamp(ts, t_ns), frame_id=FRAME_ID_ODOM)
            out.put("/odom", t_ns, odom(h, a["x_odo_m"][k], a["y_odo_m"][k], a["theta_odo_rad"][k],
                                        a["v_meas_mps"][k], a["w_meas_radps"][k]))
            out.put("/ground_truth", t_ns, odom(h, a["x_m"][k], a["y_m"][k], a["theta_rad"][k], a["v_mps"][k],
                                                a["w_radps"][k]))
            out.put("/reference", t_ns, T["geometry_msgs/msg/PoseStamped"](
                header=h, pose=pose(a["x_ref_m"][k], a["y_ref_m"][k], a["theta_ref_rad"][k])))
            enc = (int(a["enc_r"][k]), int(a["enc_l"][k]))
            u = (float(a["u_r_v"][k]), float(a["u_l_v"][k]))
            out.put("/joint_states", t_ns, T["sensor_msgs/msg/JointState"](
                header=hdr(stamp=_stamp(ts, t_ns), frame_id=CHILD_FRAME), name=list(WHEEL_JOINTS),
                position=np.array([enc[0] * rad_per_count, enc[1] * rad_per_count]), velocity=np.zeros(0),
                effort=np.array(u)))
            out.put("/encoder_counts", t_ns, T["std_msgs/msg/Int32MultiArray"](
                layout=layout, data=np.array(enc, dtype=np.int32)))
            out.put("/wheel_voltages", t_ns, T["std_msgs/msg/Float64MultiArray"](layout=layout, data=np.array(u)))
            out.put("/eso", t_ns, T["geometry_msgs/msg/Vector3Stamped"](
                header=h, vector=vec3(x=float(a["f0hat_v_mps2"][k]), y=float(a["f0hat_w_radps2"][k]), z=0.0)))
            if drive_state is not None and k < drive_state.size:
                st = int(drive_state[k])
                if st != last_state:
                    name = _DRIVE_STATES[st] if 0 <= st < len(_DRIVE_STATES) else str(st)
                    out.put("/diagnostics", t_ns, diag(h, 2 if name == "FAULT" else 0, f"drive {name}", {"state": name}))
                    last_state = st
        if fault_counts is not None and t_s.size:
            t_ns = round(float(t_s[-1] - t_s[0]) * 1e9)
            bad = any(bool(v) for v in fault_counts.values())
            out.put("/diagnostics", t_ns, diag(hdr(stamp=_stamp(ts, t_ns), frame_id=FRAME_ID_ODOM), 1 if bad else 0,
                                               "run end: fault counters", fault_counts))
        if frames:
            t0 = frames[0].t_s
            frame_t = T[CAN_FRAME_MSG]
            for fr in frames:
                t_ns = max(0, round((fr.t_s - t0) * 1e9))
                data = np.zeros(8, dtype=np.uint8)
                data[: len(fr.data[:8])] = np.frombuffer(fr.data[:8], dtype=np.uint8)
                out.put("/can", t_ns, frame_t(
                    header=hdr(stamp=_stamp(ts, t_ns), frame_id="can"), id=int(fr.arbitration_id),
                    is_rtr=bool(fr.is_remote_frame), is_extended=bool(fr.is_extended_id), is_error=bool(fr.is_error_frame),
                    dlc=int(fr.dlc), data=data))
        out.finish()
    return dict(out.counts)


def iter_can_frames(path: str | Path) -> Iterator[tuple[float, int, bytes, int, bool, bool, bool]]:
    """(t_s, id, data, dlc, extended, remote, error) of every /can message of an MCAP file
    (can_msgs/msg/Frame in CDR), in log-time order."""
    from mcap.reader import make_reader

    ts = _typestore()
    with Path(path).open("rb") as f:
        reader = make_reader(f)
        for schema, _channel, message in reader.iter_messages(topics=["/can"], log_time_order=True):
            if schema is None or schema.name != CAN_FRAME_MSG:
                continue
            m = ts.deserialize_cdr(message.data, CAN_FRAME_MSG)
            dlc = int(m.dlc)
            yield (message.log_time / 1e9, int(m.id), bytes(m.data[: min(dlc, 8)]), dlc, bool(m.is_extended),
                   bool(m.is_rtr), bool(m.is_error))
