"""RDT client of one ATI Net F/T box (ROS-free).

The known pitfalls of existing drivers are a blocking read inside the
control loop and RDT data buffered for over a second when the reader is
slower than the stream. :class:`NetFTClient` therefore owns a non-blocking
UDP socket with a small receive buffer, and :meth:`NetFTClient.poll` drains
every pending datagram without blocking and keeps only the newest record;
the superseded ones are counted as dropped.

A limit of a small buffer: when it is full the kernel drops the *arriving*
datagrams, so after a reader stall longer than the buffer holds (~20 ms at
1 kHz) the first poll returns the newest of the oldest records, and the
next one fresh data, with the gap counted as lost. Kernel receive
timestamps (SO_TIMESTAMPNS, not exposed by Python 3.11's socket module)
would let a poll drop that one sample too.

:class:`TareBuffer` is the ring buffer behind a run-time tare.
"""

from __future__ import annotations

import ipaddress
import socket
import time
from dataclasses import dataclass

import numpy as np

from .errors import DecodeError, DriverInitializationError, DriverOperationError
from .rdt import (
    MAX_DATAGRAM_SIZE,
    MAX_RECORDS_PER_DATAGRAM,
    RDT_PORT,
    Calibration,
    Command,
    RdtRecord,
    RdtStatus,
    SequenceTracker,
    decode_datagram,
    encode_request,
)

DEFAULT_RECEIVE_BUFFER = 8192
"""SO_RCVBUF asked for [bytes]. Linux doubles it; on loopback that holds about
20 single-record datagrams (~20 ms at 1 kHz): more would only be stale data."""


@dataclass(frozen=True, slots=True)
class FtSample:
    """The newest record of a poll, in SI units.

    :param wrench: Fx, Fy, Fz [N], Tx, Ty, Tz [N·m], shape (6,).
    :param counts: the raw counts of the record.
    :param status: the decoded status word.
    :param valid: False when any error bit is set (the wrench is not a measurement).
    :param rdt_sequence: packet counter of the stream.
    :param ft_sequence: the box's sample counter.
    :param stamp: receive time, ``time.monotonic()`` [s] when the poll drained it.
    """

    wrench: np.ndarray
    counts: tuple[int, ...]
    status: RdtStatus
    valid: bool
    rdt_sequence: int
    ft_sequence: int
    stamp: float


@dataclass(frozen=True, slots=True)
class FtStatistics:
    """Counters of a client since it was opened.

    :param received: records in well-formed datagrams from the box.
    :param lost: rdt_sequence numbers skipped and not filled in late.
    :param reordered: records whose rdt_sequence was not newer than the last
        accepted one (late or duplicate); dropped.
    :param dropped: newer records superseded by a still newer one in the same
        poll (the reader is slower than the stream).
    :param malformed: datagrams from the box that do not decode.
    :param foreign: datagrams from any other address or port; dropped.
    :param resyncs: times the sequence numbering was taken to have restarted.
    """

    received: int = 0
    lost: int = 0
    reordered: int = 0
    dropped: int = 0
    malformed: int = 0
    foreign: int = 0
    resyncs: int = 0


def _resolve_ipv4(host: str) -> str:
    try:
        return socket.getaddrinfo(host, None, socket.AF_INET, socket.SOCK_DGRAM)[0][4][0]
    except (socket.gaierror, UnicodeError, IndexError) as exc:
        raise DriverInitializationError(f"cannot resolve Net F/T address {host!r}: {exc}") from exc


class NetFTClient:
    """RDT client of one Net F/T box; a context manager owning its socket.

    ``poll()`` never blocks and never raises on what arrives from the wire:
    malformed datagrams, foreign datagrams (not from ``address:port``) and
    stale records are counted (:attr:`statistics`) and dropped. Records in
    one datagram that share an rdt_sequence (the box numbers packets) count
    as one sequence number; consecutive numbers per record work too.

    :param address: the box's IPv4 address or host name.
    :param port: its RDT port [1, 65535].
    :param calibration: counts → SI conversion.
    :param bind_address: local address to bind; by default 127.0.0.1 for a
        loopback box, else 0.0.0.0. The local port is always ephemeral.
    :param receive_buffer: SO_RCVBUF asked for [bytes].
    :raises DriverInitializationError: when the address does not resolve or
        the socket cannot be opened, configured or bound.
    :raises ValueError: for a port outside [1, 65535].
    """

    def __init__(self, address: str, port: int = RDT_PORT,
                 calibration: Calibration | None = None, *,
                 bind_address: str | None = None,
                 receive_buffer: int = DEFAULT_RECEIVE_BUFFER) -> None:
        if isinstance(port, bool) or not isinstance(port, int) or not 1 <= port <= 65535:
            raise ValueError(f"port must be an integer in [1, 65535], not {port!r}")
        ip = _resolve_ipv4(address)
        self._box = (ip, port)
        self.calibration: Calibration = calibration if calibration is not None else Calibration()
        """Counts → SI; may be replaced at run time (applies from the next poll)."""
        if bind_address is None:
            bind_address = "127.0.0.1" if ipaddress.ip_address(ip).is_loopback else "0.0.0.0"
        try:
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        except OSError as exc:
            raise DriverInitializationError(f"cannot open a UDP socket: {exc}") from exc
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, receive_buffer)
            sock.bind((bind_address, 0))
            sock.setblocking(False)
        except OSError as exc:
            sock.close()
            raise DriverInitializationError(
                f"cannot bind a UDP socket to {bind_address}: {exc}") from exc
        self._sock = sock
        self._local: tuple[str, int] = sock.getsockname()
        self._tracker = SequenceTracker()
        # One byte more than the largest valid datagram: one that fills the
        # buffer (the kernel truncates the rest) is too long to be RDT.
        self._buffer = bytearray(MAX_DATAGRAM_SIZE + 1)
        self._view = memoryview(self._buffer)
        self._received = self._reordered = self._dropped = 0
        self._malformed = self._foreign = 0
        self.last_decode_error: str | None = None
        self.last_foreign: tuple[str, int] | None = None

    # ------------------------------------------------------------ life cycle

    def __enter__(self) -> NetFTClient:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def close(self) -> None:
        """Close the socket (idempotent). Streaming is not stopped: call
        :meth:`stop_streaming` first to tell the box."""
        self._view.release()
        self._sock.close()

    @property
    def closed(self) -> bool:
        return self._sock.fileno() < 0

    @property
    def box_address(self) -> tuple[str, int]:
        """(IPv4 address, port) of the box."""
        return self._box

    @property
    def local_address(self) -> tuple[str, int]:
        """(address, port) the client receives on."""
        return self._local

    # ------------------------------------------------------------ commands

    def _send(self, command: Command, sample_count: int = 0) -> None:
        try:
            self._sock.sendto(encode_request(command, sample_count), self._box)
        except OSError as exc:
            raise DriverOperationError(
                f"cannot send {command.name} to {self._box[0]}:{self._box[1]}: {exc}") from exc

    def start_streaming(self, sample_count: int = 0, buffered: bool = False) -> None:
        """Ask for real-time (or buffered) streaming; pending data of an earlier
        stream is discarded, as the new stream numbers its packets afresh.

        :param sample_count: records to stream, 0 = without end.
        :raises DriverOperationError: when the request cannot be sent.
        :raises ValueError: for a sample count outside u32.
        """
        self._discard_pending()
        self._tracker.restart()
        self._send(Command.START_BUFFERED if buffered else Command.START_REALTIME, sample_count)

    def stop_streaming(self) -> None:
        """:raises DriverOperationError: when the request cannot be sent."""
        self._send(Command.STOP)

    def set_software_bias(self) -> None:
        """Make the box subtract its current reading from the following ones.

        :raises DriverOperationError: when the request cannot be sent.
        """
        self._send(Command.SET_SOFTWARE_BIAS)

    def reset_threshold_latch(self) -> None:
        """:raises DriverOperationError: when the request cannot be sent."""
        self._send(Command.RESET_THRESHOLD_LATCH)

    def _discard_pending(self) -> None:
        try:
            while True:
                self._sock.recv_into(self._buffer)
        except (BlockingIOError, InterruptedError):
            pass
        except OSError as exc:
            raise DriverOperationError(f"cannot read the RDT socket: {exc}") from exc

    # ------------------------------------------------------------ data

    def poll(self) -> FtSample | None:
        """Drain every pending datagram; the newest record not seen before, or None.

        :raises DriverOperationError: only for a failure of the socket itself
            (e.g. it was closed), never for what arrived on it.
        """
        sock, view, box, tracker = self._sock, self._view, self._box, self._tracker
        newest: RdtRecord | None = None
        while True:
            try:
                size, sender = sock.recvfrom_into(self._buffer)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:
                raise DriverOperationError(f"cannot read the RDT socket: {exc}") from exc
            if sender != box:
                self._foreign += 1
                self.last_foreign = sender
                continue
            try:
                if size == len(view):  # truncated to the buffer: too long to be RDT
                    raise DecodeError(f"RDT datagram longer than {MAX_DATAGRAM_SIZE} bytes "
                                      f"({MAX_RECORDS_PER_DATAGRAM} records)")
                records = decode_datagram(view[:size])
            except DecodeError as exc:
                self._malformed += 1
                self.last_decode_error = str(exc)
                continue
            self._received += len(records)
            previous_sequence = -1
            accepted = False
            for record in records:
                if record.rdt_sequence != previous_sequence:
                    previous_sequence = record.rdt_sequence
                    accepted = tracker.feed(previous_sequence)
                if not accepted:
                    self._reordered += 1
                    continue
                if newest is not None:
                    self._dropped += 1
                newest = record
        if newest is None:
            return None
        status = RdtStatus(newest.status)
        return FtSample(self.calibration.to_si(newest.counts), newest.counts, status,
                        not status.is_error, newest.rdt_sequence, newest.ft_sequence,
                        time.monotonic())

    @property
    def malformed(self) -> int:
        """Malformed datagrams so far (cheap, for a per-cycle check)."""
        return self._malformed

    @property
    def foreign(self) -> int:
        """Foreign datagrams so far (cheap, for a per-cycle check)."""
        return self._foreign

    @property
    def statistics(self) -> FtStatistics:
        """A snapshot of the counters."""
        t = self._tracker
        return FtStatistics(self._received, t.lost, self._reordered, self._dropped,
                            self._malformed, self._foreign, t.resyncs)


class TareBuffer:
    """Ring buffer of the last ``capacity`` wrenches [N, N·m] and their mean.

    :raises ValueError: for a capacity < 1.
    """

    def __init__(self, capacity: int) -> None:
        if isinstance(capacity, bool) or not isinstance(capacity, int) or capacity < 1:
            raise ValueError(f"tare capacity must be a positive integer, not {capacity!r}")
        self._ring = np.zeros((capacity, 6))
        self._next = 0
        self._count = 0

    @property
    def capacity(self) -> int:
        return self._ring.shape[0]

    def __len__(self) -> int:
        return self._count

    def push(self, wrench: np.ndarray) -> None:
        """Store a copy of ``wrench`` (six values), overwriting the oldest."""
        ring = self._ring
        ring[self._next] = wrench
        self._next += 1
        if self._next == len(ring):
            self._next = 0
        if self._count < len(ring):
            self._count += 1

    def clear(self) -> None:
        self._next = self._count = 0

    def mean(self) -> np.ndarray:
        """Mean of the stored wrenches [N, N·m].

        :raises ValueError: when the buffer is not full.
        """
        if self._count < self._ring.shape[0]:
            raise ValueError(f"only {self._count} of {self._ring.shape[0]} samples available")
        return self._ring.mean(axis=0)
