"""Missed cycles: the TPDO1s a drive did not send in its cycle, per drive (pure: no CAN).

Every cycle is numbered by the SYNCs of its bus, counted where the master
sees them: in the bus's own frame stream (another node's SYNC, or on
SocketCAN the echo of the master's own, which the kernel loops back to the
master's socket), or as the master's own SYNC thread sends them. A drive
answers SYNC k with one TPDO1 (transmission type 1, CiA 301 §7.2.2).

Per drive, at each TPDO1 it sends, the **deficit** is the bus's SYNC count
minus the drive's TPDO1 count. It is the number of cycles the drive missed
for good, plus the SYNCs counted after the one this frame answers (a frame
read late: a receive thread behind its queue, or a drive that answered late).
That second part is never negative, so the least deficit over
:data:`CONFIRM_ARRIVALS` frames is a lower bound of the cycles missed plus
the least lateness over those frames: a frame late for fewer than
:data:`CONFIRM_ARRIVALS` frames in a row is never counted, and a lost one is
counted once a frame of that block is read within its own cycle. A drive
that stays behind its bus's SYNCs longer than that (it cannot keep the
cycle: a real drive answers within its SYNC's period, an emulator in a
saturated process may not) has its lag counted as missed cycles. A bus whose SYNC count falls
behind its drives (the master lost a SYNC frame) takes a new baseline.
A drive's first frame is the baseline (the SYNCs before it, it was not up
for); were it read late, as many misses would go uncounted. A silence is not
counted here, ``cycle_timeout`` catches it: a frame that comes more than
:data:`CONFIRM_ARRIVALS` SYNCs after the drive's previous one (a drive, or a
bus, that was silent; or a receive thread that stalled behind a SYNC counted
as it was sent) is a new baseline, as a first frame, and the misses of the
block it ends go with it.

The budget: more than ``budget`` cycles missed by one drive within the last
``window`` SYNCs of its bus.
"""

from __future__ import annotations

from collections import deque

#: TPDO1s of a drive over which the least deficit confirms a miss: how many
#: frames in a row may be read a cycle late or more without a false count (a
#: receive thread, or an emulated drive, stalled that long). 100 cycles are the
#: default ``cycle_timeout`` at 1 kHz: a longer stall is a silence, which stops
#: the arm by itself.
CONFIRM_ARRIVALS = 100
_NONE = 1 << 62  # no deficit seen in the block yet


class MissedCycles:
    """The SYNC count of one bus and the missed cycles of each drive on it.

    ``sync`` and ``tpdo`` are called from the one thread that reads the bus (or,
    for ``sync``, the thread that sends the master's SYNC); the counts may be read
    from any thread.

    :param drives: number of drives on the bus (slots 0 to drives - 1).
    :param window: the budget's window [SYNC periods], at least 1.
    :param budget: cycles one drive may miss within ``window``, at least 0.
    :param confirm: :data:`CONFIRM_ARRIVALS`.
    :raises ValueError: for a window below 1, a negative budget, confirm below 1.
    """

    def __init__(self, drives: int, window: int, budget: int,
                 confirm: int = CONFIRM_ARRIVALS) -> None:
        if window < 1 or budget < 0 or confirm < 1:
            raise ValueError(f"missed cycles: window {window} must be >= 1, budget {budget} "
                             f">= 0, confirm {confirm} >= 1")
        self.window = int(window)
        self.budget = int(budget)
        self.confirm = int(confirm)
        #: SYNCs of this bus counted so far.
        self.syncs = 0
        #: Cycles each drive missed since the start (confirmed).
        self.missed = [0] * drives
        self._tpdos = [0] * drives
        self._floor: list[int | None] = [None] * drives  # deficit of the misses counted
        self._low = [_NONE] * drives  # least deficit of the current block
        self._block = [0] * drives
        self._seen = [0] * drives  # the SYNC count at each drive's previous frame
        self._recent: list[deque[tuple[int, int]]] = [deque() for _ in range(drives)]

    def sync(self) -> None:
        """One SYNC on the bus."""
        self.syncs += 1

    def tpdo(self, slot: int) -> int:
        """Drive ``slot`` sent a TPDO1.

        :returns: the cycles newly confirmed as missed by it (0 mostly).
        """
        sent = self._tpdos[slot] + 1
        self._tpdos[slot] = sent
        syncs = self.syncs
        deficit = syncs - sent
        floor = self._floor[slot]
        gap, self._seen[slot] = syncs - self._seen[slot], syncs
        if floor is None or gap > self.confirm:
            # Its first frame (the SYNCs before it the drive was not up for), or the end
            # of a silence (cycle_timeout's): a new baseline.
            self._floor[slot] = deficit
            self._low[slot], self._block[slot] = _NONE, 0
            return 0
        if deficit < self._low[slot]:
            self._low[slot] = deficit
        block = self._block[slot] + 1
        if block < self.confirm:
            self._block[slot] = block
            return 0
        self._block[slot] = 0
        low, self._low[slot] = self._low[slot], _NONE
        self._floor[slot] = low
        if low <= floor:  # nothing new, or fewer SYNCs seen than answered: a new baseline
            return 0
        new = low - floor
        self.missed[slot] += new
        recent = self._recent[slot]
        recent.append((self.syncs, new))
        oldest = self.syncs - self.window
        while recent and recent[0][0] <= oldest:
            recent.popleft()
        return new

    def in_window(self, slot: int) -> int:
        """Cycles drive ``slot`` missed within the last ``window`` SYNCs."""
        oldest = self.syncs - self.window
        return sum(n for s, n in list(self._recent[slot]) if s > oldest)

    def over_budget(self, slot: int) -> bool:
        """More than ``budget`` cycles missed within the window."""
        return self.in_window(slot) > self.budget

    def pending(self, slot: int) -> int:
        """Cycles drive ``slot`` has not answered beyond those counted, the current
        one aside: missed ones not confirmed yet, or frames not read yet (an upper
        bound: diagnostics only, never a stop or a refusal)."""
        floor = self._floor[slot]
        if floor is None:
            return 0
        return max(0, self.syncs - self._tpdos[slot] - floor - 1)

    def set_budget(self, window: int, budget: int) -> None:
        """A new window and budget (the misses counted so far stay).

        :raises ValueError: for a window below 1 or a negative budget.
        """
        if window < 1 or budget < 0:
            raise ValueError(f"missed cycles: window {window} must be >= 1, budget {budget} >= 0")
        self.window, self.budget = int(window), int(budget)
