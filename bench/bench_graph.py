"""One arm's graph in one process against the emulators (``exo bringup --emulate``).

For each control period: the share of SYNC cycles without a complete set of
joint states ("missed"), and the latency from a joint state's stamp (taken
by ``joint_can`` when the cycle's TPDOs are in) to the arrival of the
admittance reference computed from it (fusion + admittance) and to the
arrival of the torque command (PD bridge), in the same process [ms]. The
one-process-per-node variant is not measured (the emulated drives would
need python-can-remote between processes). The last line printed is JSON.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from exo_bringup.bringup import ArmGraph

CONFIG = Path(__file__).resolve().parents[1] / "config" / "config_a.yaml"


def measure(period: float, seconds: float) -> dict[str, float]:
    graph = ArmGraph(CONFIG, namespace="bench", period=period)
    latency: dict[str, list[float]] = {"reference": [], "command": []}
    probe = Node("probe", context=graph.context, namespace="bench")
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)

    def record(kind: str):
        def callback(msg: JointState) -> None:
            stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
            latency[kind].append(time.time() - stamp)
        return callback

    probe.create_subscription(JointState, "admittance/reference", record("reference"), qos)
    probe.create_subscription(JointState, "joint_commands", record("command"), qos)
    graph.executor.add_node(probe)
    try:
        graph.spin_for(1.0)
        graph.apply_wrench("wrist", [2.0, 0.0, 0.0, 0.0, 0.03, 0.0])
        master = graph.node("joint_can").master
        c0, t0 = master.cycles, time.monotonic()
        for v in latency.values():
            v.clear()
        graph.spin_for(seconds)
        cycles, elapsed = master.cycles - c0, time.monotonic() - t0
    finally:
        graph.executor.remove_node(probe)
        probe.destroy_node()
        graph.close()
    out = {"period_ms": period * 1e3, "missed_cycles": max(0.0, 1 - cycles * period / elapsed)}
    for kind, values in latency.items():
        ms = np.array(values) * 1e3
        out[f"{kind}s_per_s"] = ms.size / elapsed
        out[f"{kind}_latency_ms_median"] = float(np.median(ms)) if ms.size else float("nan")
        out[f"{kind}_latency_ms_p99"] = float(np.percentile(ms, 99)) if ms.size else float("nan")
    return out


def run(seconds: float = 10.0) -> dict:
    figures = {f"single_process_{int(p * 1e3)}ms": measure(p, seconds) for p in (0.001, 0.004)}
    for name, value in figures.items():
        print(f"{name}: " + ", ".join(f"{k} {v:.3g}" for k, v in value.items()))
    return figures


if __name__ == "__main__":
    print(json.dumps(run()))
