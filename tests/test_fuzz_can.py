"""Property tests of what reaches the joints from the CAN buses: the
CiA 402 codecs, and frames injected on real python-can ``virtual`` buses
into a running :class:`~exo_drivers.canopen_master.CiA402Master` with
emulated drives.

The master's receive threads keep running, no exception escapes a callback
(canopen logs those), every malformed, error and 29-bit frame is counted
and nothing else is, and after a reset the drives cycle and take commands
again. Strategies: ``tests/strategies.py``; a long run:
``HYPOTHESIS_PROFILE=long`` (see docs/testing.md).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterator, Sequence
from typing import Any

import can
import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, find, given, settings
from hypothesis import strategies as st

from can_helpers import SCALING, drives, start_emulators, unique_buses
from exo_drivers import cia402
from exo_drivers.canopen_master import CiA402Master, parse_buses
from exo_drivers.cia402 import PdoLayout, State
from exo_drivers.errors import DecodeError
from strategies import (
    NODE_IDS,
    SPLIT,
    examples,
    frames,
    pdo_layouts,
    statuswords,
    timeout,
)

pytestmark = timeout()  # pytest.ini's 300 s, scaled for a long run
WAIT = 10.0  # [s] generous: the machine is shared
_TPDO1 = PdoLayout(cia402.TPDO1)
_TPDO2 = PdoLayout(cia402.TPDO2)
COUNTERS = ("rejected_frames", "error_frames", "foreign_frames")


# =========================================================================== codec oracles

def check_statusword(word: int) -> None:
    """state_from_statusword gives the first matching pattern's state, or a DecodeError."""
    try:
        state = cia402.state_from_statusword(word)
    except DecodeError as exc:
        assert str(exc), "DecodeError without a reason"
        state = None
    expected = next((s for mask, value, s in cia402._STATUS_PATTERNS if word & mask == value),
                    None)
    assert state == expected, f"statusword {word:#x}: {state}, expected {expected}"


def check_pdo_decode(layout: PdoLayout, payload: bytes) -> None:
    """A payload of the layout's size decodes to in-range values that pack
    back to it; any other size is a DecodeError."""
    try:
        values = layout.decode(payload)
    except DecodeError:
        assert len(payload) != layout.size, f"refused a {len(payload)}-byte payload"
        return
    assert len(payload) == layout.size and len(values) == len(layout.entries), \
        f"decoded {len(payload)} bytes to {values}"
    for v, e in zip(values, layout.entries):
        low, high = ((-(1 << e.bits - 1), (1 << e.bits - 1) - 1) if e.signed
                     else (0, (1 << e.bits) - 1))
        assert low <= v <= high, f"{v} out of range of {e}"
    assert layout.pack(*values) == bytes(payload), "decode/pack does not round-trip"


def check_state_machine(state: State, controlword: int, previous: int, enable: bool) -> None:
    """The master's next controlword is a u16 and the drive's next state a State."""
    word = cia402.next_controlword(state, enable, previous)
    assert isinstance(word, int) and 0 <= word <= 0xFFFF, \
        f"next_controlword({state}, {enable}, {previous:#x}) = {word!r}"
    after = cia402.drive_transition(state, controlword, previous)
    assert isinstance(after, State), f"drive_transition({state}, {controlword:#x}) = {after!r}"


def test_every_statusword_decodes_to_its_state_or_raises_decode_error() -> None:
    for word in range(0x10000):
        check_statusword(word)


@given(statuswords)
def test_any_integer_statusword_decodes_or_raises_decode_error(word: int) -> None:
    check_statusword(word)


@given(pdo_layouts, st.binary(max_size=16))
def test_pdo_decode_of_any_payload(entries: tuple[Any, ...], payload: bytes) -> None:
    check_pdo_decode(PdoLayout(entries), payload)


@given(st.sampled_from(list(State)), st.integers(0, 0xFFFF), st.integers(0, 0xFFFF),
       st.booleans())
def test_state_machine_of_any_controlword(state: State, word: int, previous: int,
                                          enable: bool) -> None:
    check_state_machine(state, word, previous, enable)


def test_enable_operation_from_ready_to_switch_on_reaches_operation_enabled() -> None:
    """Found by the fuzz run: a drive that got Enable Operation in Ready to
    Switch On stopped in Switched On for good (the emulator acts on a
    controlword when it changes, and the master kept sending the same one)."""
    assert cia402.drive_transition(State.READY_TO_SWITCH_ON, cia402.CW_ENABLE_OPERATION) \
        is State.OPERATION_ENABLED


# =========================================================================== the master

def frame_effect(msg: can.Message, node_ids: Sequence[int]) -> str | None:
    """The master's counter one frame on a bus with ``node_ids`` must raise, if any.

    Error frames and 29-bit frames are counted as such; a data frame on a
    drive's TPDO1, TPDO2, EMCY or heartbeat COB-ID that does not decode
    (wrong length, a statusword of no CiA 402 state, an EMCY under 3 bytes,
    an empty heartbeat) is rejected; anything else is no count (a drive's
    COB-ID on the other bus too: no drive of that bus has it).
    """
    if msg.is_error_frame:
        return "error_frames"
    if msg.is_extended_id:
        return "foreign_frames"
    if msg.is_remote_frame:
        return None
    cob, data = msg.arbitration_id, bytes(msg.data)
    for nid in node_ids:
        if cob == cia402.tpdo_cob(1, nid):
            if len(data) != _TPDO1.size:
                return "rejected_frames"
            try:
                cia402.state_from_statusword(_TPDO1.unpack(data)[0])
            except DecodeError:
                return "rejected_frames"
            return None
        if cob == cia402.tpdo_cob(2, nid):
            return "rejected_frames" if len(data) != _TPDO2.size else None
        if cob == cia402.emcy_cob(nid):
            return "rejected_frames" if len(data) < 3 else None
        if cob == cia402.heartbeat_cob(nid):
            return "rejected_frames" if not data else None
    return None


def eventually(condition: Callable[[], Any], within: float = WAIT) -> Any:
    """Poll ``condition`` until truthy (returned) or ``within`` [s]; then its last value."""
    deadline = time.monotonic() + within
    while not (value := condition()) and time.monotonic() < deadline:
        time.sleep(0.002)
    return value


class _ErrorLog(logging.Handler):
    """Collects ERROR records: canopen logs an exception that escaped a callback."""

    def __init__(self) -> None:
        super().__init__(logging.ERROR)
        self.records: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(f"{record.name}: {record.getMessage()}")


class CanRig:
    """Seven emulated drives on two virtual buses (:data:`strategies.SPLIT`),
    the master, and one more python-can bus per channel to inject frames
    from; a context manager. 4 ms SYNC, 50 ms heartbeats."""

    def __init__(self) -> None:
        specs = unique_buses(SPLIT)
        self.emulators = start_emulators(specs)
        self.drives = drives(self.emulators)
        self.faults: list[str] = []
        self.log = _ErrorLog()
        self._levels: dict[str, int] = {}
        for name in ("canopen", "can"):
            logger = logging.getLogger(name)
            self._levels[name] = logger.level
            if not logger.isEnabledFor(logging.ERROR):
                logger.setLevel(logging.ERROR)
            logger.addHandler(self.log)
        self.injectors: list[can.BusABC] = []
        buses = parse_buses(specs)
        self.master = CiA402Master(
            list(NODE_IDS), [SCALING] * len(NODE_IDS), buses, interface="virtual",
            # 4 ms: at 2 ms the rig's process (seven drives, the master, the injectors'
            # copies of every frame) ran near a whole core, and fell behind its queues.
            sync_period=0.004, command_timeout=0.05, heartbeat_period=0.05,
            heartbeat_timeout=0.5, cycle_timeout=1.0, on_fault=self.faults.append,
            # Frames, not the budget or the drives' watchdog (as test_can_master's arm):
            # the master shares this process with its drives and the suite's load.
            missed_cycle_budget=999, consumer_heartbeat_time=1.0)
        try:
            self.master.open()
            self.injectors = [can.Bus(interface="virtual", channel=b.channel) for b in buses]
            self.recover()
        except BaseException:
            self.close()
            raise

    def __enter__(self) -> CanRig:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self.master.close()
        for bus in self.injectors:
            bus.shutdown()
        for emulator in self.emulators:
            emulator.close()
        for name, level in self._levels.items():
            logging.getLogger(name).removeHandler(self.log)
            logging.getLogger(name).setLevel(level)

    def counters(self) -> dict[str, int]:
        return {name: getattr(self.master, name) for name in COUNTERS}

    def inject(self, batch: Sequence[tuple[int, can.Message]]) -> None:
        """Send ``(bus index, frame)`` pairs, wait until the master has taken
        them all, and check what it counted and that it still receives."""
        before = self.counters()
        expected = dict(before)
        for bus, msg in batch:
            effect = frame_effect(msg, SPLIT[bus])
            if effect is not None:
                expected[effect] += 1
            self.injectors[bus].send(msg)
        # An error frame last on every bus: once all are counted, every frame
        # before them was handled (each bus's receive thread keeps the order).
        for bus in self.injectors:
            bus.send(can.Message(is_error_frame=True, arbitration_id=0, is_extended_id=False))
        expected["error_frames"] += len(self.injectors)
        assert eventually(lambda: self.master.error_frames >= expected["error_frames"]), \
            "timed out waiting for the master to take the frames"
        got = self.counters()
        assert got == expected, f"master counted {got}, expected {expected} (before {before})"
        self.check_alive()
        for bus in self.injectors:  # they receive the whole bus too: keep their queues short
            while bus.recv(0) is not None:
                pass

    def check_alive(self) -> None:
        """The receive threads run and no callback raised."""
        assert self.master.receiving, "a receive thread of the master is no longer running"
        records, self.log.records = self.log.records, []
        assert not records, "exception in a CAN callback: " + " | ".join(records[:3])

    def recover(self) -> None:
        """Reset; the arm must cycle in Operation Enabled and take a command again."""
        m = self.master
        m.reset()
        start = m.cycles
        assert eventually(lambda: m.fault is None and m.cycles > start + 3 and
                          all(s == State.OPERATION_ENABLED for s in m.feedback.states)), \
            f"not operation enabled after reset: {self.describe()}"
        torque = np.linspace(-2.0, 2.0, len(NODE_IDS))
        expected = [SCALING.torque_permille(t) for t in torque]
        assert eventually(lambda: m.command(torque) and
                          [self.drives[n].applied_torque for n in NODE_IDS] == expected), \
            f"a command did not reach the drives after reset: {self.describe()}"
        self.check_alive()

    def describe(self) -> str:
        """The master's and the drives' view, for a failure message."""
        m = self.master
        shown = ", ".join(f"{n}: {d.state.value} cw {d.controlword:#x} nmt {d.node.nmt.state}"
                          for n, d in self.drives.items())
        return (f"fault {m.fault!r} (before: {self.faults[-4:-1]}); cycles {m.cycles}; master "
                f"sees {[s.value for s in m.feedback.states]}; drives {shown}")


@pytest.fixture(scope="module")
def can_rig() -> Iterator[CanRig]:
    with CanRig() as rig:
        yield rig


@settings(max_examples=examples(0.4), deadline=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(frames(), min_size=1, max_size=40))
def test_master_survives_any_frames_and_cycles_again(can_rig: CanRig,
                                                     batch: list[tuple[int, can.Message]]) -> None:
    """Frames into the running master: it counts exactly the malformed, error
    and 29-bit ones, its receive threads live, no callback raised; after a
    reset every drive is enabled and takes a command."""
    can_rig.inject(batch)
    can_rig.recover()


def _frame(cob: int, data: bytes, extended: bool = False) -> tuple[int, can.Message]:
    return 0, can.Message(arbitration_id=cob, is_extended_id=extended, data=data)


def test_the_rig_sees_a_frame_counted_wrongly(can_rig: CanRig) -> None:
    """The oracle can fail: a too-short heartbeat the model did not expect
    (sent behind its back) makes the count differ."""
    can_rig.injectors[0].send(can.Message(arbitration_id=cia402.heartbeat_cob(1),
                                          is_extended_id=False, data=b""))
    with pytest.raises(AssertionError, match="master counted"):
        can_rig.inject([])
    can_rig.recover()


def test_a_short_emcy_takes_the_torque_off(can_rig: CanRig) -> None:
    """Found by fuzzing: canopen's own EMCY consumer raised on an EMCY under
    8 bytes before the master's handler ran, so the torque stayed on."""
    can_rig.inject([_frame(cia402.emcy_cob(2), bytes.fromhex("102301"))])
    assert can_rig.master.fault is not None and "EMCY 0x2310" in can_rig.master.fault
    assert "drive 2" in can_rig.master.fault
    can_rig.recover()
    before = can_rig.master.rejected_frames
    can_rig.inject([_frame(cia402.emcy_cob(2), b"\x10\x23"),
                    _frame(cia402.heartbeat_cob(3), b"")])  # too short: counted
    assert can_rig.master.rejected_frames == before + 2 and can_rig.master.fault is None


def test_a_29_bit_frame_is_not_taken_for_a_drives(can_rig: CanRig) -> None:
    """canopen dispatches on the bare id: a 29-bit 0x81 was drive 1's EMCY."""
    before = can_rig.master.foreign_frames
    can_rig.inject([_frame(cia402.emcy_cob(1), bytes.fromhex("1023010000000000"), True),
                    _frame(cia402.tpdo_cob(1, 1), bytes(8), True)])
    assert can_rig.master.fault is None and can_rig.master.foreign_frames == before + 2


def test_a_reset_right_after_a_torque_off_brings_the_arm_back(can_rig: CanRig) -> None:
    """Found by fuzzing: a reset while the drives still reported Operation
    Enabled from before the torque-off counted the arm as up, and their
    drop to Switched On a moment later latched a bogus fault (14 of 100
    resets issued from on_fault did)."""
    master = can_rig.master
    relatched: list[str] = []
    previous = master.on_fault
    resets = 0

    def reset_at_once(reason: str) -> None:
        nonlocal resets
        can_rig.faults.append(reason)
        if reason.startswith("EMCY"):
            master.reset()  # e.g. a supervisor that resets at once
            resets += 1

    master.on_fault = reset_at_once
    try:
        for k in range(25):
            time.sleep(0.0004 * (k % 5))
            bus = k % 2
            can_rig.injectors[bus].send(can.Message(
                arbitration_id=cia402.emcy_cob(SPLIT[bus][0]), is_extended_id=False,
                data=bytes.fromhex("1023010000000000")))
            # The EMCY handled and reset (on a loaded machine that can take longer
            # than the window below), then the window in which the drives' drop to
            # Switched On latched the bogus fault.
            assert eventually(lambda: resets > k), "the EMCY was not handled"
            time.sleep(0.04)
            if master.fault is not None:
                relatched.append(master.fault)
            can_rig.recover()
    finally:
        master.on_fault = previous
    assert relatched == []


@pytest.mark.parametrize("effect", [None, *COUNTERS])
def test_the_frames_reach_every_count(effect: str | None) -> None:
    """No property above is vacuous: the frames raise each counter, and none."""
    find(frames(), lambda f: frame_effect(f[1], SPLIT[f[0]]) == effect,
         settings=settings(max_examples=2000, phases=[Phase.generate], database=None))


def test_the_frames_reach_a_torque_off() -> None:
    """... and EMCYs of a real drive (the torque-off the recovery must undo)."""
    def emcy(f: tuple[int, can.Message]) -> bool:
        bus, msg = f
        return not (msg.is_error_frame or msg.is_extended_id or msg.is_remote_frame) \
            and len(msg.data) >= 3 and msg.data[:2] != b"\x00\x00" \
            and msg.arbitration_id in [cia402.emcy_cob(n) for n in SPLIT[bus]]

    find(frames(), emcy, settings=settings(max_examples=5000, phases=[Phase.generate],
                                           database=None))
