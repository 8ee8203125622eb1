"""
A bounded window of raw samples that keeps them diverse.

As in ArduPilot's CompassCalibrator and the Android hub's diversity checker, a new sample
enters only if it is at least ``separation`` away from every stored one, so minutes at
one orientation add a few dozen samples, not thousands. Unlike those fixed buffers the
window also stays recent: when full, a diverse sample replaces the oldest one, and a sample
close to a stored one replaces that neighbour once the neighbour is older than
``refresh_age`` (so a slowly changing offset is followed without losing diversity).
One ``offer`` costs one vectorised distance computation over the window. Each sample may
carry ``aux_dim`` auxiliary values (the magnetometer's up direction) that take no part in
the diversity test and travel with it.

The samples are stored by component (``dim`` rows of ``capacity``), not by sample: the
distance scan then runs over contiguous rows of the window's length, where rows of 3
values made numpy loop three values at a time (8.7 us an offer on 600 samples, 4.6 us so).
"""
import numpy as np


class SampleWindow:
    """Fixed-capacity store of diverse samples with their times."""

    def __init__(self, capacity, dim=3, refresh_age=np.inf, aux_dim=0):
        """Create an empty window of ``capacity`` samples of dimension ``dim``."""
        if int(capacity) < 1:
            raise ValueError(f'window capacity must be >= 1, not {capacity}')
        if dim not in (2, 3):
            raise ValueError(f'window samples must have 2 or 3 components, not {dim}')
        self.capacity = int(capacity)
        self.dim = dim
        self.refresh_age = float(refresh_age)
        # By component: _columns[k, i] is component k of sample i (see the module docstring).
        self._columns = np.empty((dim, self.capacity))
        self._times = np.empty(self.capacity)
        self._aux = np.full((self.capacity, int(aux_dim)), np.nan)
        self._count = 0
        self._last_index = 0
        self.offered = 0
        self.entered = 0
        # Bumped on every change of the content: what is derived from it can be cached.
        self.version = 0

    def __len__(self):
        """Return the number of stored samples."""
        return self._count

    @property
    def samples(self):
        """Return a copy of the stored samples, shape (count, dim), in no particular order."""
        return self._columns[:, :self._count].T.copy()

    @property
    def times(self):
        """Return a copy of the stored sample times, matching ``samples``."""
        return self._times[:self._count].copy()

    @property
    def aux(self):
        """Return a copy of the auxiliary values (count, aux_dim), NaN where none came."""
        return self._aux[:self._count].copy()

    def clear(self):
        """Forget every stored sample."""
        self._count = 0
        self.version += 1

    def offer(self, t, sample, separation, aux=None):
        """
        Store ``sample`` taken at ``t`` if it adds diversity; return True when stored.

        ``separation`` is the minimum distance to every stored sample, in sample units;
        ``aux`` (aux_dim,) is stored with it (None: NaN).
        """
        sample = np.asarray(sample, dtype=float)[:self.dim]
        self.offered += 1
        count = self._count
        if count == 0:
            self._store(0, t, sample, aux)
            self._count = 1
            return True
        # At 100 Hz most samples are close to the last one stored: test that one first and
        # skip the scan of the whole window.
        last = self._last_index
        columns = self._columns
        step = sample - columns[:, last]
        if float(step @ step) < separation * separation:
            if t - self._times[last] >= self.refresh_age:
                self._store(last, t, sample, aux)
                return True
            return False
        difference = columns[:, :count] - sample[:, None]
        difference *= difference
        distance_sq = _component_sum(difference)
        # The method, not np.argmin: the same search without the dispatch (~1 us an offer).
        nearest = int(distance_sq.argmin())
        if distance_sq[nearest] >= separation * separation:
            if count < self.capacity:
                self._store(count, t, sample, aux)
                self._count = count + 1
            else:
                self._store(int(np.argmin(self._times[:count])), t, sample, aux)
            return True
        if t - self._times[nearest] >= self.refresh_age:
            self._store(nearest, t, sample, aux)
            return True
        return False

    def replace_all(self, times, samples, aux=None):
        """Replace the content by ``samples`` (the newest ``capacity`` of them)."""
        samples = np.asarray(samples, dtype=float).reshape(-1, self.dim)
        times = np.asarray(times, dtype=float).reshape(-1)
        order = np.argsort(times)[-self.capacity:]
        self._count = len(order)
        self._columns[:, :self._count] = samples[order].T
        self._times[:self._count] = times[order]
        if aux is None:
            self._aux[:self._count] = np.nan
        else:
            self._aux[:self._count] = np.asarray(aux, dtype=float).reshape(
                -1, self._aux.shape[1])[order]
        self._last_index = max(self._count - 1, 0)
        self.version += 1

    def _store(self, index, t, sample, aux):
        self._columns[:, index] = sample
        self._times[index] = t
        if self._aux.shape[1]:
            self._aux[index] = np.nan if aux is None else aux
        self._last_index = index
        self.entered += 1
        self.version += 1


def _component_sum(squares):
    """Return the squared distances from the squared components (dim, count), per sample."""
    total = squares[0] + squares[1]
    if len(squares) == 3:
        total += squares[2]
    return total
