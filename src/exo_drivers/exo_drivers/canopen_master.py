"""CANopen master for the CiA 402 joint drives of one arm (no ROS).

Start-up goes through the ``canopen`` package: per bus a ``canopen.Network``
on python-can, per drive a ``RemoteNode`` with the drive's EDS; over SDO the
master maps the PDOs of :data:`cia402.MAPPED_PDOS` (TPDO1 statusword/position/
torque and RPDO1 controlword/target torque, both synchronous; every other PDO
is disabled), selects cyclic synchronous torque (mode 10), sets the heartbeat,
checks the rated torque, then starts the nodes (NMT) and the SYNC producer.

The cyclic path runs in the networks' receive threads and decodes the PDOs
with precompiled structs: every TPDO1 walks the drive's state machine
(fault reset included) toward Operation Enabled, or away from it when torque
is off; once every drive of the arm has sent its TPDO1 in a cycle, the
counts go through a :class:`cia402.FeedbackDecoder` (velocity = backward
difference of the positions over the SYNC period) and ``on_cycle`` gets the
joint states. Commands go out as RPDOs at once; a command older
than ``command_timeout`` is never applied (zero torque is sent instead).
EMCY, a lost heartbeat, a drive in Fault, a missing cycle or a drive that
missed more cycles than its budget (:mod:`.missed_cycles`, per drive, counted
against the SYNCs of its bus) take the torque off the whole arm until
:meth:`CiA402Master.reset`. The master's own heartbeat,
which every drive watches (0x1016), goes out only while cycles complete
(:meth:`CiA402Master.heartbeat_gate`): a stuck control path stops the drives.
"""

from __future__ import annotations

import logging
import select
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import canopen
import numpy as np
from canopen.sdo.exceptions import SdoError

from . import canopen_io, cia402
from .cia402 import JointScaling, PdoLayout, State
from .eds import default_eds_path
from .errors import DecodeError, DriverInitializationError, DriverOperationError
from .missed_cycles import MissedCycles

logger = logging.getLogger(__name__)

MAX_BUS_LOAD = 0.9
#: Time a drive has to leave Fault after :meth:`CiA402Master.reset` [s].
RESET_GRACE = 0.5
NMT_OPERATIONAL = 0x05
#: Longest wait for 0x6061 (modes of operation display) to show the mode written to
#: 0x6060 [s], and the pause between its reads [s].
MODE_DISPLAY_WAIT = 0.1
MODE_DISPLAY_POLL = 0.02
#: Interfaces without a wire (in-process): bus load is reported, not enforced.
WIRELESS_INTERFACES = frozenset({"virtual"})
#: Interfaces on which the master's own SYNC comes into its frame stream, in bus
#: order, so that it counts them there as another node's: SocketCAN's SYNC producer is
#: the kernel's (BCM), looped back to the master's raw socket; on a virtual bus the
#: SYNC task puts each SYNC into the master's own queue just before it sends it to the
#: others. (Not receive_own_messages: it echoes every frame, the RPDOs too, and put
#: the master seconds behind under the tests' load.)
ECHOING_INTERFACES = frozenset({"socketcan", "virtual"})
#: How long close() waits for the transmit lock [s] before it closes without the
#: drives' Shutdown.
CLOSE_LOCK_WAIT = 1.0
#: [s] how long close() waits for each drive's answer to its SDO Shutdown (a
#: drive on a bus that is gone must not hold the close up for the configuration's
#: ``sdo_timeout`` per drive; its heartbeat watchdog stops it).
CLOSE_SDO_TIMEOUT = 0.2
#: Complete cycles after which a bus with no SYNC counted is reported (no missed-cycle
#: count on it: e.g. SocketCAN's loopback switched off).
SYNC_SILENCE_CYCLES = 100


@dataclass(frozen=True)
class BusConfig:
    """One CAN bus and the node ids of the drives on it."""

    channel: str
    node_ids: tuple[int, ...]


def parse_buses(specs: Sequence[str]) -> list[BusConfig]:
    """Parse ``["can0=1,2", "can1=3,4"]`` (channel = node ids; the last ``=`` splits,
    so a channel may be a URL with a query).

    :raises DriverInitializationError: for a malformed entry, a node id out
        of 1-127, or an id on two buses.
    """
    buses: list[BusConfig] = []
    seen: set[int] = set()
    for spec in specs:
        channel, sep, ids = str(spec).rpartition("=")
        if not sep or not channel.strip():
            raise DriverInitializationError(f"bus {spec!r} is not 'channel=id,id,...'")
        try:
            node_ids = tuple(int(x) for x in ids.split(",") if x.strip())
        except ValueError as exc:
            raise DriverInitializationError(f"bus {spec!r}: node ids must be integers") from exc
        if not node_ids:
            raise DriverInitializationError(f"bus {spec!r} has no node ids")
        for nid in node_ids:
            if not 1 <= nid <= 127:
                raise DriverInitializationError(f"bus {spec!r}: node id {nid} is not in 1-127")
            if nid in seen:
                raise DriverInitializationError(f"node id {nid} is on two buses")
            seen.add(nid)
        buses.append(BusConfig(channel.strip(), node_ids))
    return buses


def check_bus_loads(buses: Sequence[BusConfig], sync_period: float, bitrate: float,
                    limit: float = MAX_BUS_LOAD) -> dict[str, float]:
    """Bus load per channel [0-1]: one SYNC plus one frame per PDO the master maps
    on each drive (:data:`cia402.MAPPED_PDOS`: TPDO1 8 bytes + RPDO1 4 bytes),
    worst-case bit stuffing.

    :raises DriverInitializationError: when a bus is above ``limit``.
    """
    sizes = cia402.mapped_pdo_sizes()
    loads = {b.channel: cia402.bus_load(len(b.node_ids), sync_period, bitrate, sizes)
             for b in buses}
    over = {c: v for c, v in loads.items() if v > limit}
    if over:
        detail = ", ".join(f"{c} {v:.0%}" for c, v in over.items())
        raise DriverInitializationError(
            f"bus load above {limit:.0%} ({detail}) at a {sync_period * 1e3:g} ms cycle: "
            "spread the drives over more buses or lengthen sync_period")
    return loads


@dataclass(frozen=True)
class DriveWatchdogs:
    """What every drive is told to watch, and how it reacts (CiA 301 / CiA 402).

    :param master_node_id: the master's node id: its heartbeat is COB-ID 0x700 + it.
    :param consumer_time: the drive's consumer heartbeat time for the master (0x1016
        sub 1) [s]: a heartbeat missing for longer than this is a heartbeat event.
    :param abort_option: the 0x6007 abort connection option code (3 quick stop).
    :param rpdo_timeout: RPDO1 event timer (0x1400 sub 5) [s], the RPDO's reception
        deadline on the drive; 0 = not monitored.
    """

    master_node_id: int = 127
    consumer_time: float = 0.15
    abort_option: int = cia402.ABORT_QUICK_STOP
    rpdo_timeout: float = 0.2


def configure_drive(node: canopen.RemoteNode, sync_period: float,
                    heartbeat_period: float, watchdogs: DriveWatchdogs | None = None) -> None:
    """Configure one drive over SDO for the cyclic path (it must be pre-operational):
    only the PDOs of :data:`cia402.MAPPED_PDOS`, synchronous (every SYNC), cyclic
    synchronous torque (mode 10), its heartbeat, the communication cycle period and
    the watchdogs (consumer heartbeat 0x1016 sub 1, abort connection 0x6007, RPDO1
    deadline 0x1400 sub 5). Every value the cyclic path and the watchdogs rely on is
    read back: the mode through 0x6061 (modes of operation display), polled for up
    to :data:`MODE_DISPLAY_WAIT`.

    canopen subscribes the node's PDO maps to their COB-IDs when they are saved; the
    master decodes the TPDOs itself and only sends the RPDOs, so those listeners (a
    lock and a notify per frame on the 1 kHz path) are removed again.

    :raises SdoError: when the drive refuses a write or a read.
    :raises DriverInitializationError: when a value reads back other than written
        (the message names the drive and the object).
    """
    wd = watchdogs or DriveWatchdogs()
    node.tpdo.read(from_od=True)
    node.rpdo.read(from_od=True)
    for pdo in list(node.tpdo.map.values()) + list(node.rpdo.map.values()):
        pdo.clear()
        pdo.enabled = False
    rpdo_ms = int(round(wd.rpdo_timeout * 1000))
    for kind, number, entries in cia402.MAPPED_PDOS:
        pdo = (node.tpdo if kind == "tpdo" else node.rpdo)[number]
        for e in entries:
            pdo.add_variable(e.index, e.subindex)
        pdo.trans_type = 1  # synchronous, every SYNC
        if kind == "rpdo":
            pdo.event_timer = rpdo_ms  # 0x1400 sub 5: the reception deadline [ms]
        pdo.enabled = True
    node.tpdo.save()
    node.rpdo.save()
    subscribers = node.network.subscribers
    # read() and save() may each have subscribed a map; the RPDOs' maps listen to the
    # master's own frames, which a bus that echoes them (a virtual bus with
    # receive_own_messages) would hand to canopen's PDO decoder and its lock.
    for pdo in list(node.tpdo.map.values()) + list(node.rpdo.map.values()):
        listeners = subscribers.get(pdo.cob_id, [])
        listeners[:] = [cb for cb in listeners if cb != pdo.on_message]
    entry = cia402.consumer_heartbeat_entry(wd.master_node_id,
                                            int(round(wd.consumer_time * 1000)))
    writes = (
        (cia402.MODES_OF_OPERATION, None, cia402.MODE_CYCLIC_SYNC_TORQUE,
         cia402.MODES_OF_OPERATION_DISPLAY),
        (cia402.PRODUCER_HEARTBEAT_TIME, None, int(round(heartbeat_period * 1000)), None),
        (cia402.COMMUNICATION_CYCLE_PERIOD, None, int(round(sync_period * 1e6)), None),
        (cia402.CONSUMER_HEARTBEAT_TIME, 1, entry, None),
        (cia402.ABORT_CONNECTION_OPTION, None, wd.abort_option, None),
    )
    for index, sub, value, _ in writes:
        (node.sdo[index] if sub is None else node.sdo[index][sub]).raw = value
    checks = [(index if shown is None else shown, sub, value) for index, sub, value, shown in writes]
    checks.append((cia402.RPDO1_COMMUNICATION, cia402.EVENT_TIMER_SUBINDEX, rpdo_ms))
    for index, sub, value in checks:
        got = (node.sdo[index] if sub is None else node.sdo[index][sub]).raw
        if index == cia402.MODES_OF_OPERATION_DISPLAY:
            # 0x6061 follows 0x6060 once the drive has switched modes, which need not
            # be done when the SDO write is acknowledged: a few reads, MODE_DISPLAY_WAIT.
            deadline = time.monotonic() + MODE_DISPLAY_WAIT
            while got != value and time.monotonic() < deadline:
                time.sleep(MODE_DISPLAY_POLL)
                got = node.sdo[index].raw
        if got != value:
            where = f"0x{index:04X}" + ("" if sub is None else f" sub {sub}")
            raise DriverInitializationError(
                f"drive {node.id}: object {where} reads back {got} (0x{got:X}) after "
                f"{value} (0x{value:X}) was written")


@dataclass
class JointFeedback:
    """One cycle of the arm: SI values in joint order (arrays reused every cycle)."""

    position: np.ndarray  # [rad]
    velocity: np.ndarray  # [rad/s], derived: backward difference of the positions
    effort: np.ndarray  # [N·m]
    states: list[State]
    timestamp: float  # time.monotonic() of the last TPDO of the cycle [s]
    #: SYNC periods this cycle's samples span (1, unless TPDO1s of several SYNCs came
    #: in before the cycle completed: a host or bus thread that lagged), the most of
    #: any drive's: what an integrator of the state (the momentum observer) advances.
    periods: int = 1


@dataclass
class DriveStatus:
    node_id: int
    state: State = State.NOT_READY_TO_SWITCH_ON
    last_heartbeat: float = 0.0  # time.monotonic() [s]
    last_tpdo: float = 0.0  # time.monotonic() of its last TPDO1 [s]
    nmt_state: int | None = None
    emcy: list[tuple[int, int]] = field(default_factory=list)


class _CanopenFrames(canopen.network.MessageListener):
    """canopen's listener of one network, minus what CANopen CC does not carry.

    canopen dispatches on the bare arbitration id, so a 29-bit frame with id
    0x181 would be taken for drive 1's TPDO1: 29-bit frames are counted as
    foreign and dropped (this master's COB-IDs are all 11-bit). Error frames
    are counted; remote frames are ignored, as by canopen.
    """

    def __init__(self, network: canopen.Network, master: CiA402Master) -> None:
        super().__init__(network)
        self._master = master

    def on_message_received(self, msg: can.Message) -> None:
        if msg.is_error_frame:
            self._master._count("error_frames")
        elif msg.is_extended_id:
            self._master._count("foreign_frames")
        else:
            super().on_message_received(msg)


class CiA402Master:
    """The drives of one arm, in joint order.

    Counters (read them any time): ``cycles``, ``stale_commands``,
    ``rejected_frames`` (frames on a drive's TPDO1, TPDO2, EMCY or heartbeat
    COB-ID that do not decode: wrong length, a statusword of no CiA 402 state),
    ``error_frames`` (CAN error frames) and ``foreign_frames`` (29-bit frames,
    dropped).

    :param node_ids: node id of each joint's drive.
    :param scalings: each joint's unit conversion.
    :param buses: channels and the node ids on each.
    :param on_cycle: called from a receive thread with each complete cycle.
    :param on_fault: called (once per fault) with a reason string.
    :param master_node_id: the master's node id (its heartbeat: COB-ID 0x700 + it).
    :param master_heartbeat_period: period of the master's heartbeat [s].
    :param consumer_heartbeat_time: each drive's consumer heartbeat time for the
        master (0x1016 sub 1) [s].
    :param abort_connection_option: each drive's 0x6007 (3: quick stop).
    :param rpdo_timeout: each drive's RPDO1 deadline (0x1400 sub 5) [s]; 0 off;
        None: twice ``cycle_timeout``. Not written (0) without ``sync_producer``.
    :param missed_cycle_window: the budget's window [SYNC periods].
    :param missed_cycle_budget: cycles one drive may miss within the window; one
        more takes the torque off (Quick Stop). Below the window.
    :raises DriverInitializationError: for an inconsistent configuration.
    """

    def __init__(self, node_ids: Sequence[int], scalings: Sequence[JointScaling],
                 buses: Sequence[BusConfig], *, interface: str = "socketcan",
                 bitrate: int = 1_000_000, sync_period: float = 1e-3,
                 heartbeat_period: float = 0.1, heartbeat_timeout: float = 0.35,
                 command_timeout: float = 0.01, cycle_timeout: float = 0.1,
                 eds: str | Path | None = None,
                 sdo_timeout: float = 0.5, bus_options: Mapping[str, object] | None = None,
                 on_cycle: Callable[[JointFeedback], None] | None = None,
                 on_fault: Callable[[str], None] | None = None,
                 sync_producer: bool = True, master_node_id: int = 127,
                 master_heartbeat_period: float = 0.025, consumer_heartbeat_time: float = 0.15,
                 abort_connection_option: int = cia402.ABORT_QUICK_STOP,
                 rpdo_timeout: float | None = None, missed_cycle_window: int = 1000,
                 missed_cycle_budget: int = 20) -> None:
        if len(node_ids) != len(scalings):
            raise DriverInitializationError("one scaling per joint is needed")
        if not 1 <= master_node_id <= 127 or master_node_id in node_ids:
            raise DriverInitializationError(
                f"master_node_id {master_node_id} must be in 1-127 and no drive's")
        # As joint_can's parameter table: a drive must not wait long for a dead master
        # (it holds its last torque meanwhile), nor trip on one late heartbeat.
        if not 0 < master_heartbeat_period or \
                consumer_heartbeat_time > cia402.MAX_CONSUMER_HEARTBEAT_TIME:
            raise DriverInitializationError(
                f"the drives' consumer heartbeat time ({consumer_heartbeat_time} s) must be at "
                f"most {cia402.MAX_CONSUMER_HEARTBEAT_TIME} s, the master's heartbeat "
                f"period ({master_heartbeat_period} s) > 0")
        if abort_connection_option not in cia402.ABORT_REACTIONS:
            raise DriverInitializationError(
                f"abort_connection_option {abort_connection_option} (0x6007) must be one of "
                f"{cia402.ABORT_REACTIONS}: 0, no action, leaves a drive applying its last "
                "torque without a master")
        on_buses = [nid for b in buses for nid in b.node_ids]
        if sorted(on_buses) != sorted(node_ids):
            raise DriverInitializationError(
                f"node ids on the buses {sorted(on_buses)} differ from the joints' {list(node_ids)}")
        self.node_ids = list(node_ids)
        self.scalings = list(scalings)
        self.buses = list(buses)
        self.interface = interface
        self.bitrate = bitrate
        self.sync_period = sync_period
        # False: another node (a simulator's clock, a second master) sends the SYNC.
        self.sync_producer = sync_producer
        self.heartbeat_period = heartbeat_period
        self.heartbeat_timeout = heartbeat_timeout
        self.master_node_id = master_node_id
        self.master_heartbeat_period = master_heartbeat_period  # [s]
        # The drives' own watchdogs. The RPDO deadline only when this master sets the
        # pace (another node's SYNC, a lock-step simulator's, may pause for any time);
        # by default twice cycle_timeout, so the master's own watchdog speaks first.
        effective_cycle_timeout = max(cycle_timeout, 2 * sync_period)
        if rpdo_timeout is None:
            rpdo_timeout = min(2 * effective_cycle_timeout, 65.535)
        if not 0 <= rpdo_timeout <= 65.535:
            raise DriverInitializationError(f"rpdo_timeout {rpdo_timeout} s is not in 0-65.535 s")
        problem = cia402.watchdog_problem({
            "consumer_heartbeat_time": consumer_heartbeat_time,
            "master_heartbeat_period": master_heartbeat_period, "rpdo_timeout": rpdo_timeout,
            "cycle_timeout": effective_cycle_timeout, "sync_producer": sync_producer})
        if problem is not None:
            raise DriverInitializationError(problem)
        if not 0 <= missed_cycle_budget < missed_cycle_window:
            raise DriverInitializationError(
                f"missed_cycle_budget ({missed_cycle_budget}) must be at least 0 and below "
                f"missed_cycle_window ({missed_cycle_window}), or it can never be exceeded")
        self.missed_cycle_window = int(missed_cycle_window)
        self.missed_cycle_budget = int(missed_cycle_budget)
        self.watchdogs = DriveWatchdogs(master_node_id, consumer_heartbeat_time,
                                        abort_connection_option,
                                        rpdo_timeout if sync_producer else 0.0)
        self.command_timeout = command_timeout
        self.cycle_timeout = effective_cycle_timeout
        self.eds = str(eds or default_eds_path())
        self.sdo_timeout = sdo_timeout
        self.bus_options = dict(bus_options or {})
        self.on_cycle = on_cycle
        self.on_fault = on_fault
        # A virtual bus has no wire: its load is reported, a real bus's is enforced.
        self.bus_loads = check_bus_loads(self.buses, sync_period, bitrate,
                                         limit=np.inf if interface in WIRELESS_INTERFACES
                                         else MAX_BUS_LOAD)

        n = len(node_ids)
        self._joint_of = {nid: j for j, nid in enumerate(node_ids)}
        self._tpdo1 = PdoLayout(cia402.TPDO1)
        self._tpdo2 = PdoLayout(cia402.TPDO2)  # not mapped: only to check stray frames
        self._rpdo1 = PdoLayout(cia402.RPDO1)
        self._decoder = cia402.FeedbackDecoder(scalings, sync_period)
        self._nm_per_permille = self._decoder.nm_per_permille
        self._counts = np.zeros(n)
        self._permille = np.zeros(n)
        # TPDO1s of each drive since the last complete cycle: the SYNC periods its
        # newest sample spans (more than 1 when another bus's thread lagged).
        self._arrivals = [0] * n
        self._no_arrivals = [0] * n
        self._late = False  # a drive sent more than one TPDO1 in the cycle
        self._spans = np.ones(n)
        self.feedback = JointFeedback(np.zeros(n), np.zeros(n), np.zeros(n),
                                      [State.NOT_READY_TO_SWITCH_ON] * n, 0.0)
        self.status = {nid: DriveStatus(nid) for nid in node_ids}
        self._controlword = [0] * n
        self._reported = 0
        self._last_reported = 0
        self._all = (1 << n) - 1  # the TPDO1 of every drive
        self._lock = threading.Lock()
        self._networks: dict[str, canopen.Network] = {}
        self._network_of: dict[int, canopen.Network] = {}
        # One RPDO1 frame per drive, filled in place (no can.Message per send at 1 kHz).
        self._rpdo_msg = [can.Message(arbitration_id=cia402.rpdo_cob(1, nid),
                                      data=bytearray(self._rpdo1.size), is_extended_id=False)
                          for nid in node_ids]
        self._joint_of = {nid: j for j, nid in enumerate(node_ids)}
        self._command = np.zeros(n, dtype=int)  # [‰]
        self._permille_out = np.zeros(n)  # [‰] the command's targets, computed in place
        # Per bus while open: (lock, network, the bus's send_burst or None, its drives'
        # RPDO1 frames, their joints): command()'s frames go out as one burst a bus.
        self._rpdo_bursts: list[tuple[threading.Lock, canopen.Network, Any,
                                      list[can.Message], list[int]]] = []
        # Statusword -> state, filled as the drives report (the 1 kHz path decodes each
        # word once, not once per frame).
        self._state_of_word: dict[int, State] = {}
        self._command_time = -np.inf
        self.enabled = False
        self.fault: str | None = None
        self._reset_until = -np.inf
        self._operational = False  # every drive reached Operation Enabled since (re)start
        # Drives whose torque the master took off and that have not been seen out
        # of Operation Enabled since: a report of Operation Enabled from them may
        # predate the torque-off, so they are not walked up (nor count as up)
        # until they have dropped, whatever reset() does meanwhile.
        self._disabling = [False] * n
        self._stop_word = cia402.CW_DISABLE_OPERATION  # the last torque-off's controlword
        self._tx_lock = threading.RLock()  # decisions + RPDO sends
        self.cycles = 0
        #: The drives (node ids) that did not confirm the last :meth:`close`'s SDO
        #: Shutdown (empty: every drive out of Operation Enabled).
        self.unconfirmed_torque_off: list[int] = []
        self.stale_commands = 0
        self.rejected_frames = 0
        self.error_frames = 0
        self.foreign_frames = 0
        self._count_lock = threading.Lock()  # one receive thread per bus
        self._io_thread: threading.Thread | None = None  # the one reader of every bus
        self._io_stop = threading.Event()
        self.io_error: Exception | None = None
        self._hb_thread: threading.Thread | None = None  # the master's heartbeat
        self._hb_stop = threading.Event()
        self._hb_lock = threading.Lock()  # open() and the heartbeat thread both send
        self._nmt_state = cia402.NMT_STATE_PRE_OPERATIONAL
        self.heartbeats_sent = 0
        #: Why the last heartbeat could not be sent (None: it went out); a stop cause.
        self.heartbeat_error: str | None = None
        #: Why the heartbeat is withheld now (None: it is sent), see heartbeat_gate().
        self.heartbeat_withheld: str | None = None
        self._cycles_at_open = 0
        # Missed cycles (.missed_cycles), per bus, rebuilt at each open(): each joint's
        # bus counter and its slot there; "bus": SYNCs counted in the frame stream,
        # "sent": as the master's SYNC task sends them.
        self._cycle_counters: dict[str, MissedCycles] = {}
        self._cycle_slot: list[tuple[MissedCycles, int] | None] = [None] * n
        self.sync_counted: str = "bus"
        self._sync_tasks: list[can.broadcastmanager.CyclicSendTaskABC] = []
        self._sync_silence_reported: set[str] = set()

    # --- lifecycle ------------------------------------------------------------
    def __enter__(self) -> CiA402Master:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def open(self) -> None:
        """Connect, configure every drive over SDO, start NMT and SYNC.

        :raises DriverInitializationError: when a bus cannot be opened or a
            drive does not answer or does not accept the configuration.
        """
        self._cycles_at_open = self.cycles  # heartbeat_gate(): no cycle of this start yet
        with self._lock:  # a fresh start: no velocity across the gap
            self._decoder.reset()
            self._reported = 0
            self._arrivals[:] = self._no_arrivals
            self._late = False
        try:
            for bus in self.buses:
                net = canopen.Network()
                net.listeners = [_CanopenFrames(net, self)]
                net.connect(interface=self.interface, channel=bus.channel, bitrate=self.bitrate,
                            **self.bus_options)
                self._networks[bus.channel] = net
            self._start_heartbeat()
            for bus in self.buses:
                net = self._networks[bus.channel]
                for nid in bus.node_ids:
                    self._network_of[nid] = net
                    try:
                        self._configure(net, nid)
                    except (SdoError, canopen.nmt.NmtError) as exc:
                        raise DriverInitializationError(
                            f"drive {nid} on {bus.channel}: configuration over SDO failed: "
                            f"{exc}") from exc
            now = time.monotonic()
            for nid, net in self._network_of.items():
                self.status[nid].last_heartbeat = now
                self.status[nid].last_tpdo = now
                # The master handles EMCY and heartbeats itself; canopen's own
                # consumers raise on a frame that is not 8 (EMCY) or 1+ (heartbeat)
                # bytes, which keeps the master's handler from running at all
                # (and log every EMCY in an unbounded list).
                node = net[nid]
                net.unsubscribe(cia402.emcy_cob(nid), node.emcy.on_emcy)
                net.unsubscribe(cia402.heartbeat_cob(nid), node.nmt.on_heartbeat)
                net.subscribe(cia402.tpdo_cob(1, nid), self._on_tpdo1)
                net.subscribe(cia402.tpdo_cob(2, nid), self._on_tpdo2)  # unmapped: strays
                net.subscribe(cia402.emcy_cob(nid), self._on_emcy)
                net.subscribe(cia402.heartbeat_cob(nid), self._on_heartbeat)
            self._rpdo_bursts = []
            for net in self._networks.values():
                joints = [j for j, nid in enumerate(self.node_ids)
                          if self._network_of[nid] is net]
                self._rpdo_bursts.append(
                    (net.send_lock, net, getattr(net.bus, "send_burst", None),
                     [self._rpdo_msg[j] for j in joints], joints))
            self._start_cycle_counts()
            self._start_io_thread()
            self._nmt_state = cia402.NMT_STATE_OPERATIONAL
            # A drive's consumer heartbeat starts watching at the first heartbeat after
            # it was configured (CiA 301): one goes out before the drives are started,
            # so that none can be enabled unwatched (a master dying in between).
            self._send_heartbeat()
            self.enabled = True
            for net in self._networks.values():
                net.nmt.send_command(0x01)  # start remote nodes (broadcast)
            if self.sync_producer:
                self._start_sync()
        except DriverInitializationError:
            self.close()
            raise
        except (SdoError, canopen.nmt.NmtError, can.CanError, OSError, ValueError) as exc:
            self.close()
            raise DriverInitializationError(f"CANopen start-up failed: {exc}") from exc

    def _start_cycle_counts(self) -> None:
        """A fresh missed-cycle count per bus; its SYNCs counted in the bus's frame
        stream (another node's SYNC; on SocketCAN the kernel's echo of the master's
        own), unless the master sends the SYNC on an interface that does not echo it:
        then as its SYNC task sends them (:meth:`_start_sync`)."""
        self.sync_counted = "sent" if self.sync_producer and \
            self.interface not in ECHOING_INTERFACES else "bus"
        self._cycle_counters = {}
        self._sync_silence_reported = set()
        for bus in self.buses:
            counter = MissedCycles(len(bus.node_ids), self.missed_cycle_window,
                                   self.missed_cycle_budget)
            self._cycle_counters[bus.channel] = counter
            for slot, nid in enumerate(bus.node_ids):
                self._cycle_slot[self._joint_of[nid]] = (counter, slot)
            if self.sync_counted == "bus":
                self._networks[bus.channel].subscribe(
                    cia402.SYNC_COB, lambda can_id, data, ts, c=counter: c.sync())

    def _start_sync(self) -> None:
        """The SYNC producer (COB-ID 0x080, no data) on every bus. SocketCAN: canopen's,
        the kernel's periodic task (BCM: steady), looped back into this master's frame
        stream. Elsewhere python-can's cyclic task, which just before each SYNC goes out
        puts a copy into the master's own queue (virtual) or counts it (the rest). Those
        counts run ahead of the frame stream by as far as the receive thread is behind,
        and the task sends a burst to catch up after its thread stalled:
        :mod:`.missed_cycles` tolerates that for fewer than ``CONFIRM_ARRIVALS`` cycles."""
        for channel, net in self._networks.items():
            if self.interface == "socketcan":
                net.sync.start(self.sync_period)
                continue
            msg = can.Message(arbitration_id=cia402.SYNC_COB, data=b"", is_extended_id=False)
            own = getattr(net.bus, "queue", None) if self.interface == "virtual" else None
            if own is not None:
                def before(m: can.Message, q=own) -> None:
                    q.put(can.Message(arbitration_id=m.arbitration_id, data=b"",
                                      is_extended_id=False, timestamp=time.time(),
                                      is_rx=False))
            else:
                counter = self._cycle_counters[channel]

                def before(m: can.Message, c=counter) -> None:
                    c.sync()
            self._sync_tasks.append(net.bus.send_periodic(msg, self.sync_period,
                                                          modifier_callback=before))

    def _stop_sync(self) -> None:
        if not self.sync_producer:
            return
        for task in self._sync_tasks:
            try:
                task.stop()
            except (can.CanError, OSError):  # closing: the bus may already be gone
                pass
        self._sync_tasks.clear()
        for net in self._networks.values():
            try:
                net.sync.stop()
            except (can.CanError, OSError, AttributeError):
                pass

    # --- missed cycles --------------------------------------------------------
    @property
    def missed_cycles(self) -> dict[int, int]:
        """Cycles each drive (node id) missed since :meth:`open`."""
        out = {}
        for j, nid in enumerate(self.node_ids):
            cs = self._cycle_slot[j]
            out[nid] = cs[0].missed[cs[1]] if cs is not None else 0
        return out

    def missed_in_window(self) -> dict[int, int]:
        """Cycles each drive (node id) missed within the last ``missed_cycle_window``
        SYNCs of its bus."""
        out = {}
        for j, nid in enumerate(self.node_ids):
            cs = self._cycle_slot[j]
            out[nid] = cs[0].in_window(cs[1]) if cs is not None else 0
        return out

    @property
    def syncs(self) -> dict[str, int]:
        """SYNCs counted on each bus (channel) since :meth:`open`."""
        return {channel: c.syncs for channel, c in self._cycle_counters.items()}

    def set_missed_cycle_budget(self, window: int, budget: int) -> None:
        """A new window [SYNC periods] and budget [cycles]; the counts stay.

        :raises DriverInitializationError: unless 0 <= budget < window.
        """
        if not 0 <= budget < window:
            raise DriverInitializationError(
                f"missed_cycle_budget ({budget}) must be at least 0 and below "
                f"missed_cycle_window ({window})")
        self.missed_cycle_window, self.missed_cycle_budget = int(window), int(budget)
        for counter in self._cycle_counters.values():
            counter.set_budget(window, budget)

    def _missed_cause(self, j: int) -> str | None:
        """Why drive j is over its missed-cycle budget (confirmed misses within the
        window), or None."""
        cs = self._cycle_slot[j]
        if cs is None or not cs[0].over_budget(cs[1]):
            return None
        counter, slot = cs
        return (f"drive {self.node_ids[j]} missed {counter.in_window(slot)} of the last "
                f"{counter.window} cycles (missed_cycle_budget {counter.budget})")

    def _configure(self, net: canopen.Network, nid: int) -> None:
        node = canopen.RemoteNode(nid, self.eds)
        net.add_node(node)
        node.sdo.RESPONSE_TIMEOUT = self.sdo_timeout
        node.nmt.send_command(0x80)  # to pre-operational for configuration
        j = self._joint_of[nid]
        rated = node.sdo[cia402.MOTOR_RATED_TORQUE].raw / 1000.0  # [mN·m] -> [N·m]
        expected = self.scalings[j].rated_torque
        if abs(rated - expected) > 0.01 * expected:
            raise DriverInitializationError(
                f"drive {nid} reports a rated torque of {rated:g} N·m, the parameters say "
                f"{expected:g} N·m")
        configure_drive(node, self.sync_period, self.heartbeat_period, self.watchdogs)

    def _start_heartbeat(self) -> None:
        """The master's own heartbeat (CiA 301: COB-ID 0x700 + master node id, one byte
        NMT state), which every drive's consumer heartbeat (0x1016) watches.

        Sent from a thread of this process, not as a periodic task: socketcan's is
        the kernel's (BCM), which would go on beating for a frozen process. It is
        sent only while the control path works (:meth:`heartbeat_gate`): a master
        that no longer completes cycles must not tell its drives it is alive.
        """
        self._hb_stop.clear()
        self.heartbeat_error = None
        self.heartbeat_withheld = None
        self._hb_thread = threading.Thread(target=self._heartbeat_loop, daemon=True,
                                           name="CiA402Master heartbeat")
        self._hb_thread.start()

    def heartbeat_gate(self, now: float | None = None) -> str | None:
        """Why the master's heartbeat must not go out now, or None when it may.

        Before the first cycle since :meth:`open` it goes out (the drives arm their
        consumer heartbeat on it, and must be watched before they are started). From
        the first cycle on, only while a complete cycle came within ``cycle_timeout``
        and every receive thread runs: a receive thread stuck in a callback, a bus
        gone quiet or a receive thread ended stops it, and each drive reacts by itself
        (0x6007) once its consumer time has passed. It resumes with the cycles.
        """
        io = self._io_thread
        if io is not None and io.ident is not None and not io.is_alive():
            return "the CAN receive thread ended"
        if self.cycles <= self._cycles_at_open:
            return None
        if not self.receiving:
            return "CAN receive stopped"
        now = time.monotonic() if now is None else now
        silence = now - self.feedback.timestamp
        if silence > self.cycle_timeout:
            return f"no complete cycle for {silence:.3f} s"
        return None

    def heartbeat_problem(self, now: float | None = None) -> str | None:
        """Why the master's heartbeat is not going out (its thread ended or not
        started, its last send failed, it is withheld: :meth:`heartbeat_gate`), or None."""
        thread = self._hb_thread
        if thread is None or not thread.is_alive():
            return "its thread ended" if thread is not None else "its thread is not started"
        if self.heartbeat_error is not None:
            return f"send failed: {self.heartbeat_error}"
        withheld = self.heartbeat_gate(now)
        return None if withheld is None else f"withheld: {withheld}"

    def _send_heartbeat(self) -> None:
        """One heartbeat on every bus (from the heartbeat thread, and once from open()).

        :raises can.CanError: when a bus refuses it (every bus is tried first).
        :raises OSError: when a bus's socket fails.
        """
        msg = can.Message(arbitration_id=cia402.heartbeat_cob(self.master_node_id),
                          data=bytes((self._nmt_state,)), is_extended_id=False)
        failed: Exception | None = None
        with self._hb_lock:
            for net in list(self._networks.values()):
                try:
                    with net.send_lock:
                        net.bus.send(msg)
                except (can.CanError, OSError) as exc:
                    failed = failed or exc
            if failed is not None:
                raise failed
            self.heartbeats_sent += 1

    def _heartbeat_loop(self) -> None:
        """Every ``master_heartbeat_period``: one heartbeat, unless withheld. Every
        exception is caught and recorded (:attr:`heartbeat_error`, a stop cause): the
        thread never ends silently while the master is open."""
        period = self.master_heartbeat_period
        deadline = time.monotonic()
        try:
            while not self._hb_stop.is_set():
                try:
                    self._beat()
                except Exception as exc:  # noqa: BLE001 - recorded: a stop cause
                    if self.heartbeat_error is None:
                        logger.error("master heartbeat not sent: %s: %s (the drives' "
                                     "consumer heartbeat will react)", type(exc).__name__, exc)
                    self.heartbeat_error = f"{type(exc).__name__}: {exc}"
                deadline += period
                # A late wake-up sends once, no burst (the consumer wants liveness, not
                # a count).
                deadline = max(deadline, time.monotonic())
                self._hb_stop.wait(deadline - time.monotonic())
        finally:
            if not self._hb_stop.is_set():  # e.g. a BaseException: say so, once
                self.heartbeat_error = "its thread ended"
                logger.error("master heartbeat thread ended")

    def _beat(self) -> None:
        """One pass of the heartbeat thread: decide, then send (or not)."""
        withheld = self.heartbeat_gate()
        if (withheld is None) != (self.heartbeat_withheld is None):  # log the changes only
            if withheld is not None:
                logger.error("master heartbeat withheld: %s (the drives' consumer "
                             "heartbeat will react)", withheld)
            else:
                logger.warning("master heartbeat resumed")
            self.heartbeat_withheld = withheld
        if withheld is not None:
            return
        self._send_heartbeat()
        if self.heartbeat_error is not None:
            logger.warning("master heartbeat sent again (after: %s)", self.heartbeat_error)
            self.heartbeat_error = None

    def _start_io_thread(self) -> None:
        """After the SDO start-up: one thread reads every bus (when every bus can be
        waited on with ``select``), instead of canopen's notifier thread per bus.

        With a receive thread per bus, the cycle's thread hands the GIL to another
        bus's thread at each send and waits for it back (up to the switch interval):
        at 1 kHz with three buses that cost more than the cycle's work. One thread
        takes each bus's frames in arrival order, so a cycle completes in one place.
        """
        nets = list(self._networks.values())
        try:
            fds = [net.bus.fileno() for net in nets]
        except (NotImplementedError, AttributeError, OSError):
            return  # e.g. python-can's virtual bus: keep canopen's notifier threads
        for net in nets:
            canopen_io.take_over(net)
        self._io_stop.clear()
        self._io_thread = threading.Thread(
            target=self._io_loop, args=(dict(zip(fds, nets)),), daemon=True,
            name="CiA402Master I/O")
        self._io_thread.start()

    def _io_loop(self, nets: dict[int, canopen.Network]) -> None:
        """Read every bus (:func:`canopen_io.drain`: the network's listener,
        :class:`_CanopenFrames`, counts error frames and 29-bit frames and ignores
        remote frames). (canopen's node scanner, which the master does not use, sees
        only the frames nobody subscribed to.)"""
        fds = list(nets)
        while not self._io_stop.is_set():
            try:
                ready, _, _ = select.select(fds, [], [], 0.05)
            except (OSError, ValueError):  # a bus closed under us: closing
                return
            for fd in ready:
                try:
                    canopen_io.drain(nets[fd], self._frame_failed)
                except can.CanError as exc:
                    if not self._io_stop.is_set():
                        self.io_error = exc
                        logger.error("CAN receive failed: %s", exc)
                    return

    def _frame_failed(self) -> None:
        """A frame handler's bug (in an ``except`` block): logged, counted; the bus
        goes on."""
        logger.exception("CAN frame handler failed")
        self._count("rejected_frames")

    def close(self) -> None:
        """Torque off, stop SYNC, put the nodes to pre-operational, stop the heartbeat,
        disconnect. The drives' consumer heartbeat then ends in their 0x6007 reaction.

        The Shutdown sent here is a synchronous RPDO, applied only if a SYNC follows it
        before NMT Pre-operational (and it replaces a pending RPDO's Enable Operation).
        So every drive whose last report is still Operation Enabled (no SYNC came to
        walk it down: a SYNC producer that stalls, ``joint_can_node``'s walk-down cut
        short) also gets Shutdown by SDO (0x6040, CiA 402 transition 8): acyclic,
        applied at once, from whatever state the drive is really in. The drives that
        did not confirm it are :attr:`unconfirmed_torque_off`; they
        keep their last torque until their consumer time expires (then Quick Stop
        Active). Walk the drives down first, as ``joint_can_node`` does: one SYNC
        does it for all, the SDOs go one drive at a time.

        With a Quick Stop latched (:meth:`torque_off` with ``quick_stop``: the master
        lost the arm) both carry Quick Stop instead of Shutdown: a drive not yet seen
        in Quick Stop Active brakes and holds, its power stage is not switched off."""
        self.enabled = False
        self._operational = False  # leaving Operation Enabled is expected from here on
        word = cia402.CW_QUICK_STOP if self.fault is not None \
            and self._stop_word == cia402.CW_QUICK_STOP else cia402.CW_SHUTDOWN
        # A receive thread stuck in a send holds the transmit lock: close all the same
        # (the heartbeat stops below, and the drives' watchdogs take the torque off).
        stuck = not self._tx_lock.acquire(timeout=CLOSE_LOCK_WAIT)
        if not stuck:
            try:
                for nid in list(self._network_of):
                    try:
                        self._send(nid, word, 0)
                    except (can.CanError, OSError):  # closing: the bus may already be gone
                        pass
            finally:
                self._tx_lock.release()
        else:
            logger.error("close: the transmit lock stayed held for %.1f s (a send hangs); "
                         "no Shutdown or NMT sent, the drives' heartbeat watchdogs stop them",
                         CLOSE_LOCK_WAIT)
        # Not under the transmit lock: the receive thread that brings the SDO answers
        # may be waiting for it in a TPDO handler. Stuck: nothing was sent to anyone.
        self.unconfirmed_torque_off = self._enabled_ids() if stuck else \
            self._disable_by_sdo(word)
        self._stop_sync()
        for net in () if stuck else self._networks.values():  # a stuck send holds their locks
            try:
                net.nmt.send_command(0x80)
            except (can.CanError, OSError):
                pass
        self._hb_stop.set()
        if self._hb_thread is not None:
            self._hb_thread.join(timeout=1.0)
            self._hb_thread = None
        self._nmt_state = cia402.NMT_STATE_PRE_OPERATIONAL
        self._io_stop.set()
        if self._io_thread is not None:
            self._io_thread.join(timeout=1.0)
            self._io_thread = None
        for net in self._networks.values():
            net.disconnect()
        self._networks.clear()
        self._network_of.clear()
        self._rpdo_bursts = []

    def _enabled_ids(self) -> list[int]:
        """The drives (node ids) whose last TPDO1 reported Operation Enabled."""
        return [nid for j, nid in enumerate(self.node_ids)
                if self.feedback.states[j] == State.OPERATION_ENABLED]

    def _disable_by_sdo(self, controlword: int = cia402.CW_SHUTDOWN) -> list[int]:
        """``controlword`` (Shutdown, or Quick Stop) by SDO download of 0x6040 at every
        drive whose last TPDO1 reported Operation Enabled, :data:`CLOSE_SDO_TIMEOUT`
        for each answer. (Shutdown, not Disable Operation: its word is also Switch On,
        which would take a drive that did leave Operation Enabled unseen from Ready to
        Switch On to Switched On.)

        :returns: the node ids that did not confirm it (no answer, an SDO abort, a bus
            gone), in node id order.
        """
        word = controlword.to_bytes(2, "little")
        unconfirmed = []
        for nid in self._enabled_ids():
            net = self._network_of.get(nid)
            if net is None:
                continue  # not open (or closed already): there is no bus to send on
            node = net.nodes[nid]
            node.sdo.RESPONSE_TIMEOUT = CLOSE_SDO_TIMEOUT
            try:
                node.sdo.download(cia402.CONTROLWORD, 0, word)
            except (SdoError, can.CanError, OSError):
                unconfirmed.append(nid)
            finally:
                node.sdo.RESPONSE_TIMEOUT = self.sdo_timeout
        return unconfirmed

    @property
    def operational(self) -> bool:
        """True once every drive has reported Operation Enabled since the last (re)start:
        the drives apply torque, and a drive's brake is released (a torque-off, a fault
        or a drive leaving Operation Enabled makes it False until the drives are up
        again)."""
        return self._operational

    @property
    def receiving(self) -> bool:
        """True while every bus's receive thread runs (none was stopped or
        ended by an exception)."""
        if self._io_thread is not None:
            return self._io_thread.is_alive()
        return bool(self._networks) and all(
            net.notifier is not None and not net.notifier.stopped
            and net.notifier.exception is None for net in self._networks.values())

    # --- commands ---------------------------------------------------------
    def command(self, torque: np.ndarray) -> bool:
        """Send joint torques [N·m] (joint order) as RPDOs now.

        Only when every drive is in Operation Enabled and no fault is latched;
        otherwise nothing is sent and the drives that are enabled get zero
        torque. Decision and sending hold the transmit lock, so no command
        can follow a torque-off onto the bus.

        :returns: False when the torque was not sent.
        :raises DriverOperationError: for torques that are not finite.
        """
        if not np.all(np.isfinite(torque)):
            raise DriverOperationError("torque command is not finite")
        permille = cia402.permille_of(torque, self._nm_per_permille, out=self._permille_out)
        states = self.feedback.states
        with self._tx_lock:
            if not (self.enabled and self.fault is None):
                return False
            if states.count(State.OPERATION_ENABLED) != len(states) or any(self._disabling):
                self._zero_enabled()
                return False
            self._command_time = time.monotonic()
            pack, word = self._rpdo1.pack_into, cia402.CW_ENABLE_OPERATION
            targets = permille.tolist()
            # Each bus's frames filled in place, then sent back to back (one datagram
            # on exo_udp; frame by frame on a bus without send_burst).
            for lock, net, send_burst, msgs, joints in self._rpdo_bursts:
                for msg, j in zip(msgs, joints):
                    pack(msg.data, 0, word, int(targets[j]))
                with lock:  # canopen's: SDO and NMT share the bus
                    if send_burst is not None:
                        send_burst(msgs)
                    else:
                        for msg in msgs:
                            net.bus.send(msg)
        return True

    def _zero_enabled(self) -> None:
        """Zero torque to every drive in Operation Enabled, except those still
        being disabled (hold the transmit lock)."""
        for j, nid in enumerate(self.node_ids):
            if self.feedback.states[j] == State.OPERATION_ENABLED and not self._disabling[j]:
                self._send(nid, cia402.CW_ENABLE_OPERATION, 0)

    def _send(self, nid: int, controlword: int, permille: int) -> None:
        """One RPDO1 to drive ``nid`` once its bus is open (hold the transmit lock)."""
        net = self._network_of.get(nid)
        if net is not None:
            self._put((net.send_lock, net, self._rpdo_msg[self._joint_of[nid]]),
                      controlword, permille)

    def _put(self, out: tuple[threading.Lock, canopen.Network, can.Message],
             controlword: int, permille: int) -> None:
        """One RPDO1: ``out``'s frame filled in place and sent (hold the transmit lock)."""
        lock, net, msg = out
        self._rpdo1.pack_into(msg.data, 0, controlword, permille)
        with lock:  # canopen's: SDO and NMT share the bus
            net.bus.send(msg)

    def torque_off(self, reason: str, quick_stop: bool = False) -> None:
        """Take the torque off the arm (latched until :meth:`reset`).

        :param quick_stop: CiA 402 Quick Stop (the drives brake and hold with their
            quick-stop option) instead of Disable Operation: when the master no longer
            hears the arm (no joint states, a lost heartbeat), it cannot hold it itself.
        """
        word = cia402.CW_QUICK_STOP if quick_stop else cia402.CW_DISABLE_OPERATION
        with self._tx_lock:
            if self.fault is not None:
                return
            self.fault = reason
            self._stop_word = word
            self._operational = False
            for j, nid in enumerate(self.node_ids):
                self._disabling[j] = True
                self._send(nid, word, 0)
        logger.error("torque off: %s", reason)
        if self.on_fault is not None:
            self.on_fault(reason)

    def stop_causes(self, now: float | None = None) -> list[str]:
        """What would take the torque off again at once: a drive whose heartbeat is
        older than ``heartbeat_timeout``, a drive silent (no TPDO1) for
        ``cycle_timeout``, the receive path stopped, the master's own heartbeat not
        going out (:meth:`heartbeat_problem`: the drives would stop by themselves), a
        drive over its missed-cycle budget within the window.
        Empty: a reset may go. (A drive in
        Fault is no cause: the reset is its fault reset; one that does not clear
        within :data:`RESET_GRACE` latches again, with its state in the reason.)"""
        now = time.monotonic() if now is None else now
        causes = []
        if self._networks and not self.receiving:
            causes.append(f"CAN receive stopped ({self.io_error or 'its thread ended'})")
        heartbeat = self.heartbeat_problem(now) if self._networks else None
        if heartbeat is not None:  # the drives' consumer heartbeat would stop them again
            causes.append(f"the master's heartbeat is not running ({heartbeat})")
        for nid, st in self.status.items():
            if now - st.last_heartbeat > self.heartbeat_timeout:
                causes.append(f"heartbeat of drive {nid} missing for "
                              f"{now - st.last_heartbeat:.3f} s")
            if self.cycles and now - st.last_tpdo > self.cycle_timeout:
                causes.append(f"drive {nid} silent (no TPDO1) for {now - st.last_tpdo:.3f} s")
        for j in range(len(self.node_ids)):
            missed = self._missed_cause(j)
            if missed is not None:
                causes.append(missed + ": wait until the window has passed")
        return causes

    def reset(self, force: bool = False) -> None:
        """Clear the latched fault: drives are walked back to Operation Enabled
        (fault reset included); a drive still failing latches again.

        :param force: reset even while a stop cause is present (:meth:`stop_causes`).
        :raises DriverOperationError: when a stop cause is still present (the
            message lists them); nothing is cleared then.
        """
        now = time.monotonic()
        if not force:
            causes = self.stop_causes(now)
            if causes:
                raise DriverOperationError("reset refused: " + "; ".join(causes))
        with self._tx_lock:
            self._reset_until = now + RESET_GRACE
            self.fault = None
            self._operational = False
            for st in self.status.values():
                st.emcy.clear()

    def check_heartbeats(self, now: float | None = None) -> None:
        """Torque off when a drive's heartbeat is older than ``heartbeat_timeout``, or
        when no complete cycle came for ``cycle_timeout``."""
        now = time.monotonic() if now is None else now
        silence = now - self.feedback.timestamp
        if self.cycles and silence > self.cycle_timeout:
            missing = [self.node_ids[j] for j in range(len(self.node_ids))
                       if not self._last_reported >> j & 1]
            self.torque_off(f"no complete cycle for {silence:.3f} s (missing TPDOs of "
                            f"drives {missing or 'unknown'})", quick_stop=True)
        if self.cycles - self._cycles_at_open > SYNC_SILENCE_CYCLES:
            for channel, counter in self._cycle_counters.items():
                if not counter.syncs and channel not in self._sync_silence_reported:
                    self._sync_silence_reported.add(channel)
                    logger.warning("bus %s: no SYNC in its frame stream after %d cycles: its "
                                   "drives' missed cycles are not counted (SocketCAN's "
                                   "loopback switched off?)", channel, self.cycles)
        for nid, st in self.status.items():
            if now - st.last_heartbeat > self.heartbeat_timeout:
                self.torque_off(f"heartbeat of drive {nid} lost "
                                f"({now - st.last_heartbeat:.3f} s > {self.heartbeat_timeout} s)",
                                quick_stop=True)

    # --- receive threads --------------------------------------------------
    def _count(self, counter: str) -> None:
        """Add one to a frame counter (from any bus's receive thread)."""
        with self._count_lock:
            setattr(self, counter, getattr(self, counter) + 1)

    def _on_tpdo1(self, can_id: int, data: bytearray, timestamp: float) -> None:
        nid = can_id - 0x180
        j = self._joint_of[nid]
        try:
            word, counts, permille = self._tpdo1.decode(data)
            state = self._state_of_word.get(word)
            if state is None:
                state = self._state_of_word[word] = cia402.state_from_statusword(word)
        except DecodeError:
            self._count("rejected_frames")
            return
        self.feedback.states[j] = state
        st = self.status[nid]
        st.state = state
        st.last_tpdo = time.monotonic()
        cs = self._cycle_slot[j]
        if cs is not None and cs[0].tpdo(cs[1]) and self.fault is None and self.enabled:
            missed = self._missed_cause(j)
            if missed is not None:  # a link that loses frames: stop before it goes silent
                self.torque_off(missed, quick_stop=True)
        if state != State.OPERATION_ENABLED and self._operational and self.enabled \
                and self.fault is None:
            # Once the arm is up, a drive leaves Operation Enabled only on a fault, a
            # quick stop or an STO: latch, and never walk it back up by ourselves.
            self.torque_off(f"drive {nid} left operation enabled ({state.value})")
        elif state in (State.FAULT, State.FAULT_REACTION_ACTIVE) and self.fault is None \
                and self.cycles > 0 and time.monotonic() > self._reset_until:
            # (After reset() a drive gets RESET_GRACE to leave Fault before it latches again.)
            self.torque_off(f"drive {nid} is in {state.value}")
        with self._tx_lock:
            if state != State.OPERATION_ENABLED:
                self._disabling[j] = False
            enable = self.enabled and self.fault is None and not self._disabling[j]
            if state != State.OPERATION_ENABLED or not enable:
                if state == State.OPERATION_ENABLED and self.fault is not None:
                    # Its report predates the torque-off, whose word (a Quick Stop may
                    # be) goes out again: the walk-down must not replace it before the
                    # SYNC that applies it.
                    word_out = self._stop_word
                else:
                    word_out = cia402.next_controlword(state, enable, self._controlword[j])
                self._controlword[j] = word_out
                self._send(nid, word_out, 0)
            else:
                self._controlword[j] = cia402.CW_ENABLE_OPERATION
        self._report(j, counts, permille)

    def _on_tpdo2(self, can_id: int, data: bytearray, timestamp: float) -> None:
        """TPDO2 is not mapped (the drives' velocity is derived from position): a
        frame on its COB-ID is no part of the cycle. One of the velocity layout's
        length (e.g. a drive that kept its own mapping) is ignored, any other is
        counted in ``rejected_frames`` (the model of ``tests/test_fuzz_can.py``)."""
        if len(data) != self._tpdo2.size:
            self._count("rejected_frames")

    def _report(self, j: int, counts: int, permille: int) -> None:
        """Take drive j's TPDO1 into the cycle; the cycle is complete when every
        drive's is in.

        The sample is stored and the feedback converted under the lock, so a
        second bus's thread cannot write into a cycle being converted. Velocity:
        each drive's newest sample spans as many SYNC periods as the drive sent
        TPDO1s since the last complete cycle (1, unless a bus's thread lagged
        behind another's). A lost TPDO1 is not seen: its drive's next velocity is
        overstated, for one cycle (twice the true one at worst).
        """
        with self._lock:
            self._counts[j] = counts
            self._permille[j] = permille
            arrivals = self._arrivals[j] + 1
            self._arrivals[j] = arrivals
            if arrivals > 1:
                self._late = True
            self._reported |= 1 << j
            self._last_reported = self._reported
            if self._reported != self._all:
                return
            self._reported = 0
            fb = self.feedback
            self._decoder.decode(self._counts, self._permille, fb.position, fb.velocity,
                                 fb.effort)
            if self._late:
                self._spans[:] = self._arrivals
                fb.velocity /= self._spans
                fb.periods = int(self._spans.max())
                self._late = False
            else:
                fb.periods = 1
            self._arrivals[:] = self._no_arrivals
            fb.timestamp = now = time.monotonic()
            self.cycles += 1
        if not self._operational and self.fault is None and not any(self._disabling) and \
                all(s == State.OPERATION_ENABLED for s in fb.states):
            self._operational = True
        with self._tx_lock:
            if self.enabled and self.fault is None and \
                    now - self._command_time > self.command_timeout:
                # No fresh command: never apply an old one.
                self.stale_commands += 1
                self._zero_enabled()
        if self.on_cycle is not None:
            self.on_cycle(fb)

    def _on_emcy(self, can_id: int, data: bytearray, timestamp: float) -> None:
        nid = can_id - 0x80
        if len(data) < 3:  # code and error register at least (CiA 301 sends 8 bytes)
            self._count("rejected_frames")
            return
        code = int.from_bytes(data[:2], "little")
        register = data[2]
        if code == 0:
            return  # "error reset / no error"
        self.status[nid].emcy.append((code, register))
        self.torque_off(f"EMCY 0x{code:04X} (register 0x{register:02X}) from drive {nid}")

    def _on_heartbeat(self, can_id: int, data: bytearray, timestamp: float) -> None:
        nid = can_id - 0x700
        st = self.status.get(nid)
        if st is None:
            return
        if not data:
            self._count("rejected_frames")
            return
        st.last_heartbeat = time.monotonic()
        st.nmt_state = data[0]
        if data[0] != NMT_OPERATIONAL and self._operational:
            what = "rebooted (boot-up)" if data[0] == 0 else f"left NMT operational ({data[0]})"
            self.torque_off(f"drive {nid} {what}: restart the driver to configure it again")

