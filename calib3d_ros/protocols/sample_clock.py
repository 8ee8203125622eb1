"""
Sample stamps from the board's frame counter, anchored on the host's receive times.

USB and the OS deliver frames late by a varying delay, in bursts; the board samples at a
steady rate. So a sample's time is ``n / rate + offset`` (``n`` = frames since the anchor,
lost frames included), and the offset is the lower envelope of ``received - n / rate``
over a sliding window: a frame can arrive late but never before it was sampled, so the
earliest arrival is the best evidence, and the window lets the estimate follow a board
clock that runs a little slow or fast. A frame that arrives much earlier than the
envelope allows (the counter and the host disagree) re-anchors the clock. Stamps never
repeat or go back, except by more than TIME_JUMP_BACK_S: a host clock stepped back (NTP, a
simulator's or a bag's /clock starting again) is a new time base, which the nodes
downstream take as such, not a reason to squeeze the following samples together.
"""
from collections import deque
from dataclasses import dataclass

from calib3d_ros.protocols.sequence_counter import TIME_JUMP_BACK_S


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
        self.time_base_restarts = 0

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
        # An earlier-than-ever arrival lowers the envelope; never let a stamp repeat or go back
        # unless the host's clock did.
        if self._last is not None and stamp <= self._last:
            if self._last - stamp > TIME_JUMP_BACK_S:
                self.time_base_restarts += 1
            else:
                stamp = self._last + 0.1 / self.rate_hz
        self._last = stamp
        return stamp


def stamp_counted_frame(clock, counter, sequence, received_s):
    """
    Return the stamp of a frame with counter value ``sequence``, received at ``received_s``.

    ``counter`` is the stream's SequenceCounter. A counter that starts again without a lost
    port (a watchdog or brown-out reset of the board) restarts the board's sample times
    too, so ``clock`` takes a new anchor rather than stamping on from the old one.
    """
    restarts = counter.restarts
    lost = counter.update(sequence)
    if counter.restarts != restarts:
        clock.reset()
    return clock.stamp(received_s, 1 + lost)
