"""The experiment of the paper's §IV on the simulated arm: seven cases, N trials each.

Cases: A (all sensors), B and C (two sensors, the third cuff detached),
each of B and C with the filter compensated (eq. 24) and in the two readings
of uncompensated: ``_uncompensated`` is the paper's (Fig. 7's caption: the
full set's filter keeps running and the detached sensor reads zero,
``uncompensated: zero_reading``), ``_rows_removed`` drops the missing rows and
keeps the full set's R for the rest. Trial i uses seed ``seed + i`` in every
case, so the operator's intent and the sensors' noise are paired across cases:
each test is reported as the paired difference per seed (mean, 95 % CI,
effect size d_z, paired t-test) and, beside it, as the paper ran it, Welch's
two-sample t-test (equal means, unknown variances).
"""

from __future__ import annotations

import dataclasses
import json
import math
import multiprocessing
import os
import sys
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from exo_fusion.params import FusionConfig, check_value, load_config
from exo_fusion.predict import predict

from .trial import Models, TrialResult, run_trial

CONFIG_DIR = Path(__file__).resolve().parents[3] / "config"
#: case: (parameter file, compensate, the reading of uncompensated; None: the file's).
CASES: dict[str, tuple[str, bool, str | None]] = {
    "A": ("config_a.yaml", True, None),
    "B_compensated": ("config_b.yaml", True, None),
    "B_uncompensated": ("config_b.yaml", False, "zero_reading"),
    "B_rows_removed": ("config_b.yaml", False, "rows_removed"),
    "C_compensated": ("config_c.yaml", True, None),
    "C_uncompensated": ("config_c.yaml", False, "zero_reading"),
    "C_rows_removed": ("config_c.yaml", False, "rows_removed"),
}
#: The paper's tests (Fig. 7): configuration and the sensor whose power exchange.
TTESTS = {"B/lower": ("B", "lower"), "B/wrist": ("B", "wrist"),
          "C/upper": ("C", "upper"), "C/wrist": ("C", "wrist")}
CONFIDENCE = 0.95


def config_dir() -> Path:
    """The shipped parameter files (source tree, or the ROS share directory)."""
    if CONFIG_DIR.is_dir():
        return CONFIG_DIR
    from ament_index_python.packages import get_package_share_directory  # ROS install

    return Path(get_package_share_directory("exo_bringup")) / "config"


def case_config(case: str, directory: Path | None = None,
                noise_model: str | None = None) -> FusionConfig:
    """The config of a case: its file from ``directory``, with ``compensate``, the
    reading of uncompensated set and, if given, the noise model (else the file's).

    :raises FusionError: for a refused file or noise model.
    """
    name, compensate, reading = CASES[case]
    config = load_config((directory or config_dir()) / name)
    config = dataclasses.replace(config, compensate=compensate,
                                 uncompensated=reading or config.uncompensated)
    if noise_model is not None:
        config = dataclasses.replace(config, noise_model=check_value("noise_model", noise_model))
        config.build()  # refused here (e.g. wrench with a steady-state filter), not in a worker
    return config


_MODELS: Models | None = None


def worker_context() -> multiprocessing.context.BaseContext:
    """How trial workers start: forked from a fresh server process, never from the
    caller (a process with threads, e.g. rclpy's or a CAN bus's, can be forked while
    one of them holds a lock the child then waits on for ever)."""
    return multiprocessing.get_context("forkserver")


def _run(job: tuple[str, FusionConfig, int, bool, int, float]) -> tuple[str, TrialResult]:
    global _MODELS
    case, config, seed, record, segments, strength = job
    if _MODELS is None or _MODELS.operator_strength != strength:  # once per worker process
        _MODELS = Models(operator_strength=strength)
    return case, run_trial(_MODELS, config, seed, record, segments)


def run_experiment(trials: int = 10, seed: int = 1, workers: int | None = None,
                   progress: Callable[[int, int], None] | None = None,
                   segments: int = 16, config_dir: Path | None = None,
                   operator_strength: float = 1.0,
                   noise_model: str | None = None) -> dict[str, list[TrialResult]]:
    """All cases × ``trials``; trial 0 of each case keeps its time series.

    :param workers: processes (default: the CPUs, at most 2 per the shared machine).
    :param config_dir: where ``config_a/b/c.yaml`` are (default: the shipped ones).
    :param operator_strength: the operator's torque limits as a multiple of Table I.
    :param noise_model: every case's ``noise_model`` (default: the files').
    :raises FusionError: for a refused parameter file.
    """
    configs = {case: case_config(case, config_dir, noise_model) for case in CASES}
    # Trial-major order: each worker builds a trial's path once and reuses it.
    jobs = [(case, configs[case], seed + i, i == 0, segments, operator_strength)
            for i in range(trials) for case in CASES]
    results: dict[str, list[TrialResult]] = {case: [] for case in CASES}
    workers = workers or min(2, os.cpu_count() or 1)
    done = 0
    if workers == 1:
        outputs = map(_run, jobs)
        for case, result in outputs:
            results[case].append(result)
            done += 1
            if progress:
                progress(done, len(jobs))
    else:
        with ProcessPoolExecutor(max_workers=workers, mp_context=worker_context()) as pool:
            for case, result in pool.map(_run, jobs, chunksize=len(CASES)):
                results[case].append(result)
                done += 1
                if progress:
                    progress(done, len(jobs))
    for case in results:
        results[case].sort(key=lambda r: r.seed)
    return results


def _power(results: dict[str, list[TrialResult]], case: str, sensor: str) -> list[float]:
    return [r.power_exchange[sensor] for r in results[case]]


def welch_p(a: Sequence[float], b: Sequence[float]) -> float | None:
    """Welch's two-sample t-test's two-sided p (equal means, unknown variances: the
    paper's test); None with fewer than two values on a side or no variance."""
    if len(a) < 2 or len(b) < 2:
        return None
    p = float(stats.ttest_ind(a, b, equal_var=False).pvalue)
    return None if math.isnan(p) else p


def ttests(results: dict[str, list[TrialResult]],
           against: str = "uncompensated") -> dict[str, float | None]:
    """Welch two-sample t-test p-values (the paper's test), compensated against
    ``against`` (``uncompensated`` or ``rows_removed``) power exchange."""
    return {key: welch_p(_power(results, f"{config}_compensated", sensor),
                         _power(results, f"{config}_{against}", sensor))
            for key, (config, sensor) in TTESTS.items()}


def paired_difference(a: Sequence[float], b: Sequence[float],
                      confidence: float = CONFIDENCE) -> dict[str, Any]:
    """The paired comparison of ``a`` and ``b`` (the same seeds, in order): the mean
    of d = a - b, its ``confidence`` interval (Student's t), the effect size
    d_z = mean(d) / s.d.(d) and the paired t-test's two-sided p. Values that are not
    defined (fewer than two pairs, or all differences equal) are None.

    :raises ValueError: for sequences of different lengths.
    """
    if len(a) != len(b):
        raise ValueError(f"paired samples need equal lengths, not {len(a)} and {len(b)}")
    d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    n = int(d.size)
    out: dict[str, Any] = {"n": n, "mean_difference": float(d.mean()) if n else None,
                           "ci95": None, "d_z": None, "p": None}
    if n < 2:
        return out
    sd = float(d.std(ddof=1))
    if sd > 0.0:
        half = float(stats.t.ppf(0.5 + confidence / 2, n - 1)) * sd / math.sqrt(n)
        out.update(ci95=[out["mean_difference"] - half, out["mean_difference"] + half],
                   d_z=out["mean_difference"] / sd,
                   p=float(stats.ttest_rel(a, b).pvalue))
    return out


def paired(results: dict[str, list[TrialResult]],
           against: str = "uncompensated") -> dict[str, dict[str, Any]]:
    """Per test: compensated minus ``against`` power exchange, paired by seed."""
    out = {}
    for key, (config, sensor) in TTESTS.items():
        comp, other = results[f"{config}_compensated"], results[f"{config}_{against}"]
        if [r.seed for r in comp] != [r.seed for r in other]:
            raise ValueError(f"{key}: the cases' seeds differ, they cannot be paired")
        out[key] = paired_difference(_power(results, f"{config}_compensated", sensor),
                                     _power(results, f"{config}_{against}", sensor))
    return out


def summary(results: dict[str, list[TrialResult]]) -> dict[str, Any]:
    """The ``--json`` object of ``exo experiment``."""
    trials = min(len(v) for v in results.values())
    cases = {case: {"power_exchange": {s: [r.power_exchange[s] for r in rs]
                                       for s in rs[0].power_exchange},
                    "actuation_stress": [r.actuation_stress for r in rs],
                    "path_error_m": [r.path_error for r in rs],
                    "operator_saturation": [r.saturation for r in rs]}
             for case, rs in results.items()}
    return {"trials": trials, "cases": cases,
            "ttests": ttests(results), "paired": paired(results),
            "rows_removed": {"ttests": ttests(results, "rows_removed"),
                             "paired": paired(results, "rows_removed")}}


#: The cases the noise models are compared on (the paper's configurations as it runs them).
NOISE_CASES = ("A", "B_compensated", "C_compensated", "B_uncompensated", "C_uncompensated")


def predicted_noise_model_effect(case: str, arm: Any, postures: np.ndarray,
                                 directory: Path | None = None) -> dict[str, Any]:
    """The felt damping (τ + τ_f)/(a·G) with R(θ) against the constant R, per joint,
    averaged over ``postures`` (the task's markers), from the steady-state analysis
    with R(θ) frozen at each (:func:`exo_fusion.predict.predict`); and the filter time
    constants of both (pure)."""
    constant = case_config(case, directory, "constant")
    wrench = case_config(case, directory, "wrench")
    base = predict(constant, baseline=constant)
    ratios, taus = [], []
    for q in postures:
        mine = predict(wrench, baseline=wrench, arm=arm, posture=q)
        ratios.append(np.asarray(mine["damping"]) / np.asarray(base["damping"]))
        taus.append(mine["filter_time_constant"])
    return {"damping_ratio": np.mean(ratios, axis=0).tolist(),
            "filter_time_constant_wrench": np.mean(taus, axis=0).tolist(),
            "filter_time_constant_constant": base["filter_time_constant"]}


def noise_model_comparison(constant: dict[str, list[TrialResult]],
                           wrench: dict[str, list[TrialResult]],
                           directory: Path | None = None) -> dict[str, Any]:
    """Per case of :data:`NOISE_CASES`: power exchange per sensor (wrench minus constant,
    paired by seed), mean actuation stress and path error under both, and the predicted
    damping ratio (:func:`predicted_noise_model_effect`, at the task's nine markers)."""
    from exo_fusion.kinematics import ArmKinematics

    from .task import marker_postures

    arm = ArmKinematics()
    postures = marker_postures(arm)
    out: dict[str, Any] = {}
    for case in NOISE_CASES:
        a, b = constant[case], wrench[case]
        if [r.seed for r in a] != [r.seed for r in b]:
            raise ValueError(f"{case}: the runs' seeds differ, they cannot be paired")
        out[case] = {
            "power_exchange": {s: {"constant": float(np.mean([r.power_exchange[s] for r in a])),
                                   "wrench": float(np.mean([r.power_exchange[s] for r in b])),
                                   "paired": paired_difference(
                                       [r.power_exchange[s] for r in b],
                                       [r.power_exchange[s] for r in a])}
                               for s in a[0].power_exchange},
            "actuation_stress": {"constant": np.mean([r.actuation_stress for r in a],
                                                     axis=0).tolist(),
                                 "wrench": np.mean([r.actuation_stress for r in b],
                                                   axis=0).tolist()},
            "path_error_m": {"constant": float(np.mean([r.path_error for r in a])),
                             "wrench": float(np.mean([r.path_error for r in b]))},
            "predicted": predicted_noise_model_effect(case, arm, postures, directory),
        }
    return out


def progress_bar(done: int, total: int) -> None:
    """A one-line progress bar on stderr."""
    width = 30
    filled = int(width * done / total)
    sys.stderr.write(f"\r[{'#' * filled}{'.' * (width - filled)}] {done}/{total} trials")
    if done == total:
        sys.stderr.write("\n")
    sys.stderr.flush()


def write_outputs(results: dict[str, list[TrialResult]], out: Path,
                  directory: Path | None = None, extra: dict[str, Any] | None = None,
                  **settings: Any) -> dict[str, Any]:
    """``results.json``, the figures (PNG) and ``report.md`` in ``out``.

    :param extra: more top-level entries of the JSON (``noise_models``,
        ``noise_model_comparison``: the report then compares the noise models).
    :param settings: recorded in the report and under ``settings`` in the JSON.
    """
    from .report import write_report

    out.mkdir(parents=True, exist_ok=True)
    data = summary(results)
    data.update(extra or {})
    data["settings"] = {"config_dir": str(directory or config_dir()), **settings}
    (out / "results.json").write_text(json.dumps(data, indent=1))
    write_report(results, data, out, directory)
    return data

