"""
Levelling an accelerometer that never sees another orientation: the gyro's turn axis.

On the hip the board keeps one tilt, so an ellipsoid fit of the accelerometer has one point
of the sphere and is rightly refused; yet its offset is what tilts the attitude (50 mg =
2.9 deg) and, through the tilt-compensated compass, turns into a heading error that follows
the heading (a few degrees out, the opposite coming back). The gyro sees what the
accelerometer cannot: a person turns about the vertical, so while turning, the calibrated
rate points along up in the sensor frame. Averaged over turns (the signed rate, so the
hip's rocking cancels) it gives up; averaged while not turning, the accelerometer gives
gravity plus its offset. Their difference is the offset, in all three axes if g is taken as
known: along up it also absorbs that axis's scale error, which is right for this tilt.

Centripetal acceleration is why the accelerometer is averaged only while not turning: a
board 15 cm off the body's axis feels 0.4 m/s^2 turning on the spot at 90 deg/s, a 2 deg
tilt, and always towards the body, so left and right turns do not cancel it.

Turns on the spot are preferred to turns while walking. The hip's rocking (yaw, pitch and
roll at the stride and step frequencies) rectifies into a mean body rate of ~0.6 deg/s
(coning: the attitude comes back every stride, the mean rate does not vanish), which a
walking turn adds to the turn axis: 1-1.4 deg off the vertical on the simulated walks,
where turns on the spot give it to 0.05 deg. A loop turns one way only, so that error
does not cancel, and as walking turns piled up after the calibration gesture the levelling
drifted by 2 deg within three minutes (and the attitude with it). Walking is told from
the bounce in the accelerometer's magnitude; walking turns are used only while there are
too few seconds of turns on the spot.
"""
import math

from calib3d_ros.estimation.calibration_model import CalibrationEstimate
import numpy as np

STANDARD_GRAVITY = 9.80665
# A turn: the low-passed rate about up above this (rad/s); straight: below the second.
TURNING_RATE = math.radians(30.0)
STRAIGHT_RATE = math.radians(5.0)
# Longer than a stride: the hip's yaw rocking (+-25 deg/s once per stride) must not pick
# the gait phases that enter the accelerometer average (the bounce would bias it 1 m/s^2).
RATE_TIME_CONSTANT_S = 2.0
# Seconds of turning and of not turning before an estimate is offered (two turns on the
# spot at 90 deg/s give 8 s), and the memory of each average in seconds of data.
MIN_TURNING_S = 6.0
MIN_STRAIGHT_S = 10.0
MEMORY_S = 300.0
# Samples of the hip's rocking are correlated over about a stride: independent per half s.
CORRELATION_TIME_S = 0.5
# A levelling offset beyond this (m/s^2, ~0.2 g) is a wrong mounting or a moving platform.
MAX_OFFSET = 2.0
# Walking: the accelerometer's magnitude swings by more than this (m/s^2 rms over
# BOUNCE_TIME_CONSTANT_S; a walker's bounce is ~2, standing or turning on the spot ~0.05).
WALKING_BOUNCE = 0.5
BOUNCE_TIME_CONSTANT_S = 1.0


class _Average:
    """
    An exponentially forgetting mean and second moment of 3-vectors.

    Kept in Python floats (the second moment as its 6 distinct products): update() runs for
    every IMU sample and numpy costs ~1 us per operation on a 3-vector. Every sum is formed
    in the order the numpy version used, so the figures are the same to the bit.
    """

    __slots__ = ('weight', '_total', '_square', '_decay_dt', '_decay')

    def __init__(self):
        self.weight = 0.0
        self._total = None
        self._square = None
        # The decay depends on dt only, and dt is nearly always the last one.
        self._decay_dt = None
        self._decay = 1.0

    def add(self, x, y, z, dt):
        if dt != self._decay_dt:
            self._decay_dt, self._decay = dt, math.exp(-dt / MEMORY_S)
        decay = self._decay
        if self._total is None:
            self._total = [0.0, 0.0, 0.0]
            self._square = [0.0] * 6
        self.weight = self.weight * decay + dt
        total = self._total
        total[0] = total[0] * decay + dt * x
        total[1] = total[1] * decay + dt * y
        total[2] = total[2] * decay + dt * z
        # The products of the outer product, then times dt (the numpy order).
        square = self._square
        square[0] = square[0] * decay + dt * (x * x)
        square[1] = square[1] * decay + dt * (x * y)
        square[2] = square[2] * decay + dt * (x * z)
        square[3] = square[3] * decay + dt * (y * y)
        square[4] = square[4] * decay + dt * (y * z)
        square[5] = square[5] * decay + dt * (z * z)

    @property
    def total(self):
        """Return the weighted sum (3,), or None before any sample."""
        return None if self._total is None else np.array(self._total)

    @property
    def square(self):
        """Return the weighted sum of outer products (3, 3), or None before any sample."""
        if self._square is None:
            return None
        xx, xy, xz, yy, yz, zz = self._square
        return np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])

    def mean(self):
        return self.total / self.weight

    def standard_error(self):
        """Return the covariance of the mean, counting one independent sample per 0.5 s."""
        mean = self.mean()
        spread = self.square / self.weight - np.outer(mean, mean)
        return spread / max(1.0, self.weight / CORRELATION_TIME_S)


class TurnAxisLeveler:
    """Accelerometer offset from the gyro's turn axis and the accelerometer between turns."""

    def __init__(self, gravity=STANDARD_GRAVITY):
        """Create an empty leveler; ``gravity`` is the magnitude taken as known (m/s^2)."""
        self.gravity = float(gravity)
        self.reset()

    def reset(self):
        """Forget both averages."""
        self._turning = _Average()
        self._walking_turning = _Average()
        self._straight = _Average()
        self._rate_about_up = 0.0
        self._norm_mean = None
        self._bounce = 0.0
        self._t = None
        # The low-pass gains depend on dt only (nearly always the last one).
        self._gain_dt = None
        self._gain = self._bounce_gain = 0.0

    @property
    def turning_s(self):
        """Return the seconds of turning in the (forgetting) average that the axis uses."""
        return self._axis_average().weight

    def _axis_average(self):
        """Return the turns on the spot, or the walking turns while those are too few."""
        if self._turning.weight >= MIN_TURNING_S or not \
                self._walking_turning.weight > self._turning.weight:
            return self._turning
        return self._walking_turning

    @property
    def straight_s(self):
        """Return the seconds of not turning in the (forgetting) average."""
        return self._straight.weight

    def update(self, t, accel_raw, gyro_calibrated):
        """Feed one raw accelerometer sample (m/s^2) with the bias-free gyro (rad/s)."""
        accel = np.asarray(accel_raw, dtype=float)
        rate = np.asarray(gyro_calibrated, dtype=float)
        # Python floats for the per-sample arithmetic (see _Average); the two dot products
        # stay numpy's, whose rounding (BLAS, fused multiply-adds) Python cannot repeat.
        ax, ay, az = accel.tolist()
        rx, ry, rz = rate.tolist()
        isfinite = math.isfinite
        if not (isfinite(ax) and isfinite(ay) and isfinite(az) and isfinite(rx)
                and isfinite(ry) and isfinite(rz)):
            return
        if self._t is None or not 0.0 < t - self._t < 0.5:
            self._t = t
            return
        dt = t - self._t
        self._t = t
        norm = math.sqrt(float(accel @ accel))
        if not norm > 0.0:
            return
        about_up = float(rate @ accel) / norm
        if dt != self._gain_dt:
            self._gain_dt = dt
            self._gain = dt / (RATE_TIME_CONSTANT_S + dt)
            self._bounce_gain = dt / (BOUNCE_TIME_CONSTANT_S + dt)
        rate_about_up = self._rate_about_up = (
            self._rate_about_up + self._gain * (about_up - self._rate_about_up))
        if self._norm_mean is None:
            self._norm_mean = norm
        bounce_gain = self._bounce_gain
        norm_mean = self._norm_mean = self._norm_mean + bounce_gain * (norm - self._norm_mean)
        self._bounce += bounce_gain * ((norm - norm_mean) ** 2 - self._bounce)
        if abs(rate_about_up) >= TURNING_RATE:
            # The signed rate: a left turn and a right turn both point it up.
            turns = (self._walking_turning if self._bounce > WALKING_BOUNCE ** 2
                     else self._turning)
            sign = math.copysign(1.0, rate_about_up)
            turns.add(sign * rx, sign * ry, sign * rz, dt)
        elif abs(rate_about_up) <= STRAIGHT_RATE:
            self._straight.add(ax, ay, az, dt)

    def estimate(self):
        """Return an accepted 'offset' CalibrationEstimate of the accelerometer, or None."""
        if self.turning_s < MIN_TURNING_S or self.straight_s < MIN_STRAIGHT_S:
            return None
        turns = self._axis_average()
        axis = turns.mean()
        axis_norm = float(np.linalg.norm(axis))
        if not axis_norm > 0.0:
            return None
        up = axis / axis_norm
        accel = self._straight.mean()
        offset = accel - self.gravity * up
        if not float(np.linalg.norm(offset)) <= MAX_OFFSET:
            return None
        # Perpendicular to up, an axis error d tilts the estimate by d / |axis|.
        axis_cov = turns.standard_error() / axis_norm ** 2
        across = np.eye(3) - np.outer(up, up)
        covariance = (self.gravity ** 2 * across @ axis_cov @ across
                      + self._straight.standard_error())
        return CalibrationEstimate(
            sensor='accel', model='offset', offset=offset, matrix=np.eye(3),
            field=self.gravity, rms_residual=0.0,
            samples_used=int(round((self.turning_s + self.straight_s) / 0.01)),
            offset_stddev=np.sqrt(np.clip(np.diag(covariance), 0.0, None)), coverage=0.0,
            status='ok',
            reason=f'levelled from the gyro turn axis ({self.turning_s:.0f} s of turns): '
                   'offset only, the scale along up is folded into it',
            extra={'turn_axis': True, 'turning_s': float(self.turning_s),
                   'straight_s': float(self.straight_s)})
