"""The handle trial of any arm (:mod:`exo_sim.handle`) through the composed stack in a
process of its own, lock-step on ``/clock``.

As :mod:`exo_sim.graph` does EXO-UL8's trial: this process is the simulated robot
and the person's hand (:class:`~exo_sim.handle.HandlePlant`: the URDF's dynamics,
the hand's impedance on the handle) behind the real device emulators, the stack is
``python -m exo_bringup.composed`` on the arm's own parameter file (its
description, sensors, gains and drives), ``use_sim_time``. On 127.0.0.1:

* a Net F/T box (RDT over UDP) for each active wrench sensor: the handle's F/T
  (the trial has one), streaming the plant's reading;
* a CiA 402 drive per joint on the buses of the file's ``joint_can`` (``exo_udp``
  CAN), with its node ids, rated torques and scalings; the drive of a joint whose
  torque sensor is active carries the sensor's reading in its TPDO's torque actual
  (0x6077, :meth:`~exo_sim.handle.HandlePlant.torque_readings`, in whole ‰ of the
  rated torque, as :meth:`exo_bringup.plant.RigidBodyPlant.connect` wires the twin's),
  the others their applied torque.

Each period k, as :class:`~exo_sim.graph.LockstepGraph`: ``/clock`` = k·Δt; the
plant's kinematics and readings; the tare and the release at its period; the box's
datagram, then the SYNC on every bus (the stack's cycle runs on the drives' TPDOs);
every drive's RPDO and the cycle's ``joint_commands`` waited for; the handle trial's
metrics (:class:`~exo_sim.handle.HandleMetrics`) on the wrench and Γ̂ of that stamp
the stack published, as the fast path takes them from its cycle; the plant advances
with the torques the drives applied.

The same seed gives the same trial as :func:`~exo_sim.handle.run_handle_trial` to
round-off (tests/test_handle_graph.py): the fast path models what the wire carries
(the RDT's counts, 0x6077's ‰), so both paths feed the cycle the same numbers. For a
set without an F/T, the fast path's with ``hold_until_release=False`` and
``drives_up=DRIVES_UP``: the stack's cycle runs once the drives are up (nothing to
tare), a few periods in, and fuses and integrates on the arm the simulated brakes
still hold until the tare period, where the fast path by default holds it until the
release.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from exo_bringup.twin import rated_torque_mnm, twin_arm
from exo_core.messages import wrench_vector
from exo_drivers.cia402 import joint_scalings
from exo_fusion.kinematics import ArmKinematics
from exo_fusion.params import FusionConfig, load_config

from .graph import LockstepGraph, SimRobot, stack_parameters
from .handle import (DEFAULT_SEGMENTS, HandleError, HandleMetrics, HandleTrialResult,
                     encoder_counts, encoder_units, handle_setup)

#: The periods before every drive reports Operation Enabled in the lock-step graph (the
#: master's CiA 402 walk, one controlword a SYNC: Shutdown, Switch On, Enable Operation):
#: the composed cycle holds until then. Measured: the fast path with ``drives_up`` 3
#: gives the graph's trial bit for bit, 0-2 and 4-8 do not.
DRIVES_UP = 3


class HandleGraph(LockstepGraph):
    """The simulated robot of one handle trial, and the stack's process against it.

    :param params: the arm's ROS 2 parameter file (the stack's ``--params-file``; the
        drives, buses and node values come from it).
    :param config: its fusion config, with ``sensors`` and ``compensate`` as wanted
        (both go to the stack's fusion node); default: the file's.
    :param values: per node its parameter values (default: the file's,
        :func:`~exo_bringup.cycle.node_values`).
    :param arm: the kinematics (default: built from ``config.arm``).
    :param namespace, realtime, robot, wait, steps: as :class:`LockstepGraph`'s.
    :raises HandleError: for an arm or set the handle trial cannot run (no wrench
        sensor, a path out of reach, an active F/T other than the handle's).
    :raises ValueError: for drive parameters joint_can would refuse
        (:func:`~exo_bringup.twin.twin_arm`).
    :raises LockstepError: when the stack's process does not come up.
    """

    def __init__(self, params: str | Path, config: FusionConfig | None = None, seed: int = 0,
                 segments: int = DEFAULT_SEGMENTS, record: bool = False, *,
                 values: Mapping[str, Mapping[str, Any]] | None = None,
                 arm: ArmKinematics | None = None, namespace: str = "sim",
                 realtime: bool = False, robot: SimRobot | None = None, wait: bool = True,
                 steps: int | None = None) -> None:
        from exo_bringup.cycle import node_values

        config = load_config(params) if config is None else config
        values = node_values(params) if values is None else values
        self.setup = setup = handle_setup(config, seed, segments, values, arm)
        plant = setup.plant
        wrenches = setup.arm.layout.of_kind("wrench", config.sensors)
        if wrenches not in ((), (plant.sensor,)):
            raise HandleError(f"the handle trial reads one F/T, the handle's ({plant.sensor});"
                              f" the set has {', '.join(wrenches)}")
        self._boxes = wrenches
        drives = twin_arm(params)  # the file's drives and buses, as the twin reads them
        self.bus_layout = drives.buses
        self._node_ids = drives.node_ids
        self.n_joints = n = setup.arm.n_joints
        self.scalings = joint_scalings(setup.can, n)  # the fast path's (HandleDrives)
        self._rad_per_count, self._offset = encoder_units(self.scalings)
        #: The joint torque sensors' readings at this SYNC [N·m] (torque_source's).
        self._readings = np.array(plant.link_torque, dtype=float)
        super().__init__(None, params, config, seed, segments, record, namespace=namespace,
                         realtime=realtime, plant=plant, robot=robot, wait=wait, steps=steps)

    # --- what differs from EXO-UL8's ------------------------------------------------
    def new_metrics(self, record: bool) -> HandleMetrics:
        return HandleMetrics(self.plant, self.setup.arm.effort_limits, record)

    def release_step(self) -> int:
        return self.setup.rest

    def box_sensors(self) -> Sequence[str]:
        return self._boxes

    @property
    def node_ids(self) -> list[int]:
        return list(self._node_ids)

    def rated_torque(self) -> dict[int, int]:
        return rated_torque_mnm(self.setup.can["rated_torque"],
                                {nid: j for j, nid in enumerate(self._node_ids)})

    def wire_drive(self, drive: Any, j: int) -> None:
        """Joint j's drive: the plant's position; its torque into :attr:`_applied`; with
        an active torque sensor on the joint, the sensor's reading as torque actual
        (int16 ‰ of the rated torque, as the twin's :class:`~exo_bringup.plant.RigidBodyPlant`)."""
        scaling = self.scalings[j]
        drive.state_source = lambda: (int(self._counts[j]), 0)  # velocity: not mapped
        drive.torque_sink = lambda permille: self._applied.__setitem__(
            j, scaling.torque(permille))
        if self.plant.torque_sensed[j]:
            drive.torque_source = lambda: scaling.torque_permille(self._readings[j])

    def stack_overrides(self, ft: dict[str, tuple[str, int]],
                        buses: Sequence[tuple[int, Sequence[int]]], fault_compensation: bool,
                        side: str | None) -> dict[str, Any]:
        """:func:`~exo_sim.graph.stack_parameters`, and the set of ``config`` for the
        fusion (the stack's F/T nodes and its joint torque sensors follow it)."""
        out = stack_parameters(self.namespace, self.config, ft, buses, fault_compensation,
                               side, self.observations)
        out[f"/{self.namespace}/fusion"]["ros__parameters"]["sensors"] = \
            list(self.config.sensors)
        return out

    # --- a period -------------------------------------------------------------------
    def send(self) -> None:
        """The tare and the release at their period; the box's sample; the torque
        sensors' readings (from the period the stack's cycle fuses on, as the fast
        path draws them); then the SYNC on every bus."""
        p = self.plant
        if p.k == self._rest:  # the sensor tared (the stack commands from now on), brakes off
            self._tare()
            p.released = True
        self._period = self._now
        self._sending = list(self.boxes)
        for box in self.boxes.values():
            box.set_wrench(p.ft_reading)
            box.emit()
        if p.released or not self.boxes:  # the stack's cycle fuses them (it is ready)
            self._readings = p.torque_readings()
        self._counts = encoder_counts(p.q, self._rad_per_count, self._offset)
        self._rpdos = [d.rpdos for d in self.drives]
        for bus in self.buses:
            bus.sync()

    def collect(self) -> None:
        """Wait for every drive's RPDO and the cycle's ``joint_commands``."""
        now, rpdos = self._period, self._rpdos
        self.wait(lambda: all(d.rpdos > n for d, n in zip(self.drives, rpdos)),
                  "command at every drive after the SYNC", dds=False)
        self.wait(lambda: self._fresh("command", now), "command of this period")

    def finish(self) -> None:
        """The period's metrics (the stack's tared wrench and Γ̂ of its stamp), then the
        plant advances one period with the torques the drives applied."""
        p, now = self.plant, self._period
        if p.released:
            wrench = None
            if p.sensor in self.boxes and self._fresh_wrench(p.sensor, now):
                wrench = wrench_vector(self.wrenches[p.sensor])
            gamma = (np.array(self.last["gamma"].effort)
                     if not self.stopped and self._fresh("gamma", now) else None)
            self.metrics.add(p, wrench, gamma, self._applied)
        p.advance(self._applied.copy())

    def end(self) -> HandleTrialResult:
        result = super().end()
        assert isinstance(result, HandleTrialResult)
        return result


def run_handle_graph_trial(params: str | Path, config: FusionConfig | None = None,
                           seed: int = 0, segments: int = DEFAULT_SEGMENTS,
                           record: bool = False,
                           values: Mapping[str, Mapping[str, Any]] | None = None,
                           realtime: bool = False, steps: int | None = None,
                           graph_class: type[HandleGraph] = HandleGraph) -> HandleTrialResult:
    """One handle trial through the composed stack in its own process, lock-step (see the
    module docstring); the same result as :func:`~exo_sim.handle.run_handle_trial`.

    :param graph_class: the graph (a subclass: ``exo sim``'s, which a signal stops).
    :raises HandleError, ValueError: as :class:`HandleGraph`.
    :raises LockstepError: when the stack's process does not come up or stops answering.
    """
    return graph_class(params, config, seed, segments, record, values=values,
                       realtime=realtime, steps=steps).run_closed()

