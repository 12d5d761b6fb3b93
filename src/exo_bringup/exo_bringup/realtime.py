"""What the 1 kHz loop asks of the interpreter and the OS (each a parameter).

* ``realtime.switch_interval`` [s]: ``sys.setswitchinterval``. CPython hands
  the GIL to a waiting thread only after this long (5 ms by default): a CAN
  receive thread that wakes for its cycle while the executor thread runs
  Python waits up to that long. 0.5 ms bounds the wait at half a cycle.
* ``realtime.gc_freeze``: ``gc.freeze()`` once the nodes are up, so the
  collector's older generations do not walk the start-up objects (numpy,
  pinocchio, rclpy) in the middle of a cycle. The full collection goes first,
  before the CAN master opens (:func:`quiet_start`): it holds the GIL for
  about 100 ms (99 ms measured with config A's nodes, twice that with the
  machine's two cores busy), long enough, once the drives watch the master's
  heartbeat, for incomplete cycles to withhold it past the drives' 150 ms.
* ``realtime.sched_fifo_priority`` (0: off): SCHED_FIFO at this priority for
  every thread of the process (the CAN receive threads run the cycle).
* ``realtime.lock_memory``: ``mlockall(MCL_CURRENT | MCL_FUTURE)``, no page
  faults on the cycle's path.
* ``realtime.cpus`` (empty: all): CPU affinity of every thread.

Each is applied by :func:`apply_realtime` and reported in one line; one the
OS refuses (no CAP_SYS_NICE, RLIMIT_MEMLOCK, a CPU that is not there) is
reported with the reason and what to do, and the rest still applies.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import gc
import os
import sys
import threading
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

from exo_core.params import Param, Table

MCL_CURRENT, MCL_FUTURE = 1, 2  # <sys/mman.h> on Linux

#: The ``realtime.*`` parameters (read only; a value the OS or the interpreter refuses is
#: reported by :func:`apply_realtime`, not refused at the declaration).
PARAMETERS: Table = {
    "realtime.switch_interval": Param(0.0005, "sys.setswitchinterval [s]: longest wait of a "
                                      "thread for the GIL (CPython's default 0.005 is five "
                                      "cycles).", read_only=True),
    "realtime.gc_freeze": Param(True, "gc.freeze() after start-up: the collector leaves the "
                                "start-up objects alone.", read_only=True),
    "realtime.sched_fifo_priority": Param(0, "SCHED_FIFO priority 1-99 of every thread (0: the "
                                          "default scheduler). Needs CAP_SYS_NICE or rtprio "
                                          "limits.", read_only=True),
    "realtime.lock_memory": Param(False, "mlockall(MCL_CURRENT | MCL_FUTURE): no page faults "
                                  "in the cycle. Needs CAP_IPC_LOCK or a large "
                                  "RLIMIT_MEMLOCK.", read_only=True),
    "realtime.cpus": Param([-1], "CPU affinity of every thread, e.g. [1] ([-1]: all CPUs).",
                           read_only=True),
}


@dataclass(frozen=True)
class RealtimeSettings:
    """The ``realtime.*`` values (defaults: the table's)."""

    switch_interval: float = PARAMETERS["realtime.switch_interval"].default  # [s]
    gc_freeze: bool = PARAMETERS["realtime.gc_freeze"].default
    sched_fifo_priority: int = PARAMETERS["realtime.sched_fifo_priority"].default
    lock_memory: bool = PARAMETERS["realtime.lock_memory"].default
    cpus: tuple[int, ...] = field(default_factory=tuple)  # empty: all


def declare_realtime(node: Any) -> RealtimeSettings:
    """Declare the ``realtime.*`` parameters on ``node`` (an rclpy node) and read them.

    :raises rclpy.exceptions.ParameterException: for a value of the wrong type.
    """
    from exo_core.ros import declare_table  # ROS only here: apply_realtime needs none

    values = {name.split(".", 1)[1]: value
              for name, value in declare_table(node, PARAMETERS).items()}
    cpus = tuple(int(c) for c in values.pop("cpus") if int(c) >= 0)
    return RealtimeSettings(cpus=cpus, **values)


def _threads() -> list[int]:
    """Native ids of the process's Python threads (the CAN receive threads among them)."""
    return [t.native_id for t in threading.enumerate() if t.native_id is not None]


_quiet_depth = 0  # quiet_start() blocks entered and not left


@contextlib.contextmanager
def quiet_start() -> Iterator[None]:
    """Around building the nodes: one full collection first, then no automatic one
    until the end of the block (by which :func:`apply_realtime` has frozen the
    start-up objects). A collection of the start-up objects holds the GIL for
    ~100 ms; after the CAN master opens, that starves its receive and heartbeat
    threads, and the drives' consumer heartbeat (150 ms) stops them."""
    global _quiet_depth
    if _quiet_depth == 0:  # nested (a robot's arms, each an ArmGraph): the outer one's
        gc.collect()
    _quiet_depth += 1
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        _quiet_depth -= 1
        if was:
            gc.enable()


def apply_realtime(settings: RealtimeSettings) -> list[str]:
    """Apply what ``settings`` asks for, each step on its own.

    :returns: one line per setting: what was done, or why not and what to do.
    """
    out = []
    if not 1e-6 <= settings.switch_interval <= 0.1:
        out.append(f"realtime.switch_interval {settings.switch_interval} s refused: "
                   "use 1e-6 to 0.1 s")
    else:
        sys.setswitchinterval(settings.switch_interval)
        out.append(f"GIL switch interval {sys.getswitchinterval() * 1e3:g} ms")
    if settings.gc_freeze:
        gc.freeze()  # no collection here: the master's watchdogs are armed (quiet_start)
        out.append(f"gc: {gc.get_freeze_count()} start-up objects frozen")
    if settings.sched_fifo_priority:
        out.append(_fifo(settings.sched_fifo_priority))
    if settings.lock_memory:
        out.append(_mlockall())
    if settings.cpus:
        out.append(_affinity(settings.cpus))
    return out


def _fifo(priority: int) -> str:
    if not 1 <= priority <= 99:
        return f"realtime.sched_fifo_priority {priority} refused: use 1-99 (0: off)"
    try:
        for tid in _threads():
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:
        return ("SCHED_FIFO refused (no permission): run with CAP_SYS_NICE or raise "
                "'rtprio' in /etc/security/limits.conf; running with the default scheduler")
    except OSError as exc:
        return f"SCHED_FIFO refused ({exc.strerror}); running with the default scheduler"
    return f"SCHED_FIFO priority {priority} for {len(_threads())} threads"


def _mlockall() -> str:
    libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    if libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
        err = ctypes.get_errno()
        return (f"mlockall refused ({os.strerror(err)}): run with CAP_IPC_LOCK or raise "
                "'memlock' in /etc/security/limits.conf; memory may page")
    return "memory locked (mlockall)"


def _affinity(cpus: Sequence[int]) -> str:
    try:
        for tid in _threads():
            os.sched_setaffinity(tid, set(cpus))
    except OSError as exc:
        return (f"CPU affinity {sorted(cpus)} refused ({exc.strerror}): the machine has CPUs "
                f"{sorted(os.sched_getaffinity(0))}")
    return f"CPU affinity {sorted(cpus)}"
