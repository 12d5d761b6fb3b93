"""One trial through the composed nodes in a process of their own, lock-step on ``/clock``.

The split is the robot's: this process is the simulated robot and its
operator (the plant of :class:`~exo_sim.trial.Plant` behind the device
emulators), the control stack is another process,
``python -m exo_bringup.composed`` (what ``ros2 run exo_bringup
composed_arm`` starts: the nodes ``ft_<sensor>``, ``joint_can``,
``fusion``, ``admittance``, ``pd_bridge`` with ``use_sim_time``, their
control path run per SYNC, :mod:`exo_bringup.composed`). They talk over the
real protocols on 127.0.0.1: RDT over UDP to this process's Net F/T
emulators, CANopen over ``exo_udp`` (:mod:`exo_drivers.udpcan`) to its
CiA 402 drive emulators, whose state and torque are the plant's. Another arm's
handle trial (:mod:`exo_sim.handle`) runs on the same graph, a subclass of
:class:`LockstepGraph` with that trial's plant and metrics
(:mod:`exo_sim.handle_graph`).

Each period k this process
1. publishes ``/clock`` = k·Δt (the stack's cycle waits for it to move on);
2. has each F/T box that is plugged in send one datagram of the plant's
   reading, then sends the SYNC on every bus: the drives apply the torque of
   the last RPDO and report their positions; the stack's cycle runs on them
   (sensors, fusion, admittance, PD, limit) and its RPDOs come back;
3. waits for every drive's RPDO and for the cycle's ``joint_commands``
   (reliable; the stack publishes it after the cycle's wrenches, Γ̂ and Γ_s,
   and DDS keeps one writer process's order on loopback in practice), then
   takes Γ̂, Γ_s and the wrenches of that stamp for eqs. 27-28;
4. advances the plant one period with the applied torques.

With ``realtime`` the periods are paced to the wall clock (never faster
than 1 kHz), for a person watching the topics; the results are the same.

Nothing depends on wall time, so results do not depend on machine load: the
same seed gives the same trial, equal to the fast path's (:mod:`exo_sim.trial`)
to round-off (tests/test_sim_graph.py).
"""

from __future__ import annotations

import os
import select
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import can
import numpy as np
import rclpy
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rcl_interfaces.msg import Log
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, String
from std_srvs.srv import Trigger

from exo_bringup.composed import OBSERVATIONS
from exo_bringup.twin import BUS_LAYOUT, LOCALHOST
from exo_core import topics
from exo_core.messages import stamp_ns, wrench_vector
from exo_core.names import N_JOINTS, ft_node
from exo_core.ros import qos
from exo_drivers.cia402_emulator import MONITOR_TICK, EmulatedDriveBus
from exo_drivers.joint_can_params import PARAMETERS as JOINT_CAN_PARAMETERS
from exo_drivers.netft_emulator import NetFTEmulator
from exo_drivers.rdt import RECORD_STRUCT, STATUS_ERROR_SUMMARY
from exo_fusion.params import FusionConfig, ParameterError, read_parameter_file

from .faults import FLOOD_DATAGRAMS, ControlFault, DriveFault, Fault
from .trial import SCALINGS, Metrics, Models, Plant, TrialResult, run_steps, tare_steps

WAIT = 20.0  # [s] wall: longest wait for one stage of one period before giving up
START_WAIT = 60.0  # [s] wall: longest wait for the stack's process to come up
DRAIN_QUIET = 0.3  # [s] wall: the bag's subscriptions quiet this long: nothing in flight
MATCH_SETTLE = 0.3  # [s] wall: after this process's readers matched, for the writers' side
RELIABLE = qos(topics.RELIABLE)  # the stack's outputs, as the stack publishes them
#: The streams (joint_states, ft/<sensor>/wrench), made reliable by :func:`stack_parameters`
#: (reliable, keep last 100, as the stack's events).
STREAM = topics.EVENTS
#: [s] wall: the F/T nodes' diagnostics period (the trial's end waits for one report).
DIAGNOSTICS_PERIOD = 0.1
#: A ``corrupt`` fault's datagram: a byte short of one RDT record (refused by its length).
CORRUPT_DATAGRAM = bytes(RECORD_STRUCT.size - 1)


class LockstepError(RuntimeError):
    """The stack did not answer within :data:`WAIT` (its process died or a message was lost)."""


def stack_parameters(namespace: str, config: FusionConfig, ft: dict[str, tuple[str, int]],
                     buses: Sequence[tuple[int, Sequence[int]]], fault_compensation: bool,
                     side: str | None = None,
                     observations: Sequence[str] = OBSERVATIONS) -> dict[str, Any]:
    """The stack's parameter overrides for a simulated robot (a ROS 2 parameter file's
    content, loaded after the arm's own file).

    :param ft: sensor -> (host, port) of its F/T box.
    :param buses: (hub port, node ids) of each CAN bus.
    :param side: the fusion's URDF (``right``, ``left``; None: the arm's file's).
    :param observations: the observation topics the stack publishes each period
        (``observation_topics``; :data:`~exo_bringup.composed.OBSERVATIONS`: all).
    """
    ns = "/" + namespace.strip("/")
    out: dict[str, Any] = {"/**": {"ros__parameters": {"use_sim_time": True}}}
    # The streams reliable: the lock-step and its bag lose no period.
    for sensor, (host, port) in ft.items():
        out[f"{ns}/{ft_node(sensor)}"] = {"ros__parameters": {
            "address": host, "port": port, "diagnostics_period": DIAGNOSTICS_PERIOD,
            f"qos_overrides.{ns}/{topics.wrench(sensor)}.publisher.reliability": "reliable",
            f"qos_overrides.{ns}/{topics.wrench(sensor)}.publisher.depth": 100}}
    out[f"{ns}/joint_can"] = {"ros__parameters": {
        "can_interface": "exo_udp",
        "buses": [f"udp://{LOCALHOST}:{port}={','.join(map(str, ids))}" for port, ids in buses],
        "sync_producer": False, "sync_period": config.sample_period,
        # Each cycle waits for its period's /clock (sent before the SYNC); under
        # WAIT, so a clock that never comes shows as this process's LockstepError.
        "sim_clock_wait": WAIT / 2,
        f"qos_overrides.{ns}/{topics.JOINT_STATES}.publisher.reliability": "reliable",
        f"qos_overrides.{ns}/{topics.JOINT_STATES}.publisher.depth": 100,
        # Wall-clock watchdogs: a slow or loaded machine only slows the run down.
        "cycle_timeout": 5.0, "heartbeat_timeout": 5.0, "command_timeout": 1.0,
        # The drives' RPDO deadline is wall time too, and this process paces the SYNCs.
        # The drives' consumer heartbeat counts wall time in this process, whose
        # receive threads share the GIL with the plant: at 150 ms it tripped under load.
        "rpdo_timeout": 0.0, "consumer_heartbeat_time": 2.0,
        "observation_topics": list(observations)}}
    out[f"{ns}/fusion"] = {"ros__parameters": {
        "compensate": config.compensate, "uncompensated": config.uncompensated,
        "fault_compensation": fault_compensation}}
    if side is not None:
        out[f"{ns}/fusion"]["ros__parameters"]["side"] = side
    return out


def arm_consumer_time(params: str | Path) -> float:
    """The drives' consumer heartbeat time [s] of an arm's parameter file (``joint_can``'s,
    or its default): what they get when a trial kills the control process.

    :raises ValueError: (a :class:`~exo_fusion.params.ParameterError`) naming the file, for a
        file without a ``joint_can`` section or a value that is no positive number.
    """
    value = read_parameter_file(params, "joint_can").get(
        "consumer_heartbeat_time", JOINT_CAN_PARAMETERS["consumer_heartbeat_time"].default)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
        raise ParameterError(f"{params}: joint_can's consumer_heartbeat_time must be a "
                             f"positive number [s], not {value!r}")
    return float(value)


class StackProcess:
    """The composed stack of one arm as a child process (``python -m exo_bringup.composed``).

    :param params: the arm's ROS 2 parameter file.
    :param overrides: a parameter file's content loaded after it (:func:`stack_parameters`).
    :raises LockstepError: when it exits during start-up.
    """

    def __init__(self, params: str | Path, overrides: dict[str, Any], namespace: str) -> None:
        fd, self.overrides = tempfile.mkstemp(prefix="exo-sim-", suffix=".yaml")
        with os.fdopen(fd, "w") as f:
            yaml.safe_dump(overrides, f)
        self.lines: deque[str] = deque(maxlen=200)  # the tail, for error messages
        self._interrupted = False
        # The stack dies with this process, even on SIGKILL (setpriv where it exists).
        prefix = ["setpriv", "--pdeathsig", "TERM"] if shutil.which("setpriv") else []
        cmd = [*prefix, sys.executable, "-m", "exo_bringup.composed", "--ros-args",
               "--params-file", str(params), "--params-file", self.overrides,
               "-r", f"__ns:=/{namespace.strip('/')}"]
        try:
            self.process = subprocess.Popen(cmd, stdin=subprocess.DEVNULL,
                                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                            text=True, errors="replace")
        except BaseException:
            os.unlink(self.overrides)
            raise
        self._reader = threading.Thread(target=self._read, args=(self.process.stderr,),
                                        daemon=True, name="stack stderr")
        self._reader.start()

    def _read(self, stream: IO[str]) -> None:
        for line in stream:
            self.lines.append(line.rstrip("\n"))

    def check(self) -> None:
        """:raises LockstepError: when the process has exited (with its last lines)."""
        code = self.process.poll()
        if code is not None:
            self._reader.join(timeout=1)
            tail = "\n".join(list(self.lines)[-15:])
            raise LockstepError(f"the stack's process exited with {code}:\n{tail}")

    def interrupt(self) -> None:
        """SIGINT, once (the drives get their torque off): :meth:`close` then waits."""
        if not self._interrupted and self.process.poll() is None:
            self.process.send_signal(signal.SIGINT)
            self._interrupted = True

    def close(self) -> int | None:
        """SIGINT (the drives get their torque off), then wait; kill after 10 s.

        :returns: its exit status (None if it had to be killed).
        """
        process = self.process
        code: int | None
        if process.poll() is None:
            self.interrupt()
            try:
                code = process.wait(10)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait(5)
                code = None
        else:
            code = process.returncode
        self._reader.join(timeout=2)
        try:
            os.unlink(self.overrides)
        except OSError:
            pass
        return code


class SimClock:
    """The simulated robot's ``/clock``: its publisher and the time it last published.

    One per robot: the graph of each of its arms publishes and reads the time here
    (:class:`LockstepGraph`'s ``robot``), so every arm's stack runs on one clock.
    """

    def __init__(self, node: Node) -> None:
        self._pub = node.create_publisher(Clock, topics.CLOCK, RELIABLE)
        self._msg = Clock()  # filled in place each period (rclpy copies it as it publishes)
        self.now = 0  # [ns] the time last published

    def publish(self, ns: int) -> None:
        msg = self._msg
        msg.clock.sec, msg.clock.nanosec = divmod(ns, 1_000_000_000)
        self._pub.publish(msg)
        self.now = ns


class BusPump:
    """The robot's emulated drive buses, read by whoever waits (``threads=False``): no
    receive or heartbeat thread per bus takes the GIL from the plant at 1 kHz. Each
    wait of the graph calls :meth:`pump`; while the stacks walk their drives down at
    the end, :meth:`background` reads them from a thread of its own."""

    def __init__(self) -> None:
        self.buses: list[EmulatedDriveBus] = []
        self._by_fd: dict[int, EmulatedDriveBus] = {}
        self._fds: list[int] = []
        self._next_monitor = 0.0  # time.monotonic() [s] of the drives' next monitoring
        self._lock = threading.Lock()  # the background thread and a wait, one at a time
        self._depth = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def add(self, bus: EmulatedDriveBus) -> None:
        """Read ``bus`` from now on (one made with ``threads=False``)."""
        with self._lock:
            self.buses.append(bus)
            self._by_fd[bus.fileno] = bus
            self._fds = list(self._by_fd)

    def remove(self, bus: EmulatedDriveBus) -> None:
        """Stop reading ``bus`` (before it is closed)."""
        with self._lock:
            if bus in self.buses:
                self.buses.remove(bus)
                self._by_fd.pop(bus.fileno, None)
                self._fds = list(self._by_fd)

    def pump(self, timeout: float = 0.0) -> bool:
        """Wait up to ``timeout`` [s] for a frame on any bus, take every frame waiting
        (the drives' SDO, NMT, RPDO and heartbeat handling), and run the drives'
        heartbeats and watchdogs when their :data:`MONITOR_TICK` is due.

        :returns: whether a bus had frames.
        """
        fds = self._fds
        if not fds:
            if timeout > 0:
                time.sleep(timeout)
            return False
        ready = select.select(fds, [], [], timeout)[0]
        with self._lock:
            for fd in ready:
                bus = self._by_fd.get(fd)
                if bus is not None:
                    bus.poll()
            now = time.monotonic()
            if now >= self._next_monitor:
                self._next_monitor = now + MONITOR_TICK
                for bus in self.buses:
                    bus.monitor(now)
        return bool(ready)

    @contextmanager
    def background(self) -> Iterator[None]:
        """Read the buses from a thread of this process's own until the block ends
        (nested blocks share it): a stack closing walks its drives down by PDO and
        SDO, and the drives must answer."""
        with self._lock:
            self._depth += 1
            if self._thread is None:
                self._stop.clear()
                self._thread = threading.Thread(target=self._run, name="bus-pump",
                                                daemon=True)
                self._thread.start()
        try:
            yield
        finally:
            with self._lock:
                self._depth -= 1
                thread = self._thread if self._depth == 0 else None
                if thread is not None:
                    self._stop.set()
                    self._thread = None
            if thread is not None:
                thread.join(timeout=5)

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self.pump(0.002)
            except (OSError, ValueError, can.CanError):  # a bus closed under us: the end
                self._stop.wait(0.002)


@dataclass
class SimRobot:
    """What the arms of one simulated robot share (:mod:`exo_sim.bimanual_graph`): the
    ROS context and executor of this process, the one clock, and the reader of every
    arm's buses. Its owner shuts them down; an arm's graph only adds and removes its
    own node and buses."""

    context: Any
    executor: Any
    clock: SimClock
    pump: BusPump = field(default_factory=BusPump)


class LockstepGraph:
    """The simulated robot of one trial, and the stack's process against it.

    EXO-UL8's trial (:class:`~exo_sim.trial.Plant`, :class:`~exo_sim.trial.Metrics`) by
    default; another arm's is a subclass that gives its plant and sets what differs: the
    boxes (:meth:`box_sensors`), the buses and the drives' wiring (:attr:`bus_layout`,
    :attr:`node_ids`, :meth:`rated_torque`, :meth:`wire_drive`), the metrics
    (:meth:`new_metrics`), the release (:meth:`release_step`) and the period's steps
    (:meth:`send`, :meth:`collect`, :meth:`finish`): :mod:`exo_sim.handle_graph`.

    :param params: the ROS 2 parameter file the stack loads (as ``--params-file``).
    :param config: the fusion config it gives (with ``compensate`` as wanted).
    :param plant: the arm's plant, made by the caller (a bimanual trial's arm, with its
        own path and noise stream); default: the single-arm trial's of ``seed``.
    :param side: the URDF the stack's fusion loads (``right``, ``left``; default: its
        parameter file's).
    :param robot: one arm of a robot whose arms share this process's context, executor
        and clock; default: an arm alone, with its own.
    :param wait: wait for the stack's process to be up before returning (False: the
        caller calls :meth:`wait_for_stack`, after starting its other arms).
    :param steps: see :func:`exo_sim.trial.run_trial`.
    """

    #: The node ids on each CAN bus (EXO-UL8's three buses; another arm's from its file).
    bus_layout: tuple[tuple[int, ...], ...] = BUS_LAYOUT
    #: The joints [count] of the arm (the drives' torque and position arrays).
    n_joints: int = N_JOINTS

    def __init__(self, models: Models, params: str | Path, config: FusionConfig, seed: int,
                 segments: int = 16, record: bool = False, namespace: str = "sim",
                 bag: str | Path | None = None,
                 faults: Sequence[Fault | DriveFault | ControlFault] = (),
                 detach: bool = False, fault_compensation: bool = True,
                 realtime: bool = False, plant: Plant | None = None, side: str | None = None,
                 robot: SimRobot | None = None, wait: bool = True,
                 steps: int | None = None) -> None:
        self.realtime = realtime
        self.models, self.config, self.seed = models, config, seed
        self.plant = plant if plant is not None else Plant(models, config, seed, segments,
                                                           faults, detach)
        self.metrics = self.new_metrics(record)
        self.steps = run_steps(self.plant, steps)  # the periods :meth:`run` runs
        self.dt_ns = int(round(config.sample_period * 1e9))
        self.namespace = namespace.strip("/")
        self._owned = robot is None
        if robot is None:
            self.context = rclpy.Context()
            rclpy.init(context=self.context, args=[])
            self.executor = EventsExecutor(context=self.context)
        else:
            self.context, self.executor = robot.context, robot.executor
        self.clock: SimClock | None = None if robot is None else robot.clock
        self.pump = BusPump() if robot is None else robot.pump
        self.boxes: dict[str, NetFTEmulator] = {}
        self.buses: list[EmulatedDriveBus] = []
        self.drives: list[Any] = []
        self.stack: StackProcess | None = None
        self.sim: Node | None = None
        self._counts = np.zeros(self.n_joints)  # the plant's joint positions [counts]
        self._applied = np.zeros(self.n_joints)  # the torque the drives apply this period [N·m]
        self.writer: Any = None  # exo_bag.BagWriter with a bag
        self.recorded = 0  # messages into the bag
        self.events: list[tuple[float, str]] = []
        self._faulted: list[DriveFault] = []
        self._rest = self.release_step()  # the period of the tare
        self._period = 0  # [ns] the current period's stamp (its /clock)
        self._sending: list[str] = []  # the boxes that sent this period's sample
        self._rpdos: list[int] = []  # every drive's RPDO count before this period's SYNC
        # A killed control process: when (trial time [s], time.monotonic() [s]), and the
        # consumer heartbeat time of the arm's own file, which the drives get then.
        self.kill = next((f for f in faults if isinstance(f, ControlFault)), None)
        self.killed: tuple[float, float] | None = None
        self._arm_consumer_time = arm_consumer_time(params)
        #: The stack's observation topics each period: the wrenches (eq. 27) always; Γ_s
        #: for the time series, and everything for a bag. Each topic left out saves the
        #: stack's cycle a publish and this process a message (~0.1 ms a period for the
        #: three Γ_s and the reference, docs/benchmarks.md#simulation).
        self.observations: tuple[str, ...] = (
            OBSERVATIONS if bag is not None else
            ("wrench", "sensor_torques") if record else ("wrench",))
        try:
            if bag is not None:
                from exo_bag import BagWriter  # only when a bag is recorded

                self.writer = BagWriter(bag)
                self.writer.open()
            self._start_devices()
            self._start_sim_node()
            self._publish_clock(0)
            self.stack = StackProcess(params, self.stack_overrides(
                {s: b.address for s, b in self.boxes.items()},
                [(bus.network.bus.address[1], ids)
                 for bus, ids in zip(self.buses, self.bus_layout)],
                fault_compensation, side), self.namespace)
            if wait:
                self.wait_for_stack()
        except BaseException:
            self.close()
            raise

    # --- what differs between arms (EXO-UL8's here) ----------------------------
    def new_metrics(self, record: bool) -> Any:
        """The trial's metrics over :attr:`plant` (EXO-UL8's eqs. 27-28)."""
        return Metrics(self.plant, record)

    def release_step(self) -> int:
        """The period of the tare, at which the brakes release."""
        return tare_steps(self.plant.dt)

    def box_sensors(self) -> Sequence[str]:
        """The sensors with a Net F/T box (EXO-UL8: every sensor of the set)."""
        return self.config.sensors

    @property
    def node_ids(self) -> list[int]:
        """Each joint's drive (CANopen node id), in joint order."""
        return sorted(n for ids in self.bus_layout for n in ids)

    def rated_torque(self) -> int | dict[int, int]:
        """The drives' rated torque [mN·m] (0x6076), one for all or per node id."""
        return 1000

    def wire_drive(self, drive: Any, j: int) -> None:
        """Joint j's drive emulator: it reports the plant's position (:attr:`_counts`) and
        puts the torque it applies into :attr:`_applied` [N·m]."""
        drive.state_source = lambda j=j: (int(self._counts[j]), 0)  # velocity: not mapped
        drive.torque_sink = lambda permille, j=j: self._applied.__setitem__(
            j, SCALINGS[j].torque(permille))

    def stack_overrides(self, ft: dict[str, tuple[str, int]],
                        buses: Sequence[tuple[int, Sequence[int]]], fault_compensation: bool,
                        side: str | None) -> dict[str, Any]:
        """The stack's parameter overrides (:func:`stack_parameters`) for the boxes' and
        buses' addresses."""
        return stack_parameters(self.namespace, self.config, ft, buses, fault_compensation,
                                side, self.observations)

    # --- set-up -----------------------------------------------------------
    def _start_devices(self) -> None:
        for s in self.box_sensors():
            box = NetFTEmulator(records_per_packet=1, lockstep=True, host=LOCALHOST)
            self.boxes[s] = box.__enter__()
        joint = {}
        for ids in self.bus_layout:
            bus = EmulatedDriveBus(f"udp-hub://{LOCALHOST}:0", list(ids), interface="exo_udp",
                                   listen_sync=False, threads=False,
                                   rated_torque=self.rated_torque())
            self.buses.append(bus)
            self.pump.add(bus)
            for nid in ids:
                joint[nid] = bus.drives[nid]
        for j, nid in enumerate(self.node_ids):
            drive = joint[nid]
            self.wire_drive(drive, j)
            self.drives.append(drive)

    def _start_sim_node(self) -> None:
        node = Node("simulation", context=self.context, namespace=self.namespace)
        self.sim = node
        if self.clock is None:  # an arm alone: its own
            self.clock = SimClock(node)
        self.wrenches: dict[str, WrenchStamped | None] = {s: None for s in self.boxes}
        #: Readers of the stack's best-effort streams and cycle topics, the bag's too: each
        #: must have matched its writer before the first period (a best-effort sample sent
        #: before the match is lost: CI saw a bag with 4999 of 5000 wrenches).
        self._stream_subs: list[Any] = []
        for s in self.boxes:
            self._stream_subs.append(node.create_subscription(
                WrenchStamped, topics.wrench(s), lambda m, s=s: self.wrenches.__setitem__(s, m),
                qos(STREAM)))
        self.last: dict[str, JointState | None] = {"gamma": None, "js": None, "command": None}
        self.sensor_rows: dict[str, JointState | None] = {s: None for s in self.config.sensors}
        self._subs = {
            "gamma": node.create_subscription(JointState, topics.FUSED_TORQUES,
                                              lambda m: self.last.__setitem__("gamma", m),
                                              RELIABLE),
            "command": node.create_subscription(JointState, topics.JOINT_COMMANDS,
                                                lambda m: self.last.__setitem__("command", m),
                                                RELIABLE)}
        # joint_states only for a bag (its drain waits for the last one): a reader the
        # stack's writer matches costs both processes a message each period.
        if self.writer is not None:
            self._subs["js"] = node.create_subscription(
                JointState, topics.JOINT_STATES, lambda m: self.last.__setitem__("js", m),
                qos(STREAM))
        if "sensor_torques" in self.observations:  # Γ_s: for the time series
            for s in self.config.sensors:
                node.create_subscription(JointState, topics.sensor_torques(s),
                                         lambda m, s=s: self.sensor_rows.__setitem__(s, m),
                                         RELIABLE)
        self.stopped = False
        node.create_subscription(Bool, topics.SAFETY_STOP, self._on_safety, qos(topics.SAFETY))
        node.create_subscription(String, topics.FUSION_EVENTS, self._on_event, RELIABLE)
        #: Diagnostic status name -> its newest key values (the F/T nodes' counters).
        self.diagnostics: dict[str, dict[str, str]] = {}
        self._reports = 0
        node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, self._on_diagnostics,
                                 RELIABLE)
        if self.writer is not None:
            self._record_topics(node)
        # Last: /rosout is transient local, so the stack's ready line reaches this
        # reader once the stack has matched it, and with it (discovery announces
        # readers in the order they were made) every reader above.
        self._ready = False
        node.create_subscription(Log, topics.ROSOUT, self._on_log, QoSProfile(
            depth=100, reliability=ReliabilityPolicy.RELIABLE,
            durability=rclpy.qos.DurabilityPolicy.TRANSIENT_LOCAL))
        self.executor.add_node(node)

    def _on_log(self, msg: Log) -> None:
        if topics.COMPOSED_READY in msg.msg and msg.name == f"{self.namespace}.joint_can":
            self._ready = True

    def _record_topics(self, node: Node) -> None:
        """Raw subscriptions of the arm's topics into the bag, stamped with sim time."""
        ns = f"/{self.namespace}"
        sensor, reliable = qos(STREAM), qos(topics.EVENTS)
        recorded = [(f"{ns}/{topics.JOINT_STATES}", JointState, sensor),
                    (f"{ns}/{topics.FUSED_TORQUES}", JointState, reliable),
                    (f"{ns}/{topics.REFERENCE}", JointState, reliable),
                    (f"{ns}/{topics.JOINT_COMMANDS}", JointState, reliable),
                    (f"{ns}/{topics.FUSION_EVENTS}", String, reliable),
                    (f"{ns}/{topics.SAFETY_STOP}", Bool, qos(topics.SAFETY)),
                    (topics.CLOCK, Clock, reliable)]
        for s in self.config.sensors:
            recorded += [(f"{ns}/{topics.wrench(s)}", WrenchStamped, sensor),
                         (f"{ns}/{topics.sensor_torques(s)}", JointState, reliable)]
        from exo_bag import type_name_of

        # Topics the stack publishes from its start (events and stops may never come).
        streams = {f"{ns}/{t}" for t in (topics.JOINT_STATES, topics.FUSED_TORQUES,
                                         topics.REFERENCE, topics.JOINT_COMMANDS)}
        streams |= {f"{ns}/{topics.wrench(s)}" for s in self.config.sensors}
        streams |= {f"{ns}/{topics.sensor_torques(s)}" for s in self.config.sensors}
        for name, kind, profile in recorded:
            channel = self.writer.add_topic(name, type_name_of(kind), [profile])
            sub = node.create_subscription(kind, name, lambda data, c=channel: self._record(
                c, data), profile, raw=True)
            if name in streams:
                self._stream_subs.append(sub)

    def _record(self, channel: int, data: bytes) -> None:
        self.writer.write(channel, self._now, data)
        self.recorded += 1

    @property
    def _now(self) -> int:
        """[ns] the simulated time last published on ``/clock``."""
        return 0 if self.clock is None else self.clock.now

    def wait_for_stack(self) -> None:
        """Until the stack's nodes are up: its cycle runs on the CAN cycle (its
        ``/rosout`` says so, see :meth:`_start_sim_node`), every box streams to its F/T
        node, every drive is NMT operational, the stack's cycle topics and services
        are matched, and so is its ``/clock`` reader."""
        deadline = time.monotonic() + START_WAIT
        tare = {s: self.sim.create_client(Trigger, f"{ft_node(s)}/tare") for s in self.boxes}
        self._tare_clients = tare

        # The cycle's stamps are joint_can's clock: its /clock reader must be matched
        # (best effort, depth 1: a period's clock sent before the match is lost).
        stack_clock = (f"/{self.namespace}", "joint_can")

        def up() -> bool:
            if not self._ready:
                return False
            self._publish_clock(0)  # until the stack's reader has it (the cycle ignores 0)
            # Every drive started (the master's NMT start is broadcast, not waited for:
            # a drive still pre-operational ignores the first SYNC, and nothing follows).
            return (all(d.node.nmt.state == "OPERATIONAL" for d in self.drives)
                    and any((i.node_namespace, i.node_name) == stack_clock
                            for i in self.sim.get_subscriptions_info_by_topic(topics.CLOCK))
                    and all(box.streaming for box in self.boxes.values())
                    and all(sub.get_publisher_count() > 0 for sub in self._subs.values())
                    and all(sub.get_publisher_count() > 0 for sub in self._stream_subs)
                    and all(c.service_is_ready() for c in tare.values()))

        while not up():
            self.stack.check()
            self.poll_stop()
            if time.monotonic() > deadline:
                raise LockstepError(f"the stack's process was not up within {START_WAIT} s:\n"
                                    + "\n".join(list(self.stack.lines)[-15:]))
            self._serve()
        # A reader's match is seen here first; its writer in the stack matches it from the
        # same discovery data, a moment later: give it that moment (wall time).
        settle = time.monotonic() + MATCH_SETTLE
        while time.monotonic() < settle:
            self._serve()

    def _serve(self, seconds: float = 0.01) -> None:
        """A slice of waiting at start-up [s]: the buses (the stack's SDOs, answered at
        once) and DDS in turn."""
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            self.pump.pump(min(left, 0.002))
            self.executor.spin_once(timeout_sec=0)

    # --- running ------------------------------------------------------------
    def poll_stop(self) -> None:
        """Called in every wait, start-up included: a subclass raises here to end the
        trial (``exo sim`` on a signal); the graph closes as after a whole trial."""

    def wait(self, condition: Callable[[], Any], what: str, *, dds: bool = True) -> None:
        """Until ``condition`` holds: spin DDS and read the buses in turn; with ``dds``
        False, wait on the buses alone (what they bring is what is waited for; DDS
        keeps its messages until the next wait that spins).

        :raises LockstepError: after :data:`WAIT` s of wall time, or when the
            stack's process has exited.
        """
        if condition():
            return
        start = time.monotonic()
        deadline, check = start + WAIT, start + 0.1
        spin, pump = self.executor.spin_once, self.pump.pump
        while not condition():
            self.poll_stop()
            now = time.monotonic()
            if now > check:  # a dead stack, or a lost /clock (republished: same time)
                check = now + 0.1
                self.stack.check()
                self._publish_clock(self._now)
            if time.monotonic() > deadline:
                self.stack.check()
                tail = "\n".join(list(self.stack.lines)[-10:])
                seen = {k: None if m is None else stamp_ns(m) for k, m in self.last.items()}
                raise LockstepError(f"step {self.plant.k}: no {what} within {WAIT} s "
                                    f"(last stamps {seen}); the stack's last lines:\n{tail}")
            if dds:
                spin(timeout_sec=0.001)
                pump(0.0)
            else:
                pump(0.001)

    def _publish_clock(self, ns: int) -> None:
        self.clock.publish(ns)

    def _tare(self) -> None:
        for s, client in self._tare_clients.items():
            future = client.call_async(Trigger.Request())
            self.wait(future.done, f"{ft_node(s)}/tare answer")
            if not future.result().success:
                raise LockstepError(f"{ft_node(s)}/tare refused: {future.result().message}")

    def run_closed(self) -> Any:
        """:meth:`run`, then :meth:`close` (also on an error); the result carries the
        events the simulation saw (:meth:`result_events`)."""
        try:
            result = self.run()
        finally:
            self.close()
        result.events = self.result_events()
        return result

    def run(self) -> TrialResult:
        """The whole trial; the same metrics as :func:`exo_sim.trial.run_trial`.

        Each period: :meth:`measure`, :meth:`send`, :meth:`collect`, the next
        ``/clock``, :meth:`finish` (a robot of several arms does each step for every arm
        before the next step, :mod:`exo_sim.bimanual_graph`)."""
        p = self.plant
        start = time.monotonic()
        for k in range(self.steps):
            if self.kill is not None and self.killed is None and k * p.dt >= self.kill.start:
                self._kill_stack(k * p.dt)
            if self.killed is not None:
                self._robot_alone(k * p.dt)
                continue
            if self.realtime:  # never ahead of the wall clock (for a person watching)
                ahead = start + k * p.dt - time.monotonic()
                if ahead > 0:
                    time.sleep(ahead)
            self.measure()
            self.send()
            self.collect()
            self._publish_clock(self._period + self.dt_ns)  # the stack takes it as the plant steps
            self.finish()
        return self.end()

    @property
    def period_ns(self) -> int:
        """[ns] the current period's stamp (its ``/clock``), from :meth:`send` on."""
        return self._period

    def measure(self) -> None:
        """A period's first step: the plant's kinematics and what the boxes read (forces
        on the operator's hands may be added after it, as by a carried object)."""
        self.plant.measure()

    def send(self) -> None:
        """The tare at its period; the boxes that are plugged in send this period's
        sample; the drive faults due; then the SYNC on every bus (the drives answer,
        the stack's cycle runs and commands)."""
        p = self.plant
        k = p.k
        if k == self._rest:  # the sensors tared (the stack commands from now on), brakes off
            self._tare()
            p.released = True
        self._period, t = self._now, k * p.dt
        # 1. the F/T boxes that are plugged in send this period's sample
        self._sending = [s for s in self.boxes if p.streaming(s, t)]
        for s, box in self.boxes.items():
            self._send_sample(box, p, s, t, s in self._sending)
        for f in p.drive_faults:  # a drive faults: EMCY, then Fault in its TPDO1
            if f.start <= t and f not in self._faulted:
                self._faulted.append(f)
                self.drives[f.joint - 1].fault(f.code)
        # 2. SYNC; the drives answer; the stack's cycle commands
        self._counts = p.encoder_counts()
        self._rpdos = [d.rpdos for d in self.drives]
        for bus in self.buses:
            bus.sync()

    def collect(self) -> None:
        """Wait for every drive's RPDO and the cycle's ``joint_commands``."""
        p, now, rpdos = self.plant, self._period, self._rpdos
        self.wait(lambda: all(d.rpdos > n for d, n in zip(self.drives, rpdos)),
                  "command at every drive after the SYNC", dds=False)
        if p.released:  # a drive out of Operation Enabled brakes its joint
            p.brake_disabled(self.drives)
        # The cycle's topics: joint_commands is the last of its cycle (reliable;
        # publication order is kept), joint_states (best effort) follows it.
        self.wait(lambda: self._fresh("command", now), "command of this period")

    def finish(self) -> None:
        """The period's metrics (Γ̂, Γ_s and the wrenches of its stamp, eqs. 27-28), then
        the plant advances one period with the torques the drives applied."""
        p, now = self.plant, self._period
        if p.released:
            wrenches = {s: wrench_vector(self.wrenches[s]) for s in self._sending
                        if self._fresh_wrench(s, now)}
            fresh = not self.stopped and self._fresh("gamma", now)
            gamma = np.array(self.last["gamma"].effort) if fresh else np.zeros(N_JOINTS)
            padded = np.zeros((len(self.config.sensors), N_JOINTS))
            if self.metrics.record:  # Γ_s: only the time series has them
                for i, s in enumerate(self.config.sensors):
                    row = self.sensor_rows[s]
                    if row is not None and stamp_ns(row) == now:
                        padded[i, :len(row.effort)] = row.effort
            self.metrics.add(p, wrenches, gamma, padded, self._applied)
        # 3. the plant advances
        p.advance(self._applied.copy())

    def end(self) -> TrialResult:
        """After the last period: what is still in flight, the trial's metrics."""
        if self.killed is None:
            self._drain(self._period)
        else:
            self._drive_events()
        result = self.metrics.result(self.plant, self.config, self.seed, [])
        result.diagnostics = {name: dict(values) for name, values in self.diagnostics.items()}
        return result

    def _kill_stack(self, t: float) -> None:
        """SIGKILL the stack's process at trial time ``t`` [s]; the drives get the arm's
        own consumer heartbeat time (relaxed until now, :func:`stack_parameters`): each
        reacts that long after the last heartbeat it got, as configured by the arm."""
        for drive in self.drives:
            drive.retime_consumer_heartbeat(self._arm_consumer_time)
        assert self.stack is not None
        self.stack.process.kill()
        self.killed = (t, time.monotonic())

    def _robot_alone(self, t: float) -> None:
        """One period of the robot without its control process, at the wall clock's
        pace (the drives' watchdogs count wall time): the boxes' samples reach no one,
        the drives get SYNCs, no RPDO, no master heartbeat, and apply their last torque
        until their consumer heartbeat time has passed (then Quick Stop: their brakes)."""
        p, (t0, wall0) = self.plant, self.killed
        due = wall0 + (t - t0)
        while (ahead := due - time.monotonic()) > 0:  # the drives' watchdogs run meanwhile
            self.pump.pump(min(ahead, MONITOR_TICK))
        self.pump.pump(0.0)
        p.measure()
        self._counts = p.encoder_counts()
        for bus in self.buses:
            bus.sync()
        p.brake_disabled(self.drives)
        n = len(self.config.sensors)
        self.metrics.add(p, {}, np.zeros(N_JOINTS), np.zeros((n, N_JOINTS)), self._applied)
        p.advance(self._applied.copy())

    def _drive_events(self) -> None:
        """After a kill: each drive's watchdog reaction as an event on the trial's clock
        (wall time since the kill, which the robot ran at), then the safe state once
        every drive is out of Operation Enabled."""
        t0, wall0 = self.killed
        reactions = []
        for j, drive in enumerate(self.drives):
            for ev in drive.watchdog_events:
                if ev.monotonic >= wall0:
                    # The emulator's own account (the simulation's diagnostics).
                    self.diagnostics[f"simulation: drive J{j + 1} watchdog"] = {
                        "cause": ev.cause, "limit": repr(ev.limit),
                        "detection_delay": repr(ev.detection_delay), "tick": repr(ev.tick),
                        "last_seen_before_kill": repr(wall0 - ev.last_seen),
                        "after_kill": repr(ev.monotonic - wall0),
                        "old": ev.old.value, "new": ev.new.value}
                    reactions.append((t0 + ev.monotonic - wall0, f"drive J{j + 1}: "
                                      f"{ev.cause} watchdog ({ev.limit * 1e3:g} ms) after the "
                                      f"control process was killed: {ev.old.value} -> "
                                      f"{ev.new.value}"))
                    break
        reactions.sort()
        self.events.extend(reactions)
        if len(reactions) == len(self.drives):
            self.events.append((reactions[-1][0], "safe state: every drive stopped by its "
                                "own watchdog (the control process is dead)"))

    def _drain(self, now: int) -> None:
        """After the last period (stamp ``now`` [ns]): its joint state, what else is in
        flight (the bag's subscriptions), and the F/T nodes' counters."""
        if "js" in self._subs:  # (without a bag, the last period's command was the last)
            self.wait(lambda: self._fresh("js", now), "joint state of the last period")
        # Until the bag's subscriptions have had nothing new for DRAIN_QUIET (a loaded
        # machine delivers the last samples late), at most WAIT; without a bag, nothing.
        end, quiet = time.monotonic() + WAIT, time.monotonic() + DRAIN_QUIET
        count = self.recorded
        while self.writer is not None and time.monotonic() < min(end, quiet):
            self.executor.spin_once(timeout_sec=0.01)
            self.pump.pump(0.0)
            if self.recorded != count:
                count, quiet = self.recorded, time.monotonic() + DRAIN_QUIET
        # Two reports of every node from now on (the first may have been taken before
        # the last datagrams).
        reports = self._reports + 2 * len(self.boxes)
        self.wait(lambda: self._reports >= reports, "diagnostics of the F/T nodes")

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            self.diagnostics[status.name] = {kv.key: kv.value for kv in status.values}
            if ": Net F/T" in status.name:
                self._reports += 1

    @staticmethod
    def _send_sample(box: NetFTEmulator, p: Plant, sensor: str, t: float, sending: bool) -> None:
        """What one box puts on the wire this period (:data:`~exo_sim.faults.SENSOR_FAULTS`)."""
        kinds = p.fault_kinds(sensor, t)
        if sending:
            box.set_wrench(p.readings[sensor])
            if "corrupt" in kinds:
                box.send_raw(CORRUPT_DATAGRAM)
            else:
                box.set_status(STATUS_ERROR_SUMMARY if "status" in kinds else 0)
                box.emit()
        elif "burst" in kinds:
            box.skip_sequence(1)  # sent and lost: the next datagram's number jumps
        if "flood" in kinds:
            for i in range(FLOOD_DATAGRAMS):
                box.send_raw(CORRUPT_DATAGRAM[:1 + i % len(CORRUPT_DATAGRAM)])

    def result_events(self) -> list[tuple[float, str]]:
        return list(self.events)

    def _on_safety(self, msg: Bool) -> None:
        self.stopped = bool(msg.data)

    def _on_event(self, msg: String) -> None:
        """``fusion/events``: ``"<t> s: <text>"`` (t on the simulated clock)."""
        t, _, text = msg.data.partition(" s: ")
        try:
            self.events.append((float(t), text))
        except ValueError:
            self.events.append((float("nan"), msg.data))

    def _fresh(self, key: str, now: int) -> bool:
        msg = self.last[key]
        return msg is not None and stamp_ns(msg) == now

    def _fresh_wrench(self, sensor: str, now: int) -> bool:
        msg = self.wrenches[sensor]
        return msg is not None and stamp_ns(msg) == now

    def close(self) -> int | None:
        """Stop the stack (its drives off first), then the devices (idempotent).

        :returns: the stack process's exit status (None: none, or killed).
        """
        code = None
        if self.stack is not None:
            with self.pump.background():  # the drives answer the stack's walk-down
                code = self.stack.close()
            self.stack = None
        if self.sim is not None:
            self.executor.remove_node(self.sim)
            self.sim.destroy_node()
            self.sim = None
        if self._owned:  # a robot's arm: the robot shuts them down
            self.executor.shutdown()
        for bus in self.buses:  # no receive thread: each closes at once
            self.pump.remove(bus)
            bus.close()
        self.buses.clear()
        for box in self.boxes.values():
            box.__exit__(None, None, None)
        self.boxes.clear()
        if self._owned:
            rclpy.try_shutdown(context=self.context)
        if self.writer is not None:
            self.writer.close()
            self.writer = None
        return code


def run_graph_trial(models: Models, params: str | Path, config: FusionConfig, seed: int,
                    segments: int = 16, record: bool = False, bag: str | Path | None = None,
                    faults: Sequence[Fault | DriveFault | ControlFault] = (),
                    detach: bool = False,
                    fault_compensation: bool = True, realtime: bool = False,
                    steps: int | None = None) -> TrialResult:
    """One trial through the composed stack in its own process, lock-step (see the
    module docstring).

    :param bag: record the arm's topics (and ``/clock``) into this new bag directory.
    :param faults: sensor faults (what the boxes send, :data:`~exo_sim.faults.SENSOR_FAULTS`),
        drive faults (the drive emulator goes to Fault with an EMCY) and a control fault
        (the stack's process killed: from then on the robot runs alone, in real time).
    :param realtime: pace the periods to the wall clock (1 kHz at most; the
        results are the same, the stack only waits).
    :param steps: only the first periods (see :func:`exo_sim.trial.run_trial`).
    :raises LockstepError: when the stack's process does not come up or stops answering.
    """
    return LockstepGraph(models, params, config, seed, segments, record, bag=bag,
                         faults=faults, detach=detach, fault_compensation=fault_compensation,
                         realtime=realtime, steps=steps).run_closed()
