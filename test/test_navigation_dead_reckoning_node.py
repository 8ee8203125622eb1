"""dead_reckoning_node over DDS and its processor: odom frames, stamps, no NaN, bad input."""
import math
import time

from builtin_interfaces.msg import Time
from calib3d_ros.navigation.dead_reckoning import DeadReckoningError
from calib3d_ros.ros.conversions import make_imu, make_magnetic_field, seconds_to_stamp
from calib3d_ros.ros.dead_reckoning_processor import DeadReckoningProcessor
from conftest import calibrated_with_late_compass
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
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
    # Back by less than a second: skipped (further back is a new time base, see below).
    assert processor.on_imu(imu_message(12.5)) is None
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
    # PDR estimates no height: its z is marked not measured (it had a variance of 0).
    assert last.pose.covariance[14] == 1e6
    assert processor.path().header.frame_id == 'odom'
    assert len(processor.path().poses) >= 1


def test_processor_status_says_stale_initialising_and_skipped_input():
    processor = DeadReckoningProcessor()
    level, message, values = processor.diagnostic_status(None)
    assert level == DiagnosticStatus.STALE and 'no imu/data_calibrated' in message
    processor.on_imu(imu_message(1.0))
    level, message, values = processor.diagnostic_status(0.1)
    assert level == DiagnosticStatus.WARN and message.startswith('initialising')
    for k in range(1, 300):
        if k % 3 == 0:
            processor.on_mag(mag_message(1.0 + 0.01 * k))
        processor.on_imu(imu_message(1.0 + 0.01 * k))
    processor.on_imu(imu_message(3.5))                      # time went back, by 0.49 s
    processor.on_imu(imu_message(5.0, accel=(math.nan, 0.0, 9.8)))
    level, message, values = processor.diagnostic_status(0.1)
    assert level == DiagnosticStatus.WARN and message.startswith('tracking: 0 steps')
    assert 'skipped bad input: 1 imu skipped bad value, 1 imu skipped time' in message
    assert dict(values)['imu_in'] == '302' and dict(values)['heading_reference'] == 'magnetometer'
    # Reported once: the next status is clean again.
    assert processor.diagnostic_status(0.1)[0] == DiagnosticStatus.OK
    level, message, _ = processor.diagnostic_status(3.5)
    assert level == DiagnosticStatus.STALE and message == 'stale: no IMU data for 3.5 s'
    array = processor.diagnostics(0.1)
    assert [s.name for s in array.status] == ['calib3d: dead reckoning']


@pytest.mark.parametrize('yaw_deg, says', [
    (270.0, 'where a reading fits two headings; a turn tells them apart'),
    (240.0, 'at this tilt the 2D compass gives no heading'),
])
def test_processor_status_says_why_a_tilted_2d_compass_gives_no_heading_yet(yaw_deg, says):
    # Tilted 30 deg, past 90 deg less the default 67.8 deg inclination: facing 270 deg a
    # reading fits two z, facing 240 deg a tilt error would turn its heading 6 times over.
    from scipy.spatial.transform import Rotation
    board = Rotation.from_euler('z', yaw_deg, degrees=True) * Rotation.from_euler(
        'y', 30.0, degrees=True)
    accel, field = board.inv().apply(GRAVITY), board.inv().apply(FIELD)
    field[2] = math.nan
    processor = DeadReckoningProcessor()
    for k in range(300):
        t = 1.0 + 0.01 * k
        if k % 3 == 0:
            processor.on_mag(mag_message(t, field=field))
        processor.on_imu(imu_message(t, accel=accel))
    level, message, values = processor.diagnostic_status(0.1)
    assert level == DiagnosticStatus.WARN and message.startswith('heading relative to the start')
    assert says in message
    assert dict(values)['heading_reference'] == 'start'
    assert (dict(values)['mag_ill_conditioned'] == '0') == (yaw_deg == 270.0)


def test_processor_status_reports_a_hole_in_the_imu_stamps_once():
    # Every sample is integrated: a run of lost messages is a hole in the attitude and maybe
    # a missed step, so the status says so (once), and its key-values keep the totals.
    processor = DeadReckoningProcessor()
    stamps = [1.0 + 0.01 * k for k in range(400) if not 250 <= k < 262]
    for k, t in enumerate(stamps):
        if k % 3 == 0:
            processor.on_mag(mag_message(t))
        processor.on_imu(imu_message(t))
    level, message, values = processor.diagnostic_status(0.1)
    assert level == DiagnosticStatus.WARN and message.startswith('tracking: 0 steps')
    assert message.endswith('; 1 gap in the IMU stamps (longest 0.130 s): messages lost or a '
                            'jumping clock')
    assert dict(values)['imu_gaps'] == '1' and dict(values)['imu_longest_gap_s'] == '0.130'
    assert processor.diagnostic_status(0.1)[0] == DiagnosticStatus.OK
    assert dict(processor.diagnostic_status(0.1)[2])['imu_gaps'] == '1'
    # Two lost samples (30 ms) cost next to nothing: counted, not warned about.
    for t in (5.0, 5.03, 5.04):
        processor.on_imu(imu_message(t))
    level, message, values = processor.diagnostic_status(0.1)
    assert level == DiagnosticStatus.OK and 'gap' not in message
    assert dict(values)['imu_gaps'] == '2'


def test_the_cdr_path_gives_the_message_path_odometry_byte_for_byte():
    # The node and the replay take and give bytes; the message path is the reference.
    from calib3d_ros.ros.cdr_messages import deterministic_cdr
    from calib3d_ros.storage.bags import TYPESTORE
    from rclpy.serialization import serialize_message

    rng = np.random.default_rng(5)
    by_message = DeadReckoningProcessor({'child_frame_id': 'hip_board'})
    by_bytes = DeadReckoningProcessor({'child_frame_id': 'hip_board'})
    outputs = 0
    for k in range(400):
        t = 3.0 + 0.01 * k
        accel = GRAVITY + rng.normal(0.0, 0.3, 3)
        gyro = rng.normal(0.0, 0.2, 3)
        imu = imu_message(t, accel=accel, gyro=gyro)
        imu.angular_velocity_covariance = list(np.eye(3).ravel() * 1e-4)
        if k % 4 == 0:
            mag = mag_message(t, field=FIELD + rng.normal(0.0, 2e-7, 3))
            assert by_message.on_mag(mag) == by_bytes.on_mag_cdr(serialize_message(mag))
        odom = by_message.on_imu(imu)
        data = serialize_message(imu)
        if k % 50 == 7:
            # Big-endian CDR goes through the message path, with the same result.
            data = bytes(TYPESTORE.serialize_cdr(TYPESTORE.deserialize_cdr(
                bytes(data), 'sensor_msgs/msg/Imu'), 'sensor_msgs/msg/Imu',
                little_endian=False))
        out = by_bytes.on_imu_cdr(data)
        assert (odom is None) == (out is None)
        if odom is not None:
            outputs += 1
            assert out.cdr == deterministic_cdr(odom)
            assert out.t == pytest.approx(t, abs=1e-9)
            assert out.floats[0:3].tolist() == [odom.pose.pose.position.x,
                                                odom.pose.pose.position.y,
                                                odom.pose.pose.position.z]
    assert outputs > 300
    assert by_bytes.counts == by_message.counts
    assert [p.pose for p in by_bytes.path().poses] == [p.pose for p in by_message.path().poses]
    assert by_bytes.on_imu_cdr(b'\x00\x01\x00\x00 garbage') is None
    assert by_bytes.on_mag_cdr(b'nonsense') is False
    assert by_bytes.counts['imu_skipped_bad_value'] == 1 and by_bytes.counts['mag_skipped'] == 1


def test_processor_accepts_the_node_only_queue_depth():
    # A dead_reckoning_node parameter file (input_queue_depth included) works offline too.
    DeadReckoningProcessor({'input_queue_depth': 20, 'step_length': 0.7})


def test_processor_refuses_bad_parameters():
    with pytest.raises(DeadReckoningError):
        DeadReckoningProcessor({'mode': 'flying'})
    with pytest.raises(DeadReckoningError):
        DeadReckoningProcessor({'no_such': 1.0})
    # A parameter file's .inf or list raised OverflowError / TypeError out of evaluate.
    for bad in ({'max_poses': math.inf}, {'max_poses': [1]}, {'max_poses': 2.5},
                {'max_poses': True}, {'max_poses': 1}, {'min_distance': [1]},
                {'min_distance': math.nan}, {'min_distance': -0.1}, {'min_distance': 'a'}):
        with pytest.raises(DeadReckoningError, match='path.m'):
            DeadReckoningProcessor({'path': bad})
    assert DeadReckoningProcessor({'path': {'max_poses': 2, 'min_distance': 0}}) \
        .path_max_poses == 2
    # A whole number written as a float, or numpy's, is a whole number (20000.0 was refused).
    for whole in (20000.0, np.int64(500)):
        assert DeadReckoningProcessor({'path': {'max_poses': whole,
                                                'min_distance': np.float32(0.5)}}) \
            .path_max_poses == int(whole)


def test_node_publishes_odometry_over_dds(rclpy_context):
    from calib3d_ros.ros.dead_reckoning_node import DeadReckoningNode
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Imu, MagneticField

    node = DeadReckoningNode(context=rclpy_context, namespace='/hip')
    peer = Node('dead_reckoning_test_peer', context=rclpy_context, namespace='/hip')
    imu_publisher = peer.create_publisher(Imu, 'imu/data_calibrated', qos_profile_sensor_data)
    mag_publisher = peer.create_publisher(MagneticField, 'imu/mag_calibrated',
                                          qos_profile_sensor_data)
    received, statuses = [], []
    peer.create_subscription(Odometry, 'odom', received.append, 50)
    peer.create_subscription(DiagnosticArray, '/diagnostics',
                             lambda array: statuses.extend(array.status), 10)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    executor.add_node(peer)
    try:
        result = node.set_parameters([Parameter('mode', value='wheel')])[0]
        assert not result.successful and 'mode' in result.reason
        assert node.set_parameters([Parameter('step_length', value=0.7)])[0].successful
        # A shallow best-effort queue lost messages whenever the node was descheduled.
        depths = {sub.topic_name: sub.qos_profile.depth for sub in node.subscriptions}
        assert depths == {'/hip/imu/data_calibrated': 200, '/hip/imu/mag_calibrated': 200}
        assert not node.set_parameters([Parameter('input_queue_depth', value=5)])[0].successful
        deadline = time.monotonic() + 10.0
        k = 0
        while time.monotonic() < deadline and (len(received) < 20 or not statuses):
            t = 5.0 + 0.01 * k
            mag_publisher.publish(mag_message(t))
            imu_publisher.publish(imu_message(t))
            k += 1
            executor.spin_once(timeout_sec=0.02)
        assert len(received) >= 20, 'no odometry within 10 s'
        assert statuses and statuses[-1].name == 'calib3d: dead reckoning'
        # The board's namespace tells the boards' statuses apart (it was '' for all), also
        # after a setting that restarts the walk (step_length above).
        assert statuses[-1].hardware_id == '/hip'
        odom = received[-1]
        assert odom.header.frame_id == 'odom' and odom.child_frame_id == 'base_link'
        assert isinstance(odom.header.stamp, Time) and odom.header.stamp.sec >= 5
        assert all(math.isfinite(v) for v in (odom.pose.pose.position.x,
                                              odom.pose.pose.orientation.w))
    finally:
        executor.shutdown()
        peer.destroy_node()
        node.destroy_node()


def test_the_path_spacing_and_use_sim_time_change_without_restarting_the_walk(rclpy_context):
    # Found in review (session 21): use_sim_time was refused as "unknown dead-reckoning
    # parameters", and path.min_distance silently restarted the walk at the origin.
    from calib3d_ros.ros.dead_reckoning_node import DeadReckoningNode
    from rclpy.parameter import Parameter
    from rclpy.serialization import serialize_message
    node = DeadReckoningNode(context=rclpy_context)
    try:
        for k in range(300):
            node._on_mag(serialize_message(mag_message(5.0 + 0.01 * k)))
            node._on_imu(serialize_message(imu_message(5.0 + 0.01 * k)))
        walk = node.processor
        assert node.set_parameters([Parameter('path.min_distance', value=0.5)])[0].successful
        assert node.processor is walk and walk.path_min_distance == 0.5
        assert node.set_parameters([Parameter('use_sim_time', value=True)])[0].successful
        assert node.processor is walk and node.get_clock().ros_time_is_active
        assert not node.set_parameters([Parameter('path.min_distance', value=-1.0)])[0].successful
        assert node.set_parameters([Parameter('step_length', value=0.7)])[0].successful
        assert node.processor is not walk  # a setting of the estimator: a new walk
    finally:
        node.destroy_node()


@pytest.mark.parametrize('override, named', [('mode:=wheel', 'mode'),
                                             ('leg_length:=5.0', 'leg_length'),
                                             ('frame_id:=""', 'frame_id')])
def test_an_unusable_start_parameter_is_one_line_without_traceback(override, named):
    # Found in review (session 21): a traceback, where the other nodes give one line.
    import subprocess
    import sys
    command = [sys.executable, '-m', 'calib3d_ros.ros.dead_reckoning_node', '--ros-args',
               '-p', override]
    result = subprocess.run(command, capture_output=True, text=True, timeout=60)
    assert result.returncode == 1 and 'Traceback' not in result.stderr
    assert 'refusing to start' in result.stderr and named in result.stderr


def test_processor_zupt_mode_aligns_at_rest_then_reports():
    processor = DeadReckoningProcessor({'mode': 'zupt'})
    outputs = [processor.on_imu(imu_message(1.0 + k / 200.0)) for k in range(400)]
    # The first second is the alignment at rest: no pose yet, then one per sample.
    assert outputs[100] is None
    assert all(o is not None for o in outputs[201:])
    last = outputs[-1]
    assert abs(last.pose.pose.position.x) < 1e-6 and abs(last.twist.twist.linear.z) < 1e-3
    assert last.twist.covariance[0] > 0.0
    # No magnetometer: the yaw is relative to the start, and the covariance says so.
    assert last.pose.covariance[35] >= math.pi ** 2
    level, message, values = processor.diagnostic_status(0.01)
    assert level == DiagnosticStatus.WARN and 'no trusted magnetometer reading' in message
    assert float(dict(values)['heading_stddev_deg']) >= 180.0


@pytest.mark.parametrize('mode', ['pdr', 'zupt'])
@pytest.mark.parametrize('accel_x, gyro_x', [(0.0, 1e200), (1e200, 0.0), (1e100, 0.0),
                                             (0.0, 2e3)])
def test_one_absurd_imu_reading_is_skipped_and_the_walk_goes_on(mode, accel_x, gyro_x):
    # 1e200 rad/s raised in the attitude's sine and stopped the node; in zupt an accel of
    # 1e200 turned the state NaN for good (no odometry after it, NaN in /diagnostics).
    processor = DeadReckoningProcessor({'mode': mode})
    for k in range(400):
        t = 1.0 + k / 200.0
        if k % 20 == 0:
            processor.on_mag(mag_message(t))
        processor.on_imu(imu_message(t))
    glitch = imu_message(3.0025, accel=GRAVITY + (accel_x, 0.0, 0.0), gyro=(gyro_x, 0.0, 0.0))
    assert processor.on_imu(glitch) is None
    assert processor.counts['imu_skipped_bad_value'] == 1
    after = [processor.on_imu(imu_message(3.005 + k / 200.0)) for k in range(100)]
    assert all(o is not None for o in after)
    last = after[-1]
    assert all(math.isfinite(v) for v in (last.pose.pose.position.x, *last.pose.covariance))
    _, _, values = processor.diagnostic_status(3.5)
    assert not any(word in value for _, value in values for word in ('nan', 'inf'))


def test_processor_turns_the_path_into_enu_when_the_heading_becomes_known():
    from calib3d_ros.simulation.scenarios import simulate_scenario

    walk = simulate_scenario('hip_out_and_back', 1)
    accel, gyro, mag, covariance = calibrated_with_late_compass(walk, 45.0)
    trusted_from = walk.mag_t[0] + 45.0
    processor = DeadReckoningProcessor({
        'declination': math.radians(walk.metadata['declination_deg']),
        'step_length': walk.path_length_m / walk.truth.step_times.size,
        'path': {'min_distance': 0.0}})
    header = Header(frame_id='imu_link')
    odom, mag_index = [], 0
    for k, t in enumerate(walk.imu_t):
        while mag_index < walk.mag_t.size and walk.mag_t[mag_index] <= t:
            header.stamp = seconds_to_stamp(walk.mag_t[mag_index])
            processor.on_mag(make_magnetic_field(header, mag[mag_index],
                                                 covariance[mag_index]))
            mag_index += 1
        header.stamp = seconds_to_stamp(t)
        out = processor.on_imu(make_imu(header, accel[k], gyro[k]))
        if out is not None:
            odom.append((t, out, out.pose.pose.position.x, out.pose.pose.position.y))
        if len(odom) == 3000:
            relative = processor.diagnostic_status(0.01)
    angle = processor.dead_reckoning.track_rotation
    level, message, values = relative
    assert level == DiagnosticStatus.WARN and dict(values)['state'] == 'relative heading'
    assert 'magnetometer not calibrated yet' in message and 'turns into ENU' in message
    assert dict(values)['track_rotation_deg'] == 'none'
    level, message, values = processor.diagnostic_status(0.01)
    assert level == DiagnosticStatus.OK and message.startswith('tracking: ')
    assert dict(values)['heading_reference'] == 'magnetometer'
    assert float(dict(values)['track_rotation_deg']) == pytest.approx(math.degrees(angle),
                                                                      abs=0.1)
    assert angle is not None and abs(angle) > math.radians(10.0)
    # Published odometry stays as it went out; the path's copy of it is turned.
    before = [o for o in odom if o[0] < trusted_from]
    assert len(before) > 3000
    assert all((o[1].pose.pose.position.x, o[1].pose.pose.position.y) == (o[2], o[3])
               for o in before)
    path = processor.path().poses
    t_last, _, x, y = before[-1]
    turned = next(p for p in path if p.header.stamp == seconds_to_stamp(t_last))
    expected = (math.cos(angle) * x - math.sin(angle) * y,
                math.sin(angle) * x + math.cos(angle) * y)
    assert (turned.pose.position.x, turned.pose.position.y) == pytest.approx(expected)
    truth_end = walk.truth.position[-1, :2]
    end = np.array([path[-1].pose.position.x, path[-1].pose.position.y])
    assert np.linalg.norm(end - truth_end) < 0.025 * walk.path_length_m
    # The turned path ends where the odometry does.
    assert end == pytest.approx([odom[-1][2], odom[-1][3]])


def test_an_unknown_parameter_is_named_in_a_warning(rclpy_context):
    # ROS drops an override no node declares; a typo would leave the default in force.
    from calib3d_ros.ros.dead_reckoning_node import DeadReckoningNode
    from rclpy.parameter import Parameter

    node = DeadReckoningNode(context=rclpy_context, parameter_overrides=[
        Parameter('step_lenght', value=0.7), Parameter('mode', value='pdr')])
    try:
        assert node.unused_parameters == [
            "'step_lenght' is not a parameter of dead_reckoning_node and is ignored; did you "
            "mean 'step_length'?"]
    finally:
        node.destroy_node()


def test_stamps_that_go_back_start_the_walk_again():
    # A bag played again or a simulator's clock reset: skipped until the clock passed the
    # old stamp, nothing came out again. As in the calibration node, more than a second
    # back is a new time base: the dead reckoning restarts at the origin and says so.
    processor = DeadReckoningProcessor()
    for k in range(300):
        if k % 3 == 0:
            processor.on_mag(mag_message(100.0 + k * 0.01))
        processor.on_imu(imu_message(100.0 + k * 0.01))
    processor.diagnostic_status(0.01)
    outputs = []
    for k in range(300):
        if k % 3 == 0:
            processor.on_mag(mag_message(10.0 + k * 0.01))
        outputs.append(processor.on_imu(imu_message(10.0 + k * 0.01)))
    assert sum(o is not None for o in outputs) >= 290
    assert processor.counts['imu_time_restarts'] == 1
    assert processor.counts['imu_skipped_time'] == 0
    level, message, values = processor.diagnostic_status(0.01)
    assert level == DiagnosticStatus.WARN and 'restarted at the origin' in message
    assert dict(values)['imu_time_restarts'] == '1'


@pytest.mark.parametrize('mode', ['pdr', 'zupt'])
@pytest.mark.parametrize('gyro_cov', [np.diag([-1.0, 0.0, 0.0]), np.zeros((3, 3))])
def test_a_gyro_covariance_not_provided_gives_the_filters_noise(mode, gyro_cov):
    # REP-145: -1 first means not provided; it went into the twist covariance as a variance.
    # All zeros (unknown) went in as a perfect gyro, until session 23.
    processor = DeadReckoningProcessor({'mode': mode, 'filter': {'gyro_noise': 0.004}})
    not_provided = gyro_cov
    header = Header(frame_id='imu_link')
    last = None
    for k in range(400):
        t = 1.0 + k / 200.0
        if k % 3 == 0:
            processor.on_mag(mag_message(t, field=(18.66e-6, 0.0, -45.79e-6)))
        header.stamp = seconds_to_stamp(t)
        out = processor.on_imu(make_imu(header, GRAVITY, np.zeros(3), np.zeros((3, 3)),
                                        not_provided))
        last = out or last
    assert last is not None and min(last.twist.covariance) >= 0.0
    angular = np.array(last.twist.covariance).reshape(6, 6)[3:, 3:]
    # The noise density of the mode's filter (the foot INS has its own, 4.4e-4) over the
    # 5 ms sample period.
    density = 0.004 if mode == 'pdr' else 4.4e-4
    np.testing.assert_allclose(angular, np.eye(3) * density ** 2 * 200.0, rtol=1e-6)


def test_zupt_mode_says_it_takes_no_heading_from_a_2d_compass():
    processor = DeadReckoningProcessor({'mode': 'zupt'})
    for k in range(400):
        t = 1.0 + k / 200.0
        if k % 3 == 0:
            processor.on_mag(mag_message(t, field=(18.66e-6, 0.0, math.nan)))
        processor.on_imu(imu_message(t))
    level, message, _ = processor.diagnostic_status(0.01)
    assert 'a 2D compass gives none in zupt mode' in message
