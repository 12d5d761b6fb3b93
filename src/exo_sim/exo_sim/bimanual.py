"""Both arms, one operator: the bimanual tasks and one trial of them (pure: numpy, pinocchio).

Geometry. The two arms' bases (their shoulder joint centres) sit
:data:`SHOULDER_SPAN` apart on the world x axis (x points to the operator's
right), the right one at +span/2. The left URDF is the right one mirrored
through the sagittal plane (x -> -x, angles anatomical), so both arms' base
frames have the world's axes and a left posture q puts the left pointer
where the mirror image of the right pointer at q is.

Tasks (``docs/simulation.md``, with their sources in rehabilitation practice):

* ``carry`` — both hands carry one object between the markers. The object's
  centre visits the single-arm task's 3 × 3 grid moved to the midline; each
  hand holds one end, :data:`OBJECT_WIDTH` apart (so the right hand's path is
  the single-arm task's own, and the left hand's is it moved by the width).
  In the simulated operator the object is a spring-damper between the two
  pointer tips (stiffness and damping :data:`OBJECT_STIFFNESS`,
  :data:`OBJECT_DAMPING`, rest length the width) plus its weight, half on each
  hand: the hands are coupled, and what one arm's exoskeleton does the other
  hand feels through the object.
* ``mirror`` — a mirrored symmetric reach: each hand does the single-arm task
  in its own half of the workspace, the left's path the exact mirror image of
  the right's (in phase, on the same metronome). The arms are not coupled;
  the intents are exact mirror images, so an asymmetry in the metrics comes
  from the robot side: each box's own noise and bias, and the sensor sets.

One trial (:func:`run_bimanual_trial`) steps both arms' plants and stacks
(:class:`~exo_sim.trial.ArmRun`: the stack's one cycle per arm) in lock step,
measuring both before either controls (the object's force needs both hands).
Metrics: the paper's per arm (eqs. 27-28, path error), a symmetry index per
metric (:func:`symmetry_index`) and, for ``carry``, the object's mean force.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from exo_bringup.cycle import ControlCycle
from exo_fusion.params import FusionConfig

from .task import CENTRE_X, HandPath, JointPath, joint_path, mirrored
from .trial import ArmRun, Models, Plant, TrialResult

ARMS = ("right", "left")
TASKS = ("carry", "mirror")
#: [m] between the two shoulder joint centres (assumption: about a mean adult male's
#: biacromial breadth, of the order of 0.40 m; docs/reference/human-arm.md).
SHOULDER_SPAN = 0.40
#: [m] between the hands on the object: with the object at the midline each hand is at
#: its single-arm task's centre column (10 cm medial of its shoulder).
OBJECT_WIDTH = SHOULDER_SPAN + 2 * CENTRE_X
OBJECT_MASS = 0.5  # [kg] a light box or tray, as in bimanual practice (assumption)
#: Object spring-damper between the pointer tips: [N/m] and [N·s/m] (assumption: a
#: gripped rigid object, the order of the wrist cuff's 3 kN/m, softer for two grips).
OBJECT_STIFFNESS = 1000.0
OBJECT_DAMPING = 20.0
GRAVITY = 9.81  # [m/s²]
#: World position [m] of each arm's base (shoulder joint centre).
BASES = {"right": np.array([SHOULDER_SPAN / 2, 0.0, 0.0]),
         "left": np.array([-SHOULDER_SPAN / 2, 0.0, 0.0])}
#: Each arm's sensor stream (:class:`~exo_sim.trial.Plant`'s ``stream``): the right
#: arm's boxes are the single-arm trial's.
STREAMS = {"right": 0, "left": 2}


class BimanualError(ValueError):
    """A bimanual trial cannot be set up (unknown task, arms missing)."""


def left_hand(right: HandPath, task: str) -> HandPath:
    """The left hand's path (its base frame) for the right's (the right's base frame),
    on the same beats.

    :raises BimanualError: for an unknown task.
    """
    if task == "carry":  # the object's other end: the same world path, one width to the left
        world = right.waypoints + BASES["right"] - np.array([OBJECT_WIDTH, 0.0, 0.0])
        return dataclasses.replace(right, waypoints=world - BASES["left"])
    if task == "mirror":
        return mirrored(right)
    raise BimanualError(f"task must be one of {TASKS}, not {task!r}")


class BimanualModels:
    """Both arms' models (:class:`~exo_sim.trial.Models` per side) and the trials' paths.

    :param operator_strength: see :class:`~exo_sim.trial.Models`.
    """

    def __init__(self, operator_strength: float = 1.0) -> None:
        self.arms = {side: Models(side=side, operator_strength=operator_strength)
                     for side in ARMS}
        self.operator_strength = operator_strength
        self._paths: dict[tuple[str, int, int], dict[str, JointPath]] = {}

    def paths(self, task: str, seed: int, segments: int = 16) -> dict[str, JointPath]:
        """Both hands' intents of trial ``seed``: the right's is the single-arm trial's.

        :raises BimanualError: for an unknown task.
        :raises exo_sim.task.TaskError: when a hand's target is out of reach.
        """
        key = (task, seed, segments)
        if key not in self._paths:
            right = self.arms["right"].path(seed, segments)
            hand = left_hand(right.hand, task)
            # The mirrored reach needs no IK: the left URDF is the right's mirror image
            # with anatomical angles, so the mirrored path has the same joint angles
            # (test_bimanual checks it with the left arm's forward kinematics).
            left = JointPath(hand, right.spline) if task == "mirror" \
                else joint_path(self.arms["left"].arm, hand)
            self._paths[key] = {"right": right, "left": left}
        return self._paths[key]


@dataclass(frozen=True)
class ObjectCoupling:
    """The carried object: a spring-damper between the pointer tips, and its weight.

    :param stiffness: [N/m]; :param damping: [N·s/m]; :param width: rest length [m];
    :param mass: [kg], half of its weight on each hand. (Frozen: its rest offset and
    weight are made once, from these.)
    """

    stiffness: float = OBJECT_STIFFNESS
    damping: float = OBJECT_DAMPING
    width: float = OBJECT_WIDTH
    mass: float = OBJECT_MASS
    _offset: np.ndarray = field(init=False, repr=False, compare=False)
    _weight: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        # Made once, not every period: the right tip's offset from the left at rest
        # (base to base, less the rest vector) [m], and each hand's half weight [N].
        object.__setattr__(self, "_offset",
                           BASES["right"] - BASES["left"] - np.array([self.width, 0.0, 0.0]))
        object.__setattr__(self, "_weight", np.array([0.0, 0.0, -self.mass * GRAVITY / 2]))

    def forces(self, right: tuple[np.ndarray, np.ndarray], left: tuple[np.ndarray, np.ndarray]
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Forces [N] on the right and the left hand (world axes) and the spring's force
        on the right hand alone, from each hand's (position [m] in its base frame,
        velocity [m/s]).

        The spring acts along the vector between the hands (its rest vector is the
        width along x: the object is held level), equal and opposite on the two.
        """
        (p_r, v_r), (p_l, v_l) = right, left
        stretch = p_r - p_l + self._offset  # (p_r + base_r) - (p_l + base_l) - rest
        spring = -self.stiffness * stretch - self.damping * (v_r - v_l)
        weight = self._weight
        return spring + weight, -spring + weight, spring


def symmetry_index(right: float, left: float) -> float | None:
    """Robinson's symmetry index [%]: 100 (x_R − x_L) / ((|x_R| + |x_L|) / 2); 0 is
    symmetric, ±200 one-sided; None when both are 0 (docs/simulation.md)."""
    scale = (abs(right) + abs(left)) / 2
    return None if scale == 0.0 else 100.0 * (right - left) / scale


@dataclass
class BimanualResult:
    """Metrics of one bimanual trial: each arm's, the symmetry between them, the object's."""

    task: str
    seed: int
    arms: dict[str, TrialResult]
    object_force: float | None  # [N] mean magnitude of the object's spring force (carry)
    trace: dict[str, np.ndarray] = field(default_factory=dict)

    def symmetry(self) -> dict[str, float | None]:
        """Symmetry indices [%] right against left: power exchange per sensor both arms
        have, mean actuation stress over the joints, path error."""
        r, l = self.arms["right"], self.arms["left"]
        out = {f"power_{s}": symmetry_index(r.power_exchange[s], l.power_exchange[s])
               for s in r.power_exchange if s in l.power_exchange}
        out["actuation_stress"] = symmetry_index(float(np.mean(r.actuation_stress)),
                                                 float(np.mean(l.actuation_stress)))
        out["path_error"] = symmetry_index(r.path_error, l.path_error)
        return out

    def summary(self) -> dict[str, Any]:
        return {"task": self.task, "seed": self.seed, "object_force_n": self.object_force,
                "symmetry": self.symmetry(),
                "arms": {side: r.summary() for side, r in self.arms.items()}}


def robot_arms(robot: str | Path, what: str = "a bimanual simulation") -> dict[str, Any]:
    """A robot file's arms by side, for a bimanual simulation of ``what`` (``exo sim
    --robot``'s trial, ``exo twin --operator``'s person): one right and one left arm.

    :returns: side -> its :class:`~exo_bringup.robot.ArmSpec`, in the file's order.
    :raises ValueError: for a robot file that is refused; :class:`BimanualError` for
        sides other than one right and one left.
    """
    from exo_bringup.robot import load_robot

    spec = load_robot(robot)
    sides = sorted(arm.side for arm in spec.arms)
    if sides != sorted(ARMS):
        raise BimanualError(f"{spec.path}: {what} needs one right and one left arm, not the "
                            f"sides {', '.join(sides)}")
    return {arm.side: arm for arm in spec.arms}


def one_sample_period(configs: Mapping[str, FusionConfig]) -> float:
    """The arms' common sample period [s] (one clock steps both).

    :raises BimanualError: when the arms' ``sample_period`` differ.
    """
    periods = {side: c.sample_period for side, c in configs.items()}
    if len(set(periods.values())) != 1:
        raise BimanualError(f"the arms' sample_period differ ({periods}): one clock "
                            "steps both")
    return next(iter(periods.values()))


def bimanual_plants(models: BimanualModels, configs: Mapping[str, FusionConfig], seed: int,
                    task: str, segments: int = 16, coupling: ObjectCoupling | None = None
                    ) -> dict[str, Plant]:
    """Both arms' plants of one trial, each on its hand's path and its own noise stream
    (the fast path's and the node graph's, :mod:`exo_sim.bimanual_graph`).

    :raises BimanualError: for an unknown task, a missing arm, a coupling with
        ``mirror``, or tasks of different lengths.
    """
    if task not in TASKS:
        raise BimanualError(f"task must be one of {TASKS}, not {task!r}")
    if set(configs) != set(ARMS):
        raise BimanualError(f"configs must have the arms {ARMS}, not {sorted(configs)}")
    if task == "mirror" and coupling is not None:
        raise BimanualError("the mirrored reach has no object to couple the hands")
    paths = models.paths(task, seed, segments)
    plants = {side: Plant(models.arms[side], configs[side], seed, segments, path=paths[side],
                          stream=STREAMS[side]) for side in ARMS}
    steps = {plant.steps for plant in plants.values()}
    if len(steps) != 1:  # the same beats: one clock for both hands
        raise BimanualError(f"the arms' tasks differ in length ({sorted(steps)} periods)")
    return plants


class Hands:
    """What couples the two arms in a period, after both plants' ``measure``: the
    carried object's forces on both hands (``carry``; nothing in ``mirror``), and its
    tally. One copy for the fast path and the node graph.

    :param window: the periods [k0, k1) the metrics cover.
    """

    def __init__(self, task: str, coupling: ObjectCoupling | None, window: tuple[int, int],
                 record: bool = False) -> None:
        self.task = task
        self.obj = (coupling or ObjectCoupling()) if task == "carry" else None
        self.window, self.record = window, record
        self._total = 0.0
        self._trace: list[np.ndarray] = []

    def couple(self, k: int, right: Plant, left: Plant) -> None:
        """Period ``k``: the object's forces onto both hands."""
        if self.obj is None:
            return
        f_r, f_l, spring = self.obj.forces(right.hand(), left.hand())
        right.add_hand_force(f_r)
        left.add_hand_force(f_l)
        if self.window[0] <= k < self.window[1]:
            self._total += float(np.linalg.norm(spring))
        if self.record:
            self._trace.append(spring)

    def result(self, seed: int, arms: dict[str, TrialResult]) -> BimanualResult:
        """The trial's result from each arm's."""
        k0, k1 = self.window
        result = BimanualResult(self.task, seed, arms,
                                None if self.obj is None else self._total / (k1 - k0))
        if self.record and self.obj is not None:
            result.trace["object_spring"] = np.array(self._trace)  # [N] on the right hand
        return result


def run_bimanual_trial(models: BimanualModels, configs: Mapping[str, FusionConfig], seed: int,
                       task: str = "carry", record: bool = False, segments: int = 16,
                       coupling: ObjectCoupling | None = None) -> BimanualResult:
    """Simulate one bimanual trial, each arm with its own config (fast path).

    :param configs: ``right`` and ``left``: each arm's sensors and filter.
    :param seed: the trial's seed (the right arm's path and boxes are the single-arm
        trial's of that seed; the left's boxes have their own stream).
    :param task: ``carry`` or ``mirror``.
    :param coupling: the carried object (default: :class:`ObjectCoupling`'s; ``carry``
        only).
    :raises BimanualError: for an unknown task, a missing arm, or a coupling with
        ``mirror``.
    """
    plants = bimanual_plants(models, configs, seed, task, segments, coupling)
    runs = {side: ArmRun(plants[side], ControlCycle.build(configs[side], None,
                                                         models.arms[side].arm), record)
            for side in ARMS}
    right, left = plants["right"], plants["left"]
    metrics = runs["right"].metrics
    hands = Hands(task, coupling, (metrics.k0, metrics.k1), record)
    for k in range(right.steps):
        right.measure()
        left.measure()
        hands.couple(k, right, left)
        applied = {side: run.control() for side, run in runs.items()}
        right.advance(applied["right"])
        left.advance(applied["left"])
    return hands.result(seed, {side: run.result(configs[side], seed)
                               for side, run in runs.items()})
