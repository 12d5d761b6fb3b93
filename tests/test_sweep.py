"""exo sweep: the grid, its predictions against exo_fusion.predict, a run through the
command line with its table, figure and JSON (a small grid: 2 trials of 1 segment)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from conftest import REPO
from exo_fusion.predict import predict
from exo_sim import sweep


def test_the_default_grid_is_the_issue_of_both_readings_three_q_and_two_operators():
    cells = sweep.grid_cells(sweep.DEFAULT_GRID)
    assert len(cells) == 2 * 3 * 2 * 2
    assert {c.reading for c in cells} == {"zero_reading", "rows_removed"}
    assert {c.q_scale for c in cells} == {1.0, 0.1, 0.01}
    with pytest.raises(ValueError, match="reading must be one of"):
        sweep.grid_cells({**sweep.DEFAULT_GRID, "reading": ("half",)})
    with pytest.raises(ValueError, match="q_scale values must be > 0"):
        sweep.grid_cells({**sweep.DEFAULT_GRID, "q_scale": (0.0,)})
    assert {c.noise_model for c in cells} == {"constant"}
    with pytest.raises(ValueError, match="noise_model must be constant or wrench"):
        sweep.grid_cells({**sweep.DEFAULT_GRID, "noise_model": ("diagonal",)})


def test_a_wrench_cells_prediction_is_the_mean_over_the_markers():
    """R(θ) frozen at each of the nine markers: the mean of exo_fusion.predict there."""
    from exo_fusion.kinematics import ArmKinematics
    from exo_sim.task import marker_postures

    cell = sweep.Cell("zero_reading", 1.0, 1.0, 1.0, "wrench")
    config = sweep.cell_config("B_uncompensated", cell)
    assert config.noise_model == "wrench"
    arm = ArmKinematics()
    postures = marker_postures(arm)
    assert postures.shape == (9, 7)
    expected = np.mean([predict(config, arm=arm, posture=q)["damping_ratio"][:3]
                        for q in postures])
    assert sweep.predicted_damping_ratio("B", cell) == pytest.approx(expected)
    constant = sweep.predicted_damping_ratio("B", sweep.Cell("zero_reading", 1.0, 1.0, 1.0))
    assert expected != pytest.approx(constant, rel=1e-3)


def test_the_compensated_trials_run_once_for_both_readings():
    """Per Q scale and operator: B and C compensated once, uncompensated per reading;
    a value given twice is one cell."""
    cells = sweep.grid_cells({**sweep.DEFAULT_GRID, "q_scale": (1.0, 1.0),
                              "strength": (1.0,), "stiffness": (1.0,)})
    assert len(cells) == 2
    jobs = sweep.sweep_jobs(cells, trials=3, segments=1)
    cases = [case for case, *_ in jobs]
    assert len(jobs) == 3 * (2 + 2 * 2)
    assert cases.count("B_compensated") == cases.count("C_compensated") == 3
    keys = [(case, cell, seed) for case, cell, _, seed, _ in jobs]
    assert len(set(keys)) == len(keys)  # no trial twice


def test_a_cells_prediction_is_the_felt_damping_of_its_uncompensated_filter():
    """B's upper sensor read as zero halves the DC gain on J1-3 (0.489): the damping felt
    there is about twice A's; with the rows removed only the lag grows (a few %)."""
    zero = sweep.Cell("zero_reading", 1.0, 1.0, 1.0)
    removed = sweep.Cell("rows_removed", 1.0, 1.0, 1.0)
    config = sweep.cell_config("B_uncompensated", zero)
    assert config.uncompensated == "zero_reading" and not config.compensate
    ratio = predict(config)["damping_ratio"]
    assert sweep.predicted_damping_ratio("B", zero) == pytest.approx(np.mean(ratio[:3]))
    assert 1.9 < sweep.predicted_damping_ratio("B", zero) < 2.2
    assert 1.0 < sweep.predicted_damping_ratio("B", removed) < 1.1
    slow = sweep.Cell("rows_removed", 0.01, 1.0, 1.0)  # a slow filter: its lag counts
    assert sweep.predicted_damping_ratio("B", slow) > sweep.predicted_damping_ratio("B", removed)
    q = sweep.cell_config("C_compensated", slow).process_noise
    assert q == pytest.approx(tuple(0.01 * v for v in sweep.cell_config(
        "C_compensated", removed).process_noise))


def test_exo_sweep_runs_a_small_grid_and_writes_its_table_figure_and_json(tmp_path):
    exo = REPO / ".venv" / "bin" / "exo"
    cmd = [str(exo)] if exo.exists() else [sys.executable, "-m", "exo_tools.cli"]
    out = subprocess.run(cmd + ["sweep", "--trials", "2", "--segments", "1", "--q-scale", "1",
                                "--strength", "2", "--stiffness", "1", "--workers", "2",
                                "--reading", "zero_reading", "--noise-model", "constant",
                                "wrench", "--out", str(tmp_path), "--json"],
                         capture_output=True, text=True, timeout=600, check=True)
    data = json.loads(out.stdout)
    assert data["trials"] == 2 and len(data["rows"]) == 2 * 4  # 2 noise models × 4 tests
    assert {r["noise_model"] for r in data["rows"]} == {"constant", "wrench"}
    assert json.loads((tmp_path / "sweep.json").read_text()) == data
    for row in data["rows"]:  # a ratio of power taken from the operator, or none
        comp, unc = row["compensated_mw"], row["uncompensated_mw"]
        if comp > 0 and unc > 0:
            assert row["measured_power_ratio"] == pytest.approx(unc / comp)
        else:
            assert row["measured_power_ratio"] is None
        assert row["paired"]["n"] == 2
    assert (tmp_path / "sweep.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    report = (tmp_path / "sweep.md").read_text()
    assert "predicted damping ratio" in report and "![sweep](sweep.png)" in report
    bad = subprocess.run(cmd + ["sweep", "--trials", "1"], capture_output=True, text=True,
                         timeout=60)
    assert bad.returncode == 2 and "trials must be >= 2" in bad.stderr
