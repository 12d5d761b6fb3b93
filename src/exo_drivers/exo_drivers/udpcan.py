"""``exo_udp``: a python-can interface carrying CAN frames between processes
over UDP unicast on 127.0.0.1 (one datagram per frame).

It is the wire between the control stack and an emulated robot in another
process (``exo twin``), as a CAN bus is between the stack and real drives:
``can.Bus(interface="exo_udp", channel="udp://127.0.0.1:47101")`` or
``canopen.Network().connect(interface="exo_udp", channel=...)``. It was
chosen over python-can-remote (websocket, one more process) by measurement;
see ``docs/can-transport.md``.

A bus has one **hub** and any number of **clients**. The hub binds the
port (``server=True`` or the channel ``udp-hub://127.0.0.1:PORT``); a
client binds an ephemeral port on the same loopback address and registers
with the hub (again every :data:`KEEPALIVE_PERIOD` while it reads, so a hub
started later finds it). Every frame reaches every other party and never
its sender: the hub sends its own frames to every client and forwards a
client's frames to the other clients. The hub forwards while it is read
(in :meth:`UdpCanBus.recv`; a python-can ``Notifier``, as canopen runs,
reads all the time). ``receive_own_messages=True`` echoes a bus's own
frames to itself, locally. A frame's ``timestamp`` (``time.time()`` scale) is the
kernel's arrival stamp of its datagram (``SO_TIMESTAMPNS``, as socketcan stamps
frames), not the moment a reader took it.

Datagram (network byte order): a frame is ``0xE5, flags, arbitration id
(u32), dlc (u8)`` and the data (none for a remote frame); flags bit 0
extended id, bit 1 remote, bit 2 error frame. A datagram carries one frame
(:meth:`UdpCanBus.send`) or up to :data:`MAX_BURST` frames back to back
(:meth:`UdpCanBus.send_burst`: what a node puts on the bus at once, e.g. the
SYNC and every drive's TPDOs; one system call instead of one a frame, and the
receiver takes them in order, with one stamp). ``0xE6 0x01`` registers a
client, ``0xE7 0x01`` unregisters it. Anything else, or a datagram with a
frame that does not add up (dlc > 8, length, an id too wide for its format),
is dropped whole and counted (:attr:`UdpCanBus.malformed`). Only loopback addresses are
accepted: the frames are unauthenticated, and the bus is no multicast.
"""

from __future__ import annotations

import ipaddress
import select
import socket
import struct
import threading
import time
from collections import deque
from collections.abc import Sequence
from typing import Any
from urllib.parse import urlsplit

import can

MAGIC_FRAME = 0xE5
MAGIC_HELLO = 0xE6
MAGIC_BYE = 0xE7
VERSION = 0x01
FLAG_EXTENDED = 0x01
FLAG_REMOTE = 0x02
FLAG_ERROR = 0x04
_KNOWN_FLAGS = FLAG_EXTENDED | FLAG_REMOTE | FLAG_ERROR

_HEADER = struct.Struct("!BBIB")
HEADER_SIZE = _HEADER.size  # 7 bytes
MAX_FRAME = HEADER_SIZE + 8
#: Most frames one datagram carries (:meth:`UdpCanBus.send_burst`).
MAX_BURST = 32
MAX_DATAGRAM = MAX_BURST * MAX_FRAME
_HELLO = bytes((MAGIC_HELLO, VERSION))
_BYE = bytes((MAGIC_BYE, VERSION))

#: A client re-registers this often while it reads [s].
KEEPALIVE_PERIOD = 1.0
#: The hub forgets a client not heard from for this long [s].
CLIENT_EXPIRY = 10.0
#: SO_RCVBUF / SO_SNDBUF asked for [bytes]: a few hundred frames of slack.
SOCKET_BUFFER = 1 << 18
#: Linux's SO_TIMESTAMPNS (asm-generic/socket.h; the socket module has no name for
#: it): the kernel stamps each datagram on arrival (CLOCK_REALTIME, struct timespec),
#: as socketcan stamps CAN frames, so a frame's timestamp does not depend on when a
#: busy reader got to it.
SO_TIMESTAMPNS = 35
_TIMESPEC = struct.Struct("@qq")
_ANCILLARY_SPACE = socket.CMSG_SPACE(_TIMESPEC.size)

_SCHEMES = {"udp": False, "udp-hub": True}


def encode_frame(msg: can.Message) -> bytes:
    """The datagram of one classic CAN frame.

    :raises can.CanOperationError: for a CAN FD frame, more than 8 data bytes
        or an id out of range.
    """
    if msg.is_fd:
        raise can.CanOperationError("exo_udp carries classic CAN frames, not CAN FD")
    limit = 0x1FFFFFFF if msg.is_extended_id else 0x7FF
    if not 0 <= msg.arbitration_id <= limit:
        raise can.CanOperationError(f"arbitration id 0x{msg.arbitration_id:X} out of range")
    flags = (FLAG_EXTENDED if msg.is_extended_id else 0) | \
        (FLAG_REMOTE if msg.is_remote_frame else 0) | (FLAG_ERROR if msg.is_error_frame else 0)
    if msg.is_remote_frame:
        if not 0 <= msg.dlc <= 8:
            raise can.CanOperationError(f"dlc {msg.dlc} out of range")
        return _HEADER.pack(MAGIC_FRAME, flags, msg.arbitration_id, msg.dlc)
    data = bytes(msg.data)
    if len(data) > 8:
        raise can.CanOperationError(f"{len(data)} data bytes: a classic CAN frame carries 0-8")
    return _HEADER.pack(MAGIC_FRAME, flags, msg.arbitration_id, len(data)) + data


def decode_frame(datagram: bytes, channel: str | None = None,
                 timestamp: float = 0.0) -> can.Message | None:
    """The frame in a datagram of one frame, or None when it is not one well-formed
    frame."""
    frames = decode_frames(datagram, channel, timestamp)
    return frames[0] if frames is not None and len(frames) == 1 else None


#: One frame without a python-can object: (flags, arbitration id, dlc, data).
#: ``flags`` 0 is a standard data frame (:data:`FLAG_EXTENDED`, :data:`FLAG_REMOTE`,
#: :data:`FLAG_ERROR` otherwise); a remote frame's data is empty.
RawFrame = tuple[int, int, int, bytearray]


def decode_raw(datagram: bytes) -> list[RawFrame] | None:
    """The frames in a datagram (one, or a burst), in order, as :data:`RawFrame`\\ s;
    None when any of them is not well-formed (the datagram is dropped whole) or
    there is none."""
    size = len(datagram)
    frames: list[RawFrame] = []
    offset = 0
    unpack = _HEADER.unpack_from
    while offset < size:
        if size - offset < HEADER_SIZE or datagram[offset] != MAGIC_FRAME \
                or len(frames) == MAX_BURST:
            return None
        _, flags, can_id, dlc = unpack(datagram, offset)
        if flags & ~_KNOWN_FLAGS or dlc > 8 or \
                can_id > (0x1FFFFFFF if flags & FLAG_EXTENDED else 0x7FF):
            return None
        start = offset + HEADER_SIZE
        if flags & FLAG_REMOTE:
            offset = start
            frames.append((flags, can_id, dlc, bytearray()))
            continue
        offset = start + dlc
        if offset > size:
            return None
        frames.append((flags, can_id, dlc, bytearray(datagram[start:offset])))
    return frames or None


def frame_message(frame: RawFrame, channel: str | None = None,
                  timestamp: float = 0.0) -> can.Message:
    """A :data:`RawFrame` as python-can's message."""
    flags, can_id, dlc, data = frame
    remote = bool(flags & FLAG_REMOTE)
    return can.Message(timestamp=timestamp, arbitration_id=can_id,
                       is_extended_id=bool(flags & FLAG_EXTENDED), is_remote_frame=remote,
                       is_error_frame=bool(flags & FLAG_ERROR), dlc=dlc,
                       data=None if remote else data, channel=channel, check=False)


def decode_frames(datagram: bytes, channel: str | None = None,
                  timestamp: float = 0.0) -> list[can.Message] | None:
    """The frames in a datagram (one, or a burst), in order; None when any of them is
    not well-formed (the datagram is dropped whole) or there is none."""
    frames = decode_raw(datagram)
    return None if frames is None else [frame_message(f, channel, timestamp) for f in frames]


def parse_channel(channel: Any, server: bool | None = None) -> tuple[str, int, bool]:
    """(host, port, hub) of a channel ``udp://HOST:PORT``, ``udp-hub://HOST:PORT``
    or ``HOST:PORT``; ``server`` overrides the scheme's role.

    :raises can.CanInitializationError: for a malformed channel, a port out of
        range (0 is allowed for a hub: an ephemeral port), or an address that
        is not loopback.
    """
    if not isinstance(channel, str) or not channel.strip():
        raise can.CanInitializationError(
            f"exo_udp channel must be 'udp://127.0.0.1:PORT' or 'udp-hub://127.0.0.1:PORT', "
            f"not {channel!r}")
    text = channel.strip()
    hub = False
    if "://" in text:
        scheme = text.split("://", 1)[0].lower()
        if scheme not in _SCHEMES:
            raise can.CanInitializationError(
                f"exo_udp channel {channel!r}: scheme must be udp or udp-hub, not {scheme!r}")
        hub = _SCHEMES[scheme]
    else:
        text = "udp://" + text
    try:
        parts = urlsplit(text)
        host, port = parts.hostname, parts.port
    except ValueError as exc:
        raise can.CanInitializationError(f"exo_udp channel {channel!r}: {exc}") from exc
    if server is not None:
        hub = bool(server)
    if not host or port is None or parts.path not in ("", "/") or parts.query:
        raise can.CanInitializationError(
            f"exo_udp channel {channel!r} is not 'udp://HOST:PORT'")
    if port == 0 and not hub:
        raise can.CanInitializationError(f"exo_udp channel {channel!r}: a client needs a port")
    try:
        address = ipaddress.ip_address("127.0.0.1" if host == "localhost" else host)
    except ValueError as exc:
        raise can.CanInitializationError(
            f"exo_udp channel {channel!r}: the host must be a loopback IPv4 address "
            f"(127.0.0.1), not {host!r}") from exc
    if address.version != 4 or not address.is_loopback:
        raise can.CanInitializationError(
            f"exo_udp channel {channel!r}: only loopback addresses (127.0.0.0/8) are allowed")
    return str(address), port, hub


class UdpCanBus(can.BusABC):
    """One party of an ``exo_udp`` bus (hub or client).

    Counters: ``malformed`` (datagrams that are no frame, dropped),
    ``foreign`` (frames to a client from anyone but its hub, dropped),
    ``forward_errors`` (hub sends to a client that failed).

    :param channel: ``udp://127.0.0.1:PORT`` (a client), ``udp-hub://127.0.0.1:PORT``
        (the hub; port 0 binds an ephemeral one, see :attr:`address`).
    :param server: True: be the hub; False: a client; None: as the channel says.
    :param receive_own_messages: also receive the frames this bus sends.
    :param kwargs: python-can's common options (``bitrate`` is accepted and
        ignored: there is no wire), ``can_filters``.
    :raises can.CanInitializationError: for a bad channel, or a socket that
        cannot be opened or bound (e.g. the hub's port is taken).
    """

    def __init__(self, channel: Any = None, can_filters: can.typechecking.CanFilters | None = None,
                 server: bool | None = None, receive_own_messages: bool = False,
                 **kwargs: Any) -> None:
        host, port, hub = parse_channel(channel, server)
        self.is_hub = hub
        self.receive_own_messages = bool(receive_own_messages)
        self.malformed = 0
        self.foreign = 0
        self.forward_errors = 0
        self._own: deque[can.Message] = deque()
        # The rest of a burst datagram's frames, handed out by the next reads (a reader
        # that waits on fileno() must read until recv(0) gives None, as with any
        # python-can bus that queues).
        self._queued: deque[can.Message] = deque()
        self._clients: dict[tuple[str, int], float] = {}  # address -> last heard [s]
        self._targets: tuple[tuple[str, int], ...] = ()  # the hub's clients, for sending
        self._lock = threading.Lock()
        self._closed = False
        try:
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        except OSError as exc:
            raise can.CanInitializationError(f"exo_udp: cannot open a UDP socket: {exc}") from exc
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, SOCKET_BUFFER)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SOCKET_BUFFER)
            sock.bind((host, port) if hub else (host, 0))
            sock.setblocking(False)
            try:
                sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
                stamped = True
            except OSError:  # not Linux: stamped when read
                stamped = False
        except OSError as exc:
            sock.close()
            raise can.CanInitializationError(
                f"exo_udp: cannot bind {'the hub to ' if hub else 'a client on '}"
                f"{host}:{port if hub else 0}: {exc}") from exc
        self._sock = sock
        self._stamped = stamped
        self.address: tuple[str, int] = sock.getsockname()
        """Local (host, port); for a hub the bus's address."""
        self._hub = self.address if hub else (host, port)
        self.channel = f"udp://{self._hub[0]}:{self._hub[1]}"
        self.channel_info = f"exo_udp {'hub' if hub else 'client'} of {self.channel}"
        self._next_hello = 0.0
        if not hub:
            self._hello()
        super().__init__(channel=self.channel, can_filters=can_filters, **kwargs)

    # --- registration -------------------------------------------------------
    def _hello(self) -> None:
        self._next_hello = time.monotonic() + KEEPALIVE_PERIOD
        try:
            self._sock.sendto(_HELLO, self._hub)
        except OSError:
            pass  # no hub yet: the next keepalive registers

    def _heard(self, sender: tuple[str, int], now: float) -> None:
        """Register (or refresh) a client of the hub."""
        if sender not in self._clients:
            with self._lock:
                self._clients[sender] = now
                self._targets = tuple(self._clients)
        else:
            self._clients[sender] = now

    def _expire(self, now: float) -> None:
        stale = [a for a, t in self._clients.items() if now - t > CLIENT_EXPIRY]
        if stale:
            with self._lock:
                for a in stale:
                    self._clients.pop(a, None)
                self._targets = tuple(self._clients)

    @property
    def clients(self) -> tuple[tuple[str, int], ...]:
        """The hub's registered clients (empty for a client)."""
        return self._targets

    # --- python-can ---------------------------------------------------------
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Send one frame to every other party.

        :raises can.CanOperationError: for a frame exo_udp cannot carry, a
            closed bus, or a socket error (a client's send to its hub).
        """
        self._send_datagram(encode_frame(msg))
        if self.receive_own_messages:
            self._echo(msg)

    def send_burst(self, msgs: Sequence[can.Message]) -> None:
        """Send frames at once, in order: one datagram for up to :data:`MAX_BURST`
        of them (what a node puts on the bus back to back). The other parties read
        them one by one, in this order, with one arrival stamp.

        :raises can.CanOperationError: as :meth:`send`; nothing is sent when a frame
            cannot be carried.
        """
        datagrams = [b"".join(encode_frame(m) for m in msgs[i:i + MAX_BURST])
                     for i in range(0, len(msgs), MAX_BURST)]
        for data in datagrams:
            self._send_datagram(data)
        if self.receive_own_messages:
            for msg in msgs:
                self._echo(msg)

    def _send_datagram(self, data: bytes) -> None:
        if self._closed:
            raise can.CanOperationError("exo_udp: the bus is shut down")
        sock = self._sock
        if self.is_hub:
            for target in self._targets:
                try:
                    sock.sendto(data, target)
                except OSError:
                    self.forward_errors += 1  # a client that went away; the others go on
        else:
            try:
                sock.sendto(data, self._hub)
            except OSError as exc:
                raise can.CanOperationError(f"exo_udp: send to {self.channel} failed: {exc}",
                                            exc.errno) from exc

    def _echo(self, msg: can.Message) -> None:
        """A sent frame back to this bus's own reader (``receive_own_messages``)."""
        self._own.append(can.Message(timestamp=time.time(), arbitration_id=msg.arbitration_id,
                                     is_extended_id=msg.is_extended_id,
                                     is_remote_frame=msg.is_remote_frame,
                                     is_error_frame=msg.is_error_frame, dlc=msg.dlc,
                                     data=bytes(msg.data), channel=self.channel, is_rx=False,
                                     check=False))

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        """One frame within ``timeout`` [s] (None: wait for ever).

        :raises can.CanOperationError: when the bus is shut down or the socket fails.
        """
        if self._queued:
            return self._queued.popleft(), False
        if self._own:
            return self._own.popleft(), False
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            read = self._read()
            if read is not None:
                frames, stamp = read
                channel = self.channel
                if len(frames) > 1:
                    self._queued.extend(frame_message(f, channel, stamp) for f in frames[1:])
                return frame_message(frames[0], channel, stamp), False
            wait = None if deadline is None else deadline - time.monotonic()
            if wait is not None and wait <= 0:
                return None, False
            if self._closed:
                raise can.CanOperationError("exo_udp: the bus is shut down")
            try:
                select.select((self._sock,), (), (), min(wait, KEEPALIVE_PERIOD)
                              if wait is not None else KEEPALIVE_PERIOD)
            except (OSError, ValueError) as exc:
                if self._closed:
                    raise can.CanOperationError("exo_udp: the bus is shut down") from exc
                raise can.CanOperationError(f"exo_udp: select failed: {exc}") from exc
            if self._own:
                return self._own.popleft(), False

    def recv_frames(self) -> tuple[list[RawFrame], float] | None:
        """The frames of the next waiting datagram and their arrival stamp
        (``time.time()`` [s]), without python-can objects; None when nothing waits
        now (never blocks). For a reader that takes everything (``canopen_io.drain``):
        frames already made into messages (a burst's rest after :meth:`recv`, this
        bus's own with ``receive_own_messages``) come first. No software filter
        applies here: a bus with ``can_filters`` is read with :meth:`recv`.

        :raises can.CanOperationError: when the bus is shut down or the socket fails.
        """
        for pending in (self._queued, self._own):
            if pending:
                msg = pending.popleft()
                flags = (FLAG_EXTENDED if msg.is_extended_id else 0) | \
                    (FLAG_REMOTE if msg.is_remote_frame else 0) | \
                    (FLAG_ERROR if msg.is_error_frame else 0)
                return [(flags, msg.arbitration_id, msg.dlc, msg.data)], msg.timestamp
        if self._closed:
            raise can.CanOperationError("exo_udp: the bus is shut down")
        return self._read()

    def _read(self) -> tuple[list[RawFrame], float] | None:
        """The next datagram of frames waiting on the socket and its arrival stamp,
        None when none waits. On the way: a hub registers its clients and forwards
        each datagram to the others, a client drops what does not come from its hub,
        a malformed datagram is counted and dropped; an empty socket does the
        keepalive (a client's hello, a hub's expiry of silent clients)."""
        sock = self._sock
        while True:
            try:
                if self._stamped:
                    datagram, ancillary, _, sender = sock.recvmsg(MAX_DATAGRAM + 1,
                                                                  _ANCILLARY_SPACE)
                else:
                    datagram, sender = sock.recvfrom(MAX_DATAGRAM + 1)
                    ancillary = None
            except (BlockingIOError, InterruptedError):
                now = time.monotonic()
                if not self.is_hub and now >= self._next_hello:
                    self._hello()
                elif self.is_hub and self._clients:
                    self._expire(now)
                return None
            except OSError as exc:
                if self._closed:
                    raise can.CanOperationError("exo_udp: the bus is shut down") from exc
                # e.g. ECONNREFUSED queued from an ICMP error: not a frame, go on
                continue
            if ancillary and ancillary[0][1] == SO_TIMESTAMPNS:
                sec, nsec = _TIMESPEC.unpack(ancillary[0][2])
                stamp = sec + nsec * 1e-9
            else:
                stamp = time.time()
            if datagram[:1] == b"\xe6" or datagram[:1] == b"\xe7":
                if self.is_hub and len(datagram) == 2 and datagram[1] == VERSION:
                    if datagram[0] == MAGIC_HELLO:
                        self._heard(sender, time.monotonic())
                    else:
                        with self._lock:
                            self._clients.pop(sender, None)
                            self._targets = tuple(self._clients)
                else:
                    self.malformed += 1
                continue
            frames = decode_raw(datagram)
            if frames is None:
                self.malformed += 1
                continue
            if self.is_hub:
                self._heard(sender, time.monotonic())
                for target in self._targets:
                    if target != sender:
                        try:
                            sock.sendto(datagram, target)
                        except OSError:
                            self.forward_errors += 1
            elif sender != self._hub:
                self.foreign += 1
                continue
            return frames, stamp

    def fileno(self) -> int:
        return self._sock.fileno()

    def shutdown(self) -> None:
        """Unregister (a client), close the socket (idempotent)."""
        if self._closed:
            return
        self._closed = True
        if not self.is_hub:
            try:
                self._sock.sendto(_BYE, self._hub)
            except OSError:
                pass
        self._sock.close()
        super().shutdown()

    @staticmethod
    def _detect_available_configs() -> list[can.typechecking.AutoDetectedConfig]:
        return []
