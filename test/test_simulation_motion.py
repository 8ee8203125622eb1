"""The person motion truth is self-consistent: a perfect INS reproduces it."""
from calib3d_ros.simulation import person_motion as motion
from calib3d_ros.simulation.scenarios import SCENARIOS, simulate_scenario, step_frequency_of
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

GRAVITY = np.array([0.0, 0.0, motion.GRAVITY])


@pytest.fixture(scope='module')
def recordings():
    return {name: simulate_scenario(name, 7) for name in SCENARIOS}


def integrate_orientation(truth, start, stop):
    """Integrate the body rates with a fourth-order (Magnus-type) rule per sample step."""
    dt = truth.t[1] - truth.t[0]
    rotation = truth.rotation[start]
    omega = truth.angular_velocity_body
    for k in range(start, stop):
        # Midpoint rate from a cubic through the neighbours, plus the commutator term.
        w0, w1 = omega[k], omega[k + 1]
        wm = 0.5 * (w0 + w1) - (omega[min(k + 2, len(omega) - 1)] - omega[k + 1]
                                - omega[k] + omega[max(k - 1, 0)]) / 16.0
        theta = (w0 + 4 * wm + w1) / 6.0 * dt + np.cross(w0, w1) * dt * dt / 12.0
        rotation = rotation * Rotation.from_rotvec(theta)
    return rotation


@pytest.mark.parametrize('name', ['hip_walk_loop', 'wrist_small_motion', 'full_rotations',
                                  'foot_walk'])
def test_integrated_angular_velocity_reproduces_the_orientation(recordings, name):
    truth = recordings[name].truth
    start, stop = 500, 2500  # 20 s
    error = (integrate_orientation(truth, start, stop).inv() * truth.rotation[stop]).magnitude()
    assert np.degrees(error) < 0.05


@pytest.mark.parametrize('name', ['hip_walk_loop', 'wrist_small_motion', 'foot_walk',
                                  'compass_2d_walk'])
def test_rotated_specific_force_minus_gravity_double_integrates_to_the_path(recordings, name):
    truth = recordings[name].truth
    dt = truth.t[1] - truth.t[0]
    start, stop = 1000, 1300  # 3 s
    accel = truth.rotation.apply(truth.specific_force_body) - GRAVITY
    velocity, position = truth.velocity[start].copy(), truth.position[start].copy()
    for k in range(start, stop):
        a0, a1 = accel[k], accel[k + 1]
        position += velocity * dt + (a0 / 3.0 + a1 / 6.0) * dt * dt
        velocity += 0.5 * (a0 + a1) * dt
    assert np.linalg.norm(position - truth.position[stop]) < 0.003
    assert np.linalg.norm(velocity - truth.velocity[stop]) < 0.01


@pytest.mark.parametrize('name', list(SCENARIOS))
def test_velocity_is_the_derivative_of_position(recordings, name):
    truth = recordings[name].truth
    dt = truth.t[1] - truth.t[0]
    central = (truth.position[2:] - truth.position[:-2]) / (2 * dt)
    # Central differences are second order: the residual is O(dt^2 * jerk).
    assert np.abs(central - truth.velocity[1:-1]).max() < 0.02


def test_walking_steps_at_about_1_9_hz_with_a_few_centimetres_of_bounce(recordings):
    truth = recordings['hip_walk_loop'].truth
    assert step_frequency_of(truth) == pytest.approx(1.9, abs=0.1)
    walking = np.linalg.norm(truth.velocity[:, :2], axis=1) > 1.0
    z = truth.position[walking, 2]
    window = z[2000:2200]
    assert 0.035 < window.max() - window.min() < 0.055
    vertical_accel = truth.acceleration[walking, 2]
    assert 2.0 < np.abs(vertical_accel).max() < 5.0  # ~0.3 g step harmonic


def test_standing_still_reads_gravity_up_and_no_rotation(recordings):
    truth = recordings['hip_walk_loop'].truth
    still = slice(0, 200)  # the lead-in: the person stands still
    assert np.allclose(np.linalg.norm(truth.specific_force_body[still], axis=1),
                       motion.GRAVITY, atol=1e-9)
    assert np.abs(truth.angular_velocity_body[still]).max() < 1e-12
    up_in_body = truth.rotation[0].inv().apply([0, 0, 1])
    assert truth.specific_force_body[0] == pytest.approx(motion.GRAVITY * up_in_body)


def test_a_walker_may_sway_while_standing_and_walks_the_same(recordings):
    # Postural sway at the stops (bench_standing_sway.py); the walk itself, the sensors'
    # errors and the path are those of the walker who stands still.
    still = recordings['hip_walk_loop']
    swaying = simulate_scenario('hip_walk_loop', 7, standing_sway_deg=0.5)
    assert swaying.path_length_m == pytest.approx(still.path_length_m)
    lead_in = slice(0, 200)
    rates = np.degrees(swaying.truth.angular_velocity_body[lead_in])
    assert 0.3 < np.sqrt(np.mean(rates[:, :2] ** 2)) < 2.0
    assert np.abs(still.truth.angular_velocity_body[lead_in]).max() < 1e-12
    none = simulate_scenario('hip_walk_loop', 7, standing_sway_deg=0.0)
    assert np.array_equal(none.gyro, still.gyro)
    # The sway's rates are its orientation's.
    truth = swaying.truth
    error = (integrate_orientation(truth, 0, 1500).inv() * truth.rotation[1500]).magnitude()
    assert np.degrees(error) < 0.05


def test_the_loop_closes_and_the_foot_rests_in_stance(recordings):
    loop = recordings['hip_walk_loop'].truth
    assert np.linalg.norm(loop.position[-1, :2] - loop.position[0, :2]) < 0.05
    assert 150.0 < loop.path_length < 230.0
    foot = recordings['foot_walk'].truth
    speed = np.linalg.norm(foot.velocity, axis=1)
    assert np.mean(speed == 0.0) > 0.4  # stance: exactly zero velocity
    assert np.linalg.norm(foot.position[-1, :2] - foot.position[0, :2]) < 0.05


def test_wrist_swings_about_15_degrees(recordings):
    truth = recordings['wrist_small_motion'].truth
    gravity_in_body = truth.specific_force_body / np.linalg.norm(
        truth.specific_force_body, axis=1, keepdims=True)
    still = gravity_in_body[0]
    angles = np.degrees(np.arccos(np.clip(gravity_in_body @ still, -1, 1)))
    assert 10.0 < np.percentile(angles, 99) < 35.0


def test_full_rotations_cover_the_sphere(recordings):
    truth = recordings['full_rotations'].truth
    down = truth.rotation.inv().apply([0, 0, 1])
    for axis in range(3):
        assert down[:, axis].max() > 0.95 and down[:, axis].min() < -0.95


def test_simulation_is_deterministic_and_seeds_differ():
    first = simulate_scenario('hip_out_and_back', 3, duration_s=20)
    again = simulate_scenario('hip_out_and_back', 3, duration_s=20)
    other = simulate_scenario('hip_out_and_back', 4, duration_s=20)
    assert np.array_equal(first.accel, again.accel)
    assert not np.array_equal(first.accel, other.accel)
    assert first.imu_t.size == 2000


def test_a_hip_walk_without_the_gesture_is_the_same_walk_begun_at_once(recordings):
    with_gesture = recordings['hip_walk_loop']
    walk = simulate_scenario('hip_walk_loop', 7, gesture=False)
    assert walk.path_length_m == pytest.approx(with_gesture.path_length_m)

    # The gesture is two turns on the spot (720 deg of yaw) before the first step.
    def yaw_before_first_step(recording):
        truth = recording.truth
        before = truth.t < truth.step_times[0]
        return np.degrees(np.abs(truth.angular_velocity_body[before]).sum(axis=0).max()
                          * (truth.t[1] - truth.t[0]))
    assert yaw_before_first_step(with_gesture) > 700.0
    assert yaw_before_first_step(walk) < 20.0
    assert walk.truth.step_times[0] < with_gesture.truth.step_times[0] - 10.0


def test_bad_requests_are_refused_with_a_reason():
    with pytest.raises(ValueError, match='unknown scenario'):
        simulate_scenario('moonwalk', 1)
    with pytest.raises(ValueError, match='board'):
        simulate_scenario('hip_walk_loop', 1, board='arduino')
    with pytest.raises(ValueError, match='duration'):
        simulate_scenario('hip_walk_loop', 1, duration_s=0.1)
