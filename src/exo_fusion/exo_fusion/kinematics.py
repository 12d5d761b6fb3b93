"""Arm kinematics and the wrench-to-joint-torque map (paper eqs. 1-2).

Wrenches are ``[f; τ]`` (force [N] first, torque [N·m] second), twists
``[v; ω]`` ([m/s], [rad/s]), as in pinocchio and ``geometry_msgs/Wrench``.
The spatial frame is the URDF's ``base_link`` at the intersection of the
shoulder axes (§II-B). A sensor's body wrench F_s^b is the wrench the
operator applies to the exoskeleton at the sensor, in the sensor frame.

Pure module (pinocchio, numpy): no ROS.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pinocchio as pin

from exo_core.names import N_JOINTS, SENSORS, sensor_frame

from .sensors import FusionError


def skew(p: np.ndarray) -> np.ndarray:
    """p̂, the matrix of the cross product p × (·)."""
    return np.array([[0.0, -p[2], p[1]], [p[2], 0.0, -p[0]], [-p[1], p[0], 0.0]])


def wrench_to_spatial(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """Ad_{g⁻¹}ᵀ for g = (R, p), the pose of a body frame in the spatial frame (eq. 1).

    Ad_{g⁻¹}ᵀ = [[R, 0], [p̂ R, R]]: f_sp = R f_b, τ_sp = p × f_sp + R τ_b.
    """
    ad = np.zeros((6, 6))
    ad[:3, :3] = rotation
    ad[3:, 3:] = rotation
    ad[3:, :3] = skew(translation) @ rotation
    return ad


class ArmKinematics:
    """Forward kinematics and Jacobians of one arm, loaded from its URDF.

    :param urdf: path of the URDF; default: the shipped arm of ``side``.
    :param side: ``"right"`` or ``"left"``: the shipped URDF when ``urdf`` is not
        given, and :attr:`side`, which arm it is (the left works in the mirrored half
        of the workspace).
    :raises FusionError: when the model has not 7 revolute joints in a chain
        or lacks one of the sensor frames ``upper_ft``, ``lower_ft``, ``wrist_ft``.
    """

    def __init__(self, urdf: str | Path | None = None, side: str = "right") -> None:
        if urdf is None:
            from exo_description import urdf_path

            urdf = urdf_path(side)
        self.side = side
        self.urdf = Path(urdf)
        self.model = pin.buildModelFromUrdf(str(self.urdf))
        self.data = self.model.createData()
        self._gravity_data = self.model.createData()  # gravity() must not clobber data
        if self.model.nq != N_JOINTS or self.model.nv != N_JOINTS:
            raise FusionError(f"{self.urdf}: expected {N_JOINTS} joints, found {self.model.nq}")
        for j in range(1, N_JOINTS + 1):
            if self.model.parents[j] != j - 1:
                raise FusionError(f"{self.urdf}: joints are not a serial chain")
        self.joint_names: list[str] = list(self.model.names)[1:]
        self.frame_ids: dict[str, int] = {}
        self.sensor_dofs: dict[str, int] = {}
        for sensor in SENSORS:
            frame = sensor_frame(sensor)
            if not self.model.existFrame(frame):
                raise FusionError(f"{self.urdf}: no frame {frame!r}")
            fid = self.model.getFrameId(frame)
            self.frame_ids[sensor] = fid
            # The joints supporting the sensor's link are 1..parentJoint: this
            # is where the structure of H (eq. 6) comes from.
            self.sensor_dofs[sensor] = int(self.model.frames[fid].parentJoint)
        self.frame_names = {sensor: sensor_frame(sensor) for sensor in SENSORS}
        self.lower_limits = np.array(self.model.lowerPositionLimit)
        self.upper_limits = np.array(self.model.upperPositionLimit)
        self.effort_limits = np.array(self.model.effortLimit)
        self.velocity_limits = np.array(self.model.velocityLimit)

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """g(θ) [N·m]: the joint torques that hold the arm's own weight (URDF masses).

        :returns: a buffer of the model (copy to keep).
        """
        return pin.computeGeneralizedGravity(self.model, self._gravity_data, q)

    def frame_id(self, name: str) -> int:
        """Frame index of a sensor (``upper``...) or of any URDF frame name."""
        if name in self.frame_ids:
            return self.frame_ids[name]
        if not self.model.existFrame(name):
            raise FusionError(f"{self.urdf}: no frame {name!r}")
        return self.model.getFrameId(name)

    def forward(self, q: np.ndarray) -> None:
        """Forward kinematics and joint Jacobians at q [rad], kept in ``data``."""
        pin.computeJointJacobians(self.model, self.data, q)
        pin.updateFramePlacements(self.model, self.data)

    def pose(self, name: str) -> pin.SE3:
        """g_s, the pose of a frame in the spatial frame (after :meth:`forward`)."""
        return self.data.oMf[self.frame_id(name)]

    def spatial_jacobian(self, sensor: str) -> np.ndarray:
        """J_s(θ), the spatial manipulator Jacobian of a sensor (eq. 2), shape (6, 7).

        Column i is joint i's twist in the spatial frame; the columns of the
        joints after the sensor's link are zero. Call :meth:`forward` first.
        """
        jac = pin.getFrameJacobian(self.model, self.data, self.frame_id(sensor), pin.WORLD)
        return np.array(jac)

    def spatial_wrench(self, sensor: str, wrench: np.ndarray) -> np.ndarray:
        """F_s^sp = Ad_{g_s⁻¹}ᵀ F_s^b (eq. 1). Call :meth:`forward` first."""
        g = self.pose(sensor)
        return wrench_to_spatial(g.rotation, g.translation) @ np.asarray(wrench, dtype=float)

    def sensor_torque(self, q: np.ndarray, sensor: str, wrench: np.ndarray) -> np.ndarray:
        """Γ_s = J_s(θ)ᵀ Ad_{g_s⁻¹}ᵀ F_s^b (eqs. 1-2) on the joints that move the sensor.

        The literal form of the paper; :meth:`sensor_torques` computes the same
        faster.

        :returns: Γ_s [N·m], shape (n_s,) with n_s = 3, 5, 7 for upper, lower, wrist.
        """
        self.forward(q)
        n = self.sensor_dofs[sensor]
        return (self.spatial_jacobian(sensor).T @ self.spatial_wrench(sensor, wrench))[:n]

    def sensor_torques(self, q: np.ndarray, sensors: Sequence[str],
                       wrenches: Sequence[np.ndarray]) -> np.ndarray:
        """The stacked z of eq. 5 for the active sensors, from their body wrenches.

        :param q: joint angles [rad], shape (7,).
        :param sensors: active sensors, proximal to distal.
        :param wrenches: one body wrench [N, N·m] (6,) per sensor.
        :returns: z [N·m], shape (m,).
        """
        padded = np.zeros((len(sensors), N_JOINTS))
        self.sensor_torques_padded(q, sensors, [np.asarray(w, dtype=float) for w in wrenches],
                                   padded)
        return np.concatenate([padded[i, :self.sensor_dofs[s]] for i, s in enumerate(sensors)])

    def sensor_torques_padded(self, q: np.ndarray, sensors: Sequence[str],
                              wrenches: Sequence[np.ndarray], out: np.ndarray,
                              jacobians: np.ndarray | None = None) -> np.ndarray:
        """Γ_s for each active sensor as a row of 7, in one kinematics pass.

        Computes Γ_s = J_s^bᵀ F_s^b with the body Jacobian J_s^b = Ad_{g_s⁻¹} J_s:
        eqs. 1-2 with the adjoint folded into the Jacobian. The entries of the
        joints after the sensor's link are zero by structure.

        :param wrenches: one body wrench [N, N·m] per sensor, each a float array (6,).
        :param out: buffer of shape (len(sensors), 7), C-contiguous, written in place.
        :param jacobians: if given, a buffer of shape (len(sensors), 6, 7) that receives
            the body Jacobians J_s^b (the state-dependent noise model needs them).
        :returns: ``out``.
        """
        model, data = self.model, self.data
        pin.computeJointJacobians(model, data, q)
        for i, sensor in enumerate(sensors):
            jac = pin.getFrameJacobian(model, data, self.frame_ids[sensor], pin.LOCAL)
            # ndarray.dot is np.dot's product without its dispatch (~0.3 µs a call less).
            wrenches[i].dot(jac, out=out[i])
            if jacobians is not None:
                jacobians[i] = jac
        return out

    def twist(self, q: np.ndarray, dq: np.ndarray, name: str) -> np.ndarray:
        """v_s^sp = J_s(θ) θ̇, the spatial twist of a frame [m/s, rad/s] (for eq. 27)."""
        self.forward(q)
        return self.spatial_jacobian(name) @ np.asarray(dq, dtype=float)

    def power(self, q: np.ndarray, dq: np.ndarray, sensor: str, wrench: np.ndarray) -> float:
        """P_s = ⟨F_s^sp, v_s^sp⟩ [W], the integrand of eq. 27, from a body wrench.

        Equals ⟨Γ_s, θ̇⟩ (the power is the same in every frame).
        """
        gamma = self.sensor_torque(q, sensor, wrench)
        return float(gamma @ np.asarray(dq, dtype=float)[:gamma.size])
