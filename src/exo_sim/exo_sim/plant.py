"""The simulated exoskeleton arm, operator arm, cuffs and F/T sensors (pure: numpy, pinocchio).

Exoskeleton. The URDF's rigid-body dynamics (pinocchio ABA) plus the
reflected inertia of the motors (``armature``, rotor inertia × gear ratio²)
and viscous plus Coulomb joint friction, driven by the drives' torques. Its
joints are not back-drivable (paper §I: high-ratio gearing for payload), so
the cuff wrenches do not enter its dynamics: the arm moves only when its
motors move it, and the PD bridge's gravity feed-forward carries its weight.

Operator. The same 7 joints (an exoskeleton aligned to its wearer) with
segment inertias from de Leva (1996, male; ``docs/reference/human-arm.md``) for a
75 kg body on the exoskeleton's segment lengths: upper arm on the
``upper_arm_link``, forearm on the ``forearm_ring_link``, hand on the
``gripper_link``; the other links are massless (1 g). Motor control: an
impedance law about the desired posture q_d(t) of :mod:`exo_sim.task`, a
slow integral correction (the operator sees the pointer miss), and
compensation of the arm's own weight, limited by Table I of the paper.

Cuffs. A 6-axis spring-damper between the operator's segment and the
exoskeleton's cuff frame (the sensor frame), with soft-tissue values of the
order reported for arm cuffs and a gripped handle (assumptions, documented
in :data:`CUFFS`). The wrench the operator applies to the exoskeleton, in
the sensor frame, is what the sensor measures.

F/T sensors. ATI Mini40 (SI-40-2): resolution 1/100 N (Fx, Fy), 1/50 N
(Fz), 1/4000 N·m; white noise of 1.2-2.2 resolutions at rest; a bias per
trial (removed by the tare at rest before the task); the range clips.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from exo_core.numeric import clip
from exo_fusion.kinematics import ArmKinematics
from exo_fusion.metrics import NEGATIVE_LIMITS, POSITIVE_LIMITS

#: Reflected motor inertia [kg·m²] per joint (assumption: rotor ~1e-5 kg·m² at
#: ratios of 100-160 proximally, smaller drives distally).
ARMATURE = np.array([0.25, 0.25, 0.12, 0.12, 0.02, 0.015, 0.015])
#: Viscous [N·m·s/rad] and Coulomb [N·m] friction of the non-back-drivable drives (assumption).
VISCOUS = np.array([2.0, 2.0, 1.2, 1.0, 0.2, 0.15, 0.15])
COULOMB = np.array([0.5, 0.5, 0.3, 0.3, 0.08, 0.05, 0.05])
COULOMB_VELOCITY = 0.01  # [rad/s] smoothing of the Coulomb term (tanh)
# Per joint: a ufunc costs ~0.2 µs less with an array operand than with a Python float.
_COULOMB_VELOCITY = np.full(ARMATURE.size, COULOMB_VELOCITY)

BODY_MASS = 75.0  # [kg] a mean adult male (the paper's subject: healthy male, 25)
#: de Leva (1996), male: mass fraction, CoM from the proximal joint (fraction of
#: length), radii of gyration sagittal / transverse / longitudinal (fraction of length).
DE_LEVA = {
    "upper_arm": (0.0271, 0.5772, (0.285, 0.269, 0.158)),
    "forearm": (0.0162, 0.4574, (0.276, 0.265, 0.121)),
    "hand": (0.0061, 0.7900, (0.628, 0.513, 0.401)),
}
HAND_LENGTH = 0.09  # [m] mean male hand (docs/reference/human-arm.md, unverified)
#: Operator joint impedance about the desired posture: stiffness [N·m/rad] and
#: damping [N·m·s/rad] (assumption: the order of a co-contracted human arm
#: during slow reaching, tens of N·m/rad at shoulder and elbow).
HUMAN_STIFFNESS = np.array([60.0, 60.0, 30.0, 40.0, 4.0, 4.0, 4.0])
HUMAN_DAMPING = np.array([6.0, 6.0, 3.0, 4.0, 0.4, 0.4, 0.4])
#: The operator sees the pointer miss and corrects a steady error: integral
#: action on the posture error with this time [s] (assumption).
HUMAN_INTEGRAL_TIME = 0.5

@dataclass(frozen=True)
class CuffParameters:
    """Soft-tissue coupling of one cuff: stiffness and damping, translation then rotation."""

    stiffness: tuple[float, float]  # [N/m], [N·m/rad]
    damping: tuple[float, float]  # [N·s/m], [N·m·s/rad]

    def matrices(self) -> tuple[np.ndarray, np.ndarray]:
        k = np.repeat(self.stiffness, 3).astype(float)
        d = np.repeat(self.damping, 3).astype(float)
        return k, d


#: Assumed: arm cuffs on soft tissue 1-3 kN/m (the order reported for
#: exoskeleton cuffs), softer in rotation; the wrist sensor's handle is gripped.
CUFFS = {
    "upper": CuffParameters((1500.0, 10.0), (30.0, 0.2)),
    "lower": CuffParameters((2000.0, 8.0), (30.0, 0.15)),
    "wrist": CuffParameters((3000.0, 6.0), (40.0, 0.1)),
}

#: Mini40 (SI-40-2): resolution [N, N·m] per axis, range [N, N·m] per axis.
MINI40_RESOLUTION = np.array([0.01, 0.01, 0.02, 0.00025, 0.00025, 0.00025])
MINI40_RANGE = np.array([40.0, 40.0, 120.0, 2.0, 2.0, 2.0])
_LOW = -MINI40_RANGE
#: Samples of noise a Mini40 draws at once: a Generator's normal draws are the same in
#: one (n, 6) call as in n calls of 6 (~1 µs a sample less).
NOISE_BLOCK = 1024


def exo_model(arm: ArmKinematics) -> pin.Model:
    """The exoskeleton's dynamics model: the URDF with the motors' reflected inertia."""
    model = pin.Model(arm.model)
    model.armature = ARMATURE.copy()
    return model


def _segment(mass: float, com_z: float, radii: tuple[float, float, float],
             length: float) -> pin.Inertia:
    """A de Leva segment along the link's z axis (the arm hangs along −z at zero posture)."""
    r = np.array(radii) * length
    return pin.Inertia(mass, np.array([0.0, 0.0, com_z]), np.diag(mass * r * r))


def human_model(arm: ArmKinematics, body_mass: float = BODY_MASS) -> pin.Model:
    """The operator's arm: the exoskeleton's joints with de Leva segments.

    Link frames are world-aligned at zero posture, at the joint origins
    (z = −0.3023 m for J3-J4, −0.5799 m for J5-J6, −0.58 m for J7).
    """
    model = pin.Model(arm.model)
    placements = [model.jointPlacements[j].translation[2] for j in range(model.njoints)]
    z = np.cumsum(placements)  # joint origins on the world z axis at zero posture [m]
    upper_len = -z[4]  # shoulder to elbow (J4 origin)
    fore_len = z[4] - z[6]  # elbow to wrist (J6 origin)
    for j in range(1, model.njoints):
        model.inertias[j] = pin.Inertia(1e-3, np.zeros(3), np.eye(3) * 1e-7)
    segments = {3: ("upper_arm", 0.0, upper_len), 5: ("forearm", z[4], fore_len),
                7: ("hand", z[6], HAND_LENGTH)}
    for j, (name, proximal_z, length) in segments.items():
        fraction, com, radii = DE_LEVA[name]
        com_world = proximal_z - com * length
        model.inertias[j] = _segment(fraction * body_mass, com_world - z[j], radii, length)
    return model


class Cuff:
    """A 6-axis spring-damper between an operator segment and an exoskeleton cuff frame.

    :param frame: the sensor frame's name (``upper_ft``...), in both models.
    """

    def __init__(self, exo: pin.Model, human: pin.Model, frame: str,
                 parameters: CuffParameters) -> None:
        self.exo_frame = exo.getFrameId(frame)
        self.human_frame = human.getFrameId(frame)
        self.human_joint = human.frames[self.human_frame].parentJoint
        self.human_placement = human.frames[self.human_frame].placement
        self.stiffness, self.damping = parameters.matrices()
        self.attached = True
        #: The exoskeleton cuff frame's twist [m/s, rad/s] in that frame, of the last
        #: :meth:`exchange`.
        self.exo_twist = np.zeros(6)
        # −wrench as a pinocchio Force, filled in place (pin.Force(array) costs ~1 µs).
        self._force = pin.Force.Zero()
        self._force_vector = self._force.vector  # a view of its storage
        # The two cuff frames' poses: references into the Data objects' oMf, which
        # updateFramePlacements overwrites in place (data.oMf[i] costs ~0.6 µs a look-up).
        self._datas: tuple[pin.Data, pin.Data] | None = None
        self._exo_pose = self._human_pose = pin.SE3.Identity()

    def wrench(self, exo_data: pin.Data, human_data: pin.Data, exo: pin.Model,
               human: pin.Model) -> np.ndarray:
        """The wrench [N, N·m] the operator applies to the exoskeleton, in its cuff frame.

        Needs both models' frame placements and joint velocities (forwardKinematics
        with v, updateFramePlacements).
        """
        return self.exchange(exo_data, human_data, exo, human)[0]

    def exchange(self, exo_data: pin.Data, human_data: pin.Data, exo: pin.Model,
                 human: pin.Model, out: np.ndarray | None = None
                 ) -> tuple[np.ndarray, pin.Force | None]:
        """:meth:`wrench` and :meth:`human_force` of it in one pass (the relative pose
        once), and :attr:`exo_twist`, the exoskeleton cuff frame's twist [m/s, rad/s] in
        that frame (eq. 27 pairs it with the wrench).

        :param out: an array (6,) to write the wrench into (default: a new one).
        :returns: (the wrench on the exoskeleton [N, N·m], the reaction on the operator in
            its parent joint's frame; None when detached).
        """
        v_exo = pin.getFrameVelocity(exo, exo_data, self.exo_frame, pin.LOCAL).vector
        self.exo_twist = v_exo
        if not self.attached:
            if out is None:
                return np.zeros(6), None
            out[:] = 0.0
            return out, None
        relative = self._poses(exo_data, human_data)
        displacement = pin.log6(relative).vector  # operator's cuff in the exo's cuff frame
        v_human = relative.act(pin.getFrameVelocity(human, human_data, self.human_frame,
                                                    pin.LOCAL)).vector
        v_human -= v_exo  # the relative twist (a fresh array of pinocchio's)
        v_human *= self.damping
        wrench = np.multiply(self.stiffness, displacement, out=out)
        wrench += v_human
        return wrench, self._reaction(relative, wrench)

    def human_force(self, exo_data: pin.Data, human_data: pin.Data,
                    wrench_on_exo: np.ndarray) -> pin.Force:
        """The reaction on the operator, in the frame of the operator's parent joint (for ABA)."""
        return self._reaction(self._poses(exo_data, human_data), wrench_on_exo)

    def _poses(self, exo_data: pin.Data, human_data: pin.Data) -> pin.SE3:
        """The operator's cuff frame in the exoskeleton's (after updateFramePlacements)."""
        datas = self._datas
        if datas is None or datas[0] is not exo_data or datas[1] is not human_data:
            self._datas = (exo_data, human_data)  # held: the references point into them
            self._exo_pose = exo_data.oMf[self.exo_frame]
            self._human_pose = human_data.oMf[self.human_frame]
        return self._exo_pose.actInv(self._human_pose)

    def _reaction(self, relative: pin.SE3, wrench_on_exo: np.ndarray) -> pin.Force:
        np.negative(wrench_on_exo, out=self._force_vector)
        return self.human_placement.act(relative.actInv(self._force))


class ForceSensor:
    """Mini40 readings of a true wrench: bias, white noise, quantisation, range.

    :param noise_factor: noise s.d. in resolutions (1.2-2.2 measured at rest).
    :param bias: [N, N·m] per axis (removed by the tare).
    """

    def __init__(self, rng: np.random.Generator, noise_factor: float,
                 bias: np.ndarray) -> None:
        self.rng = rng
        self.sd = noise_factor * MINI40_RESOLUTION
        self.bias = np.asarray(bias, dtype=float)
        self._noise = np.empty((0, 6))  # the next samples' noise [N, N·m], one row each
        self._next = 0

    def noise_block(self) -> np.ndarray:
        """The next :data:`NOISE_BLOCK` samples' noise [N, N·m], one row each: white, of
        :attr:`sd` per axis (a box is read by :meth:`read` or by :class:`ForceSensors`,
        not both: each takes its noise from here)."""
        noise = self.rng.normal(0.0, 1.0, (NOISE_BLOCK, 6))
        noise *= self.sd
        return noise

    def read(self, wrench: np.ndarray) -> np.ndarray:
        """What the sensor reports [N, N·m] (before the tare): a new array."""
        raw = wrench + self.bias
        i = self._next
        if i == len(self._noise):
            self._noise = self.noise_block()
            i = 0
        self._next = i + 1
        raw += self._noise[i]
        return _quantise(raw)


class ForceSensors:
    """Several Mini40s read in one pass, each as :meth:`ForceSensor.read` (the same
    values: numpy's arithmetic per element; ~7 µs a period less for three boxes than
    three reads).

    :param sensors: the boxes, in the order of the rows of the wrenches they read.
    """

    def __init__(self, sensors: Sequence[ForceSensor]) -> None:
        self.sensors = tuple(sensors)
        n = len(self.sensors)
        self.bias = np.array([s.bias for s in self.sensors]).reshape(n, 6)
        # The Mini40's range and resolution a row per box: numpy's broadcast of a (6,)
        # operand over (n, 6) costs ~0.3 µs a ufunc more than same-shaped operands.
        self._low, self._high, self._resolution = (
            np.tile(v, (n, 1)) for v in (_LOW, MINI40_RANGE, MINI40_RESOLUTION))
        self._noise = np.empty((0, n, 6))  # per sample, per box
        self._next = 0

    def read(self, wrenches: np.ndarray) -> np.ndarray:
        """What the boxes report [N, N·m] (before the tare) for their true wrenches
        (one row each): a new array, one row per box."""
        raw = wrenches + self.bias
        i = self._next
        if i == len(self._noise):
            self._noise = np.stack([s.noise_block() for s in self.sensors], axis=1)
            i = 0
        self._next = i + 1
        raw += self._noise[i]
        return _quantise(raw, self._low, self._high, self._resolution)


def _quantise(raw: np.ndarray, low: np.ndarray = _LOW, high: np.ndarray = MINI40_RANGE,
              resolution: np.ndarray = MINI40_RESOLUTION) -> np.ndarray:
    """A Mini40's range [low, high] and resolution on raw values [N, N·m], in place."""
    # In place, as np.clip and np.round compute it (~2.5 µs less a sample).
    clip(raw, low, high, out=raw)
    raw /= resolution
    np.rint(raw, out=raw)
    raw *= resolution
    return raw


def friction(velocity: np.ndarray) -> np.ndarray:
    """Joint friction torque [N·m] opposing the motion."""
    return VISCOUS * velocity + COULOMB * np.tanh(velocity / _COULOMB_VELOCITY)


class Operator:
    """The operator's motor control: impedance about q_d, integral correction, own gravity.

    τ_h = K (q_d − q) + D (q̇_d − q̇) + (K / T_i) ∫ (q_d − q) dt + g_h(q), each
    joint within Table I's direction-dependent limits times ``strength`` (the
    integral stops growing while a joint is at its limit).
    """

    def __init__(self, dt: float, stiffness: np.ndarray = HUMAN_STIFFNESS,
                 damping: np.ndarray = HUMAN_DAMPING,
                 integral_time: float = HUMAN_INTEGRAL_TIME, strength: float = 1.0) -> None:
        if not strength > 0:
            raise ValueError(f"strength must be > 0, not {strength}")
        self.dt = dt
        self._dt = np.full(np.size(stiffness), dt)  # Δt [s] per joint (an array operand: faster)
        # Table I's limits, scaled (strength 1: the paper's typical arm).
        self.positive_limits, self.negative_limits = POSITIVE_LIMITS * strength, \
            NEGATIVE_LIMITS * strength
        self.stiffness, self.damping = np.asarray(stiffness), np.asarray(damping)
        self.integral_gain = self.stiffness / integral_time
        self.integral = np.zeros(self.stiffness.size)  # ∫ (q_d − q) dt [rad·s]
        self.saturated = False  # a joint at its Table I limit in the last period
        n = self.stiffness.size
        self._error, self._tau, self._scratch = np.empty(n), np.empty(n), np.empty(n)
        self._limited, self._at_limit = np.empty(n), np.empty(n, dtype=bool)

    def torque(self, q: np.ndarray, dq: np.ndarray, q_d: np.ndarray, dq_d: np.ndarray,
               gravity: np.ndarray) -> np.ndarray:
        """The operator's joint torques [N·m] for one period (the operator's buffer:
        overwritten by the next call)."""
        # In place, in the formula's order (the same sums to the bit as the expression).
        error, tau, scratch, limited = self._error, self._tau, self._scratch, self._limited
        np.subtract(q_d, q, out=error)
        np.multiply(self.stiffness, error, out=tau)
        np.subtract(dq_d, dq, out=scratch)
        scratch *= self.damping
        tau += scratch
        np.multiply(self.integral_gain, self.integral, out=scratch)
        tau += scratch
        tau += gravity
        clip(tau, -self.negative_limits, self.positive_limits, out=limited)
        at_limit = np.not_equal(limited, tau, out=self._at_limit)
        self.saturated = any(at_limit.tolist())  # (ndarray.any costs 0.7 µs more)
        np.multiply(error, self._dt, out=error)
        if self.saturated:  # anti-windup: a joint at its limit stops integrating
            error[at_limit] = 0.0
        self.integral += error
        return limited
