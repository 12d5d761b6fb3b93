"""Reading canopen networks from one thread of one's own, instead of canopen's
notifier thread per bus.

With a receive thread per bus, every send of one thread hands the GIL to another
bus's thread and waits for it back: at 1 kHz with three buses that costs more than
the work. The CiA 402 master (:class:`~exo_drivers.canopen_master.CiA402Master`) and
the twin's drives (:class:`~exo_drivers.cia402_emulator.EmulatedDriveBus` with
``threads=False``) read every bus in one place with :func:`drain`.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

import can
import canopen

# canopen's own logger: a subscriber's exception is logged where canopen would log it.
_canopen_logger = logging.getLogger("canopen.network")


def take_over(network: canopen.Network) -> int:
    """Stop ``network``'s notifier thread (after its SDO start-up, say) and return the
    file descriptor to wait on with ``select`` before :func:`drain`.

    :raises NotImplementedError: when the bus cannot be waited on (python-can's
        ``virtual`` bus has no ``fileno``); the notifier then keeps running.
    """
    try:
        fd = network.bus.fileno()
    except (AttributeError, OSError) as exc:
        raise NotImplementedError(f"{network.bus!r} has no file descriptor: {exc}") from exc
    if fd < 0:
        raise NotImplementedError(f"{network.bus!r} has no file descriptor")
    if network.notifier is not None:
        network.notifier.stop()
    return fd


def drain(network: canopen.Network, on_failure: Callable[[], None] | None = None) -> int:
    """Take every frame waiting on ``network``'s bus, now, without blocking.

    A data frame with an 11-bit id that has subscribers (PDOs, SYNC, EMCY,
    heartbeats, SDO) goes straight to them, as canopen's ``Network.notify`` would call
    them (a subscriber's exception is logged by canopen's logger and the rest of that
    frame's subscribers are skipped), without canopen's two listener layers per frame.
    Every other frame goes to the network's first listener (a remote frame, an error
    frame, a 29-bit frame, an id nobody subscribed to: the listener counts or ignores
    it). ``on_failure`` is called inside an ``except`` block when a listener raises
    (a bug there must not stop the bus); without it the exception propagates.

    :returns: the number of frames taken.
    :raises can.CanError: when the bus fails (or is shut down under us).
    """
    bus, listener, subscribers = network.bus, network.listeners[0], network.subscribers
    raw = getattr(bus, "recv_frames", None)
    if raw is not None and not getattr(bus, "filters", None):
        return _drain_raw(bus, raw, listener, subscribers, on_failure)
    taken = 0
    while True:
        msg = bus.recv(0)
        if msg is None:
            return taken
        taken += 1
        try:
            callbacks = None if msg.is_error_frame or msg.is_extended_id or \
                msg.is_remote_frame else subscribers.get(msg.arbitration_id)
            if callbacks is None:
                listener.on_message_received(msg)
            else:
                _deliver(callbacks, msg.arbitration_id, msg.data, msg.timestamp)
        except Exception:  # noqa: BLE001 - reported through on_failure
            if on_failure is None:
                raise
            on_failure()


def _drain_raw(bus: can.BusABC, raw: Callable[[], Any], listener: can.Listener,
               subscribers: dict[int, list[Callable[..., None]]],
               on_failure: Callable[[], None] | None) -> int:
    """:func:`drain` of a bus that hands out its frames without python-can objects
    (:meth:`exo_drivers.udpcan.UdpCanBus.recv_frames`): a standard data frame goes
    to its subscribers as it came; any other frame, and one nobody subscribed to,
    becomes a message for the listener, as in :func:`drain`."""
    from .udpcan import frame_message  # the one bus with this path

    taken = 0
    while True:
        read = raw()
        if read is None:
            return taken
        frames, stamp = read
        for frame in frames:
            taken += 1
            try:
                flags, can_id, _, data = frame
                callbacks = None if flags else subscribers.get(can_id)
                if callbacks is None:
                    listener.on_message_received(frame_message(frame, bus.channel, stamp))
                else:
                    _deliver(callbacks, can_id, data, stamp)
            except Exception:  # noqa: BLE001 - reported through on_failure
                if on_failure is None:
                    raise
                on_failure()


def _deliver(callbacks: list[Callable[..., None]], can_id: int, data: bytearray,
             timestamp: float) -> None:
    """One frame to its subscribers, as canopen's ``Network.notify``: a subscriber's
    exception is logged by canopen's logger and ends that frame's subscribers."""
    try:
        for callback in callbacks:
            callback(can_id, data, timestamp)
    except Exception as exc:  # noqa: BLE001 - as canopen's listener
        _canopen_logger.error(str(exc))


__all__ = ["drain", "take_over"]
