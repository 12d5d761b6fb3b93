"""Smoke test of ``bench/bench_cycle.py``: a real (short) run of each (floor, stack,
stack without its realtime settings), each against its own ``exo twin``. Only the
JSON's shape and that cycles were delivered are checked, never a timing (the machine
is shared)."""

from __future__ import annotations

import json
import math
import subprocess
import sys

from conftest import REPO

KEYS = {"missed_pct", "latency_ms", "cpu_cores", "seconds"}


def test_bench_cycle_runs_both_and_ends_with_one_json_line():
    proc = subprocess.run([sys.executable, str(REPO / "bench" / "bench_cycle.py"),
                           "--seconds", "1", "--warmup", "0", "--json"],  # shape only
                          capture_output=True, text=True, timeout=240, cwd=REPO)
    assert proc.returncode == 0, proc.stderr[-3000:]
    lines = proc.stdout.strip().splitlines()
    assert len(lines) == 1, proc.stdout  # --json: the JSON line only
    out = json.loads(lines[0])
    assert set(out) == {"cycle"}
    assert set(out["cycle"]) == {"floor", "stack", "stack_no_realtime"}
    for name, run in out["cycle"].items():
        assert set(run) == KEYS, name
        assert set(run["latency_ms"]) == {"median", "p99", "max"}, name
        # The twin timed complete cycles (all seven RPDOs of a SYNC came back): the
        # control process cycled. None would mean it never completed one.
        for k, v in run["latency_ms"].items():
            assert isinstance(v, float) and math.isfinite(v) and v > 0, (name, k, v)
        assert isinstance(run["missed_pct"], float) and 0 <= run["missed_pct"] < 100, name
        assert run["cpu_cores"] > 0, name  # the child's own CPU over the window
        assert run["seconds"] > 0, name
