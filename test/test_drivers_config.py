"""The shipped parameter files load into the nodes, and the entry points run as processes."""
from pathlib import Path
import subprocess
import sys

from calib3d_ros.ros.bodyguard_driver_node import BodyguardDriverNode
from calib3d_ros.ros.inemo_driver_node import InemoDriverNode
from calib3d_ros.ros.sim_board_node import SimBoardNode
import pytest
import rclpy
from rclpy.context import Context
import yaml

CONFIG = Path(__file__).resolve().parents[1] / 'config'


NODES = [(InemoDriverNode, 'inemo'), (BodyguardDriverNode, 'bodyguard'),
         (SimBoardNode, 'sim_board')]


@pytest.mark.parametrize('node_class, name', NODES)
def test_parameter_file_matches_the_declared_parameters(node_class, name):
    path = CONFIG / f'{name}.yaml'
    context = Context()
    rclpy.init(context=context, args=['--ros-args', '--params-file', str(path)])
    try:
        node = node_class(context=context)
        flat = {}

        def walk(prefix, block):
            for key, value in block.items():
                if isinstance(value, dict):
                    walk(prefix + key + '.', value)
                else:
                    flat[prefix + key] = value
        walk('', yaml.safe_load(path.read_text())['/**']['ros__parameters'])
        for key, value in flat.items():
            assert node.get_parameter(key).value == value, key
        undeclared = [k for k in flat if not node.has_parameter(k)]
        assert not undeclared
        if hasattr(node, 'shutdown'):
            node.shutdown()
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


def test_sim_board_runs_as_a_process_and_exits_at_the_end():
    command = [sys.executable, '-m', 'calib3d_ros.ros.sim_board_node', '--ros-args',
               '-p', 'scenario:=full_rotations', '-p', 'duration_s:=2.0', '-p', 'speed:=10.0',
               '-p', 'exit_at_end:=true']
    result = subprocess.run(command, capture_output=True, text=True, timeout=60,
                            cwd=Path(__file__).resolve().parents[1])
    assert result.returncode == 0, result.stderr
    assert 'scenario finished' in result.stderr


def test_driver_process_without_a_board_keeps_trying(tmp_path):
    port = tmp_path / 'missing'
    command = [sys.executable, '-m', 'calib3d_ros.ros.inemo_driver_node', '--ros-args',
               '-p', f'port:={port}', '-p', 'reopen.max_backoff_s:=0.2']
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               text=True, cwd=Path(__file__).resolve().parents[1])
    try:
        with pytest.raises(subprocess.TimeoutExpired):
            process.wait(timeout=3.0)  # a missing port is not a crash
    finally:
        process.terminate()
        process.wait(timeout=10)
