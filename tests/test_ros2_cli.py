"""The real ``ros2`` CLI (ros2cli, ros2node, ros2param, ros2topic) against a running
composed arm (``exo bringup --emulate``), as a user tries it. Skipped, with the
reason, where the CLI is not installed (CI installs it from Jazzy's sources:
``.ci/run``); a ROS 2 install has it.

``ros2 topic hz``'s figure is printed for the benchmarks (docs/benchmarks.md), not
asserted: the rate a shared machine gives is no test result."""

from __future__ import annotations

import re
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from conftest import CONFIG, free_port_base
from ros_processes import Process, console_script

pytest.importorskip("ros2cli", reason="the ros2 CLI is not installed here (not on PyPI; a "
                                      "ROS 2 install or .ci/run's wheels provide it)")

NAMESPACE = "cli"
NODES = {f"/{NAMESPACE}/{n}" for n in ("ft_upper", "ft_lower", "ft_wrist", "joint_can",
                                       "fusion", "admittance", "pd_bridge")}
ROS2 = [str(Path(sys.prefix) / "bin" / "ros2")]


def ros2(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess[str]:
    """One ``ros2`` command (no daemon: each call discovers the graph itself)."""
    return subprocess.run(ROS2 + list(args), capture_output=True, text=True, timeout=timeout,
                          stdin=subprocess.DEVNULL)


def param(verb: str, *args: str) -> subprocess.CompletedProcess[str]:
    """``ros2 param VERB``, waiting for the node as long as a loaded machine may need
    (the default --timeout 1 s said "Node not found" here under load)."""
    return ros2("param", verb, "--no-daemon", "--spin-time", "3", "--timeout", "20", *args)


@pytest.fixture(scope="module")
def arm() -> Iterator[Process]:
    """``exo bringup config_a.yaml --emulate``: the composed arm and its twin, running."""
    exo = console_script("exo_tools", "exo")
    with Process(exo + ["bringup", str(CONFIG / "config_a.yaml"), "--emulate", "--namespace",
                        NAMESPACE, "--port-base", str(free_port_base())]) as proc:
        deadline = time.monotonic() + 60
        while f"/{NAMESPACE} running" not in proc.stdout:
            assert proc.running() and time.monotonic() < deadline, proc.stderr
            time.sleep(0.1)
        yield proc
        assert proc.stop(signal.SIGINT) == 0, proc.stderr
    assert "Traceback" not in proc.stderr


def test_ros2_node_list_shows_every_node_of_the_arm(arm):
    deadline = time.monotonic() + 60
    while True:  # discovery on a loaded machine may take more than one spin
        out = ros2("node", "list", "--no-daemon", "--spin-time", "3")
        listed = set(out.stdout.split())
        if NODES <= listed or time.monotonic() > deadline:
            break
    assert out.returncode == 0, out.stderr
    assert NODES <= listed, (sorted(listed), out.stderr)


def test_ros2_param_set_is_taken_and_an_infeasible_set_refused_with_the_reason(arm):
    limits = "[2.0, 2.0, 2.0, 2.0, 3.0, 3.0, 2.5]"
    done = param("set", f"/{NAMESPACE}/admittance", "velocity_limit", limits)
    assert done.returncode == 0 and "Set parameter successful" in done.stdout, done
    got = param("get", f"/{NAMESPACE}/admittance", "velocity_limit")
    assert "[2.0, 2.0, 2.0, 2.0, 3.0, 3.0, 2.5]" in got.stdout, got
    refused = param("set", f"/{NAMESPACE}/fusion", "sensors", "[upper, lower]")
    said = refused.stdout + refused.stderr  # ros2param prints a failure on stderr
    assert "Setting parameter failed" in said, refused
    assert "joint(s) 6, 7: the wrist sensor is required" in said, refused
    kept = param("get", f"/{NAMESPACE}/fusion", "sensors")
    assert "['upper', 'lower', 'wrist']" in kept.stdout, kept  # the last good set runs on
    typed = param("set", f"/{NAMESPACE}/admittance", "velocity_limit", "1.5")
    said = typed.stdout + typed.stderr
    assert "Setting parameter failed" in said and "DOUBLE_ARRAY" in said, typed


def test_ros2_topic_hz_reports_the_joint_states_rate(arm):
    proc = subprocess.Popen(ROS2 + ["topic", "hz", f"/{NAMESPACE}/joint_states", "--window",
                                    "1000"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, stdin=subprocess.DEVNULL,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        out, err = proc.communicate(timeout=12)  # it runs until Ctrl-C
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGINT)
        try:
            out, err = proc.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, err = proc.communicate()
    rates = [float(r) for r in re.findall(r"average rate: ([0-9.]+)", out)]
    print(f"ros2 topic hz /{NAMESPACE}/joint_states: {rates}")
    assert rates and all(r > 0 for r in rates), (out, err)
