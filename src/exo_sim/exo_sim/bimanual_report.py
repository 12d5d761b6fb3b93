"""The bimanual experiment's report: Markdown tables and figures (matplotlib, Agg)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from exo_core.names import SENSORS

from .bimanual import ARMS, BASES, OBJECT_MASS, OBJECT_STIFFNESS, OBJECT_WIDTH, SHOULDER_SPAN
from .bimanual_experiment import Results, mean
from .experiment import CONFIDENCE
from .report import _fmt, _fmt_p, _plt, _save

TASK_TITLES = {"carry": "Carrying an object with both hands",
               "mirror": "Mirrored symmetric reach"}


def figure_power(results: Results, out: Path) -> str:
    """Power exchange per case, arm and sensor (mean ± s.d.), one row per task."""
    plt = _plt()
    tasks = list(results)
    fig, axes = plt.subplots(len(tasks), len(SENSORS), figsize=(14, 3.6 * len(tasks)),
                             squeeze=False)
    cases = list(next(iter(results.values())))
    x = np.arange(len(cases))
    for row, task in zip(axes, tasks):
        for ax, sensor in zip(row, SENSORS):
            for i, side in enumerate(ARMS):
                means, sds = [], []
                for case in cases:
                    rs = results[task][case]
                    if sensor in rs[0].arms[side].power_exchange:
                        v = np.array([r.arms[side].power_exchange[sensor] for r in rs]) * 1e3
                        means.append(v.mean())
                        sds.append(v.std(ddof=1) if v.size > 1 else 0.0)
                    else:  # detached on this arm
                        means.append(np.nan)
                        sds.append(0.0)
                ax.bar(x + (i - 0.5) * 0.4, means, 0.4, yerr=sds, label=side, capsize=2)
            ax.set_title(f"{task}: {sensor} sensor")
            ax.set_xticks(x, [c.replace("_compensated", " Cp.").replace("_uncompensated",
                                                                        " UnCp.")
                              for c in cases], fontsize=7, rotation=30)
            ax.set_ylabel("mean power exchange [mW]")
            ax.axhline(0.0, color="k", lw=0.5)
        row[0].legend(fontsize=8)
    return _save(fig, out, "bimanual_power_exchange.png")


def figure_symmetry(results: Results, out: Path) -> str:
    """Symmetry index of the wrist's power exchange and of the mean actuation stress per
    case (mean over trials), one group per task."""
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(12, 3.6))
    cases = list(next(iter(results.values())))
    x = np.arange(len(cases))
    for ax, metric, label in zip(axes, ("power_wrist", "actuation_stress"),
                                 ("wrist power exchange", "mean actuation stress")):
        for i, task in enumerate(results):
            values = [mean([r.symmetry()[metric] for r in results[task][case]])
                      for case in cases]
            ax.bar(x + (i - (len(results) - 1) / 2) * 0.4,
                   [np.nan if v is None else v for v in values], 0.4, label=task)
        ax.set_xticks(x, [c.replace("_compensated", " Cp.").replace("_uncompensated", " UnCp.")
                          for c in cases], fontsize=7, rotation=30)
        ax.set_ylabel(f"symmetry index, {label} [%]")
        ax.axhline(0.0, color="k", lw=0.5)
        ax.legend(fontsize=8)
    return _save(fig, out, "bimanual_symmetry.png")


def figure_hands(results: Results, out: Path) -> str | None:
    """Both hands' pointer tips in the frontal plane (world x-z), trial 0 of A/A per task."""
    plt = _plt()
    traced = [t for t in results if "A/A" in results[t]
              and results[t]["A/A"][0].arms["right"].trace]
    if not traced:
        return None
    fig, axes = plt.subplots(1, len(traced), figsize=(6 * len(traced), 3.8), squeeze=False)
    for ax, task in zip(axes[0], traced):
        for side in ARMS:
            tr = results[task]["A/A"][0].arms[side].trace
            world = tr["pointer_human"] + BASES[side]
            ax.plot(world[:, 0], world[:, 2], lw=0.8, label=f"{side} hand")
        ax.set_title(f"{task}, A/A, trial 0")
        ax.set_xlabel("x (to the operator's right) [m]")
        ax.set_ylabel("z [m]")
        ax.set_aspect("equal")
        ax.legend(fontsize=8)
    return _save(fig, out, "bimanual_hands.png")


def _mw(values: list[float]) -> str:
    v = np.asarray(values) * 1e3
    return f"{v.mean():.2f} ± {v.std(ddof=1) if v.size > 1 else 0.0:.2f}"


def _test_row(key: str, d: dict[str, Any], scale: float = 1e3) -> str:
    ci = "n/a" if d["ci95"] is None else \
        f"{d['ci95'][0] * scale:+.2f} to {d['ci95'][1] * scale:+.2f}"
    diff = "n/a" if d["mean_difference"] is None else f"{d['mean_difference'] * scale:+.2f}"
    return (f"| {key} | {diff} | {ci} | {_fmt(d['d_z'])} | {_fmt_p(d['p'])} | "
            f"{_fmt_p(d['welch_p'])} |")


def findings(data: dict[str, Any]) -> list[str]:
    """Sentences computed from the tests (no hand-written numbers)."""
    lines = []
    for task, block in data["tasks"].items():
        fig7 = {k: d for k, d in block["tests"].items() if "neighbour" not in k}
        lower = [k for k, d in fig7.items() if d["p"] is not None and d["p"] < 0.01
                 and d["mean_difference"] < 0]
        lines.append(f"- **{task}**: compensation lowers the power exchange at "
                     f"{len(lower)} of the {len(fig7)} sensors of reduced arms "
                     f"(paired p < 0.01): {', '.join(lower) or 'none'}.")
        for key, d in block["tests"].items():
            if "neighbour" in key and "wrist" in key:
                diff = d["mean_difference"]
                lines.append(f"- **{task}**: the full right arm of A/B at its wrist, left arm "
                             "compensated minus uncompensated: "
                             f"{_fmt(None if diff is None else diff * 1e3, '+.3f')} mW "
                             f"(paired p {_fmt_p(d['p'])}).")
        for key, d in block["symmetry_tests"].items():
            lines.append(f"- **{task}**: |SI| of the wrist's power, {key}: "
                         f"{_fmt(d['mean_difference'], '+.1f')} points "
                         f"(paired p {_fmt_p(d['p'])}).")
    return lines


def write_report(results: Results, data: dict[str, Any], out: Path) -> None:
    """``report.md`` and its figures in ``out``."""
    figures = [figure_hands(results, out), figure_power(results, out),
               figure_symmetry(results, out)]
    n = data["trials"]
    settings = ", ".join(f"{k} {v}" for k, v in data.get("settings", {}).items())
    lines = ["# Bimanual experiment: sensor reduction per arm", "",
             f"{n} trials per case and task; the same seeds in every case (the right hand's "
             "intent and boxes are the single-arm trial's of that seed; the left arm's boxes "
             "have their own noise and bias). Both arms run the stack's one control cycle "
             "at 1 kHz on the simulated exoskeleton and operator (`exo_sim.bimanual`; tasks "
             "and sources in docs/simulation.md).", "",
             f"Geometry: shoulders {SHOULDER_SPAN:.2f} m apart; the object is "
             f"{OBJECT_WIDTH:.2f} m wide, {OBJECT_MASS:g} kg, a {OBJECT_STIFFNESS:g} N/m "
             "spring-damper between the pointer tips.", ""]
    if settings:
        lines += [f"Settings: {settings}.", ""]
    lines += ["## Findings", "", *findings(data), ""]
    for name in figures:
        if name:
            lines += [f"![{name}]({name})", ""]
    lines += ["## Predicted felt damping against A (`exo tune`, centre posture)", "",
              "Per joint J1-J7; the constant R of the shipped files makes the prediction "
              "the same on both arms (it is joint-space); with `noise_model: wrench` each "
              "arm's own Jacobians enter.", "",
              "| case | right | left |", "|---|---|---|"]
    for case, arms in data["predicted_damping_ratio"].items():
        cells = [" ".join(f"{v:.2f}" for v in arms[side]) for side in ARMS]
        lines.append(f"| {case} | " + " | ".join(cells) + " |")
    for task, by_case in results.items():
        block = data["tasks"][task]
        lines += ["", f"## {TASK_TITLES[task]} (`{task}`)", "",
                  "### Power exchange (eq. 27), mean ± s.d. [mW]", "",
                  "| case | " + " | ".join(f"{side} {s}" for side in ARMS for s in SENSORS)
                  + " |", "|---|" + "---|" * (len(ARMS) * len(SENSORS))]
        for case, rs in by_case.items():
            cells = [_mw([r.arms[side].power_exchange[s] for r in rs])
                     if s in rs[0].arms[side].power_exchange else "detached"
                     for side in ARMS for s in SENSORS]
            lines.append(f"| {case} | " + " | ".join(cells) + " |")
        lines += ["", "### Compensated minus uncompensated, paired by seed", "",
                  f"| test | mean difference [mW] | {int(CONFIDENCE * 100)} % CI [mW] | d_z | "
                  "paired p | Welch p |", "|---|---|---|---|---|---|"]
        lines += [_test_row(k, d) for k, d in block["tests"].items()]
        lines += ["", "### Symmetry (right against left) and the object", "",
                  "Symmetry index SI = 100 (x_R − x_L) / ((|x_R| + |x_L|) / 2) [%], mean over "
                  "trials; object force: the mean magnitude of the spring force between the "
                  "hands [N].", "",
                  "| case | SI wrist power | SI actuation stress | SI path error | "
                  "actuation stress right / left [%] | path error right / left [mm] | "
                  "object force [N] |", "|---|---|---|---|---|---|---|"]
        for case, rs in by_case.items():
            sym = {k: mean([r.symmetry()[k] for r in rs]) for k in rs[0].symmetry()}
            stress = [float(np.mean([np.mean(r.arms[s].actuation_stress) for r in rs]))
                      for s in ARMS]
            path = [float(np.mean([r.arms[s].path_error for r in rs])) * 1e3 for s in ARMS]
            force = mean([r.object_force for r in rs])
            lines.append(f"| {case} | {_fmt(sym.get('power_wrist'), '+.1f')} | "
                         f"{_fmt(sym['actuation_stress'], '+.1f')} | "
                         f"{_fmt(sym['path_error'], '+.1f')} | "
                         f"{stress[0]:.2f} / {stress[1]:.2f} | {path[0]:.1f} / {path[1]:.1f} | "
                         f"{_fmt(force, '.2f')} |")
        lines += ["", "|SI| of the wrist's power exchange, paired by seed [points]:", "",
                  f"| comparison | mean difference | {int(CONFIDENCE * 100)} % CI | d_z | "
                  "paired p | Welch p |", "|---|---|---|---|---|---|"]
        lines += [_test_row(k, d, scale=1.0) for k, d in block["symmetry_tests"].items()]
    (out / "report.md").write_text("\n".join(lines) + "\n")
