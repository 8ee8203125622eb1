"""
The ring a magnetometer traces when the board turns about one axis (walking, hip-worn).

A band of samples is a ring whose plane, centre and radius the data fix, and whose offset
along the ring axis they do not: every point on that axis is equidistant from the whole
ring. ``ring_geometry`` finds the plane by principal components and the centre by an
algebraic circle fit in it, and says whether the samples close the circle.
"""
from dataclasses import dataclass

import numpy as np

# A ring covers at least half a turn: 18 of 36 sectors of 10 deg around its centre.
MIN_SECTORS = 18
# Out-of-plane spread (rms) over the ring radius: a walker's sway tilts the ring a few
# degrees; a cap or a tumble spreads far wider.
MAX_THICKNESS_RATIO = 0.35
# Spread of the distances from the centre over the radius: a ring, not a filled disc (a
# small cap of directions, ~0.24).
MAX_RADIAL_SPREAD = 0.15
# Thinner than this, the samples are flat: a sphere through them slides along the normal.
PLANAR_THICKNESS_RATIO = 0.1


@dataclass(frozen=True)
class Ring:
    """Centre (3,), unit axis (3,), radius and rms thickness, in sample units."""

    centre: np.ndarray
    axis: np.ndarray
    radius: float
    thickness: float
    sectors: int
    radial_spread: float

    def closed(self):
        """Return True when the samples go round (enough sectors) in a thin ring."""
        return (self.sectors >= MIN_SECTORS and self.radial_spread <= MAX_RADIAL_SPREAD
                and self.thickness <= MAX_THICKNESS_RATIO * self.radius)

    def planar(self):
        """Return True when the samples are too flat for any fit without a prior."""
        return self.thickness <= PLANAR_THICKNESS_RATIO * self.radius

    def on_axis(self, point):
        """Return the point of the ring axis nearest ``point``."""
        return self.centre + self.axis * float(self.axis @ (np.asarray(point) - self.centre))


def ring_geometry(samples):
    """Return the Ring of (N, 3) samples, or None when they do not span a plane."""
    samples = np.asarray(samples, dtype=float)
    if samples.ndim != 2 or samples.shape[1] != 3 or len(samples) < 8:
        return None
    mean = samples.mean(axis=0)
    centred = samples - mean
    _, singular, vt = np.linalg.svd(centred, full_matrices=False)
    if not singular[1] > 0.0:
        return None
    first, second, axis = vt
    u, v = centred @ first, centred @ second
    # Kasa circle fit in the plane: u^2 + v^2 = 2 a u + 2 b v + c.
    design = np.column_stack([2.0 * u, 2.0 * v, np.ones_like(u)])
    (a, b, c), *_ = np.linalg.lstsq(design, u * u + v * v, rcond=None)
    radius_sq = c + a * a + b * b
    if not radius_sq > 0.0:
        return None
    centre = mean + a * first + b * second
    angles = np.arctan2(v - b, u - a)
    sectors = np.unique(np.floor((angles + np.pi) / (2.0 * np.pi) * 36).astype(int) % 36)
    thickness = float(np.sqrt(np.mean((centred @ axis) ** 2)))
    radius = float(np.sqrt(radius_sq))
    spread = float(np.std(np.hypot(u - a, v - b)) / radius)
    return Ring(centre=centre, axis=axis, radius=radius, thickness=thickness,
                sectors=int(sectors.size), radial_spread=spread)
