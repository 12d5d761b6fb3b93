"""The composed nodes of one arm against its twin in another process (real DDS, UDP, CAN)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from conftest import CONFIG, free_port_base
from exo_bringup.bringup import ArmGraph
from exo_fusion.params import load_config
from exo_fusion.sensors import FusionError


@pytest.fixture
def graph():
    g = ArmGraph(CONFIG / "config_a.yaml", namespace="right", emulate=True,
                 port_base=free_port_base())
    yield g
    g.close()


def test_a_wrench_on_the_wrist_sensor_moves_the_arm_as_eq_16_predicts(graph):
    can = graph.node("joint_can")
    fusion = graph.node("fusion")
    graph.spin_for(1.0)
    assert can.master.fault is None and can.master.cycles > 100
    start = can.master.feedback.position.copy()
    # Push the wrist sensor: 3 N along its x and a small torque.
    graph.apply_wrench("wrist", [3.0, 0.0, 0.0, 0.0, 0.05, 0.0])
    graph.spin_for(3.0)  # 30 admittance time constants: the reference has settled
    assert can.master.fault is None
    gamma = fusion.filter.estimate.copy()
    config = load_config(CONFIG / "config_a.yaml")
    lower, upper = fusion.arm.lower_limits, fusion.arm.upper_limits  # the twin's hard stops
    rest = np.asarray(config.rest_posture)
    predicted = np.clip(np.asarray(config.gain) * gamma + rest, lower, upper)
    moved = can.master.feedback.position
    assert np.max(np.abs(moved - start)) > 0.05  # the arm moved
    # Eq. 16 in steady state: θ = a Γ̂ + θ_0 (within the limits), tracked by the PD loop.
    np.testing.assert_allclose(moved, predicted, atol=0.005)
    inside = (predicted > lower + 0.01) & (predicted < upper - 0.01) \
        & (np.abs(predicted - rest) > 0.02)
    assert inside.any()  # at least one joint pushed off its rest freely, not onto a stop


def test_a_bad_parameter_file_is_refused_before_anything_starts(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("/**:\n  ros__parameters:\n    sensors: [upper, lower]\n")
    with pytest.raises(FusionError, match="wrist sensor is required"):
        ArmGraph(bad)


def test_exo_bringup_command_runs_and_stops():
    import shutil
    import subprocess
    import sys
    from pathlib import Path

    exo = shutil.which("exo") or str(Path(sys.executable).parent / "exo")
    result = subprocess.run([exo, "bringup", str(CONFIG / "config_c.yaml"), "--emulate",
                             "--namespace", "left", "--seconds", "1.5",
                             "--port-base", str(free_port_base())],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert "/left running" in result.stdout and "ft_lower" not in result.stdout


def _set_remotely(graph: ArmGraph, node: str, params: list) -> object:
    """Set parameters of a graph node through rclpy's parameter client (DDS services)."""
    from rclpy.node import Node
    from rclpy.parameter_client import AsyncParameterClient

    peer = Node("operator", context=graph.context)
    graph.executor.add_node(peer)
    try:
        client = AsyncParameterClient(peer, f"/{graph.namespace}/{node}")
        assert client.wait_for_services(timeout_sec=10)
        future = client.set_parameters(params)
        deadline = time.monotonic() + 10
        while not future.done() and time.monotonic() < deadline:
            graph.spin_for(0.01)
        return future.result().results[0]
    finally:
        graph.executor.remove_node(peer)
        peer.destroy_node()


def test_sensor_set_switch_through_the_parameter_service_has_no_jump(graph):
    from rclpy.parameter import Parameter
    from rclpy.qos import QoSProfile
    from sensor_msgs.msg import JointState

    fusion = graph.node("fusion")
    outputs: list[np.ndarray] = []
    fusion.create_subscription(JointState, "fusion/joint_torques",
                               lambda m: outputs.append(np.array(m.effort)), QoSProfile(depth=100))
    graph.apply_wrench("wrist", [3.0, 0.0, 0.0, 0.0, 0.05, 0.0])
    graph.apply_wrench("upper", [0.0, 0.0, 2.0, 0.0, 0.0, 0.0])
    graph.spin_for(1.5)
    refused = _set_remotely(graph, "fusion", [Parameter("sensors", value=["upper", "lower"])])
    assert not refused.successful and "wrist sensor is required" in refused.reason
    before = len(outputs)
    accepted = _set_remotely(graph, "fusion", [Parameter("sensors", value=["lower", "wrist"])])
    assert accepted.successful
    graph.spin_for(1.0)
    assert fusion.config.sensors == ("lower", "wrist")
    trace = np.array(outputs[before - 5:])
    steps = np.abs(np.diff(trace, axis=0))
    # Joints 4-7 (the upper sensor never acted on them) go on as if nothing happened:
    # the estimate and its covariance carried over. A restart from eq. 8 would drop them.
    assert np.max(steps[:, 3:]) < 1e-3 + 1e-3 * np.max(np.abs(trace[:, 3:]))
    # Joints 1-3 move to the reduced set's estimate through the filter, not in one jump.
    total = np.max(np.abs(trace[-1, :3] - trace[0, :3]))
    assert total > 0.01  # the estimate does change: the upper sensor's torque is gone
    assert np.max(steps[:, :3]) < 0.5 * total


#: Two composed arms in one process (this one, with pytest) miss most cycles on 2 cores
#: (bench_bimanual: 74 % for both arms in one process): with the robot's margins
#: (cycle_timeout 0.1 s) they stopped on "no complete cycle for 0.130 s". This test is
#: about the arms' isolation, not their timing: it widens the margins itself.
ONE_PROCESS_MARGINS = {"joint_can": [("cycle_timeout", 0.5), ("heartbeat_timeout", 1.0),
                                     ("consumer_heartbeat_time", 0.5)],
                       # and the fusion's: a stall's backlog of cycles may find the boxes'
                       # datagrams drained (a fresh-clone run: the left arm never at rest)
                       "fusion": [("sensor_timeout", 0.5)]}


def test_two_arms_side_by_side_do_not_talk_to_each_other():
    # Two composed arms in one process, each against its own twin.
    right = ArmGraph(CONFIG / "config_a.yaml", namespace="right", port_base=free_port_base(),
                     overrides=ONE_PROCESS_MARGINS)
    left = ArmGraph(CONFIG / "config_b.yaml", namespace="left", port_base=free_port_base(),
                    overrides=ONE_PROCESS_MARGINS)
    try:
        def spin(seconds: float) -> None:
            deadline = time.monotonic() + seconds
            while time.monotonic() < deadline:
                right.spin_for(0.005)
                left.spin_for(0.005)

        spin(1.0)
        right.apply_wrench("wrist", [3.0, 0.0, 0.0, 0.0, 0.05, 0.0])
        spin(3.0)
        # Unpushed, an arm goes to its rest posture (eq. 15's anchor); the pushed one
        # leaves it, the other gets there. How soon depends on the cycles the loaded
        # machine completes (CI: J4 still 12 mrad short after 4 s), so the left arm gets
        # until it is there, at most 30 s: pushed by the right's wrench it never would.
        rest = np.asarray(load_config(CONFIG / "config_b.yaml").rest_posture)
        deadline = time.monotonic() + 30.0
        while np.max(np.abs(left.node("joint_can").master.feedback.position - rest)) >= 2e-3 \
                and time.monotonic() < deadline:
            spin(0.2)
        moved_right = right.node("joint_can").master.feedback.position
        moved_left = left.node("joint_can").master.feedback.position
        assert np.max(np.abs(moved_right - rest)) > 0.05
        assert np.max(np.abs(moved_left - rest)) < 2e-3
        assert left.node("fusion").config.sensors == ("lower", "wrist")
        # Both run (two arms share one process and two cores here: liveness, not rate).
        assert left.node("fusion").cycles > 20 and right.node("fusion").cycles > 20
    finally:
        left.close()
        right.close()
