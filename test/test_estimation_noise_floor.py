"""The white-noise floor from third differences (noise_floor.py)."""
import math

from calib3d_ros.estimation.noise_floor import MIN_BLOCKS, WhiteNoiseFloor
import numpy as np
import pytest

RATE = 100.0


def _feed(floor, samples):
    for sample in samples:
        floor.update(sample.tolist())
    return floor.stddev


def _arm_swing(seconds, noise, rng, rest_fraction=0.0):
    """Return (N, 3) rates of a 1 Hz, 2 rad/s swing with white noise (a wrist, never still)."""
    t = np.arange(int(seconds * RATE)) / RATE
    swing = 2.0 * np.column_stack([np.sin(2 * np.pi * t), 0.5 * np.cos(2 * np.pi * t),
                                   0.3 * np.sin(4 * np.pi * t)])
    if rest_fraction:
        swing[t % 10.0 < 10.0 * rest_fraction] = 0.0
    return swing + rng.normal(scale=noise, size=swing.shape)


@pytest.mark.parametrize('seed', range(5))
def test_a_moving_sensor_gives_its_white_noise(seed):
    rng = np.random.default_rng(seed)
    measured = _feed(WhiteNoiseFloor(), _arm_swing(120.0, 0.009, rng))
    assert measured == pytest.approx(0.009, rel=0.1)


def test_impacts_and_a_tremor_in_most_blocks_leave_the_rests_figure():
    # A heel strike every 0.5 s and an 8 Hz tremor while moving; still 20 % of the time.
    rng = np.random.default_rng(7)
    samples = _arm_swing(120.0, 0.002, rng, rest_fraction=0.2)
    t = np.arange(len(samples)) / RATE
    moving = ~(t % 10.0 < 2.0)
    samples[moving] += 0.05 * np.sin(2 * np.pi * 8.0 * t[moving])[:, None]
    samples[(np.arange(len(samples)) % 50 == 0) & moving] += 1.5
    assert _feed(WhiteNoiseFloor(), samples) == pytest.approx(0.002, rel=0.15)
    # Without the rests the tremor is all it sees: no white noise then, but no less either.
    assert _feed(WhiteNoiseFloor(), samples[moving]) > 0.004


def test_a_planar_compass_counts_its_two_axes_and_nothing_before_enough_blocks():
    rng = np.random.default_rng(3)
    floor = WhiteNoiseFloor(block_size=50)
    field = np.column_stack([20e-6 + rng.normal(scale=1e-7, size=(2000, 2)),
                             np.full(2000, np.nan)])
    # Every other block is measured: MIN_BLOCKS blocks take 2 * MIN_BLOCKS * 50 samples.
    assert _feed(floor, field[:2 * MIN_BLOCKS * 50 - 100]) is None
    assert _feed(floor, field[2 * MIN_BLOCKS * 50 - 100:]) == pytest.approx(1e-7, rel=0.15)
    assert math.isfinite(floor.stddev)


def test_a_constant_signal_has_no_figure():
    assert _feed(WhiteNoiseFloor(), np.ones((3000, 3))) is None


def test_bad_sizes_are_refused():
    with pytest.raises(ValueError):
        WhiteNoiseFloor(block_size=5)
