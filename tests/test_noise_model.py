"""The state-dependent noise model R(θ) (noise_model: wrench) against independent references.

R_s(θ) is checked against the covariance of the literal eqs. 1-2 (spatial
Jacobian and adjoint, not the body Jacobian the fusion uses) for unit
wrenches; the per-cycle compensation against filterpy filters fed R̃ =
(Eᵀ R(θ)⁻¹ E)⁻¹ on the subset and R(θ) on the full set: K̃ H_sub = K H every
cycle, at random postures.
"""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

from exo_fusion.health import FaultTolerantFusion, HealthLimits
from exo_fusion.kinematics import ArmKinematics
from exo_fusion.noise_model import MINI40_RESOLUTION, WrenchNoise, compensated_covariance
from exo_fusion.params import ParameterError, validate
from exo_fusion.sensors import FULL_SET, measurement_matrix, measurement_rows
from exo_fusion.stage import FusionStage

DOFS = {"upper": 3, "lower": 5, "wrist": 7}


@pytest.fixture(scope="module")
def arm() -> ArmKinematics:
    return ArmKinematics()


def postures(arm: ArmKinematics, rng, n: int) -> np.ndarray:
    """Random postures inside the joint limits, moving smoothly enough for a filter."""
    start = rng.uniform(arm.lower_limits, arm.upper_limits) * 0.6
    steps = rng.normal(0.0, 0.02, size=(n, 7))
    return np.clip(start + np.cumsum(steps, axis=0), arm.lower_limits, arm.upper_limits)


def reference_r(arm: ArmKinematics, q: np.ndarray, config) -> np.ndarray:
    """R(θ) (15 × 15) from eqs. 1-2 as printed: Γ_s of each unit wrench, M Σ Mᵀ + ρ I."""
    blocks = []
    for sensor in FULL_SET:
        m = np.column_stack([arm.sensor_torque(q, sensor, e) for e in np.eye(6)])  # n_s × 6
        sigma = np.diag(config.wrench_noise[sensor])
        blocks.append(m @ sigma @ m.T + config.noise_floor * np.eye(DOFS[sensor]))
    r = np.zeros((15, 15))
    start = 0
    for b in blocks:
        r[start:start + len(b), start:start + len(b)] = b
        start += len(b)
    return r


def test_the_blocks_are_the_covariance_of_eqs_1_2(arm, rng):
    config = validate({"noise_model": "wrench"})
    noise = config.wrench_model()
    for q in postures(arm, rng, 20)[::4]:
        jac = np.zeros((3, 6, 7))
        arm.sensor_torques_padded(q, FULL_SET, [np.zeros(6)] * 3, np.zeros((3, 7)), jac)
        np.testing.assert_allclose(noise.full(jac), reference_r(arm, q, config),
                                   rtol=1e-10, atol=1e-18)


def test_the_floor_keeps_the_wrist_block_positive_definite(arm, rng):
    """Seven torques from a six-axis wrench: rank 6 without ρ, eigenvalues >= ρ with it."""
    config = validate({"noise_model": "wrench"})
    bare = WrenchNoise(config.wrench_noise, 1e-300)
    noise = config.wrench_model()
    for q in postures(arm, rng, 10)[::3]:
        jac = np.zeros((3, 6, 7))
        arm.sensor_torques_padded(q, FULL_SET, [np.zeros(6)] * 3, np.zeros((3, 7)), jac)
        wrist = bare.blocks(jac)[2]
        eig = np.linalg.eigvalsh(wrist)
        assert eig[0] < 1e-12 * eig[-1]  # singular: the swivel direction is unobserved
        assert np.linalg.matrix_rank(wrist, tol=1e-10 * eig[-1]) == 6
        floored = np.linalg.eigvalsh(noise.blocks(jac)[2])
        assert floored[0] >= config.noise_floor * (1 - 1e-9)


def test_the_default_wrench_noise_is_two_mini40_resolutions():
    """The datasheet's resolution (docs/reference/mini40.md: 1/100 N, 1/50 N, 1/4000 N·m)
    times 2 as the s.d."""
    config = validate({})
    sd = np.array([0.02, 0.02, 0.04, 0.0005, 0.0005, 0.0005])
    for sensor in FULL_SET:
        np.testing.assert_allclose(config.wrench_noise[sensor], sd ** 2, rtol=1e-12)
    np.testing.assert_allclose(MINI40_RESOLUTION * 2, sd)


def run_fusion(config, arm, qs, wrenches_of):
    """Γ̂ per cycle and R of each cycle from FaultTolerantFusion (the node's code)."""
    limits = HealthLimits(freeze_samples=0)
    fusion = FaultTolerantFusion(config, limits)
    out = []
    for k, q in enumerate(qs):
        stamp = (k + 1) * 1_000_000
        for s in config.sensors:
            fusion.sample(s, stamp, wrenches_of(k, s))
        assert fusion.cycle(stamp) == "run"
        gamma, _ = fusion.update(arm, q)
        out.append((gamma.copy(), fusion.measurement_noise))
    return out


def filterpy_filter(config, h, r):
    f = KalmanFilter(dim_x=7, dim_z=h.shape[0])
    qd = config.sample_period ** 2 * np.diag(config.process_noise)
    f.F, f.H, f.Q, f.P, f.R = np.eye(7), h, qd, qd.copy(), r
    return f


def measured(arm, q, sensors, wrenches):
    return np.concatenate([arm.sensor_torque(q, s, w) for s, w in zip(sensors, wrenches)])


@pytest.mark.parametrize("sensors", [("lower", "wrist"), ("upper", "wrist")])
def test_compensation_per_cycle_gives_the_full_sets_dynamics(sensors, arm, rng):
    """Eq. 20 per cycle with R(θ): K̃ H_sub = K H at every step, and the fusion's Γ̂ is the
    filter on z_sub with R̃ = (Eᵀ R⁻¹ E)⁻¹ (filterpy, R̃ formed explicitly)."""
    config = validate({"sensors": list(sensors), "noise_model": "wrench"})
    qs = postures(arm, rng, 150)
    wrench = rng.normal(size=(len(qs), 3, 6)) * [5, 5, 10, 0.3, 0.3, 0.3]
    slot = {s: i for i, s in enumerate(FULL_SET)}
    ours = run_fusion(config, arm, qs, lambda k, s: wrench[k, slot[s]])
    h_full, h_sub = measurement_matrix(FULL_SET), measurement_matrix(sensors)
    sub = filterpy_filter(config, h_sub, None)
    full = filterpy_filter(config, h_full, None)
    worst = 0.0
    for k, q in enumerate(qs):
        r = reference_r(arm, q, config)
        r_sub = compensated_covariance(r, sensors)
        z_sub = measured(arm, q, sensors, [wrench[k, slot[s]] for s in sensors])
        z_full = measured(arm, q, FULL_SET, [wrench[k, slot[s]] for s in FULL_SET])
        sub.predict()
        sub.update(z_sub, R=r_sub)
        full.predict()
        full.update(z_full, R=r)
        np.testing.assert_allclose(sub.K @ h_sub, full.K @ h_full, rtol=1e-7, atol=1e-10)
        np.testing.assert_allclose(sub.P, full.P, rtol=1e-7, atol=1e-16)
        worst = max(worst, float(np.max(np.abs(ours[k][0] - sub.x.ravel()))))
    assert worst < 1e-8, worst
    # R̃ is full (the remaining sensors' rows correlate), unlike the constant model's.
    assert np.max(np.abs(r_sub - np.diag(np.diag(r_sub)))) > 1e-3 * np.max(np.abs(r_sub))


@pytest.mark.parametrize("reading", ["zero_reading", "rows_removed"])
def test_the_uncompensated_readings_with_r_of_theta(reading, arm, rng):
    sensors = ("lower", "wrist")
    config = validate({"sensors": list(sensors), "noise_model": "wrench", "compensate": False,
                       "uncompensated": reading})
    qs = postures(arm, rng, 80)
    wrench = rng.normal(size=(len(qs), 3, 6)) * [5, 5, 10, 0.3, 0.3, 0.3]
    slot = {s: i for i, s in enumerate(FULL_SET)}
    ours = run_fusion(config, arm, qs, lambda k, s: wrench[k, slot[s]])
    rows = measurement_rows(FULL_SET)
    keep = [i for i, (s, _) in enumerate(rows) if s in sensors]
    h = measurement_matrix(FULL_SET) if reading == "zero_reading" else measurement_matrix(sensors)
    ref = filterpy_filter(config, h, None)
    for k, q in enumerate(qs):
        r = reference_r(arm, q, config)
        z = measured(arm, q, FULL_SET, [wrench[k, slot[s]] if s in sensors else np.zeros(6)
                                        for s in FULL_SET])
        if reading == "rows_removed":
            r, z = r[np.ix_(keep, keep)], z[keep]
        ref.predict()
        ref.update(z, R=r)
        np.testing.assert_allclose(ours[k][0], ref.x.ravel(), rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(ours[k][1], r, rtol=1e-9, atol=1e-18)


def test_noise_model_is_switched_live_with_the_estimate_and_covariance_kept(arm, rng):
    """A constant -> wrench change between two cycles (as ros2 param set does): the first
    step after it is the wrench model's step from the last Γ̂ and P (filterpy)."""
    constant = validate({})
    wrench = validate({"noise_model": "wrench"})
    stage = FusionStage(constant, HealthLimits(freeze_samples=0), arm=arm)
    q = postures(arm, rng, 1)[0]
    w = rng.normal(size=(3, 6))
    for k in range(1, 202):
        stamp = k * 1_000_000
        for i, s in enumerate(FULL_SET):
            stage.sample(s, stamp, w[i])
        if k == 201:
            before, covariance = stage.gamma.copy(), stage.fusion.filter.covariance
            stage.request(wrench)
        assert stage.cycle(stamp, q) is not None
    ref = filterpy_filter(wrench, measurement_matrix(FULL_SET), None)
    ref.x, ref.P = before.copy(), covariance
    ref.predict()
    ref.update(measured(arm, q, FULL_SET, list(w)), R=reference_r(arm, q, wrench))
    np.testing.assert_allclose(stage.gamma, ref.x, rtol=1e-9, atol=1e-12)
    assert stage.fusion.measurement_noise is not None
    assert stage.fusion.filter.mode == "time_varying" and not stage.fusion.filter.converged


def test_bad_values_are_refused_with_their_names():
    with pytest.raises(ParameterError, match="noise_model"):
        validate({"noise_model": "gaussian"})
    with pytest.raises(ParameterError, match="wrench_noise.wrist"):
        validate({"wrench_noise.wrist": [1e-4] * 5})
    with pytest.raises(ParameterError, match="noise_floor"):
        validate({"noise_floor": 0.0})
    with pytest.raises(ParameterError, match="needs filter time_varying"):
        validate({"noise_model": "wrench", "filter": "steady_state"}).build()
    # A floor the recursion cannot resolve next to the state covariance: refused before
    # it runs (a reviewer's ρ = 1e-20 left P indefinite after 5000 cycles).
    with pytest.raises(ParameterError, match="noise_floor .* too small"):
        validate({"noise_model": "wrench", "noise_floor": 1e-20}).build()
    validate({"noise_model": "wrench", "noise_floor": 1e-6}).build()


def test_exo_tunes_posture_analysis_of_a_steady_state_file(arm):
    """The R(θ) section of a file that runs the steady-state filter (constant R)."""
    from exo_fusion.tune import tune_report

    config = validate({"filter": "steady_state", "sensors": ["upper", "wrist"]})
    report = tune_report(config, arm, np.zeros(7) + 0.2)
    assert report["filter"] == "steady_state" and report["posture"]["rows"]


@pytest.mark.parametrize("sensors", [FULL_SET, ("lower", "wrist"), ("upper", "wrist")])
def test_contributions_of_a_full_r_are_the_steady_filters_dc_shares(sensors, arm, rng):
    """Fig. 3 with R(θ): each sensor's share of a joint is the DC gain of the steady-state
    filter (scipy's DARE with R(θ) frozen) from that sensor's rows of the joint."""
    from exo_fusion.compensation import contributions
    from exo_fusion.kalman import FilterModel, steady_state

    config = validate({"noise_model": "wrench"})
    q = postures(arm, rng, 1)[0]
    r = reference_r(arm, q, config)
    if sensors != FULL_SET:
        r = compensated_covariance(r, sensors)
    model = FilterModel(sensors, r, np.asarray(config.process_noise), config.sample_period)
    steady = steady_state(model)
    dc = np.linalg.solve(steady.gain @ model.measurement_matrix, steady.gain)  # z -> Γ̂ at DC
    shares = contributions(r, sensors)
    for joint in range(1, 8):
        expected = {s: sum(dc[joint - 1, i] for i, (ss, j) in enumerate(model.rows)
                           if ss == s and j == joint) for s in sensors if DOFS[s] >= joint}
        for s, value in expected.items():
            assert shares[s][joint - 1] == pytest.approx(value, abs=1e-9)
        assert sum(expected.values()) == pytest.approx(1.0, abs=1e-9)



def feed(fusion, arm, q, wrench, stamps, sensors=FULL_SET):
    """Samples of ``sensors`` and one cycle per stamp [ns]; the states seen."""
    states = []
    for stamp in stamps:
        for i, s in enumerate(FULL_SET):
            if s in sensors:
                fusion.sample(s, stamp, wrench[i])
        states.append(fusion.cycle(stamp))
        if states[-1] == "run":
            fusion.update(arm, q)
    return states


def test_a_lost_sensor_a_safe_state_and_a_reset_with_r_of_theta(arm, rng):
    """The health watch in wrench mode: the upper sensor lost -> the compensated subset's
    plan (its R, 15 rows of the full set's filter fed E z_sub); the wrist lost -> safe;
    reset -> running again with R(θ); then back to the constant model: decoupled again."""
    config = validate({"noise_model": "wrench"})
    limits = HealthLimits(timeout=0.005, recovery_time=10.0, freeze_samples=0)
    fusion = FaultTolerantFusion(config, limits)
    q = postures(arm, rng, 1)[0]
    w = rng.normal(size=(3, 6))
    ms = 1_000_000
    assert set(feed(fusion, arm, q, w, [k * ms for k in range(1, 50)])) == {"run"}
    feed(fusion, arm, q, w, [k * ms for k in range(50, 70)], ("lower", "wrist"))
    assert fusion.active == ("lower", "wrist")
    ref = filterpy_filter(config, measurement_matrix(("lower", "wrist")), None)
    r = fusion.measurement_noise
    assert r.shape == (15, 15)  # the full set's filter, the absent rows read their heirs
    np.testing.assert_allclose(r, reference_r(arm, q, config), rtol=1e-9, atol=1e-18)
    ref.x, ref.P = fusion.filter.estimate.copy(), fusion.filter.covariance
    stamp = 70 * ms
    for s in ("lower", "wrist"):
        fusion.sample(s, stamp, w[FULL_SET.index(s)])
    assert fusion.cycle(stamp) == "run"
    gamma, _ = fusion.update(arm, q)
    ref.predict()
    ref.update(measured(arm, q, ("lower", "wrist"), w[1:]),
               R=compensated_covariance(reference_r(arm, q, config), ("lower", "wrist")))
    np.testing.assert_allclose(gamma, ref.x.ravel(), rtol=1e-9, atol=1e-12)
    states = feed(fusion, arm, q, w, [k * ms for k in range(71, 90)], ("lower",))
    assert states[-1] == "safe" and "wrist" in fusion.safe
    refused = fusion.reset(89 * ms)  # the wrist still silent: refused, with the reason
    assert "still unsafe" in refused and "wrist" in refused
    feed(fusion, arm, q, w, [k * ms for k in range(90, 100)], ("lower", "wrist"))
    limits_ok = HealthLimits(timeout=0.005, recovery_time=0.0, freeze_samples=0)
    fusion.set_limits(limits_ok)
    feed(fusion, arm, q, w, [k * ms for k in range(100, 110)])
    assert fusion.reset(110 * ms) == ""
    assert set(feed(fusion, arm, q, w, [k * ms for k in range(110, 140)])) == {"run"}
    assert fusion.measurement_noise is not None and not fusion.safe
    fusion.reconfigure(validate({}))
    feed(fusion, arm, q, w, [k * ms for k in range(140, 150)])
    assert fusion.measurement_noise is None and fusion.filter.decoupled


@pytest.mark.parametrize("sensors, compensate", [(FULL_SET, True), (("lower", "wrist"), True),
                                                 (("lower", "wrist"), False)])
def test_the_prediction_at_a_posture_is_the_state_dependent_filter_held_there(
        sensors, compensate, arm, rng):
    """exo_fusion.predict with R(θ) frozen at a posture against the running fusion held
    at that posture: its DC gain (a constant operator torque, consistent sensors) and
    its time constant (the step's 63 % point)."""
    from exo_fusion.predict import predict

    config = validate({"sensors": list(sensors), "noise_model": "wrench",
                       "compensate": compensate})
    q = postures(arm, rng, 1)[0]
    predicted = predict(config, arm=arm, posture=q)
    # Wrenches whose torques are one Γ on every sensor's joints: the least-squares wrench
    # of each sensor for a common Γ (the wrist's 7 rows from 6 axes: Γ in its range).
    jac = np.zeros((3, 6, 7))
    arm.sensor_torques_padded(q, FULL_SET, [np.zeros(6)] * 3, np.zeros((3, 7)), jac)
    wrist = jac[2]
    gamma = wrist.T @ rng.normal(size=6)  # reachable by the wrist sensor exactly
    wrenches = []
    for i, s in enumerate(FULL_SET):
        n = DOFS[s]
        wrenches.append(np.linalg.lstsq(jac[i][:, :n].T, gamma[:n], rcond=None)[0])
    for i, s in enumerate(FULL_SET):
        np.testing.assert_allclose(jac[i][:, :DOFS[s]].T @ wrenches[i], gamma[:DOFS[s]],
                                   atol=1e-9)
    fusion = FaultTolerantFusion(config, HealthLimits(freeze_samples=0))
    for k in range(1, 401):
        for s in config.sensors:
            fusion.sample(s, k * 1_000_000, wrenches[FULL_SET.index(s)])
        assert fusion.cycle(k * 1_000_000) == "run"
        out, _ = fusion.update(arm, q)
    dc = np.asarray(predicted["dc_matrix"])  # with R(θ) the joints couple at DC
    np.testing.assert_allclose(out, dc @ gamma, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(predicted["dc_gain"], np.diag(dc))
    # τ_f comes from the DARE's K∞ with R(θ) frozen: the running filter's gain there.
    from exo_fusion.kalman import steady_state
    from exo_fusion.predict import posture_model

    model = posture_model(config, arm, q)
    steady = steady_state(model)
    gain = fusion.filter.gain
    if compensate and sensors != FULL_SET:  # the full set's filter on E z_sub: K̃ = K E
        from exo_fusion.compensation import selection_matrix

        gain = gain @ selection_matrix(sensors)
    np.testing.assert_allclose(gain, steady.gain, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(predicted["filter_time_constant"],
                               -config.sample_period / np.log(np.diag(steady.transition)))
    if compensate:  # eq. 20 per cycle: the full set's feel, so A's DC map, identity
        np.testing.assert_allclose(dc, np.eye(7), atol=1e-9)
