"""The ``exo tune`` report: what the filter does with a parameter file's sensor set."""

from __future__ import annotations

from typing import Any

import numpy as np

from exo_core.names import N_JOINTS, SENSORS

from .compensation import contributions, dynamics_error
from .kalman import steady_state
from .params import FusionConfig
from .predict import predict
from .sensors import FULL_SET, controllability_rank


def tune_report(config: FusionConfig) -> dict[str, Any]:
    """Feasibility, covariances, gains and contributions of a checked config.

    :raises FusionError: when the compensated covariance is not valid.
    """
    model, full, base = config.build()
    steady = base if model is full else steady_state(model)
    gain_t = np.asarray(config.gain)
    tau = np.asarray(config.time_constant)
    prediction = predict(config)
    return {
        "feasible": True,
        "sensors": list(config.sensors),
        "compensate": config.compensate,
        "uncompensated": config.uncompensated,
        # Predicted (exo_fusion.predict): absent sensors read zero; against configuration A.
        "dc_gain": prediction["dc_gain"],
        "filter_time_constant": prediction["filter_time_constant"],
        "prediction": prediction,
        "filter": config.filter,
        "takeover": config.takeover,
        "sample_period": config.sample_period,
        "process_noise": list(config.process_noise),
        "rows": [[s, j] for s, j in model.rows],
        "measurement_noise": model.measurement_noise.tolist(),
        "baseline_rows": [[s, j] for s, j in full.rows],
        "baseline_measurement_noise": full.measurement_noise.tolist(),
        "contributions": contributions(model.measurement_noise, model.sensors),
        "baseline_contributions": contributions(full.measurement_noise, FULL_SET),
        "prior_covariance": steady.prior_covariance.tolist(),
        "posterior_covariance": steady.posterior_covariance.tolist(),
        "steady_state_gain": steady.gain.tolist(),
        "controllability_rank": controllability_rank(steady.gain, steady.transition),
        "dynamics_error": dynamics_error(base, full, steady, model),
        "admittance": {
            "time_constant": tau.tolist(),
            "gain": gain_t.tolist(),
            "stiffness": (1.0 / gain_t).tolist(),
            "damping": (tau / gain_t).tolist(),
        },
    }


def _matrix(rows: list[list[float]], fmt: str = "{:10.3e}") -> list[str]:
    return ["  " + " ".join(fmt.format(v) for v in row) for row in rows]


def _contribution_table(title: str, table: dict[str, list[float | None]]) -> list[str]:
    lines = [title, "  sensor  " + " ".join(f"{'J' + str(j):>6}" for j in range(1, N_JOINTS + 1))]
    for s in SENSORS:
        cells = ["     -" if v is None else f"{v:6.3f}" for v in table[s]]
        lines.append(f"  {s:<7} " + " ".join(cells))
    return lines


def format_report(report: dict[str, Any], source: str = "") -> str:
    """Human-readable form of :func:`tune_report`."""
    sensors = ", ".join(report["sensors"])
    mode = "compensated (eq. 24)" if report["compensate"] else {
        "zero_reading": "uncompensated (the full set's filter, the absent sensors reading zero)",
        "rows_removed": "uncompensated (full-set R, rows removed)"}[report["uncompensated"]]
    if report["sensors"] == list(FULL_SET):
        mode = "full set (baseline)"
    lines = [
        f"exo tune {source}".rstrip(),
        f"sensor set: {sensors}  -> feasible; controllability rank {report['controllability_rank']}"
        f" of {N_JOINTS} (eq. 18)",
        f"covariance: {mode}; filter {report['filter']}; E takeover rule {report['takeover']}",
        f"sample period {report['sample_period'] * 1e3:g} ms; "
        f"Q_Γ diag [N²·m²/s²]: {', '.join(f'{q:g}' for q in report['process_noise'])}",
        "",
        "measurement noise diag [N²·m²] (effective R, by row):",
    ]
    noise = np.asarray(report["measurement_noise"])
    for (s, j), v in zip(report["rows"], np.diag(noise)):
        lines.append(f"  {s:<6} J{j}  {v:.4e}")
    offdiag = float(np.max(np.abs(noise - np.diag(np.diag(noise))))) if noise.size else 0.0
    lines.append(f"  (largest off-diagonal entry {offdiag:.1e})")
    lines.append("")
    lines += _contribution_table("sensor contributions, baseline set A (eqs. 25-26, Fig. 3):",
                                 report["baseline_contributions"])
    lines += _contribution_table("sensor contributions, this set:", report["contributions"])
    lines += ["", "P∞ (a priori, DARE) [N²·m²]:", *_matrix(report["prior_covariance"])]
    gain = np.asarray(report["steady_state_gain"])
    lines += ["", f"steady-state gain K∞ ({gain.shape[0]}×{gain.shape[1]}), rows J1-J7:",
              *_matrix(gain.tolist(), "{:7.4f}")]
    adm = report["admittance"]
    lines += ["", "admittance (eq. 15)  " + " ".join(f"{'J' + str(j):>7}" for j in range(1, 8)),
              "  τ [s]             " + " ".join(f"{v:7.3f}" for v in adm["time_constant"]),
              "  a [rad/(N·m)]     " + " ".join(f"{v:7.3f}" for v in adm["gain"]),
              "  1/a [N·m/rad]     " + " ".join(f"{v:7.3f}" for v in adm["stiffness"]),
              "  τ/a [N·m·s/rad]   " + " ".join(f"{v:7.3f}" for v in adm["damping"])]
    pred = report["prediction"]
    lines += ["", "predicted feel (eq. 15 after the filter), against configuration A:",
              "  filter DC gain    " + " ".join(f"{v:7.3f}" for v in pred["dc_gain"]),
              "  filter τ_f [ms]   " + " ".join(f"{v * 1e3:7.2f}"
                                               for v in pred["filter_time_constant"]),
              "  stiffness × A     " + " ".join(f"{v:7.3f}" for v in pred["stiffness_ratio"]),
              "  lag change [ms]   " + " ".join(f"{v * 1e3:7.2f}" for v in pred["lag_change"])]
    lines += ["", f"dynamics_error max|K∞H − K̃∞H_sub| = {report['dynamics_error']:.3e}"]
    return "\n".join(lines)
