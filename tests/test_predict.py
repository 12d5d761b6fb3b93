"""The filter's predicted feel (exo_fusion.predict, exo tune) against independent
references: the inverse-variance shares of the sensors (a scalar Kalman filter per
joint weighs its measurements by 1/R), a simulated step response of the filter
itself, and the fusion stage run on real kinematics with the absent sensor reading
zero (``uncompensated: zero_reading``) or its rows removed (``rows_removed``)."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest

from conftest import CONFIG
from exo_fusion.health import HealthLimits
from exo_fusion.kalman import KalmanFusion
from exo_fusion.params import ParameterError, load_config, validate
from exo_fusion.predict import predict
from exo_fusion.stage import FusionStage

SENSORS = ("upper", "lower", "wrist")


def _uncompensated(name: str, reading: str):
    config = load_config(CONFIG / name)
    return dataclasses.replace(config, compensate=False, uncompensated=reading)


def _shares(config, joint: int) -> float:
    """The present sensors' share of the inverse variances on joint (1-7): the DC
    gain when the absent ones read zero."""
    inverse = {s: 1.0 / config.noise[s][joint - 1] for s in SENSORS
               if len(config.noise[s]) >= joint}
    return sum(v for s, v in inverse.items() if s in config.sensors) / sum(inverse.values())


@pytest.mark.parametrize("name", ["config_b.yaml", "config_c.yaml"])
def test_the_dc_gain_of_a_zero_reading_is_the_present_sensors_share(name):
    config = _uncompensated(name, "zero_reading")
    dc = predict(config)["dc_gain"]
    np.testing.assert_allclose(dc, [_shares(config, j) for j in range(1, 8)], rtol=1e-9)
    # Both other readings keep the gain at 1; A is the baseline.
    for other in (_uncompensated(name, "rows_removed"), load_config(CONFIG / name)):
        np.testing.assert_allclose(predict(other)["dc_gain"], 1.0, rtol=1e-9)


def test_the_shipped_configurations_as_the_issue_states_them():
    """B without re-tuning halves J1-3 (0.489); C gives 0.744 on J1-3 and 0.40 on J4-5;
    with the rows removed the gain stays 1 and the filter slows to 11.3 ms (B, J1-3)
    and 9.2 / 12.3 ms (C), against 7.9 ms for A."""
    b = predict(_uncompensated("config_b.yaml", "zero_reading"))
    c = predict(_uncompensated("config_c.yaml", "zero_reading"))
    np.testing.assert_allclose(b["dc_gain"][:3], 0.489, atol=5e-4)
    np.testing.assert_allclose(c["dc_gain"][:3], 0.744, atol=5e-4)
    np.testing.assert_allclose(c["dc_gain"][3:5], 0.40, atol=5e-3)
    np.testing.assert_allclose(b["stiffness_ratio"][:3], 1 / 0.489, rtol=2e-3)
    rb = predict(_uncompensated("config_b.yaml", "rows_removed"))
    rc = predict(_uncompensated("config_c.yaml", "rows_removed"))
    np.testing.assert_allclose(np.array(rb["filter_time_constant"][:3]) * 1e3, 11.3, atol=0.05)
    np.testing.assert_allclose(np.array(rc["filter_time_constant"][:3]) * 1e3, 9.17, atol=0.05)
    np.testing.assert_allclose(np.array(rc["filter_time_constant"][3:5]) * 1e3, 12.25,
                               atol=0.05)
    np.testing.assert_allclose(np.array(b["baseline"]["filter_time_constant"][:3]) * 1e3, 7.91,
                               atol=0.05)


@pytest.mark.parametrize("name, reading", [
    ("config_a.yaml", None), ("config_b.yaml", None), ("config_c.yaml", None),
    ("config_b.yaml", "zero_reading"), ("config_b.yaml", "rows_removed"),
    ("config_c.yaml", "zero_reading"), ("config_c.yaml", "rows_removed")])
def test_predictions_match_a_simulated_step_of_the_filter(name, reading):
    """A unit operator torque on every joint from k = 0, every present sensor measuring
    it, the absent ones zero: the steady-state filter's Γ̂ crosses 1 − 1/e of its final
    value at τ_f (to 1 %), and settles at the DC gain."""
    config = load_config(CONFIG / name) if reading is None else _uncompensated(name, reading)
    prediction = predict(config)
    model, _, _ = config.build()
    fusion = KalmanFusion(model, "steady_state")
    z = np.zeros((len(model.sensors), 7))
    for i, s in enumerate(model.sensors):
        if s in config.sensors:
            z[i, :len(config.noise[s])] = 1.0
    dt, steps = config.sample_period, 400
    trace = np.array([fusion.update_padded(z).copy() for _ in range(steps)])
    final = trace[-1]
    np.testing.assert_allclose(final, prediction["dc_gain"], rtol=1e-6)
    for j in range(7):
        level = (1 - np.exp(-1)) * final[j]
        k = int(np.argmax(trace[:, j] >= level))
        # Linear between samples; sample k is the response after k + 1 steps.
        before = trace[k - 1, j] if k else 0.0
        crossing = (k + (level - before) / (trace[k, j] - before)) * dt
        assert crossing == pytest.approx(prediction["filter_time_constant"][j], rel=0.01)


@pytest.mark.parametrize("name, reading", [
    ("config_a.yaml", None), ("config_b.yaml", "zero_reading"),
    ("config_c.yaml", "rows_removed")])
def test_the_felt_damping_is_the_lag_of_filter_and_admittance_to_a_ramp(name, reading):
    """The operator's torque ramps (every present sensor measuring it): the filter in
    series with eq. 16 settles on a ramp of slope a·G·c that lags the input by the
    predicted τ + τ_f; the felt damping is that lag times the felt stiffness."""
    from exo_admittance.admittance import FirstOrderAdmittance

    config = load_config(CONFIG / name) if reading is None else _uncompensated(name, reading)
    prediction = predict(config)
    model, _, _ = config.build()
    fusion = KalmanFusion(model, "steady_state")
    admittance = FirstOrderAdmittance(config.time_constant, config.gain, config.sample_period,
                                      rest=np.zeros(7))
    present = np.zeros((len(model.sensors), 7))
    for i, s in enumerate(model.sensors):
        if s in config.sensors:
            present[i, :len(config.noise[s])] = 1.0
    dt, slope, steps = config.sample_period, 1.0, 2000  # [s], [N·m/s], 2 s: settled
    for k in range(steps):
        theta = admittance.step(fusion.update_padded(present * slope * k * dt))
    t = (steps - 1) * dt
    step = KalmanFusion(model, "steady_state")  # the DC gain of the same filter, simulated
    for _ in range(400):
        trace_dc = step.update_padded(present).copy()
    a, dc = np.asarray(config.gain), np.asarray(prediction["dc_gain"])
    lag = t - theta / (a * dc * slope)  # [s] behind the input
    np.testing.assert_allclose(lag, prediction["lag"], rtol=0.02)
    # The damping felt: the simulated lag over the simulated DC stiffness's inverse.
    np.testing.assert_allclose(prediction["damping"], lag / (a * trace_dc), rtol=0.02)


@pytest.mark.parametrize("reading", ["zero_reading", "rows_removed"])
def test_the_fusion_stage_reads_the_absent_sensor_as_zero_or_drops_its_rows(reading):
    """Configuration B through the stage (real kinematics, constant wrenches, the
    time-varying filter): Γ̂ on J1-3 settles at the inverse-variance weighted sum of the
    present sensors' joint torques over all three sensors' weights (zero_reading), or
    over the present ones' (rows_removed)."""
    config = _uncompensated("config_b.yaml", reading)
    stage = FusionStage(config, HealthLimits(freeze_samples=0))  # constant on purpose
    q = np.array([0.3, -0.2, 0.4, 0.8, 0.1, -0.3, 0.2])
    wrenches = {"lower": np.array([4.0, -2.0, 6.0, 0.3, -0.2, 0.1]),
                "wrist": np.array([-3.0, 5.0, 2.0, 0.1, 0.2, -0.1])}
    for k in range(3000):
        stamp = k * 1_000_000
        for s, w in wrenches.items():
            stage.sample(s, stamp, w)
        gamma = stage.cycle(stamp, q)
    assert gamma is not None and stage.state == "run"
    rows = {s: stage.sensor_torques[config.sensors.index(s)] for s in config.sensors}
    inverse = {s: 1.0 / np.asarray(config.noise[s][:3]) for s in SENSORS}
    weights = inverse if reading == "zero_reading" else {s: inverse[s] for s in config.sensors}
    total = sum(weights.values())
    expected = sum(inverse[s] * rows[s][:3] for s in config.sensors) / total
    np.testing.assert_allclose(gamma[:3], expected, rtol=1e-6, atol=1e-9)


def test_uncompensated_is_validated():
    with pytest.raises(ParameterError, match="uncompensated"):
        validate({"uncompensated": "half"})
    assert validate({"uncompensated": "rows_removed"}).uncompensated == "rows_removed"
    assert validate({}).uncompensated == "zero_reading"


def test_exo_tune_reports_the_dc_gain_of_the_papers_uncompensated_case():
    out = subprocess.run([sys.executable, "-m", "exo_tools.cli", "tune",
                          str(CONFIG / "config_b.yaml"), "--uncompensated", "zero_reading",
                          "--json"], capture_output=True, text=True, timeout=60, check=True)
    report = json.loads(out.stdout)
    assert report["compensate"] is False and report["uncompensated"] == "zero_reading"
    np.testing.assert_allclose(report["dc_gain"][:3], 0.489, atol=5e-4)
    assert len(report["filter_time_constant"]) == 7
