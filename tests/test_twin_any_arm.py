"""The twin and the composed bringup of arms other than EXO-UL8: the 4-joint chain of
tests/arms.py (two F/T sensors, one bus of four drives) and the Franka Panda (seven
joint torque sensors, one flange F/T, three buses), over the real protocols on
127.0.0.1 (exo_udp CAN, RDT) and DDS."""

from __future__ import annotations

import json
import re
import signal
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from arms import FOUR_JOINTS, four_joint_arm, four_joint_drives
from conftest import CONFIG, free_port_base, wait_for
from exo_bringup.plant import MIN_INERTIA, JointPlant
from exo_bringup.twin import TwinProcess, arm_addresses, host_overrides, twin_arm
from exo_drivers.canopen_master import CiA402Master, parse_buses
from exo_drivers.cia402 import State, joint_scalings
from exo_drivers.netft import NetFTClient
from exo_fusion.kinematics import ArmKinematics
from exo_fusion.params import load_config

PANDA = CONFIG / "panda.yaml"


def panda_params(tmp_path: Path) -> Path:
    """config/panda.yaml as ROS gives it to an arm's nodes in a namespace (/right): a
    node section keyed ``/joint_can`` matches only a node /joint_can in the root
    namespace, so such keys are qualified ``/**/joint_can`` in a copy (the file itself
    when it has none)."""
    text = PANDA.read_text(encoding="utf-8")
    fixed = re.sub(r"^/(joint_can|pd_bridge|fusion|admittance):", r"/**/\1:", text,
                   flags=re.MULTILINE)
    if fixed == text:
        return PANDA
    path = tmp_path / "panda.yaml"
    path.write_text(fixed, encoding="utf-8")
    return path


def four_params(tmp_path: Path) -> Path:
    """The 4-joint arm's parameter file: its description, sensors and drives (on two
    buses: four drives on one are 98 % of a 1 Mbit/s bus at 1 kHz, which joint_can
    refuses)."""
    values = four_joint_arm(tmp_path)
    drives = {**four_joint_drives(), "buses": ["can0=1,2", "can1=3,4"]}
    doc = {"/**": {"ros__parameters": values},
           "/**/joint_can": {"ros__parameters": drives}}
    path = tmp_path / "four.yaml"
    path.write_text(yaml.safe_dump(doc), encoding="utf-8")
    return path


def master_of(params: Path, addresses, **kwargs) -> CiA402Master:
    """The host's master as joint_can builds it from the file, on the twin's buses."""
    drives = twin_arm(params).drives
    jc = dict(host_overrides(addresses)["joint_can"])
    n = len(drives["node_ids"])
    return CiA402Master(drives["node_ids"], joint_scalings(drives, n), parse_buses(jc["buses"]),
                        interface=jc["can_interface"], sync_period=drives["sync_period"],
                        sync_producer=jc["sync_producer"], sdo_timeout=2.0, **kwargs)


# --- the plant ------------------------------------------------------------------------

def test_the_plant_of_another_arm_comes_from_its_urdf(tmp_path):
    """n joints, the URDF's limits, the mass matrix's diagonal at the start posture (at
    least MIN_INERTIA), friction J/0.1 s; started at the rest posture."""
    import pinocchio as pin

    config = load_config(four_params(tmp_path))
    kin = ArmKinematics(arm=config.arm)
    plant = JointPlant.of_arm(1e-3, kin, config.rest_posture)
    q0 = np.asarray(config.rest_posture)
    assert plant.position.tolist() == q0.tolist() and plant.inertia.size == 4
    diagonal = np.diag(pin.crba(kin.model, kin.model.createData(), q0))
    np.testing.assert_allclose(plant.inertia, np.maximum(diagonal, MIN_INERTIA))
    np.testing.assert_allclose(plant.friction, plant.inertia / 0.1)
    np.testing.assert_allclose(plant.upper, [2.0] * 4)
    with pytest.raises(ValueError, match="gravity"):
        JointPlant(1e-3, inertia=[1.0], friction=[1.0], torque_sensors=[0])


def test_the_pandas_twin_is_its_urdfs_dynamics_so_the_observer_reads_no_one(tmp_path):
    """The Panda's twin plant (joint torque sensors): braked, each sensor reads g(θ);
    released, the URDF's rigid-body dynamics under the drives (pinocchio's ABA against
    a step of it here), each sensor reading the period's link torque; the fusion's
    momentum observer on those readings sees no one (its residual the model's
    integration error only), while the gravity-only g − τ_J would read the drives'
    own torque."""
    import pinocchio as pin

    from exo_bringup.plant import RigidBodyPlant
    from exo_fusion.observer import MomentumObserver

    config = load_config(panda_params(tmp_path))
    kin = ArmKinematics(arm=config.arm)
    plant = RigidBodyPlant(1e-3, kin, config.rest_posture, torque_sensors=range(7))
    q0 = plant.position.copy()
    np.testing.assert_allclose([plant.torque_reading(j) for j in range(7)], kin.gravity(q0),
                               atol=1e-12)
    plant.step(np.zeros(7), released=False)  # braked: held, reading gravity
    np.testing.assert_allclose(plant.position, q0, atol=0)
    data = kin.model.createData()
    observer = MomentumObserver(kin.model, 1e-3, config.observer_gain)
    worst, gravity_only = 0.0, 0.0
    readings = np.empty(7)
    for k in range(500):
        # A torque of the drives' own, small enough on the light wrist to stay off the stops.
        torque = np.array(kin.gravity(plant.position)) + np.array(
            [2.0, 2.0, 2.0, 2.0, 0.2, 0.2, 0.05]) * np.sin(0.02 * k + np.arange(7))
        q, v = plant.position.copy(), plant.velocity.copy()
        ended = plant.link_torque.copy()  # τ_J of the period that ends at this SYNC
        expected = v + 1e-3 * pin.aba(kin.model, data, q, v, torque - plant.friction * v)
        for j in range(7):  # the drives hand in their torques one by one, each then
            plant.take(j, float(torque[j]))  # reading its sensor (the TPDO's torque actual)
            readings[j] = plant.torque_reading(j)
        # Every sensor of the SYNC reads the period that ended at it, also the last
        # drive's, whose torque moved the arm on (it must not read the period to come).
        np.testing.assert_array_equal(readings, ended)
        observer.update(q, v, readings)  # the SYNC's joint state: θ, θ̇ and τ_J at it
        if k > 20:
            worst = max(worst, float(np.abs(observer.residual).max()))
            gravity_only = max(gravity_only, float(np.abs(
                np.array(kin.gravity(q)) - ended).max()))
        assert np.all((kin.lower_limits < plant.position) & (plant.position < kin.upper_limits))
        np.testing.assert_allclose(plant.velocity, expected, atol=1e-12)
    assert worst < 0.1 < 1.0 < gravity_only, (worst, gravity_only)


def test_the_four_joint_twin_has_a_drive_per_joint_and_a_box_per_ft_sensor(tmp_path):
    params = four_params(tmp_path)
    base = free_port_base()
    with TwinProcess(params, "right", port_base=base) as twin:
        ready = json.loads(twin.stdout.splitlines()[0])["ready"]
        assert ready == {"namespace": "right",
                         "ft": {"mid": f"127.0.0.1:{base}", "tip": f"127.0.0.1:{base + 1}"},
                         "can": [f"udp://127.0.0.1:{base + 10}=1,2",
                                 f"udp://127.0.0.1:{base + 11}=3,4"]}
        assert twin.addresses == arm_addresses(params, "right", base)
        master = master_of(params, twin.addresses)
        client = NetFTClient(*twin.addresses.ft["tip"])
        try:
            master.open()
            wait_for(lambda: all(s == State.OPERATION_ENABLED for s in master.feedback.states),
                     timeout=20, what="the four drives in operation enabled")
            assert master.feedback.position.size == 4
            # The plant starts at the file's rest posture.
            np.testing.assert_allclose(master.feedback.position, [0.0, 0.3, 0.0, -0.3],
                                       atol=1e-3)
            before = master.feedback.position.copy()
            torque = np.array([0.0, 0.0, 0.0, 1.0])  # [N·m] on j4
            master.on_cycle = lambda fb: master.command(torque)
            wait_for(lambda: master.feedback.position[3] - before[3] > 0.01, timeout=20,
                     what="j4 to move under torque")
            np.testing.assert_allclose(master.feedback.position[:3], before[:3], atol=1e-9)
            # No torque sensor: torque actual is the applied torque (1 N·m, in 10 ‰ steps).
            np.testing.assert_allclose(master.feedback.effort, torque, atol=1e-9)
            client.start_streaming()
            twin.set_wrench("tip", [0.5, 0, 0, 0, 0, 0.01])
            wait_for(lambda: (s := client.poll()) is not None and abs(s.wrench[0] - 0.5) < 1e-5,
                     timeout=20, what="the tip box's wrench")
        finally:
            master.close()
            client.close()
        summary = twin.stop()
    assert sorted(summary["drives"]) == ["1", "2", "3", "4"]
    assert summary["sensors"] == ["mid", "tip"] and "torque_sensors" not in summary
    assert len(summary["plant"]["position"]) == 4 and summary["cycles"]["complete"] > 20


def test_the_panda_twin_has_one_box_and_reports_each_joints_torque_sensor(tmp_path):
    """One box (the flange F/T), none for t1..t7; each drive's torque actual is its
    torque sensor's reading: g(θ), braked or held by the host (0.02 N·m a ‰)."""
    params = panda_params(tmp_path)
    base = free_port_base()
    config = load_config(params)
    kin = ArmKinematics(arm=config.arm)
    with TwinProcess(params, "right", port_base=base) as twin:
        ready = json.loads(twin.stdout.splitlines()[0])["ready"]
        assert ready["ft"] == {"ft": f"127.0.0.1:{base}"}
        assert ready["can"] == [f"udp://127.0.0.1:{base + 10}=1,2,3",
                                f"udp://127.0.0.1:{base + 11}=4,5,6",
                                f"udp://127.0.0.1:{base + 12}=7"]
        master = master_of(params, twin.addresses)
        # The twin feels gravity (the URDF's dynamics): the host holds the arm with g(θ).
        first: list[np.ndarray] = []

        def hold(fb) -> None:
            if not first:  # braked still: the twin's start posture
                first.append(fb.position.copy())
            master.command(np.array(kin.gravity(fb.position)))

        master.on_cycle = hold
        try:
            master.open()
            wait_for(lambda: master.cycles > 50, timeout=20, what="cycles")
            q = master.feedback.position.copy()
            # The plant starts at the file's rest posture (the first cycle, braked; later
            # it may sag a few mrad: the cycles between the enable and the host's g(θ),
            # more of them on a loaded machine).
            np.testing.assert_allclose(first[0], config.rest_posture, atol=1e-3)
            resolution = 0.2 * 100 / 1000  # rated_torque x gear_ratio / 1000 [N·m/‰]
            np.testing.assert_allclose(master.feedback.effort, kin.gravity(q),
                                       atol=resolution / 2 + 1e-9)
            assert np.abs(master.feedback.effort).max() > 10  # J4 carries ~22 N·m
        finally:
            master.close()
        summary = twin.stop()
    assert summary["sensors"] == ["ft"]
    assert summary["torque_sensors"] == [f"t{i}" for i in range(1, 8)]
    assert sorted(summary["drives"]) == [str(i) for i in range(1, 8)]


# --- the composed bringup of the Panda ------------------------------------------------

def test_exo_bringup_of_the_panda_fuses_its_torques_and_ends_on_sigint(tmp_path):
    """``exo bringup panda.yaml --emulate`` as a process: an F/T node for ft only, the
    drives' torque actual in joint_states' effort, fused torques at hundreds a second;
    nobody touching it, the arm holds still (the file's noise and observer gain reach the
    filter: on the defaults J2 and J4 swung 0.3 rad); a SIGINT ends it with the torque
    off and status 0."""
    import sys

    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import JointState

    from ros_processes import Probe, Process, assert_clean_exit

    params = panda_params(tmp_path)
    joints = list(load_config(params).arm.joints)
    cmd = [sys.executable, "-m", "exo_tools.cli", "bringup", str(params), "--emulate",
           "--namespace", "panda", "--port-base", str(free_port_base())]
    with Probe() as probe, Process(cmd) as bringup:
        fused = probe.collect(JointState, "/panda/fusion/joint_torques", 100)
        states = probe.collect(JointState, "/panda/joint_states", qos_profile_sensor_data)
        probe.spin_until(lambda: len(fused) > 300 or not bringup.running(), 90,
                         "300 fused torques")
        assert bringup.running(), bringup.stderr
        start, first_state, t0 = len(fused), len(states), time.monotonic()
        probe.spin_until(lambda: time.monotonic() - t0 > 2.0, 6)
        rate = (len(fused) - start) / (time.monotonic() - t0)
        # Still: within a few mrad and |Γ̂| the model's error, where the swing was 0.3 rad
        # and 6 N·m (43 mrad within these 2 s). Measured 0.1-1.4 mrad and < 0.07 N·m on a
        # quiet machine, 13 mrad (J6) and 0.10 N·m in a loaded CI run (late cycles).
        swing = np.ptp([m.position for m in states[first_state:]], axis=0)
        gamma = np.abs([m.effort for m in fused[start:]]).max(axis=0)
        assert swing.max() < 0.03 and gamma.max() < 0.5, (swing, gamma)
        assert list(fused[-1].name) == joints and len(fused[-1].effort) == 7
        assert np.all(np.isfinite(fused[-1].effort))
        effort = np.array(states[-1].effort)
        assert effort.size == 7 and np.abs(effort).max() > 10  # g(θ) through t1..t7
        assert ("/panda", "ft_ft") in probe.node_names()
        assert not {n for ns, n in probe.node_names() if ns == "/panda" and n.startswith("ft_t")}
        code = bringup.stop(signal.SIGINT, timeout=60)
    assert_clean_exit(bringup, code)
    assert "/panda running panda.urdf" in bringup.stdout
    assert "torque off at every drive" in bringup.stderr + bringup.stdout
    assert rate > 200, rate


def test_the_four_joint_arm_composed_against_its_twin_follows_a_push_as_eq_16_says(tmp_path):
    """ArmGraph (this process) against the 4-joint twin: F/T nodes mid and tip, the
    description to fusion, admittance and PD bridge; a wrench at the tip settles the arm
    on θ = θ_0 + a Γ̂ (eq. 15 in steady state, tracked by the PD loop)."""
    from exo_bringup.bringup import ArmGraph

    params = four_params(tmp_path)
    config = load_config(params)
    graph = ArmGraph(params, namespace="four", emulate=True, port_base=free_port_base())
    try:
        assert sorted(n.get_name() for n in graph.nodes) == [
            "admittance", "ft_mid", "ft_tip", "fusion", "joint_can", "pd_bridge"]
        for name in ("admittance", "pd_bridge"):
            assert list(graph.node(name).arm.joint_names) == list(FOUR_JOINTS)
        can, fusion = graph.node("joint_can"), graph.node("fusion")
        graph.spin_for(1.0)
        assert can.master.fault is None and can.master.cycles > 100
        start = can.master.feedback.position.copy()
        graph.apply_wrench("tip", [0.0, 2.0, 0.0, 0.0, 0.0, 0.0])
        graph.spin_for(3.0)
        assert can.master.fault is None
        gamma = fusion.filter.estimate.copy()
        predicted = np.clip(np.asarray(config.gain) * gamma + config.rest_posture,
                            fusion.arm.lower_limits, fusion.arm.upper_limits)
        moved = can.master.feedback.position
        assert np.max(np.abs(moved - start)) > 0.02  # the arm moved
        np.testing.assert_allclose(moved, predicted, atol=0.005)
    finally:
        graph.close()


def test_the_composed_arm_holds_until_every_drive_is_operation_enabled(tmp_path):
    """The Panda with its joint torque sensors alone (no F/T, so no tare to wait for)
    composed in this process against its twin: until every drive reports Operation
    Enabled the cycle holds (no reference: eq. 15 must not integrate a push the brakes
    carry), at the start and again while joint_can's reset walks the drives back up
    after a torque-off; otherwise it runs."""
    import rclpy

    from exo_bringup.composed import ComposedArm
    from exo_bringup.twin import twin_overrides

    text = PANDA.read_text(encoding="utf-8")
    alone = text.replace("sensors: [t1, t2, t3, t4, t5, t6, t7, ft]",
                         "sensors: [t1, t2, t3, t4, t5, t6, t7]")
    assert alone != text
    params = tmp_path / "panda_torques.yaml"
    params.write_text(alone, encoding="utf-8")
    base = free_port_base()
    #: Each cycle: (released, reference given, every drive up, no torque-off latched).
    log: list[tuple[bool, bool, bool, bool]] = []

    class Logged(ComposedArm):
        def _cycle(self, fb):  # every cycle from the first (the hook calls this)
            stamp = super()._cycle(fb)
            master = self.can.master
            log.append((self._released, self.cycle.reference is not None,
                        master.operational, master.fault is None))
            return stamp

    def references_after(n: int) -> int:
        return sum(reference for _, reference, _, _ in log[n:])

    with TwinProcess(params, "panda", port_base=base):
        context = rclpy.Context()
        rclpy.init(args=["--ros-args", "--params-file", str(params)], context=context)
        arm = None
        try:  # (no executor: the cycle runs in the CAN thread, on the drives' TPDOs)
            arm = Logged(context, namespace="panda",
                         overrides=twin_overrides("panda", base, params))
            assert wait_for(lambda: references_after(0) > 200, 30), log[:20]
            master = arm.can.master
            master.torque_off("test: a torque-off, then joint_can's reset")
            off = len(log)
            assert wait_for(lambda: len(log) > off + 50, 10)
            master.reset(force=True)
            again = len(log)
            assert wait_for(lambda: references_after(again) > 200, 30), log[again:again + 20]
            entries = list(log)  # before the close's torque-off
        finally:  # as composed.main ends: the arm (torque off), then the context
            if arm is not None:
                arm.close()
            rclpy.try_shutdown(context=context)
            context.destroy()
    start = [e for e in entries[:off] if not e[0]]
    assert start, "no cycle before the drives were up: the test cannot see the hold"
    walk = [e for e in entries[again:] if not e[0]]
    assert walk, "no cycle while the reset walked the drives up"
    assert not any(reference for _, reference, _, _ in start + walk), start + walk
    # Released only with every drive up, unless a torque-off is latched (kept through it).
    assert all(up for released, _, up, clear in entries if released and clear)
    assert all(e[0] for e in entries[off:again])  # through the latched torque-off
