"""
Bad input at start-up of the calibration node: a reason, a fresh start, never a traceback.

A defect the fuzzing run found is pinned as a strict xfail, so it turns into a failure to
clean up (remove the mark) once fixed; the out-of-range start parameter, found by the
bad-input matrix, is fixed and stays a regression test.
"""
from pathlib import Path
import subprocess
import sys

from calib3d_ros.ros.calibration_processor import CalibrationProcessor
import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
# Valid in every field but one: YAML's .inf where the schema expects a sample count.
INFINITE_SAMPLE_COUNT = """version: 1
mag: {sensor: mag, model: full, offset: [0.0, 0.0, 0.0],
      matrix: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
      field: 5.0e-05, samples_used: .inf}
complete: true
"""


@pytest.mark.xfail(strict=True, raises=OverflowError, reason=(
    'known defect: CalibrationEstimate does int(samples_used), which raises OverflowError '
    'for .inf; load_calibration only turns ValueError/TypeError into a one-line reason'))
def test_a_calibration_file_with_an_infinite_count_gives_a_fresh_start(tmp_path):
    path = tmp_path / 'calibration.yaml'
    path.write_text(INFINITE_SAMPLE_COUNT)
    processor = CalibrationProcessor({'calibration_file': str(path)})
    assert processor.file_level == 'WARN' and 'starting fresh' in processor.file_message
    assert processor.estimates()['mag'].model == 'identity'


def test_an_out_of_range_parameter_at_start_is_one_line_without_traceback(tmp_path):
    command = [sys.executable, '-m', 'calib3d_ros.ros.calibration_node', '--ros-args',
               '-p', 'mag.window_size:=1',
               '-p', f'calibration_file:={tmp_path / "calibration.yaml"}']
    result = subprocess.run(command, capture_output=True, text=True, timeout=60, cwd=REPO_ROOT)
    assert result.returncode != 0
    assert 'Traceback' not in result.stderr
    assert 'mag.window_size' in result.stderr
