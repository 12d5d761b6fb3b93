"""Record topics into a rosbag2 MCAP bag (``exo record``): :class:`Recorder`, :func:`run_record`.

The subscriptions are raw (``raw=True``): the CDR bytes DDS delivers go to the
bag as they are, never deserialised and re-serialised. The subscription
callback only stamps a message (receive time, system clock [ns]) and appends it
to a bounded queue; a writer thread drains the queue into the
:class:`~exo_bag.BagWriter`, so disk stalls do not hold up the executor.
A message that finds the queue full is dropped and counted.

Drops before the callback (a KEEP_LAST history overwritten while the executor
is behind) cannot be observed here: rclpy's EventsExecutor cannot hand message
info (sequence numbers) to a callback (it raises ``SystemError``) and Fast DDS
sends no ``message_lost`` event for them. The subscriptions therefore use a
deep history (``depth``, 1000 = 1 s at 1 kHz) to make them unlikely.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import rclpy
from rclpy.node import Node

from exo_bag import DEFAULT_CHUNK_SIZE, DEFAULT_FLUSH_PERIOD, BagError, BagWriter, message_class
from exo_core.executor import SPIN_TIMEOUT
from exo_core.shutdown import StopOnSignals

DEFAULT_DEPTH = 1000  # DDS history of each subscription [messages]
DEFAULT_QUEUE = 200_000  # callback -> writer queue bound [messages] (~40 MB of 200-byte messages)
DISCOVERY_PERIOD = 0.5  # [s] between looks at the graph for new topics
WRITER_IDLE = 0.002  # [s] writer thread's sleep when the queue is empty


@dataclass
class TopicStats:
    """Per topic: messages received (callbacks), written to the bag, dropped (queue full)."""

    type: str
    received: int = 0
    written: int = 0
    dropped: int = 0


@dataclass
class RecordStats:
    """What a recording kept. ``duration`` and ``cpu`` in seconds (``cpu``: process time)."""

    path: Path
    duration: float = 0.0
    cpu: float = 0.0
    topics: dict[str, TopicStats] = field(default_factory=dict)
    not_seen: list[str] = field(default_factory=list)  # asked for, never published

    @property
    def received(self) -> int:
        return sum(t.received for t in self.topics.values())

    @property
    def written(self) -> int:
        return sum(t.written for t in self.topics.values())

    @property
    def dropped(self) -> int:
        return sum(t.dropped for t in self.topics.values())

    def format(self) -> str:
        """A short text report: one line per topic, then the totals."""
        rate = self.written / self.duration if self.duration > 0 else 0.0
        lines = [f"{name}  {t.type}  written {t.written}  dropped {t.dropped}"
                 for name, t in sorted(self.topics.items())]
        lines += [f"(never published: {name})" for name in self.not_seen]
        lines.append(f"{self.path}: {self.written} messages on {len(self.topics)} topics in "
                     f"{self.duration:.1f} s ({rate:.0f}/s), {self.dropped} dropped, "
                     f"CPU {self.cpu:.1f} s ({100 * self.cpu / max(self.duration, 1e-9):.0f} %)")
        return "\n".join(lines)


def _normalise_namespace(ns: str) -> str:
    return "/" + ns.strip("/") if ns.strip("/") else "/"


class Recorder(Node):
    """Subscribe (raw) to topics as they appear in the graph and write them to a bag.

    :param writer: an open :class:`BagWriter` (the caller closes it, after :meth:`stop`).
    :param topics: explicit topic names (relative ones are taken from ``/``).
    :param namespaces: record every topic under these namespaces. With neither
        ``topics`` nor ``namespaces``: every topic that is not hidden.
    :param depth: DDS history depth of each subscription [messages].
    :param queue_size: bound of the callback -> writer queue [messages].
    :param discovery_period: [s] between graph scans for new topics.
    """

    def __init__(self, writer: BagWriter, *, topics: Sequence[str] = (),
                 namespaces: Sequence[str] = (), depth: int = DEFAULT_DEPTH,
                 queue_size: int = DEFAULT_QUEUE, discovery_period: float = DISCOVERY_PERIOD,
                 node_name: str = "exo_recorder", **node_kwargs: Any) -> None:
        super().__init__(node_name, **node_kwargs)
        from rclpy.expand_topic_name import expand_topic_name

        self.writer = writer
        self.explicit = [expand_topic_name(t, node_name, "/") for t in topics]
        self.namespaces = [_normalise_namespace(ns) for ns in namespaces]
        self.depth = depth
        self.queue_size = queue_size
        self.stats: dict[str, TopicStats] = {}
        self._received: list[int] = []  # per topic index (lists: cheapest in the callback)
        self._dropped: list[int] = []
        self._index: dict[str, int] = {}
        self._refused: set[str] = set()
        self._queue: deque[tuple[int, int, bytes]] = deque()
        self._stop = threading.Event()
        self._error: BaseException | None = None
        self._writer_thread = threading.Thread(target=self._drain, name="bag-writer", daemon=True)
        self._writer_thread.start()
        self.discover()
        self._timer = self.create_timer(discovery_period, self.discover)

    def received(self, topic: str) -> int:
        """Messages received so far on ``topic`` (0 if it is not recorded)."""
        index = self._index.get(topic)
        return 0 if index is None else self._received[index]

    def wanted(self, topic: str) -> bool:
        """Whether ``topic`` is to be recorded."""
        from rclpy.topic_or_service_is_hidden import topic_or_service_is_hidden

        if self.explicit or self.namespaces:
            return topic in self.explicit or any(
                ns == "/" or topic.startswith(ns + "/") for ns in self.namespaces)
        return not topic_or_service_is_hidden(topic)

    def discover(self) -> list[str]:
        """Subscribe to the wanted topics that now have a publisher.

        :returns: the topics subscribed to by this call.
        """
        added = []
        for name, types in self.get_topic_names_and_types():
            if name in self._index or name in self._refused or not self.wanted(name):
                continue
            if len(types) != 1:
                self.get_logger().error(f"{name} has several types {types}: not recorded")
                self._refused.add(name)
                continue
            offers = self.get_publishers_info_by_topic(name)
            if not offers:
                continue  # only subscribers so far: wait for a publisher (and its QoS)
            try:
                self._subscribe(name, types[0], offers)
            except BagError as exc:
                self.get_logger().error(f"{exc}: not recorded")
                self._refused.add(name)
                continue
            added.append(name)
        return added

    def _subscribe(self, name: str, type_name: str, offers: Sequence[Any]) -> None:
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

        cls = message_class(type_name)
        profiles = [o.qos_profile for o in offers]
        type_hash = str(offers[0].topic_type_hash)
        # rosbag2's adapt_request_to_offers: reliable / transient local only if every
        # publisher offers it (else the request would not match them all).
        qos = QoSProfile(depth=self.depth)
        qos.reliability = (ReliabilityPolicy.RELIABLE
                           if all(p.reliability == ReliabilityPolicy.RELIABLE for p in profiles)
                           else ReliabilityPolicy.BEST_EFFORT)
        qos.durability = (DurabilityPolicy.TRANSIENT_LOCAL
                          if all(p.durability == DurabilityPolicy.TRANSIENT_LOCAL
                                 for p in profiles) else DurabilityPolicy.VOLATILE)
        channel = self.writer.add_topic(name, type_name, profiles, type_hash=type_hash)
        index = len(self._received)
        self._received.append(0)
        self._dropped.append(0)
        self._index[name] = index
        self.stats[name] = TopicStats(type_name)
        self.create_subscription(cls, name, self._callback(channel, index), qos, raw=True)
        self.get_logger().info(f"recording {name} ({type_name}, "
                               f"{qos.reliability.name.lower()})")

    def _callback(self, channel: int, index: int) -> Callable[[bytes], None]:
        queue, append, limit = self._queue, self._queue.append, self.queue_size
        received, dropped, now = self._received, self._dropped, time.time_ns

        def on_message(data: bytes) -> None:  # the 1 kHz path: stamp and queue, nothing else
            received[index] += 1
            if len(queue) >= limit:
                dropped[index] += 1
            else:
                append((channel, now(), data))
        return on_message

    def _drain(self) -> None:
        queue, write = self._queue, self.writer.write
        try:
            while True:
                try:
                    channel, stamp, data = queue.popleft()
                except IndexError:
                    if self._stop.is_set():
                        return
                    self.writer.flush_if_due()
                    time.sleep(WRITER_IDLE)
                    continue
                write(channel, stamp, data)
        except BaseException as exc:  # noqa: BLE001 - reported by stop()
            self._error = exc

    def stop(self) -> dict[str, TopicStats]:
        """Stop the writer thread after it wrote what is queued.

        :returns: the per-topic counts.
        :raises BagError: if writing failed.
        """
        self._stop.set()
        self._writer_thread.join()
        for name, index in self._index.items():
            stats = self.stats[name]
            stats.received = self._received[index]
            stats.dropped = self._dropped[index]
            stats.written = self.writer.topics[name].count
        if self._error is not None:
            raise BagError(self.writer.path, f"writing failed: {self._error}") from self._error
        return self.stats


def run_record(out: str | Path, *, topics: Sequence[str] = (), namespaces: Sequence[str] = (),
               seconds: float | None = None, chunk_size: int = DEFAULT_CHUNK_SIZE,
               flush_period: float = DEFAULT_FLUSH_PERIOD, compression: str = "none",
               depth: int = DEFAULT_DEPTH, queue_size: int = DEFAULT_QUEUE,
               stop: threading.Event | None = None,
               on_start: Callable[[Recorder], None] | None = None) -> RecordStats:
    """Record until ``seconds`` pass, ``stop`` is set, or SIGINT/SIGTERM; close the bag.

    :param seconds: [s] recording length (None: until stopped).
    :raises BagError: if the bag cannot be created or written.
    """
    from rclpy.executors import ExternalShutdownException
    from rclpy.experimental import EventsExecutor
    from rclpy.signals import SignalHandlerOptions

    stop = stop if stop is not None else threading.Event()
    stats = RecordStats(Path(out))
    context = rclpy.Context()
    # The handlers stay until the context is down: its shutdown calls back into Python
    # (the executor's wake), where a KeyboardInterrupt of a second signal would abort.
    with StopOnSignals(stop, armed=True):
        rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
        try:
            with BagWriter(out, chunk_size=chunk_size, flush_period=flush_period,
                           compression=compression) as writer:
                recorder = Recorder(writer, topics=topics, namespaces=namespaces, depth=depth,
                                    queue_size=queue_size, context=context)
                executor = EventsExecutor(context=context)
                executor.add_node(recorder)
                if on_start is not None:
                    on_start(recorder)
                start, cpu = time.monotonic(), time.process_time()
                deadline = None if seconds is None else start + seconds
                try:
                    while not stop.is_set() and context.ok() and (
                            deadline is None or time.monotonic() < deadline):
                        left = None if deadline is None else deadline - time.monotonic()
                        executor.spin_once(timeout_sec=SPIN_TIMEOUT if left is None else
                                           max(0.0, min(SPIN_TIMEOUT, left)))
                except (KeyboardInterrupt, ExternalShutdownException):
                    pass
                finally:
                    stats.topics = recorder.stop()
                    stats.duration = time.monotonic() - start
                    stats.cpu = time.process_time() - cpu
                    stats.not_seen = [t for t in recorder.explicit if t not in stats.topics]
                    executor.remove_node(recorder)
                    recorder.destroy_node()
        finally:
            rclpy.try_shutdown(context=context)
    return stats

