"""admittance_node and pd_bridge_node over real DDS."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np
import pinocchio as pin
import pytest
import rclpy
from conftest import spin_until
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import JointState

from exo_admittance.admittance import FirstOrderAdmittance
from exo_admittance.nodes import AdmittanceNode, PdBridgeNode
from exo_fusion.params import PARAMETERS as CONTRACT

RELIABLE = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
START = np.array([0.2, 0.1, 0.3, 0.5, 0.0, -0.1, 0.0])


class Harness:
    def __init__(self, node_type: type[Node], **overrides: Any) -> None:
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = node_type(context=self.context, parameter_overrides=[
            Parameter(k, value=v) for k, v in overrides.items()])
        self.peer = Node("peer", context=self.context)
        self.names = list(self.node.arm.joint_names)
        self.received: list[JointState] = []
        out = "admittance/reference" if node_type is AdmittanceNode else "joint_commands"
        self.peer.create_subscription(JointState, out, self.received.append, RELIABLE)
        self.js = self.peer.create_publisher(JointState, "joint_states", qos_profile_sensor_data)
        self.torques = self.peer.create_publisher(JointState, "fusion/joint_torques", RELIABLE)
        self.refs = self.peer.create_publisher(JointState, "admittance/reference", RELIABLE)
        self.executor = EventsExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.executor.add_node(self.peer)

    def wait(self, condition: Callable[[], Any], timeout: float = 10.0) -> bool:
        return spin_until(self.executor, condition, timeout)

    def send(self, publisher: Any, **fields: Any) -> None:
        msg = JointState(name=self.names, **{k: [float(x) for x in v] for k, v in fields.items()})
        msg.header.stamp = self.peer.get_clock().now().to_msg()
        publisher.publish(msg)

    def close(self) -> None:
        self.node.destroy_node()
        self.peer.destroy_node()
        rclpy.try_shutdown(context=self.context)


@pytest.fixture
def adm():
    h = Harness(AdmittanceNode)
    yield h
    h.close()


@pytest.fixture
def pd():
    # Messages here are hand-sent over DDS on a shared machine: a timeout of 0.5 s (the
    # default, 5 ms, is for a 1 kHz loop) keeps "fresh" independent of machine load.
    h = Harness(PdBridgeNode, input_timeout=0.5)
    yield h
    h.close()


def test_admittance_follows_eq_16_from_the_measured_posture(adm):
    assert adm.wait(lambda: (adm.send(adm.js, position=START, velocity=[0] * 7),
                             adm.node._started)[1])
    gain = np.array(CONTRACT["gain"].default)
    # Near the torque that holds START (θ = aΓ + θ_0), so no velocity limit is reached.
    rest = np.array(CONTRACT["rest_posture"].default)
    torque = (START - rest) / gain + np.array([0.02, -0.01, 0.01, 0.02, 0.005, 0.002, -0.002])
    reference = FirstOrderAdmittance(CONTRACT["time_constant"].default,
                                     CONTRACT["gain"].default, 1e-3, position=START, rest=rest)
    for k in range(30):
        adm.send(adm.torques, effort=torque)
        assert adm.wait(lambda: len(adm.received) > k)
        expected = reference.step(torque)
    np.testing.assert_allclose(adm.received[-1].position, expected, rtol=1e-12)
    np.testing.assert_allclose(adm.received[-1].velocity, reference.velocity, rtol=1e-9)
    assert adm.node.clamped == 0


def test_admittance_clamps_to_the_joint_and_velocity_limits(adm):
    assert adm.wait(lambda: (adm.send(adm.js, position=START, velocity=[0] * 7),
                             adm.node._started)[1])
    big = np.full(7, 50.0)  # would send every joint far past its upper limit
    previous = START
    for k in range(60):
        adm.send(adm.torques, effort=big)
        assert adm.wait(lambda: len(adm.received) > k)
        position = np.array(adm.received[-1].position)
        step_limit = adm.node.arm.velocity_limits * 1e-3
        assert np.all(np.abs(position - previous) <= step_limit + 1e-12)
        assert np.all(position <= adm.node.arm.upper_limits + 1e-12)
        previous = position
    assert adm.node.clamped > 0


def test_pd_bridge_tracks_a_fresh_reference(pd):
    q = START
    ref = START + 0.01
    pd.send(pd.js, position=q, velocity=[0] * 7)  # no reference yet: it holds
    assert pd.wait(lambda: pd.received)
    np.testing.assert_allclose(pd.received[-1].effort, _weight(pd, q), atol=1e-9)
    assert pd.node.holding
    pd.send(pd.refs, position=ref, velocity=[0] * 7)  # this cycle's reference: a command
    assert pd.wait(lambda: len(pd.received) > 1)
    assert not pd.node.holding
    kp = np.array(pd.node.get_parameter("stiffness").value)
    np.testing.assert_allclose(pd.received[-1].effort, kp * 0.01 + _weight(pd, q), rtol=1e-9)


def _weight(pd, q) -> np.ndarray:
    """The arm's gravity torque [N·m] by RNEA at rest (independent of the node's call)."""
    model = pd.node.arm.model
    zero = np.zeros(7)
    return pin.rnea(model, model.createData(), np.asarray(q, dtype=float), zero, zero)


def test_pd_bridge_gravity_feed_forward_can_be_switched_off(pd):
    assert pd.node.set_parameters([Parameter("gravity_compensation", value=False)])[0].successful
    pd.send(pd.js, position=START, velocity=[0] * 7)
    assert pd.wait(lambda: pd.received)
    pd.send(pd.refs, position=START + 0.01, velocity=[0] * 7)
    assert pd.wait(lambda: len(pd.received) > 1)
    kp = np.array(pd.node.get_parameter("stiffness").value)
    np.testing.assert_allclose(pd.received[-1].effort, kp * 0.01, rtol=1e-9)


def test_pd_bridge_holds_with_bounded_torque_on_a_stale_reference(pd):
    pd.send(pd.refs, position=START + 0.5, velocity=[0] * 7)  # far away, then it goes stale
    assert pd.wait(lambda: pd.node._ref_time is not None)
    time.sleep(0.6)  # older than input_timeout (0.5 s)
    for k, offset in enumerate((0.0, 0.02, 0.04)):  # the arm drifts; the bridge pulls back
        pd.send(pd.js, position=START + offset, velocity=[0] * 7)
        assert pd.wait(lambda: len(pd.received) > k)
    assert pd.node.holding
    efforts = np.array([m.effort for m in pd.received])
    efforts -= [_weight(pd, START + offset) for offset in (0.0, 0.02, 0.04)]  # the weight on top
    limit = np.array(pd.node.get_parameter("hold_torque_limit").value)
    assert np.all(np.abs(efforts) <= limit + 1e-12)
    np.testing.assert_allclose(efforts[0], 0.0, atol=1e-12)  # no jump: it holds where it is
    assert np.all(efforts[2] <= 0)  # and pulls the drift back


def test_the_rest_posture_is_a_live_parameter_and_a_bad_one_changes_nothing(adm):
    rest = (START + [0.02, -0.03, 0.01, 0.03, -0.01, 0.02, 0.01]).tolist()  # no clamping
    assert adm.node.set_parameters([Parameter("rest_posture", value=rest)])[0].successful
    for bad, why in (([0.0] * 6, "7"), ([4.0] + [0.0] * 6, "rest_posture")):
        result = adm.node.set_parameters([Parameter("rest_posture", value=bad)])[0]
        assert not result.successful and why in result.reason
    np.testing.assert_array_equal(adm.node.model.rest, rest)
    assert adm.wait(lambda: (adm.send(adm.js, position=START, velocity=[0] * 7),
                             adm.node._started)[1])
    reference = FirstOrderAdmittance(CONTRACT["time_constant"].default,
                                     CONTRACT["gain"].default, 1e-3, position=START, rest=rest)
    for k in range(20):  # no torque: toward the rest posture, eq. 16 with θ_0
        adm.send(adm.torques, effort=np.zeros(7))
        assert adm.wait(lambda: len(adm.received) > k)
        expected = reference.step(np.zeros(7))
    np.testing.assert_allclose(adm.received[-1].position, expected, rtol=1e-12)


def test_bad_parameters_are_refused(adm, pd):
    assert not adm.node.set_parameters([Parameter("gain", value=[-1.0] * 7)])[0].successful
    result = pd.node.set_parameters([Parameter("torque_limit", value=[1.0] * 6)])[0]
    assert not result.successful and "7 values" in result.reason
    assert pd.node.set_parameters([Parameter("stiffness", value=[100.0] * 7)])[0].successful
    np.testing.assert_array_equal(pd.node.pd.stiffness, np.full(7, 100.0))


def test_pd_bridge_restarted_into_a_stop_holds_where_the_arm_is():
    """safety/stop is latched: a PD bridge that starts after it gets it before any joint
    state and must hold the first measured posture, not the zero one."""
    from std_msgs.msg import Bool

    from exo_core import topics
    from exo_core.ros import qos

    h = Harness(PdBridgeNode, input_timeout=0.5)
    try:
        stop = h.peer.create_publisher(Bool, topics.SAFETY_STOP, qos(topics.SAFETY))
        stop.publish(Bool(data=True))
        assert h.wait(lambda: h.node.stopped)
        h.send(h.js, position=START, velocity=[0] * 7)
        assert h.wait(lambda: h.received)
        np.testing.assert_allclose(h.node._hold_at, START)
        np.testing.assert_allclose(h.received[-1].effort, _weight(h, START), atol=1e-9)
    finally:
        h.close()
