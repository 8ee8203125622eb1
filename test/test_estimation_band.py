"""Walking-band magnetometer calibration: acceptance on hip walks, heading error, honesty."""
from calib3d_ros.estimation import synthetic_samples as synthetic
from calib3d_ros.estimation.ellipsoid_fit import fit_calibration, FitPrior
from calib3d_ros.estimation.online_calibrator import CalibratorConfig, make_calibrator
from calib3d_ros.simulation.scenarios import simulate_scenario
import numpy as np
import pytest
from scipy.spatial.transform import Slerp

FIELD = 49.5e-6


def _heading_errors_deg(recording, estimate):
    """Return |heading error| (deg) a calibration causes over the second half of a walk."""
    truth = recording.truth
    times = np.clip(recording.mag_t, truth.t[0], truth.t[-1])
    rotation = Slerp(truth.t, truth.rotation)(times)
    fitted = rotation.apply(estimate.apply(recording.mag))
    true = rotation.apply(recording.true_calibration['mag'].apply(recording.mag))
    difference = np.arctan2(fitted[:, 1], fitted[:, 0]) - np.arctan2(true[:, 1], true[:, 0])
    errors = np.abs(np.degrees(np.angle(np.exp(1j * difference))))
    second_half = times >= times[0] + 0.5 * (times[-1] - times[0])
    return errors[second_half]


@pytest.mark.parametrize('name, seed', [('hip_walk_loop', 2), ('hip_walk_loop', 5)])
def test_hip_walk_is_calibrated_with_a_bounded_heading_error(name, seed):
    recording = simulate_scenario(name, seed)
    calibrator = make_calibrator(CalibratorConfig.default('mag'))
    first_accept = None
    for t, sample in zip(recording.mag_t, recording.mag):
        calibrator.add_sample(t, sample)
        if calibrator.update(t) and first_accept is None:
            first_accept = t - recording.mag_t[0]
    assert first_accept is not None and first_accept < 40.0
    assert calibrator.state == 'converged'
    estimate = calibrator.estimate
    assert estimate.extra.get('band')
    assert 'z poorly observed' in calibrator.status(recording.mag_t[-1]).message
    uncalibrated = _heading_errors_deg(recording, type(estimate).identity('mag'))
    errors = _heading_errors_deg(recording, estimate)
    # The z couplings a band cannot observe (~1.4 % each) cost ~2 deg: the bound says so.
    assert np.median(errors) < 3.0 < np.median(uncalibrated)
    assert np.percentile(errors, 95) < 5.0


@pytest.mark.parametrize('name, seed', [('hip_walk_loop', 5), ('hip_out_and_back', 3)])
def test_band_reports_what_it_does_not_know_about_the_offset_along_the_ring_axis(name, seed):
    # A fresh board's walk: the fit holds the offset along the ring's axis at its prior to
    # stay put between refits, but that prior is no knowledge of the board's hard iron, and
    # the reported 1-sigma must say so (it claimed 1-2 uT with the truth 15-25 uT away).
    recording = simulate_scenario(name, seed)
    calibrator = make_calibrator(CalibratorConfig.default('mag'))
    nearest = np.clip(np.searchsorted(recording.imu_t, recording.mag_t), 0,
                      recording.imu_t.size - 1)
    for t, sample, up in zip(recording.mag_t, recording.mag, recording.accel[nearest]):
        calibrator.add_sample(t, sample, up=up)
        calibrator.update(t)
    estimate = calibrator.estimate
    assert estimate.extra.get('band')
    error = estimate.offset - recording.true_calibration['mag'].offset
    axis_sigma = estimate.extra['axis_offset_stddev']
    assert axis_sigma > 10e-6
    normalised = error / estimate.offset_stddev
    assert np.all(np.abs(normalised) < 3.0), normalised


def test_band_offset_sigma_is_honest_on_the_observed_components():
    ratios = []
    for seed in range(12):
        rng = np.random.default_rng(seed)
        offset = rng.normal(scale=15e-6, size=3)
        matrix = synthetic.soft_iron_matrix(rng, 0.05)
        directions = synthetic.walking_directions(1500, rng, tilt_deg=4.0)
        raw = synthetic.make_samples(directions, offset, matrix, FIELD, 0.005 * FIELD,
                                     rng).raw
        # The prior's shape is off the truth by its own stated 1-sigma (2 %), as a matrix
        # from an earlier calibration would be: the reported sigma must include that.
        coupling = rng.normal(scale=0.02, size=(3, 3))
        reference = matrix + 0.5 * (coupling + coupling.T)
        estimate = fit_calibration(raw, 'mag', model='full',
                                   prior=FitPrior(matrix=reference, shape_sigma=0.02,
                                                  offset_sigma=0.1 * FIELD))
        assert estimate.accepted, estimate.reason
        assert 'offset x' not in estimate.extra['poorly_observed']
        ratios.extend((estimate.offset[:2] - offset[:2]) / estimate.offset_stddev[:2])
    rms = float(np.sqrt(np.mean(np.square(ratios))))
    assert 0.7 < rms < 1.5


def test_small_cap_leaves_the_shape_at_the_prior_and_says_so():
    rng = np.random.default_rng(3)
    directions = synthetic.wrist_directions(800, rng, 10.0)
    raw = synthetic.make_samples(directions, [10e-6, 0.0, 5e-6], np.eye(3), FIELD,
                                 0.005 * FIELD, rng).raw
    estimate = fit_calibration(raw, 'mag', prior=FitPrior())
    assert estimate.extra['prior']
    assert {'xz coupling', 'yz coupling'} <= set(estimate.extra['poorly_observed'])
    assert estimate.reason.startswith('poorly observed')


def test_a_loaded_band_calibration_keeps_what_the_ring_cannot_see():
    # The calibration session's band fit, loaded at the next start (the calibration file):
    # the refits of the first turns must keep its offset along the ring axis and its field,
    # which the ring cannot observe (before: the field swung by 50 %, the z offset 34 uT).
    recording = simulate_scenario('hip_walk_loop', 1, duration_s=60.0)
    session = make_calibrator(CalibratorConfig.default('mag'))
    for t, sample in zip(recording.mag_t, recording.mag):
        session.add_sample(t, sample)
        session.update(t)
    loaded = session.estimate
    assert loaded.extra.get('band')
    calibrator = make_calibrator(CalibratorConfig.default('mag'), loaded)
    accepted = []
    for t, sample in zip(recording.mag_t, recording.mag):
        if t > 30.0:
            break
        calibrator.add_sample(t, sample)
        if calibrator.update(t):
            accepted.append(calibrator.estimate)
    assert len(accepted) >= 3
    fields = np.array([estimate.field for estimate in accepted])
    offsets = np.array([estimate.offset for estimate in accepted])
    assert np.max(np.abs(fields / loaded.field - 1.0)) < 0.04
    # Within 1.2 uT of the loaded offset (its 1-sigma along the ring axis: 27 uT). Since the
    # fit's exact Jacobian (session 22) the refits move up to 1.1 uT along that axis, all
    # toward the truth (4.4 -> 3.3 uT off), where they moved 0.1 uT before.
    assert np.max(np.abs(offsets - loaded.offset)) < 1.2e-6
