"""exo_core: the names every layer shares, the topics' QoS, one parameter table shape
(validation, descriptors, declaration, docs)."""

from __future__ import annotations

import array
import math
import subprocess
import sys
from typing import Any

import pytest
import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data

from conftest import REPO
from exo_core import names, topics
from exo_core.params import Param, Rule, check_values, constraints, markdown, refusal, table_values
from exo_core.ros import declare_table, descriptor, parameter_result, qos

EVEN = Rule("even", lambda name, v: None if v % 2 == 0 else f"{name} must be even")
TABLE = {
    "rate": Param(100.0, "Rate [Hz].", read_only=True, bounds=(1.0, 1000.0)),
    "count": Param(4, "Count.", bounds=(0, 10), rule=EVEN),
    "gains": Param([1.0, 2.0], "Gains [N·m/rad].", length=2, positive=True, bounds=(0.0, 1e3)),
    "mode": Param("a", "Mode (a | b).", choices=("a", "b")),
    "names": Param(["x"], "Names."),
    "on": Param(True, "On."),
}


# --------------------------------------------------------------------------- params

def test_kinds_come_from_the_defaults():
    assert [p.kind for p in TABLE.values()] == ["double", "integer", "double_array", "string",
                                                "string_array", "bool"]
    for bad in ([], [1, 2.0], None, 1 + 2j):
        with pytest.raises(ValueError, match="ROS type"):
            Param(bad, "no ROS type")


@pytest.mark.parametrize("name, value, message", [
    ("rate", 1, "rate must be a double: write 1.0, not 1"),
    ("rate", "fast", "rate must be a number, not 'fast'"),
    ("rate", math.nan, "rate must be finite, not nan"),
    ("rate", 0.5, "rate must be >= 1, not 0.5"),
    ("rate", 2000.0, "rate must be <= 1000, not 2000.0"),
    ("count", 11, "count must be <= 10, not 11"),
    ("count", True, "count must be an integer, not True"),
    ("count", 3, "count must be even"),  # the rule, after the declared checks
    ("gains", [1.0], "gains must have 2 values, not 1"),
    ("gains", [1.0, 0.0], r"gains[1] must be > 0, not 0.0"),
    ("gains", "12", "gains must be a list of numbers, not '12'"),
    ("mode", "c", "mode must be one of a, b, not 'c'"),
    ("names", ["x", 1], "names must be a list of strings, not ['x', 1]"),
    ("on", "yes", "on must be true or false, not 'yes'"),
    pytest.param("count", 10**5000, "count must be <= 10, not an integer of 16610 bits",
                 id="count-5000-digits"),
])
def test_refusals_name_the_parameter_and_the_reason(name, value, message):
    assert refusal(name, TABLE[name], value) == message


def test_accepted_values_and_other_names():
    for name, value in [("rate", 1.0), ("count", 10), ("gains", (1.0, 1e3)), ("mode", "b"),
                        ("gains", array.array("d", [1.0, 2.0])), ("names", []), ("on", False)]:
        assert refusal(name, TABLE[name], value) is None
    assert check_values(TABLE, {"use_sim_time": "anything", "rate": 10.0}) is None
    assert check_values(TABLE, {"rate": 10.0, "count": 3}) == "count must be even"


def test_an_unbounded_double_takes_what_ros_takes():
    """Finiteness is checked where bounds or positivity ask for a magnitude; elsewhere
    (a rule of its own may refuse) a double is any double."""
    assert refusal("x", Param(1.0, "x"), math.inf) is None


def test_table_values_are_fresh_copies():
    values = table_values(TABLE, {"rate": 5.0, "other": 1})
    assert values["rate"] == 5.0 and "other" not in values
    values["gains"].append(3.0)
    assert TABLE["gains"].default == [1.0, 2.0]


def test_constraints_and_markdown():
    assert constraints(TABLE["gains"]) == "2 values; each in (0, 1000]"
    assert constraints(TABLE["count"]) == "in [0, 10]; even"
    text = markdown(TABLE)
    assert text.splitlines()[0].startswith("| parameter | type | default |")
    assert "| `rate` | double | `100` | in [1, 1000] | yes | Rate [Hz]. |" in text
    assert "Mode (a \\| b)." in text  # a pipe in a cell does not split it


# --------------------------------------------------------------------------- ROS glue

def test_descriptors_carry_ranges_read_only_and_constraints():
    d = descriptor(TABLE["rate"])
    assert isinstance(d, ParameterDescriptor) and d.read_only and d.description == "Rate [Hz]."
    assert (d.floating_point_range[0].from_value, d.floating_point_range[0].to_value) == \
        (1.0, 1000.0) and not d.integer_range
    d = descriptor(TABLE["count"])
    assert (d.integer_range[0].from_value, d.integer_range[0].to_value) == (0, 10)
    assert descriptor(TABLE["gains"]).floating_point_range  # documents the elements
    assert descriptor(TABLE["mode"]).additional_constraints == "one of a, b"
    assert not descriptor(TABLE["on"]).floating_point_range


def check_table(parameters: list[Parameter]) -> Any:
    """A node's parameter callback: the table's check (other names pass)."""
    return parameter_result(check_values(TABLE, {p.name: p.value for p in parameters}))


@pytest.fixture
def context():
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    yield ctx
    rclpy.try_shutdown(context=ctx)


def test_declare_table_and_a_callback_of_the_table(context):
    node = Node("core_table", context=context,
                parameter_overrides=[Parameter("count", value=6)])
    try:
        node.add_on_set_parameters_callback(check_table)
        values = declare_table(node, TABLE)
        assert values["count"] == 6 and values["rate"] == 100.0 and values["names"] == ["x"]
        (ok,) = node.set_parameters([Parameter("count", value=8)])
        (odd,) = node.set_parameters([Parameter("count", value=7)])
        (ro,) = node.set_parameters([Parameter("rate", value=10.0)])
        assert ok.successful and not odd.successful and odd.reason == "count must be even"
        assert not ro.successful and "read-only" in ro.reason
    finally:
        node.destroy_node()


def test_a_refused_override_stops_the_declaration(context):
    node = Node("core_refused", context=context,
                parameter_overrides=[Parameter("count", value=3)])
    try:
        node.add_on_set_parameters_callback(check_table)
        with pytest.raises(ParameterException, match="count must be even"):
            declare_table(node, TABLE)
    finally:
        node.destroy_node()


def test_parameter_result():
    assert parameter_result(None).successful
    refused = parameter_result("why")
    assert not refused.successful and refused.reason == "why"


def test_qos_profiles():
    assert qos(topics.SENSOR_DATA) == qos_profile_sensor_data
    safety = qos(topics.SAFETY)
    assert (safety.depth, safety.reliability.name, safety.durability.name) == \
        (1, "RELIABLE", "TRANSIENT_LOCAL")
    # A new object each time: rclpy writes a publisher's QoS overrides into its profile.
    assert qos(topics.SENSOR_DATA) is not qos(topics.SENSOR_DATA)


# --------------------------------------------------------------------------- names, topics

def test_the_names_are_the_urdfs(arm):
    assert tuple(arm.joint_names) == names.JOINT_NAMES and names.N_JOINTS == 7
    from exo_description.generate import FRAMES, JOINTS

    assert tuple(j.name for j in JOINTS) == names.JOINT_NAMES
    assert {names.sensor_frame(s) for s in names.SENSORS} <= {f.name for f in FRAMES}


def test_topics_are_relative_but_the_clock_and_the_log():
    relative = [topics.JOINT_STATES, topics.JOINT_COMMANDS, topics.REFERENCE,
                topics.FUSED_TORQUES, topics.FUSION_EVENTS, topics.SAFETY_STOP,
                topics.EMERGENCY_STOP, topics.DIAGNOSTICS, topics.wrench("upper"),
                topics.sensor_torques("lower")]
    assert not any(t.startswith("/") for t in relative)
    assert topics.wrench("wrist") == "ft/wrist/wrench"
    assert topics.CLOCK == "/clock" and topics.ROSOUT == "/rosout"


def test_the_parameter_page_is_the_tables_rendering():
    """docs/parameters.md is generated from the tables (tools/parameter_docs.py)."""
    result = subprocess.run([sys.executable, str(REPO / "tools" / "parameter_docs.py"),
                             "--check"], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr


def test_clip_gives_np_clips_values_to_the_bit():
    """exo_core.numeric.clip against numpy's own np.clip (the reference), in place and
    not, on random vectors, bounds as arrays and scalars, values beyond both bounds."""
    import numpy as np

    from exo_core.numeric import clip

    rng = np.random.default_rng(22)
    for _ in range(500):
        values = rng.normal(0.0, 3.0, 7)
        low = -np.abs(rng.normal(0.0, 2.0, 7))
        high = np.abs(rng.normal(0.0, 2.0, 7))
        expected = np.clip(values, low, high)
        assert clip(values, low, high).tobytes() == expected.tobytes()
        out = values.copy()
        assert clip(out, low, high, out=out) is out and out.tobytes() == expected.tobytes()
        assert clip(values, -1.5, 2.0).tobytes() == np.clip(values, -1.5, 2.0).tobytes()
    assert np.isnan(clip(np.array([np.nan]), -1.0, 1.0)[0])  # as np.clip: NaN stays
