"""The robot's own margins against the twin: an idle emulated arm, and the control
process SIGKILLed mid-run.

``exo bringup PARAMS --twin`` (the composed arm, one process) against ``exo twin``
(another process), with the parameter file's watchdog margins: the stack runs with
:data:`exo_bringup.twin.TWIN_OVERRIDES` only (the addresses, no gravity
compensation on the weightless twin, tare at start, freeze detection off for its
constant wrenches), nothing widened.

* ``idle``: ``--seconds`` of the arm at rest; from the stack's log the fusion's lost
  sensors and safe states and joint_can's torque-off stops, from the twin the drives'
  own watchdog events and the longest gap between two master heartbeats a drive saw
  (what the consumer heartbeat time, 150 ms, has to cover).
* ``kill``: ``--kills`` times, once every drive is in Operation Enabled, SIGKILL to the
  control process; per drive the time from the kill to its heartbeat reaction (Quick
  Stop Active, 0x6007 = 2), from the twin's record. Target: every drive within 250 ms.

``python bench/bench_margins.py [--seconds S] [--kills N] [--load N] [--json]``; ``run()`` for
``make bench`` (``"margins"``).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import re
import signal
import statistics
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
PARAMS = REPO / "config" / "config_a.yaml"
#: Log lines of a watchdog or health stop in the stack (not the shutdown's own).
TROUBLE = re.compile(r"lost \(|safe state|no complete cycle|heartbeat .*(late|lost|missing)|"
                     r"torque off: |watchdog|fault", re.IGNORECASE)


def _exo() -> list[str]:
    exe = Path(sys.prefix) / "bin" / "exo"
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "exo_tools.cli"]


def _free_base() -> int:
    import random

    from exo_bringup.twin import free_port_base

    return free_port_base(random.randrange(34000, 40000, 20) for _ in range(200))


@contextlib.contextmanager
def _running(namespace: str) -> Iterator[tuple[Any, subprocess.Popen[str]]]:
    """``exo twin`` and ``exo bringup --twin`` on it; both reaped on exit."""
    from exo_bringup.twin import TwinProcess

    base = _free_base()
    with TwinProcess(PARAMS, namespace, port_base=base) as twin:
        stack = subprocess.Popen(_exo() + ["bringup", str(PARAMS), "--twin", "--namespace",
                                           namespace, "--port-base", str(base)],
                                 stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                 stderr=subprocess.PIPE, text=True)
        try:
            yield twin, stack
        finally:
            if stack.poll() is None:
                stack.kill()
            stack.communicate(timeout=30)


def _wait_enabled(twin: Any, namespace: str, stack: subprocess.Popen[str],
                  timeout: float = 60.0) -> float:
    """Until all 7 drives are in Operation Enabled; the seconds it took."""
    start = time.monotonic()
    while time.monotonic() - start < timeout:
        if stack.poll() is not None:
            raise RuntimeError(f"the stack ended: {stack.stderr.read()[-2000:]}")
        if twin.status()["arms"][namespace]["enabled"] == 7:
            return time.monotonic() - start
        time.sleep(0.05)
    raise RuntimeError("the drives were not enabled within 60 s")


def idle(seconds: float) -> dict[str, Any]:
    """An idle emulated arm for ``seconds`` with the robot's margins."""
    ns = "margins_idle"
    with _running(ns) as (twin, stack):
        enabled_after = _wait_enabled(twin, ns, stack)
        time.sleep(seconds)
        alive = stack.poll() is None
        stopped = time.time()  # the drives' reactions to the walk-down's end come after
        stack.send_signal(signal.SIGINT)
        _, err = stack.communicate(timeout=60)
        summary = twin.stop()
    run_log = err.split("shutdown:")[0]  # before the walk-down
    trouble = [line for line in run_log.splitlines() if TROUBLE.search(line)]
    drives = summary["drives"]
    return {"seconds": seconds, "enabled_after_s": round(enabled_after, 3),
            "stack_alive_at_end": alive, "stack_exit": stack.returncode,
            "trouble_lines": len(trouble), "trouble": trouble[:10],
            "drive_watchdog_events": sum(e["time"] < stopped for d in drives.values()
                                         for e in d["watchdog"]),
            "master_heartbeat_max_gap_ms": round(
                1e3 * max(d["master_heartbeat_max_gap"] for d in drives.values()), 1),
            "twin_cycles": {k: summary["cycles"][k] for k in ("syncs", "complete", "missed")}}


def kill_once(i: int) -> dict[str, Any]:
    """The control process SIGKILLed with every drive enabled: per drive [ms] from the
    kill to its heartbeat reaction."""
    ns = f"margins_kill{i}"
    with _running(ns) as (twin, stack):
        _wait_enabled(twin, ns, stack)
        time.sleep(2.0)  # running at rest
        killed = time.time()
        os.kill(stack.pid, signal.SIGKILL)
        stack.wait(timeout=10)
        time.sleep(1.5)
        summary = twin.stop()
    delays = {}
    for nid, d in summary["drives"].items():
        after = [e for e in d["watchdog"] if e["time"] >= killed - 0.5]
        delays[nid] = round(1e3 * (after[0]["time"] - killed), 1) if after else None
        if after:
            assert after[0]["cause"] == "heartbeat" and after[0]["new"] == "quick stop active", \
                after[0]
    return {"delays_ms": delays}


def _burn() -> None:
    while True:
        pass


def run(seconds: float = 60.0, kills: int = 3, load: int = 0) -> dict[str, Any]:
    """Both parts; the kill delays summarised (median, max, all within 250 ms).

    :param load: busy-loop processes running beside it (0: none), as the suite's or
        another job's load on a shared machine.
    """
    import multiprocessing

    burners = [multiprocessing.Process(target=_burn, daemon=True) for _ in range(load)]
    for b in burners:
        b.start()
    try:
        return _run(seconds, kills) | {"load_processes": load,
                                       "loadavg_1min_at_end": os.getloadavg()[0]}
    finally:
        for b in burners:
            b.kill()
            b.join()


def _run(seconds: float, kills: int) -> dict[str, Any]:
    out: dict[str, Any] = {"idle": idle(seconds)}
    runs = [kill_once(i) for i in range(kills)]
    delays = [v for r in runs for v in r["delays_ms"].values()]
    reached = [v for v in delays if v is not None]
    out["kill"] = {"runs": runs, "drives": len(delays), "reacted": len(reached),
                   "median_ms": statistics.median(reached) if reached else None,
                   "max_ms": max(reached) if reached else None,
                   "all_within_250_ms": bool(reached) and len(reached) == len(delays)
                   and max(reached) <= 250.0}
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="the idle run [s]")
    parser.add_argument("--kills", type=int, default=3, help="SIGKILL runs")
    parser.add_argument("--load", type=int, default=0,
                        help="busy-loop processes beside it (a loaded machine)")
    parser.add_argument("--json", action="store_true", help="one JSON object only")
    args = parser.parse_args(argv)
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    figures = run(args.seconds, args.kills, args.load)
    if not args.json:
        idle_ = figures["idle"]
        print(f"idle {idle_['seconds']:g} s: {idle_['trouble_lines']} watchdog/health lines, "
              f"{idle_['drive_watchdog_events']} drive watchdog events, master heartbeat "
              f"max gap {idle_['master_heartbeat_max_gap_ms']} ms", file=sys.stderr)
        k = figures["kill"]
        print(f"SIGKILL: {k['reacted']}/{k['drives']} drives in Quick Stop, median "
              f"{k['median_ms']} ms, max {k['max_ms']} ms", file=sys.stderr)
    print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
