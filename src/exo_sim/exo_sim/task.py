"""The reaching task of the paper's §IV-B and the operator's desired joint path (pure).

Targets: a 3 × 3 grid of markers 15 cm apart on a vertical plane in front
of the shoulder, the top row at shoulder height (where the outstretched arm
is perpendicular to the body). The pointer tip (5 cm beyond the grip)
visits them in a serpentine (8 segments forward), then back (8 segments),
2 s per segment, paced by a metronome.

Deviation from the paper, by necessity: the paper's plane is 75 cm "in
front of the operator" (from the body); our origin is the shoulder joint
centre and the model arm with its pointer reaches about 0.70 m, so the
plane is at ``PLANE_Y`` = 0.55 m from the shoulder, where the whole grid
is inside the URDF joint ranges with a margin.

Each segment follows a minimum-jerk profile in Cartesian space; the joint
path comes from damped-least-squares inverse kinematics of the pointer
position, the arm's redundancy (the swivel angle of the elbow about the
shoulder-wrist line, plus the hand's orientation) resolved by a null-space
pull toward a nominal posture. Trial-to-trial variation (seeded): where the
pointer lands around each marker and the timing of each move within its
metronome beat. The whole task's path is closed: its last landing point is its
first, so a trial ends in the posture it began in and eq. 27's signed mean holds
no spring energy stored in the cuffs between its ends.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from scipy.interpolate import CubicSpline

from exo_fusion.kinematics import ArmKinematics

PLANE_Y = 0.55  # [m] target plane, in front of the shoulder (see module docstring)
SPACING = 0.15  # [m] between markers (paper)
TOP_Z = 0.0  # [m] top row at shoulder height (paper: outstretched arm horizontal)
CENTRE_X = -0.10  # [m] middle column, 10 cm medial of the shoulder (x is lateral)
SEGMENT_TIME = 2.0  # [s] per segment, metronome period (paper)
REST_TIME = 1.5  # [s] at the first marker before the first beat (tare, settle) and after the last
#: Nominal posture [rad] the null space pulls toward: shoulder flexed and
#: slightly abducted, elbow bent, forearm and wrist neutral. It fixes the swivel.
NOMINAL = np.array([0.35, 1.0, 0.3, 0.9, 0.0, -0.1, 0.0])
#: The sagittal plane's reflection (x -> -x): the left arm's half of the workspace (its
#: URDF is the right one mirrored, with anatomical angles).
MIRROR = np.diag([-1.0, 1.0, 1.0])
#: Serpentine through the 3 × 3 grid: (column, row) from top left.
ORDER = ((0, 0), (1, 0), (2, 0), (2, 1), (1, 1), (0, 1), (0, 2), (1, 2), (2, 2))


class TaskError(ValueError):
    """The task cannot be built (a target out of reach, bad timing)."""


def markers(side: str = "right") -> np.ndarray:
    """Marker positions [m] in the arm's base frame, in visiting order, shape (9, 3):
    for the left arm the mirror image (x -> -x; its URDF is the right one mirrored)."""
    grid = np.array([[CENTRE_X + (c - 1) * SPACING, PLANE_Y, TOP_Z - r * SPACING]
                     for c, r in ORDER])
    return grid @ MIRROR if side == "left" else grid


def minimum_jerk(s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Minimum-jerk profile 10s³ − 15s⁴ + 6s⁵ and its first two s-derivatives, s ∈ [0, 1]."""
    s = np.clip(s, 0.0, 1.0)
    return (10 * s**3 - 15 * s**4 + 6 * s**5, 30 * s**2 - 60 * s**3 + 30 * s**4,
            60 * s - 180 * s**2 + 120 * s**3)


@dataclass(frozen=True)
class HandPath:
    """Desired pointer path of one trial: waypoints and per-segment timing."""

    waypoints: np.ndarray  # (17, 3) [m]: forward 9 markers, then back to the first
    starts: np.ndarray  # (16,) [s] start of each move
    durations: np.ndarray  # (16,) [s] duration of each move
    duration: float  # [s] whole trial

    def position(self, t: np.ndarray) -> np.ndarray:
        """Pointer position [m] at times t [s], shape (len(t), 3)."""
        t = np.asarray(t, dtype=float)
        out = np.repeat(self.waypoints[:1], t.size, axis=0)
        for i, (t0, d) in enumerate(zip(self.starts, self.durations)):
            s, _, _ = minimum_jerk((t - t0) / d)
            moving = t >= t0
            out[moving] = self.waypoints[i] + np.outer(s[moving],
                                                       self.waypoints[i + 1] - self.waypoints[i])
        return out


def mirrored(hand: HandPath) -> HandPath:
    """The same path in the other half of the workspace (:data:`MIRROR`), same timing."""
    return HandPath(hand.waypoints @ MIRROR, hand.starts, hand.durations, hand.duration)


def hand_path(rng: np.random.Generator | None = None, landing_sd: float = 0.005,
              timing_sd: float = 0.05, segments: int = 16) -> HandPath:
    """The 16 moves of one trial (or its first ``segments``, for short tests).

    :param rng: source of trial-to-trial variation (None: the ideal path).
    :param landing_sd: s.d. [m] of where the pointer lands around a marker (in the plane).
    :param timing_sd: s.d. [s] of a move's start within its beat (its end stays in the beat).
    """
    forward = markers()
    if not 1 <= segments <= 16:
        raise TaskError(f"segments must be 1-16, not {segments}")
    points = np.vstack([forward, forward[-2::-1]])[:segments + 1]  # 9 forward, 8 back
    if rng is not None:
        offsets = rng.normal(0.0, landing_sd, (points.shape[0], 3))
        offsets[:, 1] = 0.0  # pointer touches the plane
        if segments == 16:  # back at the first marker: the path closes where it began,
            offsets[-1] = offsets[0]  # so no cuff's spring energy is left in eq. 27's mean
        points = points + offsets
    n = points.shape[0] - 1
    beats = REST_TIME + SEGMENT_TIME * np.arange(n)
    if rng is not None:
        jitter = np.clip(rng.normal(0.0, timing_sd, n), -0.2, 0.2)
        starts = beats + np.abs(jitter)  # a late start; the move still ends on the beat
    else:
        starts = beats.copy()
    durations = beats + SEGMENT_TIME - starts
    return HandPath(points, starts, durations, float(beats[-1] + SEGMENT_TIME + REST_TIME))


class InverseKinematics:
    """Damped-least-squares IK of the pointer tip's position with a null-space posture pull.

    :param arm: the arm's kinematics (the operator's arm has the exoskeleton's joints).
    :param nominal: posture [rad] the null space pulls toward (sets the swivel).
    """

    def __init__(self, arm: ArmKinematics, nominal: np.ndarray = NOMINAL,
                 damping: float = 1e-3, null_gain: float = 0.2) -> None:
        self.model = arm.model
        self.data = self.model.createData()
        self.frame = self.model.getFrameId("pointer_tip")
        self.lower, self.upper = arm.lower_limits, arm.upper_limits
        self.nominal = np.asarray(nominal, dtype=float)
        self.damping, self.null_gain = damping, null_gain

    def solve(self, target: np.ndarray, q0: np.ndarray, iterations: int = 50,
              tolerance: float = 1e-4) -> np.ndarray:
        """Joint angles [rad] that put the pointer tip at ``target`` [m].

        :raises TaskError: when the target is not reached to ``tolerance`` [m]
            inside the joint limits.
        """
        q = np.clip(np.asarray(q0, dtype=float), self.lower, self.upper)
        model, data = self.model, self.data
        for _ in range(iterations):
            pin.computeJointJacobians(model, data, q)
            pin.updateFramePlacements(model, data)
            error = target - data.oMf[self.frame].translation
            if np.linalg.norm(error) < tolerance:
                return q
            jac = pin.getFrameJacobian(model, data, self.frame, pin.LOCAL_WORLD_ALIGNED)[:3]
            jjt = jac @ jac.T + self.damping * np.eye(3)
            pinv = jac.T @ np.linalg.solve(jjt, np.eye(3))
            step = pinv @ error + (np.eye(7) - pinv @ jac) @ (self.null_gain * (self.nominal - q))
            q = np.clip(q + step, self.lower, self.upper)
        pin.framesForwardKinematics(model, data, q)
        miss = float(np.linalg.norm(target - data.oMf[self.frame].translation))
        if miss > 1e-3:  # 1 mm: the operator's own pointing is far coarser
            raise TaskError(f"target {np.round(target, 3).tolist()} m not reached "
                            f"({miss * 1e3:.1f} mm off inside the joint limits)")
        return q


def centre_posture(arm: ArmKinematics) -> np.ndarray:
    """The posture [rad] at the grid's centre marker (IK from :data:`NOMINAL`): the
    shipped files' rest posture and ``exo tune``'s default posture."""
    return InverseKinematics(arm).solve(markers(arm.side)[4], NOMINAL, iterations=500)


def marker_postures(arm: ArmKinematics) -> np.ndarray:
    """The postures [rad] at the nine markers (IK along the grid's order from
    :data:`NOMINAL`): the task's representative postures, shape (9, 7)."""
    ik = InverseKinematics(arm)
    q = NOMINAL.copy()
    out = []
    for point in markers(arm.side):
        q = ik.solve(point, q, iterations=500)
        out.append(q)
    return np.array(out)


def ideal_postures(arm: ArmKinematics, rate: float = 10.0) -> tuple[np.ndarray, np.ndarray]:
    """(times [s], postures [rad]) of the ideal trial path (no landing or timing noise)
    sampled at ``rate`` [Hz]."""
    hand = hand_path(None)
    path = joint_path(arm, mirrored(hand) if arm.side == "left" else hand)
    t = np.arange(0.0, path.hand.duration, 1.0 / rate)
    return t, path(t)[0]


@dataclass(frozen=True)
class JointPath:
    """The operator's desired joint trajectory q_d(t) [rad] and its derivative [rad/s]."""

    hand: HandPath
    spline: CubicSpline

    def __call__(self, t: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.spline(t), self.spline(t, 1)


def joint_path(arm: ArmKinematics, hand: HandPath, rate: float = 50.0) -> JointPath:
    """IK of the hand path sampled at ``rate`` [Hz], as a C² cubic spline.

    :raises TaskError: when a sample is out of reach.
    """
    t = np.arange(0.0, hand.duration + 0.5 / rate, 1.0 / rate)
    ik = InverseKinematics(arm)
    q = ik.solve(hand.waypoints[0], NOMINAL, iterations=500)
    samples = np.empty((t.size, 7))
    for i, p in enumerate(hand.position(t)):
        q = ik.solve(p, q)
        samples[i] = q
    return JointPath(hand, CubicSpline(t, samples, axis=0))
