"""Property tests of the parameter values that reach the stack (issue 7): the
contract (``check_value``, ``validate``, ``read_parameter_file``), the
fusion node's ``check_update`` and the drivers' parameter checks.

Any value gives a clear refusal (a ParameterError / FusionError or a reason
naming the parameter or the file) or a value that fits the contract; an
accepted fusion configuration also runs its filter recursion; nothing
passed in is changed. Strategies: ``tests/strategies.py``; a long run:
``HYPOTHESIS_PROFILE=long`` (see README, Fault tolerance and safety).
"""

from __future__ import annotations

import math
import pickle
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import Phase, find, given, settings
from hypothesis import strategies as st
from rclpy.parameter import Parameter

from exo_drivers import ft_sensor_node
from exo_drivers.joint_can_params import N as JOINTS
from exo_drivers.joint_can_params import PARAMETERS as JOINT_CAN
from exo_drivers.joint_can_params import validate_parameters as joint_can_validate
from exo_fusion.fusion_node import check_update
from exo_fusion.kalman import KalmanFusion
from exo_fusion.params import (
    PARAMETERS,
    SPECS,
    FusionConfig,
    ParameterError,
    check_value,
    defaults,
    read_parameter_file,
    validate,
)
from exo_fusion.sensors import FusionError
from strategies import (
    FT_NAMES,
    anything,
    changes,
    examples,
    joint_can_values,
    near_valid,
    parameter_files,
    ros_values,
    timeout,
)

pytestmark = timeout()  # pytest.ini's 300 s, scaled for a long run
RECURSION_STEPS = 400  # time-varying steps an accepted configuration must survive
specs = st.sampled_from(PARAMETERS)


def frozen(value: Any) -> bytes:
    """A byte image of ``value`` (NaN and 5000-digit ints included) to see it was not changed."""
    return pickle.dumps(value)


# =========================================================================== check_value

def check_value_outcome(spec: Any, value: Any,
                        check: Callable[[Any, Any], Any] = check_value) -> bool:
    """check_value (or ``check``) returns a value that fits the spec, or a
    ParameterError naming it.

    :returns: whether it was accepted.
    """
    image = frozen(value)
    try:
        out = check(spec, value)
    except ParameterError as exc:
        assert spec.name in str(exc), f"refusal of {spec.name} does not name it: {exc}"
        return False
    finally:
        assert frozen(value) == image, "check_value changed its argument"

    def fits_number(v: Any) -> bool:
        return (isinstance(v, float) and math.isfinite(v) and not (spec.positive and v <= 0)
                and not (spec.low is not None and v < spec.low)
                and not (spec.high is not None and v > spec.high))

    ok = {"bool": lambda: isinstance(out, bool),
          "string": lambda: isinstance(out, str) and (not spec.choices or out in spec.choices),
          "string_array": lambda: isinstance(out, list) and all(isinstance(v, str) for v in out),
          "double": lambda: fits_number(out),
          "double_array": lambda: isinstance(out, list) and all(fits_number(v) for v in out)
          and (spec.length is None or len(out) == spec.length)}[spec.kind]()
    assert ok, f"check_value accepted {value!r:.300} for {spec.name} as {out!r}"
    return True


@given(specs, anything)
def test_check_value_of_anything_refuses_clearly_or_fits_the_spec(spec: Any, value: Any) -> None:
    check_value_outcome(spec, value)


@given(st.data())
def test_check_value_of_near_valid_values(data: st.DataObject) -> None:
    spec = data.draw(specs)
    check_value_outcome(spec, data.draw(near_valid(spec), label="value"))


def test_check_value_refuses_a_5000_digit_integer_without_crashing() -> None:
    """Found by fuzzing: quoting the value raised ValueError (no decimal repr)."""
    for spec in PARAMETERS:
        with pytest.raises(ParameterError, match=spec.name.replace(".", r"\.")):
            check_value(spec, 10**5000)


@pytest.mark.parametrize("name, value", [("sample_period", 1.0), ("noise.upper", [1.0] * 4),
                                         ("filter", "kalman"), ("sensors", [3])])
def test_the_oracle_sees_a_value_out_of_the_spec(name: str, value: Any) -> None:
    """The oracle can fail: a check that takes any value is reported."""
    with pytest.raises(AssertionError, match="check_value accepted"):
        check_value_outcome(SPECS[name], value, check=lambda spec, v: v)


# =========================================================================== check_update

def check_update_outcome(change: Mapping[str, Any],
                         current: Mapping[str, Any] | None = None) -> bool:
    """check_update gives (config, "") or (None, reason) and changes neither
    argument (a refusal leaves the node on its last good values); a reason
    for one bad value names it; an accepted configuration starts the node's
    filter and runs its recursion (a bad one is refused before it is taken
    in, not mid-cycle).

    :returns: whether the change was accepted.
    """
    current = dict(current or defaults())
    change = dict(change)
    images = frozen(current), frozen(change)
    config, reason = check_update(current, change)
    assert (frozen(current), frozen(change)) == images, "check_update changed its arguments"
    if config is None:
        assert isinstance(reason, str) and reason, f"refused without a reason: {reason!r}"
        named = [k for k in change if k in SPECS]
        if len(named) == 1:
            try:
                check_value(SPECS[named[0]], change[named[0]])
            except FusionError:
                assert named[0] in reason, f"reason does not name {named[0]}: {reason}"
        return False
    assert reason == "", f"accepted with a reason: {reason!r}"
    model, _, _ = config.build()
    try:
        kf = KalmanFusion(model, config.filter)  # type: ignore[arg-type]
        z = np.zeros((len(config.sensors), 7))
        for _ in range(RECURSION_STEPS):
            estimate = kf.update_padded(z)
            if kf.converged:
                break
    except FusionError as exc:
        raise AssertionError(f"an accepted configuration fails in the filter: {exc}") from exc
    assert np.all(np.isfinite(estimate)), \
        f"an accepted configuration gives a non-finite estimate {estimate}"
    return True


@settings(max_examples=examples(0.4), deadline=None)
@given(changes())
def test_check_update_refuses_with_a_reason_or_the_filter_runs(change: dict[str, Any]) -> None:
    check_update_outcome(change)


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


# =========================================================================== validate

def check_validate_outcome(values: Mapping[str, Any]) -> bool:
    """validate gives a FusionConfig or a FusionError with a reason.

    :returns: whether it was accepted.
    """
    try:
        config = validate(values)
    except FusionError as exc:
        assert str(exc), "FusionError without a reason"
        return False
    assert isinstance(config, FusionConfig), f"validate returned {config!r}"
    return True


@given(st.one_of(
    st.dictionaries(st.sampled_from(list(SPECS) + ["other", "noise"]), anything, max_size=5),
    changes(), changes().map(lambda c: {**defaults(), **c})))
def test_validate_of_any_mapping(values: dict[str, Any]) -> None:
    check_validate_outcome(values)


# =========================================================================== parameter files

def check_parameter_file(text: str, directory: Path) -> bool:
    """read_parameter_file (and validate) of any text: a mapping with string
    keys, or a ParameterError that names the file.

    :returns: whether it was read.
    """
    path = directory / "params.yaml"
    path.write_text(text, encoding="utf-8", errors="surrogatepass")
    try:
        values = read_parameter_file(path)
    except ParameterError as exc:
        assert str(path) in str(exc), f"refusal does not name the file: {exc}"
        return False
    assert isinstance(values, dict) and all(isinstance(k, str) for k in values), \
        f"read_parameter_file returned {values!r:.300}"
    check_validate_outcome(values)
    return True


@settings(max_examples=examples(0.3), deadline=None)
@given(parameter_files)
def test_read_parameter_file_of_any_text(tmp_path_factory: pytest.TempPathFactory,
                                         text: str) -> None:
    check_parameter_file(text, tmp_path_factory.mktemp("yaml"))


@pytest.mark.parametrize("text, message", [
    ("/**:\n  ros__parameters: &a\n    x: *a\n", "contains itself"),
    ("/**:\n  ros__parameters:\n    noise: &n\n      upper: [1.0, 1.0, 1.0]\n      again: *n\n",
     "noise.again contains itself"),
    ("/**:\n  ros__parameters:\n    sample_period: " + "1" * 5000 + "\n", "not valid YAML"),
])
def test_read_parameter_file_refuses_recursive_aliases_and_huge_numbers(
        tmp_path: Path, text: str, message: str) -> None:
    """Found by fuzzing: RecursionError / ValueError (a traceback from ``exo tune``)."""
    path = tmp_path / "p.yaml"
    path.write_text(text)
    with pytest.raises(ParameterError, match=message) as info:
        read_parameter_file(path)
    assert str(path) in str(info.value)


# =========================================================================== driver parameters

def check_joint_can_values(values: Mapping[str, Any]) -> bool:
    """joint_can's validate_parameters gives a reason string, or None only
    for values within the declared lengths and bounds.

    :returns: whether they were accepted.
    """
    why = joint_can_validate(dict(values))
    if why is not None:
        assert isinstance(why, str) and why, f"validate_parameters returned {why!r}"
        return False
    for name, value in values.items():
        default, _, _, bounds = JOINT_CAN[name]
        items = value if isinstance(default, list) else [value]
        if isinstance(default, list) and name not in ("buses",):
            assert len(value) == JOINTS, f"accepted {len(value)} values for {name}"
        for v in items:
            assert not (isinstance(v, float) and not math.isfinite(v)), f"accepted {name} = {v}"
            if bounds is not None:
                assert bounds[0] <= v <= bounds[1], f"accepted {name} = {v} outside {bounds}"
        if name == "direction":
            assert all(v in (1, -1) for v in value), f"accepted direction {value}"
    return True


@given(joint_can_values())
def test_joint_can_validate_parameters_of_declared_types(values: dict[str, Any]) -> None:
    """Values of each parameter's declared type (rclpy refuses other types
    from the descriptors before the callback): None or a reason."""
    check_joint_can_values(values)


def ft_refusal(name: str, value: Any) -> bool:
    """Whether ft_sensor must refuse ``name`` = ``value`` (its documented rules)."""
    if name == "sensor":
        return value not in ft_sensor_node.SENSORS
    if name in ("frame_id", "address"):
        return not isinstance(value, str) or not value.strip()
    if name in ("counts_per_force", "counts_per_torque", "publish_rate", "diagnostics_period"):
        return isinstance(value, bool) or not isinstance(value, (int, float)) \
            or not math.isfinite(value) or not value > 0
    return False  # other names (and the integer ones, bounded by their descriptors) pass


def check_ft_parameter(name: str, value: Any) -> bool:
    """ft_sensor's validate_parameters refuses exactly the bad values, with a
    reason naming the parameter.

    :returns: whether it was accepted.
    """
    result = ft_sensor_node.validate_parameters([Parameter(name, value=value)])
    assert result.successful != ft_refusal(name, value), \
        f"{name} = {value!r:.200} {'accepted' if result.successful else 'refused'}"
    if not result.successful:
        assert name in result.reason, f"{name} refused without naming it: {result.reason!r}"
    return bool(result.successful)


@given(st.sampled_from(FT_NAMES), ros_values)
def test_ft_sensor_validate_parameters_of_any_ros_value(name: str, value: Any) -> None:
    check_ft_parameter(name, value)


# =========================================================================== reach

_FIND = settings(max_examples=3000, phases=[Phase.generate], database=None)


@pytest.mark.parametrize("accepted", [True, False])
@pytest.mark.parametrize("name", ["check_value", "check_update", "validate", "parameter_file",
                                  "joint_can", "ft_sensor"])
def test_the_strategies_reach_both_outcomes(tmp_path: Path, name: str, accepted: bool) -> None:
    """No property above is vacuous: each one's inputs are accepted and refused."""
    outcome = {
        "check_value": (specs.flatmap(lambda s: st.tuples(st.just(s), near_valid(s))),
                        lambda sv: check_value_outcome(*sv)),
        "check_update": (changes(), check_update_outcome),
        "validate": (changes().map(lambda c: {**defaults(), **c}), check_validate_outcome),
        "parameter_file": (parameter_files, lambda t: check_parameter_file(t, tmp_path)),
        "joint_can": (joint_can_values(), check_joint_can_values),
        "ft_sensor": (st.tuples(st.sampled_from(FT_NAMES), ros_values),
                      lambda nv: check_ft_parameter(*nv)),
    }
    strategy, check = outcome[name]
    find(strategy, lambda v: check(v) is accepted, settings=_FIND)
