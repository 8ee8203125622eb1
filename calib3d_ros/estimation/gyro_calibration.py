"""
Gyroscope bias at rest, and bias plus per-axis scale from motion.

A plain ellipsoid of angular velocity (what the source paper tried) says nothing about a
gyroscope: its samples need not lie on any sphere. What does constrain it:

- at rest the true rate is zero, so the mean reading is the bias;
- a vector fixed in the world (gravity seen by the calibrated accelerometer while
  quasi-static, the earth field seen by the calibrated magnetometer) rotates in the body
  frame as ``dv/dt = -w x v``. Over a short interval with integrated reading ``G`` and
  duration ``T`` the true rotation is ``S G - S b T`` (scale S = diag(s), bias b), and the
  unit vector moves by ``du = u x (S G - S b T)`` to first order. Both kinds of equation
  are linear in ``(s, d = S b)``, so the calibration is one weighted least-squares solve
  over a window of intervals, with its covariance.

With rest data only the bias is estimated (scale kept); once the motion equations
determine the scale to better than ``_MAX_SCALE_STD``, bias and scale are estimated together.
A board that keeps one tilt (on the hip) never gets there: it turns about one axis only.
The scale about that axis still shows, in how far the magnetometer says each turn went
(``_turn_axis_scale``), and it is the one that matters there: 2 % of scale error is a
3.6 deg heading error after a U-turn, which the compass takes seconds to pull back.
"""
from collections import deque
from dataclasses import replace
import math
import statistics
from typing import NamedTuple

from calib3d_ros.estimation.calibration_model import (
    CalibrationEstimate, measured_noise_stddev)
from calib3d_ros.estimation.calibrator_config import (
    accept_time_moved_back, CalibratorStatus, format_values, frozen_status, time_since_text)
from calib3d_ros.estimation.coverage import coverage_fraction
from calib3d_ros.estimation.static_detector import StaticDetector
import numpy as np
from scipy.spatial.transform import Rotation

_MAX_INTERVAL_ANGLE = 0.1        # rad: keeps the first-order rotation model within 0.1 %
_MAX_INTERVAL_S = 0.5
_MIN_REST_S = 1.0
_MAX_SCALE_STD = 0.005
# The scale about the one axis a hip-worn board turns about (see _turn_axis_scale): two full
# turns of magnetometer rows (the calibration gesture), rows agreeing with one scale to 5 %
# (a calibrated compass: ~2 %; a raw one with its hard iron: 20-50 %), and an axis within
# 20 deg of a sensor axis (the scale is per sensor axis).
_MIN_TURN_FOR_SCALE = 4.0 * math.pi
_MAX_TURN_RESIDUAL = 0.05
_MIN_TURN_AXIS_ALIGNMENT = math.cos(math.radians(20.0))
_SCALE_BOUNDS = (0.8, 1.25)
_REFERENCE_NOISE = 0.005         # assumed 1-sigma of a calibrated unit vector
_ACCEL_STILL_TOLERANCE = 0.03    # |a| within 3 % of its median counts as quasi-static
# Rest detection follows the gyro's own noise (StaticDetector noise_ratio): still when the
# windowed deviation is within 2.5x the quietest seen, never above ~3 deg/s per axis (a
# standing person sways well below that, walking on the hip is tens of deg/s). A short
# window so that a 2 s stop is not spent waiting for the walking variance to decay.
_REST_NOISE_RATIO = 2.5
_REST_GYRO_CAP = 0.1             # rad/s, RMS norm of the windowed deviation
_REST_WINDOW_S = 0.2
# A slow steady turn has a quiet gyro too, and so has a person standing: postural sway
# turns the trunk back and forth by a degree at 0.2-0.6 Hz. The magnetometer (raw is fine:
# the hard iron cancels in a difference) sees how fast the field turned over a rest segment
# (a least-squares slope of its readings), and that rate is how far the segment's mean is
# off the bias, whether a steady turn or a sway caught mid-swing. A slope within its own
# noise (chi-square of 3 axes at 99 %) is no turn; beyond it, the rate goes into the
# 1-sigma of the segment's mean on every axis (a steady turn puts all of it on one). A
# segment turning faster than _REST_MAX_MAG_TURN is no rest. Refusing every segment above
# 0.01 rad/s (sessions 6-14) had left swaying walkers with no rest for minutes
# (bench_standing_sway), and that check, made between the ends of a segment, never saw
# the 1.0 s segments of a stop after its first.
_REST_TURN_SIGNIFICANCE = 11.34
_REST_MAX_MAG_TURN = 0.05        # rad/s, relative field change per second
# The bias wanders with temperature; an old rest segment says less about the bias now, by
# config.bias_drift_per_s at least (rad/s per second of age; 2e-5, ~0.07 deg/s per minute).
# Given the board temperature, each rest is also moved along a line fitted to the rests'
# means against their temperatures (_temperature_model, config.bias_per_kelvin).
_REST_MAX_AGE_S = 600.0
_BIAS_STEP_SIGMA = 5.0           # newest rest this many sigma from the rest: a step, relearn
# A rest segment whose spread exceeds the quietest one by more than this factor was not
# still: a slow turn (0.5 deg/s about the field passes the magnetometer's check) or sway.
# Its excess is motion, which a mean over a second does not average out, so the excess
# deviation itself goes into the 1-sigma of its mean. On full_rotations two such segments
# (true rates 0.009-0.011 rad/s, spread 1.7-1.8x the quietest) had each looked like a bias
# step of 7 sigma, and the calibrator threw away every good rest before them.
_REST_SPREAD_SLACK = 1.3
# A rest spread is taken as at least this (rad/s, far below any MEMS gyro's noise): a gyro
# whose output does not vary at all (stuck, or a synthetic stream) otherwise gets a rest
# weight of 1e20 and a solve without finite values.
_MIN_REST_SPREAD = 1e-4
# Bias from the magnetometer in motion, scale kept: the raw field is preintegrated over
# ~1 s intervals with its hard-iron offset estimated jointly (the offset does not rotate
# with the body), so an uncalibrated magnetometer still serves. Its soft iron (up to ~8 %
# on these chips) scales the rotation-induced change, so each interval's noise grows with
# how far the field turned; intervals of straight walking carry the bias.
_MAG_INTERVAL_S = 1.0
_MIN_MAG_ROWS = 10
# Rows integrated with a bias further than this from the current one are dropped; the
# integration point moves only when the estimate moved by a quarter of it.
_MAX_LINEARISATION_ERROR = 0.02  # rad/s
# The gate of a solve refused for too little data so far (state 'collecting').
_COLLECTING_GATE = 'collecting'
_MAX_MOTION_BIAS_STD = 0.01      # rad/s: without rest, apply the mag-motion bias below this
_MAG_WINDOW_S = 60.0
_MAG_NOISE = 0.005               # per-axis 1-sigma of a mag sample, relative to |m|
_MAG_SOFT_IRON = 0.08            # relative error of a rotation-induced raw field change
# The latest mag reading comes with the next gyro sample: up to one gyro period late, so
# its timing error is taken as this fraction of the gyro period.
_MAG_LAG_PERIODS = 0.6
_MAG_JUMP = 0.2                  # relative change between consecutive readings: a new offset
# Gyro steps of an open mag interval are kept as rotation vectors and folded into its
# rotation in batches; a mag reading that never changes (a stuck sensor) keeps an interval
# open for ever, so this many steps at most wait to be folded in.
_MAX_PENDING_STEPS = 4096


_EYE3 = np.eye(3)
_FLOAT64 = np.dtype(np.float64)


class _RestSegment(NamedTuple):
    """One still stretch (1-2 s) of gyro samples, as kept for the solve."""

    mean: np.ndarray      # mean raw rate (3,)
    spread: float         # RMS deviation per axis about the mean
    count: int
    duration: float
    end_t: float
    turn: float           # the field's turn rate over it, 0 within noise (_rest_mag_turn)
    noise: float          # white noise per axis from the sample-to-sample steps (or inf)
    temperature: float = math.nan  # the board's, deg C, when it is given (add_temperature)


class GyroCalibrator:
    """Online gyroscope calibration with the OnlineCalibrator surface."""

    def __init__(self, config, initial=None):
        """Create a gyro calibrator from a CalibratorConfig with sensor 'gyro'."""
        config.validate()
        if config.sensor != 'gyro':
            raise ValueError(f'GyroCalibrator calibrates the gyro, not {config.sensor}')
        self.config = config
        self.samples_seen = 0
        self.samples_rejected_nonfinite = 0
        self.fits_accepted = 0
        self.fits_rejected = 0
        # static_gyro_std can only widen the noise-following cap (see _REST_GYRO_CAP).
        self._static = StaticDetector(accel_std=config.static_accel_std,
                                      gyro_std=max(config.static_gyro_std, _REST_GYRO_CAP),
                                      window_s=_REST_WINDOW_S,
                                      min_duration_s=min(config.static_window_s, 0.3),
                                      noise_ratio=_REST_NOISE_RATIO)
        self.reset()
        if initial is not None:
            self.load(initial)

    # ----------------------------------------------------------------- control

    def reset(self):
        """Forget all equations and the calibration (counters are kept)."""
        self._estimate = CalibrationEstimate.identity('gyro')
        self._candidate = None
        # (axis, scale, its 1-sigma, degrees turned) of the last scale taken from turns.
        self._turn_scale = None
        self._frozen = False
        self._loaded = False
        # A loaded calibration is a prior on the bias: [bias, its covariance, the time it was
        # first used (its age counts the drift from then), the board temperature its bias was
        # at (None: not known)], until a rest contradicts it.
        self._prior = None
        # The board's latest temperature (deg C), and the bias's temperature model of the
        # current solve (_temperature_model), None without one.
        self._temperature = None
        self._thermal = None
        # A loaded calibration's coefficient (rad/s per K) and its 1-sigma: the prior of the
        # temperature model in place of the datasheet's 0 +- config.bias_per_kelvin.
        self._thermal_prior = None
        # What the last load could not use (a hand-edited file's coefficient), or ''.
        self.load_note = ''
        self._rows = deque()
        # Normal equations of the motion rows in the window, kept as running sums so a
        # refit costs O(1) in the window length (a row leaving the window is subtracted).
        self._motion_info = np.zeros((6, 6))
        self._motion_rhs = np.zeros(6)
        self._rest = deque(maxlen=50)
        # The lowest spread of a rest segment so far: the gyro's own noise, nearly.
        self._quietest_spread = None
        # The per-sample state (rest sums, intervals, the mag preintegration) is kept in
        # Python floats: numpy costs ~1 us per operation on a 3-vector, and add_sample runs
        # for every IMU sample.
        self._start_rest_segment(None)
        self._rest_mag_origin = None
        self._intervals = {}
        self._mag_pre = None
        self._mag_last = None
        self._mag_rows = deque()
        self._mag_equations = None
        self._linear_d = np.zeros(3)
        self._rate_model_of = None
        self._rate_model = None
        self._rate_variances_of = None
        self._mag_offset = np.zeros(3)
        # Unit rotation axes of the motion rows, a ring of the newest window_size (the
        # coverage does not depend on their order; converting a deque of 3000 arrays to one
        # array costs ~1 ms at every refit).
        self._axes = np.empty((self.config.window_size, 3))
        self._axes_count = 0
        self._axes_next = 0
        self._last_t = None
        self._last_gyro = None
        self._last_fit_t = None
        # When the last fit was accepted (None: none since the reset); the processor sets it
        # again after it restarts a calibrator on a jump of the stamps.
        self.last_accept_t = None
        self._new_rows = 0
        self._accel_norm = None
        self._mag_of = None
        self._static.reset()

    def freeze(self, frozen):
        """Stop (True) or resume (False) adapting; the calibration stays applied."""
        self._frozen = bool(frozen)

    def load(self, estimate):
        """Apply an accepted gyro calibration."""
        if not isinstance(estimate, CalibrationEstimate) or estimate.sensor != 'gyro':
            raise ValueError('load needs a gyro CalibrationEstimate')
        if not estimate.accepted or estimate.dim != 3:
            raise ValueError('cannot load a rejected or planar gyro calibration')
        self._estimate = estimate
        self._linear_d = np.diag(estimate.matrix) * estimate.offset
        self._loaded = estimate.model != 'identity'
        self._prior = None
        covariance = _bias_covariance(estimate)
        if self._loaded and np.all(np.isfinite(covariance)) \
                and np.all(np.diag(covariance) > 0.0):
            covariance = 0.5 * (covariance + covariance.T)
            if not np.all(np.linalg.eigvalsh(covariance) > 0.0):
                # A file's covariance that is not positive definite: its 1-sigmas only.
                covariance = np.diag(np.diag(covariance))
            temperature = (estimate.extra or {}).get('temperature_c')
            self._prior = [np.array(estimate.offset, dtype=float), covariance, None,
                           float(temperature) if isinstance(temperature, (int, float))
                           and math.isfinite(temperature) else None]
        self._thermal_prior = _loaded_temperature_coefficient(estimate) \
            if self._loaded else None
        self.load_note = ''
        if self._loaded and self._thermal_prior is None \
                and 'bias_per_kelvin' in (estimate.extra or {}):
            self.load_note = ('its bias_per_kelvin is not three finite values with a '
                              'bias_per_kelvin_stddev above 0; the datasheet prior is used')
            # Not kept: the next save would write the damage back.
            self._estimate = replace(estimate, extra={
                key: value for key, value in estimate.extra.items()
                if key not in ('bias_per_kelvin', 'bias_per_kelvin_stddev')})

    # ----------------------------------------------------------------- samples

    def add_temperature(self, celsius):
        """Take the board's temperature (deg C, finite): the rests' bias is tied to it."""
        self._temperature = float(celsius)

    def add_sample(self, t, gyro_raw, accel_calibrated=None, mag_calibrated=None):
        """
        Offer one gyro sample with the latest calibrated accel / mag vectors (or None).

        Return True when the sample was usable (finite, time going forward).
        """
        self.samples_seen += 1
        gyro = _finite_or_none(gyro_raw)
        if gyro is None:
            self.samples_rejected_nonfinite += 1
            return False
        accel = _finite_or_none(accel_calibrated)
        # The magnetometer reference is the same array for the few IMU samples between two
        # magnetometer messages: its floats and norm are formed once per array.
        mag_of = self._mag_of
        if mag_calibrated is not None and mag_of is not None and mag_of[0] is mag_calibrated:
            mag, mag_norm = mag_of[1], mag_of[2]
        else:
            mag = _finite_or_none(mag_calibrated)
            mag_norm = None if mag is None else math.sqrt(
                mag[0] * mag[0] + mag[1] * mag[1] + mag[2] * mag[2])
            # Only arrays are kept (a caller may change a list in place).
            self._mag_of = (mag_calibrated, mag, mag_norm) \
                if type(mag_calibrated) is np.ndarray and mag is not None else None
        if self._last_t is not None and t <= self._last_t:
            if t < self._last_t:
                # The stamps went back (a bag looped, a clock reset): the accepted fit is as
                # old as it was, in the new time base.
                self.last_accept_t = accept_time_moved_back(self.last_accept_t, t - self._last_t)
                self._restart_segments()
            return False
        dt = 0.0 if self._last_t is None else t - self._last_t
        previous_gyro = self._last_gyro
        self._last_t, self._last_gyro = t, gyro
        if self._frozen:
            return True
        # accel and gyro are tuples of Python floats (_finite_or_none): no conversion.
        static = self._static.update_floats(t, accel, gyro)
        if static or self._rest_start is not None:
            # (Moving with no open rest segment, _track_rest has nothing to do.)
            self._track_rest(t, dt, gyro, static, mag, previous_gyro)
        if dt <= 0.0 or dt > _MAX_INTERVAL_S or previous_gyro is None:
            self._intervals.clear()
            self._mag_pre = None
            self._start_intervals(accel, mag)
            return True
        increment = (0.5 * (gyro[0] + previous_gyro[0]) * dt,
                     0.5 * (gyro[1] + previous_gyro[1]) * dt,
                     0.5 * (gyro[2] + previous_gyro[2]) * dt)
        self._preintegrate_mag(t, increment, dt, gyro, mag)
        accel_norm = None
        if accel is not None:
            accel_norm = math.sqrt(accel[0] * accel[0] + accel[1] * accel[1]
                                   + accel[2] * accel[2])
            # The slowly tracked magnitude that tells a still accelerometer interval.
            previous = self._accel_norm
            self._accel_norm = accel_norm if previous is None else (
                previous + 0.01 * (accel_norm - previous))
        self._extend_interval('accel', accel, accel_norm, increment, dt)
        self._extend_interval('mag', mag, mag_norm, increment, dt)
        return True

    def update(self, t):
        """Re-solve when due; return True when a new calibration was accepted."""
        # (No sample since time went backwards: the segments restart with the next one.)
        if self._frozen or self._last_t is None:
            return False
        if self._last_fit_t is not None and t < self._last_fit_t:
            self._last_fit_t = None
        if self._last_fit_t is not None and t - self._last_fit_t < self.config.refit_period_s:
            return False
        self._close_rest_segment(force=True)
        if not self._rest and self._new_rows < self.config.min_new_samples:
            return False
        if not self._rest and len(self._rows) < self.config.min_samples // 10:
            return False
        self._last_fit_t = t
        self._new_rows = 0
        self._thermal = self._temperature_model()
        self._forget_before_bias_step(t)
        candidate = self._solve()
        self._candidate = candidate
        if candidate.accepted:
            self._estimate = candidate
            self._loaded = False
            self.last_accept_t = t
            self.fits_accepted += 1
            return True
        self.fits_rejected += 1
        return False

    # ----------------------------------------------------------------- outputs

    @property
    def estimate(self):
        """Return the last accepted calibration (identity before any)."""
        return self._estimate

    @property
    def candidate(self):
        """Return the last solution attempted (may be rejected), or None."""
        return self._candidate

    @property
    def state(self):
        """Return one of 'collecting', 'converged', 'rejected', 'frozen'."""
        if self._frozen:
            return 'frozen'
        candidate = self._candidate
        if candidate is not None and not candidate.accepted:
            if candidate.extra.get('gate') == _COLLECTING_GATE \
                    and self._estimate.model == 'identity':
                return 'collecting'
            return 'rejected'
        if self._estimate.model != 'identity':
            return 'converged'
        return 'collecting'

    def apply(self, raw):
        """Return ``matrix @ (raw - bias)`` with the last accepted calibration."""
        return self.applier()(raw)

    def applier(self):
        """Return a function doing ``apply`` with the calibration accepted now (bound once)."""
        estimate = self._estimate
        asarray = np.asarray
        if estimate.model == 'identity':
            return lambda raw: asarray(raw, dtype=float).copy()
        offset, matrix_t = estimate.offset, estimate.matrix.T

        def apply(raw):
            return (asarray(raw, dtype=float) - offset) @ matrix_t
        return apply

    def rate_error_variances(self):
        """
        Return ``(sx^2, sy^2, sz^2, c^2)``: the variance a calibrated rate w gets per w^2.

        Axis i's rate carries ``s_i^2 w_i^2 + c^2 (|w|^2 - w_i^2)`` on top of
        ``calibrated_covariance``: the applied scale's 1-sigma (estimated, or the sensor's
        ``scale_sigma`` while not) and ``coupling_sigma`` for the couplings and misalignment
        the model leaves out. On a hip walk's turns (1-2 rad/s) that is the largest part.
        """
        estimate = self._estimate
        cached = self._rate_variances_of
        if cached is None or cached[0] is not estimate:
            scale_std = self._applied_scale_stddev(estimate)
            coupling = self.config.coupling_sigma
            self._rate_variances_of = cached = (estimate, tuple(
                float(v) ** 2 for v in scale_std) + (coupling * coupling,))
        return cached[1]

    def _applied_scale_stddev(self, estimate):
        """Return the 1-sigma (3,) of the scale ``estimate`` applies."""
        stored = estimate.extra.get('applied_scale_stddev') if estimate.model != 'identity' \
            else None
        prior = np.full(3, self.config.scale_sigma)
        # (A hand-edited file's value that is not three 1-sigmas: the sensor's tolerance.)
        try:
            stored = np.asarray(stored, dtype=float).reshape(3)
        except (TypeError, ValueError):
            return prior
        return np.where(np.isfinite(stored) & (stored >= 0.0), np.minimum(stored, prior),
                        prior)

    def calibrated_covariance(self, raw_cov):
        """
        Return the rate covariance: noise through the scale plus the bias uncertainty.

        The part that grows with the rate is ``rate_error_variances``'s.
        """
        raw_cov = np.asarray(raw_cov, dtype=float).reshape(3, 3)
        estimate = self._estimate
        if estimate.model == 'identity':
            # (What an uncalibrated rate may be off by is the processor's to add.)
            return raw_cov.copy()
        result = estimate.matrix @ (raw_cov + _bias_covariance(estimate)) @ estimate.matrix.T
        return 0.5 * (result + result.T)

    def status(self, t):
        """Return a CalibratorStatus saying what the gyro calibration rests on."""
        state = self.state
        estimate = self._estimate
        unit, scale = self.config.display_unit, self.config.display_scale
        rest_s = sum(segment.duration for segment in self._rest)

        if state == 'frozen':
            level, message = frozen_status(estimate.model != 'identity')
        elif state == 'rejected':
            level = 'WARN'  # (as the online calibrators' rejected fit)
            message = 'rejected: ' + self._candidate.reason
        elif state == 'collecting':
            level = 'WARN'
            message = (f'collecting: {rest_s:.1f} s at rest, {len(self._rows)} motion '
                       'intervals; ' + (self._candidate.reason if self._candidate is not None
                                        else 'hold still for a second or turn the sensor'))
        else:
            level = 'OK'
            message = 'converged: ' + (estimate.reason or 'bias from rest')
            if self._loaded:
                message = 'converged: loaded calibration, not yet refitted'
        values = {
            'state': state,
            'model': estimate.model,
            'offset': format_values(estimate.offset * scale),
            'matrix': format_values(estimate.matrix),
            'unit': unit,
            'offset_stddev': format_values(estimate.offset_stddev * scale),
            'coverage': f'{estimate.coverage:.3f}',
            'rest_seconds': f'{rest_s:.1f}',
            'motion_intervals': str(len(self._rows)),
            'samples': str(self.samples_seen),
            'samples_seen': str(self.samples_seen),
            'samples_rejected_nonfinite': str(self.samples_rejected_nonfinite),
            'fits_accepted': str(self.fits_accepted),
            'fits_rejected': str(self.fits_rejected),
            'time_since_accept': time_since_text(self.last_accept_t, t),
        }
        if self._temperature is not None:
            values['temperature'] = f'{self._temperature:.1f} C'
        extra = estimate.extra or {}
        if 'bias_per_kelvin' in extra:
            values['bias_per_kelvin'] = (
                format_values(np.asarray(extra['bias_per_kelvin']) * scale) + ' +- '
                + f"{extra['bias_per_kelvin_stddev'] * scale:.3g} {unit} per K")
        return CalibratorStatus(level=level, message=message, values=values)

    # ----------------------------------------------------------------- rest

    def _track_rest(self, t, dt, gyro, static, mag, previous_gyro):
        if static:
            if self._rest_start is None:
                self._start_rest_segment(t)
                previous_gyro = None
            rest_sum = self._rest_sum
            rest_sum[0] += gyro[0]
            rest_sum[1] += gyro[1]
            rest_sum[2] += gyro[2]
            self._rest_sq += gyro[0] * gyro[0] + gyro[1] * gyro[1] + gyro[2] * gyro[2]
            if previous_gyro is not None and 0.0 < dt <= _MAX_INTERVAL_S:
                x, y, z = (gyro[0] - previous_gyro[0], gyro[1] - previous_gyro[1],
                           gyro[2] - previous_gyro[2])
                self._rest_step_sq += x * x + y * y + z * z
                self._rest_steps += 1
            self._rest_count += 1
            self._track_rest_mag(t, mag)
        else:
            self._close_rest_segment()

    def _track_rest_mag(self, t, mag):
        """Add a new field reading to the rest segment's sums (readings held are skipped)."""
        if mag is None or mag == self._rest_mag_previous:
            return
        self._rest_mag_previous = mag
        sums = self._rest_mag_sums
        if sums is None:
            if not _norm3(mag) > 0.0:
                return
            self._rest_mag_origin = (t, mag)
            sums = self._rest_mag_sums = [0.0] * 12
        # mag is a 3-tuple of floats (_finite_or_none); the sums are written out (a
        # generator per sum cost more than the rest of the sample's rest tracking).
        origin_t, origin = self._rest_mag_origin
        s = t - origin_t
        x, y, z = mag[0] - origin[0], mag[1] - origin[1], mag[2] - origin[2]
        sums[0] += 1.0
        sums[1] += s
        sums[2] += s * s
        sums[3] += x
        sums[4] += y
        sums[5] += z
        sums[6] += s * x
        sums[7] += s * y
        sums[8] += s * z
        sums[9] += x * x
        sums[10] += y * y
        sums[11] += z * z

    def _rest_mag_turn(self):
        """
        Return how fast the field turned during the rest segment (rad/s), 0 within noise.

        The least-squares slope of the readings against time, less its noise, relative to
        the field; the noise is the readings' scatter about the line.
        """
        sums = self._rest_mag_sums
        if sums is None or sums[0] < 5.0:
            return 0.0
        count, sum_t, sum_tt = sums[0], sums[1], sums[2]
        time_spread = count * sum_tt - sum_t * sum_t
        if not time_spread > 0.0:
            return 0.0
        slope_sq = residual = 0.0
        mean = [0.0, 0.0, 0.0]
        for axis in range(3):
            total, moment, square = sums[3 + axis], sums[6 + axis], sums[9 + axis]
            slope = (count * moment - sum_t * total) / time_spread
            slope_sq += slope * slope
            residual += square - total * total / count - slope * slope * time_spread / count
            mean[axis] = self._rest_mag_origin[1][axis] + total / count
        slope_variance = max(residual, 0.0) / (3.0 * (count - 2.0)) * count / time_spread
        if slope_sq <= _REST_TURN_SIGNIFICANCE * slope_variance:
            return 0.0
        return math.sqrt((slope_sq - 3.0 * slope_variance) / (_norm3(mean) ** 2))

    def _close_rest_segment(self, force=False):
        """
        Store the current still segment if long enough and not turning fast.

        Kept as a _RestSegment.
        """
        if self._rest_start is None or self._last_t is None:
            return
        duration = self._last_t - self._rest_start
        turn = self._rest_mag_turn() if duration >= _MIN_REST_S else 0.0
        if (duration >= _MIN_REST_S and self._rest_count >= 10
                and turn <= _REST_MAX_MAG_TURN):
            mean = np.array(self._rest_sum) / self._rest_count
            spread = math.sqrt(
                max(self._rest_sq / self._rest_count - float(mean @ mean), 0.0) / 3.0)
            # Per axis: a step between two samples has twice the noise's variance.
            noise = (math.sqrt(self._rest_step_sq / (6.0 * self._rest_steps))
                     if self._rest_steps >= 10 else math.inf)
            self._rest.append(_RestSegment(
                mean, spread, self._rest_count, duration, self._last_t, turn, noise,
                math.nan if self._temperature is None else self._temperature))
            if self._quietest_spread is None or spread < self._quietest_spread:
                self._quietest_spread = spread
            self._new_rows += 1
        if not force or duration >= _MIN_REST_S:
            self._start_rest_segment(None if not force else self._last_t)

    def _start_rest_segment(self, start_t):
        """Empty the rest segment's sums; one starts at ``start_t`` (None: none open)."""
        self._rest_start = start_t
        self._rest_sum = [0.0, 0.0, 0.0]
        self._rest_sq = 0.0
        # Squared steps between consecutive rest samples: the white noise alone (a sway at
        # 0.2-0.6 Hz changes the rate by 2e-4 rad/s in a 10 ms step; the noise, 1e-2).
        self._rest_step_sq = 0.0
        self._rest_steps = 0
        self._rest_count = 0
        # Running sums of the segment's field readings against time, relative to its first
        # reading (_track_rest_mag).
        self._rest_mag_sums = self._rest_mag_previous = None

    def _rest_rates(self, t):
        """
        Return ``[(mean rate, 1-sigma per axis of that mean now, count, duration)]``.

        The 1-sigma is the white-noise error of the mean plus the drift the bias may have
        made since the segment ended; segments older than ``_REST_MAX_AGE_S`` are dropped.
        """
        while self._rest and t - self._rest[0].end_t > _REST_MAX_AGE_S:
            self._rest.popleft()
        drift = self._observed_drift_rate()
        rates = []
        for segment in self._rest:
            age = max(t - segment.end_t, 0.0)
            mean, thermal_variance = self._at_temperature_now(segment.mean,
                                                              segment.temperature)
            sigma = math.sqrt(self._rest_mean_variance(segment) + (drift * age) ** 2
                              + thermal_variance)
            rates.append((mean, sigma, segment.count, segment.duration))
        return rates

    def _temperature_model(self):
        """
        Return (temperature now, coefficient (3,), its variance) of the bias, or None.

        A straight line per axis through the rests' means against their temperature, its
        slope with the prior 0 +- ``config.bias_per_kelvin`` (the datasheet's drift), each
        rest weighted by its noise and by the wander its age allows besides the
        temperature's. A loaded calibration's own coefficient, when its 1-sigma is the
        smaller, is the prior instead: what an earlier run learnt from its rests holds from
        the first temperature on. None without a temperature or with ``bias_per_kelvin`` 0:
        the rests then age by time alone.
        """
        sigma = self.config.bias_per_kelvin
        now = self._temperature
        if not sigma > 0.0 or now is None:
            return None
        loaded = self._thermal_prior
        if loaded is not None and loaded[1] < sigma:
            sigma = loaded[1]
        else:
            loaded = None
        information = 1.0 / (sigma * sigma)
        segments = [segment for segment in self._rest if math.isfinite(segment.temperature)]
        if len(segments) < 2:
            return now, (np.zeros(3) if loaded is None else loaded[0].copy()), 1.0 / information
        drift = self.config.bias_drift_per_s
        weights = np.array([
            1.0 / (self._rest_mean_variance(segment)
                   + (drift * max(self._last_t - segment.end_t, 0.0)) ** 2)
            for segment in segments])
        temperatures = np.array([segment.temperature for segment in segments])
        means = np.array([segment.mean for segment in segments])
        total = float(weights.sum())
        spread = temperatures - float(weights @ temperatures) / total
        prior_information = information
        information += float(weights @ (spread * spread))
        moment = (weights * spread) @ (means - weights @ means / total)
        if loaded is not None:
            moment = moment + prior_information * loaded[0]
        return now, moment / information, 1.0 / information

    def _at_temperature_now(self, bias, temperature):
        """
        Return a bias seen at ``temperature`` (deg C) moved to the temperature of now.

        With the variance the move adds (per axis, the coefficient's times the difference
        squared); unmoved, 0, without a temperature model or with ``temperature`` unknown
        (None or NaN).
        """
        thermal = self._thermal
        if thermal is None or temperature is None or not math.isfinite(temperature):
            return bias, 0.0
        now, coefficient, variance = thermal
        difference = temperature - now
        return bias - coefficient * difference, variance * difference * difference

    def _common_rest_error(self, weights):
        """
        Return the error all the rest the solve leans on may share (rad/s, 1-sigma).

        ``weights`` are the rest segments' 1 / sigma^2 (``_rest_rates``), in their order.

        ``_rest_rates`` gives each segment its drift since it ended and its field's turn, as
        if independent; but segments of one stop drifted alike, and the 1.0 s segments of
        one slow steady turn are off alike, and the normal equations would divide either by
        their number (on a warming board the bias 1-sigma came out 2-3 times too small; on
        a turn of 0.04 rad/s taken for rest, 4 times). This is the drift rate times the
        segments' weighted age, and their weighted turn rate, each counted once; with the
        temperature, also the coefficient's 1-sigma times their weighted temperature
        difference from now (one coefficient moves them all).
        """
        ages = np.array([max(self._last_t - segment.end_t, 0.0) for segment in self._rest])
        turns = np.array([segment.turn for segment in self._rest])
        total = weights.sum()
        common = math.hypot(self._observed_drift_rate() * float(weights @ ages / total),
                            float(weights @ turns / total))
        if self._thermal is None:
            return common
        now, _, variance = self._thermal
        differences = np.array([segment.temperature - now
                                if math.isfinite(segment.temperature) else 0.0
                                for segment in self._rest])
        return math.hypot(common, math.sqrt(variance) * float(weights @ differences / total))

    def _common_error_covariance(self, d_covariance, rest_info, common_error, scale):
        """Return the bias covariance of the rest's common error, through the solve."""
        if not common_error > 0.0:
            return np.zeros((3, 3))
        # The share of d that comes from the rest rows, per axis.
        share = d_covariance @ rest_info[3:, 3:] / scale[:, None]
        result = common_error ** 2 * (share @ share.T)
        return 0.5 * (result + result.T)

    def _rest_mean_variance(self, segment):
        """Return the variance of a rest segment's mean: its noise, and motion beyond it."""
        spread = segment.spread
        variance = max(spread, _MIN_REST_SPREAD) ** 2 / segment.count
        variance += segment.turn * segment.turn
        # The gyro's noise: the quietest rest's spread, or the segment's own steps when a
        # walker who only ever stood swaying has given no quiet rest to compare with.
        quietest = self._quietest_spread
        floor = min(math.inf if quietest is None else quietest, segment.noise)
        variance += max(spread * spread - (_REST_SPREAD_SLACK * floor) ** 2, 0.0)
        return variance

    def _observed_drift_rate(self):
        """
        Return how fast the bias may wander now, rad/s per s.

        At least ``config.bias_drift_per_s``; more when the last two rest segments differ by
        more than their noise (a board warming up drifts ten times faster than that).
        """
        floor = self.config.bias_drift_per_s
        # Compare the newest rest with the latest one at least 10 s older: consecutive
        # pieces of one stop are too close in time to show a drift.
        if not self._rest:
            return floor
        newest = self._rest[-1]
        earlier = [segment for segment in self._rest if newest.end_t - segment.end_t >= 10.0]
        if not earlier:
            return floor
        older = earlier[-1]
        (newest_mean, newest_thermal), (older_mean, older_thermal) = (
            self._at_temperature_now(newest.mean, newest.temperature),
            self._at_temperature_now(older.mean, older.temperature))
        noise = 2.0 * math.sqrt(self._rest_mean_variance(older)
                                + self._rest_mean_variance(newest)
                                + newest_thermal + older_thermal)
        excess = max(float(np.max(np.abs(newest_mean - older_mean))) - noise, 0.0)
        return max(floor, excess / (newest.end_t - older.end_t))

    def _prior_bias(self):
        """
        Return the loaded calibration's bias and its covariance now, or None.

        Its covariance grows by the drift since it was first used: a file from yesterday
        is as old as the first sample after loading it says, no older.
        """
        prior = self._prior
        if prior is None:
            return None
        if prior[2] is None or self._last_t < prior[2]:
            prior[2] = self._last_t
        drift = self._observed_drift_rate() * (self._last_t - prior[2])
        bias, thermal_variance = self._at_temperature_now(prior[0], prior[3])
        return bias, prior[1] + (drift * drift + thermal_variance) * _EYE3

    def _prior_information(self, scale):
        """Return (information, information @ d) of the prior on d = scale * bias, or None."""
        prior = self._prior_bias()
        if prior is None:
            return None
        bias, covariance = prior
        information = np.linalg.inv(np.outer(scale, scale) * covariance)
        return information, information @ (scale * bias)

    def _forget_before_bias_step(self, t):
        """Drop the older rest and motion data when the newest rest contradicts them."""
        rates = self._rest_rates(t)
        if self._prior is not None and rates:
            # A loaded calibration the newest rest contradicts is a bias step since.
            bias, covariance = self._prior_bias()
            sigma = np.sqrt(np.diag(covariance))
            if np.max(np.abs(rates[-1][0] - bias) / np.hypot(rates[-1][1], sigma)) \
                    > _BIAS_STEP_SIGMA:
                self._prior = None
        if len(rates) < 2:
            return False
        newest_mean, newest_sigma = rates[-1][0], rates[-1][1]
        weights = np.array([1.0 / sigma ** 2 for _, sigma, _, _ in rates[:-1]])
        older = np.sum([w * mean for w, (mean, _, _, _) in zip(weights, rates[:-1])],
                       axis=0) / weights.sum()
        older_sigma = math.sqrt(1.0 / weights.sum())
        jump = np.abs(newest_mean - older) / math.hypot(newest_sigma, older_sigma)
        if np.max(jump) <= _BIAS_STEP_SIGMA:
            return False
        newest = self._rest[-1]
        self._rest.clear()
        self._rest.append(newest)
        self._rows.clear()
        self._motion_info[:] = 0.0
        self._motion_rhs[:] = 0.0
        self._axes_count = self._axes_next = 0
        return True

    def _restart_segments(self):
        self._rest_start = None
        self._intervals.clear()
        self._last_t = None
        self._last_gyro = None
        self._static.reset()

    # ----------------------------------------------------------------- motion

    def _start_intervals(self, accel, mag):
        for name, vector in (('accel', accel), ('mag', mag)):
            if vector is not None:
                norm = _norm3(vector)
                if norm > 0.0:
                    self._intervals[name] = [
                        (vector[0] / norm, vector[1] / norm, vector[2] / norm),
                        [0.0, 0.0, 0.0], 0.0, True]

    def _extend_interval(self, name, vector, norm, increment, dt):
        """Integrate one reference's interval ``[unit at start, sum of rate dt, T, usable]``."""
        interval = self._intervals.get(name)
        if vector is None or not norm > 0.0:
            self._intervals.pop(name, None)
            return
        if interval is None:
            self._intervals[name] = [(vector[0] / norm, vector[1] / norm, vector[2] / norm),
                                     [0.0, 0.0, 0.0], 0.0, True]
            return
        integrated = interval[1]
        x = integrated[0] = integrated[0] + increment[0]
        y = integrated[1] = integrated[1] + increment[1]
        z = integrated[2] = integrated[2] + increment[2]
        duration = interval[2] = interval[2] + dt
        if name == 'accel':
            still = abs(norm - self._accel_norm) <= (
                _ACCEL_STILL_TOLERANCE * self._accel_norm)
            interval[3] = interval[3] and still
        if math.sqrt(x * x + y * y + z * z) >= _MAX_INTERVAL_ANGLE \
                or duration >= _MAX_INTERVAL_S:
            # The unit vector at the end is needed only here (and when an interval opens).
            unit = (vector[0] / norm, vector[1] / norm, vector[2] / norm)
            if interval[3]:
                self._add_motion_rows(np.array(interval[0]), np.array(unit),
                                      np.array(integrated), interval[2])
            self._intervals[name] = [unit, [0.0, 0.0, 0.0], 0.0, True]

    def _preintegrate_mag(self, t, increment, dt, gyro, mag):
        """
        Integrate the rate between magnetometer samples; close an interval on a new sample.

        With ``dR`` the rotation of the interval (rate = S raw - d, linearised at the current
        d) and ``J`` its derivative by d, a world-fixed field obeys
        ``m1 - dR^T m0 = (I - dR^T) o + [dR^T (m0 - o)]x J (d - d_lin)``: linear in (d, o).
        """
        if mag is None:
            self._mag_pre = None
            return
        model_of = self._rate_model_of
        if model_of is None or self._estimate.matrix is not model_of[0] \
                or self._linear_d is not model_of[1]:
            self._current_rate_model()
        scale, linear_d = self._rate_model
        pre = self._mag_pre
        if pre is not None:
            # Only the rotation vector of the step is kept here; the rotation and its
            # Jacobian are formed for the whole interval when it closes (_add_mag_row).
            dts = pre['dts']
            pre['steps'].append((scale[0] * increment[0] - linear_d[0] * dt,
                                 scale[1] * increment[1] - linear_d[1] * dt,
                                 scale[2] * increment[2] - linear_d[2] * dt))
            dts.append(dt)
            if len(dts) >= _MAX_PENDING_STEPS:
                _fold_steps(pre)
            pre['duration'] += dt
            pre['period'] = dt
            pre['end'] = (gyro, scale, linear_d)
        last = self._mag_last
        is_new = last is None or mag != last
        if is_new and last is not None:
            # _norm3 of the change and of the last reading, written out (same arithmetic).
            cx, cy, cz = mag[0] - last[0], mag[1] - last[1], mag[2] - last[2]
            jumped = math.sqrt(cx * cx + cy * cy + cz * cz) > _MAG_JUMP * math.sqrt(
                last[0] * last[0] + last[1] * last[1] + last[2] * last[2])
        else:
            jumped = False
        if jumped:
            # Faster than any turn between two readings: the node switched from the raw to
            # a newly accepted mag calibration, or the hard iron stepped. The offset the
            # rows share is no longer one: start the window again.
            self._mag_rows.clear()
            self._mag_offset = np.zeros(3)
            self._mag_pre = None
        self._mag_last = mag
        if not is_new:
            return
        pre = self._mag_pre
        if pre is not None and pre['duration'] >= _MAG_INTERVAL_S:
            self._add_mag_row(t, pre, mag)
            pre = None
        if pre is None:
            self._mag_pre = {'start': np.array(mag), 'rotation': np.eye(3),
                             'jacobian': np.zeros((3, 3)), 'steps': [], 'dts': [],
                             'duration': 0.0, 'linear_d': self._linear_d, 'scale': scale,
                             'start_rate': _rate_norm(gyro, scale, linear_d),
                             'end': None, 'period': dt}

    def _current_rate_model(self):
        """Return (scale, d at the linearisation point) as float tuples, cached."""
        key = (self._estimate.matrix, self._linear_d)
        if self._rate_model_of is None or key[0] is not self._rate_model_of[0] \
                or key[1] is not self._rate_model_of[1]:
            self._rate_model_of = key
            self._rate_model = (tuple(np.diag(key[0]).tolist()),
                                tuple(np.asarray(key[1], dtype=float).tolist()))
        return self._rate_model

    def _add_mag_row(self, t, pre, mag):
        """Store one closed interval; its equation is formed at the solve (relinearised)."""
        _fold_steps(pre)
        rotation_t = pre['rotation'].T
        jacobian = pre['jacobian']
        predicted = rotation_t @ pre['start']
        field = float(_norm(pre['start']))
        change = float(_norm(predicted - pre['start']))
        end_rate = 0.0 if pre['end'] is None else _rate_norm(*pre['end'])
        variance = (2.0 * (_MAG_NOISE * field) ** 2 + (_MAG_SOFT_IRON * change) ** 2
                    + ((pre['start_rate'] ** 2 + end_rate ** 2)
                       * (_MAG_LAG_PERIODS * pre['period'] * field) ** 2))
        end = np.array(mag)
        # Two figures every solve takes from every row, formed once here: the rotation
        # vector of the interval (_turn_axis_scale; scipy converts each matrix on its own,
        # so one at a time gives the batch's bits) and the end field's norm.
        rotvec = Rotation.from_matrix(np.array(rotation_t.T)).as_rotvec()
        self._mag_rows.append((t, rotation_t, jacobian, pre['start'], end,
                               pre['linear_d'], 1.0 / variance, pre['scale'],
                               pre['duration'], rotvec, _norm(end)))
        while self._mag_rows and t - self._mag_rows[0][0] > _MAG_WINDOW_S:
            self._mag_rows.popleft()
        self._new_rows += 1

    def _mag_normal_equations(self):
        """
        Return the (d, o) normal equations of the magnetometer rows, or None if too few.

        Each row is formed with the current mag offset estimate; rows integrated with a
        bias far from the current one are dropped (the first-order model would bias them).
        """
        current = self._linear_d
        while self._mag_rows and np.max(np.abs(self._mag_rows[0][5] - current)) > \
                _MAX_LINEARISATION_ERROR:
            self._mag_rows.popleft()
        if len(self._mag_rows) < _MIN_MAG_ROWS:
            return None
        linear_d = np.array([row[5] for row in self._mag_rows])
        keep = np.max(np.abs(linear_d - current), axis=1) <= _MAX_LINEARISATION_ERROR
        rows = [row for row, kept in zip(self._mag_rows, keep) if kept]
        if len(rows) < _MIN_MAG_ROWS:
            return None
        # All rows at once (a window holds up to a minute of 1 s rows): per row,
        # design = [[R^T (m0 - o)]x J, I - R^T], target = m1 - R^T m0 + [R^T (m0 - o)]x J d_lin.
        rotation_t = np.array([row[1] for row in rows])
        jacobian = np.array([row[2] for row in rows])
        start = np.array([row[3] for row in rows])
        end = np.array([row[4] for row in rows])
        linear_d = linear_d[keep]
        weight = np.array([row[6] for row in rows])
        turned = _skew_rows(np.einsum('kij,kj->ki', rotation_t, start - self._mag_offset)
                            ) @ jacobian
        design = np.concatenate([turned, _EYE3 - rotation_t], axis=2)
        target = (end - np.einsum('kij,kj->ki', rotation_t, start)
                  + np.einsum('kij,kj->ki', turned, linear_d))
        info = np.einsum('k,kij,kil->jl', weight, design, design)
        rhs = np.einsum('k,kij,ki->j', weight, design, target)
        return info, rhs, rows

    def _move_linearisation(self, scaled_bias):
        scaled_bias = np.asarray(scaled_bias, dtype=float)
        if np.max(np.abs(scaled_bias - self._linear_d)) > 0.25 * _MAX_LINEARISATION_ERROR:
            self._linear_d = scaled_bias.copy()

    def _mag_bias_information(self):
        """Return (information, rhs) of d from the magnetometer rows, the offset eliminated."""
        equations = self._mag_normal_equations()
        self._mag_equations = equations
        if equations is None:
            return np.zeros((3, 3)), np.zeros(3)
        info, rhs, rows = equations
        info = info.copy()
        # A weak prior keeps the offset directions that yaw-only motion leaves open finite.
        field = float(np.median([row[10] for row in rows]))
        info[3:, 3:] += np.eye(3) / (100.0 * field) ** 2
        coupling = info[:3, 3:] @ np.linalg.inv(info[3:, 3:])
        reduced = info[:3, :3] - coupling @ info[3:, :3]
        reduced_rhs = rhs[:3] - coupling @ rhs[3:]
        return 0.5 * (reduced + reduced.T), reduced_rhs

    def _update_mag_offset(self, scaled_bias):
        """Re-estimate the mag offset given d, and move the linearisation point to d."""
        self._move_linearisation(scaled_bias)
        if self._mag_equations is None:
            return
        info, rhs, _ = self._mag_equations
        offset_info = info[3:, 3:] + np.eye(3) * 1e-6 * np.trace(info[3:, 3:])
        try:
            self._mag_offset = np.linalg.solve(offset_info, rhs[3:] - info[3:, :3] @ scaled_bias)
        except np.linalg.LinAlgError:
            pass

    def _add_motion_rows(self, start, end, integrated, duration):
        """Append the 3 equations ``du = u x (diag(G) s - d T)`` of one interval."""
        middle = 0.5 * (start + end)
        cross = _skew(middle)
        design = np.hstack([cross @ np.diag(integrated), -cross * duration])
        weight = 1.0 / (2.0 * _REFERENCE_NOISE ** 2)
        if len(self._rows) >= self.config.window_size:
            old_design, old_change = self._rows.popleft()
            self._motion_info -= weight * old_design.T @ old_design
            self._motion_rhs -= weight * old_design.T @ old_change
        self._rows.append((design, end - start))
        self._motion_info += weight * design.T @ design
        self._motion_rhs += weight * design.T @ (end - start)
        self._axes[self._axes_next] = integrated / max(_norm(integrated), 1e-12)
        self._axes_next = (self._axes_next + 1) % len(self._axes)
        self._axes_count = min(self._axes_count + 1, len(self._axes))
        self._new_rows += 1

    # ----------------------------------------------------------------- solve

    def _solve(self):
        """
        Return a CalibrationEstimate from the rest segments and motion equations.

        Each rest segment says the mean rate is the bias (rows ``diag(mean) s - d = 0``);
        the motion rows of the window tie bias and scale together. When the scale is not
        determined to ``_MAX_SCALE_STD`` the bias is estimated from rest alone with the
        scale kept at its current value (the motion rows then lean on references of
        unknown quality: an uncalibrated magnetometer's unit vector is not world-fixed),
        and the scale 1-sigma is reported so the status says why the scale waits.
        """
        rest_info = np.zeros((6, 6))
        rest_rhs = np.zeros(6)
        rates = self._rest_rates(self._last_t)
        if rates:
            # Per segment block = [diag(mean), -I] / sigma, so block^T block is
            # [[diag(mean^2), -diag(mean)], [-diag(mean), I]] / sigma^2: summed at once.
            means = np.array([rate[0] for rate in rates])
            variances = np.array([rate[1] for rate in rates])[:, None] ** 2
            rest_info[:3, :3] = np.diag(np.sum(means * means / variances, axis=0))
            rest_info[:3, 3:] = rest_info[3:, :3] = np.diag(np.sum(-means / variances, axis=0))
            rest_info[3:, 3:] = np.eye(3) * float(np.sum(1.0 / variances))
        common_error = self._common_rest_error(1.0 / variances[:, 0]) if rates else 0.0
        if not self._rows and not self._rest:
            return self._not_yet('no rest and no motion data yet')
        current_scale = np.diag(self._estimate.matrix).copy()
        information = rest_info + self._motion_info
        rhs = rest_rhs + self._motion_rhs
        prior = self._prior_information(current_scale)
        if prior is not None:
            information[3:, 3:] += prior[0]
            rhs[3:] += prior[1]
        scale_std = np.full(3, np.inf)
        covariance = None
        if self._rows:
            try:
                covariance = np.linalg.inv(information)
                scale_std = np.sqrt(np.clip(np.diag(covariance)[:3], 0.0, np.inf))
            except np.linalg.LinAlgError:
                covariance = None
        # The 1-sigma of the scale applied: what this solve estimates, else what the kept
        # scale had (the sensor's tolerance until a solve has estimated it).
        applied_scale_std = self._applied_scale_stddev(self._estimate)
        if covariance is not None and np.all(scale_std < _MAX_SCALE_STD):
            applied_scale_std = scale_std.copy()
            solution = covariance @ rhs
            scale, scaled_bias = solution[:3], solution[3:]
            bias = scaled_bias / scale
            jacobian = np.hstack([np.diag(-scaled_bias / scale ** 2), np.diag(1.0 / scale)])
            bias_cov = jacobian @ covariance @ jacobian.T + self._common_error_covariance(
                covariance[3:, 3:], rest_info, common_error, scale)
            self._move_linearisation(scaled_bias)
            reason = 'bias and scale from motion' + (' and rest' if self._rest else '')
        else:
            # Scale fixed: the rest rows reduce to d = diag(mean) s per segment; the
            # magnetometer rows add their information on d, the mag offset eliminated.
            mag_info, mag_rhs = self._mag_bias_information()
            reduced_info = rest_info[3:, 3:] + mag_info
            reduced_rhs = -rest_info[3:, :3] @ current_scale + mag_rhs
            if prior is not None:
                reduced_info = reduced_info + prior[0]
                reduced_rhs = reduced_rhs + prior[1]
            if not self._rest and not (
                    np.linalg.eigvalsh(mag_info)[0] > 1.0 / _MAX_MOTION_BIAS_STD ** 2):
                if np.linalg.eigvalsh(mag_info)[0] > 1.0 / _MAX_LINEARISATION_ERROR ** 2:
                    # Not good enough to apply, but a better point to integrate around.
                    self._update_mag_offset(np.linalg.solve(mag_info, mag_rhs))
                return self._not_yet(
                    'motion does not determine the scale yet (1-sigma '
                    f'{np.max(scale_std):.1%}) nor the bias, and no rest seen: hold still '
                    'for a second')
            scaled_cov = np.linalg.inv(reduced_info)
            scaled_bias = scaled_cov @ reduced_rhs
            scale = current_scale
            turn = self._turn_axis_scale(scale, scaled_bias)
            if turn is not None:
                # The rest rows tie d to the scale (d = diag(mean) s): solve d again.
                scale, axis, scale_std[axis], turned = turn
                applied_scale_std[axis] = scale_std[axis]
                rescaled = self._prior_information(scale)
                scaled_bias = scaled_cov @ (-rest_info[3:, :3] @ scale + mag_rhs
                                            + (0.0 if rescaled is None else rescaled[1]))
            self._update_mag_offset(scaled_bias)
            bias = scaled_bias / scale
            bias_cov = (scaled_cov / np.outer(scale, scale)
                        + self._common_error_covariance(scaled_cov, rest_info, common_error,
                                                        scale))
            mag_used = len(self._mag_rows) >= _MIN_MAG_ROWS
            source = ('rest and magnetometer motion' if self._rest and mag_used
                      else 'rest' if self._rest else 'magnetometer motion')
            if turn is not None:
                self._turn_scale = (axis, float(scale[axis]), float(scale_std[axis]),
                                    float(np.degrees(turned)))
            if self._turn_scale is not None and scale[self._turn_scale[0]] == \
                    self._turn_scale[1]:
                axis, _, scale_std[axis], degrees = self._turn_scale
                reason = (f'bias from {source}, scale about {"xyz"[axis]} from '
                          f'{degrees:.0f} deg of turns seen by the magnetometer')
            else:
                reason = f'bias from {source}, scale kept' + _motion_scale_note(
                    np.max(scale_std) if self._rows else None)
        if prior is not None:
            reason += ', the loaded calibration as a prior'
        if not (np.isfinite(bias).all() and np.isfinite(scale).all()):
            # (A gyro whose output never varies gave this: a stuck chip, a synthetic stream.)
            return self._rejected('the solve gave no finite bias or scale')
        bias_std = np.sqrt(np.clip(np.diag(bias_cov), 0.0, np.inf))
        axes = self._axes[:self._axes_count]
        coverage = coverage_fraction(np.vstack([axes, -axes])) if self._axes_count else 0.0
        estimate = CalibrationEstimate(
            sensor='gyro', model='gyro', offset=bias, matrix=np.diag(scale), field=0.0,
            samples_used=len(self._rows) + sum(segment.count for segment in self._rest),
            offset_stddev=bias_std, coverage=coverage, reason=reason, covariance=bias_cov,
            extra={'scale_stddev': [float(v) for v in scale_std],
                   'applied_scale_stddev': [float(v) for v in applied_scale_std],
                   'rest_segments': len(self._rest), 'motion_intervals': len(self._rows)})
        noise = self._white_noise_stddev()
        if noise is not None:
            estimate.extra['noise_stddev'] = noise
        if self._thermal is not None:
            # The temperature the bias is at: a file loaded at another one is moved.
            now, coefficient, variance = self._thermal
            estimate.extra['temperature_c'] = now
            estimate.extra['bias_per_kelvin'] = [float(v) for v in coefficient]
            estimate.extra['bias_per_kelvin_stddev'] = math.sqrt(variance)
        if not (np.all(scale > _SCALE_BOUNDS[0]) and np.all(scale < _SCALE_BOUNDS[1])):
            estimate.status = 'rejected'
            estimate.reason = (f'scale {format_values(scale)} outside {_SCALE_BOUNDS[0]}..'
                               f'{_SCALE_BOUNDS[1]}')
        return estimate

    def _white_noise_stddev(self):
        """
        Return the gyro's white noise per axis (rad/s) measured at rest, or None.

        The median over the window's rest segments of the sample-to-sample steps' noise
        (a swaying stand leaves it alone, see ``_start_rest_segment``); without a rest in
        the window, the applied estimate's (an earlier solve's, or the loaded file's).
        """
        noises = [segment.noise for segment in self._rest if math.isfinite(segment.noise)]
        if noises:
            return float(statistics.median(noises))
        return measured_noise_stddev(self._estimate)

    def _turn_axis_scale(self, scale, scaled_bias):
        """
        Return (scale, axis index, its 1-sigma, turned angle) from the turns, or None.

        A board that keeps one tilt (on the hip) turns about one axis, and over its turns
        the magnetometer says how far it turned: per 1 s row, the angle about that axis
        from the gyro's predicted field to the measured one is the gyro's error. The rows
        fix the scale along the axis (an error there turns into a heading error after every
        turn: 2 % is 3.6 deg after a U-turn); the other axes only rock and keep theirs.
        A heading error of the compass calibration that follows the heading cancels over
        full turns, so at least ``_MIN_TURN_FOR_SCALE`` of turning is needed; the angles of
        an uncalibrated compass (hard iron) follow the gyro's only loosely, so the rows
        must agree with one scale to ``_MAX_TURN_RESIDUAL``.
        """
        rows = [row for row in self._mag_rows if len(row) > 8]
        if len(rows) < _MIN_MAG_ROWS:
            return None
        vectors = np.array([row[9] for row in rows])
        _, eigenvectors = np.linalg.eigh(vectors.T @ vectors)
        axis_vector = eigenvectors[:, -1]
        axis = int(np.argmax(np.abs(axis_vector)))
        if abs(axis_vector[axis]) < _MIN_TURN_AXIS_ALIGNMENT:
            return None
        axis_vector = axis_vector * math.copysign(1.0, axis_vector[axis])
        gyro_angle = vectors @ axis_vector
        across = _EYE3 - np.outer(axis_vector, axis_vector)
        predicted = np.einsum('kij,kj->ki', np.array([row[1] for row in rows]),
                              np.array([row[3] for row in rows])) @ across
        measured = np.array([row[4] for row in rows]) @ across
        # The angle about the axis from the predicted field to the measured one.
        error = np.arctan2(np.cross(predicted, measured) @ axis_vector,
                           np.einsum('ij,ij->i', predicted, measured))
        duration = np.array([row[8] for row in rows])
        used_bias = np.array([row[5] for row in rows]) @ axis_vector
        used_scale = np.array([row[7][axis] for row in rows])
        # Turned angle = s g - d T, with g the raw rate integrated along the axis.
        raw = (gyro_angle + used_bias * duration) / used_scale
        turned = gyro_angle - error + float(scaled_bias @ axis_vector) * duration
        information = float(raw @ raw)
        total = float(np.sum(np.abs(gyro_angle)))
        if total < _MIN_TURN_FOR_SCALE or not information > 0.0:
            return None
        estimate = float(raw @ turned) / information
        residual = turned - estimate * raw
        if math.sqrt(float(residual @ residual) / information) > _MAX_TURN_RESIDUAL:
            return None
        if not _SCALE_BOUNDS[0] < estimate < _SCALE_BOUNDS[1]:
            return None
        sigma = math.sqrt(float(residual @ residual) / max(len(rows) - 1, 1) / information)
        new_scale = np.array(scale, dtype=float)
        new_scale[axis] = estimate
        return new_scale, axis, sigma, total

    def _rejected(self, reason, gate=None):
        return CalibrationEstimate(sensor='gyro', model='identity', offset=np.zeros(3),
                                   matrix=np.eye(3), field=0.0, status='rejected',
                                   reason=reason, extra={'gate': gate} if gate else {})

    def _not_yet(self, reason):
        # Too little data, not bad data: the status says collecting (WARN), not ERROR.
        return self._rejected(reason, gate=_COLLECTING_GATE)


def _norm(vector):
    """Return the Euclidean norm of a 3-vector (np.linalg.norm costs ~4 us a call)."""
    return math.sqrt(float(vector @ vector))


def _bias_covariance(estimate):
    """
    Return an estimate's 3x3 bias covariance.

    From its 1-sigma when it has none, an axis without a finite 1-sigma counting 0 (a
    loaded prior then needs every variance > 0, so such an estimate gives none).
    """
    covariance = estimate.covariance
    if covariance is not None and np.shape(covariance) == (3, 3):
        return np.asarray(covariance, dtype=float)
    stddev = np.asarray(estimate.offset_stddev, dtype=float)
    return np.diag(np.where(np.isfinite(stddev), stddev, 0.0) ** 2)


def _norm3(vector):
    """Return the Euclidean norm of a 3-sequence of Python floats."""
    return math.sqrt(vector[0] * vector[0] + vector[1] * vector[1] + vector[2] * vector[2])


def _rate_norm(gyro, scale, linear_d):
    """Return ``|diag(scale) gyro - d|`` (floats)."""
    x = scale[0] * gyro[0] - linear_d[0]
    y = scale[1] * gyro[1] - linear_d[1]
    z = scale[2] * gyro[2] - linear_d[2]
    return math.sqrt(x * x + y * y + z * z)


def _exp_so3(rotation_vectors):
    """Return the rotation matrices (N, 3, 3) of rotation vectors (N, 3) (Rodrigues)."""
    angle = np.sqrt(np.einsum('ij,ij->i', rotation_vectors, rotation_vectors))
    cross = _skew_rows(rotation_vectors)
    small = angle < 1e-8
    safe = np.where(small, 1.0, angle)
    first = np.where(small, 1.0, np.sin(safe) / safe)
    second = np.where(small, 0.0, (1.0 - np.cos(safe)) / safe ** 2)
    return (_EYE3 + first[:, None, None] * cross
            + second[:, None, None] * (cross @ cross))


def _fold_steps(pre):
    """Fold an open mag interval's pending gyro steps into its rotation and Jacobian."""
    if not pre['dts']:
        return
    rotation, jacobian = _preintegrate(pre['steps'], pre['dts'])
    # Continuing the recursion from (R0, J0) over the new steps gives (R0 R, R^T J0 + J).
    pre['jacobian'] = rotation.T @ pre['jacobian'] + jacobian
    pre['rotation'] = pre['rotation'] @ rotation
    pre['steps'], pre['dts'] = [], []


def _preintegrate(steps, dts):
    """
    Return the rotation ``R = dR_1 ... dR_N`` of N >= 1 steps and its Jacobian by d.

    The step recursion ``J_k = dR_k^T J_(k-1) - I dt_k`` (J_0 = 0) sums to
    ``J_N = -R^T sum_k dt_k R_k`` with ``R_k = dR_1 ... dR_k``, so one prefix product over
    the interval (log2 N batched products) replaces a 3x3 product per sample.
    """
    rotations = _exp_so3(np.array(steps, dtype=float))
    shift = 1
    while shift < len(dts):
        rotations[shift:] = rotations[:-shift] @ rotations[shift:]
        shift *= 2
    rotation = rotations[-1]
    jacobian = -rotation.T @ np.einsum('k,kij->ij', np.array(dts, dtype=float), rotations)
    return rotation, jacobian


def _skew(vector):
    x, y, z = vector
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def _skew_rows(vectors):
    """Return the cross-product matrices (N, 3, 3) of vectors (N, 3)."""
    x, y, z = vectors.T
    zero = np.zeros_like(x)
    return np.stack([zero, -z, y, z, zero, -x, -y, x, zero], axis=1).reshape(-1, 3, 3)


def _loaded_temperature_coefficient(estimate):
    """
    Return a saved estimate's ``(bias_per_kelvin (3,), its 1-sigma)``, or None.

    None when it has none, or not three finite values with a finite 1-sigma above 0 (a
    hand-edited file).
    """
    extra = estimate.extra or {}
    try:
        coefficient = np.array(extra['bias_per_kelvin'], dtype=float)
        stddev = float(extra['bias_per_kelvin_stddev'])
    except (KeyError, TypeError, ValueError):
        return None
    if coefficient.shape != (3,) or not np.all(np.isfinite(coefficient)) \
            or not (math.isfinite(stddev) and stddev > 0.0):
        return None
    return coefficient, stddev


def _motion_scale_note(scale_std):
    """Return what the motion says of the scale: its 1-sigma, once it says anything."""
    if scale_std is None:
        return ''
    if not scale_std < 1.0:
        # (The first seconds' 1-sigma read 10610.6 % beside 'converged'.)
        return ' (motion does not determine the scale yet)'
    return f' (motion scale 1-sigma {scale_std:.1%})'


def _finite_or_none(vector):
    """Return a finite 3-vector as a tuple of Python floats, else None."""
    if vector is None:
        return None
    if type(vector) is np.ndarray and vector.dtype is _FLOAT64 and vector.shape == (3,):
        # What the node passes, three times per IMU sample: no asarray, no reshape.
        x, y, z = vector.tolist()
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
            return None
        return x, y, z
    values = np.asarray(vector, dtype=float)
    if values.shape != (3,):
        values = values.reshape(-1)
        if values.size != 3:
            return None
    x, y, z = values.tolist()
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
        return None
    return x, y, z
