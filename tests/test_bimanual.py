"""Both arms: the mirrored geometry, the tasks, the object, and short bimanual trials.

References are independent of the code under test: pinocchio's forward
kinematics and RNEA (not the plant's force transform), a finite-difference
gradient of the object spring's energy, the single-arm trial (the bimanual
trial must run the same one cycle per arm), and the arms' independence when
nothing couples them.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pinocchio as pin
import pytest

from conftest import CONFIG
from exo_fusion.kinematics import ArmKinematics
from exo_fusion.params import load_config
from exo_sim.bimanual import (
    BASES,
    OBJECT_WIDTH,
    BimanualError,
    BimanualModels,
    ObjectCoupling,
    run_bimanual_trial,
    symmetry_index,
)
from exo_sim.bimanual_experiment import run_bimanual_experiment, write_outputs
from exo_sim.experiment import case_config
from exo_sim.task import MIRROR
from exo_sim.trial import Plant, run_trial

SEGMENTS = 1  # one move per trial: the machinery, not the statistics


@pytest.fixture(scope="module")
def models() -> BimanualModels:
    return BimanualModels()


def _pointer(arm: ArmKinematics, q: np.ndarray) -> np.ndarray:
    data = arm.model.createData()
    pin.framesForwardKinematics(arm.model, data, q)
    return data.oMf[arm.model.getFrameId("pointer_tip")].translation.copy()


def test_left_arm_is_the_mirror_image_of_the_right(models: BimanualModels) -> None:
    right, left = models.arms["right"].arm, models.arms["left"].arm
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = rng.uniform(right.lower_limits, right.upper_limits)
        assert np.allclose(_pointer(left, q), MIRROR @ _pointer(right, q), atol=1e-12)


@pytest.mark.parametrize("task", ["carry", "mirror"])
def test_each_hands_joint_path_reaches_its_intended_point(models: BimanualModels,
                                                          task: str) -> None:
    """Forward kinematics of each arm's q_d(t) puts its pointer on its hand path (the
    mirrored path reuses the right's angles: this checks that shortcut too)."""
    paths = models.paths(task, 3, SEGMENTS)
    t = np.linspace(0.0, paths["right"].hand.duration, 23)
    for side, path in paths.items():
        arm = models.arms[side].arm
        q, _ = path(t)
        tips = np.array([_pointer(arm, qi) for qi in q])
        assert np.max(np.linalg.norm(tips - path.hand.position(t), axis=1)) < 1e-3, side
    right, left = (paths[s].hand.position(t) + BASES[s] for s in ("right", "left"))
    if task == "carry":  # one rigid object: the hands one width apart, level, all the way
        assert np.allclose(right - left, [OBJECT_WIDTH, 0.0, 0.0], atol=1e-12)
    else:  # mirror images through the midline
        assert np.allclose(left, right @ MIRROR.T, atol=1e-12)
        # ...and the left arm's own single-arm task of that seed (its mirrored half)
        own = models.arms["left"].path(3, SEGMENTS)
        assert np.allclose(own.hand.position(t), paths["left"].hand.position(t), atol=1e-12)


def test_object_forces_are_the_springs_gradient_and_opposite() -> None:
    obj = ObjectCoupling(mass=0.0, damping=0.0)
    rng = np.random.default_rng(1)
    p_r, p_l = rng.normal(0, 0.1, 3), rng.normal(0, 0.1, 3)
    zero = np.zeros(3)

    def energy(pr: np.ndarray) -> float:
        stretch = (pr + BASES["right"]) - (p_l + BASES["left"]) - [OBJECT_WIDTH, 0, 0]
        return 0.5 * obj.stiffness * float(stretch @ stretch)

    h = 1e-6
    gradient = np.array([(energy(p_r + h * e) - energy(p_r - h * e)) / (2 * h)
                         for e in np.eye(3)])
    f_r, f_l, spring = obj.forces((p_r, zero), (p_l, zero))
    assert np.allclose(f_r, -gradient, rtol=1e-6, atol=1e-6)
    assert np.allclose(f_r + f_l, 0.0) and np.allclose(spring, f_r)
    heavy = ObjectCoupling(mass=2.0)
    f_r, f_l, _ = heavy.forces((p_r, zero), (p_l, zero))
    weight = f_r + f_l  # the spring cancels: the object's weight is all that is left
    assert np.allclose(weight, [0.0, 0.0, -2.0 * 9.81])


def test_hand_force_enters_the_operators_dynamics_as_its_jacobian_transpose(
        models: BimanualModels) -> None:
    """RNEA with the plant's external forces differs from RNEA without by −Jᵀ f."""
    m = models.arms["left"]
    p = Plant(m, case_config("A"), 2, SEGMENTS, path=models.paths("mirror", 2, SEGMENTS)["left"])
    p.q_h = np.array([0.3, 0.8, 0.2, 1.1, 0.1, -0.2, 0.1])
    p.v_h = np.array([0.1, -0.2, 0.05, 0.3, 0.0, 0.1, -0.1])
    p.measure()
    base = [pin.Force(f) for f in p._fext]
    force = np.array([3.0, -2.0, 5.0])
    p.add_hand_force(force)
    human, data = m.human, m.human.createData()
    a = np.zeros(7)
    fext = pin.StdVec_Force()
    for f in p._fext:
        fext.append(f)
    without = pin.StdVec_Force()
    for f in base:
        without.append(f)
    tau = pin.rnea(human, data, p.q_h, p.v_h, a, fext) - pin.rnea(human, data, p.q_h, p.v_h,
                                                                    a, without)
    jac = pin.computeFrameJacobian(human, data, p.q_h, human.getFrameId("pointer_tip"),
                                   pin.LOCAL_WORLD_ALIGNED)[:3]
    assert np.allclose(tau, -jac.T @ force, atol=1e-9)


def test_symmetry_index() -> None:
    assert symmetry_index(2.0, 2.0) == 0.0
    assert symmetry_index(3.0, 1.0) == pytest.approx(100.0)
    assert symmetry_index(1.0, -1.0) == pytest.approx(200.0)
    assert symmetry_index(0.0, 0.0) is None


@pytest.fixture(scope="module")
def mixed_mirror() -> dict:
    """The mixed case on the mirrored reach, 2 trials of one move (seeds 5, 6), with A/A:
    the experiment's machinery, and its trials for the tests below."""
    return run_bimanual_experiment(2, seed=5, tasks=["mirror"], segments=SEGMENTS,
                                   cases=["A/A", "A/B_compensated", "A/B_uncompensated"],
                                   workers=2)


@pytest.fixture(scope="module")
def single(models: BimanualModels):
    """The single-arm trial of seed 5 (configuration A, one move)."""
    return run_trial(models.arms["right"], case_config("A"), 5, segments=SEGMENTS)


def test_mirror_trial_runs_the_single_arm_cycle_on_each_arm(mixed_mirror, single) -> None:
    """The right arm of the uncoupled mirrored reach is the single-arm trial of the same
    seed, to the last bit (one cycle, no second copy of it), and the left arm runs its
    own config: B's sensors only."""
    result = mixed_mirror["mirror"]["A/B_compensated"][0]
    assert result.seed == 5
    right, left = result.arms["right"], result.arms["left"]
    assert right.power_exchange == single.power_exchange
    assert right.actuation_stress == single.actuation_stress
    assert right.path_error == single.path_error
    assert set(left.power_exchange) == {"lower", "wrist"}
    assert result.object_force is None
    assert math.isfinite(result.symmetry()["power_wrist"])


PAIR = {"right": "config_a.yaml", "left": "config_b.yaml"}  # a mixed pair, A/B


@pytest.fixture(scope="module")
def carry(models: BimanualModels):
    """The mixed pair (right A, left B) carrying the object, seed 5, one move, recorded."""
    configs = {side: load_config(CONFIG / name) for side, name in PAIR.items()}
    return run_bimanual_trial(models, configs, 5, "carry", segments=SEGMENTS, record=True)


def test_carry_couples_the_hands_through_the_object(carry, single) -> None:
    # The right hand's intent is the single-arm trial's; the object changes what it feels.
    assert carry.arms["right"].power_exchange != single.power_exchange
    spring = carry.trace["object_spring"]
    # Held, not dropped or crushed: the spring force stays below the object's weight
    # times ten, and the hands stay within 2 cm of the object's width.
    assert 0.0 < carry.object_force < 10 * 0.5 * 9.81
    assert np.max(np.linalg.norm(spring, axis=1)) / 1000.0 < 0.02
    assert carry.arms["right"].path_error < 0.02 and carry.arms["left"].path_error < 0.02


#: Periods of the node graph's bimanual trial: the tare (500) and 0.7 s of the carried
#: object's motion. The glue, each period exactly; not the metrics (the fast path has
#: the whole task).
GRAPH_STEPS = 1200


def test_the_bimanual_graph_equals_the_fast_path_to_round_off(models: BimanualModels,
                                                              carry) -> None:
    """The mixed pair carrying the object through both arms' stacks, a process each
    (``exo_sim.bimanual_graph``): every period of both arms' stacks, DDS hops, RDT
    datagrams and CAN frames is the fast path's to round-off, the object's force between
    the hands too. The left stack must load the left URDF for this: the fast path's left
    arm runs on the left kinematics."""
    from exo_sim.bimanual_graph import run_bimanual_graph_trial

    params = {side: CONFIG / name for side, name in PAIR.items()}
    configs = {side: load_config(path) for side, path in params.items()}
    graph = run_bimanual_graph_trial(models, params, configs, seed=5, task="carry",
                                     segments=SEGMENTS, record=True, steps=GRAPH_STEPS,
                                     namespaces={"right": "r_graph", "left": "l_graph"})
    for side in ("right", "left"):
        g, f = graph.arms[side].trace, carry.arms[side].trace
        n = g["t"].size
        assert n == GRAPH_STEPS - 500  # every period after the tare, both arms
        for key in ("gamma_hat", "gamma_sensors", "pointer_exo", "pointer_human", "torque"):
            np.testing.assert_allclose(g[key], f[key][:n], rtol=0, atol=1e-9, err_msg=side)
        assert np.ptp(f["pointer_exo"][:n], axis=0).max() > 0.01  # the arm moved [m]
    assert set(graph.arms["left"].power_exchange) == {"lower", "wrist"}  # B on the left
    spring = graph.trace["object_spring"]
    np.testing.assert_allclose(spring, carry.trace["object_spring"][:GRAPH_STEPS], rtol=0,
                               atol=1e-9)
    assert np.abs(spring).max() > 0.1  # the hands were coupled [N]


def test_bad_trials_are_refused(models: BimanualModels) -> None:
    a = case_config("A")
    with pytest.raises(BimanualError, match="task"):
        run_bimanual_trial(models, {"right": a, "left": a}, 1, "juggle", segments=SEGMENTS)
    with pytest.raises(BimanualError, match="arms"):
        run_bimanual_trial(models, {"right": a}, 1, "carry", segments=SEGMENTS)
    with pytest.raises(BimanualError, match="no object"):
        run_bimanual_trial(models, {"right": a, "left": a}, 1, "mirror", segments=SEGMENTS,
                           coupling=ObjectCoupling())
    with pytest.raises(ValueError, match="cases"):
        run_bimanual_experiment(1, cases=["A/Z"])


def test_experiment_pairs_by_seed_and_writes_its_report(tmp_path, mixed_mirror) -> None:
    """The mixed case on the mirrored reach, 2 trials: the full right arm does not notice
    the left arm's compensation (nothing couples them: a difference of exactly 0), and
    the left arm's does."""
    data = write_outputs(mixed_mirror, tmp_path, seed=5)
    block = data["tasks"]["mirror"]
    neighbour = block["tests"]["A/B neighbour right wrist"]
    assert neighbour["mean_difference"] == 0.0
    own = block["tests"]["A/B left wrist"]
    assert own["n"] == 2 and own["mean_difference"] != 0.0
    assert set(block["symmetry_tests"]) == {"A/B_compensated vs A/A",
                                            "A/B_uncompensated vs A/A"}
    assert data["predicted_damping_ratio"]["A/B_uncompensated"]["left"][0] > 1.5
    assert json.loads((tmp_path / "results.json").read_text())["trials"] == 2
    report = (tmp_path / "report.md").read_text()
    for name in ("bimanual_power_exchange.png", "bimanual_symmetry.png", "bimanual_hands.png"):
        assert f"]({name})" in report and (tmp_path / name).stat().st_size > 1000


@pytest.mark.parametrize("args, message", [
    (["--bimanual", "--noise-model", "both"], "--bimanual takes --noise-model constant or"),
    (["--task", "carry"], "--task is for --bimanual"),
    (["--bimanual", "--segments", "0"], "--segments 1-16"),
])
def test_exo_experiment_bimanual_refuses_bad_arguments(capsys, args, message) -> None:
    from exo_tools.cli import main

    assert main(["experiment", *args]) == 2
    assert message in capsys.readouterr().err
