"""The experiment's report: Markdown tables, the paper's figures as PNG (matplotlib, Agg)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from exo_core.names import SENSORS
from exo_fusion.compensation import contributions
from exo_fusion.metrics import TORQUE_LIMITS

from .experiment import CONFIDENCE, TTESTS
from .task import markers
from .trial import TrialResult

JOINTS = [lim.joint for lim in TORQUE_LIMITS]
SENSOR_COLOURS = {"upper": "C0", "lower": "C1", "wrist": "C2"}


def _plt():
    import matplotlib

    matplotlib.use("Agg")  # files only: no display on a robot's PC or in CI
    import matplotlib.pyplot as plt

    return plt


CONFIG_DIR: Path | None = None  # the config files of the run being reported (None: shipped)
NOISE_MODEL = "constant"  # the noise model of the run being reported (write_report sets it)


def _save(fig, out: Path, name: str) -> str:
    """Write a figure as ``out/name`` (PNG) and release it; returns the name."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(out / name, dpi=110)
    plt.close(fig)
    return name


def _contributions(case: str) -> dict[str, list[float | None]]:
    """Fig. 3's shares of a case under the run's noise model (R(θ): at the task's centre)."""
    from .experiment import case_config

    config = case_config(case, CONFIG_DIR, NOISE_MODEL)
    if NOISE_MODEL == "wrench":
        from exo_fusion.kinematics import ArmKinematics
        from exo_fusion.predict import posture_model

        from .task import centre_posture

        arm = ArmKinematics()
        model = posture_model(config, arm, centre_posture(arm))
    else:
        model = config.build()[0]
    return contributions(model.measurement_noise, model.sensors)


def figure_contributions(out: Path) -> str:
    """Fig. 3: each sensor's share of each joint's estimate, A and the compensated B, C."""
    plt = _plt()
    cases = ("A", "B_compensated", "C_compensated")
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.2), sharey=True)
    for ax, case in zip(axes, cases):
        share = _contributions(case)
        bottom = np.zeros(7)
        for s in SENSORS:
            v = np.array([x or 0.0 for x in share[s]])
            ax.bar(np.arange(1, 8), v, bottom=bottom, label=s, color=SENSOR_COLOURS[s])
            bottom += v
        ax.set_title(case.replace("_", " ")
                     + (", R(θ) at the task's centre" if NOISE_MODEL == "wrench" else ""))
        ax.set_xlabel("joint")
    axes[0].set_ylabel("contribution")
    axes[-1].legend(loc="lower right")
    return _save(fig, out, "fig3_contributions.png")


def joint1_error(result: TrialResult, case: str) -> float:
    """RMS [N·m] of Γ̂_1 against the contribution-weighted sum of the sensors' Γ_s,1 (Fig. 5)."""
    share = _contributions(case)
    weights = np.array([share[s][0] for s in result.sensors])
    weighted = result.trace["gamma_sensors"][:, :, 0] @ weights
    return float(np.sqrt(np.mean((result.trace["gamma_hat"][:, 0] - weighted) ** 2)))


def figure_joint1(results: dict[str, list[TrialResult]], out: Path) -> str:
    """Fig. 5: joint-1 torques of each sensor, the fused Γ̂_1 and the weighted sum."""
    plt = _plt()
    cases = list(results)
    fig, axes = plt.subplots(len(cases), 1, figsize=(10, 2.2 * len(cases)), sharex=True)
    for ax, case in zip(axes, cases):
        r = results[case][0]
        t = r.trace["t"]
        share = _contributions(case)
        weights = np.array([share[s][0] for s in r.sensors])
        for i, s in enumerate(r.sensors):  # one colour per sensor in every panel
            ax.plot(t, r.trace["gamma_sensors"][:, i, 0], lw=0.6, label=f"Γ_{s},1",
                    color=SENSOR_COLOURS[s])
        ax.plot(t, r.trace["gamma_sensors"][:, :, 0] @ weights, "k--", lw=0.8,
                label="weighted sum")
        ax.plot(t, r.trace["gamma_hat"][:, 0], "k", lw=1.0, label="Γ̂_1")
        ax.set_title(f"{case.replace('_', ' ')}: error RMS {joint1_error(r, case):.4f} N·m",
                     fontsize=9)
        ax.set_ylabel("N·m")
        ax.legend(fontsize=7, ncol=5, loc="upper right")
    axes[-1].set_xlabel("time [s]")
    return _save(fig, out, "fig5_joint1_torques.png")


def figure_paths(results: dict[str, list[TrialResult]], out: Path) -> str:
    """Fig. 6: pointer paths in the target plane over the markers."""
    plt = _plt()
    cases = list(results)
    fig, axes = plt.subplots(1, len(cases), figsize=(3.0 * len(cases), 3.2), sharey=True)
    m = markers()
    for ax, case in zip(axes, cases):
        p = results[case][0].trace["pointer_exo"]
        ax.plot(p[:, 0], p[:, 2], lw=0.8)
        ax.plot(m[:, 0], m[:, 2], "ro", ms=4)
        ax.set_title(case.replace("_", " "), fontsize=9)
        ax.set_xlabel("x [m]")
        ax.set_aspect("equal")
    axes[0].set_ylabel("z [m]")
    return _save(fig, out, "fig6_paths.png")


def figure_power(results: dict[str, list[TrialResult]], out: Path) -> str:
    """Fig. 7: power exchange per sensor, box plots, A / compensated / uncompensated
    (the paper's reading) / rows removed."""
    plt = _plt()
    fig, axes = plt.subplots(1, 3, figsize=(14, 3.8), width_ratios=(1, 2, 2))
    tags = {"compensated": "Cp.", "uncompensated": "UnCp.", "rows_removed": "RR"}
    for ax, title in zip(axes, "ABC"):
        data, labels = [], []
        cases = [c for c in results if c == title or c.startswith(f"{title}_")]
        for case in cases:
            tag = tags.get(case.partition("_")[2], "")
            for s in results[case][0].power_exchange:
                data.append([r.power_exchange[s] * 1e3 for r in results[case]])
                labels.append(f"{s} {tag}".strip())
        ax.boxplot(data, tick_labels=labels)
        ax.set_title(f"configuration {title}")
        ax.set_ylabel("mean power exchange [mW]")
        ax.tick_params(axis="x", labelsize=7)
    return _save(fig, out, "fig7_power_exchange.png")


def figure_stress(results: dict[str, list[TrialResult]], out: Path) -> str:
    """Fig. 8: actuation stress per joint, mean over trials, every case."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(10, 3.5))
    cases = list(results)
    width = 0.8 / len(cases)
    for i, case in enumerate(cases):
        mean = np.mean([r.actuation_stress for r in results[case]], axis=0)
        ax.bar(np.arange(1, 8) + (i - len(cases) / 2 + 0.5) * width, mean, width,
               label=case.replace("_", " "))
    ax.set_xlabel("joint")
    ax.set_ylabel("actuation stress [%]")
    ax.legend(fontsize=8)
    return _save(fig, out, "fig8_actuation_stress.png")


def _fmt_p(p: float | None) -> str:
    return "n/a" if p is None else f"{p:.2g}"


def _fmt_mw(v: float | None) -> str:
    return "n/a" if v is None else f"{v * 1e3:+.2f}"


def _fmt(v: float | None, spec: str = ".2f") -> str:
    return "n/a" if v is None else format(v, spec)


def paired_table(data: dict[str, Any], against: str) -> list[str]:
    """The paired comparison per test (compensated minus ``against``, per seed) with
    Welch's p beside it, as Markdown."""
    block = data if against == "uncompensated" else data[against]
    lines = [f"| test | mean difference [mW] | {int(CONFIDENCE * 100)} % CI [mW] | d_z | "
             "paired p | Welch p |", "|---|---|---|---|---|---|"]
    for key, d in block["paired"].items():
        ci = "n/a" if d["ci95"] is None else \
            f"{d['ci95'][0] * 1e3:+.2f} to {d['ci95'][1] * 1e3:+.2f}"
        lines.append(f"| {key} | {_fmt_mw(d['mean_difference'])} | {ci} | {_fmt(d['d_z'])} | "
                     f"{_fmt_p(d['p'])} | {_fmt_p(block['ttests'][key])} |")
    return lines


#: How the report names the two readings of uncompensated.
READING_NAMES = {"uncompensated": "the paper's (zero reading)", "rows_removed": "rows removed"}


def _served(config: str) -> tuple[slice, str]:
    from .sweep import SERVED_JOINTS

    joints = SERVED_JOINTS[config]
    return joints, f"J{joints.start + 1}-{joints.stop}"


def _physics(config: str, sensor: str, against: str, higher: bool,
             paired_p: float | None) -> str:
    """One sentence of physics for a test where the simulation disagrees with the paper,
    from the predictions (felt damping) and the fusion's weights (Fig. 3)."""
    from .sweep import Cell, predicted_damping_ratio

    joints, label = _served(config)
    reading = "zero_reading" if against == "uncompensated" else "rows_removed"
    ratio = predicted_damping_ratio(config, Cell(reading, 1.0, 1.0, 1.0, NOISE_MODEL),
                                    CONFIG_DIR)
    share_c = np.mean([v or 0.0 for v in _contributions(f"{config}_compensated")[sensor]
                       [joints]])
    share_u = np.mean([v or 0.0 for v in _contributions(f"{config}_{against}")[sensor]
                       [joints]])
    if not higher:
        resolved = paired_p is not None and paired_p < 0.01
        size = "a small difference" if ratio < 1.1 else "a large one, yet"
        return (f"The uncompensated feel is predicted {ratio:.2f}× as damped on {label}, "
                f"{size}: " + (
                    "the pairing by seed resolves it, Welch's unpaired test (the paper's) "
                    "does not." if resolved else "the trials' spread hides it."))
    weights = (f"the {sensor} sensor's share of {label} is {share_c:.2f} compensated against "
               f"{share_u:.2f}, and the operator's push through that cuff follows (Γ̂ is a "
               "weighted mean of the cuffs' partial torques, not their sum)")
    if ratio < 1.1:
        return (f"{READING_NAMES[against].capitalize()} feels almost like A (predicted felt "
                f"damping ×{ratio:.2f} on {label}), so eq. 24 has little to restore; what "
                f"differs is how Γ̂ weighs the cuffs that remain: {weights}.")
    return (f"The prediction (felt damping ×{ratio:.2f} uncompensated on {label}) says the "
            f"reverse, so the filter's feel is not what decides here; {weights}.")


def _stress_check(results: dict[str, list[TrialResult]], config: str,
                  against: str) -> tuple[list[int], float, float, float]:
    """Joints (1-7) where compensated is not closer to A's actuation stress than
    ``against``, the two mean distances [%] and, over those joints other than J2, the
    largest difference of the two distances [%]."""
    stress_a = np.mean([r.actuation_stress for r in results["A"]], axis=0)
    dc = np.abs(np.mean([r.actuation_stress for r in results[f"{config}_compensated"]],
                        axis=0) - stress_a)
    du = np.abs(np.mean([r.actuation_stress for r in results[f"{config}_{against}"]],
                        axis=0) - stress_a)
    not_closer = [j + 1 for j in range(7) if not dc[j] < du[j]]
    gap = max((float(dc[j - 1] - du[j - 1]) for j in not_closer if j != 2), default=0.0)
    return not_closer, float(dc.mean()), float(du.mean()), gap


def opening_table(results: dict[str, list[TrialResult]], data: dict[str, Any]) -> list[str]:
    """The report's first table: the paper's claim, our result, agree or not and, for a
    disagreement, a sentence of physics (computed from the run and the predictions)."""
    lines = ["| the paper's claim | uncompensated read as | our result | verdict | why, "
             "where we disagree |", "|---|---|---|---|---|"]
    for against in ("uncompensated", "rows_removed"):
        block = data if against == "uncompensated" else data[against]
        for key, (config, sensor) in TTESTS.items():
            comp = np.mean([r.power_exchange[sensor] for r in results[f"{config}_compensated"]])
            unc = np.mean([r.power_exchange[sensor] for r in results[f"{config}_{against}"]])
            d, welch = block["paired"][key], block["ttests"][key]
            ci = "n/a" if d["ci95"] is None else \
                f"[{d['ci95'][0] * 1e3:+.2f}, {d['ci95'][1] * 1e3:+.2f}]"
            ours = (f"{comp * 1e3:.2f} vs {unc * 1e3:.2f} mW; Δ {_fmt_mw(d['mean_difference'])}"
                    f" {ci} mW; paired p {_fmt_p(d['p'])}, Welch p {_fmt_p(welch)}")
            significant = all(p is not None and p < 0.01 for p in (d["p"], welch))
            if comp < unc and significant:
                verdict, why = "agrees", ""
            elif comp < unc:
                verdict = "lower, not significant at p < 0.01"
                why = _physics(config, sensor, against, False, d["p"])
            else:
                verdict = "disagrees: compensated higher"
                why = _physics(config, sensor, against, True, d["p"])
            lines.append(f"| Fig. 7, {key}: compensated lower, p < 0.01 | "
                         f"{READING_NAMES[against]} | {ours} | {verdict} | {why} |")
        for config in ("B", "C"):
            not_closer, dc, du, gap = _stress_check(results, config, against)
            agrees = set(not_closer) <= {2}
            shown = ", ".join(f"J{j}" for j in not_closer) or "none"
            others = ", ".join(f"J{j}" for j in not_closer if j != 2)
            why = "" if agrees else (
                "Eq. 24 restores the gains from the operator's torque to Γ̂, not the split of "
                "that torque between the cuffs left (Γ̂ is their weighted mean); on "
                f"{others} that split moves eq. 28's mean by up to {gap:.2f} % of Table I.")
            lines.append(f"| Fig. 8, {config}: compensated closer to A on all joints but J2 | "
                         f"{READING_NAMES[against]} | not closer on: {shown} (mean distance "
                         f"{dc:.2f} % against {du:.2f} %) | "
                         f"{'agrees' if agrees else 'disagrees'} | {why} |")
    return lines


def findings(results: dict[str, list[TrialResult]], data: dict[str, Any]) -> list[str]:
    """Case-by-case comparison with the paper's findings (computed, not written by hand)."""
    lines = []
    for key, p in data["ttests"].items():
        config, sensor = key.split("/")
        comp = np.mean([r.power_exchange[sensor] for r in results[f"{config}_compensated"]])
        unc = np.mean([r.power_exchange[sensor] for r in results[f"{config}_uncompensated"]])
        p_paired = data["paired"][key]["p"]
        lower = comp < unc
        significant = p is not None and p < 0.01
        verdict = "agrees with the paper" if lower and significant else (
            "lower as in the paper, but not significant at p < 0.01" if lower else
            "disagrees with the paper")
        lines.append(f"- {key}: compensated {comp * 1e3:.2f} mW, uncompensated {unc * 1e3:.2f} mW"
                     f" (Welch p = {_fmt_p(p)}, paired p = {_fmt_p(p_paired)}): {verdict} "
                     "(compensated lower, p < 0.01).")
    stress_a = np.mean([r.actuation_stress for r in results["A"]], axis=0)
    for config in ("B", "C"):
        dc = np.abs(np.mean([r.actuation_stress for r in results[f"{config}_compensated"]], axis=0)
                    - stress_a)
        du = np.abs(np.mean([r.actuation_stress for r in results[f"{config}_uncompensated"]],
                            axis=0) - stress_a)
        closer = int(np.sum(dc < du))
        lines.append(f"- {config} actuation stress: compensated closer to A on {closer} of 7 joints "
                     f"(mean distance {dc.mean():.2f} % against {du.mean():.2f} % uncompensated); "
                     f"the paper: closer on all joints but J2.")
    return lines


def noise_model_table(data: dict[str, Any]) -> list[str]:
    """Constant R against R(θ) (``exo experiment --noise-model both``): per case and
    sensor the mean power exchange under both with the paired difference, mean
    actuation stress, path error, and the predicted felt-damping ratio."""
    comparison = data["noise_model_comparison"]
    lines = ["| case | sensor | constant [mW] | R(θ) [mW] | R(θ) − constant [mW] (95 % CI) | "
             "paired p | predicted damping ratio (J1-3) |", "|---|---|---|---|---|---|---|"]
    for case, entry in comparison.items():
        predicted = float(np.mean(entry["predicted"]["damping_ratio"][:3]))
        for sensor, power in entry["power_exchange"].items():
            d = power["paired"]
            ci = d["ci95"]
            interval = f" ({_fmt_mw(ci[0])}, {_fmt_mw(ci[1])})" if ci else ""
            lines.append(f"| {case} | {sensor} | {_fmt_mw(power['constant'])} | "
                         f"{_fmt_mw(power['wrench'])} | {_fmt_mw(d['mean_difference'])}"
                         f"{interval} | {_fmt_p(d['p'])} | {predicted:.3f} |")
    lines += ["", "| case | actuation stress, mean of J1-7, constant / R(θ) [%] | "
              "path error constant / R(θ) [mm] | filter τ_f J1-3, constant / R(θ) [ms] |",
              "|---|---|---|---|"]
    for case, entry in comparison.items():
        stress = entry["actuation_stress"]
        tau = entry["predicted"]
        lines.append(
            f"| {case} | {np.mean(stress['constant']):.2f} / {np.mean(stress['wrench']):.2f} | "
            f"{entry['path_error_m']['constant'] * 1e3:.1f} / "
            f"{entry['path_error_m']['wrench'] * 1e3:.1f} | "
            f"{np.mean(tau['filter_time_constant_constant'][:3]) * 1e3:.2f} / "
            f"{np.mean(tau['filter_time_constant_wrench'][:3]) * 1e3:.2f} |")
    return lines


def write_report(results: dict[str, list[TrialResult]], data: dict[str, Any], out: Path,
                 config_dir: Path | None = None) -> None:
    global CONFIG_DIR, NOISE_MODEL
    CONFIG_DIR = config_dir
    # A run of every case with R(θ) (--noise-model wrench) is explained with R(θ)'s
    # weights and predictions; "both" and the files' constant R with the constant's.
    NOISE_MODEL = "wrench" if data.get("settings", {}).get("noise_model") == "wrench" \
        else "constant"
    figures = [figure_contributions(out), figure_joint1(results, out), figure_paths(results, out),
               figure_power(results, out), figure_stress(results, out)]
    n = data["trials"]
    lines = ["# Simulated experiment (paper §IV)", "",
             f"{n} trials per case; the same seeds (operator intent, sensor noise) in every case. "
             "Simulation: `exo_sim` (pinocchio exoskeleton with non-back-drivable drives, de Leva "
             "operator arm with impedance control, soft-tissue cuffs, Mini40 noise), controller: "
             "the stack's fusion, admittance and PD step logic at 1 kHz.", "",
             f"Settings: {', '.join(f'{k} {v}' for k, v in data.get('settings', {}).items())}.",
             "", "## Where the paper is reproduced", ""]
    lines += opening_table(results, data)
    lines += ["",
             "## Power exchange (eq. 27), mean ± s.d. over trials [mW]", "",
             "| case | " + " | ".join(SENSORS) + " |", "|---|" + "---|" * len(SENSORS)]
    for case, rs in results.items():
        cells = []
        for s in SENSORS:
            if s in rs[0].power_exchange:
                v = np.array([r.power_exchange[s] for r in rs]) * 1e3
                cells.append(f"{v.mean():.2f} ± {v.std(ddof=1) if v.size > 1 else 0.0:.2f}")
            else:
                cells.append("detached")
        lines.append(f"| {case} | " + " | ".join(cells) + " |")
    lines += ["", "## Compensated against uncompensated (the paper's reading: the full set's "
              "filter, the detached sensor reading zero)", "",
              "Paired by seed: compensated minus uncompensated power exchange; d_z is the mean "
              "difference over its s.d.; Welch's two-sample test is the paper's.", ""]
    lines += paired_table(data, "uncompensated")
    lines += ["", "## Compensated against rows removed (the full set's R without the detached "
              "sensor's rows)", ""]
    lines += paired_table(data, "rows_removed")
    lines += ["", "## Actuation stress (eq. 28), mean over trials [%]", "",
              "| case | " + " | ".join(f"J{j}" for j in range(1, 8)) + " |", "|---|" + "---|" * 7]
    for case, rs in results.items():
        mean = np.mean([r.actuation_stress for r in rs], axis=0)
        lines.append(f"| {case} | " + " | ".join(f"{v:.2f}" for v in mean) + " |")
    lines += ["", "## Task performance", "",
              "| case | pointer path error [mm] | operator at a Table I limit [% of time] | "
              "joint-1 error RMS, trial 1 [N·m] |", "|---|---|---|---|"]
    for case, rs in results.items():
        lines.append(f"| {case} | {np.mean([r.path_error for r in rs]) * 1e3:.1f} | "
                     f"{np.mean([r.saturation for r in rs]) * 100:.1f} | "
                     f"{joint1_error(rs[0], case):.4f} |")
    if "noise_model_comparison" in data:
        lines += ["", "## Constant R against the state-dependent R(θ) (noise_model wrench)", "",
                  "The same seeds under both noise models (the tables above are the constant "
                  "R's). Predicted: the felt damping (τ + τ_f)/(a·G) with R(θ) frozen at each "
                  "of the task's nine markers, over the constant R's, mean of J1-3 "
                  "(docs/method.md).", ""]
        lines += noise_model_table(data)
    lines += ["", "## Against the paper", ""] + findings(results, data) + [
        "", "Why the simulation differs where it does, with sensitivity runs "
        "(`--operator-strength`, `--config-dir`): docs/experiment.md."]
    lines += ["", "## Figures", ""] + [f"![{f}]({f})" for f in figures]
    (out / "report.md").write_text("\n".join(lines) + "\n")
