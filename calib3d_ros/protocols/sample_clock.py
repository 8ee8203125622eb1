"""
Sample stamps from the board's frame counter, anchored on the host's receive times.

USB and the OS deliver frames late by a varying delay, in bursts; the board samples at a
steady rate. So a sample's time is ``n / rate + offset`` (``n`` = frames since the anchor,
lost frames included), and the offset is the lower envelope of ``received - n / rate``
over a sliding window: a frame can arrive late but never before it was sampled, so the
earliest arrival is the best evidence, and the window lets the estimate follow a board
clock that runs a little slow or fast. A frame that arrives much earlier than the
envelope allows (the counter and the host disagree) re-anchors the clock.
"""
from collections import deque
from dataclasses import dataclass


@dataclass
class SampleClock:
    """Smoothed clock of one sample stream; ``stamp(received_s, frames_advanced)``."""

    rate_hz: float
    window_s: float = 2.0
    reanchor_s: float = 0.25

    def __post_init__(self):
        """Reject a non-positive rate or window."""
        if not self.rate_hz > 0.0:
            raise ValueError(f'sample rate must be positive, not {self.rate_hz}')
        if not self.window_s > 0.0:
            raise ValueError(f'window must be positive, not {self.window_s}')
        self._window_frames = max(1, int(round(self.window_s * self.rate_hz)))
        self._envelope = deque()  # (frame count, offset), offsets increasing
        self._count = None
        self._last = None
        self.reanchors = 0

    def reset(self):
        """Forget the anchor (a new acquisition); stamps still never go back."""
        self._envelope.clear()
        self._count = None

    def stamp(self, received_s, frames_advanced=1):
        """
        Return the sample time of a frame received at ``received_s``.

        ``frames_advanced`` is 1 for the next frame, more after lost frames.
        """
        if self._count is None:
            self._count = 0
        else:
            self._count += max(1, int(frames_advanced))
        offset = received_s - self._count / self.rate_hz
        envelope = self._envelope
        if envelope and offset < envelope[0][1] - self.reanchor_s:
            self.reanchors += 1
            envelope.clear()
        while envelope and envelope[-1][1] >= offset:
            envelope.pop()
        envelope.append((self._count, offset))
        while envelope[0][0] <= self._count - self._window_frames:
            envelope.popleft()
        stamp = self._count / self.rate_hz + envelope[0][1]
        # An earlier-than-ever arrival lowers the envelope; never let a stamp repeat or go back.
        if self._last is not None and stamp <= self._last:
            stamp = self._last + 0.1 / self.rate_hz
        self._last = stamp
        return stamp
