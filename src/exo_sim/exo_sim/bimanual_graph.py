"""One bimanual trial through both arms' stacks, each in a process of its own, lock-step.

This process is the simulated robot of two arms and its operator: both arms'
plants (:func:`~exo_sim.bimanual.bimanual_plants`, the fast path's), the
carried object between the operator's hands (:class:`~exo_sim.bimanual.Hands`),
and each arm's device emulators (Net F/T boxes, CiA 402 drives), as
:class:`~exo_sim.graph.LockstepGraph` has them for one arm. Each arm's stack is
``python -m exo_bringup.composed`` in its namespace (``/right``, ``/left``),
its fusion on its own URDF; the two talk to their own emulators over the real
protocols on 127.0.0.1 and run on one ``/clock``.

Each period k, every step for both arms before the next step:
1. both plants measure; the object's forces go onto both hands;
2. each arm's boxes send their samples and its buses the SYNC (both stacks
   compute at once, each in its process);
3. each arm's RPDOs and ``joint_commands`` are waited for;
4. ``/clock`` moves on, once for the robot;
5. each arm's metrics, then both plants advance.

The same seed gives the same trial as :func:`~exo_sim.bimanual.run_bimanual_trial`,
to round-off (tests/test_bimanual.py).
"""

from __future__ import annotations

import contextlib
from collections.abc import Mapping
from pathlib import Path

import rclpy
from rclpy.experimental import EventsExecutor
from rclpy.node import Node

from exo_fusion.params import FusionConfig

from .bimanual import ARMS, BimanualModels, BimanualResult, Hands, ObjectCoupling, \
    bimanual_plants
from .graph import LockstepGraph, SimClock, SimRobot
from .trial import run_steps


class BimanualGraph:
    """Both arms of one bimanual trial and their stacks' processes.

    :param params: ``right`` and ``left``: each arm's ROS 2 parameter file.
    :param configs: each arm's fusion config (with ``compensate`` as wanted).
    :param namespaces: each arm's stack's namespace (default: its side's name).
    :param steps: only the first periods (a test of the glue; the metrics then cover
        only what ran of their window); default: the whole task.
    :param arm_class: the graph of one arm (a subclass: ``exo sim``'s, which a signal
        stops through :meth:`~exo_sim.graph.LockstepGraph.poll_stop`).

    Faults are not part of it (the plants have none; a killed control process and the
    wall-clock pacing are the single-arm trial's).
    :raises exo_sim.bimanual.BimanualError: for a refused task or configs.
    :raises exo_sim.graph.LockstepError: when a stack's process does not come up.
    """

    def __init__(self, models: BimanualModels, params: Mapping[str, str | Path],
                 configs: Mapping[str, FusionConfig], seed: int, task: str = "carry",
                 segments: int = 16, record: bool = False,
                 coupling: ObjectCoupling | None = None, steps: int | None = None,
                 namespaces: Mapping[str, str] | None = None,
                 arm_class: type[LockstepGraph] = LockstepGraph) -> None:
        self.seed, self.configs = seed, dict(configs)
        plants = bimanual_plants(models, configs, seed, task, segments, coupling)
        namespaces = dict(namespaces or {side: side for side in ARMS})
        self.steps = run_steps(plants["right"], steps)
        self.arms: dict[str, LockstepGraph] = {}
        self._clock_node: Node | None = None
        self.context = rclpy.Context()
        rclpy.init(context=self.context, args=[])
        try:
            self.executor = EventsExecutor(context=self.context)
            self._clock_node = Node("simulation_clock", context=self.context)
            self.robot = SimRobot(self.context, self.executor, SimClock(self._clock_node))
            for side in ARMS:  # both stacks start at once, then both are waited for
                self.arms[side] = arm_class(
                    models.arms[side], params[side], configs[side], seed, segments, record,
                    namespace=namespaces[side], plant=plants[side], side=side,
                    robot=self.robot, wait=False)
            for arm in self.arms.values():
                arm.wait_for_stack()
        except BaseException:
            self.close()
            raise
        right = self.arms["right"].metrics
        self.hands = Hands(task, coupling, (right.k0, right.k1), record)

    def run(self) -> BimanualResult:
        """The whole trial (or its first :attr:`steps` periods)."""
        arms = list(self.arms.values())
        right, left = self.arms["right"].plant, self.arms["left"].plant
        dt_ns = arms[0].dt_ns
        for k in range(self.steps):
            for arm in arms:
                arm.measure()
            self.hands.couple(k, right, left)
            for arm in arms:
                arm.send()
            for arm in arms:
                arm.collect()
            self.robot.clock.publish(arms[0].period_ns + dt_ns)  # one clock for both stacks
            for arm in arms:
                arm.finish()
        results = {side: arm.end() for side, arm in self.arms.items()}
        for side, arm in self.arms.items():
            results[side].events = arm.result_events()
        return self.hands.result(self.seed, results)

    def close(self) -> dict[str, int | None]:
        """Stop both stacks (SIGINT to both at once: their drives off first) and the
        devices, then this process's ROS context (idempotent; an arm whose close fails
        does not keep the other open).

        :returns: each arm's stack process's exit status (None: killed).
        """
        codes: dict[str, int | None] = {}
        robot = getattr(self, "robot", None)
        try:
            # Every arm's drives answer both stacks' walk-downs until the last is closed.
            with robot.pump.background() if robot is not None else contextlib.nullcontext():
                for arm in self.arms.values():
                    if arm.stack is not None:
                        arm.stack.interrupt()
                arms, self.arms = self.arms, {}
                failure: BaseException | None = None
                for side, arm in arms.items():
                    try:
                        codes[side] = arm.close()
                    except BaseException as exc:  # noqa: BLE001 - the others close, then raise
                        failure = failure or exc
            if failure is not None:
                raise failure
        finally:
            if self.context.ok():
                if self._clock_node is not None:
                    self._clock_node.destroy_node()
                    self._clock_node = None
                if hasattr(self, "executor"):
                    self.executor.shutdown()
                rclpy.try_shutdown(context=self.context)
        return codes


def run_bimanual_graph_trial(models: BimanualModels, params: Mapping[str, str | Path],
                             configs: Mapping[str, FusionConfig], seed: int,
                             task: str = "carry", segments: int = 16, record: bool = False,
                             coupling: ObjectCoupling | None = None,
                             steps: int | None = None,
                             namespaces: Mapping[str, str] | None = None) -> BimanualResult:
    """One bimanual trial through both arms' stacks, lock-step (see the module docstring);
    the same result as :func:`~exo_sim.bimanual.run_bimanual_trial`.

    :param steps, namespaces: see :class:`BimanualGraph`.
    :raises exo_sim.graph.LockstepError: when a stack's process does not come up or stops
        answering.
    """
    graph = BimanualGraph(models, params, configs, seed, task, segments, record, coupling,
                          steps, namespaces)
    try:
        return graph.run()
    finally:
        graph.close()
