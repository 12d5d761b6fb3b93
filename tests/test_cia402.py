"""CiA 402 codec: state machine, PDO layouts, bus load, unit conversion."""

from __future__ import annotations

import math
import struct
import tracemalloc

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from exo_drivers import cia402
from exo_drivers.canopen_master import check_bus_loads, parse_buses
from exo_drivers.cia402 import FeedbackDecoder, JointScaling, PdoLayout, State
from exo_drivers.errors import DecodeError, DriverInitializationError


@pytest.mark.parametrize("word, state", [
    (0x0040, State.SWITCH_ON_DISABLED), (0x0250, State.SWITCH_ON_DISABLED),
    (0x0021, State.READY_TO_SWITCH_ON), (0x0231, State.READY_TO_SWITCH_ON),
    (0x0023, State.SWITCHED_ON), (0x0027, State.OPERATION_ENABLED),
    (0x0637, State.OPERATION_ENABLED), (0x0007, State.QUICK_STOP_ACTIVE),
    (0x0008, State.FAULT), (0x0218, State.FAULT), (0x000F, State.FAULT_REACTION_ACTIVE),
])
def test_statusword_decoding_follows_the_masks(word, state):
    assert cia402.state_from_statusword(word) is state
    assert cia402.state_from_statusword(cia402.statusword_of(state)) is state


@given(st.integers(0, 0xFFFF))
def test_any_statusword_gives_a_state_or_decode_error(word):
    try:
        cia402.state_from_statusword(word)
    except DecodeError as exc:
        assert f"0x{word:04X}" in str(exc)


def walk(state: State, enable: bool, steps: int = 8) -> list[State]:
    """Master and drive stepping together, as over RPDO/TPDO."""
    trail, previous = [state], 0
    for _ in range(steps):
        word = cia402.next_controlword(state, enable, previous)
        state = cia402.drive_transition(state, word, previous)
        previous = word
        trail.append(state)
    return trail


@pytest.mark.parametrize("start", list(State))
def test_master_reaches_operation_enabled_from_every_state(start):
    assert walk(start, True)[-1] is State.OPERATION_ENABLED


def test_fault_reset_needs_a_rising_edge_of_bit_7():
    assert cia402.drive_transition(State.FAULT, 0x80, previous=0x80) is State.FAULT
    assert cia402.drive_transition(State.FAULT, 0x80, previous=0x00) is State.SWITCH_ON_DISABLED
    trail = walk(State.FAULT, True)
    assert trail[1] is State.SWITCH_ON_DISABLED


def test_torque_off_leaves_operation_enabled():
    trail = walk(State.OPERATION_ENABLED, False, 3)
    assert State.OPERATION_ENABLED not in trail[1:]


def test_standard_transitions():
    t = cia402.drive_transition
    assert t(State.SWITCH_ON_DISABLED, 0x06) is State.READY_TO_SWITCH_ON  # 2
    assert t(State.READY_TO_SWITCH_ON, 0x07) is State.SWITCHED_ON  # 3
    assert t(State.SWITCHED_ON, 0x0F) is State.OPERATION_ENABLED  # 4
    assert t(State.OPERATION_ENABLED, 0x07) is State.SWITCHED_ON  # 5
    assert t(State.OPERATION_ENABLED, 0x06) is State.READY_TO_SWITCH_ON  # 8
    assert t(State.OPERATION_ENABLED, 0x00) is State.SWITCH_ON_DISABLED  # 9
    assert t(State.OPERATION_ENABLED, 0x02) is State.QUICK_STOP_ACTIVE  # 11
    assert t(State.QUICK_STOP_ACTIVE, 0x00) is State.SWITCH_ON_DISABLED  # 12
    assert t(State.SWITCH_ON_DISABLED, 0x0F) is State.SWITCH_ON_DISABLED  # no jump


def test_pdo_layouts_are_packed_little_endian():
    tpdo1 = PdoLayout(cia402.TPDO1)
    assert tpdo1.size == 8
    data = tpdo1.pack(0x0627, -123456, -250)
    assert data == struct.pack("<Hih", 0x0627, -123456, -250)
    assert tpdo1.decode(data) == (0x0627, -123456, -250)
    assert PdoLayout(cia402.TPDO2).size == 4 and PdoLayout(cia402.RPDO1).size == 4
    assert cia402.POSITION_ENTRY.mapping == 0x60640020
    with pytest.raises(DecodeError, match="expected 8"):
        tpdo1.decode(data[:7])
    with pytest.raises(DriverInitializationError, match="exceeds 8"):
        PdoLayout(cia402.TPDO1 + cia402.TPDO2)


@given(st.binary(max_size=12))
def test_random_payloads_decode_or_raise_decode_error(data):
    layout = PdoLayout(cia402.TPDO1)
    try:
        values = layout.decode(data)
    except DecodeError:
        assert len(data) != 8
    else:
        assert len(values) == 3


def test_frame_times_match_the_reference_ranges():
    # docs/reference/cia402.md: an 8-byte PDO 111-135 µs, a SYNC about 50 µs at 1 Mbit/s.
    assert cia402.frame_time(8, worst_case=False) == pytest.approx(111e-6)
    assert cia402.frame_time(8) == pytest.approx(135e-6)
    assert 47e-6 <= cia402.frame_time(0) <= 55e-6


@pytest.mark.parametrize("data_bytes, bits", [(0, 55), (4, 95), (8, 135)])
def test_frame_time_is_overhead_data_and_worst_case_stuffing(data_bytes, bits):
    # 47 bits of overhead + 8n data bits + floor((34 + 8n - 1) / 4) stuff bits.
    assert 47 + 8 * data_bytes + (34 + 8 * data_bytes - 1) // 4 == bits
    assert cia402.frame_time(data_bytes) == pytest.approx(bits * 1e-6)
    assert cia402.frame_time(data_bytes, bitrate=500e3) == pytest.approx(2 * bits * 1e-6)
    with pytest.raises(ValueError):
        cia402.frame_time(9)


def test_bus_load_follows_the_mapping():
    # Only TPDO1 and RPDO1 are mapped (velocity is derived from position).
    assert [(kind, n) for kind, n, _ in cia402.MAPPED_PDOS] == [("tpdo", 1), ("rpdo", 1)]
    assert cia402.mapped_pdo_sizes() == (8, 4)
    assert cia402.bus_load(1, 1e-3) == pytest.approx((55 + 135 + 95) / 1000)
    assert cia402.bus_load(3, 1e-3) == pytest.approx(0.745)
    assert cia402.bus_load(4, 1e-3) == pytest.approx(0.975)
    # Another mapping's sizes give another load (the old TPDO1 + TPDO2 + RPDO1).
    assert cia402.bus_load(2, 1e-3, pdo_sizes=(8, 4, 4)) == pytest.approx(0.705)
    assert cia402.mapped_pdo_sizes([("tpdo", 2, cia402.TPDO2)]) == (4,)


def test_bus_load_is_checked_per_bus():
    # Updated with the mapping: a drive now costs 135 + 95 µs (TPDO2 is gone).
    buses = parse_buses(["can0=1,2", "can1=3,4,5,6,7"])
    loads = check_bus_loads(buses, 1e-3, 1e6, limit=10.0)
    assert loads["can0"] == pytest.approx((55 + 2 * (135 + 95)) / 1000)
    assert loads["can1"] == pytest.approx((55 + 5 * (135 + 95)) / 1000)
    with pytest.raises(DriverInitializationError, match="can1"):
        check_bus_loads(buses, 1e-3, 1e6)
    assert max(check_bus_loads(buses, 2.5e-3, 1e6).values()) < 0.9


def test_default_layout_is_three_buses_within_90_percent_at_1_khz():
    from exo_drivers.joint_can_params import PARAMETERS

    default = PARAMETERS["buses"].default
    assert default == ["can0=1,2,3", "can1=4,5,6", "can2=7"]
    buses = parse_buses(default)
    assert sorted(n for b in buses for n in b.node_ids) == [1, 2, 3, 4, 5, 6, 7]
    loads = check_bus_loads(buses, 1e-3, 1e6)  # not refused
    assert loads == pytest.approx({"can0": 0.745, "can1": 0.745, "can2": 0.285})


def test_four_drives_on_one_bus_are_refused_at_1_khz():
    buses = parse_buses(["can0=1,2,3,4", "can1=5,6,7"])
    assert check_bus_loads(buses, 1e-3, 1e6, limit=np.inf)["can0"] == pytest.approx(0.975)
    with pytest.raises(DriverInitializationError, match=r"bus load above 90% \(can0 9\d%\)"):
        check_bus_loads(buses, 1e-3, 1e6)
    # At 500 Hz the same layout fits.
    assert max(check_bus_loads(buses, 2e-3, 1e6).values()) < 0.9


@pytest.mark.parametrize("specs, message", [
    (["can0"], "not 'channel=id"), (["can0=1,x"], "integers"), (["can0="], "no node ids"),
    (["can0=0"], "not in 1-127"), (["can0=1", "can1=1"], "two buses"),
])
def test_bad_bus_specs_are_refused(specs, message):
    with pytest.raises(DriverInitializationError, match=message):
        parse_buses(specs)


def test_a_url_channel_keeps_its_query():
    (bus,) = parse_buses(["ws://127.0.0.1:54701/?channel=can0=1,2"])
    assert bus.channel == "ws://127.0.0.1:54701/?channel=can0" and bus.node_ids == (1, 2)


def test_scaling_round_trips_and_signs():
    s = JointScaling(counts_per_rad=1000.0, rated_torque=0.5, gear_ratio=100.0, direction=-1,
                     offset=0.2)
    assert s.position(s.position_counts(0.7)) == pytest.approx(0.7, abs=1e-5)
    assert s.position(0) == 0.2
    assert s.velocity(s.velocity_counts(-1.3)) == pytest.approx(-1.3, abs=1e-5)
    # 1000 ‰ is the rated motor torque times the gear ratio, with the direction.
    assert s.torque(1000) == pytest.approx(-50.0)
    assert s.torque_permille(-25.0) == 500
    assert s.torque_permille(1e9) == -32768  # clipped to int16, sign from direction
    for bad in ({"counts_per_rad": 0.0}, {"rated_torque": float("nan")}, {"direction": 2}):
        with pytest.raises(DriverInitializationError):
            JointScaling(**{"counts_per_rad": 1.0, "rated_torque": 1.0, **bad})


def test_shipped_eds_is_up_to_date_and_loads():
    import canopen

    from exo_drivers.eds import default_eds_path, eds_text

    path = default_eds_path()
    assert path.read_text() == eds_text(), "regenerate with: python -m exo_drivers.eds"
    node = canopen.LocalNode(5, str(path))
    od = node.object_dictionary
    assert od[0x1800][1].default == 0x185 and od[0x1401][1].default == 0x305
    for index in (cia402.CONTROLWORD, cia402.STATUSWORD, cia402.POSITION_ACTUAL,
                  cia402.VELOCITY_ACTUAL, cia402.TARGET_TORQUE, cia402.TORQUE_ACTUAL):
        assert od[index].pdo_mappable


# --- FeedbackDecoder --------------------------------------------------------

scalings_st = st.builds(
    JointScaling,
    counts_per_rad=st.floats(1.0, 1e5), rated_torque=st.floats(1e-3, 100.0),
    gear_ratio=st.floats(0.5, 500.0), direction=st.sampled_from([1, -1]),
    offset=st.floats(-3.2, 3.2))


@st.composite
def feedback_runs(draw):
    """Scalings of n joints, a SYNC period, and a run of (counts, ‰, periods) samples."""
    n = draw(st.integers(1, 7))
    scalings = draw(st.lists(scalings_st, min_size=n, max_size=n))
    period = draw(st.sampled_from([1e-3, 2e-3, 2.5e-4, 0.01]))
    length = draw(st.integers(1, 25))
    counts = draw(st.lists(st.lists(st.integers(-2**31, 2**31 - 1), min_size=n, max_size=n),
                           min_size=length, max_size=length))
    permille = draw(st.lists(st.lists(st.integers(-32768, 32767), min_size=n, max_size=n),
                             min_size=length, max_size=length))
    periods = draw(st.lists(st.integers(1, 5), min_size=length, max_size=length))
    return scalings, period, np.array(counts), np.array(permille), np.array(periods)


def expected_feedback(scalings, period, counts, permille, periods):
    """The same conversion computed independently, from the JointScaling fields, and
    the size of the terms of each position (for the round-off bounds)."""
    direction = np.array([s.direction for s in scalings], dtype=float)
    cpr = np.array([s.counts_per_rad for s in scalings])
    gear = np.array([s.gear_ratio for s in scalings])
    offset = np.array([s.offset for s in scalings])
    rated = np.array([s.rated_torque for s in scalings])
    position = direction * counts / (cpr * gear) + offset
    velocity = np.zeros_like(position)
    velocity[1:] = np.diff(position, axis=0) / (periods[1:, None] * period)
    effort = direction * gear * (permille / 1000.0) * rated
    terms = abs(counts / (cpr * gear)) + abs(offset)
    return position, velocity, effort, terms


@given(feedback_runs())
def test_feedback_decoder_matches_an_independent_computation(run):
    scalings, period, counts, permille, periods = run
    decoder = FeedbackDecoder(scalings, period)
    position, velocity, effort, terms = expected_feedback(*run)
    eps = np.finfo(float).eps
    out = np.empty((3, len(scalings)))
    for k in range(len(counts)):
        p, v, e = out  # the decoder writes into these very arrays
        decoder.decode(counts[k], permille[k], p, v, e, periods=int(periods[k]))
        assert np.all(abs(p - position[k]) <= 4 * eps * terms[k])
        np.testing.assert_allclose(e, effort[k], rtol=1e-12, atol=0)
        if k:
            # np.diff of the positions loses a few ulps of the terms (the decoder
            # differences the counts, exactly).
            tol = 8 * eps * (terms[k] + terms[k - 1]) / (periods[k] * period)
            assert np.all(abs(v - velocity[k]) <= tol + 1e-12 * abs(velocity[k]))
        else:
            assert np.all(v == 0.0)  # no previous sample


@given(feedback_runs(), st.integers(0, 24))
def test_feedback_decoder_reset_forgets_the_previous_sample(run, at):
    scalings, period, counts, permille, periods = run
    at = min(at, len(counts) - 1)
    decoder = FeedbackDecoder(scalings, period)
    p, v, e = np.empty((3, len(scalings)))
    for k in range(len(counts)):
        if k == at:
            decoder.reset()
        decoder.decode(counts[k], permille[k], p, v, e, periods=int(periods[k]))
    # After the reset the run is that of a fresh decoder started at sample `at`.
    fresh = FeedbackDecoder(scalings, period)
    q, w, f = np.empty((3, len(scalings)))
    for k in range(at, len(counts)):
        fresh.decode(counts[k], permille[k], q, w, f, periods=int(periods[k]))
    assert np.array_equal(p, q) and np.array_equal(v, w) and np.array_equal(e, f)


def test_feedback_decoder_keeps_the_joint_scaling_conventions():
    s = [JointScaling(1000.0, 0.5, 100.0, direction=-1, offset=0.2),
         JointScaling(1000.0, 0.5, 100.0)]
    decoder = FeedbackDecoder(s, 1e-3)
    p, v, e = np.empty((3, 2))
    decoder.decode(np.array([0, 0]), np.array([0, 0]), p, v, e)
    decoder.decode(np.array([500, 500]), np.array([1000, -1000]), p, v, e)
    assert p.tolist() == pytest.approx([s[0].position(500), s[1].position(500)])
    assert p.tolist() == pytest.approx([0.2 - 0.005, 0.005])
    # +500 counts in 1 ms: -5 rad/s on the reversed joint, +5 rad/s on the other.
    assert v.tolist() == pytest.approx([-5.0, 5.0])
    assert e.tolist() == pytest.approx([s[0].torque(1000), s[1].torque(-1000)])
    decoder.decode(np.array([1500, 1500]), np.array([0, 0]), p, v, e, periods=4)
    assert v.tolist() == pytest.approx([-2.5, 2.5])  # 1000 counts over 4 periods
    # Plain lists and int32 counts (the wire's type) decode the same.
    decoder.reset()
    decoder.decode(np.array([1, 2], dtype=np.int32), [1, 2], p, v, e)
    decoder.decode(np.array([2, 4], dtype=np.int32), [1, 2], p, v, e)
    assert v.tolist() == pytest.approx([-0.01, 0.02])


def test_feedback_decoder_resolution_with_the_default_parameters():
    # joint_can_node defaults: 16384 counts per motor turn, gear 100, 1 ms SYNC.
    s = JointScaling(16384 / (2 * math.pi), 1.0, 100.0)
    decoder = FeedbackDecoder([s], 1e-3)
    p, v, e = np.empty((3, 1))
    decoder.decode(np.array([7]), np.array([0]), p, v, e)
    decoder.decode(np.array([8]), np.array([0]), p, v, e)
    assert v[0] == pytest.approx(2 * math.pi / (16384 * 100) / 1e-3)
    assert v[0] == pytest.approx(3.835e-3, rel=1e-3)


def test_feedback_decoder_allocates_no_arrays_per_call():
    n = 20_000  # a temporary array would be 160 kB: unmistakable
    s = JointScaling(1000.0, 1.0, 100.0, direction=-1, offset=0.1)
    decoder = FeedbackDecoder([s] * n, 1e-3)
    counts, permille = np.arange(n, dtype=float), np.ones(n)
    p, v, e = np.empty((3, n))
    decoder.decode(counts, permille, p, v, e)  # warm up
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        tracemalloc.reset_peak()
        for periods in (1, 1, 3):
            counts += 5
            decoder.decode(counts, permille, p, v, e, periods=periods)
        decoder.reset()
        decoder.decode(counts, permille, p, v, e)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak - before < 8 * n // 4


def test_feedback_decoder_refuses_bad_arguments():
    s = [JointScaling(1000.0, 1.0)]
    for bad in (0.0, -1e-3, math.nan, math.inf):
        with pytest.raises(DriverInitializationError, match="sync_period"):
            FeedbackDecoder(s, bad)
    decoder = FeedbackDecoder(s, 1e-3)
    p, v, e = np.empty((3, 1))
    with pytest.raises(ValueError, match="periods"):
        decoder.decode(np.zeros(1), np.zeros(1), p, v, e, periods=0)
    with pytest.raises(ValueError):
        decoder.decode(np.zeros(2), np.zeros(2), p, v, e)


# --- watchdog objects ---------------------------------------------------------

def test_consumer_heartbeat_entries_pack_node_id_and_time():
    assert cia402.consumer_heartbeat_entry(127, 150) == 0x007F0096
    assert cia402.parse_consumer_heartbeat_entry(0x007F0096) == (127, 150)
    # CiA 301: time 0, node id 0 or above 127: the entry is not used.
    for unused in (0x007F0000, 0x00000096, 0x00800096):
        assert cia402.parse_consumer_heartbeat_entry(unused) == (0, 0)
    for bad in ((0, 150), (128, 150), (1, 0), (1, 65536)):
        with pytest.raises(ValueError):
            cia402.consumer_heartbeat_entry(*bad)


@pytest.mark.parametrize("option, start, end", [
    (cia402.ABORT_QUICK_STOP, State.OPERATION_ENABLED, State.QUICK_STOP_ACTIVE),
    (cia402.ABORT_QUICK_STOP, State.SWITCHED_ON, State.SWITCH_ON_DISABLED),
    (cia402.ABORT_QUICK_STOP, State.QUICK_STOP_ACTIVE, State.QUICK_STOP_ACTIVE),
    (cia402.ABORT_DISABLE_VOLTAGE, State.OPERATION_ENABLED, State.SWITCH_ON_DISABLED),
    (cia402.ABORT_FAULT, State.OPERATION_ENABLED, State.FAULT),
    (cia402.ABORT_NO_ACTION, State.OPERATION_ENABLED, State.OPERATION_ENABLED),
    (cia402.ABORT_QUICK_STOP, State.FAULT, State.FAULT),
])
def test_abort_connection_reactions(option, start, end):
    assert cia402.abort_connection_state(start, option) == end


def test_the_eds_lists_the_watchdog_objects():
    import canopen

    from exo_drivers.eds import default_eds_path

    od = canopen.LocalNode(5, str(default_eds_path())).object_dictionary
    assert od[cia402.CONSUMER_HEARTBEAT_TIME][1].access_type == "rw"
    assert od[cia402.ABORT_CONNECTION_OPTION].default == cia402.ABORT_FAULT  # CiA 402 default
    assert od[cia402.RPDO1_COMMUNICATION][cia402.EVENT_TIMER_SUBINDEX].access_type == "rw"
