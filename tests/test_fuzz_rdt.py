"""Property tests of what reaches the F/T path from the network:
RDT datagrams into the codec and a real :class:`NetFTClient`, requests into
the codec and a real :class:`NetFTEmulator`, over UDP sockets on 127.0.0.1.

Garbage from the box is counted as malformed, datagrams from elsewhere as
foreign, and neither changes what the client reports afterwards: a twin
client that gets only the well-formed datagrams reports the same samples
and statistics. Strategies: ``tests/strategies.py``; a long run:
``HYPOTHESIS_PROFILE=long`` (see docs/testing.md).
"""

from __future__ import annotations

import socket
import struct
from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, find, given, settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, initialize, rule

from conftest import wait_for
from exo_drivers.errors import DecodeError
from exo_drivers.netft import FtSample, NetFTClient
from exo_drivers.netft_emulator import NetFTEmulator
from exo_drivers.rdt import (
    MAX_DATAGRAM_SIZE,
    MAX_RECORDS_PER_DATAGRAM,
    RECORD_SIZE,
    REQUEST_HEADER,
    Calibration,
    RdtRequest,
    decode_datagram,
    decode_request,
    encode_record,
)
from strategies import (
    COUNTS,
    OFFSETS,
    U32,
    box_requests,
    datagrams,
    examples,
    garbage,
    mutated,
    mutation_of,
    records,
    requests,
    timeout,
)

pytestmark = timeout()  # pytest.ini's 300 s, scaled for a long run
U32_MODULUS = 1 << 32
CALIBRATION = Calibration(1000.0, 2000.0)


# =========================================================================== oracles

def rdt_outcome(payload: bytes) -> int | None:
    """Records in a datagram by the RDT layout (1-40 whole 36-byte records),
    or None when the client must count it as malformed."""
    size = len(payload)
    if size == 0 or size % RECORD_SIZE or size > MAX_DATAGRAM_SIZE:
        return None
    return size // RECORD_SIZE


def check_decode_datagram(payload: bytes) -> None:
    """decode_datagram gives the records the layout says, each re-encoding to
    its bytes, or a DecodeError with a reason."""
    expected = rdt_outcome(payload)
    try:
        decoded = decode_datagram(payload)
    except DecodeError as exc:
        assert expected is None, f"refused a well-formed {len(payload)}-byte datagram: {exc}"
        assert str(exc), "DecodeError without a reason"
        return
    assert expected is not None and len(decoded) == expected, \
        f"a {len(payload)}-byte datagram decoded to {len(decoded)} records"
    for k, r in enumerate(decoded):
        assert encode_record(r.rdt_sequence, r.ft_sequence, r.status, r.counts) \
            == payload[k * RECORD_SIZE:(k + 1) * RECORD_SIZE], f"record {k} does not re-encode"


def check_decode_request(payload: bytes) -> None:
    """decode_request gives a request that re-encodes to the bytes, or a
    DecodeError with a reason."""
    try:
        request = decode_request(payload)
    except DecodeError as exc:
        assert str(exc), "DecodeError without a reason"
        return
    assert isinstance(request, RdtRequest), f"decode_request returned {request!r}"
    assert struct.pack("!HHI", REQUEST_HEADER, int(request.command), request.sample_count) \
        == bytes(payload), f"request {request!r} does not re-encode to {payload!r}"


def same_sample(a: FtSample | None, b: FtSample | None) -> bool:
    """Field by field (the wrench bit for bit)."""
    if a is None or b is None:
        return a is b
    return (a.rdt_sequence, a.ft_sequence, a.status, a.counts, a.valid) == \
        (b.rdt_sequence, b.ft_sequence, b.status, b.counts, b.valid) and \
        bool(np.array_equal(a.wrench, b.wrench))


def sequence_state(client: NetFTClient) -> tuple[int, ...]:
    """What the client's sequence tracking reports."""
    s = client.statistics
    return s.received, s.lost, s.reordered, s.dropped, s.resyncs


class RdtRig:
    """A client and its twin on 127.0.0.1, a socket standing in for the box and
    a stranger's socket; a context manager.

    :meth:`feed` sends one datagram to the client (and, when it is from the
    box and well formed, to the twin) and polls both: the client's counters
    must match the layout and the twin must report the same. Loopback
    delivery is synchronous, so one poll drains what was sent.
    """

    def __init__(self) -> None:
        self.box = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.client = self.twin = None
        try:
            self.box.bind(("127.0.0.1", 0))
            self.stranger.bind(("127.0.0.1", 0))
            self.client = NetFTClient(*self.box.getsockname(), CALIBRATION)
            self.twin = NetFTClient(*self.box.getsockname(), CALIBRATION)
        except BaseException:
            self.close()
            raise
        self.expected = {"received": 0, "malformed": 0, "foreign": 0}
        self.last: int | None = None
        """The newest rdt_sequence the client returned."""

    def __enter__(self) -> RdtRig:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        for closable in (self.client, self.twin, self.box, self.stranger):
            if closable is not None:
                closable.close()

    def feed(self, from_box: bool, payload: bytes) -> FtSample | None:
        """Send one datagram, poll, check; the client's sample (or None)."""
        records_in = rdt_outcome(payload)
        if from_box:
            self.box.sendto(payload, self.client.local_address)
            if records_in is not None:
                self.box.sendto(payload, self.twin.local_address)
                self.expected["received"] += records_in
            else:
                self.expected["malformed"] += 1
        else:
            self.stranger.sendto(payload, self.client.local_address)
            self.expected["foreign"] += 1
        error_before = self.client.last_decode_error
        sample = self.client.poll()
        twin = self.twin.poll() if from_box and records_in is not None else None
        stats = self.client.statistics
        got = {"received": stats.received, "malformed": stats.malformed,
               "foreign": stats.foreign}
        assert got == self.expected, f"client counted {got}, expected {self.expected}"
        if from_box and records_in is None:  # a clear error: why it was refused
            assert self.client.last_decode_error, "malformed datagram without a reason"
        else:
            assert self.client.last_decode_error == error_before
        assert same_sample(sample, twin), f"client and twin differ: {sample} vs {twin}"
        assert sequence_state(self.client) == sequence_state(self.twin), \
            f"garbage changed the client's sequence state: {stats} vs {self.twin.statistics}"
        if sample is not None:
            self.last = sample.rdt_sequence
        return sample

    def check_good(self, counts: tuple[int, ...] = (1, -2, 3, -4, 5, -6),
                   sequence: int | None = None) -> None:
        """A healthy record numbered after the newest one comes out of both
        clients with the calibrated wrench."""
        if sequence is None:
            sequence = 0 if self.last is None else (self.last + 1) % U32_MODULUS
        sample = self.feed(True, encode_record(sequence, 7, 0, counts))
        assert sample is not None and sample.rdt_sequence == sequence \
            and sample.counts == tuple(counts) and sample.valid, \
            f"a good record (rdt_sequence {sequence}) after the garbage gave {sample}"
        expected = np.divide(counts, [1000.0] * 3 + [2000.0] * 3)
        assert np.array_equal(sample.wrench, expected), f"wrench {sample.wrench} != {expected}"


# =========================================================================== codecs

@settings(max_examples=examples(0.5))  # datagrams of up to 4000 bytes: dear to draw
@given(datagrams)
def test_decode_datagram_takes_the_layout_or_raises_decode_error(payload: bytes) -> None:
    check_decode_datagram(payload)


@given(requests())
def test_decode_request_of_any_bytes_re_encodes_or_raises_decode_error(payload: bytes) -> None:
    check_decode_request(payload)


# =========================================================================== the client

class ClientReceivePath(RuleBasedStateMachine):
    """A real client (and its twin) fed datagrams one at a time, numbered
    around the newest record it returned: fresh, skipped, stale, far ahead,
    wrapped; garbage and mutated ones in between, some from a stranger.
    Every step checks the counters and the twin (:meth:`RdtRig.feed`)."""

    def __init__(self) -> None:
        super().__init__()
        self.rig = RdtRig()

    def first(self, offset: int) -> int:
        base = 0 if self.rig.last is None else self.rig.last
        return (base + offset) % U32_MODULUS

    @initialize(start=U32)
    def box_starts(self, start: int) -> None:
        """The box's first record (any number): the client starts from it."""
        self.rig.check_good(sequence=start)

    @rule(data=st.data(), offset=OFFSETS)
    def box_sends_records(self, data: st.DataObject, offset: int) -> None:
        self.rig.feed(True, data.draw(records(self.first(offset))))

    @rule(data=st.data(), offset=OFFSETS)
    def box_sends_mutated_records(self, data: st.DataObject, offset: int) -> None:
        self.rig.feed(True, data.draw(mutated(self.first(offset))))

    @rule(payload=garbage)
    def box_sends_garbage(self, payload: bytes) -> None:
        self.rig.feed(True, payload)  # random bytes of a whole record count may decode

    @rule(payload=datagrams, data=st.data(), offset=OFFSETS)
    def stranger_sends(self, payload: bytes, data: st.DataObject, offset: int) -> None:
        if data.draw(st.booleans()):  # records the client would take from the box
            payload = data.draw(records(self.first(offset)))
        assert self.rig.feed(False, payload) is None

    @rule(counts=st.tuples(*[COUNTS] * 6))
    def box_sends_the_next_record(self, counts: tuple[int, ...]) -> None:
        """After whatever came before, the next record comes out."""
        self.rig.check_good(counts)

    def teardown(self) -> None:
        self.rig.close()


TestClientReceivePath = ClientReceivePath.TestCase
TestClientReceivePath.settings = settings(
    max_examples=examples(0.15), stateful_step_count=40,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def test_client_refuses_oversized_datagrams_whatever_their_content() -> None:
    with RdtRig() as rig:
        for size in (MAX_RECORDS_PER_DATAGRAM * RECORD_SIZE + 1, 41 * RECORD_SIZE, 4000):
            payload = (encode_record(1, 1, 0, (1,) * 6) * (size // RECORD_SIZE + 1))[:size]
            assert rig.feed(True, payload) is None
        assert rig.client.statistics.malformed == 3
        assert "longer than 1440 bytes" in rig.client.last_decode_error
        rig.check_good()


def test_the_rig_sees_a_client_that_takes_garbage() -> None:
    """The oracle can fail: a datagram the client counts differently from the
    layout (here: the rig told a well-formed one is garbage) is reported."""
    with RdtRig() as rig:
        rig.expected["malformed"] += 1  # as if the next, good, datagram were malformed
        with pytest.raises(AssertionError, match="client counted"):
            rig.check_good()


# =========================================================================== the box

@settings(max_examples=examples(0.1), deadline=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(box_requests, max_size=20))
def test_emulator_counts_bad_requests_and_keeps_serving(batch: list[bytes]) -> None:
    """The box side, over real sockets: garbage requests (a valid header with
    any command and count among them) are counted, and a client still gets a
    stream."""
    refused = 0
    for request in batch:
        try:
            decode_request(request)
        except DecodeError:
            refused += 1
    with NetFTEmulator(wrench=(1.0, 2.0, 3.0, 0.1, 0.2, 0.3)) as box, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as stranger:
        stranger.bind(("127.0.0.1", 0))
        for request in batch:
            stranger.sendto(request, box.address)
        wait_for(lambda: box.bad_requests >= refused, what="the box to read the requests")
        with NetFTClient(*box.address) as client:
            client.start_streaming()
            sample = wait_for(client.poll, what="a sample after the garbage")
            client.stop_streaming()
        assert box.bad_requests == refused and box.alive and sample.valid


# =========================================================================== reach

def _decodes(payload: bytes) -> bool:
    """Whether decode_request takes ``payload``."""
    try:
        decode_request(payload)
    except DecodeError:
        return False
    return True


@pytest.mark.parametrize("strategy, condition", [
    (datagrams, lambda p: rdt_outcome(p) is None),
    (datagrams, lambda p: (rdt_outcome(p) or 0) > 1),
    (garbage, lambda p: len(p) > MAX_DATAGRAM_SIZE),
    (mutation_of(encode_record(1, 2, 3, (4,) * 6)), lambda p: rdt_outcome(p) is not None),
    (requests(), _decodes),
    (requests(), lambda p: not _decodes(p)),
], ids=["malformed", "buffered", "oversized", "mutated-still-valid", "request-ok",
        "request-refused"])
def test_the_strategies_reach_both_outcomes(strategy: st.SearchStrategy[bytes],
                                            condition: Callable[[bytes], bool]) -> None:
    """No property above is vacuous: its inputs are refused and accepted."""
    find(strategy, condition, settings=settings(max_examples=2000, phases=[Phase.generate],
                                                database=None))
