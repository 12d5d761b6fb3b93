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
from .twin import TWIN_OVERRIDES, TwinProcess, twin_overrides  # noqa: F401 (re-exported)

#: Longest wait at start-up for the F/T sensors to tare themselves (tare_on_start) [s].
TARE_WAIT = 10.0


class ArmGraph:
    """The composed nodes of one arm (and its twin); :meth:`spin_for` runs the executor.

    :param params: ROS 2 parameter file (``config/config_a.yaml``...).
    :param emulate: start the twin as a process and point the drivers at it.
    :param twin: use a twin already running for ``namespace`` (and ``port_base``).
    :param realtime: apply the ``realtime.*`` parameters to this process.
    :param wait_tared: with ``tare_on_start``, return only once every sensor is tared
        (:meth:`wait_until_tared`; ``exo bringup`` waits itself, with its stop flag).
    :raises FusionError: for a refused parameter file.
    :raises DriverInitializationError: when the sensors do not tare within
        :data:`TARE_WAIT`.
    :raises TwinError: when the twin does not start.
    """

    def __init__(self, params: str | Path, *, namespace: str = "right", emulate: bool = True,
                 twin: bool = False, port_base: int | None = None,
                 context: rclpy.Context | None = None, realtime: bool = True,
                 wait_tared: bool = True) -> None:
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
            if wait_tared and self.arm.tare_on_start:
                self.wait_until_tared()
        except BaseException:
            self.close()
            raise

    def wait_until_tared(self, stop: Any = None) -> None:
        """Spin until every F/T sensor has tared itself (``tare_on_start``): a load
        applied before that would go into the bias.

        :param stop: a stop request (``StopOnSignals``): return when it is set.

        :raises DriverInitializationError: after :data:`TARE_WAIT` s without.
        """
        from exo_drivers.errors import DriverInitializationError

        cycle = self.arm.cycle
        deadline = time.monotonic() + TARE_WAIT
        while not cycle.ready and not (stop is not None and stop.is_set()):
            if time.monotonic() > deadline:
                missing = [s for s, st in cycle.ft.items() if not st.tared]
                raise DriverInitializationError(
                    f"tare_on_start: {', '.join(missing)} not tared within {TARE_WAIT} s "
                    f"(fewer than tare_samples samples: is the sensor streaming?)")
            self.spin_for(0.01)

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
    """``exo bringup``: run until SIGINT or SIGTERM (or for ``seconds``); then the
    torque off, the nodes destroyed, the twin stopped. Returns 0 (also on a signal).

    A signal only sets a flag while the executor spins (a ``KeyboardInterrupt``
    raised in a callback would be logged as FATAL, the stack left half-stopped);
    during start-up it interrupts (a twin or device that does not answer).

    :raises FusionError, DriverError, TwinError: for a refused start-up.
    """
    from exo_core.shutdown import StopOnSignals

    with StopOnSignals() as stop:
        try:
            graph = ArmGraph(params, namespace=namespace, emulate=emulate, twin=twin,
                             port_base=port_base, wait_tared=False)
        except KeyboardInterrupt:
            return 0  # stopped during start-up: ArmGraph has cleaned up
        stop.arm()  # the executor spins from here on: a signal only sets the flag
        try:
            if graph.arm.tare_on_start:
                graph.wait_until_tared(stop)
                if stop.is_set():
                    return 0
            against = " against its twin (a process of its own)" if emulate else (
                " against a running twin" if twin else "")
            print(f"exo bringup: /{namespace} running "
                  f"({', '.join(n.get_name() for n in graph.nodes)}){against}; Ctrl-C stops",
                  flush=True)
            for line in graph.realtime:
                print(f"exo bringup: {line}", flush=True)
            deadline = None if seconds is None else time.monotonic() + seconds
            while graph.context.ok() and not stop.is_set():
                left = 0.1 if deadline is None else min(0.1, deadline - time.monotonic())
                if left <= 0:
                    break
                graph.spin_for(left)
        finally:
            graph.close()
    return 0
