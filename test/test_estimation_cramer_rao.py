"""Cramer-Rao bounds: closed-form cases, and the paper's baseline fit against them."""
from calib3d_ros.estimation import synthetic_samples as synthetic
from calib3d_ros.estimation.cramer_rao import cramer_rao_bound
from calib3d_ros.estimation.paper_sphere_fit import paper_sphere_fit
import numpy as np
import pytest

FIELD = 50.0
NOISE = 0.25
OFFSET = np.array([12.0, -7.0, 25.0])


def test_sphere_bound_on_full_coverage_matches_the_closed_form():
    # Uniform directions: the offset information is N / (3 sigma^2) per axis, the radius
    # information N / sigma^2, and they decouple.
    rng = np.random.default_rng(0)
    directions = synthetic.full_sphere_directions(20000, rng)
    bound = cramer_rao_bound(OFFSET, np.eye(3), FIELD, directions, NOISE, 'sphere')
    expected = 3.0 * NOISE ** 2 / len(directions)
    assert np.allclose(np.diag(bound.offset_covariance), expected, rtol=0.05)
    assert bound.radius_stddev == pytest.approx(NOISE / np.sqrt(len(directions)), rel=0.05)
    offset_only = cramer_rao_bound(OFFSET, np.eye(3), FIELD, directions, NOISE, 'offset')
    assert offset_only.radius_stddev == 0.0
    assert offset_only.offset_rms == pytest.approx(bound.offset_rms, rel=0.05)


def test_richer_models_and_smaller_caps_have_larger_bounds():
    rng = np.random.default_rng(1)
    cap = synthetic.wrist_directions(3000, rng, 15.0)
    wide = synthetic.wrist_directions(3000, rng, 45.0)
    offset = cramer_rao_bound(OFFSET, np.eye(3), FIELD, cap, NOISE, 'offset').offset_rms
    sphere = cramer_rao_bound(OFFSET, np.eye(3), FIELD, cap, NOISE, 'sphere').offset_rms
    wide_sphere = cramer_rao_bound(OFFSET, np.eye(3), FIELD, wide, NOISE, 'sphere').offset_rms
    assert offset < sphere
    assert wide_sphere < sphere
    full = cramer_rao_bound(OFFSET, np.eye(3), FIELD, synthetic.full_sphere_directions(
        3000, rng), NOISE, 'full')
    axis = cramer_rao_bound(OFFSET, np.eye(3), FIELD, synthetic.full_sphere_directions(
        3000, rng), NOISE, 'axis')
    assert axis.offset_rms <= full.offset_rms * 1.1
    # The bound scales with the noise.
    double = cramer_rao_bound(OFFSET, np.eye(3), FIELD, cap, 2 * NOISE, 'sphere').offset_rms
    assert double == pytest.approx(2 * sphere, rel=1e-9)


def test_bound_rejects_inconsistent_arguments():
    with pytest.raises(ValueError):
        cramer_rao_bound(OFFSET, np.eye(2), FIELD, np.eye(3), NOISE)
    with pytest.raises(ValueError):
        cramer_rao_bound(OFFSET, np.eye(3), FIELD, np.eye(3), 0.0)
    with pytest.raises(ValueError):
        cramer_rao_bound(OFFSET, np.eye(3), FIELD, np.eye(3), NOISE, model='torus')


@pytest.mark.parametrize('angle', [15.0, 45.0])
def test_paper_fit_walks_out_of_local_minima_on_wrist_caps(angle):
    errors, bounds = [], []
    for seed in range(12):
        rng = np.random.default_rng(seed)
        samples = synthetic.make_samples(synthetic.wrist_directions(2000, rng, angle), OFFSET,
                                         np.eye(3), FIELD, NOISE, rng)
        estimate = paper_sphere_fit(samples.raw, 'mag')
        assert estimate.model == 'sphere'
        errors.append(estimate.offset - OFFSET)
        bounds.append(cramer_rao_bound(OFFSET, np.eye(3), FIELD, samples.directions, NOISE,
                                       'sphere').offset_rms)
    rmse = np.sqrt(np.mean(np.sum(np.square(errors), axis=1)))
    assert rmse < 1.5 * np.mean(bounds)


def test_paper_asymmetric_fit_recovers_axis_radii():
    rng = np.random.default_rng(3)
    matrix = np.diag([1.1, 0.95, 1.0 / (1.1 * 0.95)])
    samples = synthetic.make_samples(synthetic.full_sphere_directions(2000, rng), OFFSET,
                                     matrix, FIELD, NOISE, rng)
    estimate = paper_sphere_fit(samples.raw, 'mag', asymmetric=True)
    assert estimate.model == 'axis'
    assert np.allclose(np.diag(estimate.matrix), np.diag(matrix), atol=3e-3)
    assert np.all(np.abs(estimate.offset - OFFSET) < 5 * estimate.offset_stddev)
    with pytest.raises(ValueError):
        paper_sphere_fit(samples.raw[:5], 'mag')
