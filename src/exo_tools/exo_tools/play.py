"""Replay a bag (``exo play``): :class:`Player`, :func:`run_play`.

Messages are republished raw (the recorded CDR bytes) on publishers with the
recorded QoS (as rosbag2 adapts it), at their recorded times scaled by
``rate``: message k goes out at ``t0 + (log_time_k - log_time_0) / rate`` on
the steady clock, so delays do not accumulate. With ``clock_hz``,
``/clock`` (``rosgraph_msgs/msg/Clock``, best effort, depth 1, as rosbag2's
``--clock``) carries the bag time at that wall-clock rate, for nodes run with
``use_sim_time``. ``loop`` starts again from the first message (the bag time
then jumps back, as with ``ros2 bag play --loop``).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import rclpy
from rclpy.node import Node

from exo_bag import BagError, BagReader, message_class, playback_qos
from exo_core.ros import qos
from exo_core.topics import CLOCK, CLOCK_QOS

DEFAULT_CLOCK_HZ = 40.0  # rosbag2's --clock default [Hz]


@dataclass
class PlayStats:
    """What was replayed: messages per topic, loops, wall time [s], /clock messages."""

    published: dict[str, int] = field(default_factory=dict)
    loops: int = 0
    duration: float = 0.0
    clock_ticks: int = 0
    problems: list[str] = field(default_factory=list)

    @property
    def total(self) -> int:
        return sum(self.published.values())

    def format(self) -> str:
        """One line."""
        n = len(self.published)
        return (f"published {self.total} messages on {n} topic{'s' if n != 1 else ''} in "
                f"{self.duration:.1f} s ({self.loops} pass{'es' if self.loops != 1 else ''}"
                + (f", {self.clock_ticks} /clock" if self.clock_ticks else "") + ")")


class Player(Node):
    """Publishers for a bag's topics, and :meth:`run` to replay it.

    :param reader: an open :class:`BagReader` (the caller closes it).
    :param rate: playback speed factor (> 0; 2 = twice as fast).
    :param loop: start again at the end (until stopped).
    :param topics: only these (default: all).
    :param clock_hz: publish ``/clock`` at this rate [Hz] (None: no /clock).
    :param depth: publishers' KEEP_LAST depth [messages] (rosbag2: 10; deeper, so that a
        reliable 1 kHz topic rides out a subscriber's short stall).
    :raises MissingTopicsError: a topic asked for is not in the bag.
    :raises DefinitionNotFoundError: a topic's message class is not installed.
    :raises ValueError: for a rate or clock rate that is not positive.
    """

    def __init__(self, reader: BagReader, *, rate: float = 1.0, loop: bool = False,
                 topics: Sequence[str] | None = None, clock_hz: float | None = None,
                 depth: int = 100, node_name: str = "exo_player", **node_kwargs: Any) -> None:
        if not rate > 0:
            raise ValueError(f"rate must be positive, not {rate}")
        if clock_hz is not None and not clock_hz > 0:
            raise ValueError(f"clock rate must be positive, not {clock_hz}")
        if topics is not None:
            reader.require(topics)
        super().__init__(node_name, **node_kwargs)
        self.reader = reader
        self.rate = rate
        self.loop = loop
        self.topics = list(topics) if topics is not None else sorted(reader.topics)
        self.clock_hz = clock_hz
        self.publishers_by_topic = {
            name: self.create_publisher(message_class(reader.topics[name].type), name,
                                        playback_qos(reader.topics[name].offered_qos, depth))
            for name in self.topics}
        self.clock_publisher = None
        if clock_hz is not None:
            from rosgraph_msgs.msg import Clock

            self._clock_msg = Clock()
            self.clock_publisher = self.create_publisher(Clock, CLOCK, qos(CLOCK_QOS))

    def matched(self) -> bool:
        """Whether every publisher has at least one subscription."""
        return all(p.get_subscription_count() > 0 for p in self.publishers_by_topic.values())

    def run(self, stop: threading.Event | None = None) -> PlayStats:
        """Replay (once, or until ``stop`` with ``loop``); returns when done or stopped.

        :raises BagError: (strict reader) where the bag is corrupt or truncated.
        """
        stop = stop if stop is not None else threading.Event()
        stats = PlayStats(published=dict.fromkeys(self.topics, 0))
        start = time.monotonic()
        selected = None if len(self.topics) == len(self.reader.topics) else self.topics
        while not stop.is_set():
            t0_bag: int | None = None
            t0_wall = 0.0
            next_tick = time.monotonic()
            for m in self.reader.raw_messages(selected):
                if t0_bag is None:
                    t0_bag, t0_wall = m.log_time, time.monotonic()
                    next_tick = t0_wall
                due = t0_wall + (m.log_time - t0_bag) * 1e-9 / self.rate
                next_tick = self._wait(due, next_tick, t0_wall, t0_bag, stop, stats)
                if stop.is_set():
                    break
                self.publishers_by_topic[m.topic].publish(m.data)  # raw CDR: publish_raw
                stats.published[m.topic] += 1
            stats.loops += 1
            if not self.loop or t0_bag is None:
                break
        stats.duration = time.monotonic() - start
        stats.problems = [str(p) for p in self.reader.problems]
        return stats

    def _wait(self, due: float, next_tick: float, t0_wall: float, t0_bag: int,
              stop: threading.Event, stats: PlayStats) -> float:
        """Sleep until ``due`` (steady clock [s]), publishing the /clock ticks that fall due."""
        while True:
            now = time.monotonic()
            if self.clock_publisher is not None and self.clock_hz is not None:
                while next_tick <= now:
                    bag_ns = t0_bag + int((next_tick - t0_wall) * self.rate * 1e9)
                    self._clock_msg.clock.sec, self._clock_msg.clock.nanosec = divmod(
                        bag_ns, 1_000_000_000)
                    self.clock_publisher.publish(self._clock_msg)
                    stats.clock_ticks += 1
                    next_tick += 1.0 / self.clock_hz
                wake = min(due, next_tick)
            else:
                wake = due
            if now >= due:
                return next_tick
            if stop.wait(wake - now):
                return next_tick


def run_play(bag: str | Path, *, rate: float = 1.0, loop: bool = False,
             topics: Sequence[str] | None = None, clock_hz: float | None = None,
             delay: float = 0.0, strict: bool = False,
             on_problem: Callable[[BagError], None] | None = None,
             stop: threading.Event | None = None) -> PlayStats:
    """Open ``bag`` and replay it until done, ``stop`` is set, or SIGINT/SIGTERM.

    :param delay: [s] wait after creating the publishers (for subscribers to match).
    :param strict: stop at the first problem of the bag (else report it and go on).
    :raises BagError: if the bag cannot be opened (or, strict, is damaged).
    """
    from rclpy.signals import SignalHandlerOptions

    from exo_core.shutdown import StopOnSignals

    stop = stop if stop is not None else threading.Event()
    with BagReader(bag, strict=strict, on_problem=on_problem) as reader:
        context = rclpy.Context()
        # The handlers stay until the context is down: its shutdown calls back into
        # Python, where a KeyboardInterrupt of a second signal would abort.
        with StopOnSignals(stop, armed=True):
            rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
            try:
                player = Player(reader, rate=rate, loop=loop, topics=topics,
                                clock_hz=clock_hz, context=context)
                try:
                    if delay > 0:
                        stop.wait(delay)
                    return player.run(stop)
                finally:
                    player.destroy_node()
            finally:
                rclpy.try_shutdown(context=context)
