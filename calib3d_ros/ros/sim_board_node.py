"""
``sim_board``: a simulated board and wearer, in (sped-up) real time, with ground truth.

Runs a named scenario (simulation/scenarios.py). In ``mode: pty`` it serves the board's
byte stream on a pseudo-terminal for ``inemo_driver`` / ``bodyguard_driver`` (the path is
logged and latched on ``~/port``; ``port`` names a symlink to create); in ``mode: direct``
it publishes ``imu/data_raw``, ``imu/mag`` and, once a second of simulated time as the
drivers do, the board's ``imu/temperature`` itself. Either way it publishes
``ground_truth/odom`` and, latched, ``ground_truth/calibration``. With ``publish_clock``
it drives ``/clock`` (simulated time + 10 s) so that nodes under ``use_sim_time`` run as
fast as ``speed`` allows. Its own pacing always uses the host's steady clock.
"""
import sys
import time

from calib3d_ros.ros import driver_common as common
from calib3d_ros.ros import simulated_bag
from calib3d_ros.ros.conversions import seconds_to_stamp
from calib3d_ros.ros.node_runner import run_node
from calib3d_ros.simulation.board_simulator import FaultPlan, make_board
from calib3d_ros.simulation.pty_link import PtyBoardRunner
from calib3d_ros.simulation.scenarios import SCENARIOS, simulate_scenario
from nav_msgs.msg import Odometry
import rclpy
from rclpy.clock import Clock as RosClock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, MagneticField, Temperature
from std_msgs.msg import String

PARAMETERS = (
    common.ParameterSpec('scenario', 'hip_walk_loop', 'scenario to run',
                         choices=tuple(SCENARIOS)),
    common.ParameterSpec('seed', 1, 'random seed of the scenario', low=0, high=2 ** 31 - 1),
    common.ParameterSpec('board', '', "board: 'inemo', 'bodyguard' or '' (the scenario's)",
                         choices=('', 'inemo', 'bodyguard')),
    common.ParameterSpec('duration_s', 0.0, 'seconds to simulate (0 = the whole scenario)',
                         low=0.0, high=36000.0),
    common.ParameterSpec('mode', 'direct', "'direct' (publish topics) or 'pty' (byte stream)",
                         choices=('direct', 'pty')),
    common.ParameterSpec('port', '', 'pty mode: symlink to create for the driver ('
                         "'' = use the pty's own path)"),
    common.ParameterSpec('speed', 1.0, 'simulated seconds per wall second', low=0.01,
                         high=1000.0),
    common.ParameterSpec('publish_clock', False, 'publish /clock (simulated time)'),
    common.ParameterSpec('clock_lead_s', 0.0, 'wall seconds to hold the scenario at its start '
                         '(publishing /clock) so receivers have the clock before the first '
                         'sample', low=0.0, high=60.0),
    common.ParameterSpec('frame_id', 'imu_link', 'frame_id of the direct-mode messages'),
    common.ParameterSpec('exit_at_end', False, 'shut down when the scenario ends'),
    common.ParameterSpec('field.magnitude_t', 49.5e-6, 'earth field magnitude, tesla',
                         low=1e-6, high=1e-4),
    common.ParameterSpec('field.inclination_deg', 68.0, 'earth field inclination', low=-90.0,
                         high=90.0),
    common.ParameterSpec('field.declination_deg', 3.0, 'magnetic declination, east positive',
                         low=-180.0, high=180.0),
    common.ParameterSpec('fault.garbage_rate_hz', 0.0, 'pty mode: garbage bursts per second',
                         low=0.0, high=1000.0),
    common.ParameterSpec('fault.truncate_probability', 0.0, 'pty mode: truncated frames',
                         low=0.0, high=1.0),
    common.ParameterSpec('fault.corrupt_probability', 0.0, 'pty mode: corrupted frames',
                         low=0.0, high=1.0),
    common.ParameterSpec('fault.drop_probability', 0.0, 'pty mode: lost frames', low=0.0,
                         high=1.0),
    common.ParameterSpec('fault.nack_commands', 0, 'pty mode: commands refused first',
                         low=0, high=1000),
    common.ParameterSpec('fault.vanish_at_s', -1.0, 'pty mode: port vanishes then (-1 never)',
                         low=-1.0, high=36000.0),
    common.ParameterSpec('fault.vanish_for_s', 1.0, 'pty mode: how long it stays away',
                         low=0.0, high=600.0),
)

# Simulated seconds between two imu/temperature messages (the drivers' temperature.period_s).
TEMPERATURE_PERIOD_S = 1.0
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)


class SimBoardNode(Node):
    """The board simulator node."""

    def __init__(self, **kwargs):
        """Simulate the scenario, then start the stream or the publishers."""
        super().__init__('sim_board', **kwargs)
        values = common.declare_validated_parameters(self, PARAMETERS)
        self.values = values
        self.recording = simulate_scenario(
            values['scenario'], values['seed'], board=values['board'] or None,
            duration_s=values['duration_s'] or None, field_t=values['field.magnitude_t'],
            inclination_deg=values['field.inclination_deg'],
            declination_deg=values['field.declination_deg'])
        self.speed = values['speed']
        self.covariances = simulated_bag.sensor_covariances(self.recording)
        qos = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE)
        self.odom_pub = self.create_publisher(Odometry, 'ground_truth/odom', qos)
        self.calibration_pub = self.create_publisher(String, 'ground_truth/calibration',
                                                     LATCHED)
        self.calibration_pub.publish(simulated_bag.calibration_message(self.recording))
        self.clock_pub = self.create_publisher(Clock, '/clock', 10) \
            if values['publish_clock'] else None
        self.runner = None
        self._published_s = 0.0
        self._started = time.monotonic()
        self.clock_lead_s = float(values['clock_lead_s'])
        self.imu_pub = self.mag_pub = self.temperature_pub = None
        if values['mode'] == 'pty':
            faults = FaultPlan(
                garbage_rate_hz=values['fault.garbage_rate_hz'],
                truncate_probability=values['fault.truncate_probability'],
                corrupt_probability=values['fault.corrupt_probability'],
                drop_probability=values['fault.drop_probability'],
                nack_commands=values['fault.nack_commands'],
                vanish_at_s=None if values['fault.vanish_at_s'] < 0 else
                values['fault.vanish_at_s'],
                vanish_for_s=values['fault.vanish_for_s'], seed=values['seed'])
            # Under /clock the board follows the published time, so a receiver never sees a
            # frame before the time it was sampled, however late this node's timer runs.
            time_source = (lambda: self._published_s) if values['publish_clock'] else None
            self.runner = PtyBoardRunner(make_board(self.recording, faults), speed=self.speed,
                                         link_path=values['port'] or None,
                                         time_source=time_source)
            port = self.runner.start()
            port_pub = self.create_publisher(String, '~/port', LATCHED)
            port_pub.publish(String(data=port))
            self.get_logger().info(f'{self.recording.board} board on {port}')
            accel_chip = self.recording.chips['accel']
            if self.recording.board == 'inemo' and accel_chip.range_g != 2:
                # The board re-quantises at the range the driver selects; 2 g would clip.
                self.get_logger().info(
                    f'this scenario needs the driver at accel.range_g:={accel_chip.range_g}')
        else:
            self.imu_pub = self.create_publisher(Imu, 'imu/data_raw', qos)
            self.mag_pub = self.create_publisher(MagneticField, 'imu/mag', qos)
            # The gyro's bias follows the board temperature (calibration_node's
            # gyro.bias_per_kelvin): the drivers publish it, so this mode does too.
            self.temperature_pub = self.create_publisher(Temperature, 'imu/temperature', qos)
        self._next_temperature_s = None
        self.finished = False
        self._row = 0
        self._mag_row = 0
        self.get_logger().info(
            f'{self.recording.name} seed {self.recording.seed}: {self.recording.duration_s:.1f}'
            f' s, {self.recording.path_length_m:.1f} m, at {self.speed:g}x real time')
        # The simulator is the time source: it must not wait on a /clock it publishes.
        self.create_timer(0.01, self._tick, clock=RosClock(clock_type=ClockType.STEADY_TIME))

    def elapsed(self):
        """Return the simulated seconds since start."""
        # During the lead /clock already runs (at the start time) but no sample is due: a
        # driver stamping with a /clock it has not received yet would stamp them all 0.
        return max(0.0, time.monotonic() - self._started - self.clock_lead_s) * self.speed

    def _tick(self):
        recording = self.recording
        elapsed = self.elapsed()
        if self.clock_pub is not None:
            clock = Clock()
            clock.clock = seconds_to_stamp(
                min(elapsed, recording.imu_t[-1]) + simulated_bag.STAMP_OFFSET_S)
            self.clock_pub.publish(clock)
            self._published_s = elapsed
        frame_id = self.values['frame_id']
        while self._row < recording.imu_t.size and recording.imu_t[self._row] <= elapsed:
            row = self._row
            if self.mag_pub is not None:
                while (self._mag_row < recording.mag_t.size
                       and recording.mag_t[self._mag_row] <= recording.imu_t[row] + 1e-9):
                    self.mag_pub.publish(simulated_bag.mag_message(
                        recording, self._mag_row, self.covariances, frame_id))
                    self._mag_row += 1
                self.imu_pub.publish(simulated_bag.imu_message(recording, row,
                                                               self.covariances, frame_id))
                t = recording.imu_t[row]
                if self._next_temperature_s is None or t >= self._next_temperature_s:
                    self._next_temperature_s = t + TEMPERATURE_PERIOD_S
                    self.temperature_pub.publish(simulated_bag.temperature_message(
                        recording, row, frame_id))
            self.odom_pub.publish(simulated_bag.odometry_message(recording, row))
            self._row += 1
        if self._row >= recording.imu_t.size and not self.finished:
            self.finished = True
            self.get_logger().info(f'{recording.name}: scenario finished')

    def shutdown(self):
        """Stop the pty stream."""
        if self.runner is not None:
            self.runner.stop()


def main(args=None):
    """Run the simulator until interrupted (or the scenario ends with ``exit_at_end``)."""
    return run_node(SimBoardNode, args, spin=_spin_until_done)


def _spin_until_done(node):
    if node.get_parameter('exit_at_end').value:
        while rclpy.ok() and not node.finished:
            rclpy.spin_once(node, timeout_sec=0.1)
    else:
        rclpy.spin(node)


if __name__ == '__main__':
    sys.exit(main())
