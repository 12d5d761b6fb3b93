"""The shipped URDFs: up to date, loadable, mirrored, with the documented signs."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from exo_description import urdf_path
from exo_description.generate import JOINTS, build_urdf


@pytest.mark.parametrize("side", ["right", "left"])
def test_shipped_urdf_is_the_generator_output(side):
    assert urdf_path(side).read_text() == build_urdf(side), \
        "regenerate with: python -m exo_description.generate"


def test_unknown_side_is_refused():
    with pytest.raises(ValueError, match="side"):
        urdf_path("middle")


@pytest.mark.parametrize("side", ["right", "left"])
def test_model_has_seven_joints_limits_and_sensor_frames(side):
    model = pin.buildModelFromUrdf(str(urdf_path(side)))
    assert model.nq == 7
    assert list(model.names)[1:] == [j.name for j in JOINTS]
    np.testing.assert_allclose(np.degrees(model.lowerPositionLimit), [j.lower_deg for j in JOINTS],
                               atol=1e-4)
    np.testing.assert_allclose(np.degrees(model.upperPositionLimit), [j.upper_deg for j in JOINTS],
                               atol=1e-4)
    for frame in ("upper_ft", "lower_ft", "wrist_ft", "pointer_tip"):
        assert model.existFrame(frame)
    # Published link masses (docs/reference/exo-ul8-geometry.md); the first inertia is the world's.
    np.testing.assert_allclose([i.mass for i in model.inertias[1:]], [j.mass for j in JOINTS])


def _positions(side: str, q: np.ndarray) -> dict[str, np.ndarray]:
    model = pin.buildModelFromUrdf(str(urdf_path(side)))
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    return {f.name: data.oMf[i].copy() for i, f in enumerate(model.frames)}


def test_left_arm_is_the_mirror_of_the_right(rng):
    mirror = np.diag([-1.0, 1.0, 1.0])
    for _ in range(20):
        q = rng.uniform(-0.5, 1.0, 7)
        right, left = _positions("right", q), _positions("left", q)
        for name in ("upper_ft", "lower_ft", "wrist_ft", "pointer_tip"):
            np.testing.assert_allclose(left[name].translation, mirror @ right[name].translation,
                                       atol=1e-12)
            # Mirrored sensor frames keep their z axis mirrored (x flipped for handedness).
            np.testing.assert_allclose(left[name].rotation[:, 2],
                                       mirror @ right[name].rotation[:, 2], atol=1e-12)
            assert np.linalg.det(left[name].rotation) == pytest.approx(1.0)


def _hand_motion(joint: int, q0: np.ndarray | None = None) -> np.ndarray:
    """Displacement of the pointer tip [m] for +0.05 rad on one joint (right arm)."""
    q = np.zeros(7) if q0 is None else q0.copy()
    before = _positions("right", q)["pointer_tip"].translation
    q[joint] += 0.05
    return _positions("right", q)["pointer_tip"].translation - before


def test_positive_directions_are_the_documented_anatomical_motions():
    # World: x lateral (right), y anterior, z up; arm hanging at q = 0.
    assert _hand_motion(0)[0] > 0.01  # J1 abduction: hand moves laterally
    assert _hand_motion(1)[1] > 0.01  # J2 flexion: hand moves forward
    assert _hand_motion(3)[1] > 0.01  # J4 elbow flexion: forearm swings forward
    bent = np.array([0, 0, 0, np.pi / 2, 0, 0, 0])
    assert _hand_motion(2, bent)[0] < -0.01  # J3 internal rotation: forearm swings medially
    assert _hand_motion(6)[1] > 0.002  # J7 radial deviation: hand toward the thumb (forward)
    assert _hand_motion(5)[0] > 0.002  # J6 extension: hand toward the back of the hand (lateral)
    # J5 pronation (right arm, elbow at 90°, forearm forward, thumb up): the thumb turns
    # medially. With the hand deviated radially (toward the thumb) the pointer follows it.
    bent_radial = np.array([0, 0, 0, np.pi / 2, 0, 0, 0.5])
    assert _hand_motion(4, bent_radial)[0] < -0.002


def test_shoulder_axes_are_oblique_as_documented():
    """J1 and J2 are not anatomical axes: at q = 0 each moves the hand forward and sideways."""
    j1, j2 = _hand_motion(0), _hand_motion(1)
    assert j1[0] > 0.01 and j1[1] > 0.01  # abduction with forward flexion
    assert j2[0] < -0.01 and j2[1] > 0.01  # flexion with horizontal adduction
