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
