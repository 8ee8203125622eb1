"""Orientation filter on synthetic rotations with known truth, gating and bad input."""
import math

from calib3d_ros.navigation.orientation_filter import (
    OrientationFilter, OrientationFilterConfig, OrientationFilterError)
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

RATE_HZ = 100.0
GRAVITY = np.array([0.0, 0.0, 9.80665])
# Berlin-like field (T): 67.8 deg inclination, no declination.
FIELD = np.array([0.0, 18.66e-6, -45.79e-6])


def tumbling_truth(duration_s, seed, start_yaw_deg=40.0):
    """Return t, rotations (body to ENU) and body rates of a smooth random tumble."""
    n = int(duration_s * RATE_HZ)
    t = np.arange(n) / RATE_HZ
    rng = np.random.default_rng(seed)
    phases = rng.uniform(0, 2 * np.pi, 3)
    rates = np.stack([0.5 * np.sin(0.3 * t + phases[0]), 0.4 * np.cos(0.23 * t + phases[1]),
                      0.6 * np.sin(0.11 * t + phases[2])], axis=1)
    rotations = [Rotation.from_euler('z', start_yaw_deg, degrees=True)]
    for k in range(n - 1):
        rotations.append(rotations[-1] * Rotation.from_rotvec(rates[k] / RATE_HZ))
    return t, Rotation.concatenate(rotations), rates


def run_filter(config, t, accel, gyro, mag):
    orientation_filter = OrientationFilter(config)
    estimates = []
    for k in range(t.size):
        orientation_filter.update_imu(t[k], accel[k], gyro[k])
        if mag is not None and k % 2 == 0:
            orientation_filter.update_mag(t[k], mag[k])
        estimates.append(orientation_filter.orientation)
    return orientation_filter, Rotation.concatenate(estimates)


def test_tracks_tumbling_board_and_learns_gyro_bias():
    t, truth, rates = tumbling_truth(90.0, seed=1)
    rng = np.random.default_rng(2)
    bias = np.array([0.01, -0.005, 0.008])
    accel = truth.inv().apply(GRAVITY) + rng.normal(0, 0.02, (t.size, 3))
    gyro = rates + bias + rng.normal(0, 0.003, (t.size, 3))
    mag = truth.inv().apply(FIELD) + rng.normal(0, 0.1e-6, (t.size, 3))
    config = OrientationFilterConfig(estimate_gyro_bias=True, accel_max_turn_rate=10.0)
    orientation_filter, estimates = run_filter(config, t, accel, gyro, mag)
    errors = np.degrees((estimates * truth.inv()).magnitude())
    assert errors[int(10 * RATE_HZ):].max() < 1.5
    assert np.sqrt(np.mean(errors[-int(30 * RATE_HZ):] ** 2)) < 0.5
    np.testing.assert_allclose(orientation_filter.gyro_bias, bias, atol=1.5e-3)


def test_without_bias_estimation_a_biased_gyro_costs_accuracy():
    t, truth, rates = tumbling_truth(60.0, seed=3)
    accel = truth.inv().apply(GRAVITY)
    gyro = rates + np.array([0.0, 0.0, 0.02])
    config = OrientationFilterConfig(estimate_gyro_bias=False, accel_max_turn_rate=10.0)
    _, estimates = run_filter(config, t, accel, gyro, None)
    # Without magnetometer and bias state, the yaw drifts with the bias (0.02 rad/s).
    errors = np.degrees((estimates * truth.inv()).magnitude())
    assert errors[-1] > 20.0
    config = OrientationFilterConfig(estimate_gyro_bias=True, accel_max_turn_rate=10.0)
    mag = truth.inv().apply(FIELD)
    _, estimates = run_filter(config, t, accel, gyro, mag)
    assert np.degrees((estimates[-1] * truth[-1].inv()).magnitude()) < 1.5


def test_declination_sets_the_heading_about_true_north():
    t, truth, rates = tumbling_truth(20.0, seed=4)
    declination = math.radians(10.0)
    field_enu = Rotation.from_euler('z', -declination).apply(FIELD)
    accel = truth.inv().apply(GRAVITY)
    config = OrientationFilterConfig(declination=declination, accel_max_turn_rate=10.0)
    _, estimates = run_filter(config, t, accel, rates, truth.inv().apply(field_enu))
    assert np.degrees((estimates[-1] * truth[-1].inv()).magnitude()) < 0.5


def max_tilt_during_push(config):
    n = int(30 * RATE_HZ)
    t = np.arange(n) / RATE_HZ
    accel = np.tile(GRAVITY, (n, 1))
    # 4 s of a 3 m/s^2 forward push (a vehicle): gravity plus a linear acceleration.
    accel[(t > 10.0) & (t < 14.0), 0] += 3.0
    orientation_filter = OrientationFilter(config)
    tilts = []
    for k in range(n):
        orientation_filter.update_imu(t[k], accel[k], np.zeros(3))
        tilts.append(math.degrees(math.acos(min(1.0, orientation_filter.rotation_matrix[2, 2]))))
    return max(tilts), orientation_filter.accel_rejections


def test_sustained_acceleration_is_gated():
    gated, rejections = max_tilt_during_push(OrientationFilterConfig(accel_gate=0.2))
    ungated, _ = max_tilt_during_push(OrientationFilterConfig(accel_gate=10.0,
                                                              accel_innovation_gate=1e6))
    # The push looks like a 17 deg tilt; the gates keep most of it out.
    assert rejections > 0
    assert gated < 3.5
    assert gated < 0.4 * ungated


def max_tilt_after_walking_start(config):
    n = int(20 * RATE_HZ)
    t = np.arange(n) / RATE_HZ
    accel = np.tile(GRAVITY, (n, 1))
    # Setting off: 0 -> 1.35 m/s forward in 1.2 s (minimum jerk, peak 2.1 m/s^2) at 10 s.
    tau = np.clip((t - 10.0) / 1.2, 0.0, 1.0)
    accel[:, 0] += 1.35 * 30.0 * tau ** 2 * (1.0 - tau) ** 2 / 1.2
    orientation_filter = OrientationFilter(config)
    tilts = []
    for k in range(n):
        orientation_filter.update_imu(t[k], accel[k], np.zeros(3))
        tilts.append(math.degrees(math.acos(min(1.0, orientation_filter.rotation_matrix[2, 2]))))
    return max(tilts), tilts[-1]


def test_the_tail_of_a_walking_start_is_held_out_of_the_tilt():
    held, held_end = max_tilt_after_walking_start(OrientationFilterConfig())
    unheld, _ = max_tilt_after_walking_start(OrientationFilterConfig(accel_hold=0.0))
    # Without the hold the averaged acceleration's tail passes the gates and tilts the
    # filter by about 2 deg; with it a third of that, and the tilt recovers once standing.
    assert unheld > 1.5
    assert held < 0.4 * unheld
    assert held_end < 0.05


def tilt_after_wrong_start(config):
    n = int(30 * RATE_HZ)
    t = np.arange(n) / RATE_HZ
    accel = np.tile(GRAVITY, (n, 1))
    # The first sample says 30 deg of roll, every later one level: a persistent outlier
    # that only the outlier patience lets in.
    accel[0] = Rotation.from_euler('x', 30.0, degrees=True).inv().apply(GRAVITY)
    orientation_filter = OrientationFilter(config)
    for k in range(n):
        orientation_filter.update_imu(t[k], accel[k], np.zeros(3))
    return math.degrees(math.acos(min(1.0, orientation_filter.rotation_matrix[2, 2])))


def test_the_hold_does_not_delay_recovering_from_a_wrong_start():
    held = tilt_after_wrong_start(OrientationFilterConfig())
    unheld = tilt_after_wrong_start(OrientationFilterConfig(accel_hold=0.0))
    assert held < 2.0
    assert held <= unheld + 0.1


def test_magnetic_disturbance_is_rejected():
    t, truth, rates = tumbling_truth(60.0, seed=5)
    accel = truth.inv().apply(GRAVITY)
    mag = truth.inv().apply(FIELD)
    disturbed = (t > 20.0) & (t < 35.0)
    mag[disturbed] += np.array([30e-6, -20e-6, 10e-6])
    config = OrientationFilterConfig(accel_max_turn_rate=10.0)
    _, estimates = run_filter(config, t, accel, rates, mag)
    errors = np.degrees((estimates * truth.inv()).magnitude())
    assert errors[disturbed].max() < 1.0
    # The same disturbance, with the gates wide open, pulls the heading.
    loose = OrientationFilterConfig(accel_max_turn_rate=10.0, mag_magnitude_gate=1.0,
                                    mag_inclination_gate=1.5)
    _, estimates = run_filter(loose, t, accel, rates, mag)
    assert np.degrees((estimates * truth.inv()).magnitude())[disturbed].max() > 5.0


def test_planar_compass_heading_with_tilt():
    n = int(40 * RATE_HZ)
    t = np.arange(n) / RATE_HZ
    # A board tilted 8 deg while turning slowly about the vertical.
    yaw_rate = 0.15
    truth = Rotation.from_euler('z', (yaw_rate * t)[:, None]) * Rotation.from_euler(
        'x', 8.0, degrees=True)
    rates = np.tile([0.0, 0.0, 0.0], (n, 1))
    rates[:] = Rotation.from_euler('x', 8.0, degrees=True).inv().apply([0.0, 0.0, yaw_rate])
    accel = truth.inv().apply(GRAVITY)
    mag = truth.inv().apply(FIELD)
    mag[:, 2] = np.nan
    config = OrientationFilterConfig(planar_mag_inclination=math.radians(67.8))
    _, estimates = run_filter(config, t, accel, rates, mag)
    errors = np.degrees((estimates * truth.inv()).magnitude())
    assert errors[int(5 * RATE_HZ):].max() < 1.0


def tilted_compass_walk(tilt_deg, start_yaw_deg, duration_s, axis='y', sway_deg=0.0,
                        noise=0.0, seed=0, turn_rate=0.5, turn_from_s=5.0):
    """Return t, truth, accel, rates and 2D compass readings of a tilted board that turns."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(duration_s * RATE_HZ)) / RATE_HZ
    yaw = math.radians(start_yaw_deg) + turn_rate * np.clip(t - turn_from_s, 0.0, None)
    # A hip's gait sways the tilt at the step rate.
    tilt = math.radians(tilt_deg) + math.radians(sway_deg) * np.sin(2 * math.pi * 1.8 * t)
    truth = Rotation.from_euler('z', yaw[:, None]) * Rotation.from_euler(axis, tilt[:, None])
    rates = np.vstack([(truth[:-1].inv() * truth[1:]).as_rotvec() * RATE_HZ, np.zeros((1, 3))])
    accel = truth.inv().apply(GRAVITY) + rng.normal(0, 0.02 if noise else 0.0, (t.size, 3))
    mag = truth.inv().apply(FIELD) + rng.normal(0, noise, (t.size, 3))
    mag[:, 2] = np.nan
    return t, truth, accel, rates, mag


def run_planar(t, accel, rates, mag, covariance=None, until_s=math.inf):
    orientation_filter = OrientationFilter(
        OrientationFilterConfig(planar_mag_inclination=math.radians(67.8)))
    for k in range(t.size):
        if t[k] > until_s:
            break
        orientation_filter.update_imu(t[k], accel[k], rates[k])
        if k % 2 == 0:
            orientation_filter.update_mag(t[k], mag[k], covariance)
    return orientation_filter


def test_a_2d_compass_tilted_past_the_root_boundary_takes_its_heading_from_a_turn():
    # Tilted 30 deg, more than 90 deg less the 67.8 deg inclination, a reading fits two z.
    # Until session 23 the smaller was taken: facing 230-310 deg the heading went ~180 off.
    for start_yaw in (0.0, 90.0, 240.0, 270.0, 300.0):
        t, truth, accel, rates, mag = tilted_compass_walk(30.0, start_yaw, 30.0)
        standing = run_planar(t, accel, rates, mag, until_s=4.9)
        assert not standing.heading_initialized
        # Facing 240 or 300 deg a tilt error would turn each reading's heading by more than
        # six times as much: none is used.
        assert standing.planar_heading_ambiguous or standing.mag_ill_conditioned > 0
        turned = run_planar(t, accel, rates, mag)
        assert turned.heading_initialized and not turned.planar_heading_ambiguous
        error = math.degrees((turned.orientation * truth[-1].inv()).magnitude())
        assert error < 1.0, (start_yaw, error)


def test_a_2d_compass_swaying_through_the_root_boundary_keeps_its_heading():
    # Swaying 8 deg about a 25 deg tilt crosses the boundary (22.2 deg) at every step. With
    # the driver's covariance, the readings of the little the compass sees there were taken
    # as an uncalibrated magnetometer and the heading started afresh from the next one; 40
    # of 72 start headings ended more than 10 deg off (none after session 23).
    covariance = np.eye(3) * (0.3e-6) ** 2
    errors = []
    for start_yaw in range(0, 360, 30):
        t, truth, accel, rates, mag = tilted_compass_walk(
            25.0, start_yaw, 30.0, axis='x', sway_deg=8.0, noise=0.3e-6, seed=start_yaw)
        orientation_filter = run_planar(t, accel, rates, mag, covariance)
        errors.append(math.degrees((orientation_filter.orientation * truth[-1].inv()).magnitude()))
        # Only before the first reference field, which a small reading is judged against,
        # is one still taken as untrusted.
        assert orientation_filter.mag_untrusted <= 5
        assert orientation_filter.mag_ill_conditioned > 100
    assert max(errors) < 5.0, errors


def test_an_uncalibrated_2d_compass_is_untrusted_not_ill_conditioned():
    # Its 1-sigma is judged against what a level 2D compass sees (the reference field's
    # horizontal part): against the whole field, a reading good to only half its size
    # passed as merely small, and the heading was not started afresh when the calibration
    # came (the review of session 23).
    board = Rotation.from_euler('z', 40.0, degrees=True)
    accel, reading = board.inv().apply(GRAVITY), board.inv().apply(FIELD)
    reading[2] = np.nan
    measured = math.hypot(reading[0], reading[1])
    good, bad = (np.eye(3) * (share * measured) ** 2 for share in (0.01, 0.5))
    orientation_filter = OrientationFilter(
        OrientationFilterConfig(planar_mag_inclination=math.radians(67.8)))
    for k in range(1000):
        orientation_filter.update_imu(k / RATE_HZ, accel, np.zeros(3))
        if k % 2 == 0:
            orientation_filter.update_mag(k / RATE_HZ, reading, good if k < 500 else bad)
    assert orientation_filter.mag_untrusted == 250
    assert orientation_filter.mag_ill_conditioned == 0
    assert orientation_filter._mag_untrusted_seen


def test_a_2d_compass_leaving_the_two_root_tilt_is_no_longer_called_ambiguous():
    # Tilted 30 deg facing 270 (two roots), then 21 deg, within 3 deg of the boundary, where
    # a reading is used only once the board has stayed there 2 s, and turning: the status
    # said "a turn tells them apart" for good (the review of session 23).
    t = np.arange(3000) / RATE_HZ
    tilt = np.radians(np.where(t < 3, 30.0, np.where(t < 5, 30.0 - 4.5 * (t - 3), 21.0)))
    yaw = math.radians(270.0) + 0.5 * np.clip(t - 5.0, 0.0, None)
    truth = Rotation.from_euler('z', yaw[:, None]) * Rotation.from_euler('y', tilt[:, None])
    rates = np.vstack([(truth[:-1].inv() * truth[1:]).as_rotvec() * RATE_HZ, np.zeros((1, 3))])
    mag = truth.inv().apply(FIELD)
    mag[:, 2] = np.nan
    standing = run_planar(t, truth.inv().apply(GRAVITY), rates, mag, until_s=2.9)
    assert standing.planar_heading_ambiguous
    entering = run_planar(t, truth.inv().apply(GRAVITY), rates, mag, until_s=5.5)
    assert not entering.planar_heading_ambiguous and not entering.heading_initialized
    assert entering.mag_ill_conditioned > 0
    held = run_planar(t, truth.inv().apply(GRAVITY), rates, mag)
    assert held.heading_initialized
    error = math.degrees((held.orientation * truth[-1].inv()).magnitude())
    assert error < 1.0, error


def test_bad_input_is_skipped_and_counted():
    orientation_filter = OrientationFilter()
    assert orientation_filter.update_imu(0.0, GRAVITY, np.zeros(3))
    assert not orientation_filter.update_imu(0.01, [np.nan, 0, 9.8], np.zeros(3))
    assert not orientation_filter.update_imu(0.0, GRAVITY, np.zeros(3))
    assert not orientation_filter.update_imu(0.02, np.zeros(3), np.zeros(3))
    assert not orientation_filter.update_mag(0.02, [np.inf, 1.0, 1.0])
    assert orientation_filter.rejected_inputs == 4
    assert np.all(np.isfinite(orientation_filter.orientation.as_quat()))


def test_invalid_configuration_is_refused():
    with pytest.raises(OrientationFilterError):
        OrientationFilter(OrientationFilterConfig(accel_noise=0.0))


def test_uncalibrated_readings_are_left_out_and_calibrated_ones_restart_the_heading():
    # A still, level board facing 30 deg: first 5 s of an uncalibrated magnetometer (its
    # hard iron turns the reading by tens of degrees; the calibration node widens its
    # covariance to the field's size), then calibrated readings.
    yaw = math.radians(30.0)
    body = Rotation.from_euler('z', yaw)
    true_reading = body.inv().apply(FIELD)
    raw_reading = true_reading + np.array([25e-6, -10e-6, 5e-6])
    noise_cov = np.eye(3) * (0.2e-6) ** 2
    uncalibrated_cov = noise_cov + np.eye(3) * float(raw_reading @ raw_reading)
    orientation_filter = OrientationFilter(OrientationFilterConfig())
    accel = body.inv().apply(GRAVITY)
    for k in range(1000):
        t = k / RATE_HZ
        orientation_filter.update_imu(t, accel, np.zeros(3))
        if k % 2 == 0:
            reading, cov = ((raw_reading, uncalibrated_cov) if t < 5.0
                            else (true_reading, noise_cov))
            orientation_filter.update_mag(t, reading, cov)
        if t < 5.0:
            assert not orientation_filter.heading_initialized
    assert orientation_filter.mag_untrusted == 250
    assert orientation_filter.heading_initialized
    assert abs(math.degrees(orientation_filter.heading - yaw)) < 0.5
    # Without a covariance every reading counts, and the raw one set the heading wrong.
    plain = OrientationFilter(OrientationFilterConfig())
    plain.update_imu(0.0, accel, np.zeros(3))
    plain.update_mag(0.0, raw_reading)
    assert abs(math.degrees(plain.heading - yaw)) > 10.0


def resting_then_tumbling(rest_s, duration_s, seed):
    """Return t, rotations and rates: ``rest_s`` still at the start, then the tumble."""
    t, truth, rates = tumbling_truth(duration_s, seed)
    rest = int(rest_s * RATE_HZ)
    still = Rotation.concatenate([truth[0]] * rest)
    return (np.arange(t.size + rest) / RATE_HZ, Rotation.concatenate([still, truth]),
            np.vstack([np.zeros((rest, 3)), rates]))


def test_startup_rest_zeroes_a_raw_gyro():
    # A raw analog gyro's zero-rate offset: a few deg/s per axis (SENSORS.md, sensor_errors).
    bias = np.radians([2.0, -3.0, 3.5])
    t, truth, rates = resting_then_tumbling(2.0, 60.0, seed=5)
    rng = np.random.default_rng(6)
    accel = truth.inv().apply(GRAVITY) + rng.normal(0, 0.02, (t.size, 3))
    gyro = rates + bias + rng.normal(0, 0.003, (t.size, 3))
    mag = truth.inv().apply(FIELD)
    tilt_errors = {}
    for zeroing in (False, True):
        config = OrientationFilterConfig(startup_gyro_bias=zeroing, accel_max_turn_rate=10.0)
        orientation_filter, estimates = run_filter(config, t, accel, gyro, mag)
        up = estimates.inv().apply([0.0, 0.0, 1.0])
        true_up = truth.inv().apply([0.0, 0.0, 1.0])
        tilt = np.degrees(np.arccos(np.clip(np.sum(up * true_up, axis=1), -1.0, 1.0)))
        tilt_errors[zeroing] = float(np.sqrt(np.mean(tilt[int(5 * RATE_HZ):] ** 2)))
        if zeroing:
            np.testing.assert_allclose(orientation_filter.gyro_bias, bias, atol=1e-3)
            assert 1.0 <= orientation_filter.startup_bias_time < 2.0
            errors = np.degrees((estimates * truth.inv()).magnitude())
            assert errors[int(5 * RATE_HZ):].max() < 2.0
        else:
            assert orientation_filter.startup_bias_time is None
            np.testing.assert_array_equal(orientation_filter.gyro_bias, np.zeros(3))
    # Uncorrected, the offset tilts the filter faster than gravity pulls it back, and the
    # innovation gate then turns most tilt corrections away.
    assert tilt_errors[False] > 5.0 * tilt_errors[True]


def test_startup_zeroing_waits_for_a_rest():
    # Moving from the first sample: no window of rest, so no bias (the motion is not an
    # offset); the rest after it sets the bias.
    t, truth, rates = tumbling_truth(10.0, seed=7)
    bias = np.radians([1.0, 1.0, -2.0])
    gyro = np.vstack([rates, np.zeros((300, 3))]) + bias
    accel = np.vstack([truth.inv().apply(GRAVITY), np.tile(truth[-1].inv().apply(GRAVITY),
                                                           (300, 1))])
    orientation_filter = OrientationFilter(OrientationFilterConfig(startup_gyro_bias=True))
    for k in range(t.size):
        orientation_filter.update_imu(t[k], accel[k], gyro[k])
    assert orientation_filter.startup_bias_time is None
    for k in range(t.size, gyro.shape[0]):
        orientation_filter.update_imu(k / RATE_HZ, accel[k], gyro[k])
    assert orientation_filter.startup_bias_time >= t[-1] + 1.0
    np.testing.assert_allclose(orientation_filter.gyro_bias, bias, atol=1e-9)
