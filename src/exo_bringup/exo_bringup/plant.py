"""A minimal emulated arm for ``exo bringup --emulate`` (pure, numpy only).

Each joint is an inertia with viscous friction driven by its drive's torque,
J_j θ̈_j = τ_j − b_j θ̇_j, integrated (semi-implicit Euler) at every SYNC; the
joints are decoupled and gravity is taken as compensated. It is enough to
see the loop close; the simulation of the paper's experiment (exo_sim) uses
the full pinocchio dynamics instead.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

#: Rough joint-side inertias [kg·m²] and friction [N·m·s/rad] of an EXO-UL8-class arm
#: (assumption: the link masses of the URDF at a lever of a few cm to 0.3 m).
INERTIA = (0.6, 0.5, 0.25, 0.15, 0.02, 0.01, 0.01)
FRICTION = (3.0, 3.0, 2.0, 1.5, 0.3, 0.2, 0.2)


class JointPlant:
    """Decoupled joint dynamics.

    :param position: initial θ [rad].
    :param lower, upper: joint limits [rad]; the plant stops at them (hard stops).
    """

    def __init__(self, dt: float, position: Sequence[float] | None = None,
                 lower: Sequence[float] | None = None, upper: Sequence[float] | None = None,
                 inertia: Sequence[float] = INERTIA, friction: Sequence[float] = FRICTION) -> None:
        if not dt > 0:
            raise ValueError(f"dt must be > 0, not {dt}")
        self.dt = float(dt)
        self.inertia = np.asarray(inertia, dtype=float)
        self.friction = np.asarray(friction, dtype=float)
        n = self.inertia.size
        self.position = np.zeros(n) if position is None else np.array(position, dtype=float)
        self.velocity = np.zeros(n)
        self.lower = np.full(n, -np.inf) if lower is None else np.asarray(lower, dtype=float)
        self.upper = np.full(n, np.inf) if upper is None else np.asarray(upper, dtype=float)

    def connect(self, drive: Any, j: int, scaling: Any) -> None:
        """Wire an emulated CiA 402 drive (:class:`~exo_drivers.cia402_emulator.EmulatedDrive`)
        to joint j: it reports the joint's state in counts and applies its torque here
        (``scaling``: the joint's :class:`~exo_drivers.cia402.JointScaling`)."""
        drive.state_source = lambda: (scaling.position_counts(self.position[j]),
                                      scaling.velocity_counts(self.velocity[j]))
        drive.torque_sink = lambda permille: self.step_joint(j, scaling.torque(permille))

    def step_joint(self, j: int, torque: float) -> None:
        """Advance joint j by one period under ``torque`` [N·m]."""
        v = self.velocity[j] + self.dt * (torque - self.friction[j] * self.velocity[j]) \
            / self.inertia[j]
        p = self.position[j] + self.dt * v
        if p < self.lower[j] or p > self.upper[j]:  # hard stop
            p = min(max(p, self.lower[j]), self.upper[j])
            v = 0.0
        self.position[j], self.velocity[j] = p, v
