"""Shared fixtures. DDS stays on this machine, in a domain of our own."""

from __future__ import annotations

import os
from pathlib import Path

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_DOMAIN_ID", str(60 + os.getpid() % 40))

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from hypothesis import settings  # noqa: E402

settings.register_profile("ci", deadline=None, max_examples=200)
settings.load_profile("ci")

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "config"


@pytest.fixture(scope="session")
def arm():
    from exo_fusion.kinematics import ArmKinematics

    return ArmKinematics()


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20210202)


def random_posture(arm, rng: np.random.Generator) -> np.ndarray:
    """A joint configuration inside the URDF limits [rad]."""
    return rng.uniform(arm.lower_limits, arm.upper_limits)
