"""One arm's nodes composed in one process, the control path run per SYNC (ros2_control's way).

The nodes are the same as when started one per process (``ft_<sensor>``,
``joint_can``, ``fusion``, ``admittance``, ``pd_bridge``: names,
parameters, services, topics, diagnostics), built with ``composed=True``:
they do not subscribe to each other. Instead the CAN master's complete
cycle (every drive's TPDO of SYNC k, in its receive thread) runs
:class:`~exo_bringup.cycle.ControlCycle` over the nodes' own stages:

1. each F/T node drains its socket (the newest sample, tared);
2. fusion, admittance, PD bridge, joint_can's limit (Procedure 1);
3. the RPDOs go out (the drives apply them at SYNC k+1);
4. then every node publishes its topics of the cycle (joint states, wrenches,
   Γ̂ and Γ_s, the reference, the command, events, ``safety/stop``).

The executor (main thread) serves parameters, services and the diagnostics
timers only; a parameter change is taken in at the start of the next cycle
(the stages' pending changes). Nothing of the 1 kHz path runs on it.

``ros2 run exo_bringup composed_arm --ros-args --params-file config/config_a.yaml -r __ns:=/right``
starts it (:func:`main`); ``exo bringup`` too, with the twin (:mod:`exo_bringup.twin`).
"""

from __future__ import annotations

import sys
import threading
from collections.abc import Mapping, Sequence
from typing import Any

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter

from exo_admittance.nodes import AdmittanceNode, PdBridgeNode
from exo_drivers.canopen_master import JointFeedback
from exo_drivers.errors import DriverError
from exo_drivers.executor import spin_until_shutdown
from exo_drivers.ft_sensor_node import FtSensorNode
from exo_drivers.joint_can_node import JointCanNode
from exo_fusion.fusion_node import FusionNode
from exo_fusion.sensors import FusionError

from .cycle import ControlCycle
from .realtime import apply_realtime, declare_realtime

#: Node parameter overrides: node key (``ft_upper``, ``joint_can``, ``fusion`` ...) -> values.
Overrides = Mapping[str, Sequence[tuple[str, Any]]]


class ComposedArm:
    """The nodes of one arm in one context, the control path driven by the CAN cycle.

    :param context: an initialised rclpy context (its arguments carry the parameter file).
    :param overrides: per node, parameter overrides (device addresses, ...).
    :raises FusionError, DriverError: for refused parameters or devices that do not answer.
    """

    def __init__(self, context: rclpy.Context, namespace: str | None = None,
                 overrides: Overrides | None = None) -> None:
        overrides = overrides or {}
        ns: dict[str, Any] = {"context": context}
        if namespace is not None:
            ns["namespace"] = namespace

        def over(name: str) -> list[Parameter]:
            return [Parameter(k, value=v) for k, v in overrides.get(name, ())]

        self.nodes: list[Node] = []
        self._lock = threading.Lock()
        self.cycles = 0
        self.errors = 0
        try:
            self.fusion = self._add(FusionNode(composed=True, parameter_overrides=over("fusion"),
                                               **ns))
            self.ft = {s: self._add(FtSensorNode(s, composed=True, parameter_overrides=[
                Parameter("sensor", value=s)] + over(f"ft_{s}"), **ns))
                for s in self.fusion.config.sensors}
            self.admittance = self._add(AdmittanceNode(
                composed=True, parameter_overrides=over("admittance"), **ns))
            self.pd = self._add(PdBridgeNode(composed=True, parameter_overrides=over("pd_bridge"),
                                             **ns))
            # Last: the drives start cycling as soon as the master is open (no command
            # until the hook is in: the master sends zero torque meanwhile).
            self.can = self._add(JointCanNode(composed=True,
                                              parameter_overrides=over("joint_can"), **ns))
            self.cycle = ControlCycle(self.fusion.stage, self.admittance.stage, self.pd.stage,
                                      self.can.stage, {s: n.stage for s, n in self.ft.items()})
            self._clock = self.can.get_clock()
            self._fresh = {s: False for s in self.ft}
            #: What the process asks of the interpreter and the OS (``realtime.*``).
            self.realtime = declare_realtime(self.can)
            self.can.cycle_hook = self._on_cycle
        except BaseException:
            self.close()
            raise

    def _add(self, node: Node) -> Any:
        self.nodes.append(node)
        return node

    def _on_cycle(self, fb: JointFeedback) -> None:
        """One control cycle, in the CAN receive thread of the bus that completed it."""
        with self._lock:  # buses without a socket keep a thread each: one cycle at a time
            try:
                self._cycle(fb)
            except Exception as exc:  # noqa: BLE001 - never kill the receive thread
                self.errors += 1  # a bug: the arm's torque goes off (latched until ~/reset)
                self.can.master.torque_off(f"control cycle failed: {exc!r}")

    def _cycle(self, fb: JointFeedback) -> None:
        now = self._clock.now()
        stamp = now.nanoseconds
        stamp_msg = now.to_msg()
        cycle, fresh = self.cycle, self._fresh
        for s, node in self.ft.items():  # 1. the newest sample of every box
            wrench = node.read()
            fresh[s] = wrench is not None
            if wrench is not None:
                cycle.sample_tared(s, stamp, wrench)
        torque = cycle.step(stamp, fb.position, fb.velocity)  # 2. Procedure 1
        self.can.master.command(torque)  # 3. the RPDOs, for SYNC k+1
        self.cycles += 1
        for s, node in self.ft.items():  # 4. what a person or a bag looks at
            if fresh[s]:
                node.publish_wrench(stamp_msg)
        self.fusion.publish_cycle(stamp_msg)
        if cycle.reference is not None:
            self.admittance.publish_reference(stamp_msg, cycle.reference)
        self.pd.publish_command(stamp_msg, torque)

    def close(self) -> None:
        """Torque off (the master's close), then destroy every node (idempotent)."""
        for node in reversed(self.nodes):
            node.destroy_node()
        self.nodes.clear()


def main(args: Sequence[str] | None = None) -> None:
    """Entry point of ``ros2 run exo_bringup composed_arm`` (the composed nodes of one arm)."""
    from rclpy.experimental import EventsExecutor

    context = rclpy.Context()
    rclpy.init(args=args, context=context)
    arm = None
    try:
        arm = ComposedArm(context)
        for message in apply_realtime(arm.realtime):
            arm.can.get_logger().info(message)
        executor = EventsExecutor(context=context)
        for node in arm.nodes:
            executor.add_node(node)
        spin_until_shutdown(executor, context)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (FusionError, DriverError) as exc:
        rclpy.logging.get_logger("composed_arm").fatal(str(exc))
        raise SystemExit(1) from exc
    finally:
        if arm is not None:
            arm.close()
        rclpy.try_shutdown(context=context)


__all__ = ["ComposedArm", "main"]

if __name__ == "__main__":
    main(sys.argv)
