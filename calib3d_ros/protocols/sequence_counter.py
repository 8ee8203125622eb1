"""
Lost messages, from a frame counter or from the stamps.

Both boards send a wrapping 16-bit frame counter; a stream that has none (a topic
downstream of a driver) shows its holes in its stamps.
"""
from collections import deque
from dataclasses import dataclass
import statistics

# A stamp more than this far behind the last one is a new time base (a driver restart, a
# bag played again, a simulator's clock reset), not a message out of order: the calibration
# node restarts its windows (keeping its calibration), the dead reckoning its walk.
TIME_JUMP_BACK_S = 1.0


@dataclass
class SequenceCounter:
    """
    Track a 16-bit counter that increments once per frame and wraps.

    ``update`` returns how many frames were lost before the new one. A repeated or
    backward step (more than half the range) is a restart of the board, not a loss.
    """

    last: int = None
    lost: int = 0
    restarts: int = 0
    received: int = 0

    def update(self, counter):
        """Record ``counter``; return the number of frames lost just before it."""
        counter = int(counter) & 0xFFFF
        self.received += 1
        if self.last is None:
            self.last = counter
            return 0
        step = (counter - self.last) & 0xFFFF
        self.last = counter
        if step == 0 or step > 0x8000:
            self.restarts += 1
            return 0
        self.lost += step - 1
        return step - 1

    def reset(self):
        """Forget the last counter (acquisition restarted on purpose)."""
        self.last = None


class StampGapCounter:
    """
    Find the holes in a steady stream that carries no counter, from its stamps alone.

    A hole is a step of at least ``gap_ratio`` periods: messages lost on the way, or a
    source clock that jumped (a driver re-anchoring its stamps); both leave an integrator
    a step that long. The period is the median of the last steps, so a hole does not
    stretch it and a rate that really changes is followed within half the history. Stamps
    that repeat or go back (a restarted stream) are left to the caller.
    """

    def __init__(self, gap_ratio=1.8, history=15):
        """Create a counter; ``gap_ratio`` > 1 periods make a gap, over ``history`` steps."""
        if not gap_ratio > 1.0:
            raise ValueError(f'gap_ratio must exceed 1, not {gap_ratio}')
        self.gap_ratio = float(gap_ratio)
        self._steps = deque(maxlen=int(history))
        self._period = None
        self._last = None
        self.gaps = 0
        self.longest_gap_s = 0.0

    @property
    def period(self):
        """Return the current period estimate (s), or None before two stamps."""
        return self._period

    def update(self, stamp_s):
        """Record a stamp (s); return the step before it (s) when that is a gap, else 0."""
        last, self._last = self._last, stamp_s
        if last is None or not stamp_s > last:
            return 0.0
        step = stamp_s - last
        self._steps.append(step)
        self._period = statistics.median(self._steps)
        if step < self.gap_ratio * self._period:
            return 0.0
        self.gaps += 1
        self.longest_gap_s = max(self.longest_gap_s, step)
        return step

    def reset(self):
        """Forget the stream (a new walk); the totals stay."""
        self._steps.clear()
        self._period = None
        self._last = None
