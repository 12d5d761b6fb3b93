"""The simulated trial through the real node graph, lock-step on /clock, against the fast path."""

from __future__ import annotations

import dataclasses

import numpy as np
from rosbags.highlevel import AnyReader

from conftest import CONFIG
from exo_fusion.params import load_config
from exo_sim.graph import run_graph_trial
from exo_sim.trial import Models, run_trial


def test_lockstep_graph_equals_the_fast_path_to_round_off(tmp_path):
    """Same seed, same outputs: every node, DDS hop, RDT datagram and CAN frame of the
    graph leaves the trial as the fast path computes it (so the experiment may use it)."""
    models = Models()
    params = CONFIG / "config_c.yaml"
    config = dataclasses.replace(load_config(params), compensate=False)
    bag = tmp_path / "trial"
    graph = run_graph_trial(models, params, config, seed=6, segments=1, record=True, bag=bag)
    fast = run_trial(models, config, seed=6, segments=1, record=True)
    assert graph.trace["t"].size == fast.trace["t"].size > 3000  # every control period
    np.testing.assert_allclose(graph.trace["gamma_hat"], fast.trace["gamma_hat"],
                               rtol=0, atol=1e-9)
    np.testing.assert_allclose(graph.trace["gamma_sensors"], fast.trace["gamma_sensors"],
                               rtol=0, atol=1e-9)
    np.testing.assert_allclose(graph.trace["pointer_exo"], fast.trace["pointer_exo"],
                               rtol=0, atol=1e-9)
    for sensor, power in fast.power_exchange.items():
        assert graph.power_exchange[sensor] == np.float64(power) or \
            abs(graph.power_exchange[sensor] - power) <= 1e-9 * abs(power)
    np.testing.assert_allclose(graph.actuation_stress, fast.actuation_stress, rtol=1e-9)
    # ...and the loop did something: the arm moved a marker's distance.
    assert np.ptp(fast.trace["pointer_exo"], axis=0).max() > 0.1

    # The trial's bag: every period of the arm's topics, on the simulated clock.
    with AnyReader([bag]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        steps = int(round(fast.duration / 1e-3))
        assert counts["/sim/joint_states"] == steps
        assert counts["/sim/ft/upper/wrench"] == counts["/sim/ft/wrist/wrench"] == steps
        assert counts["/sim/fusion/joint_torques"] == fast.trace["t"].size
        conn = next(c for c in reader.connections if c.topic == "/sim/fusion/joint_torques")
        efforts = [reader.deserialize(raw, conn.msgtype).effort
                   for _, _, raw in reader.messages(connections=[conn])]
        np.testing.assert_allclose(efforts, fast.trace["gamma_hat"], rtol=0, atol=1e-9)
        stamps = [t for _, t, _ in reader.messages(connections=[conn])]
        assert stamps[0] == int(round(fast.trace["t"][0] * 1e9))  # sim time, not wall time
