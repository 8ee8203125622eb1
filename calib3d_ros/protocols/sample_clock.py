"""
Sample stamps from the board's frame counter, anchored on the host's receive times.

USB and the OS deliver frames late by a varying delay, in bursts; the board samples at a
steady rate. So a sample's time is ``t0 + n / rate`` (``n`` = frames since the anchor,
lost frames included) and ``t0`` follows the *earliest* arrivals: it moves down at once
when a frame comes in earlier than predicted and creeps up slowly otherwise (a board
clock slower than nominal). A prediction off by more than ``reanchor_s`` (a stall, a
restart) re-anchors on the current frame.
"""
from dataclasses import dataclass


@dataclass
class SampleClock:
    """Smoothed clock of one sample stream; ``stamp(received_s, frames_advanced)``."""

    rate_hz: float
    creep: float = 0.002
    reanchor_s: float = 0.25

    def __post_init__(self):
        """Reject a non-positive rate."""
        if not self.rate_hz > 0.0:
            raise ValueError(f'sample rate must be positive, not {self.rate_hz}')
        self._t0 = None
        self._count = 0
        self._last = None
        self.reanchors = 0

    def reset(self):
        """Forget the anchor (a new acquisition); stamps still never go back."""
        self._t0 = None
        self._count = 0

    def stamp(self, received_s, frames_advanced=1):
        """
        Return the sample time of a frame received at ``received_s``.

        ``frames_advanced`` is 1 for the next frame, more after lost frames.
        """
        if self._t0 is None:
            self._t0 = received_s
            self._count = 0
            return self._monotonic(received_s)
        self._count += max(1, int(frames_advanced))
        predicted = self._t0 + self._count / self.rate_hz
        error = received_s - predicted
        if error < -self.reanchor_s or error > self.reanchor_s:
            self.reanchors += 1
            self._t0 = received_s
            self._count = 0
            return self._monotonic(received_s)
        if error < 0.0:
            self._t0 += error
        else:
            self._t0 += self.creep * error
        return self._monotonic(self._t0 + self._count / self.rate_hz)

    def _monotonic(self, stamp):
        # Right after an anchor a burst pulls t0 down; never let a stamp repeat or go back.
        if self._last is not None and stamp <= self._last:
            stamp = self._last + 0.25 / self.rate_hz
        self._last = stamp
        return stamp
