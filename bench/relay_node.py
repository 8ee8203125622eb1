"""
Pass-through relay: the baseline the calibration node's cost is measured against.

Subscribes ``imu/data_raw`` and ``imu/mag`` with the sensor-data QoS and republishes each
message unchanged on ``imu/data_calibrated`` and ``imu/mag_calibrated`` with a reliable
publisher, exactly the topics and QoS of ``calibration_node``. Whatever the calibration node
costs above this relay is the price of calibrating; everything below it (DDS, rclpy message
conversion, the executor) is paid by any Python node on the same stream.

Run: ``python bench/relay_node.py --ros-args -r __ns:=/board0``.
"""
import sys

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Imu, MagneticField

# Same depth as the calibration node's publishers, so both queue the same way under load.
OUTPUT_QOS = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)


class RelayNode(Node):
    """Republish the raw IMU and magnetometer topics on the calibrated names, untouched."""

    def __init__(self, **kwargs):
        """Create the two subscriptions and the two reliable publishers."""
        super().__init__('relay_node', **kwargs)
        self._imu_publisher = self.create_publisher(Imu, 'imu/data_calibrated', OUTPUT_QOS)
        self._mag_publisher = self.create_publisher(
            MagneticField, 'imu/mag_calibrated', OUTPUT_QOS)
        self.create_subscription(Imu, 'imu/data_raw', self._imu_publisher.publish,
                                 qos_profile_sensor_data)
        self.create_subscription(MagneticField, 'imu/mag', self._mag_publisher.publish,
                                 qos_profile_sensor_data)


def main(args=None):
    """Run the relay until interrupted."""
    rclpy.init(args=args)
    node = RelayNode()
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main(sys.argv)
