"""Shared pytest set-up: an isolated DDS domain per test run and an rclpy context fixture."""
import os
from pathlib import Path
import random

import numpy as np
import pytest

os.environ.setdefault('ROS_PYTHON_CHECK_FIELDS', '1')
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
# A random domain keeps two test runs on one machine from hearing each other.
os.environ.setdefault('ROS_DOMAIN_ID', str(random.Random(os.getpid()).randint(10, 100)))

REPO_ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO_ROOT.parent / 'shared' / 'data'
BAGS_DIR = REPO_ROOT / 'bags'


# One learner sync waits LEARNER_SYNC_TIMEOUT_S (5 s). The learner runs SCHED_IDLE, so a
# machine whose cores are both busy (a benchmark beside the tests) can starve it for longer
# than that without anything being wrong: a test that needs the learner to catch up waits
# for several syncs.
LEARNER_CATCH_UP_S = 60.0


def flush_learner(processor, budget_s=LEARNER_CATCH_UP_S):
    """Return True once ``processor.flush()`` succeeds, retrying for up to ``budget_s``."""
    import time
    deadline = time.monotonic() + budget_s
    while not processor.flush():
        if time.monotonic() >= deadline:
            return False
    return True


@pytest.fixture
def rclpy_context():
    """Yield an initialised rclpy context of its own, shut down after the test."""
    import rclpy
    from rclpy.context import Context
    context = Context()
    rclpy.init(context=context)
    try:
        yield context
    finally:
        rclpy.try_shutdown(context=context)


@pytest.fixture
def shared_data():
    """Return the folder of real recordings (../shared/data); skip when it is absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip('../shared/data is not present')
    return SHARED_DATA


def calibrated_with_late_compass(recording, trusted_after_s):
    """
    Return ``(accel, gyro, mag, mag covariances (M, 3, 3))`` of a simulated recording.

    The sensors are calibrated with the recording's true calibration. The magnetometer's
    covariance is what the calibration node gives one it has not calibrated yet (1-sigma of
    a whole field) for the first ``trusted_after_s`` seconds of readings, a hundredth of the
    field after: a cold start whose compass is calibrated then.
    """
    calibration = recording.true_calibration
    accel, gyro, mag = (calibration[s].apply(getattr(recording, s))
                        for s in ('accel', 'gyro', 'mag'))
    field_scale = float(np.linalg.norm(mag, axis=1).mean())
    sigma = np.where(recording.mag_t < recording.mag_t[0] + trusted_after_s, 1.0, 0.01)
    return accel, gyro, mag, np.eye(3) * (sigma[:, None, None] * field_scale) ** 2
