"""TiltTracker: the instantaneous up for a 2D compass fit, and its helpers."""
import math

from calib3d_ros.estimation.calibration_model import CalibrationEstimate
from calib3d_ros.estimation.calibrator_config import CalibratorConfig
from calib3d_ros.estimation.tilt_tracking import (
    horizontal_magnitude, MAX_AGE_S, planar_fit_arguments, SETTLE_S, TiltTracker)
from calib3d_ros.simulation.scenarios import simulate_scenario
import numpy as np
import pytest

G = 9.80665


def _angle_deg(a, b):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    cosine = np.sum(a * b, axis=-1) / np.linalg.norm(a, axis=-1) / np.linalg.norm(b, axis=-1)
    return np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0)))


def test_a_still_board_gives_its_accelerometer_direction_once_settled():
    rng = np.random.default_rng(0)
    up = np.array([0.05, -0.03, 1.0]) / np.linalg.norm([0.05, -0.03, 1.0])
    tracker = TiltTracker()
    assert not tracker.started and tracker.up_at(0.0) is None
    for k in range(300):
        t = 0.01 * k
        tracker.update(t, G * up + rng.normal(scale=0.05, size=3),
                       rng.normal(scale=0.002, size=3))
        if t < SETTLE_S - 0.02:
            assert tracker.up_at(t) is None
    assert tracker.started and tracker.settled
    assert _angle_deg(tracker.up_at(t), up) < 0.1
    assert np.linalg.norm(tracker.up_at(t)) == pytest.approx(1.0)
    assert tracker.up_at(t + MAX_AGE_S + 0.1) is None  # stale
    # Bad input is ignored; a gap restarts it.
    tracker.update(t + 0.01, [math.nan, 0.0, G], [0.0, 0.0, 0.0])
    tracker.update(t + 0.02, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    assert tracker.settled
    tracker.update(t + 2.0, G * up, [0.0, 0.0, 0.0])
    assert tracker.started and not tracker.settled
    tracker.reset()
    assert not tracker.started


def test_no_correction_while_turning():
    tracker = TiltTracker()
    up = np.array([0.0, 0.0, 1.0])
    for k in range(200):
        tracker.update(0.01 * k, G * up, [0.0, 0.0, 0.0])
    corrections = tracker.corrections
    # Turning on the spot at 1 rad/s with a centripetal pull that would tilt it by 2 deg.
    pull = np.array([G * math.tan(math.radians(2.0)), 0.0, G])
    for k in range(200, 500):
        tracker.update(0.01 * k, pull, [0.0, 0.0, 1.0])
    assert tracker.holds > 250
    assert tracker.corrections - corrections < 60  # the turn detector's low-pass lag
    assert _angle_deg(tracker.up_at(4.99), up) < 0.5


def _walk_ups(recording, accel, gyro, tracker_class=TiltTracker):
    tracker = tracker_class()
    ups = np.full((len(recording.mag_t), 3), np.nan)
    index = 0
    for t, a, w in zip(recording.imu_t, accel.tolist(), gyro.tolist()):
        tracker.update(t, a, w)
        while index < len(recording.mag_t) and recording.mag_t[index] <= t + 1e-9:
            up = tracker.up_at(recording.mag_t[index])
            if up is not None:
                ups[index] = up
            index += 1
    return ups


@pytest.fixture(scope='module')
def compass_walk():
    return simulate_scenario('compass_2d_walk', 1)


def test_follows_the_hip_sway_a_low_pass_misses(compass_walk):
    recording = compass_walk
    rows = np.clip(np.searchsorted(recording.imu_t, recording.mag_t - 1e-9), 0,
                   len(recording.imu_t) - 1)
    true_up = recording.truth.rotation[rows].inv().apply([0.0, 0.0, 1.0])
    accel = recording.true_calibration['accel'].apply(recording.accel)
    gyro = recording.gyro - recording.true_calibration['gyro'].offset
    ups = _walk_ups(recording, accel, gyro)
    known = np.all(np.isfinite(ups), axis=1)
    # Up from the first standstill on (the tracker starts when the gyro has its bias).
    assert known.mean() > 0.95
    error = _angle_deg(ups[known], true_up[known])
    # The hip's tilt sways by 1.2-1.8 deg (std) at step frequency.
    sway = _angle_deg(true_up, true_up.mean(axis=0))
    assert np.median(error) < 0.8 and np.percentile(error, 95) < 2.5
    assert np.median(error) < 0.4 * np.median(sway)
    # The low-passed accelerometer (2.2 s, as UpTracker) keeps the mounting tilt only.
    smooth = np.empty_like(accel)
    smooth[0] = accel[0]
    for k in range(1, len(accel)):
        smooth[k] = smooth[k - 1] + 0.01 / 2.2 * (accel[k] - smooth[k - 1])
    low_pass = _angle_deg(smooth[rows][known], true_up[known])
    assert np.median(error) < 0.5 * np.median(low_pass)
    # Fed the raw gyro (3 deg/s of bias) it is dragged off by bias x time constant.
    raw = _walk_ups(recording, accel, recording.gyro)
    assert np.median(_angle_deg(raw[known], true_up[known])) > 3.0 * np.median(error)


def test_bad_parameters_are_refused():
    for name in ('correction_time_constant_s', 'accel_time_constant_s', 'max_turn_rate',
                 'accel_gate', 'gravity'):
        with pytest.raises(ValueError, match=name):
            TiltTracker(**{name: 0.0})


def test_planar_fit_arguments_fill_missing_ups_and_add_the_prior():
    ups = np.array([[0.0, 0.0, 1.0], [0.1, 0.0, 1.0], [np.nan] * 3])
    arguments = planar_fit_arguments(ups)
    # The tracker's own error goes with its ups, for the offset's 1-sigma.
    assert set(arguments) == {'ups', 'up_sigma'}
    assert arguments['up_sigma'] == pytest.approx(np.radians(0.6))
    filled = arguments['ups']
    assert np.all(np.isfinite(filled))
    assert filled[2] == pytest.approx(0.5 * (ups[0] + ups[1] / np.linalg.norm(ups[1])))
    assert np.isnan(ups[2]).all()  # the window's copy is left alone
    assert planar_fit_arguments(np.full((4, 3), np.nan)) == {}
    assert planar_fit_arguments(np.zeros((4, 0))) == {}
    config = CalibratorConfig.default('mag')
    assert planar_fit_arguments(ups, config)['inclination_prior'] == (
        config.planar_inclination, config.planar_inclination_sigma)
    config.planar_inclination_sigma = 0.0
    assert 'inclination_prior' not in planar_fit_arguments(ups, config)


def test_horizontal_magnitude_takes_the_tilt_leakage_out():
    horizontal, leakage = 18.5e-6, -2.475
    estimate = CalibrationEstimate(sensor='mag', model='circle', offset=np.zeros(2),
                                   matrix=np.eye(2), field=horizontal,
                                   extra={'leakage': leakage})
    rng = np.random.default_rng(1)
    lengths = []
    for _ in range(20):
        up = np.array([*rng.normal(scale=0.06, size=2), 1.0])
        up /= np.linalg.norm(up)
        north = np.cross(up, rng.normal(size=3))
        north /= np.linalg.norm(north)
        reading = (horizontal * north + leakage * horizontal * up)[:2]
        assert horizontal_magnitude(estimate, reading, 3.0 * up) == pytest.approx(horizontal)
        lengths.append(np.linalg.norm(reading))
    # The plain length swings with the tilt, by more than the disturbance tolerance.
    assert np.ptp(lengths) / horizontal > 0.15
    assert horizontal_magnitude(estimate, reading, None) is None
    assert horizontal_magnitude(estimate, reading, [1.0, 0.0, 0.1]) is None
    plain = CalibrationEstimate(sensor='mag', model='circle', offset=np.zeros(2),
                                matrix=np.eye(2), field=horizontal)
    assert horizontal_magnitude(plain, reading, up) is None
