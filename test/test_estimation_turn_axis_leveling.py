"""The accelerometer levelled from the gyro's turn axis: a hip board that keeps its tilt."""
from calib3d_ros.estimation.turn_axis_leveling import (
    _Average, MAX_OFFSET, MEMORY_S, MIN_STRAIGHT_S, MIN_TURNING_S, TurnAxisLeveler)
from calib3d_ros.ros.calibration_processor import CalibrationProcessor
from calib3d_ros.simulation.scenarios import simulate_scenario
import numpy as np
import pytest


def _tilt_error_deg(recording, accel):
    up = recording.truth.rotation[:150].inv().apply([0.0, 0.0, 1.0]).mean(axis=0)
    up /= np.linalg.norm(up)
    return float(np.degrees(np.arccos(np.clip(accel @ up / np.linalg.norm(accel), -1, 1))))


@pytest.mark.parametrize('name, seed', [('hip_out_and_back', 2), ('hip_open_path', 3),
                                        ('hip_walk_loop', 1)])
def test_gesture_walk_levels_the_accelerometer(name, seed):
    recording = simulate_scenario(name, seed, duration_s=60.0)
    truth = recording.true_calibration['gyro']
    gyro = (recording.gyro - truth.offset) @ truth.matrix.T
    leveler = TurnAxisLeveler()
    for k, t in enumerate(recording.imu_t):
        leveler.update(t, recording.accel[k], gyro[k])
    estimate = leveler.estimate()
    assert estimate is not None and estimate.accepted and estimate.extra['turn_axis']
    assert estimate.model == 'offset' and np.allclose(estimate.matrix, np.eye(3))
    standing = recording.accel[:150].mean(axis=0)
    raw_error = _tilt_error_deg(recording, standing)
    levelled_error = _tilt_error_deg(recording, estimate.apply(standing))
    # Measured: raw 1.2-3.3 deg, levelled 0.28-0.35 deg (the walker's mean lean is left).
    assert levelled_error < 0.5 and levelled_error < 0.5 * raw_error
    # Standing, the levelled magnitude is g: the scale along up is folded into the offset.
    assert np.linalg.norm(estimate.apply(standing)) == pytest.approx(9.80665, abs=0.05)
    # The stated 1-sigma covers the tilt error (horizontal offsets over g, in rad).
    sigma_deg = np.degrees(np.hypot(*estimate.offset_stddev[:2]) / 9.80665)
    assert levelled_error < 3.0 * sigma_deg


def test_float_averages_equal_the_numpy_formulas_to_the_bit():
    # _Average keeps Python floats for speed; its sums must be the numpy ones exactly.
    rng = np.random.default_rng(4)
    average = _Average()
    weight, total, square = 0.0, np.zeros(3), np.zeros((3, 3))
    for dt, value in zip(rng.choice([0.01, 0.01, 0.0125, 0.2], 2000),
                         rng.normal(scale=5.0, size=(2000, 3))):
        average.add(*value.tolist(), dt)
        decay = np.exp(-dt / MEMORY_S)
        weight = weight * decay + dt
        total = total * decay + dt * value
        square = square * decay + dt * np.outer(value, value)
    assert average.weight == weight
    assert np.array_equal(average.total, total) and np.array_equal(average.square, square)
    mean = total / weight
    assert np.array_equal(average.mean(), mean)
    assert np.array_equal(average.standard_error(), (square / weight - np.outer(mean, mean))
                          / max(1.0, weight / 0.5))


def test_no_estimate_without_turns_or_without_straight_walking():
    leveler = TurnAxisLeveler()
    rng = np.random.default_rng(2)
    t = np.arange(0.0, 60.0, 0.01)
    for ti in t:    # standing still: no turn axis to see
        leveler.update(ti, [0.3, -0.2, 9.9] + rng.normal(scale=0.05, size=3),
                       rng.normal(scale=0.002, size=3))
    assert leveler.turning_s < MIN_TURNING_S and leveler.straight_s > MIN_STRAIGHT_S
    assert leveler.estimate() is None
    spinning = TurnAxisLeveler()
    for ti in t:    # turning all the time: no straight average
        spinning.update(ti, [0.3, -0.2, 9.9], [0.0, 0.0, 1.5])
    assert spinning.straight_s < MIN_STRAIGHT_S and spinning.estimate() is None


def _feed(leveler, t0, seconds, accel, rate, rng, bounce=0.0):
    """Feed ``seconds`` of one constant motion (the bounce rides on the magnitude)."""
    t = t0 + np.arange(int(seconds * 100)) * 0.01
    direction = np.asarray(accel) / np.linalg.norm(accel)
    for ti in t:
        swing = bounce * np.sin(2.0 * np.pi * 1.8 * ti)
        leveler.update(ti, np.asarray(accel) + swing * direction
                       + rng.normal(scale=0.05, size=3), rate)
    return t[-1] + 0.01


def test_turns_on_the_spot_win_over_walking_turns():
    # The gait's rocking rectifies into a mean body rate (~0.6 deg/s here): added to a
    # walking turn's axis it tilts it 0.5 deg. A loop turns one way only, so that does not
    # cancel; the turns on the spot (the calibration gesture) give the axis instead.
    rng = np.random.default_rng(3)
    up = np.array([-0.05, -0.035, 1.0]) / np.linalg.norm([-0.05, -0.035, 1.0])
    offset = np.array([0.25, -0.3, 0.1])
    accel = 9.80665 * up + offset
    coning = np.array([0.0, 0.0101, 0.0])
    walked = TurnAxisLeveler()
    t = _feed(walked, 0.0, 12.0, accel, [0.0, 0.0, 0.0], rng, bounce=2.0)
    for _ in range(8):    # eight left turns while walking, 2 s each, straight between
        t = _feed(walked, t, 2.0, accel, 1.2 * up + coning, rng, bounce=2.0)
        t = _feed(walked, t, 12.0, accel, coning, rng, bounce=2.0)
    gesture = TurnAxisLeveler()
    t = _feed(gesture, 0.0, 2.0, accel, [0.0, 0.0, 0.0], rng)
    t = _feed(gesture, t, 5.0, accel, 1.26 * up, rng)     # a full turn each way
    t = _feed(gesture, t, 5.0, accel, -1.26 * up, rng)
    t = _feed(gesture, t, 10.0, accel, coning, rng, bounce=2.0)
    for _ in range(8):
        t = _feed(gesture, t, 2.0, accel, 1.2 * up + coning, rng, bounce=2.0)
        t = _feed(gesture, t, 12.0, accel, coning, rng, bounce=2.0)

    def tilt_error_deg(estimate):
        return float(np.degrees(np.linalg.norm(estimate.offset - offset) / 9.80665))

    # Walking turns alone still level the board, with the coning's tilt.
    assert walked.estimate() is not None and tilt_error_deg(walked.estimate()) > 0.4
    assert tilt_error_deg(gesture.estimate()) < 0.1
    assert gesture.turning_s == pytest.approx(8.0, abs=1.0)


def test_implausible_offset_is_refused():
    leveler = TurnAxisLeveler()
    for k in range(6000):
        t = k * 0.01
        turning = (k // 1000) % 2 == 0
        # The board turns about its x axis while the accelerometer says z is up.
        leveler.update(t, [0.0, 0.0, 9.81], [1.5, 0.0, 0.0] if turning else [0.0, 0.0, 0.0])
    assert leveler.turning_s > MIN_TURNING_S or leveler.estimate() is None
    assert leveler.estimate() is None or np.linalg.norm(leveler.estimate().offset) <= MAX_OFFSET


def test_processor_applies_the_levelling_on_the_hip_and_saves_it():
    recording = simulate_scenario('hip_out_and_back', 2, duration_s=60.0)
    processor = CalibrationProcessor({'calibration_file': ''}, load_file=False)
    noise = np.eye(3) * 1e-4
    events = sorted([(t, 0, k) for k, t in enumerate(recording.imu_t)]
                    + [(t, 1, k) for k, t in enumerate(recording.mag_t)])
    for t, kind, k in events:
        if kind == 0:
            processor.calibrate_imu(t, 'imu', recording.accel[k], recording.gyro[k], noise,
                                    noise)
        else:
            processor.calibrate_mag(t, 'imu', recording.mag[k], noise * 1e-10)
    processor.flush()
    accel = processor.estimates()['accel']
    assert accel.extra.get('turn_axis') and accel.model == 'offset'
    standing = recording.accel[:150].mean(axis=0)
    # With the learned (bias-only) gyro the axis carries the gyro's cross-axis error:
    # measured 1.7 deg here from 2.6 raw.
    assert _tilt_error_deg(recording, accel.apply(standing)) < _tilt_error_deg(recording,
                                                                               standing)
    assert processor.channels['accel'].last_accept_t is not None


def test_status_of_a_levelled_accelerometer_says_so():
    from calib3d_ros.estimation.calibrator_config import CalibratorConfig
    from calib3d_ros.estimation.online_calibrator import OnlineCalibrator
    recording = simulate_scenario('hip_out_and_back', 2, duration_s=60.0)
    truth = recording.true_calibration['gyro']
    gyro = (recording.gyro - truth.offset) @ truth.matrix.T
    leveler = TurnAxisLeveler()
    calibrator = OnlineCalibrator(CalibratorConfig.default('accel'))
    for k, t in enumerate(recording.imu_t):
        leveler.update(t, recording.accel[k], gyro[k])
        calibrator.add_sample(t, recording.accel[k], gyro=gyro[k])
        calibrator.update(t)
    calibrator.load(leveler.estimate())
    status = calibrator.status(recording.imu_t[-1])
    assert status.level == 'OK'
    assert status.message.startswith('levelled from the gyro turn axis (offset only)')
    assert status.values['model'] == 'offset'
    # Found in review (session 21): the state said 'rejected' beside that OK message (the
    # replay summary printed "accel: rejected ... levelled from the gyro turn axis").
    assert status.values['state'] == calibrator.state == 'levelled'
