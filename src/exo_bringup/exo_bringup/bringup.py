"""One arm's whole graph in one process on one EventsExecutor (``exo bringup``).

Nodes: ``ft_upper``/``ft_lower``/``ft_wrist``, ``joint_can``, ``fusion``,
``admittance``, ``pd_bridge``, all under one namespace and loaded from one
parameter file. With ``emulate``, Net F/T emulators on 127.0.0.1 and CiA 402
drives on one in-process virtual CAN bus stand in for the hardware, with a
:class:`~exo_bringup.plant.JointPlant` behind the drives, so the arm moves
when a wrench is applied to an emulated sensor (:meth:`ArmGraph.apply_wrench`).
"""

from __future__ import annotations

import time
import uuid
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import rclpy
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter

from exo_admittance.nodes import AdmittanceNode, PdBridgeNode
from exo_drivers.cia402 import JointScaling
from exo_drivers.cia402_emulator import EmulatedDriveBus
from exo_drivers.ft_sensor_node import FtSensorNode
from exo_drivers.joint_can_node import PARAMETERS as CAN_PARAMETERS
from exo_drivers.joint_can_node import JointCanNode
from exo_drivers.netft_emulator import NetFTEmulator
from exo_fusion.fusion_node import FusionNode
from exo_fusion.kinematics import ArmKinematics
from exo_fusion.params import load_config

from .plant import JointPlant

SENSORS = ("upper", "lower", "wrist")
EMULATED_PERIOD = 0.004  # [s] control period of an emulated arm (all in one process)


def emulated_overrides(period: float, sample_period: float) -> dict[str, list[tuple[str, Any]]]:
    """Parameter overrides of an emulated arm's nodes (``ft``, ``joint_can``, ``fusion``,
    ``admittance``, ``pd_bridge``), device addresses and channels aside; shared by
    :class:`ArmGraph` and the one-process-per-node benchmark.

    :param period: the emulated arm's control period [s].
    :param sample_period: the parameter file's (the loop's period is overridden when they differ).
    """
    loop = [("sample_period", period)] if period != sample_period else []
    return {
        "ft": [("publish_rate", 1.0 / period)],
        # In-process timing stalls of a shared machine are not hardware faults.
        "joint_can": [("cycle_timeout", 1.0), ("heartbeat_timeout", 2.0),
                      ("sync_period", period), ("command_timeout", 10 * period)],
        # Samples may be late without a sensor being faulty; the emulators stream exact
        # constants (no noise), which is not a frozen sensor here.
        "fusion": loop + [("sensor_timeout", max(0.25, 25 * period)), ("freeze_samples", 0)],
        "admittance": loop,
        # The emulated JointPlant is weightless: no gravity feed-forward; the hold goes
        # out before joint_can's command_timeout.
        "pd_bridge": [("input_timeout", 5 * period), ("gravity_compensation", False)],
    }


class ArmGraph:
    """The nodes (and emulators) of one arm; :meth:`spin_for` runs them.

    :param params: ROS 2 parameter file (``config/config_a.yaml``...).
    :param emulate: start the device emulators and point the drivers at them.
    :raises FusionError: for a refused parameter file.
    """

    def __init__(self, params: str | Path, *, namespace: str = "right", emulate: bool = True,
                 period: float | None = None, context: rclpy.Context | None = None) -> None:
        self.config = load_config(params)  # refuse a bad file before anything starts
        # All of an emulated arm shares one Python process (and its GIL): by default it
        # runs at 250 Hz, with every period-dependent parameter scaled to match.
        self.period = period if period is not None else (
            EMULATED_PERIOD if emulate else self.config.sample_period)
        self.context = context or rclpy.Context()
        if not self.context.ok():
            rclpy.init(context=self.context, args=["--ros-args", "--params-file", str(params)])
        self.namespace = namespace
        self.boxes: dict[str, NetFTEmulator] = {}
        self.drive_bus: EmulatedDriveBus | None = None
        self.plant: JointPlant | None = None
        self.nodes: list[Node] = []
        try:
            self._start(emulate)
        except BaseException:
            self.close()
            raise
        self.executor = EventsExecutor(context=self.context)
        for node in self.nodes:
            self.executor.add_node(node)

    def _start(self, emulate: bool) -> None:
        ns = {"context": self.context, "namespace": self.namespace}
        shared = emulated_overrides(self.period, self.config.sample_period) if emulate else {}
        over = {name: [Parameter(k, value=v) for k, v in shared.get(name, [])]
                for name in ("ft", "joint_can", "fusion", "admittance", "pd_bridge")}
        can_overrides = over["joint_can"]
        ft_overrides: dict[str, list[Parameter]] = {s: list(over["ft"]) for s in SENSORS}
        if emulate:
            for s in self.config.sensors:
                # At the control rate: a faster box only makes each poll drain stale datagrams.
                box = NetFTEmulator(rate=1.0 / self.period, records_per_packet=1)
                self.boxes[s] = box.__enter__()
                ft_overrides[s] += [Parameter("address", value=box.address[0]),
                                    Parameter("port", value=box.address[1])]
            channel = f"exo-bringup-{uuid.uuid4().hex[:8]}"
            ids = CAN_PARAMETERS["node_ids"][0]
            self.drive_bus = EmulatedDriveBus(channel, list(ids))
            scaling = JointScaling(CAN_PARAMETERS["counts_per_rad"][0][0], 1.0,
                                   CAN_PARAMETERS["gear_ratio"][0][0])
            arm = ArmKinematics()
            self.plant = JointPlant(self.period, lower=arm.lower_limits, upper=arm.upper_limits)
            for j, nid in enumerate(ids):
                self.plant.connect(self.drive_bus.drives[nid], j, scaling)
            # One virtual bus (no wire: its load is only reported).
            can_overrides += [Parameter("can_interface", value="virtual"),
                              Parameter("can_channel", value=channel)]
        for s in self.config.sensors:
            self.nodes.append(FtSensorNode(s, parameter_overrides=ft_overrides[s], **ns))
        self.nodes.append(JointCanNode(parameter_overrides=can_overrides, **ns))
        self.nodes.append(FusionNode(parameter_overrides=over["fusion"], **ns))
        self.nodes.append(AdmittanceNode(parameter_overrides=over["admittance"], **ns))
        self.nodes.append(PdBridgeNode(parameter_overrides=over["pd_bridge"], **ns))

    def node(self, name: str) -> Node:
        return next(n for n in self.nodes if n.get_name() == name)

    def apply_wrench(self, sensor: str, wrench: Sequence[float]) -> None:
        """Set an emulated sensor's wrench [N, N·m] (in its sensor frame)."""
        self.boxes[sensor].set_wrench(wrench)

    def spin_for(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while self.context.ok() and time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.01)

    def close(self) -> None:
        for node in reversed(self.nodes):
            node.destroy_node()
        self.nodes.clear()
        if self.drive_bus is not None:
            self.drive_bus.close()
        for box in self.boxes.values():
            box.__exit__(None, None, None)
        rclpy.try_shutdown(context=self.context)


def run(params: str, namespace: str, emulate: bool, seconds: float | None) -> int:
    """``exo bringup``: run until Ctrl-C (or for ``seconds``)."""
    graph = ArmGraph(params, namespace=namespace, emulate=emulate)
    try:
        print(f"exo bringup: /{namespace} running ({', '.join(n.get_name() for n in graph.nodes)})"
              f"{' against emulators' if emulate else ''}; Ctrl-C stops", flush=True)
        if seconds is None:
            while graph.context.ok():
                graph.spin_for(1.0)
        else:
            graph.spin_for(seconds)
    except KeyboardInterrupt:
        pass
    finally:
        graph.close()
    return 0

