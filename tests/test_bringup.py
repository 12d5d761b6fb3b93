"""The whole graph of one arm in one process against the emulators (real DDS, UDP, CAN)."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import CONFIG
from exo_bringup.bringup import ArmGraph
from exo_fusion.params import load_config
from exo_fusion.sensors import FusionError


@pytest.fixture
def graph():
    g = ArmGraph(CONFIG / "config_a.yaml", namespace="right", emulate=True)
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
    predicted = np.clip(np.asarray(config.gain) * gamma, graph.plant.lower, graph.plant.upper)
    moved = can.master.feedback.position
    assert np.max(np.abs(moved - start)) > 0.05  # the arm moved
    # Eq. 16 in steady state: θ = a Γ̂ (within the limits), tracked by the PD loop.
    np.testing.assert_allclose(moved, predicted, atol=0.005)
    inside = (predicted > graph.plant.lower + 0.01) & (predicted < graph.plant.upper - 0.01) \
        & (np.abs(predicted) > 0.02)
    assert inside.any()  # at least one joint moved freely, not onto a stop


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
                             "--namespace", "left", "--seconds", "1.5"],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert "/left running" in result.stdout and "ft_lower" not in result.stdout
