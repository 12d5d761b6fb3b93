"""One trial through the real node graph, lock-step on ``/clock`` (one process).

The nodes of one arm (``ft_<sensor>``, ``joint_can``, ``fusion``,
``admittance``, ``pd_bridge``) run with ``use_sim_time`` on one
EventsExecutor and talk to the device emulators over their real protocols:
RDT over UDP on 127.0.0.1 to the Net F/T emulators, CANopen on an
in-process virtual bus to the CiA 402 drive emulators, whose state and
torque are the simulated plant's (:class:`~exo_sim.trial.Plant`).

Each period k the simulation
1. sets the emulators to the plant's state at k and has each F/T box send
   one datagram, and waits until every ``ft/<sensor>/wrench`` of it is out;
2. sends the SYNC (the simulation is the network's SYNC producer:
   ``joint_can`` runs with ``sync_producer: false``); the drives apply the
   torque of the last RPDO, report their state; the graph turns the joint
   state into a command; the simulation waits for that command's RPDOs at
   every drive;
3. advances the plant one period with the applied torques and publishes
   ``/clock`` = (k+1)·Δt.

With ``realtime`` the periods are paced to the wall clock (never faster
than 1 kHz), for a person watching the topics; the results are the same.

Nothing depends on wall time, so results do not depend on machine load: the
same seed gives the same trial, equal to the fast path's (:mod:`exo_sim.trial`)
to round-off (tests/test_sim_graph.py).
"""

from __future__ import annotations

import time
import uuid
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import can
import numpy as np
import rclpy
from geometry_msgs.msg import WrenchStamped
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, String
from std_srvs.srv import Trigger

from exo_admittance.nodes import SAFETY, AdmittanceNode, PdBridgeNode
from exo_drivers.cia402_emulator import EmulatedDriveBus
from exo_drivers.ft_sensor_node import FtSensorNode
from exo_drivers.joint_can_params import PARAMETERS as CAN_PARAMETERS
from exo_drivers.joint_can_node import JointCanNode
from exo_drivers.netft_emulator import NetFTEmulator
from exo_fusion.fusion_node import FusionNode
from exo_fusion.params import FusionConfig

from .trial import SCALINGS, Fault, Metrics, Models, Plant, TrialResult, tare_steps

SYNC_COB_ID = 0x080  # CiA 301
WAIT = 20.0  # [s] wall: longest wait for one stage of one period before giving up
RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)


class LockstepError(RuntimeError):
    """The graph did not answer within :data:`WAIT` (a node died or a message was lost)."""


def _stamp_ns(msg: Any) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


class LockstepGraph:
    """The graph of one arm against the emulators of one simulated trial.

    :param params: the ROS 2 parameter file the nodes load (as ``--params-file``).
    :param config: the fusion config it gives (with ``compensate`` as wanted).
    """

    def __init__(self, models: Models, params: str | Path, config: FusionConfig, seed: int,
                 segments: int = 16, record: bool = False, namespace: str = "sim",
                 bag: str | Path | None = None, faults: Sequence[Fault] = (),
                 detach: bool = False, fault_compensation: bool = True,
                 realtime: bool = False) -> None:
        self.fault_compensation = fault_compensation
        self.realtime = realtime
        self.models, self.config, self.seed = models, config, seed
        self.plant = Plant(models, config, seed, segments, faults, detach)
        self.metrics = Metrics(self.plant, record)
        self.dt_ns = int(round(config.sample_period * 1e9))
        self.context = rclpy.Context()
        rclpy.init(context=self.context, args=["--ros-args", "--params-file", str(params)])
        self.namespace = namespace
        self.nodes: list[Node] = []
        self.boxes: dict[str, NetFTEmulator] = {}
        self.drive_bus: EmulatedDriveBus | None = None
        self.sync_bus: can.BusABC | None = None
        self.executor = EventsExecutor(context=self.context)
        self._counts = np.zeros(7)  # the plant's joint positions [counts]
        self._applied = np.zeros(7)
        self.writer: Any = None  # exo_tools.bag.BagWriter with a bag
        self._now = 0
        try:
            if bag is not None:
                from exo_tools.bag import BagWriter  # the exo command's package (no cycle at import)

                self.writer = BagWriter(bag)
                self.writer.open()
            self._start_devices()
            self._start_sim_node()
            self._publish_clock(0)
            self._start_drivers()
        except BaseException:
            self.close()
            raise

    # --- set-up -----------------------------------------------------------
    def _start_devices(self) -> None:
        for s in self.config.sensors:
            box = NetFTEmulator(records_per_packet=1, lockstep=True)
            self.boxes[s] = box.__enter__()
        channel = f"exo-sim-{uuid.uuid4().hex[:8]}"
        self.channel = channel
        ids = list(CAN_PARAMETERS["node_ids"][0])
        self.drive_bus = EmulatedDriveBus(channel, ids)
        for j, nid in enumerate(ids):
            drive = self.drive_bus.drives[nid]
            drive.state_source = lambda j=j: (int(self._counts[j]), 0)  # velocity: not mapped
            drive.torque_sink = lambda permille, j=j: self._applied.__setitem__(
                j, SCALINGS[j].torque(permille))
        self.drives = [self.drive_bus.drives[nid] for nid in ids]
        # The SYNC producer: a bus of its own (a virtual bus does not hear itself).
        self.sync_bus = can.Bus(interface="virtual", channel=channel)
        self._sync_frame = can.Message(arbitration_id=SYNC_COB_ID, data=b"", is_extended_id=False)

    def _start_sim_node(self) -> None:
        node = Node("simulation", context=self.context, namespace=self.namespace)
        self.sim = node
        self._clock_pub = node.create_publisher(Clock, "/clock", 10)
        self.wrenches: dict[str, WrenchStamped | None] = {s: None for s in self.config.sensors}
        self.wrench_count = {s: 0 for s in self.config.sensors}
        for s in self.config.sensors:
            node.create_subscription(WrenchStamped, f"ft/{s}/wrench",
                                     lambda m, s=s: self._on_wrench(s, m), qos_profile_sensor_data)
        self.last: dict[str, JointState | None] = {"gamma": None, "reference": None,
                                                   "command": None, "js": None}
        self.sensor_rows: dict[str, JointState | None] = {s: None for s in self.config.sensors}
        node.create_subscription(JointState, "fusion/joint_torques",
                                 lambda m: self.last.__setitem__("gamma", m), RELIABLE)
        node.create_subscription(JointState, "admittance/reference",
                                 lambda m: self.last.__setitem__("reference", m),
                                 QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE))
        node.create_subscription(JointState, "joint_states",
                                 lambda m: self.last.__setitem__("js", m), qos_profile_sensor_data)
        node.create_subscription(JointState, "joint_commands", self._on_command,
                                 QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
        self.stopped = False
        self._commands, self._after = 0, False
        self._expected: list[int] = []
        node.create_subscription(Bool, "safety/stop", self._on_safety, SAFETY)
        for s in self.config.sensors:
            node.create_subscription(JointState, f"fusion/sensor_torques/{s}",
                                     lambda m, s=s: self.sensor_rows.__setitem__(s, m), RELIABLE)
        if self.writer is not None:
            self._record_topics(node)
        self.executor.add_node(node)

    def _record_topics(self, node: Node) -> None:
        """Raw subscriptions of the arm's topics into the bag, stamped with sim time."""
        ns = f"/{self.namespace}"
        sensor, reliable = qos_profile_sensor_data, QoSProfile(
            depth=100, reliability=ReliabilityPolicy.RELIABLE)
        topics = [(f"{ns}/joint_states", JointState, sensor),
                  (f"{ns}/fusion/joint_torques", JointState, reliable),
                  (f"{ns}/admittance/reference", JointState, reliable),
                  (f"{ns}/joint_commands", JointState, reliable),
                  (f"{ns}/fusion/events", String, reliable),
                  (f"{ns}/safety/stop", Bool, SAFETY),
                  ("/clock", Clock, reliable)]
        for s in self.config.sensors:
            topics += [(f"{ns}/ft/{s}/wrench", WrenchStamped, sensor),
                       (f"{ns}/fusion/sensor_torques/{s}", JointState, reliable)]
        from exo_tools.bag import type_name_of

        for name, kind, qos in topics:
            channel = self.writer.add_topic(name, type_name_of(kind), [qos])
            node.create_subscription(kind, name, lambda data, c=channel: self.writer.write(
                c, self._now, data), qos, raw=True)

    def _on_wrench(self, sensor: str, msg: WrenchStamped) -> None:
        self.wrenches[sensor] = msg
        self.wrench_count[sensor] += 1

    def _add(self, node: Node) -> Node:
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def _sim_time(self) -> list[Parameter]:
        return [Parameter("use_sim_time", value=True)]

    def _start_drivers(self) -> None:
        ns = {"context": self.context, "namespace": self.namespace}
        for s, box in self.boxes.items():
            self._add(FtSensorNode(s, parameter_overrides=self._sim_time() + [
                Parameter("address", value=box.address[0]),
                Parameter("port", value=box.address[1]),
                Parameter("publish_rate", value=5000.0)], **ns))
        self.wait(lambda: all(box.streaming for box in self.boxes.values()), "F/T streaming")
        self._add(JointCanNode(parameter_overrides=self._sim_time() + [
            Parameter("can_interface", value="virtual"),
            Parameter("can_channel", value=self.channel),
            Parameter("sync_producer", value=False),
            Parameter("sync_period", value=self.config.sample_period),
            # Wall-clock watchdogs: a slow or loaded machine only slows the run down.
            Parameter("cycle_timeout", value=5.0), Parameter("heartbeat_timeout", value=5.0),
            Parameter("command_timeout", value=1.0)], **ns))

    def _start_control(self) -> None:
        ns = {"context": self.context, "namespace": self.namespace}
        overrides = self._sim_time() + [
            Parameter("compensate", value=self.config.compensate),
            Parameter("fault_compensation", value=self.fault_compensation)]
        fusion = self._add(FusionNode(parameter_overrides=overrides, **ns))
        admittance = self._add(AdmittanceNode(parameter_overrides=self._sim_time(), **ns))
        pd = self._add(PdBridgeNode(parameter_overrides=self._sim_time(), **ns))
        can = self.node("joint_can")
        expected = [(can._state_pub, 3), (fusion._out_pub, 2), (admittance._pub, 2),
                    (pd._pub, 2)] + [(self.node(f"ft_{s}")._wrench_pub, 2)
                                     for s in self.config.sensors] + [
            (fusion._sensor_pubs[s], 1) for s in self.config.sensors]
        self.wait(lambda: all(p.get_subscription_count() >= n for p, n in expected),
                  "the control nodes' topics to match")
        self._publish_clock(self._now)  # their clocks take the current time too

    def node(self, name: str) -> Node:
        return next(n for n in self.nodes if n.get_name() == name)

    # --- running ------------------------------------------------------------
    def wait(self, condition: Callable[[], Any], what: str) -> None:
        """Spin until ``condition`` holds.

        :raises LockstepError: after :data:`WAIT` s of wall time.
        """
        deadline = time.monotonic() + WAIT
        while not condition():
            if time.monotonic() > deadline:
                raise LockstepError(f"step {self.plant.k}: no {what} within {WAIT} s")
            self.executor.spin_once(timeout_sec=0.001)

    def _publish_clock(self, ns: int) -> None:
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = divmod(ns, 1_000_000_000)
        self._clock_pub.publish(msg)
        self._now = ns
        # Every node's clock has taken the new time before the period starts.
        self.wait(lambda: all(n.get_clock().now().nanoseconds == ns for n in self.nodes),
                  "clock update")

    def _tare(self) -> None:
        for s in self.config.sensors:
            client = self.sim.create_client(Trigger, f"ft_{s}/tare")
            self.wait(client.service_is_ready, f"ft_{s}/tare service")
            future = client.call_async(Trigger.Request())
            self.wait(future.done, f"ft_{s}/tare answer")
            if not future.result().success:
                raise LockstepError(f"ft_{s}/tare refused: {future.result().message}")
            self.sim.destroy_client(client)

    def run(self) -> TrialResult:
        """The whole trial; the same metrics as :func:`exo_sim.trial.run_trial`."""
        p, metrics = self.plant, self.metrics
        rest = tare_steps(p.dt)
        start = time.monotonic()
        for k in range(p.steps):
            if self.realtime:  # never ahead of the wall clock (for a person watching)
                ahead = start + k * p.dt - time.monotonic()
                if ahead > 0:
                    time.sleep(ahead)
            p.measure()
            if k == rest:
                self._tare()
                self._start_control()
                p.released = True
            now = self._now
            # 1. the F/T boxes that are plugged in send this period's sample
            sending = [s for s in self.boxes if p.streaming(s, k * p.dt)]
            counts = {s: self.wrench_count[s] for s in sending}
            for s in sending:
                self.boxes[s].set_wrench(p.readings[s])
                self.boxes[s].emit()
            self.wait(lambda: all(self.wrench_count[s] > counts[s] for s in sending),
                      "wrench from every F/T node that sends")
            # 2. SYNC; the drives answer; the graph commands
            self._counts = p.encoder_counts()
            syncs = [d.syncs for d in self.drives]
            rpdos = [d.rpdos for d in self.drives]
            self._commands = 0
            self._after = False
            self.sync_bus.send(self._sync_frame)
            # Every drive took the SYNC and joint_can published this period's joint state.
            self.wait(lambda: all(d.syncs > n for d, n in zip(self.drives, syncs))
                      and self._fresh("js", now), "joint state after the SYNC")
            if p.released:
                self.wait(lambda: self._cycle_done(now, rpdos),
                          "command for this period's joint state")
                wrenches = {s: self._wrench(s) for s in sending}
                fresh = not self.stopped and self._fresh("gamma", now)
                gamma = np.array(self.last["gamma"].effort) if fresh else np.zeros(7)
                padded = np.zeros((len(self.config.sensors), 7))
                for i, s in enumerate(self.config.sensors):
                    row = self.sensor_rows[s]
                    if row is not None and _stamp_ns(row) == now:
                        padded[i, :len(row.effort)] = row.effort
                metrics.add(p, wrenches, gamma, padded, self._applied)
            # 3. the plant advances; the clock too
            p.advance(self._applied.copy())
            self._publish_clock(self._now + self.dt_ns)
        events = self.node("fusion").fusion.events if p.released else []
        return metrics.result(p, self.config, self.seed, events)

    def _cycle_done(self, now: int, rpdos: list[int]) -> bool:
        """This period's command is at every drive: the PD bridge's command that
        followed the reference (or, in the safe state, its hold) is what each
        drive will apply at the next SYNC (``joint_can`` may skip an older one)."""
        if not self._after:
            return False
        expected = self._expected
        return all(d.rpdos > n and d.pending_torque == expected[j]
                   for j, (d, n) in enumerate(zip(self.drives, rpdos)))

    def _on_command(self, msg: JointState) -> None:
        self.last["command"] = msg
        if _stamp_ns(msg) == self._now:
            self._commands += 1
            # Delivery is in publication order: a command after this period's
            # reference (or after safety/stop) is the PD bridge's last word.
            if (self._fresh("reference", self._now) and not self.stopped) or self.stopped:
                self._after = True
                # What joint_can makes of it (its own stage): clip, then ‰ (its RPDO).
                stage = self.node("joint_can").stage
                self._expected = [int(v) for v in stage.permille(
                    stage.limit(np.array(msg.effort)))]

    def _on_safety(self, msg: Bool) -> None:
        self.stopped = bool(msg.data)

    def _fresh(self, key: str, now: int) -> bool:
        msg = self.last[key]
        return msg is not None and _stamp_ns(msg) == now

    def _wrench(self, sensor: str) -> np.ndarray:
        w = self.wrenches[sensor].wrench
        return np.array([w.force.x, w.force.y, w.force.z, w.torque.x, w.torque.y, w.torque.z])

    def close(self) -> None:
        for node in reversed(self.nodes):
            self.executor.remove_node(node)
            node.destroy_node()
        self.nodes.clear()
        sim = getattr(self, "sim", None)
        if sim is not None:
            self.executor.remove_node(sim)
            sim.destroy_node()
            self.sim = None
        self.executor.shutdown()
        if self.drive_bus is not None:
            self.drive_bus.close()
            self.drive_bus = None
        if self.sync_bus is not None:
            self.sync_bus.shutdown()
            self.sync_bus = None
        for box in self.boxes.values():
            box.__exit__(None, None, None)
        self.boxes.clear()
        rclpy.try_shutdown(context=self.context)
        if self.writer is not None:
            self.writer.close()
            self.writer = None


def run_graph_trial(models: Models, params: str | Path, config: FusionConfig, seed: int,
                    segments: int = 16, record: bool = False, bag: str | Path | None = None,
                    faults: Sequence[Fault] = (), detach: bool = False,
                    fault_compensation: bool = True, realtime: bool = False) -> TrialResult:
    """One trial through the node graph, lock-step (see the module docstring).

    :param bag: record the arm's topics (and ``/clock``) into this new bag directory.
    :param faults: sensors unplugged for a while: their boxes stop sending.
    :param realtime: pace the periods to the wall clock (1 kHz at most; the
        results are the same, the graph only waits).
    """
    graph = LockstepGraph(models, params, config, seed, segments, record, bag=bag,
                          faults=faults, detach=detach, fault_compensation=fault_compensation,
                          realtime=realtime)
    try:
        return graph.run()
    finally:
        graph.close()

