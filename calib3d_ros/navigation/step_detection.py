"""
Steps from the acceleration magnitude, and their length (fixed or Weinberg-style).

The detector works on the acceleration magnitude so it does not need the board's orientation
(hip, trunk, wrist, pocket or hand). A slow running mean (``baseline_time_constant``) is
removed first, so an accelerometer scale error or a mean not equal to g does not shift the
thresholds. The signal is low-passed (two cascaded one-pole filters at
``cutoff_hz``, time-step aware so any sample rate works) and a step is a peak above
``peak_threshold`` followed by a fall below ``valley_threshold``, at least
``min_step_interval`` after the previous step. Everything is causal: a step is reported a
fraction of a step after its peak, as a streaming node needs.

A walker slowing down to stop bounces less with every step: the last one or two steps of a
walk peak below ``peak_threshold`` and were lost, each a whole step short along the last
leg (the last heel strike of a walking bout, on 7 of the 21 simulated hip walks). A peak
that keeps the rhythm of the steps before it, ``trailing_window`` times the last step interval
after the last step, needs only ``trailing_threshold`` of the peak threshold. Peaks out of
that rhythm (standing, turning on the spot, the first steps of a walk) still need it all.
Such a weak step is the closing one that brings the feet together, which moves the trunk
about half a step: it counts ``trailing_step_fraction`` of a step length.

Step length, Weinberg (2002, Analog Devices AN-602): ``L = K * (a_max - a_min) ** 0.25`` with
the peak-to-valley range of the filtered acceleration (m/s^2) over the step, or a fixed
length when one is configured.
"""
from dataclasses import dataclass
import math

from calib3d_ros.navigation.orientation_filter import STANDARD_GRAVITY
import numpy as np


class StepDetectionError(ValueError):
    """A step detector configuration that cannot work."""


@dataclass
class StepDetectorConfig:
    """Detector thresholds (m/s^2, s, Hz) and the step-length model."""

    cutoff_hz: float = 3.0
    peak_threshold: float = 1.0
    valley_threshold: float = 0.0
    min_step_interval: float = 0.3
    max_step_interval: float = 2.0
    baseline_time_constant: float = 2.0
    gravity: float = STANDARD_GRAVITY
    step_length: float = 0.0
    step_length_constant: float = 0.48
    trailing_threshold: float = 0.3
    trailing_window: tuple = (0.6, 1.4)
    trailing_step_fraction: float = 0.5

    def validate(self):
        """Raise StepDetectionError when a value is out of range."""
        for name in ('cutoff_hz', 'min_step_interval', 'baseline_time_constant',
                     'max_step_interval', 'gravity',
                     'step_length_constant'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise StepDetectionError(f'{name} must be finite and > 0, not {value}')
        if not (math.isfinite(self.step_length) and self.step_length >= 0.0):
            raise StepDetectionError('step_length must be finite and >= 0 (0 = estimate)')
        if not self.peak_threshold > self.valley_threshold:
            raise StepDetectionError('peak_threshold must be above valley_threshold')
        if not self.max_step_interval > self.min_step_interval:
            raise StepDetectionError('max_step_interval must exceed min_step_interval')
        if not (math.isfinite(self.trailing_threshold) and 0.0 < self.trailing_threshold <= 1.0):
            raise StepDetectionError('trailing_threshold must be within (0, 1] (fraction of '
                                     'peak_threshold)')
        if not (math.isfinite(self.trailing_step_fraction)
                and 0.0 < self.trailing_step_fraction <= 1.0):
            raise StepDetectionError('trailing_step_fraction must be within (0, 1]')
        low, high = self.trailing_window
        if not (math.isfinite(low) and math.isfinite(high) and 0.0 < low < high):
            raise StepDetectionError('trailing_window must be two finite step intervals, '
                                     '0 < low < high')


@dataclass(frozen=True)
class Step:
    """One detected step: its peak time (s), length (m) and peak-to-valley range (m/s^2)."""

    t: float
    length: float
    acceleration_range: float


def weinberg_step_length(acceleration_range, constant):
    """Return ``constant * acceleration_range ** 0.25`` (m), 0 for a non-positive range."""
    if not acceleration_range > 0.0:
        return 0.0
    return constant * acceleration_range ** 0.25


class StepDetector:
    """Streaming step detector; ``update(t, accel)`` returns a Step when one completes."""

    def __init__(self, config=None):
        """Create a detector with the given (or default) configuration."""
        self.config = config or StepDetectorConfig()
        self.config.validate()
        self.reset()

    def reset(self):
        """Forget the filter state and the step count."""
        self._t = None
        self._stage1 = None
        self._stage2 = None
        self._baseline = None
        self._in_peak = False
        self._peak_value = -math.inf
        self._peak_time = None
        self._valley_value = math.inf
        self._last_step_time = -math.inf
        self._last_interval = None
        self.step_count = 0
        self.rejected_inputs = 0

    @property
    def filtered(self):
        """Return the current low-passed ``|a|`` minus its running mean (m/s^2)."""
        return 0.0 if self._stage2 is None else self._stage2

    def update(self, t, accel):
        """Feed one accelerometer sample (m/s^2); return the Step it completes, or None."""
        accel = np.asarray(accel, dtype=float)
        if not (math.isfinite(t) and np.all(np.isfinite(accel))):
            self.rejected_inputs += 1
            return None
        if self._t is not None and t <= self._t:
            self.rejected_inputs += 1
            return None
        magnitude = math.sqrt(float(accel @ accel))
        if self._t is None:
            self._t = t
            self._baseline = magnitude
            self._stage1 = self._stage2 = 0.0
            return None
        dt = min(t - self._t, 0.5)
        self._t = t
        self._baseline += min(1.0, dt / self.config.baseline_time_constant) * (
            magnitude - self._baseline)
        value = magnitude - self._baseline
        alpha = 1.0 - math.exp(-2.0 * math.pi * self.config.cutoff_hz * dt)
        self._stage1 += alpha * (value - self._stage1)
        self._stage2 += alpha * (self._stage1 - self._stage2)
        return self._detect(t, self._stage2)

    def _detect(self, t, value):
        cfg = self.config
        if not self._in_peak:
            self._valley_value = min(self._valley_value, value)
            if value > self._peak_threshold(t):
                self._in_peak = True
                self._peak_value = value
                self._peak_time = t
            return None
        if value > self._peak_value:
            self._peak_value = value
            self._peak_time = t
        if value >= cfg.valley_threshold:
            return None
        self._in_peak = False
        peak_time, peak_value, valley_value = self._peak_time, self._peak_value, \
            self._valley_value
        self._valley_value = value
        if peak_time - self._last_step_time < cfg.min_step_interval:
            return None
        if not math.isfinite(valley_value):
            valley_value = cfg.valley_threshold
        interval = peak_time - self._last_step_time
        self._last_interval = interval if interval <= cfg.max_step_interval else None
        self._last_step_time = peak_time
        self.step_count += 1
        acceleration_range = peak_value - valley_value
        if cfg.step_length > 0.0:
            length = cfg.step_length
        else:
            length = weinberg_step_length(acceleration_range, cfg.step_length_constant)
        if peak_value <= cfg.peak_threshold:
            length *= cfg.trailing_step_fraction
        return Step(t=peak_time, length=length, acceleration_range=acceleration_range)

    def _peak_threshold(self, t):
        # Lowered only where the next step of a rhythm is due (see the module docstring).
        cfg = self.config
        if self._last_interval is not None:
            low, high = cfg.trailing_window
            if low * self._last_interval <= t - self._last_step_time <= high * self._last_interval:
                return cfg.trailing_threshold * cfg.peak_threshold
        return cfg.peak_threshold


def count_steps(t, accel, config=None):
    """Return the Steps detected in a whole recording (``t`` (N,), ``accel`` (N, 3))."""
    detector = StepDetector(config)
    steps = []
    for time, sample in zip(np.asarray(t, dtype=float), np.asarray(accel, dtype=float)):
        step = detector.update(time, sample)
        if step is not None:
            steps.append(step)
    return steps
