"""Spinning rclpy's EventsExecutor (the fast executor the 1 kHz path needs)."""

from __future__ import annotations

from typing import Any

import rclpy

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
