"""exo_bag: rosbag2 MCAP bags written here and read back by rosbags, mcap + mcap_ros2
and BagReader; truncated, corrupt and incomplete bags; the errors' messages."""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import pytest
import yaml
from geometry_msgs.msg import WrenchStamped
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rclpy.serialization import deserialize_message
from rosbags.highlevel import AnyReader
from sensor_msgs.msg import JointState

from exo_bag import (
    SEPARATOR,
    BagError,
    BagNotFoundError,
    BagReader,
    BagWriter,
    CorruptBagError,
    DefinitionNotFoundError,
    MetadataError,
    MissingTopicsError,
    TruncatedBagError,
    TypeMismatchError,
    cdr_bytes,
    message_definition,
    recover_bag,
)

T0 = 1_700_000_000_000_000_000  # [ns]
N = 60
JS, FT = "/right/joint_states", "/right/ft/wrist/wrench"
JOINTS = [f"j{i}" for i in range(1, 8)]
RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)


def joint_state(i: int) -> JointState:
    msg = JointState(name=JOINTS, position=[0.01 * i + j for j in range(7)],
                     velocity=[-0.5 * i] * 7, effort=[])
    msg.header.stamp.sec, msg.header.stamp.nanosec = 1000 + i, 500 * i
    msg.header.frame_id = "base"
    return msg


def wrench(i: int) -> WrenchStamped:
    msg = WrenchStamped()
    msg.header.frame_id = "wrist_ft"
    msg.wrench.force.x, msg.wrench.torque.z = float(i), -0.25 * i
    return msg


def write_sample(path: Path, chunk_size: int = 2048) -> Path:
    """N joint states (sensor QoS) and N wrenches (reliable), 1 ms apart, small chunks."""
    with BagWriter(path, chunk_size=chunk_size) as w:
        js = w.add_topic(JS, "sensor_msgs/msg/JointState", [qos_profile_sensor_data])
        ft = w.add_topic(FT, "geometry_msgs/msg/WrenchStamped", [RELIABLE])
        for i in range(N):
            w.write(js, T0 + i * 1_000_000, cdr_bytes(joint_state(i)))
            w.write(ft, T0 + i * 1_000_000 + 500, cdr_bytes(wrench(i)))
    return path


@pytest.fixture
def bag(tmp_path: Path) -> Path:
    return write_sample(tmp_path / "sample")


def mcap_file(bag: Path) -> Path:
    return bag / f"{bag.name}_0.mcap"


def chunk_spans(path: Path) -> list[tuple[int, int, int]]:
    """(start, end, message count) of each chunk, from the mcap library's index."""
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    return [(c.chunk_start_offset, c.chunk_start_offset + c.chunk_length,
             _count_in_chunk(path, c)) for c in summary.chunk_indexes]


def _count_in_chunk(path: Path, index) -> int:
    from mcap.records import Chunk, Message
    from mcap.stream_reader import breakup_chunk
    from mcap.data_stream import ReadDataStream

    with open(path, "rb") as f:
        f.seek(index.chunk_start_offset + 9)
        chunk = Chunk.read(ReadDataStream(f))
    return sum(isinstance(r, Message) for r in breakup_chunk(chunk))


# --- the layout -----------------------------------------------------------------------------


def _share(type_name: str) -> Path:
    pkg, ns, name = type_name.split("/")
    return Path(sys.prefix) / "share" / pkg / ns / f"{name}.msg"


def test_schema_is_rosbag2s_concatenated_definition():
    encoding, text = message_definition("geometry_msgs/msg/WrenchStamped")
    assert encoding == "ros2msg"
    parts = text.split("\n" + SEPARATOR)
    # The root's .msg verbatim, then each dependency once, depth first in sorted order
    # (rosbag2's std::set), from the installed files (comments included).
    assert parts[0] == _share("geometry_msgs/msg/WrenchStamped").read_text()
    names = [p.split("\n", 1)[0] for p in parts[1:]]
    assert names == ["MSG: geometry_msgs/Wrench", "MSG: geometry_msgs/Vector3",
                     "MSG: std_msgs/Header", "MSG: builtin_interfaces/Time"]
    for part in parts[1:]:
        head, body = part.split("\n", 1)
        pkg, name = head[5:].split("/")
        assert body == _share(f"{pkg}/msg/{name}").read_text()


def test_unknown_type_has_no_definition(tmp_path):
    with pytest.raises(DefinitionNotFoundError, match="no_such_msgs/msg/Thing"):
        message_definition("no_such_msgs/msg/Thing")
    with BagWriter(tmp_path / "b") as w, pytest.raises(DefinitionNotFoundError):
        w.add_topic("/x", "no_such_msgs/msg/Thing")


def test_mcap_layout_as_rosbag2_writes_it(bag):
    with open(mcap_file(bag), "rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "ros2"
        assert reader.get_header().library.startswith("exo_bag ")
        summary = reader.get_summary()
        schemas = {s.name: s for s in summary.schemas.values()}
        assert set(schemas) == {"sensor_msgs/msg/JointState", "geometry_msgs/msg/WrenchStamped"}
        assert {s.encoding for s in schemas.values()} == {"ros2msg"}
        assert schemas["sensor_msgs/msg/JointState"].data.decode() == \
            message_definition("sensor_msgs/msg/JointState")[1]
        channels = {c.topic: c for c in summary.channels.values()}
        assert {c.message_encoding for c in channels.values()} == {"cdr"}
        qos = yaml.safe_load(channels[JS].metadata["offered_qos_profiles"])
        assert qos[0]["reliability"] == "best_effort" and qos[0]["history"] == "keep_last"
        assert yaml.safe_load(channels[FT].metadata["offered_qos_profiles"])[0][
            "reliability"] == "reliable"
        assert channels[JS].metadata["topic_type_hash"].startswith("RIHS01_")
        assert summary.statistics.message_count == 2 * N
        assert len(summary.chunk_indexes) > 3  # bounded chunks
        (record,) = [m for m in reader.iter_metadata() if m.name == "rosbag2"]
        assert yaml.safe_load(record.metadata["serialized_metadata"])["message_count"] == 2 * N


def test_metadata_yaml_is_rosbag2_version_9(bag):
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 9 and info["storage_identifier"] == "mcap"
    assert info["relative_file_paths"] == ["sample_0.mcap"]
    assert info["message_count"] == 2 * N
    assert info["starting_time"]["nanoseconds_since_epoch"] == T0
    assert info["duration"]["nanoseconds"] == (N - 1) * 1_000_000 + 500
    assert info["files"] == [{"path": "sample_0.mcap", "starting_time": info["starting_time"],
                              "duration": info["duration"], "message_count": 2 * N}]
    topics = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    assert {n: t["message_count"] for n, t in topics.items()} == {JS: N, FT: N}
    meta = topics[JS]["topic_metadata"]
    assert meta["type"] == "sensor_msgs/msg/JointState" and meta["serialization_format"] == "cdr"
    assert meta["type_description_hash"].startswith("RIHS01_")
    (qos,) = meta["offered_qos_profiles"]  # v9: a list of maps, enums as names
    assert list(qos) == ["history", "depth", "reliability", "durability", "deadline",
                         "lifespan", "liveliness", "liveliness_lease_duration",
                         "avoid_ros_namespace_conventions"]
    assert qos["reliability"] == "best_effort" and qos["deadline"] == {"sec": 0, "nsec": 0}


# --- round trips through independent readers -------------------------------------------------


def test_rosbags_anyreader_reads_it(bag):
    with AnyReader([bag]) as reader:
        assert {c.topic: (c.msgtype, c.msgcount) for c in reader.connections} == {
            JS: ("sensor_msgs/msg/JointState", N), FT: ("geometry_msgs/msg/WrenchStamped", N)}
        qos = {c.topic: c.ext.offered_qos_profiles[0].reliability.name for c in reader.connections}
        assert qos == {JS: "BEST_EFFORT", FT: "RELIABLE"}
        seen = {JS: 0, FT: 0}
        for conn, stamp, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            i = seen[conn.topic]
            if conn.topic == JS:
                assert stamp == T0 + i * 1_000_000
                assert list(msg.name) == JOINTS and msg.header.frame_id == "base"
                assert list(msg.position) == pytest.approx(list(joint_state(i).position))
                assert msg.header.stamp.sec == 1000 + i
            else:
                assert msg.wrench.force.x == i and msg.wrench.torque.z == -0.25 * i
            seen[conn.topic] += 1
        assert seen == {JS: N, FT: N}


def test_mcap_ros2_decoder_reads_it(bag):
    with open(mcap_file(bag), "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        seen = {JS: [], FT: []}
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            seen[channel.topic].append((message.log_time, decoded))
    assert [len(v) for v in seen.values()] == [N, N]
    stamp, last = seen[JS][-1]
    assert stamp == T0 + (N - 1) * 1_000_000
    assert list(last.position) == pytest.approx(list(joint_state(N - 1).position))
    assert [d.wrench.force.x for _, d in seen[FT]] == [float(i) for i in range(N)]


def test_bag_reader_yields_the_bytes_and_messages(bag):
    with BagReader(bag) as reader:
        assert {n: (t.type, t.message_count) for n, t in reader.topics.items()} == {
            JS: ("sensor_msgs/msg/JointState", N), FT: ("geometry_msgs/msg/WrenchStamped", N)}
        raw = [m for m in reader.raw_messages([JS])]
        assert [m.data for m in raw] == [cdr_bytes(joint_state(i)) for i in range(N)]
        assert [m.log_time for m in raw] == [T0 + i * 1_000_000 for i in range(N)]
        got = list(reader.messages(types={FT: WrenchStamped}))
        assert [m.wrench.force.x for t, m, _ in got if t == FT] == [float(i) for i in range(N)]
        assert reader.problems == []


def test_cdr_bytes_are_what_rclpy_reads_back():
    msg = joint_state(7)
    assert deserialize_message(cdr_bytes(msg), JointState) == msg
    # 4-byte encapsulation header (CDR little endian), no stray bytes at the end: a
    # strict reader (rosbags) accepts it.
    data = cdr_bytes(msg)
    assert data[:4] == b"\x00\x01\x00\x00"
    from rosbags.typesys import Stores, get_typestore

    decoded = get_typestore(Stores.ROS2_JAZZY).deserialize_cdr(data, "sensor_msgs/msg/JointState")
    assert list(decoded.velocity) == list(msg.velocity)


# --- killed, truncated and corrupt bags ------------------------------------------------------


def test_killed_writer_leaves_metadata_and_the_flushed_chunks(tmp_path):
    path = tmp_path / "killed"
    w = BagWriter(path, chunk_size=1 << 20)
    w.open()
    assert (path / "metadata.yaml").is_file()  # from the start
    js = w.add_topic(JS, "sensor_msgs/msg/JointState", [qos_profile_sensor_data])
    for i in range(10):
        w.write(js, T0 + i, cdr_bytes(joint_state(i)))
    w.flush()  # what the flush period does; the file now has one whole chunk
    for i in range(10, 15):
        w.write(js, T0 + i, cdr_bytes(joint_state(i)))  # in memory only: lost on a kill
    snapshot = tmp_path / "snapshot"
    shutil.copytree(path, snapshot)  # the directory as a SIGKILL would leave it
    w.close()
    info = yaml.safe_load((snapshot / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["topics_with_message_count"][0]["message_count"] == 10
    got = []
    with BagReader(snapshot) as reader:
        assert reader.topics[JS].message_count == 10
        with pytest.raises(TruncatedBagError, match="no MCAP footer") as err:
            for m in reader.raw_messages():
                got.append(m)
    assert [m.log_time for m in got] == [T0 + i for i in range(10)]
    assert str(snapshot / "killed_0.mcap") in str(err.value)


@pytest.mark.parametrize("where", ["mid_chunk", "summary"])
def test_truncated_file_yields_its_whole_chunks(bag, tmp_path, where):
    path = mcap_file(bag)
    spans = chunk_spans(path)
    if where == "mid_chunk":
        start, end, _ = spans[3]
        cut = (start + end) // 2
        expected = sum(n for _, e, n in spans if e <= cut)
    else:
        cut = path.stat().st_size - 60  # inside the summary: every chunk is whole
        expected = 2 * N
    path.write_bytes(path.read_bytes()[:cut])
    got = []
    with BagReader(bag) as reader:  # strict: the error comes after the readable messages
        with pytest.raises(TruncatedBagError) as err:
            for m in reader.raw_messages():
                got.append(m)
    assert len(got) == expected and 0 < expected
    assert str(path) in str(err.value)
    with BagReader(bag, strict=False) as reader:
        assert len(list(reader.raw_messages())) == expected
        assert [type(p) for p in reader.problems] == [TruncatedBagError]
    # recover_bag makes a complete bag of it, which rosbags opens
    assert recover_bag(bag, tmp_path / "recovered") == expected
    with AnyReader([tmp_path / "recovered"]) as reader:
        assert sum(1 for _ in reader.messages()) == expected


def test_corrupt_chunk_is_skipped_and_named(bag):
    path = mcap_file(bag)
    spans = chunk_spans(path)
    start, end, lost = spans[2]
    data = bytearray(path.read_bytes())
    data[(start + end) // 2] ^= 0xFF  # one flipped byte inside the chunk's records
    path.write_bytes(bytes(data))
    got = []
    with BagReader(bag) as reader, pytest.raises(CorruptBagError, match="CRC") as err:
        for m in reader.raw_messages():
            got.append(m)
    assert f"{path}: chunk at byte {start}" in str(err.value)
    assert len(got) == spans[0][2] + spans[1][2]
    with BagReader(bag, strict=False) as reader:
        assert len(list(reader.raw_messages())) == 2 * N - lost
        assert len(reader.problems) == 1


def chunk_messages(path: Path) -> list[tuple[int, int, list[tuple]]]:
    """(start, end, messages) of each chunk of a complete file, from the mcap library's
    index; the messages ``(topic, log_time, publish_time, data)`` in the order BagReader
    yields them (each chunk's in log-time order, file order among equal times)."""
    from mcap.data_stream import ReadDataStream
    from mcap.records import Chunk, Message
    from mcap.stream_reader import breakup_chunk

    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
        topics = {c.id: c.topic for c in summary.channels.values()}
        out = []
        for index in summary.chunk_indexes:
            f.seek(index.chunk_start_offset + 9)
            records = breakup_chunk(Chunk.read(ReadDataStream(f)))
            found = [(topics[r.channel_id], r.log_time, r.publish_time, r.data)
                     for r in records if isinstance(r, Message)]
            out.append((index.chunk_start_offset,
                        index.chunk_start_offset + index.chunk_length,
                        sorted(found, key=lambda m: m[1])))
    return out


def raw(reader: BagReader) -> list[tuple]:
    return [(m.topic, m.log_time, m.publish_time, m.data) for m in reader.raw_messages()]


@pytest.mark.parametrize("compression", ["none", "zstd"])
def test_truncated_anywhere_yields_every_whole_chunk_before_the_cut(tmp_path, compression):
    """Every message of every chunk that ends before the cut (none of the cut chunk), each
    chunk's in log-time order, then one TruncatedBagError: what the hand-written parser
    this reader replaced yielded (compared at every byte offset of such bags, uncompressed
    and zstd, before it was removed), at the cuts that matter."""
    full = tmp_path / "full"
    with BagWriter(full, chunk_size=1024, compression=compression) as w:
        js = w.add_topic(JS, "sensor_msgs/msg/JointState", [qos_profile_sensor_data])
        ft = w.add_topic(FT, "geometry_msgs/msg/WrenchStamped", [RELIABLE])
        for i in range(N):
            w.write(js, T0 + i * 1_000_000, cdr_bytes(joint_state(i)), T0 + i)
            # received before the joint state it follows: a chunk is not in log-time order
            w.write(ft, T0 + i * 1_000_000 - 300_000, cdr_bytes(wrench(i)))
    data = mcap_file(full).read_bytes()
    chunks = chunk_messages(mcap_file(full))
    assert len(chunks) > 5
    header_end = 8 + 9 + int.from_bytes(data[9:17], "little")
    cuts = {4, 8, 12, header_end - 1, header_end, len(data) - 1, len(data) - 8,
            len(data) - 37, len(data) - 60, chunks[-1][1] + 1}
    for start, end, _ in chunks:
        cuts |= {start, start + 1, start + 8, start + 9, start + 40, (start + end) // 2,
                 end - 1, end, end + 1, end + 20}
    for cut in sorted(cuts):
        bag = tmp_path / f"cut{cut}"
        shutil.copytree(full, bag)
        path = bag / "full_0.mcap"  # as metadata.yaml lists it
        path.write_bytes(data[:cut])
        if cut < header_end:  # not even the MCAP header: nothing to read
            with pytest.raises(TruncatedBagError, match="not even an MCAP header|ends inside"):
                BagReader(bag, strict=False)
            continue
        expected = [m for _, end, found in chunks if end <= cut for m in found]
        with BagReader(bag, strict=False) as reader:
            assert raw(reader) == expected, cut
            assert [type(p) for p in reader.problems] == [TruncatedBagError], cut
            assert str(path) in str(reader.problems[0])
            assert {n: t.message_count for n, t in reader.topics.items()} == {
                JS: sum(m[0] == JS for m in expected), FT: sum(m[0] == FT for m in expected)}
        got: list[tuple] = []
        with BagReader(bag) as reader, pytest.raises(TruncatedBagError):  # strict: at the end
            for m in reader.raw_messages():
                got.append((m.topic, m.log_time, m.publish_time, m.data))
        assert got == expected, cut


@pytest.mark.parametrize("compression", ["none", "zstd"])
def test_each_chunk_failing_its_crc_is_skipped_and_named(tmp_path, compression):
    """Per-chunk CRC: a flipped byte in two chunks loses those two, each named by its byte
    offset; every message of the other chunks, before and after them, is read."""
    bag = tmp_path / "b"
    with BagWriter(bag, chunk_size=1024, compression=compression) as w:
        for i in range(N):
            w.write_message(JS, joint_state(i), T0 + i * 1_000_000)
            w.write_message(FT, wrench(i), T0 + i * 1_000_000 + 500)
    path = mcap_file(bag)
    chunks = chunk_messages(path)
    assert len(chunks) > 5
    data = bytearray(path.read_bytes())
    bad = (1, 3)
    for k in bad:
        start, end, _ = chunks[k]
        data[end - 20] ^= 0x5A  # inside the chunk's (compressed) records
    path.write_bytes(bytes(data))
    expected = [m for k, (_, _, found) in enumerate(chunks) if k not in bad for m in found]
    with BagReader(bag, strict=False) as reader:
        assert raw(reader) == expected
        assert len(reader.problems) == len(bad)
        for k, problem in zip(bad, reader.problems):
            assert type(problem) is CorruptBagError
            assert str(problem).startswith(f"{path}: chunk at byte {chunks[k][0]} ")
            assert "its messages are skipped" in str(problem)
            if compression == "none":
                assert "fails its CRC check" in str(problem)
    # strict: the first bad chunk raises, after the messages of the chunk before it
    got: list[tuple] = []
    with BagReader(bag) as reader, pytest.raises(CorruptBagError, match=f"chunk at byte "
                                                 f"{chunks[1][0]} "):
        for m in reader.raw_messages():
            got.append((m.topic, m.log_time, m.publish_time, m.data))
    assert got == chunks[0][2]


def test_chunk_without_crc_is_read_unchecked(bag):
    """A chunk CRC of 0 means 'not computed' (rosbag2 writes its chunks so): such a chunk is
    read as it is, with no CRC problem."""
    path = mcap_file(bag)
    chunks = chunk_messages(path)
    start, end, found = chunks[2]
    data = bytearray(path.read_bytes())
    crc_at = start + 9 + 8 + 8 + 8  # opcode, length, start and end time, uncompressed size
    data[crc_at:crc_at + 4] = bytes(4)
    data[end - 1] ^= 0x01  # the last byte of the chunk's last message (CDR payload)
    path.write_bytes(bytes(data))
    last = found[-1]  # in log-time order as in file order here
    expected = [m for _, _, f in chunks for m in f]
    expected[expected.index(last)] = (*last[:3], last[3][:-1] + bytes([last[3][-1] ^ 0x01]))
    with BagReader(bag) as reader:
        assert raw(reader) == expected
        assert reader.problems == []


@pytest.mark.parametrize("field, message", [
    ("opcode", "unknown record opcode 0x7f at byte {}"),
    ("length", "corrupt length of the Chunk record at byte {}")])
def test_corrupt_record_frame_stops_the_scan_with_a_clear_error(bag, field, message):
    path = mcap_file(bag)
    spans = chunk_spans(path)
    data = bytearray(path.read_bytes())
    # the second chunk's opcode, or the top byte of its length: nothing after it can be framed
    data[spans[1][0] + (0 if field == "opcode" else 8)] = 0x7F
    path.write_bytes(bytes(data))
    with BagReader(bag, strict=False) as reader:
        assert len(list(reader.raw_messages())) == spans[0][2]
        (problem,) = reader.problems
        assert isinstance(problem, CorruptBagError) and not isinstance(problem, TruncatedBagError)
        assert f"{path}: " + message.format(spans[1][0]) in str(problem)


def test_not_an_mcap_file(bag):
    mcap_file(bag).write_bytes(b"this is not a bag at all, just some text" * 10)
    with pytest.raises(CorruptBagError, match="not an MCAP file"):
        BagReader(bag)


def test_payload_that_does_not_deserialise(tmp_path):
    with BagWriter(tmp_path / "b") as w:
        js = w.add_topic(JS, "sensor_msgs/msg/JointState")
        w.write(js, T0, cdr_bytes(joint_state(0)))
        w.write(js, T0 + 1, b"\x00\x01\x00\x00\xff\xff\xff\x7f")  # a string of 2 GB
        w.write(js, T0 + 2, cdr_bytes(joint_state(2)))
    with BagReader(tmp_path / "b") as reader:
        with pytest.raises(CorruptBagError, match="does not deserialise as sensor_msgs"):
            list(reader.messages())
    with BagReader(tmp_path / "b", strict=False) as reader:
        assert [m.header.stamp.sec for _, m, _ in reader.messages()] == [1000, 1002]


# --- missing pieces and mismatches -----------------------------------------------------------


def test_missing_bag_directory(tmp_path):
    with pytest.raises(BagNotFoundError, match=str(tmp_path / "nope")):
        BagReader(tmp_path / "nope")


def test_missing_metadata_is_an_error_unless_lenient(bag):
    (bag / "metadata.yaml").unlink()
    with pytest.raises(MetadataError, match=r"metadata.yaml: missing.*sample_0.mcap"):
        BagReader(bag)
    with BagReader(bag, strict=False) as reader:  # the MCAP file is self-describing
        assert reader.topics[JS].offered_qos[0]["reliability"] == "best_effort"
        assert len(list(reader.messages())) == 2 * N
        assert isinstance(reader.problems[0], MetadataError)


def test_bad_metadata(bag):
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information: [unclosed")
    with pytest.raises(MetadataError, match="not readable YAML"):
        BagReader(bag)
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information: {version: 9}")
    with pytest.raises(MetadataError, match="storage_identifier"):
        BagReader(bag)


def test_metadata_listing_a_missing_file(bag):
    mcap_file(bag).unlink()
    with pytest.raises(BagNotFoundError, match=r"sample_0.mcap: listed in .*metadata.yaml"):
        BagReader(bag)


def test_missing_topics_are_named(bag):
    with BagReader(bag) as reader:
        with pytest.raises(MissingTopicsError) as err:
            reader.require([JS, "/left/joint_states", "/right/joint_commands"])
        assert "no topic /left/joint_states, /right/joint_commands" in str(err.value)
        assert JS in str(err.value) and str(bag) in str(err.value)
        with pytest.raises(MissingTopicsError):
            next(reader.raw_messages(["/left/joint_states"]))


def test_type_mismatch_is_named(bag):
    with BagReader(bag) as reader:
        with pytest.raises(TypeMismatchError, match=f"{JS} holds sensor_msgs/msg/JointState, "
                           "not geometry_msgs/msg/WrenchStamped"):
            reader.require({JS: WrenchStamped})
        with pytest.raises(TypeMismatchError):
            next(reader.messages(types={FT: JointState}))
        reader.require({JS: "sensor_msgs/msg/JointState", FT: None})
    # metadata.yaml and the MCAP schema disagree
    meta = bag / "metadata.yaml"
    meta.write_text(meta.read_text().replace("type: geometry_msgs/msg/WrenchStamped",
                                             "type: geometry_msgs/msg/Wrench"))
    with pytest.raises(TypeMismatchError, match="Wrench in metadata.yaml but "
                       "geometry_msgs/msg/WrenchStamped in the MCAP schema"):
        BagReader(bag)
    with BagReader(bag, strict=False) as reader:  # the schema is what the bytes follow
        assert reader.topics[FT].type == "geometry_msgs/msg/WrenchStamped"
        assert len(list(reader.messages([FT]))) == N


def test_writer_never_overwrites_and_refuses_a_closed_bag(bag, tmp_path):
    with pytest.raises(BagError, match="exists already"):
        BagWriter(bag).open()
    w = BagWriter(tmp_path / "new")
    with w:
        js = w.add_topic(JS, "sensor_msgs/msg/JointState")
        with pytest.raises(TypeMismatchError):
            w.add_topic(JS, "geometry_msgs/msg/WrenchStamped")
    with pytest.raises(BagError, match="closed"):
        w.write(js, T0, cdr_bytes(joint_state(0)))


def test_zstd_chunks_round_trip(tmp_path):
    with BagWriter(tmp_path / "z", compression="zstd") as w:
        for i in range(20):
            w.write_message(JS, joint_state(i), T0 + i)
    with AnyReader([tmp_path / "z"]) as reader:
        assert sum(1 for _ in reader.messages()) == 20
    with BagReader(tmp_path / "z") as reader:
        assert [m.header.stamp.sec for _, m, _ in reader.messages()] == list(range(1000, 1020))
