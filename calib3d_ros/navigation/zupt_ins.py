"""
Zero-velocity-aided inertial navigation for a foot-mounted IMU.

A strapdown mechanisation in the ENU frame (position, velocity, attitude) with an error-state
Kalman filter (filterpy's ``predict`` / ``update``) on 15 states: position, velocity, attitude,
accelerometer bias and gyro bias errors (9 states with ``estimate_biases`` off). Every time
the foot is flat on the ground (stance), detected by the SHOE generalised likelihood ratio
test of Skog et al. (2010), a zero-velocity pseudo-measurement (ZUPT) corrects velocity and,
through the correlations the filter has built, position, tilt and the biases. The vertical
accelerometer bias is what the stance phases observe best: without it the height drifts a few
millimetres per step. Process noise is given as noise densities, so one setting serves any
sample rate.

Two guards keep the stance updates from turning foot motion into height (issue 6). Most of
the x-io walks' height error (+0.37 m on the 24.6 m short walk, +0.59 m on the long one) came
from the first ZUPT of each stance, not from the swing. (1) The SHOE detector (its threshold
amounts to about 17 deg/s) fires at heel strike, 40-115 ms before the foot is still, while the
IMU still descends at 0.005-0.02 m/s; the filter took that real motion for drift and moved the
height by its position-velocity gain (about 0.4 s): about +1.3 cm a stride. No stance is
declared until ``impact_holdoff`` after the last sample whose linear acceleration (world
frame, gravity removed) exceeds ``impact_accel_threshold``: the x-io authors' own motion
criterion (3 m/s^2, 0.1 s margin), and whose specific force's size is off gravity's by
``IMPACT_FORCE_DEVIATION`` (so that a tilt error, which leaks gravity into the former, does
not hold every stance off). (2) The first ZUPT of a stance also meets a horizontal
velocity residual of 0.03-0.11 m/s (mostly lateral, the same sign on all four walks: the foot
rolls and settles at contact), and the gain from it to the height, which the filter builds
from pitch and roll error times the forward motion of the swing, moved the height by +0.10 m
on the x-io short walk and by -0.08..-0.10 m on the OpenShoe walks. Unless
``height_from_horizontal_zupt``, that gain is set to zero (a suboptimal gain, so the covariance
takes the Joseph form); tilt, horizontal position and the biases still learn from the
horizontal residual, and the height from the vertical one. Closed-loop error % (3D /
horizontal), x-io short, x-io long, OpenShoe _2, _30: neither 1.52/0.31, 1.02/0.22, 0.30/0.12,
0.45/0.26; (2) alone 1.05/0.31, 0.87/0.22, 0.22/0.12, 0.43/0.26; (1) alone 1.03/0.12,
0.72/0.31, 0.63/0.10, 0.71/0.22; both 0.56/0.12, 0.56/0.31, 0.52/0.10, 0.67/0.22. The hold-off
costs the OpenShoe walks height: their heel-strike updates had hidden a downward drift of the
swing itself (about -8 mm a stride, not explained by accelerometer or gyro scale factors, a
gyro-accelerometer delay or the sample times, all tried).

Yaw is not observable from zero-velocity updates; it drifts with the residual gyro bias, and
on a closed walk the loop error follows the bias error closely (0.1 deg/s over a one-minute
walk is about 1 % of the distance). Whenever the foot stands still, not just flat for a
stride's stance, a zero angular rate update (ZARU) measures the bias directly: the mean rate of
each ``standstill_window`` block in which the rate varies by less than ``standstill_gyro_rms``
(and that the filter's chi-square gate accepts) is a bias measurement with the uncertainty
``zaru_noise`` (a standing person's foot sways: 0.2 s means scatter by about 0.1 deg/s on the
x-io and OpenShoe walks, far more than white gyro noise predicts). So the whole rest before a
walk, and every stop, refines the bias, not just the alignment's first second: on the x-io
walks that second holds a settling motion and the bias from it was 0.3-0.5 deg/s off.

The first ``alignment_duration`` at rest (if there is one) gives the initial gyro bias, the
local gravity magnitude and the tilt; a magnetometer reading during that time, if any, sets
the absolute heading. Without one (no magnetometer, or none trusted yet: the calibration node
has not calibrated it) the frame's x axis starts as the board's initial forward direction,
and the first stance with LATE_HEADING_READINGS trusted readings that agree within
LATE_HEADING_SPREAD sets the heading then: the whole state (position, velocity, attitude and
their covariance) turns about the start into ENU, as the PDR track does. After that,
readings are ignored: the field near a floor is rarely clean, and yaw is the gyro's.
Everything is causal: the estimate at a sample uses no later sample.
"""
from collections import deque
from dataclasses import dataclass
import math

from calib3d_ros.navigation.orientation_filter import (
    heading_of_field, magnetic_north_angle, OrientationFilterConfig, quaternion_multiply,
    quaternion_to_matrix, relative_stddev, rotation_vector_to_quaternion, skew,
    STANDARD_GRAVITY, tilt_quaternion_from_accel, wrap_angle)
from filterpy.kalman import predict as kalman_predict, update as kalman_update
import numpy as np
from scipy.spatial.transform import Rotation


# A heading found after the alignment comes from this many trusted readings of one stance,
# agreeing within this spread (rad): a foot on the floor meets rebar and furniture legs.
LATE_HEADING_READINGS = 5
LATE_HEADING_SPREAD = math.radians(3.0)


class ZuptError(ValueError):
    """A configuration the zero-velocity INS cannot use."""


# (m/s^2) How far the size of the specific force must be from gravity for a sample to count
# as an impact (see _propagate); a foot at rest reads gravity to the accelerometer's noise.
IMPACT_FORCE_DEVIATION = 0.5


def _heading_variance(field_world, relative):
    """Return the variance (rad^2) of one reading's heading from its ``relative_stddev``."""
    horizontal = math.hypot(float(field_world[0]), float(field_world[1]))
    if not horizontal > 0.0:
        return math.inf
    return (relative * math.sqrt(float(field_world @ field_world)) / horizontal) ** 2


def _mean_heading_variance(deviations, variances):
    """
    Return the variance of the mean heading of readings (deviations from it, rad).

    A calibration's error is the same in every reading of one stance: the readings' own
    variance does not average down, only their scatter does. At least the alignment's
    1e-6 rad^2 (a trusted reading, no covariance).
    """
    deviations = np.asarray(deviations, dtype=float)
    scatter = float(np.mean(deviations ** 2)) / max(deviations.size, 1)
    return max(float(np.mean(variances)) + scatter, 1e-6)


@dataclass
class ZuptConfig:
    """
    Noise figures and stance detector settings (SI units).

    ``accel_noise_density`` (m/s^2/sqrt(Hz)) and ``gyro_noise_density`` (rad/s/sqrt(Hz)) are
    the process noise of the velocity and attitude (the former per-sample 1.0 m/s^2 and
    0.0087 rad/s at 400 Hz). They exceed the white noise of the walks' IMUs at rest (x-io
    NGIMU 0.0013 m/s^2/sqrt(Hz) and 1e-4 rad/s/sqrt(Hz), about 40 and 4 times) because they
    also stand for what the model lacks during a swing: scale and axis errors, sensor timing,
    bandwidth at heel strike. The detector follows Skog et al.:
    statistic over ``detector_window`` samples with the sensor noise ``detector_accel_stddev``
    / ``detector_gyro_stddev``, stance when below ``detector_threshold``.

    ``gyro_bias_stddev`` is the prior uncertainty of the gyro bias when the INS does not start
    at rest (a calibrated MEMS gyro); after an alignment at rest the alignment's own accuracy is
    used instead (``zaru_noise`` scaled by the number of ``standstill_window`` blocks it
    spans). ``zaru`` enables the zero angular rate update at standstill (needs the bias states);
    ``standstill_gate`` is the chi-square (3 degrees of freedom) bound on a block's mean rate
    against the bias estimate: 11.34 is the 99 % point, it keeps the slow rotation of a foot
    about to move from being learnt as bias. Still blocks that the gate rejects but that agree
    with each other restart the bias once they outweigh the estimate (``bias_restarts``): the
    alignment itself may have held a slow motion. ``standstill_gyro_rms`` is the largest RMS
    spread of the rate within a block at standstill (walking stances rotate at about 10 deg/s,
    the gyro noise of the walks' IMUs is 0.2-0.6 deg/s).

    ``impact_accel_threshold`` (m/s^2) and ``impact_holdoff`` (s, 0 = off): no stance until
    the hold-off has passed since the linear acceleration last exceeded the threshold (heel
    strike). ``height_from_horizontal_zupt`` lets a ZUPT's horizontal residual correct the
    height (off: see the module docstring). ``mag_max_relative_stddev``: a magnetometer
    reading whose covariance puts its horizontal 1-sigma above this fraction of the field
    gives no heading (the dead reckoning's ``filter.mag_max_relative_stddev``, as in PDR).
    """

    accel_noise_density: float = 0.05
    gyro_noise_density: float = 4.4e-4
    zupt_noise: float = 0.01
    detector_window: int = 3
    detector_threshold: float = 3.0e4
    detector_accel_stddev: float = 0.01
    detector_gyro_stddev: float = 0.1 * math.pi / 180.0
    estimate_biases: bool = True
    accel_bias_stddev: float = 0.05
    accel_bias_walk: float = 1e-4
    gyro_bias_stddev: float = math.radians(0.2)
    gyro_bias_walk: float = 1e-6
    zaru: bool = True
    zaru_noise: float = math.radians(0.1)
    standstill_window: float = 0.2
    standstill_gyro_rms: float = math.radians(1.0)
    standstill_gate: float = 11.34
    alignment_duration: float = 1.0
    alignment_max_accel_stddev: float = 0.1
    gravity: float = STANDARD_GRAVITY
    declination: float = 0.0
    impact_accel_threshold: float = 3.0
    impact_holdoff: float = 0.1
    height_from_horizontal_zupt: bool = False
    mag_max_relative_stddev: float = OrientationFilterConfig.mag_max_relative_stddev

    def validate(self):
        """Raise ZuptError when a value is out of range."""
        for name in ('accel_bias_stddev', 'accel_bias_walk', 'gyro_bias_stddev',
                     'gyro_bias_walk', 'impact_holdoff', 'mag_max_relative_stddev'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ZuptError(f'{name} must be finite and >= 0, not {value}')
        for name in ('accel_noise_density', 'gyro_noise_density', 'zupt_noise',
                     'detector_threshold', 'detector_accel_stddev', 'detector_gyro_stddev',
                     'gravity', 'alignment_max_accel_stddev', 'zaru_noise', 'standstill_window',
                     'standstill_gyro_rms', 'standstill_gate', 'impact_accel_threshold'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ZuptError(f'{name} must be finite and > 0, not {value}')
        if int(self.detector_window) < 1:
            raise ZuptError('detector_window must be at least 1 sample')
        if not (math.isfinite(self.alignment_duration) and self.alignment_duration >= 0.0):
            raise ZuptError('alignment_duration must be finite and >= 0')
        if not math.isfinite(self.declination):
            raise ZuptError('declination must be finite')


def shoe_statistic(accel, gyro, gravity, accel_stddev, gyro_stddev):
    """
    Return the SHOE test statistic of a window of samples (small = foot at rest).

    ``accel`` and ``gyro`` are (W, 3) arrays in m/s^2 and rad/s.
    """
    accel = np.asarray(accel, dtype=float)
    gyro = np.asarray(gyro, dtype=float)
    mean = accel.mean(axis=0)
    direction = mean / np.linalg.norm(mean)
    accel_term = np.sum((accel - gravity * direction) ** 2) / accel_stddev ** 2
    gyro_term = np.sum(gyro ** 2) / gyro_stddev ** 2
    return float(accel_term + gyro_term) / accel.shape[0]


class ZuptIns:
    """
    Foot-mounted strapdown INS with zero-velocity updates; feed samples in time order.

    Outputs: ``position`` and ``velocity`` (ENU, m and m/s, origin at the start),
    ``orientation`` (body to ENU), ``position_covariance``, ``stance``, ``standstill``,
    ``step_count`` (stance phases after motion), ``distance_travelled`` (horizontal path
    length) and the counters ``zupt_updates``, ``zaru_updates`` (accepted standstill blocks),
    ``bias_restarts`` and ``rejected_inputs``.
    """

    def __init__(self, config=None):
        """Create an INS waiting for its alignment at rest."""
        self.config = config or ZuptConfig()
        self.config.validate()
        self.reset()

    def reset(self):
        """Forget the state and start a new alignment."""
        self._t = None
        self._aligned = False
        self._alignment_accel = []
        self._alignment_gyro = []
        self._alignment_t = []
        self._alignment_start = None
        self._pending_mag = []
        self._stance_mag_headings = []
        self._heading_from_mag = False
        # The yaw (rad) the state was turned by when the heading became known; None before.
        self.track_rotation = None
        self._gravity = self.config.gravity
        self._gyro_bias = np.zeros(3)
        self._accel_bias = np.zeros(3)
        self._previous_force_world = None
        self._previous_accel = None
        self._previous_gyro = None
        self._dim = 15 if self.config.estimate_biases else 9
        self._q = np.array([0.0, 0.0, 0.0, 1.0])
        self._matrix = np.eye(3)
        self._p = np.zeros(3)
        self._v = np.zeros(3)
        self._P = np.zeros((self._dim, self._dim))
        window = int(self.config.detector_window)
        self._window_accel = deque(maxlen=window)
        self._window_gyro = deque(maxlen=window)
        self._still_t = deque()
        self._still_gyro = deque()
        self._standstill = False
        self._rejected_blocks = []
        self.zaru_updates = 0
        self.bias_restarts = 0
        self._stance = True
        self._moved_since_stance = False
        self.step_count = 0
        self.distance_travelled = 0.0
        self.zupt_updates = 0
        self.rejected_inputs = 0
        self._last_stance_position = np.zeros(3)
        self._last_impact = -math.inf

    @property
    def aligned(self):
        """Return True once the initial alignment is done and navigation runs."""
        return self._aligned

    @property
    def heading_from_magnetometer(self):
        """Return True when a trusted magnetometer reading set the heading at the alignment."""
        return self._heading_from_mag

    @property
    def position(self):
        """Return the ENU position in metres relative to the start."""
        return self._p.copy()

    @property
    def velocity(self):
        """Return the ENU velocity in m/s."""
        return self._v.copy()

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

    @property
    def position_covariance(self):
        """Return the 3x3 position covariance (m^2)."""
        return self._P[:3, :3].copy()

    @property
    def velocity_covariance(self):
        """Return the 3x3 velocity covariance (m^2/s^2)."""
        return self._P[3:6, 3:6].copy()

    @property
    def attitude_covariance(self):
        """Return the 3x3 world-frame attitude error covariance (rad^2)."""
        return self._P[6:9, 6:9].copy()

    @property
    def stance(self):
        """Return True while the detector says the foot is at rest."""
        return self._stance

    @property
    def standstill(self):
        """Return True while the foot stands still (the last ZARU block was accepted)."""
        return self._standstill

    @property
    def gyro_bias(self):
        """Return the gyro bias: the alignment's at rest plus the filter's estimate (rad/s)."""
        return self._gyro_bias.copy()

    @property
    def accel_bias(self):
        """Return the accelerometer bias the filter estimated (body frame, m/s^2)."""
        return self._accel_bias.copy()

    @property
    def gravity(self):
        """Return the gravity magnitude used (measured during the alignment if at rest)."""
        return self._gravity

    def update_mag(self, t, field, covariance=None):
        """
        Use a 3D magnetometer reading (any unit) for the heading, once.

        A reading too uncertain for a heading (``covariance``, see orientation_filter) is not used,
        nor is a 2D compass's (z NaN): at stance the foot's tilt of a few degrees would turn
        its heading by ten or more.
        """
        field = np.asarray(field, dtype=float).reshape(3)
        if self._heading_from_mag or not np.all(np.isfinite(field)):
            return False
        relative = 0.0 if covariance is None else relative_stddev(field, covariance)
        if relative > self.config.mag_max_relative_stddev:
            return False
        if not self._aligned:
            self._pending_mag.append((field, relative))
            return True
        if not self._stance:
            return False
        field_world = self._matrix @ field
        self._stance_mag_headings.append((heading_of_field(field_world),
                                          _heading_variance(field_world, relative)))
        if len(self._stance_mag_headings) < LATE_HEADING_READINGS:
            return True
        headings = np.array([heading for heading, _ in self._stance_mag_headings])
        mean = math.atan2(float(np.sin(headings).mean()), float(np.cos(headings).mean()))
        if float(np.max(np.abs(wrap_angle(headings - mean)))) > LATE_HEADING_SPREAD:
            self._stance_mag_headings = []
            return False
        self._take_heading(mean, _mean_heading_variance(
            wrap_angle(headings - mean), [variance for _, variance in self._stance_mag_headings]))
        return True

    def _take_heading(self, field_angle, variance=None):
        """
        Turn the state so the horizontal field at ``field_angle`` (ENU) is magnetic north.

        ``variance`` (rad^2), the heading's, becomes the yaw error's: the magnetometer alone
        sets it now (before, the alignment's 1e-6 rad^2 stayed, whatever the readings'
        covariance said: 0.11 deg published for a heading 3 deg off).
        """
        self._turn_about_vertical(wrap_angle(magnetic_north_angle(self.config.declination)
                                             - field_angle))
        self._heading_from_mag = True
        if variance is not None:
            # The track so far turns with the heading: its position and velocity errors take
            # the heading's, along up x p and up x v.
            lever = np.zeros(self._dim)
            lever[0:3] = (-self._p[1], self._p[0], 0.0)
            lever[3:6] = (-self._v[1], self._v[0], 0.0)
            lever[8] = 1.0
            self._P[8, :] = 0.0
            self._P[:, 8] = 0.0
            self._P += variance * np.outer(lever, lever)

    def _turn_about_vertical(self, angle):
        """Turn the navigation state about the start's vertical by ``angle`` (rad)."""
        self.track_rotation = angle
        yaw = rotation_vector_to_quaternion([0.0, 0.0, angle])
        turn = quaternion_to_matrix(yaw)
        self._q = quaternion_multiply(yaw, self._q)
        self._matrix = quaternion_to_matrix(self._q)
        self._p = turn @ self._p
        self._v = turn @ self._v
        self._last_stance_position = turn @ self._last_stance_position
        if self._previous_force_world is not None:
            self._previous_force_world = turn @ self._previous_force_world
        # Position, velocity and attitude errors are world-frame vectors; the biases are the
        # body's and stay.
        frame = np.eye(self._dim)
        for block in (slice(0, 3), slice(3, 6), slice(6, 9)):
            frame[block, block] = turn
        self._P = frame @ self._P @ frame.T

    def update_imu(self, t, accel, gyro):
        """
        Process one sample (specific force m/s^2, rate rad/s); return False if it was skipped.

        Non-finite samples and times that do not increase are skipped and counted.
        """
        accel = np.asarray(accel, dtype=float)
        gyro = np.asarray(gyro, dtype=float)
        if not (math.isfinite(t) and np.all(np.isfinite(accel)) and np.all(np.isfinite(gyro))):
            self.rejected_inputs += 1
            return False
        if self._t is not None and t <= self._t:
            self.rejected_inputs += 1
            return False
        if float(accel @ accel) < 1e-12:
            self.rejected_inputs += 1
            return False
        dt = 0.0 if self._t is None else min(t - self._t, 0.5)
        self._t = t
        if not self._aligned:
            self._collect_alignment(t, accel, gyro)
            return True
        self._window_accel.append(accel)
        self._window_gyro.append(gyro)
        self._propagate(accel, gyro, dt)
        stance = self._detect_stance()
        self._standstill = self._detect_standstill(t, gyro, stance)
        if stance:
            self._zero_velocity_update()
            if self._moved_since_stance:
                self.step_count += 1
                self._moved_since_stance = False
            self._last_stance_position = self._p.copy()
        elif self._stance:
            self._moved_since_stance = True
            self._stance_mag_headings = []
        self._stance = stance
        return True

    def _collect_alignment(self, t, accel, gyro):
        if self._alignment_start is None:
            self._alignment_start = t
        self._alignment_accel.append(accel)
        self._alignment_gyro.append(gyro)
        self._alignment_t.append(t)
        if t - self._alignment_start >= self.config.alignment_duration:
            self._align()

    def _align(self):
        cfg = self.config
        accel = np.array(self._alignment_accel)
        gyro = np.array(self._alignment_gyro)
        mean_accel = accel.mean(axis=0)
        at_rest = (len(accel) >= 2
                   and float(np.max(np.std(accel, axis=0))) <= cfg.alignment_max_accel_stddev)
        if at_rest:
            # The rest period is the best gravity and gyro-bias reference this walk will get.
            self._gravity = float(np.linalg.norm(mean_accel))
            self._gyro_bias = gyro.mean(axis=0)
        self._q = tilt_quaternion_from_accel(mean_accel)
        self._matrix = quaternion_to_matrix(self._q)
        yaw_variance = 1e-6
        if self._pending_mag:
            fields = np.array([field for field, _ in self._pending_mag])
            field_world = self._matrix @ fields.mean(axis=0)
            heading = heading_of_field(field_world)
            worlds = fields @ self._matrix.T
            yaw_variance = _mean_heading_variance(
                wrap_angle(np.arctan2(worlds[:, 1], worlds[:, 0]) - heading),
                [_heading_variance(world, relative) for world, (_, relative)
                 in zip(worlds, self._pending_mag)])
            self._take_heading(heading)
        variances = [1e-8] * 3 + [1e-6] * 3 + [1e-4, 1e-4, yaw_variance]
        if self._dim == 15:
            gyro_bias_var = cfg.gyro_bias_stddev ** 2
            if at_rest:
                # As good as the standstill blocks the alignment spans, so that the ZARU blocks
                # that follow refine it with their proper weight.
                duration = max(self._alignment_t[-1] - self._alignment_t[0],
                               cfg.standstill_window)
                gyro_bias_var = cfg.zaru_noise ** 2 * cfg.standstill_window / duration
            variances += [cfg.accel_bias_stddev ** 2] * 3 + [gyro_bias_var] * 3
        self._P = np.diag(variances)
        self._aligned = True
        self._alignment_accel = []
        self._alignment_gyro = []
        self._alignment_t = []

    def _propagate(self, accel, gyro, dt):
        cfg = self.config
        # The mean rate over the interval: with the end-point rate a foot's swing (10 rad/s
        # and more) leaves a 2-3 degree tilt error, gravity leaks into the height.
        previous_gyro = gyro if self._previous_gyro is None else self._previous_gyro
        self._previous_gyro = gyro
        rate = 0.5 * (gyro + previous_gyro) - self._gyro_bias
        self._q = quaternion_multiply(self._q, rotation_vector_to_quaternion(rate * dt))
        self._q /= math.sqrt(float(self._q @ self._q))
        self._matrix = quaternion_to_matrix(self._q)
        force_world = self._matrix @ (accel - self._accel_bias)
        # Trapezoid over the interval: a foot pitches at several rad/s, and the specific force
        # of one end rotated with the attitude of one end biases the height by centimetres a
        # step.
        if self._previous_force_world is None:
            self._previous_force_world = force_world
        mean_force = 0.5 * (force_world + self._previous_force_world)
        self._previous_force_world = force_world
        previous_accel = accel if self._previous_accel is None else self._previous_accel
        self._previous_accel = accel
        acceleration = mean_force - np.array([0.0, 0.0, self._gravity])
        # An impact also needs the specific force's size off gravity's: a tilt error of 16
        # deg or more leaks 3 m/s^2 of gravity into the acceleration of a foot at rest, and
        # every sample then counted as a heel strike: no stance ever came to level the INS
        # again (a start in mid-stride went 4.7 km off on a 64 m loop, a gyro clipped at
        # 250 deg/s 19 km). The real walks' errors stay within 0.01 % of the distance.
        if float(acceleration @ acceleration) > cfg.impact_accel_threshold ** 2:
            # The readings' own size over the same interval (the bias states take up a tilt
            # error too), formed only where the first test passes.
            reading = 0.5 * (accel + previous_accel)
            if abs(math.sqrt(float(reading @ reading)) - self._gravity) > IMPACT_FORCE_DEVIATION:
                self._last_impact = self._t
        previous = self._p.copy()
        self._p = self._p + self._v * dt + 0.5 * acceleration * dt * dt
        self._v = self._v + acceleration * dt
        self.distance_travelled += math.hypot(self._p[0] - previous[0], self._p[1] - previous[1])
        n = self._dim
        F = np.eye(n)
        F[0:3, 3:6] = np.eye(3) * dt
        F[3:6, 6:9] = -skew(force_world) * dt
        Q = np.zeros((n, n))
        Q[3:6, 3:6] = np.eye(3) * cfg.accel_noise_density ** 2 * dt
        Q[6:9, 6:9] = np.eye(3) * cfg.gyro_noise_density ** 2 * dt
        if n == 15:
            F[3:6, 9:12] = -self._matrix * dt
            F[6:9, 12:15] = -self._matrix * dt
            Q[9:12, 9:12] = np.eye(3) * cfg.accel_bias_walk ** 2 * dt
            Q[12:15, 12:15] = np.eye(3) * cfg.gyro_bias_walk ** 2 * dt
        _, self._P = kalman_predict(np.zeros(n), self._P, F=F, Q=Q)

    def _detect_stance(self):
        if len(self._window_accel) < self._window_accel.maxlen:
            return False
        cfg = self.config
        statistic = shoe_statistic(self._window_accel, np.array(self._window_gyro)
                                   - self._gyro_bias, self._gravity,
                                   cfg.detector_accel_stddev, cfg.detector_gyro_stddev)
        # At heel strike the detector already passes while the foot still settles.
        return (statistic < cfg.detector_threshold
                and self._t - self._last_impact >= cfg.impact_holdoff)

    def _detect_standstill(self, t, gyro, stance):
        # Disjoint blocks, not a sliding window: each block is one independent measurement of
        # the bias, so the filter weighs a long rest by its length, not by the sample rate.
        cfg = self.config
        if not (cfg.zaru and self._dim == 15):
            return False
        if not stance:
            self._still_t.clear()
            self._still_gyro.clear()
            self._rejected_blocks = []
            return False
        self._still_t.append(t)
        self._still_gyro.append(gyro)
        if self._still_t[-1] - self._still_t[0] < cfg.standstill_window:
            return self._standstill
        rates = np.array(self._still_gyro)
        self._still_t.clear()
        self._still_gyro.clear()
        return self._block_zaru(rates)

    def _block_zaru(self, rates):
        cfg = self.config
        count = rates.shape[0]
        mean = rates.mean(axis=0)
        spread = math.sqrt(float(np.sum((rates - mean) ** 2)) / count)
        # The spread tells motion from rest whatever the bias estimate; the gate then rejects
        # a block whose mean is too far from the bias to be one (a slow turn, a foot lifting).
        if spread > cfg.standstill_gyro_rms:
            self._rejected_blocks = []
            return False
        variance = max(spread ** 2 / 3.0 / count, cfg.zaru_noise ** 2)
        offset = mean - self._gyro_bias
        S = self._P[12:15, 12:15] + np.eye(3) * variance
        if float(offset @ np.linalg.solve(S, offset)) > cfg.standstill_gate:
            return self._persistent_disagreement(mean, variance)
        self._rejected_blocks = []
        H = np.zeros((3, self._dim))
        H[:, 12:15] = np.eye(3)
        self._apply_update(offset, H, np.eye(3) * variance)
        self.zaru_updates += 1
        return True

    def _persistent_disagreement(self, mean, variance):
        # Still blocks that agree with each other but not with the estimate: either the foot
        # turns slowly on the spot or the estimate is wrong (an alignment second that held a
        # settling motion looks exactly like a bias). Once such a run carries more information
        # than the estimate, the estimate is the one to go: restart the bias from the run.
        run = self._rejected_blocks
        if run:
            run_mean = np.mean([m for m, _ in run], axis=0)
            run_variance = np.mean([v for _, v in run]) / len(run) + variance
            gap = mean - run_mean
            if float(gap @ gap) / run_variance > self.config.standstill_gate:
                run.clear()
        run.append((mean, variance))
        block_variance = np.mean([v for _, v in run])
        estimate_variance = float(np.mean(np.diag(self._P[12:15, 12:15])))
        if len(run) * estimate_variance <= block_variance:
            return False
        self._gyro_bias = np.mean([m for m, _ in run], axis=0)
        self._P[12:15, :] = 0.0
        self._P[:, 12:15] = 0.0
        self._P[12:15, 12:15] = np.eye(3) * block_variance / len(run)
        self.zaru_updates += 1
        self.bias_restarts += 1
        self._rejected_blocks = []
        return True

    def _apply_update(self, residual, H, R, gain_mask=None):
        if gain_mask is None:
            error, P = kalman_update(np.zeros(self._dim), self._P, residual, R, H)
        else:
            # A chosen, not the optimal, gain: the Joseph form keeps the covariance right.
            K = self._P @ H.T @ np.linalg.inv(H @ self._P @ H.T + R) * gain_mask
            error = K @ residual
            IKH = np.eye(self._dim) - K @ H
            P = IKH @ self._P @ IKH.T + K @ R @ K.T
        self._P = 0.5 * (P + P.T)
        self._p = self._p + error[0:3]
        self._v = self._v + error[3:6]
        self._q = quaternion_multiply(rotation_vector_to_quaternion(error[6:9]), self._q)
        self._q /= math.sqrt(float(self._q @ self._q))
        self._matrix = quaternion_to_matrix(self._q)
        if self._dim == 15:
            self._accel_bias = self._accel_bias + error[9:12]
            self._gyro_bias = self._gyro_bias + error[12:15]

    def _zero_velocity_update(self):
        H = np.zeros((3, self._dim))
        H[:, 3:6] = np.eye(3)
        R = np.eye(3) * self.config.zupt_noise ** 2
        mask = None
        if not self.config.height_from_horizontal_zupt:
            # The horizontal residual at a stance's start is mostly the foot settling, not
            # tilt error: it must not move the height (module docstring).
            mask = np.ones((self._dim, 3))
            mask[2, 0:2] = 0.0
        self._apply_update(-self._v, H, R, mask)
        self.zupt_updates += 1
