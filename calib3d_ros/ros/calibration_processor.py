"""
The calibration node's whole logic, messages in and messages out, without an rclpy node.

``CalibrationProcessor`` owns one online calibrator per sensor, applies the last accepted
calibration to every message, screens bad input (skipped and counted, never published),
builds the ``/diagnostics`` statuses and saves the calibration file. The node and ``replay``
both drive it, so a bag replay runs exactly the code that runs on the robot.

Learning is kept off the message path: a message is calibrated with the current snapshot
of the accepted estimates and its raw sample is queued for the calibrators. With
``background=False`` (replay, tests) the queue is drained right after each message, which
is deterministic; with ``background=True`` (the live node) the queue goes in batches to a
learner process (learner_process), whose accepted estimates come back and are applied
from then on, so neither a refit nor the interpreter lock delays a message. There the
channels' calibrators only apply: they are loaded with what the learner accepts.

Each magnetometer sample is queued with an up direction: for a 3D magnetometer the
averaged specific force (gravity_alignment.UpTracker, for the band's tilt); for a 2D
compass the instantaneous tilt (tilt_tracking.TiltTracker, fed the calibrated gyro once
the gyro calibrator has a bias, and the accelerometer as calibrated at that moment), so the
planar fit can take out what the hip's sway and mounting tilt leak into the reading.
"""
from collections import deque
from dataclasses import dataclass, fields, replace
import math
from pathlib import Path
import struct
import threading
import time

from calib3d_ros.estimation.calibration_model import measured_noise_stddev, SENSORS
from calib3d_ros.estimation.calibrator_config import (
    accept_time_moved_back, CalibratorConfig, format_values, time_since_text)
from calib3d_ros.estimation.gravity_alignment import UpTracker
from calib3d_ros.estimation.noise_floor import (
    IMU_BLOCK_SIZE, MAG_BLOCK_SIZE, WhiteNoiseFloor)
from calib3d_ros.estimation.tilt_tracking import TiltTracker
from calib3d_ros.estimation.turn_axis_leveling import TurnAxisLeveler
from calib3d_ros.protocols.sequence_counter import TIME_JUMP_BACK_S
from calib3d_ros.ros.conversions import (
    covariance_to_matrix, diagnostic_status_messages, make_imu, make_magnetic_field,
    stamp_to_seconds, vector3_to_array)
from calib3d_ros.ros.learner_process import (
    DEFAULT_LEARNER_PRIORITY, LEARNER_PRIORITIES, LearnerProcess)
from calib3d_ros.ros.parameter_names import merged_parameters, nearest_name
from calib3d_ros.storage.calibration_file import (
    calibration_file_path, CalibrationFileError, load_calibration_and_metadata,
    normal_namespace, save_calibration)
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
import numpy as np

DEFAULT_CALIBRATION_FILE = '~/.ros/calib3d_ros{namespace}/calibration.yaml'
LEVELS = {'OK': DiagnosticStatus.OK, 'WARN': DiagnosticStatus.WARN,
          'ERROR': DiagnosticStatus.ERROR, 'STALE': DiagnosticStatus.STALE}
# Per-axis readings at or beyond these are clipped by the chip (16 g, 2000 deg/s, 13 gauss
# are the widest ranges of common MEMS parts); boards with smaller ranges set their own.
DEFAULT_SATURATION = {'accel': 156.9, 'gyro': 34.9, 'mag': 1.3e-3}
# Beyond this multiple of the saturation a value cannot come from the sensor at all.
ABSURD_FACTOR = 2.0
# The gyro calibrator may use a magnetometer reading this old as the rotating reference.
MAG_REFERENCE_MAX_AGE_S = 0.2
# Samples waiting for the background learner: a few seconds of a 1 kHz IMU + 100 Hz mag.
MAX_QUEUED_SAMPLES = 10000
# How often (s of sample time) the turn-axis levelling is offered to the accelerometer.
LEVELING_PERIOD_S = 2.0
# A board temperature outside this (deg C) is a driver's or a sensor's fault, not a reading.
BOARD_TEMPERATURE_RANGE_C = (-60.0, 150.0)
# The gyro needs the temperature of its rests, not every reading: the iNEMO driver publishes
# one with every 100 Hz sample, and each would be one more item for the learner.
TEMPERATURE_PERIOD_S = 1.0
# No board warms or cools this fast (K, plus K per second between readings): a reading that
# far from the one before is a glitch, which would lever the rests' temperature line.
TEMPERATURE_JUMP_K = 5.0
TEMPERATURE_RATE_K_PER_S = 1.0
SKIP_REASONS = ('nonfinite', 'zero', 'absurd', 'stamp_backwards', 'stamp_repeated',
                'frame_changed', 'dimension_changed', 'undecodable')
# The offset of a magnetometer not calibrated yet is unknown to within the field itself
# (hard iron of a board is often as large as the earth field): its output covariance says
# so, in multiples of the field, and a heading filter downstream knows not to use it.
UNCALIBRATED_MAG_OFFSET_STDDEV_FIELDS = 1.0
# The weakest geomagnetic field at the surface (about 22 uT, South Atlantic), in tesla: the
# least field an uncalibrated 3D magnetometer's reading can stand for, whatever a first
# reading glitched to (a one-count reading at power-up made its variance 60,000x too small).
WEAKEST_EARTH_FIELD_T = 22e-6
_PROCESSOR_KEYS = ('enabled', 'saturation')
_SENSORS_OF_TOPIC = {'imu': ('accel', 'gyro'), 'mag': ('mag',)}
_DISPLAY_SAMPLES = 300
_DISPLAY_DECIMATION = {'accel': 5, 'gyro': 5, 'mag': 1}
_STATUS_REFRESH_S = 0.2
# Queued samples sent to the learner process in one message at most (60 ms at 1 kHz).
LEARNER_BATCH = 128
# A topic's new frame_id is taken once it has been the only one this long (stamps) and for
# this many messages; until then its messages are skipped as 'frame_changed'.
FRAME_ADOPT_S = 1.0
FRAME_ADOPT_MESSAGES = 10
# The node exchanges with the learner right after it has published a message; a processor
# driven without that does it on the message path once this many samples wait.
LEARNER_SEND_FROM_MESSAGE_PATH = 2000
# A learner process that died is started again, at most this often.
LEARNER_RESTART_INTERVAL_S = 5.0
# How long ``flush`` (the ~/save service) waits for the learner to catch up.
LEARNER_SYNC_TIMEOUT_S = 5.0
# At shutdown: with the learner's own stop (STOP_TIMEOUT_S) this stays under the 10 s after
# which ros2 launch kills a node.
CLOSE_SYNC_TIMEOUT_S = 2.0
_F8 = np.dtype('<f8')
# sensor_msgs: a covariance of all zeros is unknown (a driver that gives none); -1 first
# says the element itself is not provided (a gyro-only Imu's linear_acceleration).
_UNKNOWN_COVARIANCE = np.zeros((3, 3)).tobytes()
_NOT_PROVIDED = np.array([-1.0], dtype=np.float64).tobytes()
# The kinds of input covariance whose noise the node measures and publishes in their place.
MEASURED_NOISE_KINDS = ('unknown', 'invalid')
_NINE_F8 = struct.Struct('<9d')


class ProcessorConfigError(ValueError):
    """Node parameters that cannot be used; the message says which and why."""


# The top-level keys of the processor's parameter dict; the node's own (use_sim_time, the
# diagnostics period, its queue depth) stay with the node (processor_parameters).
PROCESSOR_KEYS = (*SENSORS, 'calibration_file', 'save_min_interval_s', 'stale_timeout_s',
                  'markers', 'learner_priority', 'hardware_id')


def processor_parameters(params):
    """Return the part of a node's nested parameter dict that the processor takes."""
    return {key: value for key, value in params.items() if key in PROCESSOR_KEYS}


def _refuse_unknown_keys(params):
    # A typo ('calibraton_file') would leave the default in force: the default file path,
    # loaded and saved without the caller knowing.
    for key in params:
        if key not in PROCESSOR_KEYS:
            raise ProcessorConfigError(
                f'{key!r} is not a calibration processor parameter; did you mean '
                f'{nearest_name(str(key), PROCESSOR_KEYS)!r}? (known: '
                + ', '.join(PROCESSOR_KEYS) + ')')


@dataclass
class SensorSettings:
    """The processor's own per-sensor settings (the rest goes to the calibrator config)."""

    enabled: bool = True
    saturation: float = 0.0


def load_calibrator_api():
    """Return ``(CalibratorConfig, OnlineCalibrator, GyroCalibrator)`` of the estimator."""
    from calib3d_ros.estimation.online_calibrator import (
        CalibratorConfig, GyroCalibrator, OnlineCalibrator)
    return CalibratorConfig, OnlineCalibrator, GyroCalibrator


def default_parameters(api=None):
    """Return the node's parameters as a nested dict with every default filled in."""
    config_class, _, _ = api or load_calibrator_api()
    params = {}
    for sensor in SENSORS:
        config = config_class.default(sensor)
        block = {'enabled': True, 'saturation': DEFAULT_SATURATION[sensor]}
        for name in setting_names(config_class, sensor):
            block[name] = getattr(config, name)
        params[sensor] = block
    params.update(calibration_file=DEFAULT_CALIBRATION_FILE, save_min_interval_s=60.0,
                  stale_timeout_s=2.0, markers={'enabled': False},
                  learner_priority=DEFAULT_LEARNER_PRIORITY)
    return params


def setting_names(config_class, sensor):
    """Return the calibrator settings offered as ``sensor.*`` parameters."""
    names = getattr(config_class, 'setting_names', None)
    if names is not None:
        return names(sensor)
    # A configuration class without the method (a test's stand-in): all of its fields.
    return tuple(item.name for item in fields(config_class) if item.name != 'sensor')


def inapplicable_setting_names():
    """Return ``{sensor.setting: reason}`` for the settings that sensor does not read."""
    every = set(CalibratorConfig.setting_names('mag') + CalibratorConfig.setting_names('accel')
                + CalibratorConfig.setting_names('gyro'))
    return {f'{sensor}.{setting}': f'the {sensor} calibrator has no such setting'
            for sensor in SENSORS for setting in every
            if setting not in CalibratorConfig.setting_names(sensor)}


def build_sensor_config(sensor, block, api=None):
    """
    Split one sensor's parameter block into ``(SensorSettings, CalibratorConfig)``.

    Raise ProcessorConfigError naming the parameter on an unknown key or a value the
    calibrator refuses.
    """
    config_class, _, _ = api or load_calibrator_api()
    block = dict(block or {})
    settings = SensorSettings(
        enabled=typed_parameter(f'{sensor}.enabled', block.pop('enabled', True), True),
        saturation=typed_parameter(f'{sensor}.saturation',
                                   block.pop('saturation', DEFAULT_SATURATION[sensor]), 0.0))
    if not settings.saturation > 0.0 or not math.isfinite(settings.saturation):
        raise ProcessorConfigError(f'{sensor}.saturation must be finite and > 0')
    default = config_class.default(sensor)
    known = set(setting_names(config_class, sensor))
    unknown = sorted(set(block) - known)
    if unknown:
        raise ProcessorConfigError(
            f'{sensor}.{unknown[0]} is not a parameter (known: '
            + ', '.join(sorted(known | set(_PROCESSOR_KEYS))) + ')')
    block = {name: typed_parameter(f'{sensor}.{name}', value, getattr(default, name, None))
             for name, value in block.items()}
    try:
        config = replace(default, **block)
        config.validate()
    except (TypeError, ValueError) as error:
        raise ProcessorConfigError(f'{sensor}: {error}') from None
    return settings, config


def typed_parameter(name, value, default):
    """
    Return ``value`` as a parameter of ``default``'s type; raise ProcessorConfigError.

    The node's declared parameters arrive typed; a replay's YAML or the Python API may
    not: ``enabled: "false"`` would be true, and an empty value a TypeError with no name.
    As ROS does, a whole number is taken where a real one is expected, not the reverse.
    """
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ProcessorConfigError(f'{name} must be true or false, not {value!r}')
    elif isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ProcessorConfigError(f'{name} must be a whole number, not {value!r}')
    elif isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ProcessorConfigError(f'{name} must be a number, not {value!r}')
        return float(value)
    elif isinstance(default, str) and not isinstance(value, str):
        raise ProcessorConfigError(f'{name} must be a string, not {value!r}')
    return value


def validate_parameters(params, api=None):
    """
    Check a nested parameter dict without building anything; return the sensor configs.

    Raise ProcessorConfigError with the parameter's name and the reason on the first
    unusable value.
    """
    api = api or load_calibrator_api()
    stale_timeout_s = typed_parameter('stale_timeout_s', params.get('stale_timeout_s', 2.0),
                                      0.0)
    save_min_interval_s = typed_parameter('save_min_interval_s',
                                          params.get('save_min_interval_s', 60.0), 0.0)
    if not stale_timeout_s > 0.0 or not math.isfinite(stale_timeout_s):
        raise ProcessorConfigError(f'stale_timeout_s must be > 0, not {stale_timeout_s}')
    if not save_min_interval_s >= 0.0:
        raise ProcessorConfigError(
            f'save_min_interval_s must be >= 0, not {save_min_interval_s}')
    learner_priority = params.get('learner_priority', DEFAULT_LEARNER_PRIORITY)
    if learner_priority not in LEARNER_PRIORITIES:
        raise ProcessorConfigError(f'learner_priority must be one of {LEARNER_PRIORITIES}, '
                                   f'not {learner_priority!r}')
    return {sensor: build_sensor_config(sensor, params[sensor], api)
            for sensor in SENSORS if sensor in params}


class _SensorChannel:
    """One sensor's calibrator plus what the message path reads from it."""

    def __init__(self, sensor, settings, config, calibrator):
        self.sensor = sensor
        self.settings = settings
        self.config = config
        self.calibrator = calibrator
        self.skipped = dict.fromkeys(SKIP_REASONS, 0)
        self.saturated = 0
        # Readings equal to the one before, bit for bit: a sensor slower than its topic
        # (the x-io recording's magnetometer repeats 4 of every 5 of its 100 Hz messages;
        # checked for the accelerometer and magnetometer: a gyro's reading comes with each
        # IMU message).
        self.held = 0
        self._last_raw = None
        self.skipped_reported = dict(self.skipped)
        self.saturated_reported = 0
        self.dropped_reported = 0
        self.last_accept_t = None
        self.status = None
        self.status_t = None
        self.display = deque(maxlen=_DISPLAY_SAMPLES)
        self.display_counter = 0
        self.warning = ''
        # The learner process's state, samples_seen, fits_accepted, fits_rejected.
        self.learner_counts = None
        self._cov_estimate = self._cov_key = self._cov_out = self._cov_out_bytes = None
        self._cov_out_sum = 0.0
        self._cov_out_floats = None
        self._rate_variances_of = None
        self._in_cov_key = self._in_cov_sum = None
        # None before the first message, then what its covariance was (covariance_kind).
        self.input_covariance = None
        self.invalid_covariances = self.invalid_reported = 0
        self._kind_key = self._kind = None
        self.noise_floor = WhiteNoiseFloor(MAG_BLOCK_SIZE if sensor == 'mag' else IMU_BLOCK_SIZE)
        self._noise_version = None
        self._field_scale = None
        self._apply_of = self._apply = None

    @property
    def applied(self):
        # The calibrator rebinds its estimate whole on an accept or a load (the learner
        # process's fits arrive as loads): the message path sees one estimate or the next.
        return self.calibrator.estimate

    def calibrate(self, values, cov):
        """
        Return calibrated ``(values (3,), covariance 3x3, sum of that covariance)``.

        Raw values when disabled. The sum serves the finite check and is cached with the
        covariance.
        """
        out, cov_out, cov_sum = self.calibrate_shared(values, cov, cov.tobytes())
        return out, cov_out.copy(), cov_sum

    def covariance_kind(self, cov, cov_key):
        """
        Return an input covariance's kind: 'given', 'unknown', 'invalid' or 'not provided'.

        'unknown' is all zeros, 'invalid' a negative variance, 'not provided' -1 first (the
        element has no data). Worked out once per distinct covariance (``cov_key`` is
        ``cov.tobytes()``): a driver repeats its own.
        """
        if cov_key != self._kind_key:
            self._kind_key = cov_key
            self._kind = ('not provided' if cov_key[:8] == _NOT_PROVIDED
                          else 'unknown' if cov_key == _UNKNOWN_COVARIANCE
                          else 'invalid' if _has_negative_variance(cov) else 'given')
        return self._kind

    def is_held(self, floats):
        """Return True (and count it) when ``floats`` repeat the last reading exactly."""
        if floats == self._last_raw:
            self.held += 1
            return True
        self._last_raw = floats
        return False

    def calibrate_shared(self, values, cov, cov_key, kind=None, held=False):
        """
        Return ``calibrate``'s values with the covariance shared, not copied (do not change it).

        ``cov_key`` is ``cov.tobytes()``; ``cov_out_bytes`` then holds the covariance's
        float64 bytes (what the CDR path writes). ``kind``: ``covariance_kind``'s, when
        the caller has it already. A ``held`` reading (``is_held``) is no new sample of the
        noise.
        """
        kind = kind or self.covariance_kind(cov, cov_key)
        if not self.settings.enabled or kind == 'not provided':
            # (A disabled sensor checks nothing: a negative variance passes as given.)
            self.input_covariance = 'given' if kind == 'invalid' else kind
            cov_out = np.array(cov, dtype=float)
            self._cov_out_bytes = cov_out.astype(_F8, copy=False).tobytes()
            return np.array(values, dtype=float), cov_out, self.cov_sum(cov, cov_key)
        # A driver sends the same noise covariance every time and the estimate changes at
        # most once per refit, so the propagated covariance is nearly always the last one.
        calibrator = self.calibrator
        estimate = calibrator.estimate
        if kind == 'invalid':
            self.invalid_covariances += 1
        measured = kind in MEASURED_NOISE_KINDS
        if measured and not held:
            # Only a driver without (usable) covariances needs the noise measured, and pays.
            self.noise_floor.update(values.tolist() if hasattr(values, 'tolist') else values)
        if estimate is not self._cov_estimate or cov_key != self._cov_key or (
                measured and self.noise_floor.version != self._noise_version):
            self.input_covariance = kind
            noise = self.measured_noise() if measured else None
            self._noise_version = self.noise_floor.version
            self._cov_out = calibrator.calibrated_covariance(
                cov if not measured else _noise_covariance(noise or 0.0, estimate.dim))
            if estimate.model == 'identity':
                self._add_uncalibrated_variance(self._cov_out, values)
            self._cov_out_sum = _array_sum(self._cov_out)
            self._cov_out_bytes = self._cov_out.astype(_F8, copy=False).tobytes()
            self._cov_out_floats = None
            self._cov_estimate, self._cov_key = estimate, cov_key
        # The calibrators' appliers bind the estimate's arrays once per accepted fit
        # (calibrator.apply makes one per call).
        apply_of = self._apply_of
        if apply_of is None or apply_of[0] is not calibrator or apply_of[1] is not estimate \
                or apply_of[2] is not estimate.offset or apply_of[3] is not estimate.matrix:
            make = getattr(calibrator, 'applier', None)
            self._apply = calibrator.apply if make is None else make()
            self._apply_of = (calibrator, estimate, estimate.offset, estimate.matrix)
        return self._apply(values), self._cov_out, self._cov_out_sum

    def with_rate_variance(self, rate, cov_out, cov_sum, as_array=True):
        """
        Return ``(covariance, its sum)`` of a calibrated gyro rate (floats) with the scale part.

        The calibrator's ``rate_error_variances`` times the rate go onto the diagonal of
        ``calibrate_shared``'s covariance, and ``cov_out_bytes`` follows (the covariance is
        None unless ``as_array``). Unchanged when the channel is disabled or the
        calibrator has no such figures.
        """
        calibrator = self.calibrator
        if not self.settings.enabled or self._kind == 'not provided':
            return cov_out, cov_sum
        of = self._rate_variances_of
        if of is None or of[0] is not calibrator:
            self._rate_variances_of = of = (
                calibrator, getattr(calibrator, 'rate_error_variances', None))
        if of[1] is None:
            return cov_out, cov_sum
        sx, sy, sz, coupling = of[1]()
        x, y, z = rate[0] * rate[0], rate[1] * rate[1], rate[2] * rate[2]
        total = x + y + z
        dx = sx * x + coupling * (total - x)
        dy = sy * y + coupling * (total - y)
        dz = sz * z + coupling * (total - z)
        base = self._cov_out_floats
        if base is None:
            base = self._cov_out_floats = self._cov_out.reshape(-1).tolist()
        floats = base.copy()
        floats[0] += dx
        floats[4] += dy
        floats[8] += dz
        self._cov_out_bytes = _NINE_F8.pack(*floats)
        return (np.array(floats).reshape(3, 3) if as_array else None), cov_sum + (dx + dy + dz)

    def measured_noise(self):
        """
        Return the white noise per axis (raw units) this sensor was measured to have, or None.

        The stream's own (``noise_floor``), else what the applied calibration measured (a
        gyro's rests, a fit's residual: ``measured_noise_stddev``).
        """
        noise = self.noise_floor.stddev
        return noise if noise is not None else measured_noise_stddev(self.applied)

    @property
    def cov_out_bytes(self):
        """Return the float64 bytes of the covariance the last calibrate gave."""
        return self._cov_out_bytes

    def _add_uncalibrated_variance(self, cov, values):
        # Nothing applied yet: the raw offset is as uncertain as the sensor's tolerance, so
        # that a filter downstream does not take raw values for calibrated ones.
        if self.sensor != 'mag':
            # (A configuration class without the setting, a test's stand-in: none.)
            sigma = getattr(self.config, 'uncalibrated_offset_sigma', 0.0)
            cov[np.arange(3), np.arange(3)] += sigma * sigma
            return
        # A magnetometer's hard iron may be as large as the field, whatever the chip; a 2D
        # compass (z NaN) has no z row to widen.
        dim = 2 if math.isnan(float(values[2])) else 3
        if self._field_scale is None:
            known = float(self.config.known_field)
            # (A 2D compass sees the horizontal part only, which near a pole is a few uT.)
            self._field_scale = known if known > 0.0 else max(
                float(np.linalg.norm(values[:dim])), WEAKEST_EARTH_FIELD_T if dim == 3 else 0.0)
        variance = (UNCALIBRATED_MAG_OFFSET_STDDEV_FIELDS * self._field_scale) ** 2
        cov[np.arange(dim), np.arange(dim)] += variance

    def forget_field_scale(self):
        """Take the uncalibrated field's scale afresh (after a reset or a new known_field)."""
        self._field_scale = None
        self._cov_estimate = None

    def cov_sum(self, cov, key=None):
        """Return the sum of an input covariance, cached while it repeats (finite check)."""
        if key is None:
            key = cov.tobytes()
        if key != self._in_cov_key:
            self._in_cov_sum, self._in_cov_key = _array_sum(cov), key
        return self._in_cov_sum

    def skip(self, reason):
        self.skipped[reason] += 1


class CalibrationProcessor:
    """
    Calibrate Imu and MagneticField messages and keep the calibration up to date.

    ``params`` is the node's parameters as a nested dict (see ``default_parameters``);
    missing keys take their defaults. ``calibration_file`` '' disables loading and saving.
    Raise ProcessorConfigError on unusable parameters; a missing or corrupt calibration file
    is not an error (a warning in the diagnostics, and a fresh start).
    """

    def __init__(self, params=None, background=False, api=None, load_file=True,
                 learn_batch=1, learner_side=False):
        """
        Build the calibrators, load the calibration file and start the learner if asked.

        Without the learner process, queued samples are learned every ``learn_batch``
        messages (1: after each message); larger batches make an offline replay faster and
        stay deterministic. ``learner_side`` is the learner process's own processor: it
        reports what it accepts instead of applying it to messages.
        """
        self._api = api or load_calibrator_api()
        self._learn_batch = max(1, int(learn_batch))
        params = dict(params or {})
        _refuse_unknown_keys(params)
        configs = validate_parameters({sensor: params.get(sensor) for sensor in SENSORS}
                                      | params, self._api)
        self.hardware_id = str(params.get('hardware_id', ''))
        self.calibration_file = calibration_file_path(
            params.get('calibration_file', DEFAULT_CALIBRATION_FILE), self.hardware_id)
        self.save_min_interval_s = float(params.get('save_min_interval_s', 60.0))
        self.stale_timeout_s = float(params.get('stale_timeout_s', 2.0))
        self.markers_enabled = bool((params.get('markers') or {}).get('enabled', False))
        self.learner_priority = params.get('learner_priority', DEFAULT_LEARNER_PRIORITY)
        self.file_level = 'OK'
        self.file_message = 'no calibration file configured'
        self.last_save_s = None
        self.saves = 0
        self._save_pending = False
        self._save_lock = threading.Lock()
        self._queue = deque()
        self.learning_dropped = dict.fromkeys(SENSORS, 0)
        # imu/temperature readings: used (queued for the gyro) and left out as implausible.
        self.temperatures_used = 0
        self.temperatures_skipped = 0
        self._temperatures_skipped_reported = 0
        self._temperature_t = None
        self._temperature_received = None
        self.learning_errors = 0
        self.last_learning_error = ''
        self._frozen = False
        self.frames_adopted = 0
        self._frames = {'imu': None, 'mag': None}
        self._frame_candidates = {'imu': None, 'mag': None}
        self._last_stamp = {'imu': None, 'mag': None}
        self._mag_planar = None
        self._dimension_candidate = None
        self._last_mag = None
        self._up = UpTracker()
        self._tilt = TiltTracker()
        self._leveler = TurnAxisLeveler()
        self._leveled_t = None
        self._latest_t = None
        # Bumped per sensor by whatever discards its learning (reset, load, a dimension
        # change), on both sides alike: what the learner accepted before is then ignored.
        self._epochs = dict.fromkeys(SENSORS, 0)
        self._learner_side = bool(learner_side)
        self._accepted_report = []
        self._reported_status_t = {}
        self._learner_errors_seen = 0
        self._learner_params = dict(params, calibration_file='', hardware_id=self.hardware_id)
        self._learner = None
        self._learner_started_s = None
        self._sync_token = 0
        initial = self._load_initial() if load_file else {}
        self.channels = {}
        for sensor in SENSORS:
            settings, config = configs[sensor]
            self.channels[sensor] = _SensorChannel(
                sensor, settings, config, self._new_calibrator(sensor, config, None))
            if sensor in initial:
                self._load_into(self.channels[sensor], initial[sensor])
        self._background = bool(background)
        if self._background:
            self._start_learner()

    # ----------------------------------------------------------------- message path

    def on_imu(self, msg):
        """Return the calibrated Imu for ``msg``, or None when the message is skipped."""
        result = self.calibrate_imu(
            stamp_to_seconds(msg.header.stamp), msg.header.frame_id,
            vector3_to_array(msg.linear_acceleration), vector3_to_array(msg.angular_velocity),
            covariance_to_matrix(msg.linear_acceleration_covariance),
            covariance_to_matrix(msg.angular_velocity_covariance))
        if result is None:
            return None
        accel_out, gyro_out, accel_cov_out, gyro_cov_out = result
        out = make_imu(msg.header, accel_out, gyro_out, accel_cov_out, gyro_cov_out)
        orientation = msg.orientation
        quaternion, orientation_cov = orientation_passed_through(
            np.array([orientation.x, orientation.y, orientation.z, orientation.w]),
            np.asarray(msg.orientation_covariance, dtype=float))
        if quaternion is not None:
            out.orientation = orientation
            out.orientation_covariance = msg.orientation_covariance
        return out

    @property
    def imu_frame_id(self):
        """Return the frame_id of the last accepted IMU message (None before the first)."""
        return self._frames['imu'] or None

    def calibrate_imu(self, t, frame_id, accel, gyro, accel_cov, gyro_cov):
        """
        Screen and calibrate one IMU sample given as arrays (what ``on_imu`` does).

        Return ``(accel, gyro, accel_cov, gyro_cov)`` calibrated (3,), (3,), 3x3, 3x3, or
        None when the sample is skipped (the reason is counted for the diagnostics).
        """
        result = self.calibrate_imu_shared(t, frame_id, accel, gyro, accel_cov, gyro_cov)
        if result is None:
            return None
        return result[0], result[1], result[2].copy(), result[3].copy()

    def calibrate_imu_shared(self, t, frame_id, accel, gyro, accel_cov, gyro_cov,
                             covariances=True):
        """
        Return ``calibrate_imu``'s result with the covariances shared: do not change them.

        The channels' ``cov_out_bytes`` then hold their float64 bytes (the CDR path, which
        passes ``covariances=False`` and gets None for the gyro's: it changes with the rate,
        and forming the array would cost a microsecond per message for nothing).
        """
        accel_channel, gyro_channel = self.channels['accel'], self.channels['gyro']
        # The screening runs on Python floats: numpy costs about a microsecond per call on
        # a 3-vector, and this runs for every message (the calibration itself stays numpy).
        # The finite check adds what all_finite adds; only the order within a vector
        # differs, which matters only for values that overflow a double (absurd anyway).
        accel_values, gyro_values = accel.tolist(), gyro.tolist()
        # Keys of the covariance caches, formed once for the finite check and calibrate.
        accel_cov_key, gyro_cov_key = accel_cov.tobytes(), gyro_cov.tobytes()
        # An element the driver says it does not provide (covariance[0] = -1) is passed
        # through and learnt from by nothing; its values are not screened beyond finite.
        accel_kind = accel_channel.covariance_kind(accel_cov, accel_cov_key)
        gyro_kind = gyro_channel.covariance_kind(gyro_cov, gyro_cov_key)
        accel_given, gyro_given = accel_kind != 'not provided', gyro_kind != 'not provided'
        reason = self._screen_header('imu', frame_id, t)
        if reason is None and not math.isfinite(
                _sum(accel_values) + _sum(gyro_values)
                + accel_channel.cov_sum(accel_cov, accel_cov_key)
                + gyro_channel.cov_sum(gyro_cov, gyro_cov_key)):
            reason = 'nonfinite'
        if reason is None and accel_given and not any(accel_values):
            reason = 'zero'
        if reason is None and ((accel_given and _absurd(accel_values, accel_channel))
                               or (gyro_given and _absurd(gyro_values, gyro_channel))):
            reason = 'absurd'
        if reason is not None:
            accel_channel.skip(reason)
            gyro_channel.skip(reason)
            return None
        self._accept_header('imu', frame_id, t)
        # An accelerometer slower than the IMU topic repeats its reading (the LSM303DLH at
        # its firmware's 50 Hz in a 100 Hz stream): published as ever, learnt from once.
        accel_held = accel_channel.is_held(accel_values)
        accel_out, accel_cov_out, accel_cov_sum = accel_channel.calibrate_shared(
            accel, accel_cov, accel_cov_key, accel_kind, accel_held)
        gyro_out, gyro_cov_out, gyro_cov_sum = gyro_channel.calibrate_shared(
            gyro, gyro_cov, gyro_cov_key, gyro_kind)
        gyro_out_values, accel_out_values = gyro_out.tolist(), accel_out.tolist()
        gyro_cov_out, gyro_cov_sum = gyro_channel.with_rate_variance(
            gyro_out_values, gyro_cov_out, gyro_cov_sum, covariances)
        if not math.isfinite(_sum(accel_out_values) + _sum(gyro_out_values) + accel_cov_sum
                             + gyro_cov_sum):
            accel_channel.skip('nonfinite')
            gyro_channel.skip('nonfinite')
            return None
        gyro_calibrated = gyro_channel.applied.model != 'identity'
        if accel_given and gyro_given:
            self._up.update(t, accel_values, gyro_out_values)
            if self._mag_planar is not False:
                # Until the first compass message it is not known which up the mag needs.
                self._track_tilt(t, accel_out_values, gyro_out_values,
                                 gyro_calibrated and gyro_channel.settings.enabled)
        # A held reading is no new sample: it is not counted saturated or shown again, but
        # the gyro still takes it as the accelerometer's latest.
        accel_ok = accel_given and self._learnable(accel_channel, accel_values,
                                                   new=not accel_held)
        gyro_ok = gyro_given and self._learnable(gyro_channel, gyro_values)
        # The learner process is sent lists (they pickle ten times faster than small arrays
        # and queue_portable turns them back into the same bits); inline learning takes the
        # arrays themselves.
        portable = self._background
        queued_accel, queued_gyro, queued_accel_out, queued_gyro_out = (
            (accel_values, gyro_values, accel_out_values, gyro_out_values) if portable
            else (accel, gyro, accel_out, gyro_out))
        if accel_ok and not accel_held:
            # The gyro tells the accelerometer's static detector when the board turns, and
            # once its bias is known, the leveler where up is.
            self._enqueue(('accel', t, queued_accel, queued_gyro_out, gyro_calibrated))
        if gyro_ok:
            mag_reference = None
            if self._last_mag is not None and 0.0 <= t - self._last_mag[0] \
                    <= MAG_REFERENCE_MAX_AGE_S:
                mag_reference = self._last_mag[2 if portable else 1]
            self._enqueue(('gyro', t, queued_gyro, queued_accel_out if accel_ok else None,
                           mag_reference))
        self._after_message()
        return accel_out, gyro_out, accel_cov_out, gyro_cov_out

    def on_mag(self, msg):
        """Return the calibrated MagneticField, or None when the message is skipped."""
        result = self.calibrate_mag(
            stamp_to_seconds(msg.header.stamp), msg.header.frame_id,
            vector3_to_array(msg.magnetic_field),
            covariance_to_matrix(msg.magnetic_field_covariance))
        if result is None:
            return None
        return make_magnetic_field(msg.header, result[0], result[1])

    def calibrate_mag(self, t, frame_id, field, field_cov):
        """
        Screen and calibrate one magnetometer sample given as arrays (what ``on_mag`` does).

        Return ``(field (3,), covariance 3x3)`` (a planar compass keeps z NaN, x and y are
        always finite), or None when the sample is skipped.
        """
        result = self.calibrate_mag_shared(t, frame_id, field, field_cov)
        if result is None:
            return None
        return result[0], result[1].copy()

    def calibrate_mag_shared(self, t, frame_id, field, field_cov):
        """Return ``calibrate_mag``'s result with the covariance shared: do not change it."""
        channel = self.channels['mag']
        field_values = field.tolist()
        planar = math.isnan(field_values[2])
        values = field[:2] if planar else field
        if planar:
            field_values = field_values[:2]
            # A 2D compass has no z: its covariance row says nothing, keep it out of the way.
            field_cov = field_cov.copy()
            field_cov[2, :] = field_cov[:, 2] = 0.0
        field_cov_key = field_cov.tobytes()
        kind = channel.covariance_kind(field_cov, field_cov_key)
        given = kind != 'not provided'
        reason = self._screen_header('mag', frame_id, t)
        if reason is None and not math.isfinite(_sum(field_values)
                                                + channel.cov_sum(field_cov, field_cov_key)):
            reason = 'nonfinite'
        # The dimension in use, or before the first message the loaded calibration's: one
        # glitch of z = NaN first used to set a 3D compass planar for good, dropping its
        # loaded calibration (and its block from the next save).
        expected = self._mag_planar
        if expected is None and channel.applied.model != 'identity':
            expected = channel.applied.dim == 2
        if reason is None and expected is not None and planar == expected:
            self._dimension_candidate = None  # the other dimension was a stray message
        elif reason is None and expected is not None:
            # As a new frame_id: a compass really replaced by another is taken once its
            # readings come alone, a glitch is not.
            self._dimension_candidate, taken = _candidate_after(
                self._dimension_candidate, planar, t)
            if taken:
                # Whatever the calibrator holds or learnt is of the other dimension, and so
                # are the readings still queued for it: the first of them set the new
                # calibrator's dimension, which then refused every reading after it.
                kept = [item for item in self._queue if item[0] != 'mag']
                self._queue.clear()
                self._queue.extend(kept)
                self._drop_incompatible(channel, values.size)
                self._mag_planar = planar
            else:
                reason = 'dimension_changed'
        if reason is None and given and not any(field_values):
            reason = 'zero'
        if reason is None and given and _absurd(field_values, channel):
            reason = 'absurd'
        if reason is not None:
            channel.skip(reason)
            return None
        if self._mag_planar is None:
            self._mag_planar = planar
        self._accept_header('mag', frame_id, t)
        # A held reading is published like any other, and learnt from once.
        held = channel.is_held(field_values)
        out_field, out_cov, out_cov_sum = channel.calibrate_shared(field, field_cov,
                                                                   field_cov_key, kind, held)
        out_values = out_field.tolist()
        if not math.isfinite(_sum(out_values[:values.size]) + out_cov_sum):
            channel.skip('nonfinite')
            return None
        if planar:
            out_field[2] = math.nan
        if given and not held and self._learnable(channel, field_values):
            # The up direction the accelerometer saw lets a band fit find its tilt, and a
            # planar fit take out the leakage of the board's tilt.
            up = self._tilt.up_at(t) if planar else self._up.up_at(t)
            if self._background:
                self._enqueue(('mag', t, field.tolist(), None if up is None else
                               np.asarray(up, dtype=float).tolist()))
            else:
                self._enqueue(('mag', t, field, up))
        if not planar and given:
            self._last_mag = (t, out_field, out_values)
        self._after_message()
        return out_field, out_cov

    def skip_undecodable(self, topic):
        """Count a message of ``topic`` ('imu' or 'mag') whose bytes are no such message."""
        for sensor in _SENSORS_OF_TOPIC[topic]:
            self.channels[sensor].skip('undecodable')

    def _track_tilt(self, t, accel, gyro, gyro_calibrated):
        """Feed the tilt tracker (2D compass), only with a bias-corrected gyro."""
        if gyro_calibrated:
            self._tilt.update(t, accel, gyro)
        elif self._tilt.started:
            # Carried along a raw gyro (3 deg/s of bias on the ENC-03R) the tilt drifts by
            # bias x time constant: no up is better than that one.
            self._tilt.reset()

    def _screen_header(self, topic, frame_id, t):
        if not math.isfinite(t):
            return 'nonfinite'
        frame = self._frames[topic]
        if frame is not None and frame_id != frame:
            if not self._adopt_frame(topic, frame_id, t):
                return 'frame_changed'
        elif self._frame_candidates[topic] is not None:
            self._frame_candidates[topic] = None  # the old frame again: a stray message
        last = self._last_stamp[topic]
        if last is not None:
            if t == last:
                return 'stamp_repeated'
            if last - TIME_JUMP_BACK_S <= t < last:
                return 'stamp_backwards'
        return None

    def _adopt_frame(self, topic, frame_id, t):
        """
        Return True when ``frame_id`` has been the topic's only frame for FRAME_ADOPT_S.

        A driver's frame_id may be renamed at run time: the same sensor under a new name.
        Two sensors mixed on one topic never give one frame alone that long, so their
        messages stay refused. The windows restart (the calibration is kept), in case it is
        another sensor after all: the next fits then come from its samples alone.
        """
        self._frame_candidates[topic], taken = _candidate_after(
            self._frame_candidates[topic], frame_id, t)
        if not taken:
            return False
        self._frames[topic] = frame_id
        self.frames_adopted += 1
        self._restart_windows()
        return True

    def _accept_header(self, topic, frame_id, t):
        last = self._last_stamp[topic]
        if last is not None and t < last:
            self._restart_windows(topic, t - last)
        self._frames[topic] = frame_id
        self._last_stamp[topic] = t
        self._latest_t = t

    def _learnable(self, channel, values, new=True):
        # ``values`` is a list of Python floats (see calibrate_imu); ``new``: not held.
        if not channel.settings.enabled:
            return False
        if max(map(abs, values)) >= channel.settings.saturation:
            if new:
                channel.saturated += 1
            return False
        if self.markers_enabled and new:
            channel.display_counter += 1
            if channel.display_counter % _DISPLAY_DECIMATION[channel.sensor] == 0:
                channel.display.append(np.array(values, dtype=float))
        return True

    def add_temperature(self, t, celsius):
        """
        Take the board temperature (deg C) of an imu/temperature message stamped ``t`` (s).

        The gyro's rests are tied to it (``gyro.bias_per_kelvin``). A value that is not a
        finite board temperature within ``BOARD_TEMPERATURE_RANGE_C``, or that jumps from
        the reading before by more than a board can warm or cool, is counted in the gyro's
        status and left out; return True when it was used. A gyro that is disabled or has
        ``bias_per_kelvin`` 0 takes no reading, good or bad.
        """
        channel = self.channels['gyro']
        # (A calibrator without add_temperature, as a test's stand-in, does without.)
        calibrator = channel.calibrator
        if not (channel.settings.enabled and hasattr(calibrator, 'add_temperature')
                and getattr(calibrator.config, 'bias_per_kelvin', 0.0) > 0.0):
            # A gyro that does not follow the temperature has no use for the readings, and
            # its status no reason to warn about a bad one.
            return False
        low, high = BOARD_TEMPERATURE_RANGE_C
        if isinstance(celsius, bool) or not (isinstance(celsius, (int, float))
                                             and low <= celsius <= high and math.isfinite(t)):
            self.temperatures_skipped += 1
            return False
        # Against the reading before, used or not: after a glitch the next good reading is
        # taken again, and a lasting change is taken from its second reading.
        before, self._temperature_received = self._temperature_received, (t, celsius)
        if before is not None and abs(celsius - before[1]) > (
                TEMPERATURE_JUMP_K + TEMPERATURE_RATE_K_PER_S * abs(t - before[0])):
            self.temperatures_skipped += 1
            return False
        if self._frozen:
            return False
        last = self._temperature_t
        if last is not None and 0.0 <= t - last < TEMPERATURE_PERIOD_S:
            return False
        self._temperature_t = t
        self.temperatures_used += 1
        self._enqueue(('temperature', float(t), float(celsius)))
        self._after_message()
        return True

    def _enqueue(self, item):
        # Under overload the background learner falls behind; learning from fewer samples
        # is fine, unbounded memory is not, so the oldest waiting samples give way.
        if len(self._queue) >= MAX_QUEUED_SAMPLES:
            dropped = self._queue.popleft()
            if dropped[0] in self.learning_dropped:
                self.learning_dropped[dropped[0]] += 1
        self._queue.append(item)

    def _after_message(self):
        if not self._background:
            if len(self._queue) >= self._learn_batch:
                self._drain()
        elif len(self._queue) >= LEARNER_SEND_FROM_MESSAGE_PATH:
            self.exchange_with_learner()

    # ----------------------------------------------------------------- learning

    def _drain(self):
        if self._background:
            # The learner process learns; the calibrators here only apply what it accepts.
            return
        latest = {}
        # Band fits map their stored up samples with the accelerometer calibration of now.
        self.channels['mag'].calibrator.gravity_calibration = self.channels['accel'].applied
        # Only what is queued now: a learner slower than the input would otherwise never
        # leave this loop, and never refit.
        # Bound once: nothing in this loop replaces a calibrator (only commands do).
        queue, leveler_update = self._queue, self._leveler.update
        accel_add, gyro_add, mag_add = (self.channels[sensor].calibrator.add_sample
                                        for sensor in ('accel', 'gyro', 'mag'))
        mag_calibrator = self.channels['mag'].calibrator
        for _ in range(len(queue)):
            item = queue.popleft()
            sensor, t = item[0], item[1]
            if sensor == 'gyro':
                # A field that a magnet or steel bends does not turn with the body only: the
                # gyro learns nothing from it (on the magnetic-disturbance bag its bias went
                # 0.006 rad/s off, 4 of its 1-sigma, from the magnet's passes).
                gyro_add(t, item[2], accel_calibrated=item[3],
                         mag_calibrated=None if mag_calibrator.disturbed_now else item[4])
            elif sensor == 'accel':
                accel_add(t, item[2], gyro=item[3])
                if item[4]:
                    leveler_update(t, item[2], item[3])
            elif sensor == 'mag':
                mag_add(t, item[2], up=item[3])
            else:
                self.channels['gyro'].calibrator.add_temperature(item[2])
                continue
            latest[sensor] = t
        if 'accel' in latest:
            self._apply_leveling(latest['accel'])
        for sensor, t in latest.items():
            channel = self.channels[sensor]
            if channel.calibrator.update(t):
                self._publish_accepted(channel, t)
            if self._learner_side and (
                    channel.status_t is None or t - channel.status_t >= _STATUS_REFRESH_S
                    or t < channel.status_t):
                channel.status = channel.calibrator.status(t)
                channel.status_t = t

    def _apply_leveling(self, t):
        """Apply the turn-axis levelling while the accelerometer has no fit of its own."""
        if self._frozen or (self._leveled_t is not None
                            and 0.0 <= t - self._leveled_t < LEVELING_PERIOD_S):
            return
        self._leveled_t = t
        channel = self.channels['accel']
        applied = channel.applied
        if applied.model != 'identity' and not applied.extra.get('turn_axis'):
            return
        estimate = self._leveler.estimate()
        if estimate is None:
            return
        channel.calibrator.load(estimate)
        self._publish_accepted(channel, t)

    def _publish_accepted(self, channel, t):
        estimate = channel.calibrator.estimate
        if self._learner_side:
            self._accepted_report.append(
                (channel.sensor, estimate, t, self._epochs[channel.sensor]))
        if estimate.accepted and estimate.model != 'identity':
            channel.last_accept_t = t
            self._save_pending = True
            # A loaded calibration refused or dropped: learnt afresh now, nothing to warn of.
            channel.warning = ''

    def drain_guarded(self):
        """Learn from every queued sample; an estimator bug is counted, never raised."""
        try:
            self._drain()
        except Exception as error:  # noqa: B902 - the learner must outlive a bug
            # A dead learner would silently stop all learning; the calibration in use stays
            # applied, the error is counted and shown in the diagnostics.
            self.learning_errors += 1
            self.last_learning_error = f'{type(error).__name__}: {error}'

    def flush(self, timeout_s=LEARNER_SYNC_TIMEOUT_S):
        """
        Learn from every queued sample now; with the learner process, wait for it.

        Return True when all of it was learned (False: the learner process did not answer
        within ``timeout_s`` or is being started again).
        """
        if self._background:
            return self._sync_learner(timeout_s)
        self._drain()
        return True

    def close(self):
        """Stop the learner process (if any) after it has learned what is queued."""
        if not self._background:
            self.drain_guarded()
            return
        if self._learner is not None:
            self._sync_learner(CLOSE_SYNC_TIMEOUT_S)
        self._background = False
        learner, self._learner = self._learner, None
        if learner is not None:
            for message in learner.stop():
                self._take_learner_message(message)
        # Left only if the learner died: the calibrators here apply, they do not learn.
        self._queue.clear()

    # ----------------------------------------------------------------- learner process

    def _start_learner(self):
        self._learner_started_s = time.monotonic()
        estimates = {sensor: channel.applied for sensor, channel in self.channels.items()
                     if channel.applied.model != 'identity' and channel.applied.accepted}
        try:
            self._learner = LearnerProcess(('init', self._learner_params, self._api, estimates,
                                            self._frozen, dict(self._epochs)),
                                           self.learner_priority)
        except OSError as error:
            self._learner = None
            self.learning_errors += 1
            self.last_learning_error = f'learner process not started: {error}'

    def exchange_with_learner(self):
        """
        Apply what the learner process sent; send it what is queued, as far as it can take.

        The node calls it every 10 ms right after a message went out, so that pickling and
        the socket delay no message; without the learner process it does nothing.
        """
        learner = self._learner
        if learner is None:
            if self._background and time.monotonic() - self._learner_started_s \
                    >= LEARNER_RESTART_INTERVAL_S:
                self._start_learner()
            return
        for message in learner.receive():
            self._take_learner_message(message)
        if not learner.alive():
            self._learner_died()
        else:
            self._send_queued()

    def _send_queued(self):
        """Send queued samples while the in-flight bound allows; False if the learner died."""
        learner = self._learner
        while self._queue and learner.can_take_batch():
            if not learner.send_batch(self._take_portable_batch()):
                self._learner_died()
                return False
        return True

    def _take_portable_batch(self):
        queue = self._queue
        return [queue.popleft() for _ in range(min(LEARNER_BATCH, len(queue)))]

    def queue_portable(self, items):
        """Queue samples the node's processor sent, vectors as lists (learner side)."""
        self._queue.extend(tuple(np.array(value, dtype=float) if type(value) is list
                                 else value for value in item) for item in items)

    def _tell_learner(self, kind, *args):
        # Samples queued before a command are learned before it, as inline, as far as the
        # in-flight bound lets them go now (a learner far behind learns the rest after it).
        if self._learner is None or not self._send_queued():
            return
        if not self._learner.send((kind,) + args):
            self._learner_died()

    def learner_command(self, kind, *args):
        """Run one command the node's processor forwarded (the learner process's side)."""
        commands = {'reset': self.reset, 'freeze': self.freeze, 'reconfigure': self.reconfigure,
                    'load': self.load, 'restart_windows': self._restart_windows,
                    'drop_incompatible': lambda dim: self._drop_incompatible(
                        self.channels['mag'], dim)}
        try:
            commands[kind](*args)
        except Exception as error:  # noqa: B902 - a bad command must not end the learner
            self.learning_errors += 1
            self.last_learning_error = f'{kind}: {type(error).__name__}: {error}'

    def start_learning(self, estimates, frozen, epochs):
        """Take over the node's calibration, freeze state and epochs (learner side)."""
        for sensor, estimate in estimates.items():
            self._load_into(self.channels[sensor], estimate)
        self.freeze(frozen)
        self._epochs = dict(epochs)

    def take_learner_report(self):
        """
        Return ``(accepted, statuses, errors)`` since the last report (learner side).

        ``accepted``: ``(sensor, estimate, t, epoch)`` per accept; ``statuses``: per sensor
        whose status was refreshed, ``(status, counts, epoch)``; ``errors``: the count so
        far and the last message.
        """
        accepted, self._accepted_report = self._accepted_report, []
        statuses = {}
        for sensor, channel in self.channels.items():
            if channel.status is not None and channel.status_t is not None \
                    and channel.status_t != self._reported_status_t.get(sensor):
                self._reported_status_t[sensor] = channel.status_t
                statuses[sensor] = (channel.status, _calibrator_counts(channel.calibrator),
                                    self._epochs[sensor])
        return accepted, statuses, (self.learning_errors, self.last_learning_error)

    def _take_learner_message(self, message):
        if message[0] != 'results':
            return
        _, _, accepted, statuses, (errors, last_error) = message
        for sensor, estimate, t, epoch in accepted:
            if epoch != self._epochs[sensor]:
                continue
            channel = self.channels[sensor]
            try:
                channel.calibrator.load(estimate)
            except ValueError as error:
                self.learning_errors += 1
                self.last_learning_error = f'accepted {sensor} fit not applicable: {error}'
                continue
            self._publish_accepted(channel, t)
        for sensor, (status, counts, epoch) in statuses.items():
            if epoch == self._epochs[sensor]:
                self.channels[sensor].status = status
                self.channels[sensor].learner_counts = counts
        if errors > self._learner_errors_seen:
            self.learning_errors += errors - self._learner_errors_seen
            self.last_learning_error = last_error
        self._learner_errors_seen = errors

    def _learner_died(self):
        learner, self._learner = self._learner, None
        code = learner.exit_code
        learner.kill()
        self._learner_errors_seen = 0
        self.learning_errors += 1
        self.last_learning_error = (f'learner process ended (exit code {code}); started '
                                    f'again within {LEARNER_RESTART_INTERVAL_S:.0f} s')

    def _sync_learner(self, timeout_s=LEARNER_SYNC_TIMEOUT_S):
        """Send everything queued and wait until the learner has learned it."""
        self.exchange_with_learner()
        learner = self._learner
        if learner is None:
            return False
        deadline = time.monotonic() + timeout_s
        token = None
        while time.monotonic() < deadline:
            if not self._send_queued():
                return False
            if token is None and not self._queue:
                self._sync_token += 1
                token = self._sync_token
                if not learner.send(('sync', token)):
                    self._learner_died()
                    return False
            synced = False
            for message in learner.receive(timeout=0.05):
                synced = synced or message == ('synced', token)
                self._take_learner_message(message)
            if synced:
                return True
            if timeout_s <= 0.0:
                break
            if not learner.alive():
                self._learner_died()
                return False
        return False

    def _bump_epochs(self, sensors):
        for sensor in sensors:
            self._epochs[sensor] += 1

    def reconfigure(self, params):
        """
        Apply changed parameters (same nested dict as the constructor's, partial is fine).

        A sensor whose block changed gets a new calibrator with the new configuration that
        starts from the calibration applied now. Raise ProcessorConfigError and change
        nothing when any value is unusable.
        """
        _refuse_unknown_keys(params)
        stale_timeout_s = typed_parameter('stale_timeout_s',
                                          params.get('stale_timeout_s', self.stale_timeout_s),
                                          0.0)
        save_min_interval_s = typed_parameter('save_min_interval_s', params.get(
            'save_min_interval_s', self.save_min_interval_s), 0.0)
        # A partial sensor block changes what it names; the sensor's other settings stay as
        # they are (built from the block alone, they went back to their defaults).
        merged = merged_parameters(self._learner_params, params)
        rebuilt = validate_parameters(
            {sensor: merged.get(sensor) for sensor in SENSORS if sensor in params}
            | {'stale_timeout_s': stale_timeout_s, 'save_min_interval_s': save_min_interval_s,
               'learner_priority': merged.get('learner_priority', DEFAULT_LEARNER_PRIORITY)},
            self._api)
        self._learner_params = merged
        self._tell_learner('reconfigure', params)
        self.stale_timeout_s = stale_timeout_s
        self.save_min_interval_s = save_min_interval_s
        if 'calibration_file' in params:
            self.calibration_file = calibration_file_path(params['calibration_file'],
                                                          self.hardware_id)
        if 'markers' in params:
            self.markers_enabled = bool((params['markers'] or {}).get('enabled', False))
        for sensor, (settings, config) in rebuilt.items():
            channel = self.channels[sensor]
            if settings == channel.settings and config == channel.config:
                continue
            self._drain()
            kept = channel.applied if channel.applied.model != 'identity' else None
            channel.settings, channel.config = settings, config
            channel.forget_field_scale()
            channel.calibrator = self._new_calibrator(sensor, config, kept)
            if self._frozen:
                channel.calibrator.freeze(True)
            channel.status = None
            # A fit the learner accepted under the old settings, still on its way back, must
            # not be applied under the new ones (the learner runs this too: both bump).
            self._bump_epochs([sensor])

    # ----------------------------------------------------------------- commands

    def reset(self):
        """Forget every learned calibration and window; identity is applied until a new fit."""
        self._queue.clear()
        for channel in self.channels.values():
            channel.calibrator.reset()
            if self._frozen:
                channel.calibrator.freeze(True)
            channel.last_accept_t = None
            channel.status = None
            channel.warning = ''
            channel.forget_field_scale()
            # The learner's figures of before the reset would show until its next status.
            channel.learner_counts = None
            channel.display.clear()
        self._frames = {'imu': None, 'mag': None}
        self._frame_candidates = {'imu': None, 'mag': None}
        self._last_stamp = {'imu': None, 'mag': None}
        self._mag_planar = None
        self._dimension_candidate = None
        self._last_mag = None
        self._forget_gravity()
        self._save_pending = False
        self._bump_epochs(SENSORS)
        self._tell_learner('reset')
        frozen = ('; still frozen: raw values pass through and nothing is learnt until '
                  '~/freeze false') if self._frozen else ''
        return ('calibration reset to identity; the file keeps the last saved one until a '
                f'new fit is saved{frozen}')

    def freeze(self, frozen):
        """Stop (True) or resume (False) adapting; the accepted calibration stays applied."""
        self._frozen = bool(frozen)
        for channel in self.channels.values():
            channel.calibrator.freeze(self._frozen)
            channel.status = None
        self._tell_learner('freeze', self._frozen)
        return 'frozen: adapting stopped, calibration kept' if frozen else 'adapting again'

    @property
    def frozen(self):
        """Return True while adapting is stopped."""
        return self._frozen

    def estimates(self):
        """Return ``{sensor: CalibrationEstimate}`` currently applied."""
        return {sensor: channel.applied for sensor, channel in self.channels.items()}

    def load(self, estimates):
        """Apply ``{sensor: CalibrationEstimate}`` (e.g. read from a file) to the calibrators."""
        for sensor, estimate in estimates.items():
            self._load_into(self.channels[sensor], estimate)
        self._bump_epochs(estimates)
        self._tell_learner('load', estimates)

    def save(self, path=None):
        """
        Write the applied calibrations (those learned or loaded) to the calibration file.

        Return ``(ok, message)``; never raise on an I/O problem (it is reported instead).
        """
        path = path or self.calibration_file
        if not path:
            return False, 'no calibration_file configured'
        estimates = {sensor: channel.applied for sensor, channel in self.channels.items()
                     if channel.applied.model != 'identity' and channel.applied.accepted}
        if not estimates:
            return False, 'nothing calibrated yet; file left as it is'
        metadata = {'frame_id': self._frames['imu'] or self._frames['mag'] or '',
                    'hardware_id': self.hardware_id}
        with self._save_lock:
            try:
                written = save_calibration(path, estimates, metadata)
            except CalibrationFileError as error:
                self.file_level, self.file_message = 'ERROR', f'save failed: {error}'
                return False, self.file_message
            self.saves += 1
            self._save_pending = False
            self.file_level = 'OK'
            self.file_message = f'saved {", ".join(sorted(estimates))} to {written}'
        return True, self.file_message

    def maybe_save(self, now_s):
        """Save if a fit was accepted since the last save and the rate limit allows it."""
        if not self._save_pending or not self.calibration_file:
            return None
        if self.last_save_s is not None and 0.0 <= now_s - self.last_save_s \
                < self.save_min_interval_s:
            return None
        self.last_save_s = now_s
        return self.save()

    # ----------------------------------------------------------------- status

    def diagnostics(self, now_s, receive_times, stamp=None):
        """
        Return a DiagnosticArray: one status per sensor plus one for the calibration file.

        ``receive_times`` maps a sensor (or 'imu' for accel and gyro) to when its last
        message arrived, on the same clock as ``now_s``; None means never. A sensor silent
        for longer than ``stale_timeout_s`` is STALE.
        """
        array = DiagnosticArray()
        if stamp is not None:
            array.header.stamp = stamp
        array.status = diagnostic_status_messages(self.diagnostic_statuses(now_s, receive_times))
        return array

    def diagnostic_statuses(self, now_s, receive_times):
        """
        Return the statuses of ``diagnostics`` as plain tuples, without message objects.

        Each is ``(level, name, message, hardware_id, [(key, value), ...])`` with the level
        a DiagnosticStatus byte and every other item a str; replay encodes these directly.
        """
        if self._background:
            self.exchange_with_learner()
        statuses = []
        for sensor, channel in self.channels.items():
            received = receive_times.get(sensor, receive_times.get(
                'mag' if sensor == 'mag' else 'imu'))
            statuses.append(self._sensor_status(channel, now_s, received))
        statuses.append((LEVELS[self.file_level], 'calib3d: calibration file',
                         self.file_message, self.hardware_id,
                         [('path', str(self.calibration_file)), ('saves', str(self.saves)),
                          ('save_pending', str(self._save_pending).lower())]))
        return statuses

    def _sensor_status(self, channel, now_s, received):
        calibrator = channel.calibrator
        if not self._background and self._latest_t is not None:
            channel.status = calibrator.status(self._latest_t)
        counts = self.learning_counts(channel.sensor)
        report = channel.status
        level = report.level if report is not None else 'OK'
        message = report.message if report is not None else 'waiting for data'
        values = dict(report.values) if report is not None else {}
        state = counts['state'] if report is None else values.get('state', counts['state'])
        if not channel.settings.enabled:
            level, message, state = 'OK', 'disabled: raw values passed through', 'disabled'
        if channel.warning:
            level = _worse(level, 'WARN')
            message = f'{message}; {channel.warning}'
        if received is None:
            level, message = 'STALE', 'stale: no data received yet'
        elif now_s - received > self.stale_timeout_s:
            level = 'STALE'
            message = f'stale: no data for {now_s - received:.1f} s'
        skipped_now = {k: v - channel.skipped_reported[k] for k, v in channel.skipped.items()
                       if v != channel.skipped_reported[k]}
        saturated_now = channel.saturated - channel.saturated_reported
        channel.skipped_reported = dict(channel.skipped)
        channel.saturated_reported = channel.saturated
        if skipped_now and level != 'STALE':
            level = _worse(level, 'WARN')
            message += '; skipped bad input: ' + ', '.join(
                f'{count} {reason.replace("_", " ")}' for reason, count in
                sorted(skipped_now.items()))
        if saturated_now and level != 'STALE':
            level = _worse(level, 'WARN')
            message += f'; {saturated_now} saturated samples not used for learning'
        invalid_now = channel.invalid_covariances - channel.invalid_reported
        channel.invalid_reported = channel.invalid_covariances
        if invalid_now and level != 'STALE':
            level = _worse(level, 'WARN')
            message += (f'; {invalid_now} input covariances with a negative variance: the '
                        'measured noise used in their place')
        dropped_now = self.learning_dropped[channel.sensor] - channel.dropped_reported
        channel.dropped_reported = self.learning_dropped[channel.sensor]
        if dropped_now and level != 'STALE':
            # Not a fault of the data, and what is applied stays right: no level change.
            # Only the node's learner process has a priority a user could change.
            why = (f'CPU busy; learner_priority is {self.learner_priority}'
                   if self._background else 'learning slower than the input')
            message += f'; learning behind: {dropped_now} samples left out ({why})'
        if channel.sensor == 'gyro':
            skipped_temperatures = self.temperatures_skipped - self._temperatures_skipped_reported
            self._temperatures_skipped_reported = self.temperatures_skipped
            if skipped_temperatures and level != 'STALE':
                level = _worse(level, 'WARN')
                message += (f'; {skipped_temperatures} board temperatures left out (not '
                            f'finite, outside {BOARD_TEMPERATURE_RANGE_C[0]:g}..'
                            f'{BOARD_TEMPERATURE_RANGE_C[1]:g} C, or a jump)')
            values['temperatures_used'] = str(self.temperatures_used)
            values['temperatures_skipped'] = str(self.temperatures_skipped)
        applied = channel.applied
        # The calibrator's own numbers (in its display unit) win; these fill what it lacks.
        for key, value in {
            'state': state,
            'model': applied.model,
            'offset': format_values(applied.offset),
            'matrix': format_values(applied.matrix),
            'field': format_values(applied.field),
            'rms_residual': format_values(applied.rms_residual),
            'coverage': format_values(applied.coverage),
            'offset_stddev': format_values(applied.offset_stddev),
            'samples': str(counts['samples_seen']),
            'time_since_accept': 'never' if self._latest_t is None else time_since_text(
                channel.last_accept_t, self._latest_t),
            'fits_accepted': str(counts['fits_accepted']),
            'fits_rejected': str(counts['fits_rejected']),
        }.items():
            values.setdefault(key, value)
        values['state'] = state
        values['input_covariance'] = _input_covariance_text(channel)
        values['samples_saturated'] = str(channel.saturated)
        if channel.sensor != 'gyro':
            values['samples_held'] = str(channel.held)
        values['invalid_covariances'] = str(channel.invalid_covariances)
        values['frame_id'] = self._frames['mag' if channel.sensor == 'mag' else 'imu'] or ''
        values['frames_adopted'] = str(self.frames_adopted)
        values['learning_dropped'] = str(self.learning_dropped[channel.sensor])
        if self.learning_errors:
            values['learning_errors'] = f'{self.learning_errors} ({self.last_learning_error})'
        for reason, count in channel.skipped.items():
            values['skipped_' + reason] = str(count)
        return (LEVELS[level], f'calib3d: {channel.sensor}', message, self.hardware_id,
                [(str(k), str(v)) for k, v in values.items()])

    def learning_counts(self, sensor):
        """
        Return the learner's state, samples_seen, fits_accepted and fits_rejected of a sensor.

        From the learner process's last status with ``background`` (also after ``close``);
        until its first, the applying calibrator's (a loaded calibration says converged,
        frozen says frozen).
        """
        channel = self.channels[sensor]
        if channel.learner_counts is not None:
            counts = dict(channel.learner_counts)
            if self._frozen:
                counts['state'] = 'frozen'
            return counts
        return _calibrator_counts(channel.calibrator)

    def display_samples(self, sensor):
        """Return recent raw samples (N, dim) kept for the RViz view (empty if disabled)."""
        samples = list(self.channels[sensor].display)
        if not samples:
            return np.zeros((0, 3))
        return np.vstack(samples)

    # ----------------------------------------------------------------- helpers

    def _new_calibrator(self, sensor, config, initial):
        _, online_class, gyro_class = self._api
        calibrator_class = gyro_class if sensor == 'gyro' else online_class
        return calibrator_class(config, initial)

    def _load_initial(self):
        if not self.calibration_file:
            return {}
        path = Path(self.calibration_file).expanduser()
        try:
            estimates, metadata = load_calibration_and_metadata(path)
        except CalibrationFileError as error:
            missing = not path.exists()
            self.file_level = 'OK' if missing else 'WARN'
            self.file_message = (f'no calibration file yet at {path}; starting fresh'
                                 if missing else f'{error}; starting fresh')
            return {}
        self.file_message = f'loaded {", ".join(sorted(estimates)) or "nothing"} from {path}'
        saved_by = str(metadata.get('hardware_id', ''))
        if saved_by and self.hardware_id and (normal_namespace(saved_by)
                                              != normal_namespace(self.hardware_id)):
            # Another board's calibration, loaded without a word, was overwritten by the
            # last of the two to save.
            self.file_level = 'WARN'
            self.file_message += (f', saved by the board in {saved_by} (this node: '
                                  f'{self.hardware_id}): give each board its own file')
        return estimates

    def _load_into(self, channel, estimate):
        channel.warning = ''
        try:
            channel.calibrator.load(estimate)
        except ValueError as error:
            channel.warning = f'loaded calibration refused: {error}'
            self.file_level = 'WARN'
            return
        # Part of a calibration that could not be used: the file's status says so until the
        # next save writes a whole one.
        note = getattr(channel.calibrator, 'load_note', '')
        if note:
            self.file_level = 'WARN'
            self.file_message += f'; {channel.sensor}: {note}'
        if self._frozen:
            channel.calibrator.freeze(True)
        channel.status = None

    def _drop_incompatible(self, channel, dim):
        if channel.applied.model != 'identity':
            kind = 'planar' if dim == 2 else '3D'
            channel.warning = (f'loaded {channel.applied.dim}D calibration does not fit '
                               f'the {kind} input; learning afresh')
        channel.calibrator = self._new_calibrator(channel.sensor, channel.config, None)
        if self._frozen:
            channel.calibrator.freeze(True)
        self._bump_epochs([channel.sensor])
        self._tell_learner('drop_incompatible', dim)

    def _restart_windows(self, topic=None, jump_s=0.0):
        """Restart the calibrators' windows, keeping what they apply (``topic`` jumped)."""
        # Samples of the old time base would make the new refit schedule meaningless.
        self._queue.clear()
        for channel in self.channels.values():
            kept = channel.applied
            # The accepted fit is as old as it was, in the new time base of its topic (a
            # restarted calibrator said 'never' for a fit of a second before).
            shift = jump_s if channel.sensor in _SENSORS_OF_TOPIC.get(topic, ()) else 0.0
            channel.last_accept_t = accept_time_moved_back(channel.last_accept_t, shift)
            accepted_t = accept_time_moved_back(
                getattr(channel.calibrator, 'last_accept_t', None), shift)
            channel.calibrator.reset()
            if kept.model != 'identity':
                channel.calibrator.load(kept)
                if accepted_t is not None:
                    channel.calibrator.last_accept_t = accepted_t
            if self._frozen:
                channel.calibrator.freeze(True)
            channel.status = None
        self._last_mag = None
        self._forget_gravity()
        # Not an epoch: both sides keep the accepted calibrations, the learner's latest too.
        self._tell_learner('restart_windows', topic, jump_s)

    def _forget_gravity(self):
        # The up trackers and the levelling average samples of one time base and session.
        self._up.reset()
        self._tilt.reset()
        self._leveler.reset()
        self._leveled_t = None


def _calibrator_counts(calibrator):
    return {'state': calibrator.state,
            'samples_seen': getattr(calibrator, 'samples_seen', 0),
            'fits_accepted': getattr(calibrator, 'fits_accepted', 0),
            'fits_rejected': getattr(calibrator, 'fits_rejected', 0)}


def orientation_passed_through(quaternion, covariance):
    """
    Return ``(quaternion, covariance)`` of an input orientation worth passing on, else None.

    The raw topic normally carries none (``covariance[0] = -1``); one given by the chip is
    kept when it is finite and not all zeros.
    """
    if covariance[0] == -1.0 or not quaternion.any() or \
            not all_finite(quaternion, covariance):
        return None, None
    return quaternion, covariance


def all_finite(*arrays):
    """Return True when every value of the arrays is finite (one reduction per array)."""
    # A sum is NaN or infinite as soon as one term is; values so large that the sum
    # overflows are refused too, which is right for anything a sensor can measure.
    return math.isfinite(sum(_array_sum(a) for a in arrays))


def _input_covariance_text(channel):
    """Say what noise the published covariance holds when the input gives none."""
    if channel.input_covariance in (None, 'given'):
        return channel.input_covariance or 'none received yet'
    if channel.input_covariance == 'not provided':
        return 'not provided (covariance[0] = -1): values passed through as they came'
    why = ('unknown (all zeros)' if channel.input_covariance == 'unknown'
           else 'invalid (a negative variance)')
    if not channel.settings.enabled:
        return f'{why}: passed through as it came (disabled)'
    noise = channel.measured_noise()
    if noise is None:
        return (f'{why}: no noise measured yet, the output covariance holds the '
                "calibration's part only")
    config = channel.calibrator.config
    return (f'{why}: the measured noise, 1-sigma '
            f'{format_values(noise * config.display_scale)} {config.display_unit} per axis')


def _has_negative_variance(cov):
    return float(np.min(np.diagonal(np.reshape(cov, (3, 3))))) < 0.0


def _noise_covariance(stddev, dim):
    """Return the 3x3 raw covariance of white noise ``stddev`` on the ``dim`` axes a fit has."""
    covariance = np.zeros((3, 3))
    covariance[range(dim), range(dim)] = stddev * stddev
    return covariance


def _array_sum(array):
    return float(np.add.reduce(array, axis=None))


def _sum(values):
    # Python floats added in order (sum() may compensate on newer Pythons; any finite
    # check works either way, this one stays the same everywhere).
    total = 0.0
    for value in values:
        total += value
    return total


def _candidate_after(candidate, value, t):
    """
    Return ``(candidate, taken)`` after a reading of ``value`` other than the one in use.

    ``candidate`` is ``(value, first_t, count)`` of the readings of another value so far, or
    None. The value is taken once it has come alone for FRAME_ADOPT_S and
    FRAME_ADOPT_MESSAGES readings (a frame_id renamed, a compass replaced); another value,
    or a stamp before the first, starts the count again.
    """
    if candidate is None or candidate[0] != value or not t >= candidate[1]:
        return (value, t, 1), False
    first_t, count = candidate[1], candidate[2] + 1
    if t - first_t < FRAME_ADOPT_S or count < FRAME_ADOPT_MESSAGES:
        return (value, first_t, count), False
    return None, True


def _absurd(values, channel):
    # ``values`` is a list of Python floats.
    return max(map(abs, values)) > ABSURD_FACTOR * channel.settings.saturation


def _worse(level, other):
    order = ('OK', 'WARN', 'ERROR', 'STALE')
    return level if order.index(level) >= order.index(other) else other
