"""Sensor reduction on an arm guided by a handle (``exo experiment --params FILE``).

The paper's experiment (§IV) carried over to another arm (the Panda, config/panda.yaml):
the full set and each feasible reduced set of the file's ``exo_tune`` entry
(``sets.<name>``), each compensated (eq. 24) and in both uncompensated readings
(``zero_reading``, the paper's; ``rows_removed``), on the handle trial
(:mod:`exo_sim.handle`), trial i with seed ``seed + i`` in every case (paired).

Predict, then measure. Before any trial runs, :func:`predictions` writes
``predictions.json`` from ``exo tune``'s model (the steady-state filter of each
case): per joint the DC gain from the operator's torque to Γ̂ and the s.d. of Γ̂ under
the sensors' noise. After the trials the report sets them beside what was measured:
the least-squares slope of Γ̂ on the true interaction torque Jᵀ F (the DC gain's
counterpart) and the RMS of Γ̂ − Jᵀ F (noise and lag together). The paper's metrics
carry over where they can: power exchange (eq. 27) at the F/T sensor and at the hand,
the handle's path error; eq. 28 normalises by a human arm's joint torques (Table I),
which a handle does not map to: its stated replacement is the drives' effort,
|τ_d| / the URDF's torque limit. Compensated against the paper's uncompensated reading
is tested per set as the paired difference per seed (mean, 95 % CI, paired t-test).
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from exo_fusion.params import FusionConfig, load_config, read_parameter_file, validate
from exo_fusion.predict import predict
from exo_fusion.sensors import FusionError
from exo_fusion.tune import TUNE_NODE, estimate_noise, named_sets

#: The readings of a reduced set (compensated and the two uncompensated ones).
READINGS: tuple[str, ...] = ("compensated", "zero_reading", "rows_removed")
CONFIDENCE = 0.95


def cases(params: str | Path) -> tuple[dict[str, FusionConfig], dict[str, str]]:
    """The experiment's cases of a parameter file: ``full`` and ``<set>/<reading>`` for
    each feasible set of its ``exo_tune`` entry; and the refused sets with the reason
    (one refused set leaves the others to run).

    :raises FusionError: for a refused file.
    """
    config = load_config(params)
    values = read_parameter_file(params)
    out: dict[str, FusionConfig] = {
        "full": validate({**values, "sensors": list(config.arm.sensor_names),
                          "compensate": True}, config.arm)}
    refused: dict[str, str] = {}
    for name, sensors in named_sets(read_parameter_file(params, TUNE_NODE)).items():
        why = config.arm.feasibility(sensors)
        if why is not None:
            refused[name] = why
            continue
        try:  # all of a set's readings or none (the paired tests need them all)
            readings = {}
            for reading in READINGS:
                case = {**values, "sensors": list(sensors),
                        "compensate": reading == "compensated"}
                if reading != "compensated":
                    case["uncompensated"] = reading
                readings[f"{name}/{reading}"] = validate(case, config.arm)
        except FusionError as exc:
            refused[name] = " ".join(str(exc).split())
            continue
        out.update(readings)
    return out, refused


def predicted_cases(configs: dict[str, FusionConfig], refused: dict[str, str]
                    ) -> dict[str, dict[str, list[float]]]:
    """:func:`predictions` of every case; a reduced set none of whose readings can be
    predicted (e.g. a filter without a steady state) leaves ``configs`` and goes to
    ``refused`` with the reason, all its readings with it (both updated in place).

    :raises FusionError: when the full set's prediction fails (nothing to compare with).
    """
    out: dict[str, dict[str, list[float]]] = {}
    for name in list(configs):
        if name not in configs:  # a reading of a set refused meanwhile
            continue
        try:
            out.update(predictions({name: configs[name]}))
        except FusionError as exc:
            if name == "full":
                raise
            group = name.split("/")[0]
            refused[group] = f"no prediction ({name}): {' '.join(str(exc).split())}"
            for other in [c for c in configs if c.split("/")[0] == group]:
                del configs[other]
                out.pop(other, None)
    return out


def predictions(configs: dict[str, FusionConfig]) -> dict[str, dict[str, list[float]]]:
    """Per case, from the steady-state filter (``exo tune``'s model): ``dc_gain`` and
    ``estimate_noise`` [N·m] per joint, and the filter's time constants [s]."""
    out = {}
    for name, config in configs.items():
        model, full, base = config.build()
        from exo_fusion.kalman import steady_state

        steady = base if model is full else steady_state(model)
        figures = predict(config)
        out[name] = {"dc_gain": figures["dc_gain"],
                     "filter_time_constant": figures["filter_time_constant"],
                     "estimate_noise": estimate_noise(config, model, steady).tolist()}
    return out


def _paired(a: Sequence[float], b: Sequence[float]) -> dict[str, float]:
    """a − b per seed: mean, the 95 % CI half-width, the paired t-test's p."""
    d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    n = d.size
    mean = float(d.mean())
    if n < 2:
        return {"mean": mean, "ci95": math.nan, "p": math.nan, "n": n}
    sd = float(d.std(ddof=1))
    half = float(stats.t.ppf(0.5 + CONFIDENCE / 2, n - 1) * sd / math.sqrt(n))
    p = float(stats.ttest_rel(a, b).pvalue) if sd > 0 else (0.0 if mean else 1.0)
    return {"mean": mean, "ci95": half, "p": p, "n": n}


def run(params: str | Path, out: str | Path, trials: int = 3, seed: int = 1,
        segments: int = 4) -> dict[str, Any]:
    """Predict, then run every case ``trials`` times (seeds ``seed`` … ``seed+trials−1``),
    and write ``predictions.json`` (first), ``results.json`` and ``report.md`` to ``out``.

    :raises FusionError: for a refused file; OSError when ``out`` cannot be written.
    """
    from exo_bringup.cycle import node_values
    from exo_fusion.kinematics import ArmKinematics

    from .handle import run_handle_trial

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    configs, refused = cases(params)
    predicted = predicted_cases(configs, refused)
    (out / "predictions.json").write_text(json.dumps(
        {"written": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "written_s": time.time(),
         "params": str(params), "cases": predicted, "refused": refused}, indent=1) + "\n",
        encoding="utf-8")
    started = time.time()  # [s] the first trial's start: after the predictions
    values = node_values(params)
    arm = ArmKinematics(arm=next(iter(configs.values())).arm)
    measured: dict[str, list[dict[str, Any]]] = {}
    for name, config in configs.items():
        measured[name] = [run_handle_trial(config, seed + i, segments=segments, values=values,
                                           arm=arm).summary() for i in range(trials)]
    tests = {}
    for name in {c.split("/")[0] for c in configs if "/" in c}:
        comp, zero = measured[f"{name}/compensated"], measured[f"{name}/zero_reading"]
        tests[name] = {
            "path_error_m": _paired([r["path_error_m"] for r in comp],
                                    [r["path_error_m"] for r in zero]),
            "power_hand_w": _paired([r["power_exchange"]["hand"] for r in comp],
                                    [r["power_exchange"]["hand"] for r in zero])}
    results = {"params": str(params), "trials": trials, "seed": seed, "segments": segments,
               "trials_started_s": started,
               "predicted": predicted, "refused": refused, "tests": tests,
               "cases": {name: _summarise(runs) for name, runs in measured.items()},
               "runs": measured}
    (out / "results.json").write_text(json.dumps(results, indent=1) + "\n", encoding="utf-8")
    (out / "report.md").write_text(report(results), encoding="utf-8")
    return results


def _summarise(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """The mean over a case's trials of each metric."""
    def mean(key: str) -> Any:
        return np.mean([r[key] for r in runs], axis=0).tolist()

    return {"path_error_m": mean("path_error_m"), "torque_error": mean("torque_error"),
            "torque_gain": mean("torque_gain"), "actuation_stress": mean("actuation_stress"),
            "hand_force_n": mean("hand_force_n"),
            "power_exchange": {k: float(np.mean([r["power_exchange"][k] for r in runs]))
                               for k in runs[0]["power_exchange"]},
            "switches": sum(len(r["switches"]) for r in runs)}


def _row(values: Sequence[float], fmt: str) -> str:
    return " ".join(fmt.format(v) for v in values)


def report(results: dict[str, Any]) -> str:
    """``report.md``: predicted against measured per case, and the paired tests."""
    lines = [f"# Sensor reduction on a handle-guided arm ({Path(results['params']).name})", "",
             f"{results['trials']} trials per case (seeds {results['seed']}-"
             f"{results['seed'] + results['trials'] - 1}, paired across cases), "
             f"{results['segments']} reaches each; the handle trial of `exo_sim.handle`. "
             "Predictions written before the trials (`predictions.json`).", ""]
    for name, why in results["refused"].items():
        lines.append(f"- `{name}` refused: {why}")
    lines += ["", "| case | predicted DC gain J1…Jn | measured Γ̂/Γ slope | predicted Γ̂ s.d. "
              "[N·m] | measured Γ̂ − Γ RMS [N·m] | path error [mm] | power hand / F/T [mW] "
              "| effort [% of limit] |", "|---|---|---|---|---|---|---|---|"]
    for name, case in results["cases"].items():
        pred = results["predicted"][name]
        power = case["power_exchange"]
        ft = next((v for k, v in power.items() if k != "hand"), None)
        lines.append(
            f"| {name} | {_row(pred['dc_gain'], '{:.3f}')} | {_row(case['torque_gain'], '{:.3f}')}"
            f" | {_row(pred['estimate_noise'], '{:.3f}')} | {_row(case['torque_error'], '{:.3f}')}"
            f" | {case['path_error_m'] * 1e3:.1f} | {power['hand'] * 1e3:.1f} / "
            f"{'-' if ft is None else f'{ft * 1e3:.1f}'} | "
            f"{_row(case['actuation_stress'], '{:.0f}')} |")
    lines += ["", "Compensated − the paper's uncompensated (zero_reading), paired per seed:", "",
              "| set | path error [mm]: mean ± 95 % CI, p | hand power [mW]: mean ± 95 % CI, p |",
              "|---|---|---|"]
    for name, test in sorted(results["tests"].items()):
        a, b = test["path_error_m"], test["power_hand_w"]
        lines.append(f"| {name} | {a['mean'] * 1e3:.2f} ± {a['ci95'] * 1e3:.2f}, p = {a['p']:.3g}"
                     f" | {b['mean'] * 1e3:.2f} ± {b['ci95'] * 1e3:.2f}, p = {b['p']:.3g} |")
    return "\n".join(lines) + "\n"


__all__ = ["READINGS", "cases", "predicted_cases", "predictions", "report", "run"]
