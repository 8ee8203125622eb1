"""
Gravity as a second reference for the magnetometer: the tilt of a band fit.

Walking with the board on the hip turns the magnetometer about one axis: its samples form
a ring whose centre, radius and in-plane shape are observed, but not how the ring plane is
tilted against the body (the xz and yz soft-iron terms and the z offset trade off along a
flat valley). That tilt is what matters for heading: the dead reckoning projects the field
onto the horizontal plane it gets from the accelerometer, and a ring plane tilted by
``a`` from that plane leaves a body-fixed horizontal error of ``V sin a`` (V the vertical
field), a heading error of ``tan(dip) * a`` that turns with the heading (2.5 deg per deg of
tilt in Berlin). The field's angle to gravity is constant, so in the calibrated frame
``up . m`` is the same for every sample; ``tilt_alignment`` finds the small rotation of the
calibrated frame that makes it so against the up direction the accelerometer measured
with each sample. The rotation about up itself is left at zero: gravity cannot see it.

``UpTracker`` gives that up direction in the sensor frame as the dead reckoning's attitude
filter sees it while walking, which is most of the distance: the compass must be aligned
with the tilt it will be projected with, not with the true one, and the two differ by the
accelerometer's remaining error. The filter averages the specific force in the world frame
(each sample turned by its attitude), where the gait's accelerations average out. In the
body frame they do not: the hip's rocking (2-3 deg rms) correlates with the bounce and
leaves the body-frame mean 0.3-0.7 deg off the vertical on the simulated walks, a tilt the
filter does not have (measured: 1.5-3 deg of heading error following the heading on loops,
with the true accelerometer calibration). So the tracker keeps the body-frame mean of the
raw specific force plus a gait term: the mean of the deviations from it, carried along the
gyro as world-fixed vectors (``-w dt``), i.e. their world-frame mean, which takes off what
the gait adds. Only the small deviations are carried, not the whole average: the raw
accelerometer's offset is fixed to the body, and carrying it through the first degrees of
each turn (before the turn is detected) tilted the gesture's alignment by 3 deg. Samples
within CLEAR_OF_TURNS_S of a turn stay out (a sample joins the average that much later):
a walking turn pulls 1 m/s^2 towards its inside, and a loop turns one way only. While
turning, the value is held in the body frame: the accelerometer's error is fixed to the
body, so that is the tilt the filter comes back to after the turn. Two designs that
failed, measured: carrying the estimate along the gyro and correcting in turns drifts
towards the true vertical (a turn's axis), +5/-3 deg heading out and back; low-passing only
where the total rate is small picks gait phases (the hip rocks at 0.2-0.4 rad/s) and
biases the average. It stays in raw accelerometer units so that samples stored before and
after the accelerometer calibration changes (the turn-axis levelling lands mid-walk) are
all mapped with the calibration in use at the fit. Pure Python floats: it runs once per
IMU message on the calibration node's hot path.
"""
from collections import deque
import math

import numpy as np
from scipy.spatial.transform import Rotation

# Time constant of the accelerometer correction: the attitude filter's, about 2 s with its
# default noise figures (gain ~0.045 per 10 Hz correction).
UP_TIME_CONSTANT_S = 2.2
# An up direction older than this at a magnetometer sample is not used.
UP_MAX_AGE_S = 0.5
# Turning about up faster than this (rad/s, low-passed over RATE_TIME_CONSTANT_S): half the
# attitude filter's accel_max_turn_rate, so that a walking turn is caught early; the hip's
# yaw rocking (+-0.45 rad/s once per stride) stays below 0.1 rad/s through the low-pass.
TURNING_RATE = 0.15
RATE_TIME_CONSTANT_S = 1.0
# Samples this close to a turn (before or after) stay out of the average: the centripetal
# acceleration of a walking turn (1 m/s^2 for 90 deg in 2 s) is always towards the inside.
CLEAR_OF_TURNS_S = 1.0
# Band samples that need an up direction for the alignment to run (walking, not turning).
MIN_ALIGNED_SAMPLES = 20
# Alignments larger than this are refused as a sign of a wrong frame or a bad accelerometer.
MAX_TILT_ALIGNMENT_DEG = 15.0


class UpTracker:
    """The averaged raw specific force (up, raw units) in the sensor frame."""

    def __init__(self, time_constant_s=UP_TIME_CONSTANT_S):
        """Create a tracker that settles after a few ``time_constant_s``."""
        self.time_constant_s = float(time_constant_s)
        self.reset()

    def reset(self):
        """Forget the direction (after a time jump or a reset)."""
        self._mean = None
        self._gait = [0.0, 0.0, 0.0]
        self._pending = deque()
        self._t = None
        self._used_t = None
        self._settled_t = None
        self._rate = 0.0
        self._turn_t = -math.inf

    def update(self, t, accel, gyro=None):
        """Feed one sample: raw specific force (any unit) and angular rate (rad/s) or None."""
        ax, ay, az = float(accel[0]), float(accel[1]), float(accel[2])
        norm = math.sqrt(ax * ax + ay * ay + az * az)
        if not norm > 0.0 or not math.isfinite(norm):
            return
        if self._t is None or not 0.0 < t - self._t < 1.0:
            self.reset()
            self._t = t
            self._settled_t = t + CLEAR_OF_TURNS_S + 3.0 * self.time_constant_s
            self._pending.append((t, ax, ay, az, None))
            return
        dt = t - self._t
        self._t = t
        rate = None
        if gyro is not None:
            wx, wy, wz = float(gyro[0]), float(gyro[1]), float(gyro[2])
            if math.isfinite(wx + wy + wz):
                rate = (wx, wy, wz)
                ux, uy, uz = self._mean or self._pending[0][1:4]
                gx, gy, gz = self._gait
                ux, uy, uz = ux + gx, uy + gy, uz + gz
                # The rate about up, low-passed as the filter's turn detector does it.
                about_up = (wx * ux + wy * uy + wz * uz) / math.sqrt(
                    ux * ux + uy * uy + uz * uz)
                self._rate += dt / (RATE_TIME_CONSTANT_S + dt) * (about_up - self._rate)
                if abs(self._rate) > TURNING_RATE:
                    self._turn_t = t
        self._pending.append((t, ax, ay, az, rate))
        # A sample joins the average once it is CLEAR_OF_TURNS_S old, and only if no turn
        # was seen from CLEAR_OF_TURNS_S before it until now (the detector's lag included).
        while self._pending and t - self._pending[0][0] >= CLEAR_OF_TURNS_S:
            sample = self._pending.popleft()
            if sample[0] - CLEAR_OF_TURNS_S > self._turn_t:
                self._average(*sample)

    def _average(self, t, ax, ay, az, rate):
        """Add one turn-free sample to the body-frame mean and the gait term."""
        if self._mean is None:
            self._mean = [ax, ay, az]
            self._used_t = t
            return
        dt = t - self._used_t
        self._used_t = t
        if not 0.0 < dt < 1.0:
            # A gap (a turn was left out): the carried gait term is not carried across it.
            return
        gain = dt / (self.time_constant_s + dt)
        mx, my, mz = self._mean
        gx, gy, gz = self._gait
        # The body-frame mean, and the mean of the deviations from it carried along the gyro
        # as world-fixed vectors (their world-frame mean): what the gait adds in the body
        # frame and not in the world frame, with the sign that takes it off again.
        deviation = (ax - mx, ay - my, az - mz)
        if rate is not None:
            gx, gy, gz = carry_world_vector((rate[0] * dt, rate[1] * dt, rate[2] * dt),
                                            gx, gy, gz)
        self._gait = [gx + gain * (deviation[0] - gx), gy + gain * (deviation[1] - gy),
                      gz + gain * (deviation[2] - gz)]
        self._mean = [mx + gain * deviation[0], my + gain * deviation[1],
                      mz + gain * deviation[2]]

    def up_at(self, t):
        """Return the settled averaged specific force (3,) if fresh at ``t``, else None."""
        if self._mean is None or t < self._settled_t or abs(t - self._t) > UP_MAX_AGE_S:
            return None
        # Both are 3-lists; the sum written out (asked for with every magnetometer sample).
        mean, gait = self._mean, self._gait
        return [mean[0] + gait[0], mean[1] + gait[1], mean[2] + gait[2]]


def carry_world_vector(theta, x, y, z):
    """
    Return the body-frame vector (x, y, z) of a world-fixed vector after a turn ``theta``.

    ``v' = v - theta x v + theta x (theta x v) / 2``: second order, so the length keeps to
    1e-7 per 10 ms step at the hip's rocking rates.
    """
    tx, ty, tz = theta
    cx, cy, cz = ty * z - tz * y, tz * x - tx * z, tx * y - ty * x
    dx, dy, dz = ty * cz - tz * cy, tz * cx - tx * cz, tx * cy - ty * cx
    return x - cx + 0.5 * dx, y - cy + 0.5 * dy, z - cz + 0.5 * dz


def tilt_alignment(calibrated, ups, iterations=3):
    """
    Return the rotation matrix R that makes ``up . (R m)`` constant, or None.

    ``calibrated`` (N, 3) are calibrated field samples, ``ups`` (N, 3) up directions of any
    length (rows with NaN are ignored). R is the least-squares small rotation with no component
    about the mean up (which gravity cannot observe). None when too few rows have an up or
    the rotation would exceed MAX_TILT_ALIGNMENT_DEG.
    """
    calibrated = np.asarray(calibrated, dtype=float)
    ups = np.asarray(ups, dtype=float)
    usable = np.all(np.isfinite(ups), axis=1)
    if usable.sum() < MIN_ALIGNED_SAMPLES:
        return None
    points, ups = calibrated[usable], ups[usable]
    lengths = np.linalg.norm(ups, axis=1)
    if not np.all(lengths > 0.0):
        return None
    ups = ups / lengths[:, None]
    mean_up = ups.mean(axis=0)
    if not np.linalg.norm(mean_up) > 0.5:
        return None
    mean_up /= np.linalg.norm(mean_up)
    scale = float(np.median(np.linalg.norm(points, axis=1)))
    # A stiff pseudo-observation holds the rotation about the mean up at zero.
    hold = np.append(mean_up * scale * math.sqrt(len(points)), 0.0)
    rotation = np.eye(3)
    for _ in range(iterations):
        rotated = points @ rotation.T
        # up . (m + theta x m) - s = up . m + theta . (m x up) - s
        design = np.vstack([np.column_stack([np.cross(rotated, ups), -np.ones(len(ups))]),
                            hold])
        residual = np.append(np.einsum('ij,ij->i', ups, rotated), 0.0)
        step = np.linalg.lstsq(design, -residual, rcond=None)[0]
        rotation = Rotation.from_rotvec(step[:3]).as_matrix() @ rotation
    angle = math.degrees(Rotation.from_matrix(rotation).magnitude())
    if angle > MAX_TILT_ALIGNMENT_DEG:
        return None
    return rotation
