"""``fusion_node``: joint states and F/T wrenches in, fused joint torques out.

Subscribes ``joint_states`` (sensor_msgs/JointState) and ``ft/<sensor>/wrench``
(geometry_msgs/WrenchStamped) of every sensor; on each joint state it takes
the newest valid wrench of each active sensor, maps them to joint torques
(eqs. 1-2) and fuses them (eqs. 8-14). Publishes ``fusion/joint_torques``
(JointState, effort = Γ̂ [N·m], stamp = the joint state's),
``fusion/sensor_torques/<sensor>`` (JointState, effort = Γ_s [N·m]) and
``diagnostics``. It loads the parameter contract of :mod:`exo_fusion.params`
unchanged; a new sensor set or noise takes effect at the start of the next
cycle, with Γ̂ and P carried over.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import WrenchStamped
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from rclpy.time import Time
from sensor_msgs.msg import JointState

from exo_drivers.executor import run_node

from .kalman import KalmanFusion, steady_state
from .kinematics import ArmKinematics
from .params import PARAMETERS, SPECS, FusionConfig, ParameterSpec, check_value, validate
from .sensors import SENSOR_NAMES, FusionError

#: Node parameters besides the contract: name -> (default, description, read_only, range).
NODE_PARAMETERS: dict[str, tuple[Any, str, bool, tuple[float, float] | None]] = {
    "max_wrench_age": (0.01, "A wrench further than this [s] from the joint state is not used.",
                       False, (1e-4, 10.0)),
    "side": ("right", "Arm (right or left): the shipped URDF to load.", True, None),
    "urdf": ("", "URDF file of the arm (default: the shipped one of `side`).", True, None),
    "diagnostics_period": (1.0, "Period of the diagnostics message [s].", True, (0.01, 60.0)),
}


def descriptor(spec: ParameterSpec) -> ParameterDescriptor:
    """The ROS 2 descriptor of a contract parameter (description, bounds, read_only)."""
    d = ParameterDescriptor(description=spec.description, read_only=spec.read_only)
    if spec.kind == "double" and spec.low is not None and spec.high is not None:
        d.floating_point_range = [FloatingPointRange(from_value=spec.low, to_value=spec.high)]
    return d


def check_update(current: dict[str, Any], changes: dict[str, Any]
                 ) -> tuple[FusionConfig | None, str]:
    """Validate a parameter change against the current values (pure).

    :returns: (the new config, "") or (None, the reason it is refused).
    """
    merged = {**current, **{k: v for k, v in changes.items() if k in SPECS}}
    try:
        config = validate(merged)
        config.build()  # an infeasible compensation is refused here, not mid-cycle
    except FusionError as exc:
        return None, str(exc)
    return config, ""


class FusionNode(Node):
    """The fusion stage of one arm (relative topics: run one per namespace)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("fusion", **kwargs)
        self._contract: dict[str, Any] = {}
        self._pending: FusionConfig | None = None
        self.add_on_set_parameters_callback(self._on_set_parameters)
        for spec in PARAMETERS:
            self.declare_parameter(spec.name, spec.default, descriptor(spec))
        for name, (default, text, read_only, bounds) in NODE_PARAMETERS.items():
            d = ParameterDescriptor(description=text, read_only=read_only)
            if bounds is not None:
                d.floating_point_range = [FloatingPointRange(from_value=bounds[0],
                                                             to_value=bounds[1])]
            self.declare_parameter(name, default, d)
        self._contract = {spec.name: self.get_parameter(spec.name).value for spec in PARAMETERS}
        config, reason = check_update({}, self._contract)
        if config is None:
            raise FusionError(f"refused parameters: {reason}")
        self.config = config
        urdf = self.get_parameter("urdf").value or None
        self.arm = ArmKinematics(urdf, side=self.get_parameter("side").value)
        self._max_age = self.get_parameter("max_wrench_age").value
        model, _, _ = config.build()
        self.filter = KalmanFusion(model, config.filter)  # type: ignore[arg-type]
        self._apply(config, first=True)
        self._index = {name: j for j, name in enumerate(self.arm.joint_names)}
        self._wrench: dict[str, np.ndarray] = {s: np.zeros(6) for s in SENSOR_NAMES}
        self._wrench_time: dict[str, int | None] = {s: None for s in SENSOR_NAMES}
        self.rejected: dict[str, int] = {"joint_states": 0, "frame_id": 0, "not_finite": 0,
                                         "stale_wrench": 0}
        self.cycles = 0
        self._last_log = -1.0
        for sensor in SENSOR_NAMES:
            self.create_subscription(WrenchStamped, f"ft/{sensor}/wrench",
                                     lambda msg, s=sensor: self._on_wrench(s, msg),
                                     qos_profile_sensor_data)
        self.create_subscription(JointState, "joint_states", self._on_joint_state,
                                 qos_profile_sensor_data)
        self._out_pub = self.create_publisher(JointState, "fusion/joint_torques", 10)
        self._sensor_pubs = {s: self.create_publisher(JointState, f"fusion/sensor_torques/{s}", 10)
                             for s in SENSOR_NAMES}
        self._diag_pub = self.create_publisher(DiagnosticArray, "diagnostics", 10)
        self._out = JointState(name=list(self.arm.joint_names))
        self._q = np.zeros(7)
        self.create_timer(self.get_parameter("diagnostics_period").value, self._diagnostics)

    # --- parameters -------------------------------------------------------
    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        changes = {p.name: p.value for p in params}
        if "max_wrench_age" in changes:
            self._max_age = changes["max_wrench_age"]
        if not any(name in SPECS for name in changes):
            return SetParametersResult(successful=True)
        if not self._contract:  # declaring: checked once all are declared
            spec_changes = {k: v for k, v in changes.items() if k in SPECS}
            for name, value in spec_changes.items():
                try:
                    check_value(SPECS[name], value)
                except FusionError as exc:
                    return SetParametersResult(successful=False, reason=str(exc))
            return SetParametersResult(successful=True)
        config, reason = check_update(self._contract, changes)
        if config is None:
            return SetParametersResult(successful=False, reason=reason)
        self._contract.update({k: v for k, v in changes.items() if k in SPECS})
        self._pending = config  # taken in at the start of the next cycle
        return SetParametersResult(successful=True)

    def _apply(self, config: FusionConfig, first: bool = False) -> None:
        """Switch to a config between two cycles; Γ̂ and P carry over."""
        model, _, _ = config.build()
        if not first:
            self.filter.configure(model, config.filter, steady_state(model))  # type: ignore
        self.config = config
        self.sensors = config.sensors
        self._padded = np.zeros((len(config.sensors), 7))
        self._wrench_rows = [np.zeros(6) for _ in config.sensors]
        self._sensor_msgs = {s: JointState(name=list(self.arm.joint_names[:self.arm.sensor_dofs[s]]))
                             for s in config.sensors}

    # --- inputs -------------------------------------------------------------
    def _on_wrench(self, sensor: str, msg: WrenchStamped) -> None:
        if msg.header.frame_id != self.arm.frame_names[sensor]:
            self._reject("frame_id", f"ft/{sensor}/wrench has frame_id "
                         f"{msg.header.frame_id!r}, expected {self.arm.frame_names[sensor]!r}")
            return
        f, t = msg.wrench.force, msg.wrench.torque
        values = (f.x, f.y, f.z, t.x, t.y, t.z)
        if not all(math.isfinite(v) for v in values):
            self._reject("not_finite", f"ft/{sensor}/wrench is not finite")
            return
        self._wrench[sensor][:] = values
        self._wrench_time[sensor] = Time.from_msg(msg.header.stamp).nanoseconds

    def _reject(self, key: str, why: str) -> None:
        self.rejected[key] += 1
        now = time.monotonic()
        if now - self._last_log >= 1.0:  # one line a second (rclpy's throttle is costly at 1 kHz)
            self._last_log = now
            self.get_logger().warning(f"not used: {why} ({self.rejected[key]} so far)")

    def _on_joint_state(self, msg: JointState) -> None:
        if self._pending is not None:  # new parameters between two cycles only
            pending, self._pending = self._pending, None
            self._apply(pending)
        q = self._q
        try:
            if list(msg.name) == self.arm.joint_names:
                q[:] = msg.position
            else:
                q[[self._index[n] for n in msg.name]] = msg.position
        except (KeyError, ValueError) as exc:
            self._reject("joint_states", f"joint_states does not name the arm's 7 joints ({exc})")
            return
        if len(msg.name) != 7 or not np.all(np.isfinite(q)):
            self._reject("joint_states", "joint_states needs 7 finite positions")
            return
        stamp = Time.from_msg(msg.header.stamp).nanoseconds
        limit = self._max_age * 1e9
        for i, sensor in enumerate(self.sensors):
            t = self._wrench_time[sensor]
            if t is None or abs(stamp - t) > limit:
                self._reject("stale_wrench", f"no wrench of {sensor} within max_wrench_age")
                return
            self._wrench_rows[i] = self._wrench[sensor]
        padded = self.arm.sensor_torques_padded(q, self.sensors, self._wrench_rows, self._padded)
        gamma = self.filter.update_padded(padded)
        out = self._out
        out.header.stamp = msg.header.stamp
        out.effort = gamma.tolist()
        self._out_pub.publish(out)
        for i, sensor in enumerate(self.sensors):
            m = self._sensor_msgs[sensor]
            m.header.stamp = msg.header.stamp
            m.effort = padded[i, :self.arm.sensor_dofs[sensor]].tolist()
            self._sensor_pubs[sensor].publish(m)
        self.cycles += 1

    def _diagnostics(self) -> None:
        array = DiagnosticArray()
        array.header.stamp = self.get_clock().now().to_msg()
        bad = sum(self.rejected.values())
        status = DiagnosticStatus(name=f"{self.get_name()}: fusion", hardware_id="fusion")
        status.level = DiagnosticStatus.WARN if bad else DiagnosticStatus.OK
        status.message = f"sensors {', '.join(self.sensors)}; {self.config.filter}" + (
            "" if self.config.sensors == SENSOR_NAMES else
            f"; {'compensated' if self.config.compensate else 'uncompensated'}")
        status.values = [KeyValue(key="cycles", value=str(self.cycles))] + [
            KeyValue(key=f"rejected/{k}", value=str(v)) for k, v in self.rejected.items()]
        array.status.append(status)
        self._diag_pub.publish(array)


def main(args: Sequence[str] | None = None) -> None:
    """Entry point of ``ros2 run exo_fusion fusion_node``."""
    run_node(FusionNode, args, fatal=(FusionError,), name="fusion")

if __name__ == "__main__":
    main()
