"""Lost-frame counting from a wrapping 16-bit frame counter (both boards send one)."""
from dataclasses import dataclass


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
