"""
Start one board: its driver, the calibration node and the dead-reckoning node.

    ros2 launch calib3d_ros calib3d.launch.py board:=inemo port:=/dev/ttyACM0 namespace:=wrist \
        placement:=wrist
    ros2 launch calib3d_ros calib3d.launch.py board:=sim

Every node runs in ``namespace`` (one namespace per board) with the config/*.yaml files
of the package share directory; ``use_sim_time`` makes them follow /clock (bag replay).
The simulated board is its own time source: with ``board:=sim`` it publishes /clock and
every node follows it unless ``use_sim_time:=false`` (then the simulated stamps count
from 10 s while the nodes' clocks run on the host's time).
``placement`` adds config/placement_<placement>.yaml where the body part needs other
settings (a wrist's magnetometer coverage and step model, a foot's zero-velocity INS);
with ``board:=sim`` it also picks the simulated motion (a wrist's, a foot's walk).
``driver:=false`` starts the calibration and dead-reckoning nodes only, following /clock,
for a bag played with ``ros2 bag play --clock``. A second simulated board in one domain
takes ``clock:=clock``: each board then runs on its own clock, in its namespace.
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

PACKAGE = 'calib3d_ros'
# board: (driver executable, driver config, calibration config on top of calibration.yaml)
BOARDS = {
    'inemo': ('inemo_driver', 'inemo.yaml', 'calibration_inemo.yaml'),
    'bodyguard': ('bodyguard_driver', 'bodyguard.yaml', 'calibration_bodyguard.yaml'),
    'sim': ('sim_board', 'sim_board.yaml', 'calibration_sim.yaml'),
}
# placement: the overlay loaded after the board's files by both nodes (None: the defaults).
PLACEMENTS = {'hip': None, 'trunk': None, 'wrist': 'placement_wrist.yaml',
              'foot': 'placement_foot.yaml'}
# placement: the simulated motion of board:=sim (None: config/sim_board.yaml's scenario).
SIM_SCENARIOS = {'hip': None, 'trunk': None, 'wrist': 'wrist_small_motion',
                 'foot': 'foot_walk'}
SIM_CLOCK_LEAD_S = 2.0
ARGUMENTS = {
    'board': ('inemo', 'inemo, bodyguard or sim'),
    'placement': ('hip', 'where the board is worn: hip, trunk, wrist or foot'),
    'namespace': ('', 'namespace of every node of this board, e.g. wrist'),
    'port': ('', "serial device of the board ('' = the driver config's port)"),
    'use_sim_time': ('', "true: follow /clock (bag replay); '' = true for board:=sim, "
                     'which publishes it, and for driver:=false, false otherwise'),
    'calibration_file': ('', "calibration YAML ('' = the config's default)"),
    'driver': ('true', 'start the board driver (false: the two nodes only, for a played '
                       'bag)'),
    'clock': ('/clock', 'topic of the clock board:=sim publishes and its nodes follow; '
                        'clock (in the namespace) for a second simulated board'),
}


def generate_launch_description():
    """Return the launch description: the arguments, then the three nodes of the board."""
    actions = [DeclareLaunchArgument(name, default_value=default, description=description)
               for name, (default, description) in ARGUMENTS.items()]
    actions.append(OpaqueFunction(function=_board_nodes))
    return LaunchDescription(actions)


def _board_nodes(context):
    def argument(name):
        return LaunchConfiguration(name).perform(context)

    board = argument('board')
    if board not in BOARDS:
        raise RuntimeError(f'board must be one of {sorted(BOARDS)}, not {board!r}')
    driver, driver_config, calibration_config = BOARDS[board]
    placement = argument('placement')
    if placement not in PLACEMENTS:
        raise RuntimeError(f'placement must be one of {sorted(PLACEMENTS)}, not {placement!r}')
    config_dir = os.path.join(get_package_share_directory(PACKAGE), 'config')
    overlay = [os.path.join(config_dir, PLACEMENTS[placement])] if PLACEMENTS[placement] \
        else []
    namespace = argument('namespace')
    with_driver = _true(argument('driver'))
    sim_time = argument('use_sim_time').lower()
    common = {'use_sim_time': (board == 'sim' or not with_driver) if sim_time == ''
              else _true(sim_time)}
    # Two simulated boards on one /clock made every node's time jump between them (STALE
    # flapping, hundreds of statuses a second): a further board keeps its own.
    clock = argument('clock')
    remappings = [('/clock', clock)] if clock != '/clock' else []
    driver_overrides = dict(common)
    if board == 'sim' and common['use_sim_time']:
        # Without a /clock the other nodes' timers (diagnostics, path, saves) never run;
        # the lead gives them the clock before the first sample.
        driver_overrides.update(publish_clock=True, clock_lead_s=SIM_CLOCK_LEAD_S)
    if board == 'sim' and SIM_SCENARIOS[placement]:
        driver_overrides['scenario'] = SIM_SCENARIOS[placement]
    if argument('port'):
        driver_overrides['port'] = argument('port')
    calibration_overrides = dict(common)
    if argument('calibration_file'):
        calibration_overrides['calibration_file'] = argument('calibration_file')
    nodes = [
        Node(package=PACKAGE, executable='calibration_node', name='calibration_node',
             namespace=namespace, output='screen', remappings=remappings,
             parameters=[os.path.join(config_dir, 'calibration.yaml'),
                         os.path.join(config_dir, calibration_config), *overlay,
                         calibration_overrides]),
        Node(package=PACKAGE, executable='dead_reckoning_node', name='dead_reckoning_node',
             namespace=namespace, output='screen', remappings=remappings,
             parameters=[os.path.join(config_dir, 'dead_reckoning.yaml'), *overlay,
                         common]),
    ]
    if not with_driver:
        return nodes
    return [Node(package=PACKAGE, executable=driver, name=driver, namespace=namespace,
                 output='screen', remappings=remappings,
                 parameters=[os.path.join(config_dir, driver_config), driver_overrides]),
            *nodes]


def _true(text):
    return text.lower() in ('true', '1', 'yes')
