"""The drives stop by themselves when the master goes: its process killed (SIGKILL)
or frozen (SIGSTOP) mid-motion, or the bus between it and the drives cut.

Real processes and real signals: the master (CiA402Master) runs in a child process
on the ``exo_udp`` transport (127.0.0.1), the emulated drives in this process. The
drives' watchdogs are the ones the master configured over SDO (consumer heartbeat
0x1016, abort connection 0x6007, RPDO1 deadline 0x1400 sub 5). No wall-clock
assertion: the bound is the emulator's own record (the last frame it watched →
its reaction, against the configured time plus its monitoring tick); the waits
are generous. Each run's delays are printed (``-s``) for docs/faults.md.
"""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
import threading
import uuid
from collections.abc import Iterator

import numpy as np
import pytest

from conftest import REPO, wait_for
from exo_drivers import cia402
from exo_drivers.canopen_master import CiA402Master, parse_buses
from exo_drivers.cia402 import JointScaling, State
from exo_drivers.cia402_emulator import MAX_SKIPPED_TICKS, EmulatedDriveBus
from exo_drivers.errors import DriverOperationError

NODE_IDS = [1, 2, 3]
CONSUMER_TIME = 0.15  # [s] the joint_can default
MASTER_HEARTBEAT = 0.025  # [s] the joint_can default
TORQUE = 5.0  # [N·m] commanded at every joint: 50 ‰ (rated 1 N·m, gear 100)

#: The master process: opens the arm, then commands TORQUE every 2 ms until killed.
MASTER = """
import sys, time
import numpy as np
from exo_drivers.canopen_master import CiA402Master, parse_buses
from exo_drivers.cia402 import JointScaling, State
port, rpdo_timeout, consumer, cycle_timeout = (int(sys.argv[1]), float(sys.argv[2]),
                                               float(sys.argv[3]), float(sys.argv[4]))
ids = [1, 2, 3]
master = CiA402Master(
    ids, [JointScaling(1000.0, 1.0, 100.0)] * 3,
    parse_buses([f"udp://127.0.0.1:{port}=" + ",".join(map(str, ids))]),
    interface="exo_udp", sync_period=0.002, command_timeout=0.05,
    heartbeat_timeout=30.0, cycle_timeout=cycle_timeout, master_heartbeat_period=%(hb)r,
    consumer_heartbeat_time=consumer, rpdo_timeout=rpdo_timeout)
master.open()
ready = False
while True:
    master.command(np.full(3, %(torque)r))
    if not ready and all(s == State.OPERATION_ENABLED for s in master.feedback.states):
        print("ready", flush=True)
        ready = True
    time.sleep(0.002)
""" % {"hb": MASTER_HEARTBEAT, "torque": TORQUE}

#: A bare hub: the cable between the master and the drives (both its clients).
HUB = """
from exo_drivers.udpcan import UdpCanBus
bus = UdpCanBus("udp-hub://127.0.0.1:0")
print(bus.address[1], flush=True)
while True:
    bus.recv(0.5)
"""


def _python(code: str, *args: object) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-c", code, *map(str, args)], cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _end(proc: subprocess.Popen[str]) -> None:
    if proc.poll() is None:
        os.kill(proc.pid, signal.SIGCONT)  # a frozen one too
        proc.kill()
    _, err = proc.communicate(timeout=10)
    if err.strip():
        print(f"child {proc.pid} stderr: {err[-3000:]}")


def _line(proc: subprocess.Popen[str], timeout: float = 60.0) -> str:
    assert proc.stdout is not None
    if not select.select([proc.stdout], [], [], timeout)[0]:
        pytest.fail(f"no line from the child in {timeout} s")
    line = proc.stdout.readline()
    if not line:
        _, err = proc.communicate(timeout=10)
        pytest.fail(f"child ended before its first line: {err[-2000:]}")
    return line.strip()


class Rig:
    """Drives (this process), the master (a child), optionally a hub (a child)."""

    def __init__(self, rpdo_timeout: float, via_hub: bool,
                 consumer_time: float = CONSUMER_TIME, cycle_timeout: float = 30.0) -> None:
        self.master: subprocess.Popen[str] | None = None
        self.drives_bus: EmulatedDriveBus | None = None
        self.hub = _python(HUB) if via_hub else None
        try:
            self._start(rpdo_timeout, consumer_time, cycle_timeout)
        except BaseException:
            self.close()  # no child outlives a failed set-up
            raise

    def _start(self, rpdo_timeout: float, consumer_time: float, cycle_timeout: float) -> None:
        if self.hub is not None:
            port = int(_line(self.hub))
            self.drives_bus = EmulatedDriveBus(f"udp://127.0.0.1:{port}", NODE_IDS,
                                               interface="exo_udp")
        else:
            self.drives_bus = EmulatedDriveBus("udp-hub://127.0.0.1:0", NODE_IDS,
                                               interface="exo_udp")
            port = self.drives_bus.network.bus.address[1]
        self.drives = list(self.drives_bus.drives.values())
        self.master = _python(MASTER, port, rpdo_timeout, consumer_time, cycle_timeout)
        assert _line(self.master) == "ready"
        # Mid-motion: every drive applies the commanded torque.
        assert wait_for(lambda: all(d.applied_torque == 50 for d in self.drives),
                        what="the commanded torque at every drive")
        assert all(d.state == State.OPERATION_ENABLED and not d.watchdog_events
                   for d in self.drives)

    def close(self) -> None:
        for proc in (self.master, self.hub):
            if proc is not None:
                _end(proc)
        if self.drives_bus is not None:
            self.drives_bus.close()

    def quick_stopped(self, cause: str, limit: float) -> list[float]:
        """Wait until every drive is in Quick Stop Active by its own watchdog ``cause``;
        check each one's record; the delays [s]."""
        try:
            wait_for(lambda: all(d.state == State.QUICK_STOP_ACTIVE for d in self.drives),
                     what="every drive in quick stop active")
        except BaseException:
            for d in self.drives:
                print(d.node_id, d.state, d.watchdog_events, d.events[-3:], d.master_heartbeats)
            raise
        delays = []
        code = cia402.EMCY_HEARTBEAT_ERROR if cause == "heartbeat" else cia402.EMCY_RPDO_TIMEOUT
        for d in self.drives:
            event = d.watchdog_events[0]
            assert (event.cause, event.old, event.new) == \
                (cause, State.OPERATION_ENABLED, State.QUICK_STOP_ACTIVE)
            assert event.limit == pytest.approx(limit)
            # The logical bound: the previous check found the frame fresh; the reaction
            # follows the check that found it expired.
            assert limit < event.detection_delay <= event.limit + event.tick
            # The tick spans skipped + 1 monitoring ticks; a flooded bus holds the check
            # off for MAX_SKIPPED_TICKS at most.
            assert 0 <= event.skipped <= MAX_SKIPPED_TICKS
            assert event.last_seen < event.detected <= event.monotonic
            assert d.applied_torque == 0 and d.target_torque == 0  # at once, no SYNC needed
            assert code in d.emcy_sent
            assert d.events[-1].cause == cause and d.events[-1].new == State.QUICK_STOP_ACTIVE
            delays.append(event.delay)
        print(f"\nwatchdog {cause}: delays [ms] " +
              " ".join(f"{x * 1e3:.1f}" for x in delays) + " detection [ms] " +
              " ".join(f"{d.watchdog_events[0].detection_delay * 1e3:.1f}" for d in self.drives) +
              " ticks [ms] " + " ".join(f"{d.watchdog_events[0].tick * 1e3:.1f}"
                                        for d in self.drives))
        return delays


@pytest.fixture
def rig(request) -> Iterator[Rig]:
    r = Rig(*request.param)
    try:
        yield r
    finally:
        r.close()


@pytest.mark.parametrize("rig", [(0.0, False)], indirect=True)
def test_a_killed_master_quick_stops_every_drive_by_heartbeat(rig):
    rig.master.send_signal(signal.SIGKILL)
    rig.master.wait(timeout=10)
    rig.quick_stopped("heartbeat", CONSUMER_TIME)


@pytest.mark.parametrize("rig", [(0.0, False)], indirect=True)
def test_a_frozen_master_quick_stops_every_drive_by_heartbeat(rig):
    rig.master.send_signal(signal.SIGSTOP)
    rig.quick_stopped("heartbeat", CONSUMER_TIME)


@pytest.mark.parametrize("rig", [(0.0, True)], indirect=True)
def test_a_cut_bus_quick_stops_every_drive_by_heartbeat(rig):
    rig.hub.send_signal(signal.SIGKILL)  # the cable between master and drives
    rig.hub.wait(timeout=10)
    rig.quick_stopped("heartbeat", CONSUMER_TIME)


# cycle_timeout below the RPDO deadline, as the master requires.
@pytest.mark.parametrize("rig", [(0.1, False, 0.4, 0.09)], indirect=True)
def test_the_rpdo_deadline_stops_the_drives_before_the_heartbeat(rig):
    """With the RPDO1 deadline (shorter here than the consumer heartbeat time), a
    killed master is caught by it first."""
    rig.master.send_signal(signal.SIGKILL)
    rig.master.wait(timeout=10)
    rig.quick_stopped("rpdo", 0.1)


@pytest.mark.parametrize("interface", ["virtual", "exo_udp"])
def test_a_stuck_control_path_stops_the_heartbeat_and_every_drive(interface):
    """The receive thread alive but stuck (here in on_cycle, as a hung composed control
    cycle would be): no complete cycle, so the master withholds its heartbeat and every
    drive quick-stops by its consumer heartbeat, though the process lives. Without the
    RPDO deadline (rpdo_timeout 0: as with sync_producer false) nothing else stops the
    drives, which hold the last torque meanwhile. Unstuck, the heartbeat resumes and a
    reset brings the arm back. Master and drives in this process: the receive thread
    is canopen's notifier (virtual) or the master's own select thread (exo_udp)."""
    stuck, release = threading.Event(), threading.Event()

    def on_cycle(fb) -> None:
        master.command(np.full(3, TORQUE))
        if stuck.is_set():
            release.wait(60)  # alive, not receiving

    if interface == "virtual":
        channel = f"exo-stuck-{uuid.uuid4().hex[:8]}"
        drives_bus = EmulatedDriveBus(channel, NODE_IDS)
    else:
        drives_bus = EmulatedDriveBus("udp-hub://127.0.0.1:0", NODE_IDS, interface="exo_udp")
        channel = f"udp://127.0.0.1:{drives_bus.network.bus.address[1]}"
    drives = list(drives_bus.drives.values())
    master = CiA402Master(
        NODE_IDS, [JointScaling(1000.0, 1.0, 100.0)] * 3,
        parse_buses([f"{channel}=" + ",".join(map(str, NODE_IDS))]), interface=interface,
        sync_period=0.002, command_timeout=0.05, heartbeat_timeout=5.0, cycle_timeout=0.1,
        master_heartbeat_period=MASTER_HEARTBEAT, consumer_heartbeat_time=CONSUMER_TIME,
        rpdo_timeout=0.0, on_cycle=on_cycle)
    try:
        master.open()
        wait_for(lambda: all(d.applied_torque == 50 for d in drives),
                 what="the commanded torque at every drive")
        stuck.set()
        wait_for(lambda: all(d.state == State.QUICK_STOP_ACTIVE for d in drives),
                 what="every drive in quick stop active")
        assert master.receiving  # the thread lives: only the missing cycles tell
        assert "no complete cycle" in (master.heartbeat_withheld or "")
        for d in drives:
            (event,) = d.watchdog_events
            assert (event.cause, event.old, event.new) == \
                ("heartbeat", State.OPERATION_ENABLED, State.QUICK_STOP_ACTIVE)
            assert CONSUMER_TIME < event.detection_delay <= event.limit + event.tick
            assert event.skipped <= MAX_SKIPPED_TICKS
            assert d.applied_torque == 0
        with pytest.raises(DriverOperationError, match="the master's heartbeat is not running "
                                                       r"\(withheld: no complete cycle"):
            master.reset()
        stuck.clear()
        release.set()
        # What queued meanwhile is taken first: the drives' EMCY 0x8130 among it.
        wait_for(lambda: all((cia402.EMCY_HEARTBEAT_ERROR, 0x11) in master.status[n].emcy
                             for n in NODE_IDS), what="every drive's EMCY at the master")
        wait_for(lambda: not master.stop_causes(), what="no stop cause")
        wait_for(lambda: master.heartbeat_withheld is None, what="the heartbeat resumed")
        heartbeats = [d.master_heartbeats for d in drives]
        master.reset()
        wait_for(lambda: all(d.state == State.OPERATION_ENABLED and d.applied_torque == 50
                             for d in drives), what="the arm back, with its torque")
        wait_for(lambda: all(d.master_heartbeats > n for d, n in zip(drives, heartbeats)),
                 what="the master's heartbeat at every drive again")
        assert all(len(d.watchdog_events) == 1 for d in drives)
    finally:
        release.set()
        master.close()
        drives_bus.close()
