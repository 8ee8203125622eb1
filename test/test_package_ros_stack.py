"""The ROS stack in .venv is Jazzy's and carries a sensor_msgs/Imu over real DDS."""
from importlib import metadata
import subprocess
import sys
import time

from calib3d_ros.ros.conversions import make_imu, seconds_to_stamp
import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Imu
from std_msgs.msg import Header


def test_rclpy_is_jazzy():
    version = metadata.version('ros-rclpy')
    assert version.startswith('7.1.'), f'rclpy {version} is not Jazzy (7.1.x)'
    assert metadata.version('ros-sensor-msgs').startswith('5.3.')


def _spin_until(executor, predicate, timeout_s):
    deadline = time.monotonic() + timeout_s
    while not predicate() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    return predicate()


def test_imu_round_trip_in_process(rclpy_context):
    publisher_node = Node('stack_test_pub', context=rclpy_context)
    subscriber_node = Node('stack_test_sub', context=rclpy_context)
    received = []
    subscriber_node.create_subscription(Imu, 'imu/data_raw', received.append,
                                        qos_profile_sensor_data)
    publisher = publisher_node.create_publisher(Imu, 'imu/data_raw', 10)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(publisher_node)
    executor.add_node(subscriber_node)
    header = Header(stamp=seconds_to_stamp(12.5), frame_id='imu_link')
    message = make_imu(header, [0.1, -0.2, 9.81], [0.01, 0.02, -0.03])

    def publish_and_check():
        publisher.publish(message)
        return bool(received)

    try:
        assert _spin_until(executor, publish_and_check, 10.0), 'no Imu arrived over DDS'
    finally:
        executor.shutdown()
        publisher_node.destroy_node()
        subscriber_node.destroy_node()
    got = received[0]
    assert got.header.frame_id == 'imu_link'
    assert got.header.stamp.sec == 12 and got.header.stamp.nanosec == 500_000_000
    assert got.linear_acceleration.z == pytest.approx(9.81)
    assert got.orientation_covariance[0] == -1.0


PUBLISHER_SCRIPT = """
import sys, time, rclpy
from rclpy.node import Node
from sensor_msgs.msg import Imu
rclpy.init()
node = Node('stack_test_remote_pub')
pub = node.create_publisher(Imu, 'imu/data_raw', 10)
deadline = time.monotonic() + 15.0
msg = Imu()
msg.header.frame_id = 'remote'
while time.monotonic() < deadline:
    pub.publish(msg)
    rclpy.spin_once(node, timeout_sec=0.05)
node.destroy_node()
rclpy.try_shutdown()
"""


def test_imu_between_processes(rclpy_context):
    node = Node('stack_test_listener', context=rclpy_context)
    received = []
    node.create_subscription(Imu, 'imu/data_raw', received.append, qos_profile_sensor_data)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    process = subprocess.Popen([sys.executable, '-c', PUBLISHER_SCRIPT])
    try:
        assert _spin_until(executor, lambda: bool(received), 15.0), 'nothing from the process'
        assert received[0].header.frame_id == 'remote'
    finally:
        process.kill()
        process.wait(timeout=10)
        executor.shutdown()
        node.destroy_node()
