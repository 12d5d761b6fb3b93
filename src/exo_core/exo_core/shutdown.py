"""SIGINT and SIGTERM as a stop request (pure: no rclpy here; the ``exo`` command and the
recorder use it too)."""

from __future__ import annotations

import signal
import threading
from types import FrameType
from typing import Any

STOP_SIGNALS: tuple[signal.Signals, ...] = (signal.SIGINT, signal.SIGTERM)


class StopOnSignals:
    """SIGINT and SIGTERM as a request to stop, never an exception in a callback.

    Python's own SIGINT handler raises ``KeyboardInterrupt`` at whatever
    bytecode the main thread runs next. While an executor spins, that is
    mostly inside a callback the C++ executor called: the process aborts
    (``terminate called after throwing an instance of
    'pybind11::error_already_set'``) or the executor logs a FATAL callback
    exception. rclpy's own handlers (``SignalHandlerOptions.ALL``) chain to
    Python's, with the same result. So within this context manager both
    signals only set :attr:`event` once :meth:`arm` was called (the loop
    polls it); before that (a node being built, no callback running) they
    raise ``KeyboardInterrupt``, so that a start-up which hangs on a device
    can still be interrupted. The previous handlers come back on exit.

    Nested (``exo record`` inside the ``exo`` command's own), a signal the
    outer one took before the inner one was entered is not lost: the inner
    event is set on entry (:func:`stop_pending`).

    Handlers can only be installed from the main thread; elsewhere this is a
    no-op (the event is still there to be set by the caller).

    :param event: the event to set (default: a new one).
    :param armed: set the event from the first signal on (no ``KeyboardInterrupt``).
    :param ignore_after: on exit, ignore both signals instead of restoring the
        previous handlers: the process is ending (a process's main runner). A
        late signal, such as the second SIGINT of a Ctrl-C on ``ros2 launch``
        (the terminal's, then launch's own), would otherwise kill it during its
        last clean-up: Python puts the default action back while it finalizes,
        and DDS is torn down then.
    """

    def __init__(self, event: threading.Event | None = None, *, armed: bool = False,
                 ignore_after: bool = False) -> None:
        self.event = event if event is not None else threading.Event()
        self.armed = armed
        self.ignore_after = ignore_after
        self.signum: int | None = None  #: the first signal received
        self._previous: dict[int, Any] = {}

    def arm(self) -> None:
        """From now on a signal sets :attr:`event` and raises nothing."""
        self.armed = True

    def is_set(self) -> bool:
        return self.event.is_set()

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if self.signum is None:
            self.signum = signum
        self.event.set()
        if not self.armed:
            raise KeyboardInterrupt

    def __enter__(self) -> StopOnSignals:
        if threading.current_thread() is threading.main_thread():
            for sig in STOP_SIGNALS:
                # Installed even over an inherited SIG_IGN (a background job of a
                # non-interactive shell): a stop request must always be heard.
                self._previous[sig] = signal.signal(sig, self._handle)
            if any(stop_pending(h) for h in self._previous.values()):
                self.event.set()  # a signal came before: stop at the first look
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, handler in self._previous.items():
            if self.ignore_after:
                handler = signal.SIG_IGN
            signal.signal(sig, handler if handler is not None else signal.SIG_DFL)
        self._previous.clear()


def stop_pending(handler: Any) -> bool:
    """Whether ``handler`` (as :func:`signal.getsignal` gives it) is the handler of a
    stop request that was signalled: a :class:`StopOnSignals`'s, or any bound method
    of an object whose ``event`` (a threading.Event) is set."""
    owner = getattr(handler, "__self__", None)
    event = getattr(owner, "event", None)
    return isinstance(event, threading.Event) and event.is_set()
