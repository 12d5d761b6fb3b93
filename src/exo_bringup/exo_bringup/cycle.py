"""One control cycle of one arm, in Procedure 1's order (pure: no ROS, no I/O).

The paper's controller is one 1 kHz cycle (Procedure 1, Fig. 2): read the
sensors, map and fuse their torques, step the admittance model, run the PD
law, command the drives. :class:`ControlCycle` composes the nodes' stages
in that order; it is the only copy of the per-cycle glue:

* the composed bringup (:mod:`exo_bringup.composed`) runs it from the CAN
  master's complete cycle, inside the nodes that own the stages;
* the simulation's fast path (:func:`exo_sim.trial.run_trial`) and
  ``exo replay`` run it on simulated or recorded inputs;
* nodes started one per process run the same stages per message.

Until every F/T stage is tared (``~/tare``, or :meth:`ControlCycle.tare`)
the cycle only holds the arm where it is (the PD bridge's bounded hold plus
g(θ): enabled drives do not let it sag) and the fusion sees no sample: an
untared sensor reads its cuff's weight and its offset as an interaction
wrench, which the admittance model would follow (:attr:`ControlCycle.ready`). It
holds, too, while the caller says the drives are not up (``released`` False: their
brakes carry any push, and a joint torque sensor would read it).

Per cycle (:meth:`ControlCycle.step`, on the joint state of SYNC k):

1. the F/T samples that arrived (:meth:`sample`: tare, health watch);
2. ``fusion``: a pending parameter change is taken in, health checked,
   eqs. 1-2 and 8-14, eq. 28's clamp (:class:`~exo_fusion.stage.FusionStage`);
3. the safe state, if the fusion latched or lifted it, reaches the
   admittance model (stops integrating) and the PD bridge (holds);
4. ``admittance``: eq. 16 from the measured posture, with the joint and
   velocity limits (:class:`~exo_admittance.stages.AdmittanceStage`);
5. ``pd_bridge``: PD on that reference, or the bounded hold, plus g(θ)
   (:class:`~exo_admittance.stages.PdStage`);
6. ``joint_can``: clipped to ``torque_limit``
   (:class:`~exo_drivers.stages.DriveCommandStage`); the drives apply it at
   SYNC k+1 (synchronous RPDOs).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from exo_admittance.stages import AdmittanceStage, PdStage, admittance_parameters, pd_parameters
from exo_core.names import ft_node
from exo_core.params import table_values
from exo_drivers.cia402 import joint_scalings
from exo_drivers.ft_sensor_params import parameter_table as ft_parameters
from exo_drivers.joint_can_params import PARAMETERS as CAN_PARAMETERS
from exo_drivers.stages import DriveCommandStage, FtStage
from exo_fusion.health import limits_from
from exo_fusion.kinematics import ArmKinematics
from exo_fusion.params import FusionConfig, describe_arm, load_config, read_parameter_file
from exo_fusion.stage import FusionStage

#: ft_sensor_node's default tare size (its ``tare_samples`` parameter).
TARE_SAMPLES: int = ft_parameters()["tare_samples"].default
#: The nodes whose stages make the cycle, as named in parameter files.
NODES = ("ft", "fusion", "admittance", "pd_bridge", "joint_can")


def node_values(path: str | Path) -> dict[str, dict[str, Any]]:
    """Each node's parameters in a ROS 2 parameter file (``/**`` and its own entry),
    as ROS gives them to the node; ``ft`` is the most distal F/T sensor's entry
    (``ft_wrist`` on EXO-UL8).

    :raises ParameterError: for a file that does not parse or an arm it describes badly.
    """
    arm = describe_arm(read_parameter_file(path))
    wrenches = arm.of_kind("wrench")
    # The most distal F/T sensor (EXO-UL8's wrist: in every feasible set).
    names = {"ft": ft_node(wrenches[-1] if wrenches else "wrist"), "fusion": "fusion",
             "admittance": "admittance", "pd_bridge": "pd_bridge", "joint_can": "joint_can"}
    return {key: read_parameter_file(path, node) for key, node in names.items()}


class ControlCycle:
    """The stages of one arm, run in Procedure 1's order.

    Build it from the nodes' stages (the composed bringup) or with
    :meth:`build` (the fast path, replay). After :meth:`step`:
    :attr:`gamma` (Γ̂ [N·m], None without output), :attr:`sensor_torques`
    (Γ_s rows of the configured sensors), :attr:`reference` ((θ^ref, θ̇^ref)
    or None); it returns the clipped command [N·m].
    """

    def __init__(self, fusion: FusionStage, admittance: AdmittanceStage, pd: PdStage,
                 drive: DriveCommandStage, ft: Mapping[str, FtStage]) -> None:
        self.fusion, self.admittance, self.pd, self.drive = fusion, admittance, pd, drive
        self.ft = dict(ft)
        self.gamma: np.ndarray | None = None
        self.reference: tuple[np.ndarray, np.ndarray] | None = None
        self.stopped = False  # the safe state as the admittance and PD stages saw it
        self._ready = False

    @classmethod
    def build(cls, config: FusionConfig, values: Mapping[str, Mapping[str, Any]] | None = None,
              arm: ArmKinematics | None = None) -> ControlCycle:
        """The stages as the nodes would build them from their parameters.

        :param config: the fusion contract (validated).
        :param values: per node of :data:`NODES`, its parameter values (defaults for
            the rest), e.g. from :func:`node_values`.
        :raises FusionError, AdmittanceError: for values the stages refuse.
        """
        values = values or {}
        arm = arm or ArmKinematics(side=str(values.get("fusion", {}).get("side", "right")),
                                   arm=config.arm)
        fusion_values = dict(values.get("fusion", {}))
        fusion = FusionStage(config, limits_from(fusion_values),
                             bool(fusion_values.get("fault_compensation", True)), arm)
        a = table_values(admittance_parameters(arm), values.get("admittance"))
        admittance = AdmittanceStage(config.time_constant, config.gain, config.sample_period,
                                     a["velocity_limit"], arm.lower_limits, arm.upper_limits,
                                     config.rest_posture)
        p = table_values(pd_parameters(arm), values.get("pd_bridge"))
        pd = PdStage(p["stiffness"], p["damping"], p["torque_limit"], p["hold_torque_limit"],
                     p["gravity_compensation"], arm)
        can = table_values(CAN_PARAMETERS, values.get("joint_can"))
        drive = DriveCommandStage(can["torque_limit"], joint_scalings(can, arm.n_joints))
        tare = int(values.get("ft", {}).get("tare_samples", TARE_SAMPLES))
        # An F/T stage (tare) per wrench sensor; joint torque sensors come with the state.
        return cls(fusion, admittance, pd, drive,
                   {s: FtStage(tare) for s in config.arm.of_kind("wrench", config.sensors)})

    @classmethod
    def from_file(cls, path: str | Path, compensate: bool | None = None,
                  arm: ArmKinematics | None = None) -> ControlCycle:
        """:meth:`build` from a ROS 2 parameter file.

        :param compensate: override the file's ``compensate``.
        :raises ParameterError, FusionError: for a refused file.
        """
        config = load_config(path)
        if compensate is not None:
            config = dataclasses.replace(config, compensate=compensate)
        return cls.build(config, node_values(path), arm)

    # --- the cycle ------------------------------------------------------------
    @property
    def ready(self) -> bool:
        """Every F/T stage has its bias: the fusion takes samples, the loop commands."""
        if not self._ready:
            self._ready = all(stage.tared for stage in self.ft.values())
        return self._ready

    def assume_tared(self) -> None:
        """The samples come tared already (a recorded ``ft/<sensor>/wrench``): ready now."""
        self._ready = True

    def tare(self) -> None:
        """``~/tare`` on every F/T stage (the mean of its buffered raw samples).

        :raises ValueError: for a sensor with no samples yet.
        """
        for stage in self.ft.values():
            stage.tare()

    def sample(self, sensor: str, stamp: int, raw: np.ndarray) -> np.ndarray:
        """A raw F/T sample [N, N·m] stamped ``stamp`` [ns]: into the tare buffer,
        tared, to the fusion once :attr:`ready`.

        :returns: the tared wrench (the F/T stage's buffer).
        """
        wrench = self.ft[sensor].take(raw)
        if self.ready:
            self.fusion.sample(sensor, stamp, wrench)
        return wrench

    def sample_tared(self, sensor: str, stamp: int, wrench: np.ndarray) -> None:
        """A wrench its F/T stage has tared already (the composed F/T node's
        :meth:`read`, or a recorded one) to the fusion once :attr:`ready`."""
        if self.ready:
            self.fusion.sample(sensor, stamp, wrench)

    def step(self, stamp: int, q: np.ndarray, dq: np.ndarray,
             effort: np.ndarray | None = None, periods: int | None = None,
             released: bool = True) -> np.ndarray:
        """Fusion, admittance, PD and the drive limit on the joint state at ``stamp`` [ns]
        (positions ``q`` [rad], velocities ``dq`` [rad/s], and the joint torque sensors'
        readings ``effort`` [N·m] on an arm that has them; ``periods``: the SYNC periods
        the joint state spans, :attr:`JointFeedback.periods
        <exo_drivers.canopen_master.JointFeedback.periods>`; None: from the stamps).
        Not ``released`` (the drives not yet up, their brakes on): hold, as before the
        tare; eq. 15 must not integrate a push the brakes carry (a set without an F/T
        has no tare to wait for).

        :returns: the command [N·m] for the drives (the drive stage's buffer).
        """
        self.admittance.observe(q)  # the admittance model starts from the measured posture
        if not (self.ready and released):  # hold where the arm is (plus its weight)
            self.gamma, self.reference = None, None
            return self.drive.limit(self.pd.hold(q, dq))
        gamma = self.fusion.cycle(stamp, q, effort, dq, periods)
        safe = self.fusion.state == "safe"
        if safe and not self.stopped:  # safety/stop = true: stop integrating, hold here
            self.admittance.stop()
            self.pd.stop(q)
        elif not safe and self.stopped:  # lifted by ~/reset
            self.admittance.resume()
            self.pd.resume()
            self.admittance.observe(q)
        self.stopped = safe
        self.gamma = gamma
        self.reference = None if gamma is None else self.admittance.step(gamma)
        if self.reference is not None and not self.pd.stopped:
            torque = self.pd.track(self.reference[0], self.reference[1], q, dq)
        else:
            torque = self.pd.hold(q, dq)
        return self.drive.limit(torque)

    @property
    def sensor_torques(self) -> np.ndarray:
        """Γ_s [N·m] of the configured sensors, in their order (zero for an inactive one)."""
        return self.fusion.sensor_torques
