"""Any arm through the fusion: the 4-joint chain of tests/arms.py (two F/T sensors) and
the Franka Panda (example-robot-data's URDF, seven joint torque sensors and a flange
F/T), checked against independent references (filterpy, finite differences of
pinocchio's placements and potential energy, scipy's Riccati solver)."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import scipy.linalg
from filterpy.kalman import KalmanFilter

from arms import FOUR_JOINTS, chain_urdf, four_joint_arm
from conftest import CONFIG
from exo_fusion.compensation import dynamics_error
from exo_fusion.kalman import KalmanFusion, steady_state
from exo_fusion.kinematics import ArmKinematics
from exo_fusion.params import ParameterError, load_config, validate
from exo_fusion.sensors import InfeasibleSensorSetError
from exo_fusion.stage import FusionStage

PANDA = CONFIG / "panda.yaml"


@pytest.fixture
def four(tmp_path: Path) -> dict:
    return four_joint_arm(tmp_path)


# --- the description sizes everything -----------------------------------------------

def test_the_four_joint_arm_sizes_the_filter(four):
    config = validate(four)
    model, full, base = config.build()
    assert config.arm.joints == FOUR_JOINTS and model is full
    assert model.measurement_matrix.shape == (6, 4)  # mid: j1-j2, tip: j1-j4 (eq. 6)
    assert [r for r in model.rows] == [("mid", 1), ("mid", 2), ("tip", 1), ("tip", 2),
                                       ("tip", 3), ("tip", 4)]
    assert base.gain.shape == (4, 6)


def test_a_reduced_set_of_the_four_joint_arm_keeps_the_feel(four):
    """Eq. 20 for {tip}: K̃∞ H_sub = K∞ H, checked with scipy's own Riccati solution of
    the compensated model (not the stack's steady_state)."""
    config = validate({**four, "sensors": ["tip"]})
    model, full, base = config.build()
    assert model.sensors == ("tip",)
    q_d = model.discrete_process_noise
    p = scipy.linalg.solve_discrete_are(np.eye(4), model.measurement_matrix.T, q_d,
                                        model.measurement_noise)
    h, r = model.measurement_matrix, model.measurement_noise
    gain = p @ h.T @ np.linalg.inv(h @ p @ h.T + r)
    np.testing.assert_allclose(gain @ h, base.gain @ full.measurement_matrix, atol=1e-12)
    assert dynamics_error(base, full, steady_state(model), model) < 1e-12
    # Without eq. 24 the feel is not kept.
    plain = validate({**four, "sensors": ["tip"], "compensate": False,
                      "uncompensated": "rows_removed"})
    m2, f2, b2 = plain.build()
    assert dynamics_error(b2, f2, steady_state(m2), m2) > 1e-3


def test_an_infeasible_set_of_the_four_joint_arm_names_the_unobserved_joints(four):
    with pytest.raises(InfeasibleSensorSetError,
                       match=r"joint\(s\) 3, 4: the tip sensor is required .*unobserved: j3, j4"):
        validate({**four, "sensors": ["mid"]})


def test_the_four_joint_filter_is_filterpys(four, rng):
    """Eqs. 8-13 on the 4-joint arm against filterpy's KalmanFilter, step by step."""
    model = validate(four).build()[0]
    fusion = KalmanFusion(model, "time_varying", freeze_tolerance=None)
    kf = KalmanFilter(dim_x=4, dim_z=6)
    kf.x = np.zeros((4, 1))
    kf.F, kf.H = np.eye(4), model.measurement_matrix
    kf.Q, kf.R = model.discrete_process_noise, model.measurement_noise
    kf.P = model.discrete_process_noise.copy()
    truth = np.array([1.0, -0.5, 0.3, 0.2])
    for _ in range(200):
        z = model.measurement_matrix @ truth + rng.normal(0, 0.05, 6)
        kf.predict()
        kf.update(z.reshape(-1, 1))
        np.testing.assert_allclose(fusion.update(z), kf.x.ravel(), rtol=1e-9, atol=1e-12)


# --- kinematics of another arm ------------------------------------------------------

def _placement(model: pin.Model, frame: int, q: np.ndarray) -> pin.SE3:
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    return data.oMf[frame]


def test_the_four_joint_sensor_torques_are_the_virtual_work_of_the_wrench(four, rng):
    """Γ_s = J_sᵀ F_s (eqs. 1-2) against finite differences: the body twist of the sensor
    frame per joint, from placements alone (pin.log6 of the relative motion)."""
    config = validate(four)
    arm = ArmKinematics(arm=config.arm)
    assert arm.joint_names == list(FOUR_JOINTS) and arm.model.nq == 4  # fingers locked
    for _ in range(5):
        q = rng.uniform(-1.5, 1.5, 4)
        wrench = rng.normal(0, 1, 6)
        for sensor, n in (("mid", 2), ("tip", 4)):
            fid = arm.frame_ids[sensor]
            g0 = _placement(arm.model, fid, q)
            expected = np.zeros(4)
            for j in range(4):
                dq = np.zeros(4)
                dq[j] = 1e-6
                twist = pin.log6(g0.inverse() * _placement(arm.model, fid, q + dq)).vector
                expected[j] = (twist / 1e-6) @ wrench  # body twist [v; ω] · [f; τ]
            got = arm.sensor_torques(q, [sensor], [wrench])
            np.testing.assert_allclose(got, expected[:n], atol=1e-5)


def _torque_chain(tmp_path: Path) -> tuple:
    path = tmp_path / "chain.urdf"
    path.write_text(chain_urdf(4), encoding="utf-8")
    config = validate({"urdf": str(path), "joint_names": list(FOUR_JOINTS),
                       "arm_sensors": ["tip=wrench@tip_ft"] + [
                           f"t{j}=joint_torque@j{j}" for j in range(1, 5)],
                       "sensors": ["t1", "t2", "t3", "t4"],
                       "noise.tip": [1e-2] * 4, **{f"noise.t{j}": [1e-2] for j in range(1, 5)}})
    return config, ArmKinematics(arm=config.arm)


def test_the_observer_at_rest_is_gravity_less_the_reading(tmp_path, rng):
    """Held still (θ̇ = 0), the momentum observer's residual settles on g(θ) − τ_J; g from
    the finite differences of pinocchio's potential energy (an independent path)."""
    from exo_fusion.observer import MomentumObserver

    config, arm = _torque_chain(tmp_path)
    data = arm.model.createData()
    q = rng.uniform(-1.5, 1.5, 4)
    gravity = np.zeros(4)
    for j in range(4):
        dq = np.zeros(4)
        dq[j] = 1e-6
        gravity[j] = (pin.computePotentialEnergy(arm.model, data, q + dq)
                      - pin.computePotentialEnergy(arm.model, data, q - dq)) / 2e-6
    operator = np.array([0.7, -0.3, 0.2, 0.05])  # [N·m] on j1-j4
    observer = MomentumObserver(arm.model, 1e-3, 30.0)
    for _ in range(1000):  # 30 time constants
        r = observer.update(q, np.zeros(4), gravity - operator)
    np.testing.assert_allclose(r, operator, atol=1e-6)


def test_the_observer_tracks_the_operator_while_the_drives_move_the_arm(tmp_path, rng):
    """The chain moved by its drives (a torque of their own, large next to the operator's)
    under pin.aba at 50 kHz: sampled at 1 kHz, the residual follows the operator's torque
    as ṙ = K_O (Γ − r) says, and the drives' torque does not leak into it (what gravity
    alone, g − τ_J, would not give)."""
    from exo_fusion.observer import MomentumObserver

    config, arm = _torque_chain(tmp_path)
    model, data = arm.model, arm.model.createData()
    gain, dt, sub = 30.0, 1e-3, 50
    observer = MomentumObserver(model, dt, gain)
    q, v = np.array([0.2, -0.3, 0.4, 0.1]), np.zeros(4)
    expected = np.zeros(4)  # Γ through the observer's first-order low pass
    worst_gravity_only = 0.0
    drive, operator = np.zeros(4), np.zeros(4)  # held over the period just ended
    for k in range(3000):
        # The sensors measured the period just ended (its drive torque).
        r = observer.update(q, v, drive)
        if k:
            # The observer's discrete law (implicit Euler of ṙ = K_O (Γ − r)).
            expected = (expected + gain * dt * operator) / (1 + gain * dt)
        if k > 300:
            np.testing.assert_allclose(r, expected, atol=0.01)
            worst_gravity_only = max(worst_gravity_only, float(np.max(np.abs(
                np.array(pin.computeGeneralizedGravity(model, data, q)) - drive - operator))))
        t = k * dt  # the next period's torques, held over it
        operator = np.array([0.5, -0.4, 0.3, 0.1]) * np.sin(2 * np.pi * 0.5 * t)
        drive = np.array(pin.computeGeneralizedGravity(model, data, q)) + 2.0 * np.sin(
            2 * np.pi * np.array([1.0, 1.3, 1.7, 2.1]) * t)
        for _ in range(sub):  # the arm under the drives' and the operator's torques
            a = pin.aba(model, data, q, v, drive + operator)
            v = v + (dt / sub) * a
            q = q + (dt / sub) * v
    assert worst_gravity_only > 1.0  # the drives' own torque, which the observer removes


def _noisy(w: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A sample with a sensor's noise (identical samples in a row are a frozen sensor)."""
    return w + rng.normal(0.0, 1e-9, 6)


def test_the_four_joint_stage_fuses_a_constant_wrench(four, rng):
    """The per-cycle stage (health, eqs. 1-2, 8-14, eq. 28's clamp at the URDF's limits)
    on the 4-joint arm: a constant wrench at the tip and none at mid settle Γ̂ on the
    tip's J_tipᵀ F weighted with mid's zero reading (eqs. 25-26)."""
    config = validate(four)
    stage = FusionStage(config)
    q = np.array([0.2, -0.4, 0.5, 0.1])
    wrench = {"mid": np.zeros(6), "tip": np.array([0.5, -0.3, 0.2, 0.05, 0.02, -0.01])}
    for k in range(3000):
        stamp = k * 1_000_000
        for s, w in wrench.items():
            stage.sample(s, stamp, _noisy(w, rng))
        gamma = stage.cycle(stamp, q)
    assert stage.state == "run" and gamma.shape == (4,)
    tip = stage.arm.sensor_torques(q, ["tip"], [wrench["tip"]])
    r = config.build()[0].measurement_noise.diagonal()
    weight = (1 / r[2:4]) / (1 / r[0:2] + 1 / r[2:4])  # tip's share of j1-j2
    np.testing.assert_allclose(gamma, np.concatenate([weight * tip[:2], tip[2:]]), rtol=1e-6)
    # Losing mid switches to the compensated {tip}: the estimate moves to J_tipᵀ F.
    for k in range(3000, 6000):
        stamp = k * 1_000_000
        stage.sample("tip", stamp, _noisy(wrench["tip"], rng))
        gamma = stage.cycle(stamp, q)
    assert stage.fusion.active == ("tip",)
    np.testing.assert_allclose(gamma, tip, rtol=1e-6)


# --- refusals at start-up, naming the parameter -------------------------------------

@pytest.mark.parametrize("change, parameter, words", [
    ({"urdf": "<robot"}, "urdf", "is not a file"),
    ({"joint_names": ["j1", "j2", "j9"]}, "joint_names", "'j9' is not a joint"),
    ({"joint_names": ["j2", "j1"]}, "joint_names", "does not follow"),
    ({"arm_sensors": ["mid=wrench@nowhere", "tip=wrench@tip_ft"]}, "arm_sensors",
     "frame 'nowhere' is not in"),
    ({"arm_sensors": ["tip=wrench@tip_ft", "t=joint_torque@finger_a"]}, "arm_sensors",
     "no controlled joint"),
    ({"gain": [0.5] * 7}, "gain", "gain"),
    ({"noise.tip": [1e-2] * 7}, "noise.tip", "noise.tip"),
    ({"sensors": ["mid"]}, "sensors", "j3, j4"),
])
def test_bad_descriptions_are_refused_naming_the_parameter(four, change, parameter, words):
    with pytest.raises((ParameterError, InfeasibleSensorSetError), match=words) as info:
        validate({**four, **change})
    assert str(info.value).startswith(parameter) or parameter == "sensors", str(info.value)


def test_a_urdf_that_does_not_parse_is_refused(tmp_path, four):
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='x'><link name='a'>", encoding="utf-8")
    with pytest.raises(ParameterError, match="urdf: the URDF does not parse"):
        validate({**four, "urdf": str(bad)})


# --- the Panda --------------------------------------------------------------------

def test_the_panda_from_its_package():
    """example-robot-data's URDF through package://: seven arm joints, the fingers
    locked, the flange F/T observing all seven, a torque sensor in each joint."""
    config = load_config(PANDA)
    arm = config.arm
    assert arm.n_joints == 7 and arm.joints[0] == "panda_joint1"
    assert arm.locked == {"panda_finger_joint1": 0.0, "panda_finger_joint2": 0.0}
    assert arm.observes["ft"] == tuple(range(7)) and arm.observes["t4"] == (3,)
    kin = ArmKinematics(arm=arm)
    assert kin.model.nq == 7
    np.testing.assert_allclose(kin.effort_limits, [87, 87, 87, 87, 12, 12, 12])


def test_exo_tune_on_the_panda_reports_each_set():
    out = subprocess.run([sys.executable, "-m", "exo_tools.cli", "tune", str(PANDA), "--json"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout)
    assert report["sensors"] == [f"t{i}" for i in range(1, 8)] + ["ft"]
    assert report["controllability_rank"] == 7
    sets = report["sets"]
    alone = sets["ft_alone"]
    assert not alone["feasible"] and "6-dimensional subspace of the 7" in alone["reason"]
    for name in ("joint_torques_only", "ft_and_j1_j4_torques"):
        entry = sets[name]
        assert entry["feasible"]
        # Eq. 24 keeps the full set's DC gain (1) and dynamics (eq. 20) ...
        np.testing.assert_allclose(entry["compensated"]["dc_gain"], 1.0, atol=1e-9)
        assert entry["compensated"]["dynamics_error"] < 1e-9
    # ... the paper's uncompensated reading loses gain on the joints of the absent rows:
    # all seven without the F/T, J5-J7 without their torque sensors.
    assert max(sets["joint_torques_only"]["zero_reading"]["dc_gain"]) < 0.05
    partial = sets["ft_and_j1_j4_torques"]["zero_reading"]["dc_gain"]
    np.testing.assert_allclose(partial[:4], 1.0, atol=1e-12)
    assert max(partial[4:]) < 1.0
    # Joint torques alone: only the model error's variance is left on J1-J4, so the
    # full set leans on the F/T there.
    shares = report["baseline_contributions"]
    assert all(shares["ft"][j] > 0.9 for j in range(4))


def test_exo_tune_text_on_the_panda_names_the_refused_set():
    out = subprocess.run([sys.executable, "-m", "exo_tools.cli", "tune", str(PANDA)],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "ft_alone: [ft]\n    refused: sensor set ['ft'] spans only a 6-dimensional" \
        in out.stdout


# --- the fusion node of another arm, over DDS ---------------------------------------

def _run_node(overrides: dict, publish, until, timeout: float = 20.0):
    """A fusion node in namespace ``other`` with ``overrides``; ``publish(peer, node, k)``
    sends cycle k's inputs; returns what ``until(outputs)`` accepted, or the outputs."""
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import JointState

    from conftest import spin_until
    from exo_fusion.fusion_node import FusionNode

    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = FusionNode(context=context, namespace="other", parameter_overrides=[
            Parameter(k, value=v) for k, v in overrides.items()])
        peer = Node("peer", context=context, namespace="other")
        out: list[JointState] = []
        peer.create_subscription(JointState, "fusion/joint_torques", out.append, 100)
        executor = EventsExecutor(context=context)
        executor.add_node(node)
        executor.add_node(peer)
        k = 0

        def step() -> bool:
            nonlocal k
            publish(peer, node, k)
            k += 1
            spin_until(executor, lambda: False, 0.002)
            return until(out)

        assert spin_until(executor, step, timeout), (node.rejected, len(out))
        return node, out
    finally:
        rclpy.shutdown(context=context)


def test_the_fusion_node_of_the_four_joint_arm(four, rng):
    from geometry_msgs.msg import WrenchStamped
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import JointState

    q = [0.2, -0.4, 0.5, 0.1]
    tip = np.array([0.5, -0.3, 0.2, 0.05, 0.02, -0.01])
    pubs: dict = {}

    def publish(peer, node, k):
        if not pubs:
            pubs["js"] = peer.create_publisher(JointState, "joint_states", qos_profile_sensor_data)
            for s in ("mid", "tip"):
                pubs[s] = peer.create_publisher(WrenchStamped, f"ft/{s}/wrench",
                                                qos_profile_sensor_data)
        stamp = peer.get_clock().now().to_msg()
        for s, frame, w in (("mid", "mid_ft", np.zeros(6)), ("tip", "tip_ft", tip)):
            msg = WrenchStamped()
            msg.header.stamp, msg.header.frame_id = stamp, frame
            v = w + rng.normal(0, 1e-9, 6)
            (msg.wrench.force.x, msg.wrench.force.y, msg.wrench.force.z,
             msg.wrench.torque.x, msg.wrench.torque.y, msg.wrench.torque.z) = v.tolist()
            pubs[s].publish(msg)
        js = JointState(name=list(FOUR_JOINTS), position=q)
        js.header.stamp = stamp
        pubs["js"].publish(js)

    node, out = _run_node(four, publish, lambda out: len(out) >= 20)
    assert list(out[-1].name) == list(FOUR_JOINTS) and len(out[-1].effort) == 4
    assert node.arm.n_joints == 4 and node.wrench_sensors == ("mid", "tip")
    # The filter runs on the given noise of this arm's sensors, not the defaults
    # (noise.mid/noise.tip are in no table but this arm's).
    assert node.stage.config.noise == {s: tuple(four[f"noise.{s}"]) for s in ("mid", "tip")}


def test_the_fusion_node_reads_the_pandas_joint_torque_sensors_from_joint_states(rng):
    """Joint torque sensors only: held still, the observer's residual of each reading
    (joint_states' effort, the drives' torque on the links) is the model's gravity
    torque less it, the interaction torque, fused alone (the F/T left out)."""
    from exo_fusion.params import read_parameter_file
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import JointState

    values = read_parameter_file(PANDA)
    values["sensors"] = [f"t{i}" for i in range(1, 8)]
    arm = ArmKinematics(arm=load_config(PANDA).arm)
    q = np.array([0.0, -0.7854, 0.0, -2.3562, 0.0, 1.5708, 0.7854])
    operator = np.array([1.0, -2.0, 0.5, 1.5, 0.2, -0.1, 0.05])  # [N·m]
    reading = np.array(arm.gravity(q)) - operator
    pubs: dict = {}

    def publish(peer, node, k):
        if not pubs:
            pubs["js"] = peer.create_publisher(JointState, "joint_states", qos_profile_sensor_data)
        js = JointState(name=list(arm.joint_names), position=q.tolist(), velocity=[0.0] * 7,
                        effort=(reading + rng.normal(0, 1e-9, 7)).tolist())
        js.header.stamp = peer.get_clock().now().to_msg()
        pubs["js"].publish(js)

    def settled(out) -> bool:
        return bool(out) and np.allclose(out[-1].effort, operator, atol=1e-3)

    node, out = _run_node(values, publish, settled, timeout=30.0)
    assert node.wrench_sensors == ("ft",) and list(out[-1].name) == list(arm.joint_names)
    # The file's noise of t1-t7 and its observer gain, which only the Panda's table has.
    assert node.stage.config.noise == {s: tuple(values[f"noise.{s}"]) for s in
                                       load_config(PANDA).arm.sensor_names}
    assert node.stage.observer.gain == values["observer_gain"] == 2500.0


# --- the one cycle (Procedure 1) of another arm -----------------------------------------

def test_the_control_cycle_of_the_four_joint_arm(four, rng):
    """Procedure 1's stages in order on the 4-joint arm: the F/T stages (tare), the
    fusion, the admittance (eq. 16) and the PD, then the drives' limit, each sized 4."""
    from arms import four_joint_drives
    from exo_bringup.cycle import ControlCycle

    config = validate(four)
    cycle = ControlCycle.build(config, {"joint_can": four_joint_drives()})
    assert set(cycle.ft) == {"mid", "tip"}
    q, dq = np.array([0.2, -0.4, 0.5, 0.1]), np.zeros(4)
    tip = np.array([0.5, -0.3, 0.2, 0.05, 0.02, -0.01])
    for k in range(200):  # at rest: the tare's samples
        for s in ("mid", "tip"):
            cycle.sample(s, k * 1_000_000, rng.normal(0, 1e-3, 6))
        torque = cycle.step(k * 1_000_000, q, dq)
    cycle.tare()
    for k in range(200, 2200):
        cycle.sample("mid", k * 1_000_000, rng.normal(0, 1e-3, 6))
        cycle.sample("tip", k * 1_000_000, tip + rng.normal(0, 1e-3, 6))
        torque = cycle.step(k * 1_000_000, q, dq)
    assert torque.shape == (4,) and cycle.gamma.shape == (4,)
    assert cycle.reference is not None and cycle.reference[0].shape == (4,)
    # Eq. 15 settled: θ_ref = θ_0 + a Γ̂ (the time constants are ≤ 0.1 s, 2 s ran).
    expected = np.array(config.rest_posture) + np.asarray(config.gain) * cycle.gamma
    np.testing.assert_allclose(cycle.reference[0], expected, atol=1e-3)


def test_the_noise_a_reduced_set_costs_is_the_filters_own(four, rng):
    """exo tune's s.d. of Γ̂ (a discrete Lyapunov equation) against the steady-state
    filter run on 100 000 samples of the sensors' noise (tip alone, compensated)."""
    from exo_fusion.tune import estimate_noise

    config = validate({**four, "sensors": ["tip"]})
    model = config.build()[0]
    steady = steady_state(model)
    predicted = estimate_noise(config, model, steady)
    r = np.array(config.noise["tip"])
    z = rng.normal(0.0, np.sqrt(r), (100_000, 4))
    a, k = steady.transition, steady.gain
    x, out = np.zeros(4), np.empty((100_000, 4))
    for i in range(z.shape[0]):
        x = a @ x + k @ z[i]
        out[i] = x
    np.testing.assert_allclose(out[1000:].std(axis=0), predicted, rtol=0.05)
    # The compensated set keeps the full set's feel, not its noise: tip alone is noisier.
    full = validate(four)
    m_full = full.build()[0]
    assert np.all(predicted[:2] > estimate_noise(full, m_full, steady_state(m_full))[:2])


def test_the_observer_integrates_over_the_periods_a_late_cycle_spans(tmp_path):
    """A cycle whose samples span two SYNC periods (the host lagged: JointFeedback.periods
    2) advances the integral by both: fed every other sample with periods=2, the residual
    settles on the operator's torque as fed every sample; with periods left at 1 it
    would read the missed period's momentum as a push."""
    from exo_fusion.observer import MomentumObserver

    config, arm = _torque_chain(tmp_path)
    model, data = arm.model, arm.model.createData()
    dt, sub = 1e-3, 20
    q, v = np.array([0.2, -0.3, 0.4, 0.1]), np.zeros(4)
    operator = np.array([0.5, -0.4, 0.3, 0.1])
    every, late, naive = (MomentumObserver(model, dt, 100.0) for _ in range(3))
    drive = np.array(pin.computeGeneralizedGravity(model, data, q))
    for k in range(400):
        # τ_J of the period just ended; the late host sees every other sample.
        every.update(q, v, drive)
        if k % 2 == 0:
            late.update(q, v, drive, periods=2 if k else 1)
            naive.update(q, v, drive)
        # The drives hold the arm against gravity (from the period's start) and the
        # operator's torque moves it: the momentum grows, and only the spanned periods'
        # integral accounts for it.
        drive = np.array(pin.computeGeneralizedGravity(model, data, q))
        for _ in range(sub):
            a = pin.aba(model, data, q, v, drive + operator)
            v = v + (dt / sub) * a
            q = q + (dt / sub) * v
    assert np.all((arm.lower_limits < q) & (q < arm.upper_limits))
    np.testing.assert_allclose(every.residual, operator, atol=0.02)
    np.testing.assert_allclose(late.residual, operator, atol=0.05)
    assert np.abs(naive.residual - operator).max() > 0.5



def test_the_observer_stays_stable_over_a_long_late_cycle(tmp_path):
    """At the Panda's K_O = 2500 1/s a cycle spanning 3 or 8 SYNC periods (the host or a
    bus thread lagged) must not make the residual ring: the implicit step
    r = K_O (p − I) / (1 + K_O span) is stable for any span (an explicit one diverges
    once K_O·span > 2)."""
    from exo_fusion.observer import MomentumObserver

    config, arm = _torque_chain(tmp_path)
    model, data = arm.model, arm.model.createData()
    q, v = np.array([0.2, -0.3, 0.4, 0.1]), np.zeros(4)
    operator = np.array([0.5, -0.4, 0.3, 0.1])
    observer = MomentumObserver(model, 1e-3, 2500.0)
    drive = np.array(pin.computeGeneralizedGravity(model, data, q))
    worst = 0.0
    for k in range(600):
        span = 8 if k == 300 else (3 if k % 5 == 0 else 1)
        for _ in range(span * 10):  # the arm over the span, held by the drives
            a = pin.aba(model, data, q, v, drive + operator)
            v = v + 1e-4 * a
            q = q + 1e-4 * v
        r = observer.update(q, v, drive, periods=span)
        drive = np.array(pin.computeGeneralizedGravity(model, data, q))
        if k > 20:
            worst = max(worst, float(np.abs(r - operator).max()))
    assert worst < 0.05, worst


# --- bags of another arm: exo report --params -------------------------------------------

def test_exo_report_of_a_panda_bag_from_its_parameter_file(tmp_path):
    """A Panda bag (its joint states moving, the flange F/T's wrench, fused torques):
    the power exchange at ft is ⟨F, v⟩ with v the flange's body twist from pinocchio's
    frame velocity (an independent path to J θ̇), and the stress is |Γ̂| over the URDF's
    effort limits (eq. 28's Table I is EXO-UL8's)."""
    from geometry_msgs.msg import WrenchStamped
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import JointState

    from exo_bag import BagWriter, cdr_bytes
    from exo_fusion.metrics import mean_power

    config = load_config(PANDA)
    arm = ArmKinematics(arm=config.arm)
    model, data = arm.model, arm.model.createData()
    fid = arm.frame_ids["ft"]
    q0 = np.array(config.rest_posture)
    wrench = np.array([2.0, -1.0, 3.0, 0.1, 0.05, -0.02])
    gamma = np.array([1.0, -2.0, 0.5, 3.0, 0.2, -0.1, 0.05])
    bag, times, power = tmp_path / "panda_bag", [], []
    with BagWriter(bag) as w:
        js = w.add_topic("/panda/joint_states", "sensor_msgs/msg/JointState",
                         [qos_profile_sensor_data])
        ft = w.add_topic("/panda/ft/ft/wrench", "geometry_msgs/msg/WrenchStamped",
                         [qos_profile_sensor_data])
        fused = w.add_topic("/panda/fusion/joint_torques", "sensor_msgs/msg/JointState",
                            [qos_profile_sensor_data])
        for k in range(200):
            t = k * 1e-3
            q = q0 + 0.1 * np.sin(2 * np.pi * t + np.arange(7))
            dq = 0.2 * np.pi * np.cos(2 * np.pi * t + np.arange(7))
            stamp = (0, int(t * 1e9) + 1_000_000)
            m = WrenchStamped()
            m.header.stamp.sec, m.header.stamp.nanosec = stamp
            m.header.frame_id = "panda_link8"
            (m.wrench.force.x, m.wrench.force.y, m.wrench.force.z,
             m.wrench.torque.x, m.wrench.torque.y, m.wrench.torque.z) = wrench.tolist()
            w.write(ft, stamp[1], cdr_bytes(m))
            s = JointState(name=list(arm.joint_names), position=q.tolist(),
                           velocity=dq.tolist(), effort=[0.0] * 7)
            s.header.stamp.sec, s.header.stamp.nanosec = stamp
            w.write(js, stamp[1] + 1, cdr_bytes(s))
            g = JointState(name=list(arm.joint_names), effort=gamma.tolist())
            g.header.stamp.sec, g.header.stamp.nanosec = stamp
            w.write(fused, stamp[1] + 2, cdr_bytes(g))
            pin.forwardKinematics(model, data, q, dq)
            twist = pin.getFrameVelocity(model, data, fid, pin.LOCAL).vector
            times.append(stamp[1] * 1e-9)
            power.append(float(wrench @ twist))
    out = subprocess.run([sys.executable, "-m", "exo_tools.cli", "report", str(bag),
                          "--params", str(PANDA), "--json"], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    summary = json.loads(out.stdout)[str(bag)]
    assert list(summary["power_exchange"]) == ["ft"]
    np.testing.assert_allclose(summary["power_exchange"]["ft"],
                               mean_power(np.array(times), np.array(power)), rtol=1e-9)
    np.testing.assert_allclose(summary["actuation_stress"],
                               100 * np.abs(gamma) / [87, 87, 87, 87, 12, 12, 12], rtol=1e-9)
    # Without the file the bag is taken for EXO-UL8's, which has no ft sensor: refused.
    refused = subprocess.run([sys.executable, "-m", "exo_tools.cli", "report", str(bag)],
                             capture_output=True, text=True, timeout=120)
    assert refused.returncode == 2, refused.stderr
    assert "no /panda/ft/<sensor>/wrench topic" in refused.stderr, refused.stderr


def test_the_stage_reads_a_lost_joint_state_off_the_stamps(tmp_path):
    """Every other joint state lost on the way (stamps 2 ms apart, the non-composed
    fusion node's and replay's case): the stage derives periods = 2 from the stamps and
    the joint torque sensors' estimate still settles on the operator's torque."""
    config, arm = _torque_chain(tmp_path)
    config = dataclasses.replace(config, observer_gain=200.0)
    stage = FusionStage(config, arm=arm)
    model, data = arm.model, arm.model.createData()
    q, v = np.array([0.2, -0.3, 0.4, 0.1]), np.zeros(4)
    operator = np.array([0.5, -0.4, 0.3, 0.1])
    drive = np.array(pin.computeGeneralizedGravity(model, data, q))
    rng = np.random.default_rng(3)
    for k in range(1200):
        if k % 2 == 0:  # what arrives
            effort = drive + rng.normal(0, 1e-9, 4)
            gamma = stage.cycle(k * 1_000_000, q, effort, v)
        drive = np.array(pin.computeGeneralizedGravity(model, data, q))
        for _ in range(10):
            a = pin.aba(model, data, q, v, drive + operator)
            v = v + 1e-4 * a
            q = q + 1e-4 * v
    assert stage.state == "run"
    np.testing.assert_allclose(gamma, operator, atol=0.03)
