"""
Sphere and ellipsoid fits of raw sensor samples: ``calibrated = matrix @ (raw - offset)``.

The pipeline, chosen so that it has no local-minimum problem and stays fast:

1. Drop non-finite rows and, in a robust fit, a few samples far beyond all the others (a
   spike of 20 or 1,000 fields would otherwise dominate the centre and scale, or fail the
   lack-of-fit test), then normalise (centre and scale) so the fit is unit-agnostic.
2. Closed-form algebraic start: the Kasa sphere fit and, for richer models, a linear
   quadric fit with a fixed trace (no local minima), each with a trimming pass so that a
   burst of disturbed samples does not bias the start.
3. Geometric refinement: Gauss-Newton on the first-order orthogonal distance of each sample
   to the surface ``|M (x - c)| = 1`` with analytic Jacobians, Huber weights first and a
   3.5-sigma trimming at the end (robust, yet as efficient as least squares on clean data).
4. Covariance ``sigma^2 (J^T J)^-1`` of the residuals of the inliers: the 1-sigma of the
   offset, which matches the actual error (see test_estimation_cramer_rao.py).
5. Coverage of the calibrated directions and acceptance gates with a human reason.

``model='auto'`` picks the richest model whose parameters the samples identify, judged from
the predicted covariance (Fisher information at the start) and the coverage. On samples all
around the sphere it fits the full ellipsoid first and keeps it, without that prediction,
when the fit's own 1-sigma are far inside its limits (``AUTO_SHORTCUT_MARGIN``).

With ``prior=FitPrior(...)`` the fit is a maximum a posteriori (regularised) fit of the
richest model: a Gaussian prior on the shape (around a reference matrix, e.g. the accepted
calibration) and a broad one on the offset are added to the Gauss-Newton normal equations.
Directions the samples observe come from the data, the others stay at the prior, and the
covariance ``(J^T J / sigma^2 + P^-1)^-1`` stays honest either way. This is what a walking
band needs (yaw over 360 deg, a few degrees of tilt): the horizontal offset and the
horizontal 2x2 soft iron are observed, the z-related terms are not, so there is no
coverage threshold to cross. ``extra['poorly_observed']`` names what the data did not fix.

A planar (2D compass) fit may be given the body-frame up of each sample (``ups``, (N, 3)).
A 2D compass reads the body x-y components of the field, ``b_xy = H n_xy + V u_xy`` (``n``,
``u`` the body-frame horizontal north and up, ``H``, ``V`` the horizontal and vertical
field): a tilted board leaks ``V u_xy`` into the reading. Worn on the hip, the sway (1-2 deg
at step frequency) spreads ``|b_xy|`` by 10 % with V = 2.5 H, which no circle or ellipse
takes, and a plain fit's offset absorbs the constant part of the mounting tilt (several
degrees of heading once the dead reckoning tilt-compensates the reading). With ups the fit
is of the exact model ``w^T A w = 1``, ``w = (M (x - c) - q R u_xy) / R``,
``A = I + u_xy u_xy^T / u_z^2`` (``n`` is a unit vector square to ``u``, so ``n_xy`` lies on
that ellipse), with the leakage ``q = V / H = -tan(inclination)`` one more parameter: the
offset is the hard iron alone. ``q`` is observed through the variation of the tilt (the
sway, a changed mounting); with little of it, ``inclination_prior`` (a configured
inclination and its 1-sigma) holds it, and the covariance carries what remains of its
trade-off with the offset. ``extra`` reports ``leakage``, its 1-sigma and the implied
``inclination_deg``.
"""
from dataclasses import dataclass, replace
from functools import lru_cache
import math

from calib3d_ros.estimation.calibration_model import CalibrationEstimate, SENSORS
from calib3d_ros.estimation.coverage import (
    hint_from_cells, occupied_columns, occupied_unit_columns)
from calib3d_ros.estimation.ring import (
    MAX_RADIAL_SPREAD, PLANAR_THICKNESS_RATIO, ring_geometry)
import numpy as np
from scipy.linalg import lapack as _lapack
from scipy.linalg.blas import dgemm as _dgemm
from scipy.optimize import least_squares
from scipy.special import fdtri

SPATIAL_MODELS = ('offset', 'sphere', 'axis', 'full')
PLANAR_MODELS = ('offset', 'circle', 'ellipse')
_PLANAR_ALIASES = {'sphere': 'circle', 'axis': 'ellipse', 'full': 'ellipse'}

DEFAULT_GATES = {
    'min_samples': None,          # None: 4 samples per free parameter, at least 10
    'min_coverage': 0.0,          # fraction of sphere cells that must hold a sample
    'max_rms_residual': 0.05,     # RMS orthogonal residual / fitted radius (a planar
                                  # fit with ups: / the whole field, see _finish)
    'max_offset_ratio': None,     # |offset| / fitted radius (None: raw counts may sit
                                  # on an ADC mid-scale far larger than the field)
    'max_matrix_ratio': 3.0,      # largest / smallest principal gain of the matrix
    'max_offset_stddev': None,    # largest offset 1-sigma / fitted radius (None: no gate)
    'field_range': None,          # (low, high) bounds of the fitted radius, input units
}

# Thresholds of the automatic model choice: a model is identifiable when the predicted
# 1-sigma of its offset and of its gains stay below these fractions of the radius, and the
# coverage reaches the listed minimum (so that a big sample count on a small cap does not
# talk the fit into a full ellipsoid).
AUTO_MAX_OFFSET_STD = 0.002
AUTO_MAX_GAIN_STD = 0.002
# With a known field a free radius must beat that prior clearly to be worth fitting.
AUTO_MAX_GAIN_STD_KNOWN_FIELD = 0.002
AUTO_MIN_COVERAGE = {'full': 0.2, 'ellipse': 0.5}
# A simpler model is refused by a lack-of-fit F-test against the full ellipsoid's start
# (false-alarm probability below) when it also leaves a residual this much larger: soft
# iron that a sphere absorbs into its offset (5 % of soft iron on a sixth of the sphere put
# a sphere's offset 5.8 uT off, 45 of its own 1-sigma; a planar fit without ups is tested
# against the ellipse: 10 % on half a circle put a circle's offset a fifth of the field off,
# 4 of its 1-sigma with the soft-iron term). The full ellipsoid is then taken
# if its predicted offset 1-sigma stays under AUTO_MAX_MISFIT_OFFSET_STD of the field;
# otherwise the fit is rejected: no model the samples support fits them.
AUTO_MISFIT_FALSE_ALARM = 1e-3
AUTO_MISFIT_MIN_RATIO = 1.05
AUTO_MAX_MISFIT_OFFSET_STD = 0.03
# With samples all around the sphere (a spread, see _Starts.spans_the_sphere, of at least
# this), 'auto' fits the full ellipsoid first and takes it without the model choice when
# the fit's coverage reaches the fraction below and its own 1-sigma are this many times
# inside AUTO_MAX_OFFSET_STD and AUTO_MAX_GAIN_STD.
AUTO_SHORTCUT_MIN_SPREAD = 0.45
AUTO_SHORTCUT_MIN_COVERAGE = 0.9
AUTO_SHORTCUT_MARGIN = 3.0
# A robust fit leaves out samples farther than this many times the median distance from the
# samples' coordinate-wise median, when they are at most GROSS_OUTLIER_MAX_SHARE of them:
# on any sphere, cap or ring the valid samples lie within about twice the median distance.
# The search runs only when one sample holds GROSS_OUTLIER_FACTOR^2 times the mean squared
# distance from the mean, which valid samples never do (one multiply-add per coordinate).
GROSS_OUTLIER_FACTOR = 8.0
GROSS_OUTLIER_MAX_SHARE = 0.1

_HUBER_K = 1.5
_TRIM_K = 3.5
_MAX_ITERATIONS = 25
_STEP_TOLERANCE = 0.05
_SUBSAMPLE = 500
# The bias correction of fits to part of the sphere (fit_calibration's bias_correction).
BIAS_CORRECTION_MAX_COVERAGE = 0.45
BIAS_CORRECTION_REPLICATES = 8
BIAS_CORRECTION_SEED = 20261213
_SUBSAMPLE_STEP = 5.0
# The subsample only has to bring the full set within a few of its 1-sigma (the full set's
# Gauss-Newton step then lands within a tiny fraction of one), so it stops at a coarser
# step, in units of its own 1-sigma (sqrt(N / 500) times the full set's).
_SUBSAMPLE_STEP_TOLERANCE = 0.5
_HUBER_STEPS = 4
# The models whose closed-form quadric start may take the full set's step directly (see
# _gauss_newton). Measured on 3D samples: the full ellipsoid's one step lands within 0.2
# of its 1-sigma of the subsample path's result, the axis-aligned one's up to 4 sigma off
# when the soft iron has cross terms it cannot model (the planar ellipse is not measured).
_QUADRIC_STARTS = ('full',)


# Coverage is first counted on a regular subsample of at least this many directions: on a
# fully covered sphere (80 cells) 700 leave a cell empty with a probability of about 1 %,
# and only then are all the directions binned.
_COVERAGE_PROBE = 700

# Beyond this condition number of J^T J its inverse is rounding noise: no covariance.
_SINGULAR_CONDITION = 1e13

# A prior-regularised fit is accepted only when the data fix at least this many offset
# directions to this 1-sigma (relative to the radius): a walking band fixes two, a small cap
# only the one along its axis.
PRIOR_MIN_OBSERVED_OFFSETS = 2
PRIOR_MAX_OFFSET_STD = 0.05
# A parameter is poorly observed when the data shrink its prior 1-sigma by less than this.
POORLY_OBSERVED_RATIO = 0.5
_SHAPE_NAMES = {3: ('xx-yy gain', 'yy-zz gain', 'xy coupling', 'xz coupling', 'yz coupling'),
                2: ('xx-yy gain', 'xy coupling')}
# A planar sample whose up is further than this from the sensor's z axis is not used (a 2D
# compass on its side measures no heading; the leakage model divides by u_z^2).
MIN_UP_Z = 0.5


class FitError(ValueError):
    """A fit that cannot be computed from these samples (degenerate geometry)."""


class _StartRefused(Exception):
    """The first residual of a start shows outliers its closed-form fit has to drop first."""


@dataclass(frozen=True)
class FitPrior:
    """
    Gaussian prior of a regularised (maximum a posteriori) fit.

    ``matrix`` is the reference soft-iron matrix (only its shape matters; None: identity),
    ``shape_sigma`` the 1-sigma of each traceless shape element around it (0.02 = 2 %, the
    order of a magnetometer's cross-coupling); ``gain_sigma`` that of the diagonal gain
    ratios (None: ``shape_sigma``). ``offset`` is the reference offset (None: the
    closed-form start) with per-component 1-sigma ``offset_sigma`` in input units (None: one
    radius, i.e. broad). With a known field the radius gets a prior of ``shape_sigma``.
    """

    matrix: object = None
    shape_sigma: float = 0.02
    offset: object = None
    offset_sigma: float = None
    gain_sigma: float = None

    def check(self, dim):
        """Raise ValueError when the prior does not fit ``dim``-dimensional samples."""
        if not (np.isfinite(self.shape_sigma) and self.shape_sigma > 0.0):
            raise ValueError(f'prior shape_sigma must be > 0, not {self.shape_sigma}')
        for name in ('offset_sigma', 'gain_sigma'):
            value = getattr(self, name)
            if value is not None and not (np.isfinite(value) and value > 0.0):
                raise ValueError(f'prior {name} must be > 0, not {value}')
        if self.matrix is not None:
            matrix = np.asarray(self.matrix, dtype=float)
            if matrix.shape != (dim, dim) or not np.all(np.isfinite(matrix)):
                raise ValueError(f'prior matrix must be a finite {dim}x{dim} array')
            if np.min(np.linalg.eigvalsh(_symmetrise(matrix))) <= 0.0:
                raise ValueError('prior matrix must be symmetric positive definite')
        if self.offset is not None:
            offset = np.asarray(self.offset, dtype=float).reshape(-1)
            if offset.size != dim or not np.all(np.isfinite(offset)):
                raise ValueError(f'prior offset must have {dim} finite components')


def fit_calibration(samples, sensor, model='auto', field=None, noise_sigma=None,
                    planar=False, robust=True, gates=None, refine='gauss-newton',
                    prior=None, ups=None, inclination_prior=None, soft_iron_sigma=None,
                    up_sigma=None,
                    bias_correction=False):
    """
    Fit a calibration to raw samples and say how far it can be trusted.

    ``samples`` is (N, 3), or (N, 2) / (N, 3) with ``planar=True`` for a 2D compass (the
    third column is ignored), in any consistent unit. ``model`` is 'auto', 'offset' (known
    ``field``, offset only), 'sphere', 'axis', 'full', or planar 'circle' / 'ellipse'.
    ``field`` is the known magnitude of the calibrated vectors (the output scale); when it is
    also close to the raw radius it enables the offset-only model. ``noise_sigma`` (input
    units, per axis) replaces the noise estimated from the residuals in the covariance.
    ``gates`` overrides entries of ``DEFAULT_GATES``. ``refine`` is 'gauss-newton' (fast) or
    'scipy' (scipy.optimize.least_squares with a soft-L1 loss, for comparison).
    ``prior`` (a FitPrior) makes it a regularised fit of the richest model ('auto' becomes
    'full' / 'ellipse'): no coverage is needed, what the samples do not observe stays at the
    prior and is listed in ``extra['poorly_observed']``; it is accepted only when the data
    fix at least two offset directions (``PRIOR_MIN_OBSERVED_OFFSETS``).
    ``ups`` (N, 3), planar only: the body-frame up of each sample (any length); the fit
    then includes the tilt leakage (see the module) and drops samples without a usable up
    (non-finite, or more than 60 deg from z; counted in ``extra['dropped_no_up']``).
    ``inclination_prior`` ``(inclination_rad, sigma_rad)`` (positive down, needs ``ups``) is
    a Gaussian prior on the leakage ``q = -tan(inclination)``.
    ``soft_iron_sigma`` (dimensionless, e.g. 0.02; None = 0): the soft iron a sphere or
    axis model leaves out is taken to be this large per shape coordinate (a gain ratio or a
    coupling), and what it can move the fitted parameters by joins their covariance. On
    full coverage that is nothing; on a cap the offset trades with the shape, and a sphere's
    1-sigma without it is the noise's alone while soft iron puts its offset far off.
    ``up_sigma`` (rad, with ``ups``; None = exact ups): the ups' own error (a tilt tracker's),
    which times the vertical field joins the offset's covariance.
    ``bias_correction``: an accepted axis or full ellipsoid fitted to part of the sphere
    (coverage below BIAS_CORRECTION_MAX_COVERAGE, no prior, 3D) has a bias estimated by a
    parametric bootstrap (``bias_corrected``) taken out. Made for a bias of 2.2 of the
    offset's 1-sigma on +-45 deg caps that was the fit stopping short of its optimum
    (session 22); at the optimum there is none beyond the noise, and the option is off.

    Returns a CalibrationEstimate; a fit that fails a gate has ``status='rejected'`` and a
    human ``reason``. Raises ValueError on malformed arguments (shape, model, field).
    """
    estimate = _fit_calibration(samples, sensor, model, field, noise_sigma, planar, robust,
                                gates, refine, prior, ups, inclination_prior, soft_iron_sigma,
                                up_sigma)
    if not bias_correction or prior is not None:
        return estimate
    return bias_corrected(estimate, samples, field, robust, gates, refine)


def _fit_calibration(samples, sensor, model, field, noise_sigma, planar, robust, gates,
                     refine, prior, ups, inclination_prior, soft_iron_sigma, up_sigma=None,
                     check_flat=True):
    """
    Do ``fit_calibration`` without its bias correction.

    ``check_flat``: refuse an explicit model on samples in one plane (a ring geometry costs
    about 0.5 ms on 3,000 samples); a bootstrap replicate of an accepted fit has its
    samples' geometry and skips it.
    """
    if ups is None:
        if inclination_prior is not None:
            raise ValueError('an inclination_prior needs ups')
        points, dim, dropped, column_sums = _clean_samples(samples, planar)
        up_columns, dropped_no_up = None, 0
    else:
        if not planar and np.shape(samples)[-1:] == (3,):
            raise ValueError('ups belong to a planar (2D compass) fit: pass planar=True')
        points, dim, dropped, up_columns, dropped_no_up = _clean_planar_with_ups(
            samples, ups)
        column_sums = None
    model = _check_model(model, dim)
    if sensor not in SENSORS:
        raise ValueError(f'sensor must be one of {SENSORS}, not {sensor!r}')
    if field is not None:
        field = float(field)
        if not np.isfinite(field) or field <= 0.0:
            raise ValueError(f'field must be a positive finite number, not {field}')
    if noise_sigma is not None and not (np.isfinite(noise_sigma) and noise_sigma > 0.0):
        raise ValueError(f'noise_sigma must be positive and finite, not {noise_sigma}')
    if soft_iron_sigma is not None and not (np.isfinite(soft_iron_sigma)
                                            and soft_iron_sigma >= 0.0):
        raise ValueError(f'soft_iron_sigma must be finite and >= 0, not {soft_iron_sigma}')
    if refine not in ('gauss-newton', 'scipy'):
        raise ValueError(f"refine must be 'gauss-newton' or 'scipy', not {refine!r}")
    leakage_prior = _leakage_prior_values(inclination_prior)
    if leakage_prior is not None and refine != 'gauss-newton':
        raise ValueError("an inclination_prior needs refine='gauss-newton'")
    if prior is not None:
        if not isinstance(prior, FitPrior):
            raise ValueError('prior must be a FitPrior')
        if refine != 'gauss-newton':
            raise ValueError("a prior needs refine='gauss-newton'")
        prior.check(dim)
        if model == 'auto':
            model = 'full' if dim == 3 else 'ellipse'
    gate_values = dict(DEFAULT_GATES)
    unknown = set(gates or {}) - set(DEFAULT_GATES)
    if unknown:
        raise ValueError('unknown gates: ' + ', '.join(sorted(unknown)))
    gate_values.update(gates or {})

    count = len(points)
    extra = {'dropped_nonfinite': dropped}
    if up_columns is not None:
        extra['dropped_no_up'] = dropped_no_up
        if up_sigma:
            # Read by _finish: the ups' own error, in the offset's 1-sigma.
            extra['up_sigma_deg'] = math.degrees(float(up_sigma))
    min_samples = gate_values['min_samples'] or max(10, 4 * _parameter_count(model, dim))
    if count < min_samples:
        return _rejected(sensor, dim, field, count,
                         f'only {count} valid samples (need {min_samples})', 'min_samples',
                         extra)
    # The whole fit works on (dim, N) columns: every element-wise operation then runs over
    # a contiguous row of N values (an (N, 3) layout makes numpy loop over rows of 3, which
    # costs several times more), and a mean is a product with ones.
    normalised, centre, scale = _normalise_columns(points, column_sums)
    if robust and math.isfinite(scale) and scale > 0.0:
        keep = _without_gross_outliers(normalised)
        if keep is not None:
            points = points[keep]
            if up_columns is not None:
                up_columns = up_columns[:, keep]
            extra['dropped_outliers'] = count - len(points)
            count = len(points)
            if count < min_samples:
                return _rejected(sensor, dim, field, count,
                                 f'only {count} valid samples (need {min_samples})',
                                 'min_samples', extra)
            normalised, centre, scale = _normalise_columns(points)
    if not math.isfinite(scale):
        # Past about 1e154 the squares overflow; no sensor reads that in SI units.
        return _rejected(sensor, dim, field, count, 'sample values too large to fit (their '
                         'squares overflow a float: wrong units?)', 'degenerate', extra)
    # No sample lies further than sqrt(N) RMS distances from the centre, so the bound
    # decides without a pass over the samples unless the spread is at rounding level.
    bound = max(abs(value) for value in centre.tolist()) + math.sqrt(count) * scale
    if not (scale > 1e-12 * max(1.0, bound)
            or scale > 1e-12 * max(1.0, float(np.max(np.abs(points))))):
        return _rejected(sensor, dim, field, count, 'samples do not vary', 'degenerate', extra)

    if (check_flat and model in ('sphere', 'axis', 'full') and dim == 3 and prior is None
            and _maybe_flat(normalised)):
        # 'auto' finds this out by its model choice; an explicit model must be told: its
        # 1-sigma comes from the noise's curvature across a direction the samples do not
        # observe (a yaw-only ring: 1 field off, with a 1-sigma of 0.013 field).
        ring = ring_geometry(points)
        # Flat and round: a cap is flat too, but filled, and its curvature gives the normal.
        if ring is not None and ring.planar() and ring.radial_spread <= MAX_RADIAL_SPREAD:
            thickness = ring.thickness / ring.radius
            return _rejected(sensor, dim, field, count, (
                f'the samples lie in one plane (a ring or clusters, {thickness:.1%} thick): a '
                f'{model} through them slides along the normal, whose offset they do not '
                'observe; turn the board about another axis'), 'degenerate', extra)

    starts = fitted_full = None
    if model == 'auto' and dim == 3 and up_columns is None:
        starts = _Starts(normalised, robust)
    if starts is not None and starts.spans_the_sphere():
        # On a well covered sphere 'auto' picks the full ellipsoid, and the full fit's own
        # covariance shows that at least as clearly as the prediction at the sphere start
        # that _choose_model computes: fit it first, and leave the model choice out when
        # its 1-sigma are far inside the limits (it would have chosen the same fit).
        try:
            fitted_full = _fit_normalised(normalised, dim, 'full', field, scale, noise_sigma,
                                          robust, refine, soft_iron_sigma=soft_iron_sigma,
                                          starts=starts)
        except FitError:
            pass
        else:
            kept = {}
            estimate = _finish(fitted_full, sensor, dim, field, centre, scale, count,
                               gate_values, dict(extra), kept)
            if _clearly_identifiable(estimate, fitted_full['parameters'],
                                     kept.get('covariance')):
                return estimate
    try:
        result = _fit_normalised(normalised, dim, model, field, scale, noise_sigma, robust,
                                 refine, _NormalisedPrior.of(prior, centre, scale),
                                 up_columns, leakage_prior, soft_iron_sigma, fitted_full,
                                 starts)
    except FitError as error:
        return _rejected(sensor, dim, field, count, str(error), 'degenerate', extra)
    if fitted_full is not None and result is fitted_full:
        return estimate
    estimate = _finish(result, sensor, dim, field, centre, scale, count, gate_values,
                       dict(extra))
    misfit = result.get('misfit')
    if misfit is None:
        return estimate
    # The full fit made first (spans_the_sphere) is this very fit: the same samples, starts
    # and arguments (soft_iron_sigma leaves the richest model alone).
    return _replace_misfit(estimate, misfit, lambda: _finish(
        fitted_full if fitted_full is not None else _fit_normalised(
            normalised, dim, _richest_model_name(dim), field, scale, noise_sigma, robust,
            refine),
        sensor, dim, field, centre, scale, count, gate_values, dict(extra)))


def bias_corrected(estimate, samples, field=None, robust=True, gates=None,
                   refine='gauss-newton'):
    """
    Return ``estimate`` with its bias estimated by a parametric bootstrap taken out.

    ``estimate`` is an unregularised fit of ``samples`` with the other arguments as given
    to fit_calibration. Only an accepted 3D axis or full ellipsoid with coverage below
    BIAS_CORRECTION_MAX_COVERAGE is corrected (``bias_correction_applies``); any other, and
    one whose bias could not be estimated, comes back as it is.

    The samples pulled onto the fitted surface (along their calibrated direction) stand in
    for the true ones; BIAS_CORRECTION_REPLICATES sets of them with the fit's own noise
    added are fitted with the same model, and their mean's shift is the bias there. It is
    taken at the once-corrected estimate (estimate_bias_shift) and subtracted from offset,
    matrix and field. The noise is seeded, so the same samples give the same result.
    Measured on +-45 deg caps (1,500 samples, 0.5 % noise, 30 seeds, bench_cap_bias.py):
    the offset's mean error went from 2.2 to 0.1 of its 1-sigma and its RMSE to 0.4x; the
    1-sigma grows by the replicates' own scatter.
    """
    if not bias_correction_applies(estimate):
        return estimate
    shift = estimate_bias_shift(estimate, samples, field, robust, gates, refine)
    return estimate if shift is None else shifted_by(estimate, shift)


def bias_correction_applies(estimate):
    """Return True for an estimate ``bias_corrected`` would correct."""
    return (estimate.accepted and estimate.model in ('axis', 'full') and estimate.dim == 3
            and estimate.coverage < BIAS_CORRECTION_MAX_COVERAGE
            and not estimate.extra.get('band'))


def estimate_bias_shift(estimate, samples, field=None, robust=True, gates=None,
                        refine='gauss-newton'):
    """
    Return the bootstrap's correction of ``estimate`` as a dict, or None.

    Keys: ``offset_shift`` (dim,), ``matrix_shift`` (dim, dim), ``field_shift`` (0 with a
    known ``field``), ``replicates``, ``levels``. None when a replicate is not accepted or
    the once-corrected matrix is not positive definite.

    The bias is taken at the once-corrected estimate, not at ``estimate``: the fit lies
    where the bias is larger than at the truth, so its own bias over-corrects (+-45 deg cap,
    3,000 samples: the mean error went from -1.1 / +1.7 to +0.37 / -0.52 units of 50). At
    the once-corrected point it is +0.04 / -0.03 (bench_cap_bias.py); a third level
    swings back (+0.14 / -0.18). The same noise draws serve both levels.
    """
    points = np.asarray(samples, dtype=float)
    points = points[np.all(np.isfinite(points), axis=1)]
    noise = float(estimate.extra.get('noise_sigma') or estimate.rms_residual)
    first = _replicate_means(estimate, points, field, noise, robust, gates, refine)
    if first is None:
        return None
    once = shifted_by(estimate, _shift_against(estimate, first, field))
    if once is estimate:
        # The once-corrected matrix is not positive definite: no point to take the bias at.
        return None
    second = _replicate_means(once, points, field, noise, robust, gates, refine)
    if second is None:
        return None
    # Subtract from ``estimate`` the bias found at ``once``.
    return dict(_shift_against(once, second, field), levels=2)


def _shift_against(estimate, means, field):
    """Return the shift that takes out the bias ``means`` - ``estimate`` (a shifted_by dict)."""
    return {'offset_shift': estimate.offset - means[0],
            'matrix_shift': _symmetrise(estimate.matrix - means[1]),
            'field_shift': 0.0 if field is not None else estimate.field - means[2],
            'replicates': BIAS_CORRECTION_REPLICATES}


def _replicate_means(estimate, points, field, noise, robust, gates, refine):
    """
    Return the mean (offset, matrix, field) of the bootstrap fits about ``estimate``.

    The samples ``points`` are pulled onto its surface along their calibrated direction;
    BIAS_CORRECTION_REPLICATES copies get noise of 1-sigma ``noise`` (seeded) and are fitted
    with its model. None when a sample maps to the centre or a replicate is not accepted.
    """
    calibrated = (points - estimate.offset) @ estimate.matrix.T
    norms = np.linalg.norm(calibrated, axis=1)
    if not (norms > 0.0).all():
        return None
    on_surface = (calibrated * (estimate.field / norms)[:, None]) @ np.linalg.inv(
        estimate.matrix).T + estimate.offset
    rng = np.random.default_rng(BIAS_CORRECTION_SEED)
    offsets, matrices, fields = [], [], []
    for _ in range(BIAS_CORRECTION_REPLICATES):
        replicate = _fit_calibration(
            on_surface + rng.normal(scale=noise, size=on_surface.shape), estimate.sensor,
            estimate.model, field, noise, False, robust, gates, refine, None, None, None, None,
            check_flat=False)
        if not replicate.accepted:
            return None
        offsets.append(replicate.offset)
        matrices.append(replicate.matrix)
        fields.append(replicate.field)
    return np.mean(offsets, axis=0), np.mean(matrices, axis=0), float(np.mean(fields))


def shifted_by(estimate, shift):
    """
    Return ``estimate`` with the correction ``shift`` (estimate_bias_shift) applied.

    Unchanged when the corrected matrix is not positive definite.
    """
    matrix = estimate.matrix + shift['matrix_shift']
    if not np.linalg.eigvalsh(matrix).min() > 0.0:
        return estimate
    # The bias estimate carries the replicates' scatter over their count.
    inflation = 1.0 + 1.0 / shift['replicates']
    extra = dict(estimate.extra)
    extra['bias_correction'] = {'offset_shift': np.asarray(shift['offset_shift']).tolist(),
                                'replicates': int(shift['replicates']),
                                'levels': int(shift.get('levels', 1))}
    return replace(
        estimate, offset=estimate.offset + shift['offset_shift'], matrix=matrix,
        field=estimate.field + shift['field_shift'],
        offset_stddev=estimate.offset_stddev * math.sqrt(inflation),
        covariance=None if estimate.covariance is None else estimate.covariance * inflation,
        extra=extra)


def _clearly_identifiable(estimate, parameters, covariance):
    """
    Return True when an accepted full fit is identifiable by a wide margin.

    The figures are those _choose_model predicts at the sphere start (the offset's largest
    1-sigma and the radius' relative to the radius, the gains' 1-sigma), here from the
    fit's own covariance ``covariance`` (normalised parameters), on calibrated directions
    that cover the sphere. There the prediction agrees with them to about 20 % (measured
    on 71 synthetic sets of 90 % coverage or more, 300 to 8,000 samples, up to 30 % of
    soft iron: ratios 0.82 to 1.21), far inside the margin.
    """
    if (covariance is None or not estimate.accepted or estimate.model != 'full'
            or len(covariance) <= 4 or estimate.coverage < AUTO_SHORTCUT_MIN_COVERAGE):
        # A 'full' fit that came back as a simpler model (an outlier can do that) has no
        # gains to judge: the model choice decides.
        return False
    radius_sq = float(parameters[3]) ** 2
    offset_std = math.sqrt(max(float(_eigh(covariance[:3, :3], vectors=False)[0][-1]), 0.0)
                           / radius_sq)
    variances = covariance.diagonal().tolist()
    gain_std = math.sqrt(max(variances[3] / radius_sq, max(variances[4:])))
    return (offset_std * AUTO_SHORTCUT_MARGIN < AUTO_MAX_OFFSET_STD
            and gain_std * AUTO_SHORTCUT_MARGIN < AUTO_MAX_GAIN_STD)


def _replace_misfit(simple, misfit, fit_full):
    """
    Return the richest model for a simpler one that misfits, or the simpler one rejected.

    ``misfit`` is ``(residual ratio, F statistic)`` of the simpler model against the start
    of the richest (the full ellipsoid, or the ellipse of a planar fit); ``fit_full()`` fits
    the richest model.
    """
    ratio, statistic = misfit
    richest, the_richest = (('an ellipse', 'the ellipse') if simple.dim == 2
                            else ('a full ellipsoid', 'the full ellipsoid'))
    found = (f'the {simple.model} leaves {ratio:.2f}x the residual of {richest} '
             f'(F = {statistic:.0f}): soft iron it cannot model')
    try:
        full = fit_full()
    except FitError:
        full = None
    if full is not None and full.accepted:
        relative_std = float(np.max(full.offset_stddev[:full.dim])) / full.field
        if relative_std < AUTO_MAX_MISFIT_OFFSET_STD:
            full.extra['model_note'] = found
            note = f'{full.model} chosen: {found}'
            full.reason = note if not full.reason else f'{note}; {full.reason}'
            return full
        found += (f', and {richest} is not identifiable yet (offset 1-sigma '
                  f'{relative_std:.1%} of the field)')
    elif full is not None:
        found += f', and {the_richest} is rejected too ({full.reason})'
    if simple.extra.get('soft_iron_sigma'):
        # Its 1-sigma holds the soft iron it leaves out (soft_iron_sigma): usable as it is.
        note = f'{simple.model} kept: {found}; its 1-sigma holds the soft iron it leaves out'
        simple.extra['model_note'] = found
        simple.reason = note if not simple.reason else f'{note}; {simple.reason}'
        return simple
    simple.status = 'rejected'
    simple.extra['gate'] = 'misfit'
    simple.reason = found + (f'; {simple.extra["hint"]}' if simple.extra.get('hint') else '')
    return simple


def algebraic_sphere(samples):
    """
    Return the closed-form (Kasa) sphere ``(centre, radius)`` of (N, dim) samples.

    A cheap centre for coverage feedback before any full fit; raises FitError when the
    samples do not determine a sphere.
    """
    points = np.asarray(samples, dtype=float)
    points = points[np.all(np.isfinite(points), axis=1)]
    if len(points) < points.shape[1] + 1:
        raise FitError('too few samples for a sphere')
    columns, centre, scale = _normalise_columns(points)
    if not scale > 0.0:
        raise FitError('samples do not vary')
    unit_centre, unit_radius = _kasa(columns)
    return centre + scale * unit_centre, scale * unit_radius


def _maybe_flat(columns):
    """
    Return False when centred ``columns`` (3, N) are too thick for Ring.planar.

    A cheap look (their 3x3 scatter, some 20 us) before ring_geometry (0.5 ms on 3,000
    samples), so that a fit of samples all around the sphere pays nothing for the check:
    the spread across the flattest direction against the spread in the plane. A ring's
    radius is at most 3.4 times that spread on an arc of 60 deg or more (1.0 on a whole
    ring); a shorter flat arc, whose ring radius is larger still, goes unchecked.
    """
    spreads = np.linalg.eigvalsh(columns @ columns.T)
    return float(spreads[0]) <= (4.0 * PLANAR_THICKNESS_RATIO) ** 2 * float(
        spreads[1] + spreads[2])


def gross_outlier_mask(samples):
    """
    Return the mask of (N, dim) samples that are no gross outlier, or None when none is.

    What a robust fit_calibration leaves out first (GROSS_OUTLIER_FACTOR); for the callers
    that look at a window's samples before a fit (its coverage, its geometry).
    """
    points = np.asarray(samples, dtype=float)
    if points.ndim != 2 or len(points) < 3 or not np.isfinite(points).all():
        return None
    columns, _, scale = _normalise_columns(points)
    if not (math.isfinite(scale) and scale > 0.0):
        return None
    return _without_gross_outliers(columns)


def _without_gross_outliers(columns):
    """
    Return the mask of the samples to keep, or None to keep them all.

    ``columns`` are the centred samples (dim, N) in RMS units (their mean squared distance
    from the centre is 1). See GROSS_OUTLIER_FACTOR.
    """
    factor_sq = GROSS_OUTLIER_FACTOR ** 2
    squared = np.einsum('ij,ij->j', columns, columns)
    if not squared.max() > factor_sq:
        return None
    distance_sq = columns - np.median(columns, axis=1)[:, None]
    distance_sq = np.einsum('ij,ij->j', distance_sq, distance_sq)
    middle = len(distance_sq) // 2
    keep = distance_sq <= factor_sq * np.partition(distance_sq, middle)[middle]
    dropped = len(keep) - int(np.count_nonzero(keep))
    if dropped == 0 or dropped > GROSS_OUTLIER_MAX_SHARE * len(keep):
        return None
    return keep


def _normalise_columns(points, column_sums=None):
    """
    Return ((points - centre) / scale as (dim, N) columns, centre, RMS distance scale).

    ``column_sums``: the sums of the columns of ``points`` when already known.
    """
    count = len(points)
    if column_sums is None:
        column_sums = np.ones(count) @ points
    centre = column_sums * (1.0 / count)
    # Transposed and centred in one pass (the output order forced to rows of N).
    columns = np.subtract(points.T, centre[:, None], out=np.empty(points.shape[::-1]))
    flat = columns.reshape(-1)
    scale = math.sqrt(float(flat @ flat) / count)
    if scale > 0.0:
        columns *= 1.0 / scale
    return columns, centre, scale


def _clean_samples(samples, planar):
    """Return (finite points (N, dim), dim, non-finite count, their column sums or None)."""
    array = np.asarray(samples, dtype=float)
    if array.ndim != 2 or array.shape[1] not in (2, 3):
        raise ValueError(f'samples must be an (N, 3) or (N, 2) array, not shape {array.shape}')
    if array.shape[1] == 2:
        planar = True
    if planar:
        array = array[:, :2]
    # A sum is finite exactly when every term is (short of an overflow that only absurd
    # values reach): finite column sums clear every sample at once (and give the centre),
    # else the sums of the rows find the samples to drop.
    column_sums = np.ones(len(array)) @ array
    if np.isfinite(column_sums).all():
        return array, array.shape[1], 0, column_sums
    finite = np.isfinite(array @ np.ones(array.shape[1]))
    if finite.all():
        return array, array.shape[1], 0, None
    return array[finite], array.shape[1], int(np.count_nonzero(~finite)), None


def _clean_planar_with_ups(samples, ups):
    """
    Return (points (N, 2), 2, non-finite count, unit ups (3, N), no-up count).

    The rows of ``samples`` and ``ups`` go together; a sample without a usable up is dropped.
    """
    array = np.asarray(samples, dtype=float)
    if array.ndim != 2 or array.shape[1] not in (2, 3):
        raise ValueError(f'samples must be an (N, 3) or (N, 2) array, not shape {array.shape}')
    up_array = np.asarray(ups, dtype=float)
    if up_array.shape != (len(array), 3):
        raise ValueError(f'ups must be an ({len(array)}, 3) array, not shape {up_array.shape}')
    array = array[:, :2]
    finite = np.all(np.isfinite(array), axis=1)
    with np.errstate(invalid='ignore'):
        lengths = np.sqrt(np.einsum('ij,ij->i', up_array, up_array))
        usable = np.all(np.isfinite(up_array), axis=1) & (lengths > 0.0)
        usable &= up_array[:, 2] >= MIN_UP_Z * np.where(usable, lengths, 1.0)
    keep = finite & usable
    units = up_array[keep] / lengths[keep, None]
    return (array[keep], 2, int(np.count_nonzero(~finite)), np.ascontiguousarray(units.T),
            int(np.count_nonzero(finite & ~usable)))


def _leakage_prior_values(inclination_prior):
    """Return ``(q, sigma_q)`` of an ``(inclination, sigma)`` prior (rad), or None."""
    if inclination_prior is None:
        return None
    try:
        inclination, sigma = (float(value) for value in inclination_prior)
    except (TypeError, ValueError):
        raise ValueError('inclination_prior must be (inclination_rad, sigma_rad)') from None
    if not abs(inclination) < 0.5 * math.pi or not (math.isfinite(sigma) and sigma > 0.0):
        raise ValueError('inclination_prior needs |inclination| < pi/2 and sigma > 0, not '
                         f'{inclination_prior}')
    # q = -tan(I): dq/dI = -1 / cos(I)^2.
    return -math.tan(inclination), sigma / math.cos(inclination) ** 2


def _check_model(model, dim):
    if dim == 2:
        model = _PLANAR_ALIASES.get(model, model)
        allowed = ('auto',) + PLANAR_MODELS
    else:
        allowed = ('auto',) + SPATIAL_MODELS
    if model not in allowed:
        raise ValueError(f'model must be one of {allowed} for {dim}D samples, not {model!r}')
    return model


def _parameter_count(model, dim):
    return dim + _GAIN_COUNT[model](dim) + (0 if model == 'offset' else 1)


_GAIN_COUNT = {'offset': lambda d: 0, 'sphere': lambda d: 0, 'circle': lambda d: 0,
               'auto': lambda d: 0, 'axis': lambda d: d - 1,
               'full': lambda d: d * (d + 1) // 2 - 1, 'ellipse': lambda d: 2}


@lru_cache(maxsize=None)
def _shape_basis(model, dim):
    """
    Return T (dim*dim, P): ``M = I + reshape(T @ p)``, traceless symmetric directions.

    The overall scale of M is carried by the radius, so the shape has no gauge freedom.
    Cached (read-only) with its pseudo-inverse, see ``_basis_parts``.
    """
    basis = _build_shape_basis(model, dim)
    basis.setflags(write=False)
    return basis


@lru_cache(maxsize=None)
def _basis_parts(model, dim):
    """Return (T, pinv(T)) of ``_shape_basis``, built once per model."""
    basis = _shape_basis(model, dim)
    parts = (basis, np.linalg.pinv(basis) if basis.shape[1] else np.zeros((0, dim * dim)))
    for part in parts:
        part.setflags(write=False)
    return parts


def _build_shape_basis(model, dim):
    columns = []
    if model in ('axis', 'full', 'ellipse'):
        for j in range(dim - 1):
            unit = np.zeros((dim, dim))
            unit[j, j], unit[j + 1, j + 1] = 1.0, -1.0
            columns.append(unit.reshape(-1))
        if model in ('full', 'ellipse'):
            for j in range(dim):
                for k in range(j + 1, dim):
                    unit = np.zeros((dim, dim))
                    unit[j, k] = unit[k, j] = 1.0
                    columns.append(unit.reshape(-1))
    if not columns:
        return np.zeros((dim * dim, 0))
    return np.array(columns).T


def _shape_rows(name, u, e, out):
    """
    Write d|M e|/dp into ``out`` (count, N) for the traceless basis of ``_shape_basis``.

    ``d|M e| / dM = u e^T``, so each row is a short combination of products ``u_j e_k``;
    written out it avoids an (N, dim, dim) intermediate.
    """
    dim = u.shape[0]
    count = out.shape[0]
    products = u * e
    if dim == 3 and count == 5:
        # The full ellipsoid, the hot case, written out (no loop bookkeeping).
        ux, uy, uz = u
        ex, ey, ez = e
        np.subtract(products[0], products[1], out=out[0])
        np.subtract(products[1], products[2], out=out[1])
        np.multiply(ux, ey, out=out[2])
        out[2] += uy * ex
        np.multiply(ux, ez, out=out[3])
        out[3] += uz * ex
        np.multiply(uy, ez, out=out[4])
        out[4] += uz * ey
        return
    rows = [(products[j], products[j + 1]) for j in range(dim - 1)]
    index = 0
    for first, second in rows[:count]:
        np.subtract(first, second, out=out[index])
        index += 1
    if name in ('full', 'ellipse'):
        for j in range(dim):
            for k in range(j + 1, dim):
                if index == count:
                    return
                np.multiply(u[j], e[k], out=out[index])
                out[index] += u[k] * e[j]
                index += 1


class _Model:
    """
    One model's parametrisation: centre c, radius R (unless fixed), shape p, leakage q.

    The leakage (planar fits with ups only) is the last parameter, so that every other
    index is the same with or without it.
    """

    def __init__(self, name, dim, known_radius=None, leakage=False):
        self.name = name
        self.dim = dim
        self.basis, self._basis_pinv = _basis_parts(name, dim)
        self.fixed_radius = known_radius if name == 'offset' else None
        self.shape_from = dim + (0 if self.fixed_radius else 1)
        self.leakage = bool(leakage)
        self.size = self.shape_from + self.basis.shape[1] + int(self.leakage)

    def pack(self, centre, unit_matrix, leakage=0.0):
        """Return parameters for ``|unit_matrix (x - c)| = 1`` (a symmetric PD matrix)."""
        dim = self.dim
        scale = float(unit_matrix.trace()) / dim
        parameters = np.empty(self.size)
        parameters[:dim] = centre
        if self.fixed_radius is None:
            parameters[dim] = 1.0 / scale
        shapes = self.basis.shape[1]
        if shapes:
            # The traceless symmetric shape lies in the span of the basis: its
            # pseudo-inverse gives the least-squares (here exact) coordinates.
            shape = unit_matrix / scale - _identity(dim)
            parameters[self.shape_from:self.shape_from + shapes] = (
                self._basis_pinv @ shape.reshape(-1))
        if self.leakage:
            parameters[-1] = leakage
        return parameters

    def unpack(self, parameters):
        """Return (centre, shape matrix M with trace dim, radius R)."""
        dim = self.dim
        centre = parameters[:dim]
        radius = parameters[dim] if self.fixed_radius is None else self.fixed_radius
        shapes = self.basis.shape[1]
        if not shapes:
            return centre, np.eye(dim), radius
        matrix = (self.basis @ parameters[self.shape_from:self.shape_from + shapes]).reshape(
            dim, dim)
        matrix.flat[::dim + 1] += 1.0
        return centre, matrix, radius

    def unit_matrix(self, parameters):
        """Return the matrix that maps ``x - c`` onto the unit sphere."""
        _, matrix, radius = self.unpack(parameters)
        return matrix / radius

    def residual_and_jacobian(self, columns, parameters):
        """
        Return r (N,), J^T (size, N) and the unit directions (dim, N) of the samples.

        ``columns`` holds the samples as rows of coordinates (dim, N): every element-wise
        operation then runs over one contiguous row, which makes this hot loop of the fit
        several times faster than on (N, dim) samples.

        ``r = (|M e| - R) / |M u|`` with ``e = x - c``, ``u = M e / |M e|``: for a sphere it is
        exactly ``|x - c| - R``; for an ellipsoid the distance along the surface normal to
        first order, so its noise has the variance of the raw per-axis noise. The gain
        ``|M u|`` is held fixed in J (it changes the estimating equation only at second
        order because the gain depends on the direction, not on the radial error). ``u`` is
        also the calibrated direction of each sample (what the coverage is counted on).
        With the leakage, ``columns`` holds the unit ups as three more rows (see
        ``_leaky_residual_and_jacobian``).
        """
        if self.leakage:
            return self._leaky_residual_and_jacobian(columns, parameters)
        dim = self.dim
        centre, matrix, radius = self.unpack(parameters)
        # Few fresh arrays, the rest in place: a fit usually starts on caches another
        # program left cold, where every new array costs its memory traffic.
        offsets, directions, norms = _offsets_and_directions(columns, centre, matrix)
        jacobian = np.empty((self.size, columns.shape[1]))
        normals = matrix @ directions
        inverse_gain = 1.0 / _column_norms(normals)
        lengths = norms.copy()
        residual = _normal_distance(norms, radius, inverse_gain)
        # r = (a - R) a / |w|, a = |M e|, w = M M e: its exact derivative. The gain's part
        # is proportional to r; it matters where the shape trades with the offset (a cap):
        # held fixed there, Gauss-Newton stepped against the cost it line-searched and
        # stopped 8-10 of a 50 field off along a 45 deg cap's axis.
        inverse_length = 1.0 / np.maximum(lengths, 1e-300)
        lead = inverse_gain * (2.0 - radius * inverse_length)
        curvature = residual * inverse_gain * inverse_gain
        twice = matrix @ normals
        np.multiply(normals, -lead, out=jacobian[:dim])
        jacobian[:dim] += (matrix @ twice) * (curvature * inverse_length)
        row = dim
        if self.fixed_radius is None:
            np.negative(inverse_gain, out=jacobian[dim])
            row += 1
        if self.basis.shape[1]:
            # d|M e|/dp_k = u^T B_k e; d|w|/dp_k adds v^T B_k n + (M v)^T B_k e.
            shape_rows = jacobian[row:]
            _shape_rows(self.name, directions * lead - twice * (curvature * inverse_length),
                        offsets, shape_rows)
            gain_rows = np.empty_like(shape_rows)
            _shape_rows(self.name, normals * curvature, directions, gain_rows)
            shape_rows -= gain_rows
        return residual, jacobian, directions

    def trial_residual(self, columns, parameters):
        """
        Return ``(r, residual_and_jacobian's result or None)`` of a trial step.

        A Gauss-Newton step that does not lower the cost is halved and tried again (four
        trials in five on a cap's flat valley): its Jacobian would be thrown away, so only r
        is formed, with the same arithmetic (the same bits). The leakage model has no
        cheaper residual: its full evaluation comes along, for an accepted step to keep.
        """
        if self.leakage:
            evaluation = self._leaky_residual_and_jacobian(columns, parameters)
            return evaluation[0], evaluation
        centre, matrix, radius = self.unpack(parameters)
        _, directions, norms = _offsets_and_directions(columns, centre, matrix)
        inverse_gain = 1.0 / _column_norms(matrix @ directions)
        return _normal_distance(norms, radius, inverse_gain), None

    def _leaky_residual_and_jacobian(self, columns, parameters):
        """
        Return r, J^T and directions of the tilt-leakage model (planar, rows x, y, up).

        ``d = M e - q R a`` (``a`` the up's x-y, ``e = x - c``); ``f = sqrt(d^T A d)`` with
        ``A = I + a a^T / u_z^2`` is R exactly when ``d / R`` is the x-y of a unit vector
        square to up. ``r = (f - R) / |M v|`` with ``v = A d / f`` (``M v`` is the gradient
        of f in x, so r is the orthogonal distance to first order, as without leakage).
        ``dr/dq = -R (v . a) / |M v|``; the shape rows are those of ``_shape_rows`` with
        ``v`` in place of the direction. The directions are those of ``d`` (the horizontal
        north), on which the coverage is counted.
        """
        dim = self.dim
        centre, matrix, radius = self.unpack(parameters)
        leakage = parameters[-1]
        points, up = columns[:dim], columns[dim:]
        along = up[:dim]
        offsets = points - centre[:, None]
        transformed = matrix @ offsets - (leakage * radius) * along
        projection = np.einsum('ij,ij->j', along, transformed)
        inverse_z_sq = 1.0 / (up[dim] * up[dim])
        metric = np.sqrt(np.einsum('ij,ij->j', transformed, transformed)
                         + projection * projection * inverse_z_sq)
        inverse_metric = 1.0 / np.maximum(metric, 1e-300)
        gradient = (transformed + along * (projection * inverse_z_sq)) * inverse_metric
        normals = matrix @ gradient
        inverse_gain = 1.0 / _column_norms(normals)
        residual = (metric - radius) * inverse_gain
        gradient_along = np.einsum('ij,ij->j', gradient, along)
        jacobian = np.empty((self.size, columns.shape[1]))
        np.multiply(normals, -inverse_gain, out=jacobian[:dim])
        if self.fixed_radius is None:
            np.multiply(-leakage * gradient_along - 1.0, inverse_gain, out=jacobian[dim])
        shapes = self.basis.shape[1]
        if shapes:
            rows = jacobian[self.shape_from:self.shape_from + shapes]
            _shape_rows(self.name, gradient, offsets, rows)
            rows *= inverse_gain
        np.multiply(gradient_along, -radius * inverse_gain, out=jacobian[-1])
        directions = transformed / np.maximum(_column_norms(transformed), 1e-300)
        return residual, jacobian, directions

    def radius_gradient(self, parameters, eigen=None):
        """
        Return d(radius of the unit-sphere map, det-normalised)/d(parameters).

        ``eigen``: the eigenvalues and vectors of the shape matrix M, when known (they give
        its determinant and inverse without two more LAPACK calls).
        """
        dim = self.dim
        gradient = np.zeros(self.size)
        if self.fixed_radius is not None:
            return gradient
        _, matrix, radius = self.unpack(parameters)
        if eigen is None:
            determinant, inverse = np.linalg.det(matrix), np.linalg.inv(matrix)
        else:
            values, vectors = eigen
            determinant, inverse = math.prod(values.tolist()), (vectors / values) @ vectors.T
        determinant_root = determinant ** (-1.0 / dim)
        gradient[dim] = determinant_root
        # trace(M^-1 B_k) for every basis matrix B_k at once (M^-1 is symmetric).
        traces = inverse.reshape(-1) @ self.basis
        gradient[dim + 1:dim + 1 + traces.size] = -radius * determinant_root / dim * traces
        return gradient


# --- closed-form starts --------------------------------------------------------------------

def _kasa(columns):
    """Return the algebraic (Kasa) sphere centre and radius of normalised (dim, N) columns."""
    return _kasa_from_moments(_conic_moments(columns, quadratic=False), columns.shape[0])


def _conic_moments(columns, quadratic=True):
    """
    Return ``[D; t] [D; t]^T``: the normal equations of every closed-form start at once.

    The design rows D are the linear terms x, y(, z) and 1, then (``quadratic``) the
    traceless quadratic ones x^2 - z^2, y^2 - z^2, 2xy, 2xz, 2yz (2D: x^2 - y^2, 2xy);
    the target t is -|x|^2. The sphere's (Kasa's), the axis-aligned and the full quadric's
    normal equations are leading blocks of this one matrix, which one product gives.
    """
    dim, count = columns.shape
    linear = dim + 1
    shapes = (5 if dim == 3 else 2) if quadratic else 0
    design = np.empty((linear + shapes + 1, count))
    design[:dim] = columns
    design[dim] = 1.0
    squares = np.square(columns)
    np.matmul(_ones(dim), squares, out=design[-1])
    np.negative(design[-1], out=design[-1])
    if shapes:
        doubled = columns * 2.0
        if dim == 3:
            np.subtract(squares[0], squares[2], out=design[4])
            np.subtract(squares[1], squares[2], out=design[5])
            np.multiply(columns[0], doubled[1], out=design[6])
            np.multiply(columns[0], doubled[2], out=design[7])
            np.multiply(columns[1], doubled[2], out=design[8])
        else:
            np.subtract(squares[0], squares[1], out=design[3])
            np.multiply(columns[0], doubled[1], out=design[4])
    return _gram(design)


def _solve_moments(moments, size, name):
    """Solve the normal equations of the first ``size`` design rows of ``_conic_moments``."""
    try:
        return _solve(moments[:size, :size], moments[:size, -1])
    except np.linalg.LinAlgError as error:
        raise FitError(f'the {name} model is not identifiable from these samples (they span '
                       'too few dimensions)') from error


def _kasa_from_moments(moments, dim):
    """Return Kasa's sphere (centre, radius) from ``_conic_moments``."""
    # |x|^2 = 2 c.x + R^2 - |c|^2 is linear in x and 1, with the target -t.
    solution = -_solve_moments(moments, dim + 1, 'sphere' if dim == 3 else 'circle')
    centre = 0.5 * solution[:dim]
    radius_sq = float(solution[dim]) + float(centre @ centre)
    if not radius_sq > 0.0:
        raise FitError('samples are degenerate: no sphere fits them')
    return centre, math.sqrt(radius_sq)


def _quadric_from_moments(moments, model, dim):
    """
    Return centre and matrix of the quadric fit with a fixed trace, from ``_conic_moments``.

    ``x^T A x + l.x + k = 0`` with ``trace(A) = dim`` (no local minima, no trivial
    solution): the trace fixes the scale, the traceless part of A and l, k are linear.
    """
    if dim == 3:
        full = model == 'full'
        p = _solve_moments(moments, 9 if full else 6, model).tolist()
        xx_zz, yy_zz = p[4], p[5]
        xy, xz, yz = p[6:9] if full else (0.0, 0.0, 0.0)
        a = np.array([[1.0 + xx_zz, xy, xz], [xy, 1.0 + yy_zz, yz],
                      [xz, yz, 1.0 - xx_zz - yy_zz]])
        linear, constant = np.array(p[:3]), p[3]
    else:
        p = _solve_moments(moments, 5, 'ellipse').tolist()
        a = np.array([[1.0 + p[3], p[4]], [p[4], 1.0 - p[3]]])
        linear, constant = np.array(p[:2]), p[2]
    try:
        centre = -0.5 * _solve(a, linear)
    except np.linalg.LinAlgError as error:
        raise FitError('samples are degenerate: no ellipsoid fits them') from error
    level = float(centre @ a @ centre) - constant
    if level == 0.0:
        raise FitError('the algebraic fit is not an ellipsoid (samples do not span it)')
    values, vectors = _eigh(a / level)
    if not (values > 0.0).all():
        raise FitError('the algebraic fit is not an ellipsoid (samples do not span it)')
    return centre, (vectors * np.sqrt(values)) @ vectors.T


# LAPACK directly: np.linalg wraps every call of these tiny (3x3 to 10x10) matrices in an
# error-state context and type checks that cost three times the factorisation itself.
# The routines are those np.linalg calls (LU with partial pivoting, the symmetric
# divide-and-conquer eigensolver on the lower triangle), with its errors.

def _solve(a, b):
    """Return ``np.linalg.solve(a, b)``; raise np.linalg.LinAlgError when a is singular."""
    _, _, solution, info = _lapack.dgesv(a, b)
    if info != 0:
        raise np.linalg.LinAlgError('Singular matrix')
    return solution


def _inverse(a):
    """Return ``np.linalg.inv(a)``; raise np.linalg.LinAlgError when a is singular."""
    return _solve(a, _identity(len(a)))


@lru_cache(maxsize=None)
def _ones(size):
    ones = np.ones(size)
    ones.setflags(write=False)
    return ones


@lru_cache(maxsize=None)
def _identity(size):
    identity = np.eye(size)
    identity.setflags(write=False)
    return identity


def _eigh(a, vectors=True):
    """Return ``np.linalg.eigh(a)`` (ascending values, vectors as columns), or the values."""
    values, vectors_, info = _lapack.dsyevd(a, compute_v=int(vectors), lower=1)
    if info != 0:
        raise np.linalg.LinAlgError('Eigenvalues did not converge')
    return (values, vectors_) if vectors else (values, None)


def _trimmed_start(columns, starter, robust, residual_of=None, moments=None, quadratic=True,
                   first=None):
    """
    Run a closed-form start, then refit it on the samples within 5 robust sigma.

    ``starter`` maps the ``_conic_moments`` (with the ``quadratic`` rows or not) of a set
    of columns to (centre, matrix); ``moments`` are those of ``columns`` when already known,
    ``first`` the starter's result on them.
    Return (centre, matrix, residual, keep): the orthogonal residual of the returned start
    and its 5-sigma mask, or None where the last refit left them unknown (the model choice
    reuses them). ``residual_of`` computes the orthogonal residual (default
    ``_orthogonal_residual``).
    """
    residual_of = residual_of or _orthogonal_residual
    count = columns.shape[1]
    inliers = None
    if first is not None:
        centre, matrix = first
    else:
        if moments is None:
            moments = _conic_moments(columns, quadratic)
        centre, matrix = starter(moments)
    if not robust:
        return centre, matrix, None, None
    for _ in range(2):
        residual = residual_of(columns, centre, matrix)
        keep = _within_five_sigma(residual)
        kept = int(np.count_nonzero(keep))
        if kept == count or kept < 0.5 * count or (
                inliers is not None and np.array_equal(keep, inliers)):
            return centre, matrix, residual, keep
        inliers = keep
        centre, matrix = starter(_conic_moments(columns.compress(inliers, axis=1), quadratic))
    return centre, matrix, None, None


def _within_five_sigma(residual):
    """Return the mask of residuals within 5 robust sigma of their median."""
    deviation = np.abs(residual - _median(residual))
    # The deviations are not negative: the median of them is already that of |deviation|.
    return deviation <= 5.0 * max(1.4826 * _median(deviation), 1e-15)


def _sphere_residual(columns, centre, unit_matrix):
    """Return ``_orthogonal_residual`` of a sphere start (``unit_matrix`` = I / R)."""
    residual = _column_norms(columns - centre[:, None])
    residual -= 1.0 / unit_matrix[0, 0]
    return residual


def _orthogonal_residual(columns, centre, unit_matrix):
    """Return the first-order orthogonal distances of (dim, N) columns to the surface."""
    transformed = unit_matrix.T @ (columns - centre[:, None])
    norms = _column_norms(transformed)
    directions = transformed / np.maximum(norms, 1e-300)
    gains = _column_norms(unit_matrix.T @ directions)
    return (norms - 1.0) / gains


def _offsets_and_directions(columns, centre, matrix):
    """Return ``e = x - c``, the unit directions of ``M e`` and ``|M e|`` (dim, N) / (N,)."""
    offsets = columns - centre[:, None]
    directions = matrix @ offsets
    norms = _column_norms(directions)
    directions *= 1.0 / np.maximum(norms, 1e-300)
    return offsets, directions, norms


def _normal_distance(norms, radius, inverse_gain):
    """Return ``(|M e| - R) / |M u|`` in place of ``norms`` (see residual_and_jacobian)."""
    norms -= radius
    norms *= inverse_gain
    return norms


def _column_norms(columns):
    # A product with ones sums the squared rows with less overhead than einsum.
    return np.sqrt(_ones(len(columns)) @ np.square(columns))


def _robust_sigma(residual):
    """Return 1.4826 * median |r| (the Gaussian sigma of residuals centred on zero)."""
    return max(1.4826 * _median(np.abs(residual), scratch=True), 1e-15)


def _median(values, scratch=False):
    """
    Return the median of a non-empty 1-D array, as np.median but without its overhead.

    ``scratch``: ``values`` is a temporary of the caller's, partitioned in place (no copy).
    """
    count = len(values)
    middle = count // 2
    ordered = values if scratch else values.copy()
    ordered.partition(middle)
    if count % 2:
        return float(ordered[middle])
    # Everything before the partition point is no larger: its maximum is the lower middle
    # (one pass, cheaper than partitioning at two points).
    return 0.5 * (float(ordered[:middle].max()) + float(ordered[middle]))


# --- geometric refinement ------------------------------------------------------------------

def _sigma_and_weights(residual, trimming):
    """Return (robust sigma, weights or None, dropped indices) from one ``|r|``."""
    magnitude = np.abs(residual)
    sigma = max(1.4826 * _median(magnitude, scratch=True), 1e-15)
    # The median reordered the magnitudes: take them again, in place (no copy for it).
    np.abs(residual, out=magnitude)
    return (sigma,) + _weights_of(magnitude, sigma, trimming)


def _weights_of(magnitude, sigma, trimming):
    """
    Return (weights, dropped) from the magnitudes of the residuals.

    ``weights`` is None when all are 1; ``dropped`` the indices of the trimmed samples
    (0/1 weights), None for Huber weights.
    """
    if trimming:
        keep = magnitude <= _TRIM_K * sigma
        if keep.all():
            return None, None
        return keep.astype(float), (~keep).nonzero()[0]
    # Huber: 1 inside k sigma, k sigma / |r| beyond, in one vector operation (a tiny |r|
    # gives a huge ratio, which the minimum turns into 1).
    return np.minimum(_HUBER_K * sigma / np.maximum(magnitude, 1e-300), 1.0), None


def _gram(jacobian):
    """
    Return ``J J^T`` of a (P, N) array.

    numpy computes ``J @ J.T`` as a symmetric rank-k update, which OpenBLAS runs at a third
    of the speed of the general product for a few rows and many columns; calling dgemm
    directly (on the Fortran-ordered transpose, so nothing is copied) avoids it.
    """
    if jacobian.shape[1] < 64 or not jacobian.flags.c_contiguous:
        return jacobian @ jacobian.T
    return _dgemm(1.0, jacobian.T, jacobian.T, trans_a=1)


def _normal_equations(jacobian, residual, weights, dropped):
    """
    Return ``(J W J^T, J W r)``.

    With 0/1 weights that drop few samples, the products of the whole set less those of
    the dropped samples: no weighted (P, N) copy of J is made, which costs more than the
    products themselves.
    """
    if weights is None:
        return _gram(jacobian), jacobian @ residual
    if dropped is not None and 4 * len(dropped) < len(residual):
        outliers = jacobian[:, dropped]
        return (_gram(jacobian) - outliers @ outliers.T,
                jacobian @ residual - outliers @ residual[dropped])
    weighted = jacobian * weights
    return weighted @ jacobian.T, weighted @ residual


def _gauss_newton(columns, model, parameters, robust, prior=None, close_start=False,
                  accept_start=None):
    """
    Refine by Gauss-Newton; return parameters, residual, weights, J^T, directions, steps, normal.

    Robust: Huber weights until the step is small, then hard trimming at 3.5 sigma for the
    last iterations, so clean data get plain least squares (full efficiency). A large set
    is first solved on a regular subsample (same optimum up to noise, a fraction of the
    cost), so that the full set needs only one Gauss-Newton step from a start that is
    already within a few of its 1-sigma. ``columns`` holds the samples as (dim, N).
    ``close_start``: the start is a closed-form fit of this model on a subsample (the
    quadric of an ellipsoid), which on samples all around the sphere is as close to the
    full set's optimum as the subsample's own optimum: the full set tries its one step
    from it first, and only a start too far for that goes through the subsample.
    ``accept_start(residual)`` (with ``close_start``) judges the start from the full set's
    residual there; False raises _StartRefused.
    ``weights`` is None when every sample has weight 1. ``normal`` is
    ``(J_in J_in^T, its inverse)`` of the returned Jacobian and weights when the last step
    already formed it (else None).
    """
    count = columns.shape[1]
    huber = robust
    steps = 0
    if count > 3 * _SUBSAMPLE:
        if close_start and prior is None:
            # Measured on full coverage with soft iron: the first step from the quadric
            # start is 4 sigma (median) either way, and the subsample's Huber step saved
            # nothing but cost a Jacobian. A start that is not this close (a cap, a burst
            # of outliers) costs one full-set Jacobian more than before.
            solution = _iterate(columns, model, parameters, robust, False,
                                first_step_tolerance=_SUBSAMPLE_STEP, give_up=True,
                                accept_start=accept_start)
            if solution is not None:
                return solution
        subsample = np.ascontiguousarray(columns[:, ::count // _SUBSAMPLE])
        # The subsample carries a fraction of the information: scale the prior alike so
        # that it has the same optimum.
        sub_prior = None if prior is None else prior.scaled(subsample.shape[1] / count)
        parameters, steps = _iterate(subsample, model, parameters, robust, huber,
                                     prior=sub_prior, tolerance=_SUBSAMPLE_STEP_TOLERANCE,
                                     start_only=True)
        huber = False
    # From the subsample's optimum the full set's optimum is a few of its 1-sigma away, so
    # one Gauss-Newton step lands within a tiny fraction of a sigma (the error after a step
    # is quadratic in the distance); more steps only when the first one was large.
    solution = _iterate(columns, model, parameters, robust, huber,
                        first_step_tolerance=_SUBSAMPLE_STEP if steps else None, prior=prior)
    return solution[:5] + (steps + solution[5], solution[6])


def _iterate(columns, model, parameters, robust, huber, first_step_tolerance=None,
             prior=None, tolerance=_STEP_TOLERANCE, start_only=False, give_up=False,
             accept_start=None):
    """
    Run the Gauss-Newton iterations of ``_gauss_newton`` on (dim, N) ``columns``.

    ``first_step_tolerance``: the start is near the optimum, so a step below this many
    sigma is the last one (taken to first order, see below). ``give_up``: return None
    instead when the first step is not below it. ``accept_start``: see _gauss_newton.
    ``start_only``: the solution only starts the full set's fit; return just (parameters,
    steps), and take the last (converged) step without evaluating the samples after it.
    """
    residual, jacobian, directions = model.residual_and_jacobian(columns, parameters)
    if accept_start is not None and not accept_start(residual):
        raise _StartRefused()
    # None stands for all weights 1 (plain least squares, or no sample trimmed).
    weights = dropped = None
    trimming = not (robust and huber)
    huber_steps = 0
    steps = 0
    damping = 1e-3
    for steps in range(1, _MAX_ITERATIONS + 1):
        # The trimmed set is settled after two passes; freezing it stops samples at the
        # 3.5-sigma edge from flipping in and out and costing extra iterations.
        if steps <= 2 or not trimming:
            if robust:
                sigma, weights, dropped = _sigma_and_weights(residual, trimming)
            else:
                sigma = _robust_sigma(residual)
        normal, gradient = _normal_equations(jacobian, residual, weights, dropped)
        if prior is not None:
            # MAP in units of the residual: the prior precision scaled by sigma^2.
            normal = normal + sigma ** 2 * prior.precision
            gradient = gradient + sigma ** 2 * prior.precision @ (parameters - prior.mean)
        try:
            # One inverse gives both the step and the 1-sigma of every parameter.
            inverse = _inverse(normal)
        except np.linalg.LinAlgError as error:
            raise FitError(f'the {model.name} model is not identifiable from these '
                           'samples') from error
        step = -(inverse @ gradient)
        spread = sigma * np.sqrt(np.abs(inverse.diagonal()))
        relative_step = float((np.abs(step) / np.maximum(spread, 1e-300)).max())
        if start_only and relative_step < tolerance and prior is None:
            # A step this small is a Gauss-Newton step near the optimum (it lowers the cost),
            # and the full set's own (trimmed) step corrects what is left of it anyway: the
            # subsample's own noise puts its optimum a few of the full set's 1-sigma away
            # from the full set's, far more than any remaining Huber-versus-trimmed
            # difference this small a step leaves.
            parameters = parameters + step
            break
        if give_up and not relative_step < first_step_tolerance:
            return None
        if (steps == 1 and first_step_tolerance and prior is None
                and relative_step < first_step_tolerance):
            # A first step of a few sigma from a near-optimal start (the subsample's optimum,
            # or the quadric start on samples all around): the residuals after it follow
            # to first order (their change is a small fraction of sigma), so the samples
            # are evaluated once. With the weights of the trimmed set this step is exactly
            # the least-squares solution of the linearised problem. (A later step is not
            # taken so: after a large first step, on a cap's curved problem, a step of a
            # few sigma can leave a 1-sigma error.)
            parameters = parameters + step
            if not np.isfinite(parameters).all():
                raise FitError(f'the {model.name} fit diverged')
            residual += step @ jacobian
            final = _sigma_and_weights(residual, True)[1] if robust else None
            # The Jacobian is still the one of the normal equations: when the trimmed set
            # did not change, they are the final ones too (the covariance needs them).
            same = (final is None and weights is None) or (
                final is not None and weights is not None and np.array_equal(final, weights))
            return (parameters, residual, final, jacobian, directions,
                    steps, (normal, inverse) if same else None)
        cost = (float(residual @ residual) if weights is None
                else float(weights @ (residual * residual))) + _prior_cost(prior, parameters,
                                                                           sigma)
        for _ in range(10):
            trial = parameters + step
            trial_residual, evaluation = model.trial_residual(columns, trial)
            trial_cost = (float(trial_residual @ trial_residual) if weights is None
                          else float(weights @ (trial_residual * trial_residual))) + (
                _prior_cost(prior, trial, sigma))
            if trial_cost <= cost * (1.0 + 1e-9):
                if prior is not None:
                    damping = max(damping * 0.1, 1e-6)
                break
            if prior is None:
                step = 0.5 * step
            else:
                # A band's flat directions lie in a curved valley (z offset against the
                # radius) where a plain step overshoots: Levenberg-Marquardt damping turns
                # the step towards the gradient instead of only shortening it.
                damping *= 10.0
                step = -np.linalg.solve(normal + damping * np.diag(np.diag(normal)),
                                        gradient)
        parameters = trial
        residual, jacobian, directions = evaluation or model.residual_and_jacobian(
            columns, trial)
        # Converged once the Gauss-Newton step is a small fraction of every parameter's
        # 1-sigma: more iterations could not change a reported figure. (Not the step as
        # taken: one the line search shortened is small because the valley curves, not
        # because its bottom is near.)
        if trimming and relative_step < tolerance:
            break
        if steps == 1 and first_step_tolerance and relative_step < first_step_tolerance:
            break
        if not trimming:
            huber_steps += 1
            if relative_step < 10.0 * tolerance or huber_steps >= _HUBER_STEPS:
                trimming = True
    if not np.isfinite(parameters).all():
        raise FitError(f'the {model.name} fit diverged')
    if start_only:
        return parameters, steps
    weights = None
    if robust:
        weights = _sigma_and_weights(residual, True)[1]
    return (parameters, residual, weights, jacobian, directions,
            steps, None)


def _prior_cost(prior, parameters, sigma):
    if prior is None:
        return 0.0
    difference = parameters - prior.mean
    return float(sigma ** 2 * difference @ prior.precision @ difference)


class _NormalisedPrior:
    """A FitPrior in the normalised coordinates of one model: mean and precision."""

    def __init__(self, prior, centre, scale):
        self.prior = prior
        self.centre = centre
        self.scale = scale
        self.mean = None
        self.precision = None
        self.leakage_sigma = None

    @classmethod
    def of(cls, prior, centre, scale):
        """Return the normalised prior, or None without a prior."""
        return None if prior is None else cls(prior, centre, scale)

    def bind(self, model, start_centre, start_unit_matrix, known_radius):
        """Set mean and precision for ``model`` from the closed-form start; return self."""
        dim = model.dim
        prior = self.prior
        reference = np.eye(dim) if prior.matrix is None else _symmetrise(
            np.asarray(prior.matrix, dtype=float))
        start_radius = float(np.linalg.det(start_unit_matrix) ** (-1.0 / dim))
        centre = start_centre
        if prior.offset is not None:
            centre = (np.asarray(prior.offset, dtype=float).reshape(-1) - self.centre) / (
                self.scale)
        mean = model.pack(centre, reference / start_radius)
        precision = np.zeros(model.size)
        offset_sigma = (start_radius if prior.offset_sigma is None
                        else prior.offset_sigma / self.scale)
        precision[:dim] = 1.0 / offset_sigma ** 2
        column = dim
        if model.fixed_radius is None:
            if known_radius is not None:
                mean[dim] = known_radius
                precision[dim] = 1.0 / (prior.shape_sigma * known_radius) ** 2
            column += 1
        precision[column:column + model.basis.shape[1]] = 1.0 / prior.shape_sigma ** 2
        # The first dim - 1 shape directions of every basis are the diagonal gain ratios.
        gains = min(dim - 1, model.basis.shape[1])
        gain_sigma = prior.shape_sigma if prior.gain_sigma is None else prior.gain_sigma
        precision[column:column + gains] = 1.0 / gain_sigma ** 2
        self.mean = mean
        self.precision = np.diag(precision)
        return self

    def scaled(self, factor):
        """Return a copy whose precision is multiplied by ``factor``."""
        copy = _NormalisedPrior(self.prior, self.centre, self.scale)
        copy.mean = self.mean
        copy.precision = self.precision * factor
        copy.leakage_sigma = self.leakage_sigma
        return copy

    def poorly_observed(self, model, covariance):
        """Return the names of parameters whose 1-sigma the data shrank by < the ratio."""
        dim = model.dim
        variances = np.diag(covariance)
        prior_variances = 1.0 / np.maximum(np.diag(self.precision), 1e-300)
        names = [f'offset {axis}' for axis in 'xyz'[:dim]]
        if model.fixed_radius is None:
            names.append('radius')
        names += list(_SHAPE_NAMES[dim][:model.basis.shape[1]])
        if model.leakage:
            names.append('leakage')
        ratio = np.sqrt(np.clip(variances, 0.0, np.inf) / prior_variances)
        has_prior = np.diag(self.precision) > 0.0
        return [name for name, value, bound in zip(names, ratio, has_prior)
                if bound and value > POORLY_OBSERVED_RATIO]


class _LeakagePrior:
    """A Gaussian prior on the leakage alone, in the form ``_iterate`` takes a prior."""

    def __init__(self, mean, precision, leakage_sigma):
        self.mean = mean
        self.precision = precision
        self.leakage_sigma = leakage_sigma

    @classmethod
    def of(cls, model, values):
        """Return the prior of ``(q, sigma_q)`` for ``model``, or None without one."""
        if values is None or not model.leakage:
            return None
        mean = np.zeros(model.size)
        precision = np.zeros((model.size, model.size))
        mean[-1], precision[-1, -1] = values[0], 1.0 / values[1] ** 2
        return cls(mean, precision, values[1])

    @staticmethod
    def add_to(bound, model, values):
        """Return a bound ``_NormalisedPrior`` with the leakage prior added (in place)."""
        if values is not None and model.leakage:
            bound.mean[-1] = values[0]
            bound.precision[-1, -1] = 1.0 / values[1] ** 2
            bound.leakage_sigma = values[1]
        return bound

    def scaled(self, factor):
        """Return a copy whose precision is multiplied by ``factor``."""
        return _LeakagePrior(self.mean, self.precision * factor, self.leakage_sigma)


def _leakage_extra(extra, leakage, variance, regulariser):
    """Report the leakage, its 1-sigma and the inclination they imply in ``extra``."""
    leakage = float(leakage)
    stddev = math.sqrt(variance) if math.isfinite(variance) and variance >= 0.0 else math.inf
    extra.update({
        'tilt_compensated': True, 'leakage': leakage, 'leakage_stddev': stddev,
        # q = -tan(I): dI/dq = -1 / (1 + q^2).
        'inclination_deg': math.degrees(math.atan(-leakage)),
        'inclination_stddev_deg': math.degrees(stddev / (1.0 + leakage * leakage)),
    })
    sigma = getattr(regulariser, 'leakage_sigma', None)
    if sigma is not None:
        prior_q = float(regulariser.mean[-1])
        extra['inclination_prior_deg'] = math.degrees(math.atan(-prior_q))
        # The data barely narrowed the prior: the leakage is the configured inclination's.
        extra['leakage_from_prior'] = bool(stddev > POORLY_OBSERVED_RATIO * sigma)


def _scipy_refine(columns, model, parameters, robust):
    """Refine with scipy.optimize.least_squares (soft-L1 loss); same outputs as GN."""
    sigma = _robust_sigma(model.residual_and_jacobian(columns, parameters)[0])
    solution = least_squares(
        lambda p: model.residual_and_jacobian(columns, p)[0], parameters,
        jac=lambda p: model.residual_and_jacobian(columns, p)[1].T,
        loss='soft_l1' if robust else 'linear', f_scale=3.0 * sigma, method='trf',
        x_scale='jac')
    residual, jacobian, directions = model.residual_and_jacobian(columns, solution.x)
    weights = None
    if robust:
        weights = _sigma_and_weights(residual, True)[1]
    return (solution.x, residual, weights, jacobian,
            directions, int(solution.nfev), None)


# --- model choice --------------------------------------------------------------------------

class _Starts:
    """
    Closed-form starts of the models, computed once per fit.

    A large set is represented by a regular subsample (``columns``, (dim, n); ``count`` is
    the size of the whole set): a start only has to land where Gauss-Newton converges, and
    the model choice only needs the information per sample, so neither needs every sample.
    """

    def __init__(self, columns, robust, conic=True):
        self.count = columns.shape[1]
        stride = self.count // _SUBSAMPLE if self.count > 3 * _SUBSAMPLE else 1
        self.stride = stride
        self.columns = np.ascontiguousarray(columns[:, ::stride])
        self.robust = robust
        self._cache = {}
        # conic: a quadric start will be asked for, so the sphere's first pass takes its
        # normal equations from the quadric's moments rather than from a design of its own.
        self._conic = conic
        self._moments = None
        self._spread = None
        self._first = {}

    def spans_the_sphere(self):
        """
        Return True when the samples, seen from their mean, spread in every direction.

        ``det(C) / (trace(C) / dim)^dim`` of the covariance C of the subsample (from the
        quadric's moments, which the starts need anyway) is 1 for samples all around a
        sphere, 0.5 to 0.95 with 30 % of soft iron, about 0.1 for a walking band's ring and
        0.3 for a +-45 deg wrist cap, whose thin side it sees.
        """
        if self._spread is None:
            if self._moments is None:
                self._moments = _conic_moments(self.columns)
            dim = self.columns.shape[0]
            count = float(self._moments[dim, dim])
            mean = self._moments[:dim, dim] / count
            covariance = (self._moments[:dim, :dim] / count - np.outer(mean, mean)).tolist()
            scale = sum(covariance[j][j] for j in range(dim)) / dim
            if dim == 3:
                (a, b, c), (_, d, e), (_, _, f) = covariance
                determinant = a * (d * f - e * e) - b * (b * f - c * e) + c * (b * e - c * d)
            else:
                (a, b), (_, d) = covariance
                determinant = a * d - b * b
            self._spread = determinant / scale ** dim if scale > 0.0 else 0.0
        return self._spread >= AUTO_SHORTCUT_MIN_SPREAD

    def has(self, name):
        """Return True when the start of ``name`` is settled (computed or adopted)."""
        return ('sphere' if name in ('sphere', 'circle', 'offset') else name) in self._cache

    def first_pass(self, name):
        """
        Return (centre, unit matrix) of a quadric's closed-form fit of the whole subsample.

        ``get`` returns it too unless its residual shows outliers; ``adopt`` settles that
        from a residual computed elsewhere. Raises FitError as ``get`` does.
        """
        if name not in self._first:
            if self._moments is None:
                self._moments = _conic_moments(self.columns)
            self._first[name] = _quadric_from_moments(self._moments, name,
                                                      self.columns.shape[0])
        return self._first[name]

    def adopt(self, name, residual):
        """
        Settle the start of ``name`` as its first pass when ``residual`` allows.

        ``residual`` is the orthogonal residual of ``columns`` at the first pass (it may be
        a view: it is copied). The check is ``_trimmed_start``'s: with no sample beyond 5
        robust sigma the first pass is the start. Return whether it was adopted.
        """
        centre, matrix = self.first_pass(name)
        if not self.robust:
            self._cache[name] = (centre, matrix, None, None)
            return True
        keep = _within_five_sigma(residual)
        if not keep.all():
            return False
        self._cache[name] = (centre, matrix, residual.copy(), keep)
        return True

    def get(self, name):
        """Return (centre, unit matrix) of the model's closed-form start."""
        key = 'sphere' if name in ('sphere', 'circle', 'offset') else name
        if key not in self._cache:
            dim = self.columns.shape[0]
            if key == 'sphere':
                residual_of = _sphere_residual

                def starter(moments):
                    centre, radius = _kasa_from_moments(moments, dim)
                    return centre, _identity(dim) / radius
            else:
                residual_of = _orthogonal_residual

                def starter(moments):
                    return _quadric_from_moments(moments, key, dim)
            # The moments of the whole subsample serve every model's first pass.
            if self._moments is None and (self._conic or key != 'sphere'):
                self._moments = _conic_moments(self.columns)
            try:
                self._cache[key] = _trimmed_start(
                    self.columns, starter, self.robust, residual_of, self._moments,
                    quadratic=key != 'sphere', first=self._first.get(key))
            except FitError as error:
                self._cache[key] = error
        start = self._cache[key]
        if isinstance(start, FitError):
            raise start
        return start[:2]

    def residual(self, name):
        """Return the start's orthogonal residual on ``columns`` and its 5-sigma mask."""
        centre, matrix = self.get(name)
        key = 'sphere' if name in ('sphere', 'circle', 'offset') else name
        _, _, residual, keep = self._cache[key]
        if residual is None:
            residual = (_sphere_residual if key == 'sphere' else _orthogonal_residual)(
                self.columns, centre, matrix)
            keep = _within_five_sigma(residual) if self.robust else None
        return residual, keep


def _sphere_start_jacobian(model, columns, centre, radius):
    """
    Return J^T (size, N) of ``model`` at the sphere ``|x - c| = R``, and the directions.

    ``model.residual_and_jacobian`` at that start, with the offset and radius rows times
    R, in fewer operations: at a sphere the normal of a sample is its direction ``u``, of
    gain 1, so J holds ``-R u``, ``-R`` and the shape rows of ``u`` and ``x - c``.
    """
    dim, count = columns.shape
    offsets = columns - centre[:, None]
    directions = offsets * (1.0 / np.maximum(_column_norms(offsets), 1e-300))
    jacobian = np.empty((model.size, count))
    np.multiply(directions, -radius, out=jacobian[:dim])
    jacobian[dim] = -radius
    _shape_rows(model.name, directions, offsets, jacobian[dim + 1:])
    return jacobian, directions


def _richest_model_name(dim):
    return 'full' if dim == 3 else 'ellipse'


def _richer_models(dim, known_radius):
    chain = ['full', 'axis', 'sphere'] if dim == 3 else ['ellipse', 'circle']
    if known_radius is not None:
        chain.append('offset')
    return chain


def _nested_stddev(covariance_of, dim, size):
    """Return the predicted relative 1-sigma of (offset, gain) from a parameter block."""
    covariance = covariance_of(size)
    if covariance is None:
        return np.inf, np.inf
    diagonal = covariance.diagonal()
    # Also false for a NaN: a non-finite or negative variance is no prediction.
    if not (diagonal.min() >= 0.0 and diagonal.max() < np.inf):
        return np.inf, np.inf
    offset_std = math.sqrt(float(_eigh(covariance[:dim, :dim], vectors=False)[0][-1]))
    # A leakage parameter (planar fits with ups) comes after index ``size``: not a gain.
    return offset_std, math.sqrt(float(diagonal[dim:size].max())) if size > dim else 0.0


def _choose_model(starts, known_radius, noise_sigma, up_columns=None, leakage_prior=None):
    """
    Return (model name, note): the richest identifiable model and why others were not.

    The models are nested (sphere: c, R; axis adds the traceless diagonal; full adds the
    off-diagonal terms), so one Jacobian of the richest model at the sphere start gives
    every model's Fisher information as a leading block (with the leakage, the leading
    block and the leakage's last row and column).
    """
    columns = starts.columns
    dim, sample_count = columns.shape
    centre, unit_matrix = starts.get('sphere')
    radius = 1.0 / unit_matrix[0, 0]
    residual, inliers = starts.residual('sphere')
    sigma = noise_sigma
    if sigma is None:
        try:
            sigma = _robust_sigma(starts.residual('full' if dim == 3 else 'ellipse')[0])
        except FitError:
            sigma = _robust_sigma(residual)
    leaky = up_columns is not None
    if leaky:
        columns = np.vstack([columns, up_columns[:, ::starts.stride]])
    if starts.robust:
        if not inliers.all():
            columns = columns.compress(inliers, axis=1)
    richest = _Model('full' if dim == 3 else 'ellipse', dim, leakage=leaky)
    # The information is a sum over samples: the subsample's, scaled up, predicts it.
    # Scaled so that offset and radius are relative to the radius and gains dimensionless.
    if leaky:
        _, jacobian, _ = richest.residual_and_jacobian(
            np.ascontiguousarray(columns), richest.pack(
                centre, unit_matrix, 0.0 if leakage_prior is None else leakage_prior[0]))
        jacobian[:dim + 1] *= radius
        occupied = occupied_columns(columns[:dim] - centre[:, None])
    else:
        jacobian, directions = _sphere_start_jacobian(richest, columns, centre, radius)
        occupied = occupied_unit_columns(directions)
    coverage = np.count_nonzero(occupied) / occupied.size
    information = _gram(jacobian) * (starts.count / sample_count) / sigma ** 2
    if leakage_prior is not None:
        information[-1, -1] += 1.0 / leakage_prior[1] ** 2

    def covariance_of(size):
        if leaky:
            chosen = list(range(size)) + [richest.size - 1]
            block = information[np.ix_(chosen, chosen)]
        else:
            block = information[:size, :size]
        try:
            return _inverse(block)
        except np.linalg.LinAlgError:
            return None

    notes = []
    for name in _richer_models(dim, known_radius):
        if name == 'offset':
            return name, '; '.join(notes)
        needed = AUTO_MIN_COVERAGE.get(name, 0.0)
        if coverage < needed:
            notes.append(f'{name} needs {needed:.0%} coverage, have {coverage:.0%}')
            continue
        offset_std, gain_std = _nested_stddev(covariance_of, dim, _Model(name, dim).size)
        floor = name in ('sphere', 'circle') and known_radius is None
        max_gain_std = AUTO_MAX_GAIN_STD
        if name in ('sphere', 'circle'):
            max_gain_std = AUTO_MAX_GAIN_STD_KNOWN_FIELD
        if floor or (offset_std < AUTO_MAX_OFFSET_STD and gain_std < max_gain_std):
            return name, '; '.join(notes)
        notes.append(f'{name} not identifiable (predicted 1-sigma: offset {offset_std:.1%}, '
                     f'gain {gain_std:.1%} of the field)')
    return _richer_models(dim, known_radius)[-1], '; '.join(notes)


def _fit_normalised(points, dim, model_name, field, scale, noise_sigma, robust, refine,
                    prior=None, up_columns=None, leakage_prior=None, soft_iron_sigma=None,
                    fitted_full=None, starts=None):
    """
    Fit in normalised coordinates; return a dict of the solution and its diagnostics.

    ``points`` holds the normalised samples as (dim, N) columns. ``fitted_full``: this
    function's result for model 'full' on the same arguments, when already computed.
    ``starts``: the ``_Starts`` of ``points`` when already made (with the quadric's moments).
    ``up_columns`` (3, N) unit ups make it the leakage model (planar), ``leakage_prior``
    ``(q, sigma_q)`` a prior on its leakage.
    """
    leaky = up_columns is not None
    if starts is None:
        starts = _Starts(points, robust, conic=prior is None and model_name not in (
            'offset', 'sphere', 'circle'))
    known_radius = None
    if field is not None:
        centre0, unit0 = starts.get('sphere')
        candidate = field / scale
        if 1.0 / 1.5 < (1.0 / unit0[0, 0]) / candidate < 1.5:
            known_radius = candidate
    if model_name == 'offset' and known_radius is None:
        if field is None:
            raise ValueError("model 'offset' needs the known field magnitude")
        known_radius = field / scale
    note = ''
    normalised_sigma = None if noise_sigma is None else noise_sigma / scale
    check_misfit = (model_name == 'auto' and not leaky and prior is None
                    and known_radius is None)
    if model_name == 'auto':
        model_name, note = _choose_model(starts, known_radius, normalised_sigma, up_columns,
                                         leakage_prior)
    chain = _richer_models(dim, known_radius)
    chain = chain[chain.index(model_name):] if model_name in chain else [model_name]
    failures = []
    columns = points if not leaky else np.vstack([points, up_columns])
    # The start's centre holds the constant part of the leakage; Gauss-Newton moves it out.
    leakage_start = 0.0 if leakage_prior is None else leakage_prior[0]
    leakage_bound = None
    for name in chain:
        if name == 'full' and fitted_full is not None and not failures:
            return fitted_full
        model = _Model(name, dim, known_radius, leakage=leaky)
        try:
            # Measured on samples all around the sphere only: there the quadric start lies
            # as close to the optimum as the subsample's (see _gauss_newton), and the full
            # set's first residual holds the subsample's, on which the start's outlier
            # check is then made instead of on a residual of its own.
            close_start = (prior is None and refine == 'gauss-newton' and not leaky
                           and name in _QUADRIC_STARTS and points.shape[1] > 3 * _SUBSAMPLE
                           and starts.spans_the_sphere())
            solution = None
            if close_start and not starts.has(name):
                centre, unit_matrix = starts.first_pass(name)
                try:
                    solution = _gauss_newton(
                        columns, model, model.pack(centre, unit_matrix), robust,
                        close_start=True, accept_start=lambda residual: starts.adopt(
                            name, residual[::starts.stride])) + (None,)
                except _StartRefused:
                    solution = None
            if solution is None:
                solution = _refine_from_start(
                    columns, points, model, starts, prior, known_radius, leakage_prior,
                    leakage_start, robust, refine, close_start)
            leakage_bound = solution[7]
            solution = solution[:7]
            parameters = solution[0]
            # One decomposition of the shape serves this check and every figure of _finish.
            eigen = _eigh(model.unpack(parameters)[1])
            values = eigen[0]
            if not np.isfinite(values).all() or values[0] <= 0.0:
                raise FitError(f'the {name} fit is not positive definite')
        except FitError as error:
            failures.append(str(error))
            continue
        if failures:
            note = '; '.join([note] + failures if note else failures)
        _, residual, weights, jacobian, directions, steps, normal = solution
        misfit = None
        if check_misfit and name in ('axis', 'sphere', 'circle'):
            # The full ellipsoid fitted first (spans_the_sphere) is the fit the check needs
            # when the starts hold every sample, it is a full one (not what the chain fell
            # back to) and its radius is free: the same model, start, samples, iterations.
            same_fit = (fitted_full is not None and starts.stride == 1
                        and fitted_full['model'].name == 'full'
                        and fitted_full['model'].fixed_radius is None)
            misfit = _lack_of_fit(starts, model, parameters,
                                  fitted_full['parameters'] if same_fit else None)
        unmodelled = None
        if soft_iron_sigma and prior is None and not leaky:
            unmodelled = _unmodelled_shape_covariance(starts.columns, model, parameters,
                                                      soft_iron_sigma)
        return {'model': model, 'parameters': parameters, 'residual': residual,
                'weights': weights, 'jacobian': jacobian, 'directions': directions,
                'steps': steps, 'normal': normal, 'eigen': eigen, 'note': note,
                'noise_sigma': normalised_sigma, 'misfit': misfit, 'unmodelled': unmodelled,
                'prior': prior, 'leakage_prior': leakage_bound}
    raise FitError('; '.join(failures))


def _refine_from_start(columns, points, model, starts, prior, known_radius, leakage_prior,
                       leakage_start, robust, refine, close_start):
    """
    Refine ``model`` from its closed-form start (the branches of ``_fit_normalised``).

    Return the refiner's tuple with the bound leakage prior (or None) as an eighth item.
    """
    name, dim = model.name, model.dim
    # A band leaves an algebraic quadric unconstrained in the directions it does not span;
    # a regularised fit starts from the sphere and the prior's shape.
    centre, unit_matrix = starts.get('sphere' if prior is not None else name)
    if prior is not None and prior.prior.offset is not None:
        # A ring's sphere start sits in the ring's plane; the prior knows better.
        centre = (np.asarray(prior.prior.offset, dtype=float).reshape(-1)
                  - prior.centre) / prior.scale
        unit_matrix = np.eye(dim) / _median(_column_norms(points - centre[:, None]))
    if name == 'offset':
        unit_matrix = np.eye(dim) / known_radius
    if prior is not None:
        bound = _LeakagePrior.add_to(prior.bind(model, centre, unit_matrix, known_radius),
                                     model, leakage_prior)
        return _gauss_newton(columns, model, _prior_start(model, bound, centre, unit_matrix),
                             robust, bound) + (None,)
    start = model.pack(centre, unit_matrix, leakage_start)
    leakage_bound = _LeakagePrior.of(model, leakage_prior)
    if leakage_bound is not None:
        return _gauss_newton(columns, model, start, robust, leakage_bound) + (leakage_bound,)
    if refine == 'gauss-newton':
        return _gauss_newton(columns, model, start, robust, close_start=close_start) + (None,)
    return _scipy_refine(columns, model, start, robust) + (None,)


def _unmodelled_shape_covariance(columns, model, parameters, sigma):
    """
    Return the covariance the shape terms ``model`` leaves out add to its parameters.

    Nested models: fitting the simpler one to data with shape coordinates ``s`` moves its
    parameters by ``-A s``, ``A`` the regression of the richest model's extra Jacobian rows
    on its own (the alias matrix of the two). With ``s`` of 1-sigma ``sigma`` each, that
    adds ``sigma^2 A A^T``. None when nothing is left out (the richest model).
    """
    dim = model.dim
    richest = _Model('full' if dim == 3 else 'ellipse', dim)
    own_shapes = model.basis.shape[1]
    if own_shapes >= richest.basis.shape[1]:
        return None
    centre, shape_matrix, radius = model.unpack(parameters)
    _, jacobian, _ = richest.residual_and_jacobian(
        columns, richest.pack(centre, shape_matrix / radius))
    # The richest model's parameters: c, R, then its shapes, whose leading ones are the
    # simpler model's. A known radius (the offset model) is the known field seen through
    # the sensor's own gain, which is as uncertain as its shape: R is a source too, its
    # 1-sigma that relative gain error times R. (On three or four orientations of an
    # accelerometer, the offset a gain error of 1-2 % moves is 10-15 times the 1-sigma
    # of the noise alone: README, "The accelerometer's offset on a few orientations".)
    fixed = model.fixed_radius is not None
    own = list(range(dim)) if fixed else list(range(dim + 1 + own_shapes))
    left_out = ([dim] if fixed else []) + list(range(dim + 1 + own_shapes, richest.size))
    source_sigma = np.full(len(left_out), sigma)
    if fixed:
        source_sigma[0] = sigma * radius
    information = _gram(jacobian)
    try:
        alias = _solve(information[np.ix_(own, own)], information[np.ix_(own, left_out)])
    except np.linalg.LinAlgError:
        return None
    alias = alias * source_sigma
    return alias @ alias.T


def _lack_of_fit(starts, model, parameters, full_parameters=None):
    """
    Return ``(residual ratio, F)`` when the fitted simpler ``model`` misfits, else None.

    On the starts' subsample, the fitted model's orthogonal residual against that of the
    full ellipsoid (the ellipse of a planar fit) fitted there (Gauss-Newton from its
    closed-form start, which on part of the sphere fits worse than a sphere), over the full
    fit's inliers: nested least-squares
    models, so the extra residual of the simpler one per extra parameter, over the full
    one's residual per degree of freedom, is F-distributed when the simpler model is right.
    ``full_parameters``: that full fit when already made on the same samples.
    """
    full = _Model(_richest_model_name(model.dim), model.dim)
    if full_parameters is None:
        try:
            centre, unit_matrix = starts.get(full.name)
            full_parameters, _ = _iterate(starts.columns, full,
                                          full.pack(centre, unit_matrix), starts.robust,
                                          starts.robust, start_only=True)
        except FitError:
            return None
    full_centre, full_shape, full_radius = full.unpack(full_parameters)
    if not np.all(np.isfinite(full_parameters)) or not full_radius > 0.0:
        return None
    full_residual = _orthogonal_residual(starts.columns, full_centre, full_shape / full_radius)
    centre, shape_matrix, radius = model.unpack(parameters)
    residual = _orthogonal_residual(starts.columns, centre, shape_matrix / radius)
    if starts.robust:
        keep = _within_five_sigma(full_residual)
        residual, full_residual = residual[keep], full_residual[keep]
    count = residual.size
    extra_parameters = full.size - model.size
    if count <= full.size + 10:
        return None
    simple_rss, full_rss = float(residual @ residual), float(full_residual @ full_residual)
    if not full_rss > 0.0 or simple_rss <= full_rss:
        return None
    ratio = math.sqrt(simple_rss / full_rss)
    statistic = ((simple_rss - full_rss) / extra_parameters) / (full_rss / (count - full.size))
    critical = float(fdtri(extra_parameters, count - full.size, 1.0 - AUTO_MISFIT_FALSE_ALARM))
    if ratio < AUTO_MISFIT_MIN_RATIO or statistic < critical:
        return None
    return ratio, statistic


def _prior_start(model, prior, centre, unit_matrix):
    """Return the start of a regularised fit: the closed-form centre, the prior's shape."""
    start = model.pack(centre, unit_matrix)
    dim = model.dim
    shape_from = dim + (0 if model.fixed_radius is not None else 1)
    start[shape_from:] = prior.mean[shape_from:]
    return start


# --- results and gates ---------------------------------------------------------------------

def _finish(result, sensor, dim, field, centre_shift, scale, count, gates, extra, kept=None):
    """
    Return the CalibrationEstimate of a ``_fit_normalised`` result.

    ``kept``: a dict that receives the parameters' covariance (normalised units) as
    'covariance' (None when singular).
    """
    model = result['model']
    parameters = result['parameters']
    residual, jacobian, directions = result['residual'], result['jacobian'], result['directions']
    # Weights None: every sample is an inlier (weight 1).
    inliers = None if result['weights'] is None else result['weights'] > 0.0
    inlier_count = len(residual) if inliers is None else int(np.count_nonzero(inliers))
    if inlier_count == len(residual):
        inliers = None
    normal = result.get('normal')
    if inliers is not None:
        residual = residual[inliers]
        if normal is None:
            jacobian = jacobian.compress(inliers, axis=1)
    dof = max(inlier_count - model.size, 1)
    sigma = result['noise_sigma']
    if sigma is None:
        sigma = float(np.sqrt(residual @ residual / dof))
    prior = result.get('prior')
    regulariser = prior if prior is not None else result.get('leakage_prior')
    # The last Gauss-Newton step usually formed J_in J_in^T and its inverse already.
    information, inverse = (_gram(jacobian), None) if normal is None else normal
    try:
        if regulariser is None:
            covariance = sigma ** 2 * (_inverse(information) if inverse is None else inverse)
        else:
            covariance = _inverse(information / sigma ** 2 + regulariser.precision)
    except np.linalg.LinAlgError:
        covariance = None
    # A singular problem (samples on a line) leaves rounding noise, even negative
    # variances, in the inverse: report no uncertainty bound at all rather than those.
    # For a positive definite matrix the product of the largest diagonals of it and of
    # its inverse is a lower bound of its condition number.
    singular = covariance is None or not (covariance.diagonal() > 0.0).all() or (
        regulariser is None and float(information.diagonal().max())
        * float(covariance.diagonal().max()) / sigma ** 2 > _SINGULAR_CONDITION)
    if kept is not None:
        kept['covariance'] = None if singular else covariance
    if singular:
        covariance = np.full((model.size, model.size), np.inf)
    elif result.get('unmodelled') is not None:
        covariance = covariance + result['unmodelled']
        extra['soft_iron_sigma'] = True
    centre, shape_matrix, fitted_radius = model.unpack(parameters)
    if model.leakage and not singular and extra.get('up_sigma_deg'):
        # The leakage comes out with ups that are themselves off (up_sigma). Times the
        # vertical field that error follows the walk's tilt rather than averaging out, so
        # it is in the offset's 1-sigma.
        vertical = abs(float(parameters[-1])) * fitted_radius
        covariance = covariance.copy()
        covariance[:dim, :dim] += (math.radians(extra['up_sigma_deg']) * vertical) ** 2 \
            * np.eye(dim)
    raw_matrix = shape_matrix / (fitted_radius * scale)
    offset = centre_shift + scale * centre
    eigen = result.get('eigen')
    if eigen is not None and fitted_radius > 0.0:
        # det(M / (R s)) = det(M) / (R s)^dim and the gains of raw_matrix are the
        # eigenvalues of M over R s: no further decomposition is needed.
        values = eigen[0]
        radius = float(fitted_radius * scale * math.prod(values.tolist()) ** (-1.0 / dim))
        gain_ratio = float(values[-1] / values[0])
    else:
        eigen = None
        radius = float(np.linalg.det(raw_matrix) ** (-1.0 / dim))
        gains = np.linalg.eigvalsh(_symmetrise(raw_matrix))
        gain_ratio = float(gains[-1] / gains[0])
    output_field = field if field is not None else radius
    output_matrix = output_field * raw_matrix
    offset_covariance = scale ** 2 * covariance[:dim, :dim]
    offset_stddev = np.sqrt(np.maximum(offset_covariance.diagonal(), 0.0))
    radius_gradient = model.radius_gradient(parameters, eigen)
    if singular:
        with np.errstate(invalid='ignore'):
            radius_variance = float(radius_gradient @ covariance @ radius_gradient)
    else:
        radius_variance = float(radius_gradient @ covariance @ radius_gradient)
    # A singular fit (a flat ring seen as a sphere) has no finite radius uncertainty.
    radius_stddev = (scale * math.sqrt(max(radius_variance, 0.0))
                     if math.isfinite(radius_variance) else math.inf)
    occupied = _occupied_cells(directions, inliers)
    coverage = np.count_nonzero(occupied) / occupied.size
    hint = hint_from_cells(occupied)
    relative_rms = math.sqrt(float(residual @ residual) / len(residual)) * scale / radius
    extra.update({
        'radius': radius, 'radius_stddev': radius_stddev, 'noise_sigma': sigma * scale,
        'inliers': inlier_count, 'outliers': count - inlier_count,
        'iterations': int(result['steps']),
    })
    if hint:
        extra['hint'] = hint
    if result['note']:
        extra['model_note'] = result['note']
    if model.leakage:
        _leakage_extra(extra, parameters[-1], covariance[-1, -1], regulariser)
    if prior is not None:
        gates = dict(gates, min_coverage=0.0)
        extra['prior'] = True
        extra['poorly_observed'] = prior.poorly_observed(model, covariance)
    # A tilt-compensated fit's residual is mostly the tilt source's error times the
    # vertical field (0.6 deg x 46 uT = 0.5 uT in Berlin, beside the HMC6352's 0.4 uT):
    # its gate is taken against the whole field, as a 3D magnetometer's is.
    total_ratio = math.hypot(1.0, parameters[-1]) if model.leakage else 1.0
    reason, gate = _check_gates(gates, inlier_count, count, model.size, coverage,
                                relative_rms, offset, radius, gain_ratio, hint, total_ratio,
                                offset_stddev)
    if singular and regulariser is None:
        reason = (f'the {model.name} model is not identifiable from these samples '
                  '(singular covariance)')
        gate = 'degenerate'

    if prior is not None and not gate:
        offset_sigmas = np.sqrt(np.clip(np.linalg.eigvalsh(offset_covariance), 0.0, np.inf))
        observed = int(np.count_nonzero(offset_sigmas < PRIOR_MAX_OFFSET_STD * radius))
        extra['observed_offset_directions'] = observed
        if observed < min(PRIOR_MIN_OBSERVED_OFFSETS, dim):
            reason = (f'the samples fix {observed} offset direction(s) to '
                      f'{PRIOR_MAX_OFFSET_STD:.0%} of the field (need '
                      f'{min(PRIOR_MIN_OBSERVED_OFFSETS, dim)})' + (f', {hint}' if hint else ''))
            gate = 'min_coverage'
        elif extra['poorly_observed']:
            reason = 'poorly observed: ' + ', '.join(extra['poorly_observed'])
    if gate:
        extra['gate'] = gate
    elif result['note']:
        reason = f'{model.name} chosen: {result["note"]}'
    if not gate and coverage < 0.5:
        reason = (reason + '; ' if reason else '') + f'low coverage {coverage:.0%}' + (
            f', {hint}' if hint else '')
    return CalibrationEstimate(
        sensor=sensor, model=model.name, offset=offset, matrix=_symmetrise(output_matrix),
        field=output_field, rms_residual=relative_rms * radius, samples_used=inlier_count,
        offset_stddev=offset_stddev, coverage=coverage,
        status='rejected' if gate else 'ok', reason=reason,
        covariance=offset_covariance, extra=extra)


def _occupied_cells(directions, inliers=None):
    """
    Return the coverage cells the directions (of the ``inliers`` mask) occupy.

    A cell is occupied when any sample lands in it, so once a regular subsample fills every
    cell (full coverage, the usual case of a converged calibrator) the remaining samples
    cannot change the mask: they are binned only when some cell is still empty.
    The directions are unit vectors by construction (finite parameters, finite samples).
    """
    stride = directions.shape[1] // _COVERAGE_PROBE
    if stride >= 2:
        probe = directions[:, ::stride]
        if inliers is not None:
            probe_inliers = inliers[::stride]
            # The few trimmed samples seldom fall on the probe's grid.
            if not probe_inliers.all():
                probe = probe.compress(probe_inliers, axis=1)
        occupied = occupied_unit_columns(probe)
        if occupied.all():
            return occupied
    if inliers is not None:
        directions = directions.compress(inliers, axis=1)
    return occupied_unit_columns(directions)


def _symmetrise(matrix):
    return 0.5 * (matrix + matrix.T)


def _check_gates(gates, inlier_count, count, parameter_count, coverage, relative_rms,
                 offset, radius, matrix_ratio, hint, total_ratio=1.0, offset_stddev=None):
    """
    Return (reason, gate name) of the first failed gate, or ('', '') when all pass.

    ``matrix_ratio`` is the largest over the smallest principal gain of the raw matrix.
    ``total_ratio`` is the whole field over the fitted radius (a tilt-compensated planar
    fit's radius is the horizontal field): the residual gate is taken against the whole.
    ``offset_stddev`` is the offset's 1-sigma per axis (for ``max_offset_stddev``).
    """
    min_samples = gates['min_samples'] or max(10, 4 * parameter_count)
    if inlier_count < min_samples:
        return (f'only {inlier_count} of {count} samples fit (need {min_samples})',
                'min_samples')
    if coverage < gates['min_coverage']:
        return (f'coverage {coverage:.0%} < {gates["min_coverage"]:.0%}'
                + (f', {hint}' if hint else ''), 'min_coverage')
    total_rms = relative_rms / total_ratio
    if gates['max_rms_residual'] is not None and total_rms > gates['max_rms_residual']:
        return (f'residual {total_rms:.1%} > {gates["max_rms_residual"]:.1%} of the '
                + ('field' if total_ratio == 1.0 else 'total field (tilt-compensated)'),
                'max_rms_residual')
    offset_ratio = math.sqrt(float(offset @ offset)) / radius
    if gates['max_offset_ratio'] is not None and offset_ratio > gates['max_offset_ratio']:
        return (f'offset {offset_ratio:.1f}x the field > {gates["max_offset_ratio"]:.1f}x',
                'max_offset_ratio')
    if gates['max_matrix_ratio'] is not None and matrix_ratio > gates['max_matrix_ratio']:
        return (f'matrix gain ratio {matrix_ratio:.2f} > {gates["max_matrix_ratio"]:.2f}',
                'max_matrix_ratio')
    if gates['field_range'] is not None:
        low, high = gates['field_range']
        if not low <= radius <= high:
            return (f'field {radius:.4g} outside {low:.4g}..{high:.4g}', 'field_range')
    limit = gates.get('max_offset_stddev')
    if limit is not None and offset_stddev is not None:
        # Not a bad fit: samples from too few orientations to fix the offset in every
        # direction (with the model error in its 1-sigma), which more orientations cure.
        worst = int(np.argmax(offset_stddev))
        if not offset_stddev[worst] <= limit * radius:
            return (f'offset not fixed yet: 1-sigma {"xyz"[worst]} '
                    f'{offset_stddev[worst]:.3g} > {limit * radius:.3g} ({limit:.0%} of the '
                    'field)' + (f', {hint}' if hint else ''), 'max_offset_stddev')
    return '', ''


def _rejected(sensor, dim, field, count, reason, gate, extra):
    extra = dict(extra, gate=gate)
    return CalibrationEstimate(
        sensor=sensor, model='identity', offset=np.zeros(dim), matrix=np.eye(dim),
        field=field or 0.0, samples_used=count, status='rejected', reason=reason,
        extra=extra)
