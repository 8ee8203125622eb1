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
