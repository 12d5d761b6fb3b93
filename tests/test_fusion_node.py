"""fusion_node over real DDS: wiring, the math end to end, reconfiguration, bad input."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
import rclpy
from conftest import spin_until
from geometry_msgs.msg import WrenchStamped
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import JointState

from exo_core.params import table_values
from exo_fusion.fusion_node import FusionNode, check_update
from exo_fusion.kalman import KalmanFusion
from exo_fusion.params import PARAMETERS, validate

Q = np.array([0.3, 0.4, 0.2, 0.9, 0.1, -0.2, 0.1])  # a posture inside the limits [rad]
WRENCH = {"upper": [2.0, -1.0, 3.0, 0.1, 0.0, -0.1], "lower": [1.0, 0.5, -2.0, 0.0, 0.05, 0.0],
          "wrist": [0.5, 1.0, 1.0, 0.02, -0.01, 0.03]}


class Harness:
    def __init__(self, **overrides: Any) -> None:
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = FusionNode(context=self.context, namespace="right", parameter_overrides=[
            Parameter(k, value=v) for k, v in overrides.items()])
        self.peer = Node("peer", context=self.context, namespace="right")
        self.out: list[JointState] = []
        self.peer.create_subscription(JointState, "fusion/joint_torques", self.out.append, 10)
        self.js = self.peer.create_publisher(JointState, "joint_states", qos_profile_sensor_data)
        self.ft = {s: self.peer.create_publisher(WrenchStamped, f"ft/{s}/wrench",
                                                 qos_profile_sensor_data) for s in WRENCH}
        self.executor = EventsExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.executor.add_node(self.peer)

    def wait(self, condition: Callable[[], Any], timeout: float = 10.0) -> bool:
        return spin_until(self.executor, condition, timeout)

    def cycle(self, frame: dict[str, str] | None = None, wrench: dict | None = None,
              wrench_age: float = 0.0) -> None:
        """Publish every sensor's wrench, then a joint state with the same stamp."""
        now = self.peer.get_clock().now()
        for s, w in (wrench or WRENCH).items():
            msg = WrenchStamped()
            msg.header.stamp = (now - rclpy.duration.Duration(seconds=wrench_age)).to_msg()
            msg.header.frame_id = (frame or {}).get(s, f"{s}_ft")
            (msg.wrench.force.x, msg.wrench.force.y, msg.wrench.force.z,
             msg.wrench.torque.x, msg.wrench.torque.y, msg.wrench.torque.z) = w
            self.ft[s].publish(msg)
        self.wait(lambda: False, timeout=0.01)  # let the wrenches land first
        js = JointState(name=list(self.node.arm.joint_names), position=Q.tolist())
        js.header.stamp = now.to_msg()
        self.js.publish(js)

    def close(self) -> None:
        self.node.destroy_node()
        self.peer.destroy_node()
        rclpy.try_shutdown(context=self.context)


@pytest.fixture
def h():
    harness = Harness(freeze_samples=0)  # the harness repeats exact wrenches
    yield harness
    harness.close()


def test_fused_torque_is_the_pure_pipelines(h):
    model = validate(table_values(PARAMETERS)).build()[0]
    reference = KalmanFusion(model, "time_varying")
    z = h.node.arm.sensor_torques(Q, model.sensors, [np.array(WRENCH[s]) for s in model.sensors])
    for k in range(5):
        h.cycle()
        assert h.wait(lambda: len(h.out) > k)
        expected = reference.update(z)
    np.testing.assert_allclose(h.out[-1].effort, expected, rtol=1e-12, atol=1e-15)
    assert list(h.out[-1].name) == h.node.arm.joint_names


def test_infeasible_set_is_refused_and_the_old_one_kept(h):
    result = h.node.set_parameters([Parameter("sensors", value=["wrist"])])[0]
    assert not result.successful and "6-dimensional" in result.reason
    assert h.node.config.sensors == ("upper", "lower", "wrist")
    assert h.node.get_parameter("sensors").value == ["upper", "lower", "wrist"]


def test_a_new_set_takes_effect_next_cycle_and_the_state_carries_over(h):
    """The first output after the switch is one step of the new filter from the old Γ̂ and P
    (no restart from zero), exactly as the pure filter reconfigured in place."""
    model_a = validate(table_values(PARAMETERS)).build()[0]
    model_b = validate({**table_values(PARAMETERS), "sensors": ["lower", "wrist"]}).build()[0]
    reference = KalmanFusion(model_a, "time_varying")
    z_a = h.node.arm.sensor_torques(Q, model_a.sensors, [np.array(WRENCH[s]) for s in model_a.sensors])
    z_b = h.node.arm.sensor_torques(Q, model_b.sensors, [np.array(WRENCH[s]) for s in model_b.sensors])
    for k in range(50):
        h.cycle()
        assert h.wait(lambda: len(h.out) > k)
        reference.update(z_a)
    result = h.node.set_parameters([Parameter("sensors", value=["lower", "wrist"])])[0]
    assert result.successful
    assert h.node.config.sensors == ("upper", "lower", "wrist")  # not before the next cycle
    h.cycle(wrench={s: WRENCH[s] for s in ("lower", "wrist")})
    assert h.wait(lambda: len(h.out) > 50)
    assert h.node.config.sensors == ("lower", "wrist")
    reference.configure(model_b)
    np.testing.assert_allclose(h.out[-1].effort, reference.update(z_b), rtol=1e-12, atol=1e-15)
    fresh = KalmanFusion(model_b, "time_varying").update(z_b)
    assert np.max(np.abs(np.array(h.out[-1].effort) - fresh)) > 1e-3  # a restart would differ


def test_the_uncompensated_reading_switches_live_and_a_bad_one_is_refused(h):
    """B without re-tuning: first the paper's reading (the full set's filter, the absent
    upper sensor's rows reading zero), then, switched live like the sensor set, the rows
    removed; each output as the pure filter's of that model. A bad value is refused."""
    two = {s: WRENCH[s] for s in ("lower", "wrist")}
    for name, value in (("compensate", False), ("sensors", ["lower", "wrist"])):
        assert h.node.set_parameters([Parameter(name, value=value)])[0].successful
    bad = h.node.set_parameters([Parameter("uncompensated", value="half")])[0]
    assert not bad.successful and "uncompensated" in bad.reason
    values = {**table_values(PARAMETERS), "sensors": ["lower", "wrist"], "compensate": False}
    zero = validate(values).build()[0]
    rows = validate({**values, "uncompensated": "rows_removed"}).build()[0]
    assert zero.sensors == ("upper", "lower", "wrist") and rows.sensors == ("lower", "wrist")
    z_zero = h.node.arm.sensor_torques(Q, zero.sensors, [np.zeros(6)] + [
        np.array(WRENCH[s]) for s in ("lower", "wrist")])  # the upper rows: zero
    z_rows = h.node.arm.sensor_torques(Q, rows.sensors, [np.array(w) for w in two.values()])
    reference = KalmanFusion(zero, "time_varying")
    for k in range(20):
        h.cycle(wrench=two)
        assert h.wait(lambda: len(h.out) > k)
        expected = reference.update(z_zero)
    np.testing.assert_allclose(h.out[-1].effort, expected, rtol=1e-12, atol=1e-15)
    assert h.node.set_parameters([Parameter("uncompensated", value="rows_removed")])[0].successful
    h.cycle(wrench=two)
    assert h.wait(lambda: len(h.out) > 20)
    reference.configure(rows)
    np.testing.assert_allclose(h.out[-1].effort, reference.update(z_rows), rtol=1e-12,
                               atol=1e-15)


def test_the_noise_model_switches_live_over_dds(h):
    """ros2 param set noise_model wrench (here: set_parameters through the node): the
    next output is one step of the R(θ) filter from the last Γ̂ and P (filterpy with R(θ)
    from the literal eqs. 1-2); steady_state with wrench is refused, naming the reason."""
    from filterpy.kalman import KalmanFilter

    from exo_fusion.sensors import FULL_SET, measurement_matrix

    for k in range(30):
        h.cycle()
        assert h.wait(lambda: len(h.out) > k)
    before = np.array(h.out[-1].effort)
    covariance = h.node.stage.fusion.filter.covariance
    assert h.node.set_parameters([Parameter("noise_model", value="wrench")])[0].successful
    refused = h.node.set_parameters([Parameter("filter", value="steady_state")])[0]
    assert not refused.successful and "needs filter time_varying" in refused.reason
    h.cycle()
    assert h.wait(lambda: len(h.out) > 30)
    config = validate({**table_values(PARAMETERS), "noise_model": "wrench"})
    arm = h.node.arm
    blocks = []
    for s, n in (("upper", 3), ("lower", 5), ("wrist", 7)):
        m = np.column_stack([arm.sensor_torque(Q, s, e) for e in np.eye(6)])
        blocks.append(m @ np.diag(config.wrench_noise[s]) @ m.T + config.noise_floor * np.eye(n))
    r = np.zeros((15, 15))
    start = 0
    for b in blocks:
        r[start:start + len(b), start:start + len(b)] = b
        start += len(b)
    qd = config.sample_period ** 2 * np.diag(config.process_noise)
    ref = KalmanFilter(dim_x=7, dim_z=15)
    ref.F, ref.H, ref.Q, ref.x, ref.P = np.eye(7), measurement_matrix(FULL_SET), qd, before, \
        covariance
    ref.predict()
    ref.update(arm.sensor_torques(Q, FULL_SET, [np.array(WRENCH[s]) for s in FULL_SET]), R=r)
    np.testing.assert_allclose(h.out[-1].effort, ref.x, rtol=1e-9, atol=1e-12)
    assert h.node.get_parameter("noise_model").value == "wrench"


@pytest.mark.parametrize("kind", ["frame_id", "not_finite", "stale_wrench"])
def test_bad_wrenches_are_not_used_and_reported(h, kind):
    if kind == "frame_id":
        h.cycle(frame={"upper": "wrist_ft"})
    elif kind == "not_finite":
        h.cycle(wrench={**WRENCH, "lower": [float("nan")] * 6})
    else:
        h.cycle(wrench_age=1.0)
    assert h.wait(lambda: h.node.rejected[kind] > 0)
    h.wait(lambda: False, timeout=0.1)
    assert h.out == []  # no wrench of every active sensor: no output this cycle


def test_check_update_is_pure_and_names_the_problem():
    current = table_values(PARAMETERS)
    config, reason = check_update(current, {"sensors": ["upper", "lower"]})
    assert config is None and "wrist sensor is required" in reason
    config, reason = check_update(current, {"process_noise": [1.0] * 6})
    assert config is None and "7 values" in reason
    config, reason = check_update(current, {"filter": "steady_state"})
    assert config is not None and config.filter == "steady_state" and reason == ""


def test_losing_the_wrist_stops_safely_until_reset():
    """The wrist sensor goes quiet: safety/stop (latched) goes true and no torque comes
    out; ~/reset is refused while it is quiet and accepted once it is back."""
    from std_msgs.msg import Bool
    from std_srvs.srv import Trigger

    from exo_core import topics
    from exo_core.ros import qos

    h = Harness(freeze_samples=0, recovery_time=0.0)
    try:
        stops: list[bool] = []
        h.peer.create_subscription(Bool, topics.SAFETY_STOP, lambda m: stops.append(m.data),
                                   qos(topics.SAFETY))
        client = h.peer.create_client(Trigger, "fusion/reset")
        for k in range(3):
            h.cycle()
            assert h.wait(lambda: len(h.out) > k)
        h.cycle(wrench={s: WRENCH[s] for s in ("upper", "lower")})  # no wrist sample...
        h.wait(lambda: False, timeout=0.02)
        h.cycle(wrench={s: WRENCH[s] for s in ("upper", "lower")})  # ...for > 5 ms
        assert h.wait(lambda: stops and stops[-1] is True)
        assert "wrist" in h.node.fusion.safe and len(h.out) == 3

        def call() -> Trigger.Response:
            assert h.wait(client.service_is_ready)
            future = client.call_async(Trigger.Request())
            assert h.wait(future.done)
            return future.result()

        refused = call()
        assert not refused.success and "wrist" in refused.message
        h.cycle()  # every sensor again: still stopped until someone resets
        h.wait(lambda: False, timeout=0.05)
        assert len(h.out) == 3
        accepted = call()
        assert accepted.success, accepted.message
        assert h.wait(lambda: stops[-1] is False)
        h.cycle()
        assert h.wait(lambda: len(h.out) == 4)
    finally:
        h.close()


def test_an_emergency_stop_from_any_node_latches_the_safe_state():
    from std_msgs.msg import Bool, String

    from exo_core import topics
    from exo_core.ros import qos

    h = Harness(freeze_samples=0)
    try:
        stops: list[bool] = []
        h.peer.create_subscription(Bool, topics.SAFETY_STOP, lambda m: stops.append(m.data),
                                   qos(topics.SAFETY))
        estop = h.peer.create_publisher(String, "safety/emergency_stop", 10)
        h.cycle()
        assert h.wait(lambda: len(h.out) == 1)
        assert h.wait(lambda: estop.get_subscription_count() > 0)
        estop.publish(String(data="therapist pressed the button"))
        assert h.wait(lambda: stops and stops[-1] is True)
        assert "therapist" in h.node.fusion.safe
        h.cycle()
        h.wait(lambda: False, timeout=0.05)
        assert len(h.out) == 1  # nothing fused after the stop
    finally:
        h.close()


def test_the_start_up_hold_names_what_it_waits_for_and_refuses_a_reset():
    """Until every configured sensor is fresh in one cycle the fusion holds (no Γ̂); its
    diagnostics name the inputs never heard from and their publishers; ~/reset is
    refused with the cause; a sensor heard once and then stale does not end the hold."""
    from diagnostic_msgs.msg import DiagnosticArray
    from std_srvs.srv import Trigger

    from exo_core import topics
    from exo_fusion.inputs import never_heard_of

    h = Harness(freeze_samples=0, diagnostics_period=0.05)
    try:
        reports: list[dict[str, str]] = []
        h.peer.create_subscription(
            DiagnosticArray, topics.DIAGNOSTICS,
            lambda m: reports.extend({kv.key: kv.value for kv in s.values} for s in m.status),
            10)
        client = h.peer.create_client(Trigger, "fusion/reset")

        def call() -> Trigger.Response:
            assert h.wait(client.service_is_ready)
            future = client.call_async(Trigger.Request())
            assert h.wait(future.done)
            return future.result()

        h.cycle(wrench={"lower": WRENCH["lower"], "wrist": WRENCH["wrist"]})  # no upper
        assert h.wait(lambda: reports and never_heard_of(reports[-1]) == ("ft/upper/wrench",))
        assert reports[-1]["input/ft/upper/wrench/publishers"] == "1"
        assert reports[-1]["input/ft/upper/wrench/received"] == "0"
        refused = call()
        assert not refused.success and "ft/upper/wrench" in refused.message
        assert "upper: no sample yet" in refused.message
        # Upper sends once, 50 ms old at the next joint state (sensor_timeout 5 ms): stale.
        h.cycle(wrench={"upper": WRENCH["upper"]}, wrench_age=0.05)
        h.wait(lambda: False, timeout=0.05)
        assert not h.out and h.node.stage.state == "wait"
        assert h.wait(lambda: never_heard_of(reports[-1]) == ())
        assert "upper" in h.node.fusion.waiting_for(h.node.stage.stamp)
        h.cycle()  # every sensor fresh in one cycle: the hold ends
        assert h.wait(lambda: len(h.out) == 1)
        assert call().success  # nothing to wait for any more
    finally:
        h.close()
