"""
Settings and status report shared by the online calibrators (accel, mag and gyro).

Every field is a plain bool / int / float / str so the calibration node can declare each
one as a ROS parameter (``mag.window_size``); ``known_field = 0.0`` means "not known".
Units are those of the raw samples the node feeds in: m/s^2, rad/s, tesla.
"""
from dataclasses import dataclass, fields
import math

from calib3d_ros.estimation.calibration_model import SENSORS
import numpy as np

MODEL_CHOICES = ('auto', 'offset', 'sphere', 'axis', 'full', 'gyro')
STATES = ('collecting', 'converged', 'disturbed', 'rejected', 'frozen')
STANDARD_GRAVITY = 9.80665
# The largest sample window (calibration_node declares the same range).
MAX_WINDOW_SIZE = 1_000_000
# No setting is larger (calibration_node declares the same bound): the 1-sigmas and
# thresholds are squared, and squared again in variances, on Python floats that overflow;
# a static_gyro_std of 1e300 stopped the node inside its parameter callback.
MAX_SETTING = 1e50


# GyroCalibrator fits bias and scale from rest and motion: no ellipsoid, so no field, gates,
# coverage, disturbance or bias-correction settings. Only a 2D compass has a tilt prior.
_GYRO_SETTINGS = frozenset({'window_size', 'refit_period_s', 'min_samples', 'min_new_samples',
                            'static_accel_std', 'static_gyro_std', 'static_window_s',
                            'display_unit', 'display_scale', 'bias_drift_per_s',
                            'bias_per_kelvin', 'scale_sigma', 'coupling_sigma',
                            'uncalibrated_offset_sigma'})
_GYRO_ONLY_SETTINGS = frozenset({'bias_drift_per_s', 'bias_per_kelvin', 'scale_sigma',
                                 'coupling_sigma'})
# The magnetometer's uncalibrated output has its own rule (the field's size, processor).
_NOT_MAG_SETTINGS = frozenset({'uncalibrated_offset_sigma'})
_PLANAR_SETTINGS = frozenset({'planar_inclination', 'planar_inclination_sigma'})


@dataclass
class CalibratorConfig:
    """
    Configuration of one sensor's online calibrator.

    ``min_separation`` is the diversity gate of the sample window as a fraction of the
    field; ``refresh_age_s`` lets a sample replace a close stored one that is older;
    ``disturbance_tolerance`` is the relative deviation of a calibrated magnitude from the
    field beyond which a sample counts as disturbed; a disturbance that stays consistent
    for ``relearn_after_s`` triggers a refit on the samples since it began (a bias step).
    ``static_*`` gate the accelerometer (and the gyro bias) on quasi-static samples.
    ``max_rms_residual`` (relative to the field), ``max_offset_ratio`` (offset / field)
    and ``max_offset_stddev`` (the largest offset 1-sigma / field) are acceptance gates; 0
    disables them. ``planar_inclination`` (rad, positive down, the
    dead reckoning's ``filter.planar_mag_inclination``) with its 1-sigma
    ``planar_inclination_sigma`` is a prior on the tilt leakage of a 2D compass fit (mag
    only; 0 = the leakage from the data alone, which a fit of a few dozen samples with little
    sway gets wrong, even its sign). ``soft_iron_sigma`` is the soft iron a sphere or axis
    fit leaves out (ellipsoid_fit.fit_calibration), taken into its reported uncertainty;
    for an accelerometer, the scale and cross-axis error an offset-only fit leaves out.
    ``bias_correction`` takes a bias estimated by a parametric bootstrap out of an axis or
    full ellipsoid fit to part of the sphere before it is applied (ellipsoid_fit.
    bias_corrected; off by default: at its optimum the fit has none beyond its noise).
    ``bias_drift_per_s`` (gyro only, rad/s per second) is how fast the gyro bias may wander
    with temperature at least: the 1-sigma an old rest loses with its age.
    ``bias_per_kelvin`` (gyro only, rad/s per K) is the 1-sigma of the bias's temperature
    coefficient before the rests have shown it (the datasheet's zero-rate drift): with the
    board's temperature given, a rest at another temperature is moved by the coefficient
    the rests show and loses that 1-sigma times the difference; a loaded calibration's own
    coefficient is the prior instead when its 1-sigma is the smaller; 0 ignores the
    temperature.
    ``scale_sigma`` and ``coupling_sigma`` (gyro only) are the 1-sigma of a scale factor the
    calibration has not estimated and of the axis couplings and misalignment it never
    estimates: the calibrated rate's covariance carries them times the rate.
    ``uncalibrated_offset_sigma`` (accel and gyro) is the 1-sigma of the offset before any
    calibration is applied (the sensor's tolerance): the output's covariance carries it
    until then, so that a filter downstream does not take raw values for calibrated ones.
    """

    sensor: str
    model: str = 'auto'
    window_size: int = 1500
    refit_period_s: float = 1.0
    known_field: float = 0.0
    min_samples: int = 100
    min_coverage: float = 0.1
    max_rms_residual: float = 0.03
    max_offset_ratio: float = 4.0
    max_offset_stddev: float = 0.0
    disturbance_tolerance: float = 0.15
    min_separation: float = 0.02
    refresh_age_s: float = 60.0
    relearn_after_s: float = 20.0
    min_new_samples: int = 10
    static_accel_std: float = 0.2
    static_gyro_std: float = 0.05
    static_window_s: float = 0.3
    display_unit: str = 'uT'
    display_scale: float = 1e6
    planar_inclination: float = 1.183
    planar_inclination_sigma: float = 0.05
    soft_iron_sigma: float = 0.0
    bias_correction: bool = False
    # The iNEMO V2's gyros, modelled at 0.06 deg/s per K, on a board warming ~1 K a minute.
    bias_drift_per_s: float = 2e-5
    # The LPR430AL / LY330ALH zero-rate drift, 0.05-0.08 deg/s per K (SENSORS.md, unverified).
    bias_per_kelvin: float = 1.05e-3
    # The iNEMO V2's gyros as simulated (SENSORS.md: scale 2 %, cross-axis 1 %, unverified).
    scale_sigma: float = 0.02
    coupling_sigma: float = 0.01
    uncalibrated_offset_sigma: float = 0.0

    @classmethod
    def setting_names(cls, sensor):
        """
        Return the names of the fields ``sensor``'s calibrator reads, in field order.

        The node offers exactly these as parameters: a setting the calibrator ignores
        (the gyro's known field, an accelerometer's planar prior) would be a knob that
        does nothing.
        """
        if sensor not in SENSORS:
            raise ValueError(f'sensor must be one of {SENSORS}, not {sensor!r}')
        names = [item.name for item in fields(cls) if item.name != 'sensor']
        if sensor == 'gyro':
            return tuple(name for name in names if name in _GYRO_SETTINGS)
        names = [name for name in names if name not in _GYRO_ONLY_SETTINGS]
        if sensor == 'accel':
            return tuple(name for name in names if name not in _PLANAR_SETTINGS)
        return tuple(name for name in names if name not in _NOT_MAG_SETTINGS)

    @classmethod
    def default(cls, sensor):
        """Return sensible defaults for 'accel', 'mag' or 'gyro'."""
        if sensor == 'accel':
            return cls(sensor='accel', window_size=600, refit_period_s=2.0,
                       known_field=STANDARD_GRAVITY, min_samples=20, min_coverage=0.0,
                       max_rms_residual=0.02, max_offset_ratio=0.2,
                       disturbance_tolerance=0.1,
                       # An offset-only fit to three or four orientations put its offset
                       # 1.4 m/s^2 (8 deg of tilt) off, 21 times its noise-only 1-sigma: a
                       # 1-2 % gain error leaks into it (README, "The accelerometer's offset
                       # on a few orientations"). 2 %: within the MMA7260's +-7.5 % and the
                       # LSM303DLH units simulated; such a fit is applied once its offset
                       # is known to 5 % of gravity (2.9 deg of tilt) on every axis.
                       soft_iron_sigma=0.02, max_offset_stddev=0.05,
                       min_separation=0.003, min_new_samples=3, relearn_after_s=30.0,
                       # The LSM303DLH's zero-g offset as simulated (30 mg).
                       uncalibrated_offset_sigma=0.3,
                       display_unit='m/s^2', display_scale=1.0)
        if sensor == 'mag':
            # 1 % of the field between samples (twice the noise) and 50 samples: a walking
            # band (a ring of ~2 pi x the horizontal field) then fills within a lap.
            # Soft iron of a few % (SENSORS.md: LSM303DLH, HMC6352 boards): what a sphere
            # fitted to part of the sphere cannot see, in its reported 1-sigma.
            # No bias correction: fitted to its least-squares optimum, an ellipsoid on a
            # +-45 deg cap is off by 0.3 of its 1-sigma at most, and the bootstrap's own
            # noise raised the error by 3-10 % (bench_cap_bias.py, session 22).
            return cls(sensor='mag', min_separation=0.01, min_samples=50,
                       soft_iron_sigma=0.03)
        if sensor == 'gyro':
            return cls(sensor='gyro', model='gyro', window_size=3000, refit_period_s=1.0,
                       min_samples=200, min_coverage=0.0, max_rms_residual=0.0,
                       max_offset_ratio=0.0,
                       disturbance_tolerance=0.0, min_separation=0.0,
                       relearn_after_s=0.0, static_gyro_std=0.01,
                       # The LPR430AL / LY330ALH zero-rate level as simulated (2 deg/s).
                       uncalibrated_offset_sigma=0.035,
                       display_unit='rad/s', display_scale=1.0)
        raise ValueError(f'sensor must be one of {SENSORS}, not {sensor!r}')

    def validate(self):
        """Raise ValueError with a reason on an unusable value; return self."""
        if self.sensor not in SENSORS:
            raise ValueError(f'sensor must be one of {SENSORS}, not {self.sensor!r}')
        if self.model not in MODEL_CHOICES:
            raise ValueError(f'model must be one of {MODEL_CHOICES}, not {self.model!r}')
        if (self.model == 'gyro') != (self.sensor == 'gyro'):
            raise ValueError(f"model 'gyro' belongs to the gyro only, not {self.sensor}")
        if self.model == 'offset' and not self.known_field > 0.0:
            raise ValueError("model 'offset' needs known_field > 0")
        for item in fields(self):
            value = getattr(self, item.name)
            if isinstance(value, float) and not math.isfinite(value):
                raise ValueError(f'{item.name} must be finite, not {value}')
            if isinstance(value, float) and not abs(value) <= MAX_SETTING:
                raise ValueError(f'{item.name} must be at most {MAX_SETTING:g}, not {value:g}')
        # (The window is allocated whole: 1e11 samples asked for terabytes mid-replay.)
        _check(10 <= self.window_size <= MAX_WINDOW_SIZE,
               f'window_size must be within 10..{MAX_WINDOW_SIZE}, not {self.window_size}')
        _check(self.refit_period_s > 0.0,
               f'refit_period_s must be > 0, not {self.refit_period_s}')
        _check(self.known_field >= 0.0,
               f'known_field must be >= 0 (0 = unknown), not {self.known_field}')
        _check(10 <= self.min_samples <= self.window_size,
               f'min_samples must be within 10..window_size, not {self.min_samples}')
        _check(self.soft_iron_sigma >= 0.0,
               f'soft_iron_sigma must be >= 0, not {self.soft_iron_sigma}')
        _check(0.0 <= self.min_coverage <= 1.0,
               f'min_coverage must be within 0..1, not {self.min_coverage}')
        _check(self.max_offset_ratio >= 0.0,
               f'max_offset_ratio must be >= 0 (0 = no gate), not {self.max_offset_ratio}')
        _check(self.max_offset_stddev >= 0.0,
               f'max_offset_stddev must be >= 0 (0 = no gate), not {self.max_offset_stddev}')
        _check(self.max_rms_residual >= 0.0,
               f'max_rms_residual must be >= 0, not {self.max_rms_residual}')
        _check(self.sensor == 'gyro' or 0.0 < self.disturbance_tolerance < 1.0,
               f'disturbance_tolerance must be within 0..1, not {self.disturbance_tolerance}')
        _check(0.0 <= self.min_separation < 1.0,
               f'min_separation must be within 0..1, not {self.min_separation}')
        _check(self.refresh_age_s > 0.0, f'refresh_age_s must be > 0, not {self.refresh_age_s}')
        _check(self.relearn_after_s >= 0.0,
               f'relearn_after_s must be >= 0, not {self.relearn_after_s}')
        _check(self.bias_drift_per_s >= 0.0,
               f'bias_drift_per_s must be >= 0, not {self.bias_drift_per_s}')
        _check(self.bias_per_kelvin >= 0.0,
               f'bias_per_kelvin must be >= 0, not {self.bias_per_kelvin}')
        _check(self.uncalibrated_offset_sigma >= 0.0,
               f'uncalibrated_offset_sigma must be >= 0, not {self.uncalibrated_offset_sigma}')
        for name in ('scale_sigma', 'coupling_sigma'):
            _check(0.0 <= getattr(self, name) < 1.0,
                   f'{name} must be within 0..1, not {getattr(self, name)}')
        _check(self.min_new_samples >= 1,
               f'min_new_samples must be >= 1, not {self.min_new_samples}')
        _check(abs(self.planar_inclination) < 0.5 * math.pi,
               f'planar_inclination must be within (-pi/2, pi/2), not {self.planar_inclination}')
        _check(self.planar_inclination_sigma >= 0.0,
               f'planar_inclination_sigma must be >= 0 (0 = no prior), not '
               f'{self.planar_inclination_sigma}')
        for name in ('static_accel_std', 'static_gyro_std', 'static_window_s',
                     'display_scale'):
            _check(getattr(self, name) > 0.0, f'{name} must be > 0, not {getattr(self, name)}')
        return self

    @property
    def field_or_none(self):
        """Return the known field magnitude, or None when it is not known."""
        return self.known_field if self.known_field > 0.0 else None


def _check(condition, reason):
    if not condition:
        raise ValueError(reason)


@dataclass
class CalibratorStatus:
    """One status report: level 'OK' / 'WARN' / 'ERROR', why, and the numbers."""

    level: str
    message: str
    values: dict


def frozen_status(calibrated):
    """Return the (level, message) of a frozen calibrator; ``calibrated``: it applies one."""
    if calibrated:
        return 'OK', 'frozen: adaptation stopped, calibration kept'
    # (Frozen, then reset: raw values went out under an OK "calibration kept".)
    return 'WARN', 'frozen with no calibration: raw values pass through; unfreeze to learn'


def format_values(value):
    """Return a number or a (nested) array as status text: ``.6g`` per value, in brackets."""
    # As Python floats first: the same text as formatting each numpy element, without an
    # array per element (statuses are built every second).
    return _format_floats(np.asarray(value, dtype=float).tolist())


def _format_floats(value):
    if isinstance(value, float):
        return f'{value:.6g}'
    return '[' + ', '.join(_format_floats(v) for v in value) + ']'


def seconds_since(accept_t, now_t):
    """Return the seconds from ``accept_t`` to ``now_t``, None without an accept."""
    if accept_t is None:
        return None
    # Never negative: an accept stamped ahead of a message of the other topic still in
    # the old time base after the stamps went back.
    return max(now_t - accept_t, 0.0)


def time_since_text(accept_t, now_t):
    """Return a status's ``time_since_accept``: seconds since ``accept_t``, or 'never'."""
    seconds = seconds_since(accept_t, now_t)
    return 'never' if seconds is None else f'{seconds:.1f}'


def accept_time_moved_back(accept_t, jump_s):
    """
    Return the time of an accept after the stamps jumped by ``jump_s`` (< 0), or None.

    The fit is as old as it was: its time moves with the stamps (before, the status read
    ``time_since_accept`` -494.0 after a jump of 500 s back).
    """
    return None if accept_t is None else accept_t + jump_s
