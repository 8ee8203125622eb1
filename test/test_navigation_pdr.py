"""Pedestrian dead reckoning on simulated hip walks: perfect sensors, calibrated, raw."""
from calib3d_ros.navigation.dead_reckoning import (
    DeadReckoningConfig, DeadReckoningError, run_dead_reckoning)
from calib3d_ros.navigation.evaluation import evaluate_trajectory
from calib3d_ros.simulation.scenarios import heading_of, simulate_scenario
from conftest import calibrated_with_late_compass
import numpy as np
import pytest


@pytest.fixture(scope='module')
def walk():
    return simulate_scenario('hip_out_and_back', 1)


def run(recording, accel, gyro, mag_t, mag, **overrides):
    truth = recording.truth
    config = DeadReckoningConfig(
        declination_rad=np.radians(recording.metadata['declination_deg']),
        step_length=recording.path_length_m / truth.step_times.size, **overrides)
    positions, headings, dr = run_dead_reckoning(recording.imu_t, accel, gyro,
                                                 mag_t, mag, config)
    metrics = evaluate_trajectory(recording.imu_t, positions, truth.t, truth.position,
                                  headings, heading_of(truth))
    return metrics, dr


def test_perfect_sensors_walk_out_and_back(walk):
    truth = walk.truth
    field = truth.rotation.inv().apply(walk.earth_field_enu)
    metrics, dr = run(walk, truth.specific_force_body, truth.angular_velocity_body, truth.t,
                      field)
    assert dr.step_count == truth.step_times.size
    # Measured about 1.5 %, not the attitude (heading RMSE ~1 deg): the simulated walker
    # glides about 1 m after its last step event before the turn, which no step model sees.
    assert metrics.final_error_percent < 2.5
    assert metrics.heading_rmse_deg < 2.0


def test_calibrated_sensors_beat_raw_ones(walk):
    cal = walk.true_calibration
    mag = walk.mag.copy()
    mag[:, :cal['mag'].dim] = cal['mag'].apply(walk.mag[:, :cal['mag'].dim])
    calibrated, _ = run(walk, cal['accel'].apply(walk.accel), cal['gyro'].apply(walk.gyro),
                        walk.mag_t, mag)
    raw, _ = run(walk, walk.accel, walk.gyro, walk.mag_t, walk.mag)
    assert calibrated.final_error_percent < 3.5
    assert calibrated.heading_rmse_deg < 3.0
    assert raw.heading_rmse_deg > 2.0 * calibrated.heading_rmse_deg


def test_startup_zeroing_keeps_a_raw_gyro_offset_out_of_the_walk(walk):
    # Accelerometer and magnetometer calibrated, the gyro with its raw zero-rate offset
    # (a few deg/s): measured 69 % of distance and 116 deg heading RMSE without zeroing
    # (the tilt runs away, the compass fails its inclination gate), 0.9 % / 0.7 deg with it.
    cal = walk.true_calibration
    accel, mag = cal['accel'].apply(walk.accel), cal['mag'].apply(walk.mag)
    gyro = cal['gyro'].apply(walk.gyro) + cal['gyro'].offset
    raw, _ = run(walk, accel, gyro, walk.mag_t, mag)
    zeroed, dr = run(walk, accel, gyro, walk.mag_t, mag, startup_gyro_bias=True)
    assert raw.heading_rmse_deg > 30.0
    assert zeroed.final_error_percent < 2.5
    assert zeroed.heading_rmse_deg < 2.0
    # The walk starts with 2 s standing: the first second of it sets the bias.
    assert dr.engine.orientation_filter.startup_bias_time < 2.0
    # Within one count of the gyro's 12-bit ADC (0.24 deg/s): at rest the noise hardly
    # dithers the counts.
    np.testing.assert_allclose(dr.gyro_bias, cal['gyro'].offset, atol=np.radians(0.24))
    assert DeadReckoningConfig.from_parameters(
        {'filter.startup_gyro_bias': True}).orientation_config().startup_gyro_bias


def test_unknown_mode_or_parameter_is_refused():
    with pytest.raises(DeadReckoningError):
        DeadReckoningConfig(mode='wheel').validate()
    with pytest.raises(DeadReckoningError):
        DeadReckoningConfig.from_parameters({'filter.no_such_gain': 1.0})
    with pytest.raises(DeadReckoningError):
        DeadReckoningConfig.from_parameters({'step_length': -1.0})


def test_planar_compass_walk_with_calibrated_sensors():
    recording = simulate_scenario('compass_2d_walk', 1)
    assert np.all(np.isnan(recording.mag[:, 2]))
    cal = recording.true_calibration
    mag = recording.mag.copy()
    mag[:, :2] = cal['mag'].apply(recording.mag[:, :2])
    metrics, dr = run(recording, cal['accel'].apply(recording.accel),
                      cal['gyro'].apply(recording.gyro), recording.mag_t, mag)
    # Measured 1.2 % and 0.6 deg (Bodyguard board, HMC6352 completed with the filter's tilt).
    assert metrics.final_error_percent < 2.5
    assert metrics.heading_rmse_deg < 1.5
    assert dr.engine.orientation_filter.mag_updates > 300


def test_steps_before_the_first_trusted_heading_are_turned_into_enu(walk):
    # Calibrated sensors, but the magnetometer's readings of the first 45 s come with the
    # covariance the calibration node gives an uncalibrated one (1-sigma of a whole field):
    # the first 40 m are walked along the gyro's arbitrary start heading.
    accel, gyro, mag, covariance = calibrated_with_late_compass(walk, 45.0)
    truth = walk.truth
    config = DeadReckoningConfig(
        declination_rad=np.radians(walk.metadata['declination_deg']),
        step_length=walk.path_length_m / truth.step_times.size)
    positions, headings, dr = run_dead_reckoning(walk.imu_t, accel, gyro, walk.mag_t, mag,
                                                 config, mag_covariance=covariance)
    steps = np.linalg.norm(np.diff(truth.position[:, :2], axis=0), axis=1)
    walked = np.concatenate(([0.0], np.cumsum(steps)))
    first_trusted = walk.mag_t[walk.mag_t >= walk.mag_t[0] + 45.0][0]
    walked_before = np.interp(first_trusted, truth.t, walked)
    metrics = evaluate_trajectory(walk.imu_t, positions, truth.t, truth.position,
                                  headings, heading_of(truth))
    # Measured: 39 m of the 120 m walked before the heading was known, the track then
    # turned by 20 deg, 1.2 % of distance at the end (without the turn the test fails).
    assert walked_before > 30.0
    assert abs(dr.track_rotation) > np.radians(10.0)
    assert metrics.final_error_percent < 2.5
    # Once the track is turned the covariance forgets the unknown yaw: measured 1.9 m
    # horizontal 1-sigma for the 1.5 m final error (16 m when each step kept the pi^2).
    sigma = np.sqrt(np.trace(dr.position_covariance[:2, :2]))
    assert metrics.final_error_m < 2.0 * sigma < 20.0


def test_a_walk_picked_up_in_mid_stride_gets_its_heading_within_seconds():
    # Found in review (session 22): started in mid-gait, the tilt from one accelerometer
    # sample was 4-9 deg off, the magnetometer's reference field was taken through it, and
    # every good reading after the tilt had settled failed the inclination gate until the
    # 10 s recovery: the heading kept 10 deg of error for 12 s, 6.2 / 7.0 % of a 60 m walk.
    # The reference now waits for the tilt to settle once: 4.2 / 3.6 %.
    from calib3d_ros.simulation import person_motion
    field = person_motion.earth_field(declination_deg=0.0)
    plan = [person_motion.Segment('walk', 60.0)]
    t = np.arange(int(person_motion.resolve_plan(plan).duration * 100)) / 100
    motion = person_motion.walking_motion(t, plan, initial_heading_deg=20.0)
    mag = motion.rotation.inv().apply(field)
    matrices = motion.rotation.as_matrix()
    headings = np.arctan2(matrices[:, 1, 0], matrices[:, 0, 0])
    for start in (1000, 1013):
        part = slice(start, None)
        positions, estimated, _ = run_dead_reckoning(
            t[part], motion.specific_force_body[part], motion.angular_velocity_body[part],
            t[part], mag[part], DeadReckoningConfig(step_length=1.35 / 1.9))
        metrics = evaluate_trajectory(t[part], positions, t[part], motion.position[part],
                                      estimated, headings[part])
        assert metrics.final_error_percent < 5.0
        assert metrics.heading_rmse_deg < 5.2


def test_a_board_mounted_with_x_vertical_walks_along_its_forward_axis():
    # Found in review (session 22): the walking direction was the heading of body x, and a
    # board pitched -90 deg (x up) has none: 39 m off on a 51 m walk, 2.2 m at -85 deg.
    from calib3d_ros.simulation import person_motion
    field = person_motion.earth_field(declination_deg=0.0)
    plan = [person_motion.Segment('walk', 30.0), person_motion.Segment('turn', 90.0),
            person_motion.Segment('walk', 20.0)]
    t = np.arange(int(person_motion.resolve_plan(plan).duration * 100)) / 100
    for mount, axis in (((0.0, -90.0, 0.0), '-z'), ((0.0, -85.0, 0.0), '-z'),
                        ((0.0, 3.0, -2.0), 'x')):
        motion = person_motion.walking_motion(t, plan, initial_heading_deg=20.0,
                                              mount_euler_deg=mount)
        positions, _, _ = run_dead_reckoning(
            t, motion.specific_force_body, motion.angular_velocity_body, t,
            motion.rotation.inv().apply(field),
            DeadReckoningConfig(step_length=1.35 / 1.9, forward_axis=axis))
        metrics = evaluate_trajectory(t, positions, motion.t, motion.position)
        assert metrics.final_error_percent < 1.5, mount
    with pytest.raises(DeadReckoningError, match='forward_axis'):
        DeadReckoningConfig(forward_axis='up').validate()
