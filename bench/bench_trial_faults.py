"""Faults inside a running trial, through the node graph: the fault table's measured
figures (docs/faults.md). Configuration A, seed 8, one move of the task, each fault
at 2 s in a trial of its own, recorded into a bag, against the same trial without
it. The last line printed is JSON.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
from pathlib import Path

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

from exo_bag import BagReader  # noqa: E402
from exo_fusion.params import load_config  # noqa: E402
from exo_sim.faults import fault_figures, parse_fault  # noqa: E402
from exo_sim.graph import run_graph_trial  # noqa: E402
from exo_sim.trial import Models  # noqa: E402

PARAMS = Path(__file__).resolve().parents[1] / "config" / "config_a.yaml"
SEED = 8
#: ``exo sim --fault`` texts, each at 2 s.
FAULTS = ("corrupt:lower@2-2.3", "status:lower@2-2.3", "flood:lower@2-2.3",
          "burst:lower@2-2.003", "unplug:lower@2-2.3", "freeze:lower@2",
          "unplug:wrist@2", "drive:J3@2", "control:kill@2")


#: [s] the messages of the trial's last periods are not counted: some are still in
#: flight when the bag closes, in the fault-free trial as in the others.
TAIL = 0.05


def _counts(bag: Path, end: float) -> dict[str, int]:
    """Messages per topic logged before ``end`` [s, the simulated clock]."""
    counts: dict[str, int] = {}
    with BagReader(bag) as reader:
        for msg in reader.raw_messages():
            if msg.log_time < end * 1e9:
                counts[msg.topic] = counts.get(msg.topic, 0) + 1
    return counts


def run(faults: tuple[str, ...] = FAULTS) -> dict:
    models, config = Models(), load_config(PARAMS)
    rows = {}
    with tempfile.TemporaryDirectory(prefix="exo-faults-") as tmp:
        def trial(name: str, fault: list) -> tuple:
            bag = Path(tmp) / name.replace(":", "_").replace("@", "_")
            result = run_graph_trial(models, PARAMS, config, SEED, segments=1, record=True,
                                     bag=bag, faults=fault)
            return result, _counts(bag, result.trace["t"][-1] - TAIL)

        clean, clean_counts = trial("clean", [])
        for text in faults:
            fault = parse_fault(text)
            result, counts = trial(text, [fault])
            rows[text] = fault_figures(fault.start, result, clean, counts, clean_counts)
            print(f"{text}: {json.dumps(rows[text])}", file=sys.stderr, flush=True)
    return {"config": PARAMS.name, "seed": SEED, "faults": rows}


def table(figures: dict) -> str:
    """The rows of docs/faults.md's measured table (markdown)."""
    out = ["| fault | detected after [ms] | hand off the fault-free path, 0.5 s [mm] | "
           "hand after a stop [mm] | peak torque, 0.5 s [N·m] (fault-free) | "
           "bag messages lost |", "|---|---|---|---|---|---|"]
    for text, row in figures["faults"].items():
        detected = "—" if row["detected_ms"] is None else f"{row['detected_ms']:.0f}"
        hold = "—" if row["hold_mm"] is None else f"{row['hold_mm']:.2f}"
        lost = ", ".join(f"{t} {n}" for t, n in row["lost"].items()) or "none"
        out.append(f"| `{text}` | {detected} | {row['deviation_mm']:.1f} | {hold} | "
                   f"{row['peak_torque_nm']:.1f} ({row['clean_peak_torque_nm']:.1f}) | "
                   f"{lost} |")
    return "\n".join(out)


if __name__ == "__main__":
    figures = run()
    print(table(figures), file=sys.stderr)
    print(json.dumps(figures))
