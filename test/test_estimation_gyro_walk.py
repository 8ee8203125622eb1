"""Gyro bias on simulated hip walks: accepted at the first stand, bounded, honest sigma."""
from calib3d_ros.estimation.calibrator_config import CalibratorConfig
from calib3d_ros.estimation.gyro_calibration import GyroCalibrator
from calib3d_ros.estimation.static_detector import StaticDetector
from calib3d_ros.simulation.scenarios import simulate_scenario
import numpy as np
import pytest

DEG = np.pi / 180.0


def _true_bias(recording, index):
    truth = recording.true_calibration['gyro']
    drift = np.asarray(truth.extra['offset_per_kelvin'])
    return truth.offset + drift * (recording.temperature_c[index]
                                   - truth.extra['reference_temperature_c'])


def _walk(name, seed, duration_s, start_s=0.0):
    """Feed the raw gyro with the raw accel and mag (no other calibrator has accepted)."""
    recording = simulate_scenario(name, seed, duration_s=duration_s)
    calibrator = GyroCalibrator(CalibratorConfig.default('gyro'))
    mag_index = np.searchsorted(recording.mag_t, recording.imu_t, side='right') - 1
    first_accept = None
    for index, t in enumerate(recording.imu_t):
        if t < start_s:
            continue
        mag = recording.mag[mag_index[index]] if mag_index[index] >= 0 else None
        calibrator.add_sample(t, recording.gyro[index], accel_calibrated=recording.accel[index],
                              mag_calibrated=mag)
        if calibrator.update(t) and first_accept is None:
            first_accept = t
    return recording, calibrator, first_accept


@pytest.mark.parametrize('name, seed', [('hip_walk_loop', 1), ('hip_out_and_back', 2),
                                        ('hip_open_path', 3)])
def test_hip_walk_bias_accepted_and_bounded(name, seed):
    recording, calibrator, first_accept = _walk(name, seed, 66.0)
    estimate = calibrator.estimate
    assert first_accept is not None and first_accept < 30.0
    assert calibrator.state == 'converged'
    assert estimate.reason.startswith('bias from rest and magnetometer motion, scale kept')
    error = np.abs(estimate.offset - _true_bias(recording, -1)) / DEG
    assert np.all(error[:2] < 0.1) and error[2] < 0.08
    # The raw bias is ~1-4 deg/s: applying the estimate must remove nearly all of it.
    assert np.linalg.norm(_true_bias(recording, -1)) / DEG > 0.5
    assert np.all(estimate.offset_stddev / DEG < 0.08)
    assert np.all(error < 4.0 * estimate.offset_stddev / DEG)
    status = calibrator.status(recording.imu_t[-1])
    assert status.level == 'OK'


def test_walk_without_any_rest_takes_the_bias_from_the_magnetometer():
    # Start after the lead-in stand and the calibration gesture's closing stand: the walk
    # is all the calibrator sees (raw mag, hard iron unknown). The bias comes from the
    # field turning with the body.
    recording, calibrator, first_accept = _walk('hip_walk_loop', 3, 73.0, start_s=16.5)
    estimate = calibrator.estimate
    assert first_accept is not None and first_accept < 68.0
    assert estimate.reason.startswith('bias from magnetometer motion, scale kept')
    error = np.abs(estimate.offset - _true_bias(recording, -1))
    assert np.all(error < 4.0 * estimate.offset_stddev)
    assert np.all(error / DEG < 0.3)


def _still_gyro(rng, seconds, noise, sway=0.0):
    t = np.arange(int(seconds * 100)) * 0.01
    rate = rng.normal(scale=noise, size=(t.size, 3))
    rate += sway * np.column_stack([np.sin(2.0 * np.pi * 0.3 * t + phase)
                                    for phase in (0.0, 1.0, 2.0)])
    return t, rate


@pytest.mark.parametrize('noise, sway', [(0.009, 0.0), (0.03, 0.0), (0.009, 0.01)])
def test_rest_threshold_follows_the_gyro_noise(noise, sway):
    rng = np.random.default_rng(7)
    detector = StaticDetector(accel_std=0.2, gyro_std=0.1, window_s=0.2,
                              min_duration_s=0.3, noise_ratio=2.5)
    t, rate = _still_gyro(rng, 10.0, noise, sway)
    still = [detector.update(ti, None, value) for ti, value in zip(t, rate)]
    assert np.mean(still[200:]) > 0.9
    walking = np.column_stack([0.6 * np.sin(2.0 * np.pi * 1.8 * t), 0.3 * np.cos(
        2.0 * np.pi * 0.9 * t), 0.4 * np.sin(2.0 * np.pi * 1.8 * t + 1.0)]) + rate
    walk = [detector.update(10.0 + ti, None, value) for ti, value in zip(t, walking)]
    assert not any(walk[50:])


def test_noise_ratio_is_validated():
    with pytest.raises(ValueError, match='noise_ratio'):
        StaticDetector(noise_ratio=0.5)


def test_switch_from_raw_to_calibrated_mag_mid_walk_keeps_the_bias():
    # The node passes the raw field until the mag calibrator accepts, then the calibrated
    # one: the hard iron vanishes from one reading to the next.
    recording = simulate_scenario('hip_open_path', 2, duration_s=83.0)
    truth = recording.true_calibration
    calibrated = truth['mag'].apply(recording.mag)
    calibrator = GyroCalibrator(CalibratorConfig.default('gyro'))
    mag_index = np.searchsorted(recording.mag_t, recording.imu_t, side='right') - 1
    for index, t in enumerate(recording.imu_t):
        source = recording.mag if t < 48.0 else calibrated
        mag = source[mag_index[index]] if mag_index[index] >= 0 else None
        calibrator.add_sample(t, recording.gyro[index], accel_calibrated=recording.accel[index],
                              mag_calibrated=mag)
        calibrator.update(t)
    estimate = calibrator.estimate
    error = np.abs(estimate.offset - _true_bias(recording, -1))
    assert np.all(error < 4.0 * estimate.offset_stddev)
    assert np.all(error / DEG < 0.1)
