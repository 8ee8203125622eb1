"""Gyro calibration: bias at rest, bias and scale from world-fixed vectors in motion."""
from dataclasses import replace
import math

from calib3d_ros.estimation.calibration_model import CalibrationEstimate
from calib3d_ros.estimation.online_calibrator import CalibratorConfig, GyroCalibrator
from calib3d_ros.estimation.synthetic_samples import EARTH_FIELD_DIRECTION
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

BIAS = np.array([0.02, -0.015, 0.01])
SCALE = np.array([1.03, 0.98, 1.01])
DT = 0.01


def _motion(duration, rest_s, seed):
    """Return times, raw gyro, calibrated accel and mag of a smoothly tumbling sensor."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(duration / DT)) * DT
    omega = np.column_stack([
        1.2 * np.sin(0.7 * t + 0.3) + 0.5 * np.sin(2.3 * t),
        1.0 * np.sin(0.5 * t + 1.0) + 0.4 * np.sin(1.7 * t + 2.0),
        0.9 * np.sin(0.3 * t + 2.0) + 0.6 * np.sin(1.1 * t)])
    omega[t < rest_s] = 0.0
    steps = Rotation.from_rotvec(omega * DT)
    orientations = [Rotation.identity()]
    for step in steps[:-1]:
        orientations.append(orientations[-1] * step)
    body_from_world = Rotation.concatenate(orientations).inv()
    mag = body_from_world.apply(EARTH_FIELD_DIRECTION * 50e-6)
    mag += rng.normal(scale=0.25e-6, size=mag.shape)
    accel = body_from_world.apply([0.0, 0.0, 9.81]) + rng.normal(scale=0.05, size=mag.shape)
    gyro = omega / SCALE + BIAS + rng.normal(scale=0.005, size=mag.shape)
    return t, gyro, accel, mag


def _run(t, gyro, accel, mag):
    calibrator = GyroCalibrator(CalibratorConfig.default('gyro'))
    for index in range(len(t)):
        calibrator.add_sample(t[index], gyro[index],
                              accel_calibrated=None if accel is None else accel[index],
                              mag_calibrated=None if mag is None else mag[index])
        calibrator.update(t[index])
    return calibrator


def test_bias_from_rest():
    t, gyro, accel, mag = _motion(8.0, 8.0, 0)
    calibrator = _run(t, gyro, accel, mag)
    estimate = calibrator.estimate
    assert calibrator.state == 'converged'
    assert estimate.model == 'gyro'
    assert np.all(np.abs(estimate.offset - BIAS) < 4 * estimate.offset_stddev)
    assert np.all(estimate.offset_stddev < 1e-3)
    assert np.allclose(estimate.matrix, np.eye(3))
    assert estimate.reason.startswith('bias from rest, scale kept')
    assert np.allclose(calibrator.apply(BIAS), 0.0, atol=4e-4)


def test_bias_and_scale_from_motion_and_rest():
    t, gyro, accel, mag = _motion(90.0, 5.0, 1)
    calibrator = _run(t, gyro, accel, mag)
    estimate = calibrator.estimate
    scale_stddev = np.array(estimate.extra['scale_stddev'])
    assert 'scale' in estimate.reason
    assert np.all(np.abs(np.diag(estimate.matrix) - SCALE) < 4 * scale_stddev)
    assert np.all(scale_stddev < 0.005)
    # The rate covariance then carries the estimated scale's 1-sigma, not the tolerance.
    np.testing.assert_allclose(calibrator.rate_error_variances()[:3], scale_stddev ** 2)
    assert np.all(np.abs(estimate.offset - BIAS) < 4 * estimate.offset_stddev)
    status = calibrator.status(t[-1])
    assert status.level == 'OK' and status.message.startswith('converged')


def test_motion_alone_with_the_magnetometer():
    t, gyro, _, mag = _motion(90.0, 0.0, 2)
    calibrator = _run(t, gyro, None, mag)
    estimate = calibrator.estimate
    assert estimate.reason == 'bias and scale from motion'
    assert np.all(np.abs(estimate.offset - BIAS) < 4 * estimate.offset_stddev + 1e-4)
    assert np.all(np.abs(np.diag(estimate.matrix) - SCALE) < 0.012)


def test_collecting_rejects_and_controls():
    calibrator = GyroCalibrator(CalibratorConfig.default('gyro'))
    assert calibrator.state == 'collecting'
    assert calibrator.status(0.0).level == 'WARN'
    assert calibrator.add_sample(0.0, [np.nan, 0.0, 0.0]) is False
    assert calibrator.samples_rejected_nonfinite == 1
    assert np.allclose(calibrator.apply([0.1, 0.2, 0.3]), [0.1, 0.2, 0.3])
    known = CalibrationEstimate(sensor='gyro', model='gyro', offset=BIAS, matrix=np.eye(3),
                                field=0.0, offset_stddev=np.full(3, 1e-3))
    calibrator.load(known)
    assert calibrator.state == 'converged'
    covariance = calibrator.calibrated_covariance(np.eye(3) * 1e-4)
    assert np.allclose(covariance, np.eye(3) * (1e-4 + 1e-6))
    calibrator.freeze(True)
    assert calibrator.state == 'frozen'
    calibrator.reset()
    assert calibrator.estimate.model == 'identity'
    with pytest.raises(ValueError):
        calibrator.load(CalibrationEstimate.identity('mag'))
    with pytest.raises(ValueError):
        GyroCalibrator(CalibratorConfig.default('mag'))


def test_too_little_motion_and_no_rest_is_collecting_not_an_error():
    # A wrist that never rests and has turned for a few seconds only: nothing is wrong with
    # the data, there is not enough of it. The status is WARN with what is missing.
    t, gyro, _, mag = _motion(6.0, 0.0, 3)
    calibrator = _run(t, gyro, None, mag)
    assert calibrator.estimate.model == 'identity'
    assert calibrator.candidate is not None and not calibrator.candidate.accepted
    assert calibrator.state == 'collecting'
    status = calibrator.status(t[-1])
    assert status.level == 'WARN'
    assert status.message.startswith('collecting: 0.0 s at rest')
    assert 'motion does not determine the scale yet' in status.message


HIP_FIELD = 49.5e-6 * np.array([np.cos(np.radians(68.0)), 0.0, -np.sin(np.radians(68.0))])
HIP_BIAS = np.array([0.02, -0.03, 0.015])
HIP_Z_SCALE = 0.978


def _smooth_step(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * x * (10.0 - 15.0 * x + 6.0 * x * x)


def _hip_walk(gesture, seconds=70.0, seed=0):
    """
    Return times, raw gyro, accel and the true field of a hip walk with a U-turn.

    The board keeps its mounting tilt (3 deg, -2 deg) and rocks 2-3 deg while walking; the
    gesture is a turn on the spot each way. The gyro reads 1 / HIP_Z_SCALE too much about
    z. The field is held between the compass's 30 Hz readings, as the node passes it.
    """
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds / DT)) * DT
    yaw = np.zeros_like(t)
    start = 2.0
    if gesture:
        yaw += 2.0 * np.pi * (_smooth_step((t - 2.0) / 4.0) - _smooth_step((t - 6.0) / 4.0))
        start = 12.0
    walking = (t > start).astype(float)
    turn_at = start + 0.5 * (seconds - start)
    yaw += np.pi * _smooth_step((t - turn_at) / 2.0)
    walking[(t > turn_at - 0.5) & (t < turn_at + 2.5)] = 0.0
    pitch = np.radians(2.0) * walking * np.sin(2.0 * np.pi * 1.8 * t)
    roll = np.radians(3.0) * walking * np.cos(np.pi * 1.8 * t)
    attitude = Rotation.from_euler('ZYX', np.column_stack([yaw, pitch, roll])) \
        * Rotation.from_euler('ZYX', [0.0, 3.0, -2.0], degrees=True)
    return _hip_board_readings(t, attitude, rng, gyro_noise=0.003,
                               gyro_gain=[1.0, 1.0, 1.0 / HIP_Z_SCALE])


def _hip_board_readings(t, attitude, rng, gyro_noise, gyro_gain=1.0):
    """
    Return times, raw gyro, accel and the held field of a board with this attitude.

    The gyro reads HIP_BIAS plus ``gyro_gain`` times the body rate; the field is held
    between the compass's 30 Hz readings, as the node passes it.
    """
    rate = (attitude[:-1].inv() * attitude[1:]).as_rotvec() / DT
    rate = np.vstack([rate, rate[-1]])
    gyro = rate * gyro_gain + HIP_BIAS + rng.normal(scale=gyro_noise, size=rate.shape)
    accel = attitude.inv().apply([0.0, 0.0, 9.81]) + rng.normal(scale=0.05, size=rate.shape)
    field = attitude.inv().apply(HIP_FIELD) + rng.normal(scale=0.2e-6, size=rate.shape)
    held = np.round(np.floor(t * 30.0 + 1e-9) / 30.0 / DT).astype(int)
    return t, gyro, accel, field[held]


def test_hip_turns_give_the_scale_about_the_turn_axis():
    t, gyro, accel, field = _hip_walk(gesture=True)
    calibrator = _run(t, gyro, accel, field)
    estimate = calibrator.estimate
    # Two full turns of a calibrated compass: the z scale to 0.5 %, x and y kept.
    assert 'scale about z from' in estimate.reason
    sx, sy, sz, _ = calibrator.rate_error_variances()
    assert sx == sy == pytest.approx(0.02 ** 2)
    assert sz == pytest.approx(estimate.extra['scale_stddev'][2] ** 2)
    assert abs(estimate.matrix[2, 2] - HIP_Z_SCALE) < 0.005
    np.testing.assert_allclose(np.diag(estimate.matrix)[:2], 1.0)
    assert np.all(np.abs(estimate.offset - HIP_BIAS) < np.radians(0.05))
    assert estimate.extra['scale_stddev'][2] < 0.005


def test_turn_scale_needs_full_turns_and_a_calibrated_compass():
    # A single U-turn: a heading error of the compass that follows the heading would not
    # cancel, so the scale is kept.
    t, gyro, accel, field = _hip_walk(gesture=False)
    estimate = _run(t, gyro, accel, field).estimate
    assert 'scale kept' in estimate.reason and estimate.matrix[2, 2] == 1.0
    # The raw compass (hard iron of 20 uT, soft iron of 4 %): its angles follow the gyro's
    # only loosely, so the scale is kept here too.
    t, gyro, accel, field = _hip_walk(gesture=True)
    raw = field @ np.diag([1.04, 0.97, 1.01]) + [15e-6, -20e-6, 10e-6]
    estimate = _run(t, gyro, accel, raw).estimate
    assert 'scale kept' in estimate.reason and estimate.matrix[2, 2] == 1.0


def _still_for_six_seconds(rng, config=None):
    """Return a gyro calibrator fed 6 s of a still board, and the time after them."""
    calibrator = GyroCalibrator(config or CalibratorConfig.default('gyro'))
    t = 0.0
    for _ in range(600):
        calibrator.add_sample(t, BIAS + rng.normal(scale=0.009, size=3))
        calibrator.update(t)
        t += DT
    return calibrator, t


def test_a_slow_turn_taken_for_rest_is_no_bias_step():
    # A still board, then seconds of a slow turn (0.6 deg/s, as on full_rotations) whose
    # noise is a little up: the rest detector takes them for rest. Their mean is 0.011
    # rad/s off the bias, 15 of its white-noise 1-sigma: without the motion in its 1-sigma
    # it looked like a bias step, and the calibrator dropped the good rest before it.
    rng = np.random.default_rng(5)
    calibrator, t = _still_for_six_seconds(rng)
    still = calibrator.estimate.offset.copy()

    def feed(count, rate, noise):
        nonlocal t
        for _ in range(count):
            calibrator.add_sample(t, BIAS + rate + rng.normal(scale=noise, size=3))
            calibrator.update(t)
            t += DT

    moving = np.array([0.8, -0.6, 0.5])
    feed(100, moving, 0.05)
    feed(300, np.array([0.0, 0.011, 0.0]), 0.013)
    feed(150, moving, 0.05)
    estimate = calibrator.estimate
    assert np.all(np.abs(still - BIAS) < 0.0015)
    assert np.all(np.abs(estimate.offset - BIAS) < 3.0 * estimate.offset_stddev)
    assert abs(estimate.offset[1] - BIAS[1]) < 0.002


def test_a_gyro_whose_output_never_varies_is_no_crash():
    # A stuck chip or a synthetic stream: the rest's spread is zero. The solve used to give
    # non-finite values, and CalibrationEstimate raised out of the replay.
    calibrator = GyroCalibrator(CalibratorConfig.default('gyro'))
    up, field = np.array([0.0, 0.0, 9.80665]), np.array([2e-5, -1e-5, 4e-5])
    t = 10.0
    for k in range(400):
        calibrator.add_sample(t, BIAS, accel_calibrated=up,
                              mag_calibrated=field if k % 10 == 5 else None)
        calibrator.update(t)
        t += DT
    estimate = calibrator.estimate
    assert np.all(np.isfinite(estimate.offset)) and np.all(np.isfinite(estimate.matrix))
    if estimate.model != 'identity':
        assert np.allclose(estimate.offset, BIAS)


@pytest.mark.parametrize('drift', [2e-5, 1e-4])
def test_the_drift_since_a_stop_is_not_divided_by_its_segments(drift):
    # Five 1 s segments of one stop drifted alike since: the bias 1-sigma a minute later
    # holds the whole drift allowance, not a fifth of its variance. The allowance is the
    # board's setting (the Bodyguard's ENC-03R drifts faster than the iNEMO's gyros).
    rng = np.random.default_rng(6)
    config = replace(CalibratorConfig.default('gyro'), bias_drift_per_s=drift)
    calibrator, t = _still_for_six_seconds(rng, config)
    rests = calibrator.estimate.extra['rest_segments']
    for k in range(6000):
        rate = np.array([0.8 * np.sin(0.01 * k), -0.6, 0.5 * np.cos(0.02 * k)])
        calibrator.add_sample(t, BIAS + rate + rng.normal(scale=0.05, size=3))
        calibrator.update(t)
        t += DT
    estimate = calibrator.estimate
    assert rests >= 4 and estimate.extra['rest_segments'] == rests
    assert np.all(estimate.offset_stddev > 0.9 * drift * 60.0)
    assert np.all(estimate.offset_stddev < 2.0 * drift * 60.0 + 2e-3)


def test_a_negative_drift_allowance_is_refused():
    with pytest.raises(ValueError, match='bias_drift_per_s must be >= 0'):
        replace(CalibratorConfig.default('gyro'), bias_drift_per_s=-1e-5).validate()


def _stops_swaying_or_turning(sway_deg=0.0, turn_rate=0.0, seed=0, seconds=60.0):
    """
    Return times, raw gyro, accel and field of a hip walk with a 6 s stop every 12 s.

    Walking rocks the board 2-3 deg at 1.8 Hz. At a stop the trunk sways by ``sway_deg``
    (pitch 0.23 Hz, roll 0.31 Hz, yaw half of it at 0.17 Hz), or pitches steadily at
    ``turn_rate`` rad/s; the board is never perfectly still.
    """
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds / DT)) * DT
    phase = t % 12.0
    stopped = (phase > 6.0).astype(float)
    sway = np.radians(sway_deg) * stopped
    pitch = (np.radians(2.0) * (1.0 - stopped) * np.sin(2.0 * np.pi * 1.8 * t)
             + sway * np.sin(2.0 * np.pi * 0.23 * t) + turn_rate * stopped * (phase - 6.0))
    roll = (np.radians(3.0) * (1.0 - stopped) * np.cos(np.pi * 1.8 * t)
            + sway * np.sin(2.0 * np.pi * 0.31 * t + 1.0))
    yaw = 0.5 * sway * np.sin(2.0 * np.pi * 0.17 * t + 2.0) + 0.3 * np.floor(t / 12.0)
    attitude = Rotation.from_euler('ZYX', np.column_stack([yaw, pitch, roll]))
    return _hip_board_readings(t, attitude, rng, gyro_noise=0.009)


def test_a_swaying_stop_is_rest_with_its_turn_in_the_1_sigma():
    # A person standing sways by a degree; the field turns faster than 0.01 rad/s over most
    # of its seconds. Refusing those left this walk one rest segment and a bias 0.025
    # rad/s off; counted with their turn they give the bias to a few mrad/s.
    estimate = _run(*_stops_swaying_or_turning(sway_deg=1.0)).estimate
    assert estimate.extra['rest_segments'] >= 10
    error = np.abs(estimate.offset - HIP_BIAS)
    assert np.all(error < 0.005)
    assert np.all(error < 3.0 * estimate.offset_stddev)


def test_a_slow_steady_turn_at_every_stop_is_no_confident_bias():
    # Every "rest" pitches at 0.04 rad/s with a quiet gyro. The old turn check, between the
    # ends of a segment, never saw the 1.0 s segments after a stop's first: the bias came
    # out 0.04 off with a 1-sigma of 0.0006. Their shared turn is now counted once.
    estimate = _run(*_stops_swaying_or_turning(turn_rate=0.04)).estimate
    error = np.abs(estimate.offset - HIP_BIAS)
    assert np.all(error < 3.0 * estimate.offset_stddev)
    # Beyond 0.05 rad/s a turn is no rest at all.
    calibrator = _run(*_stops_swaying_or_turning(turn_rate=0.08))
    assert calibrator.estimate.model == 'identity'
    assert 'no rest seen' in calibrator.candidate.reason


@pytest.mark.parametrize('file_error', [0.0, 0.05])
def test_a_loaded_calibration_is_a_prior_until_a_rest_contradicts_it(file_error):
    # A node restarted from its file on a swaying walker: its first refit, from swaying
    # rest, used to replace the file's bias outright (4.3 mrad/s off against the file's 0).
    # A file bias that is 0.05 rad/s off (a step since it was saved) is dropped at the
    # first stop, which contradicts it, and the walk's own bias is learnt as from nothing.
    t, gyro, accel, field = _stops_swaying_or_turning(sway_deg=1.0, seconds=24.0)
    fresh = _run(t, gyro, accel, field).estimate
    calibrator = GyroCalibrator(CalibratorConfig.default('gyro'))
    calibrator.load(CalibrationEstimate(
        sensor='gyro', model='gyro', offset=HIP_BIAS + file_error, matrix=np.eye(3),
        field=0.0, offset_stddev=np.full(3, 1e-3)))
    for index in range(len(t)):
        calibrator.add_sample(t[index], gyro[index], accel_calibrated=accel[index],
                              mag_calibrated=field[index])
        calibrator.update(t[index])
    estimate = calibrator.estimate
    error = np.abs(estimate.offset - HIP_BIAS)
    assert np.max(np.abs(fresh.offset - HIP_BIAS)) > 0.003
    if file_error == 0.0:
        assert estimate.reason.endswith('the loaded calibration as a prior')
        assert np.all(error < 0.001) and np.all(error < 3.0 * estimate.offset_stddev)
    else:
        assert 'prior' not in estimate.reason
        np.testing.assert_allclose(estimate.offset, fresh.offset, atol=2e-3)


def test_an_update_after_time_went_backwards_is_no_crash():
    # A sample older than the last restarts the segments; an update before the next sample
    # used to solve with no current time and raise (TypeError).
    rng = np.random.default_rng(7)
    calibrator, t = _still_for_six_seconds(rng)
    applied = calibrator.estimate.offset.copy()
    calibrator.add_sample(t - 3.0, BIAS)
    assert calibrator.update(t + 5.0) is False
    np.testing.assert_array_equal(calibrator.estimate.offset, applied)
    for k in range(300):
        calibrator.add_sample(t - 3.0 + 0.01 * (k + 1), BIAS + rng.normal(scale=0.009, size=3))
        calibrator.update(t - 3.0 + 0.01 * (k + 1))
    assert calibrator.state == 'converged'
    assert np.all(np.abs(calibrator.estimate.offset - BIAS) < 0.002)


def test_time_since_accept_counts_on_across_a_jump_back():
    # The stamps went 100 s back: the fit is as old as before, not -94 s old.
    rng = np.random.default_rng(7)
    calibrator, t = _still_for_six_seconds(rng)
    age = float(calibrator.status(t).values['time_since_accept'])
    calibrator.add_sample(t - 100.0, BIAS)
    assert float(calibrator.status(t - 99.0).values['time_since_accept']) == \
        pytest.approx(age + 1.0)


def test_a_loaded_covariance_that_is_not_positive_definite_is_no_crash():
    # The prior's covariance is inverted in every solve; a file may hold a singular one.
    singular = np.full((3, 3), 1e-6)
    calibrator = GyroCalibrator(CalibratorConfig.default('gyro'))
    calibrator.load(CalibrationEstimate(
        sensor='gyro', model='gyro', offset=BIAS, matrix=np.eye(3), field=0.0,
        offset_stddev=np.full(3, 1e-3), covariance=singular))
    rng = np.random.default_rng(8)
    for k in range(300):
        calibrator.add_sample(0.01 * k, BIAS + rng.normal(scale=0.009, size=3))
        calibrator.update(0.01 * k)
    assert calibrator.estimate.reason.endswith('the loaded calibration as a prior')
    assert np.all(np.abs(calibrator.estimate.offset - BIAS) < 0.002)


def test_the_rate_covariance_carries_the_scale_and_couplings_not_estimated():
    # The hip walk's turns (1-2 rad/s) times a 2 % scale tolerance are 20-40 mrad/s: a
    # covariance of the bias and noise alone was 3.5-7.5 times too small (RMS, hip bag).
    config = replace(CalibratorConfig.default('gyro'), scale_sigma=0.03, coupling_sigma=0.015)
    calibrator = GyroCalibrator(config)
    assert calibrator.rate_error_variances() == pytest.approx((9e-4, 9e-4, 9e-4, 2.25e-4))
    calibrator.load(CalibrationEstimate(
        sensor='gyro', model='gyro', offset=np.zeros(3), matrix=np.eye(3), field=0.0,
        offset_stddev=np.full(3, 1e-3),
        extra={'applied_scale_stddev': [0.004, float('nan'), 0.2]}))
    # A file's 1-sigma where it is one and smaller than the tolerance, else the tolerance.
    assert calibrator.rate_error_variances() == pytest.approx((1.6e-5, 9e-4, 9e-4, 2.25e-4))
    for edited in ('abc', [0.1, 0.2], None, {'x': 1}, [[0.1, 0.2, 0.3]]):
        # A hand-edited file: no crash on the message path, the tolerance instead.
        calibrator.load(replace(calibrator.estimate, extra={'applied_scale_stddev': edited}))
        assert calibrator.rate_error_variances()[:3] == pytest.approx((9e-4,) * 3)
    with pytest.raises(ValueError, match='scale_sigma'):
        replace(config, scale_sigma=-0.01).validate()


def test_the_white_noise_is_measured_at_rest_and_kept_through_motion():
    # The estimate carries the noise of its rests (0.005 rad/s here), for a driver that
    # publishes no covariance; motion alone measures none, so a loaded one is kept.
    t, gyro, accel, mag = _motion(8.0, 8.0, 0)
    rested = _run(t, gyro, accel, mag).estimate
    assert rested.extra['noise_stddev'] == pytest.approx(0.005, rel=0.1)
    t, gyro, _, mag = _motion(90.0, 0.0, 2)
    calibrator = GyroCalibrator(CalibratorConfig.default('gyro'))
    calibrator.load(rested)
    for index in range(len(t)):
        calibrator.add_sample(t[index], gyro[index], mag_calibrated=mag[index])
        calibrator.update(t[index])
    assert calibrator.fits_accepted > 0
    assert calibrator.estimate.extra['noise_stddev'] == rested.extra['noise_stddev']
    fresh = _run(t, gyro, None, mag).estimate
    assert fresh.model == 'gyro' and 'noise_stddev' not in fresh.extra


PER_KELVIN = np.array([2e-3, -1.5e-3, 1e-3])    # rad/s per K: 0.11, -0.09, 0.06 deg/s per K


def _cooling_board(bias_per_kelvin, seed=3, with_temperature=True):
    """
    Run a board cooling 0.1 K/s from 25 C, still 4 s of every 12 for 130 s, then moving.

    Its bias follows the temperature by PER_KELVIN; the last 20 s have no rest, while it
    cools by 2 K more. Return the calibrator and the true bias at the end.
    """
    rng = np.random.default_rng(seed)
    config = replace(CalibratorConfig.default('gyro'), bias_per_kelvin=bias_per_kelvin)
    calibrator = GyroCalibrator(config)
    for k in range(int(150.0 / DT)):
        t = k * DT
        temperature = 25.0 - 0.1 * t
        if with_temperature and k % 100 == 0:
            calibrator.add_temperature(temperature)
        moving = t % 12.0 >= 4.0 or t >= 130.0
        rate = (np.array([0.8 * np.sin(0.5 * t), -0.6 * np.cos(0.3 * t), 0.5]) if moving
                else np.zeros(3))
        bias = BIAS + PER_KELVIN * (temperature - 25.0)
        calibrator.add_sample(t, rate + bias + rng.normal(scale=0.005, size=3))
        calibrator.update(t)
    return calibrator, bias


def test_the_bias_follows_the_board_temperature_between_rests():
    # Rests at eleven temperatures show the coefficient; 20 s after the last rest the bias
    # has moved 2 K further, and the calibrator follows it with the temperature alone.
    calibrator, truth = _cooling_board(1.05e-3)
    estimate = calibrator.estimate
    error = estimate.offset - truth
    assert np.all(np.abs(error) < 3.0 * estimate.offset_stddev)
    assert np.linalg.norm(error) < 1.5e-3
    coefficient = np.array(estimate.extra['bias_per_kelvin'])
    coefficient_stddev = estimate.extra['bias_per_kelvin_stddev']
    assert np.all(np.abs(coefficient - PER_KELVIN) < 3.0 * coefficient_stddev)
    assert estimate.extra['bias_per_kelvin_stddev'] < 0.2e-3
    assert estimate.extra['temperature_c'] == pytest.approx(10.0, abs=0.2)
    values = calibrator.status(150.0).values
    assert values['temperature'] == '10.1 C'
    assert values['bias_per_kelvin'].endswith('rad/s per K')


@pytest.mark.parametrize('bias_per_kelvin, with_temperature', [(0.0, True), (1.05e-3, False)])
def test_without_the_temperature_the_rests_age_by_time_alone(bias_per_kelvin, with_temperature):
    # The same board with bias_per_kelvin 0, or without temperature readings: the bias is
    # that of the last rests, 2 K and more behind (this is the calibrator before the
    # temperature was used, and a 7 mrad/s error).
    calibrator, truth = _cooling_board(bias_per_kelvin, with_temperature=with_temperature)
    estimate = calibrator.estimate
    assert np.linalg.norm(estimate.offset - truth) > 4e-3
    assert 'bias_per_kelvin' not in estimate.extra and 'temperature_c' not in estimate.extra
    assert 'bias_per_kelvin' not in calibrator.status(150.0).values


@pytest.mark.parametrize('with_temperature', [True, False])
def test_a_file_from_another_temperature_is_no_bias_step(with_temperature):
    # The cooling board's calibration, saved at 10 C, loaded on the board at 0 C: its bias
    # has moved by 10 K of the coefficient, 25 mrad/s, 19 of the file's 1-sigma. With the
    # temperature the file's bias loses the datasheet coefficient times the 10 K and stays
    # a prior; without it, the first rest takes the move for a bias step and drops it.
    calibrator, _ = _cooling_board(1.05e-3)
    saved = calibrator.estimate
    assert saved.extra['temperature_c'] == pytest.approx(10.0, abs=0.2)
    fresh = GyroCalibrator(CalibratorConfig.default('gyro'))
    fresh.load(saved)
    if with_temperature:
        fresh.add_temperature(0.0)
    bias = BIAS + PER_KELVIN * (0.0 - 25.0)
    rng = np.random.default_rng(4)
    for k in range(300):
        fresh.add_sample(0.01 * k, bias + rng.normal(scale=0.005, size=3))
        fresh.update(0.01 * k)
    estimate = fresh.estimate
    assert np.max(np.abs(saved.offset - bias) / saved.offset_stddev) > 15.0
    assert np.all(np.abs(estimate.offset - bias) < 3.0 * estimate.offset_stddev)
    assert ('the loaded calibration as a prior' in estimate.reason) == with_temperature


def test_a_negative_temperature_coefficient_sigma_is_refused():
    with pytest.raises(ValueError, match='bias_per_kelvin must be >= 0'):
        replace(CalibratorConfig.default('gyro'), bias_per_kelvin=-1e-3).validate()


def _warming_walk(calibrator, start_c, seed=5):
    """
    Feed a 3 s rest at ``start_c``, then 40 s of motion while the board warms 0.2 K/s.

    Return the true bias at the end (the cooling board's, PER_KELVIN about 25 C).
    """
    rng = np.random.default_rng(seed)
    for k in range(int(43.0 / DT)):
        t = 200.0 + k * DT
        temperature = start_c + 0.2 * max(k * DT - 3.0, 0.0)
        if k % 100 == 0:
            calibrator.add_temperature(temperature)
        rate = (np.array([0.8 * np.sin(0.5 * t), -0.6 * np.cos(0.3 * t), 0.5])
                if k * DT >= 3.0 else np.zeros(3))
        bias = BIAS + PER_KELVIN * (temperature - 25.0)
        calibrator.add_sample(t, rate + bias + rng.normal(scale=0.005, size=3))
        calibrator.update(t)
    return bias


def test_a_loaded_temperature_coefficient_is_the_next_runs_prior():
    # The cooling board learnt its coefficient (1-sigma under 0.2 mrad/s per K) and saved it
    # at 10 C. The next run starts at 10 C with one rest, then warms by 8 K while moving:
    # with the file's coefficient the bias follows (error under 3 mrad/s, within 3 of its
    # 1-sigma); with the datasheet's prior alone, one rest shows no slope, and the bias
    # stays 8 K behind (16 mrad/s on x).
    saved = _cooling_board(1.05e-3)[0].estimate
    assert saved.extra['bias_per_kelvin_stddev'] < 0.2e-3
    forgotten = replace(saved, extra={key: value for key, value in saved.extra.items()
                                      if not key.startswith('bias_per_kelvin')})
    errors = {}
    for name, estimate in (('file', saved), ('datasheet', forgotten)):
        calibrator = GyroCalibrator(CalibratorConfig.default('gyro'))
        calibrator.load(estimate)
        assert calibrator.load_note == ''
        truth = _warming_walk(calibrator, 10.0)
        result = calibrator.estimate
        errors[name] = np.abs(result.offset - truth)
        if name == 'file':
            assert np.all(errors[name] < 3.0 * result.offset_stddev)
            coefficient = np.array(result.extra['bias_per_kelvin'])
            assert np.all(np.abs(coefficient - PER_KELVIN)
                          < 3.0 * result.extra['bias_per_kelvin_stddev'])
    assert np.linalg.norm(errors['file']) < 3e-3
    assert np.linalg.norm(errors['datasheet']) > 10e-3


@pytest.mark.parametrize('extra', [
    {'bias_per_kelvin': [1e-3, 'x', 0.0], 'bias_per_kelvin_stddev': 1e-4},
    {'bias_per_kelvin': [1e-3, 0.0], 'bias_per_kelvin_stddev': 1e-4},
    {'bias_per_kelvin': [1e-3, 0.0, float('nan')], 'bias_per_kelvin_stddev': 1e-4},
    {'bias_per_kelvin': [1e-3, 0.0, 0.0], 'bias_per_kelvin_stddev': 0.0},
    {'bias_per_kelvin': [1e-3, 0.0, 0.0]}])
def test_a_damaged_saved_coefficient_falls_back_to_the_datasheet(extra):
    saved = _cooling_board(1.05e-3)[0].estimate
    damaged = replace(saved, extra=dict(
        {key: value for key, value in saved.extra.items()
         if not key.startswith('bias_per_kelvin')}, **extra))
    calibrator = GyroCalibrator(CalibratorConfig.default('gyro'))
    calibrator.load(damaged)
    assert 'the datasheet prior is used' in calibrator.load_note
    truth = _warming_walk(calibrator, 10.0)
    result = calibrator.estimate
    assert np.all(np.isfinite(result.offset))
    assert np.linalg.norm(result.offset - truth) > 10e-3


def test_a_motion_scale_not_determined_yet_is_said_so_not_given_in_percent():
    # The first seconds of a walk read 'converged: bias from rest, scale kept (motion scale
    # 1-sigma 10610.6%)'.
    from calib3d_ros.estimation.gyro_calibration import _motion_scale_note
    assert _motion_scale_note(None) == ''
    assert _motion_scale_note(106.106) == ' (motion does not determine the scale yet)'
    assert _motion_scale_note(math.inf) == ' (motion does not determine the scale yet)'
    assert _motion_scale_note(0.0123) == ' (motion scale 1-sigma 1.2%)'
