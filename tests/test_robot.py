"""The robot file (both arms of EXO-UL8): its loader, ``exo twin --robot`` and
``exo bringup --robot`` (real files, real processes, real UDP on 127.0.0.1)."""

from __future__ import annotations

import signal
import textwrap
from pathlib import Path
from typing import Any

import pytest

from conftest import CONFIG, free_robot, wait_for
from exo_bringup.robot import ArmSpec, load_robot
from exo_bringup.twin import PORT_BASES, twin_addresses

ROBOT = CONFIG / "robot_bimanual.yaml"


def write(path: Path, text: str) -> Path:
    path.write_text(textwrap.dedent(text), encoding="utf-8")
    return path


# ------------------------------------------------------------------ the loader

def test_the_shipped_robot_file_has_both_arms_on_their_namespaces_ports():
    robot = load_robot(ROBOT)
    assert robot.namespaces == ["right", "left"]
    assert [a.port_base for a in robot] == [PORT_BASES["right"], PORT_BASES["left"]]
    assert robot.arm("/left").params == (CONFIG / "config_a.yaml").resolve()
    assert robot.arm("left").addresses == twin_addresses("left")
    with pytest.raises(KeyError, match="no arm 'elbow'.*right, left"):
        robot.arm("elbow")


def test_params_are_relative_to_the_robot_file_and_port_base_is_optional(tmp_path):
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "a.yaml").write_text((CONFIG / "config_a.yaml").read_text())
    robot = load_robot(write(tmp_path / "robot.yaml", """\
        arms:
          - {namespace: /right/, params: sub/a.yaml, port_base: 30000}
          - {namespace: arm_3, params: sub/a.yaml, side: left}
        """))
    assert robot.path == (tmp_path / "robot.yaml").resolve()
    assert robot.arms[0] == ArmSpec("right", (tmp_path / "sub" / "a.yaml").resolve(), 30000)
    assert robot.arms[1].port_base == twin_addresses("arm_3").ft["upper"][1]
    assert [a.side for a in robot] == ["right", "left"]  # the namespace's, or the file's
    assert robot.arms[0].ports == [30000, 30001, 30002, 30010, 30011, 30012]


A = str(CONFIG / "config_a.yaml")  # an absolute path stays as it is


@pytest.mark.parametrize("text, message", [
    ("[1, 2]", "expected a mapping with 'arms', not list"),
    ("arms: []\nrobot: x\n", "unknown key\\(s\\) 'robot'"),
    ("arms: []\n", "'arms' must be a non-empty list"),
    ("arms: {right: x}\n", "'arms' must be a non-empty list"),
    ("arms: [right]\n", "arms\\[0\\]: expected a mapping"),
    (f"arms: [{{namespace: right, params: {A}, buses: [can0]}}]\n",
     "arms\\[0\\]: unknown key\\(s\\) 'buses'"),
    ("arms: [{namespace: right}]\n", "arms\\[0\\]: missing 'params'"),
    (f"arms: [{{params: {A}}}]\n", "arms\\[0\\]: missing 'namespace'"),
    (f"arms: [{{namespace: 3, params: {A}}}]\n", "namespace must be a string, not 3"),
    (f"arms: [{{namespace: 'a b', params: {A}}}]\n", "namespace 'a b' is not a ROS name"),
    (f"arms: [{{namespace: right, params: {A}}}, {{namespace: /right, params: {A}, "
     "port_base: 30000}]\n", "arms\\[1\\]: duplicate namespace 'right'"),
    ("arms: [{namespace: right, params: 7}]\n", "params must be a file path"),
    ("arms: [{namespace: right, params: nowhere.yaml}]\n",
     "parameter file 'nowhere.yaml' not found"),
    (f"arms: [{{namespace: right, params: {A}, port_base: '27100'}}]\n",
     "port_base must be an integer, not '27100'"),
    (f"arms: [{{namespace: right, params: {A}, port_base: true}}]\n",
     "port_base must be an integer, not True"),
    (f"arms: [{{namespace: right, params: {A}, port_base: 65530}}]\n",
     "port base 65530 puts the twin's ports outside"),
    (f"arms: [{{namespace: right, params: {A}, port_base: 30000}}, "
     f"{{namespace: left, params: {A}, port_base: 30010}}]\n",
     "arms\\[1\\]: the twin ports of /left \\(port_base 30010\\) overlap those of /right "
     "\\(port 30010"),
    ("arms: [\n", "not YAML"),
    (f"arms: [{{namespace: arm_3, params: {A}}}]\n", "side missing: the arm /arm_3 needs side"),
    (f"arms: [{{namespace: left, params: {A}, side: middle}}]\n",
     "side must be one of right, left, not 'middle'"),
])
def test_a_bad_robot_file_is_refused_naming_the_problem(tmp_path, text, message):
    path = write(tmp_path / "robot.yaml", text)
    with pytest.raises(ValueError, match=message) as info:
        load_robot(path)
    assert str(path) in str(info.value)  # the message names the file


def test_the_twin_ports_are_each_arms_own_boxes_and_buses(tmp_path):
    """Another arm's twin binds a box per F/T sensor of its description and a bus per
    joint_can bus (the Panda with 5 buses: base+0 and base+10..14), read off its file:
    an overlap beyond EXO-UL8's 3 boxes and 3 buses is refused too."""
    panda = (CONFIG / "panda.yaml").read_text(encoding="utf-8")
    five = panda.replace('buses: ["can0=1,2,3", "can1=4,5,6", "can2=7"]',
                         'buses: ["can0=1,2", "can1=3,4", "can2=5", "can3=6", "can4=7"]')
    assert five != panda
    (tmp_path / "panda5.yaml").write_text(five, encoding="utf-8")
    robot = load_robot(write(tmp_path / "robot.yaml", """\
        arms:
          - {namespace: right, params: panda5.yaml, port_base: 30000}
        """))
    assert robot.arms[0].ports == [30000, 30010, 30011, 30012, 30013, 30014]
    # EXO-UL8's arm at base 30004 binds 30004-30006 and 30014-30016: its first bus is
    # the Panda's fifth (EXO-UL8's own count, 30010-30012, would not see it).
    with pytest.raises(ValueError, match="overlap those of /right \\(port 30014"):
        load_robot(write(tmp_path / "robot2.yaml", f"""\
            arms:
              - {{namespace: right, params: panda5.yaml, port_base: 30000}}
              - {{namespace: left, params: {A}, port_base: 30004}}
            """))
    (tmp_path / "bad.yaml").write_text(panda.replace("panda_joint7]", "no_such_joint]"),
                                       encoding="utf-8")
    with pytest.raises(ValueError, match="arms\\[0\\]: parameter file 'bad.yaml': .*no_such_joint"):
        load_robot(write(tmp_path / "robot3.yaml", """\
            arms: [{namespace: right, params: bad.yaml}]
            """))


def test_a_missing_robot_file_is_refused(tmp_path):
    with pytest.raises(ValueError, match="missing.yaml: cannot be read"):
        load_robot(tmp_path / "missing.yaml")


# ------------------------------------------------------------------ exo twin --robot

def test_one_twin_process_emulates_both_arms_independently(tmp_path):
    import numpy as np

    from exo_bringup.twin import TwinProcess
    from exo_drivers.netft import NetFTClient

    robot = load_robot(free_robot(tmp_path))
    with TwinProcess(robot=robot.path) as twin:
        assert [line.split(" ready")[0] for line in twin.ready_lines] == [
            "exo twin: /right", "exo twin: /left"]
        assert twin.arms == {a.namespace: a.addresses for a in robot}
        clients = {ns: NetFTClient(*twin.arms[ns].ft["upper"]) for ns in ("right", "left")}
        try:
            for client in clients.values():
                client.start_streaming()
            pushed = [4.0, -1.0, 2.5, 0.1, 0.0, -0.2]
            twin.set_wrench("upper", pushed, namespace="left")

            def newest(ns: str) -> Any:
                sample = None
                while (s := clients[ns].poll()) is not None:
                    sample = s
                return sample

            def left_pushed() -> bool:
                sample = newest("left")
                return sample is not None and np.allclose(sample.wrench, pushed, atol=1e-5)

            wait_for(left_pushed, timeout=20, what="the left arm's upper box to stream the push")
            right = wait_for(lambda: newest("right"), timeout=20, what="a right sample")
            assert np.allclose(right.wrench, 0.0)  # the right arm's box is untouched
            # A wrench for an arm the robot has not is refused, naming the arms.
            twin.send({"namespace": "elbow", "wrench": {"upper": [0.0] * 6}})
            wait_for(lambda: "no arm 'elbow' (arms: right, left)" in twin.stderr, timeout=20,
                     what="the refusal on stderr")
        finally:
            for client in clients.values():
                client.close()
        summary = twin.stop(signal.SIGINT)
    assert "Traceback" not in twin.stderr
    assert list(summary["arms"]) == ["right", "left"]
    for ns, arm in summary["arms"].items():
        assert arm["namespace"] == ns and arm["cycles"]["syncs"] > 0  # the one clock ticks both
        assert sorted(arm["drives"], key=int) == [str(n) for n in range(1, 8)]


def test_a_robot_twin_whose_port_is_taken_binds_nothing(tmp_path):
    import socket

    from exo_bringup.twin import TwinError, TwinProcess

    robot = load_robot(free_robot(tmp_path))
    taken = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    taken.bind(("127.0.0.1", robot.arm("left").ports[-1]))  # the left arm's last bus
    try:
        with pytest.raises(TwinError, match="cannot bind"):
            TwinProcess(robot=robot.path).start()
    finally:
        taken.close()
    # The right arm's ports, bound before the left's failed, were released.
    from exo_bringup.twin import free_port_base as first_free

    assert first_free([robot.arm("right").port_base]) == robot.arm("right").port_base


# ------------------------------------------------------------------ exo bringup --robot

def test_exo_bringup_robot_one_process_runs_both_arms_and_ends_torque_off(tmp_path):
    """Both arms composed in one process (``--one-process``), each on its own URDF: the
    drives of one arm at least reach Operation Enabled, every drive ends with the torque off,
    status 0. The other arm's enabling is not required here: on these 2 cores one
    process cannot hold two arms at 1 kHz (docs/benchmarks.md: 74 % of the cycles
    missed), and in one CI run its drives' heartbeat watchdog kept them from Operation
    Enabled for the whole run. The default design, one process per arm, is required to
    enable both (tests/test_operator_twin.py)."""
    from exo_bringup.twin import TwinProcess
    from ros_processes import Process, console_script

    robot = free_robot(tmp_path, "config_b.yaml")  # two sensors: the lightest full arm
    exo = console_script("exo_tools", "exo")
    with TwinProcess(robot=robot) as twin:
        with Process(exo + ["bringup", "--robot", str(robot), "--twin", "--one-process",
                            "--seconds", "2"]) as bringup:
            assert bringup.wait(timeout=120) == 0, bringup.stderr
        summary = twin.stop(signal.SIGINT)
    # Each arm's fusion on its own URDF, though both arms share one parameter file.
    assert "/right running exo_ul8_right.urdf" in bringup.stdout, bringup.stdout
    assert "/left running exo_ul8_left.urdf" in bringup.stdout, bringup.stdout
    assert "Traceback" not in bringup.stderr, bringup.stderr
    enabled = [ns for ns, arm in summary["arms"].items()
               if all("operation enabled" in [s for _, s in d["events"]]
                      for d in arm["drives"].values())]
    assert enabled, (summary, bringup.stderr)  # one arm at least was driven
    for ns, arm in summary["arms"].items():  # and every drive ends with the torque off
        for nid, drive in arm["drives"].items():
            assert drive["state"] != "operation enabled", (ns, nid, drive, bringup.stderr)


@pytest.mark.parametrize("args, message", [
    (["--robot", str(ROBOT), str(CONFIG / "config_a.yaml")], "PARAMS and --robot exclude"),
    (["--robot", str(ROBOT), "--namespace", "left"], "--namespace, --port-base and --side are"),
    (["--robot", str(ROBOT), "--side", "left"], "--namespace, --port-base and --side are"),
    ([str(CONFIG / "config_a.yaml"), "--one-process"], "are for a robot file"),
    ([], "give a parameter file"),
])
def test_exo_bringup_refuses_arguments_that_do_not_go_together(capsys, args, message):
    from exo_tools.cli import main

    assert main(["bringup", *args]) == 2
    assert message in capsys.readouterr().err


def test_a_bad_robot_file_is_refused_by_exo_bringup_before_anything_starts(tmp_path, capsys):
    from exo_tools.cli import main

    bad = write(tmp_path / "robot.yaml", "arms: [{namespace: right}]\n")
    assert main(["bringup", "--robot", str(bad), "--emulate"]) == 2
    assert "arms[0]: missing 'params'" in capsys.readouterr().err


# The default design (a process per arm) to Operation Enabled and Ctrl-C to its supervisor:
# tests/test_operator_twin.py, against the robot twin with the simulated person in it.


# ------------------------------------------------------------------ bimanual.launch.py robot:=

def test_the_robot_launch_plan_is_each_arm_on_its_ports_and_one_twin():
    from exo_bringup.launch_plan import check_bimanual_arguments, robot_plan

    plan = robot_plan(ROBOT, emulate=True, composed=True, python="python3")
    assert plan.robot == str(ROBOT.resolve())
    assert plan.twin == ("python3", "-m", "exo_bringup.twin", "--robot", str(ROBOT.resolve()),
                         "--linger", "4")
    assert [a.namespace for a in plan.arms] == ["right", "left"]
    for arm, base in zip(plan.arms, (27100, 27200)):
        assert arm.twin is None and arm.composed and arm.port_base == base  # the robot's twin
        assert arm.node_overrides["ft_upper"]["port"] == base
        assert arm.node_overrides["joint_can"]["buses"][0] == f"udp://127.0.0.1:{base + 10}=1,2,3"
        assert list(arm.overrides_document())[0].startswith(f"/{arm.namespace}/")
        # Each arm its URDF: the left's overrides the file's side (right).
        assert arm.node_overrides["fusion"].get("side", "right") == arm.namespace
    check_bimanual_arguments("", "a.yaml", "b.yaml")  # the two-file form
    with pytest.raises(ValueError, match="robot:= and right_params:=/left_params:= exclude"):
        check_bimanual_arguments(str(ROBOT), "a.yaml", "")
    # twin:= a robot twin already running (with the simulated person: exo twin --operator):
    # the same arms on the twin's ports, and no twin process of the launch's own.
    running = robot_plan(ROBOT, twin=True, python="python3")
    assert running.twin is None
    for arm, emulated in zip(running.arms, robot_plan(ROBOT, emulate=True).arms):
        assert arm.emulate and arm.twin is None
        assert arm.node_overrides == emulated.node_overrides
    with pytest.raises(ValueError, match="emulate:= starts a twin, twin:= uses a running one"):
        robot_plan(ROBOT, emulate=True, twin=True)
    with pytest.raises(ValueError, match="twin:= runs the arms of a robot file"):
        check_bimanual_arguments("", "", "", twin=True)


def test_arms_sharing_a_device_on_the_robot_are_refused(tmp_path, capsys):
    """On the robot itself (no twin) two arms on one CAN channel would both be masters
    of drives 1-7: refused, naming the devices, by every way of starting them. The
    shipped file (both arms on config_a.yaml, the nodes' default buses and boxes) is for
    the twin; a file per arm with its own buses and boxes passes."""
    from exo_bringup.launch_plan import robot_plan
    from exo_bringup.robot import check_own_devices, shared_devices
    from exo_tools.cli import main

    shared = shared_devices(load_robot(ROBOT))
    assert "/left's joint_can and /right's joint_can both open CAN socketcan:can0" in shared
    assert any("ft_wrist" in s and "F/T box 127.0.0.1:49152" in s for s in shared)
    with pytest.raises(ValueError, match="without --emulate or --twin.*can0"):
        robot_plan(ROBOT)
    assert main(["bringup", "--robot", str(ROBOT)]) == 2
    assert "both open CAN socketcan:can1" in capsys.readouterr().err
    text = (CONFIG / "config_a.yaml").read_text()
    for i, sensor in enumerate(("upper", "lower", "wrist")):
        text = text.replace(f"    sensor: {sensor}\n",
                            f"    sensor: {sensor}\n    address: 192.168.1.{20 + i}\n")
    text += ('/**/joint_can:\n  ros__parameters:\n'
             '    buses: ["can3=1,2,3", "can4=4,5,6", "can5=7"]\n')
    (tmp_path / "left.yaml").write_text(text)
    own = write(tmp_path / "robot.yaml", f"""\
        arms:
          - {{namespace: right, params: {CONFIG / "config_a.yaml"}}}
          - {{namespace: left, params: left.yaml}}
        """)
    assert shared_devices(load_robot(own)) == []
    check_own_devices(load_robot(own))
    plan = robot_plan(own)
    assert plan.twin is None and [a.namespace for a in plan.arms] == ["right", "left"]


# ------------------------------------------------------------------ bench/bench_bimanual.py

def test_bench_bimanual_per_arm_run_ends_with_one_json_line():
    """Smoke test (its shape, never a timing): the two-process run, shortest."""
    import json
    import math
    import subprocess
    import sys

    from conftest import REPO

    proc = subprocess.run([sys.executable, str(REPO / "bench" / "bench_bimanual.py"),
                           "--only", "per_arm", "--seconds", "1", "--warmup", "0", "--json"],
                          capture_output=True, text=True, timeout=240, cwd=REPO)
    assert proc.returncode == 0, proc.stderr[-3000:]
    (line,) = proc.stdout.strip().splitlines()  # --json: the JSON line only
    run = json.loads(line)["bimanual"]["per_arm"]
    assert set(run) == {"bench_right", "bench_left", "seconds", "twin_syncs_per_s",
                        "twin_cpu_cores"}
    assert run["twin_syncs_per_s"] > 0 and run["twin_cpu_cores"] > 0  # the window's clock
    for ns in ("bench_right", "bench_left"):
        arm = run[ns]
        assert set(arm) == {"missed_pct", "latency_ms", "cpu_cores"}
        # Each arm's process cycled: the twin timed complete cycles of both arms.
        assert all(isinstance(v, float) and math.isfinite(v) and v > 0
                   for v in arm["latency_ms"].values()), (ns, arm)
        assert arm["cpu_cores"] > 0, ns
