"""Faults inside a running trial, through the node graph (lock-step, real RDT datagrams
and CANopen frames): what each does to the trial, and what the drivers count."""

from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import CONFIG
from exo_fusion.params import load_config
from exo_sim.faults import FLOOD_DATAGRAMS, ControlFault, DriveFault, Fault
from exo_sim.graph import run_graph_trial
from exo_sim.trial import Models, run_trial

#: One sensor fault of every kind that has datagrams, one after the other in one
#: trial of configuration A (each sensor back before the next one goes).
PROTOCOL_FAULTS = [Fault("lower", 2.0, 2.1, "corrupt"), Fault("wrist", 2.2, 2.4, "flood"),
                   Fault("upper", 2.7, 2.8, "status"), Fault("lower", 3.5, 3.503, "burst")]


#: Periods of these trials (of the task's 5000 with one move): the protocol faults' last
#: one ends at 3.503 s, its sensor back at 3.3 s; a drive fault and a kill come at 2.0 s
#: and what follows them shows within 0.6 s (the arm stopped where it was, or the drives'
#: 150 ms watchdogs). The suite's time goes to what the trials show, not the rest.
PROTOCOL_STEPS = 3600
AFTER_STEPS = 2600


@pytest.fixture(scope="module")
def models() -> Models:
    return Models()


def _periods(fault: Fault, steps: int, dt: float) -> int:
    """The periods in which the fault is active (its window on the trial's clock)."""
    return sum(fault.active(k * dt) for k in range(steps))


def test_protocol_faults_in_a_trial_are_what_the_fast_path_makes_of_them(models):
    """Malformed datagrams, flagged samples, a flood and a burst of lost packets reach
    the F/T nodes as datagrams; the trial is the fast path's, which models each by
    its effect (no sample, or none at all), to round-off. The nodes count each
    datagram: the corrupt window's (and the flood's that fit its receive buffer) as
    malformed, the flagged ones as invalid, the burst as lost (too short for the
    sensor_timeout: no switch)."""
    params = CONFIG / "config_a.yaml"
    config = load_config(params)
    steps = PROTOCOL_STEPS
    graph = run_graph_trial(models, params, config, seed=8, segments=1, record=True,
                            faults=PROTOCOL_FAULTS, steps=steps)
    fast = run_trial(models, config, seed=8, segments=1, record=True, faults=PROTOCOL_FAULTS,
                     steps=steps)
    events = [e for _, e in graph.events]
    assert events == [e for _, e in fast.events]
    assert [e.split(" ")[:2] for e in events] == [["lower", "lost"], ["lower", "back:"],
                                                  ["upper", "lost"], ["upper", "back:"]]
    assert [t for t, _ in graph.events][::2] == pytest.approx([2.005, 2.705])
    for key in ("gamma_hat", "gamma_sensors", "pointer_exo", "torque"):
        np.testing.assert_allclose(graph.trace[key], fast.trace[key], rtol=0, atol=1e-9)
    dt = config.sample_period
    assert graph.trace["t"][-1] == pytest.approx((steps - 1) * dt)
    corrupt, flood, status, burst = (_periods(f, steps, dt) for f in PROTOCOL_FAULTS)
    assert (corrupt, flood, status, burst) == (100, 200, 100, 3)
    counts = {name.split(":")[0]: values for name, values in graph.diagnostics.items()}
    assert int(counts["ft_lower"]["malformed"]) == corrupt
    assert int(counts["ft_lower"]["lost"]) == burst
    # The flood follows each sample: the node's small receive buffer (about 20
    # datagrams) keeps the sample and the first of the flood, the kernel drops the rest.
    assert flood <= int(counts["ft_wrist"]["malformed"]) <= FLOOD_DATAGRAMS * flood
    assert int(counts["ft_wrist"]["lost"]) == 0
    assert int(counts["ft_upper"]["invalid"]) == status
    assert int(counts["ft_upper"]["malformed"]) == 0


def test_a_drive_fault_in_a_trial_stops_the_arm_where_it_is(models):
    """Drive 3 faults mid-motion (EMCY 0x2310, then Fault in its statusword): joint_can
    takes the torque off every drive and stops the fusion (safe state) before the next
    SYNC; every brake holds, so the hand moves by less than a millimetre from there on
    and no drive applies torque. Up to the fault the trial is the fast path's."""
    params = CONFIG / "config_a.yaml"
    config = load_config(params)
    graph = run_graph_trial(models, params, config, seed=8, segments=1, record=True,
                            faults=[DriveFault(3, 2.0)], steps=AFTER_STEPS)
    fast = run_trial(models, config, seed=8, segments=1, record=True, steps=AFTER_STEPS)
    (t, event), = graph.events
    assert event.startswith("safe state: emergency stop: joint_can: EMCY 0x2310") \
        and "drive 3" in event
    assert 1.998 <= t <= 2.0  # the EMCY came before the period's SYNC
    time = graph.trace["t"]
    before, after = time < 2.0, time >= 2.0
    for key in ("gamma_hat", "pointer_exo", "torque"):
        np.testing.assert_allclose(graph.trace[key][before], fast.trace[key][before],
                                   rtol=0, atol=1e-9)
    hand = graph.trace["pointer_exo"][after]
    assert np.linalg.norm(hand - hand[0], axis=1).max() < 1e-3  # [m]
    assert not np.any(graph.trace["torque"][after][1:])  # the fault period's RPDO aside
    moving = fast.trace["pointer_exo"][after]
    assert np.linalg.norm(moving - moving[0], axis=1).max() > 0.05  # without it: 5 cm on
    assert graph.trace["t"].size == fast.trace["t"].size == AFTER_STEPS - 500  # after the tare


def test_a_killed_control_process_in_a_trial_the_drives_stop_by_themselves(models):
    """The stack's process SIGKILLed mid-motion: nothing commands, nothing beats. Every
    drive holds its last torque until the arm's own consumer heartbeat time (150 ms in
    the arm's file) has passed since the last master heartbeat it got, before the kill,
    then goes to Quick Stop Active (its brake holds): by the emulator's own account,
    at most that time plus its monitoring tick after that heartbeat. Up to the kill
    the trial is the fast path's; after it the hand stays put.

    Run as ``exo sim --fault control:kill@2 --json`` runs it (its graph trial, in this
    process): the check a user runs lists, with their times, each drive's reaction and
    the safe state in its JSON."""
    import threading

    from exo_tools.cli import _graph_trial

    params = CONFIG / "config_a.yaml"
    config = load_config(params)
    graph = _graph_trial(threading.Event(), models, str(params), config, 8, segments=1,
                         record=True, faults=[ControlFault(2.0)], steps=AFTER_STEPS)
    fast = run_trial(models, config, seed=8, segments=1, record=True, steps=AFTER_STEPS)
    switches = json.loads(json.dumps(graph.summary()))["switches"]  # what --json prints
    drives = [s for s in switches if s["event"].startswith("drive J")]
    assert sorted(s["event"][:8] for s in drives) == [f"drive J{j}" for j in range(1, 8)]
    assert all(2.0 < s["t"] for s in drives)
    assert switches[-1]["event"].startswith("safe state: every drive stopped")
    reactions = [e for _, e in graph.events if e.startswith("drive J")]
    assert len(reactions) == 7
    assert all("heartbeat watchdog (150 ms)" in e and
               e.endswith("operation enabled -> quick stop active") for e in reactions)
    assert graph.events[-1][1].startswith("safe state: every drive stopped by its own")
    for j in range(1, 8):
        report = graph.diagnostics[f"simulation: drive J{j} watchdog"]
        limit, delay, tick = (float(report[k]) for k in ("limit", "detection_delay", "tick"))
        assert report["cause"] == "heartbeat" and limit == pytest.approx(0.15)
        assert limit < delay <= limit + tick
        assert float(report["last_seen_before_kill"]) >= 0  # no heartbeat after the kill
        assert 0 < float(report["after_kill"]) <= delay
    time = graph.trace["t"]
    before = time < 2.0
    for key in ("gamma_hat", "pointer_exo", "torque"):
        np.testing.assert_allclose(graph.trace[key][before], fast.trace[key][before],
                                   rtol=0, atol=1e-9)
    stop = graph.events[-1][0]
    held = graph.trace["pointer_exo"][time > stop + 0.002]
    assert np.linalg.norm(held - held[0], axis=1).max() < 1e-3  # [m]: the brakes hold
    assert not np.any(graph.trace["torque"][time > stop + 0.002])


@pytest.mark.parametrize("fault, why", [
    ("drive:J3@2", "the fast path has no drives"),
    ("control:kill@2", "the fast path has no control process to kill")])
def test_the_fast_path_refuses_drive_and_control_faults_on_the_command_line(fault, why,
                                                                            capsys):
    from exo_tools.cli import main

    assert main(["sim", str(CONFIG / "config_a.yaml"), "--fast", "--segments", "1",
                 "--fault", fault]) == 2
    assert why in capsys.readouterr().err
