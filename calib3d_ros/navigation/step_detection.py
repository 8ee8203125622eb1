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

Step length, a fixed length when one is configured, else from the step's peak-to-valley range
of the filtered acceleration (m/s^2) by one of two models:

- ``pendulum`` (the default), Zijlstra & Hof (2003, Gait & Posture 18:1-10): the trunk vaults
  over the stance leg (``leg_length``), rising by h, and ``L = 2 c sqrt(2 l h - h^2)`` with
  their empirical c = 1.25. The rise is the range divided by the squared angular step
  frequency (a once-per-step sinusoid) and by the detector's own low-pass gain at that
  frequency, so a faster cadence with the same bounce is a shorter step. The range is taken
  from the vertical specific force when the caller knows the attitude (the dead reckoning
  does), else from ``|a|``. The constant to set per wearer is a length one can measure with
  a tape: greater trochanter to the floor.
- ``weinberg`` (2002, Analog Devices AN-602): ``L = K * (a_max - a_min) ** 0.25`` with
  ``step_length_constant`` K; it sees the bounce but not the cadence.
"""
from collections import deque
from dataclasses import dataclass
import math

from calib3d_ros.navigation.orientation_filter import STANDARD_GRAVITY
import numpy as np


STEP_LENGTH_MODELS = ('pendulum', 'weinberg')
# Zijlstra & Hof's factor for what the inverted pendulum leaves out (double support). The
# simulator's walkers follow the same published figure (person_motion), kept apart on purpose:
# this one is the estimator's assumption, that one the simulated truth.
PENDULUM_STEP_FACTOR = 1.25
# The cadence a first step of a walk is assumed to have (a walker's typical 1.9 Hz) until
# the walk shows its own.
TYPICAL_STEP_INTERVAL_S = 1.0 / 1.9
CADENCE_STEPS = 4
# A slow walk's weak peaks count once this many keep a rhythm: their intervals agree within
# this ratio (see StepDetector._weak_peak).
WEAK_RHYTHM_PEAKS = 3
WEAK_RHYTHM_AGREEMENT = 1.25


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
    step_length_model: str = 'pendulum'
    leg_length: float = 0.92
    step_length_constant: float = 0.48
    trailing_threshold: float = 0.3
    trailing_window: tuple = (0.6, 1.4)
    trailing_step_fraction: float = 0.5
    weak_peak_threshold: float = 0.5

    def validate(self):
        """Raise StepDetectionError when a value is out of range."""
        for name in ('cutoff_hz', 'min_step_interval', 'baseline_time_constant',
                     'max_step_interval', 'gravity',
                     'step_length_constant', 'leg_length'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise StepDetectionError(f'{name} must be finite and > 0, not {value}')
        if self.step_length_model not in STEP_LENGTH_MODELS:
            raise StepDetectionError(f'step_length_model must be one of {STEP_LENGTH_MODELS}, '
                                     f'not {self.step_length_model!r}')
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
        if not (math.isfinite(self.weak_peak_threshold)
                and self.weak_peak_threshold > self.valley_threshold):
            raise StepDetectionError('weak_peak_threshold must be above valley_threshold')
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


def pendulum_step_length(acceleration_range, step_interval, leg_length, cutoff_hz):
    """
    Return the inverted-pendulum step length (m) of a step's filtered acceleration range.

    ``step_interval`` (s) is the step's period and ``cutoff_hz`` the corner of the detector's
    two one-pole low-pass stages, whose gain at the step frequency is divided out.
    """
    if not (acceleration_range > 0.0 and step_interval > 0.0):
        return 0.0
    angular_frequency = 2.0 * math.pi / step_interval
    low_pass_gain = 1.0 / (1.0 + (1.0 / (step_interval * cutoff_hz)) ** 2)
    rise = min(acceleration_range / (low_pass_gain * angular_frequency ** 2), leg_length)
    return 2.0 * PENDULUM_STEP_FACTOR * math.sqrt(2.0 * leg_length * rise - rise * rise)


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
        self._magnitude = _Smoother()
        self._vertical = _Smoother()
        self._vertical_low = math.inf
        self._vertical_high = -math.inf
        self._in_peak = False
        self._peak_value = -math.inf
        self._peak_time = None
        self._valley_value = math.inf
        self._last_step_time = -math.inf
        self._last_interval = None
        # Peak times fall on samples: one interval at 100 Hz is 2 % off, four average it out.
        self._recent_intervals = deque(maxlen=CADENCE_STEPS)
        # Peaks above weak_peak_threshold only, since the last step (see _weak_peak).
        self._weak_in_peak = False
        self._weak_peak_time = None
        self._weak_peak_value = -math.inf
        self._weak_low = math.inf
        self._weak_high = -math.inf
        self._weak_times = deque(maxlen=WEAK_RHYTHM_PEAKS)
        # Counting a slow walker's weak steps in their own rhythm (full steps, not the
        # trailing ones of a walk that slows to a stop).
        self._weak_rhythm = False
        self.step_count = 0
        self.rejected_inputs = 0

    @property
    def filtered(self):
        """Return the current low-passed ``|a|`` minus its running mean (m/s^2)."""
        return self._magnitude.value

    @property
    def cadence_interval(self):
        """Return the mean of the last few step intervals (s), a typical one before any."""
        if not self._recent_intervals:
            return TYPICAL_STEP_INTERVAL_S
        return sum(self._recent_intervals) / len(self._recent_intervals)

    def update(self, t, accel, vertical=None):
        """
        Feed one accelerometer sample (m/s^2); return the Step it completes, or None.

        ``vertical``, the specific force along the world's up (m/s^2) when an attitude is
        known, gives the step length its range: the trunk's rise is vertical, and ``|a|``
        also sees the sideways sway (at the step frequency in ``|a|``, a -0.4 % step
        length). Steps are detected on ``|a|`` either way.
        """
        accel = np.asarray(accel, dtype=float)
        if not math.isfinite(float(accel.sum()) + t):
            self.rejected_inputs += 1
            return None
        if self._t is not None and t <= self._t:
            self.rejected_inputs += 1
            return None
        magnitude = math.sqrt(float(accel @ accel))
        if vertical is None or not math.isfinite(vertical):
            vertical = magnitude
        if self._t is None:
            self._t = t
            self._magnitude.start(magnitude)
            self._vertical.start(vertical)
            return None
        dt = min(t - self._t, 0.5)
        self._t = t
        baseline_gain = min(1.0, dt / self.config.baseline_time_constant)
        alpha = 1.0 - math.exp(-2.0 * math.pi * self.config.cutoff_hz * dt)
        rise = self._vertical.update(vertical, baseline_gain, alpha)
        return self._detect(t, self._magnitude.update(magnitude, baseline_gain, alpha), rise)

    def _detect(self, t, value, rise):
        cfg = self.config
        weak_step = None if self._in_peak else self._weak_peak(t, value, rise)
        if weak_step is not None:
            return weak_step
        if not self._in_peak:
            self._valley_value = min(self._valley_value, value)
            self._vertical_low = min(self._vertical_low, rise)
            if value > self._peak_threshold(t):
                self._in_peak = True
                self._peak_value = value
                self._peak_time = t
            return None
        self._vertical_high = max(self._vertical_high, rise)
        if value > self._peak_value:
            self._peak_value = value
            self._peak_time = t
        if value >= cfg.valley_threshold:
            return None
        self._in_peak = False
        peak_time, peak_value, valley_value = self._peak_time, self._peak_value, \
            self._valley_value
        vertical_range = self._vertical_high - self._vertical_low
        self._valley_value = value
        self._vertical_low, self._vertical_high = rise, -math.inf
        if peak_time - self._last_step_time < cfg.min_step_interval:
            return None
        if not math.isfinite(valley_value):
            valley_value = cfg.valley_threshold
        interval = peak_time - self._last_step_time
        self._last_interval = interval if interval <= cfg.max_step_interval else None
        self._last_step_time = peak_time
        self.step_count += 1
        self._weak_times.clear()
        if peak_value > cfg.peak_threshold:
            self._weak_rhythm = False
        acceleration_range = peak_value - valley_value
        if self._last_interval is not None:
            self._recent_intervals.append(self._last_interval)
        length = self._step_length(vertical_range, acceleration_range)
        if peak_value <= cfg.peak_threshold and not self._weak_rhythm:
            length *= cfg.trailing_step_fraction
        return Step(t=peak_time, length=length, acceleration_range=acceleration_range)

    def _weak_peak(self, t, value, rise):
        """
        Return the Step of a slow walk's weak peaks once they keep a rhythm, else None.

        A slow walker (0.6-0.8 m/s on the simulator's pendulum gait) bounces less than
        ``peak_threshold``, and every step of such a walk was lost. Peaks above
        ``weak_peak_threshold`` whose last WEAK_RHYTHM_PEAKS intervals are walking intervals
        that agree within WEAK_RHYTHM_AGREEMENT count: the step that completes the rhythm
        stands for the rhythm's peaks (its length times their number), and the trailing
        threshold then carries the walk on. Standing sway and a lone bump keep no rhythm.
        """
        cfg = self.config
        self._weak_low = min(self._weak_low, rise)
        if not self._weak_in_peak:
            if value > min(cfg.weak_peak_threshold, cfg.peak_threshold):
                self._weak_in_peak = True
                self._weak_peak_time, self._weak_peak_value = t, value
                self._weak_high = rise
            return None
        self._weak_high = max(self._weak_high, rise)
        if value > self._weak_peak_value:
            self._weak_peak_time, self._weak_peak_value = t, value
        if value >= cfg.valley_threshold:
            return None
        self._weak_in_peak = False
        vertical_range = self._weak_high - self._weak_low
        self._weak_low = rise
        times = self._weak_times
        if times and self._weak_peak_time - times[-1] < cfg.min_step_interval:
            return None
        times.append(self._weak_peak_time)
        if len(times) < WEAK_RHYTHM_PEAKS:
            return None
        intervals = np.diff(np.asarray(times))
        if not (intervals.min() >= cfg.min_step_interval
                and intervals.max() <= cfg.max_step_interval
                and intervals.max() <= WEAK_RHYTHM_AGREEMENT * intervals.min()):
            return None
        peaks = len(times)
        times.clear()
        self._weak_rhythm = True
        self._last_step_time = self._weak_peak_time
        self._last_interval = float(intervals[-1])
        self._recent_intervals.extend(intervals.tolist())
        self.step_count += peaks
        length = self._step_length(vertical_range,
                                   self._weak_peak_value - cfg.valley_threshold)
        return Step(t=self._weak_peak_time, length=peaks * length,
                    acceleration_range=self._weak_peak_value)

    def _step_length(self, vertical_range, acceleration_range):
        """Return a step's length: the fixed one, else the configured model's (m)."""
        cfg = self.config
        if cfg.step_length > 0.0:
            return cfg.step_length
        if cfg.step_length_model == 'pendulum':
            return pendulum_step_length(vertical_range if math.isfinite(vertical_range)
                                        else acceleration_range, self.cadence_interval,
                                        cfg.leg_length, cfg.cutoff_hz)
        return weinberg_step_length(acceleration_range, cfg.step_length_constant)

    def _peak_threshold(self, t):
        # Lowered only where the next step of a rhythm is due (see the module docstring).
        cfg = self.config
        if self._last_interval is not None:
            low, high = cfg.trailing_window
            if low * self._last_interval <= t - self._last_step_time <= high * self._last_interval:
                return cfg.trailing_threshold * cfg.peak_threshold
        return cfg.peak_threshold


class _Smoother:
    """A signal minus its slow running mean, low-passed by two one-pole stages."""

    __slots__ = ('baseline', 'stage1', 'value')

    def __init__(self):
        self.baseline = None
        self.stage1 = self.value = 0.0

    def start(self, sample):
        self.baseline = sample
        self.stage1 = self.value = 0.0

    def update(self, sample, baseline_gain, alpha):
        self.baseline += baseline_gain * (sample - self.baseline)
        self.stage1 += alpha * (sample - self.baseline - self.stage1)
        self.value += alpha * (self.stage1 - self.value)
        return self.value


def count_steps(t, accel, config=None, vertical=None):
    """
    Return the Steps detected in a whole recording (``t`` (N,), ``accel`` (N, 3)).

    ``vertical`` (N,), the specific force along the world's up, is ``update``'s.
    """
    detector = StepDetector(config)
    times, samples = np.asarray(t, dtype=float), np.asarray(accel, dtype=float)
    verticals = [None] * len(times) if vertical is None else np.asarray(vertical, float).tolist()
    steps = []
    for time, sample, up in zip(times, samples, verticals):
        step = detector.update(time, sample, vertical=up)
        if step is not None:
            steps.append(step)
    return steps
