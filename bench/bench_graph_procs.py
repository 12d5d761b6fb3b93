"""One arm's graph with one process per node, against the emulators.

Processes (all on 127.0.0.1, each in its own process group):

* one python-can-remote server per CAN bus (``python -m can_remote -i
  virtual``): by default one bus for all seven drives, as the single-process
  bringup has, where ``joint_can`` accepts its load (periods from 2.6 ms),
  else a four-bus layout ``1,2 | 3,4 | 5,6 | 7`` (``joint_can``
  refuses a real bus above 90 %: seven drives at 1 kHz are 233 %, and
  python-can-remote is not ``virtual`` to it). With four servers the four
  SYNC producers are independent threads, so under load their TPDOs
  interleave and the master merges cycles: ``drive_missed_cycles`` then
  holds an artefact of the harness; ``bus_missed_syncs`` is per bus the
  share of SYNCs that never reached the drives;
* one emulator process: a Net F/T emulator per active sensor and the CiA 402
  drives (``EmulatedDriveBus`` per bus, interface ``remote``) with the
  ``JointPlant`` behind them; it takes
  ``wrench <sensor> fx fy fz tx ty tz`` lines on stdin;
* ``ft_sensor_node`` per active sensor, ``joint_can_node``, ``fusion_node``,
  ``admittance_node``, ``pd_bridge_node``: the console scripts, with
  ``--ros-args -r __ns:=/bench --params-file config/config_a.yaml`` and the
  period-dependent ``-p`` overrides of :func:`emulated_overrides`.

The probe (:class:`graph_probe.Probe`) runs in this process and gives the
figures of :mod:`graph_probe`, plus ``cpu_cores`` per process (from
``/proc/<pid>/stat``). Every child is stopped on every way out (SIGTERM to
its group, SIGKILL after a grace period; with ``setpriv`` they also get
SIGTERM if this process dies). The last line printed is JSON.

    .venv/bin/python bench/bench_graph_procs.py --seconds 5 --periods 1,4
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import select
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import IO

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config" / "config_a.yaml"
BIN = Path(sys.executable).parent  # the venv's console scripts
NAMESPACE = "bench"
#: Bus layouts of this harness (python-can-remote): one bus, or four of at most 2 drives.
LAYOUTS: dict[int, tuple[tuple[int, ...], ...]] = {
    1: ((1, 2, 3, 4, 5, 6, 7),),
    4: ((1, 2), (3, 4), (5, 6), (7,)),
}
STARTUP_TIMEOUT = 120.0  # [s] seven Python processes importing rclpy/pinocchio on 2 cores
STOP_GRACE = 5.0  # [s] between SIGTERM and SIGKILL


# --------------------------------------------------------------------------- emulator process

def serve_emulators(period: float, channels: Sequence[str], layout: Sequence[Sequence[int]]
                    ) -> int:
    """The emulator process: F/T boxes, drives and plant until stdin closes.

    Prints one JSON line ``{"ft": {sensor: [host, port]}}`` once everything
    is up, then reads ``wrench <sensor> <6 values>`` lines, and ``stats``, which
    prints ``{"t": monotonic [s], "syncs": {node id: SYNCs the drive got}}``.
    """
    from exo_bringup.plant import JointPlant
    from exo_drivers.cia402 import JointScaling
    from exo_drivers.cia402_emulator import EmulatedDriveBus
    from exo_drivers.joint_can_params import PARAMETERS as CAN_PARAMETERS
    from exo_drivers.netft_emulator import NetFTEmulator
    from exo_fusion.kinematics import ArmKinematics
    from exo_fusion.params import load_config

    sensors = load_config(CONFIG).sensors
    arm = ArmKinematics()
    plant = JointPlant(period, lower=arm.lower_limits, upper=arm.upper_limits)
    scaling = JointScaling(CAN_PARAMETERS["counts_per_rad"].default[0], 1.0,
                           CAN_PARAMETERS["gear_ratio"].default[0])
    ids = list(CAN_PARAMETERS["node_ids"].default)
    drives = {}
    with contextlib.ExitStack() as stack:
        boxes = {s: stack.enter_context(NetFTEmulator(rate=1.0 / period, records_per_packet=1))
                 for s in sensors}
        for channel, bus_ids in zip(channels, layout):
            bus = stack.enter_context(EmulatedDriveBus(channel, list(bus_ids), interface="remote"))
            for nid in bus_ids:
                j = ids.index(nid)
                drives[nid] = bus.drives[nid]
                plant.connect(drives[nid], j, scaling)
        print(json.dumps({"ft": {s: list(b.address) for s, b in boxes.items()}}), flush=True)
        for line in sys.stdin:  # EOF (the benchmark is gone) ends the process
            words = line.split()
            if words[:1] == ["wrench"] and len(words) == 8:
                boxes[words[1]].set_wrench([float(w) for w in words[2:]])
            elif words[:1] == ["stats"]:
                print(json.dumps({"t": time.monotonic(),
                                  "syncs": {n: d.syncs for n, d in drives.items()}}), flush=True)
            elif words[:1] == ["quit"]:
                break
    return 0


# --------------------------------------------------------------------------- process handling

def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for_port(port: int, proc: subprocess.Popen, timeout: float = 20.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"can_remote server on port {port} exited ({proc.returncode})")
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
            return
        except OSError:
            time.sleep(0.05)
    raise RuntimeError(f"can_remote server on port {port} did not listen within {timeout} s")


def stop(proc: subprocess.Popen, grace: float = STOP_GRACE) -> None:
    """SIGTERM to the process group, SIGKILL after ``grace``.

    SIGTERM, not SIGINT: rclpy shuts a node down cleanly on it (ExternalShutdown,
    not a KeyboardInterrupt inside some callback), and a child started from a
    non-interactive shell's background job inherits SIGINT ignored.
    """
    if proc.stdin is not None:
        with contextlib.suppress(OSError):
            proc.stdin.close()  # the emulator process ends on EOF, without a signal
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(timeout=grace)
    for sig, wait in ((signal.SIGTERM, grace), (signal.SIGKILL, grace)):
        if proc.poll() is not None:
            return
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            return
        try:
            proc.wait(timeout=wait)
        except subprocess.TimeoutExpired:
            pass


class Children:
    """The child processes of one measurement; :meth:`close` stops them all."""

    def __init__(self, logs: Path, env: dict[str, str]) -> None:
        self.logs, self.env = logs, env
        self.procs: dict[str, subprocess.Popen] = {}
        # The children die with us even on SIGKILL (no preexec_fn: rclpy has threads).
        self._prefix = ["setpriv", "--pdeathsig", "TERM"] if shutil.which("setpriv") else []

    def start(self, name: str, cmd: Sequence[str], *, pipes: bool = False) -> subprocess.Popen:
        log = open(self.logs / f"{name}.log", "wb")
        try:
            proc = subprocess.Popen(
                [*self._prefix, *cmd], env=self.env, start_new_session=True,
                stdin=subprocess.PIPE if pipes else subprocess.DEVNULL,
                stdout=subprocess.PIPE if pipes else log, stderr=log,
                text=pipes)
        finally:
            log.close()  # the child holds its own descriptor
        self.procs[name] = proc
        return proc

    def check(self) -> None:
        """:raises RuntimeError: when a child has exited (with the tail of its log)."""
        for name, proc in self.procs.items():
            if proc.poll() is not None:
                raise RuntimeError(f"{name} exited with {proc.returncode}:\n{self.tail(name)}")

    def tail(self, name: str, lines: int = 15) -> str:
        path = self.logs / f"{name}.log"
        text = path.read_text(errors="replace") if path.exists() else ""
        return "\n".join(text.splitlines()[-lines:])

    def close(self) -> None:
        # Nodes first (joint_can takes the torque off), then emulators, then the buses.
        for proc in reversed(list(self.procs.values())):
            stop(proc)
            if proc.stdout is not None:
                proc.stdout.close()
        self.procs.clear()


def read_line(stream: IO[str], proc: subprocess.Popen, timeout: float) -> str:
    """One line of a child's stdout within ``timeout`` [s]."""
    ready, _, _ = select.select([stream], [], [], timeout)
    if not ready:
        raise RuntimeError(f"no output from pid {proc.pid} within {timeout} s")
    line = stream.readline()
    if not line:
        raise RuntimeError(f"pid {proc.pid} exited ({proc.wait()})")
    return line


def emulator_stats(emulator: subprocess.Popen) -> dict:
    """The emulator process's ``stats`` answer (see :func:`serve_emulators`)."""
    emulator.stdin.write("stats\n")
    emulator.stdin.flush()
    return json.loads(read_line(emulator.stdout, emulator, 10.0))


def ros_args(*overrides: tuple[str, object]) -> list[str]:
    """``--ros-args``: namespace, the parameter file, ``-p`` overrides."""
    args = ["--ros-args", "-r", f"__ns:=/{NAMESPACE}", "--params-file", str(CONFIG)]
    for name, value in overrides:
        # YAML as rcl reads it: 250.0 stays a double, lists are flow sequences.
        if isinstance(value, bool):
            text = "true" if value else "false"
        elif isinstance(value, float):
            text = repr(value)
        else:
            text = json.dumps(value) if isinstance(value, list) else str(value)
        args += ["-p", f"{name}:={text}"]
    return args


class Interrupts:
    """SIGINT and SIGTERM unwind the measurement (so the children are stopped).

    Raised at once, except while the probe spins: an exception raised inside
    a callback does not come out of rclpy's C++ EventsExecutor, so there it
    is raised by :meth:`check` between two ``spin_once``.
    """

    def __init__(self) -> None:
        self.pending: BaseException | None = None
        self.spinning = False
        self._raised = False
        self._previous: dict[int, object] = {}

    def _handler(self, signum: int, frame: object) -> None:
        if self._raised:
            return  # already unwinding: a second Ctrl-C must not cut the clean-up short
        self.pending = KeyboardInterrupt() if signum == signal.SIGINT else SystemExit(128 + signum)
        if not self.spinning:
            self.check()

    def check(self) -> None:
        if self.pending is not None:
            pending, self.pending, self._raised = self.pending, None, True
            raise pending

    def __enter__(self) -> Interrupts:
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._previous[sig] = signal.signal(sig, self._handler)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)


# --------------------------------------------------------------------------- measurement

NODES = ("ft", "joint_can", "fusion", "admittance", "pd_bridge")


def default_buses(period: float) -> int:
    """One bus where joint_can accepts its load, else the four-bus layout."""
    from exo_drivers.canopen_master import MAX_BUS_LOAD
    from exo_drivers.cia402 import bus_load

    return 1 if bus_load(len(LAYOUTS[1][0]), period, 1_000_000) <= MAX_BUS_LOAD else 4


def emulated_overrides(period: float, sample_period: float) -> dict[str, list[tuple[str, object]]]:
    """The nodes' overrides for emulated devices on a shared machine (device addresses and
    channels aside): ``ft``, ``joint_can``, ``fusion``, ``admittance``, ``pd_bridge``.

    :param period: the control period [s] of this run.
    :param sample_period: the parameter file's (the loop's is overridden when they differ).
    """
    loop = [("sample_period", period)] if period != sample_period else []
    return {
        "ft": [("publish_rate", 1.0 / period)],
        # Timing stalls of a shared machine are not hardware faults.
        "joint_can": [("cycle_timeout", 1.0), ("heartbeat_timeout", 2.0), ("rpdo_timeout", 2.0),
                      ("sync_period", period), ("command_timeout", 10 * period)],
        # Samples may be late without a sensor being faulty; the emulators stream exact
        # constants (no noise), which is not a frozen sensor here.
        "fusion": loop + [("sensor_timeout", max(0.25, 25 * period)), ("freeze_samples", 0)],
        "admittance": loop,
        # The emulated JointPlant is weightless: no gravity feed-forward; the hold goes
        # out before joint_can's command_timeout.
        "pd_bridge": [("input_timeout", 5 * period), ("gravity_compensation", False)],
    }


def start_graph(children: Children, period: float, buses: int,
                nodes: Sequence[str] = NODES) -> subprocess.Popen:
    """Servers, emulators and ``nodes`` (``ft`` = every active sensor's); returns the
    emulator process."""
    from exo_fusion.params import load_config

    config = load_config(CONFIG)
    layout = LAYOUTS[buses]
    channels = []
    for i in range(len(layout)):
        port = free_port()
        server = children.start(f"can_remote_{i}", [
            sys.executable, "-m", "can_remote", "-i", "virtual", "-c", f"exo-bench-{i}",
            "-H", "127.0.0.1", "-p", str(port)])
        wait_for_port(port, server)
        channels.append(f"ws://127.0.0.1:{port}/")
    emulator = children.start("emulators", [
        sys.executable, str(Path(__file__).resolve()), "--emulators", "--period", repr(period),
        "--channels", *channels, "--buses", str(buses)], pipes=True)
    ft = json.loads(read_line(emulator.stdout, emulator, 60.0))["ft"]

    shared = emulated_overrides(period, config.sample_period)
    for sensor in config.sensors if "ft" in nodes else ():
        host, port = ft[sensor]
        children.start(f"ft_{sensor}", [str(BIN / "ft_sensor_node"), *ros_args(
            ("sensor", sensor), ("address", host), ("port", port), *shared["ft"]),
            "-r", f"__node:=ft_{sensor}"])  # the node's name is ROS's (default ft_sensor)
    bus_specs = [f"{c}=" + ",".join(map(str, ids)) for c, ids in zip(channels, layout)]
    commands = {
        "joint_can": ["joint_can_node", ("can_interface", "remote"), ("buses", bus_specs),
                      *shared["joint_can"]],
        "fusion": ["fusion_node", *shared["fusion"]],
        "admittance": ["admittance_node", *shared["admittance"]],
        "pd_bridge": ["pd_bridge_node", *shared["pd_bridge"]],
    }
    for name, (script, *overrides) in commands.items():
        if name in nodes:
            children.start(name, [str(BIN / script), *ros_args(*overrides)])
    return emulator


def measure(period: float, seconds: float, buses: int | None = None,
            logs: Path | None = None, nodes: Sequence[str] = NODES) -> dict:
    """One period: start everything, wait until joint states flow and every node is
    up, warm up 1 s, apply the wrench, measure for ``seconds``, stop everything.

    :param buses: 1 or 4 CAN buses (default: :func:`default_buses`).
    :param logs: keep the children's logs there (default: a temporary directory).
    """
    import rclpy
    from rclpy.experimental import EventsExecutor

    from graph_probe import WRENCH, Probe, cpu_seconds

    buses = buses or default_buses(period)
    with contextlib.ExitStack() as stack:
        interrupts = stack.enter_context(Interrupts())
        if logs is None:
            logs = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="exo-bench-")))
        logs.mkdir(parents=True, exist_ok=True)
        env = dict(os.environ, PYTHONUNBUFFERED="1", ROS_LOG_DIR=str(logs / "ros"))
        children = Children(logs, env)
        stack.callback(children.close)
        emulator = start_graph(children, period, buses, nodes)

        context = rclpy.Context()
        rclpy.init(context=context, args=[])
        stack.callback(rclpy.try_shutdown, context=context)
        probe = Probe(context, NAMESPACE, period)
        stack.callback(probe.destroy)
        executor = EventsExecutor(context=context)
        stack.callback(executor.shutdown)
        executor.add_node(probe.node)

        def spin_for(s: float) -> None:
            deadline = time.monotonic() + s
            interrupts.spinning = True
            try:
                while context.ok() and time.monotonic() < deadline:
                    executor.spin_once(timeout_sec=0.01)
                    interrupts.check()
            finally:
                interrupts.spinning = False

        expected = {n for n in children.procs if not n.startswith(("can_remote", "emulators"))}
        deadline = time.monotonic() + STARTUP_TIMEOUT
        while True:
            spin_for(0.2)
            children.check()
            names = {n for n, ns in probe.node.get_node_names_and_namespaces()
                     if ns == f"/{NAMESPACE}"}
            if (probe.joint_states or "joint_can" not in nodes) and expected <= names:
                break
            if time.monotonic() > deadline:
                raise RuntimeError(f"graph not up within {STARTUP_TIMEOUT} s: nodes "
                                   f"{sorted(names)}, {probe.joint_states} joint states\n"
                                   + children.tail("joint_can"))
        spin_for(1.0)
        emulator.stdin.write("wrench wrist " + " ".join(map(str, WRENCH)) + "\n")
        emulator.stdin.flush()
        pids = {name: proc.pid for name, proc in children.procs.items()}
        syncs0 = emulator_stats(emulator)
        probe.reset()
        cpu0 = {name: cpu_seconds(pid) for name, pid in pids.items()} | {"probe": cpu_seconds()}
        spin_for(seconds)
        elapsed = time.monotonic() - probe.t0
        cpu1 = {name: cpu_seconds(pid) for name, pid in pids.items()} | {"probe": cpu_seconds()}
        syncs1 = emulator_stats(emulator)
        children.check()  # a node that died mid-run makes the figures meaningless
    out = probe.figures(elapsed)
    out["never_heard"] = {node: list(names) for node, names in probe.never_heard.items() if names}
    # SYNCs that reached the drives, per bus: the CAN transport's own share of the misses.
    dt = syncs1["t"] - syncs0["t"]
    out["bus_missed_syncs"] = [
        round(max(0.0, 1 - (syncs1["syncs"][str(ids[0])] - syncs0["syncs"][str(ids[0])])
                  * period / dt), 4) for ids in LAYOUTS[buses]]
    cores = {name: (cpu1[name] - cpu0[name]) / elapsed for name in cpu0}
    out["cpu_cores_total"] = sum(cores.values())
    out["cpu_cores"] = {name: round(v, 3) for name, v in cores.items()}
    out["can_buses"] = len(LAYOUTS[buses])
    return out


def run(seconds: float = 30.0, periods: Sequence[float] = (0.001, 0.004),
        buses: int | None = None,
        logs: Path | None = None, nodes: Sequence[str] = NODES) -> dict:
    """Both periods; returns ``{"procs_1ms": {...}, "procs_4ms": {...}}``."""
    from graph_probe import print_figures

    figures = {f"procs_{p * 1e3:g}ms": measure(
        p, seconds, buses, None if logs is None else logs / f"{p * 1e3:g}ms", nodes)
        for p in periods}
    print_figures(figures)
    for name, value in figures.items():
        print(f"{name} cpu cores: " + ", ".join(f"{k} {v:.2f}" for k, v in
                                                value["cpu_cores"].items()), flush=True)
    return figures


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=30.0, help="window per period [s]")
    parser.add_argument("--periods", default="1,4", help="control periods [ms], comma-separated")
    parser.add_argument("--buses", type=int, choices=sorted(LAYOUTS),
                        help="CAN buses, one can_remote server each (default: 1 where "
                        "joint_can accepts the load, else 4); 1 is refused below 2.6 ms")
    parser.add_argument("--nodes", default=",".join(NODES),
                        help="nodes to start (ft = all F/T nodes), e.g. joint_can for the CAN path")
    parser.add_argument("--logs", type=Path, help="keep the children's logs in this directory")
    parser.add_argument("--emulators", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--period", type=float, help=argparse.SUPPRESS)
    parser.add_argument("--channels", nargs="*", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.emulators:  # the emulator child process
        return serve_emulators(args.period, args.channels, LAYOUTS[args.buses or 4])
    sys.path.insert(0, str(Path(__file__).resolve().parent))  # graph_probe
    periods = [float(p) * 1e-3 for p in args.periods.split(",")]
    nodes = args.nodes.split(",")
    if unknown := set(nodes) - set(NODES):
        parser.error(f"unknown nodes {sorted(unknown)}; choose from {', '.join(NODES)}")
    print(json.dumps(run(args.seconds, periods, args.buses, args.logs, nodes)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
