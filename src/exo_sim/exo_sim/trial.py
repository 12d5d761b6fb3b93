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
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
import pinocchio as pin

from exo_admittance.admittance import FirstOrderAdmittance, limit_reference, stop_at_limits
from exo_admittance.pd import (DEFAULT_DAMPING, DEFAULT_HOLD_TORQUE_LIMIT, DEFAULT_STIFFNESS,
                                PDController)
from exo_drivers.cia402 import joint_scalings, permille_of
from exo_drivers.joint_can_node import PARAMETERS as CAN_PARAMETERS
from exo_fusion.health import FaultTolerantFusion, HealthLimits
from exo_fusion.kinematics import ArmKinematics
from exo_fusion.metrics import actuation_stress, mean_power
from exo_fusion.params import FusionConfig
from exo_fusion.sensors import SENSOR_NAMES

from . import plant
from .task import JointPath, hand_path, joint_path

TARE_TIME = 0.5  # [s] at rest, controller holding, before the admittance starts


class Fault(NamedTuple):
    """A sensor fault from ``start`` [s] to ``end`` [s] (None: for good): ``unplug``
    (the box stops sending) or ``freeze`` (it keeps sending its last sample)."""

    sensor: str
    start: float
    end: float | None = None
    kind: str = "unplug"

    @classmethod
    def parse(cls, text: str, kind: str = "unplug") -> Fault:
        """``SENSOR@SECONDS`` or ``SENSOR@SECONDS-SECONDS``.

        :raises ValueError: naming what is wrong.
        """
        sensor, _, when = text.partition("@")
        if sensor not in SENSOR_NAMES or not when:
            raise ValueError(f"fault {text!r}: expected SENSOR@SECONDS[-SECONDS] with a sensor "
                             f"of {', '.join(SENSOR_NAMES)}")
        # START-END, where a '-' after an exponent's 'e' is the exponent's sign.
        start, end = (re.split(r"(?<![eE])-", when, maxsplit=1) + [""])[:2]
        try:
            fault = cls(sensor, float(start), float(end) if end else None, kind)
        except ValueError:
            raise ValueError(f"fault {text!r}: times must be numbers [s]") from None
        if not (math.isfinite(fault.start) and fault.start >= 0) or \
                (fault.end is not None and not fault.end > fault.start):
            raise ValueError(f"fault {text!r}: need 0 <= start < end")
        return fault

    def active(self, t: float) -> bool:
        return t >= self.start and (self.end is None or t < self.end)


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
    events: list[tuple[float, str]] = field(default_factory=list)  # [s], the fusion's switches

    def summary(self) -> dict[str, Any]:
        return {"sensors": list(self.sensors), "compensate": self.compensate, "seed": self.seed,
                "power_exchange": self.power_exchange,
                "actuation_stress": self.actuation_stress, "simulated_s": self.duration,
                "path_error_m": self.path_error, "operator_saturation": self.saturation,
                "switches": [{"t": t, "event": e} for t, e in self.events]}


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


#: The drives' unit conversions, as joint_can builds them from its defaults.
SCALINGS = joint_scalings({k: v[0] for k, v in CAN_PARAMETERS.items()}, 7)
RAD_PER_COUNT = np.array([sc.rad_per_count for sc in SCALINGS])
NM_PER_PERMILLE = np.array([sc.nm_per_permille for sc in SCALINGS])
TARE_SAMPLES = 100  # ft_sensor_node's default tare_samples
#: The drives' torque limit [N·m] as joint_can clips commands (its torque_limit parameter).
CAN_TORQUE_LIMIT = np.array(CAN_PARAMETERS["torque_limit"][0], dtype=float)


class Plant:
    """Exoskeleton, operator, cuffs and Mini40s of one trial, advanced one period at a time.

    Until :attr:`released` the exoskeleton's brakes hold it (the drives are not
    yet enabled): the operator rests at the start posture and the sensors are tared.
    """

    def __init__(self, models: Models, config: FusionConfig, seed: int, segments: int,
                 faults: Sequence[Fault] = (), detach: bool = False) -> None:
        arm, exo, human = models.arm, models.exo, models.human
        self.faults, self.detach = list(faults), detach
        for f in self.faults:  # the tare needs every box before the brakes release
            if f.start < TARE_TIME:
                raise ValueError(f"fault {f.sensor}@{f.start:g}: faults start after the tare "
                                 f"and release at {TARE_TIME:g} s")
        self.arm, self.exo, self.human = arm, exo, human
        self.path = models.path(seed, segments)
        self.dt = config.sample_period
        self.steps = int(round(self.path.hand.duration / self.dt))
        self.sensors = config.sensors
        self.exo_data, self.human_data = exo.createData(), human.createData()
        self._human_gravity = human.createData()
        # Cuffs of the sensors in use; the others are detached (paper §IV-B).
        self.cuffs = {s: plant.Cuff(exo, human, arm.frame_names[s], plant.CUFFS[s])
                      for s in self.sensors}
        # One random stream per box, independent of the path and of the other boxes: a
        # seed gives each sensor the same noise level, bias and noise in every configuration.
        self.ft = {}
        for i, s in enumerate(SENSOR_NAMES):
            rng = np.random.default_rng([seed, 1, i])
            level, bias = rng.uniform(1.2, 2.2), rng.normal(0.0, 1.0, 6) * np.array(
                [0.5, 0.5, 1.0, 0.02, 0.02, 0.02])
            if s in self.sensors:
                self.ft[s] = plant.ForceSensor(rng, level, bias)
        self.operator = plant.Operator(self.dt, strength=models.operator_strength)
        q0, _ = self.path(0.0)
        self.q_e, self.v_e = np.array(q0), np.zeros(7)
        self.q_h, self.v_h = np.array(q0), np.zeros(7)
        self.k = 0
        self.released = False
        self.readings = {s: np.zeros(6) for s in self.sensors}
        self.true_wrench = {s: np.zeros(6) for s in self.sensors}
        self._frozen_at: dict[str, np.ndarray] = {}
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
        t = self.k * self.dt
        for s, cuff in self.cuffs.items():
            cuff.attached = not (self.detach and not self.streaming(s, t))
            w = cuff.wrench(self.exo_data, self.human_data, exo, human)
            self.true_wrench[s] = w
            fext[cuff.human_joint] = fext[cuff.human_joint] + cuff.human_force(
                self.exo_data, self.human_data, w)
            reading = self.ft[s].read(w)
            if self._frozen(s, t):  # the box repeats the sample it had when it froze
                reading = self._frozen_at.setdefault(s, reading)
            else:
                self._frozen_at.pop(s, None)
            self.readings[s] = reading

    def streaming(self, sensor: str, t: float) -> bool:
        """Whether a sensor's box sends at ``t`` [s] (not unplugged)."""
        return not any(f.sensor == sensor and f.kind == "unplug" and f.active(t)
                       for f in self.faults)

    def _frozen(self, sensor: str, t: float) -> bool:
        return any(f.sensor == sensor and f.kind == "freeze" and f.active(t)
                   for f in self.faults)

    def delivered(self) -> dict[str, np.ndarray]:
        """This period's readings of the boxes that send."""
        t = self.k * self.dt
        return {s: r for s, r in self.readings.items() if self.streaming(s, t)}

    def stamp(self) -> int:
        """This period's time [ns] (the simulated clock)."""
        return int(round(self.k * self.dt * 1e9))

    def encoder_counts(self) -> tuple[np.ndarray, np.ndarray]:
        """Joint positions and velocities as the drives report them (counts, as integers)."""
        return np.rint(self.q_e / RAD_PER_COUNT), np.rint(self.v_e / RAD_PER_COUNT)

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
            q = self.q_e + dt * self.v_e
            self.q_e = np.clip(q, self.arm.lower_limits, self.arm.upper_limits)
            self.v_e = np.where(q == self.q_e, self.v_e, 0.0)  # a hard stop stops the joint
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
            "pointer_human": [], "torque": [], "q": []} if record else {}

    def add(self, p: Plant, wrenches: dict[str, np.ndarray], gamma: np.ndarray,
            padded: np.ndarray, applied: np.ndarray) -> None:
        """Step k's share: the tared wrenches the stack got, and its Γ̂ and Γ_s.

        An unplugged sensor's cuff still exchanges power: its true wrench counts.
        """
        k = p.k
        if self.k0 <= k < self.k1:
            i = k - self.k0
            for j, s in enumerate(p.sensors):  # eq. 27 integrand: pairing in the sensor frame
                w = wrenches[s] if s in wrenches else p.true_wrench[s]
                self.power[j, i] = float(w @ p.sensor_twist(s))
            self.stress += actuation_stress(gamma)  # eq. 28
            self.path_error += float(np.linalg.norm(
                p.human_data.oMf[p.pointer_human].translation - self.intended[i]))
            self.saturated += p.operator.saturated
        if self.record:
            tr = self.trace
            tr["t"].append(k * p.dt)
            tr["torque"].append(np.array(applied, dtype=float))
            tr["q"].append(p.q_e.copy())
            tr["gamma_hat"].append(np.array(gamma, dtype=float))
            tr["gamma_sensors"].append(np.array(padded, dtype=float))
            tr["pointer_exo"].append(p.exo_data.oMf[p.pointer_exo].translation.copy())
            tr["pointer_human"].append(p.human_data.oMf[p.pointer_human].translation.copy())

    def result(self, p: Plant, config: FusionConfig, seed: int,
               events: Sequence[tuple[int, str]] = ()) -> TrialResult:
        n = self.k1 - self.k0
        times = (self.k0 + np.arange(n)) * p.dt
        out = TrialResult(
            sensors=p.sensors, compensate=config.compensate, seed=seed,
            power_exchange={s: mean_power(times, self.power[j]) for j, s in enumerate(p.sensors)},
            actuation_stress=(self.stress / n).tolist(), duration=p.steps * p.dt,
            path_error=self.path_error / n, saturation=self.saturated / n,
            events=[(t * 1e-9, e) for t, e in events])
        if self.record:
            out.trace = {k: np.array(v) for k, v in self.trace.items()}
            out.trace["power_t"] = times  # [s] eq. 27's integrand per sensor [W], task only
            out.trace["power"] = self.power.T.copy()
        return out


def tare_steps(dt: float) -> int:
    """Periods at rest before the brakes release (the sensors tared on the last 100)."""
    return max(int(round(TARE_TIME / dt)), TARE_SAMPLES)


class FastStack:
    """The nodes' cycle logic without the middleware, in the graph's order and timing.

    Per SYNC: the drives apply the torque of the previous cycle's RPDO
    (synchronous PDOs) and report the state; ``fusion`` (with its sensor
    health: :class:`~exo_fusion.health.FaultTolerantFusion`, as the node) and
    ``admittance`` run on that joint state; ``pd_bridge`` runs on the
    reference it produces, or holds on ``safety/stop``; ``joint_can`` clips and
    sends the command for the next SYNC.
    """

    def __init__(self, arm: ArmKinematics, config: FusionConfig,
                 limits: HealthLimits | None = None, fault_compensation: bool = True) -> None:
        self.arm, self.sensors, dt = arm, config.sensors, config.sample_period
        self.fusion = FaultTolerantFusion(config, limits or HealthLimits(), fault_compensation)
        self.admittance = FirstOrderAdmittance(config.time_constant, config.gain, dt)
        self.max_step = arm.velocity_limits * dt
        self.pd = PDController(DEFAULT_STIFFNESS, DEFAULT_DAMPING, arm.effort_limits)
        self.hold = PDController(DEFAULT_STIFFNESS, DEFAULT_DAMPING, DEFAULT_HOLD_TORQUE_LIMIT)
        self.rad_per_count, self.nm_per_permille = RAD_PER_COUNT, NM_PER_PERMILLE
        self.padded = np.zeros((len(self.sensors), 7))  # Γ_s rows of the configured sensors
        self.previous = np.zeros(7)
        self.pending = np.zeros(7)  # the drives' target torque [‰], for the next SYNC
        self.bias = {s: np.zeros(6) for s in self.sensors}
        self._tare = {s: [] for s in self.sensors}  # the ft nodes' tare buffers
        self.gamma = np.zeros(7)
        self.reference: tuple[np.ndarray, np.ndarray] = (np.zeros(7), np.zeros(7))
        self.stopped = False  # safety/stop seen: the PD bridge holds
        self._hold_at = np.zeros(7)
        self._holding = False
        self._started = False

    def rest(self, readings: dict[str, np.ndarray]) -> None:
        """A period before release: the ft nodes stream (their tare buffers fill)."""
        for s, reading in readings.items():
            buffer = self._tare[s]
            buffer.append(reading.copy())
            del buffer[:-TARE_SAMPLES]

    def tare(self) -> None:
        """``~/tare`` on every ft node: the mean of its last samples becomes its bias."""
        for s in self.sensors:
            self.bias[s] = np.mean(self._tare[s], axis=0)

    def sample(self, sensor: str, stamp: int, wrench: np.ndarray) -> None:
        """A published (tared) wrench [N, N·m] reaches the fusion node."""
        self.fusion.sample(sensor, stamp, wrench)

    def cycle(self, counts: tuple[np.ndarray, np.ndarray], readings: dict[str, np.ndarray],
              stamp: int) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """One SYNC with the samples the ft nodes published this period (a sensor
        that is unplugged sends none).

        :returns: the torque the drives apply now [N·m] and the tared wrenches.
        """
        applied = self.pending * self.nm_per_permille
        q = counts[0] * self.rad_per_count
        dq = counts[1] * self.rad_per_count
        wrenches = {s: r - self.bias[s] for s, r in readings.items()}
        for s, w in wrenches.items():
            self.sample(s, stamp, w)
        self.step(q, dq, stamp)
        return applied, wrenches

    def step(self, q: np.ndarray, dq: np.ndarray, stamp: int) -> np.ndarray:
        """fusion, admittance, pd_bridge and joint_can on one joint state [rad, rad/s]
        stamped ``stamp`` [ns] (the wrenches came in through :meth:`sample`).

        :returns: the command [N·m] after joint_can's clip (before the ‰ rounding);
            Γ̂, the sensors' Γ_s and the reference are in :attr:`gamma`,
            :attr:`padded` and :attr:`reference`.
        """
        arm = self.arm
        state = self.fusion.cycle(stamp)
        self.padded[:] = 0.0
        gamma, padded = self.fusion.update(arm, q) if state == "run" else (None, None)
        if gamma is None:  # no torques: the PD bridge holds where it is (latched on a stop)
            if not self.stopped and (state != "wait" or not self._holding):
                self._hold_at[:] = q
            self.stopped = self.stopped or state != "wait"
            self._holding = True
            self.gamma = np.zeros(7)
            torque = self.hold.torque(self._hold_at, np.zeros(7), q, dq)
        else:
            # fusion (eqs. 1-2, 8-14) above, then admittance (eq. 16) on the joint state.
            self.gamma = gamma
            for i, s in enumerate(self.fusion.active):
                self.padded[self.sensors.index(s)] = padded[i]
            if not self._started:  # the admittance node starts from the first posture
                start = np.clip(q, arm.lower_limits, arm.upper_limits)
                self.admittance.reset(start)
                self.previous[:] = start
                self._started = True
            position = self.admittance.step(gamma)
            limit_reference(position, self.previous, arm.lower_limits, arm.upper_limits,
                            self.max_step)
            self.previous[:] = position
            velocity = stop_at_limits(self.admittance.velocity, position, arm.lower_limits,
                                      arm.upper_limits)
            self.reference = (position, velocity)
            # pd_bridge on that reference and joint state.
            torque = self.pd.torque(position, velocity, q, dq)
        torque = np.clip(torque + arm.gravity(q), -self.pd.torque_limit, self.pd.torque_limit)
        # joint_can: clip, then ‰ of rated torque for the next SYNC.
        torque = np.clip(torque, -CAN_TORQUE_LIMIT, CAN_TORQUE_LIMIT)
        self.pending = permille_of(torque, self.nm_per_permille)
        return torque


def run_trial(models: Models, config: FusionConfig, seed: int, record: bool = False,
              segments: int = 16, faults: Sequence[Fault] = (), detach: bool = False,
              fault_compensation: bool = True) -> TrialResult:
    """Simulate one trial of the task with ``config``'s sensors and filter (fast path).

    :param seed: the trial's seed: the operator's path variation, the sensors'
        noise and bias (the same seed gives the same trial in every configuration).
    :param record: keep the time series (for the report's figures).
    :param segments: moves of the task (16 in the paper; fewer for short tests).
    :param faults: sensors unplugged for a while (they stop streaming).
    :param detach: an unplugged sensor's cuff comes off too.
    :param fault_compensation: the fusion's degraded sets compensated (eq. 24), or not.
    """
    p = Plant(models, config, seed, segments, faults, detach)
    stack = FastStack(models.arm, config, fault_compensation=fault_compensation)
    metrics = Metrics(p, record)
    rest = tare_steps(p.dt)
    zero = np.zeros(7)
    for k in range(p.steps):
        p.measure()
        readings = p.delivered()
        if k < rest:
            stack.rest(readings)
            p.advance(zero)
            continue
        if k == rest:
            stack.tare()
            p.released = True
        applied, wrenches = stack.cycle(p.encoder_counts(), readings, p.stamp())
        metrics.add(p, wrenches, stack.gamma, stack.padded, applied)
        p.advance(applied)
    return metrics.result(p, config, seed, stack.fusion.events)
