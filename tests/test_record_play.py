"""exo record / exo play over real DDS: publisher -> Recorder -> bag -> rosbags and mcap
readers; bag -> Player -> subscriber; SIGTERM and SIGKILL of a recording process; CLI errors."""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import rclpy
import yaml
from conftest import spin_until, wait_for
from geometry_msgs.msg import WrenchStamped
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rclpy.serialization import deserialize_message
from rosbags.highlevel import AnyReader
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from exo_bag import BagReader, BagWriter, TruncatedBagError, cdr_bytes, recover_bag
from exo_tools import bag_cli
from exo_tools.play import Player
from exo_tools.record import Recorder, run_record

# A namespace of this test's own: nodes of earlier tests (other contexts of this
# process) may linger in the DDS graph for a while under /right.
NS = f"rec{os.getpid()}"
JS, FT = f"/{NS}/joint_states", f"/{NS}/ft/wrist/wrench"
RELIABLE = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
EXO = ("import argparse, sys\nfrom exo_tools import bag_cli\n"
       "p = argparse.ArgumentParser(prog='exo')\n"
       "bag_cli.register(p.add_subparsers(dest='command', required=True))\n"
       "a = p.parse_args(sys.argv[1:])\nsys.exit(a.func(a))\n")


def joint_state(i: int) -> JointState:
    msg = JointState(name=["j1", "j2"], position=[0.001 * i, -0.001 * i])
    msg.header.stamp.sec, msg.header.stamp.nanosec = 10 + i // 1000, (i % 1000) * 1_000_000
    return msg


def wrench(i: int) -> WrenchStamped:
    msg = WrenchStamped()
    msg.wrench.force.x = float(i)
    return msg


class Peer:
    """Publishers (or subscribers) of the test, in a context of their own."""

    def __init__(self) -> None:
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = Node("peer", context=self.context)
        self.executor = EventsExecutor(context=self.context)
        self.executor.add_node(self.node)

    def close(self) -> None:
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


@pytest.fixture
def peer():
    p = Peer()
    yield p
    p.close()


def exo(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", EXO, *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=os.environ.copy())


def parse(*args: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="exo")
    bag_cli.register(parser.add_subparsers(dest="command", required=True))
    return parser.parse_args(args)


def test_recorder_writes_the_received_bytes_for_both_readers(peer, tmp_path):
    js = peer.node.create_publisher(JointState, JS, qos_profile_sensor_data)
    ft = peer.node.create_publisher(WrenchStamped, FT, RELIABLE)
    other = peer.node.create_publisher(JointState, "/left/joint_states", RELIABLE)
    holder: dict[str, object] = {}
    started, stop = threading.Event(), threading.Event()

    def on_start(recorder: Recorder) -> None:
        holder["recorder"] = recorder
        started.set()

    thread = threading.Thread(target=lambda: holder.update(stats=run_record(
        tmp_path / "rec", namespaces=[NS], stop=stop, on_start=on_start,
        flush_period=0.2)))
    thread.start()
    try:
        assert started.wait(20)
        recorder: Recorder = holder["recorder"]  # type: ignore[assignment]
        wait_for(lambda: set(recorder.stats) == {JS, FT}, what="the recorder's subscriptions")
        wait_for(lambda: js.get_subscription_count() and ft.get_subscription_count(),
                 what="matching")
        n = 300
        for i in range(n):  # ~1 kHz
            js.publish(joint_state(i))
            ft.publish(wrench(i))
            other.publish(joint_state(i))
            time.sleep(0.001)
        wait_for(lambda: recorder.received(FT) == n and recorder.received(JS) >= 0.9 * n,
                 what="the messages to arrive")
    finally:
        stop.set()
        thread.join(30)
    stats = holder["stats"]
    assert set(stats.topics) == {JS, FT}  # /left is not under the namespace
    assert stats.dropped == 0 and stats.topics[FT].written == n
    assert stats.topics[JS].written == stats.topics[JS].received
    n_js = stats.topics[JS].written
    bag = tmp_path / "rec"

    with AnyReader([bag]) as reader:
        assert {c.topic: (c.msgtype, c.msgcount) for c in reader.connections} == {
            JS: ("sensor_msgs/msg/JointState", n_js), FT: ("geometry_msgs/msg/WrenchStamped", n)}
        qos = {c.topic: c.ext.offered_qos_profiles[0].reliability.name for c in reader.connections}
        assert qos == {JS: "BEST_EFFORT", FT: "RELIABLE"}
        forces = [reader.deserialize(raw, c.msgtype).wrench.force.x
                  for c, _, raw in reader.messages() if c.topic == FT]
        assert forces == [float(i) for i in range(n)]  # reliable: all, in order
    with open(bag / "rec_0.mcap", "rb") as f:
        decoded = [(ch.topic, d) for _, ch, _, d in make_reader(
            f, decoder_factories=[DecoderFactory()]).iter_decoded_messages()]
    positions = [d.position[0] for t, d in decoded if t == JS]
    assert len(positions) == n_js and positions == sorted(positions)
    with BagReader(bag) as reader:  # the wire bytes, untouched
        for m in reader.raw_messages([JS]):
            i = round(deserialize_message(m.data, JointState).position[0] * 1000)
            assert m.data == cdr_bytes(joint_state(i))


def make_bag(path: Path, n: int = 40, period: int = 10_000_000) -> Path:
    """n joint states and n/2 wrenches, ``period`` ns apart (reliable offers)."""
    with BagWriter(path) as w:
        a = w.add_topic(JS, "sensor_msgs/msg/JointState", [RELIABLE])
        b = w.add_topic(FT, "geometry_msgs/msg/WrenchStamped", [RELIABLE])
        t0 = 1_700_000_000_000_000_000
        for i in range(n):
            w.write(a, t0 + i * period, cdr_bytes(joint_state(i)))
            if i % 2:
                w.write(b, t0 + i * period + 1, cdr_bytes(wrench(i)))
    return path


def _collect(peer: Peer, topics: dict[str, type]) -> dict[str, list]:
    got: dict[str, list] = {t: [] for t in topics}
    for topic, cls in topics.items():
        qos = (QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
               if cls is Clock else QoSProfile(depth=100))
        peer.node.create_subscription(
            cls, topic, lambda m, t=topic: got[t].append((time.monotonic(), m)), qos)
    return got


def test_player_republishes_with_the_bags_timing_and_clock(peer, tmp_path):
    bag = make_bag(tmp_path / "b")
    got = _collect(peer, {JS: JointState, FT: WrenchStamped, "/clock": Clock})
    with BagReader(bag) as reader:
        player = Player(reader, rate=2.0, clock_hz=50.0, context=peer.context)
        try:
            assert spin_until(peer.executor, lambda: player.matched()
                              and player.clock_publisher.get_subscription_count())
            result: dict[str, object] = {}
            thread = threading.Thread(target=lambda: result.update(stats=player.run()))
            thread.start()
            assert spin_until(peer.executor, lambda: len(got[JS]) == 40 and len(got[FT]) == 20)
            thread.join(10)
        finally:
            player.destroy_node()
    stats = result["stats"]
    assert stats.published == {JS: 40, FT: 20} and stats.loops == 1
    assert [m.position[0] for _, m in got[JS]] == [0.001 * i for i in range(40)]
    assert [m.wrench.force.x for _, m in got[FT]] == [float(i) for i in range(1, 40, 2)]
    # timing: 0.39 s of bag at rate 2 takes at least ~0.195 s (a loose lower bound only)
    assert got[JS][-1][0] - got[JS][0][0] >= 0.8 * 0.39 / 2
    assert stats.duration >= 0.8 * 0.39 / 2
    clock = [m.clock.sec * 10**9 + m.clock.nanosec for _, m in got["/clock"]]
    assert stats.clock_ticks >= 1 and clock and clock == sorted(clock)
    assert 1_700_000_000_000_000_000 <= clock[0] and clock[-1] <= 1_700_000_000_000_000_000 + 10**9


def test_player_loops_and_filters_topics(peer, tmp_path):
    bag = make_bag(tmp_path / "b", n=10, period=1_000_000)
    got = _collect(peer, {JS: JointState, FT: WrenchStamped})
    stop = threading.Event()
    with BagReader(bag) as reader:
        player = Player(reader, rate=1.0, loop=True, topics=[JS], context=peer.context)
        try:
            assert set(player.publishers_by_topic) == {JS}
            assert spin_until(peer.executor, player.matched)
            result: dict[str, object] = {}
            thread = threading.Thread(target=lambda: result.update(stats=player.run(stop)))
            thread.start()
            assert spin_until(peer.executor, lambda: len(got[JS]) >= 25)
            stop.set()
            thread.join(10)
        finally:
            player.destroy_node()
    assert result["stats"].loops >= 3 and got[FT] == []
    values = [round(m.position[0] * 1000) for _, m in got[JS]]
    assert values[:20] == list(range(10)) * 2


def _metadata_count(bag: Path) -> int:
    try:
        info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        return int(info["message_count"])
    except (OSError, TypeError, KeyError, yaml.YAMLError):
        return -1


def test_cli_record_closes_on_sigterm_and_survives_sigkill(peer, tmp_path):
    js = peer.node.create_publisher(JointState, JS, RELIABLE)
    bags = {"term": tmp_path / "term", "kill": tmp_path / "kill"}
    procs = {k: exo("record", "--topics", JS, "--out", str(p), "--flush-period", "0.2")
             for k, p in bags.items()}
    try:
        i = 0
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not all(
                _metadata_count(p) > 50 for p in bags.values()):
            js.publish(joint_state(i))  # ~500 Hz until both have flushed chunks on disk
            i += 1
            time.sleep(0.002)
        assert all(_metadata_count(p) > 50 for p in bags.values()), \
            [p.stderr.read() if p.poll() is not None else "running" for p in procs.values()]
        procs["kill"].send_signal(signal.SIGKILL)
        procs["term"].send_signal(signal.SIGTERM)
        out, err = procs["term"].communicate(timeout=30)
        procs["kill"].wait(30)
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()
    assert procs["term"].returncode == 0, err
    assert f"{JS}  sensor_msgs/msg/JointState  written" in out and "0 dropped" in out
    with AnyReader([bags["term"]]) as reader:  # closed cleanly: complete for every reader
        assert reader.message_count == _metadata_count(bags["term"]) > 50

    flushed = _metadata_count(bags["kill"])  # the killed one: its flushed chunks
    with BagReader(bags["kill"], strict=False) as reader:
        kept = [m for m in reader.raw_messages()]
        assert len(kept) >= flushed and all(m.topic == JS for m in kept)
        assert any(isinstance(p, TruncatedBagError) for p in reader.problems)
    assert recover_bag(bags["kill"], tmp_path / "recovered") == len(kept)
    with AnyReader([tmp_path / "recovered"]) as reader:
        assert reader.message_count == len(kept)


def test_cli_errors_are_one_line_naming_the_file(tmp_path, capsys):
    args = parse("play", str(tmp_path / "nope"))
    assert args.func(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"exo play: {tmp_path / 'nope'}: no such bag (directory or .mcap file)"]

    bag = make_bag(tmp_path / "b", n=4)
    args = parse("play", str(bag), "--topics", "/left/joint_states")
    assert args.func(args) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line.startswith(f"exo play: {bag}: no topic /left/joint_states in the bag")

    args = parse("record", "--out", str(bag), "--seconds", "1")
    assert args.func(args) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line == f"exo record: {bag}: exists already and is not an empty directory " \
                   "(a bag is never overwritten)"

    with pytest.raises(SystemExit):
        parse("play", str(bag), "--rate", "0")


def test_cli_plays_what_is_readable_of_a_truncated_bag(tmp_path, capsys):
    bag = tmp_path / "t"
    with BagWriter(bag, chunk_size=1024) as w:
        for i in range(40):
            w.write_message(JS, joint_state(i), 1_000 + i * 100_000)
    mcap = bag / "t_0.mcap"
    mcap.write_bytes(mcap.read_bytes()[:mcap.stat().st_size * 2 // 3])
    with BagReader(bag, strict=False) as reader:
        readable = len(list(reader.raw_messages()))
    args = parse("play", str(bag), "--rate", "10")
    assert args.func(args) == 0
    captured = capsys.readouterr()
    assert f"published {readable} messages on 1 topic " in captured.out
    (warning,) = captured.err.strip().splitlines()
    assert warning.startswith(f"exo play: warning: {mcap}: ends inside a Chunk record")
