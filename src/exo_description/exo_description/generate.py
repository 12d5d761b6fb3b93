"""Generate the URDF of an EXO-UL8-class arm (right arm and its mirror).

The shipped files ``urdf/exo_ul8_right.urdf`` and ``urdf/exo_ul8_left.urdf``
are the output of this module; a test checks that they are up to date.
Regenerate them with ``python -m exo_description.generate``.

Where the numbers come from
---------------------------
* Joint axes, joint origins, joint ranges and link masses: a public MuJoCo
  description of the EXO-UL8 made in the Rosen lab, as collected in
  ``docs/reference/exo-ul8-geometry.md`` (marked *unverified* there). Axes are
  given in the world frame with the right arm hanging along -z; they are
  normalised here (the published J1 axis has norm 0.9998).
* World frame: origin at the intersection of the shoulder axes (the paper's
  spatial frame, §II-B), x lateral (to the right for the right arm),
  y anterior (forward), z up. All link frames are parallel to the world frame
  at the zero configuration, so the URDF joint axes are the world axes.
* Sensor frames (assumptions, documented because no drawing is public): the
  upper-arm cuff sensor halfway down the upper arm, the forearm (lower) cuff
  sensor 12.5 cm proximal of the wrist sensor (the paper, §IV-C), the wrist
  sensor at the grip handle 7 cm distal of the wrist axes. The cuff sensors
  sit on the lateral side of the limb (where the exoskeleton links run) with
  their z axis pointing at the limb axis; the wrist sensor's z axis points
  distally along the hand.
* Link inertias: the published masses with the inertia of a uniform solid
  cylinder or box of the link's rough size (assumption); centres of mass at
  the middle of each segment. Effort and velocity limits are plausible drive
  limits for a rehabilitation exoskeleton (assumption), used for clamping.

Sign conventions (right arm, positive joint angle): J1 abduction, J2 flexion,
J3 internal rotation, J4 elbow flexion, J5 pronation, J6 wrist extension,
J7 radial deviation. J1 and J2 are oblique, as on the EXO-UL8 (their axes
keep the shoulder singularity out of the workspace): at the zero posture +J1
moves the hand laterally *and* forward, +J2 forward *and* medially. The names
are the paper's (Fig. 1b); Table I's limits are applied to them as named. The left arm is the mirror image through the sagittal
plane (x -> -x) with the axes flipped so that a positive angle means the same
anatomical motion on both arms.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

#: Mirror through the sagittal plane (x -> -x).
_MIRROR = np.diag([-1.0, 1.0, 1.0])


@dataclass(frozen=True)
class JointSpec:
    """One revolute joint and the link it moves (all in the world frame, zero pose)."""

    name: str
    axis: tuple[float, float, float]
    origin_z: float  # [m] joint origin on the world z axis
    lower_deg: float
    upper_deg: float
    effort: float  # [N·m] drive limit (assumption)
    velocity: float  # [rad/s] drive limit (assumption)
    link: str
    mass: float  # [kg]
    com: tuple[float, float, float]  # [m] centre of mass, world, zero pose
    size: tuple[float, float, float]  # [m] box (or cylinder r, r, length) for the inertia
    cylinder: bool


@dataclass(frozen=True)
class FrameSpec:
    """A fixed frame (sensor, tool) attached to a link."""

    name: str
    link: str
    xyz: tuple[float, float, float]  # [m] world position, zero pose
    rpy: tuple[float, float, float]  # [rad] orientation w.r.t. the world, zero pose


UPPER_ARM_LENGTH = 0.3023  # [m] shoulder to elbow axis (J3/J4 origin)
WRIST_Z = -0.5799  # [m] J5/J6 origin

JOINTS: tuple[JointSpec, ...] = (
    JointSpec("shoulder_abduction", (0.707, -0.521, -0.478), 0.0, 0.0, 90.0, 60.0, 2.0,
              "shoulder_abduction_link", 13.86, (0.0, -0.08, 0.08), (0.20, 0.20, 0.20), False),
    JointSpec("shoulder_flexion", (0.593, 0.805, 0.0), 0.0, -10.0, 70.0, 60.0, 2.0,
              "shoulder_flexion_link", 1.90, (0.05, 0.0, -0.05), (0.10, 0.10, 0.10), False),
    JointSpec("shoulder_rotation", (0.0, 0.0, 1.0), -UPPER_ARM_LENGTH, -10.0, 85.0, 40.0, 2.0,
              "upper_arm_link", 7.75, (0.04, 0.0, -0.151), (0.05, 0.05, 0.30), True),
    JointSpec("elbow_flexion", (1.0, 0.0, 0.0), -UPPER_ARM_LENGTH, 0.0, 90.0, 40.0, 2.0,
              "forearm_link", 1.30, (0.04, 0.0, -0.40), (0.03, 0.03, 0.20), True),
    JointSpec("forearm_pronation", (0.0, 0.0, 1.0), WRIST_Z, -25.0, 30.0, 15.0, 3.0,
              "forearm_ring_link", 2.22, (0.03, 0.0, -0.50), (0.045, 0.045, 0.15), True),
    JointSpec("wrist_flexion", (0.0, -1.0, 0.0), WRIST_Z, -30.0, 10.0, 10.0, 3.0,
              "wrist_link", 0.98, (0.0, 0.0, -0.60), (0.08, 0.08, 0.06), False),
    JointSpec("wrist_deviation", (1.0, 0.0, 0.0), -0.5800, -30.0, 30.0, 10.0, 3.0,
              "gripper_link", 0.86, (0.0, 0.0, -0.64), (0.08, 0.06, 0.10), False),
)

FRAMES: tuple[FrameSpec, ...] = (
    FrameSpec("upper_ft", "upper_arm_link", (0.06, 0.0, -0.15), (0.0, -math.pi / 2, 0.0)),
    FrameSpec("lower_ft", "forearm_ring_link", (0.05, 0.0, -0.525), (0.0, -math.pi / 2, 0.0)),
    FrameSpec("wrist_ft", "gripper_link", (0.0, 0.0, -0.65), (math.pi, 0.0, 0.0)),
    # 5 cm rubber pointer beyond the grip (paper §IV-B).
    FrameSpec("pointer_tip", "gripper_link", (0.0, 0.0, -0.70), (math.pi, 0.0, 0.0)),
)


def _rpy_to_matrix(rpy: tuple[float, float, float]) -> np.ndarray:
    r, p, y = rpy
    rx = np.array([[1, 0, 0], [0, math.cos(r), -math.sin(r)], [0, math.sin(r), math.cos(r)]])
    ry = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
    rz = np.array([[math.cos(y), -math.sin(y), 0], [math.sin(y), math.cos(y), 0], [0, 0, 1]])
    return rz @ ry @ rx


def _matrix_to_rpy(rot: np.ndarray) -> tuple[float, float, float]:
    pitch = math.asin(-max(-1.0, min(1.0, rot[2, 0])))
    if abs(math.cos(pitch)) > 1e-9:
        roll = math.atan2(rot[2, 1], rot[2, 2])
        yaw = math.atan2(rot[1, 0], rot[0, 0])
    else:  # gimbal lock: put everything in roll
        roll = math.atan2(-rot[1, 2], rot[1, 1])
        yaw = 0.0
    return roll, pitch, yaw


def _inertia(mass: float, size: tuple[float, float, float], cylinder: bool) -> np.ndarray:
    """Inertia about the centre of mass [kg·m²], aligned with the world axes."""
    a, b, c = size
    if cylinder:  # radius a, length c along z
        ixx = mass * (3 * a * a + c * c) / 12
        return np.diag([ixx, ixx, mass * a * a / 2])
    return np.diag([mass * (b * b + c * c) / 12, mass * (a * a + c * c) / 12,
                    mass * (a * a + b * b) / 12])


def _fmt(values: np.ndarray | tuple[float, ...]) -> str:
    return " ".join(f"{float(v):.9g}" for v in values)


def build_urdf(side: str = "right") -> str:
    """Return the URDF text for one arm.

    :param side: ``"right"`` or ``"left"`` (the mirror image).
    :raises ValueError: for another side.
    """
    if side not in ("right", "left"):
        raise ValueError(f"side must be 'right' or 'left', not {side!r}")
    mirror = _MIRROR if side == "left" else np.eye(3)
    # A reflection M turns a rotation about a into one about -M a (det M = -1),
    # so the mirrored joint rotates by the same angle about -M a.
    axis_sign = -1.0 if side == "left" else 1.0

    lines = [
        '<?xml version="1.0"?>',
        f"<!-- Generated by exo_description.generate ({side} arm); do not edit by hand. -->",
        f'<robot name="exo_ul8_{side}">',
        '  <link name="base_link"/>',
    ]
    parent, parent_origin = "base_link", np.zeros(3)
    for j in JOINTS:
        origin = mirror @ np.array([0.0, 0.0, j.origin_z])
        axis = np.asarray(j.axis, dtype=float)
        axis = axis_sign * (mirror @ (axis / np.linalg.norm(axis)))
        com = mirror @ np.asarray(j.com) - origin
        inertia = mirror @ _inertia(j.mass, j.size, j.cylinder) @ mirror
        lines += [
            f'  <joint name="{j.name}" type="revolute">',
            f'    <parent link="{parent}"/>',
            f'    <child link="{j.link}"/>',
            f'    <origin xyz="{_fmt(origin - parent_origin)}" rpy="0 0 0"/>',
            f'    <axis xyz="{_fmt(axis)}"/>',
            f'    <limit lower="{math.radians(j.lower_deg):.9g}" upper="{math.radians(j.upper_deg):.9g}"'
            f' effort="{j.effort:g}" velocity="{j.velocity:g}"/>',
            "  </joint>",
            f'  <link name="{j.link}">',
            "    <inertial>",
            f'      <origin xyz="{_fmt(com)}" rpy="0 0 0"/>',
            f'      <mass value="{j.mass:g}"/>',
            f'      <inertia ixx="{inertia[0, 0]:.6g}" ixy="{inertia[0, 1]:.6g}" ixz="{inertia[0, 2]:.6g}"'
            f' iyy="{inertia[1, 1]:.6g}" iyz="{inertia[1, 2]:.6g}" izz="{inertia[2, 2]:.6g}"/>',
            "    </inertial>",
            "  </link>",
        ]
        parent, parent_origin = j.link, origin
    link_origin = {j.link: mirror @ np.array([0.0, 0.0, j.origin_z]) for j in JOINTS}
    for f in FRAMES:
        # M R M: the mirrored axes with x flipped, so the frame stays right-handed.
        rot = mirror @ _rpy_to_matrix(f.rpy) @ mirror
        xyz = mirror @ np.asarray(f.xyz) - link_origin[f.link]
        lines += [
            f'  <joint name="{f.name}_joint" type="fixed">',
            f'    <parent link="{f.link}"/>',
            f'    <child link="{f.name}"/>',
            f'    <origin xyz="{_fmt(xyz)}" rpy="{_fmt(_matrix_to_rpy(rot))}"/>',
            "  </joint>",
            f'  <link name="{f.name}"/>',
        ]
    lines.append("</robot>")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    """Write both URDFs into the package's ``urdf/`` folder (or the given folder)."""
    args = sys.argv[1:] if argv is None else argv
    out = Path(args[0]) if args else Path(__file__).resolve().parent / "urdf"
    out.mkdir(parents=True, exist_ok=True)
    for side in ("right", "left"):
        (out / f"exo_ul8_{side}.urdf").write_text(build_urdf(side))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
