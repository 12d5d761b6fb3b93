"""One trial of the experiment, the fast path: the stack's step logic without the middleware.

Each 1 ms cycle does what the node graph does, with the same pure classes
the nodes wrap, in the graph's order:

1. the drives report joint positions and velocities in encoder counts
   (:class:`~exo_drivers.cia402.JointScaling`, as ``joint_can`` decodes them);
2. the Mini40s read the cuff wrenches (bias, noise, resolution), tared at
   rest before the task, as ``ft_<sensor>`` would after ``~/tare``;
3. ``fusion``: :meth:`ArmKinematics.sensor_torques_padded` (eqs. 1-2) and
   :meth:`KalmanFusion.update_padded` (eqs. 8-14);
4. ``admittance``: :meth:`FirstOrderAdmittance.step` (eq. 16) and
   :func:`limit_reference` (joint and velocity limits);
5. ``pd_bridge``: :meth:`PDController.torque` plus the gravity feed-forward,
   saturated, then quantised to the drives' ‰ of rated torque;
6. the plant advances one period: exoskeleton under its motor torques,
   operator under its own torques and the cuff reactions.

The operator's desired posture follows :mod:`exo_sim.task`; the trial's
metrics are eqs. 27-28 over the moving part of the task.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pinocchio as pin

from exo_admittance.admittance import FirstOrderAdmittance, limit_reference
from exo_admittance.pd import DEFAULT_DAMPING, DEFAULT_STIFFNESS, PDController
from exo_drivers.cia402 import JointScaling
from exo_drivers.joint_can_node import PARAMETERS as CAN_PARAMETERS
from exo_fusion.kalman import KalmanFusion
from exo_fusion.kinematics import ArmKinematics
from exo_fusion.metrics import actuation_stress, mean_power
from exo_fusion.params import FusionConfig
from exo_fusion.sensors import SENSOR_NAMES

from . import plant
from .task import JointPath, hand_path, joint_path

TARE_TIME = 0.5  # [s] at rest, controller holding, before the admittance starts


@dataclass
class TrialResult:
    """Metrics of one trial (and, when recorded, its time series)."""

    sensors: tuple[str, ...]
    compensate: bool
    seed: int
    power_exchange: dict[str, float]  # eq. 27 per active sensor [W]
    actuation_stress: list[float]  # eq. 28 per joint, mean over the task [%]
    duration: float  # [s] simulated
    path_error: float  # [m] mean distance of the operator's pointer from the intended path
    saturation: float  # share of the task's periods with an operator joint at its Table I limit
    trace: dict[str, np.ndarray] = field(default_factory=dict)

    def summary(self) -> dict[str, Any]:
        return {"sensors": list(self.sensors), "compensate": self.compensate, "seed": self.seed,
                "power_exchange": self.power_exchange,
                "actuation_stress": self.actuation_stress, "simulated_s": self.duration,
                "path_error_m": self.path_error, "operator_saturation": self.saturation}


class Models:
    """The arm models, built once per process and shared by trials."""

    def __init__(self, side: str = "right") -> None:
        self.arm = ArmKinematics(side=side)
        self.exo = plant.exo_model(self.arm)
        self.human = plant.human_model(self.arm)
        self._paths: dict[tuple[int, int], JointPath] = {}

    def path(self, seed: int, segments: int = 16) -> JointPath:
        """The operator's intent of trial ``seed`` (the same in every configuration)."""
        key = (seed, segments)
        if key not in self._paths:
            self._paths[key] = joint_path(self.arm, hand_path(np.random.default_rng(seed),
                                                              segments=segments))
        return self._paths[key]


def _scalings() -> list[JointScaling]:
    p = {k: CAN_PARAMETERS[k][0] for k in ("counts_per_rad", "rated_torque", "gear_ratio",
                                            "direction", "offset")}
    return [JointScaling(p["counts_per_rad"][j], p["rated_torque"][j], p["gear_ratio"][j],
                         int(p["direction"][j]), p["offset"][j]) for j in range(7)]


def run_trial(models: Models, config: FusionConfig, seed: int, record: bool = False,
              segments: int = 16) -> TrialResult:
    """Simulate one trial of the task with ``config``'s sensors and filter.

    :param seed: the trial's seed: the operator's path variation, the sensors'
        noise and bias (the same seed gives the same trial in every configuration).
    :param record: keep the time series (for the report's figures).
    :param segments: moves of the task (16 in the paper; fewer for short tests).
    """
    arm, exo, human = models.arm, models.exo, models.human
    path = models.path(seed, segments)
    rng = np.random.default_rng([seed, 1])  # sensor noise, independent of the path
    dt = config.sample_period
    steps = int(round(path.hand.duration / dt))
    sensors = config.sensors
    exo_data, human_data = exo.createData(), human.createData()
    human_gravity_data = human.createData()
    cuffs = {s: plant.Cuff(exo, human, arm.frame_names[s], plant.CUFFS[s]) for s in sensors}
    ft = {s: plant.ForceSensor(rng, rng.uniform(1.2, 2.2), rng.normal(0.0, 1.0, 6)
                               * np.array([0.5, 0.5, 1.0, 0.02, 0.02, 0.02]))
          for s in SENSOR_NAMES}  # every box exists; only the attached ones are read
    scalings = _scalings()
    rad_per_count = np.array([s.rad_per_count for s in scalings])
    nm_per_permille = np.array([s.nm_per_permille for s in scalings])
    model, _, _ = config.build()
    fusion = KalmanFusion(model, config.filter)  # type: ignore[arg-type]
    admittance = FirstOrderAdmittance(config.time_constant, config.gain, dt)
    max_step = arm.velocity_limits * dt
    pd = PDController(DEFAULT_STIFFNESS, DEFAULT_DAMPING, arm.effort_limits)
    operator = plant.Operator(dt)
    q_e, _ = path(0.0)
    q_e = np.array(q_e)
    v_e = np.zeros(7)
    q_h, v_h = q_e.copy(), np.zeros(7)
    hold = q_e.copy()
    previous = q_e.copy()
    padded = np.zeros((len(sensors), 7))
    readings = [np.zeros(6) for _ in sensors]
    tare = {s: np.zeros(6) for s in sensors}
    tare_steps = int(round(TARE_TIME / dt))
    fext = pin.StdVec_Force()
    for _ in range(human.njoints):
        fext.append(pin.Force.Zero())
    start, end = path.hand.starts[0], path.hand.starts[-1] + path.hand.durations[-1]
    k0, k1 = int(math.ceil(start / dt)), int(math.floor(end / dt))
    n_task = k1 - k0
    power = np.zeros((len(sensors), n_task))
    stress = np.zeros(7)
    path_error, saturated = 0.0, 0
    intended = path.hand.position((k0 + np.arange(max(n_task, 0))) * dt)
    frame_ids = [exo.getFrameId(arm.frame_names[s]) for s in sensors]
    trace: dict[str, list[np.ndarray]] = {} if not record else {
        "t": [], "gamma_hat": [], "gamma_sensors": [], "pointer_exo": [], "pointer_human": []}
    pointer_exo, pointer_human = exo.getFrameId("pointer_tip"), human.getFrameId("pointer_tip")
    q_d_all, dq_d_all = path(np.arange(steps) * dt)
    for k in range(steps):
        t = k * dt
        # --- plant outputs: kinematics of both arms, cuff wrenches
        pin.forwardKinematics(exo, exo_data, q_e, v_e)
        pin.updateFramePlacements(exo, exo_data)
        pin.forwardKinematics(human, human_data, q_h, v_h)
        pin.updateFramePlacements(human, human_data)
        for j in range(human.njoints):
            fext[j] = pin.Force.Zero()
        for i, s in enumerate(sensors):
            w = cuffs[s].wrench(exo_data, human_data, exo, human)
            f = cuffs[s].human_force(exo_data, human_data, w)
            fext[cuffs[s].human_joint] = fext[cuffs[s].human_joint] + f
            readings[i] = ft[s].read(w)
        # --- drivers: encoder counts (joint_can), tared wrenches (ft_<sensor>)
        q_m = np.round(q_e / rad_per_count) * rad_per_count
        v_m = np.round(v_e / rad_per_count) * rad_per_count
        if k < tare_steps:  # tare at rest; the PD bridge holds the start posture
            for i, s in enumerate(sensors):
                tare[s] += readings[i] / tare_steps
            torque = pd.torque(hold, np.zeros(7), q_m, v_m)
            if k == tare_steps - 1:
                admittance.reset(q_m)  # the admittance node starts from the measured posture
                previous[:] = q_m
        else:
            wrenches = [readings[i] - tare[s] for i, s in enumerate(sensors)]
            arm.sensor_torques_padded(q_m, sensors, wrenches, padded)  # eqs. 1-2
            gamma = fusion.update_padded(padded)  # eqs. 8-14
            reference = admittance.step(gamma)  # eq. 16
            limit_reference(reference, previous, arm.lower_limits, arm.upper_limits, max_step)
            previous[:] = reference
            torque = pd.torque(reference, admittance.velocity, q_m, v_m)
            if k0 <= k < k1:
                i_task = k - k0
                for i, fid in enumerate(frame_ids):  # eq. 27 integrand, in the sensor frame
                    twist = pin.getFrameVelocity(exo, exo_data, fid, pin.LOCAL).vector
                    power[i, i_task] = float(wrenches[i] @ twist)
                stress += actuation_stress(gamma)  # eq. 28
                path_error += float(np.linalg.norm(
                    human_data.oMf[pointer_human].translation - intended[i_task]))
                saturated += operator.saturated
            if record:
                trace["t"].append(t)
                trace["gamma_hat"].append(gamma.copy())
                trace["gamma_sensors"].append(padded.copy())
                trace["pointer_exo"].append(exo_data.oMf[pointer_exo].translation.copy())
                trace["pointer_human"].append(human_data.oMf[pointer_human].translation.copy())
        torque = np.clip(torque + arm.gravity(q_m), -pd.torque_limit, pd.torque_limit)
        torque = np.round(torque / nm_per_permille) * nm_per_permille  # RPDO target torque [‰]
        # --- plant: one period
        a_e = pin.aba(exo, exo_data, q_e, v_e, torque - plant.friction(v_e))
        g_h = pin.computeGeneralizedGravity(human, human_gravity_data, q_h)
        tau_h = operator.torque(q_h, v_h, q_d_all[k], dq_d_all[k], g_h)
        a_h = pin.aba(human, human_data, q_h, v_h, tau_h, fext)
        v_e = v_e + dt * a_e
        q_e = np.clip(q_e + dt * v_e, arm.lower_limits, arm.upper_limits)
        v_h = v_h + dt * a_h
        q_h = q_h + dt * v_h
    times = (k0 + np.arange(n_task)) * dt
    result = TrialResult(
        sensors=sensors, compensate=config.compensate, seed=seed,
        power_exchange={s: mean_power(times, power[i]) for i, s in enumerate(sensors)},
        actuation_stress=(stress / n_task).tolist(), duration=steps * dt,
        path_error=path_error / n_task, saturation=saturated / n_task)
    if record:
        result.trace = {k: np.array(v) for k, v in trace.items()}
    return result
