"""Writing rosbag2 bags (MCAP storage): :class:`BagWriter`, on mcap's ``Writer``.

A bag is what ``ros2 bag record -s mcap`` (rosbag2 Jazzy) writes: a directory
``DIR/`` holding ``metadata.yaml`` (rosbag2 metadata version 9) and
``DIR/DIR_0.mcap``, an MCAP file with profile ``ros2``, one ``ros2msg`` schema
per message type (:func:`~exo_bag.definitions.message_definition`), one ``cdr``
channel per topic with ``offered_qos_profiles`` (YAML) and ``topic_type_hash``
metadata, and the ``rosbag2`` metadata record at the end. So ``ros2 bag play DIR``,
Foxglove, ``rosbags`` and ``mcap-ros2-support`` open it.

Robustness: messages go into chunks of at most ``chunk_size`` bytes, and a chunk
is also closed every ``flush_period`` seconds; every chunk reaches the file in one
unbuffered ``write`` (with its CRC), and ``metadata.yaml`` is rewritten (atomically)
then, so a killed recording leaves a bag whose whole chunks stay readable
(:class:`~exo_bag.reader.BagReader`, and readers that fall back to a linear scan, as
rosbag2's MCAP plugin does).

Times are nanoseconds since the Unix epoch (the recorder's system clock).
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

import yaml
from mcap.writer import CompressionType, Writer

from .definitions import cdr_bytes, message_definition, type_description_hash, type_name_of
from .errors import BagError, TypeMismatchError
from .qos import INFINITE_NS, QosDict, qos_to_dict

ROSBAG2_VERSION = 9  # rosbag2 Jazzy's metadata version
STORAGE_ID = "mcap"
PROFILE = "ros2"
DEFAULT_CHUNK_SIZE = 768 * 1024  # [bytes] rosbag2_storage_mcap's default (mcap::McapWriterOptions)
DEFAULT_FLUSH_PERIOD = 1.0  # [s] longest time a message waits in an open chunk

try:
    _SafeDumper: Any = yaml.CSafeDumper
    SafeLoader: Any = yaml.CSafeLoader  # the reader's too
except AttributeError:  # pragma: no cover - PyYAML without libyaml
    _SafeDumper, SafeLoader = yaml.SafeDumper, yaml.SafeLoader


def _library() -> str:
    """The MCAP header's ``library``: this package's and mcap's versions."""
    from importlib.metadata import PackageNotFoundError, version

    def v(name: str) -> str:
        try:
            return version(name)
        except PackageNotFoundError:
            return "unknown"
    return f"exo_bag {v('exo_bag')}; mcap-python {v('mcap')}"


def dump_yaml(data: Any) -> str:
    """YAML as rosbag2 writes it (block style, keys in insertion order)."""
    return yaml.dump(data, Dumper=_SafeDumper, default_flow_style=False, sort_keys=False)


class _UnbufferedFile:
    """The file the MCAP writer writes to: every ``write`` (a whole chunk, its message index,
    a header) goes to the OS at once, so a killed process loses at most the open chunk."""

    def __init__(self, path: Path) -> None:
        self._file = open(path, "xb", buffering=0)  # noqa: SIM115 - closed by close()

    def write(self, data: bytes) -> int:
        view = memoryview(data)
        while view:  # a raw write may be partial
            view = view[self._file.write(view):]
        return len(data)

    def tell(self) -> int:
        return self._file.tell()

    def flush(self) -> None:
        pass

    def close(self) -> None:
        self._file.close()


@dataclass
class _Topic:
    name: str
    type: str
    channel: int
    offered_qos: list[QosDict]
    type_hash: str
    count: int = 0


class BagWriter:
    """Write a rosbag2 bag (MCAP storage) into a new directory. A context manager.

    :param path: the bag directory; must not exist (or be empty). The MCAP file is
        ``path/<name>_0.mcap``, as rosbag2 names it.
    :param chunk_size: [bytes] a chunk is closed when it grows past this.
    :param flush_period: [s] a chunk is also closed (and ``metadata.yaml`` rewritten) when
        its first message is this old, so a kill loses at most about this much.
    :param compression: ``"none"`` (rosbag2's default), ``"zstd"`` or ``"lz4"`` chunks.
    :param custom_data: ``custom_data`` of ``metadata.yaml`` (strings).
    :raises BagError: for a chunk size, flush period or compression that is not valid
        (here); when opened, if the directory exists and is not empty, or cannot be created.

    Thread-safe: the recorder adds topics from its executor and writes from a thread.
    """

    def __init__(self, path: str | os.PathLike[str], *, chunk_size: int = DEFAULT_CHUNK_SIZE,
                 flush_period: float = DEFAULT_FLUSH_PERIOD, compression: str = "none",
                 custom_data: Mapping[str, str] | None = None) -> None:
        self.path = Path(path)
        self.mcap_path = self.path / f"{self.path.name}_0.mcap"
        self.metadata_path = self.path / "metadata.yaml"
        if chunk_size <= 0 or flush_period <= 0:
            raise BagError(self.path, "chunk_size and flush_period must be positive")
        if compression not in ("none", "zstd", "lz4"):
            raise BagError(self.path, f"unknown chunk compression {compression!r}")
        self.chunk_size = chunk_size
        self.flush_period = flush_period
        self.compression = compression
        self.custom_data = dict(custom_data or {})
        self.topics: dict[str, _Topic] = {}
        self._by_channel: dict[int, _Topic] = {}
        self._schemas: dict[str, int] = {}
        self._lock = threading.RLock()
        self._writer: Any = None
        self._file: _UnbufferedFile | None = None
        self._start = INFINITE_NS  # [ns] earliest log time
        self._end = 0  # [ns] latest log time
        self._flushed: dict[str, int] = {}  # message counts in closed chunks, per topic
        self._chunk_opened: float | None = None  # [s] monotonic time of the open chunk's first
        self._closed = False

    # context manager
    def __enter__(self) -> BagWriter:
        self.open()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()  # even after an error: what was written stays a complete, readable bag

    def open(self) -> None:
        """Create the directory, start the MCAP file and write a first ``metadata.yaml``.

        :raises BagError: if the directory is not new or empty, or on an OS error.
        """
        if self.path.exists() and (not self.path.is_dir() or any(self.path.iterdir())):
            raise BagError(self.path, "exists already and is not an empty directory "
                           "(a bag is never overwritten)")
        try:
            self.path.mkdir(parents=True, exist_ok=True)
            self._file = _UnbufferedFile(self.mcap_path)
        except OSError as exc:
            raise BagError(self.path, f"cannot create the bag: {exc.strerror or exc}") from None
        compression = {"none": CompressionType.NONE, "zstd": CompressionType.ZSTD,
                       "lz4": CompressionType.LZ4}[self.compression]
        # CRCs on (rosbag2 turns chunk CRCs off): they are what detects a corrupt chunk.
        self._writer = Writer(self._file, chunk_size=self.chunk_size, compression=compression,
                              enable_crcs=True)
        self._writer.start(profile=PROFILE, library=_library())
        self._write_metadata()

    def add_topic(self, name: str, type_name: str, offered_qos: Sequence[Any] = (), *,
                  type_hash: str | None = None) -> int:
        """Register a topic (once; a second call with the same type returns its channel).

        :param offered_qos: the publishers' offered profiles (rclpy ``QoSProfile`` or
            dicts as :func:`qos_to_dict` makes them), recorded for playback.
        :param type_hash: RIHS01 hash (default: from the installed type description).
        :returns: the MCAP channel id to pass to :meth:`write`.
        :raises TypeMismatchError: if the topic is registered with another type.
        :raises DefinitionNotFoundError: if the type's definition is not installed.
        """
        with self._lock:
            self._check_open()
            if name in self.topics:
                topic = self.topics[name]
                if topic.type != type_name:
                    raise TypeMismatchError(self.mcap_path, f"topic {name} is recorded as "
                                            f"{topic.type}, not {type_name}")
                return topic.channel
            qos = [q if isinstance(q, dict) else qos_to_dict(q) for q in offered_qos]
            if type_name not in self._schemas:
                encoding, text = message_definition(type_name)
                self._schemas[type_name] = self._writer.register_schema(
                    name=type_name, encoding=encoding, data=text.encode("utf-8"))
            digest = type_description_hash(type_name) if type_hash is None else type_hash
            channel = self._writer.register_channel(
                topic=name, message_encoding="cdr", schema_id=self._schemas[type_name],
                metadata={"offered_qos_profiles": dump_yaml(qos).rstrip("\n"),  # as yaml-cpp
                          "topic_type_hash": digest})
            topic = _Topic(name, type_name, channel, qos, digest)
            self.topics[name] = topic
            self._by_channel[channel] = topic
            self._flushed[name] = 0
            self._write_metadata()  # a killed recording still lists its topics
            return channel

    def write(self, channel: int, log_time: int, data: bytes,
              publish_time: int | None = None) -> None:
        """Append one serialised (CDR) message.

        :param channel: from :meth:`add_topic`.
        :param log_time: [ns] receive time (the bag's timeline).
        :param publish_time: [ns] send time if known (default: ``log_time``).
        :raises BagError: if the bag is closed or the channel unknown.
        """
        with self._lock:
            topic = self._by_channel.get(channel)
            if topic is None or self._closed or self._writer is None:
                raise BagError(self.mcap_path, f"cannot write to channel {channel}: "
                               + ("the bag is closed" if self._closed else "unknown channel"))
            now = time.monotonic()
            if self._chunk_opened is None:
                self._chunk_opened = now
            self._writer.add_message(channel_id=channel, log_time=log_time, data=data,
                                     publish_time=log_time if publish_time is None
                                     else publish_time)
            topic.count += 1
            self._start = min(self._start, log_time)
            self._end = max(self._end, log_time)
            if now - self._chunk_opened >= self.flush_period:
                self._flush_locked()

    def write_message(self, topic: str, msg: Any, log_time: int) -> None:
        """Serialise ``msg`` (:func:`cdr_bytes`) and :meth:`write` it (registering the
        topic on first use). For tools and tests; the recorder writes the received bytes.

        :param log_time: [ns]
        :raises TypeMismatchError: if the topic is registered with another type.
        :raises DefinitionNotFoundError: if the type's definition is not installed.
        """
        channel = self.add_topic(topic, type_name_of(type(msg)))
        self.write(channel, log_time, cdr_bytes(msg))

    def flush(self) -> None:
        """Close the open chunk (if any) and rewrite ``metadata.yaml``."""
        with self._lock:
            if self._writer is not None and not self._closed:
                self._flush_locked()

    def flush_if_due(self) -> None:
        """:meth:`flush` if the open chunk's first message is ``flush_period`` old."""
        with self._lock:
            if (self._chunk_opened is not None
                    and time.monotonic() - self._chunk_opened >= self.flush_period):
                self._flush_locked()

    def _flush_locked(self) -> None:
        self._writer.flush()
        self._chunk_opened = None
        self._flushed = {name: t.count for name, t in self.topics.items()}
        self._write_metadata()

    def close(self) -> None:
        """Close the last chunk, write the summary (indexes, statistics) and the final
        ``metadata.yaml``. Idempotent."""
        with self._lock:
            if self._closed or self._writer is None:
                self._closed = True
                return
            self._closed = True
            try:
                self._flushed = {name: t.count for name, t in self.topics.items()}
                info = self._metadata()["rosbag2_bagfile_information"]
                # The 'rosbag2' metadata record, as rosbag2's MCAP plugin writes at the end.
                self._writer.add_metadata("rosbag2", {"serialized_metadata": dump_yaml(info)})
                self._writer.finish()
            finally:
                if self._file is not None:
                    self._file.close()
                self._write_metadata()

    @property
    def message_count(self) -> int:
        """Messages written so far."""
        return sum(t.count for t in self.topics.values())

    def _check_open(self) -> None:
        if self._writer is None or self._closed:
            raise BagError(self.path, "the bag is not open")

    def _metadata(self) -> dict[str, Any]:
        count = sum(self._flushed.values())
        start = self._start if count else 0
        duration = self._end - self._start if count else 0
        relative = self.mcap_path.name
        return {"rosbag2_bagfile_information": {
            "version": ROSBAG2_VERSION,
            "storage_identifier": STORAGE_ID,
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": count,
            "topics_with_message_count": [
                {"topic_metadata": {"name": t.name, "type": t.type,
                                    "serialization_format": "cdr",
                                    "offered_qos_profiles": t.offered_qos,
                                    "type_description_hash": t.type_hash},
                 "message_count": self._flushed.get(t.name, 0)}
                for t in self.topics.values()],
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [relative],
            "files": [{"path": relative,
                       "starting_time": {"nanoseconds_since_epoch": start},
                       "duration": {"nanoseconds": duration},
                       "message_count": count}],
            "custom_data": self.custom_data or None,
            "ros_distro": os.environ.get("ROS_DISTRO", "jazzy"),
        }}

    def _write_metadata(self) -> None:
        # Atomic replace: a kill never leaves a half-written metadata.yaml.
        tmp = self.metadata_path.with_suffix(".yaml.tmp")
        tmp.write_text(dump_yaml(self._metadata()), encoding="utf-8")
        os.replace(tmp, self.metadata_path)
