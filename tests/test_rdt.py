"""RDT codec (pure), the Net F/T client, and the client against the emulator
over real UDP sockets on 127.0.0.1 (no ROS)."""

from __future__ import annotations

import math
import socket
import struct
import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from conftest import wait_for as _wait_for
from exo_drivers.errors import (
    DecodeError,
    DriverInitializationError,
    DriverOperationError,
)
from exo_drivers.netft import FtSample, NetFTClient, TareBuffer
from exo_drivers.netft_emulator import MINI40_RANGE, NetFTEmulator
from exo_drivers.rdt import (
    MAX_RECORDS_PER_DATAGRAM,
    RDT_PORT,
    RECORD_SIZE,
    REQUEST_HEADER,
    STATUS_ERROR_SUMMARY,
    STATUS_MONITOR_LATCHED,
    STATUS_SATURATION,
    Calibration,
    Command,
    RdtRecord,
    RdtRequest,
    RdtStatus,
    SequenceTracker,
    decode_datagram,
    decode_request,
    encode_record,
    encode_records,
    encode_request,
)

TIMEOUT = 10.0  # [s] generous: the machine is shared
U32 = st.integers(0, 2**32 - 1)
I32 = st.integers(-(2**31), 2**31 - 1)


def wait_for(condition: Callable[[], Any], timeout: float = TIMEOUT, what: str = "condition") -> Any:
    """conftest's wait_for with this file's timeout and poll period."""
    return _wait_for(condition, timeout, what, 0.0005)


def polling(client: NetFTClient, condition: Callable[[], Any]) -> Callable[[], Any]:
    """``condition`` evaluated after a poll (the client must keep reading meanwhile)."""
    return lambda: (client.poll(), condition())[1]


def next_sample(client: NetFTClient, accept: Callable[[FtSample], bool] = lambda s: True,
                what: str = "a sample") -> FtSample:
    """The first polled sample that ``accept`` takes."""
    def poll() -> FtSample | None:
        sample = client.poll()
        return sample if sample is not None and accept(sample) else None
    return wait_for(poll, what=what)


# =========================================================================== codec

def test_constants_are_the_manuals():
    assert RDT_PORT == 49152 and REQUEST_HEADER == 0x1234 and RECORD_SIZE == 36
    assert {c.name: c.value for c in Command} == {
        "STOP": 0x0000, "START_REALTIME": 0x0002, "START_BUFFERED": 0x0003,
        "START_MULTI_UNIT": 0x0004, "RESET_THRESHOLD_LATCH": 0x0041, "SET_SOFTWARE_BIAS": 0x0042}


def test_encode_request_is_big_endian():
    assert encode_request(Command.START_REALTIME) == bytes.fromhex("1234 0002 00000000")
    assert encode_request(Command.SET_SOFTWARE_BIAS) == bytes.fromhex("1234 0042 00000000")
    assert encode_request(Command.START_BUFFERED, 0x01020304) == bytes.fromhex("1234 0003 01020304")
    assert encode_request(0x0000, 2**32 - 1) == struct.pack(">HHI", 0x1234, 0, 2**32 - 1)


@pytest.mark.parametrize("command, count", [(0x0001, 0), (0x0043, 0), (True, 0),
                                            (Command.STOP, -1), (Command.STOP, 2**32),
                                            (Command.STOP, 1.0)])
def test_encode_request_refuses(command, count):
    with pytest.raises(ValueError):
        encode_request(command, count)


@pytest.mark.parametrize("command", list(Command))
def test_request_round_trip(command):
    assert decode_request(encode_request(command, 77)) == RdtRequest(command, 77)


@pytest.mark.parametrize("data, message", [
    (b"", "must be 8 bytes, got 0"),
    (bytes.fromhex("1234 0002 000000"), "got 7"),
    (bytes.fromhex("1234 0002 00000000 00"), "got 9"),
    (bytes.fromhex("3412 0002 00000000"), "header is 0x3412"),
    (bytes.fromhex("1234 0001 00000000"), "unknown RDT command 0x0001"),
])
def test_decode_request_errors(data, message):
    with pytest.raises(DecodeError, match=message):
        decode_request(data)


def test_decode_record_against_hand_built_bytes():
    counts = (1_000_000, -2_500_000, 0, -1, 2**31 - 1, -(2**31))
    data = struct.pack(">IIIiiiiii", 7, 2**32 - 1, 0x80020000, *counts)
    assert data[:12] == bytes.fromhex("00000007 ffffffff 80020000")
    assert data[12:20] == bytes.fromhex("000f4240 ffd9da60")  # 1e6, -2.5e6, two's complement
    (record,) = decode_datagram(data)
    assert record == RdtRecord(7, 2**32 - 1, 0x80020000, counts)
    assert encode_record(7, 2**32 - 1, 0x80020000, counts) == data


def test_buffered_datagram_keeps_record_order():
    records = [RdtRecord(100, 5000 + i, 0, (i, -i, 2 * i, -2 * i, 3 * i, -3 * i))
               for i in range(MAX_RECORDS_PER_DATAGRAM)]
    data = b"".join(struct.pack(">IIIiiiiii", r.rdt_sequence, r.ft_sequence, r.status, *r.counts)
                    for r in records)
    assert encode_records(records) == data
    assert decode_datagram(data) == records
    assert decode_datagram(memoryview(bytearray(data))[:2 * RECORD_SIZE]) == records[:2]


@pytest.mark.parametrize("size, message", [
    (0, "empty RDT datagram"),
    (1, "short RDT datagram: 1 bytes"),
    (35, "short RDT datagram: 35 bytes"),
    (37, "37 bytes is not a whole number of 36-byte records"),
    (36 * 3 - 1, "not a whole number"),
    (36 * 41, "holds 41 records, at most 40"),
    (65507 // 36 * 36, "at most 40"),
])
def test_decode_datagram_errors(size, message):
    with pytest.raises(DecodeError, match=message):
        decode_datagram(b"\x01" * size)


@pytest.mark.parametrize("fields", [
    (-1, 0, 0, (0,) * 6), (2**32, 0, 0, (0,) * 6), (0, 0, 2**32, (0,) * 6),
    (0, 0, 0, (2**31,) + (0,) * 5), (0, 0, 0, (0,) * 5),
])
def test_encode_record_refuses(fields):
    with pytest.raises(ValueError):
        encode_record(*fields)


@given(st.binary(max_size=2000))
def test_random_bytes_decode_or_raise_decode_error(data):
    try:
        records = decode_datagram(data)
    except DecodeError:
        return
    assert len(records) * RECORD_SIZE == len(data) and 1 <= len(records) <= 40


@given(st.binary(max_size=16))
def test_random_requests_decode_or_raise_decode_error(data):
    try:
        request = decode_request(data)
    except DecodeError:
        return
    assert encode_request(request.command, request.sample_count) == data


@given(st.lists(st.builds(RdtRecord, U32, U32, U32, st.tuples(I32, I32, I32, I32, I32, I32)),
                min_size=1, max_size=40))
def test_record_round_trip(records):
    assert decode_datagram(encode_records(records)) == records


# --------------------------------------------------------------------------- status

@pytest.mark.parametrize("word, error, saturated, latched, faults", [
    (0, False, False, False, ()),
    (STATUS_SATURATION, True, True, False, ()),
    (STATUS_ERROR_SUMMARY | STATUS_SATURATION, True, True, False, ()),
    (STATUS_ERROR_SUMMARY, True, False, False, ()),
    (STATUS_MONITOR_LATCHED, False, False, True, ()),
    (1 << 18 | 1 << 30, True, False, False, (18, 30)),
    (0x0000_00FF, False, False, False, ()),  # low bits: not interpreted
])
def test_status_flags(word, error, saturated, latched, faults):
    status = RdtStatus(word)
    assert (status.is_error, status.saturated, status.monitor_latched, status.fault_bits) == \
        (error, saturated, latched, faults)
    assert status.healthy == (word == 0)


def test_status_describe():
    assert RdtStatus(0).describe() == "healthy"
    text = RdtStatus(STATUS_ERROR_SUMMARY | STATUS_SATURATION | 1 << 21).describe()
    assert text == "error summary, saturation/A-D error, fault bits 21"


# --------------------------------------------------------------------------- units

def test_calibration_to_si():
    cal = Calibration(counts_per_force=1_000_000, counts_per_torque=1_000)
    si = cal.to_si((1_000_000, -2_500_000, 1, 500, -1_000, 2**31 - 1))
    assert si.shape == (6,)
    np.testing.assert_array_equal(si, [1.0, -2.5, 1e-6, 0.5, -1.0, (2**31 - 1) / 1000])
    out = np.empty(6)
    assert cal.to_si((1, 2, 3, 4, 5, 6), out=out) is out
    assert cal.to_counts([1.0, -2.5, 1e-6, 0.5, -1.0, 3.0]) == (1_000_000, -2_500_000, 1,
                                                                500, -1_000, 3_000)
    assert cal.to_counts([1e9, -1e9, 0, 0, 0, 0])[:2] == (2**31 - 1, -(2**31))  # clipped to i32


@pytest.mark.parametrize("cpf, cpt", [(0, 1), (-1.0, 1), (1, math.nan), (1, math.inf),
                                      (True, 1), ("1e6", 1)])
def test_calibration_refuses(cpf, cpt):
    with pytest.raises(ValueError, match="positive finite"):
        Calibration(cpf, cpt)


# --------------------------------------------------------------------------- sequence

def feed(tracker: SequenceTracker, numbers: list[int]) -> list[bool]:
    return [tracker.feed(n % 2**32) for n in numbers]


def test_sequence_in_order_gap_reorder_duplicate():
    t = SequenceTracker()
    assert feed(t, [1, 2, 3]) == [True] * 3 and (t.lost, t.reordered) == (0, 0)
    assert feed(t, [6]) == [True] and t.lost == 2          # 4, 5 missing
    assert feed(t, [5]) == [False] and (t.lost, t.reordered) == (1, 1)  # 5 came late
    assert feed(t, [5]) == [False] and (t.lost, t.reordered) == (1, 2)  # duplicate
    assert feed(t, [6]) == [False] and (t.lost, t.reordered) == (1, 3)  # duplicate of last
    assert feed(t, [7]) == [True] and t.last == 7 and t.received == 8


def test_sequence_wraps_around():
    t = SequenceTracker()
    assert feed(t, [2**32 - 2, 2**32 - 1, 0, 1]) == [True] * 4 and t.lost == 0
    assert feed(t, [2**32 - 1]) == [False] and t.reordered == 1
    t.reset()
    assert feed(t, [2**32 - 1, 2]) == [True, True] and t.lost == 2  # 0 and 1 lost
    assert feed(t, [0]) == [False] and t.lost == 1


def test_sequence_numbers_before_the_first_are_not_lost_when_late():
    t = SequenceTracker()
    assert feed(t, [10, 8]) == [True, False] and (t.lost, t.reordered) == (0, 1)


def test_sequence_resyncs_after_a_restart_of_the_numbering():
    t = SequenceTracker(resync_after=3)
    feed(t, list(range(1000, 1100)))
    assert feed(t, [1, 2, 3, 4]) == [False, False, True, True]
    assert (t.resyncs, t.last, t.lost) == (1, 4, 0)
    t.restart()  # a new stream: accepted at once, counters kept
    assert feed(t, [1]) == [True] and t.received == 105


@given(st.integers(0, 2**32 - 1), st.sets(st.integers(1, 60), max_size=40), st.randoms())
def test_sequence_loss_is_what_never_arrived(base, later, rnd):
    numbers = [base + k for k in sorted(later)]
    rnd.shuffle(numbers)
    t = SequenceTracker()
    accepted = feed(t, [base, *numbers])
    span = max(later, default=0) + 1
    assert t.lost == span - 1 - len(later)
    assert sum(accepted) + t.reordered == 1 + len(later)
    assert t.last == (base + span - 1) % 2**32


# --------------------------------------------------------------------------- tare

def test_tare_buffer_mean_of_the_last_samples():
    tare = TareBuffer(3)
    with pytest.raises(ValueError, match="only 0 of 3"):
        tare.mean()
    for k in range(5):
        tare.push(np.full(6, float(k)))
    assert len(tare) == 3
    np.testing.assert_allclose(tare.mean(), np.full(6, 3.0))  # mean of 2, 3, 4
    with pytest.raises(ValueError):
        TareBuffer(0)


# =========================================================================== client, fake box

@pytest.fixture
def fake_box() -> Iterator[socket.socket]:
    """A plain UDP socket standing in for the box: exact control of the datagrams."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        sock.settimeout(TIMEOUT)
        yield sock


def rec(seq: int, fx: int = 0, status: int = 0, ft: int | None = None) -> bytes:
    return encode_record(seq, seq if ft is None else ft, status, (fx, 0, 0, 0, 0, 0))


def send_and_poll(box: socket.socket, client: NetFTClient, *datagrams: bytes) -> FtSample | None:
    """Send, then poll until the client's socket has taken all of them."""
    for data in datagrams:
        box.sendto(data, client.local_address)
    # Loopback delivery is synchronous: one poll drains everything sent.
    return client.poll()


def test_client_sends_the_requests(fake_box):
    with NetFTClient(*fake_box.getsockname()) as client:
        client.start_streaming(sample_count=5, buffered=True)
        client.stop_streaming()
        client.set_software_bias()
        client.reset_threshold_latch()
        client.start_streaming()
        got = [fake_box.recvfrom(64) for _ in range(5)]
    assert {sender for _, sender in got} == {client.local_address}
    assert [decode_request(data) for data, _ in got] == [
        RdtRequest(Command.START_BUFFERED, 5), RdtRequest(Command.STOP),
        RdtRequest(Command.SET_SOFTWARE_BIAS), RdtRequest(Command.RESET_THRESHOLD_LATCH),
        RdtRequest(Command.START_REALTIME)]
    assert got[0][0] == bytes.fromhex("1234 0003 00000005")


def test_client_keeps_the_newest_and_counts_the_rest(fake_box):
    with NetFTClient(*fake_box.getsockname(), Calibration(1000, 1000)) as client:
        assert client.poll() is None
        sample = send_and_poll(fake_box, client, rec(1, 1000), rec(2, 2000), rec(3, 3000))
        assert (sample.rdt_sequence, sample.wrench[0], sample.valid) == (3, 3.0, True)
        assert client.poll() is None  # nothing new
        sample = send_and_poll(fake_box, client, rec(4), rec(7), rec(6))  # 5 lost, 6 late
        assert sample.rdt_sequence == 7
        stats = client.statistics
        assert (stats.received, stats.dropped, stats.lost, stats.reordered) == (6, 3, 1, 1)
        assert send_and_poll(fake_box, client, rec(5)) is None  # late: not a new sample
        assert (client.statistics.lost, client.statistics.reordered) == (0, 2)


def test_client_buffered_datagrams_either_numbering(fake_box):
    with NetFTClient(*fake_box.getsockname()) as client:
        shared = b"".join(rec(1, fx=k, ft=100 + k) for k in range(10))  # the box numbers packets
        sample = send_and_poll(fake_box, client, shared)
        assert (sample.ft_sequence, sample.counts[0]) == (109, 9)
        per_record = b"".join(rec(2 + k, fx=k) for k in range(10))  # or it numbers records
        sample = send_and_poll(fake_box, client, per_record)
        assert sample.rdt_sequence == 11
        stats = client.statistics
        assert (stats.received, stats.dropped, stats.lost, stats.reordered) == (20, 18, 0, 0)


def test_client_drops_malformed_and_foreign_datagrams(fake_box):
    with NetFTClient(*fake_box.getsockname()) as client, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as stranger:
        stranger.bind(("127.0.0.1", 0))
        assert send_and_poll(fake_box, client, b"", b"\x00" * 35, rec(1) + b"\x00",
                             b"\x12" * 36 * 41) is None
        stranger.sendto(rec(50, fx=123), client.local_address)
        assert client.poll() is None
        stats = client.statistics
        assert (stats.malformed, stats.foreign, stats.received) == (4, 1, 0)
        assert "longer than 1440 bytes" in client.last_decode_error
        assert client.last_foreign == stranger.getsockname()
        assert send_and_poll(fake_box, client, rec(1, fx=5)).counts[0] == 5  # still serving


def test_client_marks_error_records_invalid(fake_box):
    with NetFTClient(*fake_box.getsockname()) as client:
        sample = send_and_poll(fake_box, client, rec(1, status=STATUS_SATURATION))
        assert not sample.valid and sample.status.saturated
        sample = send_and_poll(fake_box, client, rec(2, status=STATUS_MONITOR_LATCHED))
        assert sample.valid and sample.status.monitor_latched


def test_client_socket_errors():
    with pytest.raises(DriverInitializationError, match="cannot bind"):
        NetFTClient("127.0.0.1", bind_address="192.0.2.1")  # not a local address
    with pytest.raises(ValueError):
        NetFTClient("127.0.0.1", port=0)
    client = NetFTClient("127.0.0.1", 49152)
    client.close()
    client.close()
    assert client.closed
    with pytest.raises(DriverOperationError):
        client.poll()
    with pytest.raises(DriverOperationError):
        client.stop_streaming()


# =========================================================================== client ↔ emulator

WRENCH = (1.5, -2.25, 100.0, 0.125, -1.5, 1.999)  # [N, N·m], inside the Mini40 range


@pytest.fixture
def box() -> Iterator[NetFTEmulator]:
    with NetFTEmulator(wrench=WRENCH, counts_per_force=1_000_000, counts_per_torque=2_000) as b:
        yield b


@pytest.fixture
def client(box) -> Iterator[NetFTClient]:
    with NetFTClient(*box.address, Calibration(1_000_000, 2_000)) as c:
        yield c


def test_end_to_end_values_and_units(box, client):
    client.start_streaming()
    sample = next_sample(client)
    np.testing.assert_allclose(sample.wrench, WRENCH, atol=0.5 / 2_000)
    assert sample.counts == (1_500_000, -2_250_000, 100_000_000, 250, -3_000, 3_998)
    assert sample.valid and sample.status.healthy
    assert box.command_counts[Command.START_REALTIME] == 1 and box.client == client.local_address
    samples = [next_sample(client) for _ in range(20)]
    assert all(b.rdt_sequence > a.rdt_sequence for a, b in zip(samples, samples[1:]))
    assert all(b.stamp >= a.stamp for a, b in zip(samples, samples[1:]))


def test_wrench_from_a_callback():
    with NetFTEmulator(lambda t: (t, 0, 0, 0, 0, -t / 100)) as timed, \
            NetFTClient(*timed.address) as c:
        c.start_streaming()
        first = next_sample(c, lambda s: s.wrench[0] > 0.0)
        later = next_sample(c, lambda s: s.wrench[0] > first.wrench[0] + 0.05, "50 ms later")
        assert later.wrench[5] == pytest.approx(-later.wrench[0] / 100, abs=1e-6)
        # ft_sequence counts samples at 1 kHz; the time argument is in seconds.
        assert later.wrench[0] - first.wrench[0] == pytest.approx(
            (later.ft_sequence - first.ft_sequence) / 1000, abs=2e-6)


def test_buffered_mode_and_sample_count(box, client):
    box.records_per_packet = 10
    client.start_streaming(sample_count=50, buffered=True)
    wait_for(lambda: box.command_counts[Command.START_BUFFERED] == 1, what="the start")
    wait_for(lambda: not box.streaming, what="the end of a 50-record stream")
    sample = next_sample(client, lambda s: True)
    stats = client.statistics
    assert (box.packets_sent, box.records_sent) == (5, 50)
    assert stats.received == 50 and stats.lost == 0
    assert sample.rdt_sequence == 5  # packets
    np.testing.assert_allclose(sample.wrench, WRENCH, atol=0.5 / 2_000)


def test_realtime_sample_count_and_stop(box, client):
    # 10 datagrams fit in the client's small receive buffer (~19) unpolled.
    client.start_streaming(sample_count=10)
    wait_for(lambda: box.command_counts[Command.START_REALTIME] == 1, what="the start")
    wait_for(lambda: not box.streaming, what="the end of a 10-record stream")
    assert client.poll().rdt_sequence == 10
    assert client.statistics.received == 10 and box.records_sent == 10
    client.start_streaming()
    next_sample(client)
    client.stop_streaming()
    wait_for(lambda: box.command_counts[Command.STOP] == 1, what="the stop")
    assert not box.streaming
    sent = box.packets_sent
    client.poll()
    assert client.poll() is None and box.packets_sent == sent


def test_software_bias(box, client):
    client.start_streaming()
    next_sample(client)
    client.set_software_bias()
    sample = next_sample(client, lambda s: abs(s.wrench[2]) < 1e-6, "a biased sample")
    np.testing.assert_allclose(sample.wrench, 0.0, atol=1e-6)
    box.set_wrench((2.5, -2.25, 90.0, 0.125, -1.5, 1.999))
    sample = next_sample(client, lambda s: s.wrench[0] > 0.5, "the biased change")
    np.testing.assert_allclose(sample.wrench, [1.0, 0, -10.0, 0, 0, 0], atol=1e-6)


def test_loss_and_reorder_are_counted(box, client):
    client.start_streaming()
    next_sample(client)
    lost = client.statistics.lost
    box.skip_sequence(5)
    wait_for(polling(client, lambda: client.statistics.lost >= lost + 5), what="5 lost")
    reordered = client.statistics.reordered
    box.reorder_next()
    wait_for(polling(client, lambda: client.statistics.reordered > reordered),
             what="a re-ordered packet")
    next_sample(client)  # and the stream goes on


def test_saturation_and_status_bits(box, client):
    client.start_streaming()
    box.set_wrench((0, 0, 130.0, 0, 0, -2.5))  # beyond ±120 N and ±2 N·m
    sample = next_sample(client, lambda s: not s.valid, "a saturated sample")
    assert sample.status.saturated and sample.status.error_summary
    assert sample.wrench[2] == MINI40_RANGE[2] and sample.wrench[5] == -MINI40_RANGE[5]  # clipped
    box.set_wrench(WRENCH)
    next_sample(client, lambda s: s.valid, "a valid sample again")
    box.set_status(STATUS_ERROR_SUMMARY | 1 << 24)
    sample = next_sample(client, lambda s: not s.valid, "a fault")
    assert sample.status.fault_bits == (24,) and not sample.status.saturated
    box.set_status(STATUS_MONITOR_LATCHED)
    assert next_sample(client, lambda s: s.status.monitor_latched).valid
    client.reset_threshold_latch()
    next_sample(client, lambda s: s.status.healthy, "the latch reset")


def test_malformed_and_foreign_datagrams_are_dropped(box, client):
    client.start_streaming()
    next_sample(client)
    for data in (b"\x00" * 35, b"\x00" * 37, b"\x00" * 36 * 41):
        box.send_raw(data)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as stranger:
        stranger.bind(("127.0.0.1", 0))
        stranger.sendto(encode_record(10**6, 0, 0, (10**9,) * 6), client.local_address)
        wait_for(polling(client, lambda: client.statistics.foreign == 1), what="the foreign one")
        wait_for(polling(client, lambda: client.statistics.malformed == 3), what="3 malformed")
    sample = next_sample(client)
    np.testing.assert_allclose(sample.wrench, WRENCH, atol=0.5 / 2_000)


def test_a_new_start_redirects_the_stream(box, client):
    client.start_streaming()
    next_sample(client)
    with NetFTClient(*box.address, Calibration(1_000_000, 2_000)) as other:
        other.start_streaming()
        wait_for(lambda: box.client == other.local_address, what="the redirect")
        client.poll()  # what came before it
        received = other.statistics.received
        wait_for(polling(other, lambda: other.statistics.received >= received + 20),
                 what="20 records to the new client")
        assert client.poll() is None


def test_emulator_life_cycle_and_bad_requests():
    def broken(t: float) -> tuple[float, ...]:
        raise RuntimeError("simulation crashed")

    box = NetFTEmulator(broken, rate=500.0)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.sendto(b"\x12\x34\x00\x99\x00\x00\x00\x00", box.address)
        sock.sendto(b"hello", box.address)
        wait_for(lambda: box.bad_requests == 2, what="2 bad requests")
        assert box.alive and not box.streaming
        sock.sendto(encode_request(Command.START_REALTIME), box.address)
        wait_for(lambda: not box.alive, what="the thread to die of the callback")
    with pytest.raises(DriverOperationError, match="simulation crashed"):
        box.close()
    box.close()  # idempotent
    with pytest.raises(ValueError):
        NetFTEmulator(rate=0)
    with pytest.raises(ValueError):
        NetFTEmulator(records_per_packet=41)
    with NetFTEmulator() as idle:
        with pytest.raises(DriverOperationError, match="no client"):
            idle.send_raw(b"x")
    assert not idle.alive
