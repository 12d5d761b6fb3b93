"""One arm's graph started as separate processes, as ``ros2 run`` starts them (the
console scripts, against the twin), :data:`STARTS` times in a row: every time, every
node must hear every configured input within :data:`CONNECT_TIMEOUT`.

"Heard" is what the nodes say in their diagnostics (``inputs/never_heard`` empty):
each ``ft_<sensor>`` its Net F/T box, ``fusion`` ``joint_states`` and every
configured sensor's ``ft/<sensor>/wrench``, ``admittance`` ``fusion/joint_torques``
and ``joint_states``, ``pd_bridge`` ``admittance/reference`` and ``joint_states``.
``joint_can`` does not report its input (``joint_commands``); its output is in every
other node's. Should a watchdog latch the fusion's safe state after it heard all its
inputs, ``fusion/joint_torques`` and ``admittance/reference`` carry nothing: then only
their publishers need to be matched, and the stop is printed. The deadline is generous (a shared 2-core machine): no timing is
asserted, the connect times are printed (``-s``) and recorded as properties.
"""

from __future__ import annotations

import os
import signal
import statistics
import time
from pathlib import Path
from typing import Any

from conftest import CONFIG, free_port_base
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.qos import QoSProfile, ReliabilityPolicy
from ros_processes import Probe, Process, console_script

from exo_bringup.launch_plan import ArmPlan, arm_plan
from exo_bringup.twin import TwinProcess
from exo_fusion.inputs import never_heard_of

#: Starts in a row.
STARTS = int(os.environ.get("EXO_CONNECT_STARTS", "20"))
#: [s] from the processes' start until every node has heard all its inputs.
CONNECT_TIMEOUT = 30.0
#: [s] for a node to end on SIGINT.
STOP_TIMEOUT = 10.0
#: Configuration A: three F/T nodes, the set of the reported failures.
PARAMS = CONFIG / "config_a.yaml"
NAMESPACE = "connects"
#: The nodes that report their inputs (joint_can does not).
NOT_REPORTING = ("joint_can",)
#: The inputs that only flow while the fusion runs (its Γ̂, and the reference from it).
DOWNSTREAM = {"admittance": "fusion/joint_torques", "pd_bridge": "admittance/reference"}
#: This test is about connecting, not about the watchdogs of seven Python processes at
#: 1 kHz on a shared 2-core machine: wider margins, so that a scheduling stall after the
#: start does not latch the safe state (which silences fusion/joint_torques and
#: admittance/reference, the downstream inputs). With the launch's own margins (fusion
#: 0.2 s, joint_can 0.5 s) joint_can's cycle_timeout stopped 2 of 20 starts here.
MARGIN = """\
/**/fusion:
  ros__parameters:
    sensor_timeout: 1.0
/**/joint_can:
  ros__parameters:
    cycle_timeout: 2.0
    heartbeat_timeout: 2.0
"""


class Watch:
    """The newest never-heard list of each node of one start, from ``diagnostics``."""

    def __init__(self, probe: Probe, namespace: str) -> None:
        self.never: dict[str, tuple[str, ...]] = {}
        self.values: dict[str, dict[str, str]] = {}
        self.messages: dict[str, str] = {}
        self.heard_at: dict[str, float] = {}  # [s] time.monotonic() when all were heard
        self.since_ns = 0  # messages stamped before this [ns, wall clock] are a past start's
        probe.node.create_subscription(
            DiagnosticArray, f"/{namespace}/diagnostics", self._on_diagnostics,
            QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))

    def reset(self) -> None:
        self.never.clear()
        self.values.clear()
        self.messages.clear()
        self.heard_at.clear()
        self.since_ns = time.time_ns()

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        if msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec < self.since_ns:
            return
        for status in msg.status:
            values = {kv.key: kv.value for kv in status.values}
            missing = never_heard_of(values)
            if missing is None:
                continue
            node = status.name.split(":")[0]
            self.never[node], self.values[node] = missing, values
            self.messages[node] = status.message
            if not missing:
                self.heard_at.setdefault(node, time.monotonic())

    @property
    def fusion_stopped(self) -> bool:
        """The fusion is in the safe state: it sends no Γ̂, so nothing downstream flows."""
        return self.messages.get("fusion", "").startswith("SAFE STATE")

    def matched(self, node: str) -> bool:
        """Every input ``node`` never heard from has a matched publisher (connected,
        but the publisher sends nothing)."""
        values = self.values.get(node, {})
        return all(int(values.get(f"input/{topic}/publishers", "0")) > 0
                   for topic in self.never.get(node, ("?",)))

    def connected(self, nodes: list[str]) -> bool:
        """Every node heard all its inputs; downstream of a stopped fusion (a watchdog's
        safe state, reported), ``fusion/joint_torques`` and ``admittance/reference``
        only need their publisher matched."""
        return all(self.never.get(n) == () or (
            n in DOWNSTREAM and n in self.never  # a node not heard yet is not connected
            and self.fusion_stopped and self.never.get("fusion") == ()
            and set(self.never[n]) <= set(DOWNSTREAM.values()) and self.matched(n))
            for n in nodes)

    def describe(self, nodes: list[str]) -> str:
        """What each node still misses, with its subscriptions' publisher counts."""
        lines = []
        for n in nodes:
            if n not in self.never:
                lines.append(f"{n}: no diagnostics heard")
            elif self.never[n]:
                pubs = {k: v for k, v in self.values[n].items() if k.endswith("/publishers")}
                lines.append(f"{n}: never heard from {', '.join(self.never[n])} {pubs}")
        if lines and "fusion" in self.messages:  # a stop upstream silences what follows it
            lines.append(f"(fusion says: {self.messages['fusion']})")
        return "; ".join(lines)


def _start_nodes(plan: ArmPlan, overrides: list[Path], env: dict[str, str]
                 ) -> dict[str, Process]:
    """Every node process at once (as separate terminals' ``ros2 run`` would), with the
    plan's arguments and then each of ``overrides`` (parameter files)."""
    procs: dict[str, Process] = {}
    try:
        for spec in plan.nodes:
            cmd = console_script(spec.package, spec.executable) + plan.ros_arguments(
                spec, overrides[0])
            for extra in overrides[1:]:
                cmd += ["--params-file", str(extra)]
            procs[spec.name or spec.executable] = Process(cmd, env=env)
    except BaseException:
        _stop(procs)
        raise
    return procs


def _stop(procs: dict[str, Process]) -> dict[str, int | str]:
    """SIGINT to all, then wait for each: the exit statuses, ``"hung"`` for one killed
    after :data:`STOP_TIMEOUT` (clean stops are test_signals.py's; here only reported)."""
    sent = {}
    for name, p in procs.items():
        if p.running():
            sent[name] = p.send(signal.SIGINT)
    codes: dict[str, int | str] = {}
    for name, p in procs.items():
        try:
            codes[name] = p.wait(sent.get(name), timeout=STOP_TIMEOUT)
        except AssertionError:  # killed by wait(): a hang at shutdown, not a connect failure
            codes[name] = "hung"
        finally:
            p.close()
    return codes


def _one_start(i: int, plan: ArmPlan, overrides: list[Path], env: dict[str, str],
               probe: Probe, watch: Watch, nodes: list[str]) -> dict[str, Any]:
    watch.reset()
    t0 = time.monotonic()
    procs = _start_nodes(plan, overrides, env)
    try:
        deadline = t0 + CONNECT_TIMEOUT
        while not watch.connected(nodes) and time.monotonic() < deadline:
            probe.executor.spin_once(timeout_sec=0.02)
            dead = {n: p.proc.returncode for n, p in procs.items() if not p.running()}
            assert not dead, (f"start {i}: {dead} exited:\n" + "\n".join(
                f"{n}: {procs[n].stderr[-2000:]}" for n in dead))
        connected = watch.connected(nodes)
        stopped = watch.messages.get("fusion", "") if watch.fusion_stopped else ""
        missing = watch.describe(nodes)
        per_node = {n: round(watch.heard_at[n] - t0, 2) for n in nodes if n in watch.heard_at}
    finally:
        stopping = time.monotonic()
        codes = _stop(procs)
    return {"start": i, "connected": connected, "seconds": max(per_node.values(), default=None),
            "per_node": per_node, "missing": missing, "codes": codes, "stopped": stopped,
            "stop_seconds": round(time.monotonic() - stopping, 2)}


def test_the_separate_process_graph_connects_every_time(tmp_path, record_property):
    plan = arm_plan(PARAMS, NAMESPACE, emulate=True, port_base=free_port_base())
    margin = tmp_path / "margin.yaml"
    margin.write_text(MARGIN, encoding="utf-8")
    overrides = [plan.write_overrides(tmp_path / "overrides.yaml"), margin]
    env = dict(os.environ, PYTHONUNBUFFERED="1", ROS_LOG_DIR=str(tmp_path / "ros"))
    nodes = [n for n in plan.node_names if n not in NOT_REPORTING]
    started = time.monotonic()
    results = []
    # One twin for every start: the robot stays on while its stack is started again.
    with TwinProcess(plan.params, plan.namespace, port_base=plan.port_base, env=env) as twin, \
            Probe("connects_probe") as probe:
        watch = Watch(probe, plan.namespace)
        for i in range(STARTS):
            results.append(_one_start(i, plan, overrides, env, probe, watch, nodes))
        twin.stop()
    total = time.monotonic() - started
    times = [r["seconds"] for r in results if r["connected"]]
    summary = (f"graph connects: {len(times)} of {STARTS} starts within {CONNECT_TIMEOUT:g} s; "
               f"connect time median {statistics.median(times):.2f} s, max {max(times):.2f} s; "
               f"total {total:.1f} s" if times else f"graph connects: 0 of {STARTS} starts")
    print("\n" + summary)
    for r in results:
        print(f"  start {r['start']}: {r['seconds']} s {r['per_node']}, "
              f"stopped in {r['stop_seconds']} s" + (
                  f"; fusion: {r['stopped']}" if r["stopped"] else ""))
    record_property("connect_seconds", [r["seconds"] for r in results])
    record_property("total_seconds", round(total, 1))
    record_property("fusion_safe_states", [r["stopped"] for r in results if r["stopped"]])
    failed = [r for r in results if not r["connected"]]
    assert not failed, summary + "\n" + "\n".join(
        f"start {r['start']}: {r['missing']}" for r in failed)
    unclean = [(r["start"], {n: c for n, c in r["codes"].items() if c})
               for r in results if any(r["codes"].values())]
    if unclean:  # reported, not failed: see _stop
        print(f"  not a clean stop on SIGINT (start, node: status): {unclean}")
    record_property("unclean_stops", unclean)
