"""One arm's composed nodes in one process, and the robot or its twin (``exo bringup``).

Nodes: ``ft_<sensor>`` of the file's sensors, ``joint_can``, ``fusion``,
``admittance``, ``pd_bridge``, under one namespace, loaded from one
parameter file, composed (:class:`~exo_bringup.composed.ComposedArm`): the
control path runs per SYNC in the CAN cycle, the executor serves
parameters, services and diagnostics. With ``emulate`` the robot's twin
(:mod:`exo_bringup.twin`: Net F/T boxes on 127.0.0.1, seven CiA 402 drives
and a joint plant behind a CAN transport) runs as a process of its own and
is stopped with the bringup; with ``twin`` a twin already running for the
same namespace is used; otherwise the parameter file's devices.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import rclpy
from rclpy.experimental import EventsExecutor
from rclpy.node import Node

from exo_fusion.params import load_config

from .composed import ComposedArm
from .realtime import apply_realtime
from .twin import TwinProcess, host_overrides, twin_addresses

SENSORS = ("upper", "lower", "wrist")

#: Overrides of an arm against the twin, besides the devices' addresses: the twin's
#: plant is weightless (no gravity feed-forward) and its boxes stream exact constants
#: (not a frozen sensor). The twin is a Python process on a shared machine, not a
#: real-time robot: a stall of its clock delays the SYNC and the F/T datagrams alike,
#: and the first cycle after it may be complete before a box's datagram is in, so the
#: watchdogs get the margin of such stalls (a robot keeps the defaults: 5 ms, 0.1 s).
TWIN_OVERRIDES: dict[str, list[tuple[str, Any]]] = {
    "pd_bridge": [("gravity_compensation", False)],
    "fusion": [("freeze_samples", 0), ("sensor_timeout", 0.05)],
    "joint_can": [("cycle_timeout", 0.5), ("heartbeat_timeout", 1.0)],
}


def twin_overrides(namespace: str, port_base: int | None = None
                   ) -> dict[str, list[tuple[str, Any]]]:
    """Every node's overrides to run against the twin of ``namespace``."""
    out = {k: list(v) for k, v in host_overrides(twin_addresses(namespace, port_base)).items()}
    for node, values in TWIN_OVERRIDES.items():
        out.setdefault(node, []).extend(values)
    return out


class ArmGraph:
    """The composed nodes of one arm (and its twin); :meth:`spin_for` runs the executor.

    :param params: ROS 2 parameter file (``config/config_a.yaml``...).
    :param emulate: start the twin as a process and point the drivers at it.
    :param twin: use a twin already running for ``namespace`` (and ``port_base``).
    :param realtime: apply the ``realtime.*`` parameters to this process.
    :raises FusionError: for a refused parameter file.
    :raises TwinError: when the twin does not start.
    """

    def __init__(self, params: str | Path, *, namespace: str = "right", emulate: bool = True,
                 twin: bool = False, port_base: int | None = None,
                 context: rclpy.Context | None = None, realtime: bool = True) -> None:
        self.config = load_config(params)  # refuse a bad file before anything starts
        self.namespace = namespace
        self.twin: TwinProcess | None = None
        self.arm: ComposedArm | None = None
        self.context = context or rclpy.Context()
        self.executor: Any = None
        try:
            if emulate:
                self.twin = TwinProcess(params, namespace, port_base=port_base)
                self.twin.start()
            overrides = twin_overrides(namespace, port_base) if emulate or twin else {}
            if not self.context.ok():
                rclpy.init(context=self.context,
                           args=["--ros-args", "--params-file", str(params)])
            self.arm = ComposedArm(self.context, namespace, overrides)
            # The realtime.* parameters of joint_can: what was done, one line each.
            self.realtime = apply_realtime(self.arm.realtime) if realtime else []
            self.executor = EventsExecutor(context=self.context)
            for node in self.arm.nodes:
                self.executor.add_node(node)
        except BaseException:
            self.close()
            raise

    @property
    def nodes(self) -> list[Node]:
        return self.arm.nodes if self.arm is not None else []

    def node(self, name: str) -> Any:
        return next(n for n in self.nodes if n.get_name() == name)

    def apply_wrench(self, sensor: str, wrench: Sequence[float]) -> None:
        """Set an emulated sensor's wrench [N, N·m] (in its sensor frame).

        :raises TwinError: without a twin of this bringup's own.
        """
        if self.twin is None:
            from .twin import TwinError

            raise TwinError("apply_wrench needs the bringup's own twin (emulate=True)")
        self.twin.set_wrench(sensor, wrench)

    def spin_for(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while self.context.ok() and time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=min(0.05, max(deadline - time.monotonic(),
                                                              0.0)))

    def close(self) -> dict[str, Any] | None:
        """Stop the nodes (torque off first), then the twin.

        :returns: the twin's summary (its JSON), if it ran one.
        """
        if self.executor is not None:
            self.executor.shutdown()
            self.executor = None
        if self.arm is not None:
            self.arm.close()
            self.arm = None
        rclpy.try_shutdown(context=self.context)
        summary = None
        if self.twin is not None:
            try:
                summary = self.twin.stop()
            finally:
                self.twin.close()
                self.twin = None
        return summary


def run(params: str, namespace: str, emulate: bool, seconds: float | None,
        twin: bool = False, port_base: int | None = None) -> int:
    """``exo bringup``: run until Ctrl-C or SIGTERM (or for ``seconds``)."""
    import signal

    signal.signal(signal.SIGTERM, signal.default_int_handler)  # SIGTERM: as Ctrl-C
    graph = ArmGraph(params, namespace=namespace, emulate=emulate, twin=twin,
                     port_base=port_base)
    try:
        against = " against its twin (a process of its own)" if emulate else (
            " against a running twin" if twin else "")
        print(f"exo bringup: /{namespace} running ({', '.join(n.get_name() for n in graph.nodes)})"
              f"{against}; Ctrl-C stops", flush=True)
        for line in graph.realtime:
            print(f"exo bringup: {line}", flush=True)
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
