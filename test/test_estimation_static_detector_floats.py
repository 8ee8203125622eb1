"""StaticDetector.update_floats (what the calibrators call) is update without conversion."""
from calib3d_ros.estimation.static_detector import StaticDetector
import numpy as np


def test_update_floats_matches_update_on_arrays():
    rng = np.random.default_rng(11)
    settings = {'accel_std': 0.15, 'gyro_std': 0.1, 'window_s': 0.2, 'min_duration_s': 0.3,
                'noise_ratio': 2.5}
    arrays, floats = StaticDetector(**settings), StaticDetector(**settings)
    flags = []
    for step in range(3000):
        t = 0.01 * step + 1e-12 * rng.normal()
        # Still for a while, then moving, then still again (the noise floor is learnt).
        moving = 1000 <= step < 2000
        accel = np.array([0.1, -0.2, 9.8]) + rng.normal(scale=2.0 if moving else 0.02, size=3)
        gyro = rng.normal(scale=1.0 if moving else 0.005, size=3)
        gyro_or_none = None if step % 7 == 0 else gyro
        expected = arrays.update(t, accel, gyro_or_none)
        got = floats.update_floats(t, accel.tolist(),
                                   None if gyro_or_none is None else tuple(gyro.tolist()))
        assert got is expected
        flags.append(got)
    assert any(flags) and not all(flags)
    assert arrays.accel_mean.tobytes() == floats.accel_mean.tobytes()
    assert arrays.gyro_mean.tobytes() == floats.gyro_mean.tobytes()
    assert arrays.gyro_noise_floor == floats.gyro_noise_floor


def test_a_gap_in_the_stamps_leaves_the_rest_detection_working():
    # Found in review (session 21): after a gap of 0.5 s the running variance collapsed to
    # about 0, was taken for the gyro's noise floor, and 2 % of a rest counted still over
    # the next 110 s (0 % after a gap of 1 s or more) until the memory forgot it.
    for gap_s in (0.5, 1.0, 700.0):
        rng = np.random.default_rng(3)
        detector = StaticDetector(accel_std=0.2, gyro_std=0.05, window_s=0.3,
                                  min_duration_s=0.3, noise_ratio=2.5)
        t, still = 0.0, []
        for k in range(8000):  # 80 s at 100 Hz, at rest, a gap after 20 s
            t += 0.01 + (gap_s if k == 2000 else 0.0)
            accel = [float(v) for v in np.array([0.0, 0.0, 9.81]) + rng.normal(0, 0.01, 3)]
            gyro = [float(v) for v in rng.normal(0, 0.002, 3)]
            still.append(detector.update_floats(t, accel, gyro))
        assert all(still[1000:2000])
        assert not still[2000]  # a new average begins after the gap
        assert np.mean(still[2100:]) == 1.0, gap_s
