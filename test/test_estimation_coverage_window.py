"""Coverage cells and hints, the diverse sample window, and the quasi-static detector."""
from calib3d_ros.estimation import synthetic_samples as synthetic
from calib3d_ros.estimation.coverage import (
    coverage_fraction, hint_from_cells, icosphere_cells, occupied_cells, occupied_columns,
    occupied_unit_columns, rotation_hint)
from calib3d_ros.estimation.sample_window import SampleWindow
from calib3d_ros.estimation.static_detector import StaticDetector
import numpy as np
import pytest


def test_coverage_of_sphere_hemisphere_and_ring():
    rng = np.random.default_rng(0)
    cells = icosphere_cells()
    assert cells.shape == (80, 3)
    assert np.allclose(np.linalg.norm(cells, axis=1), 1.0)
    full = synthetic.full_sphere_directions(5000, rng)
    assert coverage_fraction(full) == 1.0
    assert rotation_hint(full) == ''
    upper = full[full[:, 2] > 0.0]
    assert 0.45 < coverage_fraction(upper) < 0.65
    angles = rng.uniform(-np.pi, np.pi, 2000)
    ring = np.column_stack([np.cos(angles), np.sin(angles), np.zeros_like(angles)])
    assert coverage_fraction(ring) < 0.3
    # Turning about z keeps a horizontal ring where it is: the hint names x or y.
    assert rotation_hint(ring) in ('rotate about x', 'rotate about y')
    assert rotation_hint(np.zeros((0, 3))) == 'move the sensor'
    assert coverage_fraction(ring[:, :2]) == 1.0
    assert occupied_cells(np.array([[np.nan, 0.0, 1.0]])).sum() == 0
    with pytest.raises(ValueError):
        occupied_cells(np.zeros((3, 4)))


def test_column_layouts_occupy_the_same_cells():
    # The fits pass (3, N) columns, and their own unit directions without the checks.
    rng = np.random.default_rng(4)
    for count in (1, 7, 500, 3000):
        directions = rng.normal(size=(count, 3)) * rng.uniform(0.1, 3.0, 3)
        expected = occupied_cells(directions)
        assert np.array_equal(occupied_columns(directions.T.copy()), expected)
        units = directions / np.linalg.norm(directions, axis=1)[:, None]
        assert np.array_equal(occupied_unit_columns(units.T.copy()), occupied_cells(units))
    broken = rng.normal(size=(50, 3))
    broken[3] = np.nan
    broken[7] = 0.0
    assert np.array_equal(occupied_columns(broken.T.copy()),
                          occupied_cells(np.delete(broken, [3, 7], axis=0)))


def _brute_force_hint(occupied):
    """Name the axis whose turns reach most empty cells, turning every occupied centre."""
    cells = icosphere_cells()
    best_axis, best_gain = None, 0
    for axis in range(3):
        reached = np.zeros(len(cells), dtype=bool)
        for angle in np.radians(np.arange(45.0, 360.0, 45.0)):
            i, j = [k for k in range(3) if k != axis]
            rotation = np.eye(3)
            rotation[i, i] = rotation[j, j] = np.cos(angle)
            rotation[i, j], rotation[j, i] = -np.sin(angle), np.sin(angle)
            reached[np.argmax(cells[occupied] @ rotation.T @ cells.T, axis=1)] = True
        gain = int(np.count_nonzero(reached & ~occupied))
        if gain > best_gain:
            best_axis, best_gain = axis, gain
    if best_axis is None:
        return 'move the sensor through new orientations'
    return 'rotate about ' + 'xyz'[best_axis]


def test_hint_table_matches_turning_every_cell():
    rng = np.random.default_rng(5)
    for count in (1, 3, 10, 40, 70):
        for _ in range(20):
            occupied = np.zeros(80, dtype=bool)
            occupied[rng.choice(80, count, replace=False)] = True
            assert hint_from_cells(occupied) == _brute_force_hint(occupied)


def test_window_keeps_diverse_samples_bounded_and_recent():
    window = SampleWindow(capacity=50, dim=3, refresh_age=10.0)
    for index in range(200):
        window.offer(0.01 * index, [1.0, 0.0, 0.0], separation=0.1)
    assert len(window) == 1
    rng = np.random.default_rng(1)
    directions = synthetic.full_sphere_directions(500, rng)
    for index, direction in enumerate(directions):
        window.offer(1.0 + 0.01 * index, direction, separation=0.05)
    assert len(window) == 50
    assert window.times.min() > 1.0  # the oldest samples were replaced first
    # A close sample replaces its neighbour only once the neighbour is old enough.
    stored = window.samples[0]
    assert not window.offer(window.times[0] + 1.0, stored + 1e-3, separation=0.05)
    assert window.offer(window.times[0] + 20.0, stored + 1e-3, separation=0.05)
    window.replace_all(np.arange(80.0), np.tile([0.0, 1.0, 0.0], (80, 1)))
    assert len(window) == 50 and window.times.min() == 30.0
    window.clear()
    assert len(window) == 0
    with pytest.raises(ValueError):
        SampleWindow(0)


def test_window_version_counts_every_change_of_content():
    window = SampleWindow(capacity=3, dim=3, refresh_age=10.0)
    versions = [window.version]
    assert window.offer(0.0, [1.0, 0.0, 0.0], separation=0.1)
    versions.append(window.version)
    assert not window.offer(0.1, [1.0, 0.0, 0.01], separation=0.1)  # refused: unchanged
    versions.append(window.version)
    assert window.offer(20.0, [1.0, 0.0, 0.01], separation=0.1)  # refreshed in place
    versions.append(window.version)
    window.replace_all([1.0, 2.0], [[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    versions.append(window.version)
    window.clear()
    versions.append(window.version)
    assert versions[1] > versions[0] and versions[2] == versions[1]
    assert versions[3] > versions[2] and versions[4] > versions[3] and versions[5] > versions[4]


def test_static_detector():
    rng = np.random.default_rng(2)
    detector = StaticDetector(accel_std=0.1, gyro_std=0.02, window_s=0.2, min_duration_s=0.5)
    still = [detector.update(0.01 * i, [0.0, 0.0, 9.81] + rng.normal(scale=0.02, size=3),
                             rng.normal(scale=0.003, size=3)) for i in range(200)]
    assert not still[10] and all(still[100:])
    moving = [detector.update(2.0 + 0.01 * i, rng.normal(scale=3.0, size=3) + [0, 0, 9.81],
                              rng.normal(scale=1.0, size=3)) for i in range(50)]
    assert not any(moving[5:])
    assert detector.update(0.0, [0.0, 0.0, 9.81]) is False  # time went back: start over
    with pytest.raises(ValueError):
        StaticDetector(accel_std=0.0)
