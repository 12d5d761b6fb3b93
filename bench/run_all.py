"""``make bench``: every benchmark; the last line is one JSON object.

The fusion figures sit at the top level (``fusion_step_*_us``,
``filterpy_update_us``, ...), the drivers' under ``drivers``, the one-arm
graph's under ``graph``.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_drivers  # noqa: E402
import bench_fusion  # noqa: E402
import bench_graph  # noqa: E402


def main() -> int:
    drivers = bench_drivers.run([])
    graph = bench_graph.run()
    figures = bench_fusion.run([])
    figures["drivers"] = drivers
    figures["graph"] = graph
    print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
