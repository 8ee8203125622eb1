"""An overloaded or failing learner: bounded memory, errors counted, calibration goes on."""
import time

from calib3d_ros.ros import calibration_processor
from calib3d_ros.ros.calibration_processor import CalibrationProcessor
import numpy as np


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
