"""``exo twin --robot FILE --operator TASK``: the robot's twin with the simulated operator in it.

:mod:`exo_bringup.twin` emulates a robot's devices (Net F/T boxes, CiA 402
drives on ``exo_udp`` CAN, on 127.0.0.1) with a weightless joint model behind
the drives and boxes that stream what stdin tells them. With a simulated
operator the twin is the simulation's robot instead, at the wall clock's pace:
each arm's drives move the exoskeleton of :class:`~exo_sim.trial.Plant` (both
arms' plants of :func:`~exo_sim.bimanual.bimanual_plants`, the person's two
arms in their cuffs), the boxes stream the Mini40 readings of its cuffs, and
in ``carry`` the object couples the two hands (:class:`~exo_sim.bimanual.Hands`,
the fast path's and the node graph's one copy). The product's stacks then run
against it as against the robot with a person in it: ``exo bringup --robot FILE
--twin`` (a process per arm, or ``--one-process``), or ``ros2 launch exo_bringup
bimanual.launch.py robot:=FILE twin:=true composed:=true`` (composed: with a process per
node, 12 of them, the exoskeleton did not keep up with the person on 2 cores,
docs/bringup.md).

Each period (the twin's one clock, :class:`~exo_bringup.twin.RobotTwin`'s hooks),
in the lock-step graph's order (:mod:`exo_sim.graph`):
1. before the arms' ticks: both plants measure; the object's forces go onto
   both hands; each box takes its cuff's reading;
2. each arm's tick: every box sends its datagram, then the SYNC: the drives
   report the exoskeleton's joint positions and apply the torque of their
   last RPDO;
3. after the ticks: each joint whose drive is not in Operation Enabled is
   braked, and both plants advance one period under the applied torques.

The operator waits at the task's start posture until every drive of every
arm is in Operation Enabled (the stack has tared and taken the arms), then
does the task's moves once (from its first beat: no second rest) and stays at
its last marker. The exoskeleton is weightless here, as the plain twin's joints
are: the host runs with the twin's overrides (:data:`exo_bringup.twin.TWIN_OVERRIDES`: no gravity
feed-forward). Unlike :mod:`exo_sim.bimanual_graph` nothing waits for the
stack: a period the host misses is missed, as on the robot; a clock that
falls behind slows the simulated time down with it (one period per SYNC).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from exo_bringup import twin as twin_cli
from exo_bringup.twin import RobotTwin
from exo_core.names import N_JOINTS
from exo_core.shutdown import StopOnSignals

if TYPE_CHECKING:  # the simulation (pinocchio) is imported when an operator is made
    from .trial import Plant

#: The tasks (:data:`exo_sim.bimanual.TASKS`; here too so that the command line needs
#: no pinocchio to be parsed).
TASKS = ("carry", "mirror")


class OperatorArm:
    """One arm's plant behind its twin's drives (:class:`~exo_bringup.twin.Twin`'s ``plant``):
    the drives report the exoskeleton's joints and apply their torque to it.

    :param plant: the arm's simulated exoskeleton and operator.
    """

    def __init__(self, plant: Plant) -> None:
        self.plant = plant
        self.applied = np.zeros(N_JOINTS)  # [N·m] what the drives apply this period
        self.drives: list[Any] = [None] * N_JOINTS  # joint -> its EmulatedDrive
        self._exo_tip = plant.pointer_exo
        self._human_tip = plant.pointer_human
        self.start_tip: np.ndarray | None = None  # [m] the operator's pointer at the start
        self.gap = 0.0  # [m] exoskeleton's pointer to the operator's, this period
        self.max_gap = 0.0  # [m] the largest gap since the operator started
        self.travel = 0.0  # [m] the operator's pointer's farthest from its start
        hand = plant.path.hand  # the task's markers [m], this arm's base frame
        #: [m] the task's farthest marker from its first: the travel the task asks for.
        self.task_travel = float(np.linalg.norm(hand.waypoints - hand.waypoints[0],
                                                axis=1).max())

    def connect(self, drive: Any, j: int, scaling: Any) -> None:
        """Wire joint ``j``'s emulated drive (``scaling``: its
        :class:`~exo_drivers.cia402.JointScaling`)."""
        p = self.plant
        drive.state_source = lambda: (scaling.position_counts(p.q_e[j]),
                                      scaling.velocity_counts(p.v_e[j]))
        drive.torque_sink = lambda permille: self.applied.__setitem__(j, scaling.torque(permille))
        self.drives[j] = drive

    @property
    def position(self) -> np.ndarray:
        """The exoskeleton's joint positions [rad]."""
        return self.plant.q_e

    @property
    def velocity(self) -> np.ndarray:
        """The exoskeleton's joint velocities [rad/s]."""
        return self.plant.v_e

    def track(self, started: bool) -> None:
        """The pointers after :meth:`Plant.measure`: the gap now, and since the start the
        largest gap and the operator's travel."""
        p = self.plant
        human = p.human_data.oMf[self._human_tip].translation
        self.gap = float(np.linalg.norm(p.exo_data.oMf[self._exo_tip].translation - human))
        if self.start_tip is None:
            self.start_tip = human.copy()
        if started:
            self.max_gap = max(self.max_gap, self.gap)
            self.travel = max(self.travel, float(np.linalg.norm(human - self.start_tip)))


class SimulatedOperator:
    """The operator of a robot file's two arms in the twin (the clock's hooks), and the
    robot's twin with it (:attr:`twin`, not started).

    :param robot: a robot file with one right and one left arm
        (:func:`exo_bringup.robot.load_robot`).
    :param task: ``carry`` or ``mirror`` (:mod:`exo_sim.bimanual`).
    :param seed: the trial's seed (the operator's path variation, the boxes' noise).
    :param segments: moves of the task (1-16).
    :raises ValueError: naming the problem, for a refused robot file or parameter file
        (:class:`~exo_fusion.sensors.FusionError` for the latter), a robot without one
        right and one left arm, arms of different sample periods, a bad task or segments.
    """

    def __init__(self, robot: str | Path, task: str = "carry", seed: int = 1,
                 segments: int = 16) -> None:
        import pinocchio as pin

        from exo_fusion.params import load_config

        from .bimanual import (ARMS, BimanualError, BimanualModels, Hands, bimanual_plants,
                               one_sample_period, robot_arms)
        from .task import REST_TIME

        if task not in TASKS:
            raise BimanualError(f"--operator must be one of {', '.join(TASKS)}, not {task!r}")
        if not 1 <= segments <= 16:
            raise ValueError(f"segments must be 1-16, not {segments}")
        arms = robot_arms(robot, "the simulated operator")
        configs = {side: load_config(arm.params) for side, arm in arms.items()}
        period = one_sample_period(configs)
        self.task, self.seed = task, seed
        models = BimanualModels()
        for side in ARMS:  # weightless, as the plain twin's joints (no gravity feed-forward)
            models.arms[side].exo.gravity = pin.Motion.Zero()
        plants = bimanual_plants(models, configs, seed, task, segments)
        for p in plants.values():
            p.released = True  # the drives' states brake the joints (Plant.brake_disabled)
            p.intent_start = None  # until every drive is enabled
        self.plants = plants
        right = plants["right"]
        # The task's moves, without its rests (the stack has tared before it enabled
        # the drives): from the first beat to the end of the last move [periods].
        self._first = int(round(REST_TIME / right.dt))
        self._last = right.steps - self._first
        self.hands = Hands(task, None, (0, 0))  # no tally: the twin has no metrics window
        self.namespaces = {side: arm.namespace for side, arm in arms.items()}
        self.arms = {side: OperatorArm(plants[side]) for side in ARMS}
        self.started: float | None = None  # time.time() [s] the operator set off
        self.twin = RobotTwin([(a.params, a.namespace, a.port_base) for a in arms.values()],
                              sync_period=period,
                              plants={arms[s].namespace: self.arms[s] for s in ARMS},
                              operator=self)
        self._boxes: Sequence[tuple[Any, Plant, str]] = ()
        self._told_start = self._told_done = False
        self.set_off_period: int | None = None  # the period the operator set off at

    # --- the clock's hooks (its thread) ----------------------------------------
    def before_tick(self, cycle: int) -> None:
        """Both plants' measurements, the object, the boxes' readings."""
        if not self._boxes:  # the boxes exist once the twin has started
            self._boxes = tuple((box, p, sensor) for side, p in self.plants.items()
                                for sensor, box in self.twin.twins[self.namespaces[side]]
                                .boxes.items())
            # Each box streams its cuff's reading of the period (measured below, sent in
            # the tick after): read when the datagram is built, no copy and check a
            # period (a value out of range or not finite is what the box makes of it:
            # the saturation bits).
            for box, p, sensor in self._boxes:
                box.wrench_source = lambda t, readings=p.readings, s=sensor: readings[s]
        right, left = self.plants["right"], self.plants["left"]
        right.measure()
        left.measure()
        self.hands.couple(right.k, right, left)
        started = self.started is not None
        for arm in self.arms.values():
            arm.track(started)

    def after_tick(self, cycle: int) -> None:
        """After every arm's SYNC, as the lock-step graph does (:meth:`LockstepGraph.collect
        <exo_sim.graph.LockstepGraph.collect>`): the joints whose drive the SYNC left out of
        Operation Enabled are braked, the operator sets off once every drive is enabled,
        and both plants advance under the torques the drives applied at the SYNC."""
        arms, plants = self.arms, self.plants
        for side, arm in arms.items():
            plants[side].brake_disabled(arm.drives)
        if self.started is None and not any(p.braked.any() for p in plants.values()):
            k = plants["right"].k
            for p in plants.values():
                p.intent_start = k - self._first  # the path's first beat is now
            self.set_off_period = k
            self.started = time.time()  # last: what the other threads read is set
        for side, arm in arms.items():
            plants[side].advance(arm.applied)  # used at once, not kept: no copy

    # --- results --------------------------------------------------------------
    def ready_line(self) -> str:
        """The line ``exo twin`` prints after the arms' ready lines."""
        return (f"exo twin: operator {self.task} (seed {self.seed}) waits at the start "
                "until every drive is in Operation Enabled")

    def news(self) -> list[str]:
        """The lines of what happened since the last call (``exo twin`` prints them): the
        operator setting off, and being done with the task."""
        out = []
        period = self.set_off_period
        if period is not None and not self._told_start:
            self._told_start = True
            out.append(f"exo twin: operator set off at period {period}: every drive in "
                       "Operation Enabled")
        if self.progress() >= 1.0 and not self._told_done:
            self._told_done = True
            out.append(f"exo twin: operator done: the task's moves, "
                       f"{self._last - self._first} periods")
        return out

    def progress(self) -> float:
        """The share of the task's moves done (0 before the start, 1 at the last marker)."""
        right = self.plants["right"]
        start = right.intent_start
        if start is None:
            return 0.0
        done = right.k - start - self._first
        return min(max(done / (self._last - self._first), 0.0), 1.0)

    def status(self) -> dict[str, Any]:
        """Its progress now, and per arm (by namespace) the gap between the exoskeleton's
        pointer and the operator's now [mm] (``exo twin``'s ``{"status": true}``)."""
        return {"progress": self.progress(),
                "pointer_gap_mm": {self.namespaces[side]: arm.gap * 1e3
                                   for side, arm in self.arms.items()}}

    def summary(self) -> dict[str, Any]:
        """The operator as JSON-able data: the task, when it set off (``time.time()`` [s],
        None: never), the periods stepped and the moves' periods, its progress, and per
        arm (by namespace) both arms' joints [rad], the gap between the exoskeleton's
        pointer and the operator's (now, and the largest since the start) and how far the
        operator's pointer got from its start, against the task's farthest marker [mm]."""
        right = self.plants["right"]
        return {
            "task": self.task, "seed": self.seed, "started": self.started,
            "periods": right.k, "task_periods": self._last - self._first,
            "progress": self.progress(),
            "arms": {self.namespaces[side]: {
                "side": side,
                "exoskeleton_position": self.plants[side].q_e.tolist(),
                "operator_position": self.plants[side].q_h.tolist(),
                "pointer_gap_mm": arm.gap * 1e3, "max_pointer_gap_mm": arm.max_gap * 1e3,
                "operator_travel_mm": arm.travel * 1e3, "task_travel_mm": arm.task_travel * 1e3}
                for side, arm in self.arms.items()},
        }


# --- exo twin --operator ---------------------------------------------------------

def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The simulated operator's options, on top of :func:`exo_bringup.twin.add_arguments`
    (``exo twin``'s and ``python -m exo_sim.operator_twin``'s)."""
    parser.add_argument("--operator", choices=TASKS, default=None,
                        help="with --robot: the simulated person in both arms doing a "
                             "bimanual task, instead of stdin's wrenches")
    parser.add_argument("--seed", type=int, default=None,
                        help="with --operator: the task's path variation and the boxes' "
                             "noise (default 1)")
    parser.add_argument("--segments", type=int, default=None,
                        help="with --operator: moves of the task (1-16, default 16)")


def check_arguments(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Refuse ``--seed``/``--segments`` without ``--operator``, ``--operator``
    without a robot file, and a negative ``--seed``.

    :raises SystemExit: status 2, through ``parser.error``.
    """
    if args.seed is not None and args.seed < 0:
        parser.error(f"--seed must be >= 0, not {args.seed}")
    if args.operator is None:
        if args.seed is not None or args.segments is not None:
            parser.error("--seed and --segments are the simulated operator's: with --operator")
    elif args.robot is None:
        parser.error("--operator simulates the person in both arms of a robot file: "
                     "give --robot FILE")


def run_arguments(args: argparse.Namespace) -> int:
    """:func:`exo_bringup.twin.run` of a checked command line; with ``--operator`` the
    robot file's twin with the simulated operator in it."""
    if args.operator is None:
        return twin_cli.run_arguments(args)
    seed = 1 if args.seed is None else args.seed
    segments = 16 if args.segments is None else args.segments

    def make_twin() -> RobotTwin:
        try:
            return SimulatedOperator(args.robot, args.operator, seed, segments).twin
        except ImportError as exc:  # a refusal of its own line, not a traceback
            raise ValueError(f"--operator needs the simulation's modules: {exc}") from exc

    return twin_cli.run(None, json_out=args.json, seconds=args.seconds, robot=args.robot,
                        make_twin=make_twin, linger=args.linger,
                        stop_with_parent=args.stop_with_parent)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m exo_sim.operator_twin --robot FILE --operator TASK [...]``: what
    ``exo twin`` runs (SIGINT and SIGTERM stop it with status 0).

    :returns: the exit status of :func:`run_arguments`.
    """
    parser = argparse.ArgumentParser(prog="exo twin",
                                     description="the emulated robot, with the simulated "
                                                 "operator in a robot file's two arms")
    twin_cli.add_arguments(parser)
    add_arguments(parser)
    args = parser.parse_args(argv)
    twin_cli.check_arguments(parser, args)
    check_arguments(parser, args)
    with StopOnSignals(armed=True, ignore_after=argv is None):
        return run_arguments(args)


if __name__ == "__main__":
    raise SystemExit(main())
