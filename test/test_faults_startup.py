"""
Bad input at start-up of the calibration node: a reason, a fresh start, never a traceback.

Two defects the fuzzing run found (an infinite sample count that crashed the loader, a
YAML alias bomb that expanded to gigabytes) and the out-of-range start parameter found by
the bad-input matrix are fixed and stay regression tests.
"""
import os
from pathlib import Path
import subprocess
import sys

from calib3d_ros.ros.calibration_processor import CalibrationProcessor
from calib3d_ros.storage.calibration_file import CalibrationFileError, load_calibration
import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
# Valid in every field but one: YAML's .inf where the schema expects a sample count.
INFINITE_SAMPLE_COUNT = """version: 1
mag: {sensor: mag, model: full, offset: [0.0, 0.0, 0.0],
      matrix: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
      field: 5.0e-05, samples_used: .inf}
complete: true
"""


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


def test_a_yaml_alias_bomb_is_refused_before_it_expands(tmp_path):
    path = tmp_path / 'calibration.yaml'
    levels = ['a0: &a0 [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]']
    for level in range(1, 9):
        levels.append(f'a{level}: &a{level} [' + ', '.join([f'*a{level - 1}'] * 9) + ']')
    path.write_text('version: 1\n' + '\n'.join(levels) + '\n')
    with pytest.raises(CalibrationFileError, match='aliases are not allowed'):
        load_calibration(path)


@pytest.mark.parametrize('module', ['inemo_driver_node', 'bodyguard_driver_node'])
def test_a_driver_refuses_an_out_of_range_start_parameter_in_one_line(module):
    command = [sys.executable, '-m', f'calib3d_ros.ros.{module}', '--ros-args',
               '-p', 'poll_period_s:=5.0', '-p', 'port:=/nonexistent/port']
    result = subprocess.run(command, capture_output=True, text=True, timeout=60, cwd=REPO_ROOT)
    assert result.returncode == 1
    assert 'Traceback' not in result.stderr
    assert 'refusing to start' in result.stderr and 'poll_period_s' in result.stderr


def test_a_publish_caught_by_ctrl_c_is_a_clean_shutdown_and_other_errors_are_not():
    # rclpy fails a publish in flight once Ctrl-C has shut the context down ("publisher's
    # context is invalid"): the board nodes' main must exit 0 then, and still raise an
    # error met while the context is up.
    import rclpy
    from calib3d_ros.ros.node_runner import run_node

    class QuietNode:
        def __init__(self):
            self.shut = False

        def shutdown(self):
            self.shut = True

        def destroy_node(self):
            pass

    def publish_after_shutdown(node):
        rclpy.shutdown()
        raise RuntimeError("Failed to publish: publisher's context is invalid")

    def fail_while_running(node):
        raise RuntimeError('a real bug')

    assert run_node(QuietNode, args=[], spin=publish_after_shutdown) == 0
    with pytest.raises(RuntimeError, match='a real bug'):
        run_node(QuietNode, args=[], spin=fail_while_running)


def test_a_simulated_port_never_replaces_a_file_or_a_device_link(tmp_path):
    # Found in review (session 21): port:=<an existing file> was replaced by the symlink and
    # deleted at the end; a folder that does not exist raised a traceback.
    from calib3d_ros.simulation.pty_link import PtyBoardRunner
    precious = tmp_path / 'precious'
    precious.write_text('keep me')
    device_link = tmp_path / 'by-id'
    device_link.symlink_to(precious)
    for port in (precious, device_link, tmp_path / 'no' / 'such' / 'folder'):
        with pytest.raises(ValueError, match='port'):
            PtyBoardRunner(board=None, link_path=str(port)).start()
    assert precious.read_text() == 'keep me' and device_link.is_symlink()
    stale = tmp_path / 'stale'
    stale.symlink_to(tmp_path / 'pty_gone_long_ago')
    runner = PtyBoardRunner(board=None, link_path=str(stale))
    try:
        runner._open()
        assert os.path.realpath(stale) == runner.slave_path
    finally:
        runner._close()
    command = [sys.executable, '-m', 'calib3d_ros.ros.sim_board_node', '--ros-args',
               '-p', 'mode:=pty', '-p', f'port:={precious}']
    result = subprocess.run(command, capture_output=True, text=True, timeout=60, cwd=REPO_ROOT)
    assert result.returncode == 1 and 'Traceback' not in result.stderr
    assert 'not a link to a pseudo-terminal' in result.stderr
    assert precious.read_text() == 'keep me'


@pytest.mark.parametrize('module', ['calibration_node', 'dead_reckoning_node', 'sim_board_node',
                                    'inemo_driver_node', 'bodyguard_driver_node'])
def test_a_node_asked_for_help_prints_it_and_does_not_start(module, capsys):
    # calibration_node --help started the node (and loaded and saved its file).
    import importlib
    main = importlib.import_module(f'calib3d_ros.ros.{module}').main
    assert main([module, '--help']) == 0
    out = capsys.readouterr().out
    assert 'usage:' in out and 'docs/parameters.md' in out
    from calib3d_ros.ros.node_runner import printed_help
    assert not printed_help(object, [module, '--ros-args', '-p', 'frame_id:=--help'])
