"""ATI Net F/T Raw Data Transfer (RDT) over UDP: the pure codec.

Facts from ATI manual 9620-05-NET FT, "Raw Data Transfer" (layouts agree in
ATI's NetFTRDTCommand.java, ViSP, the NetFT Python package and
ros2_net_ft_driver); see ``docs/reference/netft-rdt.md``. Every field is big-endian.

* Request (client → box, UDP port :data:`RDT_PORT`), 8 bytes ``!HHI``:
  header :data:`REQUEST_HEADER`, command (:class:`Command`), sample_count
  (0 = stream without end).
* Record (box → client), 36 bytes ``!IIIiiiiii``: rdt_sequence (counts UDP
  packets: for loss and re-ordering), ft_sequence (internal sample counter),
  status word, Fx Fy Fz Tx Ty Tz [counts]. A buffered datagram carries 1-40
  records back to back.
* Units: force [N] = counts / counts_per_force, torque [N·m] = counts /
  counts_per_torque (:class:`Calibration`; the box publishes both in
  ``netftapi2.xml`` as ``cfgcpf`` / ``cfgcpt``; check that its torque unit
  is N·m, not N·mm).

No ROS and no sockets here: :mod:`.netft` is the client, :mod:`.netft_emulator`
the box.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

from .errors import DecodeError

RDT_PORT = 49152
"""UDP port of the RDT server on the box."""

REQUEST_HEADER = 0x1234
"""First field of every request."""


class Command(IntEnum):
    """RDT request commands. A new command overrides the previous one."""

    STOP = 0x0000
    START_REALTIME = 0x0002
    START_BUFFERED = 0x0003
    START_MULTI_UNIT = 0x0004
    RESET_THRESHOLD_LATCH = 0x0041
    SET_SOFTWARE_BIAS = 0x0042


START_COMMANDS: frozenset[Command] = frozenset(
    {Command.START_REALTIME, Command.START_BUFFERED, Command.START_MULTI_UNIT})

REQUEST_STRUCT = struct.Struct("!HHI")
REQUEST_SIZE = REQUEST_STRUCT.size  # 8
RECORD_STRUCT = struct.Struct("!IIIiiiiii")
RECORD_SIZE = RECORD_STRUCT.size  # 36
MAX_RECORDS_PER_DATAGRAM = 40
MAX_DATAGRAM_SIZE = MAX_RECORDS_PER_DATAGRAM * RECORD_SIZE  # 1440

U32_MODULUS = 1 << 32
_U32_MAX = U32_MODULUS - 1
_I32_MIN, _I32_MAX = -(1 << 31), (1 << 31) - 1
_COMMANDS: dict[int, Command] = {int(c): c for c in Command}
_WINDOW_MASK = (1 << 64) - 1  # SequenceTracker.WINDOW bits


# --------------------------------------------------------------------------- requests

@dataclass(frozen=True, slots=True)
class RdtRequest:
    """A decoded request: the command and its sample count (0 = endless)."""

    command: Command
    sample_count: int = 0


def encode_request(command: int, sample_count: int = 0) -> bytes:
    """The 8-byte request for ``command``.

    :param command: a :class:`Command` (or its integer value).
    :param sample_count: number of records to stream, 0 = without end (u32).
    :raises ValueError: for an unknown command or a sample count outside u32.
    """
    if isinstance(command, bool) or int(command) not in _COMMANDS:
        raise ValueError(f"unknown RDT command {command!r}")
    if isinstance(sample_count, bool) or not isinstance(sample_count, int) \
            or not 0 <= sample_count <= _U32_MAX:
        raise ValueError(f"sample_count must be an integer in [0, 2**32 - 1], not {sample_count!r}")
    return REQUEST_STRUCT.pack(REQUEST_HEADER, int(command), sample_count)


def decode_request(data: bytes | bytearray | memoryview) -> RdtRequest:
    """Decode a request datagram (the box's side).

    :raises DecodeError: for a datagram that is not exactly 8 bytes, a wrong
        header or an unknown command.
    """
    if len(data) != REQUEST_SIZE:
        raise DecodeError(f"RDT request must be {REQUEST_SIZE} bytes, got {len(data)}")
    header, command, sample_count = REQUEST_STRUCT.unpack(data)
    if header != REQUEST_HEADER:
        raise DecodeError(f"RDT request header is 0x{header:04x}, expected 0x{REQUEST_HEADER:04x}")
    try:
        return RdtRequest(_COMMANDS[command], sample_count)
    except KeyError:
        raise DecodeError(f"unknown RDT command 0x{command:04x}") from None


# --------------------------------------------------------------------------- records

@dataclass(frozen=True, slots=True)
class RdtRecord:
    """One 36-byte RDT record.

    :param rdt_sequence: packet counter of the stream (u32, wraps).
    :param ft_sequence: the box's internal sample counter (u32, wraps).
    :param status: status word (u32), see :class:`RdtStatus`.
    :param counts: Fx, Fy, Fz, Tx, Ty, Tz [counts] (i32).
    """

    rdt_sequence: int
    ft_sequence: int
    status: int
    counts: tuple[int, int, int, int, int, int]


def decode_datagram(data: bytes | bytearray | memoryview) -> list[RdtRecord]:
    """The records of one datagram from the box (1-40, back to back).

    :raises DecodeError: for an empty datagram, one shorter than a record,
        one whose length is not a multiple of 36, or one with more than 40
        records; the message says which.
    """
    size = len(data)
    if size == 0:
        raise DecodeError("empty RDT datagram")
    if size < RECORD_SIZE:
        raise DecodeError(f"short RDT datagram: {size} bytes, a record is {RECORD_SIZE}")
    if size % RECORD_SIZE:
        raise DecodeError(f"RDT datagram of {size} bytes is not a whole number of "
                          f"{RECORD_SIZE}-byte records")
    if size > MAX_DATAGRAM_SIZE:
        raise DecodeError(f"RDT datagram holds {size // RECORD_SIZE} records, "
                          f"at most {MAX_RECORDS_PER_DATAGRAM} are allowed")
    return [RdtRecord(r[0], r[1], r[2], r[3:]) for r in RECORD_STRUCT.iter_unpack(data)]


def encode_record(rdt_sequence: int, ft_sequence: int, status: int,
                  counts: Sequence[int]) -> bytes:
    """One 36-byte record (the box's side).

    :param counts: Fx, Fy, Fz, Tx, Ty, Tz [counts], six i32.
    :raises ValueError: for a field out of its range (u32 / i32) or not six counts.
    """
    if len(counts) != 6:
        raise ValueError(f"a record has 6 counts, not {len(counts)}")
    try:
        return RECORD_STRUCT.pack(rdt_sequence, ft_sequence, status, *counts)
    except struct.error as exc:
        raise ValueError(f"RDT record field out of range: {exc}") from exc


def encode_records(records: Sequence[RdtRecord]) -> bytes:
    """A buffered datagram: 1-40 records back to back.

    :raises ValueError: for no or too many records, or a field out of range.
    """
    if not 1 <= len(records) <= MAX_RECORDS_PER_DATAGRAM:
        raise ValueError(f"a datagram holds 1-{MAX_RECORDS_PER_DATAGRAM} records, not {len(records)}")
    return b"".join(encode_record(r.rdt_sequence, r.ft_sequence, r.status, r.counts)
                    for r in records)


def clip_counts(value: float) -> int:
    """Round a count and clip it to i32 (what a record can carry)."""
    return min(max(round(value), _I32_MIN), _I32_MAX)


# --------------------------------------------------------------------------- status word

STATUS_ERROR_SUMMARY = 1 << 31
"""Error summary: some error condition is present."""
STATUS_SATURATION = 1 << 17
"""Transducer saturation or A/D error."""
STATUS_MONITOR_LATCHED = 1 << 16
"""A threshold-monitor condition was met and latched (cleared by RESET_THRESHOLD_LATCH)."""
STATUS_FAULT_MASK = sum(1 << b for b in range(18, 31))
"""Bits 18-30: board, memory, network and configuration faults. *Unverified*:
the grouping comes from an open implementation, not from the ATI PDF, so
these bits are reported by number, not by name."""
STATUS_ERROR_MASK = STATUS_ERROR_SUMMARY | STATUS_FAULT_MASK | STATUS_SATURATION
"""Any of these bits makes a record invalid. Bit 16 (monitor latched) is a
user-configured threshold event, not a device error; bits 0-15 are not
interpreted."""


@dataclass(frozen=True, slots=True)
class RdtStatus:
    """The status word of a record, decoded (0 is healthy)."""

    word: int

    @property
    def healthy(self) -> bool:
        return self.word == 0

    @property
    def is_error(self) -> bool:
        """Any error bit (31, 17 or 18-30): the record is not a valid measurement."""
        return bool(self.word & STATUS_ERROR_MASK)

    @property
    def error_summary(self) -> bool:
        return bool(self.word & STATUS_ERROR_SUMMARY)

    @property
    def saturated(self) -> bool:
        """Transducer saturation or A/D error (bit 17)."""
        return bool(self.word & STATUS_SATURATION)

    @property
    def monitor_latched(self) -> bool:
        """Threshold-monitor condition latched (bit 16)."""
        return bool(self.word & STATUS_MONITOR_LATCHED)

    @property
    def fault_bits(self) -> tuple[int, ...]:
        """Numbers of the set bits among 18-30 (*unverified* fault map)."""
        return tuple(b for b in range(18, 31) if self.word >> b & 1)

    def describe(self) -> str:
        """Short text for diagnostics, e.g. ``error summary, saturation``."""
        if self.word == 0:
            return "healthy"
        parts = []
        if self.error_summary:
            parts.append("error summary")
        if self.saturated:
            parts.append("saturation/A-D error")
        if self.monitor_latched:
            parts.append("monitor latched")
        if self.fault_bits:
            parts.append("fault bits " + ",".join(map(str, self.fault_bits)))
        if self.word & 0xFFFF:
            parts.append(f"low bits 0x{self.word & 0xFFFF:04x}")
        return ", ".join(parts)


# --------------------------------------------------------------------------- units

@dataclass(frozen=True)
class Calibration:
    """Counts → SI conversion of one box.

    :param counts_per_force: counts per N (``cfgcpf``), > 0.
    :param counts_per_torque: counts per N·m (``cfgcpt``, when the box's torque
        unit is N·m), > 0.
    :raises ValueError: for a value that is not a positive finite number.
    """

    counts_per_force: float = 1_000_000.0
    counts_per_torque: float = 1_000_000.0
    _divisor: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for name in ("counts_per_force", "counts_per_torque"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) \
                    or not math.isfinite(value) or value <= 0:
                raise ValueError(f"{name} must be a positive finite number, not {value!r}")
        divisor = np.array([self.counts_per_force] * 3 + [self.counts_per_torque] * 3)
        divisor.setflags(write=False)
        object.__setattr__(self, "_divisor", divisor)

    def to_si(self, counts: Sequence[int], out: np.ndarray | None = None) -> np.ndarray:
        """Fx, Fy, Fz [N], Tx, Ty, Tz [N·m] of six counts (into ``out`` if given)."""
        return np.divide(counts, self._divisor, out=out)

    def to_counts(self, wrench: Sequence[float]) -> tuple[int, ...]:
        """The six i32 counts of a wrench [N, N·m] (rounded, clipped to i32)."""
        cpf, cpt = self.counts_per_force, self.counts_per_torque
        return tuple(clip_counts(w * (cpf if i < 3 else cpt)) for i, w in enumerate(wrench))


# --------------------------------------------------------------------------- sequence

class SequenceTracker:
    """Loss and re-ordering from the u32 ``rdt_sequence`` numbers of a stream.

    Sequence numbers compare by serial-number arithmetic (RFC 1982): ``s`` is
    newer than the last accepted ``l`` when ``(s - l) mod 2**32`` is in
    ``[1, 2**31)``, so the stream may wrap around 2**32.

    Counters:

    * ``received``: numbers fed;
    * ``lost``: numbers skipped by a forward jump and not filled in since
      (a late arrival inside the last :attr:`WINDOW` numbers fills its gap);
    * ``reordered``: numbers not newer than the last accepted one (late or
      duplicate); they are not accepted;
    * ``resyncs``: times the stream was taken to have restarted: after
      ``resync_after`` consecutive numbers older than the window (a box
      restart or a new stream), the tracker accepts the new numbering rather
      than dropping everything from then on.
    """

    WINDOW = 64

    def __init__(self, resync_after: int = 3) -> None:
        if resync_after < 1:
            raise ValueError(f"resync_after must be >= 1, not {resync_after}")
        self._resync_after = resync_after
        self.reset()

    def reset(self) -> None:
        """Forget the stream (counters too): the next number is accepted as the first."""
        self.last: int | None = None
        self.received = 0
        self.lost = 0
        self.reordered = 0
        self.resyncs = 0
        self._seen = 0  # bit i set: number last - i was received (or precedes the stream)
        self._stale_run = 0

    def restart(self) -> None:
        """A new stream begins (counters kept): the next number is accepted as the first."""
        self.last = None
        self._seen = 0
        self._stale_run = 0

    def feed(self, sequence: int) -> bool:
        """Count ``sequence``; True when it is newer than the last accepted one
        (it then becomes the last accepted one)."""
        self.received += 1
        last = self.last
        if last is None:
            self._accept_first(sequence)
            return True
        delta = (sequence - last) % U32_MODULUS
        if 0 < delta < U32_MODULUS // 2:
            self.lost += delta - 1
            self._seen = ((self._seen << delta) | 1) & _WINDOW_MASK if delta < self.WINDOW else 1
            self.last, self._stale_run = sequence, 0
            return True
        age = (last - sequence) % U32_MODULUS
        if age < self.WINDOW:
            self._stale_run = 0
            if not self._seen >> age & 1:
                self._seen |= 1 << age
                self.lost -= 1  # counted lost by the jump that skipped it; it came late
            self.reordered += 1
            return False
        self._stale_run += 1
        if self._stale_run >= self._resync_after:
            self.resyncs += 1
            self._accept_first(sequence)
            return True
        self.reordered += 1
        return False

    def _accept_first(self, sequence: int) -> None:
        # Numbers before the first one of a stream are not ours: mark them seen.
        self.last, self._seen, self._stale_run = sequence, _WINDOW_MASK, 0
