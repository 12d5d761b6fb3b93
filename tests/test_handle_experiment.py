"""exo experiment --params: the Panda's sensor reduction on the handle trial, predictions
written before the trials and measured after (a short run: 2 trials, 1 reach)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from conftest import CONFIG

PANDA = CONFIG / "panda.yaml"


def test_the_pandas_experiment_predicts_then_measures(tmp_path):
    out = tmp_path / "panda"
    run = subprocess.run([sys.executable, "-m", "exo_tools.cli", "experiment", "--params",
                          str(PANDA), "--trials", "2", "--segments", "1", "--out", str(out)],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    predicted = json.loads((out / "predictions.json").read_text())
    results = json.loads((out / "results.json").read_text())
    # The predictions were written before the first trial started.
    assert predicted["written_s"] <= results["trials_started_s"]
    assert "ft_alone" in predicted["refused"] and "6-dimensional" in predicted["refused"]["ft_alone"]
    cases = results["cases"]
    assert set(cases) == {"full"} | {f"{s}/{r}" for s in ("joint_torques_only",
                                                           "ft_and_j1_j4_torques")
                                     for r in ("compensated", "zero_reading", "rows_removed")}
    # The paper's uncompensated reading: the measured gain is the predicted DC gain.
    for name in ("joint_torques_only/zero_reading", "ft_and_j1_j4_torques/zero_reading"):
        np.testing.assert_allclose(cases[name]["torque_gain"],
                                   predicted["cases"][name]["dc_gain"], rtol=0.05, atol=0.01)
    # Compensated keeps the full set's gain on the joints the F/T still serves.
    np.testing.assert_allclose(cases["ft_and_j1_j4_torques/compensated"]["torque_gain"], 1.0,
                               atol=0.02)
    # And the handle follows: the paired test against the paper's uncompensated reading.
    test = results["tests"]["joint_torques_only"]["path_error_m"]
    assert test["mean"] < -0.05 and test["n"] == 2
    report = (out / "report.md").read_text()
    assert "predicted DC gain" in report and "joint_torques_only/compensated" in report


def test_exo_experiment_params_refuses_the_exo_only_options():
    run = subprocess.run([sys.executable, "-m", "exo_tools.cli", "experiment", "--params",
                          str(PANDA), "--bimanual"], capture_output=True, text=True, timeout=60)
    assert run.returncode == 2 and "--params takes" in run.stderr


def test_a_set_that_cannot_be_predicted_is_refused_alone():
    """A reduced set whose filter cannot be built (here a process noise of zero, which
    the model refuses) goes to ``refused`` with the reason, all its readings with it;
    the other sets are predicted and stay (before, the first failure ended the run)."""
    import dataclasses

    from exo_fusion.sensors import FusionError
    from exo_sim.handle_experiment import cases, predicted_cases

    configs, refused = cases(PANDA)
    bad = "joint_torques_only/zero_reading"
    configs[bad] = dataclasses.replace(configs[bad], process_noise=(0.0,) * 7)
    predicted = predicted_cases(configs, refused)
    assert "process noise" in refused["joint_torques_only"] and bad in refused["joint_torques_only"]
    assert not any(c.startswith("joint_torques_only/") for c in list(configs) + list(predicted))
    assert set(predicted) == set(configs) == {"full"} | {
        f"ft_and_j1_j4_torques/{r}" for r in ("compensated", "zero_reading", "rows_removed")}
    configs["full"] = dataclasses.replace(configs["full"], process_noise=(0.0,) * 7)
    with pytest.raises(FusionError, match="process noise"):  # nothing to compare with
        predicted_cases(configs, refused)
