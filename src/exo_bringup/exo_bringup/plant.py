"""A minimal emulated arm for ``exo bringup --emulate`` (numpy; pinocchio only to size
another arm's joints, :meth:`JointPlant.of_arm`).

Each joint is an inertia with viscous friction driven by its drive's torque,
J_j θ̈_j = τ_j − b_j θ̇_j, integrated (semi-implicit Euler) at every SYNC; the
joints are decoupled and gravity is taken as compensated (the twin's hosts run
without the gravity feed-forward). It is enough to see the loop close; the
simulation of the paper's experiment (exo_sim) uses the full pinocchio dynamics
instead.

An arm with joint torque sensors gets :class:`RigidBodyPlant` instead (the URDF's own
dynamics, gravity felt): the fusion reads those sensors through a momentum observer
built on the same model, which a weightless, decoupled plant would not satisfy (the
observer would read the two models' difference as a push). :class:`JointPlant` can
still report a torque-sensor reading (the drive's torque on the link less the gear
friction, plus g(θ): what a real sensor reads at rest), for tests of the wiring.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

#: Rough joint-side inertias [kg·m²] and friction [N·m·s/rad] of an EXO-UL8-class arm
#: (assumption: the link masses of the URDF at a lever of a few cm to 0.3 m).
INERTIA = (0.6, 0.5, 0.25, 0.15, 0.02, 0.01, 0.01)
FRICTION = (3.0, 3.0, 2.0, 1.5, 0.3, 0.2, 0.2)
#: Least joint inertia of another arm [kg·m²]: a URDF leaves out the drives' rotor
#: inertia through the gear (example-robot-data's Panda has no armature; its J7 link
#: alone is 0.007 kg·m²), and the PD bridge's placeholder damping (10 N·m·s/rad) on
#: less than ~0.03 kg·m² is unstable at a 1 ms period (D·dt/J near 1 with the cycle's
#: delay). Assumption, not a measured rotor.
MIN_INERTIA = 0.05
#: J_j / b_j of another arm's joints [s]: EXO-UL8's range is 0.05-0.2 s.
FRICTION_TIME = 0.1

#: g(θ) [N·m] of the arm at θ [rad] (one value per joint).
GravityModel = Callable[[np.ndarray], np.ndarray]


def wire(plant: Any, drive: Any, j: int, scaling: Any, sink: Callable[[float], None]) -> None:
    """Joint j's emulated CiA 402 drive on ``plant`` (its ``position``, ``velocity``,
    ``torque_sensors`` and ``torque_reading``): the joint's state in counts, the applied
    torque [N·m] to ``sink``, and on a joint with a torque sensor its reading as torque
    actual (``scaling``: the joint's :class:`~exo_drivers.cia402.JointScaling`)."""
    drive.state_source = lambda: (scaling.position_counts(plant.position[j]),
                                  scaling.velocity_counts(plant.velocity[j]))
    drive.torque_sink = lambda permille: sink(scaling.torque(permille))
    if j in plant.torque_sensors:
        drive.torque_source = lambda: scaling.torque_permille(plant.torque_reading(j))


class JointPlant:
    """Decoupled joint dynamics.

    :param dt: the period [s].
    :param position: initial θ [rad].
    :param lower, upper: joint limits [rad]; the plant stops at them (hard stops).
    :param inertia: J_j [kg·m²], one per joint (its length is the joint count).
    :param friction: b_j [N·m·s/rad].
    :param gravity: g(θ) [N·m] of the arm, which the joint torque sensors add to the
        drive's torque (the gravity the weightless plant takes as compensated); None:
        an arm without them needs none.
    :param torque_sensors: the joints (indices) with a torque sensor in them: their
        drives report the sensor's reading as torque actual (:meth:`connect`).
    :raises ValueError: for a period that is not > 0, or per-joint values whose
        counts differ or that are not > 0 (inertia) or >= 0 (friction).
    """

    def __init__(self, dt: float, position: Sequence[float] | None = None,
                 lower: Sequence[float] | None = None, upper: Sequence[float] | None = None,
                 inertia: Sequence[float] = INERTIA, friction: Sequence[float] = FRICTION,
                 gravity: GravityModel | None = None,
                 torque_sensors: Sequence[int] = ()) -> None:
        if not dt > 0:
            raise ValueError(f"dt must be > 0, not {dt}")
        self.dt = float(dt)
        self.inertia = np.asarray(inertia, dtype=float)
        self.friction = np.asarray(friction, dtype=float)
        n = self.inertia.size
        if self.friction.size != n:
            raise ValueError(f"friction has {self.friction.size} values, inertia {n}")
        if not (np.all(self.inertia > 0) and np.all(self.friction >= 0)):
            raise ValueError("inertia must be > 0 and friction >= 0 at every joint")
        self.position = np.zeros(n) if position is None else np.array(position, dtype=float)
        self.velocity = np.zeros(n)
        #: The torque each drive applied at the last SYNC [N·m].
        self.applied = np.zeros(n)
        self.lower = np.full(n, -np.inf) if lower is None else np.asarray(lower, dtype=float)
        self.upper = np.full(n, np.inf) if upper is None else np.asarray(upper, dtype=float)
        for name, v in (("position", self.position), ("lower", self.lower),
                        ("upper", self.upper)):
            if v.size != n:
                raise ValueError(f"{name} has {v.size} values for {n} joints")
        self.gravity = gravity
        self.torque_sensors = frozenset(int(j) for j in torque_sensors)
        if self.torque_sensors and gravity is None:
            raise ValueError("joint torque sensors read the gravity too: give the gravity model")

    @classmethod
    def of_arm(cls, dt: float, kinematics: Any, start: Sequence[float], *,
               inertia: Sequence[float] | None = None,
               friction: Sequence[float] | None = None,
               torque_sensors: Sequence[int] = ()) -> JointPlant:
        """The plant of any arm: its joint count, limits and gravity from its model
        (:class:`~exo_fusion.kinematics.ArmKinematics`), started at ``start`` [rad]
        (clipped into the limits).

        :param inertia: J_j [kg·m²]; default the diagonal of the URDF's mass matrix at
            ``start`` (pinocchio's CRBA), at least :data:`MIN_INERTIA`.
        :param friction: b_j [N·m·s/rad]; default J_j / :data:`FRICTION_TIME`.
        :param torque_sensors: the joints with a torque sensor (see the class).
        :raises ValueError: as the class.
        """
        import pinocchio as pin

        lower = np.asarray(kinematics.lower_limits, dtype=float)
        upper = np.asarray(kinematics.upper_limits, dtype=float)
        q0 = np.clip(np.asarray(start, dtype=float), lower, upper)
        if inertia is None:
            model = kinematics.model
            diagonal = np.diag(pin.crba(model, model.createData(), q0)).copy()
            inertia = np.maximum(diagonal, MIN_INERTIA)
        inertia = np.asarray(inertia, dtype=float)
        if friction is None:
            friction = inertia / FRICTION_TIME
        return cls(dt, q0, lower, upper, inertia, friction, gravity=kinematics.gravity,
                   torque_sensors=torque_sensors)

    def connect(self, drive: Any, j: int, scaling: Any) -> None:
        """Wire an emulated CiA 402 drive (:class:`~exo_drivers.cia402_emulator.EmulatedDrive`)
        to joint j: it reports the joint's state in counts and applies its torque here
        (``scaling``: the joint's :class:`~exo_drivers.cia402.JointScaling`); a joint
        with a torque sensor reports the sensor's reading as torque actual
        (:meth:`torque_reading`)."""
        wire(self, drive, j, scaling, lambda torque: self.step_joint(j, torque))

    def torque_reading(self, j: int) -> float:
        """What joint j's torque sensor reads now [N·m]: the drive's torque on the link
        (less the gear friction) plus g_j(θ) (the gravity the plant takes as
        compensated; see the module)."""
        return float(self.applied[j] - self.friction[j] * self.velocity[j]
                     + self.gravity(self.position)[j])

    def step_joint(self, j: int, torque: float) -> None:
        """Advance joint j by one period under ``torque`` [N·m]."""
        self.applied[j] = torque
        v = self.velocity[j] + self.dt * (torque - self.friction[j] * self.velocity[j]) \
            / self.inertia[j]
        p = self.position[j] + self.dt * v
        if p < self.lower[j] or p > self.upper[j]:  # hard stop
            p = min(max(p, self.lower[j]), self.upper[j])
            v = 0.0
        self.position[j], self.velocity[j] = p, v


#: Viscous friction of another arm's gears [N·m·s/rad] in the rigid-body plant (the
#: handle trial's, exo_sim.handle: an assumption, no measured figure).
RIGID_FRICTION = 0.05


class RigidBodyPlant:
    """The URDF's rigid-body dynamics behind the drives, for an arm with joint torque
    sensors: M(θ) θ̈ + C θ̇ + g = τ_J (pinocchio's ABA on the arm's model, the joints
    coupled, gravity felt), τ_J = τ_d − b θ̇ the drives' torque on the links, integrated
    (semi-implicit Euler) once every drive has taken this SYNC's torque; hard stops at
    the limits. Until every drive is in Operation Enabled the brakes hold the arm.

    Each torque sensor reads τ_J of the period just ended (the link torque the sensor
    carried; held still, g(θ)): what the fusion's momentum observer
    (:mod:`exo_fusion.observer`) is built for, so with nobody touching the arm the
    fused torque is the model's error only. (:class:`JointPlant`'s weightless, decoupled
    joints would make that observer read the difference of two models as a push.)

    :param dt: the period [s].
    :param kinematics: the arm's :class:`~exo_fusion.kinematics.ArmKinematics`.
    :param position: initial θ [rad] (clipped into the limits).
    :param friction: b [N·m·s/rad], one per joint or one for all.
    :param torque_sensors: the joints (indices) whose drives report their sensor.
    :raises ValueError: for a period that is not > 0 or a start of the wrong length.
    """

    def __init__(self, dt: float, kinematics: Any, position: Sequence[float],
                 friction: float | Sequence[float] = RIGID_FRICTION,
                 torque_sensors: Sequence[int] = ()) -> None:
        import pinocchio as pin

        if not dt > 0:
            raise ValueError(f"dt must be > 0, not {dt}")
        self._pin = pin
        self.dt = float(dt)
        self.model = kinematics.model
        self.data = self.model.createData()
        n = self.model.nv
        self.lower = np.asarray(kinematics.lower_limits, dtype=float)
        self.upper = np.asarray(kinematics.upper_limits, dtype=float)
        start = np.asarray(position, dtype=float)
        if start.size != n:
            raise ValueError(f"position has {start.size} values for {n} joints")
        self.position = np.clip(start, self.lower, self.upper)
        self.velocity = np.zeros(n)
        self.friction = np.broadcast_to(np.asarray(friction, dtype=float), (n,)).copy()
        #: The torque each drive applied at the last SYNC [N·m], and whether enabled.
        self.applied = np.zeros(n)
        self._enabled = np.zeros(n, dtype=bool)
        self._taken = np.zeros(n, dtype=bool)
        #: τ_J over the period just ended [N·m] (held still: the gravity the links carry).
        self.link_torque = np.array(pin.computeGeneralizedGravity(self.model, self.data,
                                                                  self.position))
        #: What each torque sensor reads at this SYNC [N·m]: τ_J of the period that ended
        #: at it, taken as its drive hands in its torque (the last drive's torque moves
        #: the arm on, and its sensor must not read the period to come).
        self.sensed = self.link_torque.copy()
        self.torque_sensors = frozenset(int(j) for j in torque_sensors)

    def connect(self, drive: Any, j: int, scaling: Any) -> None:
        """Wire an emulated CiA 402 drive to joint j (as :meth:`JointPlant.connect`); a
        joint with a torque sensor reports :meth:`torque_reading` as torque actual."""
        from exo_drivers.cia402 import State

        enabled = State.OPERATION_ENABLED
        wire(self, drive, j, scaling,
             lambda torque: self.take(j, torque, drive.state == enabled))

    def torque_reading(self, j: int) -> float:
        """Joint j's torque sensor at this SYNC [N·m]: τ_J of the period just ended
        (also for the drive whose torque advanced the arm in this SYNC)."""
        return float(self.sensed[j])

    def take(self, j: int, torque: float, enabled: bool = True) -> None:
        """Drive j's torque [N·m] for this SYNC; the last drive's advances the arm."""
        self.sensed[j] = self.link_torque[j]  # before this torque may advance the arm
        self.applied[j], self._enabled[j], self._taken[j] = torque, enabled, True
        if self._taken.all():
            self._taken[:] = False
            self.step(self.applied, bool(self._enabled.all()))

    def step(self, torque: np.ndarray, released: bool = True) -> None:
        """One period under the drives' torques [N·m]; braked (not ``released``): held."""
        pin = self._pin
        if not released:  # the brakes hold the links against gravity
            self.velocity[:] = 0.0
            self.link_torque = np.array(pin.computeGeneralizedGravity(
                self.model, self.data, self.position))
            return
        self.link_torque = np.asarray(torque, dtype=float) - self.friction * self.velocity
        a = pin.aba(self.model, self.data, self.position, self.velocity, self.link_torque)
        v = self.velocity + self.dt * a
        q = self.position + self.dt * v
        stopped = np.clip(q, self.lower, self.upper)
        self.velocity = np.where(stopped == q, v, 0.0)  # a hard stop stops the joint
        self.position = stopped
