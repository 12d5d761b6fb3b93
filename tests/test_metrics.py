"""Power exchange (eq. 27) and actuation stress (eq. 28)."""

from __future__ import annotations

import numpy as np
import pytest

from exo_fusion.metrics import (
    TORQUE_LIMITS,
    actuation_stress,
    instantaneous_power,
    mean_power,
)
from exo_fusion.sensors import FusionError


def test_table_i_values_and_signs():
    # The paper's Table I, in the URDF's positive direction of each joint.
    expected = [("abduction", 15.62, "adduction", 14.49), ("flexion", 13.13, "extension", 8.90),
                ("internal rotation", 11.59, "external rotation", 11.63),
                ("flexion", 10.75, "extension", 8.76), ("pronation", 3.39, "supination", 1.42),
                ("extension", 2.11, "flexion", 1.55),
                ("radial deviation", 2.67, "ulnar deviation", 1.98)]
    assert [(x.positive_motion, x.positive, x.negative_motion, x.negative)
            for x in TORQUE_LIMITS] == expected


def test_actuation_stress_uses_the_limit_of_the_direction():
    torque = np.array([[1.562, -0.89, 0.0, 10.75, -0.142, -1.55, 0.267]])
    np.testing.assert_allclose(actuation_stress(torque), [[10, 10, 0, 100, 10, 100, 10]])
    flipped = actuation_stress(-torque)[0]
    np.testing.assert_allclose(flipped[[0, 1, 3]], [1.562 / 14.49 * 100, 0.89 / 13.13 * 100,
                                                   10.75 / 8.76 * 100])
    with pytest.raises(FusionError, match="7 joints"):
        actuation_stress(np.zeros(6))


def test_mean_power_of_a_known_signal():
    """F = (sin ωt, 0..), v = (sin ωt, 0..): P = sin², mean over whole periods 1/2."""
    t = np.linspace(0.0, 2.0, 20001)
    s = np.sin(2 * np.pi * 3 * t)
    wrench = np.zeros((t.size, 6))
    twist = np.zeros((t.size, 6))
    wrench[:, 0], twist[:, 0] = s, s
    wrench[:, 5], twist[:, 5] = 2.0, -0.25  # a constant torque against a constant spin: -0.5 W
    power = instantaneous_power(wrench, twist)
    assert mean_power(t, power) == pytest.approx(0.0, abs=1e-6)
    wrench[:, 5] = 0
    assert mean_power(t, instantaneous_power(wrench, twist)) == pytest.approx(0.5, abs=1e-6)


def test_mean_power_refuses_bad_samples():
    with pytest.raises(FusionError, match="increasing"):
        mean_power(np.array([0.0, 0.0, 1.0]), np.ones(3))
    with pytest.raises(FusionError, match=">= 2 samples"):
        mean_power(np.array([0.0]), np.ones(1))
    with pytest.raises(FusionError, match="wrench and twist"):
        instantaneous_power(np.zeros((3, 6)), np.zeros((3, 5)))
