"""Hypothesis strategies for what reaches the stack from outside.

Imported by the ``tests/test_fuzz_*.py`` property tests as a plain module
(``tests/`` is on ``sys.path``, as for ``can_helpers``). Each strategy mixes
uniform draws with the values where bugs were found or are likely: record
numbers around the client's last one, statuswords of real states, i32 and
u32 extremes, NaN / inf / subnormal / 5000-digit numbers, off-by-one
lengths, recursive YAML aliases.

How many examples a test runs comes from the loaded hypothesis profile
(``tests/conftest.py``: ``ci`` by default, ``HYPOTHESIS_PROFILE=long`` for a
long fuzz run); tests whose examples cost a socket round trip, a CAN
reset or a filter recursion take a share of it with :func:`examples`.
"""

from __future__ import annotations

import array
import math
import struct
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest
from hypothesis import settings
from hypothesis import strategies as st
from hypothesis.strategies import SearchStrategy

from exo_drivers import cia402
from exo_drivers.cia402 import State
from exo_drivers.ft_sensor_params import parameter_table
from exo_drivers.rdt import MAX_RECORDS_PER_DATAGRAM, RECORD_SIZE, REQUEST_HEADER, encode_record

REPO = Path(__file__).resolve().parents[1]


#: The ``ci`` profile's max_examples, what pytest.ini's 300 s per test is for.
CI_EXAMPLES = 200


def examples(share: float) -> int:
    """``share`` of the loaded profile's ``max_examples`` (at least 1).

    Read when a test module is imported, after conftest loaded the profile,
    so ``HYPOTHESIS_PROFILE=long`` scales the expensive tests too.
    """
    return max(1, round(settings().max_examples * share))


def timeout() -> pytest.MarkDecorator:
    """pytest.ini's 300 s per test, scaled like the examples: a long run's
    tests take minutes each (a ``pytestmark`` of the fuzz test modules)."""
    return pytest.mark.timeout(300 * max(1.0, settings().max_examples / CI_EXAMPLES))


# =========================================================================== numbers

U32 = st.integers(0, 2**32 - 1)
I32 = st.integers(-(2**31), 2**31 - 1)
I64 = st.integers(-(2**63), 2**63 - 1)


def log_uniform(low: float, high: float) -> SearchStrategy[float]:
    """10**u for u uniform in [low, high]: every magnitude, not only the large ones."""
    return st.floats(low, high).map(lambda e: float(10.0**e))


#: Doubles at the edges: zeros, subnormal, the smallest normal, huge, NaN, inf.
FLOATS = (0.0, -0.0, 1.0, -1.0, 5e-324, 2.2250738585072014e-308, 1e-300, 1e-12, 1e-3, 0.5,
          40.0, 1e6, 1e9, 1e300, 1.7976931348623157e308, math.nan, math.inf, -math.inf)
#: Strings near the valid ones (sensor names, filter forms, bus specs) and odd ones.
STRINGS = ("", "upper", "lower", "wrist", "time_varying", "steady_state", "proximal",
           "distal", "UPPER", " wrist", "nan", "1.0", "ß", "\x00", "can0=1,2", "=", "x" * 300)
#: Integers at the edges of i32 / i64 and beyond.
INTS = (0, 1, -1, 7, 40, 2**31 - 1, 2**63 - 1, -(2**63), 2**64)
#: Integers of 20 to 5001 digits, built (not listed: hypothesis would repr
#: the list, and 10**5000 has no decimal repr).
huge_ints = st.builds(lambda sign, digits: sign * 10**digits, st.sampled_from([1, -1]),
                      st.sampled_from([19, 20, 400, 5000]))

edge_floats = st.sampled_from(FLOATS)
any_floats = st.one_of(edge_floats, st.floats(), log_uniform(-320, 308),
                       log_uniform(-320, 308).map(lambda v: -v))


# =========================================================================== RDT

#: Status words of the box: healthy, the error bit, the threshold bits, anything.
STATUS = st.one_of(st.sampled_from([0, 1 << 31, 1 << 17, 1 << 16, 1 << 20]), U32)
COUNTS = st.one_of(st.sampled_from([0, 1, -1, 2**31 - 1, -(2**31)]), I32)
#: Where the next datagram's first record is numbered against the client's last
#: one: next, skipped, stale, at and around the half-range, anywhere.
OFFSETS = st.one_of(st.sampled_from([1, 2, 40, -1, -5, -64, -65, 2**31 - 1, 2**31,
                                     2**31 + 1]), U32)
RECORD_COUNTS = st.one_of(st.sampled_from([1, 2, 10, MAX_RECORDS_PER_DATAGRAM]),
                          st.integers(1, MAX_RECORDS_PER_DATAGRAM))


@st.composite
def records(draw: st.DrawFn, first: int | None = None,
            count: SearchStrategy[int] = RECORD_COUNTS) -> bytes:
    """A well-formed datagram: ``count`` records numbered from ``first`` (any
    when None), with any ft_sequence, status and counts."""
    n = draw(count)
    start = draw(U32) if first is None else first
    step = draw(st.sampled_from([1, 0]))  # the box numbers records, or packets (buffered)
    return b"".join(encode_record((start + step * k) % 2**32, draw(U32), draw(STATUS),
                                  draw(st.tuples(*[COUNTS] * 6))) for k in range(n))


@st.composite
def mutation_of(draw: st.DrawFn, data: bytes) -> bytes:
    """``data`` with bits flipped, cut, bytes added, doubled, or a record spliced in."""
    out = bytearray(data)
    how = draw(st.sampled_from(["flip", "cut", "append", "double", "splice"]))
    if how == "flip":
        for at in draw(st.lists(st.integers(0, len(out) - 1), min_size=1, max_size=4)):
            out[at] ^= 1 << draw(st.integers(0, 7))
    elif how == "cut":
        del out[draw(st.integers(0, len(out) - 1)):]
    elif how == "append":
        out.extend(draw(st.binary(min_size=1, max_size=40)))
    elif how == "double":
        out.extend(bytes(out))
    else:
        at = draw(st.integers(0, len(out)))
        out[at:at] = draw(records(count=st.just(1)))
    return bytes(out)


@st.composite
def mutated(draw: st.DrawFn, first: int | None = None) -> bytes:
    """A well-formed datagram, then mutated."""
    return draw(mutation_of(draw(records(first))))


@st.composite
def sized(draw: st.DrawFn) -> bytes:
    """Random bytes of a whole number of records, one byte off either way (0-42 records)."""
    size = max(0, RECORD_SIZE * draw(st.integers(0, MAX_RECORDS_PER_DATAGRAM + 2))
               + draw(st.integers(-1, 1)))
    fill = draw(st.sampled_from([None, b"\x00", b"\xff"]))
    return fill * size if fill else draw(st.binary(min_size=size, max_size=size))


#: Datagrams that are no RDT: any bytes, near the 1440-byte limit, past the MTU.
garbage = st.one_of(st.binary(max_size=40), st.binary(max_size=1500),
                    st.binary(min_size=1400, max_size=1500), st.binary(max_size=4000), sized())
#: Any datagram: garbage, mutated and well-formed ones.
datagrams = st.one_of(garbage, mutated(), records())


@st.composite
def requests(draw: st.DrawFn) -> bytes:
    """RDT requests: any bytes, the header with any command and count, the
    header with 5-7 more bytes, prefixes of datagrams."""
    kind = draw(st.sampled_from(["bytes", "header", "near", "prefix"]))
    if kind == "bytes":
        return draw(st.binary(max_size=16))
    if kind == "header":
        return struct.pack("!HHI", REQUEST_HEADER, draw(st.integers(0, 0xFFFF)), draw(U32))
    if kind == "near":
        return struct.pack("!H", REQUEST_HEADER) + draw(st.binary(min_size=5, max_size=7))
    return draw(datagrams)[:draw(st.integers(0, 16))]


#: What a stranger sends the box: any bytes, the header with any command (and
#: a few counts), another header word.
box_requests = st.one_of(
    st.binary(max_size=100),
    st.builds(lambda c, n: struct.pack("!HHI", REQUEST_HEADER, c, n),
              st.integers(0, 0x50), st.sampled_from([0, 1, 5, 2**32 - 1])),
    st.builds(lambda h: struct.pack("!HHI", h, 2, 0), st.integers(0, 0xFFFF)))


# =========================================================================== CAN

NODE_IDS = (1, 2, 3, 4, 5, 6, 7)
#: The two buses of the CAN rig and their drives.
SPLIT = ((1, 2, 3), (4, 5, 6, 7))
#: What the emulated drives consume (NMT, their RPDO1, their SDO server): a
#: frame there would reconfigure or stop the drives, not test the master.
DRIVE_SIDE = frozenset({cia402.NMT_COB} | {cia402.rpdo_cob(1, n) for n in NODE_IDS}
                       | {0x600 + n for n in NODE_IDS})
#: Every COB-ID the master consumes, and canopen's own (SDO responses, LSS),
#: plus a drive that is not there and an EMCY id past the node range.
MASTER_COBS = tuple(c for n in NODE_IDS for c in (
    cia402.tpdo_cob(1, n), cia402.tpdo_cob(2, n), cia402.emcy_cob(n), cia402.heartbeat_cob(n),
    0x580 + n)) + (0x7E4, cia402.SYNC_COB, cia402.tpdo_cob(1, 9), cia402.emcy_cob(100))

statuswords = st.one_of(st.integers(0, 0xFFFF), st.integers(),
                        st.sampled_from([-1, -0x10000, 0x10000, 2**64, -(2**70)]))
#: A real state's statusword with random manufacturer / unused bits.
real_statuswords = st.builds(lambda s, extra: cia402.statusword_of(s, extra & 0xFF90),
                             st.sampled_from(list(State)), st.integers(0, 0xFFFF))
pdo_layouts = st.sampled_from([cia402.TPDO1, cia402.TPDO2, cia402.RPDO1])


@st.composite
def frames(draw: st.DrawFn) -> tuple[int, can.Message]:
    """(bus index, frame): the master's COB-IDs (often on the other bus), any
    11- or 29-bit id, remote and error frames, 0-8 bytes; data frames of 8
    bytes at times carry a real state's statusword, of 3 or 8 an EMCY "no
    error" code. Ids the emulated drives consume are left out."""
    cob = draw(st.one_of(st.sampled_from(MASTER_COBS), st.integers(0, 0x7FF),
                         st.integers(0, 2**29 - 1)).filter(lambda c: c not in DRIVE_SIDE))
    extended = cob > 0x7FF or draw(st.integers(0, 11)) == 0
    size = draw(st.one_of(st.sampled_from([0, 1, 2, 3, 4, 7, 8]), st.integers(0, 8)))
    kind = draw(st.sampled_from(["data"] * 8 + ["remote", "error"]))
    bus = draw(st.integers(0, len(SPLIT) - 1))
    if kind == "remote":
        return bus, can.Message(arbitration_id=cob, is_extended_id=extended,
                                is_remote_frame=True, dlc=size)
    data = bytearray(draw(st.binary(min_size=size, max_size=size)))
    if kind == "data" and size == 8 and draw(st.booleans()):
        data[:2] = draw(real_statuswords).to_bytes(2, "little")
    elif kind == "data" and size in (3, 8) and draw(st.integers(0, 3)) == 0:
        data[:2] = b"\x00\x00"
    return bus, can.Message(arbitration_id=cob, is_extended_id=extended,
                            is_error_frame=kind == "error", data=bytes(data))


# =========================================================================== parameters

scalars = st.one_of(
    st.none(), st.booleans(), st.integers(-1000, 1000), st.sampled_from(INTS), huge_ints,
    st.integers(),
    any_floats, st.sampled_from(STRINGS), st.text(max_size=20), st.binary(max_size=8),
    st.floats(allow_nan=False, width=64).map(np.float64))
#: Homogeneous lists, as a ROS array would be.
_uniform_lists = st.one_of(*[st.lists(s, max_size=12) for s in (
    any_floats, st.integers(-(2**70), 2**70), st.booleans(), st.sampled_from(STRINGS))])
#: Any Python value a caller could pass: every kind of scalar, strings, bytes,
#: nested lists / tuples / dicts, numpy and ``array`` arrays, empty containers.
anything = st.recursive(
    st.one_of(scalars, _uniform_lists,
              st.builds(np.array, st.lists(any_floats, max_size=8)),
              st.builds(lambda v: array.array("d", v), st.lists(any_floats, max_size=8))),
    lambda inner: st.one_of(st.lists(inner, max_size=8), st.tuples(inner, inner),
                            st.dictionaries(st.text(max_size=5), inner, max_size=3)),
    max_leaves=12)

#: A value a ROS 2 parameter can hold: bool, int64, double, string, and arrays
#: of each (an empty list is a byte array).
ros_scalars = st.one_of(st.booleans(), I64,
                        st.sampled_from([0, 1, -1, 5, 1000, 2**31, 2**63 - 1, -(2**63)]),
                        edge_floats, st.floats(), log_uniform(-12, 3), st.sampled_from(STRINGS),
                        st.text(max_size=20))
ros_values = st.one_of(
    ros_scalars, st.just([]),
    st.lists(st.booleans(), min_size=1, max_size=12),
    st.lists(st.one_of(st.sampled_from([0, 1, -1, 3, 127, 128, 2**40]), I64), min_size=1,
             max_size=12),
    st.lists(st.one_of(st.sampled_from(STRINGS), st.text(max_size=8)), min_size=1, max_size=12),
    st.lists(st.one_of(edge_floats, log_uniform(-12, 3), st.floats()), min_size=1, max_size=12),
    # seven doubles, mostly finite and positive: what a 7-vector parameter takes
    st.lists(st.one_of(log_uniform(-3, 3), log_uniform(-320, 308), edge_floats), min_size=7,
             max_size=7))


def near_valid(spec: Any) -> SearchStrategy[Any]:
    """A value of about the right shape for a contract parameter (an
    :class:`exo_core.params.Param`): the right length with values about the
    default, log-uniform or at the edges, off-by-one lengths, ints and strings
    for doubles, sensor sets with unknown or repeated names."""
    from exo_core.names import SENSORS

    if spec.kind == "double":
        return st.one_of(log_uniform(-5.5, -0.5), edge_floats)
    if spec.kind == "double_array":
        lengths = st.one_of(st.just(spec.length), st.integers(0, 9))
        odd = st.one_of(edge_floats, st.sampled_from([1, True, "1.0", None]))
        about_default = st.builds(
            lambda n, scales: [float(d * s) for d, s in zip((spec.default * 2)[:n], scales)],
            lengths, st.lists(log_uniform(-2, 2), min_size=9, max_size=9))
        anywhere = lengths.flatmap(lambda n: st.lists(
            st.one_of(log_uniform(-30, 9), log_uniform(-30, 9), odd), min_size=n, max_size=n))
        return st.one_of(about_default, anywhere)
    if spec.kind == "string_array":
        names = st.sampled_from(list(SENSORS) + ["elbow", "", "Wrist"])
        return st.lists(st.one_of(names, st.just(3)), max_size=4)
    if spec.kind == "string":
        return st.sampled_from(list(spec.choices or ()) + ["", "Time_varying", "x"])
    return st.one_of(st.booleans(), st.integers(0, 1))


@st.composite
def changes(draw: st.DrawFn) -> dict[str, Any]:
    """A parameter change: near-valid (at times arbitrary) values of 1-4
    contract parameters; at times the same magnitude for every variance
    (where the filters' numerical limits are) and a name outside the contract."""
    from exo_fusion.params import PARAMETERS

    names = draw(st.lists(st.sampled_from(list(PARAMETERS)), min_size=1, max_size=4,
                          unique=True))
    out = {n: draw(anything if draw(st.integers(0, 4)) == 0 else near_valid(PARAMETERS[n]))
           for n in names}
    if draw(st.booleans()):
        scale = draw(log_uniform(-30, 6))
        out.update({f"noise.{s}": [scale] * n for s, n in (("upper", 3), ("lower", 5),
                                                           ("wrist", 7))})
        out["process_noise"] = [draw(log_uniform(-16, 9))] * 7
        out["sample_period"] = draw(st.sampled_from([1e-5, 1e-3, 0.1]))
    if draw(st.integers(0, 9)) == 0:  # check_update ignores names outside the contract
        out[draw(st.sampled_from(["other", "noise", "noise.elbow", "", "sensors "]))] = \
            draw(anything)
    return out


#: YAML leaves: numbers in every spelling, NaN / inf, a 5000-digit integer,
#: null, sequences, tags, an unknown alias.
YAML_LEAVES = ("1e-3", "0.001", "1", "-1", "nan", ".nan", ".inf", "-.inf", "1" * 5000, "~",
               "true", "'wrist'", "[upper, wrist]", "[]", "{}", "[1.0, 2.0, 3.0]", "[[1.0]]",
               "[1.0, .nan, 3.0]", "!!binary AAAA", "0x1F", "1_000", "*missing",
               "[40.0, 40.0, 40.0, 15.0, 15.0, 1.6, 1.6]")
_YAML_NAMES = ("sensors", "compensate", "filter", "sample_period", "process_noise", "noise",
               "upper", "lower", "wrist", "gain", "time_constant", "compensation", "takeover")


@st.composite
def mutated_config(draw: st.DrawFn) -> str:
    """A shipped parameter file with 1-5 bytes changed, runs deleted or
    anchors, aliases, NaN or NUL inserted."""
    text = bytearray((REPO / "config" / "config_a.yaml").read_bytes())
    for _ in range(draw(st.integers(1, 5))):
        at = draw(st.integers(0, len(text) - 1))
        how = draw(st.sampled_from(["replace", "delete", "insert"]))
        if how == "replace":
            text[at] = draw(st.sampled_from(list(b" :-[]{}&*!#'\"\n\t0.e,|>%@`")))
        elif how == "delete":
            del text[at:at + draw(st.integers(1, 20))]
        else:
            text[at:at] = draw(st.sampled_from([b"&a ", b"*a", b"\n  x: 1", b"nan", b"[",
                                                b"\x00"]))
    return text.decode("utf-8", errors="replace")


@st.composite
def generated_config(draw: st.DrawFn) -> str:
    """A ROS parameter file with odd leaves, at times deep (unbalanced)
    nesting and a recursive alias."""
    lines = ["/**:", "  ros__parameters:"]
    if draw(st.integers(0, 6)) == 0:
        lines.append("    deep: " + "{a: " * draw(st.integers(50, 3000)) + "1"
                     + "}" * draw(st.integers(50, 3000)))
    if draw(st.integers(0, 4)) == 0:
        lines += ["    noise: &loop", "      upper: [1.0, 1.0, 1.0]", "      again: *loop"]
    for name, leaf in draw(st.lists(st.tuples(st.sampled_from(_YAML_NAMES),
                                              st.sampled_from(YAML_LEAVES)), max_size=5)):
        lines.append(f"    {name}: {leaf}")
    return "\n".join(lines) + "\n"


parameter_files = st.one_of(mutated_config(), generated_config(), st.text(max_size=200))

#: Strings for joint_can's string parameters: bus specs good and bad, a joint name.
_JOINT_CAN_STRINGS = ("", "can0=1,2", "can0=1,2,3,4,5,6,7", "x=", "=1", "a=b", "can0=1,1",
                      "can0=0", "can0=128", "shoulder_abduction", "ws://127.0.0.1:1/?a=b=1,2")


def bound_points(param: Any, other_type: bool = True) -> list[Any]:
    """A bounded scalar number parameter's (an :class:`exo_core.params.Param`'s)
    bounds, the values just inside and just past them (the next integer, the
    next double), and (``other_type``) the same numbers as the other type of
    number where they are whole (``1`` for a double, ``1.0`` for an integer).
    None for any other parameter."""
    if param.is_array or param.bounds is None or param.kind not in ("integer", "double"):
        return []
    low, high = param.bounds
    if param.kind == "integer":
        points: list[Any] = [int(low) - 1, int(low), int(low) + 1, int(high) - 1, int(high),
                             int(high) + 1]
    else:
        low, high = float(low), float(high)
        points = [math.nextafter(low, -math.inf), low, math.nextafter(low, math.inf),
                  math.nextafter(high, -math.inf), high, math.nextafter(high, math.inf)]
    if other_type:
        points += [float(v) if param.kind == "integer" else int(v) for v in points
                   if float(v).is_integer()]
    return points


def bound_edges(param: Any, other_type: bool = True) -> SearchStrategy[Any]:
    """One of :func:`bound_points` (nothing for a parameter without them)."""
    points = bound_points(param, other_type)
    return st.sampled_from(points) if points else st.nothing()


def _of_type(sample: Any) -> SearchStrategy[Any]:
    """Values of ``sample``'s ROS type (rclpy lets no other type through the descriptors)."""
    if isinstance(sample, bool):
        return st.booleans()
    if isinstance(sample, int):
        return st.one_of(st.sampled_from([0, 1, -1, 2, 127, 128, 10**6, 2**63 - 1, -(2**63)]),
                         I64)
    if isinstance(sample, float):
        return st.one_of(edge_floats, log_uniform(-6, 6))
    return st.one_of(st.sampled_from(_JOINT_CAN_STRINGS), st.text(max_size=12))


@st.composite
def joint_can_values(draw: st.DrawFn) -> dict[str, Any]:
    """1-4 of joint_can's parameters with values of their declared types:
    right, wrong and empty lengths, NaN, inf, extremes, at and just past the
    bounds; at times both heartbeat times, in range and close (the timeout
    must be the longer)."""
    from exo_drivers.joint_can_params import PARAMETERS

    values: dict[str, Any] = {}
    for name in draw(st.lists(st.sampled_from(list(PARAMETERS)), min_size=1, max_size=4,
                              unique=True)):
        param = PARAMETERS[name]
        default = param.default
        if isinstance(default, list):
            n = draw(st.sampled_from([0, 1, 6, 7, 7, 7, 8]))
            values[name] = draw(st.lists(_of_type(default[0]), min_size=n, max_size=n))
        else:
            values[name] = draw(st.one_of(_of_type(default),
                                          bound_edges(param, other_type=False)))
    if draw(st.integers(0, 4)) == 0:
        period = draw(st.one_of(st.sampled_from([0.01, 0.1, 10.0]), log_uniform(-2, 1)))
        values["heartbeat_period"] = period
        values["heartbeat_timeout"] = draw(st.one_of(
            st.just(period), st.sampled_from([0.02, 0.35, 10.0, 30.0]), log_uniform(-1.7, 1.4)))
    return values


#: ft_sensor's parameters, and one it does not have.
FT_NAMES = (*parameter_table(), "other")


@st.composite
def ft_parameters(draw: st.DrawFn) -> tuple[str, Any]:
    """(name, value) for ft_sensor: one of :data:`FT_NAMES` and any ROS value,
    or a number at or just past one of the parameter's bounds."""
    name = draw(st.sampled_from(FT_NAMES))
    param = parameter_table().get(name)
    edges = bound_edges(param) if param is not None else st.nothing()
    return name, draw(st.one_of(ros_values, edges))

#: The admittance and PD nodes' 7-vector parameters.
VECTOR_PARAMETERS = ("velocity_limit", "stiffness", "damping", "torque_limit",
                     "hold_torque_limit")
#: Seven finite positive doubles of any magnitude: a 7-vector parameter takes them.
seven_positive = st.lists(st.one_of(log_uniform(-3, 3), log_uniform(-320, 308)), min_size=7,
                          max_size=7)
#: Seven finite positive doubles but one: zero, a negative, NaN or inf, anywhere.
seven_but_one = st.builds(lambda v, at, odd: v[:at] + [odd] + v[at + 1:], seven_positive,
                          st.integers(0, 6),
                          st.sampled_from([0.0, -0.0, -1.0, -5e-324, math.nan, math.inf]))
#: What a double-array parameter can hold: any length, NaN, inf, huge, subnormal.
double_arrays = st.one_of(
    st.lists(st.floats(), max_size=10),
    st.lists(st.sampled_from([0.0, -0.0, 5e-324, 1e308, math.inf, -1.0, math.nan, 1.0]),
             max_size=9),
    seven_positive, seven_but_one,
    st.builds(lambda v: array.array("d", v), st.lists(st.floats(), max_size=9)))


def ros_values_like(current: Any) -> SearchStrategy[Any]:
    """Values of ``current``'s ROS type half of the time (what the descriptors
    let through to a node's callback), any ROS value otherwise."""
    floats = st.one_of(edge_floats, log_uniform(-12, 3), log_uniform(-320, 308), st.floats())
    if isinstance(current, bool):
        typed: SearchStrategy[Any] = st.booleans()
    elif isinstance(current, int):
        typed = st.one_of(st.sampled_from([0, 1, -1, 2**31, 2**63 - 1, -(2**63)]), I64)
    elif isinstance(current, float):
        typed = floats
    elif isinstance(current, str):
        typed = st.one_of(st.sampled_from(STRINGS), st.text(max_size=20))
    elif isinstance(current, array.array) and current.typecode == "d":
        typed = st.one_of(seven_positive, double_arrays.map(list).filter(bool))  # []: bytes
    elif isinstance(current, array.array):
        typed = st.lists(I64, min_size=1, max_size=9)
    elif current and all(isinstance(v, bool) for v in current):
        typed = st.lists(st.booleans(), min_size=1, max_size=9)
    elif current and all(isinstance(v, float) for v in current):
        typed = st.one_of(seven_positive, double_arrays.map(list).filter(bool))
    else:
        typed = st.lists(st.sampled_from(STRINGS), min_size=1, max_size=9)
    return st.one_of(typed, ros_values)
