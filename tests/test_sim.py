"""The simulated arm, operator and task (exo_sim), checked against independent references."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys

import numpy as np
import pinocchio as pin
import pytest

from conftest import CONFIG, REPO
from exo_fusion.metrics import NEGATIVE_LIMITS, POSITIVE_LIMITS
from exo_fusion.params import load_config
from exo_sim import plant, task
from exo_sim.trial import Models, run_trial


@pytest.fixture(scope="module")
def models() -> Models:
    return Models()


# --- the task -------------------------------------------------------------
def test_minimum_jerk_against_finite_differences():
    s = np.linspace(0.0, 1.0, 20001)
    p, dp, ddp = task.minimum_jerk(s)
    assert p[0] == 0.0 and p[-1] == pytest.approx(1.0)
    np.testing.assert_allclose(np.gradient(p, s)[1:-1], dp[1:-1], atol=1e-6)
    np.testing.assert_allclose(np.gradient(dp, s)[1:-1], ddp[1:-1], atol=1e-5)
    assert dp[0] == dp[-1] == 0.0 and abs(ddp[-1]) < 1e-9  # rest to rest


def test_markers_follow_the_paper():
    m = task.markers()
    assert m.shape == (9, 3)
    np.testing.assert_allclose(m[:, 1], task.PLANE_Y)
    assert m[:, 2].max() == pytest.approx(0.0)  # top row at shoulder height
    steps = np.linalg.norm(np.diff(m, axis=0), axis=1)
    np.testing.assert_allclose(steps, task.SPACING)  # serpentine: neighbours 15 cm apart


def test_hand_path_lands_on_the_waypoints_on_the_beat():
    hand = task.hand_path(np.random.default_rng(3))
    assert hand.starts.size == 16 and hand.duration == pytest.approx(16 * 2.0 + 2 * task.REST_TIME)
    ends = hand.starts + hand.durations
    np.testing.assert_allclose(ends, task.REST_TIME + 2.0 * np.arange(1, 17))  # metronome
    np.testing.assert_allclose(hand.position(ends), hand.waypoints[1:], atol=1e-12)
    assert np.all(hand.durations <= 2.0) and np.all(hand.durations >= 1.8)
    ideal = task.hand_path(None)
    assert np.max(np.abs(hand.waypoints - ideal.waypoints)) < 0.03  # variation, not a new task
    # The task's path closes: it ends where it began (no spring energy between its ends
    # in eq. 27's mean); a shortened one ends at another marker's own landing point.
    np.testing.assert_array_equal(hand.waypoints[-1], hand.waypoints[0])
    short = task.hand_path(np.random.default_rng(3), segments=8)
    assert np.linalg.norm(short.waypoints[-1] - short.waypoints[0]) > 0.1


def test_the_shipped_rest_posture_is_the_tasks_centre_marker_posture(arm):
    """config_a/b/c.yaml's rest_posture (the anchor of eq. 15's spring) is where the
    operator's inverse kinematics puts the arm at the task's centre marker."""
    from exo_fusion.params import load_config

    centre = task.InverseKinematics(arm).solve(task.markers()[4], task.NOMINAL, iterations=500)
    for name in ("config_a.yaml", "config_b.yaml", "config_c.yaml"):
        np.testing.assert_allclose(load_config(CONFIG / name).rest_posture, centre, atol=5e-4)


def test_the_operators_joint_path_ends_in_the_posture_it_began_in(arm):
    hand = task.hand_path(np.random.default_rng(5))
    path = task.joint_path(arm, hand)
    np.testing.assert_allclose(path(hand.duration)[0], path(0.0)[0], atol=1e-3)  # [rad]


def test_inverse_kinematics_reaches_every_marker_inside_the_limits(arm):
    ik = task.InverseKinematics(arm)
    data = arm.model.createData()
    frame = arm.model.getFrameId("pointer_tip")
    q = task.NOMINAL
    for target in task.markers():
        q = ik.solve(target, q, iterations=500)
        pin.framesForwardKinematics(arm.model, data, q)
        assert np.linalg.norm(data.oMf[frame].translation - target) < 1e-3
        assert np.all(q >= arm.lower_limits) and np.all(q <= arm.upper_limits)


def test_inverse_kinematics_refuses_an_unreachable_target(arm):
    with pytest.raises(task.TaskError, match="not reached"):
        task.InverseKinematics(arm).solve(np.array([0.0, 1.5, 0.0]), task.NOMINAL)


# --- the plant ---------------------------------------------------------------
def test_operator_arm_has_de_leva_masses_and_centres(arm):
    human = plant.human_model(arm)
    data = human.createData()
    q = np.zeros(7)
    segments = sum(f for f, _, _ in plant.DE_LEVA.values()) * plant.BODY_MASS
    assert pin.computeTotalMass(human) == pytest.approx(segments + 4 * 1e-3)  # 4 massless links
    pin.centerOfMass(human, data, q, True)  # per-subtree centres of mass (joint frames)
    com = {j: data.oMi[j].act(data.com[j]) for j in (5, 7)}  # in the world frame
    hand_mass = plant.DE_LEVA["hand"][0] * plant.BODY_MASS
    wrist_z = -0.5799
    assert com[7][2] == pytest.approx(wrist_z - 0.79 * plant.HAND_LENGTH, abs=2e-4)
    assert data.mass[7] == pytest.approx(hand_mass)  # the hand link alone
    # Forearm (elbow at -0.3023 m, 0.2776 m long) plus hand: the subtree of J5.
    fore = plant.DE_LEVA["forearm"][0] * plant.BODY_MASS
    fore_z = -0.3023 - 0.4574 * (-0.3023 - wrist_z)
    expected = (fore * fore_z + hand_mass * (wrist_z - 0.79 * plant.HAND_LENGTH)) / (fore + hand_mass)
    assert com[5][2] == pytest.approx(expected, abs=5e-4)


def test_gravity_feed_forward_is_the_gradient_of_potential_energy(arm, rng):
    model, data = arm.model, arm.model.createData()
    for _ in range(5):
        q = rng.uniform(arm.lower_limits, arm.upper_limits)
        g = arm.gravity(q).copy()
        fd = np.empty(7)
        for j in range(7):
            e = np.zeros(7)
            e[j] = 1e-6
            fd[j] = (pin.computePotentialEnergy(model, data, q + e)
                     - pin.computePotentialEnergy(model, data, q - e)) / 2e-6
        np.testing.assert_allclose(g, fd, atol=1e-5)


def _aligned_pair(arm, q_exo, q_human, v_exo=None, v_human=None):
    exo, human = plant.exo_model(arm), plant.human_model(arm)
    ed, hd = exo.createData(), human.createData()
    pin.forwardKinematics(exo, ed, q_exo, np.zeros(7) if v_exo is None else v_exo)
    pin.updateFramePlacements(exo, ed)
    pin.forwardKinematics(human, hd, q_human, np.zeros(7) if v_human is None else v_human)
    pin.updateFramePlacements(human, hd)
    return exo, human, ed, hd


def test_cuff_is_slack_when_aligned_and_springs_back_otherwise(arm):
    q = task.NOMINAL.copy()
    exo, human, ed, hd = _aligned_pair(arm, q, q)
    cuff = plant.Cuff(exo, human, "lower_ft", plant.CUFFS["lower"])
    np.testing.assert_allclose(cuff.wrench(ed, hd, exo, human), 0.0, atol=1e-9)
    q_h = q.copy()
    q_h[3] += 0.01  # the operator bends the elbow ahead of the exoskeleton
    exo, human, ed, hd = _aligned_pair(arm, q, q_h)
    w = cuff.wrench(ed, hd, exo, human)
    # The operator pulls the cuff along its own motion: positive work on the exo's
    # joint 4 (the sensor frame's Γ = Jᵀ F maps it onto a positive elbow torque).
    gamma = arm.sensor_torque(q, "lower", w)
    assert gamma[3] > 0.01
    # Newton's third law: the reaction on the operator, moved to the world frame,
    # cancels the action on the exoskeleton.
    action = ed.oMf[cuff.exo_frame].act(pin.Force(w))
    reaction = hd.oMi[cuff.human_joint].act(cuff.human_force(ed, hd, w))
    np.testing.assert_allclose(action.vector + reaction.vector, 0.0, atol=1e-9)


def test_detached_cuff_transmits_nothing(arm):
    q = task.NOMINAL.copy()
    exo, human, ed, hd = _aligned_pair(arm, q, q + 0.05)
    cuff = plant.Cuff(exo, human, "upper_ft", plant.CUFFS["upper"])
    cuff.attached = False
    assert not np.any(cuff.wrench(ed, hd, exo, human))


def test_mini40_readings_are_quantised_noisy_and_clipped():
    rng = np.random.default_rng(5)
    sensor = plant.ForceSensor(rng, 1.7, np.zeros(6))
    wrench = np.array([1.234, -0.5, 3.0, 0.01, 0.0, -0.02])
    reads = np.array([sensor.read(wrench) for _ in range(4000)])
    counts = reads / plant.MINI40_RESOLUTION
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-6)
    assert np.all(np.abs(reads.mean(axis=0) - wrench) <= 3 * plant.MINI40_RESOLUTION)
    sd = reads.std(axis=0) / plant.MINI40_RESOLUTION
    assert np.all((sd > 1.4) & (sd < 2.0))  # 1.7 resolutions, plus quantisation
    big = sensor.read(np.array([100.0, 0, -500.0, 5.0, 0, 0]))
    assert big[0] == pytest.approx(40.0) and big[2] == pytest.approx(-120.0)


def test_mini40s_read_together_as_each_alone():
    """ForceSensors gives each box's ForceSensor.read to the bit, across noise blocks,
    with the range clipping (the fast path reads its three boxes in one pass)."""
    def boxes():
        return [plant.ForceSensor(np.random.default_rng([9, i]), 1.2 + 0.4 * i,
                                  np.arange(6.0) * 0.01 * (i + 1)) for i in range(3)]
    alone, together = boxes(), plant.ForceSensors(boxes())
    wrenches = np.random.default_rng(4).normal(0.0, 30.0, (plant.NOISE_BLOCK + 50, 3, 6))
    for w in wrenches:
        expected = np.array([box.read(w[i]) for i, box in enumerate(alone)])
        assert np.array_equal(together.read(w), expected)


def test_operator_torques_stay_within_table_one():
    op = plant.Operator(0.001)
    q = np.zeros(7)
    for _ in range(2000):  # a large error the arm cannot close
        tau = op.torque(q, np.zeros(7), np.full(7, 2.0), np.zeros(7), np.zeros(7))
        assert np.all(tau <= POSITIVE_LIMITS + 1e-12) and np.all(tau >= -NEGATIVE_LIMITS - 1e-12)
    assert op.saturated
    integral = op.integral.copy()
    op.torque(q, np.zeros(7), np.full(7, 2.0), np.zeros(7), np.zeros(7))
    np.testing.assert_array_equal(op.integral, integral)  # anti-windup


# --- trials ------------------------------------------------------------------
def test_trial_is_deterministic_and_the_exoskeleton_follows_the_operator(models):
    config = load_config(CONFIG / "config_b.yaml")
    a = run_trial(models, config, seed=4, record=True, segments=2)
    b = run_trial(models, config, seed=4, record=False, segments=2)
    assert a.summary() == b.summary()
    assert set(a.power_exchange) == {"lower", "wrist"}  # the upper cuff is detached
    assert all(np.isfinite(v) for v in a.power_exchange.values())
    gap = np.linalg.norm(a.trace["pointer_exo"] - a.trace["pointer_human"], axis=1)
    assert gap.mean() < 0.01  # the admittance loop keeps the arm with its wearer
    assert a.path_error < 0.03  # and the operator does the task
    moved = np.ptp(a.trace["pointer_exo"], axis=0)
    assert np.max(moved) > 0.2  # two 15 cm moves


def test_compensation_changes_the_filter_not_the_operator(models):
    config = load_config(CONFIG / "config_c.yaml")
    comp = run_trial(models, config, seed=4, segments=1)
    unc = run_trial(models, dataclasses.replace(config, compensate=False), seed=4, segments=1)
    assert comp.power_exchange != unc.power_exchange
    assert comp.duration == unc.duration


def test_exo_sim_cli_prints_the_metrics_as_json():
    exo = REPO / ".venv" / "bin" / "exo"
    cmd = [str(exo)] if exo.exists() else [sys.executable, "-m", "exo_tools.cli"]
    out = subprocess.run(cmd + ["sim", str(CONFIG / "config_a.yaml"), "--seed", "2", "--json",
                                "--fast", "--segments", "1"],  # the output's shape
                         capture_output=True, text=True, timeout=240, check=True)
    data = json.loads(out.stdout)
    assert set(data["power_exchange"]) == {"upper", "lower", "wrist"}
    assert len(data["actuation_stress"]) == 7
    bad = subprocess.run(cmd + ["sim", str(CONFIG / "missing.yaml")], capture_output=True,
                         text=True, timeout=60)
    assert bad.returncode == 2 and "missing.yaml" in bad.stderr


@pytest.fixture(scope="module")
def two_trials() -> dict:
    """Every case, 2 trials of one move, the files' (constant) R: the report's test and
    the noise models' constant side (one run for both: the suite's time budget)."""
    from exo_sim.experiment import run_experiment

    return run_experiment(trials=2, segments=1, workers=2)


def test_experiment_writes_report_figures_and_results(tmp_path, two_trials):
    from exo_sim.experiment import CASES, write_outputs

    results = two_trials
    data = write_outputs(results, tmp_path)
    assert data["trials"] == 2 and set(data["cases"]) == set(CASES)
    tests = {"B/lower", "B/wrist", "C/upper", "C/wrist"}
    assert set(data["ttests"]) == tests and set(data["paired"]) == tests
    assert all(0.0 <= p <= 1.0 for p in data["ttests"].values())
    assert set(data["rows_removed"]["ttests"]) == set(data["rows_removed"]["paired"]) == tests
    for key, d in data["paired"].items():  # compensated minus uncompensated, per seed
        config, sensor = key.split("/")
        diff = [c - u for c, u in zip(data["cases"][f"{config}_compensated"]["power_exchange"]
                                      [sensor],
                                      data["cases"][f"{config}_uncompensated"]["power_exchange"]
                                      [sensor])]
        assert d["n"] == 2 and d["mean_difference"] == pytest.approx(np.mean(diff))
        assert d["ci95"][0] < d["mean_difference"] < d["ci95"][1] and 0.0 <= d["p"] <= 1.0
    assert json.loads((tmp_path / "results.json").read_text()) == json.loads(json.dumps(data))
    report = (tmp_path / "report.md").read_text()
    for figure in ("fig3_contributions", "fig5_joint1_torques", "fig6_paths",
                   "fig7_power_exchange", "fig8_actuation_stress"):
        png = tmp_path / f"{figure}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and figure in report
    assert "- B/lower: compensated" in report and "the paper" in report
    assert "## Compensated against rows removed" in report and "| d_z |" in report
    # It opens with the paper's claims against ours: 4 tests and 2 stress claims, per reading.
    opening = report.split("## Where the paper is reproduced")[1].split("## ")[0]
    assert report.index("## Where the paper is reproduced") < report.index("## Power exchange")
    assert opening.count("| Fig. 7, ") == 8 and opening.count("| Fig. 8, ") == 4
    for line in opening.splitlines():
        if line.startswith("| Fig.") and "| agrees |" not in line:
            assert line.rstrip(" |").split("|")[-1].strip(), line  # a reason where not


def test_paired_statistics_are_scipys_one_sample_test_of_the_differences():
    """Mean difference, 95 % CI, d_z and p against scipy's one-sample t-test of the
    per-seed differences (an independent route: d_z = t / sqrt(n))."""
    from scipy import stats

    from exo_sim.experiment import paired_difference

    rng = np.random.default_rng(4)
    a = rng.normal(10.0, 1.0, 10)
    b = a + rng.normal(0.4, 0.3, 10)
    got = paired_difference(a, b)
    ref = stats.ttest_1samp(a - b, 0.0)
    ci = ref.confidence_interval(0.95)
    assert got["n"] == 10 and got["mean_difference"] == pytest.approx(np.mean(a - b))
    assert got["ci95"] == pytest.approx([ci.low, ci.high])
    assert got["p"] == pytest.approx(ref.pvalue)
    assert got["d_z"] == pytest.approx(ref.statistic / np.sqrt(10))
    # Welch's unpaired test on the same numbers does not see the pairing.
    assert stats.ttest_ind(a, b, equal_var=False).pvalue > 10 * got["p"]
    # Undefined values are None, not NaN (results.json is JSON); unequal lengths refused.
    same = paired_difference([1.0, 2.0], [0.5, 1.5])
    assert same["mean_difference"] == pytest.approx(0.5) and same["p"] is None
    assert paired_difference([1.0], [2.0])["ci95"] is None
    with pytest.raises(ValueError, match="equal lengths"):
        paired_difference([1.0, 2.0], [1.0])


def test_experiment_compares_the_noise_models_on_the_same_seeds(tmp_path, two_trials):
    """--noise-model both's parts: the cases under R(θ) (the fusion's Γ̂ differs from
    the constant R's), compared per case and sensor, paired by seed, with predictions."""
    from exo_sim.experiment import (
        CASES,
        NOISE_CASES,
        case_config,
        noise_model_comparison,
        run_experiment,
        summary,
        write_outputs,
    )

    constant = two_trials  # the files' noise model is the constant R:
    assert {case_config(case).noise_model for case in CASES} == {"constant"}
    wrench = run_experiment(trials=2, segments=1, workers=2, noise_model="wrench")
    comparison = noise_model_comparison(constant, wrench)
    assert set(comparison) == set(NOISE_CASES)
    a = comparison["A"]
    assert set(a["power_exchange"]) == {"upper", "lower", "wrist"}
    for sensor, power in a["power_exchange"].items():
        diff = [w.power_exchange[sensor] - c.power_exchange[sensor]
                for w, c in zip(wrench["A"], constant["A"])]
        assert power["paired"]["mean_difference"] == pytest.approx(np.mean(diff))
        assert power["wrench"] != power["constant"]
    assert 0.5 < np.mean(a["predicted"]["damping_ratio"]) < 1.0  # R(θ): a faster filter
    assert max(a["predicted"]["filter_time_constant_wrench"][:3]) < \
        min(a["predicted"]["filter_time_constant_constant"][:3])  # the shoulder: faster
    data = write_outputs(constant, tmp_path, extra={
        "noise_models": {"wrench": summary(wrench)}, "noise_model_comparison": comparison})
    report = (tmp_path / "report.md").read_text()
    assert "## Constant R against the state-dependent R(θ)" in report
    assert report.count("| B_compensated | ") >= 3
    assert json.loads((tmp_path / "results.json").read_text())["noise_model_comparison"] == \
        json.loads(json.dumps(data["noise_model_comparison"]))
