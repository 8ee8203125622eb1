"""
Foot-mounted ZUPT INS on real closed-loop walks.

Data: x-io Technologies Gait-Tracking (https://github.com/xioTechnologies/Gait-Tracking),
MIT licence, short_walk.csv (NGIMU on the foot, 400 Hz, deg/s and g, about 25 m loop).
"""
from calib3d_ros.navigation.evaluation import closed_loop_error
from calib3d_ros.navigation.zupt_ins import shoe_statistic, ZuptConfig, ZuptError, ZuptIns
import numpy as np
import pytest

STANDARD_GRAVITY = 9.80665


def test_xio_short_walk_closes_the_loop(shared_data):
    data = np.loadtxt(shared_data / 'xio_gait_tracking' / 'short_walk.csv', delimiter=',',
                      skiprows=1)
    t, gyro, accel = data[:, 0], np.radians(data[:, 1:4]), data[:, 4:7] * STANDARD_GRAVITY
    ins = ZuptIns()
    positions = []
    for k in range(t.size):
        ins.update_imu(t[k], accel[k], gyro[k])
        positions.append(ins.position)
    # The recording repeats 205 rows verbatim (same stamp, same values): skipped, not
    # integrated twice.
    assert ins.rejected_inputs == int(np.sum(np.diff(t) <= 0))
    horizontal = closed_loop_error(np.array(positions), horizontal=True)
    full = closed_loop_error(np.array(positions), horizontal=False)
    assert 20.0 < horizontal.distance_m < 30.0
    # Measured 0.99 % horizontal / 1.8 % 3D (the x-io authors report 0.33 % 3D): the height
    # drifts on this walk, the OpenShoe walks close within 0.4 % (bench).
    assert horizontal.final_error_percent < 1.3
    assert full.final_error_percent < 2.0
    assert 25 <= ins.step_count <= 40


def test_standing_still_stays_put_and_moving_is_not_stance():
    rng = np.random.default_rng(0)
    ins = ZuptIns()
    for k in range(2000):
        ins.update_imu(k / 200.0, np.array([0.0, 0.0, 9.81]) + rng.normal(0, 0.005, 3),
                       np.array([0.002, -0.001, 0.0005]) + rng.normal(0, 0.001, 3))
    assert ins.aligned and ins.stance
    assert np.linalg.norm(ins.position) < 1e-3
    np.testing.assert_allclose(ins.gyro_bias, [0.002, -0.001, 0.0005], atol=3e-4)
    swinging = shoe_statistic(np.tile([3.0, 0.0, 12.0], (3, 1)), np.tile([0.0, 3.0, 0.0], (3, 1)),
                              9.81, 0.01, np.radians(0.1))
    assert swinging > ZuptConfig().detector_threshold


def test_bad_samples_are_skipped():
    ins = ZuptIns()
    assert ins.update_imu(0.0, [0.0, 0.0, 9.81], [0.0, 0.0, 0.0])
    assert not ins.update_imu(0.01, [np.nan, 0.0, 9.81], [0.0, 0.0, 0.0])
    assert not ins.update_imu(0.0, [0.0, 0.0, 9.81], [0.0, 0.0, 0.0])
    assert ins.rejected_inputs == 2
    with pytest.raises(ZuptError):
        ZuptIns(ZuptConfig(detector_window=0))


def test_simulated_foot_walk_perfect_and_calibrated_sensors():
    from calib3d_ros.navigation.dead_reckoning import DeadReckoningConfig, run_dead_reckoning
    from calib3d_ros.navigation.evaluation import evaluate_trajectory
    from calib3d_ros.simulation.scenarios import simulate_scenario

    recording = simulate_scenario('foot_walk', 0)
    truth = recording.truth
    calibration = recording.true_calibration
    config = DeadReckoningConfig(mode='zupt')
    errors = {}
    for label, accel, gyro in (
            ('perfect', truth.specific_force_body, truth.angular_velocity_body),
            ('calibrated', calibration['accel'].apply(recording.accel),
             calibration['gyro'].apply(recording.gyro)),
            ('raw', recording.accel, recording.gyro)):
        positions, _, dr = run_dead_reckoning(recording.imu_t, accel, gyro, config=config)
        errors[label] = evaluate_trajectory(recording.imu_t, positions, truth.t,
                                            truth.position).final_error_percent
        assert abs(dr.step_count - truth.step_times.size) <= 2
    # Measured 0.02 % / 0.03 % / 2.9 % of about 60 m.
    assert errors['perfect'] < 0.2
    assert errors['calibrated'] < 0.3
    assert errors['raw'] > 3.0 * errors['calibrated']
