"""The Kalman fusion (eqs. 8-14) against filterpy, scipy's DARE and scipy.signal."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.signal
from filterpy.kalman import KalmanFilter

from exo_fusion.kalman import FilterModel, KalmanFusion, steady_state
from exo_fusion.params import validate
from exo_fusion.sensors import FusionError

SETS = [("upper", "lower", "wrist"), ("lower", "wrist"), ("upper", "wrist")]


def model_of(sensors, compensate=True) -> FilterModel:
    config = validate({"sensors": list(sensors), "compensate": compensate})
    return config.build()[0]


def measurements(model: FilterModel, rng, steps: int) -> np.ndarray:
    """z = H Γ + noise for a smooth random torque Γ(t) [N·m]."""
    t = np.arange(steps) * model.sample_period
    gamma = np.stack([np.sin(2 * np.pi * (0.3 + 0.2 * j) * t + j) * (3 - 0.3 * j)
                      for j in range(7)], axis=1)
    noise = rng.multivariate_normal(np.zeros(len(model.rows)), model.measurement_noise, steps)
    return gamma @ model.measurement_matrix.T + noise


@pytest.mark.parametrize("sensors", SETS)
def test_time_varying_filter_matches_filterpy_step_by_step(sensors, rng):
    model = model_of(sensors)
    ours = KalmanFusion(model, "time_varying", freeze_tolerance=None)
    ref = KalmanFilter(dim_x=7, dim_z=len(model.rows))
    ref.F, ref.H, ref.R = np.eye(7), model.measurement_matrix, model.measurement_noise
    ref.Q = model.discrete_process_noise
    ref.x, ref.P = np.zeros(7), model.discrete_process_noise.copy()  # eqs. 8-9
    for z in measurements(model, rng, 400):
        ref.predict()
        ref.update(z)
        np.testing.assert_allclose(ours.update(z), ref.x, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(ours.covariance, ref.P, rtol=1e-9, atol=1e-18)


@pytest.mark.parametrize("sensors", SETS)
def test_time_varying_filter_converges_to_the_dare_solution(sensors):
    model = model_of(sensors)
    kf = KalmanFusion(model, "time_varying", freeze_tolerance=None)
    for _ in range(2000):
        kf.update(np.zeros(len(model.rows)))
    steady = steady_state(model)
    np.testing.assert_allclose(kf.gain, steady.gain, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(kf.covariance, steady.posterior_covariance, rtol=1e-9, atol=1e-16)


def test_dare_solution_satisfies_the_riccati_equation():
    model = model_of(("upper", "lower", "wrist"))
    p = steady_state(model).prior_covariance
    h, r, qd = model.measurement_matrix, model.measurement_noise, model.discrete_process_noise
    # A priori form with F = I: P = P - P Hᵀ (H P Hᵀ + R)⁻¹ H P + (Δt)² Q.
    residual = p - (p - p @ h.T @ np.linalg.solve(h @ p @ h.T + r, h @ p) + qd)
    assert np.max(np.abs(residual)) < 1e-12 * np.max(np.abs(p))


@pytest.mark.parametrize("sensors", SETS)
def test_steady_state_filter_is_the_lti_system_of_eq_14(sensors, rng):
    model = model_of(sensors)
    steady = steady_state(model)
    z = measurements(model, rng, 500)
    kf = KalmanFusion(model, "steady_state")
    ours = np.array([kf.update(zk).copy() for zk in z])
    # y[k] = x[k+1] of x[k+1] = A x[k] + K z[k]: C = A, D = K.
    system = scipy.signal.dlti(steady.transition, steady.gain, steady.transition, steady.gain,
                               dt=model.sample_period)
    _, expected, _ = scipy.signal.dlsim(system, z)
    np.testing.assert_allclose(ours, expected, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("sensors", SETS)
def test_frozen_gain_gives_the_running_recursion_output(sensors, rng):
    model = model_of(sensors)
    running = KalmanFusion(model, freeze_tolerance=None)
    frozen = KalmanFusion(model)
    for z in measurements(model, rng, 3000):
        a = running.update(z).copy()
        b = frozen.update(z)
    assert frozen.converged and not running.converged
    np.testing.assert_allclose(b, a, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("mode", ["time_varying", "steady_state"])
def test_padded_layout_gives_the_same_estimate(mode, rng):
    """Flat and (sensors, 7) padded input, before and after the gain freezes."""
    model = model_of(("upper", "wrist"))
    compact, padded = KalmanFusion(model, mode), KalmanFusion(model, mode)
    index = compact.padded_index
    for k, z in enumerate(measurements(model, rng, 300)):
        zp = np.zeros(14)
        zp[index] = z
        if k % 2:
            zp = zp.reshape(2, 7)
        np.testing.assert_allclose(padded.update_padded(zp), compact.update(z), atol=1e-15)
    assert padded.converged
    with pytest.raises(FusionError, match="padded z has 7 values"):
        padded.update_padded(np.zeros(7))
    with pytest.raises(FusionError, match="z has shape"):
        compact.update(np.zeros(1))


def test_reconfiguration_keeps_the_estimate_and_the_covariance(rng):
    a, b = model_of(SETS[0]), model_of(SETS[1])
    kf = KalmanFusion(a)
    for z in measurements(a, rng, 200):
        kf.update(z)
    estimate, covariance = kf.estimate.copy(), kf.covariance
    kf.configure(b)
    np.testing.assert_array_equal(kf.estimate, estimate)
    np.testing.assert_array_equal(kf.covariance, covariance)
    assert not kf.converged  # the recursion restarts with the new H and R
    kf.configure(b, "steady_state")
    np.testing.assert_array_equal(kf.estimate, estimate)


def test_the_decoupled_recursion_equals_the_dense_one_over_10000_steps(rng):
    """Seven scalar filters (information form) against the dense Joseph recursion:
    the same estimates and covariances to 1e-12 over 10 000 random steps, through
    reconfigurations (sensor sets, compensated and not, a mode switch and back, a
    reset) and both input layouts."""
    models = [model_of(SETS[0]), model_of(SETS[1]), model_of(SETS[2]),
              model_of(SETS[1], compensate=False), model_of(SETS[2], compensate=False)]
    scalar = KalmanFusion(models[0], freeze_tolerance=None)
    dense = KalmanFusion(models[0], freeze_tolerance=None, decoupled=False)
    assert scalar.decoupled and not dense.decoupled
    worst = 0.0
    for k in range(10_000):
        if k % 1000 == 999:  # a reconfiguration every 1000 steps
            model = models[(k // 1000) % len(models)]
            for kf in (scalar, dense):
                kf.configure(model)
        if k == 4500:  # to the steady state and back: P continues from P∞
            for kf in (scalar, dense):
                kf.configure(kf.model, "steady_state")
        if k == 4600:
            for kf in (scalar, dense):
                kf.configure(kf.model, "time_varying")
        if k == 7777:
            for kf in (scalar, dense):
                kf.reset(np.full(7, 2.0))
        m = len(scalar.model.rows)
        z = rng.normal(0.0, 5.0, m) + rng.normal(0.0, 30.0)  # torques of tens of N·m
        if k % 2:
            padded = np.zeros(7 * len(scalar.model.sensors))
            padded[scalar.padded_index] = z
            a, b = scalar.update_padded(padded), dense.update_padded(padded)
        else:
            a, b = scalar.update(z), dense.update(z)
        worst = max(worst, float(np.max(np.abs(a - b))))
        if k % 97 == 0 and scalar.mode == "time_varying":
            assert scalar.decoupled
            np.testing.assert_allclose(scalar.covariance, dense.covariance, rtol=1e-12, atol=0)
            np.testing.assert_allclose(scalar.gain, dense.gain, rtol=1e-12, atol=1e-15)
    assert worst <= 1e-12, worst


def test_the_decoupled_recursion_freezes_as_the_dense_one_does(rng):
    """With the gain freeze on (the node's setting): both freeze, within a few steps of
    each other, and give the same estimates to the freeze's tolerance, through
    reconfigurations."""
    models = [model_of(SETS[0]), model_of(SETS[1]), model_of(SETS[2], compensate=False)]
    scalar = KalmanFusion(models[0])
    dense = KalmanFusion(models[0], decoupled=False)
    frozen_at = {}
    for k in range(6000):
        if k % 2000 == 1999:
            for kf in (scalar, dense):
                kf.configure(models[(k // 2000 + 1) % len(models)])
        z = rng.normal(0.0, 5.0, len(scalar.model.rows)) + 20.0
        a, b = scalar.update(z), dense.update(z)
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9)
        for name, kf in (("scalar", scalar), ("dense", dense)):
            if kf.converged and (name, k // 2000) not in frozen_at:
                frozen_at[(name, k // 2000)] = k
    for segment in range(3):
        assert abs(frozen_at[("scalar", segment)] - frozen_at[("dense", segment)]) <= 5
    np.testing.assert_allclose(scalar.gain, dense.gain, rtol=1e-9, atol=1e-12)


def test_a_full_measurement_covariance_runs_the_dense_recursion(rng):
    base = model_of(SETS[1])
    r = base.measurement_noise.copy()
    r[0, 1] = r[1, 0] = 0.3 * np.sqrt(r[0, 0] * r[1, 1])  # correlated rows
    model = FilterModel(base.sensors, r, base.process_noise, base.sample_period)
    kf = KalmanFusion(model, freeze_tolerance=None)
    assert not kf.decoupled
    ref = KalmanFilter(dim_x=7, dim_z=len(model.rows))
    ref.F, ref.H, ref.R = np.eye(7), model.measurement_matrix, model.measurement_noise
    ref.Q, ref.x, ref.P = model.discrete_process_noise, np.zeros(7), \
        model.discrete_process_noise.copy()
    for z in measurements(model, rng, 200):
        ref.predict()
        ref.update(z)
        np.testing.assert_allclose(kf.update(z), ref.x, rtol=1e-9, atol=1e-12)


def test_bad_inputs_are_refused():
    model = model_of(SETS[0])
    with pytest.raises(FusionError, match="filter must be"):
        KalmanFusion(model, "extended")
    with pytest.raises(FusionError, match="measurement noise has shape"):
        FilterModel(("lower", "wrist"), np.eye(15), np.ones(7), 1e-3)
    with pytest.raises(FusionError, match="process noise"):
        FilterModel(("lower", "wrist"), np.eye(12), -np.ones(7), 1e-3)
    with pytest.raises(FusionError, match="sample period"):
        FilterModel(("lower", "wrist"), np.eye(12), np.ones(7), 0.0)
    bad = FilterModel(("lower", "wrist"), -np.eye(12), np.ones(7), 1e-3)
    with pytest.raises(FusionError):
        KalmanFusion(bad).update(np.zeros(12))
