"""Reading rosbag2 MCAP bags: :class:`BagReader` and :func:`recover_bag`, on mcap's
:class:`~mcap.stream_reader.StreamReader`.

A complete file's topics and counts come from its summary section; the messages (and a
killed recording's topics and counts) from a linear scan, as rosbag2's reader falls back
to. ``StreamReader`` reads the records in file order, each chunk whole
(``emit_chunks``); each chunk is then decompressed, CRC-checked and split on its own
(mcap's ``breakup_chunk``). So:

* a truncated file yields every message of every whole chunk before the cut, then a
  :class:`~exo_bag.errors.TruncatedBagError`;
* a chunk whose ``uncompressed_crc`` does not match its data (or that does not decompress,
  or holds a malformed record) is skipped with a :class:`~exo_bag.errors.CorruptBagError`
  naming its byte offset, and the chunks after it are read;
* a Chunk, Schema, Channel or Message record whose fields do not parse is skipped (its
  length frames it) with an error naming its byte; indexes, attachments, metadata and the
  summary are only framed, as a linear scan does not need them;
* a record whose length does not fit the file, or an opcode MCAP does not define, stops the
  scan with an error naming the byte: nothing after it can be framed.

mcap's own ``validate_crcs`` is not used: its CRC error leaves the record generator at the
first bad chunk, which would end the scan there.

Times are nanoseconds since the Unix epoch (the recorder's system clock).
"""

from __future__ import annotations

import os
import struct
from collections.abc import Callable, Iterable, Iterator, Mapping
from contextlib import suppress
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path, PurePath
from types import TracebackType
from typing import Any, NamedTuple

import yaml
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError, UnsupportedCompressionError
from mcap.opcode import Opcode
from mcap.records import (Channel, Chunk, DataEnd, Footer, Header, McapRecord, Message, Schema,
                          Statistics)
from mcap.stream_reader import CRCValidationError, StreamReader, breakup_chunk

from .definitions import message_class, type_name_of
from .errors import (BagError, BagNotFoundError, CorruptBagError, MetadataError,
                     MissingTopicsError, TruncatedBagError, TypeMismatchError)
from .qos import QosDict
from .writer import PROFILE, ROSBAG2_VERSION, STORAGE_ID, BagWriter, SafeLoader

MAGIC = b"\x89MCAP0\r\n"
_FRAME_LEN = 9  # a record's opcode (1 byte) and length (8) [bytes]
_FOOTER_LEN = _FRAME_LEN + 20 + len(MAGIC)  # footer record + closing magic [bytes]
# "ChunkIndex" for Opcode.CHUNK_INDEX: the names of the MCAP spec.
_RECORD_NAMES = {int(op): "".join(w.title() for w in op.name.split("_")) for op in Opcode}
_COMPRESSIONS = ("", "zstd", "lz4")  # what MCAP defines for chunks
# The records a scan parses; the others (indexes, attachments, metadata) are only framed.
_SCANNED = frozenset({Opcode.CHUNK, Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE,
                      Opcode.DATA_END, Opcode.FOOTER})
_RecordErrors = (McapError, struct.error, ValueError)  # ValueError: bad UTF-8 included

# (log_time [ns], channel id, CDR bytes, publish_time [ns])
RawRecord = tuple[int, int, bytes, int]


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


# --- one MCAP file --------------------------------------------------------------------------


class _Cut(Exception):
    """A read the file cannot fill: the record being read overruns the end of the file."""


class _BoundedFile:
    """The MCAP file as ``StreamReader`` reads it, bounded by its size at open.

    mcap's ``ReadDataStream`` takes a short read as data (only an empty one raises
    ``EndOfFile``), so a field cut by the end of the file would come back short, and a
    corrupt length of exabytes would be asked of the OS; here a read the file cannot fill
    raises :class:`_Cut` before anything is read. :attr:`pos` is where the next record
    starts whenever ``StreamReader`` has just yielded one.
    """

    def __init__(self, path: Path, size: int) -> None:
        self._file = open(path, "rb")  # noqa: SIM115 - closed by close()
        self.size = size  # [bytes] a file still being written is read up to its size at open
        self.pos = 0  # [bytes]

    def read(self, n: int) -> bytes:
        """Exactly ``n`` bytes, or :class:`_Cut`."""
        if n < 0 or self.pos + n > self.size:
            raise _Cut(n)
        data = self._file.read(n)
        if len(data) != n:  # the file shrank since it was opened
            raise _Cut(n)
        self.pos += n
        return data

    def frame(self, pos: int) -> bytes:
        """The (up to 9) bytes of opcode and length of the record at ``pos``, read aside."""
        self._file.seek(pos)
        data = self._file.read(min(_FRAME_LEN, max(0, self.size - pos)))
        self._file.seek(self.pos)
        return data

    def seek(self, pos: int) -> None:
        self._file.seek(pos)
        self.pos = pos

    def close(self) -> None:
        self._file.close()


def _records_from(file: _BoundedFile, pos: int) -> Iterator[McapRecord]:
    """mcap's records from byte ``pos`` on, chunks whole: a new reader, as a record
    generator that raised is finished."""
    file.seek(pos)
    return StreamReader(file, skip_magic=True, emit_chunks=True).records


class _McapFile:
    """One MCAP file: its header (checked at open), its summary if it has one, and
    :meth:`scan`, the linear read of its records on mcap's ``StreamReader``.

    :raises BagNotFoundError: if the file does not exist.
    :raises TruncatedBagError: if it ends before its MCAP Header record does.
    :raises CorruptBagError: if it does not start with the MCAP magic and a Header record.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.counts: dict[int, int] = {}  # messages per channel id
        try:
            with open(path, "rb") as f:
                self.size = os.fstat(f.fileno()).st_size  # [bytes]
                head = f.read(_FRAME_LEN + len(MAGIC))
                f.seek(max(0, self.size - _FOOTER_LEN))
                self._tail = f.read(_FOOTER_LEN)
        except FileNotFoundError:
            raise BagNotFoundError(path, "the MCAP file does not exist") from None
        except OSError as exc:
            raise BagError(path, f"cannot open: {exc.strerror or exc}") from None
        if head[:len(MAGIC)] != MAGIC:
            if len(head) < len(MAGIC) and MAGIC.startswith(head):
                raise TruncatedBagError(path, f"only {self.size} bytes: not even an MCAP header")
            raise CorruptBagError(path, "not an MCAP file (bad magic at byte 0)")
        # The file has its end (a Footer record and the closing magic): a record that does
        # not fit it has a corrupt length, where in a file without one it was cut off.
        self.complete = (self.size >= len(MAGIC) + _FOOTER_LEN and self._tail[-len(MAGIC):] == MAGIC
                         and self._tail[0] == Opcode.FOOTER)
        if len(head) < len(MAGIC) + _FRAME_LEN or head[len(MAGIC)] != Opcode.HEADER:
            if len(head) == len(MAGIC) + _FRAME_LEN:
                raise CorruptBagError(path, "no MCAP Header record after the magic (byte 8)")
            raise TruncatedBagError(path, f"only {self.size} bytes: not even an MCAP header")
        self.data_start = len(MAGIC) + _FRAME_LEN + struct.unpack_from("<Q", head, 9)[0]
        if self.data_start > self.size:
            raise (CorruptBagError(path, "corrupt length of the MCAP Header record (byte 8)")
                   if self.complete else
                   TruncatedBagError(path, f"only {self.size} bytes: ends inside the MCAP "
                                     "Header record"))
        file = _BoundedFile(path, self.size)
        try:
            header = next(StreamReader(file).records)
            if file.pos != self.data_start:
                raise ValueError("its fields overrun its length")
        except (_Cut, *_RecordErrors) as exc:
            raise CorruptBagError(path, "unreadable MCAP Header record: "
                                  f"{exc or 'a field overruns the file'}") from None
        finally:
            file.close()
        if not isinstance(header, Header):  # pragma: no cover - the opcode was checked above
            raise CorruptBagError(path, "no MCAP Header record after the magic (byte 8)")
        self.profile, self.library = header.profile, header.library

    def read_summary(self) -> bool:
        """Schemas, channels and per-channel counts from the summary section.

        :returns: False if the file has no (readable) summary with statistics.
        """
        if not self.complete:
            return False
        try:
            footer = Footer.read(ReadDataStream(BytesIO(self._tail[_FRAME_LEN:-len(MAGIC)])))
        except _RecordErrors:
            return False
        if not self.data_start <= footer.summary_start < self.size - _FOOTER_LEN:
            return False
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        counts: dict[int, int] | None = None
        file = _BoundedFile(self.path, self.size)
        try:
            file.seek(footer.summary_start)
            for record in StreamReader(file, skip_magic=True).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Statistics):
                    counts = dict(record.channel_message_counts)
                elif isinstance(record, Footer):
                    break
        except (_Cut, *_RecordErrors):
            return False
        finally:
            file.close()
        if counts is None:
            return False
        self.schemas, self.channels, self.counts = schemas, channels, counts
        return True

    def scan(self, *, messages: bool = True) -> Iterator[RawRecord | BagError]:
        """The messages in file order (each chunk's in log-time order) and the problems met,
        as :class:`BagError` instances; the schemas, channels and per-channel counts are
        collected on the way. It stops at the first record it cannot frame.

        :param messages: False to only collect (each chunk is still read, to count).
        """
        self.counts = {}
        file = _BoundedFile(self.path, self.size)
        try:
            records: Iterator[McapRecord] | None = StreamReader(file, emit_chunks=True).records
            next(records)  # the magic and the Header record, checked at open
            summary = False  # past DataEnd: only the footer is looked for
            while True:
                start = file.pos
                frame = file.frame(start)
                problem = self._frame_problem(start, frame, summary)
                if problem is not None:
                    yield problem
                    return
                end = start + _FRAME_LEN + struct.unpack_from("<Q", frame, 1)[0]
                if frame[0] not in _SCANNED or (summary and frame[0] != Opcode.FOOTER):
                    # An index, attachment, metadata or summary record: a linear scan does
                    # not need it, so it is only framed (parsing indexes doubles the time).
                    file.seek(end)
                    records = None
                    continue
                if records is None:
                    records = _records_from(file, start)
                detail = None
                try:
                    record = next(records, None)
                    if file.pos != end:
                        detail = "its fields overrun its length"
                except _Cut:
                    detail = "a field overruns the file"
                except _RecordErrors as exc:
                    detail = str(exc) or type(exc).__name__
                if detail is not None:
                    what = f"malformed {_RECORD_NAMES[frame[0]]} record"
                    if summary:
                        yield self._summary_problem(start, what)
                        return
                    yield CorruptBagError(self.path, f"{what} at byte {start}: {detail}; skipped")
                    file.seek(end)  # its length frames it: go on after it
                    records = None  # (a record generator that raised is finished)
                    continue
                if record is None:  # the reader ended (after a footer)
                    return
                if isinstance(record, Footer):
                    try:
                        next(records, None)  # the closing magic
                    except (_Cut, McapError):
                        yield self._summary_problem(end, "no closing magic after the footer")
                    return
                if isinstance(record, Chunk):
                    yield from self._chunk(start, record, messages)
                elif isinstance(record, (Schema, Channel)):
                    self._record(record)
                elif isinstance(record, Message):  # outside chunks (an unchunked writer)
                    self.counts[record.channel_id] = self.counts.get(record.channel_id, 0) + 1
                    if messages:
                        yield record.log_time, record.channel_id, record.data, record.publish_time
                elif isinstance(record, DataEnd):
                    summary = True  # the summary repeats what was read
        finally:
            file.close()

    def _frame_problem(self, start: int, frame: bytes, summary: bool) -> BagError | None:
        """The problem with the record framed by ``frame`` at byte ``start``, if any."""
        if not frame:  # the file ends between two records
            return TruncatedBagError(self.path, "has no MCAP footer: the recording did not "
                                     f"close (killed?); read up to byte {start} of {self.size}")
        what = _RECORD_NAMES.get(frame[0])
        if what is None:
            # Not a record of this writer: its length is no more to be trusted than its opcode.
            return (self._summary_problem(start, f"unknown record opcode 0x{frame[0]:02x}")
                    if summary else
                    CorruptBagError(self.path, f"unknown record opcode 0x{frame[0]:02x} at byte "
                                    f"{start}: the data from there on cannot be framed and is "
                                    "skipped"))
        if len(frame) < _FRAME_LEN:
            detail = "a record header"
        else:
            length = struct.unpack_from("<Q", frame, 1)[0]
            if start + _FRAME_LEN + length <= self.size:
                return None
            detail = f"a {length}-byte record"
        if summary:
            return self._summary_problem(start, f"a {what} record that does not fit the file")
        if self.complete:  # the file has its end: a length field is corrupt
            return CorruptBagError(self.path, f"corrupt length of the {what} record at byte "
                                   f"{start} ({detail} does not fit the {self.size}-byte file): "
                                   "the data from there on cannot be framed and is skipped")
        return TruncatedBagError(self.path, f"ends inside a {what} record at byte {start} "
                                 f"({detail} does not fit the {self.size}-byte file): the data "
                                 "from there on is lost, the whole chunks before it are read")

    def _summary_problem(self, start: int, what: str) -> BagError:
        """A problem past DataEnd: every message was read; the file's end is cut or corrupt."""
        if self.complete:
            return CorruptBagError(self.path, f"corrupt summary section ({what} at byte {start}):"
                                   " the data section before it was read whole")
        return TruncatedBagError(self.path, "has no MCAP footer: the recording did not close "
                                 f"(killed?); read up to byte {start} of {self.size}")

    def _record(self, record: Schema | Channel) -> None:
        if isinstance(record, Schema):
            self.schemas[record.id] = record
        else:
            self.channels[record.id] = record

    def _chunk(self, start: int, chunk: Chunk, messages: bool
               ) -> Iterator[RawRecord | BagError]:
        """The messages of the chunk at byte ``start`` (in log-time order), or the reason
        it is skipped: a CRC or size mismatch, no decompression, a malformed record."""
        where = f"chunk at byte {start}"
        if chunk.compression not in _COMPRESSIONS:  # mcap would take it as uncompressed
            yield CorruptBagError(self.path, f"{where} has compression {chunk.compression!r}, "
                                  "not one MCAP defines (corrupt data); its messages are skipped")
            return
        # With a CRC, the CRC decides; without one (0), an uncompressed chunk has its size.
        if (chunk.compression == "" and chunk.uncompressed_crc == 0
                and len(chunk.data) != chunk.uncompressed_size):
            yield CorruptBagError(self.path, f"{where} fails its size check ({len(chunk.data)} "
                                  f"bytes, {chunk.uncompressed_size} recorded: corrupt data); "
                                  "its messages are skipped")
            return
        try:
            # mcap decompresses and checks uncompressed_crc (0: written without CRCs).
            records = breakup_chunk(chunk, validate_crc=True)
        except CRCValidationError as exc:
            yield CorruptBagError(self.path, f"{where} fails its CRC check (CRC-32 "
                                  f"0x{exc.actual:08x}, recorded 0x{exc.expected:08x}: corrupt "
                                  "data); its messages are skipped")
            return
        except UnsupportedCompressionError as exc:
            yield CorruptBagError(self.path, f"{where} cannot be decompressed here ({exc}); its "
                                  "messages are skipped")
            return
        except _RecordErrors as exc:
            yield CorruptBagError(self.path, f"{where} holds a malformed record "
                                  f"({exc or type(exc).__name__}); its messages are skipped")
            return
        except Exception as exc:  # noqa: BLE001 - zstandard and lz4 raise types of their own
            yield CorruptBagError(self.path, f"{where} does not decompress ({chunk.compression}: "
                                  f"{exc}); its messages are skipped")
            return
        found: list[RawRecord] = []
        for record in records:
            if isinstance(record, Message):
                found.append((record.log_time, record.channel_id, record.data,
                              record.publish_time))
                self.counts[record.channel_id] = self.counts.get(record.channel_id, 0) + 1
            elif isinstance(record, (Schema, Channel)):
                self._record(record)
        if messages:
            found.sort(key=lambda m: m[0])  # stable: file order among equal times
            yield from found


# --- the bag --------------------------------------------------------------------------------


class BagReader:
    """Read a rosbag2 MCAP bag (a directory with ``metadata.yaml``, or one ``.mcap`` file).

    Messages are read by a linear scan of the MCAP data on mcap's ``StreamReader`` (as
    rosbag2's reader falls back to), each chunk checked against its CRC on its own, so a
    truncated or partly corrupt file still yields every message of its readable chunks.
    With ``strict`` (the default) the first problem is raised where it is met -- after
    the messages before it were yielded; with ``strict=False`` it is appended to
    :attr:`problems` and reading goes on.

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
        """Forget the files (each scan opens and closes its own)."""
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
            doc = yaml.load(self.metadata_path.read_text(encoding="utf-8"), Loader=SafeLoader)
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
                    qos = yaml.load(qos, Loader=SafeLoader) or []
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
                                        Loader=SafeLoader) or []
                    info = self.topics[ch.topic] = TopicInfo(
                        ch.topic, type_name, 0, list(qos), ch.metadata.get("topic_type_hash", ""))
                elif schema is not None and info.type != type_name:
                    self._problem(TypeMismatchError(f.path, f"topic {ch.topic} is "
                                                    f"{info.type} in {self.metadata_path.name} "
                                                    f"but {type_name} in the MCAP schema"))
                    info.type = type_name  # the file's schema is what the bytes follow
                if ch.message_encoding != "cdr":
                    self._problem(CorruptBagError(f.path, f"topic {ch.topic} has message "
                                                  f"encoding {ch.message_encoding!r}, not "
                                                  "'cdr'"))
                if schema is not None:
                    info.encoding = schema.encoding
                    info.definition = schema.data.decode("utf-8", errors="replace")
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
                    yield RawMessage(topic, self.topics[topic].type, log_time, data,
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
