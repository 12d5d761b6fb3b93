"""`exo tune` as users run it: the installed console script, in a subprocess."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import CONFIG

EXO = shutil.which("exo") or str(Path(sys.executable).parent / "exo")
KEYS = {"sensors", "compensate", "rows", "measurement_noise", "contributions",
        "baseline_contributions", "process_noise", "sample_period", "steady_state_gain",
        "dynamics_error"}


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([EXO, *args], capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("name, m", [("a", 15), ("b", 12), ("c", 10)])
def test_tune_json(name, m):
    result = run("tune", str(CONFIG / f"config_{name}.yaml"), "--json")
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert KEYS <= set(report)
    assert len(report["rows"]) == m and all(1 <= j <= 7 for _, j in report["rows"])
    assert np.asarray(report["measurement_noise"]).shape == (m, m)
    assert np.asarray(report["steady_state_gain"]).shape == (7, m)
    assert report["dynamics_error"] < 1e-12
    for table in (report["contributions"], report["baseline_contributions"]):
        assert set(table) == {"upper", "lower", "wrist"}
        shares = np.array([[np.nan if v is None else v for v in table[s]] for s in table])
        np.testing.assert_allclose(np.nansum(shares, axis=0), 1.0)


def test_tune_uncompensated_reports_the_dynamics_mismatch(tmp_path):
    """Rows removed: the filter's dynamics differ (eq. 20), its DC gain does not; the
    paper's reading (the file's own value) keeps the dynamics and lowers the gain."""
    text = (CONFIG / "config_c.yaml").read_text().replace("compensate: true", "compensate: false")
    path = tmp_path / "c_uncompensated.yaml"
    path.write_text(text)
    report = json.loads(run("tune", str(path), "--json").stdout)
    assert report["compensate"] is False and report["uncompensated"] == "zero_reading"
    assert report["dynamics_error"] < 1e-12 and min(report["dc_gain"]) < 0.5
    rows = json.loads(run("tune", str(CONFIG / "config_c.yaml"), "--uncompensated",
                          "rows_removed", "--json").stdout)
    assert rows["compensate"] is False and rows["dynamics_error"] > 1e-3
    assert rows["dc_gain"] == pytest.approx([1.0] * 7)


def test_tune_text_report():
    result = run("tune", str(CONFIG / "config_b.yaml"))
    assert result.returncode == 0
    for needle in ("feasible", "controllability rank 7", "compensated (eq. 24)",
                   "dynamics_error", "P∞", "lower    0.767"):
        assert needle in result.stdout


@pytest.mark.parametrize("body, reason", [
    ("sensors: [upper, lower]", "wrist sensor is required"),
    ("sensors: [wrist]", "6-dimensional"),
    ("sensors: [wrist, wrist, lower]", "listed twice"),
    ("process_noise: [1, 2]", "process_noise must have 7 values"),
])
def test_tune_infeasible_exits_2_with_one_line(tmp_path, body, reason):
    path = tmp_path / "bad.yaml"
    path.write_text(f"/**:\n  ros__parameters:\n    {body}\n")
    for extra in ((), ("--json",)):
        result = run("tune", str(path), *extra)
        assert result.returncode == 2 and result.stdout == ""
        assert len(result.stderr.strip().splitlines()) == 1 and reason in result.stderr


def test_tune_warns_about_a_misspelt_name(tmp_path):
    path = tmp_path / "typo.yaml"
    path.write_text("/**:\n  ros__parameters:\n    sensor: [lower, wrist]\n    can_channel: can0\n")
    result = run("tune", str(path), "--json")
    assert result.returncode == 0  # still the defaults, but the user is told
    assert "unknown parameter 'sensor' (did you mean 'sensors'?)" in result.stderr
    assert "can_channel" not in result.stderr  # another node's parameter: no warning


def test_tune_missing_file_exits_2():
    result = run("tune", "/nonexistent/params.yaml")
    assert result.returncode == 2 and "cannot read parameter file" in result.stderr


def test_tune_left_arm_mirrors_the_right(capsys):
    """--side left: the left URDF at the centre of its own (mirrored) half of the task.
    The left URDF is the right's mirror image with anatomical angles, so the posture is
    the same angles and R(θ) the same matrix: a check of both URDFs against each other."""
    from exo_tools.cli import main

    def tune(*args: str) -> dict:
        assert main(["tune", str(CONFIG / "config_b.yaml"), "--json", *args]) == 0
        return json.loads(capsys.readouterr().out)["posture"]

    right, left = tune(), tune("--side", "left")
    np.testing.assert_allclose(left["angles"], right["angles"], atol=1e-9)
    np.testing.assert_allclose(left["measurement_noise"], right["measurement_noise"],
                               rtol=1e-9, atol=1e-15)
    assert run("tune", str(CONFIG / "config_b.yaml"), "--side", "middle").returncode == 2


def test_tune_at_a_posture_with_r_of_theta(tmp_path):
    """The state-dependent model at a given posture: R(θ) is full and differs from the
    centre's; the shares still sum to 1 per joint; a noise_model: wrench file takes its
    DC gain and time constants from there; --plot writes a PNG."""
    posture = ["0.1", "1.0", "0.2", "0.8", "0.1", "0.0", "0.0"]
    centre = json.loads(run("tune", str(CONFIG / "config_b.yaml"), "--json").stdout)["posture"]
    there = run("tune", str(CONFIG / "config_b.yaml"), "--json", "--posture", *posture,
                "--plot", str(tmp_path / "contributions.png"))
    assert there.returncode == 0, there.stderr
    report = json.loads(there.stdout)
    at = report["posture"]
    assert at["angles"] == pytest.approx([float(v) for v in posture])
    r = np.asarray(at["measurement_noise"])
    assert r.shape == (12, 12) and np.max(np.abs(r - np.diag(np.diag(r)))) > 0
    assert not np.allclose(r, centre["measurement_noise"])
    for table in (at["contributions"], at["baseline_contributions"]):
        shares = np.array([[np.nan if v is None else v for v in table[s]] for s in table])
        np.testing.assert_allclose(np.nansum(shares, axis=0), 1.0, atol=1e-9)
    # Compensated: the wrist keeps its full-set share; the lower sensor takes the upper's.
    np.testing.assert_allclose(at["contributions"]["wrist"][:3],
                               at["baseline_contributions"]["wrist"][:3], atol=1e-9)
    assert (tmp_path / "contributions.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    text = (CONFIG / "config_b.yaml").read_text().replace("noise_model: constant",
                                                          "noise_model: wrench")
    (tmp_path / "b_wrench.yaml").write_text(text)
    wrench = json.loads(run("tune", str(tmp_path / "b_wrench.yaml"), "--json", "--posture",
                            *posture).stdout)
    assert wrench["noise_model"] == "wrench"
    assert wrench["filter_time_constant"] == pytest.approx(at["filter_time_constant"])
    # The shoulder's rows: the wrench noise through short levers, far below noise.*: faster.
    assert max(wrench["filter_time_constant"][:3]) < min(report["filter_time_constant"][:3])
    bad = run("tune", str(CONFIG / "config_b.yaml"), "--posture", "0.1", "nan", "0", "0", "0",
              "0", "0")
    assert bad.returncode == 2 and "7 finite joint angles" in bad.stderr
