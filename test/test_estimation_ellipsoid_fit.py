"""Ellipsoid fit on synthetic samples with a known calibration, against the Cramer-Rao bound."""
from calib3d_ros.estimation import synthetic_samples as synthetic
from calib3d_ros.estimation.cramer_rao import cramer_rao_bound
from calib3d_ros.estimation.ellipsoid_fit import fit_calibration, FitPrior
import numpy as np
import pytest
from test_estimation_planar_tilt import hip_compass_walk, OFFSET as COMPASS_OFFSET

FIELD = 50.0
NOISE = 0.005 * FIELD
OFFSET = np.array([12.0, -7.0, 25.0])
SEEDS = range(24)


def _directions(scenario, rng, count):
    if scenario == 'full':
        return synthetic.full_sphere_directions(count, rng)
    if scenario == 'walking':
        return synthetic.walking_directions(count, rng, tilt_deg=15.0)
    if scenario == 'wrist15':
        return synthetic.wrist_directions(count, rng, angle_deg=15.0)
    if scenario == 'wrist45':
        return synthetic.wrist_directions(count, rng, angle_deg=45.0)
    raise AssertionError(scenario)


def _error_statistics(scenario, model, field, soft_iron, count=2000, quantum=None):
    """Return (offset RMSE / CRB RMS, RMS of error / reported sigma, radius errors)."""
    errors, normalised, bounds, radius_errors = [], [], [], []
    for seed in SEEDS:
        rng = np.random.default_rng(seed)
        matrix = synthetic.soft_iron_matrix(rng, 0.1) if soft_iron else np.eye(3)
        samples = synthetic.make_samples(_directions(scenario, rng, count), OFFSET, matrix,
                                         FIELD, NOISE, rng, quantum=quantum)
        estimate = fit_calibration(samples.raw, 'mag', model=model, field=field)
        assert estimate.status == 'ok', estimate.reason
        assert estimate.model == model
        error = estimate.offset - OFFSET
        errors.append(error)
        normalised.append(error / estimate.offset_stddev)
        effective_noise = np.sqrt(NOISE ** 2 + (quantum or 0.0) ** 2 / 12.0)
        bounds.append(cramer_rao_bound(OFFSET, matrix, FIELD, samples.directions,
                                       effective_noise, model).offset_rms)
        radius_errors.append(estimate.extra['radius'] / FIELD - 1.0)
    rmse = np.sqrt(np.mean(np.sum(np.square(errors), axis=1)))
    return (rmse / np.mean(bounds), float(np.sqrt(np.mean(np.square(normalised)))),
            np.array(radius_errors))


def test_full_coverage_with_soft_iron_reaches_the_bound():
    ratio, sigma_honesty, _ = _error_statistics('full', 'full', None, soft_iron=True)
    assert ratio < 1.2
    assert 0.7 < sigma_honesty < 1.5


@pytest.mark.parametrize('scenario,model,field', [
    ('walking', 'sphere', None),
    ('wrist15', 'sphere', None),
    ('wrist15', 'offset', FIELD),
    ('wrist45', 'sphere', None),
    ('wrist45', 'offset', FIELD),
])
def test_partial_coverage_reaches_the_bound(scenario, model, field):
    ratio, sigma_honesty, _ = _error_statistics(scenario, model, field, soft_iron=False)
    assert ratio < 1.5
    assert 0.7 < sigma_honesty < 1.5


def test_wrist_cap_bounds_the_radius_to_about_one_percent():
    # The paper's figure for +-15 degrees of wrist motion was 6 % (later 2 %).
    _, _, radius_errors = _error_statistics('wrist15', 'sphere', None, soft_iron=False,
                                            count=3000)
    assert np.sqrt(np.mean(radius_errors ** 2)) < 0.012


def test_quantised_samples_stay_near_the_bound_and_honest():
    ratio, sigma_honesty, _ = _error_statistics('full', 'sphere', None, soft_iron=False,
                                                quantum=2.0 * NOISE)
    assert ratio < 1.3
    assert 0.7 < sigma_honesty < 1.5


@pytest.mark.parametrize('scenario,field,expected', [
    ('full', None, {'full'}),
    ('walking', None, {'sphere', 'axis'}),
    ('wrist15', None, {'sphere'}),
    ('wrist15', FIELD, {'offset'}),
])
def test_auto_picks_an_identifiable_model(scenario, field, expected):
    rng = np.random.default_rng(5)
    matrix = synthetic.soft_iron_matrix(rng, 0.1) if scenario == 'full' else np.eye(3)
    samples = synthetic.make_samples(_directions(scenario, rng, 3000), OFFSET, matrix, FIELD,
                                     NOISE, rng)
    estimate = fit_calibration(samples.raw, 'mag', field=field)
    assert estimate.model in expected
    assert estimate.accepted
    if scenario != 'full':
        assert estimate.coverage < 0.5
        assert 'coverage' in estimate.reason


def test_full_fit_returns_symmetric_positive_definite_matrix_and_field():
    rng = np.random.default_rng(11)
    matrix = synthetic.soft_iron_matrix(rng, 0.2)
    samples = synthetic.make_samples(synthetic.full_sphere_directions(3000, rng), OFFSET,
                                     matrix, FIELD, NOISE, rng)
    estimate = fit_calibration(samples.raw, 'mag', model='full')
    assert np.allclose(estimate.matrix, estimate.matrix.T)
    assert np.all(np.linalg.eigvalsh(estimate.matrix) > 0.0)
    assert estimate.field == pytest.approx(FIELD, rel=2e-3)
    assert np.allclose(estimate.matrix, matrix, atol=5e-3)
    magnitudes = np.linalg.norm(estimate.apply(samples.raw), axis=1)
    assert np.std(magnitudes) / FIELD < 0.007
    assert estimate.coverage > 0.95
    known = fit_calibration(samples.raw, 'mag', model='full', field=2.0 * FIELD)
    assert known.field == 2.0 * FIELD
    # A known field only sets the output scale: the same ellipsoid, mapped onto radius 2F.
    assert np.allclose(known.matrix, 2.0 * FIELD / estimate.field * estimate.matrix, rtol=1e-6)


def test_disturbance_burst_does_not_move_the_result():
    rng = np.random.default_rng(21)
    matrix = synthetic.soft_iron_matrix(rng, 0.1)
    samples = synthetic.make_samples(synthetic.full_sphere_directions(3000, rng), OFFSET,
                                     matrix, FIELD, NOISE, rng)
    clean = fit_calibration(samples.raw, 'mag', model='full')
    disturbed = samples.raw.copy()
    # A magnet passing by: 15 % of the samples, in one burst, shifted by up to 0.6 field.
    burst = slice(1000, 1450)
    disturbed[burst] += np.outer(np.sin(np.linspace(0, np.pi, 450)), [0.6 * FIELD, 0, 0])
    robust = fit_calibration(disturbed, 'mag', model='full')
    assert np.all(np.abs(robust.offset - clean.offset) < 4.0 * clean.offset_stddev)
    assert np.all(np.abs(robust.offset - OFFSET) < 5.0 * robust.offset_stddev)
    assert robust.extra['outliers'] > 300
    naive = fit_calibration(disturbed, 'mag', model='full', robust=False)
    assert np.linalg.norm(naive.offset - OFFSET) > 10 * np.linalg.norm(robust.offset - OFFSET)


def test_planar_circle_and_ellipse():
    rng = np.random.default_rng(4)
    matrix = synthetic.soft_iron_matrix(rng, 0.1, dim=2)
    offset = np.array([3.0, -9.0])
    samples = synthetic.make_samples(synthetic.planar_directions(1000, rng), offset, matrix,
                                     20.0, 0.1, rng)
    with_z = np.column_stack([samples.raw, np.full(len(samples.raw), np.nan)])
    estimate = fit_calibration(with_z, 'mag', planar=True)
    assert estimate.model == 'ellipse'
    assert estimate.planar
    assert np.all(np.abs(estimate.offset - offset) < 4.0 * estimate.offset_stddev)
    assert np.allclose(estimate.matrix, matrix, atol=0.01)
    assert estimate.coverage > 0.95
    circle = fit_calibration(samples.raw, 'mag', model='sphere')
    assert circle.model == 'circle'
    offset_only = fit_calibration(samples.raw, 'mag', model='offset', field=20.0)
    assert offset_only.model == 'offset'
    assert np.allclose(offset_only.matrix, np.eye(2))


def test_unit_agnostic():
    rng = np.random.default_rng(8)
    samples = synthetic.make_samples(synthetic.wrist_directions(1500, rng, 45.0), OFFSET,
                                     np.eye(3), FIELD, NOISE, rng)
    reference = fit_calibration(samples.raw, 'mag', model='sphere')
    for unit in (1e-6, 1e4):
        scaled = fit_calibration(samples.raw * unit, 'mag', model='sphere')
        assert np.allclose(scaled.offset / unit, reference.offset, rtol=1e-6, atol=1e-6)
        assert scaled.field / unit == pytest.approx(reference.field, rel=1e-6)


def test_scipy_refinement_agrees_with_gauss_newton():
    rng = np.random.default_rng(9)
    matrix = synthetic.soft_iron_matrix(rng, 0.1)
    samples = synthetic.make_samples(synthetic.full_sphere_directions(2000, rng), OFFSET,
                                     matrix, FIELD, NOISE, rng)
    ours = fit_calibration(samples.raw, 'mag', model='full')
    reference = fit_calibration(samples.raw, 'mag', model='full', refine='scipy')
    assert np.all(np.abs(ours.offset - reference.offset) < 0.2 * ours.offset_stddev)


def test_malformed_input():
    rng = np.random.default_rng(1)
    samples = synthetic.make_samples(synthetic.full_sphere_directions(200, rng), OFFSET,
                                     np.eye(3), FIELD, NOISE, rng).raw
    samples[::10] = np.nan
    samples[5, 1] = np.inf
    estimate = fit_calibration(samples, 'mag')
    assert estimate.accepted
    assert estimate.extra['dropped_nonfinite'] == 21
    few = fit_calibration(samples[:8], 'mag')
    assert few.status == 'rejected'
    assert 'valid samples' in few.reason
    constant = fit_calibration(np.ones((100, 3)), 'mag')
    assert constant.status == 'rejected'
    assert 'vary' in constant.reason
    line = fit_calibration(np.outer(np.linspace(0, 1, 100), [1.0, 2.0, 3.0]), 'mag')
    assert line.status == 'rejected'
    with pytest.raises(ValueError):
        fit_calibration(np.zeros((10, 4)), 'mag')
    with pytest.raises(ValueError):
        fit_calibration(np.zeros(30), 'mag')
    with pytest.raises(ValueError):
        fit_calibration(samples, 'mag', model='torus')
    with pytest.raises(ValueError):
        fit_calibration(samples, 'compass')
    with pytest.raises(ValueError):
        fit_calibration(samples, 'mag', field=-1.0)
    with pytest.raises(ValueError):
        fit_calibration(samples, 'mag', gates={'max_fun': 1})


def test_gates_give_a_reason():
    rng = np.random.default_rng(2)
    noisy = synthetic.make_samples(synthetic.full_sphere_directions(500, rng), OFFSET,
                                   np.eye(3), FIELD, 0.1 * FIELD, rng)
    rejected = fit_calibration(noisy.raw, 'mag', model='sphere')
    assert rejected.status == 'rejected'
    assert rejected.reason.startswith('residual')
    assert rejected.extra['gate'] == 'max_rms_residual'
    cap = synthetic.make_samples(synthetic.wrist_directions(500, rng, 15.0), OFFSET, np.eye(3),
                                 FIELD, NOISE, rng)
    low = fit_calibration(cap.raw, 'mag', gates={'min_coverage': 0.3})
    assert low.status == 'rejected'
    assert 'coverage' in low.reason and 'rotate about' in low.reason
    out_of_range = fit_calibration(cap.raw, 'mag', gates={'field_range': (20.0, 40.0)})
    assert out_of_range.status == 'rejected'
    assert out_of_range.reason.startswith('field')
    far = synthetic.make_samples(synthetic.full_sphere_directions(500, rng),
                                 [300.0, 0.0, 0.0], np.eye(3), FIELD, NOISE, rng)
    far_fit = fit_calibration(far.raw, 'mag', gates={'max_offset_ratio': 4.0})
    assert far_fit.reason.startswith('offset')
    assert fit_calibration(far.raw, 'mag').accepted


def test_collinear_samples_are_rejected_as_not_identifiable():
    # Samples on a line fix no sphere: the information matrix is singular, and rounding
    # noise must not pass for a calibration (nor for a 1-sigma).
    line = np.ones((100, 3)) + 1e-3 * np.arange(300.0).reshape(100, 3)
    estimate = fit_calibration(line, 'mag')
    assert not estimate.accepted
    assert estimate.extra['gate'] == 'degenerate'
    assert 'not identifiable' in estimate.reason
    assert np.all(np.isinf(estimate.offset_stddev))


def test_planar_fit_without_ups_is_the_plain_one():
    raw, ups, _ = hip_compass_walk(np.random.default_rng(11))
    plain = fit_calibration(raw, 'mag', planar=True, gates={'max_rms_residual': None})
    again = fit_calibration(raw, 'mag', planar=True, gates={'max_rms_residual': None},
                            ups=None)
    assert np.array_equal(plain.offset, again.offset)
    assert 'leakage' not in plain.extra and 'dropped_no_up' not in plain.extra
    assert 'leakage' in fit_calibration(raw, 'mag', planar=True, ups=ups).extra


def test_regularised_planar_fit_with_ups_names_a_prior_held_leakage():
    # A FitPrior and the tilt leakage together: with sway the data fix both; with the tilt
    # held still only the inclination prior fixes q, and the status says so.
    raw, ups, _ = hip_compass_walk(np.random.default_rng(3))
    swaying = fit_calibration(raw, 'mag', planar=True, ups=ups, prior=FitPrior())
    assert swaying.accepted and swaying.extra['poorly_observed'] == []
    assert np.linalg.norm(swaying.offset - COMPASS_OFFSET) < 0.2
    raw, ups, _ = hip_compass_walk(np.random.default_rng(3), sway_deg=0.05)
    still = fit_calibration(raw, 'mag', planar=True, ups=ups, prior=FitPrior())
    assert not still.accepted and still.extra['gate'] == 'min_coverage'
    held = fit_calibration(raw, 'mag', planar=True, ups=ups, prior=FitPrior(),
                           inclination_prior=(np.radians(68.0), 0.05))
    assert held.accepted
    assert held.extra['poorly_observed'] == ['leakage']
    assert held.reason == 'poorly observed: leakage'
    assert np.all(np.abs(held.offset - COMPASS_OFFSET) < 4.0 * held.offset_stddev)


def test_auto_refuses_a_sphere_that_soft_iron_bends():
    # A quarter of the sphere with 10 % soft iron (the magnetic-disturbance bag had 5 % on a
    # sixth and its sphere sat 5.8 uT off, 45 of its own 1-sigma): the sphere leaves a
    # residual the full ellipsoid does not, so auto fits the full ellipsoid, honestly.
    ratios, errors, sphere_errors = [], [], []
    for seed in range(6):
        rng = np.random.default_rng(seed)
        matrix = synthetic.soft_iron_matrix(rng, 0.1)
        samples = synthetic.make_samples(synthetic.wrist_directions(1500, rng, angle_deg=35.0),
                                         OFFSET, matrix, FIELD, NOISE, rng)
        sphere = fit_calibration(samples.raw, 'mag', model='sphere')
        estimate = fit_calibration(samples.raw, 'mag')
        assert estimate.model == 'full' and estimate.accepted
        assert 'soft iron' in estimate.reason
        sphere_errors.append(np.linalg.norm(sphere.offset - OFFSET))
        errors.append(np.linalg.norm(estimate.offset - OFFSET))
        ratios.append(np.abs(estimate.offset - OFFSET) / estimate.offset_stddev)
    # Measured: 1.8 against the sphere's 7.0 (mean of the six).
    assert np.mean(errors) < np.mean(sphere_errors) / 3.0
    assert np.sqrt(np.mean(np.square(ratios))) < 2.0


def _planar_arc(arc_deg, soft_iron, rng, count=1500, radius=20.0, noise=0.3):
    angles = np.radians(rng.uniform(0.0, arc_deg, count))
    matrix = np.array([[1.0 + soft_iron, 0.3 * soft_iron], [0.3 * soft_iron, 1.0 - soft_iron]])
    offset = np.array([12.0, -7.0])
    circle = radius * np.stack([np.cos(angles), np.sin(angles)], axis=1)
    raw = circle @ np.linalg.inv(matrix).T + offset + rng.normal(0.0, noise, (count, 2))
    return raw, offset


@pytest.mark.parametrize('soft_iron', [0.05, 0.10])
def test_auto_refuses_a_circle_that_soft_iron_bends(soft_iron):
    # Half a turn of a compass with soft iron: the ellipse is not identifiable by the
    # information alone, and the circle took the soft iron into its offset (2.2 and 4.3 of
    # a 20 field off, 4 of its 1-sigma even with the soft-iron term).
    for seed in range(4):
        raw, offset = _planar_arc(180.0, soft_iron, np.random.default_rng(seed))
        estimate = fit_calibration(raw, 'mag', soft_iron_sigma=0.03)
        assert estimate.model == 'ellipse' and estimate.accepted
        assert 'the circle leaves' in estimate.reason and 'an ellipse' in estimate.reason
        error = np.linalg.norm(estimate.offset[:2] - offset)
        assert error < 0.5
        assert error < 4.0 * np.max(estimate.offset_stddev[:2])
    # A third of a turn identifies no ellipse. The circle is kept when its 1-sigma holds
    # the soft iron it leaves out (soft_iron_sigma; at 10 % it is 3 of a 20 field off, twice
    # that 1-sigma), and refused, saying why, when it would claim the noise's alone.
    if soft_iron < 0.1:
        return
    raw, offset = _planar_arc(120.0, soft_iron, np.random.default_rng(0))
    kept = fit_calibration(raw, 'mag', soft_iron_sigma=0.03)
    assert kept.model == 'circle' and kept.accepted and 'circle kept' in kept.reason
    assert np.linalg.norm(kept.offset[:2] - offset) < 2.5 * np.max(kept.offset_stddev[:2])
    estimate = fit_calibration(raw, 'mag')
    assert estimate.model == 'circle' and not estimate.accepted
    assert estimate.extra['gate'] == 'misfit'
    assert 'an ellipse is not identifiable yet' in estimate.reason


def test_auto_keeps_a_circle_on_circle_data():
    for arc_deg in (360.0, 180.0, 120.0, 60.0):
        for seed in range(6):
            raw, _ = _planar_arc(arc_deg, 0.0, np.random.default_rng(seed))
            estimate = fit_calibration(raw, 'mag', soft_iron_sigma=0.03)
            assert estimate.accepted and estimate.extra.get('gate') != 'misfit'


def test_a_misfitting_sphere_without_an_identifiable_ellipsoid_is_rejected():
    from calib3d_ros.estimation.ellipsoid_fit import _replace_misfit, FitError
    rng = np.random.default_rng(3)
    samples = synthetic.make_samples(synthetic.full_sphere_directions(500, rng), OFFSET,
                                     np.eye(3), FIELD, NOISE, rng)
    sphere = fit_calibration(samples.raw, 'mag', model='sphere')
    full = fit_calibration(samples.raw, 'mag', model='full')
    full.offset_stddev = np.full(3, 0.1 * FIELD)

    def unidentifiable():
        return full

    def failing():
        raise FitError('not positive definite')

    for fit_full in (unidentifiable, failing):
        simple = fit_calibration(samples.raw, 'mag', model='sphere')
        result = _replace_misfit(simple, (1.6, 70.0), fit_full)
        assert result is simple and not result.accepted
        assert result.extra['gate'] == 'misfit'
        assert '1.60x the residual' in result.reason and 'soft iron' in result.reason
    assert 'not identifiable yet' in _replace_misfit(sphere, (1.6, 70.0), unidentifiable).reason


@pytest.mark.parametrize('angle_deg', [15.0, 45.0])
def test_soft_iron_a_sphere_leaves_out_is_in_its_reported_sigma(angle_deg):
    # Caps of a board with 10 % soft iron: the sphere's offset trades with the shape, and
    # its noise-only 1-sigma is tens of times too small; with the soft iron's size given
    # (about 5 % per shape coordinate for this strength) the error matches the 1-sigma.
    plain, informed = [], []
    for seed in range(12):
        rng = np.random.default_rng(seed)
        matrix = synthetic.soft_iron_matrix(rng, 0.1)
        samples = synthetic.make_samples(
            synthetic.wrist_directions(1500, rng, angle_deg=angle_deg), OFFSET, matrix,
            FIELD, NOISE, rng)
        for ratios, sigma in ((plain, None), (informed, 0.05)):
            estimate = fit_calibration(samples.raw, 'mag', model='sphere',
                                       soft_iron_sigma=sigma)
            ratios.extend((estimate.offset - OFFSET) / estimate.offset_stddev)
    assert np.sqrt(np.mean(np.square(plain))) > 10.0
    assert 0.7 < np.sqrt(np.mean(np.square(informed))) < 1.5


@pytest.mark.parametrize('count', [1500, 3000])
def test_a_full_ellipsoid_on_a_cap_has_no_bias_beyond_its_sigma(count):
    # A full ellipsoid on +-45 deg caps: Gauss-Newton with the gain held fixed in its
    # Jacobian stepped against the cost it line-searched and stopped 1.4-2.4 of a 50 field
    # off along the cap's axis, 2-4 of its 1-sigma (a bias a bootstrap then took out).
    # With the exact Jacobian it reaches the optimum, where the error is the noise's.
    offset = np.array([5.0, -3.0, 4.0])
    axis = synthetic.EARTH_FIELD_DIRECTION
    plain, corrected, in_sigma = [], [], []
    for seed in range(12):
        rng = np.random.default_rng(seed)
        soft_iron = synthetic.soft_iron_matrix(rng, 0.03)
        samples = synthetic.make_samples(synthetic.wrist_directions(count, rng, 45.0),
                                         offset, soft_iron, 50.0, 0.25, rng).raw
        estimate = fit_calibration(samples, 'mag', model='full')
        fixed = fit_calibration(samples, 'mag', model='full', bias_correction=True)
        assert fixed.accepted and 'bias_correction' in fixed.extra
        assert np.all(np.linalg.eigvalsh(fixed.matrix) > 0.0)
        assert np.all(fixed.offset_stddev > estimate.offset_stddev)
        plain.append(float((estimate.offset - offset) @ axis))
        corrected.append(float((fixed.offset - offset) @ axis))
        in_sigma.append((estimate.offset - offset) / estimate.offset_stddev)
    plain, corrected, in_sigma = np.array(plain), np.array(corrected), np.array(in_sigma)
    # Along the axis, in the field's units: measured -0.00 mean, 0.39 RMS (1,500 samples);
    # 0.03 and 0.25 (3,000). The old fit: -1.44 / -2.39 mean.
    assert abs(plain.mean()) < 0.3
    assert np.sqrt(np.mean(in_sigma ** 2)) < 1.5
    # The bootstrap finds nothing to take out: it moves the fit by its own noise.
    assert abs(corrected.mean()) < 0.3
    assert np.sqrt(np.mean(corrected ** 2)) < 1.3 * np.sqrt(np.mean(plain ** 2))
    # Deterministic: the same samples, the same correction.
    again = fit_calibration(samples, 'mag', model='full', bias_correction=True)
    assert np.array_equal(again.offset, fixed.offset)


def test_the_bias_correction_leaves_wide_coverage_and_spheres_alone():
    rng = np.random.default_rng(2)
    around = synthetic.make_samples(synthetic.full_sphere_directions(1500, rng),
                                    [5.0, -3.0, 4.0], synthetic.soft_iron_matrix(rng, 0.03),
                                    50.0, 0.25, rng).raw
    assert 'bias_correction' not in fit_calibration(around, 'mag',
                                                    bias_correction=True).extra
    cap = synthetic.make_samples(synthetic.wrist_directions(1500, rng, 45.0), [5.0, -3.0, 4.0],
                                 np.eye(3), 50.0, 0.25, rng).raw
    sphere = fit_calibration(cap, 'mag', model='sphere', bias_correction=True)
    assert sphere.accepted and 'bias_correction' not in sphere.extra


def test_the_gain_an_offset_only_fit_leaves_out_is_in_its_reported_sigma():
    # An accelerometer still in three poses with 1.5 % gain and cross-axis errors: the
    # known-radius fit's offset moves by the gain error, far beyond the noise's 1-sigma;
    # with the error's size given the reported 1-sigma covers it.
    poses = np.array([[0.0, 0.0, 1.0], [-0.97, 0.2, 0.15], [0.56, -0.04, 0.83]])
    poses /= np.linalg.norm(poses, axis=1, keepdims=True)
    offset = np.array([-0.4, 0.05, 0.01])
    plain, informed = [], []
    for seed in range(16):
        rng = np.random.default_rng(seed)
        matrix = np.eye(3) + rng.normal(scale=0.015, size=(3, 3))
        matrix = 0.5 * (matrix + matrix.T)
        directions = np.repeat(poses, 30, axis=0)
        raw = offset + np.linalg.solve(matrix, 9.80665 * directions.T).T \
            + rng.normal(scale=0.015, size=directions.shape)
        for ratios, sigma in ((plain, None), (informed, 0.02)):
            estimate = fit_calibration(raw, 'accel', model='offset', field=9.80665,
                                       soft_iron_sigma=sigma)
            ratios.extend((estimate.offset - offset) / estimate.offset_stddev)
        gated = fit_calibration(raw, 'accel', model='offset', field=9.80665,
                                soft_iron_sigma=0.02, gates={'max_offset_stddev': 0.05})
        # (Three poses may also fix no offset at all: three spheres that do not meet.)
        assert not gated.accepted
        assert gated.extra['gate'] in ('max_offset_stddev', 'max_rms_residual')
    assert np.sqrt(np.mean(np.square(plain))) > 5.0
    assert 0.3 < np.sqrt(np.mean(np.square(informed))) < 1.5


SPIKE_FIELD = 50e-6
SPIKE_OFFSET = np.array([10e-6, -5e-6, 20e-6])


@pytest.mark.parametrize('times_the_field', [20.0, 30.0, 1e3, 1e6])
def test_one_spike_far_beyond_the_sphere_is_left_out(times_the_field):
    # Found in review (session 21): one such sample among 1,500 raised out of the fit
    # (max() of an empty sequence, 2 seeds in 10 at 30x), had the sphere refused for soft
    # iron it cannot model (5-7 in 10 at 20-30x), or gave an accepted fit 500-500,000
    # fields off (1,000-1,000,000x): it dominated the centre and the scale.
    for seed in range(4):
        rng = np.random.default_rng(seed)
        raw = synthetic.make_samples(synthetic.full_sphere_directions(1500, rng),
                                     SPIKE_OFFSET, np.eye(3), SPIKE_FIELD,
                                     0.005 * SPIKE_FIELD, rng).raw
        raw[100] = SPIKE_OFFSET + times_the_field * SPIKE_FIELD * np.array([0.6, 0.0, 0.8])
        estimate = fit_calibration(raw, 'mag')
        assert estimate.accepted, estimate.reason
        assert np.linalg.norm(estimate.offset - SPIKE_OFFSET) < 2e-3 * SPIKE_FIELD
        assert estimate.extra['dropped_outliers'] == 1


def test_valid_geometries_lose_no_sample_to_the_outlier_screen():
    rng = np.random.default_rng(7)
    cap = synthetic.full_sphere_directions(6000, rng)
    cap = cap[cap[:, 2] > np.cos(np.radians(20.0))]
    yaw = rng.uniform(0.0, 2.0 * np.pi, 800)  # turns about the vertical, 60 deg inclination
    ring = np.column_stack([0.5 * np.cos(yaw), 0.5 * np.sin(yaw), np.full(800, 0.866)])
    # Two poses, one held far longer: 95 % and 5 % of the samples.
    poses = np.repeat(np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]), [950, 50], axis=0)
    for directions in (cap, ring, poses):
        raw = synthetic.make_samples(directions, SPIKE_OFFSET, np.eye(3), SPIKE_FIELD,
                                     0.005 * SPIKE_FIELD, rng).raw
        assert 'dropped_outliers' not in fit_calibration(raw, 'mag').extra


def test_an_explicit_model_on_samples_in_one_plane_is_refused():
    # Found in review (session 21): model='sphere' on a yaw-only ring was accepted 1 field
    # off with a 1-sigma of 0.013 field (the noise's curvature across the unobserved
    # normal); 'auto' refused it. A cap is flat too, but filled: it stays a fit.
    rng = np.random.default_rng(11)
    yaw = rng.uniform(0.0, 2.0 * np.pi, 1500)
    ring = np.column_stack([0.5 * np.cos(yaw), 0.5 * np.sin(yaw), np.full(1500, -0.866)])
    clusters = np.repeat(np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]), 700, axis=0)
    for directions in (ring, clusters):
        raw = synthetic.make_samples(directions, SPIKE_OFFSET, np.eye(3), SPIKE_FIELD,
                                     0.005 * SPIKE_FIELD, rng).raw
        for model in ('sphere', 'axis', 'full'):
            estimate = fit_calibration(raw, 'mag', model=model)
            assert not estimate.accepted and 'lie in one plane' in estimate.reason
    cap = synthetic.full_sphere_directions(8000, rng)
    cap = cap[cap[:, 2] > np.cos(np.radians(20.0))]
    raw = synthetic.make_samples(cap, SPIKE_OFFSET, np.eye(3), SPIKE_FIELD,
                                 0.005 * SPIKE_FIELD, rng).raw
    assert 'lie in one plane' not in fit_calibration(raw, 'mag', model='sphere').reason
