"""``exo sim --robot FILE``: one bimanual trial through both arms' stacks (a process per
arm, in the robot file's namespaces), stopped by Ctrl-C; and the arguments it refuses.
The trial's equality with the fast path is in test_bimanual.py."""

from __future__ import annotations

import re

import signal

import pytest
from rosgraph_msgs.msg import Clock

from conftest import CONFIG, wait_for
from ros_processes import Probe, Process, child_pids, console_script, pid_alive


def test_exo_sim_robot_runs_a_stack_per_arm_and_ctrl_c_ends_them(tmp_path) -> None:
    """``exo sim --robot FILE``: one stack process per arm, in the file's namespaces, on
    one clock; SIGINT ends the trial with status 0 and no stack left behind."""
    robot = tmp_path / "robot.yaml"
    robot.write_text("arms:\n"
                     f"  - {{namespace: r_sim, side: right, params: {CONFIG / 'config_c.yaml'}}}\n"
                     f"  - {{namespace: l_sim, side: left, params: {CONFIG / 'config_b.yaml'}}}\n")
    exo = console_script("exo_tools", "exo")
    with Probe() as probe:
        clock = probe.collect(Clock, "/clock")
        with Process(exo + ["sim", "--robot", str(robot), "--segments", "1"]) as sim:
            names = [("/r_sim", "joint_can"), ("/l_sim", "joint_can")]
            probe.spin_until(lambda: all(n in probe.node_names() for n in names)
                             or not sim.running(), timeout=90)
            assert sim.running(), sim.stderr
            probe.spin_until(lambda: (bool(clock) and clock[-1].clock.sec * 1e9
                                        + clock[-1].clock.nanosec > 1e8)
                             or not sim.running(), timeout=90)  # in its lock-step loop
            assert sim.running(), sim.stderr
            stacks = child_pids(sim.pid)
            publishers = probe.node.count_publishers("/clock")
            assert len(stacks) == 2, stacks  # a stack per arm
            assert sim.stop(signal.SIGINT, timeout=60) == 0, sim.stderr
    assert publishers == 1  # one /clock for both stacks
    assert "stopped by SIGINT at step" in sim.stderr, sim.stderr
    assert "Traceback" not in sim.stderr, sim.stderr
    assert wait_for(lambda: not [p for p in stacks if pid_alive(p)], timeout=10)


def test_exo_sim_robot_ctrl_c_while_its_stacks_start_leaves_none_behind(tmp_path) -> None:
    """SIGINT as soon as both stack processes exist (they are still starting: the graph
    waits for them): status 0, no trial, and neither stack left running."""
    robot = tmp_path / "robot.yaml"
    c, b = CONFIG / "config_c.yaml", CONFIG / "config_b.yaml"
    robot.write_text("arms:\n"
                     f"  - {{namespace: r_start, side: right, params: {c}}}\n"
                     f"  - {{namespace: l_start, side: left, params: {b}}}\n")
    exo = console_script("exo_tools", "exo")
    with Process(exo + ["sim", "--robot", str(robot), "--segments", "1"]) as sim:
        wait_for(lambda: len(child_pids(sim.pid)) == 2 or not sim.running(), timeout=60,
                 what="both stack processes", period=0.02)
        stacks = child_pids(sim.pid)
        assert len(stacks) == 2, sim.stderr
        assert sim.stop(signal.SIGINT, timeout=60) == 0, sim.stderr
    assert "stopped by SIGINT at step 0: no result" in sim.stderr, sim.stderr
    assert "Traceback" not in sim.stderr, sim.stderr
    assert wait_for(lambda: not [p for p in stacks if pid_alive(p)], timeout=10)


@pytest.mark.parametrize("args, message", [
    (["--task", "carry", str(CONFIG / "config_a.yaml")], "--task is for a robot file"),
    (["--robot", str(CONFIG / "robot_bimanual.yaml"), str(CONFIG / "config_a.yaml")],
     "PARAMS and --robot exclude"),
    (["--robot", str(CONFIG / "robot_bimanual.yaml"), "--bag", "x"], "--bag: one arm's"),
    (["--robot", str(CONFIG / "robot_bimanual.yaml"), "--segments", "0"], "--segments"),
    ([], "give a parameter file"),
])
def test_exo_sim_robot_refuses_arguments_that_do_not_go_together(capsys, args, message):
    from exo_tools.cli import main

    assert main(["sim", *args]) == 2
    assert message in capsys.readouterr().err


def test_exo_sim_robot_needs_a_right_and_a_left_arm(tmp_path, capsys) -> None:
    from exo_tools.cli import main

    robot = tmp_path / "robot.yaml"
    robot.write_text("arms:\n"
                     f"  - {{namespace: a, side: right, params: {CONFIG / 'config_a.yaml'}}}\n"
                     f"  - {{namespace: b, side: right, params: {CONFIG / 'config_a.yaml'}}}\n")
    assert main(["sim", "--robot", str(robot), "--fast"]) == 2
    assert "one right and one left arm, not the sides right, right" in capsys.readouterr().err


@pytest.mark.parametrize("joint_can, message", [
    ("", re.escape("no ros__parameters for '/**' or node 'joint_can'")),
    # (the robot file's loader reads the arm's joint_can for its twin's buses first)
    ("/**/joint_can:\n  ros__parameters:\n    consumer_heartbeat_time: abc\n",
     "consumer_heartbeat_time must be a (positive )?number( \\[s\\])?, not 'abc'"),
])
def test_exo_sim_refuses_an_arm_file_the_graph_cannot_run(tmp_path, capsys, joint_can,
                                                           message) -> None:
    """An arm's file that the fusion accepts but whose joint_can the graph cannot read:
    refused before anything starts (status 2, the file named), one arm or a robot's."""
    from exo_tools.cli import main

    arm = tmp_path / "arm.yaml"
    arm.write_text("/**/fusion:\n  ros__parameters:\n    sensors: [lower, wrist]\n"
                   + joint_can)
    robot = tmp_path / "robot.yaml"
    robot.write_text("arms:\n"
                     f"  - {{namespace: right, params: {CONFIG / 'config_a.yaml'}}}\n"
                     f"  - {{namespace: left, params: {arm}}}\n")
    for args in ([str(arm)], ["--robot", str(robot)]):
        assert main(["sim", *args, "--segments", "1"]) == 2
        err = capsys.readouterr().err
        assert re.search(message, err) and str(arm) in err, err
