"""The per-cycle stages and ControlCycle, without ROS (no rclpy in the process)."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import numpy as np
import pytest
from conftest import CONFIG

from exo_bringup.cycle import ControlCycle, node_values
from exo_drivers.cia402 import JointScaling
from exo_drivers.stages import DriveCommandStage, FtStage
from exo_fusion.params import load_config

STAMP = 1_000_000  # [ns] one period


def test_the_stages_and_the_cycle_import_without_rclpy():
    code = ("import sys, exo_bringup.cycle, exo_drivers.stages, exo_fusion.stage, "
            "exo_admittance.stages; print('rclpy' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_ft_stage_tares_with_the_mean_of_its_last_samples():
    stage = FtStage(3)
    for w in ([1.0] * 6, [2.0] * 6, [3.0] * 6, [5.0] * 6):
        stage.take(np.array(w))
    np.testing.assert_allclose(stage.tare(), [10.0 / 3] * 6)  # the last three
    np.testing.assert_allclose(stage.take(np.full(6, 4.0)), [4.0 - 10.0 / 3] * 6)
    with pytest.raises(ValueError):
        FtStage(2).tare()  # nothing to average


def test_drive_stage_clips_and_converts_as_a_joint_scaling_does():
    scalings = [JointScaling(2607.6, 1.5, 100.0, direction=-1 if j % 2 else 1) for j in range(7)]
    stage = DriveCommandStage([10.0] * 7, scalings)
    torque = np.array([-30.0, -3.3, 0.0, 0.01, 2.5, 9.99, 40.0])
    clipped = stage.limit(torque)
    np.testing.assert_array_equal(clipped, np.clip(torque, -10, 10))
    permille = stage.permille(clipped)
    assert list(permille) == [s.torque_permille(t) for s, t in zip(scalings, clipped)]


def _cycle(params: str = "config_a.yaml") -> ControlCycle:
    path = CONFIG / params
    values = node_values(path)
    values["fusion"]["freeze_samples"] = 0  # exact constant samples here, not a frozen box
    cycle = ControlCycle.build(load_config(path), values)
    cycle.assume_tared()  # the samples below are wrenches as the tare leaves them
    return cycle


def _run(cycle: ControlCycle, k: int, q: np.ndarray, wrenches: dict) -> np.ndarray:
    for s, w in wrenches.items():
        cycle.sample(s, k * STAMP, np.asarray(w, dtype=float))
    return cycle.step(k * STAMP, q, np.zeros(7))


def test_the_cycle_waits_for_every_sensor_then_runs_eq_16_from_the_measured_posture():
    cycle = _cycle()
    q0 = np.array([0.1, 0.2, 0.0, 0.5, 0.0, 0.0, 0.0])
    _run(cycle, 0, q0, {"upper": np.zeros(6), "lower": np.zeros(6)})  # no wrist yet
    assert cycle.gamma is None and cycle.fusion.state == "wait" and cycle.pd.holding
    push = {"upper": [0, 0, 0, 0, 0, 0], "lower": [0, 0, 0, 0, 0, 0],
            "wrist": [3.0, 0, 0, 0, 0.05, 0]}
    _run(cycle, 1, q0, push)
    assert cycle.gamma is not None and cycle.reference is not None
    # Bumpless: the first reference is one eq. 16 step from the measured posture.
    config = load_config(CONFIG / "config_a.yaml")
    decay = np.exp(-config.sample_period / np.asarray(config.time_constant))
    rest = np.asarray(config.rest_posture)  # θ_0 of config A (eq. 15 about it)
    expected = decay * q0 + (1 - decay) * (np.asarray(config.gain) * cycle.gamma + rest)
    step = cycle.admittance.max_step  # velocity_limit · Δt
    expected = np.clip(expected, q0 - step, q0 + step)
    np.testing.assert_allclose(cycle.reference[0], expected, atol=1e-12)
    for k in range(2, 3000):  # 3 s: eq. 16 settles at a Γ̂ (the filter's too)
        _run(cycle, k, q0, push)
    np.testing.assert_allclose(cycle.reference[0], np.clip(
        np.asarray(config.gain) * cycle.gamma + rest, cycle.admittance.lower,
        cycle.admittance.upper), atol=1e-6)


def test_until_every_sensor_is_tared_the_cycle_only_holds_and_fuses_nothing():
    """An untared sensor reads its cuff's weight as a push: until every F/T stage has a
    bias, no Γ̂ and no reference, only the hold where the arm was (its weight carried:
    enabled drives must not let it sag); then the bias is gone from what the fusion sees."""
    path = CONFIG / "config_a.yaml"
    cycle = ControlCycle.build(load_config(path), node_values(path))
    q = np.array([0.1, 0.2, 0.0, 0.5, 0.0, 0.0, 0.0])
    weight = {"upper": [0, 0, -9.0, 0, 0, 0], "lower": [0, 0, -6.0, 0, 0, 0],
              "wrist": [1.0, 0, -3.0, 0, 0.2, 0]}
    gravity = cycle.pd.arm.gravity(q)
    assert cycle.pd.gravity_compensation and np.abs(gravity).max() > 0.1
    for k in range(150):
        torque = _run(cycle, k, q, weight)
        assert not cycle.ready and cycle.gamma is None and cycle.reference is None
        np.testing.assert_allclose(torque, gravity, atol=1e-9)  # at rest: its weight only
    moved = q + 0.02
    torque = _run(cycle, 150, moved, weight)
    # Displaced: pulled back toward the first posture (beyond its weight there).
    assert np.all(np.sign(torque - cycle.pd.arm.gravity(moved))[:4] == -1)
    assert all(m.last_sample is None for m in cycle.fusion.fusion.monitors.values())
    cycle.ft["upper"].tare()
    cycle.ft["lower"].tare()
    _run(cycle, 151, q, weight)
    assert not cycle.ready and cycle.gamma is None  # the wrist still untared
    cycle.tare()  # all of them (what the nodes' ~/tare does one by one)
    _run(cycle, 152, q, weight)
    assert cycle.ready and cycle.gamma is not None
    np.testing.assert_allclose(cycle.gamma, 0.0, atol=1e-12)  # the weight was the bias
    np.testing.assert_allclose(cycle.ft["wrist"].wrench, 0.0, atol=1e-12)


def test_the_safe_state_holds_where_the_arm_was_and_a_reset_restarts_bumplessly():
    cycle = _cycle()
    q = np.array([0.1, 0.2, 0.0, 0.5, 0.0, 0.0, 0.0])
    good = {s: np.zeros(6) for s in ("upper", "lower", "wrist")}
    for k in range(5):
        _run(cycle, k, q, good)
    assert not cycle.pd.holding
    cycle.fusion.fusion.stop("emergency stop: test")
    stop_posture = q + 0.01
    torque = _run(cycle, 5, stop_posture, good).copy()
    assert cycle.stopped and cycle.admittance.stopped and cycle.pd.holding
    np.testing.assert_array_equal(cycle.pd.hold_at, stop_posture)
    # The hold is bounded by hold_torque_limit (plus the arm's weight).
    gravity = cycle.pd.arm.gravity(stop_posture)
    assert np.all(np.abs(torque - gravity) <= cycle.pd.hold_pd.torque_limit + 1e-12)
    moved = stop_posture + 0.05
    _run(cycle, 6, moved, good)
    np.testing.assert_array_equal(cycle.pd.hold_at, stop_posture)  # latched, not following
    assert cycle.fusion.fusion.reset(6 * STAMP) == ""
    _run(cycle, 7, moved, good)
    assert not cycle.stopped and cycle.reference is not None
    # Restarted from the measured posture (one velocity-limited step), not from the stop.
    assert np.all(np.abs(cycle.reference[0] - moved) <= cycle.admittance.max_step + 1e-12)


def test_a_parameter_change_is_taken_in_at_the_start_of_the_next_cycle():
    cycle = _cycle()
    q = np.zeros(7)
    good = {s: np.zeros(6) for s in ("upper", "lower", "wrist")}
    _run(cycle, 0, q, good)
    reduced = dataclasses.replace(cycle.fusion.config, sensors=("lower", "wrist"))
    cycle.fusion.request(reduced)
    assert cycle.fusion.config.sensors == ("upper", "lower", "wrist")  # not yet
    _run(cycle, 1, q, good)
    assert cycle.fusion.config.sensors == ("lower", "wrist")
    assert cycle.sensor_torques.shape == (2, 7)


def test_gravity_compensation_off_leaves_the_pd_torque_alone(tmp_path):
    params = tmp_path / "p.yaml"
    params.write_text((CONFIG / "config_a.yaml").read_text()
                      + "pd_bridge:\n  ros__parameters:\n    gravity_compensation: false\n")
    cycle = ControlCycle.build(load_config(params), node_values(params))
    assert not cycle.pd.gravity_compensation
    q = np.array([0.3, 0.4, 0.0, 0.8, 0.0, 0.0, 0.0])
    torque = cycle.pd.hold(q, np.zeros(7))
    np.testing.assert_array_equal(torque, np.zeros(7))  # at the hold posture: no torque
