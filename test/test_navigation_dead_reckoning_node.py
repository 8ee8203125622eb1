"""dead_reckoning_node over DDS and its processor: odom frames, stamps, no NaN, bad input."""
import math
import time

from builtin_interfaces.msg import Time
from calib3d_ros.navigation.dead_reckoning import DeadReckoningError
from calib3d_ros.ros.conversions import make_imu, make_magnetic_field, seconds_to_stamp
from calib3d_ros.ros.dead_reckoning_processor import DeadReckoningProcessor
from nav_msgs.msg import Odometry
import numpy as np
import pytest
from std_msgs.msg import Header

GRAVITY = np.array([0.0, 0.0, 9.80665])
FIELD = np.array([0.0, 18.66e-6, -45.79e-6])


def imu_message(t, accel=GRAVITY, gyro=(0.0, 0.0, 0.0)):
    return make_imu(Header(stamp=seconds_to_stamp(t), frame_id='imu_link'), accel, gyro)


def mag_message(t, field=FIELD):
    return make_magnetic_field(Header(stamp=seconds_to_stamp(t), frame_id='imu_link'), field)


def test_processor_outputs_enu_odometry_and_skips_bad_input():
    processor = DeadReckoningProcessor({'child_frame_id': 'hip', 'filter': {'gyro_noise': 0.01}})
    outputs = []
    for k in range(300):
        t = 10.0 + k * 0.01
        if k % 3 == 0:
            # Board level with its x axis to the north: north is body +x.
            processor.on_mag(mag_message(t, field=(18.66e-6, 0.0, -45.79e-6)))
        outputs.append(processor.on_imu(imu_message(t)))
    assert processor.on_imu(imu_message(10.5)) is None
    assert processor.on_imu(imu_message(13.1, accel=(math.nan, 0.0, 9.8))) is None
    assert processor.counts['imu_skipped_time'] == 1
    assert processor.counts['imu_skipped_bad_value'] == 1
    odom = [o for o in outputs if o is not None]
    # Nothing before the first magnetometer reading after the tilt (k = 3): no made-up heading.
    assert len(odom) == 297
    assert odom[0].header.stamp == seconds_to_stamp(10.03)
    last = odom[-1]
    assert (last.header.frame_id, last.child_frame_id) == ('odom', 'hip')
    assert last.header.stamp == seconds_to_stamp(10.0 + 299 * 0.01)
    values = [last.pose.pose.position.x, last.pose.pose.orientation.w, *last.pose.covariance,
              *last.twist.covariance]
    assert all(math.isfinite(v) for v in values)
    # A level board with the field pointing north: body x is north, a yaw of 90 deg in ENU.
    q = last.pose.pose.orientation
    yaw = math.atan2(2 * (q.x * q.y + q.z * q.w), 1 - 2 * (q.y ** 2 + q.z ** 2))
    assert yaw == pytest.approx(math.pi / 2, abs=0.01)
    assert processor.path().header.frame_id == 'odom'
    assert len(processor.path().poses) >= 1


def test_processor_refuses_bad_parameters():
    with pytest.raises(DeadReckoningError):
        DeadReckoningProcessor({'mode': 'flying'})
    with pytest.raises(DeadReckoningError):
        DeadReckoningProcessor({'no_such': 1.0})


def test_node_publishes_odometry_over_dds(rclpy_context):
    from calib3d_ros.ros.dead_reckoning_node import DeadReckoningNode
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Imu, MagneticField

    node = DeadReckoningNode(context=rclpy_context)
    peer = Node('dead_reckoning_test_peer', context=rclpy_context)
    imu_publisher = peer.create_publisher(Imu, 'imu/data_calibrated', qos_profile_sensor_data)
    mag_publisher = peer.create_publisher(MagneticField, 'imu/mag_calibrated',
                                          qos_profile_sensor_data)
    received = []
    peer.create_subscription(Odometry, 'odom', received.append, 50)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    executor.add_node(peer)
    try:
        result = node.set_parameters([Parameter('mode', value='wheel')])[0]
        assert not result.successful and 'mode' in result.reason
        assert node.set_parameters([Parameter('step_length', value=0.7)])[0].successful
        deadline = time.monotonic() + 10.0
        k = 0
        while time.monotonic() < deadline and len(received) < 20:
            t = 5.0 + 0.01 * k
            mag_publisher.publish(mag_message(t))
            imu_publisher.publish(imu_message(t))
            k += 1
            executor.spin_once(timeout_sec=0.02)
        assert len(received) >= 20, 'no odometry within 10 s'
        odom = received[-1]
        assert odom.header.frame_id == 'odom' and odom.child_frame_id == 'base_link'
        assert isinstance(odom.header.stamp, Time) and odom.header.stamp.sec >= 5
        assert all(math.isfinite(v) for v in (odom.pose.pose.position.x,
                                              odom.pose.pose.orientation.w))
    finally:
        executor.shutdown()
        peer.destroy_node()
        node.destroy_node()


def test_processor_zupt_mode_aligns_at_rest_then_reports():
    processor = DeadReckoningProcessor({'mode': 'zupt'})
    outputs = [processor.on_imu(imu_message(1.0 + k / 200.0)) for k in range(400)]
    # The first second is the alignment at rest: no pose yet, then one per sample.
    assert outputs[100] is None
    assert all(o is not None for o in outputs[201:])
    last = outputs[-1]
    assert abs(last.pose.pose.position.x) < 1e-6 and abs(last.twist.twist.linear.z) < 1e-3
    assert last.twist.covariance[0] > 0.0
