"""One parameter table shape for every node of the stack (pure: no ROS).

A node's parameters are a :data:`Table`, name -> :class:`Param` (default,
description, read-only, bounds, length, positivity, choices, and a
:class:`Rule` for what the fields cannot say). As with ros2_controllers'
generate_parameter_library, one table gives

* the declaration: :func:`exo_core.ros.declare_table` (descriptors with the
  ROS ranges of the bounds, read-only, the constraints in words);
* the validation: :func:`refusal` and :func:`check_values`, the one pure
  check behind ``ros2 param set``, a parameter file at start-up and
  ``exo tune``, with a message that names the parameter;
* the documentation: :func:`markdown` (``docs/parameters.md``).

A value's ROS type is its default's: ``bool``, ``int`` (integer), ``float``
(double), ``str`` (string) or a non-empty list of one of them (an array).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

_SHOW_MAX = 80  # [characters] of a refused value quoted in a message

#: ROS parameter type names by Python type (arrays: ``<name>_array``).
_KINDS: tuple[tuple[type, str], ...] = ((bool, "bool"), (int, "integer"), (float, "double"),
                                        (str, "string"))


@dataclass(frozen=True)
class Rule:
    """A check a :class:`Param`'s fields cannot say (a format, a set of allowed values).

    :param text: what it asks, in words (the docs and the descriptor's constraints).
    :param check: ``(name, value) -> reason or None``; called after the declared
        checks passed (the value has the parameter's type and length). Pure,
        never raises.
    """

    text: str
    check: Callable[[str, Any], str | None]


@dataclass(frozen=True)
class Param:
    """One parameter of a node.

    :param default: its value unless set; its type is the parameter's ROS type.
    :param description: what it does, with its unit in brackets.
    :param read_only: set at start-up only (parameter files, overrides, ``-p``).
    :param bounds: inclusive [low, high] of a number or of every element of an
        array: the descriptor's range (rclpy checks a scalar against it before
        any callback) and checked here for both.
    :param length: the fixed length of an array.
    :param positive: numbers must be > 0 (strictly).
    :param choices: the allowed values of a string.
    :param rule: a further check (:class:`Rule`).
    :raises ValueError: for a default without a ROS type (an empty or mixed list, None).
    """

    default: Any
    description: str
    read_only: bool = False
    bounds: tuple[float, float] | None = None
    length: int | None = None
    positive: bool = False
    choices: tuple[str, ...] | None = None
    rule: Rule | None = None

    def __post_init__(self) -> None:
        self.kind  # noqa: B018 - a default without a ROS type is refused at import

    @property
    def kind(self) -> str:
        """The ROS type: ``bool``, ``integer``, ``double``, ``string`` or ``<one of those>_array``.

        :raises ValueError: for a default without one (an empty or mixed list, None).
        """
        default = self.default
        if isinstance(default, (list, tuple)):
            kinds = {_kind_of(v) for v in default}
            if len(kinds) != 1 or None in kinds:
                raise ValueError(f"an array default needs values of one ROS type, not {default!r}")
            return f"{kinds.pop()}_array"
        kind = _kind_of(default)
        if kind is None:
            raise ValueError(f"a default needs a ROS type, not {default!r}")
        return kind

    @property
    def is_array(self) -> bool:
        return self.kind.endswith("_array")


#: A node's parameters: name -> :class:`Param`, in declaration order.
Table = Mapping[str, Param]


def _kind_of(value: Any) -> str | None:
    for cls, kind in _KINDS:
        if type(value) is cls:  # bool is an int, but not a ROS integer
            return kind
    return None


def show(value: Any) -> str:
    """A refused value for a message: its repr, shortened; never an error itself
    (an int of more than ``sys.get_int_max_str_digits()`` digits has no repr)."""
    try:
        text = repr(value)
    except ValueError:
        if isinstance(value, int):
            return f"an integer of {value.bit_length()} bits"
        return f"a {type(value).__name__} holding an integer too long to print"
    return text if len(text) <= _SHOW_MAX else text[:_SHOW_MAX - 3] + "..."


def _bound(value: float) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


# --------------------------------------------------------------------------- validation

def refusal(name: str, param: Param, value: Any) -> str | None:
    """Why ``value`` is refused for parameter ``name``, or None (pure; never raises).

    In this order: the type (a double takes no integer: ROS types a YAML
    ``40`` as an integer, which a double parameter of a node refuses), an
    array's length, then per number (of an array: per element, ``name[i]``)
    finiteness (when bounded or positive), positivity and the bounds; a
    string's choices; last the :class:`Rule`.
    """
    kind = param.kind
    if kind.endswith("_array"):
        element = kind[:-len("_array")]
        if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
            noun = {"double": "numbers", "integer": "integers", "string": "strings",
                    "bool": "booleans"}[element]
            return f"{name} must be a list of {noun}, not {show(value)}"
        if element == "string" and not all(isinstance(v, str) for v in value):
            return f"{name} must be a list of strings, not {show(value)}"
        if param.length is not None and len(value) != param.length:
            return f"{name} must have {param.length} values, not {len(value)}"
        for i, v in enumerate(value):
            why = _scalar_refusal(f"{name}[{i}]", element, param, v)
            if why is not None:
                return why
    else:
        why = _scalar_refusal(name, kind, param, value)
        if why is not None:
            return why
    return None if param.rule is None else param.rule.check(name, value)


def _scalar_refusal(label: str, kind: str, param: Param, value: Any) -> str | None:
    if kind == "bool":
        return None if isinstance(value, bool) else \
            f"{label} must be true or false, not {show(value)}"
    if kind == "string":
        if not isinstance(value, str):
            return f"{label} must be a string, not {show(value)}"
        if param.choices and value not in param.choices:
            return f"{label} must be one of {', '.join(param.choices)}, not {show(value)}"
        return None
    if kind == "integer":
        if isinstance(value, bool) or not isinstance(value, int):
            return f"{label} must be an integer, not {show(value)}"
        return _range_refusal(label, param, value)
    # double
    if isinstance(value, int) and not isinstance(value, bool):
        shown = show(value)
        if shown.isdigit() or shown[1:].isdigit():
            return f"{label} must be a double: write {value}.0, not {value}"
        return f"{label} must be a double, not {shown}"
    if not isinstance(value, float):
        return f"{label} must be a number, not {show(value)}"
    if (param.bounds is not None or param.positive) and not math.isfinite(value):
        return f"{label} must be finite, not {value!r}"  # nan and inf fail any bound
    return _range_refusal(label, param, value)


def _range_refusal(label: str, param: Param, value: float) -> str | None:
    if param.positive and value <= 0:
        return f"{label} must be > 0, not {show(value)}"
    if param.bounds is not None:
        low, high = param.bounds
        if value < low:
            return f"{label} must be >= {_bound(low)}, not {show(value)}"
        if value > high:
            return f"{label} must be <= {_bound(high)}, not {show(value)}"
    return None


def normalized(param: Param, value: Any) -> Any:
    """A value :func:`refusal` accepted, in the table's form: a list for an array
    (ROS hands over an ``array.array``, a parameter file a list, a caller a tuple)."""
    return list(value) if param.is_array else value


def check_values(table: Table, values: Mapping[str, Any]) -> str | None:
    """The first refusal among ``values`` of the table's parameters, or None.

    Other names pass: a node has ROS's own parameters (``use_sim_time``), and a
    parameter file shared by several nodes holds the others' too.
    """
    for name, value in values.items():
        param = table.get(name)
        if param is not None:
            why = refusal(name, param, value)
            if why is not None:
                return why
    return None


def table_values(table: Table, values: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The table's defaults (fresh copies of the lists), overridden by ``values``
    (other names are ignored; nothing is checked)."""
    values = values or {}
    return {name: values[name] if name in values else
            (list(p.default) if p.is_array else p.default) for name, p in table.items()}


# --------------------------------------------------------------------------- docs

def constraints(param: Param) -> str:
    """What a value must be beyond its type, in words (docs, descriptors)."""
    parts = []
    if param.length is not None:
        parts.append(f"{param.length} values")
    each = "each " if param.is_array else ""
    if param.bounds is not None:
        low, high = param.bounds
        opening = "(" if param.positive and low <= 0 else "["  # > 0 tightens a low of 0
        low = 0 if param.positive and low <= 0 else low
        parts.append(f"{each}in {opening}{_bound(low)}, {_bound(high)}]")
    elif param.positive:
        parts.append(f"{each}> 0")
    if param.choices:
        parts.append(f"one of {', '.join(param.choices)}")
    if param.rule is not None:
        parts.append(param.rule.text)
    return "; ".join(parts)


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _default(value: Any) -> str:
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_default(v) for v in value) + "]"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, str):
        return f'"{value}"'
    return str(value)


def markdown(table: Table) -> str:
    """The table as a Markdown table: name, type, default, constraints, read-only, description."""
    lines = ["| parameter | type | default | constraints | read-only | description |",
             "|---|---|---|---|---|---|"]
    for name, p in table.items():
        lines.append(f"| `{name}` | {p.kind} | `{_cell(_default(p.default))}` | "
                     f"{_cell(constraints(p))} | {'yes' if p.read_only else 'no'} | "
                     f"{_cell(p.description)} |")
    return "\n".join(lines) + "\n"
