"""
The calibration of one sensor: ``calibrated = matrix @ (raw - offset)``, with its uncertainty.

This is the one type every part of the package exchanges: fits return it, the online
calibrators hold it, the node applies it, the calibration file and ``fit`` write it.
"""
from dataclasses import dataclass, field as dataclass_field
import math

import numpy as np

SENSORS = ('accel', 'gyro', 'mag')
MODELS = ('identity', 'offset', 'sphere', 'axis', 'full', 'circle', 'ellipse', 'gyro')
STATUSES = ('ok', 'rejected')


class CalibrationError(ValueError):
    """A calibration that is malformed (wrong shapes, non-finite numbers, bad names)."""


@dataclass
class CalibrationEstimate:
    """
    Calibration of one sensor and how far it can be trusted.

    ``offset`` and ``matrix`` have dimension 3, or 2 for a planar (2D compass) model.
    ``field`` is the magnitude of calibrated vectors (the known field if one was given,
    else the fitted radius), in the input's units. ``offset_stddev`` is the 1-sigma of
    each offset component from the fit's covariance; ``coverage`` is 0..1.
    """

    sensor: str
    model: str
    offset: np.ndarray
    matrix: np.ndarray
    field: float
    rms_residual: float = 0.0
    samples_used: int = 0
    offset_stddev: np.ndarray = None
    coverage: float = 0.0
    status: str = 'ok'
    reason: str = ''
    covariance: np.ndarray = None
    extra: dict = dataclass_field(default_factory=dict)

    def __post_init__(self):
        """Coerce arrays and check shapes and values; raise CalibrationError if malformed."""
        self.offset = np.asarray(self.offset, dtype=float).reshape(-1)
        dim = self.offset.size
        if dim not in (2, 3):
            raise CalibrationError(f'offset must have 2 or 3 components, not {dim}')
        try:
            self.matrix = np.asarray(self.matrix, dtype=float).reshape(dim, dim)
        except ValueError as error:
            raise CalibrationError(f'matrix must be {dim}x{dim}') from error
        if self.offset_stddev is None:
            self.offset_stddev = np.full(dim, np.inf)
        self.offset_stddev = np.asarray(self.offset_stddev, dtype=float).reshape(dim)
        if self.covariance is not None:
            self.covariance = np.asarray(self.covariance, dtype=float)
        self.field = float(self.field)
        self.rms_residual = float(self.rms_residual)
        self.samples_used = _count(self.samples_used)
        self.coverage = float(self.coverage)
        if self.sensor not in SENSORS:
            raise CalibrationError(f'sensor must be one of {SENSORS}, not {self.sensor!r}')
        if self.model not in MODELS:
            raise CalibrationError(f'model must be one of {MODELS}, not {self.model!r}')
        if self.status not in STATUSES:
            raise CalibrationError(f'status must be one of {STATUSES}, not {self.status!r}')
        if not (np.all(np.isfinite(self.offset)) and np.all(np.isfinite(self.matrix))):
            raise CalibrationError('offset and matrix must be finite')
        if not np.isfinite(self.field) or self.field < 0.0:
            raise CalibrationError(f'field must be finite and >= 0, not {self.field}')
        if not 0.0 <= self.coverage <= 1.0:
            raise CalibrationError(f'coverage must be within 0..1, not {self.coverage}')

    @property
    def dim(self):
        """Return 3 for a 3D model, 2 for a planar one."""
        return self.offset.size

    @property
    def planar(self):
        """Return True for a 2D (circle / ellipse) calibration."""
        return self.dim == 2

    @property
    def accepted(self):
        """Return True when this calibration may be applied."""
        return self.status == 'ok'

    def apply(self, raw):
        """Return ``matrix @ (raw - offset)`` for one vector (dim,) or many (N, dim)."""
        raw = np.asarray(raw, dtype=float)
        return (raw - self.offset) @ self.matrix.T

    @classmethod
    def identity(cls, sensor, dim=3, field=0.0):
        """Return the do-nothing calibration (used before anything is known)."""
        return cls(sensor=sensor, model='identity', offset=np.zeros(dim),
                   matrix=np.eye(dim), field=field, coverage=0.0,
                   reason='no calibration yet')

    def to_dict(self):
        """Return the YAML schema of ``fit`` and the calibration file (plain Python types)."""
        result = {
            'sensor': self.sensor,
            'model': self.model,
            'offset': [float(v) for v in self.offset],
            'matrix': [[float(v) for v in row] for row in self.matrix],
            'field': self.field,
            'rms_residual': self.rms_residual,
            'samples_used': self.samples_used,
            'offset_stddev': [float(v) for v in self.offset_stddev],
            'coverage': self.coverage,
            'status': self.status,
            'reason': self.reason,
        }
        if self.extra:
            result['extra'] = _plain(self.extra)
        return result

    @classmethod
    def from_dict(cls, data):
        """Build from the YAML schema; raise CalibrationError on a missing or bad field."""
        if not isinstance(data, dict):
            raise CalibrationError(f'a calibration must be a mapping, not {type(data).__name__}')
        missing = [k for k in ('sensor', 'model', 'offset', 'matrix', 'field') if k not in data]
        if missing:
            raise CalibrationError('calibration lacks ' + ', '.join(missing))
        try:
            return cls(
                sensor=data['sensor'], model=data['model'], offset=data['offset'],
                matrix=data['matrix'], field=data['field'],
                rms_residual=data.get('rms_residual', 0.0),
                samples_used=data.get('samples_used', 0),
                offset_stddev=data.get('offset_stddev'),
                coverage=data.get('coverage', 0.0),
                status=data.get('status', 'ok'), reason=data.get('reason', ''),
                extra=dict(data.get('extra') or {}))
        except (TypeError, ValueError, OverflowError) as error:
            # (OverflowError: an integer in the file too large for a float.)
            if isinstance(error, CalibrationError):
                raise
            raise CalibrationError(f'malformed calibration: {error}') from error


def measured_noise_stddev(estimate):
    """
    Return the white noise per axis (the input's unit) a calibration measured, or None.

    A gyro's from its rest segments (``extra['noise_stddev']``); any other fit's the RMS of
    its residual, the samples' scatter about the fitted surface (the noise, and what the
    model leaves out, so at least the noise). None for the identity and where nothing was
    measured (a levelled accelerometer has no residual), or for a value that is not a
    positive number (a hand-edited file).
    """
    if estimate.model == 'identity':
        return None
    value = (estimate.extra.get('noise_stddev') if estimate.model == 'gyro'
             else estimate.rms_residual)
    try:
        value = float(value)
    except (TypeError, ValueError):
        return None
    return value if math.isfinite(value) and value > 0.0 else None


def _count(value):
    """Return a sample count as int; raise CalibrationError for inf, NaN or negatives."""
    number = float(value)
    if not np.isfinite(number) or number < 0 or number != int(number):
        raise CalibrationError(f'samples_used must be a whole number >= 0, not {value}')
    return int(number)


def _plain(value):
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, (np.floating, float)):
        return float(value)
    if isinstance(value, (np.integer, int)) and not isinstance(value, bool):
        return int(value)
    return value
