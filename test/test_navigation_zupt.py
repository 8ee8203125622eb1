"""
Foot-mounted ZUPT INS on real closed-loop walks.

Data: x-io Technologies Gait-Tracking (https://github.com/xioTechnologies/Gait-Tracking),
MIT licence: short_walk.csv and long_walk.csv (NGIMU on the foot, 400 Hz, deg/s and g, loops
of about 25 m and 60 m). OpenShoe (https://github.com/bratekai/IMU--INS--OpenShoe), ISC
licence: Measurement_100521_2 and _30 (MicroStrain 3DM-GX2 in the sole, 250 Hz, g and rad/s,
loops of about 80 m that end within 1 cm of the start). Every walk starts and ends at rest at
the same spot, so the final position is the error.
"""
import math

from calib3d_ros.navigation.evaluation import closed_loop_error
from calib3d_ros.navigation.zupt_ins import shoe_statistic, ZuptConfig, ZuptError, ZuptIns
from conftest import calibrated_with_late_compass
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
# x-io short 0.12 / 0.56, 25.1 m, 27; x-io long 0.31 / 0.56, 61.9 m, 44;
# OpenShoe _2 0.10 / 0.52, 82.2 m, 55; OpenShoe _30 0.22 / 0.67, 82.0 m, 59.
# Goal (issue 6): <= 0.7 % of the distance. The x-io authors report 0.33 % / 0.70 % (3D) for
# their non-causal method. Before the heel-strike hold-off and the height gain guard (ZuptIns
# docstring) the x-io 3D errors were 1.52 % and 1.02 %, and heel strikes split a stance in
# two (84 stance phases on the long walk).
WALKS = [
    ('xio', 'short_walk', (23.0, 27.0), 0.3, 0.7, (22, 32)),
    ('xio', 'long_walk', (57.0, 65.0), 0.45, 0.7, (38, 50)),
    ('openshoe', 'Measurement_100521_2', (79.0, 85.0), 0.25, 0.7, (50, 64)),
    ('openshoe', 'Measurement_100521_30', (79.0, 85.0), 0.35, 0.8, (50, 64)),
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
    # settling motion: 0.66 % horizontal (measured), against 0.12 % with it (test above).
    t, accel, gyro = load_xio(shared_data, 'short_walk')
    ins, positions = run_walk(t, accel, gyro, ZuptConfig(zaru=False))
    assert ins.zaru_updates == 0
    assert closed_loop_error(positions, horizontal=True).final_error_percent > 0.45


@pytest.mark.parametrize('change', [{'impact_holdoff': 0.0},
                                    {'height_from_horizontal_zupt': True}])
def test_xio_short_walk_height_needs_both_stance_guards(shared_data, change):
    # Measured final height: +0.14 m with both guards, +0.25 m without the heel-strike
    # hold-off, +0.26 m with the horizontal residual's gain to the height (+0.37 m with
    # neither): the 3D error 0.56 % becomes 1.05 % / 1.03 %.
    t, accel, gyro = load_xio(shared_data, 'short_walk')
    _, guarded = run_walk(t, accel, gyro)
    _, unguarded = run_walk(t, accel, gyro, ZuptConfig(**change))
    assert abs(guarded[-1, 2]) < 0.2
    assert unguarded[-1, 2] > guarded[-1, 2] + 0.08
    assert closed_loop_error(unguarded).final_error_percent > 0.9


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


def test_no_stance_until_the_hold_off_after_an_impact():
    # A heel strike: one sample of 8 m/s^2 upward on a foot at rest (4 m/s^2 in the two
    # intervals the trapezoid spreads it over). The detector itself passes again once the
    # impact has left its 3-sample window; the stance waits for the hold-off after sample 401.
    stances = {}
    for holdoff in (0.1, 0.0):
        ins = ZuptIns(ZuptConfig(impact_holdoff=holdoff))
        flags = []
        for k in range(600):
            accel = [0.0, 0.0, 9.81 + (8.0 if k == 400 else 0.0)]
            ins.update_imu(k / 200.0, accel, [0.0, 0.0, 0.0])
            flags.append(ins.stance)
        stances[holdoff] = np.array(flags)
    assert stances[0.1][399] and stances[0.0][399]
    assert stances[0.0][410]
    assert not np.any(stances[0.1][400:421])
    assert np.all(stances[0.1][421:])


def test_bad_samples_are_skipped():
    ins = ZuptIns()
    assert ins.update_imu(0.0, [0.0, 0.0, 9.81], [0.0, 0.0, 0.0])
    assert not ins.update_imu(0.01, [np.nan, 0.0, 9.81], [0.0, 0.0, 0.0])
    assert not ins.update_imu(0.0, [0.0, 0.0, 9.81], [0.0, 0.0, 0.0])
    assert ins.rejected_inputs == 2
    with pytest.raises(ZuptError):
        ZuptIns(ZuptConfig(detector_window=0))
    for bad in ({'impact_holdoff': -0.1}, {'impact_accel_threshold': 0.0}):
        with pytest.raises(ZuptError):
            ZuptIns(ZuptConfig(**bad))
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


def test_a_heading_found_after_the_alignment_turns_the_walk_into_enu():
    from calib3d_ros.navigation.dead_reckoning import DeadReckoningConfig, run_dead_reckoning
    from calib3d_ros.simulation.scenarios import simulate_scenario

    # The magnetometer is not trusted during the alignment and the first 20 s (the covariance
    # the calibration node gives one it has not calibrated), then it is.
    recording = simulate_scenario('foot_walk', 0)
    accel, gyro, mag, covariance = calibrated_with_late_compass(recording, 20.0)
    config = DeadReckoningConfig(mode='zupt',
                                 declination_rad=np.radians(recording.metadata['declination_deg']))
    positions, headings, dr = run_dead_reckoning(recording.imu_t, accel, gyro, recording.mag_t,
                                                 mag, config, mag_covariance=covariance)
    truth = recording.truth
    true_positions = np.column_stack([np.interp(recording.imu_t, truth.t, truth.position[:, k])
                                      for k in range(2)])
    errors = np.linalg.norm(positions[:, :2] - true_positions, axis=1)
    assert dr.track_rotation is not None and abs(dr.track_rotation) > np.radians(10.0)
    assert dr.heading_absolute
    # Measured: turned by -176 deg; before that the walk ran the wrong way (35 m off at
    # 20 s), over the second half it is within 0.19 m of the truth.
    before = np.searchsorted(recording.imu_t, recording.mag_t[0] + 19.0)
    assert errors[before] > 5.0
    assert errors[recording.imu_t.size // 2:].max() < 0.5


def test_the_magnetometer_uncertainty_bound_is_the_dead_reckonings_in_zupt_too():
    # Found in review (session 22): zupt used the class default 0.25 whatever the node's
    # filter.mag_max_relative_stddev said, so a setting that admits these readings in pdr
    # never gave the foot a heading.
    from calib3d_ros.navigation.dead_reckoning import DeadReckoning, DeadReckoningConfig
    gravity, field = np.array([0.0, 0.0, 9.80665]), np.array([0.0, 18.5e-6, -45.9e-6])
    covariance = np.eye(3) * (0.4 * np.linalg.norm(field)) ** 2
    for bound, expected in ((1.0, True), (0.25, False)):
        for mode in ('pdr', 'zupt'):
            dead_reckoning = DeadReckoning(DeadReckoningConfig(
                mode=mode, mag_max_relative_stddev=bound))
            for k in range(300):
                dead_reckoning.update_mag(k / 100, field, covariance)
                dead_reckoning.update_imu(k / 100, gravity, np.zeros(3))
            assert dead_reckoning.heading_absolute is expected, (mode, bound)


def test_a_tilt_error_does_not_lock_every_stance_out():
    # Found in review (session 22): the impact hold-off judged the acceleration the INS's
    # attitude made of the specific force. 16 deg of tilt error leaked 3 m/s^2 of gravity
    # into it at rest, every sample became a heel strike, and no stance came to level the
    # INS: started in mid-stride (18.7 deg off at the alignment), the 64 m loop ended
    # 4.7 km off with no stance; with the gyro clipped at 250 deg/s, 19 km and 2 stances.
    from calib3d_ros.simulation import person_motion
    plan = person_motion.rectangle_loop(18.0, 9.0)
    t = np.arange(int(person_motion.foot_plan_duration(plan) * 100)) / 100.0
    motion = person_motion.foot_motion(t, plan)
    clipped = np.clip(motion.angular_velocity_body, -math.radians(250), math.radians(250))
    for start, gyro, max_error in ((630, motion.angular_velocity_body, 10.0),
                                   (0, clipped, 30.0)):
        ins = ZuptIns(ZuptConfig())
        for k in range(start, t.size):
            ins.update_imu(t[k], motion.specific_force_body[k], gyro[k])
        error = np.linalg.norm(ins.position - (motion.position[-1] - motion.position[start]))
        # Measured: 4.4 m and 47 stances of 50; 12.8 m and 51.
        assert error < max_error and ins.step_count >= 40


def test_the_yaw_uncertainty_after_a_magnetometer_heading_is_the_readings():
    # Found in review (session 22): the alignment's 1e-6 rad^2 stayed the yaw's variance
    # whatever the readings' covariance said: 0.11 deg published for a heading whose
    # readings were good to 1.5 deg or to 30 deg.
    from calib3d_ros.navigation.dead_reckoning import DeadReckoning, DeadReckoningConfig
    gravity, field = np.array([0.0, 0.0, 9.80665]), np.array([0.0, 18.5e-6, -45.9e-6])
    horizontal = np.hypot(field[0], field[1])
    for heading_sigma_deg in (1.5, 10.0):
        relative = math.radians(heading_sigma_deg) * horizontal / np.linalg.norm(field)
        covariance = np.eye(3) * (relative * np.linalg.norm(field)) ** 2
        for late in (False, True):
            dead_reckoning = DeadReckoning(DeadReckoningConfig(
                mode='zupt', mag_max_relative_stddev=1.0))
            for k in range(500):
                if not late or k > 200:
                    dead_reckoning.update_mag(k / 100, field, covariance)
                dead_reckoning.update_imu(k / 100, gravity, np.zeros(3))
            assert dead_reckoning.heading_absolute
            yaw_sigma = math.degrees(math.sqrt(dead_reckoning.orientation_covariance[2, 2]))
            assert yaw_sigma == pytest.approx(heading_sigma_deg, rel=0.1), late
