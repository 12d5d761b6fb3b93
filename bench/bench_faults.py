"""The upper sensor unplugged mid-trial in configuration A: how far the rest of the trial's
power exchange is from the same trial without the fault, compensated (eq. 24) against
the lost rows only dropped (the fast path; full trials, fault at 17.5 s, seeds 1-3).
The last line printed is JSON.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from exo_fusion.params import load_config
from exo_sim.trial import Fault, Models, run_trial

CONFIG = Path(__file__).resolve().parents[1] / "config" / "config_a.yaml"
FAULT_AT = 17.5  # [s] the middle of the 16 moves


def _rest(result, t0: float) -> np.ndarray:
    """Mean power [W] per sensor from ``t0`` on (eq. 27 over the rest of the trial)."""
    t, p = result.trace["power_t"], result.trace["power"]
    sel = t >= t0
    return np.trapezoid(p[sel], t[sel], axis=0) / (t[sel][-1] - t[sel][0])


def run(seeds: tuple[int, ...] = (1, 2, 3)) -> dict:
    models, config = Models(), load_config(CONFIG)
    rows = []
    for seed in seeds:
        base = _rest(run_trial(models, config, seed, record=True), FAULT_AT)
        fault = [Fault("upper", FAULT_AT)]
        comp = _rest(run_trial(models, config, seed, record=True, faults=fault), FAULT_AT)
        plain = _rest(run_trial(models, config, seed, record=True, faults=fault,
                                fault_compensation=False), FAULT_AT)
        rows.append({"seed": seed, "fault_free_mW": (base * 1e3).tolist(),
                     "compensated_off_mW": float(np.abs(comp - base).sum() * 1e3),
                     "plain_drop_off_mW": float(np.abs(plain - base).sum() * 1e3)})
        print(f"seed {seed}: rest-of-trial power exchange off the fault-free trial: "
              f"compensated {rows[-1]['compensated_off_mW']:.2f} mW, plain drop "
              f"{rows[-1]['plain_drop_off_mW']:.2f} mW")
    return {"fault_at_s": FAULT_AT, "trials": rows}


if __name__ == "__main__":
    print(json.dumps(run()))
