"""
``colcon build`` installs the layout ``ros2 run`` and ``ros2 launch`` expect.

The package is built into a temporary prefix; the test then checks the ament index marker,
``share/calib3d_ros`` and the executables in ``lib/calib3d_ros``, and starts them.
"""
import os
from pathlib import Path
import shutil
import signal
import subprocess
import sys
import time

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
PACKAGE = 'calib3d_ros'
NODE_EXECUTABLES = ('calibration_node', 'dead_reckoning_node', 'inemo_driver',
                    'bodyguard_driver', 'sim_board')
EXECUTABLES = NODE_EXECUTABLES + ('calib3d',)


@pytest.fixture(scope='module')
def install_prefix(tmp_path_factory):
    """Build the package with colcon into a fresh prefix and return its package prefix."""
    colcon = Path(sys.executable).with_name('colcon')
    if not colcon.exists():
        pytest.skip('colcon is not installed in this environment')
    work = tmp_path_factory.mktemp('colcon')
    source = work / 'src' / PACKAGE
    shutil.copytree(REPO_ROOT, source, ignore=shutil.ignore_patterns(
        '.venv', '.git', 'build', 'install', 'log', '__pycache__', '*.egg-info', 'bags',
        '.pytest_cache', '.hypothesis'))
    env = dict(os.environ, PATH=f'{colcon.parent}{os.pathsep}{os.environ.get("PATH", "")}')
    result = subprocess.run(
        [str(colcon), '--log-base', str(work / 'log'), 'build', '--base-paths', str(work / 'src'),
         '--build-base', str(work / 'build'), '--install-base', str(work / 'install')],
        cwd=work, env=env, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    return work / 'install' / PACKAGE


def _installed_env(prefix):
    site_packages = next((prefix / 'lib').glob('python3*/site-packages'))
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join([str(site_packages), env.get('PYTHONPATH', '')])
    env['AMENT_PREFIX_PATH'] = os.pathsep.join([str(prefix), env.get('AMENT_PREFIX_PATH', '')])
    return env


def test_installed_layout(install_prefix):
    marker = install_prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / PACKAGE
    assert marker.is_file(), 'ament index marker missing: ros2 run would not find the package'
    share = install_prefix / 'share' / PACKAGE
    assert (share / 'package.xml').is_file()
    assert list((share / 'config').glob('*.yaml')), 'no config installed'
    assert list((share / 'launch').glob('*.launch.py')), 'no launch file installed'
    for name in EXECUTABLES:
        executable = install_prefix / 'lib' / PACKAGE / name
        assert executable.is_file() and os.access(executable, os.X_OK), f'{name} not installed'


def test_installed_cli_runs(install_prefix):
    executable = install_prefix / 'lib' / PACKAGE / 'calib3d'
    result = subprocess.run([str(executable), '--help'], env=_installed_env(install_prefix),
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    for command in ('fit', 'replay', 'simulate', 'evaluate', 'demo'):
        assert command in result.stdout


@pytest.mark.parametrize('name', NODE_EXECUTABLES)
def test_installed_node_starts_and_stops_cleanly(install_prefix, name, tmp_path):
    executable = install_prefix / 'lib' / PACKAGE / name
    arguments = [str(executable), '--ros-args', '-r', f'__ns:=/install_test_{name}']
    if name == 'calibration_node':
        arguments += ['-p', f'calibration_file:={tmp_path / "calibration.yaml"}']
    if name in ('inemo_driver', 'bodyguard_driver'):
        arguments += ['-p', f'port:={tmp_path / "no_such_port"}']
    process = subprocess.Popen(arguments, env=_installed_env(install_prefix),
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        time.sleep(3.0)
        assert process.poll() is None, f'{name} exited early:\n{process.stdout.read()}'
        process.send_signal(signal.SIGINT)
        output, _ = process.communicate(timeout=20)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    assert process.returncode == 0, f'{name} exit code {process.returncode}:\n{output}'
    assert 'Traceback' not in output, output
