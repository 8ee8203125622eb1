"""
Online calibration of one accelerometer or magnetometer from natural motion.

``OnlineCalibrator`` keeps a diverse sliding window of raw samples (sample_window.py),
refits it every ``refit_period_s`` with ``fit_calibration`` and applies the last accepted
fit. Its state says what it is doing:

- ``collecting``: not enough samples or coverage yet (the status names the axis to turn);
- ``converged``: a calibration is applied and the data agree with it;
- ``disturbed``: live magnitudes after calibration leave the field by more than
  ``disturbance_tolerance`` (a magnet nearby, a jolt); those samples stay out of the window
  and the calibration is kept;
- ``rejected``: the newest fit failed a gate (the reason is in the status); the last good
  calibration stays applied;
- ``frozen``: adaptation stopped on request, the calibration is still applied.

A bias step (a temperature jump, a new magnet fixed to the board) first looks like a
disturbance. All samples since the disturbance began are kept apart; once it has lasted
``relearn_after_s`` and those samples alone give a fit that passes every gate (a moving
magnet or a changing field does not), that fit is accepted and they become the window.
So a step is relearned ``relearn_after_s`` (20 s for the magnetometer, 30 s for the
accelerometer by default) after it began, provided the motion covers enough of the sphere.

Walking with the magnetometer on the hip gives a band (yaw over 360 deg, a few degrees of
tilt) that covers under 20 % of the sphere. There the magnetometer is fitted with a prior
(``FitPrior``): the full model regularised around a reference calibration (the loaded one
or the last full fit; identity for a fresh board), so the horizontal offset and soft iron
come from the band while the z terms and the offset along the ring's axis stay at the
reference's. Such a band fit is accepted when it passes the gates and is better determined
than the applied calibration (or refines an earlier band fit); the status then says which
directions are poorly observed. With each magnetometer sample the caller may pass the up
direction its accelerometer saw (``up``); a band fit is then turned so that the field keeps
one angle to gravity (gravity_alignment.py), which fixes the ring's tilt, the part of a band
calibration the heading depends on and the band alone cannot see.
"""
from dataclasses import replace
import math

from calib3d_ros.estimation.calibration_model import CalibrationEstimate
from calib3d_ros.estimation.calibrator_config import (
    accept_time_moved_back, CalibratorConfig, CalibratorStatus, format_values, frozen_status,
    seconds_since, STATES, time_since_text)
from calib3d_ros.estimation.coverage import hint_from_cells, occupied_cells
from calib3d_ros.estimation.ellipsoid_fit import (
    algebraic_sphere, bias_correction_applies, estimate_bias_shift, fit_calibration, FitError,
    FitPrior, gross_outlier_mask, PRIOR_MAX_OFFSET_STD, shifted_by)
from calib3d_ros.estimation.gravity_alignment import MIN_ALIGNED_SAMPLES, tilt_alignment
from calib3d_ros.estimation.gyro_calibration import GyroCalibrator
from calib3d_ros.estimation.ring import ring_geometry
from calib3d_ros.estimation.sample_window import SampleWindow
from calib3d_ros.estimation.static_detector import StaticDetector
from calib3d_ros.estimation.tilt_tracking import horizontal_magnitude, planar_fit_arguments
import numpy as np

__all__ = ['CalibratorConfig', 'CalibratorStatus', 'GyroCalibrator', 'OnlineCalibrator',
           'STATES', 'make_calibrator']

# Time constant of the running fraction of disturbed samples, and its thresholds.
_DISTURBANCE_TAU_S = 1.0
_DISTURBED_ABOVE = 0.5
_CLEAR_BELOW = 0.1
# A disturbance episode also lasts while the calibrated magnitudes spread wide (running RMS
# of the relative deviation above this fraction of the tolerance): a hard-iron step of a
# quarter of the field leaves the tolerance in only some orientations, and ending the
# episode whenever the board faces the others let the new offset leak into the window.
_SPREAD_FRACTION = 0.5
_COLLECTING_GATES = ('min_samples', 'min_coverage', 'degenerate', 'max_offset_stddev')
# Rotation hints remembered per cell mask (a mask is 80 bytes).
_HINT_CACHE_SIZE = 256
# 1-sigma of the soft-iron shape around the applied calibration in a band (regularised)
# fit: the order of a magnetometer's cross-coupling, so the unobserved z terms stay put.
BAND_SHAPE_SIGMA = 0.02
# 1-sigma of the offset around its prior (fraction of the field radius). The prior sits on
# the ring's axis at the reference's offset: across the axis that is the ring's own centre,
# which the data fix far better; along it nothing but the prior can tell, since every
# point of the axis is equidistant from the ring. The walker's rocking (a few degrees)
# thickens the ring, but its curvature over a few degrees is below the noise: with 0.5 (a
# fresh board's hard iron, FRESH_...) those few degrees moved a loaded calibration's z
# offset by 10-40 uT from one refit to the next, and its field from 53 to 23 uT (the
# attitude filter then refused the compass). So the offset along the axis is held once a
# calibration is the reference, or when the fit is turned square to gravity afterwards
# (then that offset only moves the field's vertical part, not the heading). The fresh
# sigma remains for a compass without ups, where the ring's tilt and that offset trade.
FRESH_BAND_OFFSET_SIGMA = 0.5
BAND_OFFSET_SIGMA = 0.05
# A bias correction estimated this recently for the same model and about the same coverage
# is applied again instead of bootstrapped anew: applied fits follow each other every refit
# on a disturbed or turning board, and a bootstrap for each (then 8 refits) made the
# magnetic-disturbance bag's replay 1.7x as long.
BIAS_SHIFT_REUSE_S = 10.0
BIAS_SHIFT_REUSE_COVERAGE = 0.05


def make_calibrator(config, initial=None):
    """Return the calibrator class that fits ``config.sensor``, constructed."""
    if config.sensor == 'gyro':
        return GyroCalibrator(config, initial)
    return OnlineCalibrator(config, initial)


class OnlineCalibrator:
    """Continuous calibration of an accelerometer or magnetometer (3D or planar)."""

    def __init__(self, config, initial=None):
        """Create a calibrator; ``initial`` is an accepted calibration to start from."""
        config.validate()
        if config.sensor == 'gyro':
            raise ValueError('use GyroCalibrator for the gyroscope')
        self.config = config
        self.samples_seen = 0
        self.samples_rejected_nonfinite = 0
        self.samples_rejected_motion = 0
        self.samples_disturbed = 0
        self.fits_accepted = 0
        self.fits_rejected = 0
        # The accelerometer calibration that maps the stored ``up`` samples (raw specific
        # force) into the frame the dead reckoning tilts with; set by the owner.
        self.gravity_calibration = None
        self._static = StaticDetector(accel_std=config.static_accel_std,
                                      gyro_std=config.static_gyro_std,
                                      window_s=config.static_window_s)
        self.reset()
        if initial is not None:
            self.load(initial)

    # ----------------------------------------------------------------- control

    def reset(self):
        """Forget the window, the calibration and the disturbance history (not counters)."""
        self._dim = None
        self._window = None
        self._relearn = None
        self._estimate = CalibrationEstimate.identity(self.config.sensor)
        self._band_reference = None
        # (t, model, coverage, shift) of the last bootstrap (ellipsoid_fit.estimate_bias_shift).
        self._bias_shift = None
        self._candidate = None
        self._loaded = False
        self._frozen = False
        self._last_fit_t = None
        # When the last fit was accepted (None: none since the reset); the processor sets it
        # again after it restarts a calibrator on a jump of the stamps.
        self.last_accept_t = None
        self._new_since_fit = 0
        self._last_t = None
        self._disturbed_level = 0.0
        self._deviation_ms = 0.0
        self._episode_start_t = None
        self._disturbed_magnitude = None
        self._radius_of = None
        self._radius = None
        self._first_norm = None
        self._coverage_cache = None
        self._hints = {}
        self._static.reset()

    def freeze(self, frozen):
        """Stop (True) or resume (False) adapting; the calibration stays applied."""
        self._frozen = bool(frozen)

    def load(self, estimate):
        """Apply an accepted calibration of this sensor (e.g. from the calibration file)."""
        if not isinstance(estimate, CalibrationEstimate):
            raise ValueError('load needs a CalibrationEstimate')
        if estimate.sensor != self.config.sensor:
            raise ValueError(f'cannot load a {estimate.sensor} calibration into the '
                             f'{self.config.sensor} calibrator')
        if not estimate.accepted:
            raise ValueError(f'cannot load a rejected calibration: {estimate.reason}')
        if self._dim is not None and estimate.dim != self._dim:
            raise ValueError(f'cannot load a {estimate.dim}D calibration: the samples are '
                             f'{self._dim}D')
        self._estimate = estimate
        if estimate.model != 'identity':
            # A loaded calibration is the reference of the band fits that follow, band fit
            # or not: what a ring cannot see stays where the file has it.
            self._band_reference = estimate
        self._loaded = estimate.model != 'identity'
        if self._dim is None and estimate.model != 'identity':
            self._set_dim(estimate.dim)

    # ----------------------------------------------------------------- samples

    def add_sample(self, t, raw, gyro=None, up=None):
        """
        Offer one raw sample at time ``t`` (s); return True when it was usable.

        ``raw`` is (3,), or (3,) with NaN z / (2,) for a planar compass. Non-finite samples
        are counted and refused; accelerometer samples are used only while quasi-static
        (``gyro`` helps to tell); disturbed samples are counted and kept out of the window.
        ``up`` (3,) is the averaged raw specific force at ``t`` (3D magnetometer; see
        ``gravity_calibration``), or the instantaneous unit up of a 2D compass, whose fit then
        takes out the tilt's leakage (tilt_tracking.py).
        """
        self.samples_seen += 1
        values = np.asarray(raw, dtype=float)
        if values.ndim != 1:
            values = values.reshape(-1)
        # The checks run on Python floats: a numpy reduction costs ~1-2 us on a 3-vector,
        # and this runs for every sample (the arithmetic that follows stays numpy's).
        floats = values.tolist()
        size = len(floats)
        if size not in (2, 3):
            raise ValueError(f'a raw sample has 2 or 3 components, not {size}')
        isfinite = math.isfinite
        finite = isfinite(floats[0]) and isfinite(floats[1])
        if size == 3 and finite and math.isnan(floats[2]):
            values, size = values[:2], 2
        elif size == 3:
            finite = finite and isfinite(floats[2])
        if not finite or (self._dim is not None and size != self._dim):
            self.samples_rejected_nonfinite += 1
            return False
        if self._dim is None:
            self._set_dim(size)
        if self._last_t is not None and t < self._last_t:
            self._static.reset()
            self.last_accept_t = accept_time_moved_back(self.last_accept_t, t - self._last_t)
        if self.config.sensor == 'accel':
            gyro_values = None
            if gyro is not None:
                gyro_values = np.asarray(gyro, dtype=float)
                if gyro_values.ndim != 1:
                    gyro_values = gyro_values.reshape(-1)
                rates = gyro_values.tolist()
                if len(rates) != 3 or not (isfinite(rates[0]) and isfinite(rates[1])
                                           and isfinite(rates[2])):
                    gyro_values = None
                else:
                    # The detector takes the floats formed here (the same values).
                    gyro_values = rates
            # The floats formed above go in as they are (update would convert again); a
            # planar reading cut to 2 values goes as its array.
            static = self._static.update_floats(t, floats, gyro_values) \
                if len(floats) == size else self._static.update(t, values, gyro_values)
            if not static:
                self.samples_rejected_motion += 1
                self._last_t = t
                return False
        dt = 0.0 if self._last_t is None else max(t - self._last_t, 0.0)
        self._last_t = t
        if self._frozen:
            return False
        estimate = self._estimate
        separation = self.config.min_separation * self._raw_radius(values)
        if self._calibrated():
            calibrated = estimate.matrix @ (values - estimate.offset)
            # A tilt-compensated 2D reading swings with the tilt; its horizontal part not.
            magnitude = (self._dim == 2 and horizontal_magnitude(
                estimate, calibrated, up)) or math.sqrt(float(calibrated @ calibrated))
            field = estimate.field
            deviation = (magnitude - field) / field
            disturbed = abs(deviation) > self.config.disturbance_tolerance
            self._track_disturbance(t, dt, disturbed, magnitude, deviation)
            if self._episode_start_t is not None:
                self._relearn.offer(t, values, separation, up)
            if disturbed:
                self.samples_disturbed += 1
                return False
            if self._episode_start_t is not None:
                # Within an episode even the samples inside the tolerance may carry the
                # new offset: they wait in the relearn window.
                return True
        if self._window.offer(t, values, separation, up):
            self._new_since_fit += 1
        return True

    def update(self, t):
        """Refit when due; return True when a new fit was accepted (deterministic)."""
        if self._frozen or self._window is None:
            return False
        if self._last_fit_t is not None and t < self._last_fit_t:
            self._last_fit_t = None
        due = self._last_fit_t is None or t - self._last_fit_t >= self.config.refit_period_s
        if not due:
            return False
        if (self._episode_start_t is not None
                and t - self._episode_start_t >= self.config.relearn_after_s
                and len(self._relearn) >= self.config.min_samples):
            self._last_fit_t = t
            samples = self._relearn.samples
            candidate = self._fit(samples, self._relearn.aux)
            if candidate.accepted:
                candidate = self._bias_corrected(candidate, samples, t)
                self._window.replace_all(self._relearn.times, self._relearn.samples,
                                         self._relearn.aux)
                self._end_episode()
                self._disturbed_level = 0.0
                self._deviation_ms = 0.0
                return self._accept(candidate, t)
            self._candidate = candidate
            self.fits_rejected += 1
            return False
        if len(self._window) < self.config.min_samples:
            return False
        if self._new_since_fit < self.config.min_new_samples:
            return False
        self._last_fit_t = t
        self._new_since_fit = 0
        samples = self._window.samples
        candidate = self._fit(samples, self._window.aux)
        if candidate.accepted and not self._improves(candidate):
            # Sound but less certain than what is applied: kept as the candidate for the
            # status, not applied and not a rejection.
            self._candidate = candidate
            return False
        if candidate.accepted:
            # Only what is applied: a refit every second would cost the bootstrap's refits.
            return self._accept(self._bias_corrected(candidate, samples, t), t)
        self._candidate = candidate
        self.fits_rejected += 1
        return False

    # ----------------------------------------------------------------- outputs

    @property
    def estimate(self):
        """Return the last accepted calibration (identity before any)."""
        return self._estimate

    @property
    def candidate(self):
        """Return the last fit attempted (may be rejected), or None."""
        return self._candidate

    @property
    def window_samples(self):
        """Return a copy of the raw samples in the window (N, dim)."""
        if self._window is None:
            return np.zeros((0, 3))
        return self._window.samples

    @property
    def disturbed_now(self):
        """Return True while calibrated magnitudes are off the field (a disturbance)."""
        return self._episode_start_t is not None or self._disturbed_level > _DISTURBED_ABOVE

    @property
    def state(self):
        """
        Return 'collecting', 'converged', 'levelled', 'disturbed', 'rejected' or 'frozen'.

        'levelled': a hip accelerometer whose offset came from the gyro's turn axis, its own
        fits refused for want of other orientations (expected, not an error).
        """
        if self._frozen:
            return 'frozen'
        if self._disturbed_level > _DISTURBED_ABOVE:
            return 'disturbed'
        candidate = self._candidate
        if candidate is not None and not candidate.accepted:
            if self._estimate.extra.get('turn_axis'):
                return 'levelled'
            if candidate.extra.get('gate') in _COLLECTING_GATES and not self._calibrated():
                return 'collecting'
            return 'rejected'
        if self._calibrated():
            return 'converged'
        return 'collecting'

    def apply(self, raw):
        """Return the raw vector(s) calibrated with the last accepted fit (planar keeps z)."""
        return self.applier()(raw)

    def applier(self):
        """
        Return a function doing ``apply`` with the calibration accepted now, for vectors.

        The message path applies one calibration to every sample until the next accept: the
        estimate's arrays are bound once (``apply`` is this, made per call).
        """
        estimate = self._estimate
        if estimate.model == 'identity':
            return _copy_of_array
        offset, matrix_t = estimate.offset, estimate.matrix.T
        asarray = np.asarray
        if estimate.planar:
            def apply_planar(raw):
                raw = asarray(raw, dtype=float)
                result = raw.copy()
                result[..., :2] = (raw[..., :2] - offset) @ matrix_t
                return result
            return apply_planar

        def apply_3d(raw):
            raw = asarray(raw, dtype=float)
            if raw.shape[-1] != 3:
                return raw.copy()
            return (raw - offset) @ matrix_t
        return apply_3d

    def calibrated_covariance(self, raw_cov):
        """
        Return the 3x3 covariance of a calibrated vector.

        The sensor noise ``raw_cov`` goes through the matrix, and the calibration's own
        offset uncertainty adds ``M cov(offset) M^T``. A planar calibration maps the x-y
        block and keeps the z row and column.
        """
        raw_cov = np.asarray(raw_cov, dtype=float).reshape(3, 3)
        estimate = self._estimate
        dim = estimate.dim
        matrix = estimate.matrix
        offset_cov = estimate.covariance
        if offset_cov is None or np.shape(offset_cov) != (dim, dim):
            stddev = np.where(np.isfinite(estimate.offset_stddev), estimate.offset_stddev, 0.0)
            offset_cov = np.diag(stddev ** 2)
        if estimate.model == 'identity':
            # (What an uncalibrated output may be off by is the processor's to add.)
            offset_cov = np.zeros((dim, dim))
        result = raw_cov.copy()
        block = raw_cov[:dim, :dim] + offset_cov
        result[:dim, :dim] = matrix @ block @ matrix.T
        if dim == 2:
            result[:2, 2] = matrix @ raw_cov[:2, 2]
            result[2, :2] = result[:2, 2]
        return 0.5 * (result + result.T)

    def status(self, t):
        """Return a CalibratorStatus whose message says why the state is what it is."""
        state = self.state
        estimate = self._estimate
        calibrated = self._calibrated()
        unit, scale = self.config.display_unit, self.config.display_scale
        seconds = seconds_since(self.last_accept_t, t)
        since = '' if seconds is None else f'{seconds:.0f} s ago'
        coverage, hint = self._window_coverage()
        if state == 'frozen':
            level, message = frozen_status(calibrated)
        elif state == 'disturbed':
            magnitude = self._disturbed_magnitude or 0.0
            level = 'WARN'
            message = (f'disturbed: field {magnitude * scale:.3g} {unit} vs '
                       f'{estimate.field * scale:.3g} expected; calibration kept')
        elif state == 'rejected':
            # Nothing applied is a sensor not calibrated yet, as 'collecting' is: an ERROR
            # (a failure, to an aggregator) showed for 10-20 s of a healthy start.
            level = 'WARN'
            message = 'rejected: ' + (self._candidate.reason if self._candidate else '?')
            message += (f'; keeping calibration from {since}' if since else
                        '; keeping the loaded calibration' if calibrated else
                        '; no calibration applied')
        elif state == 'collecting':
            level = 'OK' if calibrated else 'WARN'
            count = 0 if self._window is None else len(self._window)
            gate = None if self._candidate is None else self._candidate.extra.get('gate')
            moving = self.samples_rejected_motion
            # An accelerometer learns only while still: there more motion would not help.
            needs_rest = count < self.config.min_samples and 2 * moving > self.samples_seen
            if needs_rest:
                message = (f'collecting: {count}/{self.config.min_samples} still samples '
                           f'({moving} taken while moving), hold the sensor still in a few '
                           'orientations')
            elif count < self.config.min_samples or gate in (None, 'min_samples'):
                message = (f'collecting: {coverage:.0%} coverage, {count}/'
                           f'{self.config.min_samples} samples')
            elif gate == 'min_coverage':
                # Samples enough: what is missing is the spread, and how much of it.
                message = (f'collecting: {coverage:.0%} coverage of the '
                           f'{self.config.min_coverage:.0%} a fit needs, {count} samples')
            else:
                message = f'collecting: {count} samples; {self._candidate.reason}'
            if hint and hint not in message and not needs_rest:
                message += ', ' + hint
        else:
            level = 'OK'
            message = 'converged' if since or not self._loaded else (
                'converged: loaded calibration, not yet refitted')
            if estimate.extra.get('band'):
                poorly = _poorly_observed_axes(estimate)
                message += ' (band)'
                if poorly:
                    message += f': {poorly} poorly observed, tilt the sensor to refine'
                message += f'; {coverage:.0%} coverage'
            elif hint and coverage < 0.5:
                message += f' ({coverage:.0%} coverage, {hint} to improve)'
        if estimate.extra.get('turn_axis') and state in ('levelled', 'converged'):
            # A levelled hip accelerometer: its own fits are refused for want of other
            # orientations, which is expected, not an error.
            level = 'OK'
            message = ('levelled from the gyro turn axis (offset only); a full calibration '
                       f'needs other orientations ({hint or "turn the board"})')
        values = {
            'state': state,
            'model': estimate.model,
            'offset': format_values(estimate.offset * scale),
            'matrix': format_values(estimate.matrix),
            'field': format_values(estimate.field * scale),
            'unit': unit,
            'rms_residual': format_values(estimate.rms_residual * scale),
            'coverage': f'{estimate.coverage:.3f}',
            'window_coverage': f'{coverage:.3f}',
            'offset_stddev': format_values(estimate.offset_stddev * scale),
            'samples': str(0 if self._window is None else len(self._window)),
            'samples_seen': str(self.samples_seen),
            'samples_rejected_nonfinite': str(self.samples_rejected_nonfinite),
            'samples_disturbed': str(self.samples_disturbed),
            'fits_accepted': str(self.fits_accepted),
            'fits_rejected': str(self.fits_rejected),
            'time_since_accept': time_since_text(self.last_accept_t, t),
        }
        if estimate.extra.get('poorly_observed'):
            values['poorly_observed'] = ', '.join(estimate.extra['poorly_observed'])
        if 'gravity_aligned' in estimate.extra:
            values['gravity_alignment_deg'] = (
                f'{estimate.extra["gravity_alignment_deg"]:.2f}'
                if estimate.extra['gravity_aligned'] else 'not aligned (no up samples)')
        if self.config.sensor == 'accel':
            values['samples_rejected_motion'] = str(self.samples_rejected_motion)
        if self._candidate is not None and not self._candidate.accepted:
            values['last_rejection'] = self._candidate.reason
        return CalibratorStatus(level=level, message=message, values=values)

    # ----------------------------------------------------------------- internals

    def _set_dim(self, dim):
        self._dim = dim
        # A magnetometer sample keeps its up: the 3D band alignment and the planar tilt
        # leakage (tilt_tracking.py) both need it.
        aux_dim = 3 if self.config.sensor == 'mag' else 0
        self._window = SampleWindow(self.config.window_size, dim, self.config.refresh_age_s,
                                    aux_dim)
        self._relearn = SampleWindow(self.config.window_size, dim, self.config.refresh_age_s,
                                     aux_dim)
        if self._estimate.model == 'identity' and self._estimate.dim != dim:
            self._estimate = CalibrationEstimate.identity(self.config.sensor, dim=dim)

    def _calibrated(self):
        return self._estimate.model != 'identity' and self._estimate.field > 0.0

    def _raw_radius(self, values):
        """Return the field radius in raw units (for the diversity separation)."""
        estimate = self._estimate
        if self._calibrated():
            if self._radius_of is not estimate:
                # Cached per estimate: the determinant is the product of the gains.
                determinant = abs(float(np.linalg.det(estimate.matrix)))
                self._radius = estimate.field / determinant ** (1.0 / estimate.dim)
                self._radius_of = estimate
            return self._radius
        if self.config.known_field > 0.0:
            return self.config.known_field
        # Before any fit the first sample's magnitude is the only scale there is.
        if self._first_norm is None:
            self._first_norm = float(np.linalg.norm(values))
        return self._first_norm

    def _gates(self):
        return {'min_samples': self.config.min_samples,
                'min_coverage': self.config.min_coverage,
                'max_rms_residual': self.config.max_rms_residual or None,
                'max_offset_ratio': self.config.max_offset_ratio or None,
                'max_offset_stddev': self.config.max_offset_stddev or None}

    def _bias_corrected(self, candidate, samples, t):
        if not (self.config.bias_correction and bias_correction_applies(candidate)):
            return candidate
        cached = self._bias_shift
        if (cached is None or cached[1] != candidate.model
                or not 0.0 <= t - cached[0] < BIAS_SHIFT_REUSE_S
                or abs(cached[2] - candidate.coverage) > BIAS_SHIFT_REUSE_COVERAGE):
            shift = estimate_bias_shift(candidate, samples, field=self.config.field_or_none,
                                        gates=self._gates())
            if shift is None:
                return candidate
            cached = self._bias_shift = (t, candidate.model, candidate.coverage, shift)
        return shifted_by(candidate, cached[3])

    def _fit(self, samples, ups):
        gates = self._gates()
        # A spike far beyond every other sample (a glitch, a magnet touching the board) would
        # tilt the ring's geometry as it does the fit's centre: out of both, for as long as
        # it stays in the window.
        keep = gross_outlier_mask(samples)
        if keep is not None:
            samples = samples[keep]
            if ups is not None and len(ups) == len(keep):
                ups = ups[keep]
        # A planar compass with ups fits its tilt leakage too (tilt_tracking.py).
        tilt = {} if self._dim != 2 else planar_fit_arguments(ups, self.config)

        def unregularised():
            return fit_calibration(samples, self.config.sensor, model=self.config.model,
                                   field=self.config.field_or_none, planar=self._dim == 2,
                                   gates=gates, soft_iron_sigma=self.config.soft_iron_sigma
                                   or None, **tilt)

        ring = ring_geometry(samples) if self._band_fit_applies() else None
        if ring is None:
            return unregularised()
        if not ring.closed():
            candidate = unregularised()
            if ring.planar() and candidate.accepted:
                return replace(candidate, status='rejected', extra=dict(
                    candidate.extra, gate='degenerate'),
                    reason='the samples lie in one plane and do not close a ring: keep '
                           'turning, or tilt the board')
            return candidate
        # The prior is the loaded calibration or the last one that did not come from a band
        # (or identity): centring it on the band fit accepted before would let the
        # unobserved terms random-walk.
        reference = self._estimate
        if not self._calibrated() or reference.extra.get('band'):
            reference = self._band_reference
        # In the ring's plane the offset is the data's; along its axis, the reference's.
        reference_offset = np.zeros(3) if reference is None else reference.offset
        prior_offset = ring.on_axis(reference_offset)
        radius = float(np.median(np.linalg.norm(samples - prior_offset, axis=1)))
        # With ups the fit is turned square to gravity afterwards, and the offset along
        # the axis only moves the field's vertical part: a fresh board's is held too.
        aligned = ups.shape[1] == 3 and int(np.all(np.isfinite(ups), axis=1).sum()) \
            >= MIN_ALIGNED_SAMPLES
        offset_sigma = BAND_OFFSET_SIGMA if reference is not None or aligned \
            else FRESH_BAND_OFFSET_SIGMA
        prior = FitPrior(matrix=None if reference is None else reference.matrix,
                         shape_sigma=BAND_SHAPE_SIGMA, offset=prior_offset,
                         offset_sigma=offset_sigma * radius)
        band = fit_calibration(samples, self.config.sensor, model='full',
                               field=self.config.field_or_none, gates=gates, prior=prior)
        if not band.accepted:
            # On a flat ring the unregularised candidate is a sphere slid along the normal.
            # (Made only here: an accepted band fit replaces it, and it costs a fit.)
            candidate = None if ring.planar() else unregularised()
            return candidate if candidate is not None and candidate.accepted else band
        band.extra['band'] = True
        # What is known along the axis: the reference's own uncertainty there, at most a
        # fresh board's hard iron.
        known_sigma = FRESH_BAND_OFFSET_SIGMA * radius
        if reference is not None:
            known_sigma = min(known_sigma, _sigma_along(reference, ring.axis))
        _report_axis_uncertainty(band, ring.axis, known_sigma)
        _align_to_gravity(band, samples, ups, self.gravity_calibration)
        return band

    def _band_fit_applies(self):
        """Return True when the samples may be a band: a 3D magnetometer, model 'auto'."""
        # Not decided by the candidate's coverage: a sphere fitted to a ring can shrink onto
        # it and see its samples spread wide.
        return self.config.sensor == 'mag' and self._dim == 3 and self.config.model == 'auto'

    def _improves(self, candidate):
        """Return True unless a band candidate is less certain than the applied fit."""
        if not candidate.extra.get('band') or not self._calibrated():
            return True
        current = self._estimate
        if current.extra.get('band'):
            return True
        current_sigma = np.where(np.isfinite(current.offset_stddev), current.offset_stddev,
                                 np.inf)
        # Compare in the directions the band observes (horizontal in practice): the band's
        # z is the prior's, so it cannot be better there.
        observed = candidate.offset_stddev <= np.sort(candidate.offset_stddev)[1]
        return bool(np.all(candidate.offset_stddev[observed] <= current_sigma[observed]))

    def _accept(self, candidate, t):
        if not candidate.extra.get('band'):
            self._band_reference = candidate
        self._candidate = candidate
        self._estimate = candidate
        self._loaded = False
        self.last_accept_t = t
        self.fits_accepted += 1
        return True

    def _track_disturbance(self, t, dt, disturbed, magnitude, deviation):
        alpha = 1.0 - math.exp(-dt / _DISTURBANCE_TAU_S) if dt > 0.0 else 0.05
        self._disturbed_level += alpha * (float(disturbed) - self._disturbed_level)
        self._deviation_ms += alpha * (deviation * deviation - self._deviation_ms)
        if disturbed:
            if self._disturbed_magnitude is None:
                self._disturbed_magnitude = magnitude
            self._disturbed_magnitude += 0.2 * (magnitude - self._disturbed_magnitude)
            if self._episode_start_t is None:
                self._episode_start_t = t
                self._relearn.clear()
        elif (self._episode_start_t is not None and self._disturbed_level < _CLEAR_BELOW
              and self._deviation_ms < (_SPREAD_FRACTION
                                        * self.config.disturbance_tolerance) ** 2):
            self._end_episode()

    def _end_episode(self):
        self._episode_start_t = None
        self._disturbed_magnitude = None
        if self._relearn is not None:
            self._relearn.clear()

    def _window_coverage(self):
        """Return (coverage 0..1, hint) of the window seen through the best known centre."""
        window = self._window
        if window is None or len(window) < self._dim + 2:
            return 0.0, 'move the sensor'
        estimate = self._estimate if self._calibrated() else None
        # status() asks for this at every diagnostics period (0.4 ms for a full window);
        # it changes only with the window's content or the calibration that centres it.
        key = (window, estimate, None if estimate is None else estimate.matrix,
               None if estimate is None else estimate.offset)
        cached = self._coverage_cache
        if cached is not None and cached[1] == window.version and all(
                a is b for a, b in zip(cached[0], key)):
            return cached[2]
        result = self._compute_window_coverage(window.samples, estimate)
        self._coverage_cache = (key, window.version, result)
        return result

    def _compute_window_coverage(self, samples, estimate):
        keep = gross_outlier_mask(samples)
        if keep is not None:
            samples = samples[keep]
        if estimate is not None:
            directions = estimate.apply(samples)
        else:
            try:
                centre, _ = algebraic_sphere(samples)
            except FitError:
                return 0.0, 'move the sensor'
            directions = samples - centre
        # One cell mask for both (coverage_fraction and rotation_hint each form it); the
        # hint (0.3 ms) is a function of the mask, which seldom changes once the window is
        # full.
        occupied = occupied_cells(directions)
        mask = occupied.tobytes()
        hint = self._hints.get(mask)
        if hint is None:
            if len(self._hints) >= _HINT_CACHE_SIZE:
                self._hints.clear()
            hint = self._hints[mask] = hint_from_cells(occupied)
        return float(np.mean(occupied)), hint


def _copy_of_array(raw):
    """Return ``raw`` as a new float array (what ``apply`` gives before any calibration)."""
    return np.asarray(raw, dtype=float).copy()


def _sigma_along(estimate, axis):
    """Return the offset 1-sigma of ``estimate`` along the unit ``axis`` (inf if unknown)."""
    covariance = estimate.covariance
    if covariance is None or np.shape(covariance) != (3, 3):
        stddev = np.asarray(estimate.offset_stddev, dtype=float)
        if stddev.shape != (3,):
            return math.inf
        covariance = np.diag(stddev ** 2)
    variance = float(axis @ np.asarray(covariance, dtype=float) @ axis)
    return math.sqrt(variance) if math.isfinite(variance) and variance >= 0.0 else math.inf


def _report_axis_uncertainty(estimate, axis, known_sigma):
    """
    Replace the prior a band fit held its offset along the ring axis with, in its covariance.

    The fit holds that offset at the reference's (with 0.05 of the field once aligned or
    with a reference) so that refits stay put, but the reference knows it only to
    ``known_sigma`` (a fresh board: its hard iron). What the samples seem to add along the
    axis (the rocking's curvature) rests on the shape prior and proved no knowledge: on
    simulated walks the fit said 1-2 uT there with the truth 15-25 uT away, whatever its
    prior. So the variance along the axis becomes the known prior's.
    """
    if estimate.covariance is None:
        return
    covariance = np.asarray(estimate.covariance, dtype=float)
    posterior = float(axis @ covariance @ axis)
    if not math.isfinite(posterior) or posterior >= known_sigma ** 2:
        return
    estimate.covariance = covariance + (known_sigma ** 2 - posterior) * np.outer(axis, axis)
    estimate.offset_stddev = np.sqrt(np.maximum(np.diag(estimate.covariance), 0.0))
    estimate.extra['axis_offset_stddev'] = known_sigma


def _align_to_gravity(estimate, samples, ups, gravity_calibration):
    """Turn a band fit so the field keeps one angle to the measured up (see the module)."""
    if ups.shape[1] != 3:
        return
    if gravity_calibration is not None and gravity_calibration.model != 'identity':
        ups = gravity_calibration.apply(ups)
    rotation = tilt_alignment(estimate.apply(samples), ups)
    if rotation is None:
        estimate.extra['gravity_aligned'] = False
        return
    estimate.matrix = rotation @ estimate.matrix
    estimate.extra['gravity_aligned'] = True
    estimate.extra['gravity_alignment_deg'] = float(np.degrees(np.arccos(
        np.clip(0.5 * (np.trace(rotation) - 1.0), -1.0, 1.0))))


def _poorly_observed_axes(estimate):
    """
    Return the body axes ('z') that a band fit's poorly observed parameters have in common.

    A band leaves 'yy-zz gain', 'xz coupling', 'yz coupling' (and the z offset) open: all
    involve z, the axis the sensor has to be tilted towards. Without a common axis, all.
    An offset counts only while its 1-sigma is above what makes an offset direction
    observed (PRIOR_MAX_OFFSET_STD of the field): a prior that the data shrank little may
    have been tight already, and naming that axis would send the user to tilt for nothing.
    """
    observed_stddev = PRIOR_MAX_OFFSET_STD * estimate.field
    names = estimate.extra.get('poorly_observed', ())
    involved = []
    # (A hand-edited file may hold anything here: what is not a parameter name is skipped.)
    for words in (name.split() for name in (names if isinstance(names, (list, tuple)) else ())
                  if isinstance(name, str) and name.split()):
        if words[0] == 'offset' and len(words) > 1 and words[1] in ('x', 'y', 'z'):
            axis = 'xyz'.index(words[1])
            stddev = estimate.offset_stddev[axis] if axis < estimate.dim else math.inf
            if not stddev <= observed_stddev:
                involved.append({words[1]})
        elif words[0] not in ('offset', 'radius'):
            involved.append(set(words[0].replace('-', '')) & set('xyz'))
    if not involved:
        return ''
    common = set.intersection(*involved)
    return ', '.join(sorted(common or set.union(*involved)))
