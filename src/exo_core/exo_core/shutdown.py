"""SIGINT and SIGTERM as a stop request (pure: no rclpy here; the ``exo`` command and the
recorder use it too)."""

from __future__ import annotations

import _thread
import ctypes
import signal
import sys
import threading
from types import FrameType
from typing import Any

STOP_SIGNALS: tuple[signal.Signals, ...] = (signal.SIGINT, signal.SIGTERM)
#: [s] longest wait of a signal handler for its helper thread to set the event: at once
#: as a rule (a loaded machine: a few ms); this long only when the interrupted main
#: thread holds the event's lock, which it releases once the handler returns.
SET_WITHIN = 1.0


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
    polls it); before that (a node being built, no callback running) the
    first one raises ``KeyboardInterrupt``, so that a start-up which hangs on
    a device can still be interrupted, and arms (a second signal, such as
    ``ros2 launch``'s own after the terminal's, must not cut the clean-up
    short). A ``KeyboardInterrupt`` that lands where Python drops exceptions
    (a ``__del__``, a weakref callback: "Exception ignored in") is not printed
    and does not arm: the event is set, the start-up's end sees it, and the
    next signal interrupts again. The previous handlers come back on exit.

    The handler never blocks: ``Event.set()`` takes the event's lock, which
    the interrupted main thread may hold (inside ``Event.wait()``, or inside
    this handler's own ``set()`` when a second signal comes), so it is set
    from a helper thread; a deadlock there was a process that never ended.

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
        self.last: int | None = None  #: the latest signal received
        self._previous: dict[int, Any] = {}
        self._setting = False  # within the handler's set of the event
        self._auto_armed = False  # armed by the handler's own KeyboardInterrupt
        self._previous_hook: Any = None

    def arm(self) -> None:
        """From now on a signal sets :attr:`event` and raises nothing."""
        self.armed = True
        self._auto_armed = False

    def is_set(self) -> bool:
        return self.event.is_set()

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if self.signum is None:
            self.signum = signum
        self.last = signum
        if not self._setting:  # a nested signal: the outer handler sets the event
            self._setting = True
            try:
                _set_without_blocking(self.event)
            finally:
                self._setting = False
        if not self.armed:
            self.armed = self._auto_armed = True  # one KeyboardInterrupt: a clean clean-up
            raise KeyboardInterrupt

    def _on_unraisable(self, unraisable: Any) -> None:
        """``sys.unraisablehook`` while entered: drop this handler's own
        ``KeyboardInterrupt`` where Python could not raise it (the stop is in the
        event), un-arm so that the next signal interrupts; anything else goes to the
        previous hook."""
        if isinstance(unraisable.exc_value, KeyboardInterrupt) and self._auto_armed:
            self.armed = self._auto_armed = False
            return
        self._previous_hook(unraisable)

    def __enter__(self) -> StopOnSignals:
        if threading.current_thread() is threading.main_thread():
            for sig in STOP_SIGNALS:
                # Installed even over an inherited SIG_IGN (a background job of a
                # non-interactive shell): a stop request must always be heard.
                self._previous[sig] = signal.signal(sig, self._handle)
            if any(stop_pending(h) for h in self._previous.values()):
                self.event.set()  # a signal came before: stop at the first look
            self._previous_hook, sys.unraisablehook = sys.unraisablehook, self._on_unraisable
        return self

    def __exit__(self, *exc: object) -> None:
        if self.signum is not None:  # a stop was asked for, and this block's caller ends
            forget_handled_interrupt()
        for sig, handler in self._previous.items():
            if self.ignore_after:
                handler = signal.SIG_IGN
            signal.signal(sig, handler if handler is not None else signal.SIG_DFL)
        self._previous.clear()
        if self._previous_hook is not None:
            if sys.unraisablehook == self._on_unraisable:
                sys.unraisablehook = self._previous_hook
            self._previous_hook = None


def forget_handled_interrupt() -> None:
    """Clear CPython's "unhandled KeyboardInterrupt" flag. CPython sets it when a
    KeyboardInterrupt leaves code run through ``PyRun_*`` (``boost::python::exec`` is
    such a call; which library of the fusion node's start-up ran one is not found: it
    loads pinocchio, a boost.python library) and at exit then kills the process with
    SIGINT: status -2 and no traceback, though the caller caught the interrupt and
    ended cleanly (a fusion node signalled while it started, 2 of 4 fresh-clone runs). An interrupt that really leaves the program sets it again at
    the top. Elsewhere than CPython 3.11's ABI: nothing."""
    try:
        ctypes.c_int.in_dll(ctypes.pythonapi, "_Py_UnhandledKeyboardInterrupt").value = 0
    except (AttributeError, OSError, ValueError):
        pass


def _set_without_blocking(event: threading.Event) -> None:
    """``event.set()`` from a signal handler, which must not wait for a lock the main
    thread it interrupted may hold: set by a raw thread (no ``threading`` lock taken to
    start it), waited for :data:`SET_WITHIN` at most (it ends once the lock is free)."""
    if event.is_set():
        return
    done = _thread.allocate_lock()
    done.acquire()

    def setter() -> None:
        try:
            event.set()
        finally:
            done.release()

    try:
        _thread.start_new_thread(setter, ())
    except RuntimeError:  # no new thread at interpreter shutdown: nothing else runs then
        event.set()
        return
    done.acquire(timeout=SET_WITHIN)


def stop_pending(handler: Any) -> bool:
    """Whether ``handler`` (as :func:`signal.getsignal` gives it) is the handler of a
    stop request that was signalled: a :class:`StopOnSignals`'s, or any bound method
    of an object whose ``event`` (a threading.Event) is set."""
    owner = getattr(handler, "__self__", None)
    event = getattr(owner, "event", None)
    return isinstance(event, threading.Event) and event.is_set()
