"""Fault tolerance: sensor health, degraded sets with the compensated filter, the safe state."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import CONFIG
from exo_admittance.pd import DEFAULT_HOLD_TORQUE_LIMIT
from exo_fusion.compensation import contributions, dynamics_error
from exo_fusion.health import FaultTolerantFusion, HealthLimits, SensorMonitor, SubsetBank
from exo_fusion.kalman import KalmanFusion
from exo_fusion.params import load_config
from exo_sim.faults import ControlFault, DriveFault, Fault, parse_fault
from exo_sim.trial import Models, run_trial

MS = 1_000_000  # [ns]


def _noisy(rng: np.random.Generator) -> np.ndarray:
    return rng.normal(0.0, 0.02, 6)


# --- the pure parts -----------------------------------------------------------
def test_monitor_times_out_and_comes_back_after_the_recovery_time(rng):
    m = SensorMonitor(HealthLimits(timeout=0.005, recovery_time=0.5))
    for k in range(10):
        m.sample(k * MS, _noisy(rng))
        assert m.check(k * MS)
    assert m.check(14 * MS)  # 5 ms after the last sample (9 ms): inside the timeout
    assert not m.check(15 * MS) and "5 ms" in m.reason  # more than 5 ms
    for k in range(100, 600):  # samples again: faulty until 0.5 s of them
        m.sample(k * MS, _noisy(rng))
        assert not m.check(k * MS)
    m.sample(600 * MS, _noisy(rng))
    assert m.check(600 * MS)


@pytest.mark.parametrize("bad, why", [(np.full(6, np.nan), "not finite"),
                                      (np.array([0, 0, 120.0, 0, 0, 0]), "saturated")])
def test_monitor_refuses_nan_and_saturated_samples_at_once(rng, bad, why):
    m = SensorMonitor(HealthLimits())
    m.sample(0, _noisy(rng))
    assert m.check(0)
    assert not m.sample(MS, bad)
    assert not m.check(MS) and why in m.reason


def test_monitor_catches_a_frozen_value(rng):
    m = SensorMonitor(HealthLimits(freeze_samples=50))
    frozen = _noisy(rng)
    for k in range(49):
        m.sample(k * MS, frozen)
        assert m.check(k * MS)
    m.sample(49 * MS, frozen)
    assert not m.check(49 * MS) and "frozen" in m.reason


def test_every_degraded_subset_keeps_the_full_sets_dynamics():
    """Eq. 20 for each precomputed subset: K̃∞ H_sub = K∞ H (the same feel), while the
    plainly dropped rows would change it; infeasible subsets carry their reason."""
    config = load_config(CONFIG / "config_a.yaml")
    args = (config.sensors, dict(config.noise), config.process_noise, config.sample_period,
            config.compensate, config.takeover)
    bank, plain = SubsetBank(*args), SubsetBank(*args, degrade_compensated=False)
    full, base = bank.get(config.sensors)
    assert set(bank.models) == {("upper", "lower", "wrist"), ("upper", "wrist"),
                                ("lower", "wrist")}
    for subset in (("upper", "wrist"), ("lower", "wrist")):
        model, steady = bank.get(subset)
        assert dynamics_error(base, full, steady, model) < 1e-9
        model, steady = plain.get(subset)
        assert dynamics_error(base, full, steady, model) > 1e-3
    assert bank.get(("upper", "lower")) is None and "wrist" in bank.why_not(("upper", "lower"))
    assert bank.get(("wrist",)) is None


def test_a_switch_carries_the_estimate_over(arm, rng):
    config = load_config(CONFIG / "config_a.yaml")
    fusion = FaultTolerantFusion(config, HealthLimits())
    q = np.array([0.3, 0.4, 0.2, 0.9, 0.1, -0.2, 0.1])
    reference = KalmanFusion(config.build()[0], config.filter)
    wrenches = {s: _noisy(rng) + 1.0 for s in config.sensors}
    for k in range(40):
        for s in config.sensors:
            fusion.sample(s, k * MS, wrenches[s])
        assert fusion.cycle(k * MS) == "run"
        gamma, _ = fusion.update(arm, q)
        z = arm.sensor_torques(q, config.sensors, [wrenches[s] for s in config.sensors])
        np.testing.assert_allclose(gamma, reference.update(z), rtol=1e-12, atol=1e-14)
    for k in range(40, 50):  # the upper sensor goes quiet
        for s in ("lower", "wrist"):
            fusion.sample(s, k * MS, wrenches[s])
        assert fusion.cycle(k * MS) == "run"
        gamma, _ = fusion.update(arm, q)
        if fusion.active == ("lower", "wrist"):
            break
        z = arm.sensor_torques(q, config.sensors, [wrenches[s] for s in config.sensors])
        reference.update(z)  # the stale upper sample is still used inside the timeout
    assert k == 45  # the first cycle more than 5 ms after the last upper sample (39 ms)
    model, steady = fusion.bank.get(("lower", "wrist"))
    reference.configure(model, config.filter, steady)
    z = arm.sensor_torques(q, ("lower", "wrist"), [wrenches["lower"], wrenches["wrist"]])
    np.testing.assert_allclose(gamma, reference.update(z), rtol=1e-12, atol=1e-14)
    assert fusion.events[-1][0] == 45 * MS and "upper lost" in fusion.events[-1][1]


def test_losing_the_wrist_latches_the_safe_state_until_a_reset_finds_it_back(arm, rng):
    config = load_config(CONFIG / "config_b.yaml")
    fusion = FaultTolerantFusion(config, HealthLimits(recovery_time=0.01))
    for k in range(10):
        for s in config.sensors:
            fusion.sample(s, k * MS, _noisy(rng))
        assert fusion.cycle(k * MS) == "run"
    for k in range(10, 30):
        fusion.sample("lower", k * MS, _noisy(rng))
        state = fusion.cycle(k * MS)
    assert state == "safe" and "wrist" in fusion.safe
    assert "still unsafe" in fusion.reset(30 * MS)
    for k in range(30, 60):  # the wrist is back: still safe until someone resets
        for s in config.sensors:
            fusion.sample(s, k * MS, _noisy(rng))
        assert fusion.cycle(k * MS) == "safe"
    assert fusion.reset(60 * MS) == ""
    assert fusion.cycle(61 * MS) == "run" and fusion.active == ("lower", "wrist")


# --- in the simulated trial ----------------------------------------------------------
@pytest.fixture(scope="module")
def models() -> Models:
    return Models()


def test_upper_sensor_unplugged_mid_trial(models):
    """Configuration A, the upper box stops streaming at 4 s (its cuff stays on): the
    fusion drops it 5 ms later, runs (lower, wrist) compensated, and Γ̂ does not jump.
    The rest of the trial's power exchange, against the same trial without the fault, is
    printed for compensated and plain drops (see docs/faults.md: with the shipped tuning
    compensation does not bring it closer)."""
    config = load_config(CONFIG / "config_a.yaml")
    base = run_trial(models, config, 3, record=True, segments=3)
    fault = [Fault("upper", 4.0)]
    comp = run_trial(models, config, 3, record=True, segments=3, faults=fault)
    plain = run_trial(models, config, 3, record=True, segments=3, faults=fault,
                      fault_compensation=False)
    assert [t for t, _ in comp.events] == [pytest.approx(4.005)]
    assert "upper lost" in comp.events[0][1] and "compensated" in comp.events[0][1]
    t = comp.trace["t"]
    k = int(np.searchsorted(t, 4.005 - 1e-9))
    # No jump: the state carries over and Γ̂ moves to the new set's estimate (the two
    # sensors left see other parts of the load than the three did) at the filter's pace,
    # about 12 % of the way per 1 ms step, not in one step as a restart would.
    g, rows = comp.trace["gamma_hat"], comp.trace["gamma_sensors"]
    model, _ = FaultTolerantFusion(config, HealthLimits()).bank.get(("lower", "wrist"))
    share = contributions(model.measurement_noise, model.sensors)
    target = sum(np.array(share[s][:3]) * rows[k, i, :3]
                 for i, s in enumerate(config.sensors) if s != "upper")
    gap, first = np.abs(target - g[k - 1, :3]), np.abs(g[k, :3] - g[k - 1, :3])
    assert np.all(gap > 0.02)  # the remaining sensors disagree with the old estimate...
    assert np.all(first < 0.3 * gap)  # ...and Γ̂ goes there at the filter's pace
    assert np.all(np.abs(g[k + 10, :3] - g[k - 1, :3]) > first)
    k0 = int(np.searchsorted(t, 4.0 - 1e-9))  # the same trial until the box goes quiet;
    np.testing.assert_array_equal(g[:k0], base.trace["gamma_hat"][:k0])  # then its last sample
    pt, sel = comp.trace["power_t"], comp.trace["power_t"] >= 4.0

    def rest(r):
        return np.trapezoid(r.trace["power"][sel], pt[sel], axis=0) / (pt[sel][-1] - pt[sel][0])

    d_comp = np.abs(rest(comp) - rest(base)).sum()
    d_plain = np.abs(rest(plain) - rest(base)).sum()
    print(f"rest-of-trial power exchange off the fault-free trial: compensated "
          f"{d_comp * 1e3:.2f} mW, plain drop {d_plain * 1e3:.2f} mW")
    assert np.isfinite(d_comp) and np.isfinite(d_plain)


def test_wrist_unplugged_the_arm_holds_within_one_cycle(models):
    config = load_config(CONFIG / "config_a.yaml")
    r = run_trial(models, config, 3, record=True, segments=3, faults=[Fault("wrist", 4.0)])
    (t_stop, event), = r.events
    assert t_stop == pytest.approx(4.005) and event.startswith("safe state") and "wrist" in event
    t = r.trace["t"]
    k = int(np.searchsorted(t, t_stop - 1e-9))
    np.testing.assert_array_equal(r.trace["gamma_hat"][k:], 0.0)  # nothing fused any more
    # The hold command goes out in the stop cycle and is applied at the next SYNC: the
    # drives' torque is the bounded hold plus the arm's weight, never more.
    arm = models.arm
    torque = r.trace["torque"][k + 1:]
    assert np.all(np.abs(torque) <= arm.effort_limits + 1e-9)
    # What the hold adds to the arm's weight g(θ) is within hold_torque_limit (the
    # weight at the measured posture; ‰ rounding of 0.1 N·m and encoder counts aside).
    weight = np.array([arm.gravity(q).copy() for q in r.trace["q"][k:-1]])
    beyond = np.abs(torque - weight) - np.array(DEFAULT_HOLD_TORQUE_LIMIT)
    assert beyond.max() <= 0.1
    held = r.trace["pointer_exo"][k + 1:]
    assert np.linalg.norm(held - held[0], axis=1).max() < 0.02  # it holds where it was


def test_a_sensor_that_comes_back_rejoins_after_the_recovery_time(models):
    config = load_config(CONFIG / "config_a.yaml")
    r = run_trial(models, config, 3, segments=2, faults=[Fault("lower", 2.0, 3.0)])
    (t_lost, lost), (t_back, back) = r.events
    assert t_lost == pytest.approx(2.005) and "lower lost" in lost
    assert t_back == pytest.approx(3.5) and "lower back" in back
    assert "upper, lower, wrist" in back


def test_fault_parsing():
    assert Fault.parse("upper@2.5") == Fault("upper", 2.5, None)
    assert Fault.parse("wrist@1-2") == Fault("wrist", 1.0, 2.0)
    assert Fault.parse("lower@1e1-2.5e1") == Fault("lower", 10.0, 25.0)
    for bad in ("elbow@1", "upper", "upper@x", "upper@3-2"):
        with pytest.raises(ValueError, match="fault"):
            Fault.parse(bad)
    assert parse_fault("corrupt:lower@2-2.5") == Fault("lower", 2.0, 2.5, "corrupt")
    assert parse_fault("flood:wrist@3") == Fault("wrist", 3.0, None, "flood")
    assert parse_fault("drive:J3@2.5") == DriveFault(3, 2.5)
    assert parse_fault("control:kill@2") == ControlFault(2.0, "kill")
    assert parse_fault("control:kill@2").label == "control:kill@2"
    for bad, why in (("melt:upper@1", "'melt' is not one of unplug, freeze"),
                     ("control:freeze@1", "a kind of kill"), ("control:kill", "KIND@SECONDS"),
                     ("control:kill@2-3", "stays dead"),
                     ("drive:J8@1", r"J<1-7>@SECONDS"), ("drive:J0@1", "J<1-7>"),
                     ("drive:3@1", "J<1-7>"), ("drive:J2@1-2", "lasts until ~/reset"),
                     ("drive:J2@-1", "times must be numbers")):
        with pytest.raises(ValueError, match=why):
            parse_fault(bad)


def test_the_fast_path_acts_out_a_sensor_fault_by_its_effect(models):
    """No datagrams in the fast path: a corrupt or flagged box is a box without
    samples (the F/T node refuses them), a flood changes nothing; drive faults
    need the graph's drives."""
    config = load_config(CONFIG / "config_a.yaml")
    quiet = run_trial(models, config, 3, record=True, segments=1,
                      faults=[Fault("lower", 2.0, 2.3)])
    for kind in ("corrupt", "status", "burst"):
        r = run_trial(models, config, 3, record=True, segments=1,
                      faults=[Fault("lower", 2.0, 2.3, kind)])
        assert r.events == quiet.events and len(r.events) == 2
        np.testing.assert_array_equal(r.trace["gamma_hat"], quiet.trace["gamma_hat"])
    clean = run_trial(models, config, 3, record=True, segments=1)
    flood = run_trial(models, config, 3, record=True, segments=1,
                      faults=[Fault("lower", 2.0, 2.3, "flood")])
    assert flood.events == clean.events == []
    np.testing.assert_array_equal(flood.trace["gamma_hat"], clean.trace["gamma_hat"])
    with pytest.raises(ValueError, match="drive faults need the node graph"):
        run_trial(models, config, 3, segments=1, faults=[DriveFault(2, 2.0)])


def test_stress_above_table_one_is_clamped_then_stops_safely(arm):
    """Eq. 28's limit: Γ̂ is clamped at stress_limit % of Table I (in the joint's
    direction), reported once, and the fusion stops after stress_time of it."""
    from exo_fusion.metrics import NEGATIVE_LIMITS, POSITIVE_LIMITS, actuation_stress

    config = load_config(CONFIG / "config_a.yaml")
    fusion = FaultTolerantFusion(config, HealthLimits(stress_limit=50.0, stress_time=0.01,
                                                      freeze_samples=0))
    q = np.zeros(7)
    push = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    wrist = np.array([40.0 - 1e-3, 0.0, 0.0, 0.0, 0.0, 0.0])  # a hard push on the grip
    for k in range(40):
        for s in config.sensors:
            fusion.sample(s, k * MS, wrist if s == "wrist" else push)
        state = fusion.cycle(k * MS)
        if state != "run":
            break
        gamma, _ = fusion.update(arm, q)
        if gamma is None:
            break
        assert np.all(actuation_stress(gamma) <= 50.0 + 1e-9)
    assert fusion.safe.startswith("actuation stress above 50 %")
    assert fusion.clamped >= 10
    clamps = [e for _, e in fusion.events if "clamped" in e]
    assert len(clamps) == 1  # reported once, not every cycle
    at_limit = np.isclose(fusion._clamped, 0.5 * POSITIVE_LIMITS) | np.isclose(
        fusion._clamped, -0.5 * NEGATIVE_LIMITS)
    assert at_limit.any()  # the last clamped Γ̂ sits on the limit


def test_a_frozen_sensor_is_dropped_after_freeze_samples(models):
    """The lower box repeats its last sample from 2 s on: the 50th repeat (2.049 s) drops it."""
    config = load_config(CONFIG / "config_a.yaml")
    r = run_trial(models, config, 3, segments=2, faults=[Fault("lower", 2.0, kind="freeze")])
    (t, event), = r.events
    assert t == pytest.approx(2.049) and "lower lost" in event and "frozen" in event


def test_a_fault_before_the_tare_is_refused(models):
    config = load_config(CONFIG / "config_a.yaml")
    with pytest.raises(ValueError, match="after the tare"):
        run_trial(models, config, 3, segments=1, faults=[Fault("upper", 0.2)])


def test_new_limits_keep_the_sensors_state(arm, rng):
    """A parameter change of the watch (ros2 param set sensor_timeout) is not a fault."""
    config = load_config(CONFIG / "config_a.yaml")
    fusion = FaultTolerantFusion(config, HealthLimits())
    for k in range(20):
        for s in config.sensors:
            fusion.sample(s, k * MS, _noisy(rng))
        assert fusion.cycle(k * MS) == "run"
    fusion.set_limits(HealthLimits(timeout=0.01))
    for s in config.sensors:
        fusion.sample(s, 20 * MS, _noisy(rng))
    assert fusion.cycle(20 * MS) == "run" and fusion.active == config.sensors
    assert fusion.monitors["upper"].limits.timeout == 0.01


def test_reset_after_a_nan_fault_succeeds_once_the_sensor_is_good_again(arm, rng):
    config = load_config(CONFIG / "config_b.yaml")
    fusion = FaultTolerantFusion(config, HealthLimits(recovery_time=0.1))
    for k in range(300):
        for s in config.sensors:
            bad = s == "wrist" and 100 <= k < 200
            fusion.sample(s, k * MS, np.full(6, np.nan) if bad else _noisy(rng))
        fusion.cycle(k * MS)
    assert "wrist" in fusion.safe  # lost at 100 ms, good again from 200 ms
    assert fusion.reset(300 * MS) == ""  # 100 ms of good samples: the first reset works


def test_fault_figures_of_a_stop_from_hand_made_traces():
    """The table's figures, on traces whose answers are known: the hand leaves the
    clean path by 3 mm, the stop at 2.010 s holds it within 1 mm, the torque peaks
    at 9 N·m in the window, and one topic lost 5 messages (/clock and a topic that
    gained one are no losses)."""
    from types import SimpleNamespace

    from exo_sim.faults import fault_figures

    t = np.arange(3000) * 1e-3
    clean_hand = np.zeros((t.size, 3))
    hand = clean_hand.copy()
    hand[t >= 2.0, 0] = 0.003  # [m] off the clean path from the fault on
    hand[t >= 2.5, 0] = 0.004  # and 1 mm more after the stop
    torque = np.ones((t.size, 7))
    torque[(t >= 2.2) & (t < 2.3), 4] = -9.0
    torque[t >= 2.6, 2] = 50.0  # outside the peak window
    faulty = SimpleNamespace(trace={"t": t, "pointer_exo": hand, "torque": torque},
                             events=[(1.5, "lower lost"), (2.010, "safe state: wrist lost")])
    clean = SimpleNamespace(trace={"t": t, "pointer_exo": clean_hand,
                                   "torque": np.ones((t.size, 7))}, events=[])
    figures = fault_figures(2.0, faulty, clean, {"/a": 10, "/b": 5, "/clock": 1, "/c": 9},
                            {"/a": 10, "/b": 10, "/clock": 5, "/c": 8})
    assert figures["detected_ms"] == pytest.approx(10.0)
    assert figures["event"] == "safe state: wrist lost"
    assert figures["deviation_mm"] == pytest.approx(3.0)  # within the 0.5 s window
    assert figures["hold_mm"] == pytest.approx(1.0)
    assert figures["peak_torque_nm"] == 9.0 and figures["clean_peak_torque_nm"] == 1.0
    assert figures["lost"] == {"/b": 5}
    with pytest.raises(ValueError, match="same periods"):
        fault_figures(2.0, faulty, SimpleNamespace(trace={"t": t[:10]}, events=[]))
