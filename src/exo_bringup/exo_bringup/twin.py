"""``exo twin``: the emulated robot of one arm (or of every arm of a robot file) as a
process of its own.

The control stack then runs against it as against the real arm, over the
real protocols on 127.0.0.1: one Net F/T box (RDT over UDP) per configured
F/T (``wrench``) sensor and a CiA 402 drive per joint on the buses of the file's
``joint_can`` (its node ids and scalings; EXO-UL8's seven on three buses by
default; ``exo_udp``, CAN frames over UDP, see :mod:`exo_drivers.udpcan`), with
the emulated joint dynamics (:class:`~exo_bringup.plant.JointPlant`) behind the
drives. A joint torque sensor (the Panda's) has no device of its own: its drive
reports the sensor's reading as torque actual (0x6077), which joint_can puts in
``joint_states``' effort.

One clock thread is the robot. Every ``sync_period`` (1 ms) it has each F/T
box send one datagram, sends the SYNC on every bus and runs every drive's
SYNC handling itself (the twin is the networks' SYNC producer; the host's
master runs with ``sync_producer: false``): the torque of the previous RPDO
is applied to the plant, the plant advances one period and the TPDOs go out.
Between SYNCs the same thread reads every bus (the drives' SDO, NMT, RPDO and
heartbeat handling) and runs the drives' heartbeats and watchdogs: one thread,
so no GIL passes between threads at 1 kHz. It measures, per cycle, the time
from the SYNC to each drive's RPDO (the frames' kernel arrival stamps). A robot
twin may have hooks around each period (:class:`RobotTwin`'s ``operator``:
the simulated person of :mod:`exo_sim.operator_twin`, whose plants advance
after every arm's SYNC, not in it).

With a robot file (``--robot``, :mod:`exo_bringup.robot`) one process runs a
:class:`Twin` per arm, on each arm's ports, all ticked by one clock thread
(:class:`RobotTwin`); its stdin commands name the arm (``"namespace"``).

Addresses are a pure function of the namespace and the parameter file
(:func:`twin_addresses`, :func:`arm_addresses`), so a host started later for the
same arm finds the twin; :func:`host_overrides` gives the host nodes' parameters
for them. No rclpy here: the drive defaults come from
``exo_drivers.joint_can_params.PARAMETERS`` (pure).
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import os
import queue
import select
import signal
import socket
import subprocess
import sys
import threading
import time
import zlib
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np

from exo_core.names import SENSORS, ft_node
from exo_core.shutdown import StopOnSignals

from .plant import JointPlant, RigidBodyPlant

LOCALHOST = "127.0.0.1"
#: Drives on each CAN bus (node ids): 7 drives at 1 kHz, at most 3 a bus.
BUS_LAYOUT: tuple[tuple[int, ...], ...] = ((1, 2, 3), (4, 5, 6), (7,))
#: Default port base per namespace. Below Linux's ephemeral range (32768-60999),
#: so no socket bound to port 0 anywhere on the machine can take a twin's port.
PORT_BASES = {"right": 27100, "left": 27200}
HASHED_PORT_BASES = (27300, 32000)  # other namespaces: a stable hash, steps of 100
FT_PORT_OFFSET = 0  # + 0, 1, 2: upper, lower, wrist (another arm: its F/T sensors)
CAN_PORT_OFFSET = 10  # + 0, 1, 2: the buses
#: Most F/T sensors an arm's twin has ports for (base + 0..9, below the buses').
MAX_FT_SENSORS = CAN_PORT_OFFSET - FT_PORT_OFFSET
#: The clock waits for frames (``select``) to this long before a deadline, then
#: spins [s]. 0: no spin. A 50 µs spin cost about 0.05 cores; without it the SYNCs go
#: out a median 50-70 µs late on a loaded machine (timer slack 1 ns; the summary's
#: ``sync_lateness_ms``), which no host's deadline feels (missed: the RPDOs after the
#: next SYNC, which is as late).
SPIN = 0.0
#: sys.setswitchinterval of the ``exo twin`` process [s] (the F/T boxes' request
#: threads and stdin's get the GIL within it).
SWITCH_INTERVAL = 100e-6
#: Linux's PR_SET_TIMERSLACK (prctl(2)): the clock thread's timer slack [ns], so a
#: wait ends when asked (the default slack is 50 µs).
_PR_SET_TIMERSLACK = 29
#: Latency histograms: 1 µs bins up to 100 ms (constant memory for any run length).
_HIST_BINS = 100_000


def _name(namespace: str) -> str:
    name = namespace.strip().strip("/")
    if not name:
        raise ValueError(f"namespace {namespace!r} is empty")
    return name


@dataclass(frozen=True)
class TwinAddresses:
    """Where the twin of one arm listens (all on 127.0.0.1).

    :param namespace: the arm (without slashes).
    :param ft: (host, port) of each F/T sensor's Net F/T box (EXO-UL8: upper, lower,
        wrist; another arm: each ``wrench`` sensor of its description, in its order).
    :param buses: (client channel, node ids) of each CAN bus, ``udp://127.0.0.1:PORT``.
    """

    namespace: str
    ft: Mapping[str, tuple[str, int]]
    buses: tuple[tuple[str, tuple[int, ...]], ...]

    @property
    def ports(self) -> list[int]:
        """Every port the twin binds (F/T boxes, then CAN buses)."""
        return [port for _, port in self.ft.values()] + \
            [int(channel.rsplit(":", 1)[1]) for channel, _ in self.buses]

    @property
    def hub_channels(self) -> list[str]:
        """The twin's side of each bus (``udp-hub://...``)."""
        return ["udp-hub://" + channel.split("://", 1)[1] for channel, _ in self.buses]

    @property
    def bus_specs(self) -> list[str]:
        """``joint_can``'s ``buses`` parameter: ``'udp://127.0.0.1:PORT=1,2,3'``."""
        return [f"{channel}={','.join(map(str, ids))}" for channel, ids in self.buses]


def port_base_of(namespace: str) -> int:
    """The default port base of an arm (right 27100, left 27200, any other a stable
    hash into 27300-31900 in steps of 100)."""
    name = _name(namespace)
    if name in PORT_BASES:
        return PORT_BASES[name]
    lo, hi = HASHED_PORT_BASES
    return lo + 100 * (zlib.crc32(name.encode()) % ((hi - lo) // 100))


def twin_addresses(namespace: str, port_base: int | None = None, *,
                   sensors: Sequence[str] = SENSORS,
                   buses: Sequence[Sequence[int]] = BUS_LAYOUT) -> TwinAddresses:
    """The twin's addresses for an arm (pure): F/T boxes on ``base + 0..``, one per
    sensor of ``sensors`` in its order, CAN buses on ``base + 10..``, one per entry
    of ``buses`` (its node ids). The defaults are EXO-UL8's (upper, lower, wrist on
    base + 0..2; 1-3, 4-6, 7 on base + 10..12); :func:`arm_addresses` gives a
    parameter file's.

    :raises ValueError: for an empty namespace, more than :data:`MAX_FT_SENSORS`
        sensors, no bus, or a base that puts a port outside 1024-65535.
    """
    name = _name(namespace)
    base = port_base_of(name) if port_base is None else int(port_base)
    if len(sensors) > MAX_FT_SENSORS:
        raise ValueError(f"the twin has ports for {MAX_FT_SENSORS} F/T sensors, not "
                         f"{len(sensors)}")
    if not buses:
        raise ValueError("the twin needs at least one CAN bus")
    if not 1024 <= base <= 65535 - CAN_PORT_OFFSET - len(buses):
        raise ValueError(f"port base {base} puts the twin's ports outside 1024-65535")
    ft = {s: (LOCALHOST, base + FT_PORT_OFFSET + i) for i, s in enumerate(sensors)}
    channels = tuple((f"udp://{LOCALHOST}:{base + CAN_PORT_OFFSET + i}",
                      tuple(int(n) for n in ids)) for i, ids in enumerate(buses))
    return TwinAddresses(name, ft, channels)


def twin_ports(base: int, n_ft: int = len(SENSORS), n_buses: int = len(BUS_LAYOUT)
               ) -> list[int]:
    """Every port the twin of ``base`` binds (F/T boxes, then CAN buses): EXO-UL8's
    by default, else ``n_ft`` boxes and ``n_buses`` buses."""
    return [base + FT_PORT_OFFSET + i for i in range(n_ft)] + \
        [base + CAN_PORT_OFFSET + i for i in range(n_buses)]


@dataclass(frozen=True)
class TwinArm:
    """What the twin emulates of one arm's parameter file (:func:`twin_arm`).

    :param params: the parameter file.
    :param sensors: the active F/T (``wrench``) sensors: a Net F/T box each.
    :param ft_names: every F/T sensor of the description, in its order: the boxes'
        ports (EXO-UL8: upper, lower, wrist, active or not).
    :param torque_joints: the joints (indices) with an active joint torque sensor.
    :param drives: ``joint_can``'s values (the file's over the defaults).
    :param buses: the node ids on each CAN bus (``buses``, or ``can_channel``'s one).
    :param config: the fusion's contract of the file (its ``arm``).
    """

    params: str
    sensors: tuple[str, ...]
    ft_names: tuple[str, ...]
    torque_joints: tuple[int, ...]
    drives: Mapping[str, Any]
    buses: tuple[tuple[int, ...], ...]
    config: Any

    @property
    def node_ids(self) -> list[int]:
        """Each joint's drive (CANopen node id), in joint order."""
        return [int(n) for n in self.drives["node_ids"]]


def twin_arm(params: str | Path) -> TwinArm:
    """The arm of a parameter file as the twin emulates it (reads the file).

    :raises exo_fusion.sensors.FusionError: for a refused file (its description,
        sensors, filter).
    :raises ValueError: for joint_can parameters joint_can itself would refuse (a
        per-joint list of another length, a malformed bus, a drive on no bus or two),
        or a joint count other than the description's.
    """
    from exo_core.params import table_values
    from exo_drivers.canopen_master import parse_buses
    from exo_drivers.errors import DriverError
    from exo_drivers.joint_can_params import PARAMETERS, validate_parameters
    from exo_fusion.params import load_config, read_parameter_file

    config = load_config(params)
    arm = config.arm
    given = {k: v for k, v in read_parameter_file(params, "joint_can").items()
             if k in PARAMETERS}
    problem = validate_parameters(given)
    if problem is not None:
        raise ValueError(f"{params}: joint_can: {problem}")
    drives = table_values(PARAMETERS, given)
    node_ids = [int(n) for n in drives["node_ids"]]
    if len(node_ids) != arm.n_joints:
        raise ValueError(f"{params}: joint_can has {len(node_ids)} drives (node_ids); the "
                         f"arm has {arm.n_joints} joints ({', '.join(arm.joints)})")
    if drives["can_channel"]:
        buses: tuple[tuple[int, ...], ...] = (tuple(node_ids),)
    else:
        try:
            buses = tuple(b.node_ids for b in parse_buses(drives["buses"]))
        except DriverError as exc:
            raise ValueError(f"{params}: joint_can buses: {exc}") from None
        on_buses = sorted(n for ids in buses for n in ids)
        if on_buses != sorted(node_ids):
            raise ValueError(f"{params}: joint_can buses {list(drives['buses'])} do not carry "
                             f"the drives {node_ids} (node_ids), each once")
    wrench = arm.of_kind("wrench")
    torque = tuple(arm.observes[s][0] for s in arm.of_kind("joint_torque", config.sensors))
    return TwinArm(str(params), arm.of_kind("wrench", config.sensors), wrench,
                   torque, drives, buses, config)


def arm_addresses(params: str | Path, namespace: str, port_base: int | None = None
                  ) -> TwinAddresses:
    """Where the twin of the arm of ``params`` listens: :func:`twin_addresses` of its F/T
    sensors and buses (EXO-UL8's file: the defaults).

    :raises exo_fusion.sensors.FusionError, ValueError: as :func:`twin_arm` and
        :func:`twin_addresses`.
    """
    arm = twin_arm(params)
    return twin_addresses(namespace, port_base, sensors=arm.ft_names, buses=arm.buses)


def free_port_base(bases: Iterable[int]) -> int:
    """The first base of ``bases`` whose twin ports (:func:`twin_ports`, EXO-UL8's:
    those of an arm with up to 3 F/T sensors and 3 buses) are all free on 127.0.0.1
    now (tests and benchmarks run twins on ports of their own).

    :raises RuntimeError: when none is.
    """
    for base in bases:
        socks: list[socket.socket] = []
        try:
            for port in twin_ports(base):
                sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(sock)
                sock.bind((LOCALHOST, port))
            return base
        except OSError:
            continue
        finally:
            for sock in socks:
                sock.close()
    raise RuntimeError("no free port base for a twin")


def host_overrides(addresses: TwinAddresses) -> dict[str, list[tuple[str, Any]]]:
    """What the host's nodes need to talk to the twin: node name -> [(parameter, value)]
    (``ft_<sensor>``: address, port; ``joint_can``: can_interface, buses, sync_producer)."""
    out: dict[str, list[tuple[str, Any]]] = {
        ft_node(sensor): [("address", host), ("port", port)]
        for sensor, (host, port) in addresses.ft.items()}
    out["joint_can"] = [("can_interface", "exo_udp"), ("buses", addresses.bus_specs),
                        ("sync_producer", False)]
    return out


#: Overrides of an arm against the twin, besides the devices' addresses. joint_can keeps
#: the robot's margins (cycle_timeout 0.1 s, heartbeat_timeout 0.35 s, the drives'
#: consumer heartbeat 150 ms): the start-up's full collection no longer runs once the
#: master's watchdogs are armed (``realtime.quiet_start``), and bench/bench_margins.py
#: measured no watchdog stop and the drives in Quick Stop 133-153 ms after a SIGKILL
#: (docs/benchmarks.md, "The robot's margins"). What stays, and why:
#:
#: * pd_bridge ``gravity_compensation`` off: the twin's plant is weightless (but the
#:   rigid-body plant of an arm with joint torque sensors, :func:`twin_overrides`);
#: * fusion ``freeze_samples`` 0: the twin's boxes stream exact constants, which a live
#:   Mini40's noise never repeats (it would be "frozen" after 50 samples);
#: * fusion ``sensor_timeout`` 50 ms, not 5: with the machine's two cores busy (two busy
#:   loops beside it) the composed arm against the twin lost all three sensors at once
#:   at 5 ms, in 2 of 2 runs of 25 s, and none at 50 ms in 60 s under the same load
#:   (a stall's backlog of cycles, run one after the other, finds the boxes' datagrams
#:   drained by the first of them: likely, not shown);
#: * joint_can ``tare_on_start``: the cuffs of the twin are unloaded at the start.
TWIN_OVERRIDES: dict[str, list[tuple[str, Any]]] = {
    "pd_bridge": [("gravity_compensation", False)],
    "fusion": [("freeze_samples", 0), ("sensor_timeout", 0.05)],
    "joint_can": [("tare_on_start", True)],
}


def twin_overrides(namespace: str, port_base: int | None = None,
                   params: str | Path | None = None) -> dict[str, list[tuple[str, Any]]]:
    """Every node's overrides to run against the twin of ``namespace``: of the arm of
    ``params`` (its F/T sensors and buses, :func:`arm_addresses`), else EXO-UL8's.

    :raises exo_fusion.sensors.FusionError, ValueError: for a refused ``params``.
    """
    if params is None:
        addresses, heavy = twin_addresses(namespace, port_base), False
    else:  # the file read once: its boxes and buses, and whether it has torque sensors
        arm = twin_arm(params)
        addresses = twin_addresses(namespace, port_base, sensors=arm.ft_names,
                                   buses=arm.buses)
        # An arm with joint torque sensors has the rigid-body twin, which feels gravity:
        # its PD bridge keeps the gravity feed-forward (default_plant's test).
        heavy = bool(arm.torque_joints)
    out = {k: list(v) for k, v in host_overrides(addresses).items()}
    for node, values in TWIN_OVERRIDES.items():
        out.setdefault(node, []).extend(
            v for v in values if not (heavy and v[0] == "gravity_compensation"))
    return out


def rated_torque_mnm(rated: Sequence[float], joint_of: Mapping[int, int]) -> dict[int, int]:
    """Each drive's rated torque as its object 0x6076 holds it [mN·m, integer], by node
    id, from joint_can's ``rated_torque`` [N·m] per joint (``joint_of``: node id ->
    joint index)."""
    return {nid: int(round(rated[j] * 1000)) for nid, j in joint_of.items()}


def drive_defaults() -> dict[str, list[Any]]:
    """The joint drives' defaults of ``joint_can_node`` (node_ids, rated_torque [N·m],
    counts_per_rad, gear_ratio, direction, offset)."""
    from exo_drivers.joint_can_params import PARAMETERS

    return {k: list(PARAMETERS[k].default) for k in
            ("node_ids", "rated_torque", "counts_per_rad", "gear_ratio", "direction", "offset")}


def default_plant(arm: TwinArm, dt: float) -> JointPlant | RigidBodyPlant:
    """The twin's plant of an arm: EXO-UL8's :class:`JointPlant` defaults (at θ = 0, no
    limits) for its joints; another arm's from its model, started at the file's
    ``rest_posture``: with joint torque sensors the URDF's rigid-body dynamics
    (:class:`RigidBodyPlant`, what the fusion's momentum observer reads), else decoupled
    joints (:meth:`JointPlant.of_arm`: its joint count, limits, the mass matrix's
    diagonal at the start posture).

    :raises exo_fusion.sensors.FusionError: when the arm's URDF cannot be loaded.
    """
    from exo_core.names import is_exo_ul8

    config = arm.config
    if is_exo_ul8(config.arm) and not arm.torque_joints:
        return JointPlant(dt)
    from exo_fusion.kinematics import ArmKinematics

    kinematics = ArmKinematics(arm=config.arm)
    if arm.torque_joints:  # what the momentum observer reads: the URDF's own dynamics
        return RigidBodyPlant(dt, kinematics, config.rest_posture,
                              torque_sensors=arm.torque_joints)
    return JointPlant.of_arm(dt, kinematics, config.rest_posture)


class _Histogram:
    """Latencies in 1 µs bins (exact max, percentiles to the bin)."""

    def __init__(self) -> None:
        # A list: one += a call at 1 kHz per drive costs less than numpy's item access.
        self.counts = [0] * (_HIST_BINS + 1)
        self.max = 0.0
        self.n = 0

    def add(self, seconds: float) -> None:
        us = int(seconds * 1e6)
        self.counts[min(max(us, 0), _HIST_BINS)] += 1
        self.n += 1
        if seconds > self.max:
            self.max = seconds

    def percentile_ms(self, q: float) -> float | None:
        if not self.n:
            return None
        k = int(np.searchsorted(np.cumsum(self.counts), math.ceil(q / 100 * self.n)))
        return min((k + 0.5) / 1e3, self.max * 1e3)

    def summary(self) -> dict[str, float | None]:
        return {"median": self.percentile_ms(50), "p99": self.percentile_ms(99),
                "max": self.max * 1e3 if self.n else None}


def _tight_timer_slack() -> None:
    """This thread's timer slack to 1 ns (Linux; elsewhere nothing happens)."""
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_TIMERSLACK, 1, 0, 0, 0)
    except (OSError, AttributeError):
        pass


class _Clock:
    """One clock thread that ticks one or more arms' twins every period and, between
    ticks, reads every arm's buses and runs its drives' monitoring (a robot's arms in
    one process share one thread: no GIL hand-overs between threads at 1 kHz). The
    arms' SYNCs go out one after the other.

    :param twins: the arms, ticked in this order (started: their buses open).
    :param period: [s].
    :param hooks: what the robot does around every period's ticks (a simulated
        operator): ``before_tick(cycle)`` before the first arm's, ``after_tick(cycle)``
        after the last arm's SYNC.
    """

    def __init__(self, twins: Sequence[Twin], period: float, hooks: Any = None) -> None:
        self.twins = list(twins)
        self.period = period
        self.hooks = hooks
        #: How late each SYNC went out [s] (the first arm's; the clock's jitter).
        self.lateness = _Histogram()
        self._stop = threading.Event()
        self._failure: BaseException | None = None
        names = ", ".join(t.namespace for t in self.twins)
        self._thread = threading.Thread(target=self._run, name=f"twin clock {names}",
                                        daemon=True)

    def start(self) -> None:
        self._thread.start()

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    def stop(self) -> BaseException | None:
        """Stop and join the thread (idempotent); the exception it died of, if any
        (once)."""
        self._stop.set()
        if self._thread.ident is not None:
            self._thread.join(timeout=5)
        failure, self._failure = self._failure, None
        return failure

    def _run(self) -> None:
        try:
            _tight_timer_slack()
            self._loop()
        except BaseException as exc:  # noqa: BLE001 - surfaced by stop()
            self._failure = exc

    def _loop(self) -> None:
        from exo_drivers.cia402_emulator import MONITOR_TICK

        period = self.period
        perf, monotonic, wait = time.perf_counter, time.monotonic, select.select
        twins = self.twins
        buses = [bus for twin in twins for bus in twin.buses]
        poll_of = {bus.fileno: bus.poll for bus in buses}
        fds = list(poll_of)
        fds_of = [[bus.fileno for bus in twin.buses] for twin in twins]
        monitors = [bus.monitor for bus in buses]
        add_lateness = self.lateness.add
        before = after = None
        if self.hooks is not None:
            before, after = self.hooks.before_tick, self.hooks.after_tick
        next_monitor = monotonic() + MONITOR_TICK
        t0 = perf() + period
        k = 0  # slot of the clock grid t0 + k·period (never drifts)
        cycle = 0
        stop = self._stop
        while not stop.is_set():
            deadline = t0 + k * period
            # Until SPIN before the deadline: the frames as they come, the drives'
            # monitoring when due; then spin (the GIL is this thread's: nothing to hand).
            while True:
                remaining = deadline - perf() - SPIN
                if remaining > 0:
                    for fd in wait(fds, (), (), remaining)[0]:
                        poll_of[fd]()
                now = monotonic()
                if now >= next_monitor:
                    for monitor in monitors:
                        monitor(now)
                    next_monitor += MONITOR_TICK
                    if next_monitor <= now:  # a stall: no burst of ticks
                        next_monitor = now + MONITOR_TICK
                if remaining <= 0:
                    break
            while perf() < deadline:
                pass
            lateness = perf() - deadline
            add_lateness(lateness)
            skipped = int(lateness / period) if lateness >= period else 0
            k += skipped  # skip the missed slots, no burst
            if before is not None:
                before(cycle)
            for twin, arm_fds in zip(twins, fds_of):
                if lateness > period / 2:
                    twin.late_syncs += 1
                twin.skipped_slots += skipped
                # The frames that came while this thread was busy (the hooks, the arm
                # before): an RPDO in time for this SYNC is applied at it, as by a drive.
                for fd in wait(arm_fds, (), (), 0)[0]:
                    poll_of[fd]()
                twin._tick(cycle)
            if after is not None:
                after(cycle)
            cycle += 1
            k += 1


class Twin:
    """The emulated robot of one arm (context manager: started on entry).

    :param params: ROS 2 parameter file: its arm (description), the active F/T sensors
        of its ``sensors`` (a box each) and its ``joint_can`` drives (node ids, buses,
        scalings) decide what is emulated (:func:`twin_arm`).
    :param namespace: the arm (``right``, ``/left``...).
    :param port_base: overrides the namespace's default (:func:`twin_addresses`).
    :param sync_period: the clock's period [s].
    :param plant: the arm's dynamics behind the drives: anything with
        ``connect(drive, j, scaling)`` (:meth:`JointPlant.connect`'s wiring) and
        ``position``, ``velocity`` [rad, rad/s]; default :func:`default_plant`'s (a
        :class:`JointPlant`, or the rigid-body plant of an arm with joint torque
        sensors; a robot twin with the simulated operator gives the
        simulation's, :mod:`exo_sim.operator_twin`).
    :raises exo_fusion.sensors.FusionError: for a parameter file that is refused.
    :raises ValueError: for a bad namespace, port base or period, or drive parameters
        joint_can would refuse.
    """

    def __init__(self, params: str | Path, namespace: str = "right", *,
                 port_base: int | None = None, sync_period: float = 1e-3,
                 plant: Any = None) -> None:
        if not (math.isfinite(sync_period) and 1e-4 <= sync_period <= 0.1):
            raise ValueError(f"sync_period must be in [0.1, 100] ms, not {sync_period} s")
        self.params = str(params)
        self.arm = twin_arm(params)
        #: The active F/T sensors (a box each; joint torque sensors have none).
        self.sensors: tuple[str, ...] = self.arm.sensors
        self.addresses = twin_addresses(namespace, port_base, sensors=self.arm.ft_names,
                                        buses=self.arm.buses)
        self.namespace = self.addresses.namespace
        self.sync_period = float(sync_period)
        #: joint_can's drive parameters of the file (node ids, scalings ...).
        self.defaults = dict(self.arm.drives)
        self.node_ids: list[int] = self.arm.node_ids
        self.plant = default_plant(self.arm, self.sync_period) if plant is None else plant
        self.boxes: dict[str, Any] = {}  # sensor -> NetFTEmulator
        self._box_list: tuple[Any, ...] = ()  # the boxes, for the 1 kHz tick (no list each)
        self.buses: list[Any] = []  # EmulatedDriveBus
        self.drives: dict[int, Any] = {}  # node id -> EmulatedDrive
        #: node id -> [(time.time() [s], state)], from the first state on.
        self.events: dict[int, list[tuple[float, str]]] = {}
        self._joint = {nid: j for j, nid in enumerate(self.node_ids)}
        n = len(self.node_ids)
        # Cycle bookkeeping: three slots (cycle % 3), the one of cycle c - 2 is
        # closed when cycle c starts, so a receive thread a little late still
        # files an RPDO under the cycle it arrived in (by its receive stamp).
        self._slot_lock = threading.Lock()
        self._cycle = -1
        self._sync_time = [math.inf] * 3  # time.time() of each slot's SYNC
        self._arrival: list[list[float | None]] = [[None] * n for _ in range(3)]
        self.syncs = 0
        self.complete = 0  # cycles with every RPDO before the next SYNC
        self.missed = 0  # incomplete cycles between the first and the last complete one
        self._incomplete_run = 0  # incomplete since the last complete cycle
        self.late_syncs = 0  # SYNCs sent more than half a period late (incl. skips)
        self.skipped_slots = 0  # periods without a SYNC (the clock was a period late)
        self.late_rpdos = 0  # RPDOs that arrived more than a period after their cycle's SYNC
        self.latency = _Histogram()  # SYNC -> the last RPDO of the cycle
        self.drive_latency = {nid: _Histogram() for nid in self.node_ids}
        self._clock: _Clock | None = None
        self._own_clock = False  # the clock is this twin's own (not a robot's, shared)
        self.started = 0.0  # time.time() of start [s]

    # --- life cycle -----------------------------------------------------------
    def __enter__(self) -> Twin:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def start(self, *, clock: bool = True) -> None:
        """Bind the F/T boxes and the CAN hubs, start the clock.

        :param clock: start a clock of its own; False: a robot's one clock ticks
            it with its other arms (:class:`RobotTwin`).

        :raises exo_drivers.errors.DriverInitializationError: when an F/T port cannot be bound.
        :raises can.CanInitializationError: when a CAN hub's port cannot be bound.
        """
        from exo_drivers import cia402
        from exo_drivers.cia402 import joint_scalings
        from exo_drivers.cia402_emulator import EmulatedDriveBus
        from exo_drivers.netft_emulator import NetFTEmulator

        try:
            for sensor in self.sensors:
                host, port = self.addresses.ft[sensor]
                self.boxes[sensor] = NetFTEmulator(rate=1.0 / self.sync_period,
                                                   records_per_packet=1, host=host, port=port,
                                                   lockstep=True)
            self._box_list = tuple(self.boxes.values())
            scalings = joint_scalings(self.defaults, len(self.node_ids))
            self.started = time.time()
            rated = rated_torque_mnm(self.defaults["rated_torque"], self._joint)
            for hub, (_, ids) in zip(self.addresses.hub_channels, self.addresses.buses):
                bus = EmulatedDriveBus(hub, list(ids), interface="exo_udp", listen_sync=False,
                                       threads=False,  # the clock's thread reads them
                                       rated_torque={nid: rated[nid] for nid in ids})
                self.buses.append(bus)
                for nid, drive in bus.drives.items():
                    j = self._joint[nid]
                    self.plant.connect(drive, j, scalings[j])
                    self.events[nid] = [(self.started, drive.state.value)]
                    drive.on_state_change = self._on_state_change
                    self.drives[nid] = drive
                    bus.network.subscribe(cia402.rpdo_cob(1, nid), self._on_rpdo)
        except BaseException:
            self.close()
            raise
        if clock:
            self._clock, self._own_clock = _Clock([self], self.sync_period), True
            self._clock.start()

    def close(self) -> None:
        """Stop the clock (its own), close the boxes and the buses (idempotent).

        :raises RuntimeError: when its own clock thread had died of an exception (chained).
        """
        failure = self._clock.stop() if self._clock is not None and self._own_clock else None
        for box in self.boxes.values():
            try:
                box.close()
            except Exception:  # noqa: BLE001 - closing: the others still close
                pass
        self.boxes, self._box_list = {}, ()
        for bus in self.buses:  # no receive thread (threads=False): each closes at once
            try:
                bus.close()
            except Exception:  # noqa: BLE001 - closing: the others still close
                pass
        self.buses = []
        if failure is not None:
            raise RuntimeError(f"the twin's clock failed: {failure!r}") from failure

    @property
    def running(self) -> bool:
        return self._clock is not None and self._clock.alive

    # --- commands -------------------------------------------------------------
    def set_wrench(self, sensor: str, wrench: Sequence[float]) -> None:
        """The constant wrench [N, N·m] (Fx, Fy, Fz, Tx, Ty, Tz) one box streams from now on.

        :raises ValueError: for a sensor the parameter file has not, or not six finite values.
        """
        box = self.boxes.get(sensor)
        if box is None:
            raise ValueError(f"no F/T sensor {sensor!r} in {self.params} "
                             f"(sensors: {', '.join(self.sensors)})")
        box.set_wrench(wrench)

    # --- hooks (receive threads) ---------------------------------------------
    def _on_state_change(self, node_id: int, old: Any, new: Any) -> None:
        self.events[node_id].append((time.time(), new.value))

    def _on_rpdo(self, can_id: int, data: bytearray, timestamp: float) -> None:
        j = self._joint.get(can_id - 0x200)
        if j is None:
            return
        t = timestamp or time.time()  # the bus's receive stamp (time.time())
        with self._slot_lock:
            cycle = self._cycle
            if cycle < 0:
                return
            if t < self._sync_time[cycle % 3]:
                cycle -= 1  # it arrived before this cycle's SYNC: the previous one's
                if cycle < 0 or t < self._sync_time[cycle % 3]:
                    self.late_rpdos += 1
                    return
            slot = self._arrival[cycle % 3]
            if slot[j] is None:
                slot[j] = t

    # --- one period (the clock's thread) ---------------------------------------
    def _tick(self, cycle: int) -> None:
        """Period ``cycle``: every box's datagram, then the SYNC on every bus."""
        from exo_drivers.errors import DriverOperationError

        for box in self._box_list:
            if box.streaming:
                try:
                    box.emit()
                except DriverOperationError:
                    pass  # the client stopped the stream meanwhile
        self._advance(cycle)
        for bus in self.buses:
            bus.sync()
        self.syncs += 1

    def _advance(self, cycle: int) -> None:
        """Close cycle ``cycle - 2``, open ``cycle`` (its SYNC goes out now)."""
        with self._slot_lock:
            old = (cycle + 1) % 3  # == (cycle - 2) % 3
            if cycle >= 2:
                self._close(self._arrival[old], self._sync_time[old])
            self._arrival[old] = [None] * len(self.node_ids)
            self._sync_time[cycle % 3] = time.time()
            self._cycle = cycle

    def _close(self, arrival: list[float | None], sync_time: float) -> None:
        if any(t is None for t in arrival):
            if self.complete:
                self._incomplete_run += 1
            return
        last = 0.0
        for nid, t in zip(self.node_ids, arrival):
            dt = t - sync_time  # type: ignore[operator]
            self.drive_latency[nid].add(dt)
            last = max(last, dt)
        self.latency.add(last)
        self.complete += 1
        self.missed += self._incomplete_run
        self._incomplete_run = 0

    # --- results --------------------------------------------------------------
    def summary(self) -> dict[str, Any]:
        """The run as JSON-able data: every drive's state and state changes
        (``time.time()`` [s]), its watchdog events (the master's heartbeat or RPDOs
        lost: when, the last one seen, the delay [s]) and the master heartbeats it
        received, the cycle counters and the SYNC → RPDO latencies [ms]."""
        drives = {str(nid): {"state": d.state.value,
                             "events": [[t, s] for t, s in list(self.events[nid])],
                             # The drive's own watchdogs (0x1016, 0x1400 sub 5): when, why,
                             # the last frame watched (time.time() [s]) and the delay [s].
                             "watchdog": [{"cause": e.cause, "time": e.time,
                                           "last_seen": e.time - e.delay, "delay": e.delay,
                                           "detection_delay": e.detection_delay,
                                           "limit": e.limit, "tick": e.tick,
                                           "old": e.old.value, "new": e.new.value}
                                          for e in list(d.watchdog_events)],
                             "master_heartbeats": d.master_heartbeats,
                             "master_heartbeat_max_gap": d.master_heartbeat_max_gap}
                  for nid, d in sorted(self.drives.items())}
        out: dict[str, Any] = {
            "namespace": self.namespace,
            "sensors": list(self.sensors),
            "drives": drives,
            "cycles": {
                "syncs": self.syncs, "complete": self.complete, "missed": self.missed,
                "incomplete_at_end": self._incomplete_run, "late_syncs": self.late_syncs,
                "skipped_slots": self.skipped_slots, "late_rpdos": self.late_rpdos,
                "latency_ms": self.latency.summary(),
                "drive_latency_ms": {str(nid): h.summary()
                                     for nid, h in self.drive_latency.items()},
                # How late the clock sent its SYNCs (shared by a robot's arms).
                "sync_lateness_ms": (self._clock.lateness.summary()
                                     if self._clock is not None else None),
            },
            "plant": {"position": self.plant.position.tolist(),
                      "velocity": self.plant.velocity.tolist()},
        }
        if self.arm.torque_joints:  # an arm with joint torque sensors (none on EXO-UL8)
            config = self.arm.config
            out["torque_sensors"] = list(config.arm.of_kind("joint_torque", config.sensors))
        return out

    def ready(self) -> dict[str, Any]:
        """Where the arm listens: ``{"namespace", "ft": {sensor: "host:port"}, "can":
        [bus specs]}`` (``exo twin --json``'s ``{"ready": ...}`` line)."""
        return {"namespace": self.namespace,
                "ft": {s: f"{self.addresses.ft[s][0]}:{self.addresses.ft[s][1]}"
                       for s in self.sensors},
                "can": list(self.addresses.bus_specs)}

    def ready_line(self) -> str:
        """The one line ``exo twin`` prints when it listens."""
        return ready_text(self.ready())


def ready_text(ready: Mapping[str, Any]) -> str:
    """:meth:`Twin.ready` as the line ``exo twin`` prints without ``--json``."""
    ft = " ".join(f"{s}={where}" for s, where in ready["ft"].items())
    return f"exo twin: /{ready['namespace']} ready ft {ft} can {' '.join(ready['can'])}"


#: The keys of the lines ``exo twin --json`` prints besides its summary (each line one
#: JSON object): an arm's ``{"ready": Twin.ready()}``, ``{"status": ...}`` answering
#: ``{"status": true}``, and ``{"news": "..."}`` of the simulated operator.
JSON_EVENTS = frozenset({"ready", "status", "news"})


def json_event(line: str) -> tuple[str, Any] | None:
    """``(key, value)`` of an ``exo twin --json`` event line (:data:`JSON_EVENTS`),
    None for any other line (the summary, or not JSON)."""
    try:
        obj = json.loads(line)
    except json.JSONDecodeError:
        return None
    if isinstance(obj, dict) and len(obj) == 1 and set(obj) <= JSON_EVENTS:
        return next(iter(obj.items()))
    return None


class RobotTwin:
    """Every arm of a robot in one process: one :class:`Twin` per arm, ticked by one
    clock (context manager: started on entry, all or none).

    :param arms: (parameter file, namespace, port base or None) per arm.
    :param sync_period: the clock's period [s].
    :param plants: namespace -> that arm's plant (:class:`Twin`'s ``plant``).
    :param operator: the robot's simulated operator (:mod:`exo_sim.operator_twin`): the
        clock's ``hooks`` (:class:`_Clock`), and its ``summary()`` in :meth:`summary`.
    :raises ValueError: for no arm, a duplicate namespace, or what :class:`Twin` refuses.
    :raises exo_fusion.sensors.FusionError: for a parameter file that is refused.
    """

    def __init__(self, arms: Sequence[tuple[str | Path, str, int | None]], *,
                 sync_period: float = 1e-3, plants: Mapping[str, Any] | None = None,
                 operator: Any = None) -> None:
        if not arms:
            raise ValueError("a robot twin needs at least one arm")
        plants = dict(plants or {})
        self.twins: dict[str, Twin] = {}
        for params, namespace, port_base in arms:
            twin = Twin(params, namespace, port_base=port_base, sync_period=sync_period,
                        plant=plants.get(_name(namespace)))
            if twin.namespace in self.twins:
                raise ValueError(f"duplicate arm namespace {twin.namespace!r}")
            self.twins[twin.namespace] = twin
        self.sync_period = float(sync_period)
        self.operator = operator
        self._clock: _Clock | None = None

    @classmethod
    def of_robot(cls, robot: str | Path, **kwargs: Any) -> RobotTwin:
        """The twin of a robot file's arms (:func:`exo_bringup.robot.load_robot`).

        :raises ValueError: for a robot file that is refused.
        """
        from .robot import load_robot

        return cls([(a.params, a.namespace, a.port_base) for a in load_robot(robot)], **kwargs)

    def __enter__(self) -> RobotTwin:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def start(self) -> None:
        """Bind every arm's boxes and hubs, then start the one clock.

        :raises exo_drivers.errors.DriverInitializationError, can.CanInitializationError:
            when a port cannot be bound (the arms started are closed again).
        """
        try:
            for twin in self.twins.values():
                twin.start(clock=False)
        except BaseException:
            self.close()
            raise
        self._clock = _Clock(list(self.twins.values()), self.sync_period, self.operator)
        for twin in self.twins.values():
            twin._clock = self._clock
        self._clock.start()

    def close(self) -> None:
        """Stop the clock, then close every arm (idempotent).

        :raises RuntimeError: when the clock thread had died of an exception (chained).
        """
        failure = self._clock.stop() if self._clock is not None else None
        for twin in self.twins.values():
            try:
                twin.close()
            except RuntimeError as exc:  # the others still close
                failure = failure or exc
        if failure is not None:
            raise RuntimeError(f"the twin's clock failed: {failure!r}") from failure

    @property
    def running(self) -> bool:
        return self._clock is not None and self._clock.alive

    def status(self) -> dict[str, Any]:
        """The clock's counters now (``exo twin``'s ``{"status": true}``): ``time.time()``
        [s] and per arm the SYNCs sent, cycles complete and missed so far, and its drives
        in Operation Enabled now; with a simulated operator, ``"operator"``: its
        :meth:`~exo_sim.operator_twin.SimulatedOperator.status`."""
        from exo_drivers.cia402 import State

        out: dict[str, Any] = {
            "time": time.time(),
            "arms": {ns: {"syncs": t.syncs, "complete": t.complete, "missed": t.missed,
                          "enabled": sum(d.state is State.OPERATION_ENABLED
                                         for d in t.drives.values())}
                     for ns, t in self.twins.items()}}
        if self.operator is not None:
            out["operator"] = self.operator.status()
        return out

    def summary(self) -> dict[str, Any]:
        """``{"arms": {namespace: Twin.summary()}}``, and ``"operator"`` (its summary)
        with a simulated operator."""
        out: dict[str, Any] = {"arms": {ns: twin.summary() for ns, twin in self.twins.items()}}
        if self.operator is not None:
            out["operator"] = self.operator.summary()
        return out


# --- exo twin ------------------------------------------------------------------

_COMMAND_KEYS = frozenset({"wrench", "stop", "status", "namespace"})


def apply_command(twin: Twin | Mapping[str, Twin], line: str, wrenches: bool = True) -> str:
    """Apply one stdin command line: ``"stop"`` for ``{"stop": true}``, ``"status"`` for
    ``{"status": true}`` (the caller prints :meth:`RobotTwin.status`), else ``""``.

    :param twin: the arm, or the robot's arms by namespace: a ``"namespace"``
        field picks the arm of a ``"wrench"`` (default the first).
    :param wrenches: whether ``"wrench"`` commands are taken (not with a simulated
        operator: its cuffs make the wrenches).
    :raises ValueError: for a line that is no command (nothing is changed).
    """
    twins = {twin.namespace: twin} if isinstance(twin, Twin) else dict(twin)
    try:
        cmd = json.loads(line)
    except json.JSONDecodeError as exc:
        raise ValueError(f"not JSON: {exc.msg}") from exc
    if not isinstance(cmd, dict) or not set(cmd) - {"namespace"} or set(cmd) - _COMMAND_KEYS:
        raise ValueError('expected {"wrench": {"<sensor>": [fx, fy, fz, tx, ty, tz]}} '
                         '(and "namespace": "<arm>"), {"status": true} or {"stop": true}')
    namespace = cmd.get("namespace")
    if namespace is None:
        arm = next(iter(twins.values()))
    elif not isinstance(namespace, str) or namespace.strip("/") not in twins:
        raise ValueError(f"no arm {namespace!r} (arms: {', '.join(twins)})")
    else:
        arm = twins[namespace.strip("/")]
    given = cmd.get("wrench", {})
    if not isinstance(given, dict):
        raise ValueError('"wrench" must map sensor names to six numbers')
    if given and not wrenches:
        raise ValueError("the simulated operator's cuffs make the wrenches (--operator): "
                         "no wrench commands")
    checked = {}
    for sensor, wrench in given.items():  # check all before applying any
        if sensor not in arm.boxes:
            raise ValueError(f"no F/T sensor {sensor!r} on /{arm.namespace} "
                             f"(sensors: {', '.join(arm.sensors)})")
        if not isinstance(wrench, list) or len(wrench) != 6 or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                for v in wrench):
            raise ValueError(f"wrench of {sensor!r} must be six finite numbers [N, N·m]")
        checked[sensor] = wrench
    for sensor, wrench in checked.items():
        arm.set_wrench(sensor, wrench)
    if cmd.get("stop") is True:
        return "stop"
    return "status" if cmd.get("status") is True else ""


def _lines(stream: IO[str]) -> Iterator[str]:
    """Lines of a stream; of a real file descriptor with os.read, so that a daemon
    thread blocked here holds no lock of sys.stdin's buffer at interpreter exit."""
    try:
        fd = stream.fileno()
    except (AttributeError, OSError, ValueError):
        yield from stream
        return
    pending = b""
    while True:
        try:
            chunk = os.read(fd, 4096)
        except OSError:
            chunk = b""
        if not chunk:
            if pending:
                yield pending.decode(errors="replace")
            return
        pending += chunk
        *lines, pending = pending.split(b"\n")
        for line in lines:
            yield line.decode(errors="replace") + "\n"


def run(params: str | None, namespace: str = "right", port_base: int | None = None,
        json_out: bool = False, seconds: float | None = None, *, robot: str | None = None,
        stdin: IO[str] | None = None, stdout: IO[str] | None = None,
        stderr: IO[str] | None = None,
        make_twin: Callable[[], RobotTwin] | None = None, linger: float = 0.0,
        stop_with_parent: bool = False) -> int:
    """``exo twin``: run the twin until SIGINT/SIGTERM, ``{"stop": true}`` on stdin
    or ``seconds``; print the ready line, and at the end with ``json_out`` one JSON
    object (with ``json_out`` stdout has JSON lines only: :data:`JSON_EVENTS`). With
    ``robot`` (a robot file, instead of ``params``, ``namespace`` and ``port_base``)
    every arm of the file: one ready line per arm, the JSON ``{"arms": {namespace:
    ...}}``. ``make_twin`` builds the robot's twin instead (a
    robot file's with the simulated operator, ``exo twin --operator``; its
    ``ValueError`` is a refusal too). Returns the exit status (2: a refused robot or
    parameter file, or a port taken).

    :param linger: after SIGINT, go on for up to this long [s] while a drive is still in
        Operation Enabled or NMT Operational: a launch's Ctrl-C reaches the twin and the
        hosts at once, and the robot must outlive their walk-down (torque off, confirmed
        by the drives, by PDO or else by SDO, then NMT Pre-operational: the end of a
        master's close). SIGTERM ends it at once.
    :param stop_with_parent: stop when the parent process is gone (a bringup's own
        twin, in a process group of its own: nothing else would stop it).
    """
    stop = threading.Event()
    # A signal only sets ``stop`` (also one the exo command's handler took before).
    with StopOnSignals(stop, armed=True) as signals:
        return _run(params, namespace, port_base, robot, json_out, seconds, stop,
                    sys.stdin if stdin is None else stdin,
                    sys.stdout if stdout is None else stdout,
                    sys.stderr if stderr is None else stderr, make_twin,
                    linger=linger, signals=signals,
                    parent=os.getppid() if stop_with_parent else None)


def _linger(twin: RobotTwin, signals: StopOnSignals, seconds: float) -> None:
    """After SIGINT: run on while any drive is in Operation Enabled or NMT Operational
    (its host's close not done: the torque off may still be confirmed by SDO, which
    needs the drive there), until SIGTERM or ``seconds`` (see :func:`run`'s
    ``linger``)."""
    from exo_drivers.cia402 import State

    deadline = time.monotonic() + seconds
    while (twin.running and signals.last != signal.SIGTERM
           and time.monotonic() < deadline
           and any(d.state is State.OPERATION_ENABLED or d.node.nmt.state == "OPERATIONAL"
                   for arm in twin.twins.values() for d in arm.drives.values())):
        time.sleep(0.01)


def _run(params: str | None, namespace: str, port_base: int | None, robot: str | None,
         json_out: bool, seconds: float | None, stop: threading.Event, stdin: IO[str],
         stdout: IO[str], stderr: IO[str],
         make_twin: Callable[[], RobotTwin] | None = None, *, linger: float = 0.0,
         signals: StopOnSignals | None = None, parent: int | None = None) -> int:
    import can
    from exo_drivers.errors import DriverError
    from exo_fusion.sensors import FusionError

    try:
        if (params is None) == (robot is None):
            raise ValueError("give a parameter file or a robot file (--robot), not both")
        if make_twin is not None:
            twin = make_twin()
        else:
            twin = (RobotTwin.of_robot(robot) if robot is not None
                    else RobotTwin([(params, namespace, port_base)]))
        twin.start()
    except (FusionError, DriverError, can.CanError, ValueError, OSError) as exc:
        print("exo twin: " + " ".join(str(exc).split()), file=stderr, flush=True)
        return 2
    # This process is the robot: a thread waiting for the GIL gets it within
    # SWITCH_INTERVAL (default 5 ms: the clock would wait whole periods behind
    # a receive thread), and a full collection has nothing old to walk.
    sys.setswitchinterval(SWITCH_INTERVAL)
    gc.freeze()
    said = threading.Lock()  # the stdin thread's lines and this one's, whole

    def say(line: str) -> None:
        with said:
            stdout.write(line + "\n")
            stdout.flush()

    def news(line: str) -> None:  # the operator's lines; with --json, JSON only
        say(json.dumps({"news": line.removeprefix("exo twin: ")}) if json_out else line)

    try:
        for arm in twin.twins.values():
            say(json.dumps({"ready": arm.ready()}) if json_out else arm.ready_line())
        if twin.operator is not None:
            news(twin.operator.ready_line())

        def commands() -> None:
            for line in _lines(stdin):  # EOF ends the commands, not the twin
                if not line.strip():
                    continue
                try:
                    action = apply_command(twin.twins, line, wrenches=twin.operator is None)
                except ValueError as exc:
                    print(f"exo twin: command refused: {exc}", file=stderr, flush=True)
                    continue
                if action == "stop":
                    stop.set()
                elif action == "status":
                    say(json.dumps({"status": twin.status()}) if json_out
                        else "exo twin: status " + json.dumps(twin.status()))

        threading.Thread(target=commands, name="twin stdin", daemon=True).start()
        deadline = None if seconds is None else time.monotonic() + seconds
        while not stop.is_set() and twin.running:
            wait = 0.5 if deadline is None else min(0.5, deadline - time.monotonic())
            if wait <= 0:
                break
            stop.wait(wait)
            if twin.operator is not None:  # the operator's news (set off, done)
                for line in twin.operator.news():
                    news(line)
            if parent is not None and os.getppid() != parent:
                print("exo twin: its parent process is gone: stopping", file=stderr,
                      flush=True)
                break
        if linger > 0 and signals is not None and signals.signum == signal.SIGINT:
            _linger(twin, signals, linger)
    finally:
        status = 0
        try:
            twin.close()
        except RuntimeError as exc:  # the clock died (of a hook too): what ran is kept
            print(f"exo twin: {exc}", file=stderr, flush=True)
            status = 1
    if twin.operator is not None:  # what happened in the last half second
        for line in twin.operator.news():
            news(line)
    if json_out:
        summary = twin.summary() if robot is not None else twin.summary()["arms"][
            next(iter(twin.twins))]  # one arm: its summary as it always was
        say(json.dumps(summary))
    return status


class TwinError(RuntimeError):
    """``exo twin`` did not start, or did not end as it should."""


class TwinProcess:
    """``exo twin PARAMS --json`` (or ``exo twin --robot FILE --json``) as a child
    process (context manager: started on entry, always reaped on exit).

    :param params: the arm's parameter file; None with ``robot``.
    :param robot: a robot file instead (every arm of it in the one child):
        :attr:`arms` has each arm's addresses, :attr:`addresses` the first's.
    :param ready_timeout: how long to wait for the ready line(s) [s].
    :param module: the child's module (``python -m``): ``exo_sim.operator_twin`` for a
        twin with the simulated operator (``args`` ``--operator TASK``).
    :param args: more arguments for it.
    :raises ValueError: for both or neither of ``params`` and ``robot``, or a
        robot file that is refused.
    """

    def __init__(self, params: str | Path | None = None, namespace: str = "right", *,
                 robot: str | Path | None = None,
                 port_base: int | None = None, seconds: float | None = None,
                 ready_timeout: float = 60.0, env: Mapping[str, str] | None = None,
                 module: str = "exo_bringup.twin", args: Sequence[str] = ()) -> None:
        if (params is None) == (robot is None):
            raise ValueError("TwinProcess takes a parameter file or a robot file (robot=), "
                             "not both")
        self.robot: str | None = None
        if robot is not None:
            from .robot import load_robot

            arms = load_robot(robot)  # refused here, before a child starts
            self.robot = str(arms.path)
            #: namespace -> the arm's addresses (one for a parameter file).
            self.arms = {a.namespace: a.addresses for a in arms}
        else:  # the file's F/T sensors and buses
            from exo_fusion.sensors import FusionError

            try:
                addresses = arm_addresses(params, namespace, port_base)
            except (FusionError, ValueError):  # the child says why, at start()
                addresses = twin_addresses(namespace, port_base)
            self.arms = {addresses.namespace: addresses}
        self.params = str(params) if params is not None else self.robot
        self.addresses = next(iter(self.arms.values()))
        self.namespace = self.addresses.namespace
        self.port_base = port_base
        self.seconds = seconds
        self.ready_timeout = ready_timeout
        self.env = dict(os.environ if env is None else env)
        self.module, self.args = module, list(args)
        self.proc: subprocess.Popen[str] | None = None
        self.ready_line = ""  # the first arm's
        self.ready_lines: list[str] = []  # one per arm
        self._lines: queue.Queue[str | None] = queue.Queue()
        self._stdout: list[str] = []
        self._stderr: list[str] = []
        self._readers: list[threading.Thread] = []

    def __enter__(self) -> TwinProcess:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def stderr(self) -> str:
        """What the child wrote to stderr so far."""
        return "".join(self._stderr)

    @property
    def stdout(self) -> str:
        """What the child wrote to stdout so far."""
        return "".join(self._stdout)

    def start(self) -> str:
        """Start the child and wait for its ready line (returned; of a robot: every
        arm's, the first one's returned).

        :raises TwinError: when it exits or is not ready within ``ready_timeout``
            (the message carries its stderr); the child is reaped.
        """
        if self.robot is not None:
            cmd = [sys.executable, "-m", self.module, "--robot", self.robot, "--json"]
        else:
            cmd = [sys.executable, "-m", self.module, str(self.params),
                   "--namespace", self.namespace, "--json"]
        cmd += [*self.args, "--stop-with-parent"]
        if self.port_base is not None and self.robot is None:
            cmd += ["--port-base", str(self.port_base)]
        if self.seconds is not None:
            cmd += ["--seconds", str(self.seconds)]
        # A process group of its own: a terminal's Ctrl-C reaches the caller only, which
        # walks its drives down and then stops the twin (the robot outlives the host).
        self.proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True, env=self.env,
                                     process_group=0)
        self._readers = [threading.Thread(target=self._read_out, daemon=True),
                         threading.Thread(target=self._read_err, daemon=True)]
        for t in self._readers:
            t.start()
        deadline = time.monotonic() + self.ready_timeout
        while True:
            try:
                line = self._lines.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                line = None
                what = f"no ready line within {self.ready_timeout:g} s"
            else:
                what = "exited before it was ready"
            event = None if line is None else json_event(line)
            if event is not None and event[0] == "ready":
                self.ready_lines.append(ready_text(event[1]))
                if len(self.ready_lines) == len(self.arms):
                    self.ready_line = self.ready_lines[0]
                    return self.ready_line
                continue
            if line is None:
                self.close()
                arms = ", ".join(f"/{ns}" for ns in self.arms)
                raise TwinError(f"exo twin {self.params} {arms}: {what}; "
                                f"stderr: {self.stderr.strip() or '(empty)'}")

    def _read_out(self) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        for line in self.proc.stdout:
            self._stdout.append(line)
            self._lines.put(line)
        self._lines.put(None)

    def _read_err(self) -> None:
        assert self.proc is not None and self.proc.stderr is not None
        for line in self.proc.stderr:
            self._stderr.append(line)

    def send(self, command: Mapping[str, Any] | str) -> None:
        """Write one command line to the child's stdin (a dict goes as JSON).

        :raises TwinError: when the child is not running.
        """
        if self.proc is None or self.proc.poll() is not None or self.proc.stdin is None:
            raise TwinError("exo twin is not running")
        line = command if isinstance(command, str) else json.dumps(command)
        try:
            self.proc.stdin.write(line.rstrip("\n") + "\n")
            self.proc.stdin.flush()
        except OSError as exc:
            raise TwinError(f"cannot write to exo twin: {exc}") from exc

    def status(self, timeout: float = 10.0) -> dict[str, Any]:
        """The twin's counters now (:meth:`RobotTwin.status`: ``{"status": true}`` on its
        stdin, its answer line read back).

        :raises TwinError: when it does not answer within ``timeout`` [s].
        """
        self.send({"status": True})
        deadline = time.monotonic() + timeout
        while True:
            try:
                line = self._lines.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                line = None
            if line is None:
                raise TwinError(f"exo twin gave no status within {timeout:g} s; stderr: "
                                f"{self.stderr.strip() or '(empty)'}")
            event = json_event(line)
            if event is not None and event[0] == "status":
                return event[1]

    def set_wrench(self, sensor: str, wrench: Sequence[float],
                   namespace: str | None = None) -> None:
        """Have one box stream a constant wrench [N, N·m] (asynchronous: takes
        effect when the child has read the line).

        :param namespace: the arm (a robot's; default the first).
        """
        command: dict[str, Any] = {"wrench": {sensor: [float(v) for v in wrench]}}
        if namespace is not None:
            command["namespace"] = namespace
        self.send(command)

    def stop(self, sig: int = signal.SIGINT, timeout: float = 30.0) -> dict[str, Any]:
        """Signal the child, wait for it and return its JSON summary.

        :raises TwinError: when it does not end in ``timeout`` (then killed),
            ends with a non-zero status or prints no JSON.
        """
        if self.proc is None:
            raise TwinError("exo twin was not started")
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            code = self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.close()
            raise TwinError(f"exo twin did not end within {timeout:g} s of signal {sig}; "
                            f"stderr: {self.stderr.strip() or '(empty)'}") from None
        for t in self._readers:
            t.join(timeout=5)
        if code != 0:
            raise TwinError(f"exo twin exited with status {code}; stderr: "
                            f"{self.stderr.strip() or '(empty)'}")
        for line in reversed(self._stdout):  # the last line that is no event
            if line.startswith("{") and json_event(line) is None:
                return json.loads(line)
        raise TwinError("exo twin printed no JSON summary")

    @property
    def returncode(self) -> int | None:
        return None if self.proc is None else self.proc.poll()

    def close(self) -> None:
        """Kill the child if it still runs, and reap it (idempotent)."""
        proc = self.proc
        if proc is None:
            return
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=10)
        for stream in (proc.stdin, proc.stdout, proc.stderr):
            try:
                if stream is not None:
                    stream.close()
            except OSError:
                pass
        for t in self._readers:
            t.join(timeout=5)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The twin's command line: ``exo twin``'s and ``python -m exo_bringup.twin``'s
    (check them with :func:`check_arguments`)."""
    parser.add_argument("params", nargs="?", default=None,
                        help="ROS 2 parameter file (its sensors decide the F/T boxes)")
    parser.add_argument("--robot", default=None, metavar="FILE",
                        help="a robot file (config/robot_bimanual.yaml): every arm it lists, "
                             "in this one process, instead of PARAMS")
    parser.add_argument("--namespace", default=None, help="arm namespace (default right)")
    parser.add_argument("--port-base", type=int, default=None,
                        help="first port (default: fixed per namespace, right 27100)")
    parser.add_argument("--json", action="store_true",
                        help="stdout carries JSON only, one object a line: each arm's "
                             '{"ready": ...}, {"status": ...} answers, the operator\'s '
                             '{"news": ...}, and at the end the summary (drive states, '
                             "cycles)")
    parser.add_argument("--seconds", type=float, default=None, help="stop after this long")
    parser.add_argument("--linger", type=float, default=0.0, metavar="S",
                        help="after SIGINT, run on for up to S seconds while a drive is in "
                             "Operation Enabled or NMT Operational (the launch files: 4, so "
                             "that the hosts' walk-down and close find the robot there); "
                             "SIGTERM stops at once")
    parser.add_argument("--stop-with-parent", action="store_true",
                        help="stop when the parent process is gone (TwinProcess: the "
                             "twin runs in a process group of its own)")


def check_arguments(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Refuse a command line that gives both or neither of PARAMS and ``--robot``, or
    ``--robot`` with ``--namespace``/``--port-base`` (the robot file has them); fill
    in the default namespace.

    :raises SystemExit: status 2, through ``parser.error`` (usage and the reason).
    """
    if args.robot is not None:
        if args.params is not None:
            parser.error("PARAMS and --robot exclude each other (the robot file names "
                         "each arm's parameter file)")
        if args.namespace is not None or args.port_base is not None:
            parser.error("--namespace and --port-base are the robot file's with --robot")
    elif args.params is None:
        parser.error("give a parameter file (PARAMS) or a robot file (--robot FILE)")
    if not (math.isfinite(args.linger) and 0.0 <= args.linger <= 60.0):
        parser.error(f"--linger must be in [0, 60] s, not {args.linger}")
    if args.namespace is None:
        args.namespace = "right"


def run_arguments(args: argparse.Namespace) -> int:
    """:func:`run` of a command line checked by :func:`check_arguments`."""
    return run(args.params, args.namespace, args.port_base, args.json, args.seconds,
               robot=args.robot, linger=args.linger, stop_with_parent=args.stop_with_parent)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m exo_bringup.twin PARAMS [...]`` (or ``--robot FILE [...]``): :func:`run`
    from its command line
    (what ``exo twin`` runs; the bringup and the launch files start the twin so, with
    no dependency on the ``exo`` command's package). SIGINT and SIGTERM stop it with
    status 0; once it is done both are ignored (the process is ending).

    :returns: the exit status of :func:`run`.
    """
    parser = argparse.ArgumentParser(prog="exo twin",
                                     description="the emulated robot of one arm, or of every "
                                                 "arm of a robot file")
    add_arguments(parser)
    args = parser.parse_args(argv)
    check_arguments(parser, args)
    with StopOnSignals(armed=True, ignore_after=argv is None):
        return run_arguments(args)


if __name__ == "__main__":
    raise SystemExit(main())
