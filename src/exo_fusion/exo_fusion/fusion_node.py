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

Fault tolerance (:class:`~exo_fusion.health.FaultTolerantFusion`): a sensor
with no sample for ``sensor_timeout``, a NaN or saturated sample, or a frozen
value leaves the set at the start of the next cycle and the filter runs the
remaining set's compensated R̃ (eq. 24, precomputed), with no jump in Γ̂; it
comes back after ``recovery_time`` of good samples. Each switch goes to
``fusion/events`` (std_msgs/String) and the log. When the rest is infeasible
(no wrist sensor, or neither upper nor lower) the node publishes
``safety/stop`` = true (latched, transient local) and no more torques until
``~/reset`` (std_srvs/Trigger) finds a feasible set again. The same safe
state follows an emergency stop (``safety/emergency_stop``, std_msgs/String
with the reason, from any node or person, or ``~/emergency_stop``), a
failure of the filter, and an actuation stress (eq. 28) above
``stress_limit`` for longer than ``stress_time`` (Γ̂ is clamped at the limit
meanwhile).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import WrenchStamped
from std_msgs.msg import Bool, String
from std_srvs.srv import Trigger
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import (DurabilityPolicy, QoSProfile, ReliabilityPolicy,
                       qos_profile_sensor_data)
from rclpy.time import Time
from sensor_msgs.msg import JointState

from exo_drivers.executor import run_node

from .health import HEALTH_PARAMETERS, FaultTolerantFusion, HealthLimits
from .kinematics import ArmKinematics, joint_vector
from .params import PARAMETERS, SPECS, FusionConfig, ParameterSpec, check_value, validate
from .sensors import SENSOR_NAMES, FusionError
from .stage import FusionStage

#: Node parameters besides the contract: name -> (default, description, read_only, range).
NODE_PARAMETERS: dict[str, tuple[Any, str, bool, tuple[float, float] | None]] = {
    "sensor_timeout": (HealthLimits.timeout, "A sensor whose newest sample is older than this [s] at a joint "
                       "state is faulty: it leaves the set (compensated R̃ for the rest).",
                       False, (1e-4, 10.0)),
    "recovery_time": (HealthLimits.recovery_time, "A faulty sensor comes back after this long [s] of good samples.",
                      False, (0.0, 600.0)),
    "fault_compensation": (True, "A degraded set runs the compensated R̃ of eq. 24 (false: "
                           "the lost rows are only dropped, for comparison).", True, None),
    "stress_limit": (HealthLimits.stress_limit, "Actuation stress (eq. 28) [% of Table I] at "
                     "which the fused torque is clamped and reported.", False, (1.0, 1000.0)),
    "stress_time": (HealthLimits.stress_time, "Clamped for longer than this [s] in a row: "
                    "the safe state.", False, (0.0, 60.0)),
    "freeze_samples": (HealthLimits.freeze_samples, "This many identical samples in a row: the sensor is frozen "
                       "(faulty); 0 turns the check off.", False, None),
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

    def __init__(self, composed: bool = False, **kwargs: Any) -> None:
        """:param composed: run by a composed bringup (:mod:`exo_bringup.composed`), which
            calls :meth:`take_wrench` and :meth:`run_cycle` from the control cycle: no
            subscriptions to the control path's topics (its outputs are still published)."""
        super().__init__("fusion", **kwargs)
        self._contract: dict[str, Any] = {}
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
        urdf = self.get_parameter("urdf").value or None
        self.arm = ArmKinematics(urdf, side=self.get_parameter("side").value)
        self.stage = FusionStage(config, self._limits(),
                                 self.get_parameter("fault_compensation").value, self.arm)
        self._seen_events = 0
        self._events_lock = threading.Lock()
        self._stop_published = False  # what safety/stop last said
        self._index = {name: j for j, name in enumerate(self.arm.joint_names)}
        self._rejected: dict[str, int] = {"joint_states": 0, "frame_id": 0, "not_finite": 0,
                                         "stale_wrench": 0}
        self.cycles = 0
        self._last_log = -1.0
        if not composed:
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
        # Sensor-set switches and safe states, for people and bags (reliable, kept).
        self._event_pub = self.create_publisher(String, "fusion/events", QoSProfile(
            depth=100, reliability=ReliabilityPolicy.RELIABLE))
        # The safe state, latched: late joiners (the PD bridge restarting) see it too.
        self._safety_pub = self.create_publisher(Bool, "safety/stop", QoSProfile(
            depth=1, reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL))
        # Nothing is published at start: a stop latched before a restart of this node
        # stays in force at the admittance and PD nodes until an operator's ~/reset.
        self.create_service(Trigger, "~/reset", self._on_reset)
        # Any node or person: a reason on safety/emergency_stop, or this service.
        self.create_subscription(String, "safety/emergency_stop",
                                 lambda msg: self._emergency_stop(msg.data or "no reason given"),
                                 QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
        self.create_service(Trigger, "~/emergency_stop", self._on_emergency_stop)
        self._out = JointState(name=list(self.arm.joint_names))
        self._sensor_msgs = {s: JointState(name=list(self.arm.joint_names[:self.arm.sensor_dofs[s]]))
                             for s in SENSOR_NAMES}
        self._q = np.zeros(7)
        self._sample = np.zeros(6)
        self._scratch = np.zeros(7)
        self.create_timer(self.get_parameter("diagnostics_period").value, self._diagnostics)

    @property
    def fusion(self) -> FaultTolerantFusion:
        """The health watch and filter of the stage."""
        return self.stage.fusion

    @property
    def config(self) -> FusionConfig:
        return self.fusion.config

    @property
    def sensors(self) -> tuple[str, ...]:
        """The sensors in use now (the configured ones minus the faulty)."""
        return self.fusion.active

    @property
    def filter(self) -> Any:
        return self.fusion.filter

    def _limits(self) -> HealthLimits:
        return HealthLimits(**{field: self.get_parameter(name).value
                               for name, field in HEALTH_PARAMETERS.items()})

    # --- parameters -------------------------------------------------------
    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        changes = {p.name: p.value for p in params}
        health = {k: v for k, v in changes.items() if k in HEALTH_PARAMETERS}
        if "freeze_samples" in health and (isinstance(health["freeze_samples"], bool) or
                                           not isinstance(health["freeze_samples"], int) or
                                           health["freeze_samples"] < 0):
            return SetParametersResult(successful=False,
                                       reason="freeze_samples must be an integer >= 0")
        limits = None
        if health and hasattr(self, "stage"):
            base = self.stage.pending_limits or self.fusion.limits  # a change not yet in
            current = {name: getattr(base, field) for name, field in HEALTH_PARAMETERS.items()}
            values = {HEALTH_PARAMETERS[k]: v for k, v in {**current, **health}.items()}
            try:
                limits = HealthLimits(**values)
            except FusionError as exc:
                return SetParametersResult(successful=False, reason=str(exc))
        if not any(name in SPECS for name in changes):
            if limits is not None:
                self.stage.request(limits=limits)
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
        # Taken in at the start of the next cycle (health limits only with the rest of
        # the accepted change).
        self.stage.request(config, limits)
        return SetParametersResult(successful=True)

    # --- inputs -------------------------------------------------------------
    def _on_wrench(self, sensor: str, msg: WrenchStamped) -> None:
        if msg.header.frame_id != self.arm.frame_names[sensor]:
            self._reject("frame_id", f"ft/{sensor}/wrench has frame_id "
                         f"{msg.header.frame_id!r}, expected {self.arm.frame_names[sensor]!r}")
            return
        f, t = msg.wrench.force, msg.wrench.torque
        values = self._sample  # the fusion copies what it keeps
        values[:] = (f.x, f.y, f.z, t.x, t.y, t.z)
        self.take_wrench(sensor, Time.from_msg(msg.header.stamp).nanoseconds, values)

    def take_wrench(self, sensor: str, stamp: int, wrench: np.ndarray) -> None:
        """A wrench [N, N·m] of ``sensor`` stamped ``stamp`` [ns] (from its topic, or from
        the composed cycle). The health watch sees every sample (a NaN makes the sensor
        faulty)."""
        if not np.all(np.isfinite(wrench)):
            self._reject("not_finite", f"ft/{sensor}/wrench is not finite")
        self.stage.sample(sensor, stamp, wrench)

    @property
    def rejected(self) -> dict[str, int]:
        """Inputs not used, per cause; a sensor dropped for want of a fresh sample counts
        as a stale wrench."""
        counts = dict(self._rejected)
        counts["stale_wrench"] += self.fusion.timeouts
        return counts

    def _reject(self, key: str, why: str) -> None:
        self._rejected[key] += 1
        now = time.monotonic()
        if now - self._last_log >= 1.0:  # one line a second (rclpy's throttle is costly at 1 kHz)
            self._last_log = now
            self.get_logger().warning(f"not used: {why} ({self._rejected[key]} so far)")

    def _on_joint_state(self, msg: JointState) -> None:
        q = self._q
        if not joint_vector(msg.name, msg.position, self.arm.joint_names, self._index, q,
                            self._scratch):
            self._reject("joint_states", "joint_states needs the arm's 7 joints, each once, "
                         "with finite positions")
            return
        stamp = Time.from_msg(msg.header.stamp).nanoseconds
        self.stage.cycle(stamp, q)
        self.publish_cycle(msg.header.stamp)

    def publish_cycle(self, stamp: Any) -> None:
        """Publish what the stage's last cycle gave (Γ̂, Γ_s, events, safety/stop), stamped
        ``stamp`` (builtin_interfaces/Time of the joint state)."""
        stage = self.stage
        self._publish_events()
        if stage.gamma is None:
            if stage.state == "wait":
                missing = [s for s in self.config.sensors
                           if self.fusion.monitors[s].last_sample is None]
                self._reject("stale_wrench", f"no good wrench yet from {', '.join(missing)}")
            return
        out = self._out
        out.header.stamp = stamp
        out.effort = stage.gamma.tolist()
        self._out_pub.publish(out)
        for sensor, row in stage.active_rows:
            m = self._sensor_msgs[sensor]
            m.header.stamp = stamp
            m.effort = stage.sensor_torques[row, :self.arm.sensor_dofs[sensor]].tolist()
            self._sensor_pubs[sensor].publish(m)
        self.cycles += 1

    def _publish_events(self) -> None:
        with self._events_lock:  # the cycle's thread and the executor's (services)
            self._publish_events_locked()

    def _publish_events_locked(self) -> None:
        events = self.fusion.events
        while self._seen_events < len(events):
            stamp, text = events[self._seen_events]
            self._seen_events += 1
            self._event_pub.publish(String(data=f"{stamp * 1e-9:.3f} s: {text}"))
            self.get_logger().warning(text)
        stop = bool(self.fusion.safe)
        if stop != self._stop_published:  # the safe state changed: tell the others
            self._safety_pub.publish(Bool(data=stop))  # true: admittance stops, PD holds
            self._stop_published = stop

    def _emergency_stop(self, reason: str) -> None:
        self.fusion.stop(f"emergency stop: {reason}")
        self._publish_events()

    def _on_emergency_stop(self, request: Trigger.Request,
                           response: Trigger.Response) -> Trigger.Response:
        self._emergency_stop("~/emergency_stop called")
        response.success, response.message = True, f"safe state: {self.fusion.safe}"
        return response

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        """``~/reset``: leave the safe state, if the healthy sensors allow it (an operator's call)."""
        if not self.fusion.safe:  # (e.g. after a restart of this node): lift any stop
            self._safety_pub.publish(Bool(data=False))
            response.success, response.message = True, "not in the safe state; stop lifted"
            return response
        why = self.fusion.reset(self.stage.stamp)
        self._publish_events()
        response.success = not why
        response.message = why or f"running with sensors {', '.join(self.fusion.active)}"
        return response

    def _diagnostics(self) -> None:
        array = DiagnosticArray()
        array.header.stamp = self.get_clock().now().to_msg()
        bad = sum(self.rejected.values())
        status = DiagnosticStatus(name=f"{self.get_name()}: fusion", hardware_id="fusion")
        status.level = DiagnosticStatus.WARN if bad else DiagnosticStatus.OK
        status.message = f"sensors {', '.join(self.sensors)}; {self.config.filter}" + (
            "" if self.sensors == SENSOR_NAMES else
            f"; {'compensated' if self.config.compensate else 'uncompensated'}")
        if self.fusion.safe:
            status.level = DiagnosticStatus.ERROR
            status.message = f"SAFE STATE: {self.fusion.safe}"
        status.values = [KeyValue(key="cycles", value=str(self.cycles)),
                         KeyValue(key="switches", value=str(len(self.fusion.events)))] + [
            KeyValue(key=f"rejected/{k}", value=str(v)) for k, v in self.rejected.items()]
        array.status.append(status)
        self._diag_pub.publish(array)


def main(args: Sequence[str] | None = None) -> None:
    """Entry point of ``ros2 run exo_fusion fusion_node``."""
    run_node(FusionNode, args, fatal=(FusionError,), name="fusion")

if __name__ == "__main__":
    main()
