"""
Error models of the boards' chips: what turns true SI values into the raw values a driver sees.

``raw = D(T) @ truth + offset(T) + noise``, then quantised and saturated through the chip's
own counts (protocols/chip_models.py) and converted back with the nominal datasheet factor,
exactly as a driver would publish it. ``D`` holds scale errors, axis misalignment and (for
magnetometers) soft iron; ``offset`` the zero-rate / zero-g level or the hard iron. Both
drift slowly with the board temperature. The true calibration that maps raw values back to
truth is ``matrix = inv(D(T_ref))``, ``offset = offset(T_ref)``.

Magnitudes (1-sigma of the random draws) and their provenance, see SENSORS.md:
- LSM303DLH accel: offset 30 mg (datasheet-typical +-20 mg and the 20-50 mg of real boards
  [U]), scale 2 % and cross-axis 1 % [U], offset drift 0.1 mg/K [U], noise from the chip model.
- LPR430AL / LY330ALH gyro: zero-rate offset 2 deg/s per axis (these analog gyros' zero-rate
  level varies by several deg/s [U]), scale 2 % [U], cross-axis 1 % [U], offset drift
  0.06 deg/s/K [U], sensitivity drift 0.05 %/K [U].
- LSM303DLH mag: hard iron 20 uT per axis (tens of uT, cf. the Pololu unit's -31 uT [D]),
  soft iron scale 4 % and symmetric cross-coupling drawn at 2 % and symmetrised (the mean of
  the matrix and its transpose), so 1.4 % 1-sigma [U].
- MMA7260QT: offset 40 mg (the +-165 mV zero-g tolerance is far wider [U]), scale 3 % [U],
  cross-axis 2 % [U], offset drift 2 mg/K [U].
- ENC-03R: null offset 3 deg/s after the amplifier [U], scale 4 % (linearity +-5 % FS [V]),
  cross-axis 2 % (mounting of three single-axis parts) [U], drift 0.15 deg/s/K [U].
- HMC6352: hard iron 15 uT, soft iron 4 % / 2 % [U].
"""
from dataclasses import dataclass
import math

from calib3d_ros.estimation.calibration_model import CalibrationEstimate
from calib3d_ros.protocols import chip_models
import numpy as np

MILLI_G = 1e-3 * chip_models.STANDARD_GRAVITY
DEG = math.pi / 180.0


@dataclass
class SensorErrorModel:
    """
    The error model of one sensor: distortion, offset, temperature drift, noise, its chip.

    ``distortion`` (dim x dim) maps truth to the raw value before the offset. ``noise_std``
    is per sample and axis (SI). Drift is linear in the temperature difference from
    ``reference_temperature_c``: ``offset_per_kelvin`` (SI per K) and ``scale_per_kelvin``
    (fraction per K).
    """

    sensor: str
    chip: object
    distortion: np.ndarray
    offset: np.ndarray
    noise_std: np.ndarray
    offset_per_kelvin: np.ndarray
    scale_per_kelvin: float = 0.0
    reference_temperature_c: float = 25.0

    @property
    def dim(self):
        """Return the number of axes."""
        return self.offset.size

    def offset_at(self, temperature_c):
        """Return the offset at temperatures (N,) -> (N, dim)."""
        delta = np.asarray(temperature_c, float) - self.reference_temperature_c
        return self.offset + np.multiply.outer(delta, self.offset_per_kelvin)

    def distortion_at(self, temperature_c):
        """Return the distortion matrix at one temperature."""
        delta = float(temperature_c) - self.reference_temperature_c
        return self.distortion * (1.0 + self.scale_per_kelvin * delta)

    def measure(self, truth, temperature_c, rng, disturbance=None):
        """
        Return ``(raw_si, counts)`` for true values (N, dim) at temperatures (N,).

        ``disturbance`` (N, dim) is added to the truth before the distortion (e.g. a magnet
        near the board). Quantisation and saturation are those of ``chip``.
        """
        truth = np.asarray(truth, float)
        if disturbance is not None:
            truth = truth + disturbance
        delta = np.asarray(temperature_c, float) - self.reference_temperature_c
        scaled = truth * (1.0 + self.scale_per_kelvin * delta)[:, None]
        raw = scaled @ self.distortion.T + self.offset_at(temperature_c)
        raw = raw + rng.normal(size=raw.shape) * self.noise_std
        counts = self.chip.to_counts(raw)
        return self.chip.to_si(counts), counts

    def true_calibration(self, field, samples, temperature_c=None, model=None):
        """
        Return the CalibrationEstimate that maps raw values back to truth at the reference.

        ``extra`` carries the drift (``offset_per_kelvin``, ``scale_per_kelvin``,
        ``reference_temperature_c``), the offset at the end temperature when given, and the
        part a field fit can see: the symmetric factor of the matrix (``symmetric_matrix``)
        and the rotation that remains (``misalignment_rotation``, matrix = R @ S).
        """
        matrix = np.linalg.inv(self.distortion)
        u, singular, vt = np.linalg.svd(matrix)
        symmetric = vt.T @ np.diag(singular) @ vt
        rotation = u @ vt
        extra = {
            'reference_temperature_c': self.reference_temperature_c,
            'offset_per_kelvin': self.offset_per_kelvin,
            'scale_per_kelvin': self.scale_per_kelvin,
            'symmetric_matrix': symmetric,
            'misalignment_rotation': rotation,
            'noise_std': self.noise_std,
        }
        if temperature_c is not None and len(temperature_c):
            extra['temperature_c_end'] = float(temperature_c[-1])
            extra['offset_end'] = self.offset_at([temperature_c[-1]])[0]
        if model is None:
            model = {'gyro': 'gyro', 'accel': 'full', 'mag': 'full'}[self.sensor]
            if self.dim == 2:
                model = 'ellipse'
        return CalibrationEstimate(
            sensor=self.sensor, model=model, offset=self.offset, matrix=matrix,
            field=float(field), rms_residual=float(np.linalg.norm(self.noise_std)),
            samples_used=int(samples), offset_stddev=np.zeros(self.dim), coverage=1.0,
            status='ok', reason='simulation ground truth', extra=extra)


def _distortion(rng, dim, scale_sigma, cross_sigma, symmetric=False):
    matrix = np.eye(dim) + np.diag(rng.normal(scale=scale_sigma, size=dim))
    cross = rng.normal(scale=cross_sigma, size=(dim, dim))
    if symmetric:
        cross = 0.5 * (cross + cross.T)
    np.fill_diagonal(cross, 0.0)
    return matrix + cross


def _signed(rng, sigma, dim):
    return rng.normal(scale=sigma, size=dim)


def inemo_error_models(rng, accel_chip, gyro_chip, mag_chip, temperature_ref_c):
    """Return ``{'accel', 'gyro', 'mag'}`` error models of one iNEMO V2 board drawn from rng."""
    accel = SensorErrorModel(
        sensor='accel', chip=accel_chip,
        distortion=_distortion(rng, 3, 0.02, 0.01),
        offset=_signed(rng, 30.0 * MILLI_G, 3),
        noise_std=np.full(3, accel_chip.noise_std_si),
        offset_per_kelvin=_signed(rng, 0.1 * MILLI_G, 3),
        scale_per_kelvin=1e-4 * rng.choice([-1.0, 1.0]),
        reference_temperature_c=temperature_ref_c)
    gyro = SensorErrorModel(
        sensor='gyro', chip=gyro_chip,
        distortion=_distortion(rng, 3, 0.02, 0.01),
        offset=_signed(rng, 2.0 * DEG, 3),
        noise_std=np.full(3, gyro_chip.noise_std_si),
        offset_per_kelvin=_signed(rng, 0.06 * DEG, 3),
        scale_per_kelvin=5e-4 * rng.choice([-1.0, 1.0]),
        reference_temperature_c=temperature_ref_c)
    mag = SensorErrorModel(
        sensor='mag', chip=mag_chip,
        distortion=_distortion(rng, 3, 0.04, 0.02, symmetric=True),
        offset=_signed(rng, 20e-6, 3),
        noise_std=mag_chip.noise_std_si,
        offset_per_kelvin=np.zeros(3),
        reference_temperature_c=temperature_ref_c)
    return {'accel': accel, 'gyro': gyro, 'mag': mag}


def bodyguard_error_models(rng, accel_chip, gyro_chip, compass_chip, temperature_ref_c):
    """Return ``{'accel', 'gyro', 'mag'}`` error models of one Bodyguard board (2D compass)."""
    accel = SensorErrorModel(
        sensor='accel', chip=accel_chip,
        distortion=_distortion(rng, 3, 0.03, 0.02),
        offset=_signed(rng, 40.0 * MILLI_G, 3),
        noise_std=np.full(3, accel_chip.noise_std_si),
        offset_per_kelvin=_signed(rng, 2.0 * MILLI_G, 3),
        scale_per_kelvin=3e-4 * rng.choice([-1.0, 1.0]),
        reference_temperature_c=temperature_ref_c)
    gyro = SensorErrorModel(
        sensor='gyro', chip=gyro_chip,
        distortion=_distortion(rng, 3, 0.04, 0.02),
        offset=_signed(rng, 3.0 * DEG, 3),
        noise_std=np.full(3, gyro_chip.noise_std_si),
        offset_per_kelvin=_signed(rng, 0.15 * DEG, 3),
        scale_per_kelvin=5e-4 * rng.choice([-1.0, 1.0]),
        reference_temperature_c=temperature_ref_c)
    mag = SensorErrorModel(
        sensor='mag', chip=compass_chip,
        distortion=_distortion(rng, 2, 0.04, 0.02, symmetric=True),
        offset=_signed(rng, 15e-6, 2),
        noise_std=np.full(2, compass_chip.noise_std_si),
        offset_per_kelvin=np.zeros(2),
        reference_temperature_c=temperature_ref_c)
    return {'accel': accel, 'gyro': gyro, 'mag': mag}


def board_temperature(t, ambient_c=24.0, self_heating_k=3.0, warmup_tau_s=300.0,
                      ambient_steps=(), thermal_tau_s=40.0):
    """
    Return the board temperature (N,) in deg C: warm-up plus first-order lagged ambient steps.

    ``ambient_steps`` is a sequence of ``(time_s, change_k)``: the ambient temperature jumps
    (walking out of a building) and the board follows with time constant ``thermal_tau_s``.
    """
    t = np.asarray(t, float)
    temperature = ambient_c + self_heating_k * (1.0 - np.exp(-(t - t[0]) / warmup_tau_s))
    for time_s, change in ambient_steps:
        after = np.clip(t - time_s, 0.0, None)
        temperature = temperature + change * np.where(
            t >= time_s, 1.0 - np.exp(-after / thermal_tau_s), 0.0)
    return temperature


def magnet_disturbance(t, start_s, duration_s, field_body_t, ramp_s=1.0):
    """
    Return the extra body-frame field (N, 3) of a magnet held near the board.

    It fades in and out over ``ramp_s`` (the magnet approaching and leaving) and is constant
    in the body frame in between (the magnet moves with the board, like a phone in a pocket).
    """
    t = np.asarray(t, float)
    rise = np.clip((t - start_s) / ramp_s, 0.0, 1.0)
    fall = np.clip((start_s + duration_s - t) / ramp_s, 0.0, 1.0)
    envelope = np.minimum(rise, fall)
    envelope = envelope * envelope * (3.0 - 2.0 * envelope)
    return np.multiply.outer(envelope, np.asarray(field_body_t, float))
