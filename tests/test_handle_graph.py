"""The Franka Panda's handle trial (exo_sim.handle) through the real node graph, lock-step
on /clock (exo_sim.handle_graph): the composed stack in a process of its own on
config/panda.yaml, against this process's Net F/T box (RDT over UDP) and seven CiA 402
drive emulators on three exo_udp CAN buses, whose TPDOs carry the joint torque sensors'
readings (0x6077). Real processes, sockets and DDS, no mocks."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from conftest import CONFIG
from exo_bringup.cycle import node_values
from exo_fusion.params import read_parameter_file, validate
from exo_sim.handle import run_handle_trial
from exo_sim.handle_graph import DRIVES_UP, run_handle_graph_trial

PANDA = CONFIG / "panda.yaml"
JOINT_TORQUES = [f"t{i}" for i in range(1, 8)]
SEED = 3


def _config(sensors=None):
    v = read_parameter_file(PANDA)
    if sensors is not None:
        v["sensors"] = sensors
    return validate(v)


def _assert_same_trial(graph, fast):
    """Every period of the moving window and every metric, to round-off: the stack's
    processes, DDS hops, RDT datagrams and CAN frames leave the trial as the fast path
    computes it (measured: bit-identical; the bound is round-off's)."""
    assert graph.trace["t"].size == fast.trace["t"].size > 2000  # every released period
    for key in ("q", "x", "gamma_hat", "gamma", "torque", "wrench"):
        np.testing.assert_allclose(graph.trace[key], fast.trace[key], rtol=0, atol=1e-9,
                                   err_msg=key)
    assert graph.power_exchange.keys() == fast.power_exchange.keys()
    for where, power in fast.power_exchange.items():
        assert abs(graph.power_exchange[where] - power) <= 1e-9 * abs(power), where
    for key in ("actuation_stress", "torque_error", "interaction_rms", "torque_gain"):
        np.testing.assert_allclose(getattr(graph, key), getattr(fast, key), rtol=1e-9,
                                   err_msg=key)
    assert graph.path_error == pytest.approx(fast.path_error, rel=1e-9)
    assert graph.orientation_error == pytest.approx(fast.orientation_error, rel=1e-9)
    assert graph.hand_force == pytest.approx(fast.hand_force, rel=1e-9)
    assert graph.duration == fast.duration
    assert graph.events == fast.events == []


def test_the_pandas_handle_trial_through_the_graph_equals_the_fast_path():
    """The full set (t1-t7 and the flange F/T), one reach: the F/T's samples over RDT,
    the seven joint torque sensors in the drives' TPDOs, Γ̂ and the wrench back over DDS."""
    values = node_values(PANDA)
    config = _config()
    graph = run_handle_graph_trial(PANDA, config, SEED, segments=1, record=True,
                                   values=values)
    fast = run_handle_trial(config, SEED, segments=1, record=True, values=values)
    _assert_same_trial(graph, fast)
    assert set(graph.power_exchange) == {"ft", "hand"}
    assert np.ptp(fast.trace["x"], axis=0).max() > 0.25  # the handle went the 0.3 m reach
    # The stack's F/T node published every datagram it got, none lost or invalid (its
    # diagnostics after the last period). Once in a loaded run it counted 3399 of 3400,
    # while the traces above were equal: a datagram the fusion never needed (before
    # the tare's window) can be missed, one that it needs cannot.
    status = graph.diagnostics["ft_ft: Net F/T"]
    steps = int(round(fast.duration / 1e-3))
    assert int(status["received"]) == int(status["published"]), status
    assert steps - 1 <= int(status["received"]) <= steps, status
    assert status["lost"] == status["invalid"] == "0", status


def test_joint_torques_only_through_the_graph_equals_the_fast_path_as_the_stack_starts():
    """t1-t7 alone: no F/T, nothing to tare, so the stack's cycle runs once every drive
    is in Operation Enabled (DRIVES_UP periods in) and fuses and integrates on the arm
    the simulated brakes hold until the release. The fast path does so with
    hold_until_release=False and drives_up=DRIVES_UP, and then gives the graph's trial;
    by default it holds the arm until the release, another trial."""
    values = node_values(PANDA)
    config = _config(JOINT_TORQUES)
    graph = run_handle_graph_trial(PANDA, config, SEED, segments=1, record=True,
                                   values=values)
    fast = run_handle_trial(config, SEED, segments=1, record=True, values=values,
                            hold_until_release=False, drives_up=DRIVES_UP)
    _assert_same_trial(graph, fast)
    assert set(graph.power_exchange) == {"hand"}
    held = run_handle_trial(config, SEED, segments=1, record=True, values=values)
    assert np.abs(held.trace["torque"] - graph.trace["torque"]).max() > 1.0  # [N·m]


def test_exo_sim_runs_the_pandas_handle_trial_through_the_node_graph():
    out = subprocess.run([sys.executable, "-m", "exo_tools.cli", "sim", str(PANDA),
                          "--segments", "1", "--seed", str(SEED)],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "(node graph)" in out.stdout and "handle path error" in out.stdout, out.stdout
    assert "no node graph" not in out.stderr and "fast path" not in out.stdout
