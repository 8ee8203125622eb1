"""
The white noise of a sensor, measured from its own stream while it moves or rests.

For a driver that publishes no covariance (all zeros: unknown in sensor_msgs) the
calibration node fills in the noise itself. A rest segment gives it only to a sensor that
rests; this estimator needs no rest. The third difference ``x[k] - 3 x[k-1] + 3 x[k-2] -
x[k-3]`` of white noise of variance s^2 has variance 20 s^2, while a smooth motion's
(gait, arm swing: a few Hz at 100 Hz) falls with the cube of its frequency over the
sample rate: 2 rad/s of arm swing at 1 Hz leaves 5e-4 rad/s against a gyro's 1e-2 rad/s
of noise. A hand's tremor or a heel strike does not, so the samples are taken in blocks
and the variance is a low quantile (the decile) of the blocks' variances: a block of rest
or of smooth motion holds the noise alone, and a gap or an outlier spoils a block or two,
not the figure. The decile of block variances lies below their mean by a known factor
for white noise (``order_statistic_bias``), which is taken out.

Measured (``bench_covariance.py``, the bags copied without covariances): 0.95-1.06 of the
simulated noise for accelerometer, gyro and magnetometer on all five simulated bags, the
wrist (never at rest) included. On the handheld x-io recording 1.87 mrad/s, where the
quietest 1 s windows scatter by 1.6-1.9 and the median block, the hand's tremor in it, says
5.7. The first figure comes after 5 measured blocks and the 4 skipped between them: 9 s of
a 100 Hz IMU.

Pure Python floats, every other block measured: on the x-io replay it costs about 1.5 %
(only a stream without covariances is measured).
"""
from collections import deque
import math
from statistics import NormalDist

# Samples per block (an IMU at 100 Hz: 1 s; a compass at 10 Hz: 5 s) and blocks kept (every
# other block is measured: the last 100 s).
IMU_BLOCK_SIZE = 100
MAG_BLOCK_SIZE = 50
BLOCKS_KEPT = 50
# Blocks needed before the first figure.
MIN_BLOCKS = 5
QUANTILE = 0.1
# The variance of a third difference of white noise over the noise's variance.
_THIRD_DIFFERENCE_GAIN = 20.0
# Successive third differences are correlated (lags 1-3: -0.75, 0.3, -0.05), so a block of
# n values carries n / (1 + 2 (0.75^2 + 0.3^2 + 0.05^2)) = n / 2.31 degrees of freedom.
_CORRELATION_FACTOR = 2.31


def order_statistic_bias(index, count, block_size, dim):
    """
    Return the expected ``index``-th lowest of ``count`` white-noise block variances / s^2.

    Its quantile is about (index + 1) / (count + 1); a block variance is near normal with a
    relative 1-sigma of sqrt(2 / degrees of freedom).
    """
    freedom = block_size * dim / _CORRELATION_FACTOR
    z = NormalDist().inv_cdf((index + 1) / (count + 1))
    return 1.0 + z * math.sqrt(2.0 / freedom)


class WhiteNoiseFloor:
    """Track a sensor's white noise per axis from the third differences of its samples."""

    def __init__(self, block_size=IMU_BLOCK_SIZE, blocks_kept=BLOCKS_KEPT):
        """Create a tracker of ``block_size`` samples a block, the last ``blocks_kept``."""
        if int(block_size) < 10 or int(blocks_kept) < MIN_BLOCKS:
            raise ValueError(f'block_size must be >= 10 and blocks_kept >= {MIN_BLOCKS}')
        self.block_size = int(block_size)
        self._blocks = deque(maxlen=int(blocks_kept))
        # Bumped when the figure changes: what is derived from it can be cached.
        self.version = 0
        self._stddev = None
        # The last three samples, newest first; the block's sums; samples left to skip.
        self._x1 = self._x2 = self._x3 = None
        self._sum = 0.0
        self._count = 0
        self._skip = 0
        self._dim = None

    @property
    def stddev(self):
        """Return the white noise per axis (the samples' unit), or None before enough blocks."""
        return self._stddev

    def update(self, values):
        """
        Add one sample: a list of 3 floats (a planar compass's z NaN: its x and y count).

        Every other block is measured: the figure needs no more, and the skipped samples
        cost a counter.
        """
        if self._skip:
            self._skip -= 1
            return
        if self._dim is None:
            self._dim = 2 if values[2] != values[2] else 3
        x1 = self._x1
        if x1 is None or self._x3 is None:
            self._x3, self._x2, self._x1 = self._x2, x1, values
            return
        x2, x3 = self._x2, self._x3
        dx = values[0] - 3.0 * x1[0] + 3.0 * x2[0] - x3[0]
        dy = values[1] - 3.0 * x1[1] + 3.0 * x2[1] - x3[1]
        total = dx * dx + dy * dy
        if self._dim == 3:
            dz = values[2] - 3.0 * x1[2] + 3.0 * x2[2] - x3[2]
            total += dz * dz
        self._x3, self._x2, self._x1 = x2, x1, values
        self._sum += total
        self._count += 1
        if self._count == self.block_size:
            self._close_block()

    def _close_block(self):
        variance = self._sum / (self._count * self._dim * _THIRD_DIFFERENCE_GAIN)
        self._sum = 0.0
        self._count = 0
        # The next block starts afresh after the skipped one (its differences need 3 samples).
        self._skip = self.block_size
        self._x1 = self._x2 = self._x3 = None
        self._blocks.append(variance)
        if len(self._blocks) < MIN_BLOCKS:
            return
        ordered = sorted(self._blocks)
        index = int(QUANTILE * (len(ordered) - 1))
        bias = order_statistic_bias(index, len(ordered), self.block_size, self._dim)
        stddev = math.sqrt(ordered[index] / bias) if bias > 0.0 else 0.0
        stddev = stddev if stddev > 0.0 and math.isfinite(stddev) else None
        if stddev != self._stddev:
            self._stddev = stddev
            self.version += 1
