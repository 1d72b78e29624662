"""`ddmr ros --mcap FILE`: the node's run as MCAP in ROS 2 message encoding (Foxglove,
PlotJuggler and rosbags open it; `ddmr log inspect FILE` reads its CAN frames).

Recorded, each on its own topic:
- what the node publishes and takes, as it published or took it (`odom`, `joint_states`,
  `/diagnostics`, `/clock`, `plan`, `cmd_vel`, `cmd_vel_unstamped`, under the node's topic
  names): rclpy's own CDR of the message;
- every controller state at the outer rate (hil.host_node.RobotState): `/ddmr/state` as
  nav_msgs/Odometry (the odometry pose, measured v, w), `/eso` (geometry_msgs/Vector3Stamped:
  x, y = the ESO's f0_v, f0_w) and `/reference` (geometry_msgs/PoseStamped: the sample of
  the Path being followed for that tick; none in velocity mode, where the controller makes
  its own reference);
- the bus as the recorder's own handle on it sees it (all frames on the HIL loop's bus or
  vcan; on a board's bus whatever that interface delivers to a second handle): `/can`
  (can_msgs/msg/Frame), and decoded from it `/wheel_voltages` (std_msgs/Float64MultiArray
  [u_r, u_l] V, each WheelVoltageCmd) and `/encoder_counts` (std_msgs/Int32MultiArray
  [right, left], each EncoderFeedback).

Time: log and publish time are the node's time base (docs/ROS.md): the ROS clock in
realtime (CAN frames at their receive stamps, the same epoch), the controller's time in
lockstep (a CAN frame at the controller time of the last state the recorder saw: the wall
clock means nothing there). Frames arrive on a python-can Notifier thread, ROS messages on
the executor's: one lock serialises the writer. Chunks of 64 KiB, the file flushed at least
once a second: a run that dies loses at most its last second (mcap's non-seeking reader
reads such a file up to the last chunk).
"""

from __future__ import annotations

import math
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from common.errors import ConfigError
from hil.mcaplog import (
    CAN_FRAME_MSG,
    CanFrame,
    McapOut,
    can_frame_cdr,
    float64x2_cdr,
    int32x2_cdr,
    ros_stamp,
    typestore,
)
from protocol.codec import (
    FRAME_DLC,
    CmdId,
    decode_encoder_feedback,
    decode_wheel_voltage_cmd,
    frame_id,
)
from rosnode.hostapi import RobotStateLike

CHUNK_BYTES = 64 * 1024
FLUSH_EVERY_S = 1.0
NS_PER_S = 1_000_000_000
STATE_TOPIC = "/ddmr/state"


def ros_type_name(msg: Any) -> str:
    """The ROS 2 type name of an rclpy message ("nav_msgs/msg/Odometry")."""
    cls = type(msg)
    return f"{cls.__module__.split('.')[0]}/msg/{cls.__name__}"


def from_rclpy(ts: Any, msg: Any) -> Any:
    """The rosbags message (type store `ts`) equal to an rclpy message, field by field: nested
    messages recursively, primitive sequences as numpy arrays of their own dtype (rclpy's
    array.array / numpy arrays keep it), strings and lists of strings as they are."""
    kw: dict[str, Any] = {}
    for field in msg.get_fields_and_field_types():
        v = getattr(msg, field)
        if hasattr(v, "get_fields_and_field_types"):
            kw[field] = from_rclpy(ts, v)
        elif isinstance(v, list) and v and hasattr(v[0], "get_fields_and_field_types"):
            kw[field] = [from_rclpy(ts, x) for x in v]
        elif isinstance(v, bytes) and len(v) == 1:  # a `byte` field (DiagnosticStatus.level)
            kw[field] = v[0]
        elif isinstance(v, (str, bool, int, float, list)):
            kw[field] = v
        else:  # array.array or numpy.ndarray of a primitive type
            kw[field] = np.asarray(v)
    return ts.types[ros_type_name(msg)](**kw)


class RunRecorder:
    """An open MCAP file the node and a CAN listener write into; close() finishes it."""

    def __init__(self, path: str | Path, *, node_id: int, lockstep: bool) -> None:
        self.path = Path(path)
        try:
            self._f = self.path.open("wb")
        except OSError as exc:
            raise ConfigError("--mcap", str(path), f"a writable file path ({exc.strerror})") from None
        self.ts = typestore()
        self.out = McapOut(self._f, self.ts, chunk_size=CHUNK_BYTES)
        self.lockstep = lockstep
        # the node's odom_frame_id / base_frame_id parameters (use_frames): the file is opened
        # before the node has read them, and no state is written before it has
        self.odom_frame_id, self.base_frame_id = "odom", "base_link"
        self._lock = threading.Lock()
        self._closed = False
        self._last_flush_s = time.monotonic()
        self.sim_t_ns = 0  # lockstep: the controller time of the last state seen
        self._voltage_id = frame_id(node_id, CmdId.WHEEL_VOLTAGE_CMD)
        self._encoder_id = frame_id(node_id, CmdId.ENCODER_FEEDBACK)
        for topic, msgtype in ((STATE_TOPIC, "nav_msgs/msg/Odometry"), ("/eso", "geometry_msgs/msg/Vector3Stamped"),
                               ("/reference", "geometry_msgs/msg/PoseStamped"), ("/can", CAN_FRAME_MSG),
                               ("/wheel_voltages", "std_msgs/msg/Float64MultiArray"),
                               ("/encoder_counts", "std_msgs/msg/Int32MultiArray")):
            self.out.channel(topic, msgtype)

    def use_frames(self, odom_frame_id: str, base_frame_id: str) -> None:
        """The frames the node stamps its odometry with, for the full-rate state too."""
        self.odom_frame_id, self.base_frame_id = odom_frame_id, base_frame_id

    # --- writing ------------------------------------------------------------------------

    def _put(self, topic: str, t_ns: int, msg: Any, *, cdr: bool = False) -> None:  # cdr: msg is bytes
        with self._lock:
            if self._closed:
                return
            if cdr:
                self.out.put_cdr(topic, t_ns, msg)
            else:
                self.out.put(topic, t_ns, msg)
            now = time.monotonic()
            if now - self._last_flush_s >= FLUSH_EVERY_S:
                self._last_flush_s = now
                self._f.flush()

    def ros(self, topic: str, msg: Any, t_s: float) -> None:
        """A message the node published or took (an rclpy message object), serialised by
        rosbags: rclpy's own CDR (Fast CDR) carries uninitialised padding and 4 bytes past the
        message's end, which rosbags refuses as a size mismatch."""
        with self._lock:
            if not self.out.has(topic):
                self.out.channel(topic, ros_type_name(msg))
        self._put(topic, max(0, round(t_s * NS_PER_S)), from_rclpy(self.ts, msg))

    def state(self, st: RobotStateLike, t_s: float, ref: tuple[float, float, float] | None) -> None:
        """One controller state (every outer tick), with the reference pose sent for it."""
        T = self.ts.types
        t_ns = max(0, round(t_s * NS_PER_S))
        if self.lockstep:
            self.sim_t_ns = t_ns
        hdr = T["std_msgs/msg/Header"](stamp=ros_stamp(self.ts, t_ns), frame_id=self.odom_frame_id)
        vec3 = T["geometry_msgs/msg/Vector3"]
        zeros36 = np.zeros(36, dtype=np.float64)
        odom = T["nav_msgs/msg/Odometry"](
            header=hdr, child_frame_id=self.base_frame_id,
            pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=self._pose(st.x_m, st.y_m, st.theta_rad),
                                                            covariance=zeros36),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](
                twist=T["geometry_msgs/msg/Twist"](linear=vec3(x=float(st.v_mps), y=0.0, z=0.0),
                                                   angular=vec3(x=0.0, y=0.0, z=float(st.w_radps))),
                covariance=zeros36))
        self._put(STATE_TOPIC, t_ns, odom)
        self._put("/eso", t_ns, T["geometry_msgs/msg/Vector3Stamped"](
            header=hdr, vector=vec3(x=float(st.f0hat_v_mps2), y=float(st.f0hat_w_radps2), z=0.0)))
        if ref is not None:
            self._put("/reference", t_ns, T["geometry_msgs/msg/PoseStamped"](header=hdr, pose=self._pose(*ref)))

    def _pose(self, x: float, y: float, th: float) -> Any:
        T = self.ts.types
        return T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=0.0),
            orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(th / 2.0), w=math.cos(th / 2.0)))

    def on_frame(self, msg: Any) -> None:
        """A can.Message from the recorder's bus handle (a Notifier listener's callback)."""
        data = bytes(msg.data[: msg.dlc]) if msg.data is not None else b""
        t_ns = self.sim_t_ns if self.lockstep else max(0, round(float(msg.timestamp) * NS_PER_S))
        fr = CanFrame(float(msg.timestamp), int(msg.arbitration_id), data, int(msg.dlc), bool(msg.is_extended_id),
                      bool(msg.is_remote_frame), bool(msg.is_error_frame))
        self._put("/can", t_ns, can_frame_cdr(t_ns, fr), cdr=True)
        if fr.is_error_frame or fr.is_remote_frame or fr.is_extended_id or len(data) != FRAME_DLC:
            return  # decoded only from well-formed standard frames; /can keeps the rest
        if fr.arbitration_id == self._voltage_id:
            cmd = decode_wheel_voltage_cmd(data)
            self._put("/wheel_voltages", t_ns, float64x2_cdr(cmd.u_r_mv / 1000.0, cmd.u_l_mv / 1000.0), cdr=True)
        elif fr.arbitration_id == self._encoder_id:
            fb = decode_encoder_feedback(data)
            self._put("/encoder_counts", t_ns, int32x2_cdr(fb.enc_r, fb.enc_l), cdr=True)

    # --- closing ------------------------------------------------------------------------

    def counts(self) -> dict[str, int]:
        with self._lock:
            return dict(self.out.counts)

    def close(self) -> dict[str, int]:
        """Finish the file (summary and index); messages per topic. Idempotent."""
        with self._lock:
            if not self._closed:
                self._closed = True
                try:
                    self.out.finish()
                finally:
                    self._f.close()
            return dict(self.out.counts)

