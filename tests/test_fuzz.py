"""Property-based tests of what reaches the stack from outside (issue 7): RDT
datagrams, CAN frames and parameter values. Any input gives a clear refusal
(DecodeError, a counter, ParameterError / FusionError, a reason string) or
is handled; never an exception that kills a node, and never a changed state.

Real parts throughout: UDP sockets on 127.0.0.1, python-can ``virtual``
buses with a running CiA 402 master and emulated drives, real rclpy nodes.
The rigs and oracles are those of ``tools/fuzz.py`` (the longer fuzz run).
"""

from __future__ import annotations

import array
import math
import socket
import struct
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from conftest import REPO
from exo_admittance.nodes import _vector_check
from exo_drivers import cia402
from exo_drivers.cia402 import PdoLayout, State
from exo_drivers.errors import DecodeError
from exo_drivers.netft import NetFTClient
from exo_drivers.netft_emulator import NetFTEmulator
from exo_drivers.rdt import (
    MAX_RECORDS_PER_DATAGRAM,
    RECORD_SIZE,
    REQUEST_HEADER,
    decode_request,
    encode_record,
)
from exo_fusion.fusion_node import check_update
from exo_fusion.params import PARAMETERS, SPECS, ParameterError, check_value, defaults

sys.path.insert(0, str(REPO / "tools"))
import fuzz  # noqa: E402  (tools/fuzz.py: the rigs and oracles)

U32 = st.integers(0, 2**32 - 1)
I32 = st.integers(-(2**31), 2**31 - 1)
FAST = settings(max_examples=60, suppress_health_check=[HealthCheck.too_slow])


# =========================================================================== RDT

@st.composite
def records(draw: st.DrawFn, max_records: int = MAX_RECORDS_PER_DATAGRAM) -> bytes:
    """1-``max_records`` well-formed records with any fields (status bits, i32 extremes)."""
    n = draw(st.integers(1, max_records))
    first = draw(U32)
    step = draw(st.sampled_from([0, 1]))  # the box numbers packets or records
    return b"".join(encode_record((first + step * k) % 2**32, draw(U32), draw(U32),
                                  draw(st.tuples(*[I32] * 6))) for k in range(n))


@st.composite
def mutated(draw: st.DrawFn) -> bytes:
    """A valid datagram with bytes flipped, cut, added, doubled or spliced."""
    data = bytearray(draw(records()))
    how = draw(st.integers(0, 4))
    if how == 0:
        for at in draw(st.lists(st.integers(0, len(data) - 1), min_size=1, max_size=4)):
            data[at] ^= 1 << draw(st.integers(0, 7))
    elif how == 1:
        del data[draw(st.integers(0, len(data) - 1)):]
    elif how == 2:
        data.extend(draw(st.binary(min_size=1, max_size=40)))
    elif how == 3:
        data.extend(bytes(data))
    else:
        at = draw(st.integers(0, len(data)))
        data[at:at] = draw(records(2))
    return bytes(data)


sized = st.builds(lambda k, d, fill: fill * max(0, RECORD_SIZE * k + d),
                  st.integers(0, 42), st.integers(-1, 1), st.sampled_from([b"\x00", b"\xff", b"\x5a"]))
datagrams = st.one_of(st.binary(max_size=3000), sized, mutated(), records())


@given(datagrams)
def test_decode_datagram_takes_the_layout_or_raises_decode_error(payload: bytes) -> None:
    fuzz.check_decode_datagram(payload)


@given(st.one_of(st.binary(max_size=16),
                 st.builds(lambda c, n: struct.pack("!HHI", REQUEST_HEADER, c, n),
                           st.integers(0, 0xFFFF), U32)))
def test_decode_request_of_a_valid_header_with_any_command_and_count(payload: bytes) -> None:
    fuzz.check_decode_request(payload)


@FAST
@given(st.lists(st.tuples(st.sampled_from([True, True, True, False]), datagrams), max_size=25),
       st.randoms(use_true_random=False))
def test_client_receive_path_counts_garbage_and_keeps_its_state(
        batch: list[tuple[bool, bytes]], random: Any) -> None:
    """Datagrams from the box and from a stranger into a real client: malformed
    and foreign ones are counted, and a twin client that only got the
    well-formed ones reports the same samples and statistics; a good record
    numbered after the newest one still comes out."""
    with fuzz.RdtRig() as rig:
        for from_box, payload in batch:
            rig.feed(from_box, payload)
        rig.check_good(np.random.default_rng(random.getrandbits(32)))


def test_client_refuses_oversized_datagrams_whatever_their_content() -> None:
    with fuzz.RdtRig() as rig:
        for size in (MAX_RECORDS_PER_DATAGRAM * RECORD_SIZE + 1, 41 * RECORD_SIZE, 4000):
            payload = (encode_record(1, 1, 0, (1,) * 6) * (size // RECORD_SIZE + 1))[:size]
            assert rig.feed(True, payload) is None
        assert rig.client.statistics.malformed == 3
        assert "longer than 1440 bytes" in rig.client.last_decode_error
        rig.check_good()


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.one_of(
    st.binary(max_size=100),
    st.builds(lambda c, n: struct.pack("!HHI", REQUEST_HEADER, c, n),
              st.integers(0, 0x50), st.sampled_from([0, 1, 5, 2**32 - 1])),
    st.builds(lambda h: struct.pack("!HHI", h, 2, 0), st.integers(0, 0xFFFF))), max_size=20))
def test_emulator_counts_bad_requests_and_keeps_serving(requests: list[bytes]) -> None:
    """The box side, over real sockets: garbage requests (a valid header with
    any command and count among them) are counted, and a client still gets a
    stream."""
    refused = 0
    for request in requests:
        try:
            decode_request(request)
        except DecodeError:
            refused += 1
    with NetFTEmulator(wrench=(1.0, 2.0, 3.0, 0.1, 0.2, 0.3)) as box, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as stranger:
        stranger.bind(("127.0.0.1", 0))
        for request in requests:
            stranger.sendto(request, box.address)
        fuzz.wait_until(lambda: box.bad_requests >= refused, "the box to read the requests")
        with NetFTClient(*box.address) as client:
            client.start_streaming()
            sample = fuzz.wait_until(client.poll, "a sample after the garbage")
            client.stop_streaming()
        assert box.bad_requests == refused and box.alive and sample.valid


# =========================================================================== CAN codecs

def test_every_statusword_decodes_to_its_state_or_raises_decode_error() -> None:
    for word in range(0x10000):
        fuzz.check_statusword(word)


@given(st.integers())
def test_any_integer_statusword_decodes_or_raises_decode_error(word: int) -> None:
    fuzz.check_statusword(word)


@given(st.sampled_from([cia402.TPDO1, cia402.TPDO2, cia402.RPDO1]), st.binary(max_size=16))
def test_pdo_decode_of_any_payload(entries: tuple[Any, ...], payload: bytes) -> None:
    fuzz.check_pdo_decode(PdoLayout(entries), payload)


@given(st.sampled_from(list(State)), st.integers(0, 0xFFFF), st.integers(0, 0xFFFF),
       st.booleans())
def test_state_machine_of_any_controlword(state: State, word: int, previous: int,
                                          enable: bool) -> None:
    fuzz.check_state_machine(state, word, previous, enable)


def test_enable_operation_from_ready_to_switch_on_reaches_operation_enabled() -> None:
    """Found by the fuzz run: a drive that got Enable Operation in Ready to
    Switch On stopped in Switched On for good (the emulator acts on a
    controlword when it changes, and the master kept sending the same one)."""
    assert cia402.drive_transition(State.READY_TO_SWITCH_ON, cia402.CW_ENABLE_OPERATION) \
        is State.OPERATION_ENABLED


# =========================================================================== CAN master

@pytest.fixture(scope="module")
def can_rig() -> Iterator[fuzz.CanRig]:
    with fuzz.CanRig() as rig:
        yield rig


@st.composite
def frames(draw: st.DrawFn) -> tuple[int, can.Message]:
    """(bus index, frame): the drives' TPDO / EMCY / heartbeat COB-IDs (on
    either bus), any 11- or 29-bit id, remote and error frames, 0-8 bytes.
    Ids the emulated drives consume (NMT, RPDO1, SDO requests) are left out:
    they would reconfigure the drives, not test the master."""
    cob = draw(st.one_of(st.sampled_from(fuzz.MASTER_COBS), st.integers(0, 0x7FF),
                         st.integers(0, 2**29 - 1)).filter(lambda c: c not in fuzz.DRIVE_SIDE))
    extended = cob > 0x7FF or draw(st.integers(0, 9)) == 0
    size = draw(st.integers(0, 8))
    kind = draw(st.sampled_from(["data"] * 8 + ["remote", "error"]))
    bus = draw(st.integers(0, len(fuzz.SPLIT) - 1))
    if kind == "remote":
        return bus, can.Message(arbitration_id=cob, is_extended_id=extended,
                                is_remote_frame=True, dlc=size)
    data = bytearray(draw(st.binary(min_size=size, max_size=size)))
    if size == 8 and draw(st.booleans()):  # a real state's statusword
        data[:2] = cia402.statusword_of(draw(st.sampled_from(list(State))),
                                        draw(st.integers(0, 0xFFFF)) & 0xFF90).to_bytes(2, "little")
    return bus, can.Message(arbitration_id=cob, is_extended_id=extended,
                            is_error_frame=kind == "error", data=bytes(data))


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(frames(), min_size=1, max_size=30))
def test_master_survives_any_frames_and_cycles_again(can_rig: fuzz.CanRig,
                                                     batch: list[tuple[int, can.Message]]) -> None:
    """Frames into the running master: it counts exactly the malformed, error
    and 29-bit ones, its receive threads live, no callback raised; after a
    reset every drive is enabled and takes a command."""
    can_rig.inject(batch)
    can_rig.recover()


def _frame(cob: int, data: bytes, extended: bool = False) -> tuple[int, can.Message]:
    return 0, can.Message(arbitration_id=cob, is_extended_id=extended, data=data)


def test_a_short_emcy_takes_the_torque_off(can_rig: fuzz.CanRig) -> None:
    """Found by fuzzing: canopen's own EMCY consumer raised on an EMCY under
    8 bytes before the master's handler ran, so the torque stayed on."""
    can_rig.inject([_frame(cia402.emcy_cob(2), bytes.fromhex("102301"))])
    assert can_rig.master.fault is not None and "EMCY 0x2310" in can_rig.master.fault
    assert "drive 2" in can_rig.master.fault
    can_rig.recover()
    before = can_rig.master.rejected_frames
    can_rig.inject([_frame(cia402.emcy_cob(2), b"\x10\x23"),
                    _frame(cia402.heartbeat_cob(3), b"")])  # too short: counted
    assert can_rig.master.rejected_frames == before + 2 and can_rig.master.fault is None


def test_a_29_bit_frame_is_not_taken_for_a_drives(can_rig: fuzz.CanRig) -> None:
    """canopen dispatches on the bare id: a 29-bit 0x81 was drive 1's EMCY."""
    before = can_rig.master.foreign_frames
    can_rig.inject([_frame(cia402.emcy_cob(1), bytes.fromhex("1023010000000000"), True),
                    _frame(cia402.tpdo_cob(1, 1), bytes(8), True)])
    assert can_rig.master.fault is None and can_rig.master.foreign_frames == before + 2


def test_a_reset_right_after_a_torque_off_brings_the_arm_back(can_rig: fuzz.CanRig) -> None:
    """Found by fuzzing: a reset while the drives still reported Operation
    Enabled from before the torque-off counted the arm as up, and their
    drop to Switched On a moment later latched a bogus fault (14 of 100
    resets issued from on_fault did)."""
    master = can_rig.master
    relatched: list[str] = []
    previous = master.on_fault

    def reset_at_once(reason: str) -> None:
        can_rig.faults.append(reason)
        if reason.startswith("EMCY"):
            master.reset()  # e.g. a supervisor that resets at once

    master.on_fault = reset_at_once
    try:
        for k in range(25):
            time.sleep(0.0004 * (k % 5))
            bus = k % 2
            can_rig.injectors[bus].send(can.Message(
                arbitration_id=cia402.emcy_cob(fuzz.SPLIT[bus][0]), is_extended_id=False,
                data=bytes.fromhex("1023010000000000")))
            time.sleep(0.04)
            if master.fault is not None:
                relatched.append(master.fault)
            can_rig.recover()
    finally:
        master.on_fault = previous
    assert relatched == []


# =========================================================================== parameters

HUGE_INTS = st.builds(lambda sign, digits: sign * 10**digits, st.sampled_from([1, -1]),
                      st.sampled_from([19, 20, 400, 5000]))  # 5000 digits have no decimal repr
scalars = st.one_of(st.none(), st.booleans(), st.integers(), HUGE_INTS,
                    st.floats(allow_nan=True, allow_infinity=True),
                    st.sampled_from([5e-324, 1e-300, 1e300, -0.0, math.nan, math.inf]),
                    st.text(max_size=20), st.sampled_from(["upper", "wrist", "lower", "distal",
                                                           "time_varying", ""]),
                    st.binary(max_size=8))
anything = st.recursive(
    st.one_of(scalars,
              st.builds(np.array, st.lists(st.floats(), max_size=8)),
              st.builds(lambda v: array.array("d", v), st.lists(st.floats(), max_size=8))),
    lambda inner: st.one_of(st.lists(inner, max_size=8), st.tuples(inner, inner),
                            st.dictionaries(st.text(max_size=5), inner, max_size=3)),
    max_leaves=12)


@st.composite
def near_valid(draw: st.DrawFn, spec: Any) -> Any:
    """A value of about the right shape for ``spec`` (see fuzz.near_valid)."""
    seed = draw(st.integers(0, 2**32 - 1))
    return fuzz.near_valid(np.random.default_rng(seed), spec)


specs = st.sampled_from(PARAMETERS)


@given(specs, anything)
def test_check_value_of_anything_refuses_clearly_or_fits_the_spec(spec: Any, value: Any) -> None:
    fuzz.check_value_outcome(spec, value)


@given(st.data())
def test_check_value_of_near_valid_values(data: st.DataObject) -> None:
    spec = data.draw(specs)
    fuzz.check_value_outcome(spec, data.draw(near_valid(spec)))


@st.composite
def changes(draw: st.DrawFn) -> dict[str, Any]:
    """A parameter change: near-valid or arbitrary values, at times the same
    magnitude for every variance (where the filters' numerical limits are)."""
    names = draw(st.lists(st.sampled_from(list(SPECS)), min_size=1, max_size=4, unique=True))
    out = {n: draw(st.one_of(near_valid(SPECS[n]), anything) if draw(st.integers(0, 4)) == 0
                   else near_valid(SPECS[n])) for n in names}
    if draw(st.booleans()):
        scale = 10.0 ** draw(st.floats(-30, 6))
        out.update({f"noise.{s}": [scale] * n for s, n in (("upper", 3), ("lower", 5),
                                                           ("wrist", 7))})
        out["process_noise"] = [10.0 ** draw(st.floats(-16, 9))] * 7
        out["sample_period"] = draw(st.sampled_from([1e-5, 1e-3, 0.1]))
    return out


@settings(max_examples=80, deadline=None)
@given(changes())
def test_check_update_refuses_with_a_reason_or_the_filter_runs(change: dict[str, Any]) -> None:
    """An accepted change must also start the fusion node's filter and run its
    recursion (a refused one is refused before it is taken in, not mid-cycle)."""
    fuzz.check_update_outcome(change)


@given(st.dictionaries(st.sampled_from(list(SPECS) + ["other", "noise"]), anything, max_size=5))
def test_validate_of_any_mapping(values: dict[str, Any]) -> None:
    fuzz.check_validate_outcome(values)


@pytest.mark.parametrize("change, words", [
    # Accepted before, then the time-varying recursion failed at the first cycle.
    ({"process_noise": [1e6] * 7, "noise.upper": [1e-12] * 3, "noise.lower": [1e-12] * 5,
      "noise.wrist": [1e-12] * 7, "sample_period": 0.1}, ["noise", "process_noise"]),
    ({"process_noise": [1e-12] * 7, "noise.upper": [1e-30] * 3, "noise.lower": [1e-30] * 5,
      "noise.wrist": [1e-30] * 7, "sample_period": 0.1, "sensors": ["lower", "wrist"],
      "compensate": False}, ["noise", "process_noise"]),
    # Accepted before; the node then found no steady state for the set mid-cycle.
    ({"process_noise": [1e-16] * 7, "noise.upper": [1e-30] * 3, "noise.lower": [1e-30] * 5,
      "noise.wrist": [1e-30] * 7, "sample_period": 1e-5, "sensors": ["lower", "wrist"],
      "compensate": False}, ["steady-state", "lower"]),
])
def test_check_update_refuses_what_the_filter_cannot_run(change: dict[str, Any],
                                                         words: list[str]) -> None:
    config, reason = check_update(defaults(), change)
    assert config is None and all(w in reason for w in words), reason


def test_check_value_refuses_a_5000_digit_integer_without_crashing() -> None:
    """Found by fuzzing: quoting the value raised ValueError (no decimal repr)."""
    for spec in PARAMETERS:
        with pytest.raises(ParameterError, match=spec.name.replace(".", r"\.")):
            check_value(spec, 10**5000)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_read_parameter_file_of_any_text(tmp_path_factory: Any, seed: int) -> None:
    fuzz.check_parameter_file(fuzz.random_parameter_file(np.random.default_rng(seed)),
                              tmp_path_factory.mktemp("yaml"))


@pytest.mark.parametrize("text, message", [
    ("/**:\n  ros__parameters: &a\n    x: *a\n", "contains itself"),
    ("/**:\n  ros__parameters:\n    noise: &n\n      upper: [1.0, 1.0, 1.0]\n      again: *n\n",
     "noise.again contains itself"),
    ("/**:\n  ros__parameters:\n    sample_period: " + "1" * 5000 + "\n", "not valid YAML"),
])
def test_read_parameter_file_refuses_recursive_aliases_and_huge_numbers(
        tmp_path: Path, text: str, message: str) -> None:
    """Found by fuzzing: RecursionError / ValueError (a traceback from ``exo tune``)."""
    from exo_fusion.params import read_parameter_file

    path = tmp_path / "p.yaml"
    path.write_text(text)
    with pytest.raises(ParameterError, match=message) as info:
        read_parameter_file(path)
    assert str(path) in str(info.value)


@st.composite
def joint_can_values(draw: st.DrawFn) -> dict[str, Any]:
    seed = draw(st.integers(0, 2**32 - 1))
    return fuzz.joint_can_values(np.random.default_rng(seed))


@given(joint_can_values())
def test_joint_can_validate_parameters_of_declared_types(values: dict[str, Any]) -> None:
    """Values of each parameter's declared type (rclpy refuses other types
    from the descriptors before the callback): None or a reason."""
    fuzz.check_joint_can_values(values)


ros_scalars = st.one_of(st.booleans(), st.integers(-(2**63), 2**63 - 1), st.floats(),
                        st.text(max_size=20))
ros_values = st.one_of(ros_scalars, st.just([]),
                       *[st.lists(s, min_size=1, max_size=9) for s in
                         (st.booleans(), st.integers(-(2**63), 2**63 - 1), st.floats(),
                          st.text(max_size=8))])


@given(st.sampled_from(fuzz.FT_NAMES), ros_values)
def test_ft_sensor_validate_parameters_of_any_ros_value(name: str, value: Any) -> None:
    fuzz.check_ft_parameter(name, value)


# =========================================================================== admittance

@given(st.sampled_from(fuzz.VECTOR_PARAMETERS), st.one_of(
    st.lists(st.floats(), max_size=10),
    st.lists(st.sampled_from([0.0, -0.0, 5e-324, 1e308, math.inf, -1.0, math.nan, 1.0]),
             max_size=9),
    st.builds(lambda v: array.array("d", v), st.lists(st.floats(), max_size=9))))
def test_vector_check_of_any_double_array(name: str, value: Any) -> None:
    """What a double-array parameter can hold (any length, NaN, inf, huge)."""
    fuzz.check_vector_check(name, value, positive=name not in ("stiffness", "damping"))


def test_vector_check_refuses_a_scalar_and_huge_integers() -> None:
    assert "list of 7" in _vector_check("stiffness", 5.0)
    assert "list of 7" in _vector_check("stiffness", None)
    assert "finite doubles" in _vector_check("stiffness", [10**5000] + [1.0] * 6)


@pytest.fixture(scope="module")
def admittance_rig() -> Iterator[fuzz.AdmittanceRig]:
    with fuzz.AdmittanceRig() as rig:
        yield rig


@settings(max_examples=120, deadline=None)
@given(st.data())
def test_admittance_nodes_refuse_clearly_and_keep_their_values(
        admittance_rig: fuzz.AdmittanceRig, data: st.DataObject) -> None:
    """Any ROS value for any declared parameter of the real nodes, through
    ``set_parameters`` (descriptors, then the nodes' callbacks): accepted, or
    refused with a reason and the old value kept."""
    node = data.draw(st.sampled_from(admittance_rig.nodes))
    name = data.draw(st.sampled_from(admittance_rig.names(node)))
    admittance_rig.set(node, name, data.draw(ros_values))

