"""``exo``: the project's command line.

Subcommands:

* ``exo tune PARAMS_FILE [--json] [--uncompensated READING] [--posture Q1 ... Qn]
  [--side right|left] [--plot PNG]``: what the fusion filter does with the file's sensor set
  (feasibility, covariances, gains, contributions, ``dynamics_error``) and the
  state-dependent R(θ) at a posture (default the task's centre, another arm's
  rest posture) with the contributions there; the file's ``exo_tune`` entry's
  ``sets.<name>`` reduced sets, each compensated and in both uncompensated
  readings; ``--plot`` draws the contributions along the task's path. An
  infeasible set or a bad file exits with status 2 and a one-line reason on
  stderr.
* ``exo bringup PARAMS_FILE [--emulate] [--namespace NS] [--side S] [--seconds S]``:
  one arm's whole graph in one process (with the device emulators).
  ``exo bringup --robot FILE [--emulate | --twin] [--per-arm-process |
  --one-process] [--seconds S]``: every arm of a robot file, one process per
  arm or all in one (:mod:`exo_bringup.bringup`).
* ``exo sim PARAMS_FILE [--no-compensate] [--seed N] [--bag DIR] [--fast]
  [--segments N] [--fault SENSOR@S[-S]]... [--detach] [--json]``: one trial
  of the paper's task on the simulated arm and operator, through the node
  graph lock-step (or the fast path), with sensors unplugged on the way.
  ``exo sim --robot FILE [--task carry|mirror]``: one bimanual trial, a stack
  per arm of the robot file (:mod:`exo_sim.bimanual_graph`).
* ``exo experiment [--trials N] [--out DIR] [--noise-model constant|wrench|both]
  [--json]``: the paper's experiment (cases A, B and C compensated,
  uncompensated and rows removed), with a report, figures and
  ``results.json``; ``both`` compares the constant R with R(θ). With
  ``--bimanual [--task carry|mirror|both]``: both arms, the sensor set per arm
  (:mod:`exo_sim.bimanual_experiment`).
* ``exo sweep [--trials N] [--reading ...] [--q-scale ...] [--strength ...]
  [--stiffness ...] [--noise-model ...] [--out DIR] [--json]``: the Fig. 7 tests over a grid, the
  predicted effect next to the measured one (:mod:`exo_sim.sweep`).
* ``exo record --out DIR [--namespace NS]... [--topics ...]`` and
  ``exo play DIR [--rate R] [--loop] [--clock] [--topics ...]``: rosbag2
  MCAP bags (:mod:`exo_tools.bag_cli`).
* ``exo twin PARAMS_FILE [--namespace NS] [--port-base P] [--json]
  [--seconds S]``: the emulated robot of one arm as a process of its own
  (F/T boxes and CAN drives on 127.0.0.1, :mod:`exo_bringup.twin`); JSON
  commands on stdin, until SIGINT/SIGTERM. ``exo twin --robot FILE [--json]
  [--seconds S]``: every arm of a robot file (:mod:`exo_bringup.robot`) in
  the one process; ``--operator carry|mirror [--seed N] [--segments N]``: with
  the simulated person in both arms doing the bimanual task
  (:mod:`exo_sim.operator_twin`).
* ``exo replay BAG --params PARAMS --out DIR [--no-compensate]``: offline
  re-fusion of a recorded session; ``exo report BAG... [--out DIR]``: its
  power exchange and actuation stress (:mod:`exo_tools.replay`).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

EXIT_INVALID = 2
#: Subcommands that handle SIGINT and SIGTERM themselves (a flag their loop polls).
STOPS_ITSELF = frozenset({"bringup", "sim", "record", "play", "twin"})


def _tune(args: argparse.Namespace) -> int:
    from exo_fusion.params import load_config, near_misses, read_parameter_file, validate
    from exo_fusion.sensors import FusionError
    from exo_fusion.tune import (
        TUNE_NODE,
        format_report,
        format_sets,
        named_sets,
        sets_report,
        tune_report,
    )

    try:
        values = read_parameter_file(args.params)
        for name, suggestion in near_misses(values).items():
            print(f"exo tune: warning: {args.params}: unknown parameter {name!r} "
                  f"(did you mean {suggestion!r}?)", file=sys.stderr)
        config = load_config(args.params)
        if args.uncompensated:  # the same set without re-tuning, in that reading
            config = validate({**values, "compensate": False,
                               "uncompensated": args.uncompensated}, config.arm)
        import numpy as np

        from exo_core.names import is_exo_ul8
        from exo_fusion.kinematics import ArmKinematics

        side = args.side or str(values.get("side", "right"))
        # R(θ) and the posture are the arm's own.
        arm = ArmKinematics(side=side, arm=config.arm)
        n = config.arm.n_joints
        if args.posture is not None:
            if len(args.posture) != n:
                raise FusionError(f"--posture needs {n} joint angles [rad] (one per joint "
                                  f"of {', '.join(config.arm.joints)}), not {len(args.posture)}")
            posture = np.array(args.posture)
        elif is_exo_ul8(config.arm):
            from exo_sim.task import centre_posture

            posture = centre_posture(arm)
        else:  # another arm: the admittance's anchor
            posture = np.array(config.rest_posture)
        report = tune_report(config, arm, posture)
        sets = named_sets(read_parameter_file(args.params, TUNE_NODE))
        if sets:
            report["sets"] = sets_report(config, sets)
        if args.plot:
            report["plot"] = _plot_contributions(config, arm, args.plot)
    except FusionError as exc:
        print("exo tune: " + " ".join(str(exc).split()), file=sys.stderr)  # one line
        return EXIT_INVALID
    except OSError as exc:
        print(f"exo tune: cannot write {args.plot}: {exc.strerror}", file=sys.stderr)
        return EXIT_INVALID
    if args.json:
        print(json.dumps(report))
    else:
        text = format_report(report, args.params)
        if "sets" in report:
            text += "\n" + format_sets(report["sets"], config.arm.n_joints)
        print(text)
    return 0


def _plot_contributions(config: Any, arm: Any, out: str) -> str:
    """Fig. 3 along the task's ideal path with R(θ): per joint, each sensor's share of
    this set (solid) and of the full set (dashed); the constant R's shares dotted.

    :returns: the PNG's path.
    """
    from dataclasses import replace

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from exo_fusion.compensation import contributions
    from exo_fusion.tune import contributions_along
    from exo_sim.task import ideal_postures

    times, postures = ideal_postures(arm)
    mine = contributions_along(config, arm, postures)
    full = contributions_along(replace(config, sensors=("upper", "lower", "wrist")), arm,
                               postures)
    model = config.build()[0]
    constant = contributions(model.measurement_noise, model.sensors)
    colours = {"upper": "tab:blue", "lower": "tab:orange", "wrist": "tab:green"}
    fig, axes = plt.subplots(7, 1, figsize=(8, 12), sharex=True)
    for j, ax in enumerate(axes):
        for s, values in full.items():
            ax.plot(times, values[:, j], "--", color=colours[s], lw=0.8)
        for s, values in mine.items():
            ax.plot(times, values[:, j], color=colours[s], lw=1.4, label=s if j == 0 else None)
            if constant[s][j] is not None:
                ax.axhline(constant[s][j], color=colours[s], ls=":", lw=0.8)
        ax.set_ylabel(f"J{j + 1}")
        ax.set_ylim(-0.05, 1.05)
    axes[0].legend(loc="upper right", ncol=3, fontsize=8)
    axes[0].set_title(f"contributions (Fig. 3) along the task, R(θ): {', '.join(config.sensors)}"
                      " (solid), full set (dashed), constant R (dotted)", fontsize=9)
    axes[-1].set_xlabel("time along the ideal path [s]")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return str(out)


def _bringup(args: argparse.Namespace) -> int:
    import os

    from exo_fusion.sensors import FusionError

    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    from exo_bringup.bringup import run

    from exo_bringup.twin import TwinError
    from exo_drivers.errors import DriverError

    if args.emulate and args.twin:
        print("exo bringup: --emulate starts a twin, --twin uses a running one: not both",
              file=sys.stderr)
        return EXIT_INVALID
    refused = _bringup_refused(args)
    if refused:
        print(f"exo bringup: {refused}", file=sys.stderr)
        return EXIT_INVALID
    try:
        if args.robot is None:
            return run(args.params, args.namespace or "right", args.emulate, args.seconds,
                       args.twin, args.port_base, args.side)
        from exo_bringup.bringup import PER_ARM_PROCESS, run_per_arm, run_robot

        if args.per_arm_process if args.per_arm_process is not None else PER_ARM_PROCESS:
            # Each arm a plain `exo bringup` of this same interpreter and package.
            return run_per_arm(args.robot, args.emulate, args.seconds, args.twin,
                               exo=[sys.executable, "-m", "exo_tools.cli"])
        return run_robot(args.robot, args.emulate, args.seconds, args.twin)
    except (FusionError, DriverError, TwinError, ValueError) as exc:
        print("exo bringup: " + " ".join(str(exc).split()), file=sys.stderr)
        return EXIT_INVALID


def _bringup_refused(args: argparse.Namespace) -> str | None:
    """Why ``exo bringup``'s arguments do not go together (None: they do)."""
    if args.robot is None:
        if args.params is None:
            return "give a parameter file (PARAMS) or a robot file (--robot FILE)"
        if args.per_arm_process is not None:
            return "--per-arm-process and --one-process are for a robot file (--robot)"
        return None
    if args.params is not None:
        return "PARAMS and --robot exclude each other (the robot file names each arm's file)"
    if args.namespace is not None or args.port_base is not None or args.side is not None:
        return "--namespace, --port-base and --side are the robot file's with --robot"
    return None


def _twin(args: argparse.Namespace) -> int:
    from exo_bringup.twin import check_arguments
    from exo_sim import operator_twin

    check_arguments(args.twin_parser, args)
    operator_twin.check_arguments(args.twin_parser, args)
    return operator_twin.run_arguments(args)


def _config(args: argparse.Namespace, params: Any = None) -> Any:
    """The parameter file's FusionConfig (``params``, default ``args.params``),
    uncompensated with ``--no-compensate``.

    :raises FusionError: for a refused file or an infeasible compensation.
    """
    import dataclasses

    from exo_fusion.params import load_config

    config = load_config(args.params if params is None else params)
    if args.no_compensate:
        config = dataclasses.replace(config, compensate=False)
        config.build()
    return config


def _one_arm_flags(args: argparse.Namespace) -> list[str]:
    """The ``exo sim`` options of EXO-UL8's one-arm trial that were given."""
    return [flag for flag, on in (("--bag", args.bag), ("--fault", args.fault),
                                  ("--freeze", args.freeze), ("--detach", args.detach),
                                  ("--realtime", args.realtime),
                                  ("--drop-uncompensated", args.drop_uncompensated)) if on]


def _sim(args: argparse.Namespace) -> int:
    from exo_fusion.sensors import FusionError
    from exo_sim.task import TaskError
    from exo_sim.faults import ControlFault, DriveFault, Fault, parse_fault
    from exo_sim.trial import TARE_TIME, Models, run_trial

    if args.robot is not None or args.task is not None:
        return _sim_robot(args)
    if args.params is None:
        print("exo sim: give a parameter file (or --robot FILE for both arms)", file=sys.stderr)
        return EXIT_INVALID
    try:
        if not _is_exo_ul8(args.params):
            return _sim_handle(args)
        config = _config(args)
        if args.fast and args.bag:
            raise FusionError("--bag records the node graph's topics: not with --fast")
        if not args.fast:
            from exo_sim.graph import arm_consumer_time

            arm_consumer_time(args.params)  # what the graph reads of joint_can
        if not 1 <= args.segments <= 16:
            raise TaskError(f"--segments must be 1-16, not {args.segments}")
        faults = [parse_fault(text) for text in args.fault] + [
            Fault.parse(text, "freeze") for text in args.freeze]
        for f in faults:
            if f.start < TARE_TIME:
                raise TaskError(f"fault {f.label}: faults start after the tare "
                                f"and release at {TARE_TIME:g} s")
        if args.fast and any(isinstance(f, DriveFault) for f in faults):
            raise TaskError("--fault drive:...: the fast path has no drives (run the graph, "
                            "without --fast)")
        if args.fast and any(isinstance(f, ControlFault) for f in faults):
            raise TaskError("--fault control:...: the fast path has no control process to "
                            "kill (run the graph, without --fast)")
        if sum(isinstance(f, ControlFault) for f in faults) > 1:
            raise TaskError("--fault control:...: one control fault a trial (it is for good)")
    except (FusionError, TaskError, ValueError) as exc:
        print("exo sim: " + " ".join(str(exc).split()), file=sys.stderr)
        return EXIT_INVALID
    models = Models()
    faulty = {"faults": faults, "detach": args.detach,
              "fault_compensation": not args.drop_uncompensated}
    ran = _run_sim(
        (lambda: run_trial(models, config, args.seed, segments=args.segments, **faulty))
        if args.fast else None,
        lambda stop: _graph_trial(stop, models, args.params, config, args.seed,
                                  segments=args.segments, bag=args.bag,
                                  realtime=args.realtime, **faulty), args.bag, args.json)
    if isinstance(ran, int):
        return ran
    result, wall = ran
    print(f"exo sim: {args.params}: sensors {', '.join(config.sensors)}, "
          f"{'compensated' if config.compensate else 'uncompensated'}, seed {args.seed}, "
          f"{result.duration:.1f} s simulated {'(fast path)' if args.fast else '(node graph)'}"
          f" in {wall:.1f} s ({result.duration / wall:.2f}× real time)")
    for sensor, power in result.power_exchange.items():
        print(f"  power exchange {sensor:5s} {power * 1e3:8.3f} mW")
    print("  actuation stress [%] " + " ".join(f"J{j + 1} {v:.2f}"
                                             for j, v in enumerate(result.actuation_stress)))
    print(f"  pointer path error {result.path_error * 1e3:.1f} mm; operator at a Table I "
          f"limit {result.saturation * 100:.1f} % of the time")
    for t, event in result.events:
        print(f"  {t:7.3f} s  {event}")
    if args.bag:
        print(f"  bag: {args.bag}")
    return 0


def _is_exo_ul8(params: str) -> bool:
    """Whether a parameter file's arm is EXO-UL8 (its joints are
    :data:`exo_core.names.JOINT_NAMES`); another arm runs the handle trial.

    :raises FusionError: for a file that does not parse or describes its arm badly.
    """
    from exo_core.names import is_exo_ul8
    from exo_fusion.params import describe_arm, read_parameter_file

    return is_exo_ul8(describe_arm(read_parameter_file(params)))


def _sim_handle(args: argparse.Namespace) -> int:
    """``exo sim PARAMS`` for an arm that is not EXO-UL8: one trial of a hand guiding it by
    a handle at its F/T sensor (:mod:`exo_sim.handle`), through the node graph lock-step
    (:mod:`exo_sim.handle_graph`) or the fast path."""
    from exo_bringup.cycle import node_values
    from exo_fusion.sensors import FusionError
    from exo_sim.handle import HandleError, run_handle_trial
    from exo_sim.task import TaskError

    try:
        given = [flag for flag in _one_arm_flags(args) if flag != "--realtime"]
        if given:
            raise ValueError(f"{', '.join(given)}: EXO-UL8's trial only (this arm runs the "
                             "handle trial)")
        if not 1 <= args.segments <= 16:
            raise TaskError(f"--segments must be 1-16, not {args.segments}")
        config = _config(args)
        values = node_values(args.params)
        if not args.fast:
            from exo_bringup.twin import twin_arm
            from exo_sim.graph import arm_consumer_time

            twin_arm(args.params)  # the drives and buses the graph emulates
            arm_consumer_time(args.params)  # what the graph reads of joint_can
    except (FusionError, TaskError, ValueError) as exc:
        print("exo sim: " + " ".join(str(exc).split()), file=sys.stderr)
        return EXIT_INVALID

    def graph_trial(stop: Any) -> Any:
        from exo_sim.handle_graph import HandleGraph, run_handle_graph_trial

        return run_handle_graph_trial(args.params, config, args.seed, args.segments,
                                      values=values, realtime=args.realtime,
                                      graph_class=_stoppable_graph(stop, HandleGraph))

    try:
        ran = _run_sim((lambda: run_handle_trial(config, args.seed, segments=args.segments,
                                                 values=values)) if args.fast else None,
                       graph_trial, json_out=args.json)
    except HandleError as exc:
        print("exo sim: " + " ".join(str(exc).split()), file=sys.stderr)
        return EXIT_INVALID
    if isinstance(ran, int):
        return ran
    result, wall = ran
    joints = range(1, len(result.joints) + 1)
    print(f"exo sim: {args.params}: handle trial at {result.sensor}, sensors "
          f"{', '.join(config.sensors)}, "
          f"{'compensated' if config.compensate else 'uncompensated'}, seed {args.seed}, "
          f"{result.duration:.1f} s simulated {'(fast path)' if args.fast else '(node graph)'}"
          f" in {wall:.1f} s ({result.duration / wall:.2f}× real time)")
    for where, power in result.power_exchange.items():
        print(f"  power exchange {where:5s} {power * 1e3:8.3f} mW")
    print("  drive effort |τ|/limit [%] " + " ".join(
        f"J{j} {v:.2f}" for j, v in zip(joints, result.actuation_stress)))
    print("  fused torque error RMS [N·m] " + " ".join(
        f"J{j} {v:.3f}" for j, v in zip(joints, result.torque_error)))
    print(f"  handle path error {result.path_error * 1e3:.1f} mm, orientation "
          f"{result.orientation_error:.3f} rad; hand force {result.hand_force:.2f} N mean")
    for t, event in result.events:
        print(f"  {t:7.3f} s  {event}")
    return 0


def _sim_robot(args: argparse.Namespace) -> int:
    """``exo sim --robot FILE [--task carry|mirror]``: one bimanual trial, each arm on its
    parameter file, through both arms' stacks lock-step (or the fast path)."""
    from exo_fusion.sensors import FusionError
    from exo_sim.bimanual import (ARMS, BimanualError, BimanualModels, one_sample_period,
                                  robot_arms, run_bimanual_trial)
    from exo_sim.task import TaskError

    task = args.task or "carry"
    try:
        if args.robot is None:
            raise ValueError("--task is for a robot file's arms (--robot FILE)")
        if args.params is not None:
            raise ValueError("PARAMS and --robot exclude each other (the robot file names "
                             "each arm's file)")
        given = _one_arm_flags(args)
        if given:
            raise ValueError(f"{', '.join(given)}: one arm's (not with --robot)")
        if not 1 <= args.segments <= 16:
            raise TaskError(f"--segments must be 1-16, not {args.segments}")
        arms = robot_arms(args.robot, "the bimanual trial")
        configs = {side: _config(args, arm.params) for side, arm in arms.items()}
        if not args.fast:
            from exo_sim.graph import arm_consumer_time

            for arm in arms.values():
                arm_consumer_time(arm.params)  # what the graph reads of joint_can
        one_sample_period(configs)  # one clock for both arms
    except (FusionError, TaskError, BimanualError, ValueError) as exc:
        print("exo sim: " + " ".join(str(exc).split()), file=sys.stderr)
        return EXIT_INVALID
    models = BimanualModels()

    def graph_trial(stop: Any) -> Any:
        from exo_sim.bimanual_graph import BimanualGraph

        graph = BimanualGraph(models, {side: arm.params for side, arm in arms.items()},
                              configs, args.seed, task, args.segments,
                              namespaces={side: arm.namespace for side, arm in arms.items()},
                              arm_class=_stoppable_graph(stop))
        try:
            return graph.run()
        finally:
            graph.close()

    ran = _run_sim((lambda: run_bimanual_trial(models, configs, args.seed, task,
                                               segments=args.segments))
                   if args.fast else None, graph_trial, json_out=args.json)
    if isinstance(ran, int):
        return ran
    result, wall = ran
    duration = result.arms["right"].duration
    print(f"exo sim: {Path(args.robot).resolve()}: {task}, seed {args.seed}, "
          f"{duration:.1f} s simulated "
          f"{'(fast path)' if args.fast else '(node graph, a stack per arm)'} in {wall:.1f} s "
          f"({duration / wall:.2f}× real time)")
    for side in ARMS:
        arm, r = arms[side], result.arms[side]
        print(f"  /{arm.namespace} ({side}): {arm.params.name}, sensors {', '.join(r.sensors)}, "
              f"{'compensated' if r.compensate else 'uncompensated'}")
        for sensor, power in r.power_exchange.items():
            print(f"    power exchange {sensor:5s} {power * 1e3:8.3f} mW")
        print("    actuation stress [%] " + " ".join(f"J{j + 1} {v:.2f}"
                                                 for j, v in enumerate(r.actuation_stress)))
        print(f"    pointer path error {r.path_error * 1e3:.1f} mm")
        for t, event in r.events:
            print(f"    {t:7.3f} s  {event}")
    print("  symmetry index [%] " + ", ".join(
        f"{name} {'-' if v is None else f'{v:+.1f}'}" for name, v in result.symmetry().items()))
    if result.object_force is not None:
        print(f"  object: mean spring force {result.object_force:.3f} N")
    return 0


def _run_sim(fast: Any, graph: Any, bag: str | None = None,
             json_out: bool = False) -> tuple[Any, float] | int:
    """A trial of ``exo sim``, which SIGINT or SIGTERM stops: ``fast()`` (the fast path)
    if given, else ``graph(stop)`` (the node graph; ``stop`` a threading.Event).

    :param json_out: print the result's summary as one JSON object (``--json``).
    :returns: (the result, its wall time [s]) to print; or the exit status: 0 when the
        JSON is printed or a signal stopped it (said on stderr), 1 when the graph
        stopped answering.
    """
    ran = _run_trial(fast, graph, bag)
    if json_out and not isinstance(ran, int):
        print(json.dumps(ran[0].summary()))
        return 0
    return ran


def _run_trial(fast: Any, graph: Any, bag: str | None) -> tuple[Any, float] | int:
    """:func:`_run_sim`'s trial, stopped by a signal."""
    import os
    import time

    from exo_core.shutdown import StopOnSignals

    if fast is not None:
        # No middleware, no callbacks: a signal may interrupt anywhere.
        with StopOnSignals() as stop:
            try:
                if stop.is_set():  # a signal before this handler was in
                    raise KeyboardInterrupt
                wall = time.monotonic()
                result = fast()
                return result, time.monotonic() - wall
            except KeyboardInterrupt:
                print(f"exo sim: stopped by {_signal_name(stop.signum)}: no result",
                      file=sys.stderr)
                return 0
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    from exo_sim.graph import LockstepError

    # The graph's callbacks run in rclpy's C++ executor: a signal only sets the
    # flag, the lock-step loop ends at its next wait and closes the bag complete.
    with StopOnSignals(armed=True) as stop:
        try:
            wall = time.monotonic()
            result = graph(stop.event)
            return result, time.monotonic() - wall
        except SimStopped as exc:
            closed = f"; bag {bag} closed" if bag else ""
            print(f"exo sim: stopped by {_signal_name(stop.signum)} at step {exc.step}: "
                  f"no result{closed}", file=sys.stderr)
            return 0
        except LockstepError as exc:
            print(f"exo sim: {exc}", file=sys.stderr)
            return 1


class SimStopped(Exception):
    """A node-graph trial stopped by a signal (:attr:`step`: the period it was in)."""

    def __init__(self, step: int) -> None:
        super().__init__(f"stopped at step {step}")
        self.step = step


def _signal_name(signum: int | None) -> str:
    import signal

    return signal.Signals(signum).name if signum is not None else "a signal"


def _stoppable_graph(stop: Any, base: Any = None) -> Any:
    """``base`` (default :class:`exo_sim.graph.LockstepGraph`) ended by ``stop`` (a
    threading.Event): its :meth:`~exo_sim.graph.LockstepGraph.poll_stop`, in every wait
    (start-up included), raises :class:`SimStopped`."""
    from exo_sim.graph import LockstepGraph

    class StoppableGraph(base or LockstepGraph):  # type: ignore[misc, valid-type]
        def poll_stop(self) -> None:  # start-up included
            if stop.is_set():
                raise SimStopped(self.plant.k)

    return StoppableGraph


def _graph_trial(stop: Any, models: Any, params: str, config: Any, seed: int,
                 **kwargs: Any) -> Any:
    """:func:`exo_sim.graph.run_graph_trial`, ended by ``stop`` (a threading.Event).

    The lock-step loop spins the executor only inside its waits (start-up
    included), outside every callback: there ``stop`` ends it
    (``LockstepGraph.poll_stop``), and ``close`` stops the nodes and closes the
    bag as after a whole trial.

    :raises SimStopped: when ``stop`` was set.
    :raises exo_sim.graph.LockstepError: when the graph does not answer.
    """
    graph = _stoppable_graph(stop)(models, params, config, seed, **kwargs)
    try:
        result = graph.run()
    finally:
        graph.close()
    result.events = graph.result_events()  # as run_graph_trial: those of the close too
    return result


def _g3(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.3g}"


def _experiment(args: argparse.Namespace) -> int:
    from pathlib import Path

    from exo_sim.experiment import (
        noise_model_comparison,
        progress_bar,
        run_experiment,
        summary,
        write_outputs,
    )

    if args.trials < 1 or not args.operator_strength > 0 or not 1 <= args.segments <= 16:
        print("exo experiment: --trials must be >= 1, --operator-strength > 0 and "
              "--segments 1-16",
              file=sys.stderr)
        return EXIT_INVALID
    from exo_fusion.sensors import FusionError

    directory = Path(args.config_dir) if args.config_dir else None
    if args.params is not None:
        return _experiment_handle(args)
    if args.bimanual:
        return _experiment_bimanual(args, directory)
    if args.task is not None:
        print("exo experiment: --task is for --bimanual", file=sys.stderr)
        return EXIT_INVALID
    both = args.noise_model == "both"
    extra: dict[str, Any] = {}
    try:
        results = run_experiment(args.trials, seed=args.seed, workers=args.workers,
                                 progress=None if args.json else progress_bar,
                                 config_dir=directory, operator_strength=args.operator_strength,
                                 noise_model="constant" if both else args.noise_model,
                                 segments=args.segments)
        if both:  # the same seeds again with R(θ), compared case by case
            wrench = run_experiment(args.trials, seed=args.seed, workers=args.workers,
                                    progress=None if args.json else progress_bar,
                                    config_dir=directory,
                                    operator_strength=args.operator_strength,
                                    noise_model="wrench", segments=args.segments)
            extra = {"noise_models": {"wrench": summary(wrench)},
                     "noise_model_comparison": noise_model_comparison(results, wrench,
                                                                      directory)}
    except FusionError as exc:
        print("exo experiment: " + " ".join(str(exc).split()), file=sys.stderr)
        return EXIT_INVALID
    settings = {"seed": args.seed, "operator_strength": args.operator_strength,
                "noise_model": args.noise_model or "the files'"}
    if args.out:
        data = write_outputs(results, Path(args.out), directory, extra, **settings)
    else:
        data = summary(results)
        data.update(extra)
        data["settings"] = settings
    if args.json:
        print(json.dumps(data))
    else:
        for key, p in data["ttests"].items():
            d = data["paired"][key]
            print(f"{key}: compensated - uncompensated {_g3(d['mean_difference'] * 1e3)} mW "
                  f"(d_z {_g3(d['d_z'])}), paired p = {_g3(d['p'])}, Welch p = {_g3(p)}")
        if args.out:
            print(f"report: {Path(args.out) / 'report.md'}")
    return 0


def _experiment_handle(args: argparse.Namespace) -> int:
    """``exo experiment --params FILE``: the sensor reduction of another arm's file on
    the handle trial (:mod:`exo_sim.handle_experiment`)."""
    from exo_fusion.sensors import FusionError
    from exo_sim.handle_experiment import run

    if args.bimanual or args.task is not None or args.noise_model not in (None, "constant") \
            or args.config_dir or args.operator_strength != 1.0 or args.workers is not None:
        print("exo experiment: --params takes --trials, --seed, --segments, --out and "
              "--json only", file=sys.stderr)
        return EXIT_INVALID
    out = args.out or "results_handle"
    try:
        results = run(args.params, out, trials=args.trials, seed=args.seed,
                      segments=args.segments)
    except (FusionError, ValueError) as exc:  # HandleError, TaskError are ValueErrors
        print("exo experiment: " + " ".join(str(exc).split()), file=sys.stderr)
        return EXIT_INVALID
    except OSError as exc:
        print(f"exo experiment: cannot write {out}: {exc.strerror}", file=sys.stderr)
        return EXIT_INVALID
    if args.json:
        print(json.dumps({k: results[k] for k in ("predicted", "cases", "tests", "refused")}))
    else:
        print(f"report: {Path(out) / 'report.md'}")
    return 0


def _experiment_bimanual(args: argparse.Namespace, directory: Any) -> int:
    from pathlib import Path

    from exo_fusion.sensors import FusionError
    from exo_sim.bimanual import TASKS
    from exo_sim.bimanual_experiment import run_bimanual_experiment, summary, write_outputs
    from exo_sim.experiment import progress_bar

    if args.noise_model == "both":
        print("exo experiment: --bimanual takes --noise-model constant or wrench, not both",
              file=sys.stderr)
        return EXIT_INVALID
    tasks = TASKS if args.task in (None, "both") else (args.task,)
    try:
        results = run_bimanual_experiment(args.trials, seed=args.seed, tasks=tasks,
                                          workers=args.workers,
                                          progress=None if args.json else progress_bar,
                                          segments=args.segments, config_dir=directory,
                                          operator_strength=args.operator_strength,
                                          noise_model=args.noise_model)
    except (FusionError, ValueError) as exc:  # a refused file, task or target
        print("exo experiment: " + " ".join(str(exc).split()), file=sys.stderr)
        return EXIT_INVALID
    settings = {"seed": args.seed, "tasks": list(tasks), "segments": args.segments,
                "operator_strength": args.operator_strength,
                "noise_model": args.noise_model or "the files'"}
    if args.out:
        data = write_outputs(results, Path(args.out), directory, args.noise_model, **settings)
    else:
        data = summary(results, directory, args.noise_model)
        data["settings"] = settings
    if args.json:
        print(json.dumps(data))
    else:
        for task, block in data["tasks"].items():
            for key, d in block["tests"].items():
                print(f"{task} {key}: compensated - uncompensated "
                      f"{_g3(d['mean_difference'] * 1e3)} mW (d_z {_g3(d['d_z'])}), "
                      f"paired p = {_g3(d['p'])}, Welch p = {_g3(d['welch_p'])}")
        if args.out:
            print(f"report: {Path(args.out) / 'report.md'}")
    return 0


def _sweep(args: argparse.Namespace) -> int:
    from pathlib import Path

    from exo_fusion.sensors import FusionError
    from exo_sim.experiment import progress_bar
    from exo_sim.sweep import DEFAULT_TRIALS, run_sweep, table, write_outputs

    grid = {axis: tuple(values) for axis, values in (
        ("reading", args.reading), ("q_scale", args.q_scale), ("strength", args.strength),
        ("stiffness", args.stiffness), ("noise_model", args.noise_model)) if values}
    try:
        data = run_sweep(grid, trials=DEFAULT_TRIALS if args.trials is None else args.trials,
                         seed=args.seed, segments=args.segments, workers=args.workers,
                         progress=None if args.json else progress_bar,
                         config_dir=Path(args.config_dir) if args.config_dir else None)
    except (ValueError, FusionError) as exc:
        print("exo sweep: " + " ".join(str(exc).split()), file=sys.stderr)
        return EXIT_INVALID
    if args.out:
        write_outputs(data, Path(args.out))
    if args.json:
        print(json.dumps(data))
    else:
        print("\n".join(table(data)))
        if args.out:
            print(f"report: {Path(args.out) / 'sweep.md'}")
    return 0


def _replay(args: argparse.Namespace) -> int:
    from exo_bag import BagError
    from exo_fusion.sensors import FusionError

    from .replay import replay

    from exo_bringup.cycle import node_values

    try:
        config = _config(args)
        # Every node's own parameters of the file too (sensor watch, PD gains...).
        result = replay(args.bag, config, args.out, args.namespace, node_values(args.params))
    except (FusionError, BagError) as exc:
        print("exo replay: " + " ".join(str(exc).split()), file=sys.stderr)
        return EXIT_INVALID
    if args.json:
        print(json.dumps(result.summary()))
        return 0
    print(f"exo replay: {args.bag} ({result.namespace}) with {args.params}: {result.cycles} "
          f"cycles ({result.skipped} joint states before the recorded loop started or every "
          f"wrench was in) -> {args.out}")
    if result.compared:
        print(f"  fused torque RMS against the recorded one ({result.compared} cycles) [N·m]: "
              + " ".join(f"J{j + 1} {v:.4f}" for j, v in enumerate(result.rms)))
    else:
        print("  the bag has no recorded fusion/joint_torques to compare with")
    return 0


def _report(args: argparse.Namespace) -> int:
    from pathlib import Path

    from exo_bag import BagError

    from exo_core.names import EXO_UL8
    from exo_fusion.sensors import FusionError

    from .replay import bag_metrics, write_report

    try:
        layout = EXO_UL8
        if args.params:  # another arm's bags: its joints, F/T frames and torque limits
            from exo_fusion.params import load_config

            layout = load_config(args.params).arm
        metrics = [bag_metrics(bag, args.namespace, layout) for bag in args.bags]
    except (BagError, FusionError) as exc:
        print("exo report: " + " ".join(str(exc).split()), file=sys.stderr)
        return EXIT_INVALID
    if args.out:
        write_report(metrics, Path(args.out))
    if args.json:
        print(json.dumps({m.path: m.summary() for m in metrics}))
        return 0
    for m in metrics:
        print(f"{m.path} ({m.namespace}, {m.duration:.1f} s): power exchange "
              + ", ".join(f"{s} {p * 1e3:.3f} mW" for s, p in m.power_exchange.items())
              + ("; actuation stress [%] " + " ".join(f"J{j + 1} {v:.2f}"
                                                     for j, v in enumerate(m.actuation_stress))
                 if m.actuation_stress else "; no fusion/joint_torques"))
    if args.out:
        print(f"report: {Path(args.out) / 'report.md'}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="exo", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    tune = sub.add_parser("tune", help="report the fusion filter of a parameter file")
    tune.add_argument("params", help="ROS 2 parameter file (e.g. config/config_b.yaml)")
    tune.add_argument("--json", action="store_true", help="print one JSON object")
    tune.add_argument("--uncompensated", choices=("zero_reading", "rows_removed"),
                      help="report the set without re-tuning (compensate: false), in this "
                           "reading (see the uncompensated parameter)")
    tune.add_argument("--side", choices=("right", "left"), default=None,
                      help="the arm whose kinematics R(θ) uses (default: the file's side)")
    tune.add_argument("--posture", type=float, nargs="+", metavar="Q",
                      help="one joint angle [rad] per joint, for R(θ) and the contributions "
                           "there (default: EXO-UL8's task's centre marker; another arm's "
                           "rest_posture)")
    tune.add_argument("--plot", metavar="PNG",
                      help="draw the contributions along the task's path with R(θ)")
    tune.set_defaults(func=_tune)
    bringup = sub.add_parser("bringup", help="run one arm's graph in one process (or a "
                                             "robot file's arms)")
    bringup.add_argument("params", nargs="?", default=None, help="ROS 2 parameter file")
    bringup.add_argument("--robot", default=None, metavar="FILE",
                         help="a robot file (config/robot_bimanual.yaml): every arm it lists, "
                              "instead of PARAMS")
    arms = bringup.add_mutually_exclusive_group()
    arms.add_argument("--per-arm-process", dest="per_arm_process", action="store_true",
                      default=None,
                      help="with --robot: one exo bringup process per arm (the default)")
    arms.add_argument("--one-process", dest="per_arm_process", action="store_false",
                      help="with --robot: every arm composed in this one process")
    bringup.add_argument("--emulate", action="store_true",
                         help="start the robot's twin as a process and run against it")
    bringup.add_argument("--twin", action="store_true",
                         help="run against a twin already running (exo twin) for the namespace")
    bringup.add_argument("--port-base", type=int, default=None,
                         help="the twin's port base (default: the namespace's)")
    bringup.add_argument("--namespace", default=None, help="arm namespace (default right)")
    bringup.add_argument("--side", choices=("right", "left"), default=None,
                         help="the arm's URDF for the fusion (default: the namespace's when "
                              "it is right or left, else the file's side)")
    bringup.add_argument("--seconds", type=float, default=None, help="stop after this long")
    bringup.set_defaults(func=_bringup)
    twin = sub.add_parser("twin", help="the emulated robot of one arm (or of a robot file's "
                                       "arms), as its own process")
    from exo_bringup.twin import add_arguments as twin_arguments

    twin_arguments(twin)  # python -m exo_bringup.twin takes the same
    from exo_sim.operator_twin import TASKS
    from exo_sim.operator_twin import add_arguments as operator_arguments

    operator_arguments(twin)  # python -m exo_sim.operator_twin takes the same
    twin.set_defaults(func=_twin, twin_parser=twin)
    sim = sub.add_parser("sim", help="one trial of the paper's task on the simulated arm")
    sim.add_argument("params", nargs="?", default=None,
                     help="ROS 2 parameter file (sensor set, filter)")
    sim.add_argument("--robot", default=None, metavar="FILE",
                     help="both arms of a robot file (config/robot_bimanual.yaml), each on "
                          "its parameter file: one bimanual trial, a stack per arm")
    sim.add_argument("--task", choices=TASKS, default=None,
                     help="with --robot: carry an object (default) or a mirrored reach")
    sim.add_argument("--no-compensate", action="store_true",
                     help="the uncompensated filter (full-set R, missing rows removed)")
    sim.add_argument("--seed", type=int, default=1, help="trial seed (default 1)")
    sim.add_argument("--fast", action="store_true",
                     help="the fast path (the nodes' step logic without the middleware)")
    sim.add_argument("--segments", type=int, default=16,
                     help="only the first N of the task's 16 moves (default 16)")
    sim.add_argument("--bag", default=None, help="record the graph's topics into this new bag")
    sim.add_argument("--realtime", action="store_true",
                     help="pace the graph to the wall clock (never faster than real time)")
    from exo_sim.faults import SENSOR_FAULTS

    sim.add_argument("--fault", action="append", default=[], metavar="[KIND:]SENSOR@S[-S]",
                     help="a sensor fault from S seconds (until the second S), KIND one of "
                          f"{', '.join(SENSOR_FAULTS)} (default unplug; see docs/faults.md), "
                          "or drive:J<1-7>@S (that drive faults, with an EMCY), or "
                          "control:kill@S (the control process is killed); repeatable")
    sim.add_argument("--freeze", action="append", default=[], metavar="SENSOR@S[-S]",
                     help="a sensor's box repeats its last sample from S seconds on; repeatable")
    sim.add_argument("--detach", action="store_true",
                     help="an unplugged sensor's cuff comes off too")
    sim.add_argument("--drop-uncompensated", action="store_true",
                     help="degraded sets without eq. 24 (to compare with the method)")
    sim.add_argument("--json", action="store_true", help="print one JSON object")
    sim.set_defaults(func=_sim)
    exp = sub.add_parser("experiment", help="the paper's experiment on the simulated arm")
    exp.add_argument("--trials", type=int, default=10, help="trials per case (default 10)")
    exp.add_argument("--params", default=None, metavar="FILE",
                     help="another arm's parameter file (config/panda.yaml): its full set "
                          "and the reduced sets of its exo_tune entry on the handle trial, "
                          "predictions first (exo_sim.handle_experiment)")
    exp.add_argument("--out", default=None, help="directory for report.md, figures, results.json")
    exp.add_argument("--seed", type=int, default=1, help="seed of the first trial (default 1)")
    exp.add_argument("--workers", type=int, default=None, help="processes (default: up to 2)")
    exp.add_argument("--config-dir", default=None,
                     help="directory of config_a/b/c.yaml to use (default: the shipped ones)")
    exp.add_argument("--operator-strength", type=float, default=1.0,
                     help="the operator's torque limits as a multiple of Table I (default 1)")
    exp.add_argument("--noise-model", choices=("constant", "wrench", "both"), default=None,
                     help="every case's noise_model (default: the files'); both: the cases "
                          "under each, the same seeds, compared in the report")
    exp.add_argument("--bimanual", action="store_true",
                     help="both arms: the sensor set per arm (A/A, B/B, C/C, A/B), "
                          "the bimanual tasks")
    exp.add_argument("--task", choices=("carry", "mirror", "both"), default=None,
                     help="with --bimanual: carry an object, a mirrored reach, or both "
                          "(default both)")
    exp.add_argument("--segments", type=int, default=16,
                     help="moves of the task per trial (default 16, the paper's; fewer "
                          "for a quick look)")
    exp.add_argument("--json", action="store_true", help="print one JSON object")
    exp.set_defaults(func=_experiment)
    sweep = sub.add_parser("sweep", help="the Fig. 7 tests over a grid: predicted and measured")
    sweep.add_argument("--trials", type=int, default=None,
                       help="trials per case and cell (default 3; at least 2)")
    sweep.add_argument("--segments", type=int, default=16,
                       help="moves of the task per trial (default 16, the paper's)")
    sweep.add_argument("--reading", nargs="+", default=None, metavar="READING",
                       help="readings of uncompensated (default: zero_reading rows_removed)")
    sweep.add_argument("--q-scale", nargs="+", type=float, default=None, metavar="S",
                       help="scales of the process noise Q (default: 1 0.1 0.01)")
    sweep.add_argument("--strength", nargs="+", type=float, default=None, metavar="S",
                       help="operator strength, multiples of Table I (default: 1 2)")
    sweep.add_argument("--stiffness", nargs="+", type=float, default=None, metavar="S",
                       help="operator joint stiffness and damping multiples (default: 1 2)")
    sweep.add_argument("--noise-model", nargs="+", choices=("constant", "wrench"), default=None,
                       help="noise models, a factor of the grid (default: constant)")
    sweep.add_argument("--seed", type=int, default=1, help="seed of the first trial (default 1)")
    sweep.add_argument("--workers", type=int, default=None, help="processes (default: all CPUs)")
    sweep.add_argument("--config-dir", default=None,
                       help="directory of config_a/b/c.yaml to use (default: the shipped ones)")
    sweep.add_argument("--out", default=None, help="directory for sweep.md, sweep.png, sweep.json")
    sweep.add_argument("--json", action="store_true", help="print one JSON object")
    sweep.set_defaults(func=_sweep)
    from .bag_cli import register

    register(sub)  # exo record, exo play
    rep = sub.add_parser("replay", help="re-run fusion/admittance/PD on a bag with other params")
    rep.add_argument("bag", help="bag directory (rosbag2 MCAP) with joint_states and wrenches")
    rep.add_argument("--params", required=True, help="ROS 2 parameter file to replay with")
    rep.add_argument("--out", required=True, help="new bag directory for inputs and new outputs")
    rep.add_argument("--namespace", default=None, help="the arm (default: the bag's only one)")
    rep.add_argument("--no-compensate", action="store_true", help="the uncompensated filter")
    rep.add_argument("--json", action="store_true", help="print one JSON object")
    rep.set_defaults(func=_replay)
    report = sub.add_parser("report", help="power exchange and actuation stress of bags")
    report.add_argument("bags", nargs="+", help="bag directories")
    report.add_argument("--namespace", default=None, help="the arm (default: the only one)")
    report.add_argument("--params", default=None, metavar="FILE",
                        help="the arm's parameter file (default EXO-UL8's description)")
    report.add_argument("--out", default=None, help="directory for report.md and PNG figures")
    report.add_argument("--json", action="store_true", help="print one JSON object")
    report.set_defaults(func=_report)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """``exo``: the exit status of the subcommand.

    SIGINT and SIGTERM end any subcommand with status 0. Those with nodes or a
    bag (:data:`STOPS_ITSELF`) stop cleanly themselves (torque off, bag
    closed): around them a signal only sets a flag they take up, since a
    ``KeyboardInterrupt`` while rclpy objects are alive may be raised inside a
    callback from C++ and abort. The others are interrupted (one line on stderr).
    Once the subcommand is done, both signals are ignored (the process is ending).
    """
    args = build_parser().parse_args(argv)
    from exo_core.shutdown import StopOnSignals

    try:
        with StopOnSignals(armed=args.command in STOPS_ITSELF, ignore_after=argv is None):
            return int(args.func(args))
    except KeyboardInterrupt:
        print(f"exo {args.command}: stopped", file=sys.stderr)
        return 0


if __name__ == "__main__":
    raise SystemExit(main())
