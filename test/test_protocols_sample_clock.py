"""The counter-based sample clock recovers the board's sampling times from late arrivals."""
from calib3d_ros.protocols.sample_clock import SampleClock
import numpy as np
import pytest


def arrivals(rng, count, rate=100.0, stall_at=None):
    true = 5.0 + np.arange(count) / rate
    latency = 0.001 + rng.exponential(0.004, count)  # USB + scheduler delay
    received = true + latency
    # Bursts: the host reads every 25 ms, so frames wait for the next read.
    received = np.ceil(received / 0.025) * 0.025
    if stall_at is not None:
        received[stall_at:stall_at + 30] = received[stall_at + 30]  # a 0.3 s stall
    return true, np.maximum.accumulate(received)


def test_stamps_follow_the_sampling_not_the_bursts():
    true, received = arrivals(np.random.default_rng(1), 2000, stall_at=900)
    clock = SampleClock(100.0)
    stamps = np.array([clock.stamp(r) for r in received])
    error = stamps - true
    assert np.all(np.diff(stamps) > 0)
    assert np.median(np.diff(stamps)) == pytest.approx(0.01, abs=1e-6)
    assert np.percentile(np.abs(error[100:] - np.median(error[100:])), 99) < 0.002
    assert np.abs(received - true).max() > 0.25  # the receive times alone are far worse


def test_lost_frames_keep_the_timeline_and_a_slow_board_clock_is_followed():
    clock = SampleClock(100.0)
    board_rate = 99.9  # 0.1 % slow
    true = np.arange(3000) / board_rate
    keep = np.ones(3000, bool)
    keep[1000:1005] = False
    stamps, last = [], None
    for index in np.flatnonzero(keep):
        advanced = 1 if last is None else index - last
        stamps.append(clock.stamp(true[index] + 0.002, advanced))
        last = index
    error = np.array(stamps) - true[keep]
    assert np.abs(error).max() < 0.03
    assert clock.reanchors == 0


def test_a_counter_that_disagrees_with_the_host_reanchors():
    clock = SampleClock(100.0)
    for k in range(100):
        clock.stamp(1.0 + k * 0.01)
    stamp = clock.stamp(1.0 + 100 * 0.01 - 0.5)  # half a second early: not this stream
    assert clock.reanchors == 1 and stamp > 1.0 + 99 * 0.01 - 1e-9
    with pytest.raises(ValueError):
        SampleClock(0.0)
