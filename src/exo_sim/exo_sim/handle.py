"""A simulated trial for any arm guided by a person's hand on a handle (fast path).

EXO-UL8's trial (:mod:`exo_sim.trial`) straps a human arm model into the
exoskeleton by three cuffs. A robot such as the Franka Panda is guided by the
hand alone, on a handle at its flange F/T sensor. This module is that trial,
for any arm the description gives (``exo_core.description``), run by the
stack's one copy of the cycle (:class:`~exo_bringup.cycle.ControlCycle`) at
the sample period, in :func:`exo_sim.trial.run_trial`'s order and with its
delays.

The plant (:class:`HandlePlant`)
--------------------------------
* The robot: the rigid-body dynamics of :attr:`ArmKinematics.model` (the URDF's
  masses, uncontrolled joints locked), M q̈ + C q̇ + g = τ_J + Γ, integrated by
  semi-implicit Euler at the sample period (v += Δt·q̈ from ``pin.aba``, then
  q += Δt·v), the joint limits as hard stops (the joint stops there).
* The drives apply the commanded torque τ_d of the last RPDO (synchronous PDOs,
  as :class:`exo_sim.trial.SimDrives`). A small viscous friction
  (:data:`VISCOUS`, an assumption) sits in the gear, on the motor side of the
  joint torque sensor: the link feels τ_J = τ_d − f(q̇).
* The hand (:class:`Hand`): a Cartesian impedance pulling the handle (the
  origin of the most distal wrench sensor's frame) toward its intended point,
  F = K (x_d − x) + B (ẋ_d − ẋ), K = 300 N/m and B = 15 N·s/m per axis, and a
  rotational part τ = K_r log(R_d Rᵀ) − B_r ω, K_r = 2 N·m/rad and B_r =
  0.1 N·m·s/rad, holding the handle's orientation (docs/panda-sources.md §5.1:
  K from the order of the static hand stiffness measured by Mussa-Ivaldi et al.
  1985, B = 0.05 K as Selen et al. 2009; the rotational figures are an
  assumption, no source was found). Assumptions: the hand is massless (its
  weight carried by the person, its 1.5 kg endpoint mass left out) and the grip
  rigid, so the F/T sensor reads exactly the hand's wrench.
* The task (:class:`ReachPath`): minimum-jerk reaches (Flash & Hogan 1985)
  around a closed loop of :data:`CORNERS` in the robot's base frame, 1.2-1.4 s
  each with a pause between; the handle's orientation held at the start's. Each
  point is checked by inverse kinematics (:class:`PoseIK`) to be reachable
  :data:`LIMIT_MARGIN` inside the joint limits. A seed varies where each reach
  lands and when it starts (as :func:`exo_sim.task.hand_path`) and the sensors'
  noise and bias.

The sensors
-----------
* The F/T (the most distal ``wrench`` sensor): the hand's wrench on the handle
  in the sensor frame ([f; τ], the wrench the operator applies, the convention of
  :mod:`exo_fusion.kinematics`), plus Gaussian noise of ``wrench_noise``'s
  variances and a constant bias (removed by the cycle's tare at rest, as EXO's
  Mini40s). Read only when it is in the active set. The stack gets it as an RDT
  record carries it: whole counts (the F/T node's ``counts_per_force`` and
  ``counts_per_torque``, 1e6 per N and N·m), :func:`rdt_wrench`.
* Each joint torque sensor: τ_J, the torque the drive applies to the link
  through it (what M q̈ + C q̇ + g = τ_J + Γ says), over the period before the
  SYNC, plus noise of variance :data:`TORQUE_SENSOR_VARIANCE` (1.6e-3 N²·m²,
  docs/panda-sources.md §1.2); its bias is taken as tared. Its drive reports it
  as torque actual (0x6077, whole ‰ of the rated torque: 0.02 N·m on the Panda,
  the sensor's resolution), which joint_can puts in the joint state's effort
  (:meth:`HandleDrives.feedback`). A joint without an active torque sensor
  reports the drive's applied torque there.

The metrics (:class:`HandleTrialResult`), over the moving part
--------------------------------------------------------------
* Power exchange (eq. 27) at the F/T sensor: ⟨F, v⟩ in its frame, F the tared
  wrench the stack got, v the frame's body twist; and at the handle from the
  hand's side (the true wrench, whichever sensors are active).
* The path error: the mean of |x − x_d| [m], the handle against the intended point.
* Actuation stress, **a stated replacement of eq. 28**: eq. 28 normalises Γ̂ by a
  human arm's joint torque limits (Table I), which a hand on a handle does not
  map to. Here it is the drive's effort, |τ_d| / the robot's torque limit
  (URDF effort limits: 87 / 12 N·m on the Panda) [%] per joint, mean over the task.
* The fused torque's error: the RMS of Γ̂ − Γ per joint [N·m], Γ = Jᵀ F the true
  interaction torque of the hand's wrench.

The same trial through the stack's nodes in a process of their own, lock-step
on ``/clock`` behind the device emulators: :mod:`exo_sim.handle_graph`; both take
their set-up from :func:`handle_setup`.

Pure module (numpy, pinocchio): no ROS.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from exo_bringup.cycle import ControlCycle, node_values
from exo_core.params import table_values
from exo_drivers.cia402 import FeedbackDecoder, joint_scalings, permille_of
from exo_drivers.ft_sensor_params import parameter_table as ft_parameters
from exo_drivers.joint_can_params import PARAMETERS as CAN_PARAMETERS
from exo_drivers.rdt import Calibration
from exo_drivers.stages import DriveCommandStage
from exo_fusion.kinematics import ArmKinematics
from exo_fusion.metrics import mean_power
from exo_fusion.params import FusionConfig, load_config

from .task import TaskError, minimum_jerk

#: The hand's translational stiffness [N/m] and damping [N·s/m] per axis (§5.1).
HAND_STIFFNESS = 300.0
HAND_DAMPING = 15.0
#: The grip's rotational stiffness [N·m/rad] and damping [N·m·s/rad] (assumption).
HAND_ROTATIONAL_STIFFNESS = 2.0
HAND_ROTATIONAL_DAMPING = 0.1
#: Viscous friction of the drives' gears [N·m·s/rad] (assumption: small, on the motor
#: side of the joint torque sensors; the URDF's own damping is 0.003).
VISCOUS = 0.05
#: Variance of a joint torque sensor's noise [N²·m²] (2 × 0.02 N·m resolution as s.d.).
TORQUE_SENSOR_VARIANCE = 1.6e-3
#: The F/T sensor's bias s.d. per axis [N, N·m] (tared at rest; as EXO's Mini40s).
FT_BIAS_SD = np.array([0.5, 0.5, 1.0, 0.02, 0.02, 0.02])

#: The handle's intended corners [m] in the base frame, a closed loop in a vertical
#: plane in front of the Panda (docs/panda-sources.md §5.2's 0.30 m lateral reach,
#: then up 0.15 m, back, down).
CORNERS = np.array([[0.45, -0.15, 0.40], [0.45, 0.15, 0.40],
                    [0.45, 0.15, 0.55], [0.45, -0.15, 0.55]])
MOVE_TIME = 1.4  # [s] a reach's nominal duration (a late start shortens it to >= 1.2 s)
PAUSE_TIME = 0.6  # [s] at a corner between reaches
REST_TIME = 1.0  # [s] at the first corner before the first reach (tare, settle), and after
TARE_TIME = 0.5  # [s] braked at rest, the F/T streaming, before the tare and release
LANDING_SD = 0.005  # [m] s.d. of where a reach lands around its corner
TIMING_SD = 0.05  # [s] s.d. of a reach's late start
LIMIT_MARGIN = 0.1  # [rad] the path's postures stay this far inside the joint limits
DEFAULT_SEGMENTS = 8  # two laps of the loop


class HandleError(ValueError):
    """A handle trial that cannot run (an arm without a wrench sensor, a path out of reach)."""


# --- the task -----------------------------------------------------------------------

@dataclass(frozen=True)
class ReachPath:
    """The handle's intended path: waypoints, per-reach timing, the held orientation."""

    waypoints: np.ndarray  # (segments + 1, 3) [m]
    starts: np.ndarray  # (segments,) [s]
    durations: np.ndarray  # (segments,) [s]
    duration: float  # [s] the whole trial
    rotation: np.ndarray  # (3, 3) R_d, the handle's intended orientation (base frame)

    def at(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The intended point x_d [m] and velocity ẋ_d [m/s] at times ``t`` [s],
        each of shape (len(t), 3): minimum-jerk (Flash & Hogan 1985) per reach."""
        t = np.asarray(t, dtype=float).reshape(-1)
        x = np.repeat(self.waypoints[:1], t.size, axis=0)
        v = np.zeros_like(x)
        for i, (t0, d) in enumerate(zip(self.starts, self.durations)):
            s, ds, _ = minimum_jerk((t - t0) / d)
            moving = t >= t0
            step = self.waypoints[i + 1] - self.waypoints[i]
            x[moving] = self.waypoints[i] + np.outer(s[moving], step)
            inside = moving & (t <= t0 + d)
            v[inside] = np.outer(ds[inside] / d, step)
        return x, v


def reach_path(rotation: np.ndarray, rng: np.random.Generator | None = None,
               segments: int = DEFAULT_SEGMENTS, corners: np.ndarray = CORNERS) -> ReachPath:
    """The reaches of one trial around ``corners`` (repeated), with the seed's variation.

    :param rotation: the handle's orientation to hold (its start's).
    :param rng: the trial's variation (None: the ideal path): landing offsets of
        :data:`LANDING_SD` [m], late starts of :data:`TIMING_SD` [s] (the reach still
        ends on its beat).
    :raises TaskError: for ``segments`` out of 1-16.
    """
    if not 1 <= segments <= 16:
        raise TaskError(f"segments must be 1-16, not {segments}")
    points = np.array([corners[i % len(corners)] for i in range(segments + 1)])
    if rng is not None:
        offsets = rng.normal(0.0, LANDING_SD, points.shape)
        if segments % len(corners) == 0:  # the loop closes where it began: no spring
            offsets[-1] = offsets[0]  # energy of the hand's is left in eq. 27's mean
        points = points + offsets
    beats = REST_TIME + (MOVE_TIME + PAUSE_TIME) * np.arange(segments)
    if rng is not None:
        late = np.clip(np.abs(rng.normal(0.0, TIMING_SD, segments)), 0.0, 0.2)
    else:
        late = np.zeros(segments)
    starts = beats + late
    durations = beats + MOVE_TIME - starts
    duration = float(beats[-1] + MOVE_TIME + REST_TIME)
    return ReachPath(points, starts, durations, duration, np.array(rotation, dtype=float))


class PoseIK:
    """Damped-least-squares IK of a frame's pose, pulled toward a posture in the null space.

    :param arm: the arm's kinematics; :param frame: the frame (an F/T sensor's).
    :param nominal: the posture [rad] the null space pulls toward (the redundancy).
    """

    def __init__(self, arm: ArmKinematics, frame: int, nominal: np.ndarray,
                 damping: float = 1e-4, null_gain: float = 0.1) -> None:
        self.model, self.frame = arm.model, frame
        self.data = self.model.createData()
        self.nominal = np.asarray(nominal, dtype=float)
        self.damping, self.null_gain = damping, null_gain
        self.lower = arm.lower_limits + LIMIT_MARGIN
        self.upper = arm.upper_limits - LIMIT_MARGIN

    def solve(self, position: np.ndarray, rotation: np.ndarray, q: np.ndarray,
              iterations: int = 200, tolerance: float = 1e-9) -> tuple[np.ndarray, float]:
        """The posture [rad] with the frame at ``position`` [m], ``rotation`` (base frame),
        within the limits less :data:`LIMIT_MARGIN`, from ``q``.

        :returns: (posture, the residual pose error's norm [m, rad]).
        """
        target = pin.SE3(np.asarray(rotation, dtype=float), np.asarray(position, dtype=float))
        q = np.clip(np.array(q, dtype=float), self.lower, self.upper)
        n = q.size
        err = np.inf
        for _ in range(iterations):
            pin.framesForwardKinematics(self.model, self.data, q)
            current = self.data.oMf[self.frame]
            e = pin.log6(current.actInv(target)).vector  # body error [v; ω]
            err = float(np.linalg.norm(e))
            if err < tolerance:
                break
            jac = pin.computeFrameJacobian(self.model, self.data, q, self.frame, pin.LOCAL)
            jj = jac @ jac.T + self.damping * np.eye(6)
            pinv = jac.T @ np.linalg.solve(jj, np.eye(6))
            dq = pinv @ e
            if err > 1e-4:  # near the pose, polish without the pull (the damped inverse's
                # null space is not exact: the pull would leave a residual)
                dq += (np.eye(n) - pinv @ jac) @ (self.null_gain * (self.nominal - q))
            q = np.clip(q + dq, self.lower, self.upper)
        return q, err


def check_reach(arm: ArmKinematics, frame: int, path: ReachPath, start: np.ndarray,
                rate: float = 20.0, tolerance: float = 1e-6) -> np.ndarray:
    """IK of the path sampled at ``rate`` [Hz]: every sample reachable inside the joint
    limits less :data:`LIMIT_MARGIN` with the orientation held.

    :param start: the posture the first solve starts from.
    :returns: the postures (samples, n) [rad]; the first is the trial's start posture.
    :raises HandleError: naming the first sample out of reach.
    """
    ik = PoseIK(arm, frame, start)
    t = np.arange(0.0, path.duration + 0.5 / rate, 1.0 / rate)
    x, _ = path.at(t)
    q = np.array(start, dtype=float)
    out = np.empty((t.size, q.size))
    for i, p in enumerate(x):
        q, err = ik.solve(p, path.rotation, q, iterations=500 if i == 0 else 100)
        if err > tolerance:
            raise HandleError(f"the handle's path at {t[i]:.2f} s ({p.round(3).tolist()} m) "
                              f"is out of reach {LIMIT_MARGIN} rad inside the joint limits "
                              f"(pose error {err:.2e})")
        out[i] = q
    return out


# --- the hand and the plant ---------------------------------------------------------

@dataclass(frozen=True)
class Hand:
    """The hand's impedance at the handle (§5.1; the rotational part an assumption)."""

    stiffness: float = HAND_STIFFNESS  # [N/m]
    damping: float = HAND_DAMPING  # [N·s/m]
    rotational_stiffness: float = HAND_ROTATIONAL_STIFFNESS  # [N·m/rad]
    rotational_damping: float = HAND_ROTATIONAL_DAMPING  # [N·m·s/rad]

    def wrench(self, x: np.ndarray, v: np.ndarray, rotation: np.ndarray, omega: np.ndarray,
               x_d: np.ndarray, v_d: np.ndarray, rotation_d: np.ndarray) -> np.ndarray:
        """The hand's wrench on the handle [N, N·m], base-frame axes, about the handle:
        f = K (x_d − x) + B (ẋ_d − ẋ), τ = K_r log(R_d Rᵀ) − B_r ω."""
        f = self.stiffness * (x_d - x) + self.damping * (v_d - v)
        tau = (self.rotational_stiffness * pin.log3(rotation_d @ rotation.T)
               - self.rotational_damping * omega)
        return np.concatenate([f, tau])


def wrench_sensor(arm: ArmKinematics) -> str:
    """The most distal wrench sensor of the arm: the handle's frame.

    :raises HandleError: for an arm without one.
    """
    wrenches = arm.layout.of_kind("wrench")
    if not wrenches:
        raise HandleError("the handle trial needs a wrench sensor (the handle's F/T); "
                          f"the arm has {', '.join(arm.layout.sensor_names) or 'none'}")
    return max(wrenches, key=lambda s: arm.sensor_dofs[s])


class HandlePlant:
    """The robot, its drives' friction, the hand and the sensors of one trial.

    Until :attr:`released` the brakes hold the robot at its start posture (the hand
    at rest on the handle, the F/T streaming for its tare).

    :param arm: the robot's kinematics (its :attr:`~ArmKinematics.model` is the plant).
    :param config: the sensor set (which sensors are read) and their noise.
    :param path: the hand's intent; :param start: the robot's start posture [rad].
    :param seed: the sensors' noise and bias.
    :param noise: scale of the sensors' noise and bias (0: exact readings, for tests).
    :param viscous: the gears' viscous friction [N·m·s/rad] (a float or one per joint).
    :param hand: the hand's impedance (None: detached, no force).
    """

    def __init__(self, arm: ArmKinematics, config: FusionConfig, path: ReachPath,
                 start: np.ndarray, seed: int, noise: float = 1.0,
                 viscous: float | np.ndarray = VISCOUS, hand: Hand | None = Hand()) -> None:
        self.arm, self.model = arm, arm.model
        self.data = self.model.createData()
        self.n = n = arm.n_joints
        self.path, self.hand = path, hand
        self.dt = config.sample_period
        self.steps = int(round(path.duration / self.dt))
        self.sensor = wrench_sensor(arm)
        self.frame = arm.frame_ids[self.sensor]
        self.active = config.sensors
        self.reads_ft = self.sensor in self.active
        self.viscous = np.broadcast_to(np.asarray(viscous, dtype=float), (n,)).copy()
        # Independent streams: the F/T box's and the torque sensors' (same per seed).
        ft_rng = np.random.default_rng([seed, 2, 0])
        self._tau_rng = np.random.default_rng([seed, 2, 1])
        self._ft_rng = ft_rng
        variance = np.asarray(config.wrench_noise.get(self.sensor, np.zeros(6)), dtype=float)
        self.ft_sd = noise * np.sqrt(variance)
        self.ft_bias = noise * ft_rng.normal(0.0, 1.0, 6) * FT_BIAS_SD
        self.tau_sd = noise * math.sqrt(TORQUE_SENSOR_VARIANCE)
        #: The joints whose torque sensor is active (their reading is τ_J).
        self.torque_sensed = np.zeros(n, dtype=bool)
        for s, j in arm.torque_joints.items():
            if s in self.active:
                self.torque_sensed[j] = True
        self.q, self.v = np.array(start, dtype=float), np.zeros(n)
        self.k = 0
        self.released = False
        self._x_d, self._v_d = path.at(np.arange(self.steps + 1) * self.dt)
        # This period's state (measure()).
        self.x, self.xdot = np.zeros(3), np.zeros(3)
        self.rotation = np.eye(3)
        self.body_twist = np.zeros(6)  # the frame's twist in its own frame [v; ω]
        self.world_wrench = np.zeros(6)  # the hand's wrench, base axes, about the handle
        self.body_wrench = np.zeros(6)  # ... in the sensor frame: what the F/T reads
        self.interaction = np.zeros(n)  # Γ = Jᵀ F [N·m]
        self.ft_reading = np.zeros(6)
        #: τ_J [N·m] over the last period (the torque through each joint's sensor).
        self.link_torque = np.array(arm.gravity(self.q))

    def intended(self) -> tuple[np.ndarray, np.ndarray]:
        """The hand's intended point [m] and velocity [m/s] at step k."""
        i = min(self.k, self.steps)
        return self._x_d[i], self._v_d[i]

    def measure(self) -> None:
        """Kinematics at step k, the hand's wrench, Γ and the F/T reading."""
        model, data = self.model, self.data
        pin.forwardKinematics(model, data, self.q, self.v)
        pin.updateFramePlacements(model, data)
        placement = data.oMf[self.frame]
        self.x = placement.translation.copy()
        self.rotation = placement.rotation.copy()
        world = pin.getFrameVelocity(model, data, self.frame, pin.LOCAL_WORLD_ALIGNED)
        self.xdot = world.linear.copy()
        self.body_twist = pin.getFrameVelocity(model, data, self.frame, pin.LOCAL).vector.copy()
        if self.hand is None:
            self.world_wrench = np.zeros(6)
        else:
            x_d, v_d = self.intended()
            self.world_wrench = self.hand.wrench(self.x, self.xdot, self.rotation,
                                                 world.angular, x_d, v_d, self.path.rotation)
        rt = self.rotation.T  # the handle is the frame's origin: no moment arm to move it
        self.body_wrench = np.concatenate([rt @ self.world_wrench[:3],
                                           rt @ self.world_wrench[3:]])
        # Γ = Jᵀ F with the frame's Jacobian in base axes (its origin's velocity, ω).
        jac = pin.computeFrameJacobian(model, data, self.q, self.frame, pin.LOCAL_WORLD_ALIGNED)
        self.interaction = jac.T @ self.world_wrench
        if not self.released:  # braked and still: the links hold g against the hand
            self.link_torque = np.array(self.arm.gravity(self.q)) - self.interaction
        if self.reads_ft:
            self.ft_reading = (self.body_wrench + self.ft_bias
                               + self.ft_sd * self._ft_rng.standard_normal(6))

    def torque_readings(self) -> np.ndarray:
        """What each joint's torque sensor reads at this SYNC [N·m]: τ_J over the period
        just ended plus the sensor's noise (drawn for every joint, one draw a call). Only
        a joint with an active sensor (:attr:`torque_sensed`) reports it, through its
        drive's torque actual (:meth:`HandleDrives.feedback`)."""
        return self.link_torque + self.tau_sd * self._tau_rng.standard_normal(self.n)

    def friction(self, v: np.ndarray) -> np.ndarray:
        """The gears' friction torque [N·m] at joint velocities ``v`` [rad/s]."""
        return self.viscous * v

    def stamp(self) -> int:
        """This period's time [ns]."""
        return int(round(self.k * self.dt * 1e9))

    def advance(self, torque: np.ndarray) -> None:
        """One period under the drives' applied torques [N·m] (none while braked):
        q̈ = aba(q, q̇, τ_J + Γ), τ_J = τ_d − f(q̇); semi-implicit Euler; hard stops."""
        if self.released:
            self.link_torque = np.asarray(torque, dtype=float) - self.friction(self.v)
            a = pin.aba(self.model, self.data, self.q, self.v,
                        self.link_torque + self.interaction)
            v = self.v + self.dt * a
            q = self.q + self.dt * v
            q_c = np.clip(q, self.arm.lower_limits, self.arm.upper_limits)
            self.v = np.where(q_c == q, v, 0.0)  # a hard stop stops the joint
            self.q = q_c
        self.k += 1

    def energy(self) -> float:
        """The robot's mechanical energy T + V [J] at the current state (the URDF's masses)."""
        return float(pin.computeKineticEnergy(self.model, self.data, self.q, self.v)
                     + pin.computePotentialEnergy(self.model, self.data, self.q))


# --- the drives ---------------------------------------------------------------------

def encoder_units(scalings: Sequence[Any]) -> tuple[np.ndarray, np.ndarray]:
    """Each joint's encoder unit [rad/count] and offset [rad] from its
    :class:`~exo_drivers.cia402.JointScaling`: :func:`encoder_counts`' arguments."""
    return (np.array([s.rad_per_count for s in scalings]),
            np.array([s.offset for s in scalings]))


def encoder_counts(q: np.ndarray, rad_per_count: np.ndarray, offset: np.ndarray
                   ) -> np.ndarray:
    """Joint positions [rad] as the drives report them (counts, integers as floats):
    what :meth:`~exo_drivers.cia402.JointScaling.position_counts` gives per joint."""
    return np.rint((q - offset) / rad_per_count)


def rdt_wrench(reading: np.ndarray, calibration: Calibration) -> np.ndarray:
    """An F/T reading [N, N·m] as the F/T node gets it from an RDT record: rounded to the
    box's counts and back (:meth:`~exo_drivers.rdt.Calibration.to_counts`, ``to_si``:
    the Net F/T emulator's encoding and the driver's decoding). The emulator's range
    clip (a Mini40's, ±40 N / ±2 N·m in x, y) is not modelled: the hand stays far
    inside it."""
    return calibration.to_si(calibration.to_counts(reading))


class HandleDrives:
    """The arm's drives as the fast path sees them, with joint_can's decoding.

    As :class:`exo_sim.trial.SimDrives` with the arm's own scalings: the drives apply the
    last RPDO's target torque at each SYNC and report encoder counts, decoded by
    :class:`~exo_drivers.cia402.FeedbackDecoder` (velocity: backward difference), and
    torque actual (0x6077): a joint torque sensor's reading where ``torque_sensed``
    (whole ‰ of the rated torque, as the drive's TPDO carries it), else the applied
    target torque.
    """

    def __init__(self, drive: DriveCommandStage, can: Mapping[str, Any], n: int,
                 sync_period: float, torque_sensed: np.ndarray | None = None) -> None:
        self.drive = drive
        scalings = joint_scalings(can, n)
        self.rad_per_count, self.offset = encoder_units(scalings)
        self.nm_per_permille = np.array([s.nm_per_permille for s in scalings])
        self.torque_sensed = (np.zeros(n, dtype=bool) if torque_sensed is None
                              else np.asarray(torque_sensed, dtype=bool))
        self.decoder = FeedbackDecoder(scalings, sync_period)
        self.pending = np.zeros(n)  # the drives' target torque [‰], for the next SYNC
        self.q, self.dq, self.effort = np.zeros(n), np.zeros(n), np.zeros(n)

    def counts(self, q: np.ndarray) -> np.ndarray:
        """Joint positions [rad] as the drives report them (counts, integers)."""
        return encoder_counts(q, self.rad_per_count, self.offset)

    def applied(self) -> np.ndarray:
        """The torque [N·m] the drives apply at this SYNC (the last RPDO's)."""
        return self.drive.applied(self.pending)

    def feedback(self, counts: np.ndarray, sensed: np.ndarray | None = None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Positions [rad], velocities [rad/s] and torque actual [N·m] at this SYNC.

        :param sensed: the joint torque sensors' readings [N·m]
            (:meth:`HandlePlant.torque_readings`): the torque actual of the joints with
            an active sensor, in whole ‰ (None: every drive reports its applied torque).
        """
        actual = self.pending
        if sensed is not None and self.torque_sensed.any():
            actual = np.where(self.torque_sensed, permille_of(sensed, self.nm_per_permille),
                              self.pending)
        self.decoder.decode(counts, actual, self.q, self.dq, self.effort)
        return self.q, self.dq, self.effort

    def command(self, torque: np.ndarray) -> None:
        """A clipped command [N·m]: its RPDO, applied at the next SYNC."""
        self.pending = self.drive.permille(torque)


# --- the trial ----------------------------------------------------------------------

@dataclass
class HandleTrialResult:
    """Metrics of one handle trial (and, when recorded, its time series)."""

    sensors: tuple[str, ...]
    compensate: bool
    seed: int
    sensor: str  # the F/T sensor at the handle
    joints: tuple[str, ...]
    #: Eq. 27 [W]: ``sensor`` (⟨F, v⟩ in its frame, the stack's tared wrench; absent when
    #: the sensor is not in the set) and ``hand`` (the true wrench, the hand's side).
    power_exchange: dict[str, float]
    actuation_stress: list[float]  # |τ_d| / torque limit per joint, mean [%]
    path_error: float  # mean |x − x_d| of the handle [m]
    orientation_error: float  # mean angle of R_d Rᵀ [rad]
    torque_error: list[float]  # RMS of Γ̂ − Jᵀ F per joint [N·m]
    interaction_rms: list[float]  # RMS of Jᵀ F per joint [N·m] (the scale of the error)
    hand_force: float  # mean |f| of the hand [N]
    duration: float  # [s] simulated
    #: Per joint the least-squares slope of Γ̂ on Jᵀ F [1]: the measured counterpart of
    #: exo tune's DC gain (the filter's lag lowers it a little on a moving Γ).
    torque_gain: list[float] = field(default_factory=list)
    trace: dict[str, np.ndarray] = field(default_factory=dict)
    events: list[tuple[float, str]] = field(default_factory=list)  # [s], the fusion's
    #: The node graph's diagnostics at the end (status name -> key values; graph only).
    diagnostics: dict[str, dict[str, str]] = field(default_factory=dict)

    def summary(self) -> dict[str, Any]:
        """The metrics as JSON-ready values (``exo sim --json``)."""
        return {"sensors": list(self.sensors), "compensate": self.compensate,
                "seed": self.seed, "handle_sensor": self.sensor, "joints": list(self.joints),
                "power_exchange": self.power_exchange,
                "actuation_stress": self.actuation_stress, "path_error_m": self.path_error,
                "orientation_error_rad": self.orientation_error,
                "torque_error": self.torque_error, "interaction_rms": self.interaction_rms,
                "hand_force_n": self.hand_force, "simulated_s": self.duration,
                "torque_gain": self.torque_gain,
                "switches": [{"t": t, "event": e} for t, e in self.events]}


class HandleMetrics:
    """The metrics over the moving part (first reach's start to the last's end)."""

    def __init__(self, p: HandlePlant, limits: np.ndarray, record: bool) -> None:
        path = p.path
        self.k0 = int(math.ceil(path.starts[0] / p.dt))
        self.k1 = int(math.floor((path.starts[-1] + path.durations[-1]) / p.dt))
        n = self.k1 - self.k0
        self.power = np.zeros((2, n))  # the F/T's (stack's wrench), the hand's (true)
        self.miss = np.zeros(n)
        self.angle = np.zeros(n)
        self.stress = np.zeros((n, p.n))
        self.error = np.zeros((n, p.n))
        self.gamma = np.zeros((n, p.n))
        self.force = np.zeros(n)
        self.limits = np.asarray(limits, dtype=float)
        self.record = record
        self.trace: dict[str, list[np.ndarray]] = {
            "t": [], "q": [], "x": [], "x_d": [], "gamma_hat": [], "gamma": [],
            "torque": [], "wrench": []} if record else {}

    def add(self, p: HandlePlant, wrench: np.ndarray | None, gamma: np.ndarray | None,
            applied: np.ndarray) -> None:
        """Step k's share: the tared wrench the stack got (None: not read), Γ̂, τ_d."""
        k = p.k
        gamma_hat = np.zeros(p.n) if gamma is None else gamma
        if self.k0 <= k < self.k1:
            i = k - self.k0
            self.power[0, i] = 0.0 if wrench is None else float(wrench @ p.body_twist)
            self.power[1, i] = float(p.body_wrench @ p.body_twist)
            x_d, _ = p.intended()
            self.miss[i] = float(np.linalg.norm(p.x - x_d))
            self.angle[i] = float(np.linalg.norm(pin.log3(p.path.rotation @ p.rotation.T)))
            self.stress[i] = 100.0 * np.abs(applied) / self.limits
            self.error[i] = gamma_hat - p.interaction
            self.gamma[i] = p.interaction
            self.force[i] = float(np.linalg.norm(p.world_wrench[:3]))
        if self.record:
            tr = self.trace
            tr["t"].append(np.array(k * p.dt))
            tr["q"].append(p.q.copy())
            tr["x"].append(p.x.copy())
            tr["x_d"].append(p.intended()[0].copy())
            tr["gamma_hat"].append(np.array(gamma_hat, dtype=float))
            tr["gamma"].append(p.interaction.copy())
            tr["torque"].append(np.array(applied, dtype=float))
            tr["wrench"].append(p.body_wrench.copy())

    def result(self, p: HandlePlant, config: FusionConfig, seed: int,
               events: Sequence[tuple[int, str]] = ()) -> HandleTrialResult:
        n = self.k1 - self.k0
        times = (self.k0 + np.arange(n)) * p.dt
        power = {"hand": mean_power(times, self.power[1])}
        if p.reads_ft:
            power = {p.sensor: mean_power(times, self.power[0]), **power}
        out = HandleTrialResult(
            sensors=tuple(config.sensors), compensate=config.compensate, seed=seed,
            sensor=p.sensor, joints=tuple(p.arm.joint_names), power_exchange=power,
            actuation_stress=self.stress.mean(axis=0).tolist(),
            path_error=float(self.miss.mean()), orientation_error=float(self.angle.mean()),
            torque_error=np.sqrt((self.error ** 2).mean(axis=0)).tolist(),
            interaction_rms=np.sqrt((self.gamma ** 2).mean(axis=0)).tolist(),
            hand_force=float(self.force.mean()), duration=p.k * p.dt,
            events=[(t * 1e-9, e) for t, e in events],
            torque_gain=(((self.error + self.gamma) * self.gamma).sum(axis=0)
                         / np.maximum((self.gamma ** 2).sum(axis=0), 1e-300)).tolist())
        if self.record:
            out.trace = {key: np.array(v) for key, v in self.trace.items()}
        return out


def tare_steps(dt: float, tare_samples: int) -> int:
    """Periods braked at rest before the release (the F/T tared on its last samples)."""
    return max(int(round(TARE_TIME / dt)), tare_samples)


def rest_orientation(arm: ArmKinematics, rest: Sequence[float], frame: int) -> np.ndarray:
    """The handle's orientation (base frame) at the rest posture ``rest`` [rad]: the one
    the hand holds."""
    data = arm.model.createData()
    pin.framesForwardKinematics(arm.model, data, np.asarray(rest, dtype=float))
    return data.oMf[frame].rotation.copy()


def start_posture(arm: ArmKinematics, rest: Sequence[float], frame: int,
                  path: ReachPath) -> np.ndarray:
    """The trial's start: the posture [rad] with the handle at the path's first point in
    its orientation (the hand at rest on it: no force to be tared away), the null space
    pulled toward ``rest`` [rad].

    :raises HandleError: when the point is out of reach inside the limits.
    """
    nominal = np.asarray(rest, dtype=float)
    q, err = PoseIK(arm, frame, nominal).solve(path.waypoints[0], path.rotation, nominal,
                                               iterations=500)
    if err > 1e-6:
        raise HandleError(f"the handle's first point {np.round(path.waypoints[0], 3).tolist()}"
                          f" m is out of reach inside the joint limits (pose error {err:.2e})")
    return q


@dataclass
class HandleSetup:
    """One handle trial before its first period (:func:`handle_setup`): what the fast
    path and the node graph (:mod:`exo_sim.handle_graph`) share."""

    config: FusionConfig
    values: Mapping[str, Mapping[str, Any]]  # per node its parameter values
    arm: ArmKinematics
    plant: HandlePlant
    can: dict[str, Any]  # joint_can's values (the file's over the defaults)
    calibration: Calibration  # the F/T node's counts per N and N·m
    rest: int  # the period of the tare and the release (:func:`tare_steps`)


def handle_setup(config: FusionConfig | str | Path, seed: int,
                 segments: int = DEFAULT_SEGMENTS,
                 values: Mapping[str, Mapping[str, Any]] | None = None,
                 arm: ArmKinematics | None = None) -> HandleSetup:
    """The path, start posture and plant of one handle trial (:func:`run_handle_trial`'s
    parameters; the same checks and errors)."""
    if isinstance(config, (str, Path)):
        values = node_values(config) if values is None else values
        config = load_config(config)
    if values is None or "joint_can" not in values:
        raise HandleError("the handle trial needs the file's joint_can values (the drives' "
                          "units and limits): pass values=node_values(path)")
    arm = arm or ArmKinematics(arm=config.arm)
    sensor = wrench_sensor(arm)
    frame = arm.frame_ids[sensor]
    rotation = rest_orientation(arm, config.rest_posture, frame)
    path = reach_path(rotation, np.random.default_rng([seed, 0]), segments)
    start = start_posture(arm, config.rest_posture, frame, path)
    check_reach(arm, frame, path, start)
    p = HandlePlant(arm, config, path, start, seed)
    can = table_values(CAN_PARAMETERS, values.get("joint_can"))
    ft = table_values(ft_parameters(), {k: v for k, v in values.get("ft", {}).items()
                                        if k in ("counts_per_force", "counts_per_torque",
                                                 "tare_samples")})
    calibration = Calibration(ft["counts_per_force"], ft["counts_per_torque"])
    rest = tare_steps(p.dt, int(ft["tare_samples"]))
    return HandleSetup(config, values, arm, p, can, calibration, rest)


def run_handle_trial(config: FusionConfig | str | Path, seed: int,
                     segments: int = DEFAULT_SEGMENTS, record: bool = False,
                     values: Mapping[str, Mapping[str, Any]] | None = None,
                     arm: ArmKinematics | None = None,
                     hold_until_release: bool = True,
                     drives_up: int = 0) -> HandleTrialResult:
    """One handle trial (fast path): :class:`~exo_bringup.cycle.ControlCycle` on
    :class:`HandlePlant`, one period at a time, as :func:`exo_sim.trial.run_trial`.

    :param config: the fusion contract, or a parameter file (then ``values`` default
        to its nodes', :func:`~exo_bringup.cycle.node_values`).
    :param seed: the path's variation and the sensors' noise and bias.
    :param segments: reaches (1-16; 4 make the loop).
    :param record: keep the time series.
    :param values: per node its parameter values (``joint_can``'s drives, ``pd_bridge``'s
        gains): required with a :class:`FusionConfig`.
    :param arm: the kinematics (default: built from ``config.arm``).
    :param hold_until_release: the cycle only holds the braked arm until the release
        (True: a set without an F/T, which has nothing to tare, would otherwise fuse and
        integrate the admittance on the braked arm for :data:`TARE_TIME`); False: it runs
        as soon as it is ready (:attr:`~exo_bringup.cycle.ControlCycle.ready`: every F/T
        tared) and the drives are up (``drives_up``), as the composed stack does, and so
        the node graph (:mod:`exo_sim.handle_graph`). The two differ only for a set
        without an F/T.
    :param drives_up: the period from which every drive reports Operation Enabled: the
        stack's cycle holds before it (:meth:`ControlCycle.step
        <exo_bringup.cycle.ControlCycle.step>`'s ``released``; the node graph's drives
        are up after :data:`~exo_sim.handle_graph.DRIVES_UP` periods).
    :raises HandleError: for an arm without a wrench sensor, a path out of reach or no
        ``values`` with a FusionConfig; TaskError for ``segments`` out of 1-16.
    """
    s = handle_setup(config, seed, segments, values, arm)
    config, arm, p, rest = s.config, s.arm, s.plant, s.rest
    cycle = ControlCycle.build(config, s.values, arm)
    drives = HandleDrives(cycle.drive, s.can, arm.n_joints, p.dt, p.torque_sensed)
    metrics = HandleMetrics(p, arm.effort_limits, record)
    sensor = p.sensor
    for _ in range(p.steps):
        p.measure()
        if p.k == rest:  # the brakes release on a tared sensor (the cycle holds until then)
            cycle.tare()
            p.released = True
        applied = drives.applied()
        stamp = p.stamp()
        wrench = (cycle.sample(sensor, stamp, rdt_wrench(p.ft_reading, s.calibration))
                  if p.reads_ft else None)
        counts = drives.counts(p.q)
        if p.released or (not hold_until_release and cycle.ready):
            q, dq, effort = drives.feedback(counts, p.torque_readings())
            drives.command(cycle.step(stamp, q, dq, effort, released=p.k >= drives_up))
        else:  # braked: the drives hold (plus g), the cycle starts at the release (a set
            # without an F/T has nothing to tare and would otherwise run braked; the stack
            # does run it: hold_until_release=False)
            q, dq, _ = drives.feedback(counts)
            drives.command(cycle.drive.limit(cycle.pd.hold(q, dq)))
        if p.released:
            metrics.add(p, wrench, cycle.gamma, applied)
        p.advance(applied)
    return metrics.result(p, config, seed, cycle.fusion.fusion.events)
