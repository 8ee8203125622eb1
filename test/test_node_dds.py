"""
calibration_node over real DDS, in-process: convergence, diagnostics, services, restart.

Messages are published in small batches and the test waits for their calibrated echo
before sending more, so nothing is lost to the sensor-data QoS depth whatever the speed of
the machine; every wait has a timeout.
"""
import math
import time

from calib3d_ros.estimation.calibration_model import SENSORS
from calib3d_ros.ros.calibration_node import CalibrationNode
from calib3d_ros.storage.calibration_file import load_calibration
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
import numpy as np
import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Imu, MagneticField
from std_srvs.srv import SetBool, Trigger
from test_node_stream import (
    default_truth, direction_error_deg, imu_message, mag_message, make_stream, messages)

# Small windows and frequent refits so that a minute of motion converges; the static
# detector forgets a turn faster, so that 1.5 s holds give quasi-static accel samples.
FAST_PARAMETERS = {
    'accel.window_size': 400, 'accel.refit_period_s': 2.0, 'accel.min_samples': 15,
    'accel.static_window_s': 0.1,
    'gyro.window_size': 400, 'gyro.refit_period_s': 2.0,
    'mag.window_size': 400, 'mag.refit_period_s': 2.0,
    'diagnostics_period_s': 0.2, 'stale_timeout_s': 0.6, 'save_min_interval_s': 0.0,
}
BATCH = 4
WAIT_S = 10.0


class Harness:
    """A calibration node plus a test node that feeds it and records what comes out."""

    def __init__(self, context, calibration_file, namespace='/board', **overrides):
        """Start both nodes on one executor."""
        values = dict(FAST_PARAMETERS, calibration_file=str(calibration_file), **overrides)
        parameters = [Parameter(name, value=value) for name, value in values.items()]
        self.context = context
        self.node = CalibrationNode(context=context, namespace=namespace,
                                    parameter_overrides=parameters,
                                    calibrator_api=CALIBRATOR_API)
        from rclpy.node import Node
        self.peer = Node('calibration_test_peer', context=context, namespace=namespace)
        self.imu_publisher = self.peer.create_publisher(Imu, 'imu/data_raw', 10)
        self.mag_publisher = self.peer.create_publisher(MagneticField, 'imu/mag', 10)
        self.imu_out, self.mag_out, self.diagnostics = [], [], []
        self.peer.create_subscription(Imu, 'imu/data_calibrated', self.imu_out.append, 100)
        self.peer.create_subscription(MagneticField, 'imu/mag_calibrated',
                                      self.mag_out.append, 100)
        self.peer.create_subscription(DiagnosticArray, '/diagnostics', self.diagnostics.append,
                                      qos_profile_sensor_data)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.executor.add_node(self.peer)
        self.wait_for(lambda: self.imu_publisher.get_subscription_count() > 0
                      and self.mag_publisher.get_subscription_count() > 0
                      and self.peer.count_publishers('/diagnostics') > 0)

    def wait_for(self, predicate, timeout_s=WAIT_S):
        """Spin until ``predicate()`` holds; fail the test on timeout."""
        deadline = time.monotonic() + timeout_s
        while not predicate():
            assert time.monotonic() < deadline, 'timed out waiting over DDS'
            self.executor.spin_once(timeout_sec=0.01)

    def spin_for(self, seconds):
        """Spin for ``seconds`` of wall time."""
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.01)

    def publish(self, items, expect_echo=True):
        """Publish ``(kind, msg)`` items in batches, waiting for each batch's echo."""
        batch = []
        for item in items:
            batch.append(item)
            if len(batch) == BATCH:
                self._send(batch, expect_echo)
                batch = []
        if batch:
            self._send(batch, expect_echo)

    def _send(self, batch, expect_echo):
        imu_target = len(self.imu_out) + sum(kind == 'imu' for kind, _ in batch)
        mag_target = len(self.mag_out) + sum(kind == 'mag' for kind, _ in batch)
        for kind, msg in batch:
            (self.imu_publisher if kind == 'imu' else self.mag_publisher).publish(msg)
        if expect_echo:
            self.wait_for(lambda: len(self.imu_out) >= imu_target
                          and len(self.mag_out) >= mag_target)
        else:
            self.spin_for(0.02)

    def call(self, service_type, name, request):
        """Call one of the node's services and return the response."""
        client = self.peer.create_client(service_type, name)
        assert client.wait_for_service(timeout_sec=WAIT_S)
        future = client.call_async(request)
        self.wait_for(future.done)
        self.peer.destroy_client(client)
        return future.result()

    def status(self, sensor, after=0):
        """Return the latest status of ``sensor`` among diagnostics received after ``after``."""
        found = [s for array in self.diagnostics[after:] for s in array.status
                 if s.name == f'calib3d: {sensor}']
        return found[-1] if found else None

    def close(self):
        """Destroy both nodes (the calibration node saves at that point)."""
        self.executor.remove_node(self.node)
        self.executor.remove_node(self.peer)
        self.node.destroy_node()
        self.peer.destroy_node()
        self.executor.shutdown(timeout_sec=1.0)


def _real_api():
    from calib3d_ros.ros.calibration_processor import load_calibrator_api
    try:
        return load_calibrator_api()
    except ImportError:
        from test_node_processor import FAKE_API
        return FAKE_API


CALIBRATOR_API = _real_api()


def _mag_array(msgs):
    return np.array([[m.magnetic_field.x, m.magnetic_field.y, m.magnetic_field.z]
                     for m in msgs])


@pytest.fixture
def harness(rclpy_context, tmp_path):
    """Yield a running harness whose calibration file lives in tmp_path."""
    running = Harness(rclpy_context, tmp_path / 'calibration.yaml')
    yield running
    running.close()


def test_output_converges_and_diagnostics_go_collecting_converged_stale(harness):
    truth = default_truth()
    stream = make_stream(truth, duration_s=60.0, imu_rate=50.0, mag_rate=20.0, seed=21,
                         hold_s=1.5, turn_s=0.5)
    harness.spin_for(0.3)
    first = harness.status('mag')
    assert first is not None and first.level == DiagnosticStatus.STALE
    items = list(messages(stream))
    harness.publish(items[:60])
    harness.spin_for(0.3)
    early = harness.status('mag')
    assert early.level != DiagnosticStatus.STALE
    assert {v.key: v.value for v in early.values}['state'] == 'collecting'
    harness.publish(items[60:])
    estimates = harness.node.processor.estimates
    harness.wait_for(lambda: all(estimates()[s].model != 'identity' for s in SENSORS))
    # A fresh stretch of motion, calibrated with what was learned.
    probe = make_stream(truth, duration_s=4.0, imu_rate=50.0, seed=27, start_s=1100.0)
    first_imu, first_mag = len(harness.imu_out), len(harness.mag_out)
    harness.publish(list(messages(probe)))
    error = direction_error_deg(_mag_array(harness.mag_out[first_mag:]), probe.mag_true)
    raw_error = direction_error_deg(probe.mag_raw, probe.mag_true)
    assert np.median(error) < min(2.0, np.median(raw_error) / 5.0)
    for out in harness.imu_out[first_imu:]:
        assert out.header.frame_id == 'imu_link'
    accel = np.array([[m.linear_acceleration.x, m.linear_acceleration.y,
                       m.linear_acceleration.z] for m in harness.imu_out[first_imu:]])
    accel_raw_error = np.linalg.norm(probe.accel_raw - probe.accel_true, axis=1)
    accel_error = np.linalg.norm(accel - probe.accel_true, axis=1)
    assert np.median(accel_error) < min(0.1, np.median(accel_raw_error) / 3.0)
    mark = len(harness.diagnostics)
    harness.wait_for(lambda: (harness.status('mag', mark) is not None and
                              harness.status('mag', mark).level != DiagnosticStatus.STALE))
    assert harness.status('mag', mark).message.startswith('converged')
    # No more input: every sensor goes stale, with the reason in the message.
    mark = len(harness.diagnostics)
    harness.wait_for(lambda: harness.status('accel', mark) is not None and
                     harness.status('accel', mark).level == DiagnosticStatus.STALE)
    assert 'no data for' in harness.status('accel', mark).message
    # ... and back when data flows again.
    harness.publish(list(messages(make_stream(truth, duration_s=0.5, seed=22,
                                              start_s=2000.0))))
    mark = len(harness.diagnostics)
    harness.wait_for(lambda: harness.status('accel', mark) is not None)
    assert harness.status('accel', mark).level != DiagnosticStatus.STALE


def test_a_burst_queued_behind_a_stall_comes_out_whole_and_in_order(harness):
    # While nothing spins, the node is as stalled as a descheduled process: 40 messages
    # fit its input queue (depth 50; the stock sensor-data profile keeps only 5) and are
    # all calibrated, in order, once it runs again.
    stamps = [2000.0 + 0.001 * k for k in range(40)]
    for t in stamps:
        harness.imu_publisher.publish(imu_message(t, [0.0, 0.0, 9.81], [0.01, 0.0, 0.0]))
    time.sleep(0.2)
    harness.wait_for(lambda: len(harness.imu_out) >= len(stamps))
    harness.spin_for(0.2)
    out = [m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for m in harness.imu_out]
    assert np.allclose(out, stamps, atol=1e-6)
    assert all(math.isfinite(m.linear_acceleration.z) for m in harness.imu_out)


def test_services_save_reset_freeze_and_restart_restores(rclpy_context, tmp_path):
    path = tmp_path / 'calibration.yaml'
    harness = Harness(rclpy_context, path)
    try:
        response = harness.call(Trigger, '/board/calibration_node/save', Trigger.Request())
        assert not response.success and 'nothing calibrated' in response.message
        truth = default_truth()
        harness.publish(list(messages(make_stream(truth, duration_s=30.0, imu_rate=50.0,
                                                  seed=23))))
        harness.wait_for(lambda: harness.node.processor.estimates()['mag'].model
                         != 'identity')
        response = harness.call(Trigger, '/board/calibration_node/save', Trigger.Request())
        assert response.success, response.message
        saved = load_calibration(path)
        assert 'mag' in saved
        response = harness.call(SetBool, '/board/calibration_node/freeze',
                                SetBool.Request(data=True))
        assert response.success and 'frozen' in response.message
        frozen = harness.node.processor.estimates()['mag']
        harness.publish(list(messages(make_stream(truth, duration_s=10.0, imu_rate=50.0,
                                                  seed=24, start_s=3000.0))))
        assert harness.node.processor.estimates()['mag'] is frozen
        harness.call(SetBool, '/board/calibration_node/freeze', SetBool.Request(data=False))
        response = harness.call(Trigger, '/board/calibration_node/reset', Trigger.Request())
        assert response.success
        assert harness.node.processor.estimates()['mag'].model == 'identity'
        raw = make_stream(truth, duration_s=1.0, seed=25, start_s=4000.0)
        harness.publish([('mag', mag_message(raw.mag_t[0], raw.mag_raw[0]))])
        echoed = _mag_array(harness.mag_out[-1:])[0]
        assert np.allclose(echoed, raw.mag_raw[0])
    finally:
        harness.close()
    # A new node on the same file is calibrated from its first message.
    restarted = Harness(rclpy_context, path, namespace='/board2')
    try:
        probe = make_stream(default_truth(), duration_s=1.0, seed=26, start_s=5000.0)
        restarted.publish([('mag', mag_message(probe.mag_t[0], probe.mag_raw[0]))])
        calibrated = _mag_array(restarted.mag_out[-1:])
        assert np.allclose(calibrated[0], saved['mag'].apply(probe.mag_raw[0]))
        assert direction_error_deg(calibrated, probe.mag_true[:1])[0] < 2.0
    finally:
        restarted.close()


def test_bad_input_on_topics_never_reaches_the_output(harness):
    good = ('imu', imu_message(10.0, [0.1, 0.2, 9.8], [0.0, 0.0, 0.0]))
    harness.publish([good])
    bad = [('imu', imu_message(10.1, [math.nan, 0.0, 9.8], [0.0, 0.0, 0.0])),
           ('imu', imu_message(10.2, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])),
           ('imu', imu_message(9.9, [0.1, 0.2, 9.8], [0.0, 0.0, 0.0])),
           ('imu', imu_message(10.3, [math.inf, 0.0, 9.8], [0.0, 0.0, 0.0])),
           ('mag', mag_message(10.0, [math.nan, math.nan, math.nan])),
           ('mag', mag_message(10.1, [0.0, 0.0, 0.0]))]
    mark = len(harness.diagnostics)
    harness.publish(bad, expect_echo=False)
    harness.publish([('imu', imu_message(10.4, [0.1, 0.2, 9.8], [0.0, 0.0, 0.0])),
                     ('mag', mag_message(10.4, [2e-5, 1e-5, -4e-5]))])
    assert len(harness.imu_out) == 2 and len(harness.mag_out) == 1
    for msg in harness.imu_out:
        assert all(math.isfinite(v) for v in (msg.linear_acceleration.x,
                                              msg.linear_acceleration.y,
                                              msg.linear_acceleration.z))
    harness.wait_for(lambda: harness.status('accel', mark) is not None)
    status = harness.status('accel', mark)
    assert status.level == DiagnosticStatus.WARN and 'skipped bad input' in status.message
    values = {v.key: v.value for v in status.values}
    assert values['skipped_nonfinite'] == '2' and values['skipped_zero'] == '1'
    assert values['skipped_stamp_backwards'] == '1'


@pytest.mark.parametrize('name, value, reason', [
    ('mag.window_size', 2, 'window_size'),
    ('accel.min_coverage', 1.5, ''),
    ('stale_timeout_s', -1.0, ''),
    ('mag.saturation', 0.0, ''),
])
def test_out_of_range_parameters_are_rejected_with_a_reason(harness, name, value, reason):
    before = harness.node.get_parameter(name).value
    result = harness.node.set_parameters([Parameter(name, value=value)])[0]
    assert not result.successful and result.reason
    assert reason in result.reason
    assert harness.node.get_parameter(name).value == before


def test_a_parameter_the_node_does_not_have_is_named_in_a_warning(rclpy_context, tmp_path):
    # ROS drops an override no node declares: a typo would leave the default in force.
    running = Harness(rclpy_context, tmp_path / 'calibration.yaml',
                      **{'mag.windw_size': 500, 'gyro.known_field': 0.0})
    try:
        assert running.node.unused_parameters == [
            "'gyro.known_field' is ignored: the gyro calibrator has no such setting",
            "'mag.windw_size' is not a parameter of calibration_node and is ignored; did you "
            "mean 'mag.window_size'?"]
        assert running.node.get_parameter('mag.window_size').value == 400
    finally:
        running.close()


def test_valid_parameter_change_applies_and_keeps_the_calibration(harness):
    result = harness.node.set_parameters([Parameter('mag.window_size', value=800)])[0]
    assert result.successful, result.reason
    assert harness.node.processor.channels['mag'].config.window_size == 800
    assert harness.node.get_parameter('diagnostics_period_s').value == 0.2
    result = harness.node.set_parameters([Parameter('diagnostics_period_s', value=2.0)])[0]
    assert not result.successful


def test_markers_are_published_when_enabled(rclpy_context, tmp_path):
    from visualization_msgs.msg import MarkerArray
    harness = Harness(rclpy_context, tmp_path / 'calibration.yaml', **{'markers.enabled': True})
    try:
        received = []
        harness.peer.create_subscription(MarkerArray, '/board/calibration_node/markers',
                                         received.append, 10)
        harness.publish(list(messages(make_stream(default_truth(), duration_s=2.0,
                                                  imu_rate=50.0, seed=28))))
        harness.wait_for(lambda: received)
        assert {m.ns for m in received[-1].markers} == {'calib3d/accel', 'calib3d/mag'}
    finally:
        harness.close()


def _start_node_process(namespace, *parameters):
    """Start calibration_node as ros2 run does (its own main) with ``name:=value`` params."""
    import os
    from pathlib import Path
    import subprocess
    import sys
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    command = [sys.executable, '-m', 'calib3d_ros.ros.calibration_node', '--ros-args',
               '-r', f'__ns:={namespace}']
    for parameter in parameters:
        command += ['-p', parameter]
    return subprocess.Popen(command, env=env, stderr=subprocess.PIPE, text=True)


def _raw_feeder(rclpy_context, node):
    """
    Return ``(executor, imu, mag, echoes)`` for a peer ``node`` of a node process.

    The publishers send the raw topics; ``echoes`` collects the calibrated magnetometer.
    """
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    imu = node.create_publisher(Imu, 'imu/data_raw', 10)
    mag = node.create_publisher(MagneticField, 'imu/mag', 10)
    echoes = []
    node.create_subscription(MagneticField, 'imu/mag_calibrated', echoes.append, 100)
    return executor, imu, mag, echoes


def _publish_and_await_mag_echo(executor, imu, mag, echoes, kind, msg):
    """Publish one message; after a magnetometer one, wait (5 s at most) for its echo."""
    (imu if kind == 'imu' else mag).publish(msg)
    if kind == 'mag':
        # Lock-step on the magnetometer echo so the best-effort queue never drops.
        target, wait_until = len(echoes) + 1, time.monotonic() + 5.0
        while len(echoes) < target and time.monotonic() < wait_until:
            executor.spin_once(timeout_sec=0.01)


def test_node_process_saves_at_ctrl_c(rclpy_context, tmp_path):
    from pathlib import Path
    import signal
    from rclpy.node import Node
    path = tmp_path / 'calibration.yaml'
    process = _start_node_process('/shutdown', f'calibration_file:={path}',
                                  'save_min_interval_s:=1000.0', 'mag.refit_period_s:=2.0',
                                  'mag.window_size:=400')
    feeder = Node('shutdown_feeder', context=rclpy_context, namespace='/shutdown')
    try:
        executor, imu, mag, echoes = _raw_feeder(rclpy_context, feeder)
        deadline = time.monotonic() + 30.0
        while imu.get_subscription_count() == 0 or mag.get_subscription_count() == 0:
            assert time.monotonic() < deadline, 'node process never subscribed'
            executor.spin_once(timeout_sec=0.05)
        for kind, msg in messages(make_stream(default_truth(), duration_s=20.0,
                                              imu_rate=50.0, seed=29)):
            _publish_and_await_mag_echo(executor, imu, mag, echoes, kind, msg)
        # The first accepted fit saves at once; the rate limit holds every later one back
        # until the shutdown save.
        before = path.stat().st_mtime_ns if path.exists() else None
        # The learner process, to check it ends with the node.
        children = [int(pid) for task in Path(f'/proc/{process.pid}/task').glob('*/children')
                    for pid in task.read_text().split()]
        assert len(children) == 1
        process.send_signal(signal.SIGINT)
        _, stderr = process.communicate(timeout=30)
        assert process.returncode == 0, stderr
        assert 'at shutdown: saved' in stderr
        assert not Path(f'/proc/{children[0]}').exists()
        assert path.stat().st_mtime_ns != before
        assert load_calibration(path)['mag'].model != 'identity'
    finally:
        if process.poll() is None:
            process.kill()
            process.communicate()
        feeder.destroy_node()


def test_node_process_serves_services_parameters_and_timers_between_messages(rclpy_context,
                                                                             tmp_path):
    # The node process serves services, parameter changes and the diagnostics timer on the
    # thread of the message path (its own main, as ros2 run starts it): all of them must
    # answer while messages flow, and no message may be lost to them.
    from rcl_interfaces.msg import Parameter as ParameterMsg, ParameterType, ParameterValue
    from rcl_interfaces.srv import GetParameters, SetParameters
    from rclpy.node import Node
    process = _start_node_process('/fastloop', f'calibration_file:={tmp_path / "c.yaml"}',
                                  'diagnostics_period_s:=0.2')
    peer = Node('fastloop_peer', context=rclpy_context, namespace='/fastloop')
    try:
        executor, imu, mag, echoes = _raw_feeder(rclpy_context, peer)
        diagnostics = []
        peer.create_subscription(DiagnosticArray, '/diagnostics', diagnostics.append, 10)
        freeze = peer.create_client(SetBool, 'calibration_node/freeze')
        set_parameters = peer.create_client(SetParameters, 'calibration_node/set_parameters')
        get_parameters = peer.create_client(GetParameters, 'calibration_node/get_parameters')
        deadline = time.monotonic() + 30.0
        while imu.get_subscription_count() == 0 or mag.get_subscription_count() == 0 \
                or not freeze.service_is_ready() or not set_parameters.service_is_ready():
            assert time.monotonic() < deadline, 'node process never came up'
            executor.spin_once(timeout_sec=0.05)
        # Matched on this side is not yet matched on the node's: the first best-effort
        # message could still be dropped there.
        settle_until = time.monotonic() + 1.0
        while time.monotonic() < settle_until:
            executor.spin_once(timeout_sec=0.05)

        def call(client, request):
            future = client.call_async(request)
            executor.spin_until_future_complete(future, timeout_sec=WAIT_S)
            assert future.done(), 'no answer while messages flow'
            return future.result()

        stream = make_stream(default_truth(), duration_s=6.0, imu_rate=50.0, seed=30)
        for index, (kind, msg) in enumerate(messages(stream)):
            _publish_and_await_mag_echo(executor, imu, mag, echoes, kind, msg)
            if index == 100:
                assert call(freeze, SetBool.Request(data=True)).success
            if index == 150:
                change = ParameterMsg(name='stale_timeout_s', value=ParameterValue(
                    type=ParameterType.PARAMETER_DOUBLE, double_value=3.5))
                assert call(set_parameters, SetParameters.Request(
                    parameters=[change])).results[0].successful
        assert len(echoes) == len(stream.mag_t)
        values = call(get_parameters, GetParameters.Request(names=['stale_timeout_s'])).values
        assert values[0].double_value == 3.5
        wait_until = time.monotonic() + 5.0
        while not any('frozen' in status.message or any(
                kv.key == 'state' and kv.value == 'frozen' for kv in status.values)
                for array in diagnostics for status in array.status):
            assert time.monotonic() < wait_until, 'diagnostics never said frozen'
            executor.spin_once(timeout_sec=0.05)
    finally:
        process.terminate()
        process.communicate(timeout=30)
        peer.destroy_node()


@pytest.mark.parametrize('override, reason', [
    ('mag.window_size:=2', 'out of range'),
    ('mag.window_size:=2.5', "expecting type 'INTEGER'"),
    ('mag.min_samples:=5000', 'min_samples must be within'),
    ('learner_priority:=realtime', 'learner_priority must be one of'),
])
def test_node_refuses_to_start_on_bad_parameters_with_one_line(tmp_path, override, reason):
    process = _start_node_process('/', override, f'calibration_file:={tmp_path / "c.yaml"}')
    _, stderr = process.communicate(timeout=60)
    assert process.returncode == 1
    lines = [line for line in stderr.splitlines() if 'refusing to start' in line]
    assert len(lines) == 1 and reason in lines[0], stderr
    assert 'Traceback' not in stderr


def test_the_board_temperature_reaches_the_gyro_status(harness):
    # imu/temperature beside the raw topics, in the node's namespace; an impossible reading
    # is left out and said so.
    from calib3d_ros.ros.conversions import seconds_to_stamp
    from sensor_msgs.msg import Temperature
    from std_msgs.msg import Header
    publisher = harness.peer.create_publisher(Temperature, 'imu/temperature', 10)
    harness.wait_for(lambda: publisher.get_subscription_count() > 0)
    stream = make_stream(default_truth(), duration_s=3.0, imu_rate=50.0, seed=23)
    items = list(messages(stream))
    harness.publish(items[:20])
    for celsius, seconds in ((31.5, 1000.2), (float('nan'), 1001.4)):
        publisher.publish(Temperature(header=Header(frame_id='imu_link',
                                                    stamp=seconds_to_stamp(seconds)),
                                      temperature=celsius, variance=0.0))
    harness.publish(items[20:])
    processor = harness.node.processor
    harness.wait_for(lambda: processor.temperatures_used == 1
                     and processor.temperatures_skipped == 1)
    # The gyro learns in the node's learner process: its status shows the temperature
    # once the queued reading has reached it.

    def gyro_values():
        status = harness.status('gyro')
        return {} if status is None else {v.key: v.value for v in status.values}

    harness.wait_for(lambda: gyro_values().get('temperature') == '31.5 C')
    values = gyro_values()
    assert values['temperatures_used'] == '1' and values['temperatures_skipped'] == '1'


def test_a_clock_that_goes_back_still_lets_a_silent_input_go_stale(rclpy_context, tmp_path):
    # Suspected in review (session 21): under use_sim_time a bag played again sends /clock
    # back; the last receive time then lay in the future and a silent input showed OK
    # until the clock had caught up with it.
    from calib3d_ros.ros.dead_reckoning_node import DeadReckoningNode
    from rclpy.time import Time
    node = CalibrationNode(context=rclpy_context, parameter_overrides=[
        Parameter('calibration_file', value=str(tmp_path / 'calibration.yaml')),
        Parameter('use_sim_time', value=True), Parameter('stale_timeout_s', value=2.0)])
    walker = DeadReckoningNode(context=rclpy_context, parameter_overrides=[
        Parameter('use_sim_time', value=True)])
    try:
        def clock_at(seconds):
            for each in (node, walker):
                each.get_clock().set_ros_time_override(Time(seconds=seconds))
        clock_at(1000.0)
        node._receive_times['imu'] = node._receive_times['mag'] = 1000.0
        walker._last_imu_s = 1000.0
        clock_at(100.0)  # the bag again, from its start; its input then stops
        node._on_diagnostics_timer()
        walker._publish_path_and_status()
        clock_at(103.0)
        statuses = node.processor.diagnostic_statuses(103.0, node._receive_times)
        assert all(level == DiagnosticStatus.STALE for level, name, *_ in statuses
                   if name != 'calib3d: calibration file')
        since = 103.0 - walker._last_imu_s
        assert since == pytest.approx(3.0)
        # Data before the first /clock is received at time zero: at the first tick of a
        # simulated board's clock it read 'stale: no data for 11.9 s' (and the dead
        # reckoning 'no IMU data for 10.1 s'), with data flowing.
        node._receive_times['imu'] = node._receive_times['mag'] = 0.0
        walker._last_imu_s = 0.0
        clock_at(11.9)
        node._on_diagnostics_timer()
        walker._publish_path_and_status()
        statuses = node.processor.diagnostic_statuses(11.9, node._receive_times)
        assert not any(level == DiagnosticStatus.STALE for level, *_ in statuses)
        assert walker._last_imu_s == pytest.approx(11.9)
    finally:
        walker.destroy_node()
        node.destroy_node()
