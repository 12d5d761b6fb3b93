"""``exo twin``: the emulated robot in a process of its own, and the real master and
F/T clients talking to it over exo_udp and RDT on 127.0.0.1."""

from __future__ import annotations

import contextlib
import json
import signal
import socket
import time
from collections.abc import Iterator

import can
import numpy as np
import pytest

from conftest import CONFIG, free_port_base, wait_for
from exo_bringup.twin import (
    TWIN_OVERRIDES,
    TwinError,
    TwinProcess,
    host_overrides,
    port_base_of,
    twin_addresses,
)
from exo_drivers.canopen_master import CiA402Master, parse_buses
from exo_drivers import cia402
from exo_drivers.cia402 import State, joint_scalings
from exo_drivers.joint_can_params import PARAMETERS
from exo_drivers.netft import NetFTClient

DEFAULTS = {k: p.default for k, p in PARAMETERS.items()}
PARAMS = CONFIG / "config_a.yaml"


def master_for(addresses, **kwargs) -> CiA402Master:
    """The host's master as joint_can builds it, on the twin's buses."""
    jc = dict(host_overrides(addresses)["joint_can"])
    return CiA402Master(DEFAULTS["node_ids"], joint_scalings(DEFAULTS, 7),
                        parse_buses(jc["buses"]), interface=jc["can_interface"],
                        sync_period=DEFAULTS["sync_period"], sync_producer=jc["sync_producer"],
                        sdo_timeout=2.0, **kwargs)


def assert_clean(stderr: str) -> None:
    assert "Traceback" not in stderr, stderr


def test_addresses_are_a_pure_function_of_the_namespace():
    right = twin_addresses("right")
    assert right == twin_addresses("/right")
    assert right.ft["upper"] == ("127.0.0.1", 27100) and right.ft["wrist"][1] == 27102
    assert twin_addresses("left").ft["upper"][1] == 27200
    assert port_base_of("arm_3") == port_base_of("/arm_3/")
    assert 27300 <= port_base_of("arm_3") < 32000
    moved = twin_addresses("right", 30000)
    assert moved.ft["lower"] == ("127.0.0.1", 30001)
    assert [c for c, _ in moved.buses] == [f"udp://127.0.0.1:{30010 + i}" for i in range(3)]
    assert moved.hub_channels[0] == "udp-hub://127.0.0.1:30010"
    with pytest.raises(ValueError):
        twin_addresses("")
    with pytest.raises(ValueError):
        twin_addresses("right", 65530)


def test_host_overrides():
    ov = host_overrides(twin_addresses("right", 30000))
    assert ov["ft_upper"] == [("address", "127.0.0.1"), ("port", 30000)]
    jc = dict(ov["joint_can"])
    assert jc["can_interface"] == "exo_udp" and jc["sync_producer"] is False
    buses = parse_buses(jc["buses"])  # the channel has ':' and '/': split on the last '='
    assert [(b.channel, b.node_ids) for b in buses] == [
        ("udp://127.0.0.1:30010", (1, 2, 3)), ("udp://127.0.0.1:30011", (4, 5, 6)),
        ("udp://127.0.0.1:30012", (7,))]


def test_the_host_runs_against_the_twin():
    with TwinProcess(PARAMS, "right", port_base=free_port_base()) as twin:
        assert twin.ready_line.startswith("exo twin: /right ready")
        # joint_can's margins, the robot's (TWIN_OVERRIDES widens none): cycle_timeout
        # 0.1 s, the drives' consumer time 0.15 s.
        assert not {"cycle_timeout", "heartbeat_timeout", "consumer_heartbeat_time"} & {
            k for k, _ in TWIN_OVERRIDES["joint_can"]}
        master = master_for(twin.addresses)
        clients = {s: NetFTClient(*twin.addresses.ft[s]) for s in ("upper", "lower", "wrist")}
        listeners: list[can.BusABC] = []
        try:
            master.open()
            wait_for(lambda: all(s == State.OPERATION_ENABLED for s in master.feedback.states),
                     timeout=20, what="every drive in operation enabled")
            # The twin's clock paces the cycles (no SYNC from the master): hundreds a second.
            start = master.cycles
            time.sleep(1.0)
            assert master.cycles - start > 200
            # A torque on joint 1 moves the plant.
            torque = np.array([5.0, 0, 0, 0, 0, 0, 0])  # [N·m]
            master.on_cycle = lambda fb: master.command(torque)
            before = master.feedback.position.copy()
            wait_for(lambda: master.feedback.position[0] - before[0] > 0.01, timeout=20,
                     what="joint 1 to move under torque")
            assert np.allclose(master.feedback.position[1:], before[1:])
            # A set wrench comes back through RDT.
            for c in clients.values():
                c.start_streaming()
            wrench = [1.5, -2.0, 3.0, 0.1, -0.2, 0.3]
            twin.set_wrench("lower", wrench)

            def read_back() -> bool:
                sample = clients["lower"].poll()
                return sample is not None and np.allclose(sample.wrench, wrench, atol=1e-5)

            wait_for(read_back, timeout=20, what="the wrench at the F/T client")
            assert wait_for(lambda: clients["upper"].poll() is not None, timeout=20)
            # A bad command line is refused with a message and changes nothing.
            twin.send("{not json")
            twin.send({"wrench": {"lower": [1, 2, 3]}})
            twin.send({"wrench": {"elbow": [0] * 6}})
            wait_for(lambda: twin.stderr.count("command refused") == 3, timeout=20,
                     what="three refusals on stderr")
            assert twin.returncode is None
            time.sleep(0.05)
            assert read_back()
            # On the twin's buses, each drive's EMCY 0x8130 tells its watchdog reacted.
            listeners = [can.Bus(interface="exo_udp", channel=c) for c, _ in twin.addresses.buses]
        finally:
            closed_at = time.time()
            master.close()
            for c in clients.values():
                c.close()
        # The drives watch the master's heartbeat (0.15 s): closed, it beats no more.
        code = cia402.EMCY_HEARTBEAT_ERROR.to_bytes(2, "little")
        reacted: set[int] = set()

        def every_drive_reacted() -> bool:
            for bus in listeners:
                while (msg := bus.recv(0)) is not None:
                    if 0x81 <= msg.arbitration_id <= 0xFF and bytes(msg.data[:2]) == code:
                        reacted.add(msg.arbitration_id - 0x80)
            return len(reacted) == 7

        try:
            wait_for(every_drive_reacted, timeout=20, what="every drive's EMCY 0x8130")
        finally:
            for bus in listeners:
                bus.shutdown()
        summary = twin.stop(signal.SIGINT)
        assert_clean(twin.stderr)
    drives = summary["drives"]
    for nid, drive in drives.items():
        assert drive["master_heartbeats"] > 10
        # The reaction to the close. (The host here is this test's own process: a stall
        # of its heartbeat thread over 0.15 s under the suite's load trips a drive
        # before, which then re-arms on the next heartbeat, as a drive does.)
        after = [e for e in drive["watchdog"] if e["time"] > closed_at]
        assert len(after) == 1, (nid, closed_at, drive["watchdog"])
        event = after[0]
        assert event["cause"] == "heartbeat" and event["limit"] == 0.15
        assert event["limit"] < event["detection_delay"] <= event["limit"] + event["tick"]
        assert event["detection_delay"] <= event["delay"]
        assert event["last_seen"] < event["time"] and event["new"] != "operation enabled"
    assert sorted(drives, key=int) == [str(n) for n in range(1, 8)]
    for nid, drive in drives.items():
        states = [s for _, s in drive["events"]]
        assert states[0] == "switch on disabled"
        assert "operation enabled" in states, (nid, states)
        times = [t for t, _ in drive["events"]]
        assert times == sorted(times) and times[0] > 1e9  # Unix time [s]
    cycles = summary["cycles"]
    assert cycles["syncs"] > 500 and cycles["complete"] > 100
    latency = cycles["latency_ms"]
    assert 0 < latency["median"] <= latency["p99"] <= latency["max"]


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_ends_it_cleanly(sig):
    with TwinProcess(PARAMS, "left", port_base=free_port_base()) as twin:
        status = twin.status()
        summary = twin.stop(sig)
        assert twin.returncode == 0
        assert_clean(twin.stderr)
        # --json: stdout is JSON lines only (``exo twin --json | jq``): ready, status, summary
        lines = [json.loads(line) for line in twin.stdout.splitlines()]
    assert [next(iter(o)) for o in lines[:2]] == ["ready", "status"] and lines[2] == summary
    assert len(lines) == 3 and lines[1]["status"] == status
    assert lines[0]["ready"]["namespace"] == "left" and set(lines[0]["ready"]["ft"]) == {
        "upper", "lower", "wrist"}
    assert summary["cycles"]["syncs"] > 0
    assert summary["drives"]["7"]["state"] == "switch on disabled"  # no host came


@contextlib.contextmanager
def _lingering_twin_signalled() -> Iterator[tuple[TwinProcess, CiA402Master]]:
    """A twin with ``--linger 20`` and a host's master (joint_can's margins) with every
    drive enabled; then SIGINT to the twin. The master is closed on exit (the caller may
    close it before: the walk-down)."""
    with TwinProcess(PARAMS, "right", port_base=free_port_base(),
                     args=["--linger", "20"]) as twin:
        master = master_for(twin.addresses)
        try:
            master.open()
            wait_for(lambda: all(s == State.OPERATION_ENABLED for s in master.feedback.states),
                     timeout=20, what="every drive in operation enabled")
            twin.proc.send_signal(signal.SIGINT)
            yield twin, master
        finally:
            master.close()


def test_with_linger_a_sigint_waits_for_the_hosts_walk_down_and_a_sigterm_does_not():
    """``--linger`` (the launch files' twin): SIGINT reaches the twin with the hosts; it
    runs on while a drive is in Operation Enabled, so that the host's close finds the
    drives there and confirms the torque off; once none is, it ends. SIGTERM: at once."""
    with _lingering_twin_signalled() as (twin, master):
        time.sleep(1.0)
        assert twin.returncode is None  # lingers: the drives are enabled
        master.close()  # the walk-down: Shutdown, confirmed by PDO or SDO
        summary = twin.stop(signal.SIGINT, timeout=10)  # the first SIGINT ends it now
    assert all(d["state"] != "operation enabled" for d in summary["drives"].values())
    assert all("operation enabled" in [s for _, s in d["events"]]
               for d in summary["drives"].values())
    with _lingering_twin_signalled() as (twin, master):
        time.sleep(0.2)
        stopped = time.monotonic()
        summary = twin.stop(signal.SIGTERM, timeout=10)
        assert time.monotonic() - stopped < 5.0  # not the 20 s of --linger
    assert summary["drives"]["1"]["state"] == "operation enabled"  # cut off, no walk-down


def test_with_linger_the_twin_waits_for_the_hosts_close_not_only_the_torque_off():
    """The drives out of Operation Enabled is not the end of a host's close: it may still
    confirm the torque off by SDO (a cycle it missed), and its close ends with NMT
    Pre-operational. The lingering twin runs on until then (it ended at the torque off
    before: the host's SDOs found nobody, an ERROR in 3 of 30 stops of the launch)."""
    with _lingering_twin_signalled() as (twin, master):
        master.torque_off("test: the walk-down's first half")
        wait_for(lambda: all(s != State.OPERATION_ENABLED for s in master.feedback.states),
                 timeout=10, what="every drive out of operation enabled")
        time.sleep(1.0)
        assert twin.returncode is None  # NMT Operational still: the host is not done
        master.close()  # SDO confirmation where needed, then NMT Pre-operational
        assert master.unconfirmed_torque_off == []
        summary = twin.stop(signal.SIGINT, timeout=10)
    assert all(d["state"] != "operation enabled" for d in summary["drives"].values())


def test_eof_on_stdin_is_no_stop_but_a_stop_command_is():
    with TwinProcess(CONFIG / "config_c.yaml", "arm_3", port_base=free_port_base()) as twin:
        assert "lower=" not in twin.ready_line  # config C has no lower sensor
        twin.send({"stop": False})
        assert twin.proc is not None and twin.proc.stdin is not None
        twin.proc.stdin.close()  # EOF
        time.sleep(0.5)
        assert twin.returncode is None
        twin.proc.send_signal(signal.SIGINT)
        assert twin.proc.wait(timeout=30) == 0
    with TwinProcess(PARAMS, "arm_3", port_base=free_port_base()) as twin:
        twin.send({"stop": True})
        assert twin.proc is not None and twin.proc.wait(timeout=30) == 0
        assert_clean(twin.stderr)


def test_a_bad_parameter_file_or_a_taken_port_is_refused(tmp_path):
    with pytest.raises(TwinError, match="exited before it was ready.*exo twin:"):
        TwinProcess(tmp_path / "missing.yaml", port_base=free_port_base()).start()
    base = free_port_base()
    taken = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    taken.bind(("127.0.0.1", base + 11))  # the second CAN bus
    try:
        with pytest.raises(TwinError, match="cannot bind"):
            TwinProcess(PARAMS, port_base=base).start()
    finally:
        taken.close()
