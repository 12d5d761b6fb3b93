"""``ft_sensor_node``'s parameter table and its validation (pure: no ROS).

One table per sensor (:func:`parameter_table`, :mod:`exo_core.params`'s
shape): the node's declarations, the checks of :func:`validate`, and the
tare size the control cycle starts with. Only ``frame_id``'s default
depends on the sensor; the checks do not.
"""

from __future__ import annotations

import math
from typing import Any

from exo_core.names import SENSORS, sensor_frame
from exo_core.params import Param, Rule, Table, check_values

from .rdt import RDT_PORT

DEFAULT_SENSOR = "wrist"


def _non_empty(name: str, value: Any) -> str | None:
    return None if value.strip() else f"{name} must be a non-empty string"


def _positive_number(name: str, value: Any) -> str | None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) \
            or not math.isfinite(value) or value <= 0:
        return f"{name} must be a positive finite number, not {value!r}"
    return None


NON_EMPTY = Rule("not empty", _non_empty)
POSITIVE_NUMBER = Rule("> 0, finite", _positive_number)


def sensor_parameter(sensor: str) -> Param:
    """The ``sensor`` parameter (default ``sensor``), declared first: the other
    parameters' defaults and the topic follow it."""
    return Param(sensor, f"Which F/T sensor this node serves: one of {', '.join(SENSORS)}. "
                 "Decides the topic ft/<sensor>/wrench and the default frame_id; the node name "
                 "is ROS's (ft_sensor unless remapped, ft_<sensor> in the launch files).",
                 read_only=True, choices=SENSORS)


def parameter_table(sensor: str = DEFAULT_SENSOR) -> Table:
    """Every parameter of the node serving ``sensor``, ``sensor`` first."""
    return {
        "sensor": sensor_parameter(sensor),
        "frame_id": Param(sensor_frame(sensor),
                          "frame_id of the wrench: the sensor frame of the URDF.",
                          rule=NON_EMPTY),
        "address": Param("127.0.0.1", "IPv4 address or host name of the Net F/T box.",
                         read_only=True, rule=NON_EMPTY),
        "port": Param(RDT_PORT, "RDT UDP port of the box.", read_only=True, bounds=(1, 65535)),
        "counts_per_force": Param(1_000_000.0, "Counts per N (cfgcpf of the box's "
                                  "netftapi2.xml), > 0. Applies from the next sample.",
                                  rule=POSITIVE_NUMBER),
        "counts_per_torque": Param(1_000_000.0, "Counts per N·m (cfgcpt, when the box's torque "
                                   "unit is N·m; ×1000 for N·mm), > 0. Applies from the next "
                                   "sample.", rule=POSITIVE_NUMBER),
        "publish_rate": Param(1000.0, "Rate [Hz] at which the socket is drained and the newest "
                              "sample published.", read_only=True, bounds=(1.0, 10_000.0)),
        "rdt_sample_count": Param(0, "Records the box is asked to stream (0 = without end).",
                                  read_only=True, bounds=(0, 2**31 - 1)),
        "tare_samples": Param(100, "Number of the latest valid samples ~/tare averages into "
                              "the bias. A change restarts their collection.",
                              bounds=(1, 10_000)),
        "diagnostics_period": Param(1.0, "Period [s] of the diagnostics report.",
                                    read_only=True, bounds=(0.01, 60.0)),
    }


def validate(values: dict[str, Any]) -> str | None:
    """Why a set of parameter values is refused (naming the parameter), or None (pure)."""
    return check_values(parameter_table(), values)
