"""Faults of a simulated trial: what a box or a drive does wrong, and when.

``exo sim --fault`` takes them (:func:`parse_fault`); the plant and the
lock-step graph act them out (:mod:`exo_sim.trial`, :mod:`exo_sim.graph`).
Light on purpose: the command line's help imports it.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from typing import Any, NamedTuple

import numpy as np

from exo_core.names import N_JOINTS, SENSORS

#: Sensor fault kinds (``exo sim --fault KIND:SENSOR@S[-S]``): what the box does
#: in the window. The fast path has no datagrams: there a fault is its effect on
#: the F/T node (no sample for all but ``freeze`` and ``flood``; ``flood`` none).
SENSOR_FAULTS: dict[str, str] = {
    "unplug": "the box stops sending (cable, power, reboot)",
    "freeze": "the box repeats its last sample",
    "burst": "the box's packets are lost on the way (it numbers them on: the F/T node "
             "counts the gap in rdt_sequence)",
    "corrupt": "the box's datagrams arrive malformed (a byte short of a record)",
    "status": "the box flags its samples (RDT status word: error summary bit)",
    "flood": "besides its samples, FLOOD_DATAGRAMS malformed datagrams a period "
             "reach the F/T node",
}
#: Kinds in which the F/T node gets no sample from the box.
NO_SAMPLE = ("unplug", "burst", "corrupt", "status")
#: Malformed datagrams a period of a ``flood`` fault.
FLOOD_DATAGRAMS = 50


def _window(text: str, when: str) -> tuple[float, float | None]:
    """``S`` or ``S-S`` [s] (a '-' after an exponent's 'e' is the exponent's sign).

    :raises ValueError: naming what is wrong.
    """
    start, end = (re.split(r"(?<![eE])-", when, maxsplit=1) + [""])[:2]
    try:
        begin, stop = float(start), float(end) if end else None
    except ValueError:
        raise ValueError(f"fault {text!r}: times must be numbers [s]") from None
    if not (math.isfinite(begin) and begin >= 0) or (stop is not None and not stop > begin):
        raise ValueError(f"fault {text!r}: need 0 <= start < end")
    return begin, stop


class Fault(NamedTuple):
    """A sensor fault from ``start`` [s] to ``end`` [s] (None: for good) of one of
    the :data:`SENSOR_FAULTS` kinds."""

    sensor: str
    start: float
    end: float | None = None
    kind: str = "unplug"

    @classmethod
    def parse(cls, text: str, kind: str = "unplug") -> Fault:
        """``[KIND:]SENSOR@SECONDS`` or ``[KIND:]SENSOR@SECONDS-SECONDS`` (KIND: ``kind``).

        :raises ValueError: naming what is wrong.
        """
        if ":" in text:
            kind, _, rest = text.partition(":")
        else:
            rest = text
        if kind not in SENSOR_FAULTS:
            raise ValueError(f"fault {text!r}: the kind {kind!r} is not one of "
                             f"{', '.join(SENSOR_FAULTS)}")
        sensor, _, when = rest.partition("@")
        if sensor not in SENSORS or not when:
            raise ValueError(f"fault {text!r}: expected [KIND:]SENSOR@SECONDS[-SECONDS] with "
                             f"a sensor of {', '.join(SENSORS)}")
        return cls(sensor, *_window(text, when), kind)

    @property
    def label(self) -> str:
        end = "" if self.end is None else f"-{self.end:g}"
        return f"{self.kind}:{self.sensor}@{self.start:g}{end}"

    def active(self, t: float) -> bool:
        return t >= self.start and (self.end is None or t < self.end)


class DriveFault(NamedTuple):
    """Drive ``joint`` (1-7) goes to Fault at ``start`` [s] and sends an EMCY with
    ``code`` (CiA 301; 0x2310: continuous over-current). The node graph only: the
    fast path has no drives."""

    joint: int
    start: float
    code: int = 0x2310

    @classmethod
    def parse(cls, text: str) -> DriveFault:
        """``J<1-7>@SECONDS`` (after ``drive:``).

        :raises ValueError: naming what is wrong.
        """
        target, _, when = text.partition("@")
        joint = target[1:]
        if not (target[:1] in "Jj" and joint.isdigit() and 1 <= int(joint) <= N_JOINTS) \
                or not when:
            raise ValueError(f"drive fault {text!r}: expected J<1-{N_JOINTS}>@SECONDS")
        start, end = _window(text, when)
        if end is not None:
            raise ValueError(f"drive fault {text!r}: a drive fault lasts until ~/reset "
                             "(no end time)")
        return cls(int(joint), start)

    @property
    def label(self) -> str:
        return f"drive:J{self.joint}@{self.start:g}"


#: Control process fault kinds (``exo sim --fault control:KIND@S``).
CONTROL_FAULTS: dict[str, str] = {
    "kill": "the control process is killed (SIGKILL): nothing commands, nothing beats; "
            "the drives' own watchdogs (consumer heartbeat, 0x1016) must stop them",
}


class ControlFault(NamedTuple):
    """The control process (the composed stack) fails at ``start`` [s], for good. The
    node graph only: the fast path has no process to kill, nor drives.

    From then on the simulation runs the robot on its own at the wall clock's pace,
    as the world does: the drives see SYNCs but no RPDO and no master heartbeat, and
    hold their last torque until their consumer heartbeat time has passed."""

    start: float
    kind: str = "kill"

    @classmethod
    def parse(cls, text: str) -> ControlFault:
        """``KIND@SECONDS`` (after ``control:``).

        :raises ValueError: naming what is wrong.
        """
        kind, _, when = text.partition("@")
        if kind not in CONTROL_FAULTS or not when:
            raise ValueError(f"control fault {text!r}: expected KIND@SECONDS with a kind of "
                             f"{', '.join(CONTROL_FAULTS)}")
        start, end = _window(text, when)
        if end is not None:
            raise ValueError(f"control fault {text!r}: a killed process stays dead "
                             "(no end time)")
        return cls(start, kind)

    @property
    def label(self) -> str:
        return f"control:{self.kind}@{self.start:g}"


def parse_fault(text: str) -> Fault | DriveFault | ControlFault:
    """``exo sim --fault``: ``drive:J<n>@S``, ``control:kill@S`` or a sensor fault
    (:meth:`Fault.parse`).

    :raises ValueError: naming what is wrong.
    """
    if text.startswith("drive:"):
        return DriveFault.parse(text[len("drive:"):])
    if text.startswith("control:"):
        return ControlFault.parse(text[len("control:"):])
    return Fault.parse(text)


#: [s] after a fault's start over which its peak torque is taken.
PEAK_WINDOW = 0.5


def fault_figures(start: float, faulty: Any, clean: Any,
                  counts: Mapping[str, int] | None = None,
                  clean_counts: Mapping[str, int] | None = None) -> dict[str, Any]:
    """The fault table's figures of one fault at ``start`` [s], from a recorded trial
    (:class:`~exo_sim.trial.TrialResult` with its trace) and the same trial without it.

    - ``detected_ms``: the first fusion event from the period before ``start`` on
      (a drive's EMCY is taken before the period's SYNC), after ``start`` [ms];
      None: nothing was reported.
    - ``event``: that event's text.
    - ``deviation_mm``: the largest distance of the hand (pointer) from where it is
      in the trial without the fault, in the :data:`PEAK_WINDOW` after ``start``
      [mm] (later, the two trials' timing drifts apart and distance says little).
    - ``hold_mm``: after a safe state, how far the hand moves from where it was at
      the stop [mm] (None without a stop).
    - ``peak_torque_nm`` / ``clean_peak_torque_nm``: the largest torque a drive
      applies in the :data:`PEAK_WINDOW` after ``start`` [N·m], with and without it.
    - ``lost``: per topic, messages the bag has fewer than the fault-free one's
      (topics that lost none, or gained some, are left out; so is ``/clock``,
      which the simulation republishes while it waits).

    :raises ValueError: when the traces differ in length (not the same trial).
    """
    t = np.asarray(faulty.trace["t"])
    if t.shape != np.asarray(clean.trace["t"]).shape:
        raise ValueError("the faulty and the clean trial must have the same periods")
    dt = float(t[1] - t[0])
    after = t >= start
    events = [(when, text) for when, text in faulty.events if when >= start - dt * 1.5]
    detected = events[0] if events else None
    hand, clean_hand = faulty.trace["pointer_exo"], clean.trace["pointer_exo"]
    window = after & (t < start + PEAK_WINDOW)
    deviation = np.linalg.norm(hand[window] - clean_hand[window], axis=1).max()
    stop = next((when for when, text in events if text.startswith("safe state")), None)
    hold = None
    if stop is not None:
        held = hand[t >= stop]
        hold = float(np.linalg.norm(held - held[0], axis=1).max() * 1e3)
    lost = {}
    if counts is not None and clean_counts is not None:
        lost = {topic: n - counts.get(topic, 0) for topic, n in clean_counts.items()
                if n > counts.get(topic, 0) and topic != "/clock"}
    return {
        "detected_ms": None if detected is None else max(detected[0] - start, 0.0) * 1e3,
        "event": None if detected is None else detected[1],
        "deviation_mm": float(deviation * 1e3),
        "hold_mm": hold,
        "peak_torque_nm": float(np.abs(faulty.trace["torque"][window]).max()),
        "clean_peak_torque_nm": float(np.abs(clean.trace["torque"][window]).max()),
        "lost": lost,
    }


__all__ = ["CONTROL_FAULTS", "ControlFault", "DriveFault", "FLOOD_DATAGRAMS", "Fault", "NO_SAMPLE", "PEAK_WINDOW", "SENSOR_FAULTS",
           "fault_figures", "parse_fault"]
