"""An overloaded or failing learner: bounded memory, errors counted, calibration goes on."""
import os
import signal
import sys
import time
import tracemalloc

from calib3d_ros.estimation.online_calibrator import (
    CalibratorConfig, GyroCalibrator, OnlineCalibrator)
from calib3d_ros.ros import calibration_processor, learner_process
from calib3d_ros.ros.calibration_processor import CalibrationProcessor
from conftest import flush_learner
import numpy as np
import pytest
from scipy.spatial.transform import Rotation


def test_the_learning_queue_is_bounded_and_drops_are_reported(monkeypatch):
    monkeypatch.setattr(calibration_processor, 'MAX_QUEUED_SAMPLES', 50)
    # A learner that never catches up: the batch it waits for is larger than the bound.
    processor = CalibrationProcessor({'calibration_file': ''}, load_file=False,
                                     learn_batch=10_000)
    rng = np.random.default_rng(3)
    for index in range(400):
        field = rng.normal(size=3)
        field *= 5e-5 / np.linalg.norm(field)
        assert processor.calibrate_mag(0.01 * index + 1.0, 'imu_link', field,
                                       np.eye(3) * 1e-14) is not None
    assert len(processor._queue) <= 50
    assert processor.learning_dropped['mag'] == 400 - 50
    status = [s for s in processor.diagnostics(5.0, {'imu': 5.0, 'mag': 5.0}).status
              if s.name.endswith('mag')][0]
    assert {v.key: v.value for v in status.values}['learning_dropped'] == '350'
    # The message says so once, with what the user can change; the level stays.
    assert 'learning behind: 350 samples left out' in status.message
    assert 'learning slower than the input' in status.message
    again = [s for s in processor.diagnostics(6.0, {'imu': 6.0, 'mag': 6.0}).status
             if s.name.endswith('mag')][0]
    assert 'learning behind' not in again.message and again.level == status.level


def test_a_learner_process_that_falls_behind_names_the_priority_to_change(monkeypatch):
    monkeypatch.setattr(calibration_processor, 'MAX_QUEUED_SAMPLES', 50)
    # A learner process that takes no batch: samples wait in the node until the bound.
    monkeypatch.setattr(learner_process, 'MAX_BATCHES_IN_FLIGHT', 0)
    # close() waits that long for the learner to learn what is queued, which it never will.
    monkeypatch.setattr(calibration_processor, 'LEARNER_SYNC_TIMEOUT_S', 0.5)
    processor = CalibrationProcessor({'calibration_file': ''}, background=True,
                                     load_file=False)
    try:
        for index in range(200):
            # (Each reading its own: one repeated bit for bit is held, learnt from once.)
            processor.calibrate_mag(0.01 * index + 1.0, 'imu_link',
                                    np.array([5e-5 + 1e-9 * index, 0, 0]), np.eye(3) * 1e-14)
            processor.exchange_with_learner()
        status = [s for s in processor.diagnostics(5.0, {'imu': 5.0, 'mag': 5.0}).status
                  if s.name.endswith('mag')][0]
    finally:
        processor.close()
    assert 'learning behind: 150 samples left out (CPU busy; learner_priority is idle)' \
        in status.message


class BrokenMagCalibrator(OnlineCalibrator):
    """A magnetometer estimator with a bug (it runs in the learner process: module level)."""

    def add_sample(self, t, raw, gyro=None, up=None):
        if self.config.sensor == 'mag':
            raise ValueError('simulated estimator bug')
        return super().add_sample(t, raw, gyro=gyro, up=up)


class SlowCalibrator(OnlineCalibrator):
    """An estimator 0.5 ms per sample: slower than a 1 kHz IMU plus its magnetometer."""

    def add_sample(self, *args, **kwargs):
        time.sleep(0.0005)
        return super().add_sample(*args, **kwargs)


class SlowGyroCalibrator(GyroCalibrator):
    """The gyro counterpart of SlowCalibrator."""

    def add_sample(self, *args, **kwargs):
        time.sleep(0.0005)
        return super().add_sample(*args, **kwargs)


BROKEN_API = (CalibratorConfig, BrokenMagCalibrator, GyroCalibrator)
SLOW_API = (CalibratorConfig, SlowCalibrator, SlowGyroCalibrator)


def _wait_for(condition, timeout_s=20.0):
    deadline = time.monotonic() + timeout_s
    while not condition() and time.monotonic() < deadline:
        time.sleep(0.02)
    return condition()


def test_a_failing_learner_is_counted_and_calibration_goes_on():
    processor = CalibrationProcessor({'calibration_file': ''}, load_file=False,
                                     background=True, api=BROKEN_API)
    try:
        field = np.array([2e-5, -1e-5, -4e-5])
        for index in range(100):
            assert processor.calibrate_mag(1.0 + 0.01 * index, 'imu_link', field,
                                           np.eye(3) * 1e-14) is not None
        assert flush_learner(processor)
        assert processor.learning_errors >= 1
        assert 'simulated estimator bug' in processor.last_learning_error
        assert processor._learner.alive()
        status = [s for s in processor.diagnostics(2.0, {'imu': 2.0, 'mag': 2.0}).status
                  if s.name.endswith('mag')][0]
        assert 'simulated estimator bug' in {v.key: v.value
                                             for v in status.values}['learning_errors']
    finally:
        processor.close()


def test_a_killed_learner_process_is_reported_and_started_again(monkeypatch):
    monkeypatch.setattr(calibration_processor, 'LEARNER_RESTART_INTERVAL_S', 0.0)
    t, accel, gyro, mag = _sustained_stream(3000)
    imu_cov, mag_cov = np.eye(3) * 1e-4, np.eye(3) * 1e-14
    processor = CalibrationProcessor({'calibration_file': ''}, load_file=False,
                                     background=True)
    try:
        first = processor._learner.pid
        os.kill(first, signal.SIGKILL)
        assert _wait_for(lambda: not processor._learner.alive())
        for index in range(3000):
            # Every message is still calibrated and published while the learner is gone.
            assert processor.calibrate_imu(t[index], 'imu_link', accel[index], gyro[index],
                                           imu_cov, imu_cov) is not None
            if index % MAG_EVERY == 0:
                assert processor.calibrate_mag(t[index] + 0.0005, 'imu_link', mag[index],
                                               mag_cov) is not None
        assert 'learner process ended' in processor.last_learning_error
        assert processor._learner is not None and processor._learner.pid != first
        assert flush_learner(processor)
        assert processor.learning_counts('mag')['samples_seen'] > 0
    finally:
        processor.close()


# 60 000 IMU messages (a minute at 1 kHz) and a magnetometer message after every tenth.
SUSTAINED_IMU_MESSAGES = 60_000
MAG_EVERY = 10
# The second half is 33 000 messages: a leak of 8 bytes per message would pass this bound.
# Measured: 0.1-0.4 kB (learner blocked), 31-41 kB (learner slowed: its windows are still
# filling); the queue at its bound holds about 3.5 MB. What the queue holds at each reading
# is taken out: with a slowed learner it is 0-8 batches of 128 short of its bound, by when
# the learner last took one (once 261 kB of growth was that alone).
FLAT_MEMORY_BOUND_BYTES = 256_000


def _queued_bytes(queue):
    """Return the bytes of the queued samples: their tuples, lists and floats, each once."""
    seen, total, pending = set(), 0, list(queue)
    while pending:
        item = pending.pop()
        if id(item) in seen:
            continue
        seen.add(id(item))
        total += sys.getsizeof(item)
        if type(item) in (tuple, list):
            pending.extend(item)
    return total


def _sustained_stream(count):
    """Return times, accel, gyro and mag of a board turning slowly, precomputed."""
    rng = np.random.default_rng(11)
    t = 100.0 + 0.001 * np.arange(count)
    turning = Rotation.from_rotvec(np.column_stack(
        [np.sin(0.5 * t), np.cos(0.3 * t), 0.5 * np.sin(0.2 * t)])).inv()
    accel = turning.apply([0.0, 0.0, 9.81]) + rng.normal(scale=0.05, size=(count, 3))
    gyro = 0.02 + rng.normal(scale=0.01, size=(count, 3))
    mag = turning.apply([0.0, 2e-5, -4.5e-5]) + 1e-5 + rng.normal(scale=2e-7, size=(count, 3))
    return t, accel, gyro, mag


@pytest.mark.parametrize('learner', ['blocked', 'slowed'])
def test_memory_stays_flat_under_sustained_input(learner):
    t, accel, gyro, mag = _sustained_stream(SUSTAINED_IMU_MESSAGES)
    imu_cov, mag_cov = np.eye(3) * 1e-4, np.eye(3) * 1e-14
    processor = CalibrationProcessor({'calibration_file': ''}, load_file=False,
                                     background=True,
                                     api=SLOW_API if learner == 'slowed' else None)
    if learner == 'blocked':
        # A stopped learner process reads nothing: all learning stops.
        os.kill(processor._learner.pid, signal.SIGSTOP)

    def feed(start, end):
        for index in range(start, end):
            assert processor.calibrate_imu(t[index], 'imu_link', accel[index], gyro[index],
                                           imu_cov, imu_cov) is not None
            if index % MAG_EVERY == 0:
                assert processor.calibrate_mag(t[index] + 0.0005, 'imu_link', mag[index],
                                               mag_cov) is not None

    half = SUSTAINED_IMU_MESSAGES // 2
    tracemalloc.start()
    try:
        start_bytes = tracemalloc.get_traced_memory()[0]
        feed(0, half)
        first_now, first_peak = tracemalloc.get_traced_memory()
        first_queued = _queued_bytes(processor._queue)
        dropped_first = sum(processor.learning_dropped.values())
        tracemalloc.reset_peak()
        feed(half, SUSTAINED_IMU_MESSAGES)
        second_now, second_peak = tracemalloc.get_traced_memory()
        second_queued = _queued_bytes(processor._queue)
    finally:
        tracemalloc.stop()
    queued = len(processor._queue)
    dropped = sum(processor.learning_dropped.values())
    in_flight = processor._learner.samples_in_flight
    batches_in_flight = processor._learner.batches_in_flight
    errors_while_fed = processor.learning_errors
    if learner == 'blocked':
        # Killed to end the test: close() then reports the dead learner, as it should.
        os.kill(processor._learner.pid, signal.SIGKILL)
    processor.close()
    print(f'\n{learner} learner, {SUSTAINED_IMU_MESSAGES} IMU + '
          f'{SUSTAINED_IMU_MESSAGES // MAG_EVERY} mag messages: traced '
          f'{(first_peak - start_bytes) / 1e6:.2f} MB peak in the first half, '
          f'{(second_peak - start_bytes) / 1e6:.2f} MB in the second (growth '
          f'{(second_peak - first_peak) / 1e3:.1f} kB peak, {(second_now - first_now) / 1e3:.1f} '
          f'kB held, {(second_queued - first_queued) / 1e3:.1f} kB of it in the queue); '
          f'{dropped} samples dropped, {queued} queued')
    # The learner fell behind in both halves: the queue was at its bound the whole time.
    assert queued <= calibration_processor.MAX_QUEUED_SAMPLES
    assert dropped_first > 0 and dropped > 2 * dropped_first
    assert second_peak - first_peak < FLAT_MEMORY_BOUND_BYTES
    assert (second_now - first_now) - (second_queued - first_queued) < FLAT_MEMORY_BOUND_BYTES
    assert errors_while_fed == 0
    if learner == 'blocked':
        # Nothing was learned: every sample offered was dropped, still queued, or sent in
        # the batches the in-flight bound let go before the learner stopped reading.
        assert batches_in_flight == learner_process.MAX_BATCHES_IN_FLIGHT
        assert dropped + queued + in_flight == 2 * SUSTAINED_IMU_MESSAGES \
            + SUSTAINED_IMU_MESSAGES // MAG_EVERY


def test_slow_learner_still_refits():
    # A learner slower than the input drains batch by batch and refits between them: its
    # status comes back while the input goes on, not only once the input ends. The feed
    # goes on until it has seen that (or 200 s of input): with both cores busy elsewhere the
    # nice-19 learner may get no time at all for the first seconds.
    t, accel, gyro, mag = _sustained_stream(200_000)
    imu_cov, mag_cov = np.eye(3) * 1e-4, np.eye(3) * 1e-14
    processor = CalibrationProcessor({'calibration_file': ''}, load_file=False,
                                     background=True, api=SLOW_API)
    seen_during_feed = set()
    try:
        # The learner process is up (at nice 19 on busy cores its start can take a while).
        assert _wait_for(processor.flush, timeout_s=120.0)
        for index in range(t.size):
            if index % 20 == 0:
                time.sleep(0.002)   # 10 kHz: five times what the slow learner takes
            processor.calibrate_imu(t[index], 'imu_link', accel[index], gyro[index], imu_cov,
                                    imu_cov)
            if index % MAG_EVERY == 0:
                processor.calibrate_mag(t[index] + 0.0005, 'imu_link', mag[index], mag_cov)
            if index % 1000 == 0:
                seen_during_feed.add(processor.learning_counts('accel')['samples_seen'])
                if len(seen_during_feed) >= 3 and sum(processor.learning_dropped.values()):
                    break
        fed = index + 1
    finally:
        processor.close()
    assert sum(processor.learning_dropped.values()) > 0     # it really fell behind
    # Learning went on during the feed: several different counts came back, and the feed
    # stopped for that, not because the input ran out.
    assert len(seen_during_feed) >= 3
    assert fed < t.size
