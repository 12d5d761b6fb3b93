"""The CiA 402 master against emulated drives over real python-can virtual buses."""

from __future__ import annotations

import time

import numpy as np
import pytest

from can_helpers import NODE_IDS, SCALING, drives, start_emulators, unique_buses, wait_for
from exo_drivers import cia402
from exo_drivers.canopen_master import CiA402Master, parse_buses
from exo_drivers.cia402 import State
from exo_drivers.errors import DriverInitializationError, DriverOperationError


@pytest.fixture
def arm():
    specs = unique_buses()
    emulators = start_emulators(specs)
    faults: list[str] = []
    master = CiA402Master(NODE_IDS, [SCALING] * 7, parse_buses(specs), interface="virtual",
                          sync_period=0.002, command_timeout=0.05, heartbeat_period=0.05,
                          heartbeat_timeout=0.5, cycle_timeout=1.0, on_fault=faults.append,
                          # Master and drives share this process on a loaded machine: the
                          # drives' watchdogs get the margin its other timeouts have (the
                          # RPDO deadline defaults to twice cycle_timeout: 2 s), and the
                          # missed-cycle budget too (drives that fall behind their SYNCs
                          # under load count; the budget's own test sets its own).
                          consumer_heartbeat_time=1.0, missed_cycle_window=1000,
                          missed_cycle_budget=999)
    master.open()
    assert wait_for(lambda: all(s == State.OPERATION_ENABLED for s in master.feedback.states))
    yield master, drives(emulators), faults
    master.close()
    for e in emulators:
        e.close()


def test_start_up_configures_every_drive_over_sdo(arm):
    master, by_id, _ = arm
    for nid, drive in by_id.items():
        assert drive.mode == cia402.MODE_CYCLIC_SYNC_TORQUE
        assert drive.node.nmt.state == "OPERATIONAL"
        # Only TPDO1 (velocity is derived from position: no TPDO2) and RPDO1.
        assert [(cob, layout.entries) for cob, layout in drive._tpdos] == \
            [(cia402.tpdo_cob(1, nid), cia402.TPDO1)]
        assert drive._rpdo[1].entries == cia402.RPDO1
        assert drive.node.sdo[cia402.PRODUCER_HEARTBEAT_TIME].raw == 50
    # Both buses cycle, and heartbeats arrive from every drive.
    start = master.cycles
    assert wait_for(lambda: master.cycles > start + 20)
    assert wait_for(lambda: all(st.nmt_state == 5 for st in master.status.values()))


def test_feedback_in_si_units(arm):
    # Updated: the drives' own velocity (the second value of state_source) is no
    # longer sent (TPDO2 is gone); standing drives have a derived velocity of 0.
    master, by_id, _ = arm
    for j, nid in enumerate(NODE_IDS):
        counts, speed = 1000 * (j + 1), -500 * (j + 1)
        by_id[nid].state_source = lambda c=counts, v=speed: (c, v)
    expected_position = [SCALING.position(1000 * (j + 1)) for j in range(7)]
    assert wait_for(lambda: np.allclose(master.feedback.position, expected_position)
                    and np.all(master.feedback.velocity == 0.0))
    assert master.feedback.position[0] == pytest.approx(0.01)  # 1000 counts / (1000 · 100)


class Ramp:
    """A drive's state source: ``step`` more counts at every SYNC (the k-th TPDO1
    carries start + k·step), optionally stalling the emulator's receive thread."""

    def __init__(self, start: int, step: int, stall_every: int = 0) -> None:
        self.counts, self.step, self.stall_every, self.calls = start, step, stall_every, 0

    def __call__(self) -> tuple[int, int]:
        self.calls += 1
        self.counts += self.step
        if self.stall_every and self.calls % self.stall_every == 0:
            time.sleep(0.012)  # this bus's SYNCs queue up, its TPDO1s come in a burst
        return self.counts, 123456  # the drive's own velocity: not mapped, never seen


def test_velocity_is_derived_from_changing_positions_on_the_default_layout():
    """Three buses (the default layout), drives turning at constant speeds in both
    senses: every cycle's velocity is the ramp's, also when one bus lags and a
    cycle spans several SYNCs of the other buses' drives."""
    period = 0.002
    specs = unique_buses(((1, 2, 3), (4, 5, 6), (7,)))
    emulators = start_emulators(specs)
    by_id = drives(emulators)
    scalings = [cia402.JointScaling(1000.0, 1.0, 100.0, direction=(-1) ** j, offset=0.1 * j)
                for j in range(7)]
    steps = [3, 5, -7, 0, 11, -13, 2]  # [counts per SYNC]; drive 4 stands (at 0 counts)
    origins = [1000 * nid if k else 0 for nid, k in zip(NODE_IDS, steps)]
    ramps = {nid: Ramp(origins[j], steps[j], stall_every=25 if nid == 7 else 0)
             for j, nid in enumerate(NODE_IDS)}
    cycles: list[tuple[np.ndarray, np.ndarray]] = []
    master = CiA402Master(NODE_IDS, scalings, parse_buses(specs), interface="virtual",
                          sync_period=period, heartbeat_period=0.05, heartbeat_timeout=2.0,
                          cycle_timeout=2.0,
                          on_cycle=lambda fb: cycles.append((fb.position.copy(),
                                                             fb.velocity.copy())))
    try:
        with master:
            for nid, ramp in ramps.items():
                by_id[nid].state_source = ramp
            # Drive 7's stalls make a cycle span 1.7 SYNCs on average: 400 SYNCs give
            # about 230 cycles.
            assert wait_for(lambda: min(r.calls for r in ramps.values()) > 400, timeout=30)
    finally:
        for e in emulators:
            e.close()
    expected = np.array([s.rad_per_count * k / period for s, k in zip(scalings, steps)])
    # Both senses, with direction -1 on joints 2, 4 and 6.
    assert expected[0] > 0 > expected[1] and expected[2] < 0 < expected[5]
    # The cycles whose previous cycle saw every drive on its ramp already (under
    # load a lagging bus can bring a drive's first ramp samples in one cycle: its
    # difference then spans the jump from 0 counts to the ramp's origin).
    counts = np.array([[s.position_counts(q) for s, q in zip(scalings, pos)]
                       for pos, _ in cycles])
    start = np.array(origins) + np.array(steps)  # the first sample on the ramp
    on = [bool(np.all((c - start) * np.sign(steps) >= 0)) for c in counts]
    on_ramp = [i for i in range(1, len(cycles)) if on[i - 1]]
    assert len(on_ramp) > 50  # about 230 cycles; a loaded CI run had 100 on the ramp
    for i in on_ramp:
        np.testing.assert_allclose(cycles[i][1], expected, rtol=1e-9, atol=1e-12)
    # The stalls of drive 7's bus made some cycles span several SYNCs of drives 1-6
    # (their positions moved by more than one step from one cycle to the next).
    moved = np.diff(counts[on_ramp], axis=0)
    assert np.any(abs(moved[:, 0]) >= 2 * abs(steps[0]))


def test_stray_frames_on_the_unmapped_tpdo2_are_not_part_of_the_cycle(arm):
    import can

    master, _, _ = arm
    channel = master.buses[0].channel
    with can.Bus(interface="virtual", channel=channel) as bus:
        before = master.rejected_frames
        bus.send(can.Message(arbitration_id=cia402.tpdo_cob(2, 1), data=bytes(4),
                             is_extended_id=False))  # a velocity layout: ignored
        bus.send(can.Message(arbitration_id=cia402.tpdo_cob(2, 2), data=bytes(3),
                             is_extended_id=False))  # malformed: counted
        assert wait_for(lambda: master.rejected_frames == before + 1)
    start = master.cycles
    assert wait_for(lambda: master.cycles > start + 5) and master.fault is None


def test_commands_reach_the_drives_and_come_back_as_torque(arm):
    master, by_id, _ = arm
    torque = np.array([10.0, -20.0, 5.0, 1.0, -1.0, 0.5, 0.0])  # [N·m] at the joints
    expected = [SCALING.torque_permille(t) for t in torque]
    assert wait_for(lambda: master.command(torque) and
                    [by_id[n].applied_torque for n in NODE_IDS] == expected, timeout=2.0)
    assert wait_for(lambda: master.command(torque) and
                    np.allclose(master.feedback.effort, torque, atol=0.1), timeout=2.0)


def test_a_stale_command_is_never_applied(arm):
    master, by_id, _ = arm
    assert wait_for(lambda: master.command(np.full(7, 10.0)) and
                    by_id[1].applied_torque == 100, timeout=2.0)
    # No new command: after command_timeout (50 ms) the drives get zero torque.
    assert wait_for(lambda: all(by_id[n].applied_torque == 0 for n in NODE_IDS), timeout=2.0)
    assert master.stale_commands > 0


def test_emcy_takes_the_torque_off_the_arm_until_reset(arm):
    master, by_id, faults = arm
    by_id[5].fault(0x2310)
    assert wait_for(lambda: master.fault is not None)
    assert "EMCY 0x2310" in master.fault and "drive 5" in master.fault and len(faults) == 1
    assert wait_for(lambda: all(s != State.OPERATION_ENABLED for s in master.feedback.states))
    assert master.command(np.full(7, 10.0)) is False
    assert all(by_id[n].applied_torque == 0 for n in NODE_IDS)
    master.reset()  # fault reset on drive 5, all drives walked back up
    assert wait_for(lambda: all(s == State.OPERATION_ENABLED for s in master.feedback.states))
    assert wait_for(lambda: master.command(np.full(7, 1.0)) and by_id[5].applied_torque == 10)


@pytest.mark.parametrize("state", [State.SWITCH_ON_DISABLED, State.QUICK_STOP_ACTIVE, State.FAULT])
def test_a_drive_leaving_operation_enabled_latches_without_emcy(arm, state):
    """E.g. a released STO or a fault without EMCY: torque off, and no walk back up."""
    master, by_id, faults = arm
    assert wait_for(lambda: master.command(np.full(7, 10.0)) and by_id[1].applied_torque == 100)
    by_id[3].state = state  # the drive changes state by itself, no EMCY
    assert wait_for(lambda: master.fault is not None)
    assert "drive 3 left operation enabled" in master.fault
    assert wait_for(lambda: all(by_id[n].applied_torque == 0 for n in NODE_IDS))
    time.sleep(0.2)  # it stays down: nothing re-enables it without reset()
    assert by_id[3].state != State.OPERATION_ENABLED and master.command(np.ones(7)) is False
    master.reset()
    assert wait_for(lambda: master.command(np.ones(7)) and by_id[3].applied_torque == 10)


def test_non_finite_commands_raise(arm):
    master, _, _ = arm
    with pytest.raises(DriverOperationError, match="not finite"):
        master.command(np.array([np.nan] * 7))


def test_heartbeat_loss_takes_the_torque_off(arm):
    master, by_id, _ = arm
    by_id[3].stop_heartbeat()
    assert wait_for(lambda: (master.check_heartbeats(), master.fault)[1] is not None)
    assert "heartbeat of drive 3 lost" in master.fault
    assert wait_for(lambda: all(s != State.OPERATION_ENABLED for s in master.feedback.states))


def test_a_silent_drive_takes_the_torque_off(arm):
    master, by_id, _ = arm
    by_id[6].muted = True  # still on the bus (heartbeat), but no more TPDOs
    assert wait_for(lambda: (master.check_heartbeats(), master.fault)[1] is not None)
    assert "no complete cycle" in master.fault and "[6]" in master.fault
    # The master no longer hears the arm: Quick Stop, the drives brake and hold.
    assert wait_for(lambda: all(by_id[n].state == State.QUICK_STOP_ACTIVE for n in NODE_IDS))
    by_id[6].muted = False
    # A reset is refused while drive 6 is still silent, then goes.
    with pytest.raises(DriverOperationError, match="drive 6 silent"):
        master.reset()
    assert wait_for(lambda: not master.stop_causes())
    master.reset()  # quick stop active -> disable voltage -> walked back up
    assert wait_for(lambda: master.command(np.ones(7)) and by_id[6].applied_torque == 10)


def test_runs_at_the_default_one_millisecond_cycle():
    specs = unique_buses()
    emulators = start_emulators(specs)
    try:
        # The emulated drives share this process: at 1 ms they fall behind their SYNCs
        # on a loaded machine, which the missed-cycle budget counts and the drives'
        # consumer heartbeat (150 ms) may see, as a real drive that cannot keep the
        # cycle, and so may their RPDO deadline (by default 0.2 s: the master answers
        # a drive's TPDOs only once the cycle is complete; EMCY 0x8250 in 2 fresh-clone
        # runs). Not what this test is about: all relaxed.
        with CiA402Master(NODE_IDS, [SCALING] * 7, parse_buses(specs), interface="virtual",
                          consumer_heartbeat_time=1.0, rpdo_timeout=1.0, missed_cycle_budget=999,
                          missed_cycle_window=1000) as master:
            assert wait_for(lambda: master.cycles > 200)
            assert all(s == State.OPERATION_ENABLED for s in master.feedback.states), \
                master.fault
    finally:
        for e in emulators:
            e.close()


def test_wrong_rated_torque_is_refused_at_start_up():
    specs = unique_buses()
    emulators = start_emulators(specs, rated_torque=2000)  # 2 N·m, parameters say 1 N·m
    try:
        master = CiA402Master(NODE_IDS, [SCALING] * 7, parse_buses(specs), interface="virtual")
        with pytest.raises(DriverInitializationError, match="rated torque of 2 N·m"):
            master.open()
    finally:
        for e in emulators:
            e.close()


def test_a_missing_drive_is_refused_at_start_up():
    specs = unique_buses(((1, 2, 3), (4, 5, 6)))
    emulators = start_emulators(specs)
    bus_specs = [specs[0], specs[1] + ",7"]  # drive 7 is not on the bus
    try:
        master = CiA402Master(NODE_IDS, [SCALING] * 7, parse_buses(bus_specs),
                              interface="virtual", sdo_timeout=0.1)
        with pytest.raises(DriverInitializationError,
                           match="drive 7 on .*configuration over SDO failed"):
            master.open()
    finally:
        for e in emulators:
            e.close()


def test_a_real_bus_above_90_percent_is_refused_before_opening():
    with pytest.raises(DriverInitializationError, match="bus load above 90%"):
        CiA402Master(NODE_IDS, [SCALING] * 7, parse_buses(["can0=1,2,3,4,5,6,7"]),
                     interface="socketcan")
    # Four drives on one bus at 1 kHz: 55 + 4 · (135 + 95) µs = 97.5 %.
    with pytest.raises(DriverInitializationError, match=r"bus load above 90% \(can0 9\d%\)"):
        CiA402Master(NODE_IDS, [SCALING] * 7, parse_buses(["can0=1,2,3,4", "can1=5,6,7"]),
                     interface="socketcan")


def test_the_default_three_bus_layout_is_accepted_on_a_real_interface():
    from exo_drivers.joint_can_params import PARAMETERS

    # Constructing checks the load only; nothing is opened.
    master = CiA402Master(NODE_IDS, [SCALING] * 7, parse_buses(PARAMETERS["buses"].default),
                          interface="socketcan")
    assert master.bus_loads == pytest.approx({"can0": 0.745, "can1": 0.745, "can2": 0.285})


@pytest.mark.parametrize("index, what", [
    (cia402.MODES_OF_OPERATION_DISPLAY, "0x6061"),  # mode 10 not taken up
    (cia402.ABORT_CONNECTION_OPTION, "0x6007"),  # a drive that keeps its own reaction
])
def test_a_value_that_does_not_read_back_is_refused_at_start_up(index, what):
    specs = unique_buses()
    emulators = start_emulators(specs)
    # Drive 5 answers 0 for the object, whatever was written (a firmware that ignores it).
    drives(emulators)[5].node._read_callbacks.insert(
        0, lambda index_=index, **kw: 0 if kw["index"] == index_ else None)
    try:
        master = CiA402Master(NODE_IDS, [SCALING] * 7, parse_buses(specs), interface="virtual")
        with pytest.raises(DriverInitializationError, match=f"drive 5: object {what}.* reads back 0"):
            master.open()
    finally:
        for e in emulators:
            e.close()


def test_the_master_heartbeat_is_watched_by_every_drive(arm):
    master, by_id, _ = arm
    assert wait_for(lambda: all(d.master_heartbeats > 3 for d in by_id.values()))
    for d in by_id.values():
        entry = int.from_bytes(d.node.get_data(cia402.CONSUMER_HEARTBEAT_TIME, 1), "little")
        assert cia402.parse_consumer_heartbeat_entry(entry) == (127, 1000)
    # A closed master beats no more: each drive reacts by itself, with an EMCY 0x8130.
    # close()'s Shutdown (an RPDO, and an SDO to a drive last seen in Operation Enabled)
    # leaves Ready to Switch On, and the 0x6007 quick stop ends in Switch On Disabled; a
    # drive that confirmed neither is still in Operation Enabled: Quick Stop Active.
    master.close()
    assert wait_for(lambda: all(d.watchdog_events for d in by_id.values()))
    for d in by_id.values():
        event = d.watchdog_events[0]
        assert event.cause == "heartbeat"
        assert event.detection_delay <= event.limit + event.tick
        assert (event.old, event.new) in ((State.OPERATION_ENABLED, State.QUICK_STOP_ACTIVE),
                                          (State.READY_TO_SWITCH_ON, State.SWITCH_ON_DISABLED))
        assert d.state == event.new and d.applied_torque == 0
        assert cia402.EMCY_HEARTBEAT_ERROR in d.emcy_sent


def test_reset_is_refused_while_the_masters_heartbeat_thread_is_dead(arm):
    master, by_id, _ = arm
    assert not master.stop_causes()
    master._hb_stop.set()  # the thread ends (as it would on any unforeseen exit)
    wait_for(lambda: not master._hb_thread.is_alive(), what="the heartbeat thread's end")
    master.torque_off("test")
    with pytest.raises(DriverOperationError,
                       match=r"the master's heartbeat is not running \(its thread ended\)"):
        master.reset()
    assert master.fault == "test"  # still latched


def test_a_failing_heartbeat_send_is_a_stop_cause_and_no_silent_death(caplog):
    """The master's bus closed under it before any cycle (nobody sends SYNC): every
    heartbeat send fails. The thread goes on (and would beat again), the failure is
    logged once and refuses a reset."""
    specs = unique_buses()
    emulators = start_emulators(specs)
    master = CiA402Master(NODE_IDS, [SCALING] * 7, parse_buses(specs), interface="virtual",
                          sync_period=0.002, sync_producer=False)
    try:
        master.open()
        assert master.cycles == 0 and master.heartbeat_error is None
        sent = master.heartbeats_sent
        for net in master._networks.values():
            net.bus.shutdown()
        wait_for(lambda: master.heartbeat_error is not None, what="a failed heartbeat send")
        assert master._hb_thread.is_alive()
        causes = "; ".join(master.stop_causes())
        assert "the master's heartbeat is not running (send failed: " in causes
        with pytest.raises(DriverOperationError, match="master's heartbeat is not running"):
            master.reset()
        time.sleep(3 * master.master_heartbeat_period)  # more failed attempts: one log line
        assert master.heartbeats_sent == sent
        assert sum("master heartbeat not sent" in r.message for r in caplog.records) == 1
    finally:
        master.close()
        for e in emulators:
            e.close()


@pytest.mark.parametrize("kwargs, message", [
    ({"abort_connection_option": 0}, "abort_connection_option 0"),
    ({"consumer_heartbeat_time": 0.04, "master_heartbeat_period": 0.025}, "at least twice"),
    ({"consumer_heartbeat_time": 2.5}, "at most 2.0 s"),
    ({"rpdo_timeout": 0.1, "cycle_timeout": 0.1}, "longer than cycle_timeout"),
    ({"rpdo_timeout": -1.0}, "not in 0-65.535"),
])
def test_watchdog_settings_that_weaken_a_watchdog_are_refused(kwargs, message):
    specs = unique_buses()
    with pytest.raises(DriverInitializationError, match=message):
        CiA402Master(NODE_IDS, [SCALING] * 7, parse_buses(specs), interface="virtual", **kwargs)


def test_without_sync_producer_the_rpdo_deadline_is_not_written_nor_checked():
    master = CiA402Master(NODE_IDS, [SCALING] * 7, parse_buses(unique_buses()),
                          interface="virtual", sync_producer=False, rpdo_timeout=0.1,
                          cycle_timeout=0.5, consumer_heartbeat_time=2.0)
    assert master.watchdogs.rpdo_timeout == 0.0


def test_the_mode_display_may_follow_the_mode_a_few_reads_late():
    """0x6061 shows mode 10 only at the third read after 0x6060 was written (a drive
    switching modes): start-up polls it, and goes."""
    specs = unique_buses()
    emulators = start_emulators(specs)
    reads = []

    def lagging(index, **kw):
        if index == cia402.MODES_OF_OPERATION_DISPLAY:
            reads.append(index)
            return 0 if len(reads) < 3 else None
        return None

    drives(emulators)[5].node._read_callbacks.insert(0, lagging)
    master = CiA402Master(NODE_IDS, [SCALING] * 7, parse_buses(specs), interface="virtual",
                          consumer_heartbeat_time=1.0)
    try:
        master.open()
        assert len(reads) == 3
    finally:
        master.close()
        for e in emulators:
            e.close()


def test_missed_cycles_are_counted_per_drive_and_stop_the_arm_past_the_budget(arm):
    """Drive 5 loses the TPDO1 of every 10th SYNC (its heartbeat and the other
    cycles go on): counted for drive 5 only, exactly, then the budget (5 of the
    last 200 cycles) takes the torque off with a Quick Stop; a reset is refused
    until the window has passed."""
    master, by_id, faults = arm
    master.set_missed_cycle_budget(200, 5)
    assert master.sync_counted == "bus"  # virtual: each SYNC into its own queue first
    assert wait_for(lambda: all(n > 50 for n in master.syncs.values()))
    assert master.missed_cycles == {nid: 0 for nid in NODE_IDS}
    by_id[5].tpdo_loss_every = 10
    assert wait_for(lambda: master.fault is not None)
    assert "drive 5 missed" in master.fault and "of the last 200 cycles" in master.fault
    # Every drive, also those whose report of this cycle came after the stop (their
    # walk-down must not replace the Quick Stop before the SYNC applies it).
    assert wait_for(lambda: all(by_id[n].state == State.QUICK_STOP_ACTIVE for n in NODE_IDS))
    with pytest.raises(DriverOperationError, match="drive 5 missed"):
        master.reset()
    by_id[5].tpdo_loss_every = 0
    # Every lost frame counted (once the next block of frames confirms it), no other.
    assert wait_for(lambda: master.missed_cycles[5] == by_id[5].tpdos_lost)
    assert all(master.missed_cycles[n] == 0 for n in NODE_IDS if n != 5)
    assert wait_for(lambda: not master.stop_causes(), timeout=10)
    master.reset()
    assert wait_for(lambda: master.command(np.ones(7)) and by_id[5].applied_torque == 10)


def test_a_missed_cycle_budget_that_can_never_be_exceeded_is_refused():
    with pytest.raises(DriverInitializationError, match="missed_cycle_budget"):
        CiA402Master(NODE_IDS, [SCALING] * 7, parse_buses(unique_buses()), interface="virtual",
                     missed_cycle_window=100, missed_cycle_budget=100)


@pytest.mark.parametrize("latched, off", [
    (False, State.READY_TO_SWITCH_ON),
    (True, State.QUICK_STOP_ACTIVE),  # a Quick Stop latched before: brake and hold
])
def test_close_takes_the_torque_off_by_sdo_when_no_sync_comes_to_apply_it(latched, off):
    """The SYNC producer stalls (here the test, which produces it, stops) with the arm in
    Operation Enabled under torque: close()'s Shutdown RPDO waits for a SYNC that does
    not come, so the drives get Shutdown by SDO too, applied at once, their torque off
    (CI: a Ctrl-C'd arm's drives were still in Operation Enabled when its twin stopped).
    A SYNC that comes back finds them pre-operational: nothing enables them again. A
    drive that does not answer the SDO is reported, still enabled (its watchdog stops it).
    With a Quick Stop latched (the master lost the arm) the SDO carries Quick Stop."""
    import threading

    from exo_drivers.cia402_emulator import EmulatedDriveBus

    specs = unique_buses()
    emulators = [EmulatedDriveBus(b.channel, list(b.node_ids), listen_sync=False)
                 for b in parse_buses(specs)]
    stop = threading.Event()

    def produce_sync() -> None:
        while not stop.wait(0.002):
            for e in emulators:
                e.sync()

    producer = threading.Thread(target=produce_sync, daemon=True)
    producer.start()
    master = CiA402Master(NODE_IDS, [SCALING] * 7, parse_buses(specs), interface="virtual",
                          sync_producer=False, sync_period=0.002, command_timeout=5.0,
                          heartbeat_period=0.05, heartbeat_timeout=0.5, cycle_timeout=1.0,
                          consumer_heartbeat_time=1.0, missed_cycle_window=1000,
                          missed_cycle_budget=999)
    by_id = drives(emulators)
    deaf = by_id[4]
    try:
        master.open()
        assert wait_for(lambda: all(s == State.OPERATION_ENABLED for s in master.feedback.states))
        deaf.network.unsubscribe(0x600 + 4, deaf.node.sdo.on_request)  # its SDO goes deaf
        assert wait_for(lambda: master.command(np.full(7, 0.2))
                        and all(d.applied_torque != 0 for d in by_id.values()))
        stop.set()
        producer.join()
        if latched:
            master.torque_off("the test: the arm is lost", quick_stop=True)
        assert all(d.state == State.OPERATION_ENABLED for d in by_id.values())
        master.close()
        for nid, d in by_id.items():
            if nid != 4:
                assert d.state == off and d.applied_torque == 0, nid
        assert deaf.state == State.OPERATION_ENABLED and deaf.applied_torque != 0
        assert master.unconfirmed_torque_off == [4]
        for e in emulators:
            e.sync()  # the SYNC comes back
        for nid, d in by_id.items():
            if nid != 4:
                assert d.state == off and d.applied_torque == 0, nid
    finally:
        stop.set()
        master.close()
        for e in emulators:
            e.close()
