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
        # Means are lists of Python floats: numpy costs ~1 us per operation on a 3-vector,
        # and update() runs for every IMU sample of two calibrators.
        self._accel_mean = None
        self._accel_var = 0.0
        self._gyro_mean = None
        self._gyro_var = 0.0
        self._still_since = None
        self._samples = 0
        self._first_t = None
        self._floor_blocks = deque()
        self._stored_floor = math.inf
        self._block_start = None
        self._block_min = math.inf
        # The smoothing factor depends on dt only, and dt is nearly always the last one.
        self._alpha_dt = None
        self._alpha = 1.0
        # The squared gyro threshold changes only when the noise floor does (gyro_std and
        # noise_ratio are fixed at construction).
        self._threshold_floor = None
        self._threshold_sq = self.gyro_std ** 2
        self.is_static = False

    @property
    def gyro_noise_floor(self):
        """Return the learnt windowed gyro deviation floor (RMS norm), or None before any."""
        floor = min(self._block_min, self._stored_floor)
        return math.sqrt(floor) if math.isfinite(floor) else None

    def gyro_threshold(self):
        """Return the windowed gyro RMS deviation (norm) below which the gyro counts still."""
        floor = self.gyro_noise_floor
        if self.noise_ratio is None or floor is None:
            return self.gyro_std
        return min(self.gyro_std, self.noise_ratio * floor)

    @property
    def accel_mean(self):
        """Return the running accelerometer mean (None before any sample)."""
        return None if self._accel_mean is None else np.array(self._accel_mean)

    @property
    def gyro_mean(self):
        """Return the running gyroscope mean (None before any gyro sample)."""
        return None if self._gyro_mean is None else np.array(self._gyro_mean)

    def update(self, t, accel=None, gyro=None):
        """Add one sample (either may be None); return True when the sensor is static."""
        return self.update_floats(t, None if accel is None else _floats(accel),
                                  None if gyro is None else _floats(gyro))

    def update_floats(self, t, accel, gyro):
        """
        Do ``update`` with each sample given as a list or tuple of Python floats, or None.

        What the calibrators hold anyway (they checked the values finite as floats): the
        conversion ``update`` makes is then skipped, and nothing else differs. The
        sequences are only read.
        """
        # Runs for every IMU sample of two calibrators: attributes are read once into
        # locals, and the 3-vector case of _weighted_update is written out here.
        last_t = self._last_t
        dt = 0.0 if last_t is None else t - last_t
        if dt < 0.0:
            self.reset()
            dt = 0.0
        elif dt > self.window_s:
            self._restart_average(t)
            dt = 0.0
        self._last_t = t
        if self._first_t is None:
            self._first_t = t
        samples = self._samples = self._samples + 1
        if samples == 1:
            alpha = 1.0
        elif dt == self._alpha_dt:
            alpha = self._alpha
        else:
            alpha = 1.0 - math.exp(-max(dt, 1e-6) / self.window_s)
            self._alpha_dt, self._alpha = dt, alpha
        still = True
        if accel is not None:
            value = accel
            mean = self._accel_mean
            if mean is not None and len(value) == 3 and len(mean) == 3:
                d0, d1, d2 = value[0] - mean[0], value[1] - mean[1], value[2] - mean[2]
                self._accel_mean = [mean[0] + alpha * d0, mean[1] + alpha * d1,
                                    mean[2] + alpha * d2]
                self._accel_var = variance = (1.0 - alpha) * (
                    self._accel_var + alpha * (d0 * d0 + d1 * d1 + d2 * d2))
            else:
                self._accel_mean, variance = _weighted_update(mean, self._accel_var, value,
                                                              alpha)
                self._accel_var = variance
            still = variance <= self.accel_std ** 2
        if gyro is not None:
            mean = self._gyro_mean
            if mean is not None and len(gyro) == 3 and len(mean) == 3:
                d0, d1, d2 = gyro[0] - mean[0], gyro[1] - mean[1], gyro[2] - mean[2]
                self._gyro_mean = [mean[0] + alpha * d0, mean[1] + alpha * d1,
                                   mean[2] + alpha * d2]
                self._gyro_var = (1.0 - alpha) * (
                    self._gyro_var + alpha * (d0 * d0 + d1 * d1 + d2 * d2))
            else:
                self._gyro_mean, self._gyro_var = _weighted_update(mean, self._gyro_var, gyro,
                                                                   alpha)
            # The running variance starts from zero: only a settled one says what the noise is.
            if self.noise_ratio is not None and t - self._first_t >= 3.0 * self.window_s:
                block_start = self._block_start
                if block_start is not None and t - block_start < 4.0 * self.window_s:
                    # Within a block (all but one sample in 4 windows): only its minimum.
                    if self._gyro_var < self._block_min:
                        self._block_min = self._gyro_var
                else:
                    self._track_noise_floor(t)
            # min(block, stored), written out.
            floor = self._stored_floor if self._stored_floor < self._block_min \
                else self._block_min
            if floor != self._threshold_floor:
                self._threshold_floor = floor
                self._threshold_sq = self.gyro_threshold() ** 2
            still = still and self._gyro_var <= self._threshold_sq
            if self.gyro_rate is not None:
                still = still and math.sqrt(_dot(gyro, gyro)) <= self.gyro_rate
        # A few samples are needed before a variance means anything.
        still = still and samples >= 5
        if not still:
            self._still_since = None
        elif self._still_since is None:
            self._still_since = t
        self.is_static = bool(still and t - self._still_since >= self.min_duration_s)
        return self.is_static

    def _restart_average(self, t):
        """
        Start the running averages again after a gap of more than a time constant.

        The average of before says nothing about now; fed through, the gap's weight of
        nearly 1 would set the variance to about 0, and that taken for the gyro's noise
        floor made every later sample "moving" for ``noise_memory_s`` (a 0.5 s hole in the
        stamps: 2 % of a rest still over the next 110 s). The floor learnt before is kept.
        """
        self._accel_mean = self._gyro_mean = None
        self._accel_var = self._gyro_var = 0.0
        self._samples = 0
        self._first_t = t
        self._still_since = None
        self.is_static = False

    def _track_noise_floor(self, t):
        """Keep the minimum windowed variance per block of a few windows, over the memory."""
        if self._block_start is None:
            self._block_start = t
        if t - self._block_start >= 4.0 * self.window_s:
            self._floor_blocks.append((self._block_start, self._block_min))
            self._block_start, self._block_min = t, math.inf
            while self._floor_blocks and t - self._floor_blocks[0][0] > self.noise_memory_s:
                self._floor_blocks.popleft()
            # A jump back in time can age every block out at once: keep the last floor then.
            self._stored_floor = min((value for _, value in self._floor_blocks),
                                     default=self._stored_floor)
        if self._gyro_var < self._block_min:
            self._block_min = self._gyro_var


def _floats(vector):
    """Return a sample as a list of Python floats (what the running sums are kept in)."""
    kind = type(vector)
    if kind is np.ndarray and vector.ndim == 1 and vector.dtype == np.float64:
        return vector.tolist()
    if kind is tuple or kind is list:
        try:
            return list(map(float, vector))
        except TypeError:  # nested: flattened below
            pass
    values = np.asarray(vector, dtype=float)
    if values.ndim != 1:
        values = values.reshape(-1)
    return values.tolist()


def _dot(a, b):
    if len(a) == 3:
        return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
    return sum(x * y for x, y in zip(a, b))


def _weighted_update(mean, variance, value, alpha):
    """Return the exponentially weighted (mean, variance) after one more sample."""
    if mean is None:
        return value, 0.0
    if len(value) == 3 and len(mean) == 3:
        d0, d1, d2 = value[0] - mean[0], value[1] - mean[1], value[2] - mean[2]
        mean = [mean[0] + alpha * d0, mean[1] + alpha * d1, mean[2] + alpha * d2]
        return mean, (1.0 - alpha) * (variance + alpha * (d0 * d0 + d1 * d1 + d2 * d2))
    if len(value) != len(mean):
        raise ValueError(f'a sample of {len(value)} values after samples of {len(mean)}')
    deviation = [v - m for v, m in zip(value, mean)]
    mean = [m + alpha * d for m, d in zip(mean, deviation)]
    return mean, (1.0 - alpha) * (variance + alpha * _dot(deviation, deviation))
