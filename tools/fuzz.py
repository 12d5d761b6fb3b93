#!/usr/bin/env python3
"""Fuzz run of what reaches the stack from outside (issue 7).

::

    .venv/bin/python tools/fuzz.py --seconds 60
    .venv/bin/python tools/fuzz.py --seconds 20 --targets can,params --seed 7

Each target gets random inputs (numpy RNG, seeded) for its share of
``--seconds``, and every input is checked against an oracle, not only for
exceptions:

``rdt``
    :func:`~exo_drivers.rdt.decode_datagram` and
    :func:`~exo_drivers.rdt.decode_request`, and the receive path of a real
    :class:`~exo_drivers.netft.NetFTClient` on 127.0.0.1 fed by real sending
    sockets (:class:`RdtRig`): garbage from the box is counted as malformed,
    datagrams from elsewhere as foreign, and neither changes what the client
    reports afterwards (a twin client that gets only the well-formed
    datagrams reports the same samples and statistics).
``can``
    the CiA 402 codecs, and frames injected on real python-can ``virtual``
    buses into a running :class:`~exo_drivers.canopen_master.CiA402Master`
    with emulated drives (:class:`CanRig`): its receive threads keep
    running, no exception escapes a callback (canopen logs those), every
    malformed frame is counted, and after a reset the drives cycle and take
    commands again.
``params``
    the parameter contract (``check_value``, ``validate``,
    ``read_parameter_file``), the fusion node's ``check_update`` (an accepted
    time-varying configuration must also run its recursion) and the
    drivers' parameter checks.
``admittance``
    ``exo_admittance.nodes._vector_check`` and the parameter callbacks of
    real ``admittance`` and ``pd_bridge`` nodes (``set_parameters``).

Prints the inputs per target and each distinct unexpected outcome once, with
a reproducer; exit status 1 if there is any. ``tests/test_fuzz.py`` drives
the same rigs and oracles with hypothesis.
"""

from __future__ import annotations

import argparse
import array
import logging
import math
import os
import socket
import struct
import sys
import tempfile
import time
import traceback
import uuid
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_DOMAIN_ID", str(60 + os.getpid() % 40))

import can  # noqa: E402
import numpy as np  # noqa: E402

from exo_drivers import cia402  # noqa: E402
from exo_drivers.canopen_master import CiA402Master, parse_buses  # noqa: E402
from exo_drivers.cia402 import JointScaling, PdoLayout, State  # noqa: E402
from exo_drivers.cia402_emulator import EmulatedDriveBus  # noqa: E402
from exo_drivers.errors import DecodeError  # noqa: E402
from exo_drivers.netft import FtSample, NetFTClient  # noqa: E402
from exo_drivers.rdt import (  # noqa: E402
    MAX_DATAGRAM_SIZE,
    RECORD_SIZE,
    REQUEST_HEADER,
    Calibration,
    RdtRequest,
    decode_datagram,
    decode_request,
    encode_record,
)

REPO = Path(__file__).resolve().parents[1]
U32 = 1 << 32
WAIT = 10.0  # [s] generous: the machine is shared


class Unexpected(AssertionError):
    """An outcome an oracle does not accept (a wrong answer, not an exception)."""


def wait_until(condition: Callable[[], Any], what: str, timeout: float = WAIT) -> Any:
    """Poll ``condition`` until truthy (returned), or raise :class:`Unexpected`."""
    deadline = time.monotonic() + timeout
    while True:
        value = condition()
        if value:
            return value
        if time.monotonic() > deadline:
            raise Unexpected(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.002)


def literal(value: Any) -> str:
    """Python source that rebuilds ``value`` (for a reproducer).

    Integers too long for a decimal repr are written in hex, non-finite
    floats as ``float('nan')``; numpy and ``array`` arrays keep their type.
    """
    if isinstance(value, (bool, type(None), str, bytes, bytearray)):
        return repr(value)
    if isinstance(value, int):
        return repr(value) if value.bit_length() < 256 else hex(value)
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else f"float('{value!r}')"
    if isinstance(value, np.ndarray):
        return f"np.array({literal(value.tolist())}, dtype={value.dtype.name!r})"
    if isinstance(value, array.array):
        return f"array.array({value.typecode!r}, {literal(value.tolist())})"
    if isinstance(value, list):
        return "[" + ", ".join(literal(v) for v in value) + "]"
    if isinstance(value, tuple):
        return "(" + "".join(literal(v) + ", " for v in value) + ")"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{literal(k)}: {literal(v)}" for k, v in value.items()) + "}"
    return repr(value)


# =========================================================================== RDT

def rdt_outcome(payload: bytes) -> int | None:
    """Records in a datagram by the RDT layout (1-40 whole 36-byte records),
    or None when the client must count it as malformed."""
    size = len(payload)
    if size == 0 or size % RECORD_SIZE or size > MAX_DATAGRAM_SIZE:
        return None
    return size // RECORD_SIZE


def check_decode_datagram(payload: bytes) -> None:
    """decode_datagram gives the records the layout says, or a DecodeError with a reason."""
    expected = rdt_outcome(payload)
    try:
        records = decode_datagram(payload)
    except DecodeError as exc:
        if expected is not None or not str(exc):
            raise Unexpected(f"refused a well-formed datagram ({len(payload)} bytes): {exc}") \
                from exc
        return
    if expected is None or len(records) != expected:
        raise Unexpected(f"a {len(payload)}-byte datagram decoded to {len(records)} records")
    for k, r in enumerate(records):
        again = encode_record(r.rdt_sequence, r.ft_sequence, r.status, r.counts)
        if again != payload[k * RECORD_SIZE:(k + 1) * RECORD_SIZE]:
            raise Unexpected(f"record {k} does not re-encode to its bytes")


def check_decode_request(payload: bytes) -> None:
    """decode_request gives a request that re-encodes to the bytes, or a DecodeError."""
    try:
        request = decode_request(payload)
    except DecodeError as exc:
        if not str(exc):
            raise Unexpected("DecodeError without a reason") from exc
        return
    if not isinstance(request, RdtRequest):
        raise Unexpected(f"decode_request returned {request!r}")
    header = struct.pack("!HHI", REQUEST_HEADER, int(request.command), request.sample_count)
    if header != bytes(payload):
        raise Unexpected(f"request {request!r} does not re-encode to {payload!r}")


def _same_sample(a: FtSample | None, b: FtSample | None) -> bool:
    if a is None or b is None:
        return a is b
    return (a.rdt_sequence, a.ft_sequence, a.status, a.counts, a.valid) == \
        (b.rdt_sequence, b.ft_sequence, b.status, b.counts, b.valid) and \
        bool(np.array_equal(a.wrench, b.wrench))


class RdtRig:
    """A client and its twin on 127.0.0.1, a socket standing in for the box and
    a stranger's socket; a context manager.

    :meth:`feed` sends one datagram to the client (and, when it is from the
    box and well formed, to the twin) and polls: the client's counters must
    match the layout and the twin must report the same. Loopback delivery is
    synchronous, so one poll drains what was sent.
    """

    def __init__(self) -> None:
        self.box = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.box.bind(("127.0.0.1", 0))
        self.stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.stranger.bind(("127.0.0.1", 0))
        calibration = Calibration(1000.0, 2000.0)
        self.client = NetFTClient(*self.box.getsockname(), calibration)
        self.twin = NetFTClient(*self.box.getsockname(), calibration)
        self.expected = {"received": 0, "malformed": 0, "foreign": 0}
        self.last: int | None = None
        """The newest rdt_sequence the client returned."""
        self.inputs = 0

    def __enter__(self) -> RdtRig:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        for closable in (self.client, self.twin, self.box, self.stranger):
            closable.close()

    def feed(self, from_box: bool, payload: bytes) -> FtSample | None:
        """Send one datagram, poll, check; the client's sample (or None).

        :raises Unexpected: when a counter or the twin disagrees.
        """
        self.inputs += 1
        records = rdt_outcome(payload)
        if from_box:
            self.box.sendto(payload, self.client.local_address)
            if records is not None:
                self.box.sendto(payload, self.twin.local_address)
                self.expected["received"] += records
            else:
                self.expected["malformed"] += 1
        else:
            self.stranger.sendto(payload, self.client.local_address)
            self.expected["foreign"] += 1
        sample = self.client.poll()
        twin = self.twin.poll() if from_box and records is not None else None
        stats, twin_stats = self.client.statistics, self.twin.statistics
        got = {"received": stats.received, "malformed": stats.malformed,
               "foreign": stats.foreign}
        if got != self.expected:
            raise Unexpected(f"client counted {got}, expected {self.expected}")
        if not _same_sample(sample, twin):
            raise Unexpected(f"client and twin differ: {sample} vs {twin}")
        mine = (stats.received, stats.lost, stats.reordered, stats.dropped, stats.resyncs)
        theirs = (twin_stats.received, twin_stats.lost, twin_stats.reordered,
                  twin_stats.dropped, twin_stats.resyncs)
        if mine != theirs:
            raise Unexpected(f"garbage changed the client's sequence state: {stats} vs twin "
                             f"{twin_stats}")
        if sample is not None:
            self.last = sample.rdt_sequence
        return sample

    def check_good(self, rng: np.random.Generator | None = None) -> None:
        """A healthy record numbered after the newest one must come out of both clients.

        :raises Unexpected: when it does not, or with other values.
        """
        rng = rng or np.random.default_rng()
        sequence = int(rng.integers(0, U32)) if self.last is None else (self.last + 1) % U32
        counts = tuple(int(c) for c in rng.integers(-(2**31), 2**31, 6))
        sample = self.feed(True, encode_record(sequence, 7, 0, counts))
        if sample is None or sample.rdt_sequence != sequence or sample.counts != counts \
                or not sample.valid:
            raise Unexpected(f"a good record (rdt_sequence {sequence}) after the garbage gave "
                             f"{sample}")
        expected = np.divide(counts, [1000.0] * 3 + [2000.0] * 3)
        if not np.array_equal(sample.wrench, expected):
            raise Unexpected(f"wrench {sample.wrench} != {expected}")


def random_records(rng: np.random.Generator, n: int, first: int) -> bytes:
    """``n`` records numbered from ``first`` with random status and extreme-ish counts."""
    status_choices = [0, 0, 0, 1 << 31, 1 << 17, 1 << 16, 1 << 20, int(rng.integers(0, U32))]
    out = []
    for k in range(n):
        counts = [int(rng.choice([0, 1, -1, 2**31 - 1, -(2**31), int(rng.integers(-(2**31),
                                                                              2**31))]))
                  for _ in range(6)]
        status = int(status_choices[int(rng.integers(len(status_choices)))])
        out.append(encode_record((first + k) % U32, int(rng.integers(0, U32)), status, counts))
    return b"".join(out)


def random_datagram(rng: np.random.Generator, last: int | None) -> tuple[bool, bytes]:
    """(from the box?, payload): garbage, mutated or odd-sized datagrams, and
    well-formed ones numbered around ``last`` (fresh, stale, far ahead, wrapped)."""
    base = int(rng.integers(0, U32)) if last is None else last
    first = (base + int(rng.choice([1, 1, 2, 40, -1, -5, -64, -65, 2**31 - 1, 2**31, 2**31 + 1,
                                    int(rng.integers(0, U32))]))) % U32
    kind = rng.random()
    if kind < 0.2:
        size = int(rng.choice([rng.integers(0, 40), rng.integers(0, 1500),
                               rng.integers(1400, 1500), rng.integers(0, 4000)]))
        payload = rng.bytes(size)
    elif kind < 0.35:
        size = max(0, RECORD_SIZE * int(rng.integers(0, 43)) + int(rng.integers(-1, 2)))
        payload = rng.bytes(size)
    elif kind < 0.65:
        data = bytearray(random_records(rng, int(rng.integers(1, 41)), first))
        how = int(rng.integers(5))
        if how == 0:
            for _ in range(int(rng.integers(1, 5))):
                data[int(rng.integers(len(data)))] ^= 1 << int(rng.integers(8))
        elif how == 1:
            del data[int(rng.integers(len(data))):]
        elif how == 2:
            data += rng.bytes(int(rng.integers(1, 40)))
        elif how == 3:
            data.extend(bytes(data))
        else:
            cut = int(rng.integers(len(data)))
            data = data[:cut] + random_records(rng, 1, first) + data[cut:]
        payload = bytes(data)
    else:
        payload = random_records(rng, int(rng.choice([1, 1, 1, 2, 10, 40])), first)
    return bool(rng.random() > 0.15), payload


# =========================================================================== CAN

SCALING = JointScaling(counts_per_rad=1000.0, rated_torque=1.0, gear_ratio=100.0)
NODE_IDS = (1, 2, 3, 4, 5, 6, 7)
SPLIT = ((1, 2, 3), (4, 5, 6, 7))
#: What the emulated drives consume (NMT, their RPDO1, their SDO server): a
#: frame there would reconfigure or stop the drives, not test the master.
DRIVE_SIDE = frozenset({cia402.NMT_COB} | {cia402.rpdo_cob(1, n) for n in NODE_IDS}
                       | {0x600 + n for n in NODE_IDS})
#: Every COB-ID the master consumes, and canopen's own (SDO responses, LSS).
MASTER_COBS = tuple(c for n in NODE_IDS for c in (
    cia402.tpdo_cob(1, n), cia402.tpdo_cob(2, n), cia402.emcy_cob(n), cia402.heartbeat_cob(n),
    0x580 + n)) + (0x7E4, cia402.SYNC_COB, cia402.tpdo_cob(1, 9), cia402.emcy_cob(100))
_TPDO1 = PdoLayout(cia402.TPDO1)
_TPDO2 = PdoLayout(cia402.TPDO2)


def frame_effect(msg: can.Message, node_ids: Sequence[int]) -> str | None:
    """The master's counter one frame on a bus with ``node_ids`` must raise, if any.

    Error frames and 29-bit frames are counted as such; a data frame on a
    drive's TPDO1, TPDO2, EMCY or heartbeat COB-ID that does not decode
    (wrong length, a statusword of no CiA 402 state, an EMCY under 3 bytes,
    an empty heartbeat) is rejected; anything else is no count.
    """
    if msg.is_error_frame:
        return "error_frames"
    if msg.is_extended_id:
        return "foreign_frames"
    if msg.is_remote_frame:
        return None
    cob, data = msg.arbitration_id, bytes(msg.data)
    for nid in node_ids:
        if cob == cia402.tpdo_cob(1, nid):
            if len(data) != _TPDO1.size:
                return "rejected_frames"
            try:
                cia402.state_from_statusword(_TPDO1.unpack(data)[0])
            except DecodeError:
                return "rejected_frames"
            return None
        if cob == cia402.tpdo_cob(2, nid):
            return "rejected_frames" if len(data) != _TPDO2.size else None
        if cob == cia402.emcy_cob(nid):
            return "rejected_frames" if len(data) < 3 else None
        if cob == cia402.heartbeat_cob(nid):
            return "rejected_frames" if not data else None
    return None


class _ErrorLog(logging.Handler):
    """Collects ERROR records: canopen logs an exception that escaped a callback."""

    def __init__(self) -> None:
        super().__init__(logging.ERROR)
        self.records: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(f"{record.name}: {record.getMessage()}")


COUNTERS = ("rejected_frames", "error_frames", "foreign_frames")


class CanRig:
    """Seven emulated drives on two virtual buses, the master, and one more
    python-can bus per channel to inject frames from; a context manager.

    Timing as in ``tests/test_can_master.py``: 2 ms SYNC, 50 ms heartbeats.
    """

    def __init__(self) -> None:
        tag = uuid.uuid4().hex[:8]
        self.channels = [f"fuzz-{tag}-{i}" for i in range(len(SPLIT))]
        specs = [f"{ch}=" + ",".join(map(str, ids)) for ch, ids in zip(self.channels, SPLIT)]
        self.emulators = [EmulatedDriveBus(b.channel, list(b.node_ids)) for b in parse_buses(specs)]
        self.drives = {nid: d for e in self.emulators for nid, d in e.drives.items()}
        self.faults: list[str] = []
        self.log = _ErrorLog()
        self._levels: dict[str, int] = {}
        for name in ("canopen", "can"):
            logger = logging.getLogger(name)
            self._levels[name] = logger.level
            if not logger.isEnabledFor(logging.ERROR):
                logger.setLevel(logging.ERROR)
            logger.addHandler(self.log)
        self.injectors: list[can.BusABC] = []
        self.master = CiA402Master(
            list(NODE_IDS), [SCALING] * len(NODE_IDS), parse_buses(specs), interface="virtual",
            sync_period=0.002, command_timeout=0.05, heartbeat_period=0.05,
            heartbeat_timeout=0.5, cycle_timeout=1.0, on_fault=self.faults.append)
        try:
            self.master.open()
            self.injectors = [can.Bus(interface="virtual", channel=ch) for ch in self.channels]
            self.recover()
        except BaseException:
            self.close()
            raise
        self.frames = 0

    def __enter__(self) -> CanRig:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self.master.close()
        for bus in self.injectors:
            bus.shutdown()
        for emulator in self.emulators:
            emulator.close()
        for name, level in self._levels.items():
            logging.getLogger(name).removeHandler(self.log)
            logging.getLogger(name).setLevel(level)

    def counters(self) -> dict[str, int]:
        return {name: getattr(self.master, name) for name in COUNTERS}

    def inject(self, frames: Sequence[tuple[int, can.Message]]) -> None:
        """Send ``(bus index, frame)`` pairs, wait until the master has taken
        them all, and check what it counted and that it still receives.

        :raises Unexpected: for a wrong count, a dead receive thread or an
            exception a canopen callback logged.
        """
        before = self.counters()
        expected = dict(before)
        for bus, msg in frames:
            effect = frame_effect(msg, SPLIT[bus])
            if effect is not None:
                expected[effect] += 1
            self.injectors[bus].send(msg)
        # An error frame last on every bus: once all are counted, every frame
        # before them was handled (each bus's receive thread keeps the order).
        for bus in self.injectors:
            bus.send(can.Message(is_error_frame=True, arbitration_id=0, is_extended_id=False))
        expected["error_frames"] += len(self.injectors)
        self.frames += len(frames)
        wait_until(lambda: self.master.error_frames >= expected["error_frames"],
                   "the master to take the frames")
        got = self.counters()
        if got != expected:
            raise Unexpected(f"master counted {got}, expected {expected} (before {before})")
        self.check_alive()
        for bus in self.injectors:  # they receive the whole bus too: keep their queues short
            while bus.recv(0) is not None:
                pass

    def check_alive(self) -> None:
        """:raises Unexpected: when a receive thread died or a callback raised."""
        if not self.master.receiving:
            raise Unexpected("a receive thread of the master is no longer running")
        if self.log.records:
            records, self.log.records = self.log.records, []
            raise Unexpected("exception in a CAN callback: " + " | ".join(records[:3]))

    def recover(self) -> None:
        """Reset and check that the arm cycles and takes commands again.

        :raises Unexpected: when it does not within the timeout.
        """
        m = self.master
        m.reset()
        start = m.cycles
        try:
            wait_until(lambda: m.fault is None and m.cycles > start + 3 and
                       all(s == State.OPERATION_ENABLED for s in m.feedback.states),
                       "operation enabled after reset")
            torque = np.linspace(-2.0, 2.0, len(NODE_IDS))
            expected = [SCALING.torque_permille(t) for t in torque]
            wait_until(lambda: m.command(torque) and
                       [self.drives[n].applied_torque for n in NODE_IDS] == expected,
                       "a command to reach the drives after reset")
        except Unexpected as exc:
            raise Unexpected(f"{exc}: {self.describe()}") from None
        self.check_alive()

    def describe(self) -> str:
        """The master's and the drives' view, for a report."""
        m = self.master
        drives = ", ".join(f"{n}: {d.state.value} cw {d.controlword:#x} nmt {d.node.nmt.state}"
                           for n, d in self.drives.items())
        return (f"fault {m.fault!r} (before: {self.faults[-4:-1]}); cycles {m.cycles}; master sees "
                f"{[s.value for s in m.feedback.states]}; drives {drives}")


def random_frame(rng: np.random.Generator) -> tuple[int, can.Message]:
    """(bus index, frame): the master's COB-IDs (often on the wrong bus), any
    11- or 29-bit id, remote and error frames; data 0-8 bytes."""
    r = rng.random()
    if r < 0.55:
        cob = int(MASTER_COBS[int(rng.integers(len(MASTER_COBS)))])
    elif r < 0.9:
        cob = int(rng.integers(0, 0x800))
    else:
        cob = int(rng.integers(0, 1 << 29))
    while cob in DRIVE_SIDE:
        cob = int(rng.integers(0x100, 0x180))
    extended = cob > 0x7FF or rng.random() < 0.08
    kind = rng.random()
    size = int(rng.choice([0, 1, 2, 3, 4, 7, 8, 8, int(rng.integers(0, 9))]))
    bus = int(rng.integers(len(SPLIT)))
    if kind < 0.07:
        return bus, can.Message(arbitration_id=cob, is_extended_id=extended,
                                is_remote_frame=True, dlc=size)
    if kind < 0.12:
        return bus, can.Message(arbitration_id=cob, is_extended_id=extended,
                                is_error_frame=True, data=rng.bytes(size))
    data = bytearray(rng.bytes(size))
    if size == 8 and rng.random() < 0.5:  # a statusword of a real state, extra bits random
        state = list(State)[int(rng.integers(len(State)))]
        word = cia402.statusword_of(state, int(rng.integers(0, 0x10000)) & 0xFF90)
        data[:2] = word.to_bytes(2, "little")
    elif size in (3, 8) and rng.random() < 0.3:  # an EMCY "no error" code
        data[:2] = b"\x00\x00"
    return bus, can.Message(arbitration_id=cob, is_extended_id=extended, data=bytes(data))


def check_statusword(word: int) -> None:
    """state_from_statusword gives the first matching pattern's state, or a DecodeError."""
    try:
        state = cia402.state_from_statusword(word)
    except DecodeError:
        state = None
    expected = next((s for mask, value, s in cia402._STATUS_PATTERNS if word & mask == value),
                    None)
    if state != expected:
        raise Unexpected(f"statusword {word:#x}: {state}, expected {expected}")


def check_pdo_decode(layout: PdoLayout, payload: bytes) -> None:
    """A payload of the layout's size decodes to in-range values; any other is a DecodeError."""
    try:
        values = layout.decode(payload)
    except DecodeError:
        if len(payload) == layout.size:
            raise Unexpected(f"refused a {len(payload)}-byte payload") from None
        return
    if len(payload) != layout.size or len(values) != len(layout.entries):
        raise Unexpected(f"decoded {len(payload)} bytes to {values}")
    for v, e in zip(values, layout.entries):
        low, high = (-(1 << e.bits - 1), (1 << e.bits - 1) - 1) if e.signed else (0, (1 << e.bits) - 1)
        if not low <= v <= high:
            raise Unexpected(f"{v} out of range of {e}")
    if layout.pack(*values) != bytes(payload):
        raise Unexpected("decode/pack does not round-trip")


def check_state_machine(state: State, controlword: int, previous: int, enable: bool) -> None:
    """The master's next controlword is a u16 and the drive's next state a State."""
    word = cia402.next_controlword(state, enable, previous)
    if not (isinstance(word, int) and 0 <= word <= 0xFFFF):
        raise Unexpected(f"next_controlword({state}, {enable}, {previous:#x}) = {word!r}")
    after = cia402.drive_transition(state, controlword, previous)
    if not isinstance(after, State):
        raise Unexpected(f"drive_transition({state}, {controlword:#x}) = {after!r}")


# =========================================================================== parameters

_FLOATS = (0.0, -0.0, 1.0, -1.0, 5e-324, 2.2250738585072014e-308, 1e-300, 1e-12, 1e-3, 0.5,
           40.0, 1e6, 1e9, 1e300, 1.7976931348623157e308, math.nan, math.inf, -math.inf)
_STRINGS = ("", "upper", "lower", "wrist", "time_varying", "steady_state", "proximal",
            "distal", "UPPER", " wrist", "nan", "1.0", "ß", "\x00", "can0=1,2", "=", "x" * 300)
_INTS = (0, 1, -1, 7, 40, 2**31 - 1, 2**63 - 1, -(2**63), 2**64, 10**5000)


def arbitrary_value(rng: np.random.Generator, depth: int = 0) -> Any:
    """Any Python value a caller could pass: scalars of every kind (NaN, inf,
    subnormal, 5000-digit ints), strings, bytes, nested lists / tuples /
    dicts, numpy and ``array`` arrays, empty containers."""
    kind = int(rng.integers(0, 12 if depth < 3 else 6))
    if kind == 0:
        return None if rng.random() < 0.5 else bool(rng.random() < 0.5)
    if kind == 1:
        return int(_INTS[int(rng.integers(len(_INTS)))]) if rng.random() < 0.5 \
            else int(rng.integers(-1000, 1000))
    if kind == 2:
        return float(_FLOATS[int(rng.integers(len(_FLOATS)))]) if rng.random() < 0.6 \
            else float(10.0 ** rng.uniform(-320, 308) * rng.choice([-1, 1]))
    if kind == 3:
        return _STRINGS[int(rng.integers(len(_STRINGS)))] if rng.random() < 0.7 \
            else rng.bytes(int(rng.integers(0, 12))).decode("latin-1")
    if kind == 4:
        return rng.bytes(int(rng.integers(0, 9)))
    if kind == 5:
        return float(rng.choice(_FLOATS)) if rng.random() < 0.5 else np.float64(rng.normal())
    size = int(rng.choice([0, 1, 3, 5, 6, 7, 7, 7, 8, int(rng.integers(0, 20))]))
    if kind in (6, 7):
        items = [arbitrary_value(rng, depth + 1) for _ in range(size)]
        return items if kind == 6 else tuple(items)
    if kind == 8:  # a list of one kind, as a ROS array would be
        element = arbitrary_value(rng, 3)
        return [element if rng.random() < 0.6 else arbitrary_value(rng, 3) for _ in range(size)]
    if kind == 9:
        return {literal(arbitrary_value(rng, 3))[:20]: arbitrary_value(rng, depth + 1)
                for _ in range(min(size, 4))}
    if kind == 10:
        return np.array([float(rng.choice(_FLOATS)) for _ in range(size)])
    return array.array("d", [float(rng.choice(_FLOATS)) for _ in range(size)])


def ros_value(rng: np.random.Generator) -> Any:
    """A value a ROS 2 parameter can hold: bool, int64, double, string, byte,
    bool, int64, double or string arrays (an empty list is a byte array)."""
    kind = int(rng.integers(0, 9))
    size = int(rng.choice([0, 1, 3, 5, 6, 7, 7, 7, 8, 12]))
    if kind == 0:
        return bool(rng.random() < 0.5)
    if kind == 1:
        return int(rng.choice([0, 1, -1, 5, 1000, 2**31, 2**63 - 1, -(2**63)]))
    if kind == 2:
        return float(rng.choice(_FLOATS))
    if kind == 3:
        return str(rng.choice(_STRINGS))
    if kind == 4:
        return [bool(rng.random() < 0.5) for _ in range(size)] or [True]
    if kind == 5:
        return [int(rng.choice([0, 1, -1, 3, 127, 128, 2**40])) for _ in range(size)] or [1]
    if kind == 6:
        return [str(rng.choice(_STRINGS)) for _ in range(size)] or ["x"]
    if kind == 7 and rng.random() < 0.2:
        return []
    return [float(rng.choice(_FLOATS)) if rng.random() < 0.5
            else float(10.0 ** rng.uniform(-12, 3)) for _ in range(size)] or [1.0]


def near_valid(rng: np.random.Generator, spec: Any) -> Any:
    """A value of roughly the right shape for a contract parameter: the right
    length with log-uniform or extreme elements, off-by-one lengths, ints for
    doubles, sensor sets with unknown or repeated names."""
    from exo_fusion.sensors import SENSOR_NAMES

    if spec.kind == "double":
        return float(10.0 ** rng.uniform(-5.5, -0.5)) if rng.random() < 0.7 \
            else float(rng.choice(_FLOATS))
    if spec.kind == "double_array":
        n = spec.length if rng.random() < 0.85 else int(rng.integers(0, 10))
        odd = (float(rng.choice(_FLOATS)), 1, True, "1.0", None)
        r = rng.random()
        if r < 0.5:  # about the default: mostly accepted
            return [float(d * 10.0 ** rng.uniform(-2, 2)) for d in (spec.default * 2)[:n]]
        return [float(10.0 ** rng.uniform(-30, 9)) if rng.random() < 0.9
                else odd[int(rng.integers(len(odd)))] for _ in range(n)]
    if spec.kind == "string_array":
        names = list(SENSOR_NAMES) + ["elbow", "", "Wrist"]
        n = int(rng.integers(0, 5))
        return [names[int(rng.integers(len(names)))] if rng.random() < 0.9 else 3
                for _ in range(n)]
    if spec.kind == "string":
        return str(rng.choice(list(spec.choices or ()) + ["", "Time_varying", "x"]))
    return bool(rng.random() < 0.5) if rng.random() < 0.9 else int(rng.integers(0, 2))


def check_value_outcome(spec: Any, value: Any) -> None:
    """check_value returns a value that fits the spec, or a ParameterError naming it."""
    from exo_fusion.params import ParameterError, check_value

    try:
        out = check_value(spec, value)
    except ParameterError as exc:
        if spec.name not in str(exc):
            raise Unexpected(f"refusal of {spec.name} does not name it: {exc}") from exc
        return

    def fits_number(v: Any) -> bool:
        return (isinstance(v, float) and math.isfinite(v) and not (spec.positive and v <= 0)
                and not (spec.low is not None and v < spec.low)
                and not (spec.high is not None and v > spec.high))

    ok = {"bool": lambda: isinstance(out, bool),
          "string": lambda: isinstance(out, str) and (not spec.choices or out in spec.choices),
          "string_array": lambda: isinstance(out, list) and all(isinstance(v, str) for v in out),
          "double": lambda: fits_number(out),
          "double_array": lambda: isinstance(out, list) and all(fits_number(v) for v in out)
          and (spec.length is None or len(out) == spec.length)}[spec.kind]()
    if not ok:
        raise Unexpected(f"check_value accepted {literal(value)} for {spec.name} as {out!r}")


RECURSION_STEPS = 400  # time-varying steps an accepted configuration must survive


def check_update_outcome(changes: Mapping[str, Any],
                         current: Mapping[str, Any] | None = None) -> bool:
    """check_update gives (config, "") or (None, reason); an accepted
    configuration must also start the node's filter and run its recursion.

    :returns: whether the change was accepted.
    """
    from exo_fusion.fusion_node import check_update
    from exo_fusion.kalman import KalmanFusion
    from exo_fusion.params import SPECS, check_value, defaults
    from exo_fusion.sensors import FusionError

    config, reason = check_update(dict(current or defaults()), dict(changes))
    if config is None:
        if not isinstance(reason, str) or not reason:
            raise Unexpected(f"refused without a reason: {reason!r}")
        named = [k for k in changes if k in SPECS]
        if len(named) == 1:
            try:
                check_value(SPECS[named[0]], changes[named[0]])
            except FusionError:
                if named[0] not in reason:
                    raise Unexpected(f"reason does not name {named[0]}: {reason}") from None
        return False
    if reason != "":
        raise Unexpected(f"accepted with a reason: {reason!r}")
    model, _, _ = config.build()
    try:
        kf = KalmanFusion(model, config.filter)  # type: ignore[arg-type]
        z = np.zeros((len(config.sensors), 7))
        for _ in range(RECURSION_STEPS):
            estimate = kf.update_padded(z)
            if kf.converged:
                break
    except FusionError as exc:
        raise Unexpected(f"an accepted configuration fails in the filter: {exc}") from exc
    if not np.all(np.isfinite(estimate)):
        raise Unexpected(f"an accepted configuration gives a non-finite estimate {estimate}")
    return True


def check_validate_outcome(values: Mapping[str, Any]) -> None:
    """validate gives a FusionConfig or a FusionError with a reason."""
    from exo_fusion.params import FusionConfig, validate
    from exo_fusion.sensors import FusionError

    try:
        config = validate(values)
    except FusionError as exc:
        if not str(exc):
            raise Unexpected("FusionError without a reason") from exc
        return
    if not isinstance(config, FusionConfig):
        raise Unexpected(f"validate returned {config!r}")


def check_parameter_file(text: str, directory: Path) -> None:
    """read_parameter_file (and validate) of any text: a mapping, or a
    ParameterError / FusionError that names the file."""
    from exo_fusion.params import ParameterError, read_parameter_file, validate
    from exo_fusion.sensors import FusionError

    path = directory / "params.yaml"
    path.write_text(text, encoding="utf-8", errors="surrogatepass")
    try:
        values = read_parameter_file(path)
    except ParameterError as exc:
        if str(path) not in str(exc):
            raise Unexpected(f"refusal does not name the file: {exc}") from exc
        return
    if not isinstance(values, dict) or not all(isinstance(k, str) for k in values):
        raise Unexpected(f"read_parameter_file returned {values!r}")
    try:
        validate(values)
    except FusionError:
        pass


_YAML_LEAVES = ("1e-3", "0.001", "1", "-1", "nan", ".nan", ".inf", "-.inf", "1" * 5000, "~",
                "true", "'wrist'", "[upper, wrist]", "[]", "{}", "[1.0, 2.0, 3.0]", "[[1.0]]",
                "[1.0, .nan, 3.0]", "!!binary AAAA", "0x1F", "1_000", "*missing",
                "[40.0, 40.0, 40.0, 15.0, 15.0, 1.6, 1.6]")


def random_parameter_file(rng: np.random.Generator) -> str:
    """A shipped parameter file with bytes changed, or a generated one with odd
    leaves, deep nesting, anchors and (recursive) aliases."""
    if rng.random() < 0.4:
        text = bytearray((REPO / "config" / "config_a.yaml").read_bytes())
        for _ in range(int(rng.integers(1, 6))):
            at = int(rng.integers(len(text)))
            how = int(rng.integers(3))
            if how == 0:
                text[at] = int(rng.choice(list(b" :-[]{}&*!#'\"\n\t0.e,|>%@`")))
            elif how == 1:
                del text[at:at + int(rng.integers(1, 20))]
            else:
                text[at:at] = rng.choice([b"&a ", b"*a", b"\n  x: 1", b"nan", b"[", b"\x00"])
        return text.decode("utf-8", errors="replace")
    names = ["sensors", "compensate", "filter", "sample_period", "process_noise", "noise",
             "upper", "lower", "wrist", "gain", "time_constant", "compensation", "takeover"]
    lines = ["/**:", "  ros__parameters:"]
    if rng.random() < 0.15:
        lines.append("    deep: " + "{a: " * int(rng.integers(50, 3000)) + "1"
                     + "}" * int(rng.integers(50, 3000)))
    if rng.random() < 0.2:
        lines += ["    noise: &loop", "      upper: [1.0, 1.0, 1.0]", "      again: *loop"]
    for _ in range(int(rng.integers(0, 6))):
        name = names[int(rng.integers(len(names)))]
        leaf = _YAML_LEAVES[int(rng.integers(len(_YAML_LEAVES)))]
        lines.append(f"    {name}: {leaf}")
    return "\n".join(lines) + "\n"


def joint_can_values(rng: np.random.Generator) -> dict[str, Any]:
    """Values of the declared types for joint_can's parameters (what rclpy lets
    through the descriptors): right, wrong and empty lengths, NaN, inf, extremes."""
    from exo_drivers.joint_can_params import PARAMETERS

    values: dict[str, Any] = {}
    for name in rng.choice(list(PARAMETERS), size=int(rng.integers(1, 5)), replace=False):
        default = PARAMETERS[str(name)][0]
        sample = default[0] if isinstance(default, list) else default
        n = int(rng.choice([0, 1, 6, 7, 7, 7, 8]))

        def one() -> Any:
            if isinstance(sample, bool):
                return bool(rng.random() < 0.5)
            if isinstance(sample, int):
                return int(rng.choice([0, 1, -1, 2, 127, 128, 10**6, 2**63 - 1, -(2**63)]))
            if isinstance(sample, float):
                return float(rng.choice(_FLOATS)) if rng.random() < 0.5 \
                    else float(10.0 ** rng.uniform(-6, 6))
            return str(rng.choice(["", "can0=1,2", "can0=1,2,3,4,5,6,7", "x=", "=1", "a=b",
                                   "can0=1,1", "can0=0", "can0=128", "shoulder_abduction",
                                   "ws://127.0.0.1:1/?a=b=1,2"]))
        values[str(name)] = [one() for _ in range(n)] if isinstance(default, list) else one()
    return values


def check_joint_can_values(values: Mapping[str, Any]) -> None:
    """joint_can_node.validate_parameters gives None or a reason string."""
    from exo_drivers.joint_can_params import validate_parameters

    why = validate_parameters(dict(values))
    if why is not None and (not isinstance(why, str) or not why):
        raise Unexpected(f"validate_parameters returned {why!r}")


def check_ft_parameter(name: str, value: Any) -> None:
    """ft_sensor_node.validate_parameters gives a SetParametersResult (a reason when refused)."""
    from rclpy.parameter import Parameter

    from exo_drivers.ft_sensor_node import validate_parameters

    result = validate_parameters([Parameter(name, value=value)])
    if not result.successful and not result.reason:
        raise Unexpected(f"{name} = {literal(value)} refused without a reason")


FT_NAMES = ("sensor", "frame_id", "address", "port", "counts_per_force", "counts_per_torque",
            "publish_rate", "rdt_sample_count", "tare_samples", "diagnostics_period", "other")


# =========================================================================== admittance

VECTOR_PARAMETERS = ("velocity_limit", "stiffness", "damping", "torque_limit",
                     "hold_torque_limit")


def check_vector_check(name: str, value: Any, positive: bool) -> None:
    """_vector_check gives None (7 finite values of the sign) or a reason naming the parameter."""
    from exo_admittance.nodes import N, _vector_check

    why = _vector_check(name, value, positive)
    if why is None:
        ok = len(value) == N and all(isinstance(v, float) and math.isfinite(v)
                                     and (v > 0 if positive else v >= 0) for v in value)
        if not ok:
            raise Unexpected(f"_vector_check accepted {literal(value)}")
    elif not isinstance(why, str) or name not in why:
        raise Unexpected(f"_vector_check reason does not name {name}: {why!r}")


class AdmittanceRig:
    """Real ``admittance`` and ``pd_bridge`` nodes in a context of their own
    (not spun: ``set_parameters`` runs the callbacks directly); a context manager."""

    def __init__(self) -> None:
        import rclpy

        from exo_admittance.nodes import AdmittanceNode, PdBridgeNode

        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.nodes = [AdmittanceNode(context=self.context), PdBridgeNode(context=self.context)]

    def __enter__(self) -> AdmittanceRig:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        import rclpy

        for node in self.nodes:
            node.destroy_node()
        rclpy.try_shutdown(context=self.context)

    @staticmethod
    def names(node: Any) -> list[str]:
        """Every declared parameter of ``node``."""
        return sorted(node.list_parameters([], 0).names)

    def set(self, node: Any, name: str, value: Any) -> bool:
        """Set one parameter; a refusal must give a reason and keep the old value.

        :returns: whether it was accepted.
        """
        from rclpy.parameter import Parameter

        before = node.get_parameter(name).value
        (result,) = node.set_parameters([Parameter(name, value=value)])
        if result.successful:
            return True
        if not result.reason:
            raise Unexpected(f"{node.get_name()}: {name} = {literal(value)} refused without "
                             "a reason")
        after = node.get_parameter(name).value
        if repr(after) != repr(before):
            raise Unexpected(f"{node.get_name()}: refused {name} changed it to {after!r}")
        return False


# =========================================================================== the run

@dataclass
class Finding:
    """One distinct unexpected outcome: where, what, how to reproduce it."""

    target: str
    check: str
    error: str
    reproducer: str
    trace: str
    count: int = 1


@dataclass
class Report:
    """Inputs and findings per target."""

    inputs: dict[str, int] = field(default_factory=dict)
    notes: dict[str, str] = field(default_factory=dict)
    findings: dict[tuple[str, str, str, str], Finding] = field(default_factory=dict)

    def record(self, target: str, check: str, exc: BaseException, reproducer: str) -> None:
        frames = traceback.extract_tb(exc.__traceback__)
        ours = [f for f in frames if "/src/" in f.filename] or frames
        where = f"{Path(ours[-1].filename).name}:{ours[-1].lineno}" if ours else "?"
        key = (target, check, type(exc).__name__, where if not isinstance(exc, Unexpected)
               else str(exc)[:60])
        if key in self.findings:
            self.findings[key].count += 1
            return
        trace = "".join(traceback.format_exception(exc)[-6:])
        self.findings[key] = Finding(target, check, f"{type(exc).__name__}: {exc}"[:3000],
                                     reproducer, trace)


def _attempt(report: Report, target: str, check: str, reproducer: Callable[[], str],
             call: Callable[[], Any]) -> Any:
    try:
        return call()
    except Exception as exc:  # noqa: BLE001 - every unexpected outcome is a finding
        report.record(target, check, exc, reproducer())
        return None


def _for(seconds: float) -> Iterator[int]:
    deadline = time.monotonic() + seconds
    k = 0
    while time.monotonic() < deadline:
        yield k
        k += 1


def fuzz_rdt(rng: np.random.Generator, seconds: float, report: Report) -> None:
    inputs = 0
    rig = RdtRig()
    try:
        for k in _for(seconds):
            from_box, payload = random_datagram(rng, rig.last)
            _attempt(report, "rdt", "decode_datagram",
                     lambda: f"decode_datagram(bytes.fromhex({payload.hex()!r}))",
                     lambda: check_decode_datagram(payload))
            request = payload[:int(rng.integers(0, 17))]
            if rng.random() < 0.5:
                request = struct.pack("!H", REQUEST_HEADER) + rng.bytes(int(rng.choice([6, 6, 5,
                                                                                          7])))
            _attempt(report, "rdt", "decode_request",
                     lambda: f"decode_request(bytes.fromhex({request.hex()!r}))",
                     lambda: check_decode_request(request))
            ok = _attempt(report, "rdt", "NetFTClient.poll",
                          lambda: f"RdtRig().feed({from_box}, bytes.fromhex({payload.hex()!r})) "
                                  f"after {rig.inputs} datagrams (seed-dependent state)",
                          lambda: (rig.feed(from_box, payload), True)[1])
            if k % 20 == 19 and ok:
                _attempt(report, "rdt", "good record after garbage",
                         lambda: "RdtRig.check_good() after the datagrams above",
                         lambda: rig.check_good(rng))
            if not ok:  # its state is off the model now: start afresh
                rig.close()
                rig = RdtRig()
            inputs += 3
    finally:
        rig.close()
    report.inputs["rdt"] = inputs


def fuzz_can(rng: np.random.Generator, seconds: float, report: Report) -> None:
    inputs = 0
    deadline = time.monotonic() + seconds
    layouts = (PdoLayout(cia402.TPDO1), PdoLayout(cia402.TPDO2), PdoLayout(cia402.RPDO1))
    states = list(State)
    with CanRig() as rig:
        while time.monotonic() < deadline:
            for _ in range(200):  # the pure codecs
                word = int(rng.integers(0, 0x10000)) if rng.random() < 0.9 \
                    else int(rng.choice([-1, -0x10000, 0x10000, 2**64, -(2**70)]))
                _attempt(report, "can", "state_from_statusword",
                         lambda: f"cia402.state_from_statusword({word:#x})",
                         lambda: check_statusword(word))
                layout = layouts[int(rng.integers(3))]
                payload = rng.bytes(int(rng.integers(0, 13)))
                _attempt(report, "can", "PdoLayout.decode",
                         lambda: f"PdoLayout({layout.entries}).decode({payload!r})",
                         lambda: check_pdo_decode(layout, payload))
                state = states[int(rng.integers(len(states)))]
                cw, prev = int(rng.integers(0, 0x10000)), int(rng.integers(0, 0x10000))
                enable = bool(rng.random() < 0.5)
                _attempt(report, "can", "state machine",
                         lambda: f"check_state_machine(State.{state.name}, {cw:#x}, {prev:#x}, "
                                 f"{enable})",
                         lambda: check_state_machine(state, cw, prev, enable))
                inputs += 3
            frames = [random_frame(rng) for _ in range(int(rng.integers(1, 41)))]
            shown = lambda: "CanRig().inject([" + ", ".join(  # noqa: E731
                f"({b}, {m!r})" for b, m in frames) + "])"
            ok = _attempt(report, "can", "CiA402Master receive", shown,
                          lambda: (rig.inject(frames), True)[1])
            if ok:
                _attempt(report, "can", "recovery after frames", shown, rig.recover)
            inputs += len(frames)
        report.inputs["can"] = inputs
        report.notes["can"] = (f"{rig.frames} frames injected; master counted "
                               f"{rig.counters()}, {len(rig.faults)} torque-offs")


def fuzz_params(rng: np.random.Generator, seconds: float, report: Report) -> None:
    from exo_fusion.params import PARAMETERS, SPECS

    inputs = accepted = 0
    with tempfile.TemporaryDirectory() as tmp:
        directory = Path(tmp)
        for _ in _for(seconds):
            spec = PARAMETERS[int(rng.integers(len(PARAMETERS)))]
            value = arbitrary_value(rng) if rng.random() < 0.6 else near_valid(rng, spec)
            _attempt(report, "params", "check_value",
                     lambda: f"check_value(SPECS[{spec.name!r}], {literal(value)})",
                     lambda: check_value_outcome(spec, value))
            names = rng.choice(list(SPECS), size=int(rng.integers(1, 5)), replace=False)
            changes = {str(n): near_valid(rng, SPECS[str(n)]) if rng.random() < 0.8
                       else arbitrary_value(rng) for n in names}
            if rng.random() < 0.3:  # same magnitudes everywhere: reaches the numerical limits
                scale = float(10.0 ** rng.uniform(-30, 6))
                changes.update({f"noise.{s}": [scale] * n for s, n in
                                (("upper", 3), ("lower", 5), ("wrist", 7))})
                changes["process_noise"] = [float(10.0 ** rng.uniform(-16, 9))] * 7
                changes["sample_period"] = float(rng.choice([1e-5, 1e-3, 0.1]))
            if rng.random() < 0.1:
                changes[literal(arbitrary_value(rng, 3))[:10]] = arbitrary_value(rng)
            result = _attempt(report, "params", "check_update",
                              lambda: f"check_update(defaults(), {literal(changes)})",
                              lambda: check_update_outcome(changes))
            accepted += bool(result)
            _attempt(report, "params", "validate",
                     lambda: f"validate({literal(changes)})",
                     lambda: check_validate_outcome(changes))
            text = random_parameter_file(rng)
            _attempt(report, "params", "read_parameter_file",
                     lambda: f"read_parameter_file(<a file holding {text[:4000]!r}>)",
                     lambda: check_parameter_file(text, directory))
            jc = joint_can_values(rng)
            _attempt(report, "params", "joint_can validate_parameters",
                     lambda: f"joint_can_node.validate_parameters({literal(jc)})",
                     lambda: check_joint_can_values(jc))
            ft_name, ft_value = str(rng.choice(FT_NAMES)), ros_value(rng)
            _attempt(report, "params", "ft_sensor validate_parameters",
                     lambda: f"ft_sensor_node.validate_parameters([Parameter({ft_name!r}, "
                             f"value={literal(ft_value)})])",
                     lambda: check_ft_parameter(ft_name, ft_value))
            inputs += 6
    report.inputs["params"] = inputs
    report.notes["params"] = f"check_update accepted {accepted} changes"


def fuzz_admittance(rng: np.random.Generator, seconds: float, report: Report) -> None:
    inputs = accepted = 0
    with AdmittanceRig() as rig:
        names = [rig.names(node) for node in rig.nodes]
        for _ in _for(seconds):
            name = str(rng.choice(VECTOR_PARAMETERS))
            value = arbitrary_value(rng) if rng.random() < 0.5 else ros_value(rng)
            positive = name != "stiffness" and name != "damping"
            _attempt(report, "admittance", "_vector_check",
                     lambda: f"_vector_check({name!r}, {literal(value)}, {positive})",
                     lambda: check_vector_check(name, value, positive))
            k = int(rng.integers(len(rig.nodes)))
            node = rig.nodes[k]
            pname = str(rng.choice(names[k]))
            pvalue = ros_value(rng)
            result = _attempt(report, "admittance", f"{node.get_name()} set_parameters",
                              lambda: f"{type(node).__name__}().set_parameters([Parameter("
                                      f"{pname!r}, value={literal(pvalue)})])",
                              lambda: rig.set(node, pname, pvalue))
            accepted += bool(result)
            inputs += 2
    report.inputs["admittance"] = inputs
    report.notes["admittance"] = f"{accepted} parameter sets accepted"


TARGETS: dict[str, Callable[[np.random.Generator, float, Report], None]] = {
    "rdt": fuzz_rdt, "can": fuzz_can, "params": fuzz_params, "admittance": fuzz_admittance}


def main(argv: Sequence[str] | None = None) -> int:
    """Run the targets for their share of ``--seconds``; print; 1 on any finding."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=60.0,
                        help="total fuzzing time, shared equally by the targets (default 60)")
    parser.add_argument("--targets", default=",".join(TARGETS),
                        help=f"comma-separated subset of {', '.join(TARGETS)} (default all)")
    parser.add_argument("--seed", type=int, default=None, help="RNG seed (default: random)")
    args = parser.parse_args(argv)
    targets = [t.strip() for t in args.targets.split(",") if t.strip()]
    unknown = [t for t in targets if t not in TARGETS]
    if unknown or not targets or not args.seconds > 0:
        parser.error(f"unknown targets {unknown}" if unknown else "need targets and seconds > 0")
    seed = args.seed if args.seed is not None else int.from_bytes(os.urandom(4), "little")
    print(f"fuzz: seed {seed}, {args.seconds:g} s over {', '.join(targets)}", flush=True)
    logging.basicConfig(level=logging.CRITICAL)  # the master's torque-off lines are expected
    report = Report()
    share = args.seconds / len(targets)
    for target in targets:
        rng = np.random.default_rng([seed, list(TARGETS).index(target)])
        start = time.monotonic()
        TARGETS[target](rng, share, report)
        elapsed = time.monotonic() - start
        found = sum(f.count for f in report.findings.values() if f.target == target)
        note = f"; {report.notes[target]}" if target in report.notes else ""
        print(f"{target}: {report.inputs.get(target, 0)} inputs in {elapsed:.1f} s, "
              f"{found} unexpected{note}", flush=True)
    for f in report.findings.values():
        print(f"\nUNEXPECTED [{f.target}] {f.check} (x{f.count}): {f.error}\n"
              f"  reproducer: {f.reproducer[:2000]}\n{f.trace}", flush=True)
    if report.findings:
        print(f"fuzz: {len(report.findings)} distinct unexpected outcomes (seed {seed})")
        return 1
    print("fuzz: no unexpected outcome")
    return 0


if __name__ == "__main__":
    sys.exit(main())
