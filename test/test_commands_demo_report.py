"""The demo report's calibration table: found against the simulator's truth."""
from calib3d_ros.commands.demo import _calibration_table
from calib3d_ros.estimation.calibration_model import CalibrationEstimate
import numpy as np


def test_the_found_offset_is_compared_with_the_truth_at_the_end():
    # A gyro bias that drifted with the board's temperature: what the node learnt to the
    # end is judged against where the bias ended, not where it started.
    start, end = np.array([0.02, -0.01, 0.03]), np.array([0.021, -0.008, 0.03])
    truth = CalibrationEstimate(sensor='gyro', model='gyro', offset=start, matrix=np.eye(3),
                                field=0.0, extra={'offset_end': end.tolist()})
    found = CalibrationEstimate(sensor='gyro', model='gyro', offset=end + 1e-4,
                                matrix=np.eye(3), field=0.0,
                                offset_stddev=np.full(3, 2e-4))
    lines = _calibration_table({'gyro': found}, {'gyro': truth})
    assert 'offset true (at the end)' in lines[0]
    row = next(line for line in lines if line.startswith('| gyro |'))
    cells = [cell.strip() for cell in row.strip('|').split('|')]
    error, unit = cells[4].split()
    # 1.7e-4 rad/s is 0.0099 deg/s; against the start it would be 0.13 deg/s.
    assert float(error) < 0.02 and unit == 'deg/s'


def _cells(lines, sensor):
    row = next(line for line in lines if line.startswith(f'| {sensor} |'))
    return [cell.strip() for cell in row.strip('|').split('|')]


def test_a_levelled_offset_is_judged_by_the_direction_it_leaves():
    # A hip board's accelerometer, z up, 3 % scale error on z: levelling puts that scale
    # into the z offset (0.3 m/s^2 off the true offset), and the direction is still right.
    rng = np.random.default_rng(4)
    gravity = np.array([0.0, 0.0, 9.80665])
    true_matrix = np.diag([1.0, 1.0, 1.0 / 1.03])
    true_offset = np.array([0.1, -0.05, 0.2])
    sway = rng.normal(scale=0.05, size=(500, 3))
    raw = (gravity + sway) @ np.linalg.inv(true_matrix).T + true_offset
    levelled_offset = true_offset + np.array([0.0, 0.0, 0.03 * 9.80665])
    truth = CalibrationEstimate(sensor='accel', model='full', offset=true_offset,
                                matrix=true_matrix, field=9.80665)
    found = CalibrationEstimate(sensor='accel', model='offset', offset=levelled_offset,
                                matrix=np.eye(3), field=9.80665,
                                offset_stddev=np.array([0.05, 0.05, 0.2]))
    cells = _cells(_calibration_table({'accel': found}, {'accel': truth}, {'accel': raw}),
                   'accel')
    assert float(cells[4].split()[0]) > 0.29
    error, unit = cells[7].split()
    assert unit == 'deg' and float(error) < 0.01
    # Across the vertical only x and y count: 0.05 / 9.8 rad is 0.41 deg.
    sigma, unit = cells[8].split()
    assert unit == 'deg' and abs(float(sigma) - 0.41) < 0.02


def test_a_fitted_matrix_gets_no_offset_only_1_sigma_and_a_compass_is_judged_in_plane():
    rng = np.random.default_rng(5)
    heading = rng.uniform(0.0, 2.0 * np.pi, 400)
    field = 20e-6 * np.column_stack([np.cos(heading), np.sin(heading)])
    true_offset = np.array([5e-6, -3e-6])
    raw = np.column_stack([field + true_offset, np.full(len(field), np.nan)])
    truth = CalibrationEstimate(sensor='mag', model='ellipse', offset=true_offset,
                                matrix=np.eye(2), field=20e-6)
    # Offset 1 uT off along x on a 20 uT circle: up to 2.9 deg of heading, 2.0 deg RMS.
    found = CalibrationEstimate(sensor='mag', model='ellipse',
                                offset=true_offset + np.array([1e-6, 0.0]),
                                matrix=np.eye(2), field=20e-6,
                                offset_stddev=np.full(2, 1e-6))
    cells = _cells(_calibration_table({'mag': found}, {'mag': truth}, {'mag': raw}), 'mag')
    error, unit = cells[7].split()
    assert unit == 'deg' and abs(float(error) - 2.0) < 0.15
    assert cells[8] == '-'
    circle = CalibrationEstimate(sensor='mag', model='circle', offset=found.offset,
                                 matrix=np.eye(2), field=20e-6,
                                 offset_stddev=np.full(2, 1e-6))
    cells = _cells(_calibration_table({'mag': circle}, {'mag': truth}, {'mag': raw}), 'mag')
    # 1 uT per axis: in the plane, 1 uT across a 20 uT field is 2.86 deg.
    assert cells[8].endswith('deg') and abs(float(cells[8].split()[0]) - 2.86) < 0.05


def test_the_output_columns_stay_empty_without_samples():
    truth = CalibrationEstimate(sensor='gyro', model='gyro', offset=np.zeros(3),
                                matrix=np.eye(3), field=0.0)
    cells = _cells(_calibration_table({'gyro': truth}, {'gyro': truth}, {}), 'gyro')
    assert cells[7:] == ['-', '-']


def test_the_gyro_rate_error_is_set_against_its_published_1_sigma():
    # Turning at 1 rad/s about z with a 2 % z scale nobody estimated: 0.02 rad/s off
    # (1.15 deg/s); the published 1-sigma holds 2 % of scale and 1 % of coupling from x and
    # y each (with the defaults): sqrt(4e-4 + 2e-4) rad/s, 1.40 deg/s.
    raw = np.tile([0.01, -0.02, 1.03], (200, 1))
    truth = CalibrationEstimate(sensor='gyro', model='gyro', offset=[0.01, -0.02, 0.03],
                                matrix=np.diag([1.0, 1.0, 1.02]), field=0.0)
    found = CalibrationEstimate(sensor='gyro', model='gyro', offset=[0.01, -0.02, 0.03],
                                matrix=np.eye(3), field=0.0, offset_stddev=np.zeros(3))
    cells = _cells(_calibration_table({'gyro': found}, {'gyro': truth}, {'gyro': raw}),
                   'gyro')
    error, unit = cells[7].split()
    assert unit == 'deg/s' and abs(float(error) - 1.15) < 0.06  # (two digits)
    sigma, unit = cells[8].split()
    assert unit == 'deg/s' and abs(float(sigma) - 1.40) < 0.06


def test_a_walk_cut_short_keeps_a_third_of_it_for_the_one_off_session():
    # Found in review (session 21): demo --duration 30 froze its one-off after 60 s, that
    # is never: its one-off row was the continuous calibration under another name.
    from calib3d_ros.commands.demo import one_off_seconds
    assert one_off_seconds(0.0) == one_off_seconds(None) == 60.0
    assert one_off_seconds(400.0) == 60.0
    assert one_off_seconds(30.0) == 10.0
