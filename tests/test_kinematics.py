"""Wrench-to-joint-torque map (eqs. 1-2) against pinocchio's own identities and
finite differences."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from conftest import random_posture
from exo_core.names import SENSORS
from exo_fusion.kinematics import wrench_to_spatial
from exo_fusion.sensors import DEFAULT_SENSOR_DOFS

SETS = [("upper", "lower", "wrist"), ("lower", "wrist"), ("upper", "wrist")]


def test_sensor_dofs_come_from_the_urdf(arm):
    assert arm.sensor_dofs == dict(DEFAULT_SENSOR_DOFS)


def test_adjoint_matches_pinocchio_force_action(arm, rng):
    for _ in range(50):
        g = pin.SE3.Random()
        f = rng.normal(size=6)
        expected = g.act(pin.Force(f)).vector  # pinocchio's dual action
        np.testing.assert_allclose(wrench_to_spatial(g.rotation, g.translation) @ f, expected,
                                   atol=1e-12)


@pytest.mark.parametrize("sensor", SENSORS)
def test_spatial_form_equals_body_jacobian_form(arm, rng, sensor):
    for _ in range(50):
        q = random_posture(arm, rng)
        wrench = rng.normal(size=6) * [20, 20, 40, 1, 1, 1]
        gamma = arm.sensor_torque(q, sensor, wrench)  # eqs. 1-2 literally
        body = pin.computeFrameJacobian(arm.model, arm.data, q, arm.frame_ids[sensor], pin.LOCAL)
        n = DEFAULT_SENSOR_DOFS[sensor]
        np.testing.assert_allclose(gamma, (body.T @ wrench)[:n], atol=1e-10)


@pytest.mark.parametrize("sensor", SENSORS)
def test_virtual_work_by_finite_differences(arm, rng, sensor):
    """⟨F_b, δx_b⟩ = ⟨Γ, δθ⟩, with δx_b = log(g(θ)⁻¹ g(θ + δθ)) from forward kinematics only."""
    fid = arm.frame_ids[sensor]
    h = 1e-6
    for _ in range(20):
        q = random_posture(arm, rng)
        wrench = rng.normal(size=6)
        gamma = arm.sensor_torque(q, sensor, wrench)
        for j in range(7):
            dq = np.zeros(7)
            dq[j] = h
            poses = []
            for sign in (1.0, -1.0):
                pin.framesForwardKinematics(arm.model, arm.data, q + sign * dq)
                poses.append(arm.data.oMf[fid].copy())
            pin.framesForwardKinematics(arm.model, arm.data, q)
            g0 = arm.data.oMf[fid].copy()
            # Central difference of the body displacement.
            dx = (pin.log6(g0.inverse() * poses[0]).vector
                  - pin.log6(g0.inverse() * poses[1]).vector) / 2
            work = float(wrench @ dx) / h
            expected = gamma[j] if j < len(gamma) else 0.0
            assert work == pytest.approx(expected, abs=1e-7)


def test_structural_zeros_in_random_postures(arm, rng):
    """Sensor s moves only joints 1..n_s: its spatial Jacobian has zero columns after."""
    for _ in range(100):
        q = random_posture(arm, rng)
        arm.forward(q)
        for sensor, n in DEFAULT_SENSOR_DOFS.items():
            jac = arm.spatial_jacobian(sensor)
            assert np.all(jac[:, n:] == 0.0)
            assert np.linalg.matrix_rank(jac[:, :n]) == min(n, 6)


@pytest.mark.parametrize("sensors", SETS)
def test_stacked_and_padded_layouts_agree_with_the_literal_form(arm, rng, sensors):
    q = random_posture(arm, rng)
    wrenches = [rng.normal(size=6) for _ in sensors]
    z = arm.sensor_torques(q, sensors, wrenches)
    literal = np.concatenate([arm.sensor_torque(q, s, w) for s, w in zip(sensors, wrenches)])
    np.testing.assert_allclose(z, literal, atol=1e-12)
    padded = np.full((len(sensors), 7), np.nan)
    arm.sensor_torques_padded(q, sensors, wrenches, padded)
    for i, s in enumerate(sensors):
        n = DEFAULT_SENSOR_DOFS[s]
        assert np.all(padded[i, n:] == 0.0)
    np.testing.assert_allclose(padded[0, :DEFAULT_SENSOR_DOFS[sensors[0]]],
                               z[:DEFAULT_SENSOR_DOFS[sensors[0]]], atol=1e-12)


@pytest.mark.parametrize("sensor", SENSORS)
def test_power_is_the_same_in_every_frame(arm, rng, sensor):
    """⟨F_sp, v_sp⟩ = ⟨F_b, v_b⟩ = ⟨Γ_s, θ̇⟩ (eq. 27's integrand)."""
    for _ in range(20):
        q = random_posture(arm, rng)
        dq = rng.normal(size=7)
        wrench = rng.normal(size=6)
        gamma = arm.sensor_torque(q, sensor, wrench)
        spatial = arm.spatial_wrench(sensor, wrench) @ arm.twist(q, dq, sensor)
        pin.forwardKinematics(arm.model, arm.data, q, dq)
        v_body = pin.getFrameVelocity(arm.model, arm.data, arm.frame_ids[sensor], pin.LOCAL).vector
        assert spatial == pytest.approx(wrench @ v_body, rel=1e-9, abs=1e-12)
        assert spatial == pytest.approx(gamma @ dq[:len(gamma)], rel=1e-9, abs=1e-12)
        assert arm.power(q, dq, sensor, wrench) == pytest.approx(spatial, rel=1e-9, abs=1e-12)


def test_twist_matches_finite_difference_of_the_pose(arm, rng):
    fid = arm.frame_ids["wrist"]
    h = 1e-6
    q = random_posture(arm, rng)
    dq = rng.normal(size=7)
    v = arm.twist(q, dq, "wrist")
    pin.framesForwardKinematics(arm.model, arm.data, q)
    g0 = arm.data.oMf[fid].copy()
    pin.framesForwardKinematics(arm.model, arm.data, q + h * dq)
    g1 = arm.data.oMf[fid].copy()
    # Spatial twist: log(g1 g0⁻¹) / h, expressed in the world frame.
    np.testing.assert_allclose(pin.log6(g1 * g0.inverse()).vector / h, v, rtol=1e-4, atol=1e-5)


def test_joint_vector_orders_and_keeps_the_last_good_values(arm):
    from exo_core.names import joint_vector

    names = list(arm.joint_names)
    index = {n: j for j, n in enumerate(names)}
    out, scratch = np.arange(7.0), np.zeros(7)
    assert joint_vector(names[::-1], list(range(7)), names, index, out, scratch)
    np.testing.assert_array_equal(out, np.arange(7.0)[::-1])  # put back in joint order
    good = out.copy()
    for bad_names, values in ((names[:6], [0.0] * 6), (names[:6] + names[:1], [0.0] * 7),
                              (names[:6] + ["elbow"], [0.0] * 7), (names, [float("nan")] * 7)):
        assert not joint_vector(bad_names, values, names, index, out, scratch)
        np.testing.assert_array_equal(out, good)  # a bad message changes nothing
