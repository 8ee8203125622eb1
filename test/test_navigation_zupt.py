"""
Foot-mounted ZUPT INS on real closed-loop walks.

Data: x-io Technologies Gait-Tracking (https://github.com/xioTechnologies/Gait-Tracking),
MIT licence: short_walk.csv and long_walk.csv (NGIMU on the foot, 400 Hz, deg/s and g, loops
of about 25 m and 60 m). OpenShoe (https://github.com/bratekai/IMU--INS--OpenShoe), ISC
licence: Measurement_100521_2 and _30 (MicroStrain 3DM-GX2 in the sole, 250 Hz, g and rad/s,
loops of about 80 m that end within 1 cm of the start). Every walk starts and ends at rest at
the same spot, so the final position is the error.
"""
from calib3d_ros.navigation.evaluation import closed_loop_error
from calib3d_ros.navigation.zupt_ins import shoe_statistic, ZuptConfig, ZuptError, ZuptIns
import numpy as np
import pytest

STANDARD_GRAVITY = 9.80665


def load_xio(folder, name):
    """Return t (s), accel (m/s^2), gyro (rad/s) of an x-io gait-tracking walk."""
    data = np.loadtxt(folder / 'xio_gait_tracking' / f'{name}.csv', delimiter=',', skiprows=1)
    return data[:, 0], data[:, 4:7] * STANDARD_GRAVITY, np.radians(data[:, 1:4])


def load_openshoe(folder, name):
    """Return t (s), accel (m/s^2), gyro (rad/s) of an OpenShoe walk (format in SOURCE.txt)."""
    path = folder / 'openshoe_microstrain_loops' / f'{name}_data_inert.txt'
    tokens = path.read_text().split()[32:]
    rows = np.array(tokens[:len(tokens) // 17 * 17]).reshape(-1, 17)
    t = rows[:, 10].astype(float)
    return (t - t[0], rows[:, 1:4].astype(float) * STANDARD_GRAVITY,
            rows[:, 4:7].astype(float))


def run_walk(t, accel, gyro, config=None):
    ins = ZuptIns(config)
    positions = np.empty((t.size, 3))
    for k in range(t.size):
        ins.update_imu(t[k], accel[k], gyro[k])
        positions[k] = ins.position
    return ins, positions


# Measured (horizontal / 3D % of the path length, path m, stance phases):
# x-io short 0.31 / 1.52, 24.6 m, 32; x-io long 0.22 / 1.02, 59.6 m, 84;
# OpenShoe _2 0.12 / 0.30, 81.3 m, 60; OpenShoe _30 0.26 / 0.45, 81.3 m, 59.
# Goal (issue 6): <= 0.7 % of the distance. The x-io authors report 0.33 % / 0.70 % (3D) for
# their non-causal method. The height is what keeps the x-io 3D errors above 0.7 %: it drifts
# about 1 cm a stride, with either sign depending on the sensor (bench/results and the
# ZuptIns docstring).
WALKS = [
    ('xio', 'short_walk', (23.0, 26.5), 0.45, 1.8, (26, 38)),
    ('xio', 'long_walk', (57.0, 64.0), 0.40, 1.2, (75, 95)),
    ('openshoe', 'Measurement_100521_2', (79.0, 84.0), 0.30, 0.45, (55, 66)),
    ('openshoe', 'Measurement_100521_30', (79.0, 84.0), 0.40, 0.60, (55, 66)),
]


@pytest.mark.parametrize('source,name,distance,horizontal_max,full_max,steps', WALKS)
def test_real_walks_close_the_loop(shared_data, source, name, distance, horizontal_max,
                                   full_max, steps):
    loader = load_xio if source == 'xio' else load_openshoe
    t, accel, gyro = loader(shared_data, name)
    ins, positions = run_walk(t, accel, gyro)
    if source == 'xio':
        # These recordings repeat rows verbatim (same stamp, same values): skipped, not
        # integrated twice.
        assert ins.rejected_inputs == int(np.sum(np.diff(t) <= 0))
    horizontal = closed_loop_error(positions, horizontal=True)
    full = closed_loop_error(positions, horizontal=False)
    assert distance[0] < horizontal.distance_m < distance[1]
    assert horizontal.final_error_percent < horizontal_max
    assert full.final_error_percent < full_max
    assert steps[0] <= ins.step_count <= steps[1]
    # Every walk starts with a rest longer than the alignment: the standstill blocks after it
    # refine the gyro bias.
    assert ins.zaru_updates > 0


def test_xio_short_walk_without_the_standstill_bias(shared_data):
    # Without the zero angular rate update the bias is the first second's mean, which holds a
    # settling motion: 0.93 % horizontal, the figure before issue 6 (measured), against 0.31 %
    # with it (test above).
    t, accel, gyro = load_xio(shared_data, 'short_walk')
    ins, positions = run_walk(t, accel, gyro, ZuptConfig(zaru=False))
    assert ins.zaru_updates == 0
    assert closed_loop_error(positions, horizontal=True).final_error_percent > 0.7


def test_standing_still_stays_put_and_moving_is_not_stance():
    rng = np.random.default_rng(0)
    ins = ZuptIns()
    for k in range(2000):
        ins.update_imu(k / 200.0, np.array([0.0, 0.0, 9.81]) + rng.normal(0, 0.005, 3),
                       np.array([0.002, -0.001, 0.0005]) + rng.normal(0, 0.001, 3))
    assert ins.aligned and ins.stance and ins.standstill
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
    for bad in ({'zaru_noise': 0.0}, {'standstill_window': -1.0},
                {'gyro_noise_density': float('nan')}, {'standstill_gate': 0.0}):
        with pytest.raises(ZuptError):
            ZuptIns(ZuptConfig(**bad))


def test_simulated_foot_walks_perfect_and_calibrated_sensors():
    from calib3d_ros.navigation.dead_reckoning import DeadReckoningConfig, run_dead_reckoning
    from calib3d_ros.navigation.evaluation import evaluate_trajectory
    from calib3d_ros.simulation.scenarios import simulate_scenario

    config = DeadReckoningConfig(mode='zupt')
    errors = {'perfect': [], 'calibrated': [], 'raw': []}
    # Three seeds: one walk's loop error moves by 0.2 % with the draw of the sensor noise.
    for seed in range(3):
        recording = simulate_scenario('foot_walk', seed)
        truth = recording.truth
        calibration = recording.true_calibration
        for label, accel, gyro in (
                ('perfect', truth.specific_force_body, truth.angular_velocity_body),
                ('calibrated', calibration['accel'].apply(recording.accel),
                 calibration['gyro'].apply(recording.gyro)),
                ('raw', recording.accel, recording.gyro)):
            positions, _, dr = run_dead_reckoning(recording.imu_t, accel, gyro, config=config)
            errors[label].append(evaluate_trajectory(recording.imu_t, positions, truth.t,
                                                     truth.position).final_error_percent)
            assert abs(dr.step_count - truth.step_times.size) <= 2
    median = {label: float(np.median(values)) for label, values in errors.items()}
    # Measured medians 0.07 % / 0.20 % / 2.6 % of about 60 m (before issue 6: 0.07 / 0.35).
    assert median['perfect'] < 0.15
    assert median['calibrated'] < 0.3
    assert median['raw'] > 3.0 * median['calibrated']
