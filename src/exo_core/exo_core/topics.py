"""The stack's topics and their QoS (pure: no ROS; :func:`exo_core.ros.qos` makes the profiles).

Names are relative: one arm's graph runs under its namespace (``/right``,
``/left``). Message types and units:

* :data:`JOINT_STATES` (sensor_msgs/JointState: position [rad], velocity
  [rad/s], effort [N·m] measured), :func:`wrench` (geometry_msgs/WrenchStamped:
  force [N], torque [N·m] in the sensor frame): the 1 kHz streams,
  :data:`SENSOR_DATA`;
* :data:`JOINT_COMMANDS` (JointState, effort = torque command [N·m]) and
  :data:`REFERENCE` (JointState, position [rad] and velocity [rad/s] of the
  admittance reference): :data:`COMMAND`, only the newest counts;
* :data:`FUSED_TORQUES` (JointState, effort = Γ̂ [N·m]), :func:`sensor_torques`
  (effort = Γ_s [N·m]) and :data:`DIAGNOSTICS`: :data:`RELIABLE`;
* :data:`FUSION_EVENTS` (std_msgs/String): :data:`EVENTS`;
* :data:`SAFETY_STOP` (std_msgs/Bool, true = the safe state): latched, :data:`SAFETY`;
* :data:`EMERGENCY_STOP` (std_msgs/String, the reason; any node or person): :data:`RELIABLE`.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Qos:
    """A QoS profile as data: keep-last ``depth``, reliable or best effort, volatile
    or transient local (latched). :func:`exo_core.ros.qos` gives rclpy's profile."""

    depth: int
    reliable: bool = True
    transient_local: bool = False


#: rclpy's ``qos_profile_sensor_data``: best effort, keep last 5. Nodes that publish a
#: stream allow parameter overrides of it (a recording makes it reliable).
SENSOR_DATA = Qos(depth=5, reliable=False)
#: Reliable, depth 1: a backlog of old commands is never replayed.
COMMAND = Qos(depth=1)
#: Reliable, keep last 10 (rclpy's default for a depth): outputs for people, bags, nodes.
RELIABLE = Qos(depth=10)
#: Reliable, keep last 100: sensor-set switches and safe states, none lost.
EVENTS = Qos(depth=100)
#: The safe state, latched (transient local): a node that (re)starts late still gets it.
SAFETY = Qos(depth=1, transient_local=True)
#: ROS's clock QoS (rclcpp's ClockQoS): best effort, keep last 1.
CLOCK_QOS = Qos(depth=1, reliable=False)

JOINT_STATES = "joint_states"
JOINT_COMMANDS = "joint_commands"
REFERENCE = "admittance/reference"
FUSED_TORQUES = "fusion/joint_torques"
FUSION_EVENTS = "fusion/events"
SAFETY_STOP = "safety/stop"
EMERGENCY_STOP = "safety/emergency_stop"
DIAGNOSTICS = "diagnostics"
#: The key-value of a node's :data:`DIAGNOSTICS` status that names its configured inputs
#: never heard from (comma-separated topics, or a device; empty once all were heard).
NEVER_HEARD_KEY = "inputs/never_heard"
#: Absolute: one clock (and one log) for every namespace.
CLOCK = "/clock"
ROSOUT = "/rosout"

#: Logged (on :data:`ROSOUT`) by the composed arm's ``joint_can`` once the control path
#: runs on the CAN cycle: what a supervisor (the simulation's lock-step) waits for.
COMPOSED_READY = "composed: the control path runs on the CAN cycle"


def wrench(sensor: str) -> str:
    """``ft/<sensor>/wrench``: the tared wrench of one F/T sensor."""
    return f"ft/{sensor}/wrench"


def sensor_torques(sensor: str) -> str:
    """``fusion/sensor_torques/<sensor>``: the joint torques Γ_s one sensor measures."""
    return f"fusion/sensor_torques/{sensor}"
