"""Spinning rclpy's EventsExecutor (the fast executor the 1 kHz path needs)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

SPIN_TIMEOUT = 0.1  # [s] longest wait of one spin_once (also the shutdown latency)


def spin_until_shutdown(executor: Any, context: rclpy.Context | None = None) -> None:
    """``executor.spin()``, as a loop of ``spin_once`` with a timeout.

    rclpy 7.1.6's EventsExecutor (the PyPI wheel used here) never dispatches
    a callback when it waits without a timeout: ``spin()`` and
    ``spin_once()`` busy-loop holding the GIL. ``spin_once(timeout_sec=...)``
    works and returns after each callback, so this costs nothing at 1 kHz.

    :raises ExternalShutdownException: when the context is shut down meanwhile.
    """
    context = context if context is not None else executor.context
    while context.ok():
        executor.spin_once(timeout_sec=SPIN_TIMEOUT)


def run_node(factory: Callable[[], Node], args: Sequence[str] | None = None, *,
             fatal: tuple[type[BaseException], ...] = (), name: str = "node") -> None:
    """The ``main()`` of every node of the stack (the ros2/demos Jazzy pattern).

    ``rclpy.init``; build the node; spin an EventsExecutor until shutdown;
    ``except (KeyboardInterrupt, ExternalShutdownException)``; ``finally``
    destroy the node and ``rclpy.try_shutdown()``. An exception of a
    ``fatal`` type (a refused start-up) is logged and exits with status 1.
    """
    from rclpy.experimental import EventsExecutor

    rclpy.init(args=args)
    node = None
    try:
        node = factory()
        executor = EventsExecutor()
        executor.add_node(node)
        spin_until_shutdown(executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except fatal as exc:
        rclpy.logging.get_logger(name).fatal(str(exc))
        raise SystemExit(1) from exc
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
