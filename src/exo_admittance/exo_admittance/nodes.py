"""``admittance_node`` and ``pd_bridge_node``: thin ROS wrappers of eq. 16 and the PD law.

* ``admittance`` subscribes ``fusion/joint_torques`` (JointState effort = Γ̂
  [N·m]) and publishes ``admittance/reference`` (JointState position [rad],
  velocity [rad/s]): eq. 16 per joint, clamped to the URDF joint limits and a
  velocity limit. It starts from the first measured posture (``joint_states``).
* ``pd_bridge`` subscribes ``admittance/reference`` and ``joint_states`` and
  publishes ``joint_commands`` (effort = torque [N·m]): the saturated PD law,
  plus the arm's own gravity torque g(θ) (``gravity_compensation``),
  computed when the reference of the newest joint state arrives (so the
  command goes out in the same cycle as its joint state).
  With a reference or joint state older than ``input_timeout`` it holds the
  last measured posture with at most ``hold_torque_limit`` (plus the arm's
  weight, within the effort limits), never a jump.
"""

from __future__ import annotations

import array
import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool

from exo_drivers.executor import run_node
from exo_fusion.kinematics import ArmKinematics, joint_vector
from exo_fusion.params import SPECS, ParameterError, check_value

from .admittance import AdmittanceError, FirstOrderAdmittance, limit_reference, stop_at_limits
from .pd import DEFAULT_DAMPING, DEFAULT_HOLD_TORQUE_LIMIT, DEFAULT_STIFFNESS, PDController

N = 7
RELIABLE = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
#: ``safety/stop`` (std_msgs/Bool) as the fusion node latches it.
SAFETY = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                    durability=DurabilityPolicy.TRANSIENT_LOCAL)


def _vector_check(name: str, value: Any, positive: bool = True) -> str | None:
    """Why a 7-vector parameter is refused, or None (pure; never raises)."""
    if isinstance(value, (str, bytes)) or not isinstance(value, (Sequence, array.array)):
        return f"{name} needs a list of {N} numbers, not a {type(value).__name__}"
    if len(value) != N:
        return f"{name} needs {N} values, not {len(value)}"
    for v in value:
        if not isinstance(v, float) or not math.isfinite(v) or (v <= 0 if positive else v < 0):
            shown = f"a {type(v).__name__}" if not isinstance(v, float) else repr(v)
            return f"{name} values must be finite doubles {'> 0' if positive else '>= 0'}: {shown}"
    return None


def _declare(node: Node, name: str, default: Any, text: str, read_only: bool = False,
             bounds: tuple[float, float] | None = None) -> None:
    d = ParameterDescriptor(description=text, read_only=read_only)
    if bounds is not None:
        d.floating_point_range = [FloatingPointRange(from_value=bounds[0], to_value=bounds[1])]
    node.declare_parameter(name, default, d)


def _positions(node: Any, msg: JointState, out: np.ndarray, field: str) -> bool:
    """A JointState field into ``out`` in joint order, only if names and values are good."""
    return joint_vector(msg.name, getattr(msg, field), node.arm.joint_names, node._index, out,
                        node._scratch)


class AdmittanceNode(Node):
    """Eq. 16 per joint, one step per fused torque message."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("admittance", **kwargs)
        self.add_on_set_parameters_callback(self._on_set)
        for name in ("time_constant", "gain", "sample_period"):
            spec = SPECS[name]
            _declare(self, name, spec.default, spec.description, spec.read_only)
        self.arm = ArmKinematics()
        _declare(self, "velocity_limit", self.arm.velocity_limits.tolist(),
                 "Reference velocity limit [rad/s] per joint (URDF velocity limits).")
        p = {n: self.get_parameter(n).value for n in ("time_constant", "gain", "sample_period")}
        self.model = FirstOrderAdmittance(p["time_constant"], p["gain"], p["sample_period"])
        self._max_step = np.array(self.get_parameter("velocity_limit").value) * p["sample_period"]
        self._index = {n: j for j, n in enumerate(self.arm.joint_names)}
        self._scratch = np.zeros(N)
        self._started = False
        self._previous = np.zeros(N)
        self._torque = np.zeros(N)
        self._measured = np.zeros(N)
        self.clamped = 0
        self.rejected = 0
        self._pub = self.create_publisher(JointState, "admittance/reference", RELIABLE)
        self._msg = JointState(name=list(self.arm.joint_names))
        self.create_subscription(JointState, "fusion/joint_torques", self._on_torque, RELIABLE)
        self.create_subscription(JointState, "joint_states", self._on_joint_state,
                                 qos_profile_sensor_data)
        self.stopped = False  # safety/stop: no integration until it is lifted
        self.create_subscription(Bool, "safety/stop", self._on_safety, SAFETY)

    def _on_safety(self, msg: Bool) -> None:
        if msg.data and not self.stopped:
            self.get_logger().error("safety stop: the admittance model stops")
        elif not msg.data and self.stopped:
            self._started = False  # start again from the measured posture (bumpless)
        self.stopped = bool(msg.data)

    def _on_set(self, params: list[Parameter]) -> SetParametersResult:
        values = {p.name: p.value for p in params}
        for name, value in values.items():
            try:
                if name in SPECS:
                    check_value(SPECS[name], value)
                elif name == "velocity_limit" and (why := _vector_check(name, value)):
                    raise ParameterError(why)
            except ParameterError as exc:
                return SetParametersResult(successful=False, reason=str(exc))
        if hasattr(self, "model"):
            tau = values.get("time_constant", self.model.time_constant)
            gain = values.get("gain", self.model.gain)
            try:
                self.model.set_parameters(tau, gain, self.model.sample_period)  # next step
            except AdmittanceError as exc:
                return SetParametersResult(successful=False, reason=str(exc))
            if "velocity_limit" in values:
                self._max_step = np.array(values["velocity_limit"]) * self.model.sample_period
        return SetParametersResult(successful=True)

    def _on_joint_state(self, msg: JointState) -> None:
        if not self._started and _positions(self, msg, self._measured, "position"):
            start = np.clip(self._measured, self.arm.lower_limits, self.arm.upper_limits)
            self.model.reset(start)  # bumpless start from the measured posture
            self._previous[:] = start
            self._started = True

    def _on_torque(self, msg: JointState) -> None:
        if not self._started or self.stopped:
            return
        if not _positions(self, msg, self._torque, "effort"):
            self.rejected += 1
            self.get_logger().warning("fusion/joint_torques: bad names or values",
                                      throttle_duration_sec=1.0)
            return
        position = self.model.step(self._torque)  # eq. 16
        if limit_reference(position, self._previous, self.arm.lower_limits,
                           self.arm.upper_limits, self._max_step):
            self.clamped += 1
        self._previous[:] = position
        velocity = stop_at_limits(self.model.velocity, position, self.arm.lower_limits,
                                  self.arm.upper_limits)
        out = self._msg
        out.header.stamp = msg.header.stamp
        out.position = position.tolist()
        out.velocity = velocity.tolist()
        self._pub.publish(out)


class PdBridgeNode(Node):
    """PD tracking of the admittance reference, with a bounded hold on stale input."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("pd_bridge", **kwargs)
        self.add_on_set_parameters_callback(self._on_set)
        self.arm = ArmKinematics()
        _declare(self, "stiffness", list(DEFAULT_STIFFNESS),
                 "PD stiffness K_p [N·m/rad] per joint.")
        _declare(self, "damping", list(DEFAULT_DAMPING), "PD damping K_d [N·m·s/rad] per joint.")
        _declare(self, "torque_limit", self.arm.effort_limits.tolist(),
                 "PD torque saturation [N·m] per joint (URDF effort limits).")
        _declare(self, "hold_torque_limit", list(DEFAULT_HOLD_TORQUE_LIMIT),
                 "Torque bound [N·m] while holding on stale input.")
        _declare(self, "gravity_compensation", True, "Add the arm's own gravity torque g(θ) "
                 "(URDF masses) to the PD torque: the non-back-drivable joints still lift the arm.")
        # Shorter than joint_can's command_timeout (10 ms): the hold (with the arm's
        # weight) goes out before the drives would fall back to zero torque.
        _declare(self, "input_timeout", 0.005, "A reference or joint state older than this [s] "
                 "is stale: hold position.", bounds=(0.001, 1.0))
        g = {n: self.get_parameter(n).value for n in ("stiffness", "damping", "torque_limit",
                                                      "hold_torque_limit")}
        self.pd = PDController(g["stiffness"], g["damping"], g["torque_limit"])
        self.hold = PDController(g["stiffness"], g["damping"], g["hold_torque_limit"])
        self._timeout = int(self.get_parameter("input_timeout").value * 1e9)
        self._gravity = bool(self.get_parameter("gravity_compensation").value)
        self._index = {n: j for j, n in enumerate(self.arm.joint_names)}
        self._scratch = np.zeros(N)
        self._ref_pos, self._ref_vel = np.zeros(N), np.zeros(N)
        self._next_pos, self._next_vel = np.zeros(N), np.zeros(N)
        self._q, self._dq = np.zeros(N), np.zeros(N)
        self._hold_at = np.zeros(N)
        self._zero = np.zeros(N)
        self._ref_time: int | None = None
        self._js_time: int | None = None  # arrival of the newest valid joint state [ns]
        self._js_stamp: Any = None
        self.holding = True
        self._hold_set = False
        self.rejected = 0
        self._pub = self.create_publisher(JointState, "joint_commands", RELIABLE)
        self._msg = JointState(name=list(self.arm.joint_names))
        self.create_subscription(JointState, "admittance/reference", self._on_reference, RELIABLE)
        self.create_subscription(JointState, "joint_states", self._on_joint_state,
                                 qos_profile_sensor_data)
        self.stopped = False  # safety/stop: hold where the arm is, whatever the references say
        self.create_subscription(Bool, "safety/stop", self._on_safety, SAFETY)

    def _on_set(self, params: list[Parameter]) -> SetParametersResult:
        for p in params:
            if p.name in ("stiffness", "damping", "torque_limit", "hold_torque_limit"):
                why = _vector_check(p.name, p.value, positive=p.name.endswith("limit"))
                if why:
                    return SetParametersResult(successful=False, reason=why)
        if hasattr(self, "pd"):
            v = {p.name: p.value for p in params}
            try:
                self.pd = PDController(v.get("stiffness", self.pd.stiffness),
                                       v.get("damping", self.pd.damping),
                                       v.get("torque_limit", self.pd.torque_limit))
                self.hold = PDController(self.pd.stiffness, self.pd.damping,
                                         v.get("hold_torque_limit", self.hold.torque_limit))
            except AdmittanceError as exc:
                return SetParametersResult(successful=False, reason=str(exc))
            if "input_timeout" in v:
                self._timeout = int(v["input_timeout"] * 1e9)
            if "gravity_compensation" in v:
                self._gravity = bool(v["gravity_compensation"])
        return SetParametersResult(successful=True)

    def _on_safety(self, msg: Bool) -> None:
        stop = bool(msg.data)
        if stop and not self.stopped:
            self.stopped = True
            # Hold here from now on (or, before any joint state, where the first one says).
            self._hold_set = self._js_time is not None
            if self._hold_set:
                self._hold_at[:] = self._q
            self.holding = True
            self.get_logger().error("safety stop: holding position")
            if self._js_time is not None:  # this cycle's command, not the next one's
                self._publish(self.hold.torque(self._hold_at, self._zero, self._q, self._dq),
                              self._js_stamp)
        elif not stop and self.stopped:
            self.stopped = False
            self._ref_time = None  # only a reference computed after the reset commands

    def _on_reference(self, msg: JointState) -> None:
        if self.stopped:
            return
        pos, vel = self._next_pos, self._next_vel  # both fields, or neither, are taken
        if not (_positions(self, msg, pos, "position")
                and _positions(self, msg, vel, "velocity")):
            self.rejected += 1
            self.get_logger().warning("admittance/reference: bad names or values",
                                      throttle_duration_sec=1.0)
            return
        self._ref_pos, self._next_pos = pos, self._ref_pos  # swap the buffers
        self._ref_vel, self._next_vel = vel, self._ref_vel
        now = self.get_clock().now().nanoseconds
        self._ref_time = now
        # The reference of this cycle's joint state: command now (one hop, not a cycle, later).
        if self._js_time is not None and now - self._js_time <= self._timeout:
            self.holding = self._hold_set = False
            self._publish(self.pd.torque(self._ref_pos, self._ref_vel, self._q, self._dq),
                          msg.header.stamp)

    def _on_joint_state(self, msg: JointState) -> None:
        if not (_positions(self, msg, self._q, "position")
                and _positions(self, msg, self._dq, "velocity")):
            self.rejected += 1
            self._js_time = None  # never command from a bad joint state
            return
        now = self.get_clock().now().nanoseconds
        self._js_time, self._js_stamp = now, msg.header.stamp
        fresh = self._ref_time is not None and now - self._ref_time <= self._timeout
        if fresh and not self.stopped:
            return  # the reference computed from this joint state brings the command
        if not self._hold_set:  # hold where the arm is when the input went stale (or stopped)
            self._hold_at[:] = self._q
            self._hold_set = True
            if self._ref_time is not None:
                self.get_logger().warning("stale admittance reference: holding position",
                                          throttle_duration_sec=1.0)
        self.holding = True
        self._publish(self.hold.torque(self._hold_at, self._zero, self._q, self._dq),
                      msg.header.stamp)

    def _publish(self, torque: np.ndarray, stamp: Any) -> None:
        if self._gravity:  # the weight on top, within the drive's limit
            limit = self.pd.torque_limit
            torque = np.clip(torque + self.arm.gravity(self._q), -limit, limit)
        out = self._msg
        out.header.stamp = stamp
        out.effort = torque.tolist()
        self._pub.publish(out)


def admittance_main(args: Sequence[str] | None = None) -> None:
    """Entry point of ``ros2 run exo_admittance admittance_node``."""
    run_node(AdmittanceNode, args, fatal=(AdmittanceError,), name="admittance")


def pd_bridge_main(args: Sequence[str] | None = None) -> None:
    """Entry point of ``ros2 run exo_admittance pd_bridge_node``."""
    run_node(PdBridgeNode, args, fatal=(AdmittanceError,), name="pd_bridge")
