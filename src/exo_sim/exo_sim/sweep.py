"""A sensitivity study of the paper's Fig. 7 tests: predicted against measured, per cell.

The grid (``exo sweep``): the reading of uncompensated (``zero_reading``, the
paper's; ``rows_removed``), a scale of the process noise Q_Γ (the filter's speed:
1, 0.1, 0.01), and the simulated operator's strength (Table I's limits × 1, 2) and
joint stiffness and damping (× 1, 2); optionally the noise model (``constant``, the
default grid's only value, and ``wrench``, R(θ)). Each cell runs the compensated and the
uncompensated case of B and C for the same seeds (the compensated cases do not
depend on the reading, so a cell pair shares them) and reports, per Fig. 7 test,
the measured ratio of mean power exchange uncompensated / compensated with the
paired statistics, next to the prediction of :func:`exo_fusion.predict.predict`:
the ratio of the felt damping (τ + τ_f)/(a·G) uncompensated against configuration
A (which eq. 24 restores), averaged over the joints the detached sensor served
(B: J1-3, C: J1-5). Over the task's closed path the cuffs' springs return what
they take, so eq. 27's mean is the losses', and the damper's share of them scales
with that damping if the motion is the same; the operator's own impedance and
the cuffs' losses do not scale with it, so the prediction is an estimate that
overstates large effects (the measured ratio is closer to 1).
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from exo_fusion.params import FusionConfig
from exo_fusion.predict import predict

from .experiment import TTESTS, case_config, paired_difference, worker_context
from .trial import Models, TrialResult, run_trial

READINGS = ("zero_reading", "rows_removed")
#: The default grid; ``exo sweep``'s options replace any of its axes.
DEFAULT_GRID: dict[str, tuple[Any, ...]] = {
    "reading": READINGS, "q_scale": (1.0, 0.1, 0.01), "strength": (1.0, 2.0),
    "stiffness": (1.0, 2.0), "noise_model": ("constant",)}
AXES = ("reading", "q_scale", "strength", "stiffness", "noise_model")
DEFAULT_TRIALS = 3
#: Joints whose rows the detached sensor has (its Jacobian's): B detaches the upper
#: sensor (J1-3), C the lower (J1-5).
SERVED_JOINTS = {"B": slice(0, 3), "C": slice(0, 5)}


@dataclass(frozen=True)
class Cell:
    """One point of the grid."""

    reading: str
    q_scale: float
    strength: float
    stiffness: float
    noise_model: str = "constant"

    @property
    def label(self) -> str:
        return (f"{self.reading} Q×{self.q_scale:g} strength×{self.strength:g} "
                f"stiffness×{self.stiffness:g}"
                + ("" if self.noise_model == "constant" else f" R({self.noise_model})"))


def cell_config(case: str, cell: Cell, directory: Path | None = None) -> FusionConfig:
    """The experiment's case (``B_compensated``, ``B_uncompensated``...) in a cell: its
    reading of uncompensated, Q_Γ scaled and its noise model."""
    config = case_config(case, directory, cell.noise_model)
    return dataclasses.replace(
        config, uncompensated=cell.reading,
        process_noise=tuple(q * cell.q_scale for q in config.process_noise))


_POSTURES: tuple[Any, np.ndarray] | None = None


def _markers() -> tuple[Any, np.ndarray]:
    """The arm and the task's nine marker postures (built once)."""
    global _POSTURES
    if _POSTURES is None:
        from exo_fusion.kinematics import ArmKinematics

        from .task import marker_postures

        arm = ArmKinematics()
        _POSTURES = (arm, marker_postures(arm))
    return _POSTURES


def predicted_damping_ratio(config: str, cell: Cell, directory: Path | None = None) -> float:
    """The felt damping uncompensated against configuration A (eq. 24's target),
    mean over the joints the detached sensor served; with R(θ), also over the task's
    nine markers (R(θ) frozen at each) (pure)."""
    case = cell_config(f"{config}_uncompensated", cell, directory)
    if cell.noise_model == "wrench":
        arm, postures = _markers()
        ratio = np.mean([predict(case, arm=arm, posture=q)["damping_ratio"] for q in postures],
                        axis=0)
    else:
        ratio = np.asarray(predict(case)["damping_ratio"])
    return float(np.mean(ratio[SERVED_JOINTS[config]]))


#: A worker's models per operator (strength, stiffness), sharing the operator's paths
#: (the intent of a seed is the same for every operator; its inverse kinematics is a
#: good part of a trial's time).
_MODELS: dict[tuple[float, float], Models] = {}


def _run(job: tuple[str, Cell, FusionConfig, int, int]) -> tuple[str, Cell, TrialResult]:
    case, cell, config, seed, segments = job
    key = (cell.strength, cell.stiffness)
    if key not in _MODELS:
        models = Models(operator_strength=cell.strength, operator_stiffness=cell.stiffness)
        if _MODELS:
            models._paths = next(iter(_MODELS.values()))._paths
        _MODELS[key] = models
    return case, cell, run_trial(_MODELS[key], config, seed, segments=segments)


def grid_cells(grid: dict[str, Sequence[Any]]) -> list[Cell]:
    """Every cell of ``grid`` (axes: :data:`AXES`; a missing noise_model: constant).

    :raises ValueError: for an unknown reading or noise model, or a value that is not > 0.
    """
    grid = {"noise_model": ("constant",), **grid}
    for reading in grid["reading"]:
        if reading not in READINGS:
            raise ValueError(f"reading must be one of {', '.join(READINGS)}, not {reading!r}")
    for model in grid["noise_model"]:
        if model not in ("constant", "wrench"):
            raise ValueError(f"noise_model must be constant or wrench, not {model!r}")
    for axis in ("q_scale", "strength", "stiffness"):
        if not all(v > 0 for v in grid[axis]):
            raise ValueError(f"{axis} values must be > 0: {list(grid[axis])}")
    axes = [list(dict.fromkeys(grid[axis])) for axis in AXES]  # a value given twice is one
    return [Cell(r, float(q), float(s), float(k), m)
            for r, q, s, k, m in itertools.product(*axes)]


def sweep_jobs(cells: Sequence[Cell], trials: int, seed: int = 1, segments: int = 16,
               config_dir: Path | None = None) -> list[tuple[str, Cell, FusionConfig, int, int]]:
    """Every trial the cells need, once: the compensated cases of B and C per Q scale
    and operator (they do not depend on the reading: keyed by the first reading's
    cell), the uncompensated ones per cell."""
    jobs, shared_done = [], set()
    for cell in cells:
        shared = dataclasses.replace(cell, reading=READINGS[0])  # compensated: any reading
        for config in ("B", "C"):
            for i in range(trials):
                if (config, shared, i) not in shared_done:
                    shared_done.add((config, shared, i))
                    jobs.append((f"{config}_compensated", shared,
                                 cell_config(f"{config}_compensated", shared, config_dir),
                                 seed + i, segments))
                jobs.append((f"{config}_uncompensated", cell,
                             cell_config(f"{config}_uncompensated", cell, config_dir),
                             seed + i, segments))
    return jobs


def run_sweep(grid: dict[str, Sequence[Any]] | None = None, trials: int = DEFAULT_TRIALS,
              seed: int = 1, segments: int = 16, workers: int | None = None,
              progress: Callable[[int, int], None] | None = None,
              config_dir: Path | None = None) -> dict[str, Any]:
    """Run the grid; the summary (``exo sweep --json``'s object).

    :param workers: processes (default: every CPU).
    :raises ValueError: for a bad grid, ``trials`` < 2 (no paired statistics) or
        ``segments`` outside 1-16.
    :raises FusionError: for a parameter file a cell's Q makes infeasible.
    """
    grid = {axis: tuple(dict.fromkeys(values))  # a value given twice is one
            for axis, values in {**DEFAULT_GRID, **(grid or {})}.items()}
    if trials < 2:
        raise ValueError(f"trials must be >= 2 for paired statistics, not {trials}")
    if not 1 <= segments <= 16:
        raise ValueError(f"segments must be 1-16, not {segments}")
    cells = grid_cells(grid)
    jobs = sweep_jobs(cells, trials, seed, segments, config_dir)
    jobs.sort(key=lambda job: (job[3], job[1].strength, job[1].stiffness))  # seed-major
    runs: dict[tuple[str, Cell], list[TrialResult]] = {}
    workers = workers or os.cpu_count() or 1
    with ProcessPoolExecutor(max_workers=workers, mp_context=worker_context()) as pool:
        for done, (case, cell, result) in enumerate(pool.map(_run, jobs), 1):
            runs.setdefault((case, cell), []).append(result)
            if progress:
                progress(done, len(jobs))
    rows = []
    for cell in cells:
        shared = dataclasses.replace(cell, reading=READINGS[0])
        for key, (config, sensor) in TTESTS.items():
            comp = sorted(runs[(f"{config}_compensated", shared)], key=lambda r: r.seed)
            unc = sorted(runs[(f"{config}_uncompensated", cell)], key=lambda r: r.seed)
            pc = [r.power_exchange[sensor] for r in comp]
            pu = [r.power_exchange[sensor] for r in unc]
            # A ratio of power taken from the operator; none where the loop gave power.
            measured = float(np.mean(pu) / np.mean(pc)) \
                if np.mean(pc) > 0 and np.mean(pu) > 0 else None
            rows.append({**dataclasses.asdict(cell), "test": key,
                         "predicted_damping_ratio": predicted_damping_ratio(config, cell,
                                                                            config_dir),
                         "measured_power_ratio": measured,
                         "compensated_mw": float(np.mean(pc)) * 1e3,
                         "uncompensated_mw": float(np.mean(pu)) * 1e3,
                         "paired": paired_difference(pc, pu),
                         "saturation": {"compensated": float(np.mean([r.saturation
                                                                      for r in comp])),
                                        "uncompensated": float(np.mean([r.saturation
                                                                        for r in unc]))}})
    return {"trials": trials, "segments": segments, "seed": seed,
            "grid": {k: list(v) for k, v in grid.items()}, "rows": rows}


def _fmt(v: float | None, spec: str) -> str:
    return "n/a" if v is None else format(v, spec)


def table(data: dict[str, Any]) -> list[str]:
    """The predicted-against-measured table (Markdown)."""
    lines = ["| noise model | reading | Q scale | strength | stiffness | test | "
             "predicted damping ratio | measured power ratio | compensated [mW] | "
             "uncompensated [mW] | paired p | operator saturated (comp./uncomp.) [%] |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in data["rows"]:
        sat = r["saturation"]
        lines.append(
            f"| {r.get('noise_model', 'constant')} | {r['reading']} | {r['q_scale']:g} | {r['strength']:g} | {r['stiffness']:g} | "
            f"{r['test']} | {r['predicted_damping_ratio']:.2f} | "
            f"{_fmt(r['measured_power_ratio'], '.2f')} | {r['compensated_mw']:.2f} | "
            f"{r['uncompensated_mw']:.2f} | {_fmt(r['paired']['p'], '.2g')} | "
            f"{sat['compensated'] * 100:.1f} / {sat['uncompensated'] * 100:.1f} |")
    return lines


def summary_table(data: dict[str, Any]) -> list[str]:
    """One row per noise model, reading and Q scale, one column per Fig. 7 test: the predicted ratio
    and the range of the measured ones over the operators (Markdown)."""
    tests = list(TTESTS)
    lines = ["| noise model | reading | Q scale | "
             + " | ".join(f"{t}: predicted / measured" for t in tests)
             + " |", "|---|---|---|" + "---|" * len(tests)]
    for model, reading, q in itertools.product(data["grid"].get("noise_model", ["constant"]),
                                               data["grid"]["reading"],
                                               data["grid"]["q_scale"]):
        cells = []
        for test in tests:
            rows = [r for r in data["rows"] if r["reading"] == reading
                    and r.get("noise_model", "constant") == model
                    and r["q_scale"] == q and r["test"] == test]
            measured = [r["measured_power_ratio"] for r in rows
                        if r["measured_power_ratio"] is not None]
            low, high = (f"{min(measured):.2f}", f"{max(measured):.2f}") if measured \
                else ("n/a", "n/a")
            span = low if low == high else f"{low} to {high}"
            cells.append(f"{rows[0]['predicted_damping_ratio']:.2f} / {span}")
        lines.append(f"| {model} | {reading} | {q:g} | " + " | ".join(cells) + " |")
    return lines


def figure(data: dict[str, Any], out: Path) -> str:
    """Small multiples: per reading and Fig. 7 test, predicted and measured ratio
    against the Q scale, one line per operator (PNG)."""
    import matplotlib

    matplotlib.use("Agg")  # files only
    import matplotlib.pyplot as plt

    readings = [(m, r) for m in data["grid"].get("noise_model", ["constant"])
                for r in data["grid"]["reading"]]
    tests = list(TTESTS)
    fig, axes = plt.subplots(len(readings), len(tests), figsize=(3.2 * len(tests),
                                                                 2.8 * len(readings)),
                             squeeze=False, sharex=True)
    operators = sorted({(r["strength"], r["stiffness"]) for r in data["rows"]})
    for i, (model, reading) in enumerate(readings):
        for j, test in enumerate(tests):
            ax = axes[i][j]
            rows = [r for r in data["rows"] if r["reading"] == reading and r["test"] == test
                    and r.get("noise_model", "constant") == model]
            qs = sorted({r["q_scale"] for r in rows})
            predicted = [next(r for r in rows if r["q_scale"] == q)["predicted_damping_ratio"]
                         for q in qs]
            ax.plot(qs, predicted, "k--", lw=1.2, label="predicted (damping)")
            for strength, stiffness in operators:
                measured = [next((r["measured_power_ratio"] for r in rows
                                  if r["q_scale"] == q and r["strength"] == strength
                                  and r["stiffness"] == stiffness), None) for q in qs]
                ax.plot(qs, [np.nan if m is None else m for m in measured], "o-", ms=3,
                        lw=0.8, label=f"strength×{strength:g} stiffness×{stiffness:g}")
            ax.axhline(1.0, color="0.6", lw=0.6)
            ax.set_xscale("log")
            ax.set_title(f"{test}, {reading}" + ("" if model == "constant" else ", R(θ)"),
                         fontsize=9)
            if j == 0:
                ax.set_ylabel("uncompensated / compensated")
            if i == len(readings) - 1:
                ax.set_xlabel("Q scale")
    axes[0][-1].legend(fontsize=6, loc="best")
    fig.tight_layout()
    fig.savefig(out / "sweep.png", dpi=110)
    plt.close(fig)
    return "sweep.png"


def write_outputs(data: dict[str, Any], out: Path) -> None:
    """``sweep.json``, ``sweep.png`` and ``sweep.md`` in ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "sweep.json").write_text(json.dumps(data, indent=1))
    name = figure(data, out)
    lines = ["# Sensitivity sweep of the Fig. 7 tests", "",
             f"{data['trials']} trials per case and cell (seeds {data['seed']}-"
             f"{data['seed'] + data['trials'] - 1}, the same in every cell), "
             f"{data['segments']} segments each. Predicted: the felt damping "
             "(τ + τ_f)/(a·G) uncompensated against configuration A, mean over the joints "
             "the detached sensor served (an estimate: the operator's own impedance and "
             "the cuffs' losses do not scale with it). Measured: mean power exchange "
             "(eq. 27) uncompensated over compensated at the test's sensor (n/a where a "
             "mean is not positive: the loop gave power to the operator); paired p per "
             "seed.", ""]
    lines += summary_table(data) + ["", "Every cell:", ""] + table(data) + [
        "", f"![sweep]({name})", ""]
    (out / "sweep.md").write_text("\n".join(lines))
