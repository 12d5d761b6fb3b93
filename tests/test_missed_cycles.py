"""The missed-cycle count (exo_drivers.missed_cycles) against the ground truth of
generated frame streams: SYNCs, TPDO1s lost or read late (pure, no CAN; the CAN
path is in test_can_master.py)."""

from __future__ import annotations

import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from exo_drivers.missed_cycles import CONFIRM_ARRIVALS, MissedCycles


@st.composite
def streams(draw: st.DrawFn) -> tuple[list[tuple[str, int]], list[int], int]:
    """A bus's stream as the master reads it: (events, truth per drive, drives).

    Each drive starts at a random SYNC (its first frame on time: the baseline),
    then per cycle its TPDO1 is lost or sent. The reader stalls now and then for
    fewer than CONFIRM_ARRIVALS SYNCs: the frames of the stall are read late, in
    one burst, in order (as on CAN), with the next cycle's, which is never lost
    (so fewer than CONFIRM_ARRIVALS frames in a row are late; and fewer are lost in a
    row: a longer gap is a silence, not counted). The last
    2 * CONFIRM_ARRIVALS cycles are on time and lose nothing."""
    drives = draw(st.integers(1, 3))
    cycles = draw(st.integers(1, 300))
    longest_stall = draw(st.integers(0, CONFIRM_ARRIVALS - 1))
    stall_p = draw(st.sampled_from([0.0, 0.05, 0.3]))
    tail = 2 * CONFIRM_ARRIVALS
    starts = [draw(st.integers(1, 5)) for _ in range(drives)]
    lost_p = draw(st.sampled_from([0.0, 0.01, 0.2, 0.7]))
    rng = random.Random(draw(st.integers(0, 2**32 - 1)))  # the frames' fates, fast to draw
    arrivals: list[list[int]] = []  # per drive: the SYNC count each frame is read at
    truth = [0] * drives
    for d in range(drives):
        frames: list[int] = []
        stall_end = 0  # frames of cycles before it are read at it
        for k in range(starts[d], cycles + tail + 1):
            in_tail = k > cycles
            if k > starts[d] and not in_tail and longest_stall and k > stall_end \
                    and rng.random() < stall_p:
                stall_end = min(k + rng.randint(1, longest_stall), cycles + 1)
            # (The frame a stall ends with comes: a run of late frames stays a run.)
            if k > starts[d] and not in_tail and k != stall_end and rng.random() < lost_p:
                truth[d] += 1
                continue
            frames.append(max(k, stall_end) if k > starts[d] else k)
        arrivals.append(frames)
    events: list[tuple[str, int]] = []
    last = max([cycles + tail] + [f[-1] for f in arrivals if f])
    pointers = [0] * drives
    for s in range(1, last + 1):
        events.append(("sync", 0))
        for d in range(drives):
            while pointers[d] < len(arrivals[d]) and arrivals[d][pointers[d]] == s:
                events.append(("tpdo", d))
                pointers[d] += 1
    return events, truth, drives


@settings(max_examples=300, deadline=None)
@given(streams())
def test_counts_every_lost_frame_and_never_a_late_one(stream) -> None:
    events, truth, drives = stream
    counter = MissedCycles(drives, window=10_000, budget=10_000)
    for kind, d in events:
        if kind == "sync":
            counter.sync()
        else:
            counter.tpdo(d)
            # A lower bound at every moment: frames read late are never counted.
            assert counter.missed[d] <= truth[d]
    assert counter.missed == truth


@settings(max_examples=100, deadline=None)
@given(st.integers(1, 30), st.integers(0, 40))
def test_a_master_that_loses_sync_frames_never_counts_a_miss(every: int, offset: int) -> None:
    """SYNC frames the master did not read (drives answered them): no false count."""
    counter = MissedCycles(1, window=1000, budget=0)
    for k in range(1, 400):
        if (k + offset) % every or every == 1:
            counter.sync()
        assert counter.tpdo(0) == 0
    assert counter.missed == [0]


def test_the_budget_counts_within_its_window() -> None:
    """Drive 0 loses every 10th frame: 30 misses per 300 SYNCs."""
    counter = MissedCycles(2, window=300, budget=9)
    over = []
    for k in range(1, 1001):
        counter.sync()
        if k % 10:
            counter.tpdo(0)
        counter.tpdo(1)
        over.append(counter.over_budget(0))
    assert counter.missed[1] == 0 and not counter.over_budget(1)
    # Confirmed at the end of a block of CONFIRM_ARRIVALS frames (111 SYNCs), from
    # the block before: all but the last two blocks' at most; the rest pending.
    assert 1000 // 10 - 2 * 12 <= counter.missed[0] <= 1000 // 10
    # (The last SYNC's frame, lost too, is the current cycle's: not pending yet.)
    assert counter.missed[0] + counter.pending(0) == 1000 // 10 - 1
    # Two or three confirmations of about 11 within the window.
    assert 10 <= counter.in_window(0) <= 34
    assert any(over)
    counter.set_budget(300, 40)
    assert not counter.over_budget(0)


def test_refuses_a_window_below_one_or_a_negative_budget() -> None:
    with pytest.raises(ValueError, match="window 0"):
        MissedCycles(1, window=0, budget=1)
    with pytest.raises(ValueError, match="budget -1"):
        MissedCycles(1, window=10, budget=-1)


def test_a_silence_is_a_new_baseline_not_missed_cycles():
    """A drive silent for more than CONFIRM_ARRIVALS SYNCs (cycle_timeout's case) then
    back: nothing counted; a loss after it is counted as before."""
    counter = MissedCycles(1, window=10_000, budget=10_000)
    for k in range(1, 3000):
        counter.sync()
        silent = 500 <= k < 500 + 3 * CONFIRM_ARRIVALS
        if not silent and k != 2000:
            counter.tpdo(0)
    assert counter.missed == [1]
