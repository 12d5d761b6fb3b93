"""One trial of the experiment, and its fast path: the stack's cycle logic without the middleware.

A trial: the operator rests at the first marker while the exoskeleton's
brakes hold it and the F/T nodes stream; ``~/tare`` then removes the
sensors' bias, the brakes release and the control loop runs at 1 kHz
through the task (:mod:`exo_sim.task`). The metrics are eqs. 27-28 over
its moving part.

:func:`run_trial` (the fast path) runs the stack's one copy of the cycle,
:class:`~exo_bringup.cycle.ControlCycle`, on the simulated arm, in the
graph's order and with its delays (:mod:`exo_sim.graph` checks that the
node graph gives the same outputs):

1. the drives apply the target torque of the last RPDO (synchronous PDOs)
   and report their positions in encoder counts; ``joint_can``'s decoder
   (:class:`~exo_drivers.cia402.FeedbackDecoder`) gives θ and θ̇
   (:class:`SimDrives`);
2. the Mini40 readings (bias, noise, resolution) go through the F/T stages
   (tare) to the fusion;
3. :meth:`ControlCycle.step`: fusion (eqs. 1-2, 8-14, health), admittance
   (eq. 16, limits), PD bridge (PD or hold, gravity), joint_can's clip; the
   command goes out in ‰ of the rated torque for the next SYNC;
4. the plant advances one period.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pinocchio as pin

from exo_bringup.cycle import TARE_SAMPLES, ControlCycle
from exo_core.names import N_JOINTS, SENSORS
from exo_core.numeric import clip
from exo_core.params import table_values
from exo_drivers.cia402 import FeedbackDecoder, State, joint_scalings
from exo_drivers.joint_can_params import PARAMETERS as CAN_PARAMETERS
from exo_drivers.stages import DriveCommandStage
from exo_fusion.kinematics import ArmKinematics
from exo_fusion.metrics import actuation_stress, mean_power
from exo_fusion.params import FusionConfig

from . import plant
from .faults import NO_SAMPLE, ControlFault, DriveFault, Fault
from .task import JointPath, hand_path, joint_path, mirrored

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
    events: list[tuple[float, str]] = field(default_factory=list)  # [s], the fusion's switches
    #: The node graph's diagnostics at the end (status name -> key values; graph only).
    diagnostics: dict[str, dict[str, str]] = field(default_factory=dict)

    def summary(self) -> dict[str, Any]:
        return {"sensors": list(self.sensors), "compensate": self.compensate, "seed": self.seed,
                "power_exchange": self.power_exchange,
                "actuation_stress": self.actuation_stress, "simulated_s": self.duration,
                "path_error_m": self.path_error, "operator_saturation": self.saturation,
                "switches": [{"t": t, "event": e} for t, e in self.events]}


class Models:
    """The arm models, built once per process and shared by trials.

    :param operator_strength: the operator's torque limits as a multiple of Table I.
    :param operator_stiffness: the operator's joint stiffness and damping as a multiple
        of :data:`~exo_sim.plant.HUMAN_STIFFNESS` and ``HUMAN_DAMPING``.
    :raises ValueError: for a multiple that is not > 0.
    """

    def __init__(self, side: str = "right", operator_strength: float = 1.0,
                 operator_stiffness: float = 1.0) -> None:
        if not (operator_strength > 0 and operator_stiffness > 0):
            raise ValueError("operator_strength and operator_stiffness must be > 0, not "
                             f"{operator_strength} and {operator_stiffness}")
        self.arm = ArmKinematics(side=side)
        self.exo = plant.exo_model(self.arm)
        self.human = plant.human_model(self.arm)
        self.operator_strength = operator_strength
        self.operator_stiffness = operator_stiffness
        self._paths: dict[tuple[int, int], JointPath] = {}

    def path(self, seed: int, segments: int = 16) -> JointPath:
        """The operator's intent of trial ``seed`` (the same in every configuration; a
        left arm's in its own, mirrored, half of the workspace)."""
        key = (seed, segments)
        if key not in self._paths:
            hand = hand_path(np.random.default_rng(seed), segments=segments)
            self._paths[key] = joint_path(self.arm,
                                          mirrored(hand) if self.arm.side == "left" else hand)
        return self._paths[key]


#: The drives' unit conversions, as joint_can builds them from its defaults.
SCALINGS = joint_scalings(table_values(CAN_PARAMETERS), N_JOINTS)
RAD_PER_COUNT = np.array([sc.rad_per_count for sc in SCALINGS])


class Plant:
    """Exoskeleton, operator, cuffs and Mini40s of one trial, advanced one period at a time.

    Until :attr:`released` the exoskeleton's brakes hold it (the drives are not
    yet enabled): the operator rests at the start posture and the sensors are tared.

    :param path: the operator's intent (default: the single-arm task's of ``seed``).
    :param stream: which of the seed's sensor streams the boxes draw (0: the single-arm
        trial's; another arm of the same trial uses another, so its boxes have their own
        noise and bias).
    """

    def __init__(self, models: Models, config: FusionConfig, seed: int, segments: int,
                 faults: Sequence[Fault | DriveFault | ControlFault] = (),
                 detach: bool = False, path: JointPath | None = None,
                 stream: int = 0) -> None:
        arm, exo, human = models.arm, models.exo, models.human
        for f in faults:  # the tare needs every box before the brakes release
            if f.start < TARE_TIME:
                raise ValueError(f"fault {f.label}: faults start after the tare "
                                 f"and release at {TARE_TIME:g} s")
        self.faults = [f for f in faults if isinstance(f, Fault)]
        self.drive_faults = [f for f in faults if isinstance(f, DriveFault)]
        self.control_faults = [f for f in faults if isinstance(f, ControlFault)]
        self.detach = detach
        #: Joints whose drive is out of Operation Enabled: their brake holds them.
        self.braked = np.zeros(N_JOINTS, dtype=bool)
        self.arm, self.exo, self.human = arm, exo, human
        self.path = models.path(seed, segments) if path is None else path
        self.dt = config.sample_period
        # Δt [s] per joint: a ufunc costs ~0.2 µs less with an array operand than a float.
        self._dt = np.full(N_JOINTS, self.dt)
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
        for i, s in enumerate(SENSORS):
            rng = np.random.default_rng([seed, 1, i] if stream == 0 else [seed, 1, i, stream])
            level, bias = rng.uniform(1.2, 2.2), rng.normal(0.0, 1.0, 6) * np.array(
                [0.5, 0.5, 1.0, 0.02, 0.02, 0.02])
            if s in self.sensors:
                self.ft[s] = plant.ForceSensor(rng, level, bias)
        # The boxes read in one pass, in the order of the cuffs (rows of the wrenches).
        self._boxes = plant.ForceSensors([self.ft[s] for s in self.cuffs])
        self.operator = plant.Operator(
            self.dt, plant.HUMAN_STIFFNESS * models.operator_stiffness,
            plant.HUMAN_DAMPING * models.operator_stiffness, strength=models.operator_strength)
        q0, _ = self.path(0.0)
        self.q_e, self.v_e = np.array(q0), np.zeros(7)
        self.q_h, self.v_h = np.array(q0), np.zeros(7)
        self.k = 0
        self.released = False
        #: The period the operator's task starts at (its intent is the path's at
        #: k - intent_start, the start posture before it and the last one after the end);
        #: None: the operator waits at the start posture (a live twin's, until its arms
        #: are enabled, :mod:`exo_sim.operator_twin`).
        self.intent_start: int | None = 0
        self.readings = {s: np.zeros(6) for s in self.sensors}
        self.true_wrench = {s: np.zeros(6) for s in self.sensors}
        self._frozen_at: dict[str, np.ndarray] = {}
        self._fext = pin.StdVec_Force()
        for _ in range(human.njoints):
            self._fext.append(pin.Force.Zero())
        # References into its storage, zeroed and added to in place (setZero, +=: ~1 µs
        # less a force than fext[j] = fext[j] + force, the same sums).
        self._fext_refs = [self._fext[j] for j in range(human.njoints)]
        self._fext_used: set[int] = set()  # the joints with a force this period
        self._q_d, self._dq_d = self.path(np.arange(self.steps + 1) * self.dt)
        self.pointer_exo = exo.getFrameId("pointer_tip")
        self.pointer_human = human.getFrameId("pointer_tip")
        self._hand_joint = human.frames[self.pointer_human].parentJoint
        self.sensor_frames = {s: exo.getFrameId(arm.frame_names[s]) for s in self.sensors}

    def measure(self) -> None:
        """Kinematics of both arms at step k, the cuff wrenches and what the Mini40s read."""
        exo, human = self.exo, self.human
        exo_data, human_data = self.exo_data, self.human_data
        pin.forwardKinematics(exo, exo_data, self.q_e, self.v_e)
        pin.updateFramePlacements(exo, exo_data)
        pin.forwardKinematics(human, human_data, self.q_h, self.v_h)
        pin.updateFramePlacements(human, human_data)
        fext = self._fext_refs
        for j in self._fext_used:  # each period's external forces start afresh
            fext[j].setZero()
        self._fext_used.clear()
        t = self.k * self.dt
        faults = self.faults
        # This period's true wrenches, a row per cuff (a new array: a row may be kept).
        true = np.empty((len(self.cuffs), 6))
        for i, (s, cuff) in enumerate(self.cuffs.items()):
            cuff.attached = not (self.detach and self._active(s, ("unplug",), t))
            self.true_wrench[s], reaction = cuff.exchange(exo_data, human_data, exo, human,
                                                          true[i])
            if reaction is not None:
                j = cuff.human_joint
                fext[j] += reaction
                self._fext_used.add(j)
        readings = self._boxes.read(true)
        for i, s in enumerate(self.cuffs):
            reading = readings[i]
            if faults and self._frozen(s, t):  # the box repeats the sample it had when it froze
                reading = self._frozen_at.setdefault(s, reading)
            elif faults:
                self._frozen_at.pop(s, None)
            self.readings[s] = reading

    def hand(self) -> tuple[np.ndarray, np.ndarray]:
        """The operator's pointer tip at step k: position [m] and velocity [m/s], in the
        arm's base frame (world-aligned; after :meth:`measure`)."""
        position = self.human_data.oMf[self.pointer_human].translation.copy()
        velocity = pin.getFrameVelocity(self.human, self.human_data, self.pointer_human,
                                        pin.LOCAL_WORLD_ALIGNED).linear.copy()
        return position, velocity

    def add_hand_force(self, force: np.ndarray) -> None:
        """A force [N] on the operator's pointer tip for this period, in the arm's base
        axes (after :meth:`measure`, which starts each period's external forces afresh)."""
        j = self._hand_joint
        t0, t1, t2 = self.human_data.oMf[self.pointer_human].translation
        f = np.asarray(force, dtype=float)
        f0, f1, f2 = f
        # tip × force, as np.cross computes it (np.cross itself costs ~50 µs a call).
        moment = np.array((t1 * f2 - t2 * f1, t2 * f0 - t0 * f2, t0 * f1 - t1 * f0))
        about_origin = pin.Force(f, moment)
        self._fext_refs[j] += self.human_data.oMi[j].actInv(about_origin)
        self._fext_used.add(j)

    def _active(self, sensor: str, kinds: Sequence[str], t: float) -> bool:
        return any(f.sensor == sensor and f.kind in kinds and f.active(t) for f in self.faults)

    def fault_kinds(self, sensor: str, t: float) -> set[str]:
        """The kinds of the sensor's faults active at ``t`` [s]."""
        return {f.kind for f in self.faults if f.sensor == sensor and f.active(t)}

    def streaming(self, sensor: str, t: float) -> bool:
        """Whether a sensor's box has a datagram on its way at ``t`` [s] (not unplugged,
        its packets not lost)."""
        return not self._active(sensor, ("unplug", "burst"), t)

    def _frozen(self, sensor: str, t: float) -> bool:
        return self._active(sensor, ("freeze",), t)

    def delivered(self) -> dict[str, np.ndarray]:
        """This period's readings that reach the stack as samples."""
        if not self.faults:
            return dict(self.readings)
        t = self.k * self.dt
        return {s: r for s, r in self.readings.items() if not self._active(s, NO_SAMPLE, t)}

    def stamp(self) -> int:
        """This period's time [ns] (the simulated clock)."""
        return int(round(self.k * self.dt * 1e9))

    def encoder_counts(self) -> np.ndarray:
        """Joint positions as the drives report them (counts, as integers)."""
        return np.rint(self.q_e / RAD_PER_COUNT)

    def sensor_twist(self, sensor: str) -> np.ndarray:
        """The exoskeleton cuff frame's twist [m/s, rad/s] in that frame (for eq. 27;
        after :meth:`measure`, which computed it with the cuff's wrench)."""
        return self.cuffs[sensor].exo_twist

    def brake_disabled(self, drives: Sequence[Any]) -> None:
        """Each joint whose drive (joint order; None: not wired) is not in Operation
        Enabled is held by its brake (after a SYNC: the state it left the drives in)."""
        enabled = State.OPERATION_ENABLED
        self.braked[:] = [d is None or d.state != enabled for d in drives]

    def intent_index(self) -> int:
        """The period of the operator's path that is its intent at step k (k in a trial)."""
        start = self.intent_start
        if start is None:
            return 0
        return min(max(self.k - start, 0), self.steps)

    def advance(self, torque: np.ndarray) -> None:
        """One period under the drives' applied torques [N·m] (ignored while braked)."""
        dt = self._dt
        if self.released:
            q_before = self.q_e
            a_e = pin.aba(self.exo, self.exo_data, self.q_e, self.v_e,
                          torque - plant.friction(self.v_e))
            a_e *= dt  # pinocchio's fresh array: v += dt·a (semi-implicit Euler)
            v = self.v_e + a_e
            q = v * dt
            q += self.q_e
            self.q_e = q_e = clip(q, self.arm.lower_limits, self.arm.upper_limits)
            # A hard stop stops the joint (lists: numpy's == and any cost ~1 µs more).
            self.v_e = v if q_e.tolist() == q.tolist() else np.where(q == q_e, v, 0.0)
            if any(self.braked.tolist()):  # a drive out of Operation Enabled: its brake holds
                self.q_e = np.where(self.braked, q_before, self.q_e)
                self.v_e = np.where(self.braked, 0.0, self.v_e)
        g_h = pin.computeGeneralizedGravity(self.human, self._human_gravity, self.q_h)
        i = self.intent_index()
        tau_h = self.operator.torque(self.q_h, self.v_h, self._q_d[i], self._dq_d[i], g_h)
        a_h = pin.aba(self.human, self.human_data, self.q_h, self.v_h, tau_h, self._fext)
        a_h *= dt
        self.v_h = self.v_h + a_h
        q_h = self.v_h * dt
        q_h += self.q_h
        self.q_h = q_h
        self.k += 1


class Metrics:
    """Eqs. 27-28 over the moving part of the task, and optional time series."""

    def __init__(self, p: Plant, record: bool) -> None:
        hand = p.path.hand
        self.k0 = int(math.ceil(hand.starts[0] / p.dt))
        self.k1 = int(math.floor((hand.starts[-1] + hand.durations[-1]) / p.dt))
        n = self.k1 - self.k0
        self.power = np.zeros((len(p.sensors), n))
        #: Γ̂ [N·m] of each period of the window (eq. 28 over them at the end).
        self.gamma = np.zeros((n, 7))
        self.saturated = 0
        #: The operator's pointer [m] minus the intended one, each period of the window.
        self.miss = np.zeros((n, 3))
        self.intended = hand.position((self.k0 + np.arange(n)) * p.dt)
        # The operator's pointer [m]: a view of the human Data's oMf, which the plant's
        # kinematics overwrite in place (data.oMf[i].translation costs ~1 µs a period).
        self._pointer = p.human_data.oMf[p.pointer_human].translation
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
            power = self.power
            for j, s in enumerate(p.sensors):  # eq. 27 integrand: pairing in the sensor frame
                w = wrenches[s] if s in wrenches else p.true_wrench[s]
                power[j, i] = w.dot(p.cuffs[s].exo_twist)
            self.gamma[i] = gamma
            np.subtract(self._pointer, self.intended[i], out=self.miss[i])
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

    @property
    def stress(self) -> np.ndarray:
        """Eq. 28 summed over the window's periods so far [%] per joint (in their order,
        as a running sum adds them)."""
        if not len(self.gamma):
            return np.zeros(7)
        return np.add.accumulate(actuation_stress(self.gamma), axis=0)[-1]

    @property
    def path_error(self) -> float:
        """The pointer's distance from the intended path summed over the window [m]."""
        total = 0.0
        for d in self.miss:  # in order, each as np.linalg.norm computes it
            total += math.sqrt(d.dot(d))
        return total

    def result(self, p: Plant, config: FusionConfig, seed: int,
               events: Sequence[tuple[int, str]] = ()) -> TrialResult:
        n = self.k1 - self.k0
        times = (self.k0 + np.arange(n)) * p.dt
        out = TrialResult(
            sensors=p.sensors, compensate=config.compensate, seed=seed,
            power_exchange={s: mean_power(times, self.power[j]) for j, s in enumerate(p.sensors)},
            actuation_stress=(self.stress / n).tolist(), duration=p.k * p.dt,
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


class SimDrives:
    """The seven drives as the fast path sees them, with the master's decoding.

    The drives apply the target torque of the last RPDO at each SYNC
    (synchronous PDOs) and report encoder counts; ``joint_can`` decodes them
    (:class:`~exo_drivers.cia402.FeedbackDecoder`: the velocity is the backward
    difference of positions) and sends the command as ‰ of the rated torque
    (:class:`~exo_drivers.stages.DriveCommandStage`).
    """

    def __init__(self, drive: DriveCommandStage, sync_period: float) -> None:
        self.drive = drive
        self.decoder = FeedbackDecoder(SCALINGS, sync_period)
        self.pending = np.zeros(7)  # the drives' target torque [‰], for the next SYNC
        self.q, self.dq, self.effort = np.zeros(7), np.zeros(7), np.zeros(7)

    def applied(self) -> np.ndarray:
        """The torque [N·m] the drives apply at this SYNC (the last RPDO's)."""
        return self.drive.applied(self.pending)

    def feedback(self, counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Joint positions [rad] and velocities [rad/s] from the drives' position counts
        at this SYNC."""
        self.decoder.decode(counts, self.pending, self.q, self.dq, self.effort)
        return self.q, self.dq

    def command(self, torque: np.ndarray) -> None:
        """A clipped command [N·m]: its RPDO, applied at the next SYNC."""
        self.pending = self.drive.permille(torque)


def run_trial(models: Models, config: FusionConfig, seed: int, record: bool = False,
              segments: int = 16, faults: Sequence[Fault] = (), detach: bool = False,
              fault_compensation: bool = True, steps: int | None = None) -> TrialResult:
    """Simulate one trial of the task with ``config``'s sensors and filter (fast path).

    :param seed: the trial's seed: the operator's path variation, the sensors'
        noise and bias (the same seed gives the same trial in every configuration).
    :param record: keep the time series (for the report's figures).
    :param segments: moves of the task (16 in the paper; fewer for short tests).
    :param faults: sensor faults (:class:`Fault`; drive faults need the node graph).
    :param detach: an unplugged sensor's cuff comes off too.
    :param fault_compensation: the fusion's degraded sets compensated (eq. 24), or not.
    :param steps: only the first periods (a test of what happens up to there; the
        metrics then cover only what ran of their window); default: the whole task.
    :raises ValueError: for a drive or control fault, or a fault before the tare.
    """
    if any(isinstance(f, DriveFault) for f in faults):
        raise ValueError("drive faults need the node graph (exo sim without --fast): "
                         "the fast path has no drives")
    if any(isinstance(f, ControlFault) for f in faults):
        raise ValueError("control faults need the node graph (exo sim without --fast): "
                         "the fast path has no control process to kill")
    p = Plant(models, config, seed, segments, faults, detach)
    arm = ArmRun(p, ControlCycle.build(
        config, {"fusion": {"fault_compensation": fault_compensation}}, models.arm), record)
    for _ in range(run_steps(p, steps)):
        p.measure()
        p.advance(arm.control())
    return arm.result(config, seed)


def run_steps(p: Plant, steps: int | None) -> int:
    """The periods a trial runs: the whole task, or its first ``steps``."""
    return p.steps if steps is None else max(0, min(int(steps), p.steps))


class ArmRun:
    """One arm's stack on its plant, a period at a time: the body of :func:`run_trial`'s
    loop, also the bimanual trial's per arm (:mod:`exo_sim.bimanual`).

    Each period: :meth:`Plant.measure` (and any forces added to it), then
    :meth:`control`, then :meth:`Plant.advance` with its torque.
    """

    def __init__(self, plant: Plant, cycle: ControlCycle, record: bool = False) -> None:
        self.plant, self.cycle = plant, cycle
        self.drives = SimDrives(cycle.drive, plant.dt)
        self.metrics = Metrics(plant, record)
        self.rest = tare_steps(plant.dt)
        self._zero = np.zeros(7)

    def control(self) -> np.ndarray:
        """The stack's period on the plant's measurements: returns the torque [N·m] the
        drives apply in it (the last RPDO's)."""
        p, cycle, drives = self.plant, self.cycle, self.drives
        readings = p.delivered()
        if p.k == self.rest:  # the brakes release on tared sensors (the cycle holds until then)
            cycle.tare()
            p.released = True
        applied = drives.applied()
        stamp = p.stamp()
        # The F/T stages' buffers, read by the metrics below before the next sample.
        wrenches = {s: cycle.sample(s, stamp, r) for s, r in readings.items()}
        q, dq = drives.feedback(p.encoder_counts())
        drives.command(cycle.step(stamp, q, dq))
        if p.released:
            self.metrics.add(p, wrenches, self._zero if cycle.gamma is None else cycle.gamma,
                             cycle.sensor_torques, applied)
        return applied

    def result(self, config: FusionConfig, seed: int) -> TrialResult:
        """The trial's metrics (after its last period)."""
        return self.metrics.result(self.plant, config, seed, self.cycle.fusion.fusion.events)
