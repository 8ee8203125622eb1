"""inemo_driver against the simulated iNEMO V2 board through a pseudo-terminal, over DDS."""
import time

from calib3d_ros.ros.conversions import stamp_to_seconds
from calib3d_ros.ros.inemo_driver_node import InemoDriverNode
from calib3d_ros.simulation.board_simulator import FaultPlan, InemoV2Board
from calib3d_ros.simulation.pty_link import PtyBoardRunner
from calib3d_ros.simulation.scenarios import simulate_scenario
from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import FluidPressure, Imu, MagneticField, Temperature

TIMEOUT_S = 30.0


@pytest.fixture(scope='module')
def recording():
    return simulate_scenario('hip_walk_loop', 4, duration_s=4.0)


class Harness:
    """A board behind a pty, the driver node and a subscriber node in one executor."""

    def __init__(self, context, recording, faults=None, link_path=None, **parameters):
        # Streaming starts at the first sample however long the handshake takes.
        self.board = InemoV2Board(recording, faults, from_first_sample=True)
        self.runner = PtyBoardRunner(self.board, link_path=link_path)
        port = self.runner.start()
        overrides = [Parameter('port', value=port), Parameter('reopen.max_backoff_s', value=0.2)]
        overrides += [Parameter(k.replace('__', '.'), value=v) for k, v in parameters.items()]
        self.driver = InemoDriverNode(context=context, parameter_overrides=overrides)
        self.sink = Node('sink', context=context)
        names = ('imu', 'mag', 'temperature', 'pressure', 'diagnostics')
        self.received = {name: [] for name in names}
        for name, kind, topic in (('imu', Imu, 'imu/data_raw'), ('mag', MagneticField, 'imu/mag'),
                                  ('temperature', Temperature, 'imu/temperature'),
                                  ('pressure', FluidPressure, 'imu/pressure'),
                                  ('diagnostics', DiagnosticArray, '/diagnostics')):
            self.sink.create_subscription(kind, topic, self.received[name].append, 2000)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.driver)
        self.executor.add_node(self.sink)

    def spin_until(self, condition, timeout_s=TIMEOUT_S):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and not condition():
            self.executor.spin_once(timeout_sec=0.005)
        return condition()

    def run_to_end(self):
        assert self.spin_until(lambda: self.runner.finished), 'the board never finished'

        # A loaded machine reads late: wait for the last frame, or (when the last frames
        # were damaged on purpose) for one close to it.
        def seen_last():
            return self.driver.counter.last == self.board.counter

        def near_the_end():
            last = self.driver.counter.last
            return last is not None and self.board.counter - last <= 5

        if not self.spin_until(seen_last, timeout_s=3.0):
            self.spin_until(near_the_end, timeout_s=20.0)
        self.spin_until(lambda: False, timeout_s=0.3)  # let the last messages arrive

    def close(self):
        self.driver.shutdown()
        self.runner.stop()
        self.executor.shutdown()
        self.driver.destroy_node()
        self.sink.destroy_node()


def imu_values(messages):
    """Return (N, 6) accel and gyro of Imu messages."""
    return np.array([[m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z,
                      m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z]
                     for m in messages])


def all_from_recording(recording, messages):
    """Return True when every message carries the values of some recording sample."""
    known = {tuple(row) for row in np.round(np.hstack([recording.accel, recording.gyro]), 9)}
    return all(tuple(v) in known for v in np.round(imu_values(messages), 9))


def test_clean_stream_reproduces_the_recording(rclpy_context, recording):
    harness = Harness(rclpy_context, recording)
    try:
        harness.run_to_end()
        imu = harness.received['imu']
        assert len(imu) == harness.board.frames_sent == recording.imu_t.size
        rows = harness.board.start_row + np.arange(len(imu))
        values = imu_values(imu)
        # The same counts and the same nominal factors: identical to the last bit.
        assert np.abs(values[:, :3] - recording.accel[rows]).max() < 1e-12
        assert np.abs(values[:, 3:] - recording.gyro[rows]).max() < 1e-12
        first = imu[0]
        assert first.orientation_covariance[0] == -1.0
        assert first.header.frame_id == 'imu_link'
        accel_std = harness.driver.accel_chip.noise_std_si
        assert first.linear_acceleration_covariance[0] == pytest.approx(accel_std ** 2)
        stamps = np.array([stamp_to_seconds(m.header.stamp) for m in imu])
        assert (np.diff(stamps) > 0).all()
        assert np.median(np.diff(stamps)) == pytest.approx(0.01, abs=5e-4)
        mags = harness.received['mag']
        assert 25 <= len(mags) / (len(imu) / 100.0) <= 36  # the 30 Hz chip, held in frames
        mag_values = np.array([[m.magnetic_field.x, m.magnetic_field.y, m.magnetic_field.z]
                               for m in mags])
        expected = recording.mag[recording.mag_index[rows]]
        assert all(np.abs(expected - value).max(axis=1).min() < 1e-12 for value in mag_values)
        temperature = harness.received['temperature'][-1].temperature
        assert temperature == pytest.approx(recording.temperature_c[rows[-1]], abs=0.26)
        # Every frame carries it; imu/temperature.period_s (1 s) lets one a second out.
        temperature_stamps = np.array([stamp_to_seconds(m.header.stamp)
                                       for m in harness.received['temperature']])
        assert len(temperature_stamps) == pytest.approx((stamps[-1] - stamps[0]) + 1, abs=1)
        assert np.all(np.diff(temperature_stamps) >= 1.0 - 1e-9)
        pressure = harness.received['pressure'][-1].fluid_pressure
        assert pressure == pytest.approx(recording.pressure_pa[rows[-1]], abs=10.0)
        statuses = [s for array in harness.received['diagnostics'] for s in array.status]
        assert any(s.message == 'streaming' for s in statuses)
        assert harness.driver.counter.lost == 0 and harness.driver.parser.stats.resyncs == 0
        harness.driver.shutdown()  # sends Stop acquisition
        deadline = time.monotonic() + 5.0
        while harness.board.streaming and time.monotonic() < deadline:
            time.sleep(0.01)
        assert not harness.board.streaming
    finally:
        harness.close()


def test_faults_are_survived_and_counted(rclpy_context, recording, tmp_path):
    faults = FaultPlan(garbage_rate_hz=8.0, truncate_probability=0.02, drop_probability=0.02,
                       nack_commands=2, vanish_at_s=1.5, vanish_for_s=0.4, seed=5)
    harness = Harness(rclpy_context, recording, faults, link_path=str(tmp_path / 'inemo'))
    try:
        harness.run_to_end()
        driver, injected = harness.driver, harness.board.injected
        assert harness.runner.vanished == 1
        assert driver.link.losses >= 1 and driver.link.opens >= 2
        assert driver.session.nacks >= injected.nacks == 2
        assert driver.parser.stats.discarded_bytes >= 0.5 * injected.garbage_bytes
        assert driver.counter.lost >= injected.dropped
        imu = harness.received['imu']
        assert all_from_recording(recording, imu), 'a damaged frame reached imu/data_raw'
        last = imu_values(imu[-1:])[0, :3]
        tail = recording.accel[-10:]
        assert np.abs(tail - last).max(axis=1).min() < 1e-12  # it streamed to the end
        assert len(imu) > 100
        statuses = [s for array in harness.received['diagnostics'] for s in array.status]
        values = {kv.key: kv.value for kv in statuses[-1].values}
        assert int(values['port_losses']) >= 1 and int(values['discarded_bytes']) > 0
        assert 0 < int(values['lost_frames']) <= driver.counter.lost  # published earlier
    finally:
        harness.close()


def test_the_chip_settings_reach_the_board_and_a_refusal_is_a_warning(
        rclpy_context, recording):
    # Found in review (session 21): the magnetometer's gain only changed the conversion.
    # Here the board takes GN 4 and quantises at it; it refuses 75 Hz (its recording's
    # magnetometer ran at 30), and the driver streams on and says so.
    harness = Harness(rclpy_context, recording, mag__gain_code=4, mag__odr_hz=75.0)
    try:
        def warned():
            return any('refused mag data rate 75 Hz (not executable)' in s.message
                       for a in harness.received['diagnostics'] for s in a.status)
        assert harness.spin_until(lambda: len(harness.received['mag']) > 20 and warned())
        assert harness.board.mag_chip.gain_code == 4
        rows = harness.board.start_row + np.arange(len(harness.received['imu']))
        expected = recording.mag[recording.mag_index[rows]]
        gauss_per_count = 1.0 / 385  # GN 4's z gain, the coarser
        for message in harness.received['mag']:
            value = np.array([message.magnetic_field.x, message.magnetic_field.y,
                              message.magnetic_field.z])
            assert np.abs(expected - value).max(axis=1).min() < 0.51 * gauss_per_count * 1e-4
    finally:
        harness.close()


def test_invalid_parameters_are_refused(rclpy_context):
    with pytest.raises(Exception):
        InemoDriverNode(context=rclpy_context, parameter_overrides=[
            Parameter('accel.range_g', value=3)])


def test_samples_before_the_first_clock_are_dropped_not_stamped_zero(
        rclpy_context, recording):
    # Under use_sim_time with no /clock yet the node's time is 0: the demo's driver stamped
    # its first ten simulated seconds 0 that way. They are counted and dropped instead.
    harness = Harness(rclpy_context, recording, use_sim_time=True)
    try:
        assert harness.spin_until(lambda: harness.driver.samples_before_clock > 50)
        assert harness.received['imu'] == []
        harness.spin_until(lambda: any(
            s.values and 'samples_before_clock' in {v.key for v in s.values}
            for a in harness.received['diagnostics'] for s in a.status), timeout_s=5.0)
        statuses = [s for a in harness.received['diagnostics'] for s in a.status]
        counts = [int(v.value) for s in statuses for v in s.values
                  if v.key == 'samples_before_clock']
        assert counts and max(counts) > 0
    finally:
        harness.close()
