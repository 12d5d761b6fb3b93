"""Simulated seconds per wall second of one trial: the fast path and the lock-step graph.

Both run the same short trial (configuration A, seed 1, the first 2 moves:
7 s simulated) one after the other; the graph's figure includes its start-up
(nodes, emulators, CAN configuration over SDO). The last line printed is JSON.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

from exo_fusion.params import load_config  # noqa: E402
from exo_sim.graph import run_graph_trial  # noqa: E402
from exo_sim.trial import Models, run_trial  # noqa: E402

CONFIG = Path(__file__).resolve().parents[1] / "config" / "config_a.yaml"


def run(segments: int = 2) -> dict[str, float]:
    models = Models()
    config = load_config(CONFIG)
    models.path(1, segments)  # the operator's IK is shared set-up, not simulation
    t0 = time.perf_counter()
    fast = run_trial(models, config, 1, segments=segments)
    fast_wall = time.perf_counter() - t0
    t0 = time.perf_counter()
    graph = run_graph_trial(models, CONFIG, config, 1, segments=segments)
    graph_wall = time.perf_counter() - t0
    out = {"simulated_s": fast.duration,
           "fast_path_realtime_factor": fast.duration / fast_wall,
           "graph_realtime_factor": graph.duration / graph_wall,
           "fast_path_step_us": fast_wall / (fast.duration / config.sample_period) * 1e6,
           "graph_step_ms": graph_wall / (graph.duration / config.sample_period) * 1e3,
           # The lock-step graph equals the fast path to round-off (tests/test_sim_graph.py).
           "power_exchange_max_rel_diff": max(
               abs(graph.power_exchange[s] - p) / abs(p) for s, p in fast.power_exchange.items())}
    print(", ".join(f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}"
                    for k, v in out.items()))
    return out


if __name__ == "__main__":
    print(json.dumps(run()))
