"""
dead_reckoning_node: calibrated IMU and magnetometer in, ``odom`` and ``path`` out.

Subscribes ``imu/data_calibrated`` (sensor_msgs/Imu) and ``imu/mag_calibrated``
(sensor_msgs/MagneticField) with the sensor-data QoS, publishes ``odom`` (nav_msgs/Odometry,
frame ``odom`` = ENU, at the IMU rate, input stamps), ``path`` (nav_msgs/Path, reliable)
and its status on ``/diagnostics`` at 1 Hz. The logic is DeadReckoningProcessor; this module
only wires it to ROS.
"""
import sys

from calib3d_ros.navigation.dead_reckoning import DeadReckoningError, PARAMETERS
from calib3d_ros.ros.dead_reckoning_processor import (
    DeadReckoningProcessor, DEFAULT_CHILD_FRAME_ID, DEFAULT_FRAME_ID)
from calib3d_ros.ros.driver_common import (
    sensor_data_qos, silence_start, warn_of_unused_overrides)
from calib3d_ros.ros.node_runner import run_node
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry, Path
from rcl_interfaces.msg import (
    FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType, SetParametersResult)
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Imu, MagneticField

PATH_PERIOD_S = 1.0
# History of the best-effort input subscriptions. The stock sensor-data depth of 5 is 50 ms
# at 100 Hz; with both cores of a 2-core machine taken it lost hundreds a walk (README: The
# live pipeline on a busy machine).
DEFAULT_INPUT_QUEUE_DEPTH = 200
# Settings that rebuild the estimator: changing them restarts the walk at the origin.
# The node's parameters the DeadReckoningProcessor takes.
PROCESSOR_PARAMETER_NAMES = (*(spec.name for spec in PARAMETERS), 'frame_id',
                             'child_frame_id', 'path.min_distance')
RESTARTING = set(PROCESSOR_PARAMETER_NAMES) - {'path.min_distance'}


class DeadReckoningNode(Node):
    """Thin rclpy wrapper around DeadReckoningProcessor."""

    def __init__(self, **kwargs):
        """Declare parameters, build the processor, create the topics."""
        super().__init__('dead_reckoning_node', **kwargs)
        for spec in PARAMETERS:
            self.declare_parameter(spec.name, spec.default, _descriptor(spec))
        self.declare_parameter('frame_id', DEFAULT_FRAME_ID, ParameterDescriptor(
            description='frame of the odometry (ENU, origin at the start)'))
        self.declare_parameter('child_frame_id', DEFAULT_CHILD_FRAME_ID, ParameterDescriptor(
            description='child frame of the odometry: the body carrying the board'))
        self.declare_parameter('path.min_distance', 0.2, ParameterDescriptor(
            description='minimum distance (m) between two poses of the published path',
            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=100.0)]))
        self.declare_parameter('input_queue_depth', DEFAULT_INPUT_QUEUE_DEPTH, ParameterDescriptor(
            description='history depth of the best-effort input subscriptions: messages a '
                        'descheduled node can catch up on (each lost one is a hole in the '
                        'integration; the status counts them)',
            read_only=True,
            integer_range=[IntegerRange(from_value=1, to_value=100_000, step=1)]))
        self.unused_parameters = warn_of_unused_overrides(self)
        self.processor = DeadReckoningProcessor(self._current_parameters())
        self.processor.hardware_id = self.get_namespace()
        self.add_on_set_parameters_callback(self._on_set_parameters)
        reliable = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
        self.odom_publisher = self.create_publisher(Odometry, 'odom', reliable)
        self.path_publisher = self.create_publisher(Path, 'path', QoSProfile(depth=2))
        self.diagnostics_publisher = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self._last_imu_s = None
        input_qos = sensor_data_qos(self.get_parameter('input_queue_depth').value)
        # Serialized in and out, as the calibration node: rclpy's message objects cost
        # more than the dead reckoning (DeadReckoningProcessor.on_imu_cdr).
        self.create_subscription(Imu, 'imu/data_calibrated', self._on_imu, input_qos, raw=True)
        self.create_subscription(MagneticField, 'imu/mag_calibrated', self._on_mag, input_qos,
                                 raw=True)
        self.create_timer(PATH_PERIOD_S, self._publish_path_and_status)

    def _current_parameters(self, overrides=None):
        values = {name: self.get_parameter(name).value for name in PROCESSOR_PARAMETER_NAMES}
        values.update(overrides or {})
        return values

    def _on_set_parameters(self, parameters):
        # Others (use_sim_time) are rclpy's own business.
        overrides = {p.name: p.value for p in parameters
                     if p.name in PROCESSOR_PARAMETER_NAMES}
        if not overrides:
            return SetParametersResult(successful=True)
        try:
            processor = DeadReckoningProcessor(self._current_parameters(overrides))
        except (DeadReckoningError, ValueError, TypeError) as error:
            return SetParametersResult(successful=False, reason=str(error))
        processor.hardware_id = self.processor.hardware_id
        if RESTARTING & set(overrides):
            self.get_logger().info('dead-reckoning settings changed: restarting at the origin')
            self.processor = processor
        else:
            # The path's spacing only: the walk goes on.
            self.processor.path_min_distance = processor.path_min_distance
        return SetParametersResult(successful=True)

    def _now_s(self):
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_imu(self, data):
        self._last_imu_s = self._now_s()
        odom = self.processor.on_imu_cdr(data)
        if odom is not None:
            self.odom_publisher.publish(odom.cdr)

    def _on_mag(self, data):
        self.processor.on_mag_cdr(data)

    def _publish_path_and_status(self):
        path = self.processor.path()
        if path.poses:
            self.path_publisher.publish(path)
        now = self.get_clock().now()
        now_s = now.nanoseconds * 1e-9
        self._last_imu_s = silence_start(self._last_imu_s, now_s)
        since = None if self._last_imu_s is None else now_s - self._last_imu_s
        self.diagnostics_publisher.publish(self.processor.diagnostics(since, now.to_msg()))


def _descriptor(spec):
    descriptor = ParameterDescriptor(description=spec.description)
    if isinstance(spec.default, bool):
        descriptor.type = ParameterType.PARAMETER_BOOL
    elif isinstance(spec.default, float):
        descriptor.type = ParameterType.PARAMETER_DOUBLE
        if spec.minimum is not None:
            descriptor.floating_point_range = [FloatingPointRange(
                from_value=float(spec.minimum), to_value=float(spec.maximum))]
    else:
        descriptor.type = ParameterType.PARAMETER_STRING
        if spec.name == 'mode':
            descriptor.additional_constraints = 'one of: pdr, zupt'
    return descriptor


def main(args=None):
    """Run the node until shutdown; unusable start parameters give one line and exit 1."""
    return run_node(DeadReckoningNode, args)


if __name__ == '__main__':
    sys.exit(main())
