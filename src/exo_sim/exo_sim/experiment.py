"""The experiment of the paper's §IV on the simulated arm: five cases, N trials each.

Cases: A (all sensors), B and C (two sensors, the third cuff detached),
each of B and C with the filter compensated (eq. 24) and uncompensated
(the full-set R with the missing rows removed). Trial i uses seed
``seed + i`` in every case, so the operator's intent and the sensors'
noise are paired across cases. Two-sample t-tests (Welch: equal means,
unknown variances, as in the paper) compare compensated with
uncompensated power exchange per sensor.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

from scipy import stats

from exo_fusion.params import FusionConfig, load_config

from .trial import Models, TrialResult, run_trial

CONFIG_DIR = Path(__file__).resolve().parents[3] / "config"
CASES: dict[str, tuple[str, bool]] = {
    "A": ("config_a.yaml", True),
    "B_compensated": ("config_b.yaml", True),
    "B_uncompensated": ("config_b.yaml", False),
    "C_compensated": ("config_c.yaml", True),
    "C_uncompensated": ("config_c.yaml", False),
}
TTESTS = {"B/lower": ("B", "lower"), "B/wrist": ("B", "wrist"),
          "C/upper": ("C", "upper"), "C/wrist": ("C", "wrist")}


def config_dir() -> Path:
    """The shipped parameter files (source tree, or the ROS share directory)."""
    if CONFIG_DIR.is_dir():
        return CONFIG_DIR
    from ament_index_python.packages import get_package_share_directory  # ROS install

    return Path(get_package_share_directory("exo_bringup")) / "config"


def case_config(case: str, directory: Path | None = None) -> FusionConfig:
    """The config of a case: its file from ``directory``, with ``compensate`` set."""
    name, compensate = CASES[case]
    config = load_config((directory or config_dir()) / name)
    # The rows-removed reading, as this experiment has run it so far (both readings
    # side by side, with paired statistics, are not done yet).
    return dataclasses.replace(config, compensate=compensate, uncompensated="rows_removed")


_MODELS: Models | None = None


def _run(job: tuple[str, FusionConfig, int, bool, int, float]) -> tuple[str, TrialResult]:
    global _MODELS
    case, config, seed, record, segments, strength = job
    if _MODELS is None or _MODELS.operator_strength != strength:  # once per worker process
        _MODELS = Models(operator_strength=strength)
    return case, run_trial(_MODELS, config, seed, record, segments)


def run_experiment(trials: int = 10, seed: int = 1, workers: int | None = None,
                   progress: Callable[[int, int], None] | None = None,
                   segments: int = 16, config_dir: Path | None = None,
                   operator_strength: float = 1.0) -> dict[str, list[TrialResult]]:
    """All cases × ``trials``; trial 0 of each case keeps its time series.

    :param workers: processes (default: the CPUs, at most 2 per the shared machine).
    :param config_dir: where ``config_a/b/c.yaml`` are (default: the shipped ones).
    :param operator_strength: the operator's torque limits as a multiple of Table I.
    :raises FusionError: for a refused parameter file.
    """
    configs = {case: case_config(case, config_dir) for case in CASES}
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
        with ProcessPoolExecutor(max_workers=workers) as pool:
            for case, result in pool.map(_run, jobs, chunksize=len(CASES)):
                results[case].append(result)
                done += 1
                if progress:
                    progress(done, len(jobs))
    for case in results:
        results[case].sort(key=lambda r: r.seed)
    return results


def ttests(results: dict[str, list[TrialResult]]) -> dict[str, float | None]:
    """Welch two-sample t-test p-values, compensated against uncompensated power exchange."""
    out: dict[str, float | None] = {}
    for key, (config, sensor) in TTESTS.items():
        a = [r.power_exchange[sensor] for r in results[f"{config}_compensated"]]
        b = [r.power_exchange[sensor] for r in results[f"{config}_uncompensated"]]
        if len(a) < 2 or len(b) < 2:
            out[key] = None
            continue
        out[key] = float(stats.ttest_ind(a, b, equal_var=False).pvalue)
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
    return {"trials": trials, "cases": cases, "ttests": ttests(results)}


def progress_bar(done: int, total: int) -> None:
    """A one-line progress bar on stderr."""
    width = 30
    filled = int(width * done / total)
    sys.stderr.write(f"\r[{'#' * filled}{'.' * (width - filled)}] {done}/{total} trials")
    if done == total:
        sys.stderr.write("\n")
    sys.stderr.flush()


def write_outputs(results: dict[str, list[TrialResult]], out: Path,
                  directory: Path | None = None, **settings: Any) -> dict[str, Any]:
    """``results.json``, the figures (PNG) and ``report.md`` in ``out``.

    :param settings: recorded in the report and under ``settings`` in the JSON.
    """
    from .report import write_report

    out.mkdir(parents=True, exist_ok=True)
    data = summary(results)
    data["settings"] = {"config_dir": str(directory or config_dir()), **settings}
    (out / "results.json").write_text(json.dumps(data, indent=1))
    write_report(results, data, out, directory)
    return data

