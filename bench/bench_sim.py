"""Simulated seconds per wall second of one trial: the fast path and the lock-step graph.

Both run the same short trial (configuration A, seed 1, the first 2 moves:
7 s simulated) one after the other. ``graph_realtime_factor`` and
``graph_step_ms`` include the graph's start-up (nodes, emulators, CAN
configuration over SDO, DDS discovery) and its close (the stack's torque-off,
the buses' close); ``graph_steps_*`` are its periods alone (with the
trial's end: the last diagnostics, ~0.2 s), ``graph_startup_s`` and
``graph_close_s`` the rest. The fast path's figure has no start-up to speak of
(~13 ms: the fusion's subset bank). The last line printed is JSON.

``--fast-only --trials N``: the fast path alone, N trials in this process
(``fast_path_step_us`` their median, ``fast_path_step_us_min`` the least; no
graph, so no ROS start-up beside it on a shared machine).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from pathlib import Path

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

from exo_fusion.params import load_config  # noqa: E402
from exo_sim.graph import LockstepGraph  # noqa: E402
from exo_sim.trial import Models, run_trial  # noqa: E402

CONFIG = Path(__file__).resolve().parents[1] / "config" / "config_a.yaml"


def run(segments: int = 2) -> dict[str, float]:
    models = Models()
    config = load_config(CONFIG)
    models.path(1, segments)  # the operator's IK is shared set-up, not simulation
    t0 = time.perf_counter()
    fast = run_trial(models, config, 1, segments=segments)
    fast_wall = time.perf_counter() - t0
    # run_graph_trial's steps, timed apart: start-up, the periods, close.
    t0 = time.perf_counter()
    graph = LockstepGraph(models, CONFIG, config, 1, segments=segments)
    t1 = time.perf_counter()
    try:
        result = graph.run()
        t2 = time.perf_counter()
    finally:
        graph.close()
    t3 = time.perf_counter()
    steps = fast.duration / config.sample_period
    out = {"simulated_s": fast.duration,
           "fast_path_realtime_factor": fast.duration / fast_wall,
           "graph_realtime_factor": result.duration / (t3 - t0),
           "fast_path_step_us": fast_wall / steps * 1e6,
           "graph_step_ms": (t3 - t0) / steps * 1e3,
           "graph_steps_realtime_factor": result.duration / (t2 - t1),
           "graph_steps_step_ms": (t2 - t1) / steps * 1e3,
           "graph_startup_s": t1 - t0,
           "graph_close_s": t3 - t2,
           # The lock-step graph equals the fast path to round-off (tests/test_sim_graph.py).
           "power_exchange_max_rel_diff": max(
               abs(result.power_exchange[s] - p) / abs(p) for s, p in fast.power_exchange.items())}
    print(", ".join(f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}"
                    for k, v in out.items()))
    return out


def run_fast(trials: int, segments: int = 2) -> dict[str, float]:
    """The fast path alone: ``trials`` trials of the same 7 s, per-period wall time [µs]."""
    models = Models()
    config = load_config(CONFIG)
    models.path(1, segments)
    steps_us = []
    for _ in range(trials):
        t0 = time.perf_counter()
        fast = run_trial(models, config, 1, segments=segments)
        steps_us.append((time.perf_counter() - t0) / (fast.duration / config.sample_period) * 1e6)
    step = statistics.median(steps_us)
    out = {"simulated_s": fast.duration, "trials": trials, "fast_path_step_us": step,
           "fast_path_step_us_min": min(steps_us),
           "fast_path_realtime_factor": config.sample_period * 1e6 / step}
    print(", ".join(f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}"
                    for k, v in out.items()))
    return out


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fast-only", action="store_true", help="the fast path alone")
    parser.add_argument("--trials", type=int, default=5, help="with --fast-only (default 5)")
    args = parser.parse_args()
    print(json.dumps(run_fast(max(1, args.trials)) if args.fast_only else run()))
