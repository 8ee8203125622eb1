"""
The source paper's calibration (Koeppe et al.), kept as the baseline to compare against.

The paper fits a sphere (its "symmetric" model: offset + one radius) or an axis-aligned
ellipsoid (its "asymmetric" model: offset + r_x, r_y, r_z) by iterative least squares on
the distance ``|x - c| - r`` from a naive start (the sample mean, the mean distance).
With small rotations the samples cover a small cap, and that cost has a spurious minimum
with a small sphere hugging the cap; the paper walks out of it with a minimal-radius
constraint that is lowered step by step: each stage solves the fit with ``r >= r_min``
from the previous stage's solution, then lowers ``r_min`` until it no longer binds.

What the paper's description leaves open (start value of ``r_min``, step factor) is set
here to the obvious choices: the largest sample spread, lowered by 10 % per stage. No
robust loss, no model choice, no coverage gate: that is the point of the comparison.
"""
from calib3d_ros.estimation.calibration_model import CalibrationEstimate
from calib3d_ros.estimation.coverage import coverage_fraction
import numpy as np
from scipy.optimize import least_squares

_STEP = 0.9
_MAX_STAGES = 40


def paper_sphere_fit(samples, sensor, asymmetric=False, field=None):
    """
    Fit the paper's symmetric (sphere) or asymmetric (axis-aligned) model.

    Returns a CalibrationEstimate (model 'sphere' or 'axis'); ``field`` only sets the
    output scale. Raises ValueError on samples that are not (N, 3) with N >= 10 finite rows.
    """
    points = np.asarray(samples, dtype=float)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f'samples must be (N, 3), not {points.shape}')
    points = points[np.all(np.isfinite(points), axis=1)]
    if len(points) < 10:
        raise ValueError(f'the paper fit needs at least 10 finite samples, not {len(points)}')
    centre = points.mean(axis=0)
    spread = points - centre
    radius = float(np.mean(np.linalg.norm(spread, axis=1)))
    radius_count = 3 if asymmetric else 1
    parameters = np.concatenate([centre, np.full(radius_count, radius)])
    # The largest half-extent of the cloud: a sphere at least that big cannot hug a cap.
    radius_floor = 0.5 * float(np.max(np.ptp(points, axis=0)))
    stages = 0
    for stages in range(1, _MAX_STAGES + 1):
        lower = np.concatenate([np.full(3, -np.inf), np.full(radius_count, radius_floor)])
        parameters[3:] = np.maximum(parameters[3:], radius_floor * (1.0 + 1e-9))
        solution = least_squares(_residual, parameters, jac=_jacobian, args=(points,),
                                 bounds=(lower, np.full(3 + radius_count, np.inf)),
                                 method='trf')
        parameters = solution.x
        binding = np.any(parameters[3:] <= radius_floor * (1.0 + 1e-6))
        if not binding:
            break
        radius_floor *= _STEP
    residual = _residual(parameters, points)
    jacobian = _jacobian(parameters, points)
    dof = max(len(points) - len(parameters), 1)
    sigma_sq = float(residual @ residual) / dof
    try:
        covariance = sigma_sq * np.linalg.inv(jacobian.T @ jacobian)
    except np.linalg.LinAlgError:
        covariance = np.full((len(parameters), len(parameters)), np.inf)
    offset = parameters[:3]
    radii = parameters[3:] * np.ones(3)
    mean_radius = float(np.exp(np.mean(np.log(radii))))
    scale = field if field is not None else mean_radius
    calibrated = (points - offset) / radii
    return CalibrationEstimate(
        sensor=sensor, model='axis' if asymmetric else 'sphere', offset=offset,
        matrix=np.diag(scale / radii), field=scale,
        rms_residual=float(np.sqrt(np.mean(residual ** 2))), samples_used=len(points),
        offset_stddev=np.sqrt(np.clip(np.diag(covariance)[:3], 0.0, np.inf)),
        coverage=coverage_fraction(calibrated), covariance=covariance[:3, :3],
        reason='paper method', extra={'stages': stages, 'radius': mean_radius})


def _residual(parameters, points):
    offsets = points - parameters[:3]
    radii = parameters[3:]
    if radii.size == 1:
        return np.linalg.norm(offsets, axis=1) - radii[0]
    # The paper's asymmetric distance: scale each axis to the unit sphere, back in radius
    # units so residuals stay comparable with the symmetric model.
    scaled = np.linalg.norm(offsets / radii, axis=1)
    return (scaled - 1.0) * np.exp(np.mean(np.log(radii)))


def _jacobian(parameters, points):
    offsets = points - parameters[:3]
    radii = parameters[3:]
    if radii.size == 1:
        norms = np.linalg.norm(offsets, axis=1)
        return np.column_stack([-offsets / norms[:, None], -np.ones(len(points))])
    mean_radius = np.exp(np.mean(np.log(radii)))
    normalised = offsets / radii
    scaled = np.linalg.norm(normalised, axis=1)
    d_offset = -(normalised / radii) / scaled[:, None] * mean_radius
    d_radii = (-(normalised ** 2 / radii) / scaled[:, None] * mean_radius
               + ((scaled - 1.0) * mean_radius)[:, None] / (3.0 * radii))
    return np.column_stack([d_offset, d_radii])
