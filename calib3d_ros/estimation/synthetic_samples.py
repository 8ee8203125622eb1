"""
Raw samples with a known calibration, for tests and benchmarks of the estimators.

Each scenario is a set of body-frame unit directions of a world-fixed vector (the earth
field or gravity): full sphere, a walking band (yaw over 360 degrees, tilt within +-15),
a wrist cap (roll, pitch, yaw within +-angle of a resting pose) and a planar circle. Raw
samples are ``offset + field * inv(matrix) @ direction + noise``, so the true calibration
maps them back onto the sphere of radius ``field``.
"""
from dataclasses import dataclass

from calib3d_ros.estimation.calibration_model import CalibrationEstimate
import numpy as np
from scipy.spatial.transform import Rotation

# Earth field direction in ENU with a 60 degree inclination (central Europe).
EARTH_FIELD_DIRECTION = np.array([0.0, np.cos(np.radians(60.0)), -np.sin(np.radians(60.0))])


@dataclass
class SyntheticSamples:
    """Raw samples, the true directions and the true calibration that produced them."""

    raw: np.ndarray
    directions: np.ndarray
    truth: CalibrationEstimate
    noise_sigma: float


def full_sphere_directions(count, rng):
    """Return ``count`` unit vectors uniform on the sphere."""
    vectors = rng.normal(size=(count, 3))
    return vectors / np.linalg.norm(vectors, axis=1, keepdims=True)


def walking_directions(count, rng, tilt_deg=15.0, world=EARTH_FIELD_DIRECTION):
    """Return body directions of ``world`` for yaw over 360 degrees and roll/pitch +-tilt."""
    yaw = rng.uniform(-np.pi, np.pi, count)
    tilt = np.radians(tilt_deg)
    roll = rng.uniform(-tilt, tilt, count)
    pitch = rng.uniform(-tilt, tilt, count)
    rotations = Rotation.from_euler('ZYX', np.column_stack([yaw, pitch, roll]))
    return rotations.inv().apply(world)


def wrist_directions(count, rng, angle_deg=15.0, world=EARTH_FIELD_DIRECTION):
    """Return body directions of ``world`` for roll, pitch and yaw all within +-angle."""
    angle = np.radians(angle_deg)
    euler = rng.uniform(-angle, angle, size=(count, 3))
    return Rotation.from_euler('ZYX', euler).inv().apply(world)


def planar_directions(count, rng):
    """Return ``count`` unit 2D vectors uniform on the circle."""
    angles = rng.uniform(-np.pi, np.pi, count)
    return np.column_stack([np.cos(angles), np.sin(angles)])


def soft_iron_matrix(rng, strength=0.1, dim=3):
    """Return a random symmetric positive definite matrix near identity (det 1)."""
    perturbation = rng.uniform(-strength, strength, size=(dim, dim))
    matrix = np.eye(dim) + 0.5 * (perturbation + perturbation.T)
    return matrix / np.linalg.det(matrix) ** (1.0 / dim)


def make_samples(directions, offset, matrix, field, noise_sigma, rng, sensor='mag',
                 quantum=None):
    """
    Return SyntheticSamples of the given true calibration.

    ``matrix`` is the calibration (``calibrated = matrix @ (raw - offset)``), so raw points
    lie on ``offset + field * inv(matrix) @ u``. ``quantum`` rounds the raw values to that
    step, as an ADC does.
    """
    directions = np.asarray(directions, dtype=float)
    offset = np.asarray(offset, dtype=float)
    matrix = np.asarray(matrix, dtype=float)
    clean = offset + field * directions @ np.linalg.inv(matrix).T
    raw = clean + rng.normal(scale=noise_sigma, size=clean.shape)
    if quantum:
        raw = np.round(raw / quantum) * quantum
    model = 'full' if directions.shape[1] == 3 else 'ellipse'
    truth = CalibrationEstimate(sensor=sensor, model=model, offset=offset, matrix=matrix,
                                field=field)
    return SyntheticSamples(raw=raw, directions=directions, truth=truth,
                            noise_sigma=noise_sigma)


def wrist_path_directions(count, rng, angle_deg=15.0, rate_hz=100.0, world=EARTH_FIELD_DIRECTION):
    """
    Return body directions of ``world`` along a smooth wrist motion sampled at ``rate_hz``.

    Roll, pitch and yaw are each a sum of three sinusoids (0.05 to 0.6 Hz, random phases)
    scaled to stay within +-angle, so the first seconds cover only part of the cap, as in a
    real recording.
    """
    t = np.arange(count) / rate_hz
    angles = np.zeros((count, 3))
    for axis in range(3):
        frequencies = rng.uniform(0.05, 0.6, 3)
        phases = rng.uniform(0.0, 2.0 * np.pi, 3)
        wave = np.sum(np.sin(2.0 * np.pi * frequencies * t[:, None] + phases), axis=1)
        angles[:, axis] = np.radians(angle_deg) * wave / 3.0
    return Rotation.from_euler('ZYX', angles).inv().apply(world)


def tumbling_directions(count, rng, rate_hz=100.0, speed=1.5, world=EARTH_FIELD_DIRECTION):
    """
    Return body directions of ``world`` while the sensor tumbles smoothly (``speed`` rad/s).

    The angular velocity wanders slowly in direction, so over a minute the directions cover
    the whole sphere, while consecutive samples stay close as in a real 100 Hz stream.
    """
    dt = 1.0 / rate_hz
    axis = rng.normal(size=3)
    orientation = Rotation.identity()
    directions = np.empty((count, 3))
    for index in range(count):
        axis = axis + rng.normal(scale=0.05, size=3)
        axis /= np.linalg.norm(axis)
        orientation = orientation * Rotation.from_rotvec(axis * speed * dt)
        directions[index] = orientation.inv().apply(world)
    return directions
