"""``fusion_node``: joint states and F/T wrenches in, fused joint torques out.

Subscribes ``joint_states`` (sensor_msgs/JointState) and ``ft/<sensor>/wrench``
(geometry_msgs/WrenchStamped) of every F/T sensor of the arm (its description:
:mod:`exo_fusion.params`); on each joint state it takes the newest valid wrench
of each active F/T sensor, maps them to joint torques (eqs. 1-2), reads the
joint torque sensors from the joint state's effort and velocity (a momentum
observer, :mod:`exo_fusion.observer`) and fuses them all (eqs. 8-14). Publishes ``fusion/joint_torques``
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
(on EXO-UL8: no wrist sensor, or neither upper nor lower) the node publishes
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
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import WrenchStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.time import Time
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, String
from std_srvs.srv import Trigger

from exo_core import topics
from exo_core.executor import run_node
from exo_core.names import joint_vector
from exo_core.params import Table, check_values
from exo_core.ros import declare_table, parameter_result, qos

from .health import HEALTH_PARAMETERS, FaultTolerantFusion, HealthLimits
from .inputs import InputWatch
from .kinematics import ArmKinematics
from .params import (DESCRIPTION_PARAMETERS, NODE_PARAMETERS, PARAMETERS, FusionConfig,
                     describe_arm, parameters, validate)
from .ros_arm import contract_table, declare_arm
from .sensors import FusionError
from .stage import FusionStage

#: Every parameter of the node on EXO-UL8: the contract, then its own (another arm's
#: contract is sized from its description: :func:`~exo_fusion.params.parameters`).
TABLE: Table = {**PARAMETERS, **NODE_PARAMETERS}


def check_update(current: dict[str, Any], changes: dict[str, Any], arm: Any = None
                 ) -> tuple[FusionConfig | None, str]:
    """Validate a parameter change against the current values (pure).

    :param arm: the arm's description (default: EXO-UL8's, or what ``current`` names).
    :returns: (the new config, "") or (None, the reason it is refused).
    """
    try:
        # The arm's own table: another arm's sensors (noise.<its sensors>) and
        # parameters (observer_gain) are not EXO-UL8's.
        arm = describe_arm({**current, **changes}) if arm is None else arm
        known = parameters(arm)
        merged = {**current, **{k: v for k, v in changes.items()
                                if k in current or k in known}}
        config = validate(merged, arm)
        config.build()  # an infeasible compensation is refused here, not mid-cycle
    except FusionError as exc:
        return None, str(exc)
    return config, ""


def _index_of(joints: Sequence[int]) -> slice | list[int]:
    """A slice for contiguous joints (EXO-UL8's: a cheaper index at 1 kHz), else the list."""
    if list(joints) == list(range(joints[0], joints[-1] + 1)):
        return slice(joints[0], joints[-1] + 1)
    return list(joints)


class FusionNode(Node):
    """The fusion stage of one arm (relative topics: run one per namespace)."""

    def __init__(self, composed: bool = False, **kwargs: Any) -> None:
        """:param composed: run by a composed bringup (:mod:`exo_bringup.composed`), which
            calls :meth:`take_wrench` and :meth:`run_cycle` from the control cycle: no
            subscriptions to the control path's topics (its outputs are still published)."""
        super().__init__("fusion", **kwargs)
        self._contract: dict[str, Any] = {}
        self.table: Table = dict(TABLE)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        # The arm first: its joints and sensors size the rest of the table.
        self.arm: ArmKinematics = declare_arm(self)
        layout = self.arm.layout
        self.table = {**DESCRIPTION_PARAMETERS, **contract_table(self.arm), **NODE_PARAMETERS}
        values = declare_table(self, {k: v for k, v in self.table.items()
                                      if k not in DESCRIPTION_PARAMETERS})
        self._contract = {name: values[name] for name in contract_table(self.arm)}
        config, reason = check_update({}, self._contract, layout)
        if config is None:
            raise FusionError(f"refused parameters: {reason}")
        #: The arm's F/T sensors (a topic each); its joint torque sensors come in
        #: joint_states' effort.
        self.wrench_sensors = layout.of_kind("wrench")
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
        self._started_at = time.monotonic()
        #: The subscriptions of the control path, by topic (none when composed).
        self.input_subscriptions: dict[str, Any] = {}
        #: Each sensor's wrench topic (built once: the callbacks run at 1 kHz).
        self._wrench_topic = {s: topics.wrench(s) for s in self.wrench_sensors}
        #: Each sensor's subscription handle, for the drain before a cycle.
        self._wrench_handles: dict[str, Any] = {}
        #: Messages per input topic; the configured sensors' and joint_states count.
        self.inputs = InputWatch()
        self._configure_inputs(config.sensors)
        if not composed:
            for sensor in self.wrench_sensors:
                self.input_subscriptions[topics.wrench(sensor)] = self.create_subscription(
                    WrenchStamped, topics.wrench(sensor),
                    lambda msg, s=sensor: self._on_wrench(s, msg), qos(topics.SENSOR_DATA))
                self._wrench_handles[sensor] = self.input_subscriptions[
                    self._wrench_topic[sensor]].handle
            self.input_subscriptions[topics.JOINT_STATES] = self.create_subscription(
                JointState, topics.JOINT_STATES, self._on_joint_state, qos(topics.SENSOR_DATA))
        self._out_pub = self.create_publisher(JointState, topics.FUSED_TORQUES,
                                              qos(topics.RELIABLE))
        self._sensor_pubs = {s: self.create_publisher(JointState, topics.sensor_torques(s),
                                                      qos(topics.RELIABLE))
                             for s in layout.sensor_names}
        self._diag_pub = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS,
                                               qos(topics.RELIABLE))
        # Sensor-set switches and safe states, for people and bags (reliable, kept).
        self._event_pub = self.create_publisher(String, topics.FUSION_EVENTS, qos(topics.EVENTS))
        # The safe state, latched: late joiners (the PD bridge restarting) see it too.
        self._safety_pub = self.create_publisher(Bool, topics.SAFETY_STOP, qos(topics.SAFETY))
        # Nothing is published at start: a stop latched before a restart of this node
        # stays in force at the admittance and PD nodes until an operator's ~/reset.
        self.create_service(Trigger, "~/reset", self._on_reset)
        # Any node or person: a reason on safety/emergency_stop, or this service.
        self.create_subscription(String, topics.EMERGENCY_STOP,
                                 lambda msg: self._emergency_stop(msg.data or "no reason given"),
                                 qos(topics.RELIABLE))
        self.create_service(Trigger, "~/emergency_stop", self._on_emergency_stop)
        self._out = JointState(name=list(self.arm.joint_names))
        #: Each sensor's Γ_s message: the joints it observes (eq. 2's non-zero rows).
        self._observed = {s: _index_of(layout.observes[s]) for s in layout.sensor_names}
        self._sensor_msgs = {s: JointState(name=[layout.joints[j] for j in layout.observes[s]])
                             for s in layout.sensor_names}
        n = layout.n_joints
        self._q = np.zeros(n)
        self._effort = np.zeros(n)
        self._dq = np.zeros(n)
        self._sample = np.zeros(6)
        self._scratch = np.zeros(n)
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
        reason = check_values(self.table, changes)  # each value on its own (declaring too)
        if reason is not None:
            return parameter_result(reason)
        health = {k: v for k, v in changes.items() if k in HEALTH_PARAMETERS}
        limits = None
        if health and hasattr(self, "stage"):
            base = self.stage.pending_limits or self.fusion.limits  # a change not yet in
            current = {name: getattr(base, field) for name, field in HEALTH_PARAMETERS.items()}
            values = {HEALTH_PARAMETERS[k]: v for k, v in {**current, **health}.items()}
            try:
                limits = HealthLimits(**values)
            except FusionError as exc:
                return parameter_result(str(exc))
        if not any(name in self._contract for name in changes):
            if limits is not None:
                self.stage.request(limits=limits)
            return parameter_result(None)
        if not self._contract:  # declaring: the set is checked once all are declared
            return parameter_result(None)
        config, reason = check_update(self._contract, changes, self.arm.layout)
        if config is None:
            return parameter_result(reason)
        self._contract.update({k: v for k, v in changes.items() if k in self._contract})
        self._configure_inputs(config.sensors)  # diagnostics: the new set's topics count
        # Taken in at the start of the next cycle (health limits only with the rest of
        # the accepted change).
        self.stage.request(config, limits)
        return parameter_result(None)

    # --- inputs -------------------------------------------------------------
    def _configure_inputs(self, sensors: Sequence[str]) -> None:
        self.inputs.configure([topics.JOINT_STATES, *(self._wrench_topic[s] for s in sensors
                                                      if s in self._wrench_topic)])

    def _on_wrench(self, sensor: str, msg: WrenchStamped) -> None:
        if self.inputs.heard(self._wrench_topic[sensor], time.monotonic()):
            self._diagnostics()  # every input heard: say so now, not a period later
        if msg.header.frame_id != self.arm.frame_names[sensor]:
            self._reject("frame_id", f"{self._wrench_topic[sensor]} has frame_id "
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
            self._reject("not_finite", f"{self._wrench_topic[sensor]} is not finite")
        self.stage.sample(sensor, stamp, wrench)

    @property
    def rejected(self) -> dict[str, int]:
        """Inputs not used, per cause; a sensor dropped for want of a fresh sample counts
        as a stale wrench."""
        counts = dict(self._rejected)
        counts["stale_wrench"] += self.fusion.timeouts
        return counts

    def _reject(self, key: str, why: str | Callable[[], str]) -> None:
        """Count an input not used; log why, one line a second (``why`` may be a callable,
        called only then: the text is built once a second, not at 1 kHz)."""
        self._rejected[key] += 1
        now = time.monotonic()
        if now - self._last_log >= 1.0:  # one line a second (rclpy's throttle is costly at 1 kHz)
            self._last_log = now
            text = why() if callable(why) else why
            self.get_logger().warning(f"not used: {text} ({self._rejected[key]} so far)")

    def _on_joint_state(self, msg: JointState) -> None:
        if self.inputs.heard(topics.JOINT_STATES, time.monotonic()):
            self._diagnostics()
        q = self._q
        if not joint_vector(msg.name, msg.position, self.arm.joint_names, self._index, q,
                            self._scratch):
            self._reject("joint_states", f"joint_states needs the arm's {q.size} joints, each "
                         "once, with finite positions")
            return
        self._drain_wrenches()
        stamp = Time.from_msg(msg.header.stamp).nanoseconds
        effort = dq = None
        if self.stage.torque_sensors:  # the joint torque sensors' readings [N·m]
            effort, dq = self._effort, self._dq
            if not (joint_vector(msg.name, msg.effort, self.arm.joint_names, self._index,
                                 effort, self._scratch)
                    and joint_vector(msg.name, msg.velocity, self.arm.joint_names,
                                     self._index, dq, self._scratch)):
                effort = None  # no sample: those sensors go stale, the watch says so
                self._reject("joint_states", "joint_states has no finite effort and velocity "
                             "per joint (the joint torque sensors' readings, the observer's θ̇)")
        self.stage.cycle(stamp, q, effort, dq)
        self.publish_cycle(msg.header.stamp)

    def _drain_wrenches(self) -> None:
        """Take the wrenches received but not yet dispatched, before the cycle.

        The executor dispatches in arrival order, one event at a time, and each
        subscription keeps only its newest few messages (sensor-data QoS). After this
        process stalled, the first event served is a joint state, whose take gives the
        newest one, while the newest wrenches wait in their queues behind it: the
        cycle would find every sensor's last wrench as old as the stall and drop it
        (on a loaded machine, two at once: the safe state). As the composed cycle
        drains the sockets before the fusion, this takes them first.
        """
        handles = self._wrench_handles
        for sensor in self.config.sensors:
            if sensor not in handles:  # a joint torque sensor: in joint_states
                continue
            while (taken := handles[sensor].take_message(WrenchStamped, False)) is not None:
                self._on_wrench(sensor, taken[0])

    def publish_cycle(self, stamp: Any) -> None:
        """Publish what the stage's last cycle gave (Γ̂, Γ_s, events, safety/stop), stamped
        ``stamp`` (builtin_interfaces/Time of the joint state)."""
        stage = self.stage
        self._publish_events()
        if stage.gamma is None:
            if stage.state == "wait":
                self._reject("stale_wrench", lambda: "start-up hold, waiting for " + "; ".join(
                    f"{s} ({why})" for s, why in self.fusion.waiting_for(stage.stamp).items()))
            return
        out = self._out
        out.header.stamp = stamp
        out.effort = stage.gamma.tolist()
        self._out_pub.publish(out)
        for sensor, row in stage.active_rows:
            m = self._sensor_msgs[sensor]
            m.header.stamp = stamp
            m.effort = stage.sensor_torques[row, self._observed[sensor]].tolist()
            self._sensor_pubs[sensor].publish(m)
        self.cycles += 1

    def publish_estimate(self, msg: JointState) -> None:
        """Γ̂ alone in ``msg``, filled and stamped by the caller (the composed cycle's, in
        place), with the events and safety/stop: :meth:`publish_cycle` without Γ_s, on
        the cycles that do not publish the observation topics."""
        self._publish_events()
        self._out_pub.publish(msg)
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
        """``~/reset``: leave the safe state, if the healthy sensors allow it (an operator's
        call). Refused, with the cause, while one is still there: a configured sensor
        silent or faulty, or (not in the safe state) the start-up hold still waiting."""
        if not self.fusion.safe:  # (e.g. after a restart of this node): lift any stop
            causes = [f"{s}: {why}" for s, why in
                      self.fusion.waiting_for(self.stage.stamp).items()]
            if self.input_subscriptions and not self.inputs.all_heard:
                causes.insert(0, self.inputs.describe())
            if causes:
                response.success = False
                response.message = "start-up hold, stop not lifted: " + "; ".join(causes)
                return response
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
            "" if self.sensors == self.arm.layout.sensor_names else
            f"; {'compensated' if self.config.compensate else 'uncompensated'}")
        waiting = self.fusion.waiting_for(self.stage.stamp)
        if self.input_subscriptions and not self.inputs.all_heard:
            status.level = DiagnosticStatus.WARN
            status.message = f"start-up hold: {self.inputs.describe()}"
        elif waiting and not self.fusion.safe:
            status.level = DiagnosticStatus.WARN
            status.message = "start-up hold, waiting for " + "; ".join(
                f"{s} ({why})" for s, why in waiting.items())
        if self.fusion.safe:
            status.level = DiagnosticStatus.ERROR
            status.message = f"SAFE STATE: {self.fusion.safe}"
        publishers = {topic: sub.get_publisher_count()
                      for topic, sub in self.input_subscriptions.items()}
        status.values = [KeyValue(key="cycles", value=str(self.cycles)),
                         KeyValue(key="switches", value=str(len(self.fusion.events)))] + [
            KeyValue(key=f"rejected/{k}", value=str(v)) for k, v in self.rejected.items()] + [
            KeyValue(key=k, value=v) for k, v in self.inputs.key_values(
                publishers if self.input_subscriptions else None, self._started_at)]
        array.status.append(status)
        self._diag_pub.publish(array)


def main(args: Sequence[str] | None = None) -> None:
    """Entry point of ``ros2 run exo_fusion fusion_node``."""
    run_node(FusionNode, args, fatal=(FusionError,), name="fusion")

if __name__ == "__main__":
    main()
