"""The fast paths of the fit give the figures of the general ones (well within 1-sigma)."""
from calib3d_ros.estimation import ellipsoid_fit
from calib3d_ros.estimation import synthetic_samples as synthetic
from calib3d_ros.estimation.coverage import occupied_unit_columns
from calib3d_ros.estimation.ellipsoid_fit import fit_calibration
import numpy as np
import pytest

FIELD = 50.0
NOISE = 0.005 * FIELD
OFFSET = np.array([12.0, -7.0, 25.0])


def _full_sphere(seed, count=3000, strength=0.1, burst=False):
    rng = np.random.default_rng(seed)
    matrix = synthetic.soft_iron_matrix(rng, strength)
    samples = synthetic.make_samples(synthetic.full_sphere_directions(count, rng), OFFSET,
                                     matrix, FIELD, NOISE, rng).raw
    if burst:
        samples[:count // 20] += rng.normal(0.0, 0.3 * FIELD, (count // 20, 3))
    return samples


def _assert_same_fit(fast, general, max_sigmas):
    assert (fast.model, fast.status) == (general.model, general.status)
    assert fast.accepted
    difference = np.abs(fast.offset - general.offset) / general.offset_stddev
    assert np.max(difference) < max_sigmas
    np.testing.assert_allclose(fast.offset_stddev, general.offset_stddev, rtol=0.02)
    assert fast.coverage == general.coverage


@pytest.mark.parametrize('seed', range(6))
def test_auto_shortcut_returns_the_fit_the_model_choice_picks(seed, monkeypatch):
    samples = _full_sphere(seed)
    fast = fit_calibration(samples, 'mag')
    # An infinite margin never clears the shortcut: the model choice runs as before.
    monkeypatch.setattr(ellipsoid_fit, 'AUTO_SHORTCUT_MARGIN', np.inf)
    general = fit_calibration(samples, 'mag')
    assert fast.model == general.model == 'full'
    np.testing.assert_array_equal(fast.offset, general.offset)
    np.testing.assert_array_equal(fast.matrix, general.matrix)
    np.testing.assert_array_equal(fast.offset_stddev, general.offset_stddev)
    assert fast.reason == general.reason
    assert fast.extra == general.extra


def test_auto_shortcut_is_not_tried_on_a_cap_or_a_ring():
    rng = np.random.default_rng(3)
    for directions in (synthetic.wrist_directions(3000, rng, 15.0),
                       synthetic.wrist_directions(3000, rng, 45.0),
                       synthetic.walking_directions(3000, rng, 15.0)):
        raw = synthetic.make_samples(directions, OFFSET, np.eye(3), FIELD, NOISE, rng).raw
        columns, _, _ = ellipsoid_fit._normalise_columns(raw)
        assert not ellipsoid_fit._Starts(columns, True).spans_the_sphere()
    columns, _, _ = ellipsoid_fit._normalise_columns(_full_sphere(3, strength=0.3))
    assert ellipsoid_fit._Starts(columns, True).spans_the_sphere()


@pytest.mark.parametrize('burst', [False, True])
def test_direct_step_from_the_quadric_start_matches_the_subsample_path(burst, monkeypatch):
    # With a burst of disturbed samples the quadric start's outlier check refuses the
    # first pass and the trimmed start takes the direct step instead.
    worst = 0.0
    for seed in range(8):
        samples = _full_sphere(seed, burst=burst)
        fast = fit_calibration(samples, 'mag', model='full')
        with monkeypatch.context() as patch:
            # No model takes the direct step: every fit goes through the subsample.
            patch.setattr(ellipsoid_fit, '_QUADRIC_STARTS', ())
            general = fit_calibration(samples, 'mag', model='full')
        _assert_same_fit(fast, general, 0.2)
        worst = max(worst, float(np.max(np.abs(fast.offset - general.offset)
                                        / general.offset_stddev)))
    assert worst < 0.2


def test_coverage_probe_gives_the_mask_of_every_direction():
    rng = np.random.default_rng(5)
    for directions in (synthetic.full_sphere_directions(3000, rng),
                       synthetic.wrist_directions(3000, rng, 45.0)):
        columns = np.ascontiguousarray(directions.T)
        inliers = rng.random(3000) > 0.01
        np.testing.assert_array_equal(ellipsoid_fit._occupied_cells(columns),
                                      occupied_unit_columns(columns))
        np.testing.assert_array_equal(ellipsoid_fit._occupied_cells(columns, inliers),
                                      occupied_unit_columns(columns[:, inliers]))


@pytest.mark.parametrize('name', ['sphere', 'axis', 'full'])
def test_a_trial_step_forms_the_residual_of_the_full_evaluation(name):
    # A trial step forms only r (the Jacobian of a refused step would be thrown away): the
    # same bits as the full evaluation, so the fit takes the same path.
    rng = np.random.default_rng(3)
    columns = np.ascontiguousarray(synthetic.wrist_directions(500, rng, 40.0).T * 1.1 + 0.2)
    model = ellipsoid_fit._Model(name, 3)
    parameters = model.pack(np.array([0.1, 0.3, -0.2]), np.diag([1.05, 0.97, 0.98]))
    residual, evaluation = model.trial_residual(columns, parameters)
    assert evaluation is None
    np.testing.assert_array_equal(residual,
                                  model.residual_and_jacobian(columns, parameters)[0])


@pytest.mark.parametrize('cap_deg', [30.0, 60.0])
def test_a_fit_with_residual_only_trials_is_the_fit_of_full_evaluations(cap_deg, monkeypatch):
    rng = np.random.default_rng(int(cap_deg))
    samples = synthetic.make_samples(synthetic.wrist_directions(3000, rng, cap_deg), OFFSET,
                                     synthetic.soft_iron_matrix(rng, 0.05), FIELD, NOISE,
                                     rng).raw
    fits = {}
    for trial in ('residual only', 'full evaluation'):
        with monkeypatch.context() as patch:
            if trial == 'full evaluation':
                def full(model, columns, parameters):
                    evaluation = model.residual_and_jacobian(columns, parameters)
                    return evaluation[0], evaluation
                patch.setattr(ellipsoid_fit._Model, 'trial_residual', full)
            fits[trial] = fit_calibration(samples, 'mag', model='full',
                                          bias_correction=True)
    fast, general = fits['residual only'], fits['full evaluation']
    assert (fast.model, fast.status, fast.reason) == (general.model, general.status,
                                                      general.reason)
    for name in ('offset', 'matrix', 'offset_stddev'):
        np.testing.assert_array_equal(getattr(fast, name), getattr(general, name))
    assert fast.rms_residual == general.rms_residual
