"""One arm's ROS graph as data: its nodes, what each publishes, subscribes to and serves
(pure: no ROS; the nodes do not read it).

The nodes create their endpoints themselves (``create_publisher`` ...) from
:mod:`.topics`; this is the description of that wiring for people and tools:
the README's node and topic tables are rendered from it
(``tools/parameter_docs.py``), and a test reads the nodes' source and checks
every endpoint, message type and QoS against it (``tests/test_readme.py``).

Names are relative (one arm runs under its namespace); ``<sensor>`` stands for
each of :data:`exo_core.names.SENSORS` (``ft_<sensor>`` is one node per
sensor of the parameter file; ``fusion`` publishes ``fusion/sensor_torques/<sensor>``
for all three).
"""

from __future__ import annotations

from dataclasses import dataclass

from . import topics
from .names import ft_node
from .topics import Qos

#: The placeholder of a per-sensor name.
SENSOR = "<sensor>"

JOINT_STATE = "sensor_msgs/msg/JointState"
WRENCH = "geometry_msgs/msg/WrenchStamped"
DIAGNOSTIC_ARRAY = "diagnostic_msgs/msg/DiagnosticArray"
STRING = "std_msgs/msg/String"
BOOL = "std_msgs/msg/Bool"
TRIGGER = "std_srvs/srv/Trigger"


@dataclass(frozen=True)
class Endpoint:
    """A publisher or a subscription of a node.

    :param topic: relative name (``<sensor>`` for each sensor).
    :param type: the message type, ``package/msg/Name``.
    :param qos: the profile the node creates it with (:mod:`.topics`).
    :param composed: also created in the composed arm (``composed_arm``,
        ``exo bringup``). False for the subscriptions the control cycle
        replaces: there the nodes hand their messages over in the cycle and
        only publish.
    """

    topic: str
    type: str
    qos: Qos
    composed: bool = True


@dataclass(frozen=True)
class Service:
    """A service of a node (``~/`` names are private: ``<node>/<name>``)."""

    name: str
    type: str


@dataclass(frozen=True)
class NodeContract:
    """One node: where it comes from, what it does, its endpoints."""

    package: str
    executable: str
    summary: str
    publishes: tuple[Endpoint, ...] = ()
    subscribes: tuple[Endpoint, ...] = ()
    services: tuple[Service, ...] = ()


def _per_process(topic: str, type_: str, qos: Qos) -> Endpoint:
    return Endpoint(topic, type_, qos, composed=False)


#: One arm's nodes by name, in the order of the control path.
NODES: dict[str, NodeContract] = {
    ft_node(SENSOR): NodeContract(
        "exo_drivers", "ft_sensor_node",
        "One ATI Net F/T box (RDT over UDP): the tared wrench in the URDF sensor frame.",
        publishes=(Endpoint(topics.wrench(SENSOR), WRENCH, topics.SENSOR_DATA),
                   Endpoint(topics.DIAGNOSTICS, DIAGNOSTIC_ARRAY, topics.RELIABLE)),
        services=(Service("~/tare", TRIGGER),)),
    "joint_can": NodeContract(
        "exo_drivers", "joint_can_node",
        "CiA 402 master of the seven joint drives (CANopen, SYNC at 1 kHz): joint states "
        "out, torque commands in; torque off on a drive fault or a lost cycle.",
        publishes=(Endpoint(topics.JOINT_STATES, JOINT_STATE, topics.SENSOR_DATA),
                   Endpoint(topics.DIAGNOSTICS, DIAGNOSTIC_ARRAY, topics.RELIABLE),
                   Endpoint(topics.EMERGENCY_STOP, STRING, topics.RELIABLE)),
        subscribes=(_per_process(topics.JOINT_COMMANDS, JOINT_STATE, topics.COMMAND),),
        services=(Service("~/reset", TRIGGER),)),
    "fusion": NodeContract(
        "exo_fusion", "fusion_node",
        "Kalman fusion of the sensors' joint torques into Γ̂ (eqs. 1-14, compensated "
        "reduced sets by eq. 24); sensor health, set switches, the safe state.",
        publishes=(Endpoint(topics.FUSED_TORQUES, JOINT_STATE, topics.RELIABLE),
                   Endpoint(topics.sensor_torques(SENSOR), JOINT_STATE, topics.RELIABLE),
                   Endpoint(topics.DIAGNOSTICS, DIAGNOSTIC_ARRAY, topics.RELIABLE),
                   Endpoint(topics.FUSION_EVENTS, STRING, topics.EVENTS),
                   Endpoint(topics.SAFETY_STOP, BOOL, topics.SAFETY)),
        subscribes=(_per_process(topics.wrench(SENSOR), WRENCH, topics.SENSOR_DATA),
                    _per_process(topics.JOINT_STATES, JOINT_STATE, topics.SENSOR_DATA),
                    Endpoint(topics.EMERGENCY_STOP, STRING, topics.RELIABLE)),
        services=(Service("~/reset", TRIGGER), Service("~/emergency_stop", TRIGGER))),
    "admittance": NodeContract(
        "exo_admittance", "admittance_node",
        "The joint-space admittance model (eqs. 15-16): Γ̂ to a position and velocity "
        "reference within the joint limits.",
        publishes=(Endpoint(topics.REFERENCE, JOINT_STATE, topics.COMMAND),
                   _per_process(topics.DIAGNOSTICS, DIAGNOSTIC_ARRAY, topics.RELIABLE)),
        subscribes=(_per_process(topics.FUSED_TORQUES, JOINT_STATE, topics.COMMAND),
                    _per_process(topics.JOINT_STATES, JOINT_STATE, topics.SENSOR_DATA),
                    _per_process(topics.SAFETY_STOP, BOOL, topics.SAFETY))),
    "pd_bridge": NodeContract(
        "exo_admittance", "pd_bridge_node",
        "Saturated PD law plus the arm's gravity: the reference to joint torque commands; "
        "holds the posture on a stale reference or a stop.",
        publishes=(Endpoint(topics.JOINT_COMMANDS, JOINT_STATE, topics.COMMAND),
                   _per_process(topics.DIAGNOSTICS, DIAGNOSTIC_ARRAY, topics.RELIABLE)),
        subscribes=(_per_process(topics.REFERENCE, JOINT_STATE, topics.COMMAND),
                    _per_process(topics.JOINT_STATES, JOINT_STATE, topics.SENSOR_DATA),
                    _per_process(topics.SAFETY_STOP, BOOL, topics.SAFETY))),
}

#: Every topic of :data:`NODES`, along the control path, then the safety and
#: diagnostics topics (the order of the README's table).
TOPICS: tuple[str, ...] = (
    topics.wrench(SENSOR), topics.JOINT_STATES, topics.FUSED_TORQUES,
    topics.sensor_torques(SENSOR), topics.REFERENCE, topics.JOINT_COMMANDS,
    topics.FUSION_EVENTS, topics.SAFETY_STOP, topics.EMERGENCY_STOP, topics.DIAGNOSTICS)

#: The composed arm: every node of :data:`NODES` in one process, the control path
#: run once per SYNC (``exo bringup`` starts the same).
COMPOSED = ("exo_bringup", "composed_arm")
COMPOSED_SUMMARY = ("The nodes above in one process (the file's F/T nodes): one control "
                    "cycle per SYNC over the nodes' own stages, same names, parameters, "
                    "topics and services.")
