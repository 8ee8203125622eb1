"""Holes in a stream's stamps (StampGapCounter), as the dead reckoning reports them."""
from calib3d_ros.protocols.sequence_counter import StampGapCounter
import numpy as np
import pytest


def gaps_of(stamps, counter=None):
    counter = counter or StampGapCounter()
    return [step for step in (counter.update(t) for t in stamps) if step], counter


def test_a_steady_stream_with_jitter_has_no_gap():
    rng = np.random.default_rng(3)
    stamps = np.arange(2000) * 0.01 + rng.uniform(-0.003, 0.003, 2000)
    gaps, counter = gaps_of(stamps)
    assert gaps == [] and counter.gaps == 0
    assert counter.period == pytest.approx(0.01, rel=0.1)


def test_lost_runs_are_found_with_their_length():
    stamps = [0.01 * k for k in range(1000) if k not in (100, 500, 501, 502)]
    gaps, counter = gaps_of(stamps)
    assert gaps == pytest.approx([0.02, 0.04])
    assert (counter.gaps, counter.longest_gap_s) == (2, pytest.approx(0.04))


def test_a_rate_change_is_followed_not_counted_forever():
    stamps = [0.01 * k for k in range(300)] + [3.0 + 0.02 * k for k in range(1, 300)]
    gaps, counter = gaps_of(stamps)
    # The median of 15 steps turns after 8 of the new rate.
    assert 1 <= counter.gaps <= 8
    assert counter.period == pytest.approx(0.02)


def test_repeated_or_backward_stamps_are_not_gaps_and_reset_keeps_totals():
    gaps, counter = gaps_of([0.0, 0.01, 0.01, 0.005, 0.02, 0.03, 0.1])
    assert gaps == pytest.approx([0.07])
    counter.reset()
    assert counter.update(50.0) == 0.0 and counter.period is None and counter.gaps == 1
    with pytest.raises(ValueError):
        StampGapCounter(gap_ratio=1.0)
