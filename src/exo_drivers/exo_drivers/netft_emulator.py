"""An emulated ATI Net F/T box: an RDT server on 127.0.0.1 (ROS-free).

It speaks the protocol of :mod:`.rdt` over a real UDP socket, so that the
client and the ROS node are tested, and the simulation is run, exactly as on
a bench. It streams to the last client that sent a start command (a new
start redirects the stream), as the box does.

What it adds for tests: :meth:`NetFTEmulator.set_status` (error bits on
demand), :meth:`~NetFTEmulator.send_raw` (malformed datagrams),
:meth:`~NetFTEmulator.skip_sequence` and :meth:`~NetFTEmulator.reorder_next`
(loss and re-ordering as the client sees them).

Behaviour where the manual leaves room (choices of this emulator):

* rdt_sequence counts packets, from 1 at each start; in buffered mode the
  records of one packet share it. ft_sequence counts samples at ``rate``
  since the emulator started, skipped slots included.
* START_MULTI_UNIT streams like START_REALTIME (one unit).
* SET_SOFTWARE_BIAS and RESET_THRESHOLD_LATCH do not interrupt a stream.
* Saturation: a component beyond the transducer range (Mini40 by default:
  Fx, Fy ±40 N, Fz ±120 N, Tx, Ty, Tz ±2 N·m) is clipped to it and the
  record gets bit 17 (saturation) and bit 31 (error summary). A NaN
  component is reported the same way, as 0.
* When the thread falls behind, missed slots are skipped (no burst): the
  next packet carries the current sample, its ft_sequence shows the gap,
  its rdt_sequence does not (no packet was lost on the wire).
"""

from __future__ import annotations

import math
import select
import socket
import threading
import time
from collections import Counter
from collections.abc import Callable, Sequence
from typing import Any

from .errors import DecodeError, DriverInitializationError, DriverOperationError, DriverTimeoutError
from .rdt import (
    MAX_RECORDS_PER_DATAGRAM,
    RECORD_SIZE,
    RECORD_STRUCT,
    START_COMMANDS,
    STATUS_ERROR_SUMMARY,
    STATUS_MONITOR_LATCHED,
    STATUS_SATURATION,
    U32_MODULUS,
    Command,
    RdtRequest,
    clip_counts,
    decode_request,
)

MINI40_RANGE: tuple[float, ...] = (40.0, 40.0, 120.0, 2.0, 2.0, 2.0)
"""Sensing range of an ATI Mini40 (SI-40-2): Fx, Fy, Fz [N], Tx, Ty, Tz [N·m]."""

WrenchSource = Callable[[float], Sequence[float]]
"""Wrench [N, N·m] (six values) at a time [s] since the emulator started."""

_IDLE_WAIT = 0.02  # [s] how long the idle thread waits for a command (bounds close())
_U32_MASK = U32_MODULUS - 1


def _checked_wrench(wrench: Sequence[float]) -> tuple[float, ...]:
    values = tuple(float(w) for w in wrench)
    if len(values) != 6 or not all(math.isfinite(v) for v in values):
        raise ValueError(f"a wrench is six finite values [N, N·m], not {wrench!r}")
    return values


class NetFTEmulator:
    """A Net F/T box on ``host:port`` (ephemeral port by default), run in a
    daemon thread from construction until :meth:`close`; a context manager.

    :param wrench_source: callback giving the wrench [N, N·m] at a time [s]
        since start; it runs in the emulator's thread once per record, so it
        must be quick. Without one, the constant ``wrench`` is streamed.
    :param wrench: constant wrench [N, N·m].
    :param rate: record rate [Hz], (0, 10000].
    :param records_per_packet: records per datagram in buffered mode, 1-40
        (the box's configuration; real-time mode always sends one).
    :param counts_per_force: counts per N, > 0.
    :param counts_per_torque: counts per N·m, > 0.
    :param sensor_range: saturation limits Fx..Tz [N, N·m] (Mini40 by default).
    :param lockstep: no schedule of its own: once a client has started the
        stream, each :meth:`emit` sends one datagram (a simulation's clock
        paces the box; ``rate`` only sets the RDT sample counter's step).
    :raises ValueError: for a parameter out of range.
    :raises DriverInitializationError: when the socket cannot be bound.
    """

    def __init__(self, wrench_source: WrenchSource | None = None, *,
                 wrench: Sequence[float] = (0.0,) * 6, rate: float = 1000.0,
                 records_per_packet: int = 10,
                 counts_per_force: float = 1_000_000.0, counts_per_torque: float = 1_000_000.0,
                 sensor_range: Sequence[float] = MINI40_RANGE,
                 host: str = "127.0.0.1", port: int = 0, lockstep: bool = False) -> None:
        if not (math.isfinite(rate) and 0 < rate <= 10_000):
            raise ValueError(f"rate must be in (0, 10000] Hz, not {rate!r}")
        if not 1 <= records_per_packet <= MAX_RECORDS_PER_DATAGRAM:
            raise ValueError(f"records_per_packet must be in [1, {MAX_RECORDS_PER_DATAGRAM}], "
                             f"not {records_per_packet!r}")
        for name, value in (("counts_per_force", counts_per_force),
                            ("counts_per_torque", counts_per_torque)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive finite number, not {value!r}")
        limits = _checked_wrench(sensor_range)
        if any(v <= 0 for v in limits):
            raise ValueError(f"sensor_range must be positive, not {sensor_range!r}")
        self._rate = float(rate)
        self._records_per_packet = records_per_packet
        self._scale = (float(counts_per_force),) * 3 + (float(counts_per_torque),) * 3
        self._limits = limits
        self._source = wrench_source
        self._wrench = _checked_wrench(wrench)
        # (status, wrench, bias) of the last record and its counts (_send_packet).
        self._last_key: tuple[Any, ...] | None = None
        self._last_counts: list[int] = []
        self._bias = (0.0,) * 6
        self._status = 0

        try:
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        except OSError as exc:
            raise DriverInitializationError(f"cannot open a UDP socket: {exc}") from exc
        try:
            sock.bind((host, port))
            sock.setblocking(False)
        except OSError as exc:
            sock.close()
            raise DriverInitializationError(f"cannot bind the emulator to {host}:{port}: {exc}") \
                from exc
        self._sock = sock
        self._address: tuple[str, int] = sock.getsockname()

        self._lock = threading.Lock()  # guards the test hooks' counters
        self._skip = 0
        self._reorder = False
        self._held: bytes | None = None
        self._packet = bytearray(MAX_RECORDS_PER_DATAGRAM * RECORD_SIZE)
        self._packet_view = memoryview(self._packet)

        self._client: tuple[str, int] | None = None
        self._lockstep = bool(lockstep)
        self._emit_lock = threading.Lock()  # emit() against the request thread
        self._streaming = False
        self._remaining: int | None = None  # records left; None = endless
        self._per_packet = 1
        self._packet_period = 1.0 / self._rate
        self._t0 = 0.0
        self._slot = 0
        self._ft_offset = 0
        self._rdt_sequence = 0

        self.packets_sent = 0
        self.records_sent = 0
        self.bad_requests = 0
        self.send_errors = 0
        self.command_counts: Counter[Command] = Counter()
        self.last_request: RdtRequest | None = None

        self._closing = False
        self._failure: BaseException | None = None
        self._t_start = time.monotonic()
        self._thread = threading.Thread(target=self._run, name="netft-emulator", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------ life cycle

    def __enter__(self) -> NetFTEmulator:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def close(self) -> None:
        """Stop the thread, join it and close the socket (idempotent).

        :raises DriverTimeoutError: when the thread does not end within 2 s.
        :raises DriverOperationError: when the thread had died of an exception
            (e.g. from the wrench callback), chained to it.
        """
        if self._sock.fileno() < 0:
            return
        self._closing = True
        self._thread.join(timeout=2.0)
        if self._thread.is_alive():
            raise DriverTimeoutError("the Net F/T emulator thread did not stop within 2 s")
        self._sock.close()
        if self._failure is not None:
            raise DriverOperationError(f"the Net F/T emulator failed: {self._failure!r}") \
                from self._failure

    # ------------------------------------------------------------ state and hooks

    @property
    def address(self) -> tuple[str, int]:
        """(host, port) the box listens and streams from."""
        return self._address

    @property
    def rate(self) -> float:
        """Record rate [Hz]."""
        return self._rate

    @property
    def records_per_packet(self) -> int:
        """Records per datagram in buffered mode (applies from the next start)."""
        return self._records_per_packet

    @records_per_packet.setter
    def records_per_packet(self, n: int) -> None:
        if not 1 <= n <= MAX_RECORDS_PER_DATAGRAM:
            raise ValueError(f"records_per_packet must be in [1, {MAX_RECORDS_PER_DATAGRAM}], not {n!r}")
        self._records_per_packet = n

    @property
    def streaming(self) -> bool:
        return self._streaming

    @property
    def client(self) -> tuple[str, int] | None:
        """Where the stream goes (the last client that sent a start)."""
        return self._client

    @property
    def alive(self) -> bool:
        """The thread runs (False after close or a failure)."""
        return self._thread.is_alive()

    @property
    def wrench_source(self) -> WrenchSource | None:
        return self._source

    @wrench_source.setter
    def wrench_source(self, source: WrenchSource | None) -> None:
        self._source = source

    def set_wrench(self, wrench: Sequence[float]) -> None:
        """Stream a constant wrench [N, N·m] from now on (drops any callback).

        :raises ValueError: unless six finite values.
        """
        self._wrench = _checked_wrench(wrench)
        self._source = None

    def set_status(self, bits: int) -> None:
        """Status word OR-ed into every following record (0 clears it)."""
        self._status = int(bits) & _U32_MASK

    @property
    def status(self) -> int:
        return self._status

    @property
    def bias(self) -> tuple[float, ...]:
        """The software bias [N, N·m] subtracted from every record."""
        return self._bias

    def skip_sequence(self, n: int = 1) -> None:
        """The next packet's rdt_sequence jumps by ``n`` more (n packets appear lost)."""
        if n < 0:
            raise ValueError(f"n must be >= 0, not {n}")
        with self._lock:
            self._skip += n

    def reorder_next(self) -> None:
        """Send the next two packets in swapped order."""
        with self._lock:
            self._reorder = True

    def emit(self) -> None:
        """Send the next datagram now (``lockstep`` boxes only).

        :raises DriverOperationError: when the box is not lock-step or no
            client is streaming.
        """
        if not self._lockstep:
            raise DriverOperationError("emit() needs a lockstep emulator")
        with self._emit_lock:
            if not self._streaming:
                raise DriverOperationError("emit(): no client has started the stream")
            self._send_packet()
            self._slot += 1

    def send_raw(self, data: bytes, to: tuple[str, int] | None = None) -> None:
        """Send ``data`` as it is from the box's socket (to the client by default).

        :raises DriverOperationError: without a client and ``to``, or when sending fails.
        """
        target = to if to is not None else self._client
        if target is None:
            raise DriverOperationError("no client to send to: nobody has started a stream")
        try:
            self._sock.sendto(data, target)
        except OSError as exc:
            raise DriverOperationError(f"cannot send to {target}: {exc}") from exc

    # ------------------------------------------------------------ thread

    def _run(self) -> None:
        try:
            self._loop()
        except BaseException as exc:  # noqa: BLE001 - surfaced by close()
            self._failure = exc
            self._streaming = False

    def _loop(self) -> None:
        sock = self._sock
        monotonic = time.monotonic
        while not self._closing:
            if self._streaming and not self._lockstep:
                period = self._packet_period
                now = monotonic()
                due = self._t0 + self._slot * period
                if now >= due:
                    self._slot += int((now - due) / period)  # skip missed slots, no burst
                    self._send_packet()
                    self._slot += 1
                    due = self._t0 + self._slot * period
                timeout = max(0.0, due - monotonic())
            else:
                timeout = _IDLE_WAIT
            if select.select((sock,), (), (), timeout)[0]:
                self._read_requests()

    def _read_requests(self) -> None:
        while True:
            try:
                data, sender = self._sock.recvfrom(64)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                self.bad_requests += 1  # not a request; keep serving
                return
            try:
                request = decode_request(data)
            except DecodeError:
                self.bad_requests += 1
                continue
            with self._emit_lock:
                self._apply(request, sender)

    def _apply(self, request: RdtRequest, sender: tuple[str, int]) -> None:
        self.command_counts[request.command] += 1
        self.last_request = request
        command = request.command
        if command in START_COMMANDS:
            self._per_packet = self._records_per_packet if command is Command.START_BUFFERED else 1
            self._packet_period = self._per_packet / self._rate
            self._remaining = request.sample_count or None
            self._client = sender
            self._rdt_sequence = 0
            self._t0 = time.monotonic()
            self._slot = 0
            self._ft_offset = round((self._t0 - self._t_start) * self._rate)
            with self._lock:
                self._held = None
            self._streaming = True
        elif command is Command.STOP:
            self._streaming = False
        elif command is Command.SET_SOFTWARE_BIAS:
            self._bias = self._measure(time.monotonic() - self._t_start)[1]
        elif command is Command.RESET_THRESHOLD_LATCH:
            self._status &= ~STATUS_MONITOR_LATCHED

    def _measure(self, t: float) -> tuple[int, tuple[float, ...]]:
        """(status word, wrench clipped to the range [N, N·m]) at ``t`` [s] since start."""
        source = self._source
        wrench = source(t) if source is not None else self._wrench
        if len(wrench) != 6:
            raise ValueError(f"wrench_source returned {len(wrench)} values, expected 6")
        status = self._status
        raw = []
        for value, limit in zip(wrench, self._limits):
            value = float(value)
            if not -limit <= value <= limit:  # NaN fails this too
                status |= STATUS_SATURATION | STATUS_ERROR_SUMMARY
                value = 0.0 if value != value else (limit if value > 0 else -limit)
            raw.append(value)
        return status, tuple(raw)

    def _send_packet(self) -> None:
        client = self._client
        n = self._per_packet if self._remaining is None else min(self._per_packet, self._remaining)
        with self._lock:
            skip, self._skip = self._skip, 0
            reorder, self._reorder = self._reorder, False
            held, self._held = self._held, None
        self._rdt_sequence = (self._rdt_sequence + 1 + skip) & _U32_MASK
        first = self._slot * self._per_packet
        pack_into, packet, bias, scale = RECORD_STRUCT.pack_into, self._packet, self._bias, self._scale
        since_start = self._t0 - self._t_start
        for j in range(n):
            index = first + j
            status, raw = self._measure(since_start + index / self._rate)
            # The same reading as the last record's (a constant wrench): the same counts.
            key = (status, raw, bias)
            if key == self._last_key:
                counts = self._last_counts
            else:
                counts = [clip_counts((raw[i] - bias[i]) * scale[i]) for i in range(6)]
                self._last_key, self._last_counts = key, counts
            pack_into(packet, j * RECORD_SIZE, self._rdt_sequence,
                      (self._ft_offset + index) & _U32_MASK, status, *counts)
        data = self._packet_view[:n * RECORD_SIZE]
        if reorder:
            if held is not None:
                self._sendto(held, client)
            with self._lock:
                self._held = bytes(data)  # goes out after the next packet
        else:
            self._sendto(data, client)
            if held is not None:
                self._sendto(held, client)
        self.records_sent += n
        if self._remaining is not None:
            self._remaining -= n
            if self._remaining <= 0:
                self._streaming = False

    def _sendto(self, data: bytes | memoryview, client: tuple[str, int] | None) -> None:
        if client is None:
            return
        try:
            self._sock.sendto(data, client)
            self.packets_sent += 1
        except OSError:
            self.send_errors += 1  # a client that went away; the box keeps streaming
