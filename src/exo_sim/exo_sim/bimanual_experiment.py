"""The bimanual experiment: sensor reduction per arm, on both tasks of :mod:`exo_sim.bimanual`.

Cases (right arm / left arm, each a single-arm case of
:data:`exo_sim.experiment.CASES`): A/A, B/B and C/C, and the mixed A/B (the
right arm with all three sensors, the left without its upper one); each with
reduced sets compensated (eq. 24) and uncompensated (the paper's reading:
the full set's filter, the detached sensor reading zero). Trial i uses seed
``seed + i`` in every case and task, so every comparison is paired by seed
(:func:`exo_sim.experiment.paired_difference`) with Welch's test beside it,
as in the single-arm experiment.

Tests, per task:

* the paper's Fig. 7 per arm: compensated against uncompensated power
  exchange at each sensor of a reduced arm (``B/B left wrist``...);
* the neighbour: the full arm of A/B, compensated against uncompensated on
  its left: what the left arm's filter does to the right arm through the
  object (``carry``) or through nothing (``mirror``, a control: it must be 0);
* symmetry: the wrist's power-exchange symmetry index of A/B against A/A, in
  magnitude (does the left arm's missing sensor make the pair asymmetric,
  and does the compensation remove that?).

Predictions: ``exo tune``'s felt damping against A per arm and case
(:func:`exo_fusion.predict.predict` at the task's centre posture, each arm's
own kinematics).
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from exo_fusion.params import FusionConfig
from exo_fusion.predict import predict

from .bimanual import ARMS, TASKS, BimanualModels, BimanualResult, run_bimanual_trial
from .experiment import case_config, paired_difference, welch_p, worker_context

#: case: (the right arm's single-arm case, the left arm's).
BIMANUAL_CASES: dict[str, tuple[str, str]] = {
    "A/A": ("A", "A"),
    "B/B_compensated": ("B_compensated", "B_compensated"),
    "B/B_uncompensated": ("B_uncompensated", "B_uncompensated"),
    "C/C_compensated": ("C_compensated", "C_compensated"),
    "C/C_uncompensated": ("C_uncompensated", "C_uncompensated"),
    "A/B_compensated": ("A", "B_compensated"),
    "A/B_uncompensated": ("A", "B_uncompensated"),
}
PAIRS = ("B/B", "C/C", "A/B")  # the cases with a reduced arm, compensated or not

Results = dict[str, dict[str, list[BimanualResult]]]  # task -> case -> trials


def case_configs(case: str, directory: Path | None = None,
                 noise_model: str | None = None) -> dict[str, FusionConfig]:
    """Both arms' configs of a bimanual case (``noise_model``: see
    :func:`~exo_sim.experiment.case_config`).

    :raises FusionError: for a refused parameter file or noise model.
    """
    right, left = BIMANUAL_CASES[case]
    return {"right": case_config(right, directory, noise_model),
            "left": case_config(left, directory, noise_model)}


_MODELS: BimanualModels | None = None


def _run(job: tuple[str, str, dict[str, FusionConfig], int, bool, int, float]
         ) -> tuple[str, str, BimanualResult]:
    global _MODELS
    task, case, configs, seed, record, segments, strength = job
    if _MODELS is None or _MODELS.operator_strength != strength:  # once per worker process
        _MODELS = BimanualModels(operator_strength=strength)
    return task, case, run_bimanual_trial(_MODELS, configs, seed, task, record, segments)


def run_bimanual_experiment(trials: int = 10, seed: int = 1, tasks: Sequence[str] = TASKS,
                            workers: int | None = None,
                            progress: Callable[[int, int], None] | None = None,
                            segments: int = 16, config_dir: Path | None = None,
                            operator_strength: float = 1.0,
                            noise_model: str | None = None,
                            cases: Sequence[str] | None = None) -> Results:
    """Every task × case × ``trials``; trial 0 of each keeps its time series.

    :param workers: processes (default: the CPUs, at most 2 per the shared machine).
    :param operator_strength: the operator's torque limits as a multiple of Table I.
    :param noise_model: every arm's ``noise_model`` (default: the files').
    :param cases: some of :data:`BIMANUAL_CASES` (default: all; the tests need both
        halves of a pair).
    :raises FusionError: for a refused parameter file or noise model.
    :raises ValueError: for an unknown task or case, or fewer than one trial.
    """
    unknown = [t for t in tasks if t not in TASKS]
    if unknown or not tasks:
        raise ValueError(f"tasks must be some of {TASKS}, not {list(tasks)}")
    cases = list(BIMANUAL_CASES if cases is None else cases)
    if not cases or any(c not in BIMANUAL_CASES for c in cases):
        raise ValueError(f"cases must be some of {list(BIMANUAL_CASES)}, not {cases}")
    if trials < 1:
        raise ValueError(f"trials must be >= 1, not {trials}")
    configs = {case: case_configs(case, config_dir, noise_model) for case in cases}
    # Seed-major order: a worker computes a seed's paths once for all its cases.
    jobs = [(task, case, configs[case], seed + i, i == 0, segments, operator_strength)
            for i in range(trials) for task in tasks for case in cases]
    results: Results = {task: {case: [] for case in cases} for task in tasks}
    workers = workers or min(2, os.cpu_count() or 1)
    done = 0
    if workers == 1:
        outputs: Any = map(_run, jobs)
        pool = None
    else:
        pool = ProcessPoolExecutor(max_workers=workers, mp_context=worker_context())
        outputs = pool.map(_run, jobs, chunksize=len(cases))
    try:
        for task, case, result in outputs:
            results[task][case].append(result)
            done += 1
            if progress:
                progress(done, len(jobs))
    finally:
        if pool is not None:
            pool.shutdown()
    for by_case in results.values():
        for rs in by_case.values():
            rs.sort(key=lambda r: r.seed)
    return results


def _power(rs: Sequence[BimanualResult], side: str, sensor: str) -> list[float]:
    return [r.arms[side].power_exchange[sensor] for r in rs]


def _compare(a: Sequence[float], b: Sequence[float]) -> dict[str, Any]:
    """Paired difference a − b and, beside it, Welch's two-sample p."""
    out = paired_difference(a, b)
    out["welch_p"] = welch_p(a, b)
    return out


def tests(by_case: dict[str, list[BimanualResult]]) -> dict[str, dict[str, Any]]:
    """One task's tests (module docstring): compensated minus uncompensated power
    exchange [W] per reduced arm and sensor, and the full neighbour's of A/B.

    :raises ValueError: when the cases' seeds differ (they cannot be paired).
    """
    out: dict[str, dict[str, Any]] = {}
    for pair in (p for p in PAIRS if f"{p}_compensated" in by_case
                 and f"{p}_uncompensated" in by_case):
        comp, unc = by_case[f"{pair}_compensated"], by_case[f"{pair}_uncompensated"]
        if [r.seed for r in comp] != [r.seed for r in unc]:
            raise ValueError(f"{pair}: the cases' seeds differ, they cannot be paired")
        for side in ARMS:
            for sensor in comp[0].arms[side].power_exchange:
                role = "neighbour " if pair == "A/B" and side == "right" else ""
                out[f"{pair} {role}{side} {sensor}"] = _compare(
                    _power(comp, side, sensor), _power(unc, side, sensor))
    return out


def symmetry_tests(by_case: dict[str, list[BimanualResult]]) -> dict[str, dict[str, Any]]:
    """|SI| of the wrist's power exchange [%], A/B (compensated, uncompensated) against
    A/A, paired by seed (an SI that is not defined, both powers 0, counts as 0:
    symmetric).

    :raises ValueError: when the cases' seeds differ (they cannot be paired).
    """
    def wrist(case: str) -> list[float]:
        return [abs(r.symmetry()["power_wrist"] or 0.0) for r in by_case[case]]

    out = {}
    for case in ("A/B_compensated", "A/B_uncompensated"):
        if case not in by_case or "A/A" not in by_case:
            continue
        if [r.seed for r in by_case[case]] != [r.seed for r in by_case["A/A"]]:
            raise ValueError(f"{case} and A/A: the seeds differ, they cannot be paired")
        out[f"{case} vs A/A"] = _compare(wrist(case), wrist("A/A"))
    return out


def predictions(directory: Path | None = None, cases: Sequence[str] | None = None,
                noise_model: str | None = None) -> dict[str, dict[str, list[float]]]:
    """Per case and arm: the felt damping ratio against A per joint (``exo tune``'s
    prediction at the centre of the arm's own half of the task, with its own
    kinematics; ``noise_model`` as the run's)."""
    from exo_fusion.kinematics import ArmKinematics

    from .task import centre_posture

    out: dict[str, dict[str, list[float]]] = {}
    arms = {side: ArmKinematics(side=side) for side in ARMS}
    postures = {side: centre_posture(arm) for side, arm in arms.items()}
    baseline = case_config("A", directory, noise_model)
    for case in cases or BIMANUAL_CASES:
        configs = case_configs(case, directory, noise_model)
        out[case] = {side: predict(configs[side], baseline=baseline, arm=arms[side],
                                   posture=postures[side])["damping_ratio"]
                     for side in ARMS}
    return out


def summary(results: Results, directory: Path | None = None,
            noise_model: str | None = None) -> dict[str, Any]:
    """The JSON of ``exo experiment --bimanual`` (``noise_model``: the run's, for the
    predictions)."""
    out: dict[str, Any] = {"trials": min(len(rs) for by_case in results.values()
                                         for rs in by_case.values()),
                           "tasks": {},
                           "predicted_damping_ratio": predictions(
                               directory, list(next(iter(results.values()))), noise_model)}
    for task, by_case in results.items():
        cases = {}
        for case, rs in by_case.items():
            cases[case] = {
                "arms": {side: {"power_exchange": {s: _power(rs, side, s)
                                                   for s in rs[0].arms[side].power_exchange},
                                "actuation_stress": [r.arms[side].actuation_stress for r in rs],
                                "path_error_m": [r.arms[side].path_error for r in rs],
                                "operator_saturation": [r.arms[side].saturation for r in rs]}
                         for side in ARMS},
                "symmetry": {k: [r.symmetry()[k] for r in rs] for k in rs[0].symmetry()},
                "object_force_n": [r.object_force for r in rs]}
        out["tasks"][task] = {"cases": cases, "tests": tests(by_case),
                              "symmetry_tests": symmetry_tests(by_case)}
    return out


def write_outputs(results: Results, out: Path, directory: Path | None = None,
                  noise_model: str | None = None, **settings: Any) -> dict[str, Any]:
    """``results.json``, the figures (PNG) and ``report.md`` in ``out``."""
    from .bimanual_report import write_report

    out.mkdir(parents=True, exist_ok=True)
    data = summary(results, directory, noise_model)
    data["settings"] = settings
    (out / "results.json").write_text(json.dumps(data, indent=1))
    write_report(results, data, out)
    return data


def mean(values: Sequence[float | None]) -> float | None:
    """The mean of the defined values (None if none is)."""
    v = [x for x in values if x is not None]
    return float(np.mean(v)) if v else None
