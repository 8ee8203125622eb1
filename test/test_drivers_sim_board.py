"""sim_board (direct and pty modes), the simulated bag writer and the simulate command."""
import threading
import time

from calib3d_ros.__main__ import main as calib3d_main
from calib3d_ros.estimation.calibration_model import CalibrationEstimate
from calib3d_ros.ros.conversions import stamp_to_seconds
from calib3d_ros.ros.inemo_driver_node import InemoDriverNode
from calib3d_ros.ros.sim_board_node import SimBoardNode
from calib3d_ros.ros.simulated_bag import STAMP_OFFSET_S, write_simulated_bag
from calib3d_ros.simulation.scenarios import simulate_scenario
from calib3d_ros.storage.bags import list_topics, read_bag
from nav_msgs.msg import Odometry
import numpy as np
import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, MagneticField, Temperature
from std_msgs.msg import String
import yaml

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)


def spin(executor, condition, timeout_s=30.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not condition():
        executor.spin_once(timeout_sec=0.005)
    return condition()


def subscribe(node):
    received = {'imu': [], 'mag': [], 'odom': [], 'calibration': [], 'clock': [],
                'temperature': []}
    node.create_subscription(Imu, 'imu/data_raw', received['imu'].append, 5000)
    node.create_subscription(MagneticField, 'imu/mag', received['mag'].append, 5000)
    node.create_subscription(Odometry, 'ground_truth/odom', received['odom'].append, 5000)
    node.create_subscription(String, 'ground_truth/calibration',
                             received['calibration'].append, LATCHED)
    node.create_subscription(Clock, '/clock', received['clock'].append, 100)
    node.create_subscription(Temperature, 'imu/temperature', received['temperature'].append,
                             100)
    return received


def test_direct_mode_publishes_raw_topics_truth_and_clock_sped_up(rclpy_context):
    sim = SimBoardNode(context=rclpy_context, parameter_overrides=[
        Parameter('scenario', value='compass_2d_walk'), Parameter('duration_s', value=6.0),
        Parameter('speed', value=10.0), Parameter('publish_clock', value=True)])
    sink = Node('sink', context=rclpy_context)
    received = subscribe(sink)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(sim)
    executor.add_node(sink)
    try:
        assert spin(executor, lambda: sim.finished and len(received['odom']) >= 600)
        spin(executor, lambda: len(received['imu']) >= 600, timeout_s=2.0)
        assert len(received['imu']) == 600 and len(received['mag']) == 60
        assert np.isnan(received['mag'][0].magnetic_field.z)
        (calibration,) = received['calibration']
        blocks = yaml.safe_load(calibration.data)
        assert CalibrationEstimate.from_dict(blocks['mag']).planar
        odom = received['odom'][-1]
        assert odom.header.frame_id == 'odom' and odom.child_frame_id == 'base_link'
        last_truth = sim.recording.truth.position[-1] - sim.recording.truth.position[0]
        assert odom.pose.pose.position.x == pytest.approx(last_truth[0])
        stamps = [stamp_to_seconds(m.header.stamp) for m in received['imu']]
        assert stamps[0] == pytest.approx(STAMP_OFFSET_S)
        clock = [stamp_to_seconds(m.clock) for m in received['clock']]
        assert np.all(np.diff(clock) >= 0) and clock[-1] == pytest.approx(stamps[-1], abs=0.02)
        # The board temperature once a simulated second, as a driver gives it (it was
        # missing, and with it the gyro's temperature model in this mode).
        spin(executor, lambda: len(received['temperature']) >= 6, timeout_s=2.0)
        temperature_stamps = [stamp_to_seconds(m.header.stamp)
                              for m in received['temperature']]
        assert len(temperature_stamps) == 6
        assert np.diff(temperature_stamps) == pytest.approx(1.0, abs=0.011)
        rows = np.searchsorted(sim.recording.imu_t + STAMP_OFFSET_S,
                               np.array(temperature_stamps) - 1e-6)
        assert [m.temperature for m in received['temperature']] == pytest.approx(
            sim.recording.temperature_c[rows].tolist())
    finally:
        executor.shutdown()
        sim.destroy_node()
        sink.destroy_node()


def test_pty_mode_feeds_the_driver_under_sim_time(rclpy_context, tmp_path):
    port = str(tmp_path / 'sim_inemo')
    sim = SimBoardNode(context=rclpy_context, parameter_overrides=[
        Parameter('scenario', value='full_rotations'), Parameter('duration_s', value=8.0),
        Parameter('mode', value='pty'), Parameter('port', value=port),
        Parameter('speed', value=2.0), Parameter('publish_clock', value=True)])
    driver = InemoDriverNode(context=rclpy_context, parameter_overrides=[
        Parameter('port', value=port), Parameter('use_sim_time', value=True)])
    sink = Node('sink', context=rclpy_context)
    imu = []
    sink.create_subscription(Imu, 'imu/data_raw', imu.append, 5000)
    # One executor per node, each in its own thread, as separate processes would run: the
    # driver's /clock subscription must not queue behind the test's own callbacks.
    stop = threading.Event()
    executors = [SingleThreadedExecutor(context=rclpy_context) for _ in range(3)]
    for executor, node in zip(executors, (sim, driver, sink)):
        executor.add_node(node)
    threads = [threading.Thread(target=spin_while, args=(e, stop), daemon=True)
               for e in executors[:2]]
    for thread in threads:
        thread.start()
    try:
        assert spin(executors[2], lambda: sim.runner.finished)
        sent = sim.runner.board.frames_sent
        spin(executors[2], lambda: len(imu) >= sent, timeout_s=30.0)
        # However long the handshake took, every frame sent after Start arrives.
        assert len(imu) == sim.runner.board.frames_sent > 100
        # Driver stamps are receive times on /clock, smoothed by the frame counter: 10 ms
        # apart and close to the sampling time, within the /clock step (20 ms here) plus
        # however late /clock reaches the driver on a loaded machine, which makes frames
        # look early. The clock's own accuracy is pinned in test_protocols_sample_clock.
        recording = sim.recording
        stamps = np.array([stamp_to_seconds(m.header.stamp) for m in imu]) - STAMP_OFFSET_S
        rows = sim.runner.board.start_row + np.arange(len(imu))
        assert np.median(np.diff(stamps)) == pytest.approx(0.01, abs=1e-3)
        assert np.abs(np.median(stamps - recording.imu_t[rows])) < 0.2
        assert np.abs(stamps - recording.imu_t[rows]).max() < 0.5
        accel = np.array([[m.linear_acceleration.x, m.linear_acceleration.y,
                           m.linear_acceleration.z] for m in imu])
        assert np.abs(accel - recording.accel[rows]).max() < 1e-12
    finally:
        stop.set()
        for thread in threads:
            thread.join(timeout=5.0)
        driver.shutdown()
        sim.shutdown()
        for executor in executors:
            executor.shutdown()
        for node in (sim, driver, sink):
            node.destroy_node()


def spin_while(executor, stop):
    while not stop.is_set():
        executor.spin_once(timeout_sec=0.01)


def test_simulated_bag_has_truth_first_and_the_raw_topics(tmp_path):
    recording = simulate_scenario('wrist_small_motion', 2, duration_s=5.0)
    counts = write_simulated_bag(recording, tmp_path / 'bag', odom_every=2)
    assert counts['/imu/data_raw'] == 500 and counts['/ground_truth/odom'] == 250
    assert counts['/imu/mag'] == recording.mag_t.size
    first = next(read_bag(tmp_path / 'bag'))
    assert first.topic == '/ground_truth/calibration'
    blocks = yaml.safe_load(first.msg.data)
    accel = CalibrationEstimate.from_dict(blocks['accel'])
    assert np.allclose(accel.offset, recording.true_calibration['accel'].offset)
    imu = [m.msg for m in read_bag(tmp_path / 'bag', ['/imu/data_raw'])]
    assert imu[10].linear_acceleration.x == recording.accel[10, 0]
    assert stamp_to_seconds(imu[10].header.stamp) == pytest.approx(STAMP_OFFSET_S + 0.1)


def test_simulate_command_writes_a_bag_and_reports_bad_input(tmp_path, capsys):
    output = tmp_path / 'cli'
    code = calib3d_main(['simulate', 'full_rotations', '--seed', '3', '--duration', '3',
                         '--output', str(output)])
    assert code == 0
    topics = list_topics(output)
    assert topics['/imu/data_raw'] == ('sensor_msgs/msg/Imu', 300)
    assert calib3d_main(['simulate', 'nonsense', '--output', str(tmp_path / 'x')]) == 2
    assert 'unknown scenario' in capsys.readouterr().err
    assert calib3d_main(['simulate', 'full_rotations', '--output', str(output)]) == 2
    assert calib3d_main(['simulate', 'hip_walk_loop', '--no-gesture', '--duration', '3',
                         '--output', str(tmp_path / 'walk')]) == 0


def test_simulate_writes_the_same_bytes_every_time(tmp_path):
    # Found in review (session 21): rclpy's serializer leaves CDR padding as the fresh
    # buffer held it, so two runs wrote bags differing in 779 bytes (the same messages).
    for run in ('first', 'second'):
        assert calib3d_main(['simulate', 'full_rotations', '--seed', '3', '--duration', '2',
                             '--output', str(tmp_path / run / 'bag')]) == 0
    first, second = ((tmp_path / run / 'bag' / 'bag.mcap').read_bytes()
                     for run in ('first', 'second'))
    assert first == second


def test_real_recording_conversion_keeps_its_licence(tmp_path, shared_data):
    output = tmp_path / 'real'
    code = calib3d_main(['simulate', '--from-recording', 'xio_fusion_sensor_data',
                         '--output', str(output), '--data-dir', str(shared_data)])
    assert code == 0
    assert (tmp_path / 'licenses' / 'xio_fusion_sensor_data' / 'LICENSE.md').is_file()
    first = next(read_bag(output, ['/imu/data_raw'])).msg
    assert first.linear_acceleration.z == pytest.approx(0.9970807 * 9.80665)
    assert first.angular_velocity.y == pytest.approx(np.radians(-0.1517251))


def test_an_unknown_parameter_is_named_in_a_warning(rclpy_context):
    # As in every node of the package (driver_common.declare_validated_parameters).
    sim = SimBoardNode(context=rclpy_context, parameter_overrides=[
        Parameter('scenarioo', value='compass_2d_walk'), Parameter('baud', value=9600)])
    try:
        # A name like none of the node's own (another node's, from a shared /** section)
        # gets no suggestion.
        assert sim.unused_parameters == [
            "'baud' is not a parameter of sim_board and is ignored",
            "'scenarioo' is not a parameter of sim_board and is ignored; did you mean "
            "'scenario'?"]
    finally:
        sim.destroy_node()


def test_regenerating_the_bags_without_the_real_data_keeps_the_real_bag(
        tmp_path, monkeypatch, capsys):
    # Found in review (session 21): --all-bags deleted the converted real bag before it
    # found that the recording to convert it from was not there.
    from calib3d_ros.commands import simulate
    monkeypatch.setattr(simulate, 'COMMITTED_BAGS',
                        {'short_rotations': ('full_rotations', 3, None, 2.0)})
    real = tmp_path / ('real_' + simulate.REAL_RECORDINGS[0])
    real.mkdir()
    (real / 'metadata.yaml').write_text('kept')
    assert calib3d_main(['simulate', '--all-bags', '--output-dir', str(tmp_path),
                         '--data-dir', str(tmp_path / 'no_data')]) == 0
    assert (real / 'metadata.yaml').read_text() == 'kept'
    assert 'left as it is' in capsys.readouterr().err
    assert list_topics(tmp_path / 'short_rotations')['/imu/data_raw'][1] == 200
    assert sorted(p.name for p in tmp_path.iterdir()) == [real.name, 'short_rotations']
