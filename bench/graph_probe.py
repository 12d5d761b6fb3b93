"""The probe of ``bench_graph_procs.py`` (one arm's nodes, one process per node, over topics).

A node in the benchmark's process that measures, for a control period:

* ``missed_cycles``: share of the SYNC cycles (``elapsed / period``) whose
  joint state never reached the probe (joint-state arrival rate against the
  SYNC rate);
* ``missed_slots``: share of the SYNC cycles without a torque command back
  within one period of the cycle's joint state (the loop missed its slot);
* ``never_heard`` (in :mod:`bench_graph_procs`' figures): per node, the inputs its
  last diagnostics name as never heard from (``inputs/never_heard``), at the end of
  the window (none: every node connected);
* the latency from a joint state's stamp (taken by ``joint_can`` when the
  cycle's TPDOs are in) to the arrival of the admittance reference computed
  from it (fusion + admittance) and of the torque command (PD bridge) [ms].

(The one-process graph it was first written for is gone: the composed arm
runs the cycle per SYNC, measured by ``bench_cycle.py``.)
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from exo_fusion.inputs import never_heard_of

CONFIG = Path(__file__).resolve().parents[1] / "config" / "config_a.yaml"
WRENCH = (2.0, 0.0, 0.0, 0.0, 0.03, 0.0)  # [N, N·m] on the wrist sensor: the arm moves
CLOCK_TICKS = os.sysconf("SC_CLK_TCK")


def cpu_seconds(pid: int | str = "self") -> float:
    """utime + stime of a process [s] (``/proc/<pid>/stat``; psutil is not installed)."""
    with open(f"/proc/{pid}/stat") as f:
        stat = f.read()
    fields = stat[stat.rindex(")") + 2:].split()  # the command name may hold spaces
    return (int(fields[11]) + int(fields[12])) / CLOCK_TICKS


class Probe:
    """A node that counts joint states and times references and commands.

    Arrival is taken in the probe's callback (``time.time()``, the clock the
    stamps come from), so the probe's own executor delay is included.
    """

    def __init__(self, context: rclpy.Context, namespace: str, period: float) -> None:
        self.node = Node("probe", context=context, namespace=namespace)
        self.period = period
        self.latency: dict[str, list[float]] = {"reference": [], "command": []}
        self.joint_states = 0
        self.drive_cycles: list[tuple[float, int]] = []  # (monotonic [s], master cycles)
        self.ft_published: dict[str, list[tuple[float, int]]] = {}  # sensor -> (t, count)
        #: Per node, the inputs its newest diagnostics name as never heard from.
        self.never_heard: dict[str, tuple[str, ...]] = {}
        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        # Sensor-data QoS with a deep history: a late probe does not drop joint states.
        deep = QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT)
        self.node.create_subscription(JointState, "joint_states", self._on_joint_state, deep)
        self.node.create_subscription(JointState, "admittance/reference",
                                      self._recorder("reference"), reliable)
        self.node.create_subscription(JointState, "joint_commands",
                                      self._recorder("command"), reliable)
        self.node.create_subscription(DiagnosticArray, "diagnostics", self._on_diagnostics,
                                      reliable)
        self.t0 = time.monotonic()

    def _on_joint_state(self, msg: JointState) -> None:
        self.joint_states += 1

    def _recorder(self, kind: str):
        values = self.latency[kind]

        def callback(msg: JointState) -> None:
            stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
            values.append(time.time() - stamp)
        return callback

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        # joint_can reports its master's complete cycles, each ft_<sensor> its published
        # wrenches, once per diagnostics_period.
        for status in msg.status:
            values = {kv.key: kv.value for kv in status.values}
            missing = never_heard_of(values)
            if missing is not None:
                self.never_heard[status.name.split(":")[0]] = missing
            if status.name.endswith("joint_can: arm") and "cycles" in values:
                self.drive_cycles.append((time.monotonic(), int(values["cycles"])))
            elif status.name.endswith(": Net F/T") and "published" in values:
                sensor = status.name.split(":")[0].removeprefix("ft_")
                self.ft_published.setdefault(sensor, []).append(
                    (time.monotonic(), int(values["published"])))

    def reset(self) -> None:
        """Start the measurement window."""
        for values in self.latency.values():
            values.clear()
        self.joint_states = 0
        self.drive_cycles.clear()
        self.ft_published.clear()
        self.t0 = time.monotonic()

    def figures(self, elapsed: float) -> dict[str, float]:
        """The window's figures (see the module docstring)."""
        slots = elapsed / self.period
        out = {"period_ms": self.period * 1e3,
               "joint_states_per_s": self.joint_states / elapsed,
               "missed_cycles": max(0.0, 1 - self.joint_states / slots)}
        # From the diagnostics, where there are two reports in the window.
        if len(self.drive_cycles) >= 2:
            out["drive_missed_cycles"] = self._missed(self.drive_cycles)
        ft = [self._missed(reports) for reports in self.ft_published.values() if len(reports) >= 2]
        if ft:
            out["ft_missed_samples"] = max(ft)
        in_time = sum(1 for v in self.latency["command"] if v <= self.period)
        out["missed_slots"] = max(0.0, 1 - in_time / slots)
        for kind, values in self.latency.items():
            ms = np.array(values) * 1e3
            nan = float("nan")
            out[f"{kind}s_per_s"] = ms.size / elapsed
            out[f"{kind}_latency_ms_median"] = float(np.median(ms)) if ms.size else nan
            out[f"{kind}_latency_ms_p99"] = float(np.percentile(ms, 99)) if ms.size else nan
        return out

    def _missed(self, reports: list[tuple[float, int]]) -> float:
        """1 - (counted per period) between the first and the last report."""
        (t0, c0), (t1, c1) = reports[0], reports[-1]
        return max(0.0, 1 - (c1 - c0) * self.period / (t1 - t0))

    def destroy(self) -> None:
        self.node.destroy_node()


def print_figures(figures: dict[str, dict]) -> None:
    for name, value in figures.items():
        print(f"{name}: " + ", ".join(f"{k} {v:.3g}" for k, v in value.items()
                                      if isinstance(v, float)), flush=True)
