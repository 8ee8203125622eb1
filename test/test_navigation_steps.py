"""
Step detection on the Oxford step-counter validation recordings; pendulum and Weinberg lengths.

Data: Oxford Step Counter DataSet (https://github.com/Oxford-step-counter/DataSet,
validation/), CC-BY-4.0; used unchanged from ../shared/data/oxford_step_counter.
"""
from calib3d_ros.navigation.step_detection import (
    count_steps, pendulum_step_length, StepDetectionError, StepDetector, StepDetectorConfig,
    weinberg_step_length)
from calib3d_ros.simulation import person_motion
from calib3d_ros.simulation.scenarios import simulate_scenario
import numpy as np
import pytest

# File, true step count (the dataset's ground-truth column at the end).
OXFORD = [('user1_hand_1506421989895.csv', 326), ('user1_frontpocket_1506422223341.csv', 327),
          ('user2_backpocket_1506422483834.csv', 337)]


@pytest.mark.parametrize('name, true_steps', OXFORD)
def test_counts_steps_of_real_phone_walks(shared_data, name, true_steps):
    data = np.loadtxt(shared_data / 'oxford_step_counter' / name, delimiter=',')
    assert int(data[-1, 5]) == true_steps
    t = (data[:, 0] - data[0, 0]) * 1e-9
    steps = count_steps(t, data[:, 1:4])
    # Within 2 %: better than the phone's own hardware counter on these walks (column 7).
    assert abs(len(steps) - true_steps) <= 0.02 * true_steps
    assert all(np.diff([s.t for s in steps]) >= StepDetectorConfig().min_step_interval)


def test_synthetic_bounce_gives_one_step_per_cycle_and_weinberg_length():
    rate = 100.0
    t = np.arange(int(60 * rate)) / rate
    frequency = 1.9
    amplitude = 3.0
    accel = np.zeros((t.size, 3))
    accel[:, 2] = 9.80665 + amplitude * np.sin(2 * np.pi * frequency * t)
    config = StepDetectorConfig(step_length_model='weinberg', step_length_constant=0.5)
    steps = count_steps(t, accel, config)
    assert abs(len(steps) - 60 * frequency) <= 2
    # The filter attenuates the 1.9 Hz bounce a little; the length follows the range.
    lengths = np.array([s.length for s in steps[2:]])
    ranges = np.array([s.acceleration_range for s in steps[2:]])
    np.testing.assert_allclose(lengths, 0.5 * ranges ** 0.25)
    assert 1.2 * amplitude < np.median(ranges) < 2.0 * amplitude


def _bounce_walk(step_length, leg_length, frequency, seconds=30.0, rate=100.0):
    """Return (t, accel) of a trunk rising trunk_bounce(step, leg) once per step."""
    t = np.arange(int(seconds * rate)) / rate
    rise = person_motion.trunk_bounce(step_length, leg_length)
    accel = np.zeros((t.size, 3))
    accel[:, 2] = 9.80665 + 0.5 * rise * (2 * np.pi * frequency) ** 2 \
        * np.cos(2 * np.pi * frequency * t)
    return t, accel


@pytest.mark.parametrize('step_length, leg_length, frequency',
                         [(0.71, 0.92, 1.9), (0.60, 0.85, 2.1), (0.85, 1.0, 1.7)])
def test_pendulum_length_inverts_the_trunk_rise_at_any_cadence(
        step_length, leg_length, frequency):
    t, accel = _bounce_walk(step_length, leg_length, frequency)
    steps = count_steps(t, accel, StepDetectorConfig(leg_length=leg_length))
    lengths = np.array([s.length for s in steps[5:]])
    # The detector's low-pass gain is divided out and the cadence averaged over four steps.
    np.testing.assert_allclose(np.median(lengths), step_length, rtol=0.01)
    assert np.ptp(lengths) < 0.01 * step_length
    # Weinberg with the constant that fits the 1.9 Hz walker sees only the bounce.
    weinberg = count_steps(t, accel, StepDetectorConfig(step_length_model='weinberg'))
    if frequency != 1.9:
        assert abs(np.median([s.length for s in weinberg[5:]]) / step_length - 1.0) > 0.03


def test_vertical_range_leaves_the_sideways_sway_out():
    # A trunk that also sways sideways once per stride: |a| picks up the sway's square at the
    # step frequency, which fills the bounce's troughs; the vertical channel does not.
    step_length, leg_length, frequency = 0.71, 0.92, 1.9
    t, accel = _bounce_walk(step_length, leg_length, frequency)
    accel[:, 1] = 0.02 * (np.pi * frequency) ** 2 * np.sin(np.pi * frequency * t)
    config = StepDetectorConfig(leg_length=leg_length)
    lengths = {key: [step.length for step in count_steps(t, accel, config, vertical)]
               for key, vertical in (('magnitude', None), ('vertical', accel[:, 2]))}
    assert len(lengths['magnitude']) == len(lengths['vertical'])
    vertical_error = np.median(lengths['vertical'][5:]) / step_length - 1.0
    magnitude_error = np.median(lengths['magnitude'][5:]) / step_length - 1.0
    # Measured: +0.003 % and -0.28 % (the sway's square raises the troughs of |a|).
    assert abs(vertical_error) < 0.001
    assert magnitude_error < -0.002


def test_pendulum_step_length_edges():
    assert pendulum_step_length(0.0, 0.5, 0.9, 3.0) == 0.0
    assert pendulum_step_length(4.0, 0.0, 0.9, 3.0) == 0.0
    # A range no pendulum of this leg can make is capped at the rise of a leg length.
    assert pendulum_step_length(1e6, 0.5, 0.9, 3.0) == pytest.approx(2 * 1.25 * 0.9)
    with pytest.raises(StepDetectionError):
        StepDetectorConfig(step_length_model='stride').validate()
    with pytest.raises(StepDetectionError):
        StepDetectorConfig(leg_length=0.0).validate()
    with pytest.raises(person_motion.MotionError):
        person_motion.trunk_bounce(3.0, 0.9)


def test_simulated_walkers_step_length_from_their_leg():
    # A short-legged walker bounces more for the same step; its own leg length recovers it.
    recording = simulate_scenario('hip_out_and_back', 1)
    truth = recording.truth
    leg = truth.extra['leg_length_m']
    assert abs(leg / person_motion.LEG_LENGTH_M - 1.0) > 0.05
    steps = count_steps(recording.imu_t, truth.specific_force_body,
                        StepDetectorConfig(leg_length=leg))
    distance = sum(s.length for s in steps)
    assert len(steps) == len(truth.step_times)
    assert abs(distance / truth.path_length - 1.0) < 0.02
    default = count_steps(recording.imu_t, truth.specific_force_body)
    assert sum(s.length for s in default) / distance - 1.0 > 0.02


def test_fixed_step_length_and_standing_still():
    t = np.arange(1000) / 100.0
    still = np.tile([0.0, 0.0, 9.80665], (t.size, 1))
    assert count_steps(t, still) == []
    detector = StepDetector(StepDetectorConfig(step_length=0.7))
    accel = np.zeros((t.size, 3))
    accel[:, 2] = 9.80665 + 3.0 * np.sin(2 * np.pi * 2.0 * t)
    lengths = {s.length for s in (detector.update(a, b) for a, b in zip(t, accel)) if s}
    assert lengths == {0.7}


def test_a_weak_last_step_in_rhythm_counts_and_a_lone_bump_does_not():
    rate = 100.0
    frequency = 1.9
    t = np.arange(int(20 * rate)) / rate
    amplitude = np.where(t < 10.0, 3.0, 0.0)
    # Slowing down: the last step bounces a fifth as much, right after the others; 5 s later
    # the same weak bump out of any rhythm (shifting on the spot).
    amplitude[(t >= 10.0) & (t < 10.0 + 1.0 / frequency)] = 0.6
    amplitude[(t >= 15.0) & (t < 15.0 + 1.0 / frequency)] = 0.6
    accel = np.zeros((t.size, 3))
    accel[:, 2] = 9.80665 + amplitude * np.sin(2 * np.pi * frequency * t)
    steps = count_steps(t, accel, StepDetectorConfig(step_length=0.7))
    strong = count_steps(t, accel, StepDetectorConfig(step_length=0.7, trailing_threshold=1.0))
    assert len(strong) == 19
    assert len(steps) == len(strong) + 1
    assert 10.0 < steps[-1].t < 10.0 + 1.0 / frequency
    assert steps[-1].acceleration_range < steps[-2].acceleration_range
    # The closing step moves the trunk about half a step; the others keep their length.
    assert steps[-1].length == pytest.approx(0.35)
    assert {s.length for s in steps[:-1]} == {0.7}
    with pytest.raises(StepDetectionError):
        StepDetector(StepDetectorConfig(trailing_threshold=0.0))
    with pytest.raises(StepDetectionError):
        StepDetector(StepDetectorConfig(trailing_window=(1.4, 0.6)))
    with pytest.raises(StepDetectionError):
        StepDetector(StepDetectorConfig(trailing_step_fraction=1.5))


def test_bad_input_and_configuration():
    detector = StepDetector()
    assert detector.update(0.0, [np.nan, 0.0, 9.8]) is None
    assert detector.update(0.1, [0.0, 0.0, 9.8]) is None
    assert detector.update(0.05, [0.0, 0.0, 9.8]) is None
    assert detector.rejected_inputs == 2
    assert weinberg_step_length(-1.0, 0.5) == 0.0
    with pytest.raises(StepDetectionError):
        StepDetectorConfig(peak_threshold=0.0, valley_threshold=0.5).validate()


@pytest.mark.parametrize('frequency, length', [(1.2, 0.5), (1.6, 0.5), (1.8, 0.45)])
def test_a_slow_walk_whose_bounce_stays_under_the_peak_threshold_is_walked(frequency, length):
    # Found in review (session 22): at 0.6-0.8 m/s the simulator's pendulum gait peaks
    # under peak_threshold, and not one step was counted (40 m walked, 0 m travelled). Weak
    # peaks in a walking rhythm now count; measured 77 / 77 / 86 steps of 80 / 80 / 88 and
    # 1.3-1.6 % of the distance off, the faster walks unchanged to the bit.
    from calib3d_ros.navigation.dead_reckoning import DeadReckoningConfig, run_dead_reckoning
    speed = frequency * length
    plan = [person_motion.Segment('walk', 40.0)]
    t = np.arange(int(person_motion.resolve_plan(plan, speed=speed).duration * 100)) / 100.0
    motion = person_motion.walking_motion(t, plan, speed=speed, step_frequency=frequency,
                                          initial_heading_deg=30.0)
    field = person_motion.earth_field(declination_deg=0.0)
    _, _, dead_reckoning = run_dead_reckoning(
        t, motion.specific_force_body, motion.angular_velocity_body, t,
        motion.rotation.inv().apply(field), DeadReckoningConfig())
    assert abs(dead_reckoning.step_count - motion.step_times.size) <= 0.06 * motion.step_times.size
    walked = motion.extra['walked_distance_m']
    assert abs(dead_reckoning.distance_travelled - walked) < 0.03 * walked
    # Standing, swaying by up to 6 deg with the accelerometer's noise: no rhythm, no step.
    for sway_deg in (1.0, 6.0):
        still = [person_motion.Segment('stop', 60.0)]
        t = np.arange(int(person_motion.resolve_plan(still).duration * 100)) / 100.0
        standing = person_motion.walking_motion(t, still, standing_sway_deg=sway_deg,
                                                rng=np.random.default_rng(1))
        accel = standing.specific_force_body + np.random.default_rng(2).normal(
            scale=0.05, size=standing.specific_force_body.shape)
        assert count_steps(t, accel) == []
