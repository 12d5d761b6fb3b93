"""Benchmark of one fusion step against filterpy, side by side in one run.

A fusion step is what the 1 kHz loop does between reading the sensors and
handing Γ̂ to the admittance model: three wrench mappings (eqs. 1-2, one
kinematics pass) and the filter update. Measured:

* ``fusion_step_time_varying_us``: the time-varying filter with the
  covariance recursion (eqs. 10-13, Joseph form) running every step, as it
  does after start-up and after every reconfiguration;
* ``fusion_step_time_varying_dense_us``: the same with the dense Joseph recursion
  (``decoupled=False``), the recursion before the decoupled one;
* ``fusion_step_time_varying_converged_us``: the same filter once its gain is
  a fixed point of the recursion (see ``KalmanFusion``), its usual regime;
* ``fusion_step_steady_state_us``: eq. 14;
* ``fusion_step_state_dependent_us``: ``noise_model: wrench`` as the fusion node
  runs it (``FaultTolerantFusion.state_dependent_step``): the kinematics of all three sensors
  with their Jacobians, R_s(θ) = J_sᵀ Σ_s J_s + ρ, the gathers and eqs. 10-13
  with that cycle's full R (no frozen gain), against
  ``filterpy_update_state_dependent_us``: filterpy's update given the same
  R(θ) (precomputed, so filterpy is timed without building it);
* ``kalman_update_time_varying_us`` and ``kalman_update_state_dependent_us``: the
  filters alone, as filterpy's update is timed: the running (decoupled) recursion
  on precomputed padded torques, and the state-dependent recursion given the
  gathered z and R(θ) (no kinematics, no R(θ) to build);
* ``filterpy_update_us``: ``filterpy.kalman.KalmanFilter.update`` alone for
  the same 7-state, 15-measurement problem (no kinematics, no predict), and
  ``filterpy_predict_update_us``.

The candidates run in interleaved rounds on the same pre-generated inputs,
so machine noise hits them alike; medians and 99th percentiles in µs. The
last line printed is one JSON object with the figures.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable

import numpy as np
from filterpy.kalman import KalmanFilter

from exo_core.names import SENSORS
from exo_fusion.health import FaultTolerantFusion, HealthLimits
from exo_fusion.kalman import KalmanFusion
from exo_fusion.kinematics import ArmKinematics
from exo_fusion.params import validate


def run(argv: list[str] | None = None) -> dict:
    """Run the benchmark, print its table, return the figures."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=30)
    parser.add_argument("--steps", type=int, default=1000, help="steps per candidate and round")
    args = parser.parse_args(argv)

    rng = np.random.default_rng(1)
    arm = ArmKinematics()
    model = validate({"sensors": list(SENSORS)}).build()[0]
    n = args.steps
    postures = rng.uniform(arm.lower_limits, arm.upper_limits, size=(n, 7))
    wrenches = rng.normal(size=(n, len(SENSORS), 6)) * [10, 10, 20, 0.5, 0.5, 0.5]
    z_compact = np.array([arm.sensor_torques(q, SENSORS, w) for q, w in zip(postures, wrenches)])
    padded = np.zeros((len(SENSORS), 7))
    flat = padded.reshape(-1)
    wrench_rows = [[w[i] for i in range(len(SENSORS))] for w in wrenches]

    def fusion_step(kf: KalmanFusion) -> Callable[[int], None]:
        def step(k: int) -> None:
            arm.sensor_torques_padded(postures[k], SENSORS, wrench_rows[k], padded)
            kf.update_padded(flat)
        return step

    running = KalmanFusion(model, "time_varying", freeze_tolerance=None)
    dense = KalmanFusion(model, "time_varying", freeze_tolerance=None, decoupled=False)
    converged = KalmanFusion(model, "time_varying")
    while not converged.converged:
        converged.update(z_compact[0])
    steady = KalmanFusion(model, "steady_state")

    def filterpy_filter() -> KalmanFilter:
        f = KalmanFilter(dim_x=7, dim_z=len(model.rows))
        f.F, f.H, f.R = np.eye(7), model.measurement_matrix.copy(), model.measurement_noise.copy()
        f.Q, f.P = model.discrete_process_noise, model.discrete_process_noise.copy()
        return f

    fp_update, fp_both, fp_state = filterpy_filter(), filterpy_filter(), filterpy_filter()

    # The state-dependent model: the node's fusion, its R(θ) per posture for filterpy.
    wrench_config = validate({"sensors": list(SENSORS), "noise_model": "wrench"})
    state = FaultTolerantFusion(wrench_config, HealthLimits(freeze_samples=0))
    for s, w in zip(SENSORS, wrenches[0]):
        state.sample(s, 1, w)
    assert state.cycle(1) == "run"
    noise = wrench_config.wrench_model()
    jac = np.zeros((len(SENSORS), 6, 7))
    r_theta = []
    for q in postures:
        arm.sensor_torques_padded(q, SENSORS, [np.zeros(6)] * 3, np.zeros((3, 7)), jac)
        r_theta.append(noise.full(jac))

    state_padded = np.zeros((len(SENSORS), 7))

    alone = KalmanFusion(model, "time_varying", freeze_tolerance=None)
    padded_z = np.zeros((n, len(SENSORS) * 7))
    padded_z[:, alone.padded_index] = z_compact
    plan = state._plans[state.active]
    gathered = []  # (z, R) of the state-dependent filter per posture
    for k in range(n):
        state.state_dependent_step(arm, postures[k], np.zeros((len(SENSORS), 7)))
        gathered.append((plan.z.copy(), plan.r.copy()))
    state_alone = KalmanFusion(model)
    state_alone.configure(plan.model, "time_varying", plan.steady, state_dependent=True)

    def alone_step(k: int) -> None:
        alone.update_padded(padded_z[k])

    def state_alone_step(k: int) -> None:
        state_alone.update_with_noise(*gathered[k])

    def state_step(k: int) -> None:  # the same scope as fusion_step: eqs. 1-2 and the filter
        state.state_dependent_step(arm, postures[k], state_padded)

    def fp_state_step(k: int) -> None:
        fp_state.P = fp_state.P + fp_state.Q
        t0 = time.perf_counter_ns()
        fp_state.update(z_compact[k], R=r_theta[k])
        samples["filterpy_update_state_dependent_us"].append(time.perf_counter_ns() - t0)

    def fp_update_step(k: int) -> None:
        fp_update.P = fp_update.P + fp_update.Q  # keep P evolving like the predict would
        t0 = time.perf_counter_ns()
        fp_update.update(z_compact[k])
        samples["filterpy_update_us"].append(time.perf_counter_ns() - t0)

    def fp_both_step(k: int) -> None:
        fp_both.predict()
        fp_both.update(z_compact[k])

    timed: dict[str, Callable[[int], None]] = {
        "fusion_step_time_varying_us": fusion_step(running),
        "fusion_step_time_varying_dense_us": fusion_step(dense),
        "fusion_step_time_varying_converged_us": fusion_step(converged),
        "fusion_step_steady_state_us": fusion_step(steady),
        "fusion_step_state_dependent_us": state_step,
        "kalman_update_time_varying_us": alone_step,
        "kalman_update_state_dependent_us": state_alone_step,
        "filterpy_predict_update_us": fp_both_step,
    }
    samples: dict[str, list[int]] = {name: [] for name in [
        *timed, "filterpy_update_us", "filterpy_update_state_dependent_us"]}
    for _ in range(args.rounds):
        for name, step in timed.items():
            out = samples[name]
            for k in range(n):
                t0 = time.perf_counter_ns()
                step(k)
                out.append(time.perf_counter_ns() - t0)
        for k in range(n):
            fp_update_step(k)
        for k in range(n):
            fp_state_step(k)
    # The converged filter must still be the converged one (nothing re-armed it).
    assert converged.converged and not running.converged and running.decoupled
    assert not dense.decoupled

    figures = {name: {"median": float(np.median(v)) / 1e3,
                      "p99": float(np.percentile(v, 99)) / 1e3, "samples": len(v)}
               for name, v in samples.items()}
    base = figures["filterpy_update_us"]["median"]
    figures["speedup_vs_filterpy_update"] = {
        name: round(base / figures[name]["median"], 2)
        for name in ("fusion_step_time_varying_us", "fusion_step_time_varying_dense_us",
                     "fusion_step_time_varying_converged_us",
                     "fusion_step_steady_state_us", "fusion_step_state_dependent_us")}
    sd_base = figures["filterpy_update_state_dependent_us"]["median"]
    figures["speedup_vs_filterpy_update"].update({
        "kalman_update_time_varying_us": round(base / figures[
            "kalman_update_time_varying_us"]["median"], 2),
        "fusion_step_state_dependent_us_vs_its_filterpy": round(sd_base / figures[
            "fusion_step_state_dependent_us"]["median"], 2),
        "kalman_update_state_dependent_us_vs_its_filterpy": round(sd_base / figures[
            "kalman_update_state_dependent_us"]["median"], 2)})
    print(f"{'candidate':42} {'median µs':>10} {'p99 µs':>10}")
    for name in samples:
        print(f"{name:42} {figures[name]['median']:10.2f} {figures[name]['p99']:10.2f}")
    for name, ratio in figures["speedup_vs_filterpy_update"].items():
        print(f"filterpy update / {name}: {ratio:.2f}x (target >= 3x)")
    sys.stdout.flush()
    return figures


def main(argv: list[str] | None = None) -> int:
    print(json.dumps(run(argv)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
