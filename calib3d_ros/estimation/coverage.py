"""
How much of the sphere (or circle) of directions a set of calibrated samples spans.

The sphere is cut into the 80 near-equal triangular cells of a once-subdivided icosahedron
(the same resolution as ArduPilot's completion mask); the circle of a planar compass into
36 sectors of 10 degrees. ``coverage`` is the fraction of cells holding at least one sample.
``rotation_hint`` names the body axis to rotate about that would reach the most empty cells,
which is the feedback users of other calibrators ask for.
"""
from functools import lru_cache

import numpy as np

PLANAR_SECTORS = 36
_CELL_COUNT = 80  # icosphere_cells(1): 20 faces, each cut in 4
_LOOKUP_ROWS = 96
_LOOKUP_COLUMNS = 192
_HINT_ANGLES = np.radians([45.0, 90.0, 135.0, 180.0, 225.0, 270.0, 315.0])
_AXIS_NAMES = ('x', 'y', 'z')


@lru_cache(maxsize=None)
def icosphere_cells(subdivisions=1):
    """Return the unit centre directions (K, 3) of the cells of a subdivided icosahedron."""
    phi = (1.0 + 5.0 ** 0.5) / 2.0
    vertices = [(-1, phi, 0), (1, phi, 0), (-1, -phi, 0), (1, -phi, 0),
                (0, -1, phi), (0, 1, phi), (0, -1, -phi), (0, 1, -phi),
                (phi, 0, -1), (phi, 0, 1), (-phi, 0, -1), (-phi, 0, 1)]
    vertices = [np.array(v, dtype=float) / np.linalg.norm(v) for v in vertices]
    faces = [(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11),
             (1, 5, 9), (5, 11, 4), (11, 10, 2), (10, 7, 6), (7, 1, 8),
             (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8), (3, 8, 9),
             (4, 9, 5), (2, 4, 11), (6, 2, 10), (8, 6, 7), (9, 8, 1)]
    triangles = [(vertices[a], vertices[b], vertices[c]) for a, b, c in faces]
    for _ in range(subdivisions):
        finer = []
        for a, b, c in triangles:
            ab, bc, ca = (_unit(a + b), _unit(b + c), _unit(c + a))
            finer.extend([(a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca)])
        triangles = finer
    centres = np.array([_unit(a + b + c) for a, b, c in triangles])
    centres.setflags(write=False)
    return centres


def _unit(vector):
    return vector / np.linalg.norm(vector)


def occupied_cells(directions):
    """Return a boolean mask of the cells holding at least one of ``directions`` (N, 2|3)."""
    directions = np.asarray(directions, dtype=float)
    if directions.ndim != 2 or directions.shape[1] not in (2, 3):
        raise ValueError(f'directions must be (N, 2) or (N, 3), not {directions.shape}')
    return occupied_columns(np.ascontiguousarray(directions.T))


def occupied_columns(columns):
    """
    Return ``occupied_cells`` of directions given as (2|3, N) columns (any length).

    The fits hold their samples as columns: each coordinate is then one contiguous row, on
    which the element-wise operations below run several times faster than on (N, 3) rows.
    """
    # A column sum is finite exactly when the column is (short of an overflow, which only
    # absurd values reach); a product with ones is far cheaper than a reduction per column.
    finite = np.isfinite(np.ones(columns.shape[0]) @ columns)
    if not finite.all():
        columns = columns.compress(finite, axis=1)
    if columns.shape[0] == 2:
        occupied = np.zeros(PLANAR_SECTORS, dtype=bool)
        if columns.size:
            angles = np.arctan2(columns[1], columns[0])
            sectors = np.floor((angles + np.pi) / (2.0 * np.pi) * PLANAR_SECTORS).astype(int)
            occupied[np.clip(sectors, 0, PLANAR_SECTORS - 1)] = True
        return occupied
    if not columns.size:
        return np.zeros(_CELL_COUNT, dtype=bool)
    norms = np.sqrt(np.einsum('ij,ij->j', columns, columns))
    valid = norms > 0.0
    if not valid.all():
        columns, norms = columns.compress(valid, axis=1), norms[valid]
    return _occupied_of(columns[0], columns[1], columns[2] / norms)


def occupied_unit_columns(columns):
    """
    Return ``occupied_columns`` of finite unit directions (2|3, N), skipping the checks.

    For a fit's own directions, which are unit vectors by construction.
    """
    if columns.shape[0] == 2 or not columns.size:
        return occupied_columns(columns)
    return _occupied_of(columns[0], columns[1], columns[2])


def _occupied_of(x, y, z_unit):
    """Return the occupied cells of directions with components x, y and z / |d|."""
    # z / |d| lies in [-1, 1] and the angle in [-pi, pi], so the bins are never negative:
    # only the top edge needs clamping.
    rows = ((z_unit + 1.0) * (0.5 * _LOOKUP_ROWS)).astype(np.intp)
    np.minimum(rows, _LOOKUP_ROWS - 1, out=rows)
    cells = ((np.arctan2(y, x) + np.pi) * (_LOOKUP_COLUMNS / (2.0 * np.pi))).astype(np.intp)
    np.minimum(cells, _LOOKUP_COLUMNS - 1, out=cells)
    rows *= _LOOKUP_COLUMNS
    rows += cells
    occupied = np.zeros(_CELL_COUNT, dtype=bool)
    occupied[_flat_cell_lookup().take(rows)] = True
    return occupied


@lru_cache(maxsize=None)
def _flat_cell_lookup():
    """Return ``_cell_lookup`` flattened: one index per (row, column) bin."""
    return _cell_lookup().ravel()


@lru_cache(maxsize=None)
def _cell_lookup():
    """
    Return the cell index of each bin of a fine equal-area (z, azimuth) grid.

    Looking bins up costs a few element-wise operations per sample instead of a dot product
    with every cell centre; the bins (about 2 degrees) are far smaller than the cells.
    """
    z = -1.0 + (np.arange(_LOOKUP_ROWS) + 0.5) * (2.0 / _LOOKUP_ROWS)
    azimuth = -np.pi + (np.arange(_LOOKUP_COLUMNS) + 0.5) * (2.0 * np.pi / _LOOKUP_COLUMNS)
    z_grid, azimuth_grid = np.meshgrid(z, azimuth, indexing='ij')
    horizontal = np.sqrt(1.0 - z_grid ** 2)
    centres = np.stack([horizontal * np.cos(azimuth_grid), horizontal * np.sin(azimuth_grid),
                        z_grid], axis=-1).reshape(-1, 3)
    table = np.argmax(centres @ icosphere_cells().T, axis=1).reshape(z_grid.shape)
    table.setflags(write=False)
    return table


def coverage_fraction(directions):
    """Return the fraction 0..1 of sphere (or circle) cells the directions occupy."""
    return float(np.mean(occupied_cells(directions)))


def rotation_hint(directions, complete=0.9):
    """
    Return a hint such as ``'rotate about x'``, or ``''`` when coverage is already good.

    Each candidate body axis is scored by how many empty cells the occupied cells would reach
    when turned about that axis; the best axis is named. Planar data asks for a full turn.
    """
    return hint_from_cells(occupied_cells(directions), complete)


def hint_from_cells(occupied, complete=0.9):
    """Return the rotation hint of an ``occupied_cells`` mask (see ``rotation_hint``)."""
    if np.count_nonzero(occupied) >= complete * occupied.size:
        return ''
    if not occupied.any():
        return 'move the sensor'
    if occupied.size == PLANAR_SECTORS:
        return 'turn through a full circle'
    # The cells each occupied cell reaches, per axis, at every angle (the sources are cell
    # centres, so where each one lands is a fixed table).
    targets = _rotated_cells()[occupied]
    reached = np.zeros((3, occupied.size), dtype=bool)
    reached[np.arange(3)[None, :, None], targets] = True
    gains = np.count_nonzero(reached & ~occupied, axis=1)
    # The first axis of the largest gain, as a scan keeping only strict improvements.
    best_axis = int(np.argmax(gains))
    if gains[best_axis] == 0:
        return 'move the sensor through new orientations'
    return 'rotate about ' + _AXIS_NAMES[best_axis]


@lru_cache(maxsize=None)
def _rotated_cells():
    """Return (K, 3, angles): the cell nearest each cell centre turned about x, y, z."""
    cells = icosphere_cells()
    table = np.empty((len(cells), 3, len(_HINT_ANGLES)), dtype=np.intp)
    for axis_index in range(3):
        for column, angle in enumerate(_HINT_ANGLES):
            rotated = cells @ _rotation(axis_index, angle).T
            table[:, axis_index, column] = np.argmax(rotated @ cells.T, axis=1)
    table.setflags(write=False)
    return table


def _rotation(axis_index, angle):
    cos, sin = np.cos(angle), np.sin(angle)
    i, j = [k for k in range(3) if k != axis_index]
    matrix = np.eye(3)
    matrix[i, i], matrix[i, j], matrix[j, i], matrix[j, j] = cos, -sin, sin, cos
    return matrix
