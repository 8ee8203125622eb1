"""An overloaded learner keeps bounded memory: the oldest waiting samples give way, counted."""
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
