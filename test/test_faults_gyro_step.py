"""
A gyro bias step (a temperature jump) is relearned at the first stop after it.

The board is on the hip of a simulated walker (``hip_walk_loop``: the calibration gesture,
a lap of about 90 m, a 5 s stop, a second lap; iNEMO V2 error models). Mid-way through the
first lap the gyro bias steps by 0.5 deg/s, far more than the temperature drift the
calibrator allows for between stops. GyroCalibrator gets the raw gyro, accel and mag as
in test_estimation_gyro_walk.py. Measured over seeds 1-12 (0.5 deg/s) and 1-3 (2 deg/s):
the new bias is within 0.1 deg/s per axis 2.3 to 4.7 s after the stop begins, and stays
within 0.16 deg/s over the next 15 s. The figures are printed (``pytest -s``) and bounded
by the assertions; docs/bad_input.md quotes them.
"""
from calib3d_ros.estimation.calibrator_config import CalibratorConfig
from calib3d_ros.estimation.gyro_calibration import GyroCalibrator
from calib3d_ros.simulation.scenarios import simulate_scenario
import numpy as np
import pytest

DEG = np.pi / 180.0
STEP_AT_S = 40.0
STEP_DIRECTION = np.array([1.0, -0.6, 0.8]) / np.linalg.norm([1.0, -0.6, 0.8])
# The stop between the laps begins 80-97 s into the recording (depends on the seed).
RECORDING_S = 115.0
# Relearned: every axis within this of the new bias, the bound a walk is held to
# (test_estimation_gyro_walk.py) and under a third of the step on its largest axis.
RELEARNED_TOLERANCE = 0.1 * DEG
# The rest detector sees a stop after 0.3-0.5 s of stillness (minimum 0.3 s, window 0.2 s),
# a rest piece needs 1 s more and refits come once a second: 1.5-2.5 s at the earliest;
# measured 2.3-4.7 s. 7 s leaves 2.3 s of margin for seeds not tried.
RELEARN_BOUND_S = 7.0
SETTLED_WINDOW_S = 15.0
# Worst measured over the 15 s after relearning: 0.113 deg/s per axis on every seed but one,
# 0.160 deg/s on seed 2 with the 2 deg/s step (the bias before the step was held to
# 0.02-0.075 deg/s). The walk after the stop moves it by the noise of the magnetometer-
# motion equations, not by what is left of the step: on that seed the z bias's own 1-sigma
# is 0.4 deg/s then. (0.113 everywhere until session 15, when two still 1 s segments that
# the old turn check had refused for noise counted.)
SETTLED_TOLERANCE = 0.2 * DEG
# The truth says the board is still: rotating slower than this, moving slower than that.
STILL_RATE = 0.02
STILL_SPEED = 0.01


def _true_bias(recording):
    """Return the (N, 3) bias of the simulated gyro at every IMU sample (temperature model)."""
    truth = recording.true_calibration['gyro']
    per_kelvin = np.asarray(truth.extra['offset_per_kelvin'])
    return truth.offset + np.outer(
        recording.temperature_c - truth.extra['reference_temperature_c'], per_kelvin)


def _first_stop_after(recording, t0, min_s=1.0):
    """Return the start of the first stretch of at least ``min_s`` still after ``t0``."""
    truth = recording.truth
    still = ((np.linalg.norm(truth.angular_velocity_body, axis=1) < STILL_RATE)
             & (np.linalg.norm(truth.velocity, axis=1) < STILL_SPEED)
             & (recording.imu_t > t0))
    edges = np.flatnonzero(np.diff(np.concatenate([[0], still.astype(int), [0]])))
    for start, end in zip(edges[::2], edges[1::2]):
        if recording.imu_t[end - 1] - recording.imu_t[start] >= min_s:
            return float(recording.imu_t[start])
    raise AssertionError('the recording has no stop after the step')


def _walk_with_a_step(seed, step_rad_s):
    """Return (times, per-axis error of the applied bias vs the truth, stop start)."""
    recording = simulate_scenario('hip_walk_loop', seed, duration_s=RECORDING_S)
    step = np.where((recording.imu_t >= STEP_AT_S)[:, None], step_rad_s * STEP_DIRECTION, 0.0)
    gyro = recording.gyro + step
    bias = _true_bias(recording) + step
    calibrator = GyroCalibrator(CalibratorConfig.default('gyro'))
    times, errors = [], []
    for index, t in enumerate(recording.imu_t):
        mag_index = recording.mag_index[index]
        calibrator.add_sample(t, gyro[index], accel_calibrated=recording.accel[index],
                              mag_calibrated=recording.mag[mag_index] if mag_index >= 0
                              else None)
        calibrator.update(t)
        if index % 10 == 0:
            times.append(t)
            errors.append(np.max(np.abs(calibrator.estimate.offset - bias[index])))
    return (np.array(times), np.array(errors), _first_stop_after(recording, STEP_AT_S),
            calibrator)


@pytest.mark.parametrize('seed, step_deg_s', [(3, 0.5), (5, 0.5), (8, 0.5), (2, 2.0)])
def test_a_gyro_bias_step_is_relearned_at_the_first_stop(seed, step_deg_s):
    times, errors, stop, calibrator = _walk_with_a_step(seed, step_deg_s * DEG)

    before = errors[(times > STEP_AT_S - 5.0) & (times < STEP_AT_S)]
    assert before.size and before.max() < RELEARNED_TOLERANCE, \
        'the test needs the bias learned before the step'
    walking = errors[(times >= STEP_AT_S) & (times < stop)]

    relearned = np.flatnonzero((times >= stop) & (errors < RELEARNED_TOLERANCE))
    assert relearned.size, 'the step was never relearned'
    relearned_at = times[relearned[0]]
    settled = errors[(times >= relearned_at) & (times < relearned_at + SETTLED_WINDOW_S)]
    print(f'\ngyro bias step {step_deg_s} deg/s at {STEP_AT_S:.0f} s (seed {seed}): error '
          f'{walking[-1] / DEG:.3f} deg/s when the walker stops at {stop:.1f} s, within '
          f'{RELEARNED_TOLERANCE / DEG:.2f} deg/s {relearned_at - stop:.2f} s later, at most '
          f'{settled.max() / DEG:.3f} deg/s over the next {SETTLED_WINDOW_S:.0f} s')
    assert relearned_at - stop <= RELEARN_BOUND_S
    assert settled.max() < SETTLED_TOLERANCE
    assert calibrator.state == 'converged'
