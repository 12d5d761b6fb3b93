"""The handle trial (exo_sim.handle) on the Franka Panda, checked against independent
references: pinocchio's ABA and energies for the plant, its external-force ABA and the
body-frame Jacobian for Γ = Jᵀ F, the minimum-jerk formula, and a quasi-static
equilibrium (eq. 15 settled against the hand's spring, solved by scipy) for the path
error predicted before the trial runs."""

from __future__ import annotations

import dataclasses

import json
import subprocess
import sys

import numpy as np
import pinocchio as pin
import pytest
import scipy.optimize

from conftest import CONFIG
from exo_bringup.cycle import node_values
from exo_fusion.kinematics import ArmKinematics
from exo_fusion.params import load_config, read_parameter_file, validate
from exo_sim import handle
from exo_sim.handle import (
    CORNERS, HAND_STIFFNESS, Hand, HandlePlant, reach_path, rest_orientation,
    run_handle_trial, start_posture)

PANDA = CONFIG / "panda.yaml"
JOINT_TORQUES = [f"t{i}" for i in range(1, 8)]


@pytest.fixture(scope="module")
def panda():
    config = load_config(PANDA)
    arm = ArmKinematics(arm=config.arm)
    frame = arm.frame_ids["ft"]
    rotation = rest_orientation(arm, config.rest_posture, frame)
    return config, arm, frame, rotation


@pytest.fixture(scope="module")
def values():
    return node_values(PANDA)


def _config(sensors=None, compensate=True):
    v = read_parameter_file(PANDA)
    if sensors is not None:
        v["sensors"] = sensors
    v["compensate"] = compensate
    return validate(v)


# --- the task -------------------------------------------------------------------------

def test_the_reaches_are_minimum_jerk_between_the_corners(panda):
    """Each reach starts and ends at rest on its waypoints, peaks at 1.875 D/T halfway
    (Flash & Hogan 1985), lasts 1.2-1.4 s; four reaches close the loop."""
    _, _, _, rotation = panda
    path = reach_path(rotation, np.random.default_rng(3), segments=4)
    np.testing.assert_allclose(path.waypoints[-1], path.waypoints[0])  # a closed loop
    assert np.all((path.durations >= 1.2 - 1e-12) & (path.durations <= 1.4 + 1e-12))
    for i, (t0, d) in enumerate(zip(path.starts, path.durations)):
        x, v = path.at(np.array([t0, t0 + d, t0 + d / 2]))
        np.testing.assert_allclose(x[0], path.waypoints[i], atol=1e-12)
        np.testing.assert_allclose(x[1], path.waypoints[i + 1], atol=1e-12)
        np.testing.assert_allclose(v[:2], 0.0, atol=1e-12)
        step = path.waypoints[i + 1] - path.waypoints[i]
        np.testing.assert_allclose(v[2], 1.875 * step / d, rtol=1e-12)
        # ẋ_d is the derivative of x_d (central differences).
        t = t0 + 0.3 * d
        xp, _ = path.at(np.array([t + 1e-6]))
        xm, _ = path.at(np.array([t - 1e-6]))
        np.testing.assert_allclose(path.at(np.array([t]))[1][0], (xp - xm)[0] / 2e-6,
                                   atol=1e-6)
    ideal = reach_path(rotation, None, segments=4)
    np.testing.assert_allclose(ideal.waypoints[:4], CORNERS)
    # The seed moves each landing by millimetres, not more.
    assert 0 < np.abs(path.waypoints[:4] - CORNERS).max() < 0.03


def test_the_path_stays_inside_the_joint_limits(panda):
    config, arm, frame, rotation = panda
    path = reach_path(rotation, np.random.default_rng(1), segments=4)
    start = start_posture(arm, config.rest_posture, frame, path)
    postures = handle.check_reach(arm, frame, path, start)
    assert np.all(postures >= arm.lower_limits + handle.LIMIT_MARGIN - 1e-12)
    assert np.all(postures <= arm.upper_limits - handle.LIMIT_MARGIN + 1e-12)
    data = arm.model.createData()
    pin.framesForwardKinematics(arm.model, data, start)
    np.testing.assert_allclose(data.oMf[frame].translation, path.waypoints[0], atol=1e-7)
    np.testing.assert_allclose(data.oMf[frame].rotation, rotation, atol=1e-7)


# --- the plant ------------------------------------------------------------------------

def _plant(panda, hand=Hand(), viscous=0.0, noise=0.0, q=None, path=None):
    config, arm, frame, rotation = panda
    path = path or reach_path(rotation, None, segments=4)
    start = start_posture(arm, config.rest_posture, frame, path) if q is None else q
    p = HandlePlant(arm, config, path, start, seed=0, noise=noise, viscous=viscous, hand=hand)
    p.released = True
    return p


def _fall(panda, config, steps):
    """The unpowered, frictionless, hand-free plant of ``config``'s sample period from a
    posture that 0.25 s of fall takes to no stop: (plant, each period's T + V [J])."""
    _, arm, frame, rotation = panda
    q0 = np.array([0.0, 0.3, 0.0, -1.5, 0.0, 1.8, 0.8])
    p = HandlePlant(arm, config, reach_path(rotation, None, 4), q0, 0, noise=0.0,
                    viscous=0.0, hand=None)
    p.released = True
    data = arm.model.createData()
    energies = [p.energy()]
    dt = config.sample_period
    for _ in range(steps):
        q, v = p.q.copy(), p.v.copy()
        p.measure()
        p.advance(np.zeros(7))
        v1 = v + dt * pin.aba(arm.model, data, q, v, np.zeros(7))
        np.testing.assert_allclose(p.v, v1, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(p.q, q + dt * v1, rtol=1e-12, atol=1e-12)
        energies.append(p.energy())
    assert np.all(p.q > arm.lower_limits) and np.all(p.q < arm.upper_limits)  # no stop hit
    return p, np.array(energies)


def test_the_unpowered_arm_falls_as_aba_says_and_keeps_its_energy(panda):
    """Zero drive torque, the hand detached, no friction: each period is semi-implicit
    Euler of pinocchio's ABA (computed here on its own Data), and T + V is kept to the
    method's first-order error: under 0.5 % of the potential energy lost in 0.25 s, and
    halved with half the period (0.5 ms)."""
    config, arm, _, _ = panda
    p, energies = _fall(panda, config, 250)
    data = arm.model.createData()
    fallen = energies[0] - float(pin.computePotentialEnergy(arm.model, data, p.q))
    assert fallen > 5.0  # [J] it did fall
    error = np.abs(energies - energies[0]).max()
    assert error < 5e-3 * fallen, (error, fallen)
    _, fine = _fall(panda, validate({**read_parameter_file(PANDA), "sample_period": 5e-4}),
                    500)
    assert np.abs(fine - fine[0]).max() == pytest.approx(error / 2, rel=0.1)


def _work_balance(panda, config, torque, seconds=0.2):
    """(ΔE, the work of τ_J) [J] over ``seconds`` from the rest posture, viscous friction
    0.5 N·m·s/rad, the hand detached: ΔE summed per period, the work as Δt q̇ᵀ τ_J at the
    period's mid velocity (finite differences of the energy against its rate)."""
    _, arm, _, rotation = panda
    p = HandlePlant(arm, config, reach_path(rotation, None, 4), np.array(config.rest_posture),
                    0, noise=0.0, viscous=0.5, hand=None)
    p.released = True
    dt = config.sample_period
    work, change = 0.0, 0.0
    for _ in range(int(round(seconds / dt))):
        e0, v0 = p.energy(), p.v.copy()
        p.measure()
        p.advance(torque)
        np.testing.assert_allclose(p.link_torque, torque - 0.5 * v0, atol=1e-12)
        work += dt * float((v0 + p.v) / 2 @ p.link_torque)
        change += p.energy() - e0
    return change, work


def test_the_energy_changes_by_the_drives_work(panda, rng):
    """With drive torques and viscous friction the energy changes by τ_J's work (the
    friction's share included) to the integrator's first order: within 3 % in 0.2 s at
    1 ms, the mismatch halved at 0.5 ms."""
    config, arm, _, _ = panda
    torque = np.array(arm.gravity(np.array(config.rest_posture))) + rng.normal(0, 2.0, 7)
    change, work = _work_balance(panda, config, torque)
    assert abs(work) > 0.1 and abs(change - work) < 0.03 * abs(work), (change, work)
    fine = validate({**read_parameter_file(PANDA), "sample_period": 5e-4})
    change2, work2 = _work_balance(panda, fine, torque)
    assert abs(change2 - work2) == pytest.approx(abs(change - work) / 2, rel=0.15)


def test_the_ft_reading_is_the_hands_wrench_through_the_jacobian(panda, rng):
    """The handle held off its intended pose: Γ = Jᵀ F from the F/T reading through the
    stack's kinematics (body Jacobian, eqs. 1-2) equals the plant's interaction torque
    (world-aligned Jacobian), and pinocchio's ABA with the wrench as an external force on
    the flange's link gives the plant's acceleration."""
    config, arm, frame, _ = panda
    p = _plant(panda)
    p.q = p.q + rng.normal(0, 0.05, 7)
    p.v = rng.normal(0, 0.2, 7)
    p.k = 1200  # mid-path: the intent moves
    p.measure()
    assert np.linalg.norm(p.world_wrench[:3]) > 1.0
    gamma = arm.sensor_torques(p.q, ["ft"], [p.ft_reading])
    np.testing.assert_allclose(gamma, p.interaction, atol=1e-10)
    # The hand's impedance law itself, in base axes.
    x_d, v_d = p.intended()
    np.testing.assert_allclose(p.world_wrench[:3], HAND_STIFFNESS * (x_d - p.x)
                               + handle.HAND_DAMPING * (v_d - p.xdot), atol=1e-12)
    # ABA with the wrench on the parent joint (expressed in its frame).
    data = arm.model.createData()
    pin.forwardKinematics(arm.model, data, p.q)
    pin.updateFramePlacements(arm.model, data)
    joint = arm.model.frames[frame].parentJoint
    origin = data.oMf[frame].translation
    about_world = pin.Force(p.world_wrench[:3],
                            p.world_wrench[3:] + np.cross(origin, p.world_wrench[:3]))
    fext = pin.StdVec_Force()
    for j in range(arm.model.njoints):
        fext.append(data.oMi[j].actInv(about_world) if j == joint else pin.Force.Zero())
    tau = rng.normal(0, 1.0, 7)
    expected = pin.aba(arm.model, data, p.q, p.v, tau, fext).copy()
    v0 = p.v.copy()
    p.advance(tau)
    np.testing.assert_allclose((p.v - v0) / 1e-3, expected, rtol=1e-9, atol=1e-9)


def test_a_joint_torque_reading_is_what_the_link_dynamics_say(panda, rng):
    """τ_J = τ_d − f(q̇) closes M q̈ + C q̇ + g = τ_J + Γ (pinocchio's RNEA at the period's
    start, q̈ from the velocity step): what the stack's momentum observer inverts."""
    config, arm, _, _ = panda
    p = _plant(panda, viscous=0.3)
    p.v = rng.normal(0, 0.3, 7)
    p.k = 1500
    p.measure()
    q, v, gamma = p.q.copy(), p.v.copy(), p.interaction.copy()
    tau = np.array(arm.gravity(q)) + rng.normal(0, 3.0, 7)
    p.advance(tau)
    np.testing.assert_allclose(p.link_torque, tau - 0.3 * v, atol=1e-12)
    ddq = (p.v - v) / 1e-3
    data = arm.model.createData()
    lhs = pin.rnea(arm.model, data, q, v, ddq)
    np.testing.assert_allclose(lhs, p.link_torque + gamma, atol=1e-8)


def test_the_observer_reads_the_hands_torque_off_the_joint_torque_sensors(panda, rng):
    """The released arm under the drives' torques (gravity and a torque of their own)
    and the hand: fed each period's τ_J (the plant's link torque, no noise) with the
    exact state, the momentum observer's residual follows Jᵀ F through its first-order
    low pass (ṙ = K_O (Γ − r)); the gravity-only reading g − τ_J does not. The bound:
    the plant integrates at the observer's own period (semi-implicit Euler), whose
    momentum differs from the continuous one's by O(Δt) a step, which K_O multiplies
    (measured 0.043 N·m at worst, against 6.5 N·m for g − τ_J)."""
    from exo_fusion.observer import MomentumObserver

    config, arm, _, _ = panda
    p = _plant(panda, viscous=0.0)
    p.released = True
    observer = MomentumObserver(arm.model, 1e-3, config.observer_gain)
    expected, gravity_only, observed = np.zeros(7), [], []
    kdt = config.observer_gain * 1e-3  # the observer's law: implicit Euler of ṙ = K_O (Γ − r)
    for k in range(1000):
        p.measure()
        r = observer.update(p.q, p.v, p.link_torque)  # τ_J of the period just ended
        assert np.all((arm.lower_limits < p.q) & (p.q < arm.upper_limits))  # no hard stop
        if k > 200:
            observed.append(np.abs(r - expected).max())
            gravity_only.append(np.abs(np.array(arm.gravity(p.q)) - p.link_torque
                                       - p.interaction).max())
        expected = (expected + kdt * p.interaction) / (1 + kdt)  # Γ held over the period
        p.advance(np.array(arm.gravity(p.q)) + 0.5 * np.sin(0.01 * k + np.arange(7)))
    assert max(observed) < 0.1 < 1.0 < max(gravity_only), (max(observed), max(gravity_only))


# --- trials ---------------------------------------------------------------------------

def _quasi_static_error(panda, path, times) -> float:
    """The handle's mean distance from its intent if the stack were settled at each
    instant: eq. 15 at rest, θ = θ_0 + a Jᵀ F(θ), with F the hand's spring (the PD holds
    θ^ref, gravity compensated, Γ̂ = Γ). scipy's root finder on the fixed point."""
    config, arm, frame, _ = panda
    data = arm.model.createData()
    a, rest = np.array(config.gain), np.array(config.rest_posture)
    hand = Hand()
    x_d, _ = path.at(times)

    def wrench(q, target):
        pin.framesForwardKinematics(arm.model, data, q)
        m = data.oMf[frame]
        return m, hand.wrench(m.translation, np.zeros(3), m.rotation, np.zeros(3), target,
                              np.zeros(3), path.rotation)

    def residual(q, target):
        _, w = wrench(q, target)
        jac = pin.computeFrameJacobian(arm.model, data, q, frame, pin.LOCAL_WORLD_ALIGNED)
        return q - rest - a * (jac.T @ w)

    q = start_posture(arm, config.rest_posture, frame, path)
    errors = []
    for target in x_d:
        q = scipy.optimize.root(residual, q, args=(target,), tol=1e-12).x
        m, _ = wrench(q, target)
        errors.append(np.linalg.norm(m.translation - target))
    return float(np.mean(errors))


def test_the_full_set_tracks_the_interaction_and_the_handle_follows_the_hand(panda, values):
    """One lap, the full set. Predicted first:

    * the fused torque's error: the F/T's noise through J (σ_f 0.04-0.08 N at a
      0.3-0.6 m lever: 0.01-0.05 N·m) cut by the filter (K ≈ 0.12 a period: the s.d.
      × sqrt(K/(2−K)) = 0.25), plus its 8 ms lag on a Γ changing by about 2 N·m in a
      1.4 s reach (1.875 × 2 / 1.4 = 2.7 N·m/s peak: 0.02 N·m): RMS below 0.05 N·m a
      joint, and below 5 % of Γ's own RMS on J1-J4;
    * the path error: the quasi-static equilibrium of eq. 15's spring against the hand
      (scipy, above); the dynamics (the admittance's damping τ/a, the PD's lag) add a
      little: below 1.25 × that + 3 mm."""
    config, arm, _, rotation = panda
    seed = 4
    path = reach_path(rotation, np.random.default_rng([seed, 0]), segments=4)
    window = np.linspace(path.starts[0], path.starts[-1] + path.durations[-1], 60)
    predicted = _quasi_static_error(panda, path, window)
    assert 0.01 < predicted < 0.05  # [m] centimetres: a spring of 1/a per joint vs 300 N/m
    result = run_handle_trial(_config(), seed, segments=4, values=values, arm=arm)
    assert result.events == [] and result.sensors == tuple(config.sensors)
    error, scale = np.array(result.torque_error), np.array(result.interaction_rms)
    assert np.all(error < 0.05), error
    assert np.all(error[:4] < 0.05 * scale[:4]), (error, scale)
    assert result.path_error < 1.25 * predicted + 0.003, (result.path_error, predicted)
    # The hand does work on the robot (the admittance dissipates it): positive power,
    # the same at the F/T (the stack's tared wrench) as from the hand's side.
    assert result.power_exchange["hand"] > 0
    assert result.power_exchange["ft"] == pytest.approx(result.power_exchange["hand"],
                                                        rel=0.05)
    # The drives lift the arm: J2 and J4 carry its weight, 10-40 % of 87 N·m.
    stress = np.array(result.actuation_stress)
    assert np.all(stress < 50) and 10 < stress[1] < 40 and 10 < stress[3] < 40


def test_the_ft_and_j1_j4_torques_compensated_track_as_the_full_set(values, panda):
    """Eq. 24 keeps the full set's gain (exo tune: DC gain 1, same τ_f): the F/T carries
    J5-J7 alone, the estimate as good as the full set's (the same bound)."""
    _, arm, _, _ = panda
    result = run_handle_trial(_config(["t1", "t2", "t3", "t4", "ft"]), 4, segments=4,
                              values=values, arm=arm)
    assert np.all(np.array(result.torque_error) < 0.05), result.torque_error
    assert result.events == []


def test_joint_torques_only_follows_the_hand_through_the_observer(values, panda):
    """Joint torques only, compensated: the momentum observer takes the drives' own
    torque out of τ_J, and eq. 24 keeps the full set's DC gain, so the handle keeps the
    full set's path (the same quasi-static equilibrium, within 1 mm); the sensors' and
    the velocity's noise through the observer leave a fused torque error of tenths of
    a N·m (predicted below 0.5 N·m: 2 × the 0.25 s.d. of Γ̂ exo tune gives with the
    model error on J1, docs/arm-description.md) and raise the drives' effort.

    With the observer's lag long next to the loop the hand closes through eq. 15
    (K_O = 30 1/s, 33 ms), the same set is unstable: the drives chatter near their
    limits (docs/panda.md)."""
    config, arm, _, _ = panda
    full = run_handle_trial(_config(), 4, segments=2, values=values, arm=arm)
    mine = run_handle_trial(_config(JOINT_TORQUES), 4, segments=2, values=values, arm=arm)
    assert mine.sensors == tuple(JOINT_TORQUES) and "ft" not in mine.power_exchange
    assert mine.events == [] and abs(mine.path_error - full.path_error) < 1e-3
    assert np.all(np.array(mine.torque_error) < 0.5), mine.torque_error
    slow = dataclasses.replace(_config(JOINT_TORQUES), observer_gain=30.0)
    lagging = run_handle_trial(slow, 4, segments=2, values=values, arm=arm)
    assert np.mean(lagging.actuation_stress) > 2 * np.mean(mine.actuation_stress), (
        lagging.actuation_stress, mine.actuation_stress)


# --- the command line -----------------------------------------------------------------

def test_exo_sim_runs_the_pandas_handle_trial():
    # (without --fast it runs the node graph: tests/test_handle_graph.py)
    out = subprocess.run([sys.executable, "-m", "exo_tools.cli", "sim", str(PANDA),
                          "--segments", "1", "--seed", "3", "--json", "--fast"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stderr == "", out.stderr
    report = json.loads(out.stdout)
    assert report["handle_sensor"] == "ft" and report["seed"] == 3
    assert len(report["torque_error"]) == 7 and report["path_error_m"] < 0.05
    text = subprocess.run([sys.executable, "-m", "exo_tools.cli", "sim", str(PANDA),
                           "--segments", "1", "--fast", "--no-compensate"],
                          capture_output=True, text=True, timeout=120)
    assert text.returncode == 0 and text.stderr == "", text.stderr
    assert "uncompensated" in text.stdout and "handle path error" in text.stdout


@pytest.mark.parametrize("flags, words", [
    (["--fault", "ft@2"], "--fault: EXO-UL8's trial only"),
    (["--bag", "somewhere"], "--bag: EXO-UL8's trial only"),
    (["--segments", "17"], "--segments must be 1-16"),
])
def test_exo_sim_refuses_what_the_handle_trial_does_not_have(flags, words):
    out = subprocess.run([sys.executable, "-m", "exo_tools.cli", "sim", str(PANDA), *flags],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and words in out.stderr and out.stdout == ""
    assert len(out.stderr.strip().splitlines()) == 1
