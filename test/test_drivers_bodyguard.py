"""bodyguard_driver against the simulated Bodyguard board through a pseudo-terminal."""
import math
import time

from calib3d_ros.ros.bodyguard_driver_node import BodyguardDriverNode
from calib3d_ros.ros.conversions import stamp_to_seconds
from calib3d_ros.simulation.board_simulator import BodyguardBoard, FaultPlan
from calib3d_ros.simulation.pty_link import PtyBoardRunner
from calib3d_ros.simulation.scenarios import simulate_scenario
from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import Imu, MagneticField

TIMEOUT_S = 30.0


@pytest.fixture(scope='module')
def recording():
    return simulate_scenario('compass_2d_walk', 3, duration_s=4.0)


def run(context, recording, faults=None, link_path=None, parameters=()):
    board = BodyguardBoard(recording, faults)
    runner = PtyBoardRunner(board, link_path=link_path)
    overrides = [Parameter('port', value=runner.start()),
                 Parameter('reopen.max_backoff_s', value=0.2)] + list(parameters)
    driver = BodyguardDriverNode(context=context, parameter_overrides=overrides)
    sink = Node('sink', context=context)
    received = {'imu': [], 'mag': [], 'diagnostics': []}
    sink.create_subscription(Imu, 'imu/data_raw', received['imu'].append, 2000)
    sink.create_subscription(MagneticField, 'imu/mag', received['mag'].append, 2000)
    sink.create_subscription(DiagnosticArray, '/diagnostics', received['diagnostics'].append,
                             100)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(driver)
    executor.add_node(sink)
    deadline = time.monotonic() + TIMEOUT_S
    while time.monotonic() < deadline and not board.finished:
        executor.spin_once(timeout_sec=0.005)

    # Then until the last frame has arrived (a loaded machine reads late, nothing is lost).
    def near_the_end():  # the very last frames may be the damaged ones
        last = driver.imu_counter.last
        return last is not None and board.imu_sequence - last <= 5

    while time.monotonic() < deadline and not near_the_end():
        executor.spin_once(timeout_sec=0.005)
    settle = time.monotonic() + 1.2  # one more diagnostics period
    while time.monotonic() < settle:
        executor.spin_once(timeout_sec=0.005)
    driver.shutdown()
    runner.stop()
    executor.shutdown()
    driver.destroy_node()
    sink.destroy_node()
    assert board.finished, 'the board never finished'
    return board, runner, driver, received


def vectors(messages, field):
    return np.array([[getattr(m, field).x, getattr(m, field).y, getattr(m, field).z]
                     for m in messages])


def test_counts_become_si_within_quantisation(rclpy_context, recording):
    board, _, driver, received = run(rclpy_context, recording)
    imu = received['imu']
    # The board free-runs: what it sent before the driver opened the port is gone.
    rows = np.arange(recording.imu_t.size - len(imu), recording.imu_t.size)
    assert len(imu) > 100 and driver.imu_counter.lost == 0
    assert np.abs(vectors(imu, 'linear_acceleration') - recording.accel[rows]).max() < 1e-9
    assert np.abs(vectors(imu, 'angular_velocity') - recording.gyro[rows]).max() < 1e-9
    # Against the truth: once the board's errors are undone only noise and an LSB remain.
    calibrated = recording.true_calibration['accel'].apply(vectors(imu, 'linear_acceleration'))
    error = calibrated - recording.truth.specific_force_body[rows]
    lsb = 1.0 / driver.accel_chip.counts_per_si
    assert np.abs(error.mean(axis=0)).max() < 0.02
    assert np.std(error) < 1.3 * np.hypot(driver.accel_chip.noise_std_si, lsb)
    mags = received['mag']
    field = vectors(mags, 'magnetic_field')
    assert np.isnan(field[:, 2]).all()
    assert np.abs(field[:, :2] - recording.mag[-len(mags):, :2]).max() < 1e-12
    # The compass is stamped on the IMU clock of the frame it was read with.
    imu_stamps = np.array([stamp_to_seconds(m.header.stamp) for m in imu])
    mag_stamps = np.array([stamp_to_seconds(m.header.stamp) for m in mags])
    assert np.isin(mag_stamps, imu_stamps).all()
    assert np.median(np.diff(imu_stamps)) == pytest.approx(0.01, abs=5e-4)
    assert mags[0].magnetic_field_covariance[8] == 0.0
    statuses = [s for a in received['diagnostics'] for s in a.status]
    assert any(s.message == 'streaming' for s in statuses)


def test_bad_crcs_garbage_and_a_vanished_port_are_survived(rclpy_context, recording, tmp_path):
    faults = FaultPlan(garbage_rate_hz=10.0, corrupt_probability=0.03,
                       truncate_probability=0.02, vanish_at_s=1.5, vanish_for_s=0.4, seed=2)
    board, runner, driver, received = run(rclpy_context, recording, faults,
                                          link_path=str(tmp_path / 'bodyguard'))
    injected = board.injected
    stats = driver.parser.stats
    assert runner.vanished == 1 and driver.link.losses >= 1 and driver.link.opens >= 2
    assert stats.crc_errors >= 0.7 * injected.corrupted > 0
    assert driver.imu_counter.lost >= injected.corrupted + injected.truncated - 10
    known = {tuple(v) for v in np.round(recording.accel, 9)}
    accel = np.round(vectors(received['imu'], 'linear_acceleration'), 9)
    assert all(tuple(v) in known for v in accel), 'a damaged frame reached imu/data_raw'
    assert len(received['imu']) > 100
    values = {kv.key: kv.value for kv in received['diagnostics'][-1].status[0].values}
    assert int(values['crc_errors']) == stats.crc_errors


def test_a_settings_mismatch_is_an_error_on_diagnostics(rclpy_context):
    short = simulate_scenario('compass_2d_walk', 3, duration_s=1.5)
    _, _, driver, received = run(rclpy_context, short,
                                 parameters=[Parameter('adc.bits', value=10)])
    statuses = [s for a in received['diagnostics'] for s in a.status]
    assert statuses[-1].level == b'\x02' and 'adc bits' in statuses[-1].message
    assert math.isnan(received['mag'][0].magnetic_field.z)
