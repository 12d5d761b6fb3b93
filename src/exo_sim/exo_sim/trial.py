"""One trial of the experiment, and its fast path: the stack's cycle logic without the middleware.

A trial: the operator rests at the first marker while the exoskeleton's
brakes hold it and the F/T nodes stream; ``~/tare`` then removes the
sensors' bias, the brakes release and the control loop runs at 1 kHz
through the task (:mod:`exo_sim.task`). The metrics are eqs. 27-28 over
its moving part.

:class:`FastStack` does per SYNC what the node graph does (and
:mod:`exo_sim.graph` checks that it gives the same outputs), with the same
pure classes the nodes wrap, in the graph's order and with its delays:

1. the drives apply the target torque of the last RPDO (synchronous PDOs)
   and report positions and velocities in encoder counts
   (:class:`~exo_drivers.cia402.JointScaling`, as ``joint_can`` decodes them);
2. the Mini40 readings (bias, noise, resolution), minus the tare;
3. ``fusion``: :meth:`ArmKinematics.sensor_torques_padded` (eqs. 1-2) and
   :meth:`KalmanFusion.update_padded` (eqs. 8-14);
4. ``admittance``: :meth:`FirstOrderAdmittance.step` (eq. 16) and
   :func:`limit_reference` (joint and velocity limits);
5. ``pd_bridge``: :meth:`PDController.torque` on that reference and joint
   state, plus the gravity feed-forward, saturated; ``joint_can`` clips it
   and sends it in ‰ of the rated torque for the next SYNC;
6. the plant advances one period.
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
    """The arm models, built once per process and shared by trials.

    :param operator_strength: the operator's torque limits as a multiple of Table I.
    """

    def __init__(self, side: str = "right", operator_strength: float = 1.0) -> None:
        self.arm = ArmKinematics(side=side)
        self.exo = plant.exo_model(self.arm)
        self.human = plant.human_model(self.arm)
        self.operator_strength = operator_strength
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


SCALINGS = _scalings()
TARE_SAMPLES = 100  # ft_sensor_node's default tare_samples
#: The drives' torque limit [N·m] as joint_can clips commands (its torque_limit parameter).
CAN_TORQUE_LIMIT = np.array(CAN_PARAMETERS["torque_limit"][0], dtype=float)


class Plant:
    """Exoskeleton, operator, cuffs and Mini40s of one trial, advanced one period at a time.

    Until :attr:`released` the exoskeleton's brakes hold it (the drives are not
    yet enabled): the operator rests at the start posture and the sensors are tared.
    """

    def __init__(self, models: Models, config: FusionConfig, seed: int, segments: int) -> None:
        arm, exo, human = models.arm, models.exo, models.human
        self.arm, self.exo, self.human = arm, exo, human
        self.path = models.path(seed, segments)
        rng = np.random.default_rng([seed, 1])  # sensor noise, independent of the path
        self.dt = config.sample_period
        self.steps = int(round(self.path.hand.duration / self.dt))
        self.sensors = config.sensors
        self.exo_data, self.human_data = exo.createData(), human.createData()
        self._human_gravity = human.createData()
        # Cuffs of the sensors in use; the others are detached (paper §IV-B).
        self.cuffs = {s: plant.Cuff(exo, human, arm.frame_names[s], plant.CUFFS[s])
                      for s in self.sensors}
        noise = {s: (rng.uniform(1.2, 2.2), rng.normal(0.0, 1.0, 6)
                     * np.array([0.5, 0.5, 1.0, 0.02, 0.02, 0.02])) for s in SENSOR_NAMES}
        self.ft = {s: plant.ForceSensor(rng, *noise[s]) for s in self.sensors}
        self.operator = plant.Operator(self.dt, strength=models.operator_strength)
        q0, _ = self.path(0.0)
        self.q_e, self.v_e = np.array(q0), np.zeros(7)
        self.q_h, self.v_h = np.array(q0), np.zeros(7)
        self.k = 0
        self.released = False
        self.readings = {s: np.zeros(6) for s in self.sensors}
        self._fext = pin.StdVec_Force()
        for _ in range(human.njoints):
            self._fext.append(pin.Force.Zero())
        self._q_d, self._dq_d = self.path(np.arange(self.steps + 1) * self.dt)
        self.pointer_exo = exo.getFrameId("pointer_tip")
        self.pointer_human = human.getFrameId("pointer_tip")
        self.sensor_frames = {s: exo.getFrameId(arm.frame_names[s]) for s in self.sensors}

    def measure(self) -> None:
        """Kinematics of both arms at step k, the cuff wrenches and what the Mini40s read."""
        exo, human = self.exo, self.human
        pin.forwardKinematics(exo, self.exo_data, self.q_e, self.v_e)
        pin.updateFramePlacements(exo, self.exo_data)
        pin.forwardKinematics(human, self.human_data, self.q_h, self.v_h)
        pin.updateFramePlacements(human, self.human_data)
        fext = self._fext
        for j in range(human.njoints):
            fext[j] = pin.Force.Zero()
        for s, cuff in self.cuffs.items():
            w = cuff.wrench(self.exo_data, self.human_data, exo, human)
            fext[cuff.human_joint] = fext[cuff.human_joint] + cuff.human_force(
                self.exo_data, self.human_data, w)
            self.readings[s] = self.ft[s].read(w)

    def encoder_counts(self) -> tuple[np.ndarray, np.ndarray]:
        """Joint positions and velocities as the drives report them (counts, as integers)."""
        rpc = np.array([sc.rad_per_count for sc in SCALINGS])
        return np.rint(self.q_e / rpc), np.rint(self.v_e / rpc)

    def sensor_twist(self, sensor: str) -> np.ndarray:
        """The exoskeleton cuff frame's twist [m/s, rad/s] in that frame (for eq. 27)."""
        return pin.getFrameVelocity(self.exo, self.exo_data, self.sensor_frames[sensor],
                                    pin.LOCAL).vector

    def advance(self, torque: np.ndarray) -> None:
        """One period under the drives' applied torques [N·m] (ignored while braked)."""
        dt, k = self.dt, self.k
        if self.released:
            a_e = pin.aba(self.exo, self.exo_data, self.q_e, self.v_e,
                          torque - plant.friction(self.v_e))
            self.v_e = self.v_e + dt * a_e
            self.q_e = np.clip(self.q_e + dt * self.v_e, self.arm.lower_limits,
                               self.arm.upper_limits)
        g_h = pin.computeGeneralizedGravity(self.human, self._human_gravity, self.q_h)
        tau_h = self.operator.torque(self.q_h, self.v_h, self._q_d[k], self._dq_d[k], g_h)
        a_h = pin.aba(self.human, self.human_data, self.q_h, self.v_h, tau_h, self._fext)
        self.v_h = self.v_h + dt * a_h
        self.q_h = self.q_h + dt * self.v_h
        self.k += 1


class Metrics:
    """Eqs. 27-28 over the moving part of the task, and optional time series."""

    def __init__(self, p: Plant, record: bool) -> None:
        hand = p.path.hand
        self.k0 = int(math.ceil(hand.starts[0] / p.dt))
        self.k1 = int(math.floor((hand.starts[-1] + hand.durations[-1]) / p.dt))
        n = self.k1 - self.k0
        self.power = np.zeros((len(p.sensors), n))
        self.stress = np.zeros(7)
        self.path_error, self.saturated = 0.0, 0
        self.intended = hand.position((self.k0 + np.arange(n)) * p.dt)
        self.record = record
        self.trace: dict[str, list[np.ndarray]] = {
            "t": [], "gamma_hat": [], "gamma_sensors": [], "pointer_exo": [],
            "pointer_human": []} if record else {}

    def add(self, p: Plant, wrenches: list[np.ndarray], gamma: np.ndarray,
            padded: np.ndarray) -> None:
        """Step k's share: the tared wrenches and Γ̂ the stack used."""
        k = p.k
        if self.k0 <= k < self.k1:
            i = k - self.k0
            for j, s in enumerate(p.sensors):  # eq. 27 integrand: pairing in the sensor frame
                self.power[j, i] = float(wrenches[j] @ p.sensor_twist(s))
            self.stress += actuation_stress(gamma)  # eq. 28
            self.path_error += float(np.linalg.norm(
                p.human_data.oMf[p.pointer_human].translation - self.intended[i]))
            self.saturated += p.operator.saturated
        if self.record:
            tr = self.trace
            tr["t"].append(k * p.dt)
            tr["gamma_hat"].append(np.array(gamma, dtype=float))
            tr["gamma_sensors"].append(np.array(padded, dtype=float))
            tr["pointer_exo"].append(p.exo_data.oMf[p.pointer_exo].translation.copy())
            tr["pointer_human"].append(p.human_data.oMf[p.pointer_human].translation.copy())

    def result(self, p: Plant, config: FusionConfig, seed: int) -> TrialResult:
        n = self.k1 - self.k0
        times = (self.k0 + np.arange(n)) * p.dt
        out = TrialResult(
            sensors=p.sensors, compensate=config.compensate, seed=seed,
            power_exchange={s: mean_power(times, self.power[j]) for j, s in enumerate(p.sensors)},
            actuation_stress=(self.stress / n).tolist(), duration=p.steps * p.dt,
            path_error=self.path_error / n, saturation=self.saturated / n)
        if self.record:
            out.trace = {k: np.array(v) for k, v in self.trace.items()}
        return out


def tare_steps(dt: float) -> int:
    """Periods at rest before the brakes release (the sensors tared on the last 100)."""
    return max(int(round(TARE_TIME / dt)), TARE_SAMPLES)


class FastStack:
    """The nodes' cycle logic without the middleware, in the graph's order and timing.

    Per SYNC: the drives apply the torque of the previous cycle's RPDO
    (synchronous PDOs) and report the state; ``fusion`` and ``admittance`` run
    on that joint state; ``pd_bridge`` runs on the reference it produces;
    ``joint_can`` clips and sends the command for the next SYNC.
    """

    def __init__(self, arm: ArmKinematics, config: FusionConfig) -> None:
        self.arm, self.sensors, dt = arm, config.sensors, config.sample_period
        model, _, _ = config.build()
        self.fusion = KalmanFusion(model, config.filter)  # type: ignore[arg-type]
        self.admittance = FirstOrderAdmittance(config.time_constant, config.gain, dt)
        self.max_step = arm.velocity_limits * dt
        self.pd = PDController(DEFAULT_STIFFNESS, DEFAULT_DAMPING, arm.effort_limits)
        self.rad_per_count = np.array([sc.rad_per_count for sc in SCALINGS])
        self.nm_per_permille = np.array([sc.nm_per_permille for sc in SCALINGS])
        self.padded = np.zeros((len(self.sensors), 7))
        self.previous = np.zeros(7)
        self.pending = np.zeros(7)  # the drives' target torque [‰], for the next SYNC
        self.bias = {s: np.zeros(6) for s in self.sensors}
        self._tare = {s: [] for s in self.sensors}  # the ft nodes' tare buffers
        self.gamma = np.zeros(7)
        self.reference: tuple[np.ndarray, np.ndarray] = (np.zeros(7), np.zeros(7))

    def rest(self, readings: dict[str, np.ndarray]) -> None:
        """A period before release: the ft nodes stream (their tare buffers fill)."""
        for s in self.sensors:
            buffer = self._tare[s]
            buffer.append(readings[s].copy())
            del buffer[:-TARE_SAMPLES]

    def tare(self) -> None:
        """``~/tare`` on every ft node: the mean of its last samples becomes its bias."""
        for s in self.sensors:
            self.bias[s] = np.mean(self._tare[s], axis=0)

    def cycle(self, counts: tuple[np.ndarray, np.ndarray], readings: dict[str, np.ndarray],
              first: bool) -> tuple[np.ndarray, list[np.ndarray]]:
        """One SYNC: returns the torque the drives apply now [N·m] and the tared wrenches."""
        applied = self.pending * self.nm_per_permille
        q = counts[0] * self.rad_per_count
        dq = counts[1] * self.rad_per_count
        wrenches = [readings[s] - self.bias[s] for s in self.sensors]
        self.step(q, dq, wrenches, first)
        return applied, wrenches

    def step(self, q: np.ndarray, dq: np.ndarray, wrenches: list[np.ndarray],
             first: bool) -> np.ndarray:
        """fusion, admittance, pd_bridge and joint_can on one joint state [rad, rad/s] and
        the active sensors' tared wrenches [N, N·m].

        :returns: the command [N·m] after joint_can's clip (before the ‰ rounding);
            Γ̂, the sensors' Γ_s and the reference are in :attr:`gamma`,
            :attr:`padded` and :attr:`reference`.
        """
        arm = self.arm
        # fusion (eqs. 1-2, 8-14), then admittance (eq. 16) on the joint state.
        arm.sensor_torques_padded(q, self.sensors, wrenches, self.padded)
        self.gamma = self.fusion.update_padded(self.padded)
        if first:  # the admittance node starts from the first measured posture
            start = np.clip(q, arm.lower_limits, arm.upper_limits)
            self.admittance.reset(start)
            self.previous[:] = start
        position = self.admittance.step(self.gamma)
        limit_reference(position, self.previous, arm.lower_limits, arm.upper_limits,
                        self.max_step)
        self.previous[:] = position
        # pd_bridge on that reference and joint state, with the gravity feed-forward.
        torque = self.pd.torque(position, self.admittance.velocity, q, dq)
        torque = np.clip(torque + arm.gravity(q), -self.pd.torque_limit, self.pd.torque_limit)
        self.reference = (position, self.admittance.velocity)
        # joint_can: clip, then ‰ of rated torque for the next SYNC.
        torque = np.clip(torque, -CAN_TORQUE_LIMIT, CAN_TORQUE_LIMIT)
        self.pending = np.clip(np.rint(torque / self.nm_per_permille), -32768, 32767)
        return torque


def run_trial(models: Models, config: FusionConfig, seed: int, record: bool = False,
              segments: int = 16) -> TrialResult:
    """Simulate one trial of the task with ``config``'s sensors and filter (fast path).

    :param seed: the trial's seed: the operator's path variation, the sensors'
        noise and bias (the same seed gives the same trial in every configuration).
    :param record: keep the time series (for the report's figures).
    :param segments: moves of the task (16 in the paper; fewer for short tests).
    """
    p = Plant(models, config, seed, segments)
    stack = FastStack(models.arm, config)
    metrics = Metrics(p, record)
    rest = tare_steps(p.dt)
    zero = np.zeros(7)
    for k in range(p.steps):
        p.measure()
        if k < rest:
            stack.rest(p.readings)
            p.advance(zero)
            continue
        if k == rest:
            stack.tare()
            p.released = True
        applied, wrenches = stack.cycle(p.encoder_counts(), p.readings, first=k == rest)
        metrics.add(p, wrenches, stack.gamma, stack.padded)
        p.advance(applied)
    return metrics.result(p, config, seed)
