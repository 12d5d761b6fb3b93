"""rosbag2-compatible MCAP bags: :class:`BagWriter`, :class:`BagReader`, :func:`recover_bag`.

A bag is what ``ros2 bag record -s mcap`` (rosbag2 Jazzy) writes: a directory
``DIR/`` holding ``metadata.yaml`` (rosbag2 metadata version 9) and
``DIR/DIR_0.mcap``, an MCAP file with profile ``ros2``, one ``ros2msg`` schema
per message type (the full ``.msg`` text and its dependencies, concatenated
with ``====...`` / ``MSG: pkg/Type`` lines exactly as rosbag2's
``LocalMessageDefinitionSource`` builds it from the installed packages), one
``cdr`` channel per topic with ``offered_qos_profiles`` (YAML) and
``topic_type_hash`` metadata, and the ``rosbag2`` metadata record at the end.
So ``ros2 bag play DIR``, Foxglove, ``rosbags`` and ``mcap-ros2-support`` open it.

Robustness: messages go into chunks of at most ``chunk_size`` bytes, and a
chunk is also closed every ``flush_period`` seconds; every chunk reaches the
file in one unbuffered ``write``, and ``metadata.yaml`` is rewritten (atomically)
then, so a killed recording leaves a bag whose whole chunks stay readable by
:class:`BagReader` (and by readers that fall back to a linear scan, as
rosbag2's MCAP plugin does). :func:`recover_bag` rewrites such a bag into a
complete one for the readers that need the MCAP summary (``rosbags``).

Times are nanoseconds since the Unix epoch (the recorder's system clock).
"""

from __future__ import annotations

import importlib
import json
import mmap
import os
import re
import struct
import sys
import threading
import time
import zlib
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from contextlib import suppress
from dataclasses import dataclass, field
from pathlib import Path, PurePath
from types import TracebackType
from typing import Any, NamedTuple

import yaml

ROSBAG2_VERSION = 9  # rosbag2 Jazzy's metadata version
STORAGE_ID = "mcap"
PROFILE = "ros2"
MAGIC = b"\x89MCAP0\r\n"
DEFAULT_CHUNK_SIZE = 768 * 1024  # [bytes] rosbag2_storage_mcap's default (mcap::McapWriterOptions)
DEFAULT_FLUSH_PERIOD = 1.0  # [s] longest time a message waits in an open chunk
SEPARATOR = "=" * 80 + "\n"  # between the definitions of a schema (rosbag2, mcap ros2 profile)
INFINITE_NS = 2**63 - 1  # RMW_DURATION_INFINITE [ns]

try:
    _SafeDumper: Any = yaml.CSafeDumper
    _SafeLoader: Any = yaml.CSafeLoader
except AttributeError:  # pragma: no cover - PyYAML without libyaml
    _SafeDumper, _SafeLoader = yaml.SafeDumper, yaml.SafeLoader


def _library() -> str:
    from importlib.metadata import PackageNotFoundError, version

    def v(name: str) -> str:
        try:
            return version(name)
        except PackageNotFoundError:
            return "unknown"
    return f"exo_tools {v('exo_tools')}; mcap-python {v('mcap')}"


# --- errors -------------------------------------------------------------------------------------


class BagError(Exception):
    """A bag cannot be written or read as asked. The message names the file.

    :param path: the file or directory concerned.
    """

    def __init__(self, path: str | os.PathLike[str], what: str) -> None:
        self.path = Path(path)
        self.what = what
        super().__init__(f"{self.path}: {what}")


class BagNotFoundError(BagError):
    """The bag directory, or an MCAP file it lists, does not exist."""


class MetadataError(BagError):
    """``metadata.yaml`` is missing, not YAML, or not rosbag2 metadata this reader knows."""


class CorruptBagError(BagError):
    """The MCAP data is not valid: bad magic, a malformed record, a checksum mismatch,
    or a payload that does not deserialise."""


class TruncatedBagError(CorruptBagError):
    """The MCAP file ends early (a killed recording or a cut copy): only whole chunks are read."""


class MissingTopicsError(BagError):
    """Topics asked for are not in the bag."""


class TypeMismatchError(BagError):
    """A topic's message type is not the one expected (or metadata and MCAP disagree)."""


class DefinitionNotFoundError(BagError):
    """No ``.msg``/``.idl`` definition (or no Python class) is installed for a message type."""


# --- message definitions (rosbag2's LocalMessageDefinitionSource) -------------------------------

# Field types of a .msg ("foo_msgs/Bar" in "foo_msgs/Bar[] bar"), rosbag2's regex verbatim.
_MSG_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_IDL_INCLUDE = re.compile(r'(?:^|\n)#include\s+(?:"|<)([a-zA-Z0-9_/]+)\.idl(?:"|>)')
_PRIMITIVES = frozenset({"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16",
                         "uint16", "int32", "uint32", "int64", "uint64", "string"})
_NAME = r"[a-zA-Z][a-zA-Z0-9_]*"
_TYPE_NAME = re.compile(rf"^({_NAME})/(?:({_NAME})/)?({_NAME})$")


def _prefixes() -> list[Path]:
    """Install prefixes to look for ``share/<pkg>/``: ``AMENT_PREFIX_PATH``, then the venv
    (the PyPI ROS wheels install their share/ there and set no AMENT_PREFIX_PATH)."""
    paths = [Path(p) for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    out: list[Path] = []
    for p in [*paths, Path(sys.prefix)]:
        if p not in out:
            out.append(p)
    return out


def _split_type(type_name: str) -> tuple[str, str, str]:
    """``pkg/msg/Name`` or ``pkg/Name`` -> (pkg, namespace, Name).

    :raises DefinitionNotFoundError: for a malformed name.
    """
    match = _TYPE_NAME.match(type_name)
    if match is None:
        raise DefinitionNotFoundError(type_name, "not a ROS 2 message type name (pkg/msg/Type)")
    return match[1], match[2] or "msg", match[3]


def _interface_file(type_name: str, ext: str) -> Path | None:
    package, namespace, name = _split_type(type_name)
    for prefix in _prefixes():
        candidate = prefix / "share" / package / namespace / f"{name}{ext}"
        if candidate.is_file():
            return candidate
    return None


def message_definition(type_name: str) -> tuple[str, str]:
    """The schema of ``type_name`` as rosbag2 Jazzy records it: ``(encoding, text)``.

    ``ros2msg``: the type's ``.msg`` text, then for each dependency (depth first,
    each once, in sorted order per file) ``"\\n" + "="*80 + "\\nMSG: pkg/Type\\n"`` and
    its text. Types without a ``.msg`` fall back to ``ros2idl`` (``IDL: `` lines).

    :raises DefinitionNotFoundError: when the definition files are not installed.
    """
    def load(identifier: str, ext: str) -> tuple[str, list[str]]:
        path = _interface_file(identifier, ext)
        if path is None:
            raise DefinitionNotFoundError(identifier, f"no {ext} definition installed under "
                                          f"{', '.join(str(p / 'share') for p in _prefixes())}")
        text = path.read_text(encoding="utf-8")
        package = _split_type(identifier)[0]
        if ext == ".msg":
            deps = set()
            for match in _MSG_FIELD_TYPE.finditer(text):
                dep = match[1]
                if dep not in _PRIMITIVES:
                    deps.add(dep if "/" in dep else f"{package}/{dep}")
        else:
            deps = {m[1] for m in _IDL_INCLUDE.finditer(text)}
        return text, sorted(deps)  # std::set<std::string> order

    def full_text(ext: str, tag: str) -> str:
        seen: set[str] = set()

        def append(identifier: str, depth: int) -> str:
            if depth <= 0:
                raise DefinitionNotFoundError(type_name, "definition nests too deeply")
            text, deps = load(identifier, ext)
            for dep in deps:
                if dep not in seen:
                    seen.add(dep)
                    text += "\n" + SEPARATOR + f"{tag}: {dep}\n" + append(dep, depth - 1)
            return text
        return append(type_name, 50)

    try:
        return "ros2msg", full_text(".msg", "MSG")
    except DefinitionNotFoundError:
        if _interface_file(type_name, ".idl") is None:
            raise
        return "ros2idl", SEPARATOR + f"IDL: {type_name}\n" + full_text(".idl", "IDL")


def type_description_hash(type_name: str) -> str:
    """The type's RIHS01 hash from its installed ``.json`` type description ('' if none)."""
    path = _interface_file(type_name, ".json")
    if path is None:
        return ""
    with suppress(ValueError, KeyError, TypeError):
        for entry in json.loads(path.read_text(encoding="utf-8"))["type_hashes"]:
            if entry["type_name"] == type_name:
                return str(entry["hash_string"])
    return ""


def message_class(type_name: str) -> type:
    """The Python class of ``pkg/msg/Type`` (imported from ``pkg.msg``).

    :raises DefinitionNotFoundError: when it is not installed.
    """
    package, namespace, name = _split_type(type_name)
    try:
        return getattr(importlib.import_module(f"{package}.{namespace}"), name)
    except (ImportError, AttributeError) as exc:
        raise DefinitionNotFoundError(type_name, f"no Python message class ({exc})") from None


def type_name_of(cls: type) -> str:
    """``sensor_msgs/msg/JointState`` for the class ``sensor_msgs.msg.JointState``."""
    parts = cls.__module__.split(".")
    return f"{parts[0]}/{parts[1]}/{cls.__name__}" if len(parts) >= 2 else cls.__name__


_ENCODERS: dict[str, Callable[[Any], bytes]] = {}


def cdr_bytes(msg: Any) -> bytes:
    """``msg`` (an rclpy message) as the CDR bytes a publisher puts on the wire.

    Not ``rclpy.serialization.serialize_message``: in this rclpy wheel its buffer has
    uninitialised padding and 8 stray bytes at the end, which strict readers
    (``rosbags``) refuse. mcap-ros2-support's encoder, built from the installed
    definition, gives the exact wire bytes (checked against a raw subscription).

    :raises DefinitionNotFoundError: if the type's definition is not installed.
    """
    from mcap_ros2._dynamic import serialize_dynamic  # what mcap_ros2.writer uses

    type_name = type_name_of(type(msg))
    encoder = _ENCODERS.get(type_name)
    if encoder is None:
        encoding, text = message_definition(type_name)
        if encoding != "ros2msg":
            raise DefinitionNotFoundError(type_name, "no .msg definition to encode it with")
        encoder = _ENCODERS[type_name] = serialize_dynamic(type_name, text)[type_name]
    return encoder(msg)


# --- QoS profiles as rosbag2 v9 writes them -----------------------------------------------------

QosDict = dict[str, Any]


def _duration_dict(ns: int) -> dict[str, int]:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def qos_to_dict(profile: Any) -> QosDict:
    """An rclpy ``QoSProfile`` as one entry of rosbag2 v9 ``offered_qos_profiles``
    (policy names lower case, durations as ``{sec, nsec}``; infinite = 9223372036 s
    854775807 ns, as the RMW reports it)."""
    return {
        "history": profile.history.name.lower(),
        "depth": int(profile.depth),
        "reliability": profile.reliability.name.lower(),
        "durability": profile.durability.name.lower(),
        "deadline": _duration_dict(profile.deadline.nanoseconds),
        "lifespan": _duration_dict(profile.lifespan.nanoseconds),
        "liveliness": profile.liveliness.name.lower(),
        "liveliness_lease_duration": _duration_dict(profile.liveliness_lease_duration.nanoseconds),
        "avoid_ros_namespace_conventions": bool(profile.avoid_ros_namespace_conventions),
    }


def playback_qos(offered: Sequence[QosDict], depth: int = 10) -> Any:
    """The QoS to republish a topic with (rosbag2's ``adapt_offer_to_recorded_offers``): the
    recorded offer if all publishers offered the same reliability/durability/liveliness,
    with ``KEEP_LAST(depth)``; otherwise the default (reliable, volatile). Infinite
    durations are left unspecified (what an infinite offer means anyway)."""
    from rclpy.duration import Duration
    from rclpy.qos import DurabilityPolicy, LivelinessPolicy, QoSProfile, ReliabilityPolicy

    profile = QoSProfile(depth=depth)
    keys = ("reliability", "durability", "deadline", "liveliness", "liveliness_lease_duration")
    if not offered or any({k: p.get(k) for k in keys} != {k: offered[0].get(k) for k in keys}
                          for p in offered):
        return profile
    first = offered[0]
    with suppress(KeyError, AttributeError, TypeError):
        profile.reliability = ReliabilityPolicy[str(first["reliability"]).upper()]
    with suppress(KeyError, AttributeError, TypeError):
        profile.durability = DurabilityPolicy[str(first["durability"]).upper()]
    with suppress(KeyError, AttributeError, TypeError):
        profile.liveliness = LivelinessPolicy[str(first["liveliness"]).upper()]
    for name in ("deadline", "lifespan", "liveliness_lease_duration"):
        with suppress(KeyError, TypeError):
            ns = int(first[name]["sec"]) * 1_000_000_000 + int(first[name]["nsec"])
            if 0 < ns < INFINITE_NS:
                setattr(profile, name, Duration(nanoseconds=ns))
    for name, policy in (("reliability", ReliabilityPolicy), ("durability", DurabilityPolicy),
                         ("liveliness", LivelinessPolicy)):
        if getattr(profile, name) in (policy.UNKNOWN, policy.BEST_AVAILABLE):
            setattr(profile, name, policy.SYSTEM_DEFAULT)  # not valid for a publisher
    return profile


def _dump_yaml(data: Any) -> str:
    return yaml.dump(data, Dumper=_SafeDumper, default_flow_style=False, sort_keys=False)


# --- writing ------------------------------------------------------------------------------------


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
    :raises BagError: if the directory exists and is not empty, or cannot be created.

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
        from mcap.writer import CompressionType, Writer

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
                metadata={"offered_qos_profiles": _dump_yaml(qos).rstrip("\n"),  # as yaml-cpp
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
                self._writer.add_metadata("rosbag2", {"serialized_metadata": _dump_yaml(info)})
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
        tmp.write_text(_dump_yaml(self._metadata()), encoding="utf-8")
        os.replace(tmp, self.metadata_path)


# --- reading ------------------------------------------------------------------------------------


class RawMessage(NamedTuple):
    """One recorded message: topic, type name, receive time [ns], CDR bytes, send time [ns]."""

    topic: str
    type: str
    log_time: int
    data: bytes
    publish_time: int


@dataclass
class TopicInfo:
    """A topic of a bag: name, type, message count, recorded QoS, schema."""

    name: str
    type: str
    message_count: int = 0
    offered_qos: list[QosDict] = field(default_factory=list)
    type_hash: str = ""
    encoding: str = ""
    definition: str = ""


_OPCODES = {0x01: "Header", 0x02: "Footer", 0x03: "Schema", 0x04: "Channel", 0x05: "Message",
            0x06: "Chunk", 0x07: "MessageIndex", 0x08: "ChunkIndex", 0x09: "Attachment",
            0x0A: "AttachmentIndex", 0x0B: "Statistics", 0x0C: "Metadata",
            0x0D: "MetadataIndex", 0x0E: "SummaryOffset", 0x0F: "DataEnd"}
_FOOTER_LEN = 9 + 20 + len(MAGIC)  # footer record + closing magic [bytes]


class _Channel(NamedTuple):
    topic: str
    schema_id: int
    encoding: str
    metadata: dict[str, str]


class _Schema(NamedTuple):
    name: str
    encoding: str
    data: str


class _Cursor:
    """Little-endian MCAP fields out of a record body (raises ``struct.error``/``ValueError``)."""

    __slots__ = ("buf", "pos")

    def __init__(self, buf: memoryview) -> None:
        self.buf, self.pos = buf, 0

    def u16(self) -> int:
        (v,) = struct.unpack_from("<H", self.buf, self.pos)
        self.pos += 2
        return int(v)

    def u32(self) -> int:
        (v,) = struct.unpack_from("<I", self.buf, self.pos)
        self.pos += 4
        return int(v)

    def u64(self) -> int:
        (v,) = struct.unpack_from("<Q", self.buf, self.pos)
        self.pos += 8
        return int(v)

    def take(self, n: int) -> memoryview:
        if self.pos + n > len(self.buf):
            raise ValueError(f"field of {n} bytes overruns its record")
        out = self.buf[self.pos:self.pos + n]
        self.pos += n
        return out

    def string(self) -> str:
        return bytes(self.take(self.u32())).decode("utf-8")

    def string_map(self) -> dict[str, str]:
        sub = _Cursor(self.take(self.u32()))
        out = {}
        while sub.pos < len(sub.buf):
            key = sub.string()
            out[key] = sub.string()
        return out


def _decompress(compression: str, data: memoryview, size: int) -> bytes:
    if compression == "":
        return bytes(data)
    if compression == "zstd":
        import zstandard

        return bytes(zstandard.ZstdDecompressor().decompress(bytes(data), max_output_size=size))
    if compression == "lz4":
        import lz4.frame

        return bytes(lz4.frame.decompress(bytes(data)))
    raise ValueError(f"unsupported chunk compression {compression!r}")


class _McapFile:
    """One MCAP file, scanned linearly (as rosbag2's reader does without a summary).

    ``scan()`` yields ``(log_time, channel_id, data, publish_time)`` for the messages of
    every readable chunk, and the problems met as :class:`BagError` instances; it stops at
    the first record it cannot frame (a truncated or corrupt length).
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self.schemas: dict[int, _Schema] = {}
        self.channels: dict[int, _Channel] = {}
        self.counts: dict[int, int] = {}
        self.complete = False  # footer and closing magic present
        self.profile = ""
        self.library = ""
        try:
            self._fd = open(path, "rb")  # noqa: SIM115 - closed by close()
        except FileNotFoundError:
            raise BagNotFoundError(path, "the MCAP file does not exist") from None
        except OSError as exc:
            raise BagError(path, f"cannot open: {exc.strerror or exc}") from None
        self.size = os.fstat(self._fd.fileno()).st_size
        if self.size < len(MAGIC) + 9:
            head = self._fd.read(len(MAGIC))
            self._fd.close()
            raise (TruncatedBagError(path, f"only {self.size} bytes: not even an MCAP header")
                   if MAGIC.startswith(head) else
                   CorruptBagError(path, "not an MCAP file (bad magic at byte 0)"))
        self._map = mmap.mmap(self._fd.fileno(), 0, access=mmap.ACCESS_READ)
        self.buf = memoryview(self._map)
        if bytes(self.buf[:8]) != MAGIC:
            self.close()
            raise CorruptBagError(path, "not an MCAP file (bad magic at byte 0)")
        if self.buf[8] != 0x01:
            self.close()
            raise CorruptBagError(path, "no MCAP Header record after the magic (byte 8)")
        try:
            body = self._frame(8)[1]
            cur = _Cursor(body)
            self.profile, self.library = cur.string(), cur.string()
        except (ValueError, struct.error, UnicodeDecodeError) as exc:
            self.close()
            raise CorruptBagError(path, f"unreadable MCAP Header record: {exc}") from None
        self.data_start = 8 + 9 + len(body)
        self.complete = bytes(self.buf[self.size - len(MAGIC):]) == MAGIC and \
            self.buf[self.size - _FOOTER_LEN] == 0x02

    def close(self) -> None:
        with suppress(Exception):
            self.buf.release()
        with suppress(Exception):
            self._map.close()
        with suppress(Exception):
            self._fd.close()

    def _frame(self, pos: int) -> tuple[int, memoryview]:
        """(opcode, body) of the record at ``pos``; ValueError when it does not fit the file."""
        if pos + 9 > self.size:
            raise ValueError("record header")
        op = self.buf[pos]
        (length,) = struct.unpack_from("<Q", self.buf, pos + 1)
        if pos + 9 + length > self.size:
            raise ValueError(f"{length}-byte record")
        return op, self.buf[pos + 9:pos + 9 + length]

    def read_summary(self) -> bool:
        """Schemas, channels and per-channel counts from the summary section.

        :returns: False if the file has no (readable) summary with statistics.
        """
        try:
            cur = _Cursor(self.buf[self.size - _FOOTER_LEN + 9:self.size - len(MAGIC)])
            summary_start = cur.u64()
            if not self.data_start <= summary_start < self.size - _FOOTER_LEN:
                return False
            pos, stats = summary_start, False
            while pos < self.size - _FOOTER_LEN:
                op, body = self._frame(pos)
                pos += 9 + len(body)
                if op in (0x03, 0x04):
                    self._record(op, body)
                elif op == 0x0B:
                    c = _Cursor(body)
                    c.take(8 + 2 + 4 * 4 + 8 + 8)
                    sub = _Cursor(c.take(c.u32()))
                    while sub.pos < len(sub.buf):
                        cid = sub.u16()
                        self.counts[cid] = sub.u64()
                    stats = True
            return stats
        except (ValueError, struct.error, UnicodeDecodeError):
            self.schemas.clear()
            self.channels.clear()
            self.counts.clear()
            return False

    def _record(self, op: int, body: memoryview) -> None:
        cur = _Cursor(body)
        if op == 0x03:
            sid = cur.u16()
            name, encoding = cur.string(), cur.string()
            self.schemas[sid] = _Schema(name, encoding, bytes(cur.take(cur.u32())).decode())
        else:
            cid = cur.u16()
            sid = cur.u16()
            topic, encoding = cur.string(), cur.string()
            self.channels[cid] = _Channel(topic, sid, encoding, cur.string_map())

    def scan(self, *, messages: bool = True, validate: bool = True
             ) -> Iterator[tuple[int, int, memoryview, int] | BagError]:
        """Messages (log_time, channel, data, publish_time) in file order (each chunk in
        log-time order) and problems; counts per channel are (re)computed as it goes."""
        self.counts = {}
        pos = self.data_start
        footer = False
        op = None
        while pos < self.size:
            try:
                op, body = self._frame(pos)
            except ValueError as exc:
                what = _OPCODES.get(self.buf[pos], "unknown")
                if self.complete:  # the file has its end: a length field is corrupt
                    yield CorruptBagError(self.path, f"corrupt length of the {what} record at "
                                          f"byte {pos} (a {exc} does not fit the "
                                          f"{self.size}-byte file): the data from there on "
                                          "cannot be framed and is skipped")
                else:
                    yield TruncatedBagError(self.path, f"ends inside a {what} record at byte "
                                            f"{pos} (a {exc} does not fit the {self.size}-byte "
                                            "file): the data from there on is lost, the whole "
                                            "chunks before it are read")
                return
            if op not in _OPCODES:
                yield CorruptBagError(self.path, f"unknown record opcode 0x{op:02x} at byte {pos}:"
                                      " the data from there on cannot be framed and is skipped")
                return
            here, pos = pos, pos + 9 + len(body)
            try:
                if op == 0x06:
                    yield from self._chunk(here, body, messages, validate)
                elif op in (0x03, 0x04):
                    self._record(op, body)
                elif op == 0x05:
                    item = self._message(body)
                    if messages:
                        yield item
                elif op == 0x0F:
                    break  # data end: the summary repeats what was read
            except (ValueError, struct.error, UnicodeDecodeError) as exc:
                yield CorruptBagError(self.path, f"malformed {_OPCODES[op]} record at byte {here}:"
                                      f" {exc}; skipped")
        if op == 0x0F:
            while pos < self.size:  # walk the summary to its footer
                try:
                    op, body = self._frame(pos)
                except ValueError:
                    break
                pos += 9 + len(body)
                if op == 0x02:
                    footer = bytes(self.buf[pos:pos + 8]) == MAGIC
                    break
        if not footer:
            yield TruncatedBagError(self.path, "has no MCAP footer: the recording did not close "
                                    f"(killed?); read up to byte {pos} of {self.size}")

    def _message(self, body: memoryview) -> tuple[int, int, memoryview, int]:
        channel, _, log_time, publish_time = struct.unpack_from("<HIQQ", body, 0)
        self.counts[channel] = self.counts.get(channel, 0) + 1
        return log_time, channel, body[22:], publish_time

    def _chunk(self, here: int, body: memoryview, messages: bool, validate: bool
               ) -> Iterator[tuple[int, int, memoryview, int] | BagError]:
        cur = _Cursor(body)
        cur.u64(), cur.u64()
        size, crc = cur.u64(), cur.u32()
        compression = cur.string()
        try:
            data = _decompress(compression, cur.take(cur.u64()), size)
        except Exception as exc:  # noqa: BLE001 - any decoder error means a corrupt chunk
            yield CorruptBagError(self.path, f"chunk at byte {here} does not decompress "
                                  f"({compression}: {exc}); its messages are skipped")
            return
        if len(data) != size or (validate and crc and zlib.crc32(data) != crc):
            yield CorruptBagError(self.path, f"chunk at byte {here} fails its "
                                  + ("size" if len(data) != size else "CRC") +
                                  " check (corrupt data); its messages are skipped")
            return
        inner = memoryview(data)
        found: list[tuple[int, int, memoryview, int]] = []
        counts = dict(self.counts)
        p = 0
        try:
            while p < len(inner):
                op = inner[p]
                (length,) = struct.unpack_from("<Q", inner, p + 1)
                rec = inner[p + 9:p + 9 + length]
                if len(rec) != length:
                    raise ValueError("a record overruns the chunk")
                if op == 0x05:
                    found.append(self._message(rec))
                elif op in (0x03, 0x04):
                    self._record(op, rec)
                p += 9 + length
        except (ValueError, struct.error, UnicodeDecodeError) as exc:
            self.counts = counts
            yield CorruptBagError(self.path, f"chunk at byte {here} holds a malformed record "
                                  f"({exc}); its messages are skipped")
            return
        if messages:
            found.sort(key=lambda m: m[0])  # stable: file order among equal times
            yield from found


class BagReader:
    """Read a rosbag2 MCAP bag (a directory with ``metadata.yaml``, or one ``.mcap`` file).

    Messages are read by a linear scan of the MCAP data (as rosbag2's reader falls
    back to), so a truncated or partly corrupt file still yields every message of its
    readable chunks. With ``strict`` (the default) the first problem is raised where
    it is met -- after the messages before it were yielded; with ``strict=False`` it is
    appended to :attr:`problems` and reading goes on.

    :param path: the bag directory, or an ``.mcap`` file.
    :raises BagNotFoundError: no such directory, or a listed MCAP file is missing.
    :raises MetadataError: ``metadata.yaml`` missing (strict) or invalid.
    :raises CorruptBagError: a file that is not MCAP at all.
    :raises TypeMismatchError: metadata and MCAP disagree on a topic's type (strict).
    """

    def __init__(self, path: str | os.PathLike[str], *, strict: bool = True,
                 on_problem: Callable[[BagError], None] | None = None) -> None:
        self.path = Path(path)
        self.strict = strict
        self.on_problem = on_problem
        self.problems: list[BagError] = []
        self.metadata: dict[str, Any] = {}
        self.topics: dict[str, TopicInfo] = {}
        self.files: list[_McapFile] = []
        self.metadata_path = self.path / "metadata.yaml"
        self._open()

    def __enter__(self) -> BagReader:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def close(self) -> None:
        """Release the files."""
        for f in self.files:
            f.close()
        self.files = []

    # opening
    def _problem(self, error: BagError) -> None:
        if self.strict:
            raise error
        if all(str(p) != str(error) for p in self.problems):
            self.problems.append(error)
            if self.on_problem is not None:
                self.on_problem(error)

    def _open(self) -> None:
        if not self.path.exists():
            raise BagNotFoundError(self.path, "no such bag (directory or .mcap file)")
        if self.path.is_file():
            paths = [self.path]
        else:
            paths = self._read_metadata()
        try:
            for p in paths:
                self.files.append(_McapFile(p))
            self._index()
        except BaseException:
            self.close()
            raise

    def _read_metadata(self) -> list[Path]:
        if not self.metadata_path.is_file():
            found = sorted(self.path.glob("*.mcap"))
            error = MetadataError(self.metadata_path, "missing: this is not a complete rosbag2 "
                                  "bag" + (f" (the MCAP data in {found[0].name} can be read "
                                           "with strict=False)" if found else ""))
            if self.strict or not found:
                raise error
            self._problem(error)
            return found
        try:
            doc = yaml.load(self.metadata_path.read_text(encoding="utf-8"), Loader=_SafeLoader)
        except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
            raise MetadataError(self.metadata_path,
                                "not readable YAML: " + " ".join(str(exc).split())) from None
        try:
            info = doc["rosbag2_bagfile_information"]
            version = int(info["version"])
            storage = info["storage_identifier"]
            relative = [str(p) for p in info["relative_file_paths"]]
            topics = info.get("topics_with_message_count") or []
            mode = str(info.get("compression_mode") or "").lower()
        except (KeyError, TypeError, ValueError) as exc:
            raise MetadataError(self.metadata_path, f"not rosbag2 metadata (key {exc} missing "
                                "or invalid)") from None
        if version > ROSBAG2_VERSION:
            raise MetadataError(self.metadata_path, f"rosbag2 metadata version {version}; this "
                                f"reader knows versions up to {ROSBAG2_VERSION}")
        if storage != STORAGE_ID:
            raise MetadataError(self.metadata_path, f"storage {storage!r}: only MCAP bags are "
                                "read here")
        if mode not in ("", "none"):
            raise MetadataError(self.metadata_path, f"compression mode {mode!r} is not supported "
                                "(chunk compression is)")
        if not relative:
            raise MetadataError(self.metadata_path, "lists no storage file")
        self.metadata = info
        for entry in topics:
            try:
                meta = entry["topic_metadata"]
                qos = meta.get("offered_qos_profiles") or []
                if isinstance(qos, str):  # versions <= 8: a YAML string
                    qos = yaml.load(qos, Loader=_SafeLoader) or []
                self.topics[meta["name"]] = TopicInfo(
                    meta["name"], meta["type"], int(entry.get("message_count", 0)), list(qos),
                    str(meta.get("type_description_hash", "")))
            except (KeyError, TypeError, ValueError, yaml.YAMLError) as exc:
                raise MetadataError(self.metadata_path, f"invalid topic entry {entry!r}: "
                                    f"{exc}") from None
        paths = [self.path / PurePath(p).name for p in relative]
        for p in paths:
            if not p.is_file():
                raise BagNotFoundError(p, f"listed in {self.metadata_path} but missing")
        return paths

    def _index(self) -> None:
        """Topics, types and counts from the MCAP data (summary, else a scan)."""
        counts: dict[str, int] = {}
        for f in self.files:
            if f.profile != PROFILE:
                self._problem(CorruptBagError(f.path, f"MCAP profile {f.profile!r}, not "
                                              f"{PROFILE!r}: not a ROS 2 bag"))
            if not (f.complete and f.read_summary()):
                # No summary (a killed recording): one scan finds the channels and counts;
                # its problems are raised (strict) when the messages are read.
                for item in f.scan(messages=False):
                    if isinstance(item, BagError) and not self.strict:
                        self._problem(item)
            for cid, ch in f.channels.items():
                schema = f.schemas.get(ch.schema_id)
                type_name = schema.name if schema else ""
                info = self.topics.get(ch.topic)
                if info is None:
                    qos: list[QosDict] = []
                    with suppress(yaml.YAMLError, AttributeError):
                        qos = yaml.load(ch.metadata.get("offered_qos_profiles", ""),
                                        Loader=_SafeLoader) or []
                    info = self.topics[ch.topic] = TopicInfo(
                        ch.topic, type_name, 0, list(qos), ch.metadata.get("topic_type_hash", ""))
                elif schema is not None and info.type != type_name:
                    self._problem(TypeMismatchError(f.path, f"topic {ch.topic} is "
                                                    f"{info.type} in {self.metadata_path.name} "
                                                    f"but {type_name} in the MCAP schema"))
                    info.type = type_name  # the file's schema is what the bytes follow
                if ch.encoding != "cdr":
                    self._problem(CorruptBagError(f.path, f"topic {ch.topic} has message "
                                                  f"encoding {ch.encoding!r}, not 'cdr'"))
                if schema is not None:
                    info.encoding, info.definition = schema.encoding, schema.data
                counts[ch.topic] = counts.get(ch.topic, 0) + f.counts.get(cid, 0)
        for name, info in self.topics.items():
            info.message_count = counts.get(name, 0)  # what the file holds, not what was meant

    # queries
    @property
    def message_count(self) -> int:
        """Messages in the readable part of the bag."""
        return sum(t.message_count for t in self.topics.values())

    def require(self, topics: Iterable[str] | Mapping[str, str | type | None]) -> None:
        """Check that the bag has these topics (and, for a mapping, these types).

        :param topics: names, or ``{name: type}`` with a type name
            (``sensor_msgs/msg/JointState``) or a message class (``None``: any type).
        :raises MissingTopicsError: naming the absent topics and those present.
        :raises TypeMismatchError: naming the topic, its recorded and the expected type.
        """
        wanted = dict(topics) if isinstance(topics, Mapping) else dict.fromkeys(topics)
        missing = [t for t in wanted if t not in self.topics]
        if missing:
            raise MissingTopicsError(self.files[0].path if self.path.is_file() else self.path,
                                     f"no topic {', '.join(missing)} in the bag (it has: "
                                     f"{', '.join(sorted(self.topics)) or 'no topics'})")
        for name, expected in wanted.items():
            if expected is None:
                continue
            expected_name = expected if isinstance(expected, str) else type_name_of(expected)
            if self.topics[name].type != expected_name:
                raise TypeMismatchError(self.path, f"topic {name} holds "
                                        f"{self.topics[name].type}, not {expected_name}")

    def raw_messages(self, topics: Iterable[str] | None = None) -> Iterator[RawMessage]:
        """The recorded messages as CDR bytes, in file order (each chunk in time order).

        :param topics: only these (all if None).
        :raises MissingTopicsError: if a topic asked for is not in the bag.
        :raises CorruptBagError: (strict) where a chunk or record is corrupt.
        :raises TruncatedBagError: (strict) at the end of a truncated file's whole chunks.
        """
        selected = None
        if topics is not None:
            selected = set(topics)
            self.require(selected)
        for f in self.files:
            names = {cid: ch.topic for cid, ch in f.channels.items()}
            for item in f.scan():
                if isinstance(item, BagError):
                    self._problem(item)
                    continue
                log_time, cid, data, publish_time = item
                topic = names.get(cid)
                if topic is None:
                    ch = f.channels.get(cid)
                    if ch is None:
                        self._problem(CorruptBagError(f.path, f"message on unknown channel {cid}"
                                                      f" at {log_time} ns; skipped"))
                        continue
                    topic = names[cid] = ch.topic
                if selected is None or topic in selected:
                    yield RawMessage(topic, self.topics[topic].type, log_time, bytes(data),
                                     publish_time)

    def messages(self, topics: Iterable[str] | None = None,
                 types: Mapping[str, type] | None = None) -> Iterator[tuple[str, Any, int]]:
        """The recorded messages deserialised: ``(topic, message, log_time [ns])``.

        :param types: expected classes per topic (checked against the bag's types;
            default: the class named by the bag, imported).
        :raises TypeMismatchError: if a topic's type is not the expected class.
        :raises DefinitionNotFoundError: if a type's Python class is not installed.
        :raises CorruptBagError: (strict) for a payload that does not deserialise.
        """
        from rclpy.serialization import deserialize_message

        classes: dict[str, type] = {}
        if types:
            self.require(types)
            classes.update(types)
        for m in self.raw_messages(topics):
            cls = classes.get(m.topic)
            if cls is None:
                cls = classes[m.topic] = message_class(m.type)
            try:
                msg = deserialize_message(m.data, cls)
            except Exception as exc:  # noqa: BLE001 - rclpy raises RMWError and others
                self._problem(CorruptBagError(self.path, f"message on {m.topic} at {m.log_time} "
                                              f"ns does not deserialise as {m.type}: "
                                              + " ".join(str(exc).split())))
                continue
            yield m.topic, msg, m.log_time


def recover_bag(source: str | os.PathLike[str], target: str | os.PathLike[str], *,
                on_problem: Callable[[BagError], None] | None = None) -> int:
    """Rewrite the readable part of a (killed, truncated or partly corrupt) bag into a new,
    complete bag that every reader opens (``rosbags`` needs the MCAP summary).

    :returns: the number of messages kept.
    :raises BagError: as :class:`BagReader` (non-strict) and :class:`BagWriter` do.
    """
    kept = 0
    with BagReader(source, strict=False, on_problem=on_problem) as reader, \
            BagWriter(target) as writer:
        channels = {name: writer.add_topic(name, info.type, info.offered_qos,
                                           type_hash=info.type_hash)
                    for name, info in reader.topics.items()}
        for m in reader.raw_messages():
            writer.write(channels[m.topic], m.log_time, m.data, m.publish_time)
            kept += 1
    return kept
