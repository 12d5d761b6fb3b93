"""Fields of ROS messages as numbers (pure: duck-typed, no rclpy import)."""

from __future__ import annotations

from typing import Any

import numpy as np


def stamp_ns(msg: Any) -> int:
    """A stamped message's ``header.stamp`` [ns]."""
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def wrench_vector(msg: Any) -> np.ndarray:
    """A ``geometry_msgs/WrenchStamped`` as (Fx, Fy, Fz, Tx, Ty, Tz) [N, N·m]."""
    f, t = msg.wrench.force, msg.wrench.torque
    return np.array([f.x, f.y, f.z, t.x, t.y, t.z])


def filled_view(msg: Any, field: str, size: int) -> np.ndarray:
    """Set ``msg.<field>`` (a float64 sequence) to ``size`` zeros and return a numpy
    view on it: the message is then filled in place each cycle (no list, no array)."""
    setattr(msg, field, [0.0] * size)
    return np.frombuffer(getattr(msg, field), dtype=float)
