"""Sensor sets, their feasibility and the measurement matrix H (paper eqs. 6, 19).

Pure module: no ROS, no kinematics library; the sensors' and joints' names
are :mod:`exo_core.names`'s. The number of joints that move each sensor
(``dofs``) comes from the arm model; the defaults are those of the shipped
URDF (a test checks that they agree).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence

import numpy as np

from exo_core.names import N_JOINTS, SENSORS

#: Joints that move each sensor, counted from the shoulder (Fig. 1): the
#: upper-arm sensor acts on joints 1-3, the forearm sensor on 1-5, the wrist
#: sensor on 1-7.
DEFAULT_SENSOR_DOFS: Mapping[str, int] = {"upper": 3, "lower": 5, "wrist": 7}

#: The full (baseline) set, configuration A.
FULL_SET: tuple[str, ...] = SENSORS


class FusionError(ValueError):
    """Base class of the fusion core's errors."""


class InfeasibleSensorSetError(FusionError):
    """A sensor set that cannot drive all seven joints (§III-B), or a malformed one."""


class CompensationError(FusionError):
    """The compensated measurement covariance (eq. 24) is not a valid covariance."""


def canonical_sensor_set(sensors: Iterable[str],
                         dofs: Mapping[str, int] = DEFAULT_SENSOR_DOFS) -> tuple[str, ...]:
    """Check a sensor set and return it in proximal-to-distal order.

    A set is feasible when (§III-B, §III-C) every joint is measured by some
    sensor, which needs the wrist sensor (the only one acting on joints 6-7),
    and at least two sensors are present (one 6-axis sensor maps onto a
    six-dimensional subspace of the seven joint torques).

    :param sensors: names out of :data:`SENSORS`.
    :param dofs: joints that move each sensor.
    :raises InfeasibleSensorSetError: with the reason, for an empty set, an
        unknown or duplicated name, or an infeasible set.
    """
    names = list(sensors)
    if not names:
        raise InfeasibleSensorSetError("the sensor set is empty; the wrist sensor and one of "
                                       "upper/lower are required")
    seen: set[str] = set()
    for name in names:
        if not isinstance(name, str) or name not in dofs:
            raise InfeasibleSensorSetError(
                f"unknown sensor {name!r} (known: {', '.join(SENSORS)})")
        if name in seen:
            raise InfeasibleSensorSetError(f"sensor {name!r} is listed twice")
        seen.add(name)
    ordered = tuple(s for s in SENSORS if s in seen)
    covered = max(dofs[s] for s in ordered)
    if covered < N_JOINTS:
        missing = ", ".join(str(j) for j in range(covered + 1, N_JOINTS + 1))
        raise InfeasibleSensorSetError(
            f"sensor set {list(ordered)} measures no torque on joint(s) {missing}: "
            "the wrist sensor is required (§III-B)")
    if len(ordered) < 2:
        raise InfeasibleSensorSetError(
            f"sensor set {list(ordered)} has one 6-axis sensor, whose wrench spans only a "
            "6-dimensional subspace of the 7 joint torques (the swivel motion is unobserved); "
            "add the upper or the lower sensor (§III-B)")
    return ordered


def measurement_rows(sensors: Sequence[str],
                     dofs: Mapping[str, int] = DEFAULT_SENSOR_DOFS) -> list[tuple[str, int]]:
    """One ``(sensor, joint)`` label per row of z (eq. 5), joints numbered 1-7."""
    return [(s, j + 1) for s in sensors for j in range(dofs[s])]


def measurement_matrix(sensors: Sequence[str],
                       dofs: Mapping[str, int] = DEFAULT_SENSOR_DOFS) -> np.ndarray:
    """The stacked selection matrix H (eq. 6; eq. 19 for a subset), shape (m, 7)."""
    rows = measurement_rows(sensors, dofs)
    h = np.zeros((len(rows), N_JOINTS))
    for r, (_, joint) in enumerate(rows):
        h[r, joint - 1] = 1.0
    return h


def controllability_rank(gain: np.ndarray, transition: np.ndarray) -> int:
    """Rank of C = [K, A K, ..., A^6 K] (eq. 18) for the LTI filter of eq. 14.

    :param gain: steady-state gain K∞, shape (7, m).
    :param transition: A = I - K∞ H, shape (7, 7).
    """
    blocks = [gain]
    for _ in range(N_JOINTS - 1):
        blocks.append(transition @ blocks[-1])
    return int(np.linalg.matrix_rank(np.hstack(blocks)))
