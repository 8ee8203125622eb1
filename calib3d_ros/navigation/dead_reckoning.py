"""
DeadReckoning: one interface over pedestrian dead reckoning and the foot-mounted ZUPT INS.

The node, ``replay --dead-reckoning`` and ``evaluate`` all run this class. ``PARAMETERS``
lists its settings with their node parameter names, defaults, ranges and descriptions, so the
node's descriptors, the YAML file and ``DeadReckoningConfig.from_parameters`` stay in step.
"""
from dataclasses import dataclass, fields
import math

from calib3d_ros.navigation.orientation_filter import OrientationFilterConfig
from calib3d_ros.navigation.pedestrian_dead_reckoning import PdrConfig, PedestrianDeadReckoning
from calib3d_ros.navigation.step_detection import StepDetectorConfig
from calib3d_ros.navigation.zupt_ins import ZuptConfig, ZuptIns
import numpy as np

MODES = ('pdr', 'zupt')
# Per axis, more than an IMU reading can be as motion: no MEMS part measures more than
# about 70 rad/s (4,000 deg/s) or 4,000 m/s^2 (400 g). Beyond them a reading is a glitch,
# and integrated it overflowed the attitude (1e200 rad/s raised in the quaternion's sine).
MAX_RATE = 1e3
MAX_SPECIFIC_FORCE = 1e4
# How long PDR waits for a first magnetometer reading before it reports a pose with an
# arbitrary heading (a board without a magnetometer).
MAG_WAIT_S = 1.0


class DeadReckoningError(ValueError):
    """A dead-reckoning setting that is malformed or out of range."""


@dataclass(frozen=True)
class ParameterSpec:
    """One setting: node parameter name, config field, default, range and description."""

    name: str
    field: str
    default: object
    description: str
    minimum: float = None
    maximum: float = None


PARAMETERS = (
    ParameterSpec('mode', 'mode', 'pdr',
                  'pdr: steps x heading (hip, trunk, wrist); zupt: foot-mounted INS'),
    ParameterSpec('step_length', 'step_length', 0.0,
                  'fixed step length in m; 0 = estimate it from the acceleration '
                  '(step_length_model)', 0.0, 3.0),
    ParameterSpec('step_length_model', 'step_length_model', 'pendulum',
                  "pendulum: the trunk's rise over the stance leg and the cadence "
                  '(Zijlstra-Hof, needs leg_length); weinberg: K * (a_max - a_min)^0.25'),
    ParameterSpec('leg_length', 'leg_length', 0.92,
                  "the wearer's leg length in m (greater trochanter to the floor), for the "
                  'pendulum step length', 0.4, 1.4),
    ParameterSpec('step_length_constant', 'step_length_constant', 0.48,
                  'Weinberg constant K of L = K * (a_max - a_min)^0.25 (a in m/s^2)',
                  0.05, 2.0),
    ParameterSpec('declination', 'declination_rad', 0.0,
                  'magnetic declination in rad, positive when magnetic north is east of true',
                  -math.pi, math.pi),
    ParameterSpec('heading_offset', 'heading_offset', 0.0,
                  'walking direction minus the heading of the board axis forward_axis (rad), '
                  'for PDR', -math.pi, math.pi),
    ParameterSpec('forward_axis', 'forward_axis', 'x',
                  'PDR: the board axis that points where the wearer walks (x, -x, y, -y, z, '
                  '-z; z or -z for a board mounted with x vertical), before heading_offset'),
    ParameterSpec('filter.estimate_gyro_bias', 'estimate_gyro_bias', False,
                  'let the attitude filter estimate a residual gyro bias'),
    ParameterSpec('filter.startup_gyro_bias', 'startup_gyro_bias', False,
                  'zero the gyro at the first rest of 1 s (a raw gyro; leave off behind the '
                  'calibration node, which removes the bias itself)'),
    ParameterSpec('filter.gyro_noise', 'gyro_noise', 0.003,
                  'gyro noise density (rad/s/sqrt(Hz)) of the attitude filter', 1e-5, 1.0),
    ParameterSpec('filter.gyro_bias_walk', 'gyro_bias_walk', 2e-5,
                  'gyro bias random walk (rad/s^2/sqrt(Hz))', 0.0, 0.01),
    ParameterSpec('filter.accel_noise', 'accel_noise', 0.02,
                  '1-sigma tilt (rad) of one averaged gravity observation', 1e-4, 1.0),
    ParameterSpec('filter.accel_gate', 'accel_gate', 0.4,
                  'skip the tilt correction when the averaged |a| is off its reference by more '
                  '(m/s^2)', 0.01, 10.0),
    ParameterSpec('filter.gravity_reference_time_constant', 'gravity_reference_time_constant',
                  30.0, 'time constant (s) with which the gravity reference follows the '
                  'averaged |a| (within 10 % of g): an uncalibrated accelerometer reads g off',
                  0.1, 1e6),
    ParameterSpec('filter.mag_heading_noise', 'mag_heading_noise', 0.05,
                  '1-sigma heading (rad) of one magnetometer observation', 1e-4, 3.0),
    ParameterSpec('filter.mag_magnitude_gate', 'mag_magnitude_gate', 0.08,
                  'reject the magnetometer when |B| is off its reference by this fraction',
                  0.001, 1.0),
    ParameterSpec('filter.mag_inclination_gate', 'mag_inclination_gate', 0.07,
                  'reject the magnetometer when its inclination is off by more (rad)',
                  0.001, 1.5),
    ParameterSpec('filter.mag_max_relative_stddev', 'mag_max_relative_stddev', 0.25,
                  'leave out magnetometer readings whose covariance gives their horizontal '
                  'part a 1-sigma above this fraction of |B| (calibration_node: not '
                  'calibrated yet)', 1e-3, 1e6),
    ParameterSpec('filter.planar_mag_inclination', 'planar_mag_inclination', 1.183,
                  'field inclination (rad, + down) assumed to tilt-compensate a 2D compass',
                  -1.5, 1.5),
    ParameterSpec('step.peak_threshold', 'step_peak_threshold', 1.0,
                  'step peak of the filtered |a| above its mean (m/s^2)', 0.05, 20.0),
    ParameterSpec('step.valley_threshold', 'step_valley_threshold', 0.0,
                  'the filtered |a| must fall below this (m/s^2) to end a step', -20.0, 20.0),
    ParameterSpec('step.weak_peak_threshold', 'step_weak_peak_threshold', 0.5,
                  'a walk too slow to peak over step.peak_threshold: peaks above this (m/s^2) '
                  'count once three keep a walking rhythm', 0.05, 20.0),
    ParameterSpec('zupt.detector_threshold', 'zupt_detector_threshold', 3.0e4,
                  'SHOE stance detector threshold (smaller = stricter)', 1.0, 1e9),
    ParameterSpec('zupt.noise', 'zupt_noise', 0.01,
                  '1-sigma of the zero-velocity pseudo-measurement (m/s)', 1e-4, 1.0),
    ParameterSpec('zupt.impact_accel_threshold', 'zupt_impact_accel_threshold', 3.0,
                  'linear acceleration (m/s^2) that marks a heel strike: no stance until '
                  'zupt.impact_holdoff after it', 0.1, 100.0),
    ParameterSpec('zupt.impact_holdoff', 'zupt_impact_holdoff', 0.1,
                  'time (s) after a heel strike before a stance may begin (0 = off)', 0.0, 1.0),
    ParameterSpec('zupt.zaru', 'zupt_zaru', True,
                  'measure the gyro bias whenever the foot stands still (zero angular rate '
                  'update)'),
)


@dataclass
class DeadReckoningConfig:
    """All dead-reckoning settings (SI, radians); see ``PARAMETERS`` for their meaning."""

    mode: str = 'pdr'
    step_length: float = 0.0
    step_length_model: str = 'pendulum'
    leg_length: float = 0.92
    step_length_constant: float = 0.48
    declination_rad: float = 0.0
    heading_offset: float = 0.0
    forward_axis: str = 'x'
    estimate_gyro_bias: bool = False
    startup_gyro_bias: bool = False
    gyro_noise: float = 0.003
    gyro_bias_walk: float = 2e-5
    accel_noise: float = 0.02
    accel_gate: float = 0.4
    gravity_reference_time_constant: float = 30.0
    mag_heading_noise: float = 0.05
    mag_magnitude_gate: float = 0.08
    mag_inclination_gate: float = 0.07
    mag_max_relative_stddev: float = 0.25
    planar_mag_inclination: float = 1.183
    step_peak_threshold: float = 1.0
    step_valley_threshold: float = 0.0
    step_weak_peak_threshold: float = 0.5
    zupt_detector_threshold: float = 3.0e4
    zupt_noise: float = 0.01
    zupt_impact_accel_threshold: float = 3.0
    zupt_impact_holdoff: float = 0.1
    zupt_zaru: bool = True

    def validate(self):
        """Raise DeadReckoningError for a bad mode or an out-of-range value."""
        if self.mode not in MODES:
            raise DeadReckoningError(f'mode must be one of {MODES}, not {self.mode!r}')
        for spec in PARAMETERS:
            value = getattr(self, spec.field)
            if spec.minimum is None:
                continue
            if not (isinstance(value, (int, float)) and math.isfinite(value)
                    and spec.minimum <= value <= spec.maximum):
                raise DeadReckoningError(
                    f'{spec.name} must be within [{spec.minimum}, {spec.maximum}], not {value}')
        try:
            self.pdr_config().validate()
            self.zupt_config().validate()
        except ValueError as error:
            raise DeadReckoningError(str(error)) from error

    @classmethod
    def from_parameters(cls, parameters):
        """Build from ``{parameter name or field name: value}``; unknown names are an error."""
        by_name = {spec.name: spec.field for spec in PARAMETERS}
        field_names = {f.name for f in fields(cls)}
        values = {}
        for name, value in (parameters or {}).items():
            field_name = by_name.get(name, name)
            if field_name not in field_names:
                raise DeadReckoningError(f'unknown dead-reckoning parameter {name!r}')
            values[field_name] = value
        config = cls(**values)
        config.validate()
        return config

    def orientation_config(self):
        """Return the attitude filter settings."""
        return OrientationFilterConfig(
            gyro_noise=self.gyro_noise, gyro_bias_walk=self.gyro_bias_walk,
            estimate_gyro_bias=bool(self.estimate_gyro_bias),
            startup_gyro_bias=bool(self.startup_gyro_bias), accel_noise=self.accel_noise,
            accel_gate=self.accel_gate,
            gravity_reference_time_constant=self.gravity_reference_time_constant,
            mag_heading_noise=self.mag_heading_noise,
            mag_magnitude_gate=self.mag_magnitude_gate,
            mag_inclination_gate=self.mag_inclination_gate,
            mag_max_relative_stddev=self.mag_max_relative_stddev,
            planar_mag_inclination=self.planar_mag_inclination,
            declination=self.declination_rad)

    def pdr_config(self):
        """Return the pedestrian dead-reckoning settings."""
        steps = StepDetectorConfig(
            peak_threshold=self.step_peak_threshold, valley_threshold=self.step_valley_threshold,
            weak_peak_threshold=self.step_weak_peak_threshold, step_length=self.step_length,
            step_length_model=self.step_length_model, leg_length=self.leg_length,
            step_length_constant=self.step_length_constant)
        return PdrConfig(orientation=self.orientation_config(), steps=steps,
                         heading_offset=self.heading_offset, forward_axis=self.forward_axis)

    def zupt_config(self):
        """Return the foot-mounted INS settings."""
        return ZuptConfig(detector_threshold=self.zupt_detector_threshold,
                          zupt_noise=self.zupt_noise, zaru=bool(self.zupt_zaru),
                          impact_accel_threshold=self.zupt_impact_accel_threshold,
                          impact_holdoff=self.zupt_impact_holdoff,
                          declination=self.declination_rad,
                          mag_max_relative_stddev=self.mag_max_relative_stddev)


class DeadReckoning:
    """
    Position, velocity and attitude from calibrated IMU (and magnetometer) samples.

    ``mode='pdr'`` runs PedestrianDeadReckoning, ``mode='zupt'`` the foot-mounted ZuptIns.
    Bad samples (NaN, time going backwards) are skipped and counted in ``rejected_inputs``.
    """

    def __init__(self, config=None):
        """Create the estimator for ``config.mode`` at the origin."""
        self.config = config or DeadReckoningConfig()
        self.config.validate()
        if self.config.mode == 'pdr':
            self._engine = PedestrianDeadReckoning(self.config.pdr_config())
        else:
            self._engine = ZuptIns(self.config.zupt_config())
        self.imu_samples = 0
        self._first_t = None
        self._last_t = None

    def reset(self):
        """Return to the origin and forget every filter state."""
        self._engine.reset()
        self.imu_samples = 0
        self._first_t = None
        self._last_t = None

    def update_imu(self, t, accel, gyro):
        """Process one IMU sample (t s, accel m/s^2 specific force, gyro rad/s); True if used."""
        if not _within(gyro, MAX_RATE) or not _within(accel, MAX_SPECIFIC_FORCE):
            return False
        if self.config.mode == 'pdr':
            before = self._engine.orientation_filter.rejected_inputs
            self._engine.update_imu(t, accel, gyro)
            used = self._engine.orientation_filter.rejected_inputs == before
        else:
            used = self._engine.update_imu(t, accel, gyro)
        if used:
            self.imu_samples += 1
            self._first_t = t if self._first_t is None else self._first_t
            self._last_t = t
        return used

    def update_mag(self, t, field, covariance=None):
        """
        Process one magnetometer reading (any unit; z NaN for a 2D compass).

        ``covariance`` (3x3, None = trusted): a reading too uncertain to give a heading (an
        uncalibrated magnetometer, as the calibration node reports it) is not used.
        """
        return self._engine.update_mag(t, field, covariance)

    @property
    def ready(self):
        """
        Return True once the attitude is initialised and outputs mean something.

        PDR: tilt known and heading set by the magnetometer, or MAG_WAIT_S after the first
        sample without one (no magnetometer, or none trusted yet): the yaw is then relative
        to the start, its covariance says so, and the first heading turns the track into
        ENU (``track_rotation``). ZUPT: the alignment at rest is done.
        """
        if self.config.mode == 'zupt':
            return self._engine.aligned
        orientation_filter = self._engine.orientation_filter
        if not orientation_filter.initialized:
            return False
        return (orientation_filter.heading_initialized
                or self._last_t - self._first_t >= MAG_WAIT_S)

    @property
    def heading_absolute(self):
        """Return True once a trusted magnetometer reading gave the heading (else relative)."""
        if self.config.mode == 'pdr':
            return self._engine.orientation_filter.heading_initialized
        return self._engine.heading_from_magnetometer

    @property
    def track_rotation(self):
        """
        Return the yaw (rad) the track was turned by when the heading became known; None before.

        PDR: at the first trusted magnetometer reading. ZUPT: at the alignment, or at the
        first stance with trusted readings after it.
        """
        return self._engine.track_rotation

    @property
    def position(self):
        """Return the ENU position from the start in metres, shape (3,)."""
        return self._engine.position

    @property
    def velocity(self):
        """Return the ENU velocity in m/s, shape (3,)."""
        return self._engine.velocity

    @property
    def orientation(self):
        """Return the attitude body to ENU (scipy Rotation)."""
        return self._engine.orientation

    @property
    def quaternion(self):
        """Return the body-to-ENU unit quaternion in scipy order x, y, z, w (no scipy call)."""
        return self._attitude_source.quaternion

    @property
    def rotation_matrix(self):
        """Return the attitude body to ENU as a 3x3 matrix."""
        return self._attitude_source.rotation_matrix

    @property
    def heading(self):
        """Return the ENU heading of the body x axis (rad, counter-clockwise from east)."""
        matrix = self._attitude_source.rotation_matrix
        return math.atan2(matrix[1, 0], matrix[0, 0])

    @property
    def _attitude_source(self):
        if self.config.mode == 'pdr':
            return self._engine.orientation_filter
        return self._engine

    @property
    def position_covariance(self):
        """Return the 3x3 position covariance (m^2)."""
        return self._engine.position_covariance

    @property
    def orientation_covariance(self):
        """Return the 3x3 attitude covariance (rad^2, world-frame error)."""
        return self._attitude_source.attitude_covariance

    @property
    def distance_travelled(self):
        """Return the horizontal path length so far (m)."""
        return self._engine.distance_travelled

    @property
    def step_count(self):
        """Return the steps taken (PDR) or stance phases after motion (ZUPT)."""
        return self._engine.step_count

    @property
    def rejected_inputs(self):
        """Return how many input samples were skipped as unusable."""
        if self.config.mode == 'pdr':
            return (self._engine.orientation_filter.rejected_inputs
                    + self._engine.step_detector.rejected_inputs)
        return self._engine.rejected_inputs

    @property
    def gyro_bias(self):
        """Return the residual gyro bias the estimator removes itself (rad/s)."""
        if self.config.mode == 'pdr':
            return self._engine.orientation_filter.gyro_bias
        return self._engine.gyro_bias

    @property
    def engine(self):
        """Return the underlying PedestrianDeadReckoning or ZuptIns (for diagnostics)."""
        return self._engine


def run_dead_reckoning(t, accel, gyro, mag_t=None, mag=None, config=None,
                       mag_covariance=None):
    """
    Run DeadReckoning over whole arrays; return ``(positions (N,3), headings (N,), dr)``.

    ``mag_covariance`` (M,3,3), one per reading, says how far each is trusted (None: all).

    ``headings`` are the ENU yaw of the body x axis. Rows before the estimator is ready
    (``DeadReckoning.ready``) are NaN, as the node publishes nothing then. Magnetometer
    readings are merged in time order (a reading is used before the IMU sample with the same
    or a later stamp).
    """
    dr = DeadReckoning(config)
    t = np.asarray(t, dtype=float)
    accel = np.asarray(accel, dtype=float)
    gyro = np.asarray(gyro, dtype=float)
    positions = np.full((t.size, 3), np.nan)
    headings = np.full(t.size, np.nan)
    mag_index = 0
    mag_count = 0 if mag_t is None else len(mag_t)
    for k in range(t.size):
        while mag_index < mag_count and mag_t[mag_index] <= t[k]:
            dr.update_mag(float(mag_t[mag_index]), mag[mag_index],
                          None if mag_covariance is None else mag_covariance[mag_index])
            mag_index += 1
        dr.update_imu(float(t[k]), accel[k], gyro[k])
        if dr.ready:
            positions[k] = dr.position
            headings[k] = dr.heading
    return positions, headings, dr


def _within(vector, bound):
    # On Python floats: numpy costs microseconds per call on a 3-vector, and overflow
    # warnings on a glitch's square.
    x, y, z = vector.tolist()
    return -bound <= x <= bound and -bound <= y <= bound and -bound <= z <= bound
