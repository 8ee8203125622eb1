"""
Quasi-static detection from accelerometer and gyroscope variance.

An accelerometer measures gravity only when the sensor does not accelerate, so only
samples taken while it is (nearly) still may enter the accelerometer fit, and the
gyroscope bias is the gyroscope mean while still. The detector keeps exponentially
weighted means and variances (O(1) per sample, time constant ``window_s``) and calls the
sensor static once both variances stayed below their thresholds for ``min_duration_s``.

A fixed gyro threshold is either met by a quiet gyro only or also by a slow turn. With
``noise_ratio`` the gyro threshold follows the sensor's own noise instead: the lowest
windowed gyro deviation seen over the last ``noise_memory_s`` is the noise floor (the
sensor was still then, or nearly), and a sample is still when its windowed deviation is
within ``noise_ratio`` times that floor, and below ``gyro_std`` as a hard cap. So a noisier
gyro or a standing person's sway (deviation a little above the bare sensor noise) still
counts as rest, while walking (ten times the noise and more) never does.
"""
from collections import deque
import math

import numpy as np


class StaticDetector:
    """Decide per sample whether the sensor is quasi-static."""

    def __init__(self, accel_std=0.15, gyro_std=0.03, gyro_rate=None, window_s=0.3,
                 min_duration_s=0.3, noise_ratio=None, noise_memory_s=120.0):
        """
        Create a detector.

        ``accel_std`` (accel units) and ``gyro_std`` (gyro units) bound the RMS deviation
        from the running mean; ``gyro_rate`` optionally bounds ``|gyro|`` itself (only
        meaningful once the gyro bias is small); ``window_s`` is the averaging time constant.
        ``noise_ratio`` (> 1, or None for the fixed threshold) makes the gyro threshold
        follow the noise floor learnt over ``noise_memory_s`` (see the module docstring).
        """
        if noise_ratio is not None and not (np.isfinite(noise_ratio) and noise_ratio > 1.0):
            raise ValueError(f'noise_ratio must be > 1 or None, not {noise_ratio}')
        if not (np.isfinite(noise_memory_s) and noise_memory_s > 0.0):
            raise ValueError(f'noise_memory_s must be positive, not {noise_memory_s}')
        self.noise_ratio = None if noise_ratio is None else float(noise_ratio)
        self.noise_memory_s = float(noise_memory_s)
        for name, value in (('accel_std', accel_std), ('gyro_std', gyro_std),
                            ('window_s', window_s)):
            if not (np.isfinite(value) and value > 0.0):
                raise ValueError(f'{name} must be positive, not {value}')
        if not min_duration_s >= 0.0:
            raise ValueError(f'min_duration_s must be >= 0, not {min_duration_s}')
        self.accel_std = float(accel_std)
        self.gyro_std = float(gyro_std)
        self.gyro_rate = None if gyro_rate is None else float(gyro_rate)
        self.window_s = float(window_s)
        self.min_duration_s = float(min_duration_s)
        self.reset()

    def reset(self):
        """Forget the history (the next samples start a new average)."""
        self._last_t = None
        self._accel_mean = None
        self._accel_var = 0.0
        self._gyro_mean = None
        self._gyro_var = 0.0
        self._still_since = None
        self._samples = 0
        self._first_t = None
        self._floor_blocks = deque()
        self._stored_floor = np.inf
        self._block_start = None
        self._block_min = np.inf
        self.is_static = False

    @property
    def gyro_noise_floor(self):
        """Return the learnt windowed gyro deviation floor (RMS norm), or None before any."""
        floor = min(self._block_min, self._stored_floor)
        return math.sqrt(floor) if np.isfinite(floor) else None

    def gyro_threshold(self):
        """Return the windowed gyro RMS deviation (norm) below which the gyro counts still."""
        floor = self.gyro_noise_floor
        if self.noise_ratio is None or floor is None:
            return self.gyro_std
        return min(self.gyro_std, self.noise_ratio * floor)

    @property
    def accel_mean(self):
        """Return the running accelerometer mean (None before any sample)."""
        return None if self._accel_mean is None else self._accel_mean.copy()

    @property
    def gyro_mean(self):
        """Return the running gyroscope mean (None before any gyro sample)."""
        return None if self._gyro_mean is None else self._gyro_mean.copy()

    def update(self, t, accel=None, gyro=None):
        """Add one sample (either may be None); return True when the sensor is static."""
        dt = 0.0 if self._last_t is None else t - self._last_t
        if dt < 0.0:
            self.reset()
            dt = 0.0
        self._last_t = t
        self._first_t = t if self._first_t is None else self._first_t
        self._samples += 1
        alpha = 1.0 if self._samples == 1 else 1.0 - np.exp(-max(dt, 1e-6) / self.window_s)
        still = True
        if accel is not None:
            self._accel_mean, self._accel_var = _weighted_update(
                self._accel_mean, self._accel_var, np.asarray(accel, dtype=float), alpha)
            still &= self._accel_var <= self.accel_std ** 2
        if gyro is not None:
            gyro = np.asarray(gyro, dtype=float)
            self._gyro_mean, self._gyro_var = _weighted_update(
                self._gyro_mean, self._gyro_var, gyro, alpha)
            # The running variance starts from zero: only a settled one says what the noise is.
            if self.noise_ratio is not None and t - self._first_t >= 3.0 * self.window_s:
                self._track_noise_floor(t)
            still &= self._gyro_var <= self.gyro_threshold() ** 2
            if self.gyro_rate is not None:
                still &= float(np.linalg.norm(gyro)) <= self.gyro_rate
        # A few samples are needed before a variance means anything.
        still &= self._samples >= 5
        if not still:
            self._still_since = None
        elif self._still_since is None:
            self._still_since = t
        self.is_static = bool(still and t - self._still_since >= self.min_duration_s)
        return self.is_static

    def _track_noise_floor(self, t):
        """Keep the minimum windowed variance per block of a few windows, over the memory."""
        block_s = 4.0 * self.window_s
        if self._block_start is None:
            self._block_start = t
        if t - self._block_start >= block_s:
            self._floor_blocks.append((self._block_start, self._block_min))
            self._block_start, self._block_min = t, np.inf
            while self._floor_blocks and t - self._floor_blocks[0][0] > self.noise_memory_s:
                self._floor_blocks.popleft()
            # A jump back in time can age every block out at once: keep the last floor then.
            self._stored_floor = min((value for _, value in self._floor_blocks),
                                     default=self._stored_floor)
        self._block_min = min(self._block_min, self._gyro_var)


def _weighted_update(mean, variance, value, alpha):
    if mean is None:
        return value.copy(), 0.0
    deviation = value - mean
    mean = mean + alpha * deviation
    variance = (1.0 - alpha) * (variance + alpha * float(deviation @ deviation))
    return mean, variance
