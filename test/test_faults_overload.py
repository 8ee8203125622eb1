"""An overloaded or failing learner: bounded memory, errors counted, calibration goes on."""
import time
import tracemalloc

from calib3d_ros.ros import calibration_processor
from calib3d_ros.ros.calibration_processor import CalibrationProcessor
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


def test_a_failing_learner_is_counted_and_calibration_goes_on():
    processor = CalibrationProcessor({'calibration_file': ''}, load_file=False,
                                     background=True)
    try:
        def broken(*_args, **_kwargs):
            raise ValueError('simulated estimator bug')
        processor.channels['mag'].calibrator.add_sample = broken
        field = np.array([2e-5, -1e-5, -4e-5])
        for index in range(100):
            assert processor.calibrate_mag(1.0 + 0.01 * index, 'imu_link', field,
                                           np.eye(3) * 1e-14) is not None
        deadline = time.monotonic() + 10.0
        while processor.learning_errors == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert processor.learning_errors >= 1
        assert 'simulated estimator bug' in processor.last_learning_error
        assert processor._worker.is_alive()
    finally:
        processor.close()


# 60 000 IMU messages (a minute at 1 kHz) and a magnetometer message after every tenth.
SUSTAINED_IMU_MESSAGES = 60_000
MAG_EVERY = 10
# The second half is 33 000 messages: a leak of 8 bytes per message would pass this bound.
# Measured: 0.1-0.4 kB (learner blocked), 31-41 kB (learner slowed: its windows are still
# filling); the queue at its bound holds about 3.5 MB.
FLAT_MEMORY_BOUND_BYTES = 256_000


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
                                     background=True)
    slow = [learner == 'slowed']
    for channel in processor.channels.values():
        def slowed(*args, _add=channel.calibrator.add_sample, **kwargs):
            if slow[0]:
                time.sleep(0.0005)
            return _add(*args, **kwargs)
        channel.calibrator.add_sample = slowed
    if learner == 'blocked':
        # The worker drains under this lock: holding it stops all learning.
        processor._calibrator_lock.acquire()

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
        dropped_first = sum(processor.learning_dropped.values())
        tracemalloc.reset_peak()
        feed(half, SUSTAINED_IMU_MESSAGES)
        second_now, second_peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
        slow[0] = False
        if learner == 'blocked':
            processor._calibrator_lock.release()
    queued = len(processor._queue)
    dropped = sum(processor.learning_dropped.values())
    processor.close()
    print(f'\n{learner} learner, {SUSTAINED_IMU_MESSAGES} IMU + '
          f'{SUSTAINED_IMU_MESSAGES // MAG_EVERY} mag messages: traced '
          f'{(first_peak - start_bytes) / 1e6:.2f} MB peak in the first half, '
          f'{(second_peak - start_bytes) / 1e6:.2f} MB in the second (growth '
          f'{(second_peak - first_peak) / 1e3:.1f} kB peak, {(second_now - first_now) / 1e3:.1f} '
          f'kB held); {dropped} samples dropped, {queued} queued')
    # The learner fell behind in both halves: the queue was at its bound the whole time.
    assert queued <= calibration_processor.MAX_QUEUED_SAMPLES
    assert dropped_first > 0 and dropped > 2 * dropped_first
    assert second_peak - first_peak < FLAT_MEMORY_BOUND_BYTES
    assert second_now - first_now < FLAT_MEMORY_BOUND_BYTES
    assert processor.learning_errors == 0
    if learner == 'blocked':
        # Nothing was learned: every sample offered was either dropped or still queued.
        assert dropped + queued == 2 * SUSTAINED_IMU_MESSAGES \
            + SUSTAINED_IMU_MESSAGES // MAG_EVERY


def test_slow_learner_still_refits():
    # A learner slower than the input: each drain pass takes what was queued when it
    # began, so refits still run (before, the pass never ended and none ran).
    t, accel, gyro, mag = _sustained_stream(20_000)
    imu_cov, mag_cov = np.eye(3) * 1e-4, np.eye(3) * 1e-14
    processor = CalibrationProcessor({'calibration_file': ''}, load_file=False,
                                     background=True)
    updates = []
    calibrator = processor.channels['mag'].calibrator

    def counted_update(time_s, _update=calibrator.update):
        updates.append(time_s)
        return _update(time_s)
    calibrator.update = counted_update
    for channel in processor.channels.values():
        def slowed(*args, _add=channel.calibrator.add_sample, **kwargs):
            time.sleep(0.0003)
            return _add(*args, **kwargs)
        channel.calibrator.add_sample = slowed
    try:
        for index in range(20_000):
            processor.calibrate_imu(t[index], 'imu_link', accel[index], gyro[index], imu_cov,
                                    imu_cov)
            if index % MAG_EVERY == 0:
                processor.calibrate_mag(t[index] + 0.0005, 'imu_link', mag[index], mag_cov)
    finally:
        processor.close()
    assert sum(processor.learning_dropped.values()) > 0     # it really fell behind
    # A pass of ~10 000 queued samples takes ~3 s here: refits during the feed, not only
    # after it (one, when the queue finally empties, was all the endless pass allowed).
    assert len(updates) >= 2
