"""Online calibrator: window, refits, disturbance, bias-step relearning, status, controls."""
from dataclasses import replace

from calib3d_ros.estimation import synthetic_samples as synthetic
from calib3d_ros.estimation.calibration_model import CalibrationEstimate
from calib3d_ros.estimation.coverage import coverage_fraction, rotation_hint
from calib3d_ros.estimation.ellipsoid_fit import algebraic_sphere
from calib3d_ros.estimation.online_calibrator import (
    _poorly_observed_axes, CalibratorConfig, GyroCalibrator, make_calibrator, OnlineCalibrator)
import numpy as np
import pytest

FIELD = 50e-6
OFFSET = np.array([20e-6, -10e-6, 5e-6])
RATE = 100.0


def _stream(rng, count, directions=None, matrix=None, offset=OFFSET):
    directions = (synthetic.full_sphere_directions(count, rng) if directions is None
                  else directions)
    matrix = np.eye(3) if matrix is None else matrix
    return synthetic.make_samples(directions, offset, matrix, FIELD, 0.005 * FIELD, rng).raw


def _feed(calibrator, samples, start_t, accepted_times=None):
    t = start_t
    for index, sample in enumerate(samples):
        t = start_t + index / RATE
        calibrator.add_sample(t, sample)
        if calibrator.update(t) and accepted_times is not None:
            accepted_times.append(t)
    return t


def _converged_mag(seed=0):
    rng = np.random.default_rng(seed)
    calibrator = OnlineCalibrator(CalibratorConfig.default('mag'))
    matrix = synthetic.soft_iron_matrix(rng, 0.05)
    t = _feed(calibrator, _stream(rng, 3000, matrix=matrix), 0.0)
    return calibrator, matrix, t, rng


def test_converges_from_a_stream_in_tesla():
    calibrator, matrix, t, _ = _converged_mag()
    estimate = calibrator.estimate
    assert calibrator.state == 'converged'
    assert estimate.model == 'full'
    assert np.all(np.abs(estimate.offset - OFFSET) < 5 * estimate.offset_stddev)
    assert np.allclose(estimate.matrix, matrix, atol=0.01)
    status = calibrator.status(t)
    assert status.level == 'OK'
    assert status.message.startswith('converged')
    for key in ('state', 'offset', 'matrix', 'field', 'rms_residual', 'coverage',
                'offset_stddev', 'samples', 'time_since_accept'):
        assert key in status.values
    assert status.values['unit'] == 'uT'
    assert float(status.values['field']) == pytest.approx(50.0, rel=0.01)
    assert calibrator.fits_accepted > 0
    assert calibrator.samples_seen == 3000


def test_time_since_accept_counts_on_across_a_jump_back():
    # The stamps went 1000 s back: the fit is as old as before, not -990 s old.
    calibrator, _, t, rng = _converged_mag()
    age = float(calibrator.status(t).values['time_since_accept'])
    calibrator.add_sample(t - 1000.0, _stream(rng, 1)[0])
    status = calibrator.status(t - 1000.0 + 1.0)
    assert float(status.values['time_since_accept']) == pytest.approx(age + 1.0, abs=0.05)


def test_collecting_says_how_far_and_where_to_turn():
    rng = np.random.default_rng(1)
    calibrator = OnlineCalibrator(CalibratorConfig.default('mag'))
    t = _feed(calibrator, _stream(rng, 400, synthetic.wrist_directions(400, rng, 10.0)), 0.0)
    assert calibrator.state == 'collecting'
    assert calibrator.estimate.model == 'identity'
    status = calibrator.status(t)
    assert status.level == 'WARN'
    assert status.message.startswith('collecting:')
    assert '% coverage' in status.message and 'rotate about' in status.message
    assert np.allclose(calibrator.apply([1.0, 2.0, 3.0]), [1.0, 2.0, 3.0])


def test_collecting_with_samples_enough_says_how_much_coverage_is_missing():
    # The wrist: plenty of samples, too narrow a cap. "659/50 samples" read as if samples
    # were missing; the coverage a fit needs is.
    rng = np.random.default_rng(1)
    calibrator = OnlineCalibrator(CalibratorConfig.default('mag'))
    t = _feed(calibrator, _stream(rng, 400, synthetic.wrist_directions(400, rng, 10.0)), 0.0)
    assert calibrator.state == 'collecting'
    message = calibrator.status(t).message
    assert 'of the 10% a fit needs' in message and '/' not in message
    assert 'rotate about' in message


def test_an_accelerometer_that_never_stands_still_asks_for_rest_not_motion():
    # A wrist that never stops: every sample is refused as moving, and "0/20 samples,
    # move the sensor" sent the user the wrong way.
    rng = np.random.default_rng(2)
    calibrator = OnlineCalibrator(CalibratorConfig.default('accel'))
    for index in range(300):
        accel = np.array([0.0, 0.0, 9.81]) + rng.normal(scale=2.0, size=3)
        calibrator.add_sample(0.01 * index, accel, gyro=rng.normal(scale=1.0, size=3))
        calibrator.update(0.01 * index)
    message = calibrator.status(3.0).message
    assert message.startswith('collecting: 0/20 still samples (')
    assert 'taken while moving), hold the sensor still' in message
    assert 'move the sensor' not in message


def test_a_band_names_only_the_axis_left_open():
    # The demo's band fit: x and y offsets shrank their prior little but are known to 2 uT
    # (4 % of the field), z is held by its prior (27 uT); the shape terms all involve z.
    estimate = CalibrationEstimate(
        sensor='mag', model='full', offset=OFFSET, matrix=np.eye(3), field=49.5e-6,
        offset_stddev=np.array([1.9e-6, 1.7e-6, 27e-6]),
        extra={'band': True, 'poorly_observed': ['offset x', 'offset y', 'offset z',
                                                 'yy-zz gain', 'xz coupling',
                                                 'yz coupling']})
    assert _poorly_observed_axes(estimate) == 'z'
    # Offsets alone, none known: all of them.
    loose = replace(estimate, offset_stddev=np.full(3, 30e-6),
                    extra={'poorly_observed': ['offset x', 'offset y']})
    assert _poorly_observed_axes(loose) == 'x, y'
    # A hand-edited file: what is not a parameter name is skipped, never raised.
    for edited in (['offset w', '', 'offset', 7, 'xz coupling'], 'offset z', None, 3):
        assert _poorly_observed_axes(replace(estimate, extra={'poorly_observed': edited})) \
            in ('', 'x, z')


def test_status_coverage_follows_the_window_and_the_centre():
    # status() caches the window coverage; it must still be what the window shows now.
    def expected(calibrator):
        samples = calibrator.window_samples
        estimate = calibrator.estimate
        if estimate.model == 'identity':
            directions = samples - algebraic_sphere(samples)[0]
        else:
            directions = estimate.apply(samples)
        return f'{coverage_fraction(directions):.3f}', rotation_hint(directions)

    rng = np.random.default_rng(5)
    calibrator = OnlineCalibrator(CalibratorConfig.default('mag'))
    t = _feed(calibrator, _stream(rng, 400, synthetic.wrist_directions(400, rng, 10.0)), 0.0)
    first = calibrator.status(t)
    coverage, hint = expected(calibrator)
    assert calibrator.state == 'collecting' and hint
    assert first.values['window_coverage'] == coverage and first.message.endswith(hint)
    assert calibrator.status(t + 1.0).values['window_coverage'] == coverage
    # The same calibration throughout (no refits), the window growing: formed again.
    calibrator = OnlineCalibrator(CalibratorConfig.default('mag'))
    calibrator.load(CalibrationEstimate(sensor='mag', model='offset', offset=OFFSET,
                                        matrix=np.eye(3), field=FIELD))
    coverages = []
    for index, sample in enumerate(np.vstack([
            _stream(rng, 400, synthetic.wrist_directions(400, rng, 10.0)),
            _stream(rng, 1000)])):
        calibrator.add_sample(0.01 * index, sample)
        if index in (399, 1399):
            coverages.append(calibrator.status(0.01 * index).values['window_coverage'])
            assert coverages[-1] == expected(calibrator)[0]
    assert float(coverages[1]) > float(coverages[0])
    # A new calibration recentres the same window: formed again.
    shifted = replace(calibrator.estimate, offset=OFFSET + 0.8 * FIELD)
    calibrator.load(shifted)
    moved = calibrator.status(20.0).values['window_coverage']
    assert moved == expected(calibrator)[0] and moved != coverages[1]


def test_disturbance_burst_is_flagged_and_kept_out():
    calibrator, _, t, rng = _converged_mag(2)
    before = calibrator.estimate
    burst = _stream(rng, 300) + np.array([30e-6, 0.0, 0.0])
    states = []
    for index, sample in enumerate(burst):
        now = t + (index + 1) / RATE
        calibrator.add_sample(now, sample)
        calibrator.update(now)
        states.append(calibrator.state)
    assert states[-1] == 'disturbed'
    status = calibrator.status(now)
    assert status.level == 'WARN'
    assert status.message.startswith('disturbed: field')
    assert 'uT vs 50 expected' in status.message
    assert np.allclose(calibrator.estimate.offset, before.offset, atol=0.05e-6)
    assert calibrator.samples_disturbed > 150
    _feed(calibrator, _stream(rng, 500), now + 0.01)
    assert calibrator.state == 'converged'
    assert np.allclose(calibrator.estimate.offset, OFFSET, atol=0.1e-6)


def test_bias_step_is_relearned_after_the_documented_time():
    calibrator, _, t, rng = _converged_mag(3)
    step = np.array([15e-6, 0.0, 0.0])
    accepted = []
    _feed(calibrator, _stream(rng, 4000, offset=OFFSET + step), t + 0.01, accepted)
    relearned = [a for a in accepted
                 if abs(calibrator.estimate.offset[0] - (OFFSET + step)[0]) < 0.5e-6]
    assert relearned
    assert calibrator.state == 'converged'
    assert np.allclose(calibrator.estimate.offset, OFFSET + step, atol=0.3e-6)
    # The step is taken over once the disturbance lasted relearn_after_s (20 s).
    first_good = min(a for a in accepted if a > t + calibrator.config.relearn_after_s - 1.0)
    assert first_good - t <= calibrator.config.relearn_after_s + 3.0


def test_rejected_fit_is_never_applied():
    calibrator, _, t, rng = _converged_mag(4)
    good = calibrator.estimate
    noisy = synthetic.make_samples(synthetic.full_sphere_directions(3000, rng), OFFSET,
                                   np.eye(3), FIELD, 0.06 * FIELD, rng).raw
    strict = OnlineCalibrator(replace(calibrator.config, disturbance_tolerance=0.9), good)
    _feed(strict, noisy, t)
    assert strict.fits_rejected > 0
    assert strict.candidate is not None and not strict.candidate.accepted
    assert strict.estimate is good
    assert strict.state == 'rejected'
    status = strict.status(t + 30.0)
    assert status.level == 'WARN'
    assert status.message.startswith('rejected: residual')
    assert 'keeping' in status.message
    # With nothing applied yet it is a sensor not calibrated yet, as one collecting is: a
    # WARN, where an ERROR showed for 10-20 s of a healthy start.
    fresh = OnlineCalibrator(replace(calibrator.config, disturbance_tolerance=0.9))
    _feed(fresh, noisy, t)
    assert fresh.state == 'rejected' and fresh.estimate.model == 'identity'
    status = fresh.status(t + 30.0)
    assert status.level == 'WARN' and status.message.endswith('no calibration applied')


def test_non_finite_samples_are_counted_and_refused():
    calibrator = OnlineCalibrator(CalibratorConfig.default('mag'))
    assert calibrator.add_sample(0.0, [np.nan, 1.0, 2.0]) is False
    assert calibrator.add_sample(0.01, [np.inf, 1.0, 2.0]) is False
    assert calibrator.add_sample(0.02, [1e-5, 2e-5, 3e-5]) is True
    assert calibrator.samples_rejected_nonfinite == 2
    assert calibrator.samples_seen == 3
    # Once 3D, a planar sample does not fit the window.
    assert calibrator.add_sample(0.03, [1e-5, 2e-5, np.nan]) is False
    with pytest.raises(ValueError):
        calibrator.add_sample(0.04, [1.0, 2.0, 3.0, 4.0])


def test_planar_compass_keeps_nan_z():
    rng = np.random.default_rng(6)
    offset = np.array([8e-6, -3e-6])
    planar = synthetic.make_samples(synthetic.planar_directions(2000, rng), offset, np.eye(2),
                                    20e-6, 0.1e-6, rng).raw
    samples = np.column_stack([planar, np.full(len(planar), np.nan)])
    config = replace(CalibratorConfig.default('mag'), min_coverage=0.5)
    calibrator = OnlineCalibrator(config)
    t = _feed(calibrator, samples, 0.0)
    assert calibrator.state == 'converged'
    assert calibrator.estimate.planar
    assert np.allclose(calibrator.estimate.offset, offset, atol=0.05e-6)
    calibrated = calibrator.apply(samples[:5])
    assert np.all(np.isnan(calibrated[:, 2]))
    assert np.allclose(np.linalg.norm(calibrated[:, :2], axis=1), 20e-6, rtol=0.03)
    covariance = calibrator.calibrated_covariance(np.diag([1e-14, 1e-14, 5e-14]))
    assert covariance.shape == (3, 3)
    assert covariance[2, 2] == 5e-14
    assert calibrator.status(t).level == 'OK'


def test_window_stays_diverse_when_the_sensor_does_not_move():
    calibrator = OnlineCalibrator(CalibratorConfig.default('mag'))
    rng = np.random.default_rng(7)
    still = _stream(rng, 5000, np.tile([[0.0, 0.6, -0.8]], (5000, 1)))
    _feed(calibrator, still, 0.0)
    assert len(calibrator.window_samples) < 80
    assert calibrator.state == 'collecting'


def test_accelerometer_learns_only_while_still():
    rng = np.random.default_rng(8)
    gravity = 9.80665
    offset = np.array([0.3, -0.2, 0.15])
    calibrator = OnlineCalibrator(CalibratorConfig.default('accel'))
    poses = synthetic.full_sphere_directions(14, rng)
    t = 0.0
    for pose in poses:
        for _ in range(300):  # 3 s still
            raw = offset + gravity * pose + rng.normal(scale=0.02, size=3)
            calibrator.add_sample(t, raw, gyro=rng.normal(scale=0.005, size=3))
            calibrator.update(t)
            t += 0.01
        for _ in range(100):  # 1 s of shaking to the next pose
            raw = offset + gravity * pose + rng.normal(scale=3.0, size=3)
            calibrator.add_sample(t, raw, gyro=rng.normal(scale=1.0, size=3))
            calibrator.update(t)
            t += 0.01
    assert calibrator.samples_rejected_motion >= 14 * 100
    estimate = calibrator.estimate
    assert estimate.accepted and estimate.model != 'identity'
    assert estimate.field == gravity
    assert np.allclose(estimate.offset, offset, atol=0.03)
    assert 'samples_rejected_motion' in calibrator.status(t).values


def test_freeze_reset_load_and_covariance():
    calibrator, _, t, rng = _converged_mag(9)
    good = calibrator.estimate
    calibrator.freeze(True)
    assert calibrator.state == 'frozen'
    accepted = calibrator.fits_accepted
    _feed(calibrator, _stream(rng, 300, offset=OFFSET * 2), t)
    assert calibrator.fits_accepted == accepted
    assert calibrator.estimate is good
    assert calibrator.status(t).message.startswith('frozen')
    calibrator.freeze(False)
    raw_cov = np.eye(3) * 1e-14
    covariance = calibrator.calibrated_covariance(raw_cov)
    matrix = good.matrix
    expected = matrix @ (raw_cov + good.covariance) @ matrix.T
    assert np.allclose(covariance, expected)
    calibrator.reset()
    assert calibrator.estimate.model == 'identity'
    assert calibrator.state == 'collecting'
    assert np.allclose(calibrator.calibrated_covariance(raw_cov), raw_cov)
    calibrator.load(good)
    assert calibrator.estimate is good
    assert calibrator.state == 'converged'
    with pytest.raises(ValueError):
        calibrator.load(CalibrationEstimate.identity('accel'))
    rejected = CalibrationEstimate(sensor='mag', model='sphere', offset=np.zeros(3),
                                   matrix=np.eye(3), field=1.0, status='rejected')
    with pytest.raises(ValueError):
        calibrator.load(rejected)


def test_refits_are_deterministic():
    first, _, _, _ = _converged_mag(10)
    second, _, _, _ = _converged_mag(10)
    assert np.array_equal(first.estimate.offset, second.estimate.offset)
    assert np.array_equal(first.estimate.matrix, second.estimate.matrix)


def test_config_defaults_and_validation():
    for sensor in ('accel', 'mag', 'gyro'):
        config = CalibratorConfig.default(sensor).validate()
        assert config.sensor == sensor
    assert CalibratorConfig.default('accel').known_field == pytest.approx(9.80665)
    assert isinstance(make_calibrator(CalibratorConfig.default('gyro')), GyroCalibrator)
    assert isinstance(make_calibrator(CalibratorConfig.default('mag')), OnlineCalibrator)
    with pytest.raises(ValueError):
        CalibratorConfig.default('baro')
    bad = [{'window_size': 5}, {'refit_period_s': 0.0}, {'min_coverage': 1.5},
           {'model': 'torus'}, {'model': 'offset'}, {'disturbance_tolerance': 0.0},
           {'min_samples': 5000}, {'known_field': float('nan')}]
    for change in bad:
        with pytest.raises(ValueError):
            replace(CalibratorConfig.default('mag'), **change).validate()
    with pytest.raises(ValueError):
        OnlineCalibrator(CalibratorConfig.default('gyro'))


def test_a_fit_to_a_cap_is_bias_corrected_only_when_asked():
    # Fitted to its optimum an ellipsoid on a cap has no bias to correct (session 22), so
    # the node does not pay for the bootstrap by default; asked to, it still applies it.
    rng = np.random.default_rng(5)
    matrix = synthetic.soft_iron_matrix(rng, 0.03)
    samples = _stream(rng, 3000, directions=synthetic.wrist_directions(3000, rng, 45.0),
                      matrix=matrix)
    applied = {}
    for correct in (True, False):
        config = replace(CalibratorConfig.default('mag'), bias_correction=correct)
        calibrator = OnlineCalibrator(config)
        _feed(calibrator, samples, 0.0)
        applied[correct] = calibrator.estimate
    assert not CalibratorConfig.default('mag').bias_correction
    assert applied[True].model == applied[False].model == 'full'
    assert 'bias_correction' in applied[True].extra
    assert 'bias_correction' not in applied[False].extra
    for estimate in applied.values():
        assert np.all(np.abs(estimate.offset - OFFSET) < 3.0 * estimate.offset_stddev)


def _accelerometer_on_poses(poses, seed, gain_sigma=0.015):
    """Feed a hand-held accelerometer with a small gain / cross-axis error, 5 s a pose."""
    rng = np.random.default_rng(seed)
    gravity = 9.80665
    offset = np.array([-0.4, 0.05, 0.01])
    matrix = np.eye(3) + rng.normal(scale=gain_sigma, size=(3, 3))
    matrix = 0.5 * (matrix + matrix.T)
    calibrator = OnlineCalibrator(CalibratorConfig.default('accel'))
    t = 0.0
    for pose in poses:
        pose = np.asarray(pose, dtype=float) / np.linalg.norm(pose)
        for step in range(500):
            # The hand wobbles by a degree or two: enough distinct samples for the window.
            direction = pose + 0.01 * np.sin(0.03 * step + np.array([0.0, 2.0, 4.0]))
            direction /= np.linalg.norm(direction)
            raw = offset + np.linalg.solve(matrix, gravity * direction) \
                + rng.normal(scale=0.015, size=3)
            calibrator.add_sample(t, raw, gyro=rng.normal(scale=0.002, size=3))
            calibrator.update(t)
            t += 0.01
        for _ in range(50):  # turned to the next pose
            calibrator.add_sample(t, raw + rng.normal(scale=3.0, size=3),
                                  gyro=rng.normal(scale=1.0, size=3))
            t += 0.01
    return calibrator, offset, t


# Face up, on its side, tilted: none of them has much of y, as on the magnetic-disturbance
# bag, where an offset-only fit to such poses was applied 1.4 m/s^2 off.
_FEW_POSES = ([0.0, 0.0, 1.0], [-0.97, 0.2, 0.15], [0.56, -0.04, 0.83])


@pytest.mark.parametrize('seed', range(4))
def test_an_accelerometer_on_a_few_poses_applies_no_offset_beyond_its_sigma(seed):
    calibrator, offset, t = _accelerometer_on_poses(_FEW_POSES, seed)
    # The three poses together do not fix y: that fit is refused, not applied.
    candidate = calibrator.candidate
    assert candidate.extra['gate'] == 'max_offset_stddev'
    assert candidate.reason.startswith('offset not fixed yet: 1-sigma y')
    status = calibrator.status(t)
    assert status.level == 'WARN' and 'offset not fixed yet' in status.message
    # What a single wobbling pose gave on the way may be applied: within its 1-sigma,
    # and that 1-sigma within the gate.
    estimate = calibrator.estimate
    if estimate.model != 'identity':
        assert np.all(np.abs(estimate.offset - offset) < 2.5 * estimate.offset_stddev)
        assert np.max(estimate.offset_stddev) <= 0.05 * 9.80665


def test_an_accelerometer_on_six_poses_is_applied_within_its_sigma():
    poses = ([0, 0, 1], [0, 0, -1], [1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0])
    calibrator, offset, _ = _accelerometer_on_poses(poses, 3)
    estimate = calibrator.estimate
    assert estimate.accepted and estimate.model != 'identity'
    error = np.abs(estimate.offset - offset)
    assert np.all(error < 0.05)
    assert np.all(error < 3.0 * estimate.offset_stddev)


def test_one_spike_in_the_window_does_not_hold_the_first_fit_back():
    # Found in review (session 21): a 30-field spike at sample 150 of a board tumbling
    # over the whole sphere held the first accepted fit back from 3.5 s to 17.5 s (until it
    # left the window), saying "coverage 2 % < 10 %" and "the samples lie in one plane".
    field, offset = 50e-6, np.array([20e-6, -10e-6, 30e-6])

    def first_accept(spike):
        rng = np.random.default_rng(0)
        directions = synthetic.tumbling_directions(1500, rng)
        raw = synthetic.make_samples(directions, offset, np.eye(3), field, 0.005 * field,
                                     rng).raw
        if spike:
            raw[150] = offset + 30.0 * field * np.array([0.6, 0.0, 0.8])
        calibrator = make_calibrator(CalibratorConfig.default('mag'))
        for k, sample in enumerate(raw):
            calibrator.add_sample(0.01 * k, sample)
            if calibrator.update(0.01 * k):
                return 0.01 * k, calibrator.estimate
        return None, calibrator.estimate

    clean_t, clean = first_accept(False)
    spiked_t, spiked = first_accept(True)
    assert spiked_t is not None and spiked_t <= clean_t + 1.0
    # The first fit is an early one (a band fit, 0.07 fields off on both): the spike
    # changes it by nothing that matters beside its 1-sigma.
    assert np.linalg.norm(spiked.offset - clean.offset) < 0.1 * np.max(clean.offset_stddev)
