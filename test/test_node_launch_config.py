"""The launch file parses and names real executables; config/calibration*.yaml load as is."""
import ast
import importlib.util
from pathlib import Path

from calib3d_ros.ros.bag_replay import parse_parameters_file
from calib3d_ros.ros.calibration_node import CalibrationNode
from calib3d_ros.ros.calibration_processor import validate_parameters
import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
LAUNCH_FILE = REPO_ROOT / 'launch' / 'calib3d.launch.py'
CALIBRATION_CONFIGS = sorted((REPO_ROOT / 'config').glob('calibration*.yaml'))


def _launch_constant(name):
    tree = ast.parse(LAUNCH_FILE.read_text(), filename=str(LAUNCH_FILE))
    for node in tree.body:
        if isinstance(node, ast.Assign) and node.targets[0].id == name:
            return ast.literal_eval(node.value)
    raise AssertionError(f'{name} not found in {LAUNCH_FILE}')


def _console_scripts():
    tree = ast.parse((REPO_ROOT / 'setup.py').read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Dict):
            for key, value in zip(node.keys, node.values):
                if isinstance(key, ast.Constant) and key.value == 'console_scripts':
                    return {entry.split('=')[0].strip() for entry in ast.literal_eval(value)}
    raise AssertionError('no console_scripts in setup.py')


def test_launch_file_compiles_and_names_existing_executables_and_configs():
    compile(LAUNCH_FILE.read_text(), str(LAUNCH_FILE), 'exec')
    scripts = _console_scripts()
    boards = _launch_constant('BOARDS')
    assert set(boards) == {'inemo', 'bodyguard', 'sim'}
    for driver, driver_config, calibration_config in boards.values():
        assert driver in scripts
        assert (REPO_ROOT / 'config' / driver_config).is_file()
        assert (REPO_ROOT / 'config' / calibration_config).is_file()
    assert {'calibration_node', 'dead_reckoning_node'} <= scripts
    assert set(_launch_constant('ARGUMENTS')) == {
        'board', 'placement', 'namespace', 'port', 'use_sim_time', 'calibration_file',
        'driver', 'clock'}
    from calib3d_ros.simulation.scenarios import SCENARIOS
    assert {name for name in _launch_constant('SIM_SCENARIOS').values() if name} <= \
        set(SCENARIOS)


@pytest.mark.skipif(importlib.util.find_spec('launch_ros') is None,
                    reason='launch / launch_ros are not installable from PyPI here')
def test_launch_description_builds():
    spec = importlib.util.spec_from_file_location('calib3d_launch', LAUNCH_FILE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert module.generate_launch_description().entities


@pytest.mark.parametrize('config', CALIBRATION_CONFIGS, ids=lambda p: p.name)
def test_calibration_config_is_accepted_by_the_node(config, rclpy_context, tmp_path):
    params = parse_parameters_file(config)
    validate_parameters(params)
    # Loaded the way ros2 run / launch loads it: a wrong type (1 for 1.0) fails here.
    node = CalibrationNode(context=rclpy_context, cli_args=[
        '--ros-args', '--params-file', str(REPO_ROOT / 'config' / 'calibration.yaml'),
        '--params-file', str(config), '-p', f'calibration_file:={tmp_path / "c.yaml"}'])
    try:
        for sensor, block in params.items():
            if not isinstance(block, dict):
                continue
            for name, value in block.items():
                assert node.get_parameter(f'{sensor}.{name}').value == value
    finally:
        node.destroy_node()


def test_every_placement_names_an_overlay_that_exists():
    placements = _launch_constant('PLACEMENTS')
    assert set(placements) == {'hip', 'trunk', 'wrist', 'foot'}
    for overlay in placements.values():
        assert overlay is None or (REPO_ROOT / 'config' / overlay).is_file()


def test_the_wrist_and_foot_overlays_reach_both_nodes(rclpy_context, tmp_path):
    # Loaded as the launch file loads them, after the base files: their '/**/<node>'
    # sections must reach the node of that name only.
    from calib3d_ros.ros.dead_reckoning_node import DeadReckoningNode
    config = REPO_ROOT / 'config'
    expected = {'placement_wrist.yaml': ({'mag.min_coverage': 0.05},
                                         {'step_length_model': 'weinberg', 'mode': 'pdr'}),
                'placement_foot.yaml': ({'mag.min_coverage': 0.1}, {'mode': 'zupt'})}
    for overlay, (calibration, dead_reckoning) in expected.items():
        files = ['--params-file', str(config / 'calibration.yaml'),
                 '--params-file', str(config / 'calibration_sim.yaml'),
                 '--params-file', str(config / overlay)]
        node = CalibrationNode(context=rclpy_context, cli_args=[
            '--ros-args', *files, '-p', f'calibration_file:={tmp_path / "c.yaml"}'])
        try:
            for name, value in calibration.items():
                assert node.get_parameter(name).value == value, (overlay, name)
        finally:
            node.destroy_node()
        node = DeadReckoningNode(context=rclpy_context, cli_args=[
            '--ros-args', '--params-file', str(config / 'dead_reckoning.yaml'),
            '--params-file', str(config / overlay)])
        try:
            for name, value in dead_reckoning.items():
                assert node.get_parameter(name).value == value, (overlay, name)
        finally:
            node.destroy_node()
    # replay --params takes the wrist overlay's calibration section.
    assert parse_parameters_file(config / 'placement_wrist.yaml') == {
        'mag': {'min_coverage': 0.05}}


def _stand_in_launch_modules(monkeypatch, values):
    """Put minimal launch / launch_ros / ament_index modules in place (not on PyPI here)."""
    import sys
    import types

    def module(name, **members):
        made = types.ModuleType(name)
        made.__dict__.update(members)
        monkeypatch.setitem(sys.modules, name, made)

    class Recorded:
        def __init__(self, *args, **kwargs):
            self.args, self.kwargs = args, kwargs

    class LaunchConfiguration:
        def __init__(self, name):
            self.name = name

        def perform(self, context):
            return values[self.name]

    module('launch', LaunchDescription=Recorded)
    module('launch.actions', DeclareLaunchArgument=Recorded, OpaqueFunction=Recorded)
    module('launch.substitutions', LaunchConfiguration=LaunchConfiguration)
    module('launch_ros')
    module('launch_ros.actions', Node=Recorded)
    module('ament_index_python')
    module('ament_index_python.packages',
           get_package_share_directory=lambda package: f'/share/{package}')


def test_the_launch_file_gives_each_node_its_files_and_placement(monkeypatch):
    # launch_ros is not installable here (the skip above): its logic runs on stand-ins.
    values = {'board': 'sim', 'placement': 'wrist', 'namespace': 'left', 'port': '',
              'use_sim_time': 'true', 'calibration_file': '', 'driver': 'true',
              'clock': '/clock'}
    _stand_in_launch_modules(monkeypatch, values)
    spec = importlib.util.spec_from_file_location('calib3d_launch_logic', LAUNCH_FILE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    entities = module.generate_launch_description().args[0]
    assert [entity.kwargs['default_value'] for entity in entities[:-1]] == [
        default for default, _ in module.ARGUMENTS.values()]
    nodes_of = entities[-1].kwargs['function']
    config = '/share/calib3d_ros/config/'
    for placement, overlay in module.PLACEMENTS.items():
        values['placement'] = placement
        extra = [config + overlay] if overlay else []
        driver, calibration, dead_reckoning = (node.kwargs for node in nodes_of(None))
        assert driver['executable'] == 'sim_board' and driver['namespace'] == 'left'
        assert calibration['parameters'] == [
            config + 'calibration.yaml', config + 'calibration_sim.yaml', *extra,
            {'use_sim_time': True}]
        assert dead_reckoning['parameters'] == [config + 'dead_reckoning.yaml', *extra,
                                                {'use_sim_time': True}]
    values['placement'] = 'knee'
    with pytest.raises(RuntimeError, match='placement must be one of'):
        nodes_of(None)


@pytest.mark.parametrize('board, use_sim_time, follows_clock', [
    ('sim', '', True), ('sim', 'true', True), ('sim', 'false', False),
    ('inemo', '', False), ('inemo', 'true', True)])
def test_a_simulated_board_drives_the_clock_its_nodes_follow(
        monkeypatch, board, use_sim_time, follows_clock):
    # Found in review (session 21): the documented board:=sim use_sim_time:=true ran with
    # no /clock, so no node's timer fired: no /diagnostics, no path, saves only at the end.
    values = {'board': board, 'placement': 'hip', 'namespace': '', 'port': '',
              'use_sim_time': use_sim_time, 'calibration_file': '', 'driver': 'true',
              'clock': '/clock'}
    _stand_in_launch_modules(monkeypatch, values)
    spec = importlib.util.spec_from_file_location('calib3d_launch_clock', LAUNCH_FILE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    nodes = module.generate_launch_description().args[0][-1].kwargs['function'](None)
    driver, calibration, dead_reckoning = (node.kwargs['parameters'][-1] for node in nodes)
    assert calibration['use_sim_time'] is dead_reckoning['use_sim_time'] is follows_clock
    assert driver['use_sim_time'] is follows_clock
    assert driver.get('publish_clock', False) is (board == 'sim' and follows_clock)


def _board_nodes_with_stubs(monkeypatch, **arguments):
    """Return the launch file's nodes (their Node keyword arguments) for ``arguments``."""
    values = {name: default for name, (default, _) in _launch_constant('ARGUMENTS').items()}
    values.update(arguments)
    _stand_in_launch_modules(monkeypatch, values)
    spec = importlib.util.spec_from_file_location('calib3d_launch_arguments', LAUNCH_FILE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    nodes_of = module.generate_launch_description().args[0][-1].kwargs['function']
    return [node.kwargs for node in nodes_of(None)]


def test_launch_starts_the_board_or_only_the_nodes_on_their_clock(monkeypatch):
    nodes = _board_nodes_with_stubs(monkeypatch, board='sim')
    assert [node['executable'] for node in nodes] == [
        'sim_board', 'calibration_node', 'dead_reckoning_node']
    sim = nodes[0]['parameters'][-1]
    assert sim['publish_clock'] and all(node['remappings'] == [] for node in nodes)
    assert 'scenario' not in sim and all(n['parameters'][-1]['use_sim_time'] for n in nodes)
    # A second simulated board in the domain: on one /clock the boards' times flapped.
    second = _board_nodes_with_stubs(monkeypatch, board='sim', namespace='wrist',
                                     placement='wrist', clock='clock')
    assert all(node['remappings'] == [('/clock', 'clock')] for node in second)
    # The placement picks the simulated motion (a wrist board simulated a hip walk).
    assert second[0]['parameters'][-1]['scenario'] == 'wrist_small_motion'
    # A played bag: no driver, the nodes follow /clock.
    played = _board_nodes_with_stubs(monkeypatch, board='inemo', driver='false')
    assert [node['executable'] for node in played] == ['calibration_node',
                                                       'dead_reckoning_node']
    assert all(node['parameters'][-1]['use_sim_time'] for node in played)
    live = _board_nodes_with_stubs(monkeypatch, board='inemo')
    assert not any(node['parameters'][-1]['use_sim_time'] for node in live)
