"""Shared helpers for the tests that run the stack's console scripts as processes:
start one (SIGINT not ignored), stop it with a signal, look at the ROS graph from a
probe node over real DDS."""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import rclpy
from rcl_interfaces.srv import GetParameters
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import parameter_value_to_python

from conftest import poll

#: What a clean stop never writes to stderr (Python, rclpy's logger, libstdc++, the interpreter).
UNCLEAN = ("Traceback", "FATAL", "Fatal Python error", "terminate called", "Aborted")


def console_script(package: str, name: str) -> list[str]:
    """The command of a console script of the workspace (``lib/<package>/`` is where
    ``ros2 run`` finds it; the venv's ``bin/`` may hold a link)."""
    prefix = Path(sys.prefix)
    for path in (prefix / "lib" / package / name, prefix / "bin" / name):
        if path.is_file():
            return [str(path)]
    raise FileNotFoundError(f"console script {name} of {package} not installed in {prefix}")


def _default_sigint() -> None:
    # A background job of a non-interactive shell inherits SIGINT ignored (POSIX):
    # the child gets Python's default, as from a terminal.
    signal.signal(signal.SIGINT, signal.SIG_DFL)



def child_pids(pid: int) -> list[int]:
    """The child processes of ``pid`` (Linux's /proc/PID/task/PID/children)."""
    text = Path(f"/proc/{pid}/task/{pid}/children").read_text()
    return [int(p) for p in text.split()]


def pid_alive(pid: int) -> bool:
    """``pid`` runs (it exists and is no zombie)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state != "Z"


class Process:
    """One child process, its stdout and stderr collected by threads (context manager:
    killed and reaped on exit if still running).

    :param cmd: the command line.
    :param env: its environment (default: this process's).
    """

    def __init__(self, cmd: Sequence[str], env: Mapping[str, str] | None = None,
                 stdin: int | None = subprocess.DEVNULL) -> None:
        self.cmd = list(cmd)
        self.proc = subprocess.Popen(self.cmd, stdin=stdin, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True, env=env,
                                     preexec_fn=_default_sigint)
        self._out: list[str] = []
        self._err: list[str] = []
        self._threads = [threading.Thread(target=self._drain, args=(self.proc.stdout, self._out),
                                          daemon=True),
                         threading.Thread(target=self._drain, args=(self.proc.stderr, self._err),
                                          daemon=True)]
        for t in self._threads:
            t.start()
        self.stop_time: float | None = None  #: [s] from the signal to the exit

    @staticmethod
    def _drain(stream: Any, lines: list[str]) -> None:
        for line in stream:
            lines.append(line)

    @property
    def stdout(self) -> str:
        return "".join(self._out)

    @property
    def stderr(self) -> str:
        return "".join(self._err)

    @property
    def pid(self) -> int:
        return self.proc.pid

    def running(self) -> bool:
        return self.proc.poll() is None

    def send(self, sig: int) -> float:
        """Send ``sig``; returns the time it was sent (time.monotonic() [s])."""
        sent = time.monotonic()
        self.proc.send_signal(sig)
        return sent

    def wait(self, sent: float | None = None, timeout: float = 30.0) -> int:
        """Wait for the exit (killed after ``timeout`` [s]); the exit status.
        ``sent``: when the signal went, for :attr:`stop_time`."""
        try:
            code = self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            stacks = self.dump_stacks()
            self.proc.kill()
            self.proc.wait()
            raise AssertionError(f"{self.cmd[0]} did not end within {timeout} s; "
                                 f"stderr: {self.stderr}\n{stacks}") from None
        if sent is not None:
            self.stop_time = time.monotonic() - sent
        for t in self._threads:
            t.join(timeout=5)
        return code

    def dump_stacks(self) -> str:
        """Every thread's stack (Python and native) of the running child, if
        py-spy is installed (for a report of a hang); else ''."""
        spy = Path(sys.prefix) / "bin" / "py-spy"
        if not spy.is_file() or self.proc.poll() is not None:
            return ""
        try:
            return subprocess.run([str(spy), "dump", "--native", "--pid", str(self.pid)],
                                  capture_output=True, text=True, timeout=60).stdout
        except (OSError, subprocess.SubprocessError) as exc:
            return f"(no stacks: {exc})"

    def stop(self, sig: int, timeout: float = 30.0) -> int:
        """Send ``sig`` and wait for the exit status."""
        return self.wait(self.send(sig), timeout)

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(timeout=10)
        for t in self._threads:
            t.join(timeout=5)

    def __enter__(self) -> Process:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def assert_clean_exit(process: Process, code: int) -> None:
    """Status 0 and none of :data:`UNCLEAN` on stderr."""
    err = process.stderr
    assert code == 0, f"{process.cmd}: status {code}; stderr:\n{err}"
    for word in UNCLEAN:
        assert word not in err, f"{process.cmd}: {word!r} on stderr:\n{err}"


class Probe:
    """A node of the test's own, in its own context, spun from the caller's thread."""

    def __init__(self, name: str = "probe") -> None:
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = Node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def spin_until(self, condition: Callable[[], Any], timeout: float = 30.0,
                   what: str = "condition") -> Any:
        """Spin until ``condition()`` is truthy (returned).

        :raises AssertionError: after ``timeout`` [s].
        """
        value = poll(condition, timeout, lambda: self.executor.spin_once(timeout_sec=0.02))
        if value is None:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        return value

    def node_names(self) -> set[tuple[str, str]]:
        """(namespace, name) of every node in the graph."""
        return {(ns, name) for name, ns in self.node.get_node_names_and_namespaces()}

    def wait_for_node(self, namespace: str, name: str, timeout: float = 30.0) -> None:
        self.spin_until(lambda: (namespace, name) in self.node_names(), timeout,
                        f"node {namespace.rstrip('/')}/{name}")

    def get_parameters(self, node: str, names: Sequence[str],
                       timeout: float = 30.0) -> dict[str, Any]:
        """Parameters of ``node`` (fully qualified name) through its get_parameters service."""
        client = self.node.create_client(GetParameters, f"{node}/get_parameters")
        try:
            self.spin_until(client.service_is_ready, timeout, f"{node}/get_parameters")
            future = client.call_async(GetParameters.Request(names=list(names)))
            self.spin_until(future.done, timeout, f"the answer of {node}/get_parameters")
            return {n: parameter_value_to_python(v)
                    for n, v in zip(names, future.result().values)}
        finally:
            self.node.destroy_client(client)

    def collect(self, msg_type: Any, topic: str, qos: Any = 10) -> list[Any]:
        """Subscribe ``topic``; the list its messages are appended to."""
        got: list[Any] = []
        self.node.create_subscription(msg_type, topic, got.append, qos)
        return got

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)

    def __enter__(self) -> Probe:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
