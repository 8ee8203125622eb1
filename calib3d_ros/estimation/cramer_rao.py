"""
Cramer-Rao lower bounds of the calibration fits: the best any unbiased estimator can do.

The samples are ``x_i = c + field * inv(M) @ u_i + n_i`` with isotropic Gaussian noise
``n_i ~ N(0, sigma^2 I)`` and unknown directions ``u_i`` (nuisance parameters). For a
surface written implicitly as ``f(x; theta) = 0``, eliminating each sample's position
along the surface leaves the Fisher information

    I(theta) = sum_i  grad_theta f_i  grad_theta f_i^T / (sigma^2 |grad_x f_i|^2),

evaluated at the noise-free points. Here ``f = (x - c)^T A (x - c) - 1`` with
``A = M^T M / field^2`` (a quadric parametrisation independent of the one the fit uses;
the bound on the offset does not depend on how the shape is parametrised). The models:
'offset' (A known), 'sphere' (A = I / r^2), 'axis' (A diagonal), 'full' (A symmetric).
"""
from dataclasses import dataclass

import numpy as np


@dataclass
class CramerRaoBound:
    """Bound covariances: offset (dim x dim), radius variance, and the full parameter one."""

    offset_covariance: np.ndarray
    radius_variance: float
    covariance: np.ndarray

    @property
    def offset_stddev(self):
        """Return the per-component 1-sigma bound of the offset."""
        return np.sqrt(np.diag(self.offset_covariance))

    @property
    def offset_rms(self):
        """Return the bound on the RMS of the offset error vector, sqrt(trace)."""
        return float(np.sqrt(np.trace(self.offset_covariance)))

    @property
    def radius_stddev(self):
        """Return the 1-sigma bound of the fitted radius (0 when the field is known)."""
        return float(np.sqrt(max(self.radius_variance, 0.0)))


def cramer_rao_bound(offset, matrix, field, directions, noise_sigma, model='full'):
    """
    Return the CramerRaoBound of a model for true parameters and sample directions.

    ``matrix`` and ``field`` are the true calibration (``matrix @ (x - offset)`` has norm
    ``field``); ``directions`` (N, dim) are the unit calibrated directions of the samples;
    ``noise_sigma`` is the per-axis noise of the raw samples. The radius reported is the
    geometric-mean radius ``det(A)^(-1/(2 dim))`` of the raw ellipsoid.
    """
    offset = np.asarray(offset, dtype=float)
    matrix = np.asarray(matrix, dtype=float)
    directions = np.asarray(directions, dtype=float)
    dim = offset.size
    if matrix.shape != (dim, dim) or directions.ndim != 2 or directions.shape[1] != dim:
        raise ValueError('offset, matrix and directions must agree in dimension')
    if not (noise_sigma > 0.0 and field > 0.0):
        raise ValueError('noise_sigma and field must be positive')
    quadric = matrix.T @ matrix / field ** 2
    points = offset + field * directions @ np.linalg.inv(matrix).T
    deltas = points - offset
    grad_x = 2.0 * deltas @ quadric
    # d f / d c = -grad_x; d f / d A_jk over the model's symmetric basis.
    basis = _quadric_basis(model, dim, quadric)
    outer = (deltas[:, :, None] * deltas[:, None, :]).reshape(len(points), -1)
    grad_theta = np.hstack([-grad_x, outer @ basis])
    weights = 1.0 / (noise_sigma ** 2 * np.einsum('ij,ij->i', grad_x, grad_x))
    information = grad_theta.T @ (grad_theta * weights[:, None])
    covariance = np.linalg.inv(information)
    radius_variance = 0.0
    if basis.shape[1]:
        # radius = det(A)^(-1/(2 dim)): d radius / d A = -radius / (2 dim) * A^-1.
        radius = float(np.linalg.det(quadric) ** (-0.5 / dim))
        inverse = np.linalg.inv(quadric)
        gradient = np.concatenate([
            np.zeros(dim),
            -radius / (2.0 * dim) * (inverse.reshape(-1) @ basis)])
        radius_variance = float(gradient @ covariance @ gradient)
    return CramerRaoBound(offset_covariance=covariance[:dim, :dim],
                          radius_variance=radius_variance, covariance=covariance)


def _quadric_basis(model, dim, quadric):
    """Return B (dim*dim, P) with vec(dA) = B @ dp for the model's free quadric parameters."""
    columns = []
    if model in ('sphere', 'circle'):
        columns.append(np.eye(dim).reshape(-1))
    elif model in ('axis', 'full', 'ellipse'):
        for j in range(dim):
            unit = np.zeros((dim, dim))
            unit[j, j] = 1.0
            columns.append(unit.reshape(-1))
        if model in ('full', 'ellipse'):
            for j in range(dim):
                for k in range(j + 1, dim):
                    unit = np.zeros((dim, dim))
                    unit[j, k] = unit[k, j] = 1.0
                    columns.append(unit.reshape(-1))
    elif model != 'offset':
        raise ValueError(f'unknown model {model!r}')
    if not columns:
        return np.zeros((dim * dim, 0))
    return np.array(columns).T
