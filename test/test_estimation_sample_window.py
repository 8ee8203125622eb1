"""The by-component SampleWindow makes the choices of the by-sample window it replaced."""
from calib3d_ros.estimation.sample_window import _component_sum, SampleWindow
import numpy as np
import pytest


class _BySampleWindow:
    """The former SampleWindow (samples stored by row, distances by einsum), as reference."""

    def __init__(self, capacity, dim, refresh_age, aux_dim):
        self.capacity, self.dim, self.refresh_age = capacity, dim, refresh_age
        self.samples = np.empty((capacity, dim))
        self.times = np.empty(capacity)
        self.aux = np.full((capacity, aux_dim), np.nan)
        self.count = 0
        self.last = 0

    def offer(self, t, sample, separation, aux=None):
        sample = np.asarray(sample, dtype=float)[:self.dim]
        if self.count == 0:
            self._store(0, t, sample, aux)
            self.count = 1
            return True
        step = sample - self.samples[self.last]
        if float(step @ step) < separation * separation:
            if t - self.times[self.last] >= self.refresh_age:
                self._store(self.last, t, sample, aux)
                return True
            return False
        difference = self.samples[:self.count] - sample
        distance_sq = np.einsum('ij,ij->i', difference, difference)
        nearest = int(distance_sq.argmin())
        if distance_sq[nearest] >= separation * separation:
            if self.count < self.capacity:
                self._store(self.count, t, sample, aux)
                self.count += 1
            else:
                self._store(int(np.argmin(self.times[:self.count])), t, sample, aux)
            return True
        if t - self.times[nearest] >= self.refresh_age:
            self._store(nearest, t, sample, aux)
            return True
        return False

    def _store(self, index, t, sample, aux):
        self.samples[index] = sample
        self.times[index] = t
        if self.aux.shape[1]:
            self.aux[index] = np.nan if aux is None else aux
        self.last = index


@pytest.mark.parametrize('dim', [2, 3])
def test_window_choices_match_the_by_sample_layout(dim):
    rng = np.random.default_rng(7 + dim)
    window = SampleWindow(capacity=200, dim=dim, refresh_age=5.0, aux_dim=3)
    reference = _BySampleWindow(capacity=200, dim=dim, refresh_age=5.0, aux_dim=3)
    # A random walk on a sphere of radius 50 with a drifting offset (the window fills,
    # replaces its oldest and refreshes), with values of several magnitudes.
    direction = np.array([1.0, 0.0, 0.0])
    offset = np.array([3.0, -2.0, 1.0])
    for step in range(6000):
        t = 0.01 * step
        direction = direction + rng.normal(scale=0.05, size=3)
        direction /= np.linalg.norm(direction)
        offset += rng.normal(scale=0.01, size=3)
        raw = offset + 50.0 * direction + rng.normal(scale=0.05, size=3)
        aux = None if step % 3 == 0 else rng.normal(size=3)
        separation = 1.0 if step < 3000 else 2.5
        expected = reference.offer(t, raw, separation, aux)
        assert window.offer(t, raw, separation, aux) is expected
    count = reference.count
    assert len(window) == count and window.entered > 200
    # Same content in the same slots, to the bit.
    assert window.samples.tobytes() == reference.samples[:count].tobytes()
    assert window.times.tobytes() == reference.times[:count].tobytes()
    assert np.array_equal(window.aux, reference.aux[:count], equal_nan=True)


def test_window_distance_sum_matches_einsum():
    # The sum order may differ from einsum's (which depends on the CPU's vector loops): the
    # same distances to rounding, not necessarily the same bits.
    rng = np.random.default_rng(3)
    for dim in (2, 3):
        samples = rng.normal(size=(3000, dim)) * rng.choice([1e-6, 1.0, 50.0], size=(3000, 1))
        difference = samples - rng.normal(size=dim)
        expected = np.einsum('ij,ij->i', difference, difference)
        squares = np.ascontiguousarray(difference.T) ** 2
        np.testing.assert_allclose(_component_sum(squares), expected, rtol=4e-16, atol=0.0)


def test_replace_all_and_samples_round_trip():
    window = SampleWindow(capacity=3, dim=3, aux_dim=3)
    window.replace_all([3.0, 1.0, 2.0, 0.0], np.arange(12.0).reshape(4, 3),
                       np.arange(12.0).reshape(4, 3) + 100.0)
    # The newest three, oldest first.
    assert window.times.tolist() == [1.0, 2.0, 3.0]
    assert window.samples.tolist() == [[3.0, 4.0, 5.0], [6.0, 7.0, 8.0], [0.0, 1.0, 2.0]]
    assert window.samples.flags['C_CONTIGUOUS']
    assert window.aux.tolist()[2] == [100.0, 101.0, 102.0]
