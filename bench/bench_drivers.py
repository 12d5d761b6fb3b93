"""Cost of the drivers per 1 kHz cycle, against their emulators, in one process.

* CAN: the CiA 402 master with 7 emulated drives at a 1 ms SYNC. Reported:
  complete cycles per second, process CPU (master + emulators), and the
  master's own Python work per cycle (its TPDO handlers and the cycle
  completion, timed inside the receive threads), median and p99 [µs]; for
  the default 4-bus layout and for all drives on one bus.
* RDT: ``NetFTClient.poll()`` against a ``NetFTEmulator`` streaming at
  1 kHz: time per poll that returned a sample, median and p99 [µs].

The last line printed is one JSON object with the figures.
"""

from __future__ import annotations

import argparse
import json
import resource
import time
import uuid
from collections.abc import Callable

import numpy as np


from exo_drivers.canopen_master import CiA402Master, parse_buses
from exo_drivers.cia402 import JointScaling
from exo_drivers.cia402_emulator import EmulatedDriveBus


def _cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def bench_can(layout: list[tuple[int, ...]], seconds: float) -> dict[str, float]:
    tag = uuid.uuid4().hex[:6]
    specs = [f"bench-{tag}-{i}=" + ",".join(map(str, ids)) for i, ids in enumerate(layout)]
    buses = parse_buses(specs)
    emulators = [EmulatedDriveBus(b.channel, list(b.node_ids)) for b in buses]
    work: list[int] = []
    per_cycle = [0]

    def cycle(_feedback: object) -> None:
        work.append(per_cycle[0])
        per_cycle[0] = 0

    master = CiA402Master(list(range(1, 8)), [JointScaling(1000.0, 1.0, 100.0)] * 7, buses,
                          interface="virtual", sync_period=1e-3, on_cycle=cycle)

    def timed(handler: Callable[..., None]) -> Callable[..., None]:
        def wrapper(*args: object) -> None:
            t0 = time.perf_counter_ns()
            handler(*args)
            per_cycle[0] += time.perf_counter_ns() - t0
        return wrapper

    master._on_tpdo1 = timed(master._on_tpdo1)  # type: ignore[method-assign]
    master._on_tpdo2 = timed(master._on_tpdo2)  # type: ignore[method-assign]
    try:
        master.open()
        time.sleep(0.5)
        c0, cpu0, t0, n0 = master.cycles, _cpu(), time.monotonic(), len(work)
        time.sleep(seconds)
        c1, cpu1, t1 = master.cycles, _cpu(), time.monotonic()
        samples = np.array(work[n0:], dtype=float) / 1e3
        return {"cycles_per_s": (c1 - c0) / (t1 - t0), "process_cpu": (cpu1 - cpu0) / (t1 - t0),
                "master_us_per_cycle_median": float(np.median(samples)),
                "master_us_per_cycle_p99": float(np.percentile(samples, 99))}
    finally:
        master.close()
        for e in emulators:
            e.close()


def bench_rdt(seconds: float) -> dict[str, float] | None:
    try:
        from exo_drivers.netft import NetFTClient
        from exo_drivers.netft_emulator import NetFTEmulator
        from exo_drivers.rdt import Calibration
    except ImportError:
        return None
    samples: list[int] = []
    with NetFTEmulator(rate=1000.0) as box:
        with NetFTClient(box.address[0], box.address[1],
                         calibration=Calibration(1e6, 1e6)) as client:
            client.start_streaming()
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                t0 = time.perf_counter_ns()
                sample = client.poll()
                dt = time.perf_counter_ns() - t0
                if sample is not None:
                    samples.append(dt)
                time.sleep(0.001)
            client.stop_streaming()
    s = np.array(samples, dtype=float) / 1e3
    return {"poll_us_median": float(np.median(s)), "poll_us_p99": float(np.percentile(s, 99)),
            "samples": int(s.size)}


def run(argv: list[str] | None = None) -> dict:
    """Run the benchmark, print its figures, return them."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=5.0)
    args = parser.parse_args(argv)
    figures: dict[str, object] = {
        "can_4_buses": bench_can([(1, 2), (3, 4), (5, 6), (7,)], args.seconds),
        "can_1_bus": bench_can([(1, 2, 3, 4, 5, 6, 7)], args.seconds),
        "rdt": bench_rdt(args.seconds),
    }
    for name, value in figures.items():
        print(f"{name}: {value}")
    return figures


def main(argv: list[str] | None = None) -> int:
    print(json.dumps(run(argv)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
