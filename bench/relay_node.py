"""
Pass-through relay: the baseline the calibration node's cost is measured against.

Subscribes ``imu/data_raw`` and ``imu/mag`` with the sensor-data QoS and republishes each
message unchanged on ``imu/data_calibrated`` and ``imu/mag_calibrated`` with a reliable
publisher, exactly the topics and QoS of ``calibration_node``. Whatever the calibration node
costs above this relay is the price of calibrating; everything below it (DDS, rclpy message
conversion, the executor) is paid by any Python node on the same stream.

With ``--raw`` the relay takes and republishes the serialized bytes, as the calibration
node does: the floor of any rclpy node on this stream, with no message conversion at all.

Run: ``python bench/relay_node.py [--raw] --ros-args -r __ns:=/board0``.
"""
import sys

from calib3d_ros.ros.calibration_node import DEFAULT_INPUT_QUEUE_DEPTH
from calib3d_ros.ros.driver_common import sensor_data_qos
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.utilities import remove_ros_args
from sensor_msgs.msg import Imu, MagneticField

# Same depths as the calibration node's publishers and subscriptions (its default
# input_queue_depth), so both queue the same way under load.
OUTPUT_QOS = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
INPUT_QOS = sensor_data_qos(DEFAULT_INPUT_QUEUE_DEPTH)


class RelayNode(Node):
    """Republish the raw IMU and magnetometer topics on the calibrated names, untouched."""

    def __init__(self, raw=False, **kwargs):
        """Create the two subscriptions and the two reliable publishers."""
        super().__init__('relay_node', **kwargs)
        self._imu_publisher = self.create_publisher(Imu, 'imu/data_calibrated', OUTPUT_QOS)
        self._mag_publisher = self.create_publisher(
            MagneticField, 'imu/mag_calibrated', OUTPUT_QOS)
        self.create_subscription(Imu, 'imu/data_raw', self._imu_publisher.publish,
                                 INPUT_QOS, raw=raw)
        self.create_subscription(MagneticField, 'imu/mag', self._mag_publisher.publish,
                                 INPUT_QOS, raw=raw)


def main(args=None):
    """Run the relay until interrupted."""
    args = list(sys.argv if args is None else args)
    raw = '--raw' in remove_ros_args(args)
    rclpy.init(args=[arg for arg in args if arg != '--raw'])
    node = RelayNode(raw=raw)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main(sys.argv)
