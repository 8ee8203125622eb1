"""The counter-based sample clock recovers the board's sampling times from late arrivals."""
from calib3d_ros.protocols.sample_clock import SampleClock, stamp_counted_frame
from calib3d_ros.protocols.sequence_counter import SequenceCounter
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


def test_a_host_clock_stepped_back_starts_a_new_time_base():
    # Found in review (session 21): stamps were kept from going back at any cost, so after
    # a 10 s step back the next 1,100 frames came 1 ms apart instead of 10.
    clock = SampleClock(100.0)
    before = [clock.stamp(100.0 + k * 0.01 + 0.002) for k in range(500)]
    after = [clock.stamp(95.0 + k * 0.01 + 0.002) for k in range(500)]
    assert clock.time_base_restarts == 1
    assert after[0] == pytest.approx(95.002, abs=1e-6)
    assert np.diff(after) == pytest.approx(0.01, abs=1e-6)
    # A step back under TIME_JUMP_BACK_S is no new time base: the stamps never go back.
    clock.stamp(after[-1] + 0.01 - 0.5)
    assert clock.time_base_restarts == 1 and clock.stamp(after[-1]) > after[-1]
    assert before[-1] > after[0]


def test_a_board_that_restarts_behind_an_open_port_takes_a_new_anchor():
    # Found in review (session 21): a watchdog reset (0.5 s silent, the counter from 0
    # again) left every stamp 0.5 s early for the 2 s of the envelope's window.
    clock, counter = SampleClock(100.0), SequenceCounter()
    for n in range(300):
        stamp_counted_frame(clock, counter, n, 100.0 + n * 0.01 + 0.002)
    stamps = [stamp_counted_frame(clock, counter, n, 103.5 + n * 0.01 + 0.002)
              for n in range(400)]
    assert counter.restarts == 1
    assert np.abs(np.array(stamps) - (103.502 + np.arange(400) * 0.01)).max() < 1e-6
