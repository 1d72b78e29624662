"""One run of the node: DDS kept local, rclpy up on its own context, spin until the duration
or a stop request, a controlled stop of the robot, then everything closed in order.

rclpy's own SIGINT handler is not installed (the caller owns signals: `ddmr ros` sets a
stop event on SIGINT/SIGTERM), so Ctrl-C reaches the robot's stop before rclpy shuts down.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from rosnode.config import ParamValue
from rosnode.hostapi import HostLike
from rosnode.record import RunRecorder
from rosnode.rosenv import import_rclpy, keep_dds_local
from sim.scenario import Scenario


@dataclass(frozen=True, kw_only=True)
class RunSummary:
    """What `ddmr ros` prints at the end (and `--json` writes)."""

    end_reason: str  # duration | stopped
    wall_time_s: float
    stopped_cleanly: bool  # the robot came to rest before the node closed
    discovery_range: str
    odom_rate_hz: float
    counters: dict[str, object] = field(default_factory=dict)
    final_state: dict[str, object] | None = None
    mcap_messages: dict[str, int] | None = None  # --mcap: messages written per topic


def _state_dict(st: Any) -> dict[str, object] | None:
    if st is None:
        return None
    keys = ("outer_index", "t_s", "x_m", "y_m", "theta_rad", "v_mps", "w_radps", "mode", "ref_missing")
    return {k: getattr(st, k) for k in keys if hasattr(st, k)}


def run_node(*, scenario: Scenario, host: HostLike, overrides: dict[str, ParamValue], duration_s: float | None,
             stop: threading.Event, ros_args: Sequence[str] = (), domain_id: int | None = None,
             allow_network: bool = False, on_ready: Callable[[Any], None] | None = None,
             recorder: RunRecorder | None = None) -> RunSummary:
    """Run the node until `duration_s` (in the node's time base: wall time in realtime,
    controller time in lockstep) or `stop` is set. `on_ready(node)` is called once the node
    exists (tests use it)."""
    rng = keep_dds_local(allow_network=allow_network)
    rclpy = import_rclpy()
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    from rosnode.node import DdmrRosNode

    ctx = Context()
    rclpy.init(args=["ddmr_ros", *ros_args], context=ctx, domain_id=domain_id,
               signal_handler_options=SignalHandlerOptions.NO)
    t0 = time.monotonic()
    node: DdmrRosNode | None = None
    executor = None
    try:
        node = DdmrRosNode(context=ctx, scenario=scenario, host=host, overrides=overrides, recorder=recorder)
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(node.node)
        if on_ready is not None:
            on_ready(node)
        ex = executor

        def spin_once(timeout_s: float) -> None:
            ex.spin_once(timeout_sec=timeout_s)

        reason = "stopped"
        node_t0 = node.now_s()
        try:
            while not stop.is_set():
                spin_once(0.01)
                if duration_s is not None and node.now_s() - node_t0 >= duration_s:
                    reason = "duration"
                    break
        except BaseException:
            # a callback failed (or Ctrl-C outside the handler): the robot is stopped first,
            # talking to the host directly since the executor's callbacks are suspect
            node.stop_robot(lambda timeout_s: host.poll(timeout_s))
            raise
        stopped = node.stop_robot(spin_once)
        node.publish_diagnostics()
        st = host.state
        return RunSummary(end_reason=reason, wall_time_s=time.monotonic() - t0, stopped_cleanly=stopped,
                          discovery_range=rng, odom_rate_hz=node.odom_rate_hz(),
                          counters={**node.counters.as_dict(), "cmd_vel_timeouts": node.limiter.timeouts},
                          final_state=_state_dict(st))
    finally:
        if executor is not None:
            executor.shutdown()
        if node is not None:
            node.destroy()
        ctx.try_shutdown()
