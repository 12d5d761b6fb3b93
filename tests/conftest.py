"""Shared fixtures. DDS stays on this machine, in a domain of our own."""

from __future__ import annotations

import os
from pathlib import Path

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
# A domain by this session's pid (two runs collide 1 time in 40; EXO_TEST_ROS_DOMAIN_ID to
# choose one): two runs on one machine (a shared CI host) in one domain would hear each
# other's nodes, so not the caller's ROS_DOMAIN_ID (the Makefile exports the demo's, 42).
os.environ["ROS_DOMAIN_ID"] = os.environ.get("EXO_TEST_ROS_DOMAIN_ID",
                                             str(60 + os.getpid() % 40))

import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from hypothesis import HealthCheck, settings  # noqa: E402

# Hypothesis profiles. "ci" (the default) is derandomized (the same examples
# every run, no example database), so a CI failure reproduces locally; the
# fuzz tests take shares of max_examples (tests/strategies.py: examples()).
# "long" is the long fuzz run, random and with the database in .hypothesis/
# (a failure found once is replayed first next time):
#   HYPOTHESIS_PROFILE=long .venv/bin/python -m pytest tests/test_fuzz_*.py
settings.register_profile("ci", deadline=None, max_examples=200, derandomize=True,
                          print_blob=True, suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("long", deadline=None, max_examples=20000,
                          suppress_health_check=[HealthCheck.too_slow])
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "config"


#: Threads a closed CAN master, emulator or bus leaves none of (python-can's notifier
#: and cyclic tasks, canopen's, ours); their names start so.
CAN_THREADS = ("Cyclic send task", "Notifier for bus", "CiA402Master", "heartbeats ")


def _can_leftovers() -> tuple[dict[int, str], dict[int, Any]]:
    """Live CAN threads (ident -> name), and virtual-bus queues attached to a channel
    (id -> queue)."""
    import threading

    from can.interfaces import virtual

    threads = {t.ident: t.name for t in threading.enumerate()
               if t.name.startswith(CAN_THREADS) and t.ident is not None}
    with virtual.channels_lock:
        queues = {id(q): q for qs in virtual.channels.values() for q in qs}
    return threads, queues


@pytest.fixture(scope="module", autouse=True)
def no_can_leftovers():
    """A test module leaves no CAN thread running and no virtual bus attached.

    A leaked bus keeps taking a deep copy of every frame on its channel into a queue
    nobody reads, and a leaked thread keeps sending: memory, the garbage collector's
    work and the load grow for the rest of the session, and every later timing-bound
    test suffers. So a leak is an error of the module that leaked, counted against
    what was there when the module began (not again in the modules after it), and the
    queues it leaked are detached from their channels (their frames go nowhere)."""
    threads_before, queues_before = _can_leftovers()
    yield
    from can.interfaces import virtual

    def new() -> tuple[list[str], list[Any]]:
        threads, queues = _can_leftovers()
        return ([name for ident, name in threads.items() if ident not in threads_before],
                [q for key, q in queues.items() if key not in queues_before])

    clean = poll(lambda: new() == ([], []), 5.0, lambda: time.sleep(0.05))
    if clean:
        return
    threads, queues = new()
    with virtual.channels_lock:
        for queue_list in virtual.channels.values():
            queue_list[:] = [q for q in queue_list if not any(q is leaked for leaked in queues)]
    threads.sort()
    shown = ", ".join(threads[:6]) + (" ..." if len(threads) > 6 else "")
    pytest.fail(f"the module left {len(threads)} CAN threads running"
                f"{f' ({shown})' if threads else ''} and {len(queues)} virtual-bus queues "
                "attached: a master, emulator or bus was not closed")


@pytest.fixture(scope="session")
def arm():
    from exo_fusion.kinematics import ArmKinematics

    return ArmKinematics()


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20210202)


def random_posture(arm, rng: np.random.Generator) -> np.ndarray:
    """A joint configuration inside the URDF limits [rad]."""
    return rng.uniform(arm.lower_limits, arm.upper_limits)


WAIT_TIMEOUT = 10.0  # [s] generous: the machine is shared


def poll(condition: Callable[[], Any], timeout: float, step: Callable[[], Any]) -> Any:
    """Call ``step`` until ``condition()`` is truthy: its value, or None once ``timeout``
    [s] (steady clock) has passed (the helpers below decide what a time-out means)."""
    deadline = time.monotonic() + timeout
    while True:
        value = condition()
        if value:
            return value
        if time.monotonic() > deadline:
            return None
        step()


def wait_for(condition: Callable[[], Any], timeout: float = WAIT_TIMEOUT,
             what: str = "condition", period: float = 0.002) -> Any:
    """Poll ``condition`` until truthy (returned) or fail after ``timeout`` [s] (steady clock)."""
    value = poll(condition, timeout, lambda: time.sleep(period))
    if value is None:
        pytest.fail(f"timed out after {timeout} s waiting for {what}")
    return value


def spin_until(executor: Any, condition: Callable[[], Any], timeout: float = WAIT_TIMEOUT) -> bool:
    """Spin ``executor`` (spin_once with a timeout: EventsExecutor.spin() never dispatches
    here) until ``condition`` holds or ``timeout`` [s] passes on a steady clock."""
    return poll(condition, timeout, lambda: executor.spin_once(timeout_sec=0.005)) is not None



def free_port_base() -> int:
    """A free twin port base below the ephemeral range, at random (tests run in any order)."""
    import random

    from exo_bringup.twin import free_port_base as first_free

    return first_free(random.randrange(20000, 32000, 20) for _ in range(200))


def free_robot(tmp_path: Path, params: str = "config_a.yaml") -> Path:
    """A robot file of both arms on free port bases of their own (tests run in parallel
    with other twins)."""
    from exo_bringup.twin import twin_ports

    right = free_port_base()
    left = free_port_base()
    while set(twin_ports(left)) & set(twin_ports(right)):
        left = free_port_base()
    path = tmp_path / "robot.yaml"
    path.write_text("arms:\n"
                    f"  - {{namespace: right, params: {CONFIG / params}, port_base: {right}}}\n"
                    f"  - {{namespace: left, params: {CONFIG / params}, port_base: {left}}}\n",
                    encoding="utf-8")
    return path
