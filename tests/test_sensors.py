"""Feasibility of sensor sets (§III-B, III-C) and the measurement matrix (eqs. 6, 19)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from exo_fusion.sensors import (
    InfeasibleSensorSetError,
    canonical_sensor_set,
    measurement_matrix,
    measurement_rows,
)


@pytest.mark.parametrize("sensors, expected", [
    (["upper", "lower", "wrist"], ("upper", "lower", "wrist")),
    (["wrist", "lower"], ("lower", "wrist")),
    (["wrist", "upper"], ("upper", "wrist")),
])
def test_feasible_sets_come_back_proximal_to_distal(sensors, expected):
    assert canonical_sensor_set(sensors) == expected


@pytest.mark.parametrize("sensors, reason", [
    ([], "empty"),
    (["wrist"], "6-dimensional subspace"),
    (["upper", "lower"], "wrist sensor is required"),
    (["lower"], "wrist sensor is required"),
    (["wrist", "elbow"], "unknown sensor 'elbow'"),
    (["wrist", "lower", "lower"], "listed twice"),
    (["wrist", 3], "unknown sensor 3"),
])
def test_infeasible_or_malformed_sets_are_refused_with_the_reason(sensors, reason):
    with pytest.raises(InfeasibleSensorSetError, match=reason):
        canonical_sensor_set(sensors)


def test_measurement_matrix_is_eq_6():
    h = measurement_matrix(("upper", "lower", "wrist"))
    expected = np.vstack([np.eye(7)[:3], np.eye(7)[:5], np.eye(7)])
    np.testing.assert_array_equal(h, expected)
    assert measurement_rows(("upper", "wrist"))[:4] == [("upper", 1), ("upper", 2),
                                                        ("upper", 3), ("wrist", 1)]


def test_reduced_matrix_is_eq_19():
    np.testing.assert_array_equal(measurement_matrix(("lower", "wrist")),
                                  np.vstack([np.eye(7)[:5], np.eye(7)]))


@given(st.lists(st.one_of(st.sampled_from(["upper", "lower", "wrist"]), st.text(max_size=8),
                          st.integers(), st.none()), max_size=5))
def test_any_list_gives_a_set_or_the_documented_error(names):
    try:
        result = canonical_sensor_set(names)
    except InfeasibleSensorSetError as exc:
        assert str(exc)
    else:
        assert "wrist" in result and len(result) >= 2
