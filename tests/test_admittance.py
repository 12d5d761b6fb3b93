"""Admittance model (eqs. 15-16) against scipy's zero-order-hold discretisation
and the analytic step response; the PD law's properties."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.signal

from exo_admittance.admittance import AdmittanceError, FirstOrderAdmittance
from exo_admittance.pd import PDController

TAU = np.array([0.1, 0.1, 0.1, 0.08, 0.06, 0.05, 0.05])
GAIN = np.array([0.5, 0.5, 0.6, 0.6, 1.5, 2.0, 2.0])
DT = 1e-3


def test_eq_16_is_the_zoh_discretisation_of_eq_15():
    model = FirstOrderAdmittance(TAU, GAIN, DT)
    for j in range(7):
        # τ θ̇ + θ = a Γ  ->  θ̇ = -θ/τ + (a/τ) Γ.
        ad, bd, *_ = scipy.signal.cont2discrete(
            (np.array([[-1 / TAU[j]]]), np.array([[GAIN[j] / TAU[j]]]), np.eye(1),
             np.zeros((1, 1))), DT, method="zoh")
        torque = np.zeros(7)
        torque[j] = 1.0
        model.reset(np.zeros(7))
        first = model.step(torque)[j]
        assert first == pytest.approx(bd[0, 0], rel=1e-12)
        model.reset(np.eye(7)[j])
        assert model.step(np.zeros(7))[j] == pytest.approx(ad[0, 0], rel=1e-12)


def test_constant_torque_gives_the_analytic_step_response(rng):
    model = FirstOrderAdmittance(TAU, GAIN, DT)
    torque = rng.normal(size=7)
    steps = 400
    for _ in range(steps):
        position = model.step(torque)
    t = steps * DT
    expected = GAIN * torque * (1 - np.exp(-t / TAU))
    np.testing.assert_allclose(position, expected, rtol=1e-10)
    # θ̇ from eq. 15 equals the derivative of the analytic response.
    np.testing.assert_allclose(model.velocity, GAIN * torque / TAU * np.exp(-t / TAU), rtol=1e-9)


def test_a_rest_posture_is_the_zoh_discretisation_of_the_anchored_spring(rng):
    """τ θ̇ + θ − θ_0 = a Γ̂: θ_0 enters as a second input (B = [a/τ, 1/τ]), against
    scipy's zero-order hold, then the analytic response from a start posture."""
    rest = rng.uniform(-1.0, 1.0, 7)
    model = FirstOrderAdmittance(TAU, GAIN, DT, rest=rest)
    start, torque = rng.uniform(-1.0, 1.0, 7), rng.normal(size=7)
    model.reset(start)
    position = model.step(torque).copy()
    for j in range(7):
        ad, bd, *_ = scipy.signal.cont2discrete(
            (np.array([[-1 / TAU[j]]]), np.array([[GAIN[j] / TAU[j], 1 / TAU[j]]]),
             np.eye(1), np.zeros((1, 2))), DT, method="zoh")
        expected = ad[0, 0] * start[j] + bd[0, 0] * torque[j] + bd[0, 1] * rest[j]
        assert position[j] == pytest.approx(expected, rel=1e-12, abs=1e-15)
    steps = 300
    for _ in range(steps - 1):
        position = model.step(torque)
    t, equilibrium = steps * DT, GAIN * torque + rest
    np.testing.assert_allclose(position, equilibrium + (start - equilibrium) * np.exp(-t / TAU),
                               rtol=1e-10)
    np.testing.assert_allclose(model.velocity, (equilibrium - position) / TAU, rtol=1e-12)
    # No torque: the reference goes to the rest posture; a new one carries θ^ref over.
    model.set_rest(np.zeros(7))
    np.testing.assert_array_equal(model.position, position)
    with pytest.raises(AdmittanceError, match="rest posture must be 7 finite"):
        model.set_rest([0.0] * 6)
    with pytest.raises(AdmittanceError, match="rest posture"):
        model.set_rest([np.nan] * 7)


def test_new_parameters_keep_the_reference():
    model = FirstOrderAdmittance(TAU, GAIN, DT)
    for _ in range(50):
        model.step(np.ones(7))
    before = model.position.copy()
    model.set_parameters(TAU * 2, GAIN * 3, DT)
    np.testing.assert_array_equal(model.position, before)


@pytest.mark.parametrize("tau, gain, dt, message", [
    (TAU * 0, GAIN, DT, "time_constant"),
    (TAU, -GAIN, DT, "gain"),
    (TAU, GAIN[:6], DT, "gain must have 7"),
    (TAU, np.full(7, np.nan), DT, "gain"),
    (TAU, GAIN, 0.0, "sample_period"),
])
def test_bad_admittance_parameters_are_refused(tau, gain, dt, message):
    with pytest.raises(AdmittanceError, match=message):
        FirstOrderAdmittance(tau, gain, dt)


def test_pd_law_properties(rng):
    pd = PDController(np.full(7, 100.0), np.full(7, 5.0), np.full(7, 2.0))
    zero = np.zeros(7)
    assert np.all(pd.torque(zero, zero, zero, zero) == 0)
    for _ in range(100):
        a, b, c, d = (rng.normal(scale=0.01, size=7) for _ in range(4))
        u = pd.torque(a, b, c, d).copy()
        assert np.all(np.abs(u) <= 2.0)
        # Inside the limit the law is linear in the errors (superposition).
        if np.all(np.abs(u) < 2.0):
            u1 = pd.torque(a, zero, c, zero).copy()
            u2 = pd.torque(zero, b, zero, d).copy()
            np.testing.assert_allclose(u, u1 + u2, atol=1e-12)
    big = pd.torque(np.full(7, 10.0), zero, zero, zero)
    np.testing.assert_array_equal(big, np.full(7, 2.0))
    # Pushes toward the reference: position error and torque share their sign.
    e = rng.normal(size=7) * 1e-3
    assert np.all(np.sign(pd.torque(e, zero, zero, zero)) == np.sign(e))
    with pytest.raises(AdmittanceError, match="torque_limit"):
        PDController(np.ones(7), np.ones(7), np.zeros(7))


def test_stop_at_limits_zeroes_only_the_velocity_past_a_limit():
    from exo_admittance.admittance import stop_at_limits

    lower, upper = np.array([0.0, 0.0, 0.0]), np.array([1.0, 1.0, 1.0])
    position = np.array([0.0, 1.0, 0.5])
    velocity = np.array([-0.3, 0.4, -0.2])
    stop_at_limits(velocity, position, lower, upper)
    np.testing.assert_array_equal(velocity, [0.0, 0.0, -0.2])
    velocity = np.array([0.3, -0.4, 0.2])  # away from the limits: kept
    np.testing.assert_array_equal(stop_at_limits(velocity, position, lower, upper), [0.3, -0.4, 0.2])


def test_the_stage_refuses_a_bad_rest_posture_and_changes_nothing():
    """``AdmittanceStage.set_parameters``: a rest posture of the wrong size or not finite
    is an AdmittanceError (it was a NameError: the class was not imported there)."""
    from exo_admittance.stages import AdmittanceStage

    stage = AdmittanceStage([0.1] * 3, [0.5] * 3, 1e-3, [1.0] * 3, np.full(3, -2.0),
                            np.full(3, 2.0), rest_posture=[0.1, 0.2, 0.3])
    for bad in ([0.0, 0.0], [0.0, np.nan, 0.0]):
        with pytest.raises(AdmittanceError, match="rest_posture must be 3 finite values"):
            stage.set_parameters(gain=[9.0] * 3, rest_posture=bad)
    np.testing.assert_array_equal(stage.model.gain, [0.5] * 3)  # nothing changed
