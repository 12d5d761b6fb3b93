"""``exo twin --robot FILE --operator TASK``: the robot's twin with the simulated person in it
(exo_sim.operator_twin), against the real drivers over UDP and exo_udp CAN."""

from __future__ import annotations

import signal

import numpy as np
import pytest

from conftest import CONFIG, free_robot, wait_for

#: The exoskeleton's pointer to the operator's [mm] at rest after the move: it is with the
#: person (0.9 mm measured); during the move a host stall on a loaded machine lets it
#: lag (1.3-1.5 mm measured idle, 20 mm in one CI run), so that is bounded loosely: a
#: braked exoskeleton would not let the person travel the move at all.
GAP_AT_REST_MM = 5.0
GAP_MOVING_MM = 50.0
#: Periods (1 ms each) at the last marker after the move, for the exoskeleton to settle:
#: at least the first, at most the second. A host stall late in the move lurches the
#: exoskeleton when the stack resumes (the cuffs' force built up meanwhile): a stack
#: stopped for 150 ms took the operator's hand 27 mm past the marker, a CI run ended
#: the usual 500 periods with a 9 mm gap. It settles then, as a person's arm would.
SETTLE_PERIODS = (500, 4000)


def slow_twin_params(tmp_path):
    """config_b.yaml with joint_can's margins widened (cycle_timeout 0.5 s, heartbeat
    timeout 1 s, the drives' consumer heartbeat 0.5 s). The person's twin is slower than
    real time next to both stacks on 2 cores (288 SYNCs/s, docs/benchmarks.md): a gap of
    its clock past the robot's 0.1 s stopped an arm in CI (42 of 142 mm followed), as a
    robot whose SYNC stalls must. This test is about following the person, so it widens
    the margins itself; the twin's own (TWIN_OVERRIDES) are the robot's."""
    path = tmp_path / "config_b_slow_twin.yaml"
    path.write_text((CONFIG / "config_b.yaml").read_text() + "\n/**/joint_can:\n"
                    "  ros__parameters:\n    cycle_timeout: 0.5\n    heartbeat_timeout: 1.0\n"
                    "    consumer_heartbeat_time: 0.5\n", encoding="utf-8")
    return path


def test_the_operator_waits_at_the_start_and_the_boxes_stream_its_cuffs(tmp_path):
    """No host: no drive is enabled, so every joint is braked and the operator stays at
    the start posture; each box streams the Mini40 reading of its cuff (bias and noise
    about the true wrench), not a constant."""
    from exo_drivers.netft import NetFTClient
    from exo_sim.operator_twin import SimulatedOperator

    op = SimulatedOperator(free_robot(tmp_path), "mirror", seed=3, segments=1)
    right = op.plants["right"]
    q0 = right.q_e.copy()
    with op.twin as twin:
        client = NetFTClient(*twin.twins["right"].addresses.ft["wrist"])
        try:
            client.start_streaming()
            samples: list[np.ndarray] = []

            def enough() -> bool:
                while (s := client.poll()) is not None:
                    samples.append(np.array(s.wrench))
                return len(samples) >= 400

            wait_for(enough, timeout=60, what="400 samples of the right wrist box")
        finally:
            client.close()
        summary = twin.summary()
    operator = summary["operator"]
    assert operator["started"] is None and operator["progress"] == 0.0
    assert right.k >= 400  # the clock stepped the plant
    assert right.braked.all()
    np.testing.assert_array_equal(right.q_e, q0)  # the brakes hold the exoskeleton
    assert np.abs(right.q_h - q0).max() < 0.01  # the person settles in the cuffs [rad]
    wrenches = np.array(samples[-50:])  # the last 50 ms (the person still settles)
    assert np.ptp(wrenches[:, 0]) > 0  # noise: not a constant
    # About the true wrench plus the box's bias (its noise s.d. is a few resolutions).
    sensor = right.ft["wrist"]
    expected = right.true_wrench["wrist"] + sensor.bias
    assert np.allclose(wrenches.mean(axis=0), expected, atol=5 * sensor.sd + 1e-3), (
        wrenches.mean(axis=0), expected)


def test_exo_twin_with_the_operator_refuses_what_it_cannot_simulate(tmp_path, capsys):
    from exo_sim import bimanual, operator_twin
    from exo_tools import cli

    assert operator_twin.TASKS == bimanual.TASKS  # the command line's copy, kept light

    two_rights = tmp_path / "two_rights.yaml"
    two_rights.write_text(f"arms:\n  - {{namespace: a, params: {CONFIG / 'config_a.yaml'}, "
                          f"side: right, port_base: 27400}}\n"
                          f"  - {{namespace: b, params: {CONFIG / 'config_a.yaml'}, "
                          f"side: right, port_base: 27500}}\n", encoding="utf-8")
    # --seconds: should a refusal fail, the twin ends by itself (not at pytest's timeout)
    assert cli.main(["twin", "--robot", str(two_rights), "--operator", "carry",
                     "--seconds", "1"]) == 2
    assert "needs one right and one left arm, not the sides right, right" in \
        capsys.readouterr().err
    robot = str(free_robot(tmp_path))
    assert cli.main(["twin", "--robot", robot, "--operator", "carry",
                     "--segments", "17", "--seconds", "1"]) == 2
    assert "segments must be 1-16, not 17" in capsys.readouterr().err
    for argv, message in (
            (["twin", str(CONFIG / "config_a.yaml"), "--operator", "carry"],
             "--operator simulates the person in both arms of a robot file"),
            (["twin", "--robot", robot, "--seed", "3"],
             "--seed and --segments are the simulated operator's"),
            (["twin", "--robot", robot, "--operator", "mirror", "--seed", "-1"],
             "--seed must be >= 0, not -1")):
        with pytest.raises(SystemExit) as exited:
            cli.main(argv)
        assert exited.value.code == 2
        assert message in capsys.readouterr().err


@pytest.mark.timeout(600)  # its own waits are the bounds (start-up, the move, the stops)
def test_both_arms_stacks_follow_the_operator_carrying_the_object(tmp_path):
    """The product's stacks (``exo bringup --robot FILE --twin``, a process per arm) against
    the twin with the operator carrying the object through one move: the operator sets
    off once all 14 drives are enabled, its hands travel the move, and the exoskeleton's
    pointers stay with the operator's. Then Ctrl-C to the supervisor alone ends both
    arms' processes with the torque off, status 0, no orphans. A wrench command is
    refused (the cuffs make the wrenches)."""
    from exo_bringup.twin import TwinProcess
    from ros_processes import Process, child_pids, console_script, pid_alive

    robot = free_robot(tmp_path, str(slow_twin_params(tmp_path)))
    exo = console_script("exo_tools", "exo")
    with TwinProcess(robot=robot, module="exo_sim.operator_twin",
                     args=["--operator", "carry", "--segments", "1"]) as twin:
        # The cuffs make the wrenches: a wrench on stdin is refused, the twin runs on.
        twin.set_wrench("wrist", [1.0, 0.0, 0.0, 0.0, 0.0, 0.0], namespace="left")
        wait_for(lambda: "command refused: the simulated operator's cuffs make the "
                 "wrenches" in twin.stderr, timeout=20, what="the wrench refused")
        with Process(exo + ["bringup", "--robot", str(robot), "--twin"]) as bringup:
            wait_for(lambda: "operator done" in twin.stdout or not bringup.running(),
                     timeout=240, what="the operator done with the move", period=0.2)
            assert bringup.running(), bringup.stderr
            done = twin.status()["arms"]["right"]["syncs"]  # then a rest at the marker

            def at_rest() -> bool:
                status = twin.status()
                rested = status["arms"]["right"]["syncs"] - done
                gaps = status["operator"]["pointer_gap_mm"].values()
                return rested >= SETTLE_PERIODS[1] or (
                    rested >= SETTLE_PERIODS[0] and max(gaps) < GAP_AT_REST_MM)

            wait_for(at_rest, timeout=60, what="the rest after the move", period=0.2)
            # Each arm's fusion on its own URDF (the per-arm processes got --side).
            assert "/right running exo_ul8_right.urdf" in bringup.stdout, bringup.stdout
            assert "/left running exo_ul8_left.urdf" in bringup.stdout, bringup.stdout
            children = child_pids(bringup.pid)
            assert len(children) == 2  # one plain `exo bringup` per arm (the default)
            assert bringup.stop(signal.SIGINT, timeout=90) == 0, bringup.stderr
        assert not [pid for pid in children if pid_alive(pid)]  # no orphans
        assert "Traceback" not in bringup.stderr, bringup.stderr
        summary = twin.stop(signal.SIGINT)
    assert "operator set off at period" in twin.stdout
    operator = summary["operator"]
    assert operator["progress"] == 1.0 and operator["task"] == "carry"
    for ns, arm in operator["arms"].items():
        gaps = {k: arm[k] for k in ("pointer_gap_mm", "max_pointer_gap_mm",
                                    "operator_travel_mm", "task_travel_mm")}
        why = (ns, gaps, summary["arms"][ns]["cycles"], bringup.stderr[-3000:])
        # The hand got to the marker (the object's move: 141.8 mm), the exoskeleton with it.
        assert arm["operator_travel_mm"] > 0.9 * arm["task_travel_mm"] > 100, why
        assert arm["pointer_gap_mm"] < GAP_AT_REST_MM, why
        assert arm["max_pointer_gap_mm"] < GAP_MOVING_MM, why
    for ns, arm in summary["arms"].items():
        for nid, drive in arm["drives"].items():
            states = [s for _, s in drive["events"]]
            assert "operation enabled" in states, (ns, nid, states, bringup.stderr)
            assert drive["state"] != "operation enabled", (ns, nid, states)  # torque off
