"""Spinning rclpy's EventsExecutor (the fast executor the 1 kHz path needs), and
stopping it cleanly on SIGINT and SIGTERM."""

from __future__ import annotations

import contextlib
import faulthandler
import threading
from collections.abc import Callable, Iterator, Sequence
from typing import Any

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from .shutdown import StopOnSignals

__all__ = ["CLEANUP_REPORT", "EXECUTOR_SHUTDOWN", "EXIT_WATCHDOG", "SPIN_TIMEOUT", "run_node",
           "spin_until_shutdown", "watched_end"]

SPIN_TIMEOUT = 0.1  # [s] longest wait of one spin_once (also the shutdown latency)
CLEANUP_REPORT = 5.0  # [s] a clean-up still running after this dumps every thread's stack
EXECUTOR_SHUTDOWN = 5.0  # [s] longest wait of executor.shutdown() for a spin to end
#: [s] the process's end (interpreter finalization, the middleware's threads) still
#: running after this dumps every thread's stack and exits with status 1: loud, not hung.
EXIT_WATCHDOG = 20.0


def spin_until_shutdown(executor: Any, context: rclpy.Context | None = None,
                        stop: threading.Event | StopOnSignals | None = None) -> None:
    """``executor.spin()``, as a loop of ``spin_once`` with a timeout, until the
    context is shut down or ``stop`` is set (within :data:`SPIN_TIMEOUT`).

    rclpy 7.1.6's EventsExecutor (the PyPI wheel used here) never dispatches
    a callback when it waits without a timeout: ``spin()`` and
    ``spin_once()`` busy-loop holding the GIL. ``spin_once(timeout_sec=...)``
    works and returns after each callback, so this costs nothing at 1 kHz.

    :raises ExternalShutdownException: when the context is shut down meanwhile.
    """
    context = context if context is not None else executor.context
    while context.ok() and not (stop is not None and stop.is_set()):
        executor.spin_once(timeout_sec=SPIN_TIMEOUT)


@contextlib.contextmanager
def watched_end() -> Iterator[None]:
    """A process main's clean-up (the torque off, the nodes, the context), watched: still
    running after :data:`CLEANUP_REPORT` it dumps every thread's stack on stderr (a hang
    says where instead of hanging silently); from its end on, the rest of the process's
    end (atexit, the interpreter's finalization) is watched by :data:`EXIT_WATCHDOG`
    (stacks, then status 1: loud, not hung). :func:`run_node`'s and the composed arm's."""
    faulthandler.dump_traceback_later(CLEANUP_REPORT, exit=False)
    try:
        yield
    finally:
        faulthandler.cancel_dump_traceback_later()
        faulthandler.dump_traceback_later(EXIT_WATCHDOG, exit=True)


def run_node(factory: Callable[[], Node], args: Sequence[str] | None = None, *,
             fatal: tuple[type[BaseException], ...] = (), name: str = "node") -> None:
    """The ``main()`` of every node of the stack (the ros2/demos Jazzy pattern).

    ``rclpy.init`` (without rclpy's signal handlers: :class:`StopOnSignals`
    instead); build the node; spin an EventsExecutor until SIGINT, SIGTERM
    or an external shutdown; ``finally`` destroy the node (``joint_can``
    takes the torque off the drives there) and ``rclpy.try_shutdown()``.
    Either signal exits with status 0 and nothing on stderr; a signal after
    that is ignored (the process is ending). An exception of a ``fatal``
    type (a refused start-up) is logged and exits with status 1.

    Nothing of the end can hang silently: the executor, the node and the
    context (the middleware's participant) are all torn down within the
    clean-up, which dumps every thread's stack after :data:`CLEANUP_REPORT`;
    the rest of the process's end (interpreter finalization) is watched by
    :data:`EXIT_WATCHDOG` (stacks, then status 1).

    :param factory: builds the node (in the default context, from the ROS
        arguments: its name, namespace and parameters are ROS's).
    :raises SystemExit: status 1 for an exception of a ``fatal`` type.
    """
    with StopOnSignals(ignore_after=True) as stop:  # the process ends with this call
        node = None
        executor = None
        try:
            # Imported here, within the handlers: a signal during it is a normal end.
            from rclpy.experimental import EventsExecutor

            rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
            node = factory()
            executor = EventsExecutor()
            executor.add_node(node)
            stop.arm()  # callbacks may run from here on: no KeyboardInterrupt any more
            spin_until_shutdown(executor, stop=stop)
        except (KeyboardInterrupt, ExternalShutdownException):
            pass  # a signal during start-up, or a shutdown from elsewhere: a normal end
        except fatal as exc:
            rclpy.logging.get_logger(name).fatal(str(exc))
            raise SystemExit(1) from exc
        finally:
            stop.arm()  # a second Ctrl-C must not cut the torque-off short
            with watched_end():
                context = rclpy.get_default_context()
                if executor is not None:
                    executor.shutdown(timeout_sec=EXECUTOR_SHUTDOWN)
                if node is not None:
                    node.destroy_node()
                rclpy.try_shutdown()
                # The last references go here, not when this frame ends: the C++
                # executor's threads and the DDS participant (rcl_context_fini) end
                # within the watched clean-up.
                executor = node = None
                context.destroy()
