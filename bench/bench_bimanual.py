"""Two arms at 1 kHz against one robot twin: one control process or one per arm, next to one arm.

Each configuration has a fresh robot twin, ``exo twin --robot`` of a robot file
of two arms (config A both, port bases of their own; :class:`TwinProcess`) in
one process, its one clock sending every arm's SYNCs at 1 kHz, and the control
side as the product runs it, ``exo bringup`` against that twin (``--twin``),
in a session of its own:

* **one_arm**: only the right arm's stack (``exo bringup PARAMS --twin``); the
  twin emulates both arms all the same (the left one idles: no host);
* **one_process**: both arms composed in one process
  (``exo bringup --robot FILE --twin --one-process``);
* **per_arm**: one process per arm (``exo bringup --robot FILE --twin
  --per-arm-process``: two plain single-arm ``exo bringup`` children of a
  supervisor that only waits);
* **per_arm_operator**: as per_arm, against the twin with the simulated
  person in both arms carrying the object (``exo twin --robot FILE --operator
  carry``, :mod:`exo_sim.operator_twin`): what the person's simulation costs
  the twin's clock.

Per run: wait for every arm's ``running`` line, ``--warmup`` seconds (3),
then ``--seconds`` (60) of steady state between two CPU readings, then SIGINT
to the control process (Ctrl-C: the torque off) and the twin stopped. Per arm,
from the twin's JSON (as in ``bench_cycle.py``, whose helpers this reuses):
missed cycles as a share of the cycles judged (``complete + missed``, warm-up
included), the latency SYNC → the arm's 7th RPDO at the twin (median / p99 /
max); the twin's SYNCs per second over the steady window (its ``{"status": true}``
counters at both ends, on its own clock). CPU [cores] from ``/proc/PID/stat`` over
the steady window: of the arm's
own process (one_arm, per_arm), or of the one process of both arms, halved
(one_process; ``process_cpu_cores`` is the whole).

    .venv/bin/python bench/bench_bimanual.py --seconds 60
    .venv/bin/python bench/bench_bimanual.py --seconds 10 --only per_arm

The last line printed is one JSON object ``{"bimanual": {"one_arm": {...}, ...}}``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import signal
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_cycle import (  # noqa: E402 (the 1 kHz benchmark's helpers, one copy)
    CONFIG,
    PORT_BASE_RANGE,
    READY_TIMEOUT,
    WARMUP,
    Child,
    _unwinding,
    cpu_seconds,
    free_port_base,
    sleep_watching,
)

RUNS = ("one_arm", "one_process", "per_arm", "per_arm_operator")
PER_ARM = ("per_arm", "per_arm_operator")  # a process per arm
ARMS = ("bench_right", "bench_left")  # namespaces of their own: no clash with a live robot
STOP_WITHIN = 60.0  # [s] SIGINT to the control process -> its exit (both arms' torque off)


def exo_command() -> list[str]:
    """``exo`` of this interpreter (its package, not whatever ``exo`` is on PATH)."""
    return [sys.executable, "-m", "exo_tools.cli"]


def write_robot(path: Path) -> dict[str, int]:
    """A robot file of both arms (config A) on free port bases; namespace -> base."""
    bases: dict[str, int] = {}
    start = PORT_BASE_RANGE[0]
    for ns in ARMS:
        bases[ns] = free_port_base(start)
        start = bases[ns] + 100
    arms = "".join(f"  - {{namespace: {ns}, params: {CONFIG}, port_base: {base}, "
                   f"side: {ns.removeprefix('bench_')}}}\n" for ns, base in bases.items())
    path.write_text("arms:\n" + arms, encoding="utf-8")
    return bases


def command(kind: str, robot: Path, bases: dict[str, int]) -> tuple[list[str], list[str]]:
    """The control command of a run and the arms it runs."""
    if kind == "one_arm":
        ns = ARMS[0]
        return (exo_command() + ["bringup", str(CONFIG), "--twin", "--namespace", ns,
                                 "--port-base", str(bases[ns])], [ns])
    mode = "--per-arm-process" if kind in PER_ARM else "--one-process"
    return exo_command() + ["bringup", "--robot", str(robot), "--twin", mode], list(ARMS)


def children_of(pid: int) -> list[int]:
    """The child processes of ``pid`` (``/proc/PID/task/PID/children``)."""
    with open(f"/proc/{pid}/task/{pid}/children") as f:
        return [int(p) for p in f.read().split()]


def arm_pids(child: Child, arms: list[str], kind: str) -> dict[str, int]:
    """The process that runs each arm's stack: the arm's own child of the supervisor
    (per_arm, told apart by its command line), else the control process itself."""
    if kind not in PER_ARM:
        return {ns: child.proc.pid for ns in arms}
    out = {}
    for pid in children_of(child.proc.pid):
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            words = f.read().decode(errors="replace").split("\0")
        if "--namespace" in words:
            out[words[words.index("--namespace") + 1]] = pid
    if sorted(out) != sorted(arms):
        raise RuntimeError(f"per_arm: arm processes {out} of {child.proc.pid}, expected {arms}")
    return out


def wait_running(child: Child, arms: list[str], twin: Any, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while not all(any(f"/{ns} running" in line for line in child.text) for ns in arms):
        if not child.alive():
            raise RuntimeError(f"{child.kind} exited ({child.proc.returncode}) before every "
                               f"arm ran; log:\n{child.tail()}")
        if twin.returncode is not None:
            raise RuntimeError(f"the twin exited ({twin.returncode}); stderr: {twin.stderr}")
        if time.monotonic() > deadline:
            raise RuntimeError(f"{child.kind}: not every arm running within {timeout:g} s; "
                               f"log:\n{child.tail()}")
        time.sleep(0.1)


def interrupt(child: Child) -> int:
    """SIGINT to the control process (a Ctrl-C), its exit status (killed after
    :data:`STOP_WITHIN`, then the status is that of the kill)."""
    proc = child.proc
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    with contextlib.suppress(Exception):
        proc.wait(timeout=STOP_WITHIN)
    return proc.returncode if proc.returncode is not None else -1


def measure(kind: str, seconds: float, warmup: float, logs: Path,
            log: Any = print) -> dict[str, Any]:
    """One run: a fresh robot twin, the control command, ``warmup`` + ``seconds``;
    the figures per arm."""
    from exo_bringup.twin import TwinProcess

    robot = logs / f"robot_{kind}.yaml"
    bases = write_robot(robot)
    operator = ({"module": "exo_sim.operator_twin", "args": ["--operator", "carry"]}
                if kind == "per_arm_operator" else {})
    twin = TwinProcess(robot=robot, **operator)
    try:
        twin.start()
    except BaseException:
        twin.close()
        raise
    cmd, arms = command(kind, robot, bases)
    log(f"[{kind}] twin of {', '.join(ARMS)} on port bases {list(bases.values())}; "
        f"starting {' '.join(cmd[2:])} ...")
    with contextlib.closing(twin):  # reaped on every way out
        child = Child(kind, 0, logs, False, cmd=cmd)
        try:
            wait_running(child, arms, twin, READY_TIMEOUT)
            pids = arm_pids(child, arms, kind)
            log(f"[{kind}] every arm running; warm-up {warmup:g} s, then {seconds:g} s")
            sleep_watching(warmup, child, twin)
            every = sorted(set(pids.values()))
            w0, t0 = time.time(), time.monotonic()
            cpu0 = {p: cpu_seconds(p) for p in every + [twin.proc.pid]}
            status0 = twin.status()  # the twin's clock counters at the window's ends
            sleep_watching(seconds, child, twin)
            status1 = twin.status()
            w1, t1 = time.time(), time.monotonic()
            cpu1 = {p: cpu_seconds(p) for p in every + [twin.proc.pid]}
            code = interrupt(child)
        finally:
            child.close()
        summary = twin.stop()
    if code != 0:
        raise RuntimeError(f"{kind} exited with {code} on SIGINT; log:\n{child.tail()}")
    wall = t1 - t0
    cores = {p: (cpu1[p] - cpu0[p]) / wall for p in cpu0}
    share = len(arms) if kind == "one_process" else 1  # one process: its CPU per arm
    figures: dict[str, Any] = {}
    extra: dict[str, Any] = {"twin_cpu_cores": round(cores[twin.proc.pid], 3)}
    for ns in arms:
        c = summary["arms"][ns]["cycles"]
        judged = c["complete"] + c["missed"]
        lat = c["latency_ms"]
        figures[ns] = {
            "missed_pct": round(100.0 * c["missed"] / judged, 3) if judged else None,
            "latency_ms": {k: (round(lat[k], 3) if lat[k] is not None else None)
                           for k in ("median", "p99", "max")},
            "cpu_cores": round(cores[pids[ns]] / share, 3),
        }
        extra[ns] = {k: c[k] for k in ("syncs", "complete", "missed", "late_syncs",
                                        "skipped_slots", "late_rpdos")}
        # State changes of the arm's drives inside the steady window (none expected).
        extra[ns]["drive_state_changes"] = sum(
            1 for d in summary["arms"][ns]["drives"].values() for t, _ in d["events"]
            if w0 <= t <= w1)
    if kind == "one_process":
        figures["process_cpu_cores"] = round(cores[pids[arms[0]]], 3)
    figures["seconds"] = round(wall, 2)
    # The twin's clock over the window, by its own counters and clock (with the person
    # simulated, one SYNC is one period of the person's time).
    ns0 = arms[0]
    figures["twin_syncs_per_s"] = round(
        (status1["arms"][ns0]["syncs"] - status0["arms"][ns0]["syncs"])
        / (status1["time"] - status0["time"]), 1)
    figures["twin_cpu_cores"] = extra["twin_cpu_cores"]
    if "operator" in summary:
        extra["operator"] = {"periods": summary["operator"]["periods"],
                             "progress": round(summary["operator"]["progress"], 3)}
    return {"figures": figures, "extra": extra}


def table(results: dict[str, dict[str, Any]]) -> str:
    """The runs side by side, a column per (run, arm)."""
    cols = [(kind, ns) for kind, r in results.items() for ns in ARMS if ns in r["figures"]]
    fmt = (lambda v, f="{:.3f}": "-" if v is None else f.format(v))
    rows = [("", *(f"{kind}/{ns.split('_')[-1]}" for kind, ns in cols))]

    def row(name: str, fn: Any) -> None:
        rows.append((name, *(fn(results[k], ns) for k, ns in cols)))

    row("steady window [s]", lambda r, ns: fmt(r["figures"]["seconds"], "{:.1f}"))
    row("twin SYNCs", lambda r, ns: str(r["extra"][ns]["syncs"]))
    row("twin cycles complete", lambda r, ns: str(r["extra"][ns]["complete"]))
    row("missed cycles [% of judged]", lambda r, ns: fmt(r["figures"][ns]["missed_pct"],
                                                           "{:.2f}"))
    row("twin late SYNCs", lambda r, ns: str(r["extra"][ns]["late_syncs"]))
    for k in ("median", "p99", "max"):
        row(f"latency SYNC->7th RPDO {k} [ms]",
            lambda r, ns, k=k: fmt(r["figures"][ns]["latency_ms"][k]))
    row("CPU control per arm [cores]", lambda r, ns: fmt(r["figures"][ns]["cpu_cores"]))
    row("CPU twin [cores]", lambda r, ns: fmt(r["extra"]["twin_cpu_cores"]))
    row("twin SYNCs/s in the window", lambda r, ns: fmt(r["figures"]["twin_syncs_per_s"],
                                                       "{:.0f}"))
    row("drive state changes in the window",
        lambda r, ns: str(r["extra"][ns]["drive_state_changes"]))
    widths = [max(len(str(x[i])) for x in rows) for i in range(len(rows[0]))]
    return "\n".join("  ".join(str(v).ljust(w) if i == 0 else str(v).rjust(w)
                               for i, (v, w) in enumerate(zip(line, widths)))
                     for line in rows)


def run(seconds: float = 60.0, only: str | None = None, warmup: float = WARMUP,
        log: Any = None) -> dict[str, Any]:
    """The four runs (or ``only`` one), one after the other; ``log`` (default:
    stderr) gets the progress and the table."""
    if log is None:
        def log(text: str) -> None:
            print(text, file=sys.stderr, flush=True)
    results: dict[str, dict[str, Any]] = {}
    with tempfile.TemporaryDirectory(prefix="bench_bimanual_") as tmp:
        for kind in RUNS if only is None else (only,):
            results[kind] = measure(kind, seconds, warmup, Path(tmp), log)
    log(table(results))
    return {kind: r["figures"] for kind, r in results.items()}


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0,
                        help="steady-state window of each run [s] (default 60)")
    parser.add_argument("--warmup", type=float, default=WARMUP,
                        help="after every arm runs, before the window [s]")
    parser.add_argument("--only", choices=RUNS, help="one run only")
    parser.add_argument("--json", action="store_true", help="print only the JSON line")
    args = parser.parse_args(argv)
    if args.seconds <= 0 or args.warmup < 0:
        parser.error("--seconds must be > 0 and --warmup >= 0")
    signal.signal(signal.SIGTERM, _unwinding)  # SIGTERM unwinds as Ctrl-C does
    signal.signal(signal.SIGINT, signal.default_int_handler)  # even if inherited ignored
    log = (lambda text: None) if args.json else (lambda text: print(text, flush=True))
    figures = run(args.seconds, args.only, args.warmup, log)
    print(json.dumps({"bimanual": figures}), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
