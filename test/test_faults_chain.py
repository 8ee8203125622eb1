"""
Faults across the whole chain over DDS: serial peer -> driver node -> calibration node.

- A serial peer that sends nothing but random bytes (a wrong device on the port, a wrong
  baud rate, line noise) into either driver through a pseudo-terminal: the driver keeps
  running, counts the bytes it threw away, stays within its buffer bound and publishes no
  non-finite value.
- The simulated iNEMO board unplugged for 2 s in the middle of a walk: the calibration
  node's diagnostics go from OK to STALE and back to OK once the driver has reopened the
  port and data flows again.
"""
import os
import select
import threading
import time
import tty

from calib3d_ros.ros.bodyguard_driver_node import BodyguardDriverNode
from calib3d_ros.ros.calibration_node import CalibrationNode
from calib3d_ros.ros.inemo_driver_node import InemoDriverNode
from calib3d_ros.simulation.board_simulator import FaultPlan, InemoV2Board
from calib3d_ros.simulation.pty_link import PtyBoardRunner
from calib3d_ros.simulation.scenarios import simulate_scenario
from calib3d_ros.storage.calibration_file import save_calibration
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
import numpy as np
import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import Imu, MagneticField

GARBAGE_SECONDS = 2.5
GARBAGE_BYTES_PER_S = 40_000
WAIT_S = 30.0
NAMESPACE = '/chain'
UNPLUG_AT_S = 2.5
UNPLUGGED_FOR_S = 2.0
STALE_TIMEOUT_S = 1.0
OK, STALE = DiagnosticStatus.OK[0], DiagnosticStatus.STALE[0]


class RandomSerialPeer:
    """The far end of a pty that writes random bytes and swallows whatever it is sent."""

    def __init__(self, seed):
        """Open the pty; ``port`` is the path a driver opens."""
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self.port = os.ttyname(self._slave)
        self._rng = np.random.default_rng(seed)
        self._stop = threading.Event()
        self.bytes_written = 0
        self.bytes_received = 0
        self._thread = threading.Thread(target=self._serve, daemon=True)

    def start(self):
        """Start writing garbage in the background."""
        self._thread.start()

    def _serve(self):
        period = 0.005
        while not self._stop.is_set():
            chunk = self._rng.integers(0, 256, int(GARBAGE_BYTES_PER_S * period),
                                       dtype=np.uint8).tobytes()
            try:
                _, writable, _ = select.select([], [self._master], [], period)
                if writable:
                    self.bytes_written += os.write(self._master, chunk)
                readable, _, _ = select.select([self._master], [], [], 0.0)
                if readable:
                    self.bytes_received += len(os.read(self._master, 4096))
            except OSError:
                return
            time.sleep(period)

    def close(self):
        """Stop writing and close both ends."""
        self._stop.set()
        self._thread.join(timeout=2.0)
        os.close(self._master)
        os.close(self._slave)


class Recorder:
    """A node that keeps what the drivers and the calibration node publish."""

    def __init__(self, context, namespace=''):
        """Subscribe the raw and calibrated topics and /diagnostics."""
        self.node = Node('fault_recorder', context=context, namespace=namespace)
        self.imu, self.mag, self.statuses = [], [], []
        self.node.create_subscription(Imu, 'imu/data_raw', self.imu.append, 1000)
        self.node.create_subscription(MagneticField, 'imu/mag', self.mag.append, 1000)
        self.node.create_subscription(DiagnosticArray, '/diagnostics',
                                      lambda array: self.statuses.extend(array.status), 100)


def spin_until(executor, condition, timeout_s):
    """Spin until ``condition()`` holds or ``timeout_s`` passes; return ``condition()``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not condition():
        executor.spin_once(timeout_sec=0.01)
    return condition()


@pytest.mark.parametrize('driver_class', [InemoDriverNode, BodyguardDriverNode])
def test_random_bytes_from_the_serial_peer_never_break_a_driver(rclpy_context, driver_class):
    peer = RandomSerialPeer(seed=11)
    driver = driver_class(context=rclpy_context, parameter_overrides=[
        Parameter('port', value=peer.port), Parameter('diagnostics_period_s', value=0.2),
        Parameter('reopen.max_backoff_s', value=0.2)])
    recorder = Recorder(rclpy_context)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(driver)
    executor.add_node(recorder.node)
    peer.start()
    try:
        enough = GARBAGE_SECONDS * GARBAGE_BYTES_PER_S * 0.5
        assert spin_until(executor, lambda: peer.bytes_written > enough, WAIT_S), \
            'the peer could not write its garbage'
        spin_until(executor, lambda: False, 0.5)  # the driver reads what is left
        link = [s for s in recorder.statuses if s.name.endswith('board link')]
        assert link, 'the driver published no diagnostics'
        values = {kv.key: kv.value for kv in link[-1].values}
        assert int(values['discarded_bytes']) > 0.5 * peer.bytes_written
        assert link[-1].level[0] != OK and link[-1].message
        assert driver.parser.buffered <= driver.parser.max_buffer
        for msg in recorder.imu:
            assert np.all(np.isfinite([msg.linear_acceleration.x, msg.linear_acceleration.y,
                                       msg.linear_acceleration.z, msg.angular_velocity.x,
                                       msg.angular_velocity.y, msg.angular_velocity.z]))
        # Random bytes that pass a CRC-16 or the UM1017 handshake are vanishingly rare.
        assert len(recorder.imu) <= 1
    finally:
        driver.shutdown()
        executor.shutdown()
        driver.destroy_node()
        recorder.node.destroy_node()
        peer.close()


def test_an_unplugged_board_sends_the_calibration_stale_and_back_to_ok(rclpy_context,
                                                                       tmp_path):
    recording = simulate_scenario('hip_walk_loop', 6, duration_s=10.0)
    calibration_file = tmp_path / 'chain.yaml'
    # The node starts from the board's true calibration, so the only fault is the silence.
    save_calibration(calibration_file, recording.true_calibration)
    faults = FaultPlan(vanish_at_s=UNPLUG_AT_S, vanish_for_s=UNPLUGGED_FOR_S, seed=2)
    runner = PtyBoardRunner(InemoV2Board(recording, faults),
                            link_path=str(tmp_path / 'ttyINEMO'))
    port = runner.start()
    driver = InemoDriverNode(context=rclpy_context, namespace=NAMESPACE, parameter_overrides=[
        Parameter('port', value=port), Parameter('reopen.max_backoff_s', value=0.2)])
    node = CalibrationNode(context=rclpy_context, namespace=NAMESPACE, parameter_overrides=[
        Parameter('calibration_file', value=str(calibration_file)),
        Parameter('stale_timeout_s', value=STALE_TIMEOUT_S),
        Parameter('diagnostics_period_s', value=0.2)])
    recorder = Recorder(rclpy_context, NAMESPACE)
    executor = SingleThreadedExecutor(context=rclpy_context)
    for each in (driver, node, recorder.node):
        executor.add_node(each)

    def levels():
        """Return the level sequence of this board's magnetometer status, repeats merged."""
        sequence = []
        for status in recorder.statuses:
            if status.hardware_id == NAMESPACE and status.name.endswith(': mag'):
                if not sequence or sequence[-1] != status.level[0]:
                    sequence.append(status.level[0])
        return sequence

    def went_stale_and_back():
        sequence = levels()
        return OK in sequence and STALE in sequence[sequence.index(OK):] and \
            OK in sequence[sequence.index(OK) + sequence[sequence.index(OK):].index(STALE):]

    try:
        assert spin_until(executor, went_stale_and_back, WAIT_S), \
            f'magnetometer levels seen: {levels()}'
        stale = [s for s in recorder.statuses if s.hardware_id == NAMESPACE
                 and s.level[0] == STALE]
        assert all(s.message.startswith('stale: no data for') for s in stale)
        assert runner.vanished == 1 and driver.link.opens >= 2
        last_mag = [s for s in recorder.statuses if s.hardware_id == NAMESPACE
                    and s.name.endswith(': mag')][-1]
        assert last_mag.level[0] == OK, last_mag.message
    finally:
        driver.shutdown()
        runner.stop()
        executor.shutdown()
        for each in (driver, node, recorder.node):
            each.destroy_node()
