"""One arm's nodes composed in one process, the control path run per SYNC (ros2_control's way).

The nodes are the same as when started one per process (``ft_<sensor>`` of
each active F/T sensor, ``joint_can``, ``fusion``, ``admittance``, ``pd_bridge``: names,
parameters, services, topics, diagnostics), built with ``composed=True``:
they do not subscribe to each other. Instead the CAN master's complete
cycle (every drive's TPDO of SYNC k, in its receive thread) runs
:class:`~exo_bringup.cycle.ControlCycle` over the nodes' own stages:

1. each F/T node drains its socket (the newest sample, tared); a joint torque
   sensor's reading is its drive's torque actual in the cycle's feedback;
2. fusion, admittance, PD bridge, joint_can's limit (Procedure 1);
3. the RPDOs go out (the drives apply them at SYNC k+1), before any publish;
4. then every node publishes its topics of the cycle: ``fusion/joint_torques``
   (Γ̂), ``joint_commands``, ``joint_states``, events and ``safety/stop`` every
   cycle; the observation topics (``ft/<sensor>/wrench``,
   ``fusion/sensor_torques/<sensor>``, ``admittance/reference``) every
   ``observation_decimation``-th cycle (10 by default: 100 Hz at a 1 ms SYNC;
   with ``use_sim_time`` every cycle, as the lock-step simulation reads each
   period's), those of ``observation_topics`` (default all three).
   ``joint_commands`` is the last of a cycle's messages before
   ``joint_states``.

The cycle's messages are built once and filled in place (one stamp object for
the cycle, numpy views on the messages' arrays): no message or list is built
per cycle on the 1 kHz path.

Until every F/T node is tared (its ``~/tare``; with ``tare_on_start``, by
itself once its tare buffer is full) the cycle only holds the arm where it is
(:attr:`~exo_bringup.cycle.ControlCycle.ready`); so it does, too, until every
drive reports Operation Enabled (at the start and while joint_can's reset
walks them back up: the brakes carry any push, which eq. 15 must not integrate).

With ``use_sim_time`` and ``sim_clock_wait`` > 0 (the simulation's lock-step
graph, :mod:`exo_sim.graph`) each cycle waits up to that long for ``/clock``
to move past the previous cycle's stamp: the simulation publishes the
period's time before its SYNC, and the SYNC (UDP) overtakes the clock (DDS).

The executor (main thread) serves parameters, services and the diagnostics
timers only; a parameter change is taken in at the start of the next cycle
(the stages' pending changes). Nothing of the 1 kHz path runs on it.

``ros2 run exo_bringup composed_arm --ros-args --params-file config/config_a.yaml -r __ns:=/right``
starts it (:func:`main`); ``exo bringup`` too, with the twin (:mod:`exo_bringup.twin`).
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Mapping, Sequence
from typing import Any

import rclpy
from builtin_interfaces.msg import Time as TimeMsg
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState

from exo_admittance.admittance import AdmittanceError
from exo_admittance.nodes import AdmittanceNode, PdBridgeNode
from exo_core.executor import EXECUTOR_SHUTDOWN, spin_until_shutdown, watched_end
from exo_core.messages import filled_view
from exo_core.names import ft_node
from exo_core.params import Param, Table
from exo_core.ros import declare_table
from exo_core.shutdown import StopOnSignals
from exo_core.topics import COMPOSED_READY
from exo_drivers.canopen_master import JointFeedback
from exo_drivers.errors import DriverError
from exo_drivers.ft_sensor_node import FtSensorNode
from exo_drivers.joint_can_node import JointCanNode
from exo_fusion.fusion_node import FusionNode
from exo_fusion.sensors import FusionError

from .cycle import ControlCycle
from .realtime import apply_realtime, declare_realtime, quiet_start

#: The observation topics' kinds (``observation_topics``).
OBSERVATIONS = ("wrench", "sensor_torques", "reference")
#: Node parameter overrides: node key (``ft_upper``, ``joint_can``, ``fusion`` ...) -> values.
Overrides = Mapping[str, Sequence[tuple[str, Any]]]
#: The composed arm's own parameters (declared on ``joint_can``).
PARAMETERS: Table = {
    "tare_on_start": Param(False, "Tare each F/T sensor by itself once its tare buffer is full "
                           "(tare_samples) at start-up. Only with the arm at rest and the cuffs "
                           "unloaded; until every sensor is tared the drives only hold the arm.",
                           read_only=True),
    "sim_clock_wait": Param(0.0, "With use_sim_time, the longest wait of a cycle for /clock "
                            "to move past the previous cycle's stamp [s, wall]: the lock-step "
                            "simulation sends each period's /clock before its SYNC. 0: no "
                            "wait (a bag's or a free-running simulator's clock).",
                            read_only=True, bounds=(0.0, 60.0)),
    "observation_decimation": Param(10, "Publish the observation topics (ft/<sensor>/wrench, "
                                    "fusion/sensor_torques/<sensor>, admittance/reference) "
                                    "every this many control cycles (1: every cycle; a wrench "
                                    "goes out when its box's sample came in that cycle). "
                                    "joint_states, fusion/joint_torques and joint_commands go "
                                    "out every cycle. With use_sim_time every cycle publishes "
                                    "them all (the lock-step simulation reads each period's). "
                                    "Record with 1 to replay a bag's wrenches at the full rate.",
                                    read_only=True, bounds=(1, 1000)),
    "observation_topics": Param(list(OBSERVATIONS), "Which observation topics go out (on "
                                "the cycles of observation_decimation): wrench "
                                "(ft/<sensor>/wrench), sensor_torques "
                                "(fusion/sensor_torques/<sensor>), reference "
                                "(admittance/reference). The lock-step simulation asks for "
                                "the wrenches alone when it records no bag or time series "
                                "(each publish costs the 1 kHz cycle ~20-70 us).",
                                read_only=True, choices=OBSERVATIONS),
}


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
            config = self.fusion.config
            # An F/T node per active wrench sensor; a joint torque sensor's reading
            # comes with its drive's feedback (torque actual), in the joint state.
            self.ft = {s: self._add(FtSensorNode(s, composed=True, parameter_overrides=[
                Parameter("sensor", value=s)] + over(ft_node(s)), **ns))
                for s in config.arm.of_kind("wrench", config.sensors)}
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
            #: The drives' torque actual goes to the fusion (an arm with joint torque
            #: sensors); None: EXO-UL8's, whose drives' torque is no sensor's.
            self._with_effort = bool(self.fusion.stage.torque_sensors)
            #: Every drive is in Operation Enabled: until then the cycle holds, eq. 15
            #: idle (the brakes carry any push; a set without an F/T has no tare to wait
            #: for). Followed while no torque-off is latched (the start, the walk back up
            #: after joint_can's ~/reset); kept through a latched one (the drives' torque
            #: is off, the fusion's safe state holds the arm).
            self._released = False
            self._clock = self.can.get_clock()
            self._last_stamp = -1
            self._fresh = {s: False for s in self.ft}
            own = declare_table(self.can, PARAMETERS)
            self.tare_on_start = bool(own["tare_on_start"])
            sim_time = bool(self.can.get_parameter("use_sim_time").value)
            #: [s] wall: how long a cycle waits for /clock to move on (0: never).
            self.clock_wait = float(own["sim_clock_wait"]) if sim_time else 0.0
            #: Cycles per publication of the observation topics (1 with use_sim_time).
            self.observation_decimation = 1 if sim_time else int(own["observation_decimation"])
            observe = set(own["observation_topics"])
            #: Which observation topics go out (``observation_topics``).
            self.observe_wrench = "wrench" in observe
            self.observe_sensor_torques = "sensor_torques" in observe
            self.observe_reference = "reference" in observe
            self._until_observed = 1  # the first cycle publishes everything
            # The cycle's messages, filled in place: one stamp for all of a cycle's,
            # Γ̂ and the command on the nodes' publishers.
            self._stamp_msg = TimeMsg()
            self._gamma_msg = JointState(name=list(self.fusion.arm.joint_names))
            self._gamma_msg.header.stamp = self._stamp_msg
            self._gamma_view = filled_view(self._gamma_msg, "effort",
                                           len(self._gamma_msg.name))
            self._command_msg = JointState(name=list(self.pd.arm.joint_names))
            self._command_msg.header.stamp = self._stamp_msg
            self._command_view = filled_view(self._command_msg, "effort",
                                             len(self._command_msg.name))
            self._clock_late = False
            #: What the process asks of the interpreter and the OS (``realtime.*``).
            self.realtime = declare_realtime(self.can)
            self.can.cycle_hook = self._on_cycle
            self.can.get_logger().info(
                f"{COMPOSED_READY} ({', '.join(n.get_name() for n in self.nodes)})")
        except BaseException:
            self.close()
            raise

    def _add(self, node: Node) -> Any:
        self.nodes.append(node)
        return node

    def _on_cycle(self, fb: JointFeedback) -> Any:
        """One control cycle, in the CAN receive thread of the bus that completed it.

        :returns: the cycle's stamp (builtin_interfaces/Time) for ``joint_states``.
        """
        with self._lock:  # buses without a socket keep a thread each: one cycle at a time
            try:
                stamp = self._cycle(fb)
                # A copy for joint_states, published after the lock: the next cycle of
                # another bus's thread may refill the cycle's own stamp meanwhile.
                return TimeMsg(sec=stamp.sec, nanosec=stamp.nanosec)
            except Exception as exc:  # noqa: BLE001 - never kill the receive thread
                self.errors += 1  # a bug: the arm's torque goes off (latched until ~/reset)
                self.can.master.torque_off(f"control cycle failed: {exc!r}")
                return None

    def _now(self) -> int:
        """The cycle's stamp [ns] on joint_can's clock."""
        now = self._clock.now().nanoseconds
        if self.clock_wait > 0 and now <= self._last_stamp:
            # Lock-step: this period's /clock is on its way (it left before the SYNC).
            deadline = time.monotonic() + self.clock_wait
            while now <= self._last_stamp and time.monotonic() < deadline:
                time.sleep(20e-6)
                now = self._clock.now().nanoseconds
            if now <= self._last_stamp and not self._clock_late:
                self._clock_late = True  # once: the simulation says which period hung
                self.can.get_logger().warning(
                    f"/clock did not move past {self._last_stamp} ns within "
                    f"{self.clock_wait} s: this cycle repeats the stamp")
        self._last_stamp = now
        return now

    def _cycle(self, fb: JointFeedback) -> Any:
        stamp = self._now()
        stamp_msg = self._stamp_msg  # every message of the cycle refers to it
        stamp_msg.sec, stamp_msg.nanosec = divmod(stamp, 1_000_000_000)
        cycle, fresh = self.cycle, self._fresh
        if self.tare_on_start and not cycle.ready:  # on the samples of the cycles before
            for s, stage in cycle.ft.items():
                buffer = stage.buffer
                if not stage.tared and len(buffer) == buffer.capacity:
                    stage.tare()
                    self.ft[s].get_logger().info(f"tared on start: bias {stage.bias.round(3)}")
        for s, node in self.ft.items():  # 1. the newest sample of every box
            wrench = node.read()
            fresh[s] = wrench is not None
            if wrench is not None:
                cycle.sample_tared(s, stamp, wrench)
        master = self.can.master
        if master.fault is None:
            self._released = master.operational
        torque = cycle.step(stamp, fb.position, fb.velocity,  # 2. Procedure 1
                            fb.effort if self._with_effort else None, fb.periods,
                            self._released)
        self.can.master.command(torque)  # 3. the RPDOs, for SYNC k+1
        self.cycles += 1
        # 4. what a person or a bag looks at; the observation topics decimated
        self._until_observed -= 1
        observed = self._until_observed <= 0
        if observed:
            self._until_observed = self.observation_decimation
            if self.observe_wrench:
                for s, node in self.ft.items():
                    if fresh[s]:
                        node.publish_wrench(stamp_msg)
        fusion = self.fusion
        if cycle.ready:  # before the tare there is nothing to tell
            gamma = fusion.stage.gamma
            if (observed and self.observe_sensor_torques) or gamma is None:
                fusion.publish_cycle(stamp_msg)  # Γ̂ and Γ_s; or the events, start-up note
            else:  # Γ̂ alone (filled in place), the events and safety/stop
                self._gamma_view[:] = gamma
                fusion.publish_estimate(self._gamma_msg)
        if observed and self.observe_reference and cycle.reference is not None:
            self.admittance.publish_reference(stamp_msg, cycle.reference)
        self._command_view[:] = torque  # the last of the cycle's messages (the lock-step
        self.pd.publish_filled(self._command_msg)  # simulation waits for it)
        return stamp_msg

    def close(self) -> None:
        """Torque off (the master's close), then destroy every node (idempotent)."""
        for node in reversed(self.nodes):
            node.destroy_node()
        self.nodes.clear()


def main(args: Sequence[str] | None = None) -> None:
    """Entry point of ``ros2 run exo_bringup composed_arm`` (the composed nodes of one arm).

    Names, namespace and parameters are ROS's (``-r __ns:=/right``,
    ``--params-file``). SIGINT and SIGTERM stop it with status 0: the torque
    off first (:meth:`ComposedArm.close`), then the nodes and the context (see
    :class:`exo_core.shutdown.StopOnSignals`).

    :param args: the command line (default ``sys.argv``), ROS arguments included.
    :raises SystemExit: status 1 for refused parameters or devices that do not answer.
    """
    from rclpy.experimental import EventsExecutor

    context = rclpy.Context()
    arm = None
    executor = None
    with StopOnSignals(ignore_after=True) as stop:  # the process ends with this call
        try:
            rclpy.init(args=args, context=context)  # a context of its own: no rclpy handlers
            with quiet_start():  # no GIL-holding collection once the master's watchdogs run
                arm = ComposedArm(context)
                for message in apply_realtime(arm.realtime):
                    arm.can.get_logger().info(message)
            executor = EventsExecutor(context=context)
            for node in arm.nodes:
                executor.add_node(node)
            stop.arm()  # callbacks run from here on: a signal only sets the flag
            spin_until_shutdown(executor, context, stop)
        except (KeyboardInterrupt, ExternalShutdownException):
            pass  # a signal during start-up, or a shutdown from elsewhere: a normal end
        except (FusionError, DriverError, AdmittanceError, ParameterException) as exc:
            rclpy.logging.get_logger("composed_arm").fatal(str(exc))
            raise SystemExit(1) from exc
        finally:
            stop.arm()  # a second signal must not cut the torque-off short
            # Watched as every node's end (exo_core.executor.run_node): a hang says where.
            with watched_end():
                if executor is not None:
                    executor.shutdown(timeout_sec=EXECUTOR_SHUTDOWN)
                if arm is not None:
                    arm.close()
                rclpy.try_shutdown(context=context)
                # The last references here: the C++ executor's threads and the DDS
                # participant (rcl_context_fini) end within the watched clean-up.
                executor = arm = None
                context.destroy()


__all__ = ["ComposedArm", "main"]

if __name__ == "__main__":
    main(sys.argv)
