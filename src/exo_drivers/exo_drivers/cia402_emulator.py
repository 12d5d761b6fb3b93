"""Emulated CiA 402 joint drives on canopen ``LocalNode``s.

Each drive has the real object dictionary of ``config/cia402_drive.eds``, an
SDO server (the master configures PDOs, mode and heartbeat through it), the
NMT slave, the CiA 402 state machine, SYNC-driven TPDOs in the mapping the
master wrote, synchronous RPDOs applied at the next SYNC, EMCY on a fault
and a heartbeat. Position and velocity come from a callback; the target
torque goes to one. The cyclic path packs and unpacks with precompiled
``struct``s: canopen's per-variable PDO objects cost too much at 1 kHz.
"""

from __future__ import annotations

import struct
import threading
import time
from collections.abc import Callable
from pathlib import Path

import canopen

from . import cia402
from .cia402 import PdoEntry, PdoLayout, State
from .eds import default_eds_path

_U32 = struct.Struct("<I")
_U16 = struct.Struct("<H")
_I16 = struct.Struct("<h")
_I32 = struct.Struct("<i")

#: (position [counts], velocity [counts/s]) of the motor.
StateSource = Callable[[], tuple[int, int]]
#: Target torque [‰ of rated] applied at a SYNC (0 when torque is off).
TorqueSink = Callable[[int], None]
#: Called with (node id, old state, new state) on every CiA 402 state change.
StateHook = Callable[[int, State, State], None]


class EmulatedDrive:
    """One CiA 402 drive on a canopen network (python-can bus).

    :param network: a connected ``canopen.Network`` (the emulator's side of the bus).
    :param node_id: CANopen node id (1-127).
    :param rated_torque: motor rated torque [mN·m] (object 0x6076).
    :param state_source: motor position and velocity in counts (default: 0, 0).
    :param torque_sink: receives the applied target torque [‰] at each SYNC.
    :param listen_sync: act on SYNC frames from the bus; False when the
        emulator's owner is the SYNC producer and calls :meth:`sync` itself
        (a bus does not deliver a node's own frames back to it).
    :param on_state_change: see :data:`StateHook` (also settable later).
    """

    def __init__(self, network: canopen.Network, node_id: int, *,
                 eds: str | Path | None = None, rated_torque: int = 1000,
                 state_source: StateSource | None = None,
                 torque_sink: TorqueSink | None = None, listen_sync: bool = True,
                 on_state_change: StateHook | None = None) -> None:
        self.node_id = node_id
        self.network = network
        self.node = canopen.LocalNode(node_id, str(eds or default_eds_path()))
        # Heartbeats come from EmulatedDriveBus's one thread, not from a
        # send_periodic task per drive (cheaper, and python-can-remote's server
        # cannot stop a periodic task).
        self.node._write_callbacks.remove(self.node.nmt.on_write)
        self.heartbeat_enabled = True
        self._next_heartbeat = 0.0
        self.node.add_read_callback(self._on_read)
        self.node.add_write_callback(self._on_write)
        network.add_node(self.node)
        self.node.sdo.download(cia402.MOTOR_RATED_TORQUE, 0, _U32.pack(rated_torque))
        self.state_source: StateSource = state_source or (lambda: (0, 0))
        self.torque_sink: TorqueSink | None = torque_sink
        self._lock = threading.Lock()
        self.state = State.SWITCH_ON_DISABLED  # transition 1 after boot
        self.mode = 0
        self.controlword = 0
        self.target_torque = 0  # [‰], as last received
        self.applied_torque = 0  # [‰], in effect since the last SYNC
        self.position = 0
        self.velocity = 0
        self._pending: tuple[int, int] | None = None
        self._tpdos: list[tuple[int, PdoLayout]] = []
        self._rpdo: tuple[int, PdoLayout] | None = None
        self._rpdo_cob = 0
        self.syncs = 0
        self.rpdos = 0  # RPDOs of the right length received
        self.muted = False  # a drive that stops sending TPDOs (e.g. cable loss)
        self._layout_dirty = True
        self.on_state_change: StateHook | None = on_state_change
        if listen_sync:
            network.subscribe(cia402.SYNC_COB, self._on_sync)

    # --- object dictionary hooks ------------------------------------------
    def _on_read(self, index: int, subindex: int, od: object) -> int | None:
        if index == cia402.STATUSWORD:
            return cia402.statusword_of(self.state)
        if index == cia402.MODES_OF_OPERATION_DISPLAY:
            return self.mode
        if index == cia402.POSITION_ACTUAL:
            return self.position
        if index == cia402.VELOCITY_ACTUAL:
            return self.velocity
        if index == cia402.TORQUE_ACTUAL:
            return self.applied_torque
        return None

    def _on_write(self, index: int, subindex: int, od: object, data: bytes) -> None:
        if index == cia402.CONTROLWORD:
            self._apply_controlword(_U16.unpack(data)[0])
        elif index == cia402.MODES_OF_OPERATION:
            self.mode = struct.unpack("<b", data)[0]
        elif 0x1400 <= index <= 0x1403 or 0x1600 <= index <= 0x1603 \
                or 0x1800 <= index <= 0x1803 or 0x1A00 <= index <= 0x1A03:
            # Recompile after the write lands in the data store.
            self._layout_dirty = True

    def _value(self, index: int, subindex: int) -> int:
        data = self.node.get_data(index, subindex)
        return int.from_bytes(data, "little")

    def _compile(self) -> None:
        """PDO layouts from the communication and mapping parameters the master wrote."""
        tpdos: list[tuple[int, PdoLayout]] = []
        for n in range(4):
            cob = self._value(0x1800 + n, 1)
            count = self._value(0x1A00 + n, 0)
            if cob & 0x80000000 or count == 0:
                continue
            tpdos.append((cob & 0x7FF, PdoLayout(self._entries(0x1A00 + n, count))))
        self._tpdos = tpdos
        rpdo_cob = self._value(0x1400, 1)
        count = self._value(0x1600, 0)
        if self._rpdo_cob:
            self.network.unsubscribe(self._rpdo_cob, self._on_rpdo)
            self._rpdo_cob = 0
        if not rpdo_cob & 0x80000000 and count:
            self._rpdo = (rpdo_cob & 0x7FF, PdoLayout(self._entries(0x1600, count)))
            self._rpdo_cob = rpdo_cob & 0x7FF
            self.network.subscribe(self._rpdo_cob, self._on_rpdo)
        self._layout_dirty = False

    def _entries(self, index: int, count: int) -> list[PdoEntry]:
        entries = []
        for k in range(1, count + 1):
            m = self._value(index, k)
            obj = self.node.object_dictionary[m >> 16]
            signed = obj.data_type in (canopen.objectdictionary.INTEGER8,
                                       canopen.objectdictionary.INTEGER16,
                                       canopen.objectdictionary.INTEGER32)
            entries.append(PdoEntry(m >> 16, (m >> 8) & 0xFF, m & 0xFF, signed))
        return entries

    # --- state machine ----------------------------------------------------
    def _apply_controlword(self, word: int) -> None:
        with self._lock:
            old = self.state
            self.state = cia402.drive_transition(self.state, word, self.controlword)
            self.controlword = word
        self._changed(old)

    def _changed(self, old: State) -> None:
        hook = self.on_state_change
        if hook is not None and self.state != old:
            hook(self.node_id, old, self.state)

    def fault(self, code: int = 0x2310) -> None:
        """Enter Fault (e.g. 0x2310 over-current) and send an EMCY with ``code``."""
        with self._lock:
            old = self.state
            self.state = State.FAULT
            self.applied_torque = 0
        self._changed(old)
        self.node.emcy.send(code, 0x01)

    def stop_heartbeat(self) -> None:
        """Stop producing heartbeats (a drive that dropped off the bus)."""
        self.heartbeat_enabled = False

    def heartbeat_due(self, now: float) -> bool:
        """Send a heartbeat if its period (object 0x1017 [ms]) has passed; True if sent."""
        period = self._value(cia402.PRODUCER_HEARTBEAT_TIME, 0) / 1000.0
        if not self.heartbeat_enabled or period <= 0 or now < self._next_heartbeat:
            return False
        self._next_heartbeat = now + period
        self.network.send_message(cia402.heartbeat_cob(self.node_id), [self.node.nmt._state])
        return True

    @property
    def pending_torque(self) -> int | None:
        """Target torque [‰] of the RPDO that takes effect at the next SYNC (None: none yet)."""
        pending = self._pending
        return None if pending is None else pending[1]

    # --- cyclic path (the network's receive thread) ----------------------
    def _on_rpdo(self, can_id: int, data: bytearray, timestamp: float) -> None:
        rpdo = self._rpdo
        if rpdo is None or len(data) != rpdo[1].size:
            return  # a real drive ignores (or EMCYs) a PDO of the wrong length
        values = rpdo[1].unpack(data)
        self.rpdos += 1
        # Synchronous RPDO: takes effect at the next SYNC.
        self._pending = (values[0], values[1]) if len(values) > 1 else (values[0], 0)

    def sync(self) -> None:
        """Act on a SYNC now (the owner sent it): apply the pending RPDO, read
        the state source, feed the torque sink, send the TPDOs."""
        self._on_sync(cia402.SYNC_COB, bytearray(), time.time())

    def _on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if self.node.nmt.state != "OPERATIONAL":
            return
        if self._layout_dirty:
            self._compile()
        pending, self._pending = self._pending, None
        if pending is not None:
            word, torque = pending
            if word != self.controlword:
                self._apply_controlword(word)
            self.target_torque = torque
        self.syncs += 1
        self.position, self.velocity = self.state_source()
        applied = self.target_torque if self.state == State.OPERATION_ENABLED else 0
        self.applied_torque = applied
        if self.torque_sink is not None:
            self.torque_sink(applied)
        if self.muted:
            return
        status = cia402.statusword_of(self.state)
        values = {cia402.STATUSWORD: status, cia402.POSITION_ACTUAL: self.position,
                  cia402.VELOCITY_ACTUAL: self.velocity, cia402.TORQUE_ACTUAL: applied,
                  cia402.MODES_OF_OPERATION_DISPLAY: self.mode}
        for cob, layout in self._tpdos:
            payload = layout.pack(*(values.get(e.index, 0) for e in layout.entries))
            self.network.send_message(cob, payload)


class EmulatedDriveBus:
    """A python-can bus with one emulated drive per node id (context manager).

    :param channel: python-can channel (``virtual``: a name shared in-process).
    :param interface: python-can interface (``virtual`` here, ``remote`` or
        ``exo_udp`` between processes).
    :param listen_sync: the drives act on SYNC frames from the bus; False:
        the owner produces the SYNC with :meth:`sync`.
    """

    def __init__(self, channel: str, node_ids: list[int], *, interface: str = "virtual",
                 bitrate: int = 1_000_000, eds: str | Path | None = None,
                 rated_torque: int = 1000, listen_sync: bool = True,
                 **bus_kwargs: object) -> None:
        self.network = canopen.Network()
        self.network.connect(interface=interface, channel=channel, bitrate=bitrate, **bus_kwargs)
        self.drives = {nid: EmulatedDrive(self.network, nid, eds=eds, rated_torque=rated_torque,
                                          listen_sync=listen_sync)
                       for nid in node_ids}
        self._stop = threading.Event()
        self._heartbeats = threading.Thread(target=self._heartbeat_loop, daemon=True,
                                            name=f"heartbeats {channel}")
        self._heartbeats.start()

    def sync(self) -> None:
        """Be the SYNC producer: send a SYNC (COB 0x080, no data) on the bus,
        then run every drive's SYNC handling here (the bus does not echo it)."""
        self.network.send_message(cia402.SYNC_COB, b"")
        for drive in self.drives.values():
            drive.sync()

    def _heartbeat_loop(self) -> None:
        while not self._stop.wait(0.005):
            now = time.monotonic()
            for drive in self.drives.values():
                drive.heartbeat_due(now)

    def __enter__(self) -> EmulatedDriveBus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._stop.set()
        self._heartbeats.join(timeout=2)
        self.network.disconnect()
