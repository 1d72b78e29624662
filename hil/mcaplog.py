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
import struct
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


def typestore() -> Any:
    """rosbags' ROS 2 Jazzy type store with can_msgs/msg/Frame registered."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    ts.register(get_types_from_msg(CAN_FRAME_DEF, CAN_FRAME_MSG))
    return ts


def msgdef(ts: Any, name: str) -> str:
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


def ros_stamp(ts: Any, t_ns: int) -> Any:
    """builtin_interfaces/msg/Time of t_ns nanoseconds (a message header's stamp)."""
    return ts.types["builtin_interfaces/msg/Time"](sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000)


class McapOut:
    """The MCAP writer with one channel per topic (schemas registered once). `chunk_size`:
    the writer's chunk (a chunk reaches the file when full, so a smaller one loses less if
    the process dies before finish())."""

    def __init__(self, f: Any, ts: Any, *, chunk_size: int = 1024 * 1024) -> None:
        from mcap.writer import Writer

        self.ts = ts
        self.w = Writer(f, chunk_size=chunk_size)
        self.w.start(profile="ros2", library="ddmr-hil")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, tuple[int, str]] = {}
        self.counts: dict[str, int] = {}

    def channel(self, topic: str, msgtype: str) -> None:
        if msgtype not in self._schemas:
            self._schemas[msgtype] = self.w.register_schema(
                name=msgtype, encoding="ros2msg", data=msgdef(self.ts, msgtype).encode())
        cid = self.w.register_channel(topic=topic, message_encoding="cdr", schema_id=self._schemas[msgtype])
        self._channels[topic] = (cid, msgtype)
        self.counts[topic] = 0

    def has(self, topic: str) -> bool:
        return topic in self._channels

    def put(self, topic: str, t_ns: int, msg: Any) -> None:
        """A rosbags message, serialised here."""
        self.put_cdr(topic, t_ns, bytes(self.ts.serialize_cdr(msg, self._channels[topic][1])))

    def put_cdr(self, topic: str, t_ns: int, data: bytes) -> None:
        """A message already in CDR with its encapsulation header (can_frame_cdr's)."""
        cid, _ = self._channels[topic]
        self.w.add_message(channel_id=cid, log_time=t_ns, publish_time=t_ns, data=data)
        self.counts[topic] += 1

    def finish(self) -> None:
        self.w.finish()


_CDR_LE = b"\x00\x01\x00\x00"  # the CDR encapsulation header, little-endian
_FRAME_CDR = struct.Struct("<4siII4sI???B8s")  # header, stamp, frame_id "can", id, flags, dlc, data
_F64X2_CDR = struct.Struct("<4sIII4xdd")  # layout (no dims, offset 0), data: 2 float64 (8-aligned)
_I32X2_CDR = struct.Struct("<4sIIIii")


def can_frame_cdr(t_ns: int, fr: CanFrame) -> bytes:
    """can_msgs/msg/Frame of one frame in CDR (data zero-padded to 8 bytes, as ros2_socketcan
    sends it; frame_id "can"), packed directly: rosbags' serialiser costs ~70 us a frame, which
    a recorder at the bus's 2-3 kHz cannot spend. tests/hil/test_mcaplog.py checks it byte for
    byte against rosbags."""
    return _FRAME_CDR.pack(_CDR_LE, t_ns // 1_000_000_000, t_ns % 1_000_000_000, 4, b"can\x00", int(fr.arbitration_id) & 0xFFFFFFFF,
                           bool(fr.is_remote_frame), bool(fr.is_extended_id), bool(fr.is_error_frame), int(fr.dlc) & 0xFF,
                           fr.data[:8].ljust(8, b"\x00"))


def float64x2_cdr(a: float, b: float) -> bytes:
    """std_msgs/msg/Float64MultiArray of [a, b] with an empty layout, in CDR."""
    return _F64X2_CDR.pack(_CDR_LE, 0, 0, 2, float(a), float(b))


def int32x2_cdr(a: int, b: int) -> bytes:
    """std_msgs/msg/Int32MultiArray of [a, b] with an empty layout, in CDR."""
    return _I32X2_CDR.pack(_CDR_LE, 0, 0, 2, int(a), int(b))


def write_run_mcap(
    path: str | Path, arrays: Mapping[str, np.ndarray], *, encoder_cpr: int, drive_state: np.ndarray | None = None,
    frames: list[CanFrame] | None = None, fault_counts: Mapping[str, Any] | None = None,
) -> dict[str, int]:
    """Write the run (`SimResult.arrays()` of a HIL run) as MCAP; messages per topic."""
    p = Path(path)
    ts = typestore()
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
        out = McapOut(f, ts)
        for topic, msgtype in topics:
            out.channel(topic, msgtype)
        if frames:
            out.channel("/can", CAN_FRAME_MSG)
        a = {k: np.asarray(v) for k, v in arrays.items()}
        last_state = None
        for k in range(t_s.size):
            t_ns = round(float(t_s[k] - t_s[0]) * 1e9)
            h = hdr(stamp=ros_stamp(ts, t_ns), frame_id=FRAME_ID_ODOM)
            out.put("/odom", t_ns, odom(h, a["x_odo_m"][k], a["y_odo_m"][k], a["theta_odo_rad"][k],
                                        a["v_meas_mps"][k], a["w_meas_radps"][k]))
            out.put("/ground_truth", t_ns, odom(h, a["x_m"][k], a["y_m"][k], a["theta_rad"][k], a["v_mps"][k],
                                                a["w_radps"][k]))
            out.put("/reference", t_ns, T["geometry_msgs/msg/PoseStamped"](
                header=h, pose=pose(a["x_ref_m"][k], a["y_ref_m"][k], a["theta_ref_rad"][k])))
            enc = (int(a["enc_r"][k]), int(a["enc_l"][k]))
            u = (float(a["u_r_v"][k]), float(a["u_l_v"][k]))
            out.put("/joint_states", t_ns, T["sensor_msgs/msg/JointState"](
                header=hdr(stamp=ros_stamp(ts, t_ns), frame_id=CHILD_FRAME), name=list(WHEEL_JOINTS),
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
            out.put("/diagnostics", t_ns, diag(hdr(stamp=ros_stamp(ts, t_ns), frame_id=FRAME_ID_ODOM), 1 if bad else 0,
                                               "run end: fault counters", fault_counts))
        if frames:
            t0 = frames[0].t_s
            for fr in frames:
                t_ns = max(0, round((fr.t_s - t0) * 1e9))
                out.put_cdr("/can", t_ns, can_frame_cdr(t_ns, fr))
        out.finish()
    return dict(out.counts)


def iter_can_frames(path: str | Path) -> Iterator[tuple[float, int, bytes, int, bool, bool, bool]]:
    """(t_s, id, data, dlc, extended, remote, error) of every /can message of an MCAP file
    (can_msgs/msg/Frame in CDR), in log-time order (stable: frames of one time as written).

    Read as a stream, not through the file's index, so the file of a run that died before it
    was finished (no summary, a cut last chunk) still gives every frame up to the cut."""
    from mcap.exceptions import McapError
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader

    ts = typestore()
    schemas: dict[int, str] = {}
    can_channels: set[int] = set()
    out: list[tuple[int, tuple[float, int, bytes, int, bool, bool, bool]]] = []
    with Path(path).open("rb") as f:
        try:
            for rec in StreamReader(f, skip_magic=False).records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec.name
                elif isinstance(rec, Channel):
                    if rec.topic == "/can" and schemas.get(rec.schema_id) == CAN_FRAME_MSG:
                        can_channels.add(rec.id)
                elif isinstance(rec, Message) and rec.channel_id in can_channels:
                    m = ts.deserialize_cdr(rec.data, CAN_FRAME_MSG)
                    dlc = int(m.dlc)
                    out.append((rec.log_time, (rec.log_time / 1e9, int(m.id), bytes(m.data[: min(dlc, 8)]), dlc,
                                               bool(m.is_extended), bool(m.is_rtr), bool(m.is_error))))
        except (McapError, struct.error, EOFError):
            if not out and not can_channels:
                raise
            # the file ends mid-record (a run cut short): everything before the cut is kept
    out.sort(key=lambda item: item[0])
    yield from (frame for _, frame in out)
