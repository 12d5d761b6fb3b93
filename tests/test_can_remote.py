"""Master and emulated drives in two processes, through python-can-remote on 127.0.0.1."""

from __future__ import annotations

import socket
import subprocess
import sys
import textwrap
import time

import pytest

from can_helpers import NODE_IDS, SCALING, wait_for
from exo_drivers.canopen_master import CiA402Master, parse_buses
from exo_drivers.cia402 import State


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def server():
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "can_remote", "-i", "virtual", "-c", "arm",
                             "-H", "127.0.0.1", "-p", str(port)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
            break
        except OSError:
            time.sleep(0.05)
    yield f"ws://127.0.0.1:{port}/"
    proc.terminate()
    proc.wait(timeout=10)


def test_drives_in_another_process(server):
    emulator = subprocess.Popen([sys.executable, "-c", textwrap.dedent(f"""
        import time
        from exo_drivers.cia402_emulator import EmulatedDriveBus
        bus = EmulatedDriveBus({server!r}, {NODE_IDS!r}, interface="remote")
        for d in bus.drives.values():
            d.state_source = lambda: (5000, 0)
        print("ready", flush=True)
        time.sleep(60)
        """)], stdout=subprocess.PIPE, text=True)
    try:
        assert emulator.stdout.readline().strip() == "ready"  # connected, nodes registered
        master = CiA402Master(NODE_IDS, [SCALING] * 7, parse_buses([f"{server}=1,2,3,4,5,6,7"]),
                              interface="remote", sync_period=0.01, sdo_timeout=1.0)
        with master:
            assert wait_for(lambda: all(s == State.OPERATION_ENABLED
                                        for s in master.feedback.states), timeout=20)
            assert master.feedback.position[0] == pytest.approx(SCALING.position(5000))
    finally:
        emulator.kill()
        emulator.wait(timeout=10)
