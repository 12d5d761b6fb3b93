"""CiA 402 codec: state machine, PDO layouts, bus load, unit conversion."""

from __future__ import annotations

import struct

import pytest
from hypothesis import given
from hypothesis import strategies as st

from exo_drivers import cia402
from exo_drivers.canopen_master import check_bus_loads, parse_buses
from exo_drivers.cia402 import JointScaling, PdoLayout, State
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
    # REFERENCE.md: an 8-byte PDO 111-135 µs, a SYNC about 50 µs at 1 Mbit/s.
    assert cia402.frame_time(8, worst_case=False) == pytest.approx(111e-6)
    assert cia402.frame_time(8) == pytest.approx(135e-6)
    assert 47e-6 <= cia402.frame_time(0) <= 55e-6


def test_bus_load_is_checked_per_bus():
    buses = parse_buses(["can0=1,2", "can1=3,4,5,6,7"])
    loads = check_bus_loads(buses, 1e-3, 1e6, limit=10.0)
    assert loads["can0"] == pytest.approx((55 + 2 * (135 + 95 + 95)) / 1000)
    with pytest.raises(DriverInitializationError, match="can1"):
        check_bus_loads(buses, 1e-3, 1e6)
    assert max(check_bus_loads(buses, 2.5e-3, 1e6).values()) < 0.9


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
