"""SIGINT and SIGTERM end every console script and ``exo`` command cleanly: status 0,
no traceback, no abort, no FATAL line; the drives' torque off first, bags complete.

Each case runs the real processes with the real middleware, busy (a signal that
lands in a callback the C++ executor called is the case that used to abort):
the separate nodes of one arm against its twin, the composed arm, ``exo
bringup --emulate``, ``exo record`` and ``exo sim --bag``. The processes of a
case get their signal together and are waited for in parallel.
"""

from __future__ import annotations

import contextlib
import signal
import threading
import sys
import time
from pathlib import Path
from typing import Any

import pytest
import yaml
from rosbags.highlevel import AnyReader
from geometry_msgs.msg import WrenchStamped
from rclpy.qos import qos_profile_sensor_data
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from conftest import CONFIG, free_port_base, wait_for
from exo_bringup.launch_plan import arm_plan
from exo_bringup.twin import TwinProcess, drive_defaults
from exo_core.shutdown import StopOnSignals
from exo_drivers.netft_emulator import NetFTEmulator
from ros_processes import (UNCLEAN, Probe, Process, assert_clean_exit, child_pids,
                           console_script, pid_alive)

SIGNALS = [pytest.param(signal.SIGINT, id="SIGINT"), pytest.param(signal.SIGTERM, id="SIGTERM")]
PARAMS = CONFIG / "config_b.yaml"  # lower and wrist: two F/T nodes, the lightest full arm
#: [s] from the signal to the exit, generous for a shared 2-core machine; a
#: quiet machine takes well under a second (the CAN buses' threads end within
#: their 1 s read at worst).
STOP_WITHIN = 10.0
START_TIMEOUT = 60.0  # [s] for the graph to come up and run


def _tag(sig: int) -> str:
    return signal.Signals(sig).name.lower()


def _stop_all(processes: list[Process], sig: int) -> None:
    """Send ``sig`` to every process at once; each must end cleanly, within
    :data:`STOP_WITHIN` (each one's time from its signal to its exit is measured).

    SIGINT goes twice, 0.1 s apart, as a Ctrl-C on ``ros2 launch`` does (the
    terminal's to the whole group, then launch's own to each process)."""
    sent = [p.send(sig) for p in processes]
    stop_times: dict[int, float] = {}
    again = time.monotonic() + 0.1 if sig == signal.SIGINT else None
    deadline = time.monotonic() + 60.0
    while len(stop_times) < len(processes) and time.monotonic() < deadline:
        if again is not None and time.monotonic() > again:
            again = None
            for p in processes:
                if p.running():
                    p.proc.send_signal(sig)
        for i, p in enumerate(processes):
            if i not in stop_times and not p.running():
                stop_times[i] = time.monotonic() - sent[i]
        time.sleep(0.005)
    codes = [p.wait(timeout=5.0) for p in processes]  # a hang: killed, with its stacks
    print("stop times [s]:", {Path(p.cmd[0]).name + (f" {p.cmd[1]}" if len(p.cmd) > 1 else ""):
                              round(stop_times[i], 3) for i, p in enumerate(processes)})
    for i, (process, code) in enumerate(zip(processes, codes)):
        assert_clean_exit(process, code)
        assert stop_times[i] < STOP_WITHIN, (process.cmd, stop_times[i])


def _spin_until(probe: Probe, condition: Any, processes: list[Process], what: str) -> None:
    """``probe.spin_until``; a time-out names what the processes said on stderr."""
    try:
        probe.spin_until(condition, START_TIMEOUT, what)
    except AssertionError as exc:
        said = "\n".join(f"--- {' '.join(p.cmd[:2])} ({'running' if p.running() else 'ended'}):"
                         f"\n{p.stderr[-2000:]}" for p in processes)
        raise AssertionError(f"{exc}\n{said}") from None


def _wait_for_nodes(probe: Probe, namespace: str, names: list[str],
                    processes: list[Process]) -> None:
    _spin_until(probe, lambda: {(f"/{namespace}", n) for n in names} <= probe.node_names(),
                processes, f"the nodes of /{namespace}")


def _collect_flows(probe: Probe, namespace: str, sensors: tuple[str, ...]) -> dict[str, list]:
    """Subscribe the 1 kHz topics of an arm: joint states, every sensor's wrench."""
    topics = {f"/{namespace}/joint_states": JointState,
              **{f"/{namespace}/ft/{s}/wrench": WrenchStamped for s in sensors}}
    return {t: probe.collect(kind, t, qos_profile_sensor_data) for t, kind in topics.items()}


def _wait_for_flows(probe: Probe, flows: dict[str, list], processes: list[Process]) -> None:
    _spin_until(probe, lambda: all(len(v) > 50 for v in flows.values()), processes,
                f"messages on {', '.join(flows)}")


def _assert_torque_off(summary: dict, log: str) -> None:
    """Every drive of the twin was enabled and left Operation Enabled before the end
    (``log``: the master's process's stderr, for a failure's message)."""
    for nid, drive in summary["drives"].items():
        states = [s for _, s in drive["events"]]
        why = f"drive {nid}: {states}, watchdog {drive.get('watchdog')}\n{log}"
        assert "operation enabled" in states, why
        assert drive["state"] != "operation enabled", why


def _bag_complete(bag: Path) -> int:
    """The message count of a bag closed complete: metadata written, every message readable."""
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    with AnyReader([bag]) as reader:
        read = sum(1 for _ in reader.messages())
        assert read == reader.message_count == int(info["message_count"])
    return read


@pytest.mark.parametrize("sig", SIGNALS)
def test_the_separate_nodes_of_an_arm(sig, tmp_path):
    ns = f"sep_{_tag(sig)}"
    base = free_port_base()
    plan = arm_plan(PARAMS, ns, emulate=True, port_base=base)
    # Seven Python processes start at once: as in the composed test below, joint_can's
    # heartbeat once stalled past the drives' 0.5 s during the start (CI: the drives
    # never got enabled, "master heartbeat resumed"). This test is about signals.
    plan.node_overrides["joint_can"]["consumer_heartbeat_time"] = 2.0
    overrides = plan.write_overrides(tmp_path / "overrides.yaml")
    with contextlib.ExitStack() as stack:
        twin = stack.enter_context(TwinProcess(PARAMS, ns, port_base=base))
        probe = stack.enter_context(Probe())
        flows = _collect_flows(probe, ns, plan.sensors)
        nodes = [stack.enter_context(Process(console_script(spec.package, spec.executable)
                                             + plan.ros_arguments(spec, overrides)))
                 for spec in plan.nodes]
        assert [spec.executable for spec in plan.nodes] == [
            "ft_sensor_node", "ft_sensor_node", "joint_can_node", "fusion_node",
            "admittance_node", "pd_bridge_node"]
        # Up (every node built: a signal before that finds a process still importing)
        # and busy (joint states and wrenches at 1 kHz: callbacks in every node).
        _wait_for_nodes(probe, ns, plan.node_names, nodes)
        _wait_for_flows(probe, flows, nodes)
        assert all(p.running() for p in nodes), [p.stderr for p in nodes if not p.running()]
        _stop_all(nodes, sig)
        summary = twin.stop(signal.SIGINT)
    _assert_torque_off(summary, nodes[2].stderr)  # joint_can's: Disable Operation, Shutdown


@pytest.mark.parametrize("sig", [pytest.param(signal.SIGINT, id="SIGINT")])
def test_composed_arm_exo_bringup_record_and_sim(sig, tmp_path):
    """At once: composed_arm against a twin (its drives enabled first), ``exo bringup
    --emulate`` (its own twin), ``exo record`` of a topic and ``exo sim --bag`` in its
    lock-step loop.

    Ctrl-C's SIGINT only: SIGTERM takes the same handler in these processes
    (``exo_core.shutdown.STOP_SIGNALS``), and the separate nodes' test above runs both;
    the two together took 40 s of the suite's 15 minutes."""
    composed_ns, bringup_ns = f"cmp_{_tag(sig)}", f"bru_{_tag(sig)}"
    topic = f"/rec_{_tag(sig)}/joint_states"
    base = free_port_base()
    plan = arm_plan(PARAMS, composed_ns, emulate=True, composed=True, port_base=base)
    # Five Python processes start at once here: the composed arm's heartbeat (held back
    # while its cycles are incomplete) once stalled past the twin's 0.5 s again and
    # again, and its drives never got enabled. This test is about signals.
    plan.node_overrides["joint_can"]["consumer_heartbeat_time"] = 2.0
    overrides = plan.write_overrides(tmp_path / "overrides.yaml")
    (spec,) = plan.nodes
    exo = console_script("exo_tools", "exo")
    with contextlib.ExitStack() as stack:
        twin = stack.enter_context(TwinProcess(PARAMS, composed_ns, port_base=base))
        probe = stack.enter_context(Probe())
        flows = {**_collect_flows(probe, composed_ns, plan.sensors),
                 **_collect_flows(probe, bringup_ns, plan.sensors)}
        clock = probe.collect(Clock, "/clock")
        publisher = probe.node.create_publisher(JointState, topic, 10)
        composed = stack.enter_context(Process(
            console_script(spec.package, spec.executable) + plan.ros_arguments(spec, overrides)))
        # Its drives enabled before the other three start: five Python processes starting
        # at once on 2 cores starved its start-up in 2 fresh-clone runs (a drive never
        # got past Ready to Switch On). This test is about the signals to all four.
        drives = len(drive_defaults()["node_ids"])
        wait_for(lambda: twin.status()["arms"][composed_ns]["enabled"] == drives
                 or not composed.running(), timeout=60, period=0.2,
                 what="the composed arm's drives enabled")
        assert composed.running(), composed.stderr
        bringup = stack.enter_context(Process(exo + [
            "bringup", str(PARAMS), "--emulate", "--namespace", bringup_ns,
            "--port-base", str(free_port_base())]))
        record = stack.enter_context(Process(exo + [
            "record", "--topics", topic, "--out", str(tmp_path / "record"),
            "--flush-period", "0.2"]))
        sim = stack.enter_context(Process(exo + [
            "sim", str(CONFIG / "config_c.yaml"), "--bag", str(tmp_path / "sim"),
            "--segments", "2"]))
        msg = JointState(name=["j1"], position=[0.0])

        processes = [composed, bringup, record, sim]
        for ns in (composed_ns, bringup_ns):
            _wait_for_nodes(probe, ns, plan.node_names, processes)

        def going() -> bool:
            publisher.publish(msg)  # for the recorder, ~50 Hz while waiting
            time.sleep(0.02)
            # The trial is in its lock-step loop (its clock moves on).
            return bool(clock) and clock[-1].clock.sec * 1e9 + clock[-1].clock.nanosec > 1e8

        _wait_for_flows(probe, flows, processes)  # both arms busy
        _spin_until(probe, going, processes, "the simulated clock past 0.1 s")
        assert f"/{bringup_ns} running" in bringup.stdout
        _stop_all(processes, sig)
        summary = twin.stop(signal.SIGINT)
    _assert_torque_off(summary, composed.stderr)  # the composed arm's close: joint_can first
    assert "written" in record.stdout
    assert _bag_complete(tmp_path / "record") > 0
    assert f"stopped by {signal.Signals(sig).name}" in sim.stderr
    assert _bag_complete(tmp_path / "sim") > 0


@pytest.mark.parametrize("sig", SIGNALS)
def test_a_signal_during_start_up_interrupts_it(sig):
    """run_node while the node is being built (a device that does not answer): the
    signal interrupts the wait, and the process still ends with status 0, quietly."""
    code = ("import sys, time\n"
            "from exo_core.executor import run_node\n"
            "def hangs():\n"
            "    print('building', file=sys.stderr, flush=True)\n"
            "    time.sleep(60)\n"
            "run_node(hangs)\n")
    with Process([sys.executable, "-c", code]) as process:
        deadline = time.monotonic() + START_TIMEOUT
        while "building" not in process.stderr and time.monotonic() < deadline:
            time.sleep(0.01)
        assert_clean_exit(process, process.stop(sig))
        assert process.stderr.strip() == "building"


#: The node processes of the signal-at-any-moment test: (module, ROS arguments).
ANY_MOMENT_NODES = [("exo_drivers.ft_sensor_node", ["-p", "sensor:=wrist"]),
                    ("exo_fusion.fusion_node", ["--params-file", str(PARAMS)])]


def test_a_signal_at_any_moment_of_a_node_s_life_ends_it_cleanly():
    """SIGINT (once, or twice as ``ros2 launch`` sends it) or SIGTERM at moments
    spread over run_node's whole life: the context's init, the node being built,
    the executor created, the spin; every process ends with status 0, quietly.

    A signal in the wrong place used to leave a process that never ended (the
    handler blocked on the event's lock held by the code it interrupted), a
    KeyboardInterrupt printed from a ``__del__`` or from the clean-up. No timing
    is asserted: the 20 s bound only turns a hang into a failure with stacks."""
    # The moment the module's imports are done: signals before that are Python's own.
    code = ("import importlib, sys\n"
            "main = importlib.import_module(sys.argv[1]).main\n"
            "print('imported', file=sys.stderr, flush=True)\n"
            "main(sys.argv[1:])\n")
    cases = []  # (node, delay after the imports [s], signals)
    for i in range(12):
        sigs = [signal.SIGINT, signal.SIGINT] if i % 3 == 1 else [
            signal.SIGTERM if i % 3 == 2 else signal.SIGINT]
        cases.append((ANY_MOMENT_NODES[1 if i % 4 == 3 else 0], 0.1 * i, sigs))
    with contextlib.ExitStack() as stack:
        box = stack.enter_context(NetFTEmulator())
        device = ["-p", f"address:={box.address[0]}", "-p", f"port:={box.address[1]}"]
        started = []
        for k, ((module, ros_args), delay, sigs) in enumerate(cases):
            extra = device if "ft_sensor" in module else []
            process = stack.enter_context(Process([
                sys.executable, "-c", code, module, "--ros-args", "-r", f"__node:=any_{k}",
                "-r", "__ns:=/any_moment", *ros_args, *extra]))
            started.append((process, delay, sigs))
        pending = list(started)
        imported: dict[int, float] = {}
        deadline = time.monotonic() + START_TIMEOUT
        while pending and time.monotonic() < deadline:
            now = time.monotonic()
            for item in list(pending):
                process, delay, sigs = item
                if process.pid not in imported and "imported" in process.stderr:
                    imported[process.pid] = now
                if process.pid in imported and now >= imported[process.pid] + delay:
                    process.send(sigs[0])
                    if len(sigs) > 1:
                        time.sleep(0.02)
                        process.send(sigs[1])
                    pending.remove(item)
            time.sleep(0.005)
        assert not pending, [p.stderr for p, _, _ in pending]
        for process, delay, sigs in started:
            code_ = process.wait(timeout=20.0)  # a hang: killed, with its stacks
            assert_clean_exit(process, code_)
            assert process.stderr.startswith("imported"), (delay, sigs, process.stderr)


def test_a_signal_while_the_interrupted_code_holds_the_event_s_lock():
    """The handler interrupts the main thread inside the stop event's own lock (as
    within ``Event.wait()``, or the handler's own ``set()`` when a second signal
    comes): it must not wait for that lock (a process that never ended), and the
    event is set once the lock is free. A process of its own: a deadlock is a
    failure after 20 s, not a hung test run."""
    code = ("import signal\n"
            "from exo_core.shutdown import StopOnSignals\n"
            "with StopOnSignals(armed=True) as stop:\n"
            "    with stop.event._cond:  # CPython's Event: a Condition on a plain Lock\n"
            "        signal.raise_signal(signal.SIGTERM)\n"
            "    assert stop.event.wait(10.0) and stop.signum == signal.SIGTERM\n"
            "    signal.raise_signal(signal.SIGINT)  # set already: no wait at all\n"
            "print('stopped', flush=True)\n")
    with Process([sys.executable, "-c", code]) as process:
        assert_clean_exit(process, process.wait(timeout=20.0))
        assert process.stdout == "stopped\n"


def test_stop_on_signals_raises_until_armed_then_only_sets_the_flag():
    previous = signal.getsignal(signal.SIGTERM)
    with StopOnSignals() as stop:
        with pytest.raises(KeyboardInterrupt):
            signal.raise_signal(signal.SIGTERM)
        assert stop.is_set() and stop.signum == signal.SIGTERM
        stop.event.clear()
        stop.arm()
        signal.raise_signal(signal.SIGINT)  # no exception from here on
        assert stop.is_set() and stop.signum == signal.SIGTERM  # the first one is kept
    assert signal.getsignal(signal.SIGTERM) is previous
    with StopOnSignals(armed=True) as outer:  # the exo command's, around a subcommand's
        signal.raise_signal(signal.SIGTERM)  # before the subcommand's handler is in
        with StopOnSignals() as inner:
            assert inner.is_set()  # not lost: the subcommand stops at its first look
        assert outer.is_set()
    with StopOnSignals(ignore_after=True):
        pass
    try:
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN  # the process is ending
    finally:
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, previous)


def test_ctrl_c_of_exo_bringup_emulate_ends_the_stack_then_its_twin_and_logs_no_warning():
    """A terminal's Ctrl-C: SIGINT to the foreground process group. The bringup's own
    twin (``TwinProcess``: a group of its own) is not in it, so the stack walks its
    drives down against a running robot and then stops the twin: no ERROR ("confirmed
    the torque off neither by PDO nor by SDO") or WARN line, at the start or the stop."""
    import os
    import subprocess

    exo = console_script("exo_tools", "exo")
    proc = subprocess.Popen(exo + ["bringup", str(PARAMS), "--emulate", "--namespace", "ctrlc",
                                   "--port-base", str(free_port_base())],
                            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, process_group=0,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    out: list[str] = []
    reader = threading.Thread(target=lambda: out.extend(proc.stdout), daemon=True)
    reader.start()
    try:
        deadline = time.monotonic() + START_TIMEOUT
        while "/ctrlc running" not in "".join(out) and time.monotonic() < deadline:
            assert proc.poll() is None, proc.stderr.read()
            time.sleep(0.1)
        assert "/ctrlc running" in "".join(out)
        twins = [pid for pid in child_pids(proc.pid) if "exo_bringup.twin" in _cmdline(pid)]
        assert len(twins) == 1 and os.getpgid(twins[0]) != os.getpgid(proc.pid)
        time.sleep(2.0)  # the drives enabled, the cycle running
        os.killpg(proc.pid, signal.SIGINT)
        code = proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    reader.join(timeout=5)
    err = proc.stderr.read()
    assert code == 0, err
    said = "".join(out) + err
    assert "torque off at every drive" in said, said
    for bad in ("ERROR", "WARN", "Transfer aborted", *UNCLEAN):
        assert bad not in said, said
    assert not any(pid_alive(pid) for pid in twins)  # stopped by its parent, after the stack


def _cmdline(pid: int) -> str:
    return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()


def test_an_interrupt_caught_after_it_left_pyrun_code_ends_the_process_with_status_0():
    """A SIGINT that lands in code run through ``PyRun_*`` (boost::python::exec, as
    pinocchio's bindings run it) and is caught by StopOnSignals' caller: CPython had
    set its "unhandled KeyboardInterrupt" flag and killed the process with SIGINT at
    exit (status -2, no traceback: test_a_signal_at_any_moment's fusion node in 2 of 4
    fresh-clone runs). StopOnSignals clears it once the stop is handled."""
    import subprocess

    code = (
        "import ctypes, os, signal, threading\n"
        "from exo_core.shutdown import StopOnSignals\n"
        "run = ctypes.pythonapi.PyRun_String\n"
        "run.restype = ctypes.py_object\n"
        "run.argtypes = [ctypes.c_char_p, ctypes.c_int, ctypes.py_object, ctypes.py_object]\n"
        "with StopOnSignals() as stop:\n"
        "    threading.Timer(0.2, os.kill, (os.getpid(), signal.SIGINT)).start()\n"
        "    try:\n"
        "        run(b'import time\\nfor _ in range(100): time.sleep(0.05)', 257, {}, {})\n"
        "    except KeyboardInterrupt:\n"
        "        print('stopped', stop.is_set(), flush=True)\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=60, preexec_fn=lambda: signal.signal(signal.SIGINT,
                                                                      signal.SIG_DFL))
    assert proc.stdout == "stopped True\n", (proc.returncode, proc.stdout, proc.stderr)
    assert proc.returncode == 0, (proc.returncode, proc.stderr)
