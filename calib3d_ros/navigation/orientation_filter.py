"""
Attitude filter: gyro integration corrected by gravity and magnetic heading, with gating.

An error-state Kalman filter (filterpy's ``predict`` / ``update`` on the error state) keeps
the attitude as a unit quaternion (body to ENU) and, optionally, a residual gyro bias.

* Gyro: integrated at the IMU rate; the covariance grows with the gyro noise.
* Accelerometer: each sample is rotated into the world frame with the current attitude and
  averaged (exponential, ``accel_time_constant``). During steady walking the gait
  accelerations average out in the world frame while gravity stays, so the averaged vector
  measures tilt far better than any single sample. The update is skipped (gated) while the
  averaged magnitude deviates from g (sustained linear acceleration, jolts) or the body is
  turning (centripetal acceleration) or the tilt it implies is an outlier (Mahalanobis
  distance above ``accel_innovation_gate``): a sideways acceleration hardly changes |a|.
  After a turn, or an outlier that ends a time constant of agreement, the update also waits
  ``accel_hold`` seconds: the average remembers the acceleration for a few time constants,
  and its tail (a walker speeding up or slowing down, the centripetal pull of a turn on the
  spot) is small enough to pass the gates yet tilts the filter by a degree, which the
  magnetometer turns into a heading error of tan(inclination) times as much (2.5 x in
  Berlin). On the simulated hip walks this halved the heading RMSE with the true calibration.
* Magnetometer: the field is rotated into the world frame and only its horizontal direction
  is used, so a magnetic disturbance can only pull the heading, never the tilt. The update
  is gated when the field magnitude or its inclination deviates from the learned reference
  (disturbance rejection). A 2D compass (z = NaN) is completed from the filter's tilt and the
  expected inclination; tilted past 90 deg less it, a reading fits two z, and a turn tells
  them apart (``_planar_root``); near that tilt, readings too ill-conditioned to give a
  heading are left out (``mag_ill_conditioned``). A reading whose covariance gives its
  horizontal part a 1-sigma above ``mag_max_relative_stddev`` of its magnitude (for a 2D
  one, unless it is only small against what a level compass sees) is not used at all: the
  calibration node says so of a magnetometer it has not calibrated yet, whose raw heading
  can be off by tens of degrees.
  When trusted readings arrive after such ones (a calibration was accepted upstream), the
  heading and the field reference start again from them.

What it estimates itself: attitude and, with ``estimate_gyro_bias``, a residual gyro bias
(observable about the vertical only from the magnetometer). Turn it off to see the raw cost
of an uncalibrated gyro. With ``startup_gyro_bias`` it zeroes the gyro at its first rest of
``startup_rest_s`` seconds, as a standalone AHRS does at power-up (imu_calib's apply_calib,
phidgets' zeroing): fed a raw gyro without it, an offset of a few deg/s tilts the attitude
faster than the gravity correction (with the gyro noise as its only process noise) will
follow, its innovation gate then refuses nearly every tilt correction, and the tilted
magnetometer fails its inclination gate. It is off by default because the calibration node
normally feeds this filter: its gyro calibration lands a few seconds in, and a bias taken
from the stream before that would be removed twice.
"""
from dataclasses import dataclass
import math

from filterpy.kalman import predict as kalman_predict, update as kalman_update
import numpy as np
from scipy.spatial.transform import Rotation

_EYE3 = np.eye(3)

STANDARD_GRAVITY = 9.80665
UP = np.array([0.0, 0.0, 1.0])
# Averaged accelerometer magnitudes within this fraction of g may become the gravity reference.
GRAVITY_ADOPT_FRACTION = 0.1
# (rad^2) The tilt's variance (both axes summed) below which the magnetometer's reference
# field is judged through it; above, each reading is the reference (_mag_is_undisturbed).
TILT_SETTLED_VARIANCE = math.radians(1.0) ** 2
# A 2D compass tilted more than 90 deg less the inclination has two z that give the assumed
# inclination. Two roots whose headings lie closer than this are taken as one heading.
PLANAR_ROOTS_APART = math.radians(5.0)
# Before the heading is known, each root is a hypothesis of it: the true root's heading stays
# put in the filter's frame as the body turns, the other's moves. A hypothesis whose heading
# no root matches within the gate for PLANAR_ROOT_MISS_S is dropped; it follows the gyro's
# drift with PLANAR_ROOT_TIME_CONSTANT_S. A reading after a gap (readings left out) counts
# for at most PLANAR_ROOT_STEP_S, so that one miss cannot drop a hypothesis: a compass
# slower than 10 Hz needs ten misses, whatever their time.
PLANAR_ROOT_GATE = math.radians(15.0)
PLANAR_ROOT_MISS_S = 1.0
PLANAR_ROOT_TIME_CONSTANT_S = 10.0
PLANAR_ROOT_STEP_S = 0.1
# A completed 2D reading whose heading a tilt error moves by more than this many times as
# much is not used (at least twice tan(inclination), what a level board has): past a tilt of
# 90 deg less the inclination the board's z axis can lie along the field and the compass
# see little but noise, or the two roots meet. Without it, swaying 8 deg about 35 deg, 2 of
# 72 start headings ended 13 deg off, and the medians of bench_planar_tilt's swaying cases
# were 0.31-0.35 deg, against 0.22-0.29.
PLANAR_MAX_TILT_GAIN = 6.0
# (rad) The tilt error the gain is measured with.
PLANAR_GAIN_STEP = 1e-3
# (rad) Nor is one while the tilt lies this close to 90 deg less the inclination: there one
# root runs off to infinity, and a reading of the little the compass sees there completes to
# a field of a hundredth of the earth's at the inclination asked (a sway of 8 deg about a
# tilt of 20-25 deg put 3 of 72 start headings 19-48 deg off; with this band none is 10 off).
# A board held in the band for PLANAR_BAND_HOLD_S takes the readings there whose horizontal
# part is PLANAR_BAND_MIN_SNR times its 1-sigma (held at 21-23.5 deg: 72 of 72 within 0.5
# deg; refused, none had a heading). Without the hold, a board swaying 8 deg about 20 deg
# took its heading from a reading of the band before any outside it: 2 of 72 19 deg off.
PLANAR_BOUNDARY_BAND = math.radians(3.0)
PLANAR_BAND_HOLD_S = 2.0
PLANAR_BAND_MIN_SNR = 20.0
_PLANAR_GAIN_ROTATIONS = tuple(
    Rotation.from_rotvec(axis * PLANAR_GAIN_STEP).as_matrix()
    for axis in (np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])))


class OrientationFilterError(ValueError):
    """A configuration or input the orientation filter cannot use."""


@dataclass
class OrientationFilterConfig:
    """
    Gains and gates of the orientation filter (SI units: rad, s, m/s^2).

    Noise figures are continuous-time densities (per sqrt(Hz)); the ``*_noise`` of the
    measurements are 1-sigma angles.
    """

    gyro_noise: float = 0.003
    gyro_bias_walk: float = 2e-5
    initial_gyro_bias_stddev: float = 0.01
    estimate_gyro_bias: bool = False
    startup_gyro_bias: bool = False
    startup_rest_s: float = 1.0
    startup_rest_rate: float = 0.05
    startup_rest_accel: float = 0.3
    gravity: float = STANDARD_GRAVITY
    accel_time_constant: float = 1.0
    accel_noise: float = 0.02
    accel_gate: float = 0.4
    gravity_reference_time_constant: float = 30.0
    accel_max_turn_rate: float = 0.3
    accel_innovation_gate: float = 4.0
    accel_outlier_patience: float = 5.0
    accel_hold: float = 2.0
    mag_time_constant: float = 0.3
    mag_heading_noise: float = 0.05
    mag_magnitude_gate: float = 0.08
    mag_inclination_gate: float = 0.07
    mag_reference_time_constant: float = 60.0
    mag_recovery_s: float = 10.0
    mag_max_relative_stddev: float = 0.25
    planar_mag_inclination: float = 1.183
    declination: float = 0.0
    correction_rate: float = 10.0

    def validate(self):
        """Raise OrientationFilterError when a value is out of range."""
        positive = ('gyro_noise', 'gravity', 'accel_time_constant', 'accel_noise', 'accel_gate',
                    'gravity_reference_time_constant', 'accel_max_turn_rate',
                    'accel_innovation_gate', 'accel_outlier_patience',
                    'mag_time_constant', 'mag_heading_noise',
                    'mag_magnitude_gate', 'mag_inclination_gate',
                    'mag_reference_time_constant', 'mag_recovery_s', 'correction_rate',
                    'mag_max_relative_stddev', 'startup_rest_s', 'startup_rest_rate',
                    'startup_rest_accel')
        for name in positive:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise OrientationFilterError(f'{name} must be finite and > 0, not {value}')
        for name in ('gyro_bias_walk', 'initial_gyro_bias_stddev', 'accel_hold'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise OrientationFilterError(f'{name} must be finite and >= 0, not {value}')
        if not abs(self.planar_mag_inclination) < math.pi / 2:
            raise OrientationFilterError('planar_mag_inclination must be within (-pi/2, pi/2)')
        if not math.isfinite(self.declination):
            raise OrientationFilterError('declination must be finite')


def quaternion_multiply(q1, q2):
    """Return the Hamilton product ``q1 * q2`` of quaternions in scipy order (x, y, z, w)."""
    x1, y1, z1, w1 = q1
    x2, y2, z2, w2 = q2
    return np.array([
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
    ])


def rotation_vector_to_quaternion(rotation_vector):
    """Return the unit quaternion (x, y, z, w) of a rotation vector (rad)."""
    angle = math.sqrt(float(np.dot(rotation_vector, rotation_vector)))
    if angle < 1e-12:
        half = 0.5 * np.asarray(rotation_vector, dtype=float)
        return np.array([half[0], half[1], half[2], 1.0])
    axis = np.asarray(rotation_vector, dtype=float) / angle
    s = math.sin(0.5 * angle)
    return np.array([axis[0] * s, axis[1] * s, axis[2] * s, math.cos(0.5 * angle)])


def quaternion_to_matrix(q):
    """Return the 3x3 rotation matrix of a unit quaternion (x, y, z, w)."""
    x, y, z, w = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def rotation_vector_to_quaternion_matrix(rotation_vector):
    """Return the 3x3 rotation matrix of a rotation vector (rad)."""
    return quaternion_to_matrix(rotation_vector_to_quaternion(rotation_vector))


def skew(v):
    """Return the cross-product matrix ``[v]x`` of v: its product with u is the cross product."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def wrap_angle(angle):
    """Return ``angle`` wrapped into [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def tilt_quaternion_from_accel(accel):
    """Return the quaternion (x, y, z, w) with zero yaw whose body up matches ``accel``."""
    up_body = np.asarray(accel, dtype=float) / np.linalg.norm(accel)
    # The rotation that takes the measured body 'up' onto world up, shortest arc.
    axis = np.cross(up_body, UP)
    sin_angle = np.linalg.norm(axis)
    cos_angle = float(np.dot(up_body, UP))
    if sin_angle < 1e-9:
        if cos_angle > 0:
            return np.array([0.0, 0.0, 0.0, 1.0])
        return np.array([1.0, 0.0, 0.0, 0.0])
    return rotation_vector_to_quaternion(axis / sin_angle * math.atan2(sin_angle, cos_angle))


def relative_stddev(field, covariance, body_to_world=None):
    """
    Return the 1-sigma of a magnetometer reading's horizontal part over its magnitude.

    The covariance is turned into the world frame with ``body_to_world`` (without one the
    body's x-y plane stands for the horizontal, as for a foot lying flat) and its largest
    horizontal variance taken: a calibration that cannot tell the vertical offset (a band)
    still gives a heading. The magnitude is the whole field, or a 2D compass's measured x-y
    (z = NaN), so that neither how the board is turned nor a magnet (a larger field) raises
    the figure. Non-finite or negative variance: infinity.
    """
    planar = math.isnan(float(field[2]))
    covariance = np.asarray(covariance, dtype=float).reshape(3, 3)
    if planar:
        covariance = covariance.copy()
        covariance[2, :] = covariance[:, 2] = 0.0
    if body_to_world is not None:
        covariance = body_to_world @ covariance @ body_to_world.T
    a, b, d = float(covariance[0, 0]), float(covariance[0, 1]), float(covariance[1, 1])
    variance = 0.5 * (a + d) + math.sqrt(0.25 * (a - d) ** 2 + b * b)
    measured = field[:2] if planar else field
    magnitude = math.sqrt(float(measured @ measured))
    if not math.isfinite(variance) or min(a, d) < 0.0:
        return math.inf
    if magnitude <= 0.0:
        return math.inf if variance > 0.0 else 0.0
    return math.sqrt(variance) / magnitude


def magnetic_north_angle(declination):
    """Return the ENU angle (rad, from east) of magnetic north; declination positive east."""
    return math.atan2(math.cos(declination), math.sin(declination))


def heading_of_field(field_world):
    """Return the ENU angle (rad, counter-clockwise from east) of a world vector's horizontal."""
    return math.atan2(field_world[1], field_world[0])


def heading_of(rotation_matrix):
    """Return the ENU heading (rad, counter-clockwise from east) of the body x axis."""
    return math.atan2(rotation_matrix[1, 0], rotation_matrix[0, 0])


class OrientationFilter:
    """
    Error-state Kalman attitude filter; feed ``update_imu`` and ``update_mag`` in time order.

    The state is the attitude error (3, world frame, ``R_true = Exp(e) R``) and, with
    ``estimate_gyro_bias``, the gyro bias error (3).
    """

    def __init__(self, config=None):
        """Create an uninitialised filter; the first IMU sample sets the tilt."""
        self.config = config or OrientationFilterConfig()
        self.config.validate()
        self._dim = 6 if self.config.estimate_gyro_bias else 3
        self.reset()

    def reset(self):
        """Forget the attitude, the bias and every reference."""
        self._q = np.array([0.0, 0.0, 0.0, 1.0])
        self._matrix = np.eye(3)
        self._gyro_bias = np.zeros(3)
        self._P = np.zeros((self._dim, self._dim))
        self._t = None
        self._last_rate = np.zeros(3)
        self._initialized = False
        self._accel_average = None
        self._gravity_reference = self.config.gravity
        self._tilt_outliers = 0
        self._tilt_hold_until = -math.inf
        self._tilt_agreement = 0
        self._tilt_recovering = False
        self._turn_rate_average = 0.0
        self._mag_t = None
        self._startup_bias_time = None
        self._restart_startup_rest()
        self._forget_heading()
        self._next_accel_correction = -math.inf
        self._next_mag_correction = -math.inf
        self.accel_updates = 0
        self.accel_rejections = 0
        self.mag_updates = 0
        self.mag_rejections = 0
        self.mag_recoveries = 0
        self.mag_untrusted = 0
        self.mag_ill_conditioned = 0
        self.rejected_inputs = 0

    @property
    def initialized(self):
        """Return True once the tilt is known (after the first usable IMU sample)."""
        return self._initialized

    @property
    def heading_initialized(self):
        """Return True once a magnetometer reading has set the absolute heading."""
        return self._heading_initialized

    @property
    def orientation(self):
        """Return the attitude body to ENU as a scipy Rotation."""
        return Rotation.from_quat(self._q)

    @property
    def quaternion(self):
        """Return the body-to-ENU unit quaternion in scipy order x, y, z, w."""
        return self._q.copy()

    @property
    def rotation_matrix(self):
        """Return the attitude body to ENU as a 3x3 matrix."""
        return self._matrix.copy()

    def vertical_of(self, vector):
        """Return the world-vertical (up) component of a body-frame vector, without a copy."""
        return float(self._matrix[2] @ vector)

    @property
    def heading(self):
        """Return the ENU heading of the body x axis (rad, counter-clockwise from east)."""
        return heading_of(self._matrix)

    def heading_of_body_axis(self, axis):
        """Return the ENU heading (rad) of the body vector ``axis`` projected horizontal."""
        world = self._matrix @ np.asarray(axis, dtype=float)
        return math.atan2(float(world[1]), float(world[0]))

    @property
    def gyro_bias(self):
        """Return the residual gyro bias the filter has estimated (rad/s; zeros if disabled)."""
        return self._gyro_bias.copy()

    @property
    def startup_bias_time(self):
        """Return when the start-up rest set the gyro bias (s), or None (not yet, or off)."""
        return self._startup_bias_time

    @property
    def attitude_covariance(self):
        """Return the 3x3 covariance of the world-frame attitude error (rad^2)."""
        return self._P[:3, :3].copy()

    @property
    def turn_rate(self):
        """Return the averaged world-frame yaw rate (rad/s)."""
        return self._turn_rate_average

    def set_heading(self, heading):
        """Rotate the attitude about the vertical so the body x axis points at ``heading``."""
        delta = wrap_angle(heading - self.heading)
        self._inject(np.array([0.0, 0.0, delta]))

    def update_imu(self, t, accel, gyro):
        """
        Propagate with one gyro sample and correct with the accelerometer; return False if skipped.

        ``accel`` is specific force (m/s^2), ``gyro`` rad/s, ``t`` seconds. Samples with
        non-finite values, a zero accelerometer vector or a time that goes backwards are
        skipped and counted in ``rejected_inputs``.
        """
        accel = np.asarray(accel, dtype=float)
        gyro = np.asarray(gyro, dtype=float)
        # One sum is finite exactly when every term is (NaN and inf propagate), and costs a
        # third of two isfinite reductions on this per-sample path.
        if not math.isfinite(float(accel.sum() + gyro.sum()) + t):
            self.rejected_inputs += 1
            return False
        if self._t is not None and t <= self._t:
            self.rejected_inputs += 1
            return False
        accel_norm = math.sqrt(float(accel @ accel))
        if accel_norm < 1e-6:
            self.rejected_inputs += 1
            return False
        if not self._initialized:
            self._initialize(t, accel)
            return True
        dt = min(t - self._t, 0.5)
        self._t = t
        self._propagate(gyro, dt)
        self._average_accel(accel, gyro, dt)
        if self.config.startup_gyro_bias and self._startup_bias_time is None:
            self._track_startup_rest(t, accel, gyro)
        if t >= self._next_accel_correction:
            self._next_accel_correction = t + 1.0 / self.config.correction_rate
            self._correct_tilt()
        return True

    def update_mag(self, t, field, covariance=None):
        """
        Correct the heading with one magnetometer reading (any unit); return True if used.

        A 2D compass passes z = NaN. Readings are ignored before the first IMU sample.
        ``covariance`` (3x3, the reading's unit squared; None = trusted) rules out readings
        too uncertain to give a heading (see the module docstring).
        """
        field = np.asarray(field, dtype=float).reshape(3)
        if not self._initialized or not math.isfinite(t):
            return False
        if not (math.isfinite(field[0]) and math.isfinite(field[1])):
            self.rejected_inputs += 1
            return False
        planar = not math.isfinite(field[2])
        self._planar_stddev = 0.0
        if covariance is not None:
            relative = relative_stddev(field, covariance, self._matrix)
            if planar:
                self._planar_stddev = relative * math.hypot(field[0], field[1])
            if relative > self.config.mag_max_relative_stddev:
                if planar and self._planar_reading_small(self._planar_stddev):
                    # A 2D compass turned so that the field runs along its z sees little
                    # of it: that reading is too noisy, not the calibration untrusted (the
                    # heading forgotten at each gait swing through it came back wrong).
                    self.mag_ill_conditioned += 1
                    return False
                self.mag_untrusted += 1
                self._mag_untrusted_seen = True
                return False
            if self._mag_untrusted_seen:
                # The first trusted reading after untrusted ones: what the heading and the
                # field reference were built from is not the field calibrated readings show.
                self._forget_heading()
        field_bodies = self._complete_planar_field(field) if planar else [field]
        if not field_bodies:
            # No z gives the inclination (noise at a degenerate tilt): no bad input.
            self.mag_ill_conditioned += 1
            return False
        if not all(np.all(np.isfinite(body)) for body in field_bodies):
            self.rejected_inputs += 1
            return False
        # The reading is stamped a little before or after the attitude; turn it by the body's
        # rotation over that gap, or a fast turn shows up as a heading error.
        gap = max(-0.1, min(0.1, t - self._t))
        gap_rotation = rotation_vector_to_quaternion_matrix(self._last_rate * gap)
        field_worlds = [self._matrix @ (gap_rotation @ body) for body in field_bodies]
        field_world = self._planar_root(t, field_bodies, field_worlds) if planar \
            else field_worlds[0]
        if field_world is None:
            return False
        dt = 0.0 if self._mag_t is None else max(0.0, t - self._mag_t)
        self._mag_t = t
        if self._mag_average is None or dt > 1.0:
            self._mag_average = field_world
        else:
            alpha = min(1.0, dt / self.config.mag_time_constant)
            self._mag_average = self._mag_average + alpha * (field_world - self._mag_average)
        if not self._heading_initialized:
            self._initialize_heading(field_world, planar)
            return True
        if t < self._next_mag_correction:
            return False
        self._next_mag_correction = t + 1.0 / self.config.correction_rate
        return self._correct_heading(self._mag_average, planar, dt)

    def _forget_heading(self):
        """Forget the heading and the magnetic reference; the next reading sets them."""
        self._mag_untrusted_seen = False
        self._heading_initialized = False
        self._mag_average = None
        self._mag_reference = None
        self._mag_candidate = None
        self._mag_rejected_for = 0.0
        self._planar_hypotheses = None
        self._planar_t = None
        self._planar_band_entered_t = None
        self._planar_stddev = 0.0

    def _initialize(self, t, accel):
        self._t = t
        self._q = tilt_quaternion_from_accel(accel)
        self._matrix = quaternion_to_matrix(self._q)
        self._accel_average = self._matrix @ accel
        self._gravity_reference = self.config.gravity
        norm = math.sqrt(float(accel @ accel))
        if abs(norm - self.config.gravity) < GRAVITY_ADOPT_FRACTION * self.config.gravity:
            self._gravity_reference = norm
        self._tilt_settled = False
        tilt_var = 0.05 ** 2
        self._P = np.zeros((self._dim, self._dim))
        self._P[:3, :3] = np.diag([tilt_var, tilt_var, math.pi ** 2])
        if self._dim == 6:
            self._P[3:, 3:] = np.eye(3) * self.config.initial_gyro_bias_stddev ** 2
        self._initialized = True

    def _propagate(self, gyro, dt):
        rate = gyro - self._gyro_bias
        self._last_rate = rate
        self._q = quaternion_multiply(self._q, rotation_vector_to_quaternion(rate * dt))
        self._q /= math.sqrt(float(self._q @ self._q))
        self._matrix = quaternion_to_matrix(self._q)
        cfg = self.config
        if self._dim == 3:
            # F = I: the prediction is P + Q, what kalman_predict computes through two
            # matrix products (a sixth of the dead reckoning's time per sample).
            self._P = self._P + _EYE3 * (cfg.gyro_noise ** 2 * dt)
        else:
            F = np.eye(6)
            Q = np.zeros((6, 6))
            Q[:3, :3] = _EYE3 * (cfg.gyro_noise ** 2 * dt)
            F[:3, 3:] = -self._matrix * dt
            Q[3:, 3:] = _EYE3 * (cfg.gyro_bias_walk ** 2 * dt)
            _, self._P = kalman_predict(np.zeros(6), self._P, F=F, Q=Q)
        yaw_rate = self.vertical_of(rate)
        alpha = min(1.0, dt / cfg.accel_time_constant)
        self._turn_rate_average += alpha * (yaw_rate - self._turn_rate_average)

    def _restart_startup_rest(self):
        self._rest_t0 = None
        self._rest_count = 0
        self._rest_gyro_sum = np.zeros(3)
        self._rest_accel_sum = np.zeros(3)

    def _track_startup_rest(self, t, accel, gyro):
        cfg = self.config
        if self._rest_count:
            # Against the window's own mean, not zero: the offset being measured is several
            # deg/s, the noise of one sample a fraction of one. A steady turn looks like an
            # offset to the gyro; the accelerometer sees gravity move in the body (not about
            # the vertical: a steady turn on the spot of startup_rest_s would pass).
            mean_rate = self._rest_gyro_sum / self._rest_count
            mean_accel = self._rest_accel_sum / self._rest_count
            if (float(np.max(np.abs(gyro - mean_rate))) > cfg.startup_rest_rate
                    or float(np.max(np.abs(accel - mean_accel))) > cfg.startup_rest_accel):
                self._restart_startup_rest()
        if not self._rest_count:
            self._rest_t0 = t
        self._rest_count += 1
        self._rest_gyro_sum += gyro
        self._rest_accel_sum += accel
        duration = t - self._rest_t0
        if duration < cfg.startup_rest_s or self._rest_count < 2:
            return
        bias = self._rest_gyro_sum / self._rest_count
        # The window was integrated with the old bias: the board did not turn, so what the
        # filter turned meanwhile is the bias's doing. Level the tilt again from the mean
        # gravity and take the bias's yaw out of the heading.
        yaw_drift = self.vertical_of(bias - self._gyro_bias) * duration
        heading = self.heading - yaw_drift
        mean_accel = self._rest_accel_sum / self._rest_count
        self._q = tilt_quaternion_from_accel(mean_accel)
        self._matrix = quaternion_to_matrix(self._q)
        self.set_heading(heading)
        self._accel_average = self._matrix @ mean_accel
        self._gyro_bias = bias
        self._startup_bias_time = t
        self._restart_startup_rest()

    def _average_accel(self, accel, gyro, dt):
        alpha = min(1.0, dt / self.config.accel_time_constant)
        self._accel_average = self._accel_average + alpha * (self._matrix @ accel
                                                             - self._accel_average)

    def _correct_tilt(self):
        cfg = self.config
        average = self._accel_average
        magnitude = math.sqrt(float(average @ average))
        if abs(self._turn_rate_average) > cfg.accel_max_turn_rate:
            self._reject_tilt()
            return
        # An uncalibrated accelerometer reads g a few % off (scale and offset: 9.3-10.2 m/s^2
        # on the simulated LSM303DLH); a gate around the nominal g would refuse every tilt
        # correction. The reference follows the averaged magnitude slowly instead, so the
        # gate still catches the quick changes of a real acceleration.
        if abs(magnitude - cfg.gravity) < GRAVITY_ADOPT_FRACTION * cfg.gravity:
            alpha = 1.0 / (cfg.correction_rate * cfg.gravity_reference_time_constant)
            self._gravity_reference += min(1.0, alpha) * (magnitude - self._gravity_reference)
        if abs(magnitude - self._gravity_reference) > cfg.accel_gate:
            self.accel_rejections += 1
            return
        direction = average / magnitude
        # R_true = Exp(e) R: the true world vector is up, so up ~ d + e x d and, to first order,
        # (up - d)[:2] = (e_y, -e_x).
        residual = (UP - direction)[:2]
        H = np.zeros((2, self._dim))
        H[0, 1] = 1.0
        H[1, 0] = -1.0
        R = np.eye(2) * cfg.accel_noise ** 2
        # A sideways acceleration barely changes |a| (second order), so the magnitude gate
        # misses it; its tilt 'innovation' is large and sudden, so test that too. A
        # disagreement that persists (a wrong start) is accepted after a few seconds.
        S = H @ self._P @ H.T + R
        distance_sq = float(residual @ np.linalg.solve(S, residual))
        outlier = distance_sq > cfg.accel_innovation_gate ** 2
        if outlier and self._tilt_outliers < cfg.correction_rate * cfg.accel_outlier_patience:
            self._tilt_outliers += 1
            # An outlier is an acceleration and its tail follows, unless the filter is still
            # converging from a disagreement it accepted (a wrong start, a calibration taken
            # upstream): there the gait's ripple about the gate would stall it.
            if self._tilt_recovering:
                self.accel_rejections += 1
            else:
                self._reject_tilt()
            return
        if outlier:
            self._tilt_recovering = True
            self._tilt_hold_until = -math.inf
            self._tilt_agreement = 0
        elif self._t < self._tilt_hold_until:
            self.accel_rejections += 1
            return
        else:
            self._tilt_agreement += 1
            if self._tilt_agreement >= cfg.correction_rate * cfg.accel_time_constant:
                self._tilt_recovering = False
        self._tilt_outliers = 0
        error, self._P = kalman_update(np.zeros(self._dim), self._P, residual, R, H)
        self._inject(error)
        self.accel_updates += 1

    def _reject_tilt(self):
        # What made this average unusable is still in the next ones (see accel_hold).
        self.accel_rejections += 1
        self._tilt_hold_until = self._t + self.config.accel_hold

    def _expected_north_angle(self):
        return magnetic_north_angle(self.config.declination)

    def _initialize_heading(self, field_world, planar):
        angle = heading_of_field(field_world)
        self._inject(np.array([0.0, 0.0, wrap_angle(self._expected_north_angle() - angle)]))
        self._P[:, 2] = 0.0
        self._P[2, :] = 0.0
        self._P[2, 2] = self.config.mag_heading_noise ** 2
        self._mag_average = None
        self._heading_initialized = True

    def _correct_heading(self, field_world, planar, dt):
        cfg = self.config
        magnitude = math.sqrt(float(field_world @ field_world))
        horizontal = math.hypot(field_world[0], field_world[1])
        if magnitude <= 0.0 or horizontal <= 1e-3 * magnitude:
            self.mag_rejections += 1
            return False
        inclination = math.atan2(-field_world[2], horizontal)
        if not self._mag_is_undisturbed(magnitude, inclination, planar, dt):
            self.mag_rejections += 1
            return False
        residual = wrap_angle(self._expected_north_angle()
                              - heading_of_field(field_world))
        H = np.zeros((1, self._dim))
        H[0, 2] = 1.0
        R = np.array([[cfg.mag_heading_noise ** 2]])
        error, self._P = kalman_update(np.zeros(self._dim), self._P, np.array([residual]), R, H)
        self._inject(error)
        self.mag_updates += 1
        return True

    def _mag_is_undisturbed(self, magnitude, inclination, planar, dt):
        cfg = self.config
        if self._mag_reference is None or not self._tilt_settled_since_start():
            # A reference taken through the start's tilt, still off by degrees (a start in
            # mid-gait: 4-9 deg), held every later reading out as disturbed for
            # mag_recovery_s, and the heading kept the start's 10 deg error for 12 s.
            self._mag_reference = np.array([magnitude, inclination])
            return True
        ref_magnitude, ref_inclination = self._mag_reference
        magnitude_ok = abs(magnitude - ref_magnitude) <= cfg.mag_magnitude_gate * ref_magnitude
        # A completed 2D reading has the assumed inclination by construction.
        inclination_ok = planar or abs(inclination - ref_inclination) <= cfg.mag_inclination_gate
        reading = np.array([magnitude, inclination])
        step = max(dt, 1.0 / cfg.correction_rate)
        if magnitude_ok and inclination_ok:
            # Follow slow, genuine changes (temperature, walking into another building).
            alpha = min(1.0, step / cfg.mag_reference_time_constant)
            self._mag_reference += alpha * (reading - self._mag_reference)
            self._mag_rejected_for = 0.0
            self._mag_candidate = None
            return True
        # A field that stays different but steady is the new normal (a calibration that
        # changed upstream, a new building), not a passing magnet: after mag_recovery_s of
        # consistent readings it becomes the reference, as Fusion's recovery trigger does.
        if self._mag_candidate is None or not self._close_to(reading, self._mag_candidate,
                                                             planar):
            self._mag_candidate = reading
            self._mag_rejected_for = 0.0
            return False
        self._mag_candidate += 0.2 * (reading - self._mag_candidate)
        self._mag_rejected_for += step
        if self._mag_rejected_for >= cfg.mag_recovery_s:
            self._mag_reference = self._mag_candidate.copy()
            self._mag_rejected_for = 0.0
            self._mag_candidate = None
            self.mag_recoveries += 1
            return True
        return False

    def _tilt_settled_since_start(self):
        # Once: later the tilt's variance grows in every long turn (its corrections wait),
        # and the disturbance gate must hold through those.
        if not self._tilt_settled:
            self._tilt_settled = float(self._P[0, 0] + self._P[1, 1]) <= TILT_SETTLED_VARIANCE
        return self._tilt_settled

    def _close_to(self, reading, reference, planar):
        cfg = self.config
        magnitude_ok = abs(reading[0] - reference[0]) <= cfg.mag_magnitude_gate * reference[0]
        return magnitude_ok and (planar or abs(reading[1] - reference[1])
                                 <= cfg.mag_inclination_gate)

    def _complete_planar_field(self, field, matrix=None):
        """
        Return the body fields of a 2D compass with z chosen to match the inclination.

        One or two (smallest z first); none when no z gives that inclination. ``matrix``:
        the attitude to complete it with (the filter's by default).
        """
        if matrix is None:
            matrix = self._matrix
        mx, my = field[0], field[1]
        c = matrix[2, 0] * mx + matrix[2, 1] * my
        s = matrix[2, 2]
        tan_sq = math.tan(self.config.planar_mag_inclination) ** 2
        horizontal_sq = mx * mx + my * my
        # World vertical component (c + s*z) must equal -tan(I) * horizontal magnitude:
        # (c + s z)^2 (1 + T) = T (mx^2 + my^2 + z^2), a quadratic in z.
        a = (1.0 + tan_sq) * s * s - tan_sq
        b = 2.0 * c * s * (1.0 + tan_sq)
        k = (1.0 + tan_sq) * c * c - tan_sq * horizontal_sq
        if abs(a) < 1e-12:
            roots = [-k / b] if abs(b) > 1e-12 else []
        else:
            disc = b * b - 4.0 * a * k
            if disc < 0.0:
                return []
            root = math.sqrt(disc)
            roots = [(-b + root) / (2.0 * a), (-b - root) / (2.0 * a)]
        sign = -1.0 if self.config.planar_mag_inclination >= 0.0 else 1.0
        candidates = sorted((z for z in roots if sign * (c + s * z) >= -1e-12), key=abs)
        return [np.array([mx, my, z]) for z in candidates]

    def _planar_reading_small(self, stddev):
        """Return True if a 2D reading's 1-sigma ``stddev`` would be trusted on a level board."""
        if self._mag_reference is None:
            return False
        # What a level 2D compass sees is the horizontal part of the reference field.
        level = self._mag_reference[0] * math.cos(self.config.planar_mag_inclination)
        return stddev <= self.config.mag_max_relative_stddev * level

    def _planar_tilt_gain(self, field_body):
        """Return how many times a tilt error moves the heading of a completed 2D reading."""
        heading = heading_of_field(self._matrix @ field_body)
        gain = 0.0
        for rotation in _PLANAR_GAIN_ROTATIONS:
            tilted = rotation @ self._matrix
            candidates = self._complete_planar_field(field_body, tilted)
            if not candidates:
                return math.inf
            nearest = min(candidates, key=lambda candidate: abs(candidate[2] - field_body[2]))
            gain = max(gain, abs(wrap_angle(heading_of_field(tilted @ nearest) - heading)))
        return gain / PLANAR_GAIN_STEP

    def _planar_well_conditioned(self, t, field_bodies):
        limit = max(PLANAR_MAX_TILT_GAIN,
                    2.0 * abs(math.tan(self.config.planar_mag_inclination)))
        boundary = math.pi / 2 - abs(self.config.planar_mag_inclination)
        tilt = math.acos(max(-1.0, min(1.0, float(self._matrix[2, 2]))))
        in_band = abs(tilt - boundary) <= PLANAR_BOUNDARY_BAND
        if not in_band:
            self._planar_band_entered_t = None
        elif self._planar_band_entered_t is None or t < self._planar_band_entered_t:
            self._planar_band_entered_t = t
        if tilt < boundary - PLANAR_BOUNDARY_BAND:
            # Short of the band the gain stays below the limit (at most 4.7 against 6 for
            # 67.8 deg of inclination, 5.2 against 7.5 for 75): not worth its two solves.
            return True
        if (not in_band or self._planar_band_usable(t, field_bodies[0])) and all(
                self._planar_tilt_gain(body) <= limit for body in field_bodies):
            return True
        self.mag_ill_conditioned += 1
        return False

    def _planar_band_usable(self, t, field_body):
        # Only for a board held in the band, not one swaying through it (the readings
        # outside set that one's heading), and a reading well above its noise.
        return (t - self._planar_band_entered_t >= PLANAR_BAND_HOLD_S
                and math.hypot(field_body[0], field_body[1])
                >= PLANAR_BAND_MIN_SNR * self._planar_stddev)

    @property
    def planar_heading_ambiguous(self):
        """Return True while a tilted 2D compass leaves two headings and none is set yet."""
        return self._planar_hypotheses is not None and not self._heading_initialized

    def _planar_root(self, t, field_bodies, field_worlds):
        """
        Return the world field of the 2D compass's true z root, or None while undecided.

        With the heading known, the root that agrees with it. Before, two roots that give
        headings far apart wait until the body's turns leave one of them standing: one
        reading cannot tell them apart (a static sweep at 30 deg of tilt took 17 of 72 start
        headings about 180 deg off). An ill-conditioned root is not used.
        """
        if len(field_worlds) == 1:
            # One root: nothing is ambiguous at this tilt (any more).
            self._planar_hypotheses = None
            return field_worlds[0] if self._planar_well_conditioned(t, field_bodies) else None
        corrections = [wrap_angle(self._expected_north_angle() - heading_of_field(world))
                       for world in field_worlds]
        if self._heading_initialized:
            chosen = 0 if abs(corrections[0]) <= abs(corrections[1]) else 1
            return field_worlds[chosen] \
                if self._planar_well_conditioned(t, field_bodies[chosen:chosen + 1]) else None
        if not self._planar_well_conditioned(t, field_bodies):
            return None
        if abs(wrap_angle(corrections[0] - corrections[1])) < PLANAR_ROOTS_APART:
            self._planar_hypotheses = None
            return field_worlds[0]
        chosen = self._surviving_root(t, corrections)
        return None if chosen is None else field_worlds[chosen]

    def _surviving_root(self, t, corrections):
        """Follow each root's heading hypothesis; return the index of the one left, or None."""
        hypotheses = self._planar_hypotheses
        if hypotheses is None:
            self._planar_hypotheses = [[correction, 0.0] for correction in corrections]
            self._planar_t = t
            return None
        dt = min(max(t - self._planar_t, 0.0), PLANAR_ROOT_STEP_S)
        self._planar_t = t
        alpha = min(1.0, dt / PLANAR_ROOT_TIME_CONSTANT_S)
        matched = {}
        for index, hypothesis in enumerate(hypotheses):
            misses = [abs(wrap_angle(correction - hypothesis[0])) for correction in corrections]
            nearest = 0 if misses[0] <= misses[1] else 1
            if misses[nearest] <= PLANAR_ROOT_GATE:
                hypothesis[0] = wrap_angle(
                    hypothesis[0] + alpha * wrap_angle(corrections[nearest] - hypothesis[0]))
                hypothesis[1] = 0.0
                matched[index] = nearest
            else:
                hypothesis[1] += dt
        survivors = [index for index, hypothesis in enumerate(hypotheses)
                     if hypothesis[1] < PLANAR_ROOT_MISS_S]
        if len(matched) == 2 and matched[0] == matched[1]:
            # Both follow the same root (they began within the gate of each other): one.
            root = corrections[matched[0]]
            survivors = [0 if abs(wrap_angle(root - hypotheses[0][0]))
                         <= abs(wrap_angle(root - hypotheses[1][0])) else 1]
        if not survivors:
            # Neither stayed (a disturbance, a jolt): start again from this reading.
            self._planar_hypotheses = [[correction, 0.0] for correction in corrections]
            return None
        if len(survivors) == 1 and survivors[0] in matched:
            self._planar_hypotheses = None
            return matched[survivors[0]]
        self._planar_hypotheses = [hypotheses[index] for index in survivors]
        return None

    def _inject(self, error):
        rotation = rotation_vector_to_quaternion(error[:3])
        self._q = quaternion_multiply(rotation, self._q)
        self._q /= math.sqrt(float(self._q @ self._q))
        self._matrix = quaternion_to_matrix(self._q)
        if self._dim == 6 and len(error) == 6:
            self._gyro_bias = self._gyro_bias + error[3:]
