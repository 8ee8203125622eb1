"""
CalibrationProcessor without DDS: bad input, planar input, stale, persistence, commands.

The calibrators are replaced by a small fake with the estimator's interface (an algebraic
axis-aligned ellipsoid fit), so these tests pin the processor's own behaviour.
"""
from collections import deque
from dataclasses import dataclass
import math

from calib3d_ros.estimation.calibration_model import CalibrationEstimate
from calib3d_ros.ros.calibration_processor import (
    CalibrationProcessor, ProcessorConfigError, SKIP_REASONS)
from calib3d_ros.storage.calibration_file import load_calibration, save_calibration
from conftest import flush_learner
from diagnostic_msgs.msg import DiagnosticStatus
import numpy as np
import pytest
from test_node_stream import (
    default_truth, direction_error_deg, imu_message, mag_message, make_stream,
    messages)


@dataclass
class FakeConfig:
    """The estimator's configuration fields the processor passes through."""

    sensor: str
    model: str = 'auto'
    window_size: int = 300
    refit_period_s: float = 2.0
    known_field: float = 0.0
    min_samples: int = 100
    min_coverage: float = 0.0
    max_rms_residual: float = 0.05
    disturbance_tolerance: float = 0.2

    @classmethod
    def default(cls, sensor):
        """Return the defaults of one sensor."""
        return cls(sensor=sensor, known_field=9.80665 if sensor == 'accel' else 0.0)

    def validate(self):
        """Raise ValueError on an unusable value."""
        if self.window_size < 10:
            raise ValueError('window_size must be >= 10')
        if self.refit_period_s <= 0.0:
            raise ValueError('refit_period_s must be > 0')


@dataclass
class FakeStatus:
    """The estimator's status report."""

    level: str
    message: str
    values: dict


class FakeCalibrator:
    """Window + axis-aligned ellipsoid fit every refit period; gyro: mean of the window."""

    # It tracks no disturbance (OnlineCalibrator.disturbed_now).
    disturbed_now = False

    def __init__(self, config, initial=None):
        """Start empty, or from ``initial``."""
        self.config = config
        self.reset()
        if initial is not None:
            self.load(initial)

    def reset(self):
        """Forget everything."""
        self.window = deque(maxlen=self.config.window_size)
        self.estimate = CalibrationEstimate.identity(self.config.sensor)
        self.candidate = None
        self.state = 'collecting'
        self.frozen = False
        self.last_fit_t = None
        self.samples_seen = self.fits_accepted = self.fits_rejected = 0
        self.samples_rejected_nonfinite = 0

    def load(self, estimate):
        """Apply a known calibration."""
        self.estimate = estimate
        self.state = 'converged'

    def freeze(self, frozen):
        """Stop or resume adapting."""
        self.frozen = bool(frozen)
        self.state = 'frozen' if frozen else ('converged' if self.fits_accepted
                                              else 'collecting')

    def add_sample(self, t, raw, gyro=None, accel_calibrated=None, mag_calibrated=None,
                   up=None):
        """Keep one raw sample."""
        raw = np.asarray(raw, dtype=float)
        self.samples_seen += 1
        if self.frozen:
            return False
        self.window.append(raw[:2] if np.isnan(raw[2]) else raw)
        return True

    def update(self, t):
        """Refit when due; return True on a new accepted estimate."""
        if self.frozen or len(self.window) < self.config.min_samples:
            return False
        if self.last_fit_t is not None and t - self.last_fit_t < self.config.refit_period_s:
            return False
        self.last_fit_t = t
        points = np.array(self.window)
        if self.config.sensor == 'gyro':
            self.estimate = CalibrationEstimate(
                sensor='gyro', model='gyro', offset=points.mean(axis=0),
                matrix=np.eye(3), field=0.0, offset_stddev=np.full(3, 1e-4), coverage=1.0)
        else:
            unit = float(np.mean(np.linalg.norm(points, axis=1)))
            scaled = points / unit
            design = np.column_stack([scaled ** 2, scaled])
            solution = np.linalg.lstsq(design, np.ones(len(points)), rcond=None)[0]
            dim = points.shape[1]
            quadratic, linear = solution[:dim], solution[dim:]
            if np.any(quadratic <= 0.0):
                self.fits_rejected += 1
                return False
            center = -linear / (2.0 * quadratic)
            radii = np.sqrt((1.0 + np.sum(quadratic * center ** 2)) / quadratic)
            field = self.config.known_field or float(np.mean(radii)) * unit
            self.estimate = CalibrationEstimate(
                sensor=self.config.sensor, model='axis' if dim == 3 else 'ellipse',
                offset=center * unit, matrix=np.diag(field / (radii * unit)), field=field,
                samples_used=len(points), offset_stddev=np.full(dim, 1e-3 * field),
                coverage=0.9)
        self.fits_accepted += 1
        self.state = 'converged'
        return True

    def apply(self, raw):
        """Calibrate a (3,) vector; a planar estimate maps x-y and keeps z."""
        raw = np.asarray(raw, dtype=float)
        if self.estimate.model == 'identity':
            return raw.copy()
        if self.estimate.planar:
            return np.array([*self.estimate.apply(raw[:2]), raw[2]])
        return self.estimate.apply(raw)

    def calibrated_covariance(self, raw_cov):
        """Propagate the raw covariance and add the offset uncertainty."""
        estimate, cov = self.estimate, np.array(raw_cov, dtype=float)
        dim = estimate.dim
        stddev = np.where(np.isfinite(estimate.offset_stddev), estimate.offset_stddev, 0.0)
        cov[:dim, :dim] = estimate.matrix @ (cov[:dim, :dim] + np.diag(stddev ** 2)) \
            @ estimate.matrix.T
        return cov

    def status(self, t):
        """Return the state as a report."""
        level = 'OK' if self.state in ('converged', 'frozen') else 'WARN'
        return FakeStatus(level, self.state, {'state': self.state})


FAKE_API = (FakeConfig, FakeCalibrator, FakeCalibrator)


def make_processor(tmp_path=None, background=False, **params):
    """Return a processor on the fake calibrators; the file lives in ``tmp_path``."""
    params.setdefault('calibration_file', str(tmp_path / 'calibration.yaml')
                      if tmp_path is not None else '')
    return CalibrationProcessor(params, background=background, api=FAKE_API)


def feed(processor, stream):
    """Run a stream through the processor; return (imu outputs, mag outputs)."""
    imu_out, mag_out = [], []
    for kind, msg in messages(stream):
        if kind == 'imu':
            imu_out.append(processor.on_imu(msg))
        else:
            mag_out.append(processor.on_mag(msg))
    return imu_out, mag_out


def statuses(processor, now_s, received):
    """Return ``{name: DiagnosticStatus}`` of one diagnostics call."""
    array = processor.diagnostics(now_s, received)
    return {status.name: status for status in array.status}


def values_of(status):
    """Return the key-values of a status as a dict."""
    return {item.key: item.value for item in status.values}


def test_calibrated_output_converges_to_the_truth():
    truth = default_truth()
    stream = make_stream(truth, duration_s=30.0, seed=5)
    processor = make_processor()
    imu_out, mag_out = feed(processor, stream)
    tail = slice(-100, None)
    calibrated = np.array([[m.magnetic_field.x, m.magnetic_field.y, m.magnetic_field.z]
                           for m in mag_out[tail]])
    raw_error = np.median(direction_error_deg(stream.mag_raw[tail], stream.mag_true[tail]))
    error = np.median(direction_error_deg(calibrated, stream.mag_true[tail]))
    assert error < raw_error / 3.0
    accel = np.array([[m.linear_acceleration.x, m.linear_acceleration.y,
                       m.linear_acceleration.z] for m in imu_out[-500:]])
    assert np.median(np.abs(np.linalg.norm(accel, axis=1) - 9.80665)) < 0.1


def test_header_and_covariance_include_the_calibration_uncertainty():
    processor = make_processor()
    estimate = CalibrationEstimate(sensor='accel', model='full', offset=[0.1, 0.2, 0.3],
                                   matrix=np.diag([2.0, 1.0, 1.0]), field=9.8,
                                   offset_stddev=[0.1, 0.0, 0.0])
    processor.load({'accel': estimate})
    msg = imu_message(5.0, [1.0, 2.0, 9.0], [0.0, 0.0, 0.1], frame_id='board')
    out = processor.on_imu(msg)
    assert out.header == msg.header
    assert out.orientation_covariance[0] == -1.0
    assert np.allclose([out.linear_acceleration.x, out.linear_acceleration.y],
                       [1.8, 1.8])
    cov = np.asarray(out.linear_acceleration_covariance).reshape(3, 3)
    assert cov[0, 0] == pytest.approx(4.0 * (1e-4 + 0.01))
    assert cov[1, 1] == pytest.approx(1e-4)


def test_a_turning_or_uncalibrated_gyro_carries_its_tolerances_in_the_covariance():
    # The real gyro calibrator, nothing estimated yet: 2 % scale and 1 % couplings (the
    # defaults) times the rate, on the diagonal, in the message and in the CDR bytes alike.
    from calib3d_ros.ros.cdr_messages import calibrate_imu_cdr, deterministic_cdr
    from rclpy.serialization import serialize_message
    # Nothing is calibrated yet either: the zero-rate level's 2 deg/s (0.035 rad/s) and the
    # zero-g offset's 0.3 m/s^2 are in the covariance too.
    by_message = CalibrationProcessor({'calibration_file': ''})
    by_bytes = CalibrationProcessor({'calibration_file': ''})
    msg = imu_message(1.0, [0.0, 0.0, 9.8], [0.0, 0.0, 2.0])
    out = by_message.on_imu(msg)
    cov = np.asarray(out.angular_velocity_covariance).reshape(3, 3)
    np.testing.assert_allclose(np.diag(cov), 4e-6 + 0.035 ** 2 + np.array(
        [1e-4 * 4.0, 1e-4 * 4.0, 4e-4 * 4.0]))
    assert cov[0, 1] == 0.0
    accel_cov = np.reshape(out.linear_acceleration_covariance, (3, 3))
    np.testing.assert_allclose(np.diag(accel_cov), 1e-4 + 0.09)
    assert calibrate_imu_cdr(by_bytes, serialize_message(msg)) == deterministic_cdr(out)
    still = by_message.on_imu(imu_message(1.01, [0.0, 0.0, 9.8], [0.0, 0.0, 0.0]))
    assert np.allclose(np.diag(np.reshape(still.angular_velocity_covariance, (3, 3))),
                       4e-6 + 0.035 ** 2)
    # Once a bias is known, only its 1-sigma is left of it.
    by_message.load({'gyro': CalibrationEstimate(
        sensor='gyro', model='gyro', offset=np.zeros(3), matrix=np.eye(3), field=0.0,
        offset_stddev=np.full(3, 1e-3))})
    still = by_message.on_imu(imu_message(1.02, [0.0, 0.0, 9.8], [0.0, 0.0, 0.0]))
    assert np.allclose(np.diag(np.reshape(still.angular_velocity_covariance, (3, 3))),
                       4e-6 + 1e-6)
    raw = CalibrationProcessor({'calibration_file': '', 'gyro': {'enabled': False}})
    passed = raw.on_imu(msg)
    assert np.allclose(np.diag(np.reshape(passed.angular_velocity_covariance, (3, 3))), 4e-6)


def test_an_uncalibrated_magnetometer_says_its_offset_is_unknown(tmp_path):
    # Until a fit is accepted the output is the raw reading, whose hard iron may be as large
    # as the field: the covariance widens by the field's size (a heading filter downstream
    # leaves such readings out); once calibrated only the fit's own uncertainty remains.
    field = np.array([20e-6, -5e-6, -40e-6])
    noise = 1e-14
    processor = make_processor()
    cov = np.asarray(processor.on_mag(mag_message(1.0, field)).magnetic_field_covariance)
    assert np.allclose(np.diag(cov.reshape(3, 3)), noise + field @ field)
    truth = default_truth()
    save_calibration(tmp_path / 'calibration.yaml', {'mag': truth.mag})
    calibrated = make_processor(tmp_path)
    cov = np.asarray(calibrated.on_mag(mag_message(1.0, field)).magnetic_field_covariance)
    assert np.max(np.diag(cov.reshape(3, 3))) < 100 * noise
    planar = make_processor()
    out = planar.on_mag(mag_message(1.0, np.array([20e-6, -5e-6, np.nan])))
    cov = np.asarray(out.magnetic_field_covariance).reshape(3, 3)
    assert np.allclose(np.diag(cov)[:2], noise + 425e-12) and cov[2, 2] == 0.0


def _bad_imu_cases():
    good_accel, good_gyro = [0.1, 0.2, 9.8], [0.01, 0.0, 0.0]
    return {
        'nan accel': (imu_message(10.1, [math.nan, 0, 9.8], good_gyro), 'nonfinite'),
        'inf gyro': (imu_message(10.1, good_accel, [math.inf, 0, 0]), 'nonfinite'),
        'zero accel': (imu_message(10.1, [0.0, 0.0, 0.0], good_gyro), 'zero'),
        'absurd accel': (imu_message(10.1, [1e9, 0, 9.8], good_gyro), 'absurd'),
        'absurd gyro': (imu_message(10.1, good_accel, [0, 1e6, 0]), 'absurd'),
        'stamp repeated': (imu_message(10.0, good_accel, good_gyro), 'stamp_repeated'),
        'stamp backwards': (imu_message(9.5, good_accel, good_gyro), 'stamp_backwards'),
        'frame changed': (imu_message(10.1, good_accel, good_gyro, 'other'), 'frame_changed'),
    }


@pytest.mark.parametrize('case', sorted(_bad_imu_cases()))
def test_bad_imu_input_is_skipped_counted_and_reported(case):
    msg, reason = _bad_imu_cases()[case]
    processor = make_processor()
    assert processor.on_imu(imu_message(10.0, [0.1, 0.2, 9.8], [0.01, 0.0, 0.0])) is not None
    processor.diagnostics(10.0, {'imu': 10.0, 'mag': 10.0})
    assert processor.on_imu(msg) is None
    found = statuses(processor, 10.2, {'imu': 10.2, 'mag': 10.2})
    accel = found['calib3d: accel']
    assert values_of(accel)['skipped_' + reason] == '1'
    assert accel.level == DiagnosticStatus.WARN
    assert reason.replace('_', ' ') in accel.message
    # The warning is about recent input: it clears once the input is clean again.
    assert processor.on_imu(imu_message(10.3, [0.1, 0.2, 9.8], [0.01, 0.0, 0.0])) is not None
    assert 'skipped' not in statuses(processor, 10.4, {'imu': 10.4})['calib3d: accel'].message


def test_a_renamed_frame_is_taken_once_it_is_alone_and_two_mixed_frames_never_are(tmp_path):
    # Found in review (session 21): the drivers let frame_id change at run time, and one
    # change stopped every calibrated message for good (until ~/reset threw the
    # calibration away).
    truth = default_truth()
    save_calibration(tmp_path / 'calibration.yaml', {'accel': truth.accel})
    processor = make_processor(tmp_path)
    accel, gyro = [0.1, 0.2, 9.8], [0.01, 0.0, 0.0]
    assert processor.on_imu(imu_message(10.0, accel, gyro, 'imu_link')) is not None
    # Two sensors on one topic: neither frame is ever alone for a second.
    outputs = [processor.on_imu(imu_message(10.01 + 0.01 * k, accel, gyro,
                                            'imu_link' if k % 3 == 0 else 'other'))
               for k in range(300)]
    assert sum(out is None for out in outputs) == 200 and processor.frames_adopted == 0
    # A rename: one second of the new frame alone, then it is the topic's frame.
    outputs = [processor.on_imu(imu_message(13.1 + 0.01 * k, accel, gyro, 'imu_wrist'))
               for k in range(150)]
    assert all(out is None for out in outputs[:100])
    assert all(out is not None for out in outputs[101:])
    assert outputs[-1].header.frame_id == 'imu_wrist' and processor.frames_adopted == 1
    # The calibration stayed applied.
    assert processor.channels['accel'].applied.model == truth.accel.model
    values = values_of(statuses(processor, 14.7, {'imu': 14.7})['calib3d: accel'])
    assert values['frame_id'] == 'imu_wrist' and values['frames_adopted'] == '1'
    assert processor.on_imu(imu_message(14.7, accel, gyro, 'imu_link')) is None


def test_nan_covariance_is_skipped():
    processor = make_processor()
    msg = imu_message(1.0, [0.1, 0.2, 9.8], [0.0, 0.0, 0.0])
    msg.angular_velocity_covariance[4] = math.nan
    assert processor.on_imu(msg) is None
    assert processor.channels['gyro'].skipped['nonfinite'] == 1


def test_saturated_samples_are_published_but_not_learned():
    processor = make_processor(accel={'saturation': 19.6})
    out = processor.on_imu(imu_message(1.0, [19.6, 0.0, 9.8], [0.0, 0.0, 0.0]))
    assert out is not None and out.linear_acceleration.x == pytest.approx(19.6)
    assert processor.channels['accel'].calibrator.samples_seen == 0
    assert processor.channels['gyro'].calibrator.samples_seen == 1
    status = statuses(processor, 1.0, {'imu': 1.0, 'mag': 1.0})['calib3d: accel']
    assert 'saturated' in status.message and status.level == DiagnosticStatus.WARN


def test_a_held_accelerometer_reading_is_counted_once():
    # An accelerometer slower than its topic repeats its reading: saturated or shown in
    # the markers once, as a held magnetometer reading is; the gyro takes both messages.
    processor = make_processor(accel={'saturation': 19.6}, markers={'enabled': True})
    for t in (1.0, 1.01):
        assert processor.on_imu(imu_message(t, [19.6, 0.0, 9.8], [0.0, 0.0, 0.0])) is not None
    accel = processor.channels['accel']
    assert accel.saturated == 1 and accel.held == 1
    for t in (1.02, 1.03):
        processor.on_imu(imu_message(t, [0.1, 0.2, 9.8], [0.01, 0.0, 0.0]))
    assert accel.held == 2 and accel.display_counter == 1
    processor.flush()
    gyro = processor.channels['gyro'].calibrator
    assert gyro.samples_seen == 4
    assert values_of(statuses(processor, 1.03, {'imu': 1.03, 'mag': 1.03})[
        'calib3d: accel'])['samples_saturated'] == '1'


@pytest.mark.parametrize('field, reason', [
    ([math.nan, 1e-5, 2e-5], 'nonfinite'), ([0.0, 0.0, 0.0], 'zero'),
    ([1.0, 0.0, 0.0], 'absurd'), ([1e-5, math.inf, 0.0], 'nonfinite')])
def test_bad_mag_input_is_skipped(field, reason):
    processor = make_processor()
    assert processor.on_mag(mag_message(1.0, field)) is None
    assert processor.channels['mag'].skipped[reason] == 1


def test_a_glitched_first_reading_or_a_reset_keeps_the_uncalibrated_variance(tmp_path):
    # The scale of an uncalibrated magnetometer's variance came from its first reading: a
    # one-count reading at power-up made it 60,000x too small for the whole session, reset
    # or not. A 3D reading now stands for at least the weakest earth field.
    field = np.array([20e-6, -5e-6, -40e-6])
    processor = make_processor()
    processor.on_mag(mag_message(0.9, [1.5e-7, 0.0, 0.0]))
    glitched = processor.on_mag(mag_message(1.0, field)).magnetic_field_covariance
    assert np.asarray(glitched)[0] >= 22e-6 ** 2
    processor.reset()
    cov = np.asarray(processor.on_mag(mag_message(2.0, field)).magnetic_field_covariance)
    assert np.allclose(np.diag(cov.reshape(3, 3)), 1e-14 + field @ field)


def test_a_warning_about_a_loaded_calibration_clears_once_it_is_relearnt(tmp_path):
    # A file's 3D magnetometer fit on a 2D compass is dropped with a warning; once the
    # compass has its own fit (or after a reset) the warning is old news.
    save_calibration(tmp_path / 'calibration.yaml', {'mag': default_truth().mag})
    processor = make_processor(tmp_path)
    stream = make_stream(default_truth(planar=True), duration_s=20.0, seed=6, planar=True)
    # Taken once the compass has been planar alone for a second and ten readings.
    for k in range(21):
        processor.on_mag(mag_message(0.5 + k * 0.05, stream.mag_raw[k]))
    assert processor.channels['mag'].skipped['dimension_changed'] == 20
    assert 'does not fit the planar input' in processor.channels['mag'].warning
    feed(processor, stream)
    assert processor.estimates()['mag'].planar
    end = stream.imu_t[-1]
    status = statuses(processor, end, {'imu': end, 'mag': end})['calib3d: mag']
    assert 'does not fit' not in status.message
    processor = make_processor(tmp_path)
    for k in range(21):
        processor.on_mag(mag_message(0.5 + k * 0.05, stream.mag_raw[k]))
    assert processor.channels['mag'].warning
    processor.reset()
    assert processor.channels['mag'].warning == ''


def test_one_planar_glitch_first_neither_locks_out_a_3d_compass_nor_loses_its_file(tmp_path):
    # One z = NaN as the first reading set the compass planar for good: the next 600 3D
    # readings were refused as 'dimension_changed', the loaded 3D calibration was dropped,
    # and the next save wrote the file without its mag block.
    truth = default_truth()
    save_calibration(tmp_path / 'calibration.yaml', {'accel': truth.accel, 'mag': truth.mag})
    stream = make_stream(truth, duration_s=5.0, seed=6)
    for loaded in (True, False):
        processor = make_processor(tmp_path if loaded else None)
        assert processor.on_mag(mag_message(stream.mag_t[0] - 0.05, [2e-5, 1e-5, math.nan])) \
            is None or not loaded
        _, mag_out = feed(processor, stream)
        channel = processor.channels['mag']
        if loaded:
            # Refused against the loaded calibration's dimension, which stays applied.
            assert all(m is not None for m in mag_out)
            assert channel.skipped['dimension_changed'] == 1 and channel.warning == ''
            assert processor.estimates()['mag'].dim == 3
            assert processor.save()[0]
            assert set(load_calibration(tmp_path / 'calibration.yaml')) >= {'accel', 'mag'}
        else:
            # Nothing to go by: the glitch was first, and the 3D readings are taken once
            # they have come alone for a second and ten readings.
            late = int(np.argmax(stream.mag_t >= stream.mag_t[0] + 1.0))
            assert all(m is None for m in mag_out[:late - 1])
            assert all(m is not None for m in mag_out[late + 1:])
            assert not math.isnan(mag_out[-1].magnetic_field.z)
            assert channel.skipped['dimension_changed'] in (late, late + 1)


def test_planar_compass_keeps_nan_z_and_finite_xy():
    truth = default_truth(planar=True)
    stream = make_stream(truth, duration_s=20.0, seed=6, planar=True)
    processor = make_processor()
    _, mag_out = feed(processor, stream)
    assert all(m is not None for m in mag_out)
    xy = np.array([[m.magnetic_field.x, m.magnetic_field.y] for m in mag_out])
    assert np.all(np.isfinite(xy))
    assert all(math.isnan(m.magnetic_field.z) for m in mag_out)
    assert processor.estimates()['mag'].planar
    calibrated = np.column_stack([xy[-50:], np.zeros(50)])
    true_values = np.column_stack([stream.mag_true[-50:, :2], np.zeros(50)])
    raw_values = np.column_stack([stream.mag_raw[-50:, :2], np.zeros(50)])
    assert np.median(direction_error_deg(calibrated, true_values)) < \
        np.median(direction_error_deg(raw_values, true_values)) / 2.0
    # A 3D reading in a planar stream is a different sensor: refused.
    assert processor.on_mag(mag_message(100.0, [1e-5, 2e-5, 3e-5])) is None
    assert processor.channels['mag'].skipped['dimension_changed'] == 1


def test_diagnostics_go_stale_and_back():
    processor = make_processor()
    processor.on_imu(imu_message(1.0, [0.0, 0.0, 9.8], [0.0, 0.0, 0.0]))
    fresh = statuses(processor, 51.0, {'imu': 50.0, 'mag': 50.5})
    assert fresh['calib3d: accel'].level != DiagnosticStatus.STALE
    stale = statuses(processor, 53.0, {'imu': 50.0, 'mag': 52.9})
    assert stale['calib3d: accel'].level == DiagnosticStatus.STALE
    assert stale['calib3d: gyro'].message.startswith('stale: no data for 3.0 s')
    assert stale['calib3d: mag'].level != DiagnosticStatus.STALE
    never = statuses(processor, 53.0, {'imu': 52.9, 'mag': None})['calib3d: mag']
    assert never.level == DiagnosticStatus.STALE and 'no data received' in never.message
    back = statuses(processor, 54.0, {'imu': 53.9, 'mag': 53.9})
    assert all(s.level != DiagnosticStatus.STALE for s in back.values())


def test_key_values_carry_the_numbers():
    processor = make_processor()
    keys = set(values_of(statuses(processor, 0.0, {})['calib3d: mag']))
    assert {'state', 'offset', 'matrix', 'field', 'rms_residual', 'coverage', 'offset_stddev',
            'samples', 'time_since_accept', 'fits_accepted', 'fits_rejected'} <= keys
    assert {'skipped_' + reason for reason in SKIP_REASONS} <= keys


def test_loaded_calibration_applies_from_the_first_message(tmp_path):
    truth = default_truth()
    save_calibration(tmp_path / 'calibration.yaml', {'mag': truth.mag, 'accel': truth.accel})
    processor = make_processor(tmp_path)
    stream = make_stream(truth, duration_s=1.0, seed=7)
    out = processor.on_mag(mag_message(stream.mag_t[0], stream.mag_raw[0]))
    calibrated = np.array([out.magnetic_field.x, out.magnetic_field.y, out.magnetic_field.z])
    assert direction_error_deg(calibrated[None], stream.mag_true[:1])[0] < 1.0
    assert 'loaded accel, mag' in statuses(processor, 0.0, {})['calib3d: calibration file'] \
        .message


@pytest.mark.parametrize('content, level', [
    (None, DiagnosticStatus.OK), ('version: 7\n', DiagnosticStatus.WARN),
    ('{{{{', DiagnosticStatus.WARN)])
def test_missing_or_corrupt_file_gives_a_fresh_start(tmp_path, content, level):
    if content is not None:
        (tmp_path / 'calibration.yaml').write_text(content)
    processor = make_processor(tmp_path)
    status = statuses(processor, 0.0, {})['calib3d: calibration file']
    assert status.level == level and 'starting fresh' in status.message
    assert processor.estimates()['mag'].model == 'identity'


def test_accepted_fits_trigger_a_rate_limited_save(tmp_path):
    processor = make_processor(tmp_path, save_min_interval_s=60.0)
    assert processor.maybe_save(0.0) is None
    feed(processor, make_stream(default_truth(), duration_s=10.0, seed=8))
    ok, message = processor.maybe_save(100.0)
    assert ok, message
    first = load_calibration(tmp_path / 'calibration.yaml')
    assert sorted(first) == ['accel', 'gyro', 'mag']
    feed(processor, make_stream(default_truth(), duration_s=10.0, seed=9, start_s=2000.0))
    assert processor.maybe_save(130.0) is None
    assert processor.maybe_save(161.0)[0]
    assert processor.saves == 2


def test_save_reset_freeze(tmp_path):
    processor = make_processor(tmp_path)
    assert processor.save() == (False, 'nothing calibrated yet; file left as it is')
    feed(processor, make_stream(default_truth(), duration_s=8.0, seed=10))
    ok, _ = processor.save()
    assert ok and load_calibration(tmp_path / 'calibration.yaml')['mag'].model == 'axis'
    processor.freeze(True)
    frozen_mag = processor.estimates()['mag']
    feed(processor, make_stream(default_truth(), duration_s=8.0, seed=11, start_s=3000.0))
    assert processor.estimates()['mag'] is frozen_mag
    processor.freeze(False)
    processor.reset()
    assert all(e.model == 'identity' for e in processor.estimates().values())
    # The file is only replaced by the next save, so a reset is not a lost calibration.
    assert load_calibration(tmp_path / 'calibration.yaml')['mag'].model == 'axis'


def test_time_jump_back_keeps_calibration_and_restarts_windows():
    processor = make_processor()
    feed(processor, make_stream(default_truth(), duration_s=8.0, seed=12, start_s=500.0))
    learned = processor.estimates()['mag']
    assert learned.model == 'axis'
    out = processor.on_imu(imu_message(10.0, [0.0, 0.0, 9.8], [0.0, 0.0, 0.0]))
    assert out is not None
    assert processor.estimates()['mag'] is learned
    assert len(processor.channels['accel'].calibrator.window) == 1


def test_time_since_accept_counts_on_across_a_jump_back():
    # Found in review (session 21): 500 s back, the magnetometer's status read -494.0.
    processor = make_processor()
    feed(processor, make_stream(default_truth(), duration_s=8.0, seed=12, start_s=500.0))
    before = statuses(processor, 508.0, {'imu': 508.0, 'mag': 508.0})
    mag_age = float(values_of(before['calib3d: mag'])['time_since_accept'])
    feed(processor, make_stream(default_truth(), duration_s=3.0, seed=13, start_s=10.0))
    after = statuses(processor, 13.0, {'imu': 13.0, 'mag': 13.0})
    for name in ('calib3d: accel', 'calib3d: gyro', 'calib3d: mag'):
        assert float(values_of(after[name])['time_since_accept']) >= 0.0
    # No new magnetometer fit in these 3 s: the old one is 3 s older.
    assert float(values_of(after['calib3d: mag'])['time_since_accept']) == pytest.approx(
        mag_age + 3.0, abs=0.2)


def test_time_since_accept_survives_the_real_calibrators_restart_after_a_jump():
    # The calibrators restart on a jump back and forget when they accepted: the status
    # read 'never' for a fit of a second before.
    processor = CalibrationProcessor({'calibration_file': ''}, background=False)
    feed(processor, make_stream(default_truth(), duration_s=20.0, seed=12, start_s=500.0))
    before = statuses(processor, 520.0, {'imu': 520.0, 'mag': 520.0})['calib3d: mag']
    age = float(values_of(before)['time_since_accept'])
    feed(processor, make_stream(default_truth(), duration_s=3.0, seed=13, start_s=10.0))
    after = statuses(processor, 13.0, {'imu': 13.0, 'mag': 13.0})['calib3d: mag']
    assert float(values_of(after)['time_since_accept']) == pytest.approx(age + 3.0, abs=0.2)


def test_unusable_parameters_are_refused_with_the_name():
    with pytest.raises(ProcessorConfigError, match='mag.window_sise'):
        make_processor(mag={'window_sise': 10})
    with pytest.raises(ProcessorConfigError, match='window_size'):
        make_processor(accel={'window_size': 2})
    with pytest.raises(ProcessorConfigError, match='saturation'):
        make_processor(gyro={'saturation': -1.0})
    with pytest.raises(ProcessorConfigError, match='stale_timeout_s'):
        make_processor(stale_timeout_s=0.0)
    with pytest.raises(ProcessorConfigError, match="learner_priority .* not 'fast'"):
        make_processor(learner_priority='fast')


def test_disabled_sensor_passes_raw_values_through():
    processor = make_processor(mag={'enabled': False})
    feed(processor, make_stream(default_truth(), duration_s=8.0, seed=13))
    out = processor.on_mag(mag_message(5000.0, [1e-5, 2e-5, 3e-5]))
    assert [out.magnetic_field.x, out.magnetic_field.y, out.magnetic_field.z] == \
        [1e-5, 2e-5, 3e-5]
    status = statuses(processor, 5000.0, {'imu': 5000.0, 'mag': 5000.0})['calib3d: mag']
    assert status.message.startswith('disabled')
    assert values_of(status)['input_covariance'] == 'given'
    from calib3d_ros.ros.conversions import make_magnetic_field
    from test_node_stream import header
    unknown = processor.on_mag(make_magnetic_field(header(5000.1), [1e-5, 2e-5, 3e-5],
                                                   np.zeros((3, 3))))
    assert not any(unknown.magnetic_field_covariance)
    status = statuses(processor, 5000.1, {'imu': 5000.1, 'mag': 5000.1})['calib3d: mag']
    assert values_of(status)['input_covariance'] == (
        'unknown (all zeros): passed through as it came (disabled)')


def test_background_worker_learns_off_the_message_path():
    processor = make_processor(background=True)
    try:
        feed(processor, make_stream(default_truth(), duration_s=8.0, seed=14))
        assert flush_learner(processor)
        assert processor.estimates()['mag'].model == 'axis'
    finally:
        processor.close()


def test_reconfigure_keeps_the_calibration_and_refuses_bad_values():
    processor = make_processor()
    feed(processor, make_stream(default_truth(), duration_s=8.0, seed=15))
    learned = processor.estimates()['mag']
    processor.reconfigure({'mag': {'window_size': 500}, 'stale_timeout_s': 5.0})
    assert processor.channels['mag'].config.window_size == 500
    assert processor.channels['mag'].calibrator.estimate is learned
    assert processor.stale_timeout_s == 5.0
    with pytest.raises(ProcessorConfigError):
        processor.reconfigure({'mag': {'window_size': 1}, 'stale_timeout_s': 9.0})
    assert processor.stale_timeout_s == 5.0
    assert processor.channels['mag'].config.window_size == 500


def test_a_fit_accepted_under_the_old_settings_is_not_applied_after_a_reconfigure():
    # Suspected in review (session 21): a fit the learner process accepted before a
    # parameter change, still on its way back, was applied after it. Here its result
    # message arrives after the change, as the node's exchange would take it.
    from calib3d_ros.estimation.calibration_model import CalibrationEstimate
    processor = make_processor()
    epoch = processor._epochs['mag']
    in_flight = CalibrationEstimate(sensor='mag', model='offset', offset=[1e-6, 2e-6, 3e-6],
                                    matrix=np.eye(3), field=5e-5, samples_used=100)
    processor.reconfigure({'mag': {'max_rms_residual': 0.005}})
    processor._take_learner_message(('results', None, [('mag', in_flight, 1.0, epoch)], {},
                                     (0, '')))
    assert processor.estimates()['mag'].model == 'identity'
    processor._take_learner_message(('results', None, [
        ('mag', in_flight, 2.0, processor._epochs['mag'])], {}, (0, '')))
    assert processor.estimates()['mag'] is not None
    assert processor.estimates()['mag'].model == 'offset'
    # Settings that did not change leave the other sensors' fits in flight alone.
    assert processor._epochs['accel'] == 0


def test_a_partial_reconfigure_keeps_the_sensors_other_settings():
    # Built from the partial block alone, the other settings went back to their defaults:
    # a disabled accelerometer came back on, the magnetometer lost its known field.
    processor = make_processor(mag={'known_field': 5e-5, 'saturation': 4.9e-3},
                               accel={'enabled': False})
    processor.reconfigure({'mag': {'window_size': 400}, 'accel': {'window_size': 400}})
    mag, accel = processor.channels['mag'], processor.channels['accel']
    assert (mag.config.window_size, mag.config.known_field) == (400, 5e-5)
    assert mag.settings.saturation == 4.9e-3
    assert accel.config.window_size == 400 and not accel.settings.enabled
    with pytest.raises(ProcessorConfigError, match='stale_timeout_s must be a number'):
        processor.reconfigure({'stale_timeout_s': None})


def test_gap_in_stamps_is_accepted():
    processor = make_processor()
    assert processor.on_imu(imu_message(10.0, [0.1, 0.2, 9.8], [0.0, 0.0, 0.0])) is not None
    assert processor.on_imu(imu_message(500.0, [0.1, 0.2, 9.8], [0.0, 0.0, 0.0])) is not None
    assert processor.on_mag(mag_message(10.0, [1e-5, 2e-5, 3e-5])) is not None
    assert processor.on_mag(mag_message(900.0, [1e-5, 2e-5, 3e-5])) is not None
    assert not any(processor.channels['accel'].skipped.values())


class UpRecordingCalibrator(FakeCalibrator):
    """The fake calibrator, keeping the up each magnetometer sample came with."""

    def reset(self):
        """Forget everything, the recorded ups too."""
        super().reset()
        self.ups = []

    def add_sample(self, t, raw, gyro=None, accel_calibrated=None, mag_calibrated=None,
                   up=None):
        """Keep the sample and its up."""
        if self.config.sensor == 'mag':
            self.ups.append((t, None if up is None else np.array(up, dtype=float)))
        return super().add_sample(t, raw, gyro, accel_calibrated, mag_calibrated, up)


def _feed_still_board(processor, field, seconds=4.0):
    """
    Feed a still, tilted board: 100 Hz IMU with a gyro bias, 10 Hz magnetometer.

    The field moves by a part in 10^5 per reading, as a real one's noise does: a reading
    repeated bit for bit is held, and learnt from once. Return (its up, when the gyro got
    its first calibration).
    """
    up = np.array([0.06, -0.04, 1.0]) / np.linalg.norm([0.06, -0.04, 1.0])
    gyro_t = None
    for k in range(int(seconds * 100)):
        t = 10.0 + 0.01 * k
        processor.calibrate_imu(t, 'imu_link', 9.80665 * up, np.array([0.02, -0.01, 0.03]),
                                np.eye(3) * 1e-4, np.eye(3) * 4e-6)
        if gyro_t is None and processor.channels['gyro'].applied.model != 'identity':
            gyro_t = t
        if k % 10 == 5:
            processor.calibrate_mag(t + 0.001, 'imu_link',
                                    np.array(field, dtype=float) * (1.0 + 1e-5 * (k % 7)),
                                    np.eye(3) * 1e-14)
    return up, gyro_t


def test_planar_compass_samples_carry_the_tilt_trackers_up():
    # The fake accelerometer fit of a still board is garbage: pass the raw values on.
    processor = CalibrationProcessor({'calibration_file': '', 'accel': {'enabled': False}},
                                     api=(FakeConfig, UpRecordingCalibrator,
                                          UpRecordingCalibrator))
    up, gyro_t = _feed_still_board(processor, [2e-5, -1e-5, math.nan])
    assert gyro_t is not None
    recorded = processor.channels['mag'].calibrator.ups
    # No up until the gyro has its bias (carried along a raw gyro it would drift by bias x
    # time constant), then the unit up of the tilt tracker from SETTLE_S later on.
    assert all(value is None for t, value in recorded if t < gyro_t)
    late = [value for t, value in recorded if t > gyro_t + 1.0]
    assert late and all(value is not None for value in late)
    assert all(np.linalg.norm(value) == pytest.approx(1.0) for value in late)
    assert all(np.degrees(np.arccos(np.clip(value @ up, -1.0, 1.0))) < 0.2 for value in late)


def test_a_3d_magnetometer_keeps_the_averaged_specific_force():
    processor = CalibrationProcessor({'calibration_file': ''}, api=(
        FakeConfig, UpRecordingCalibrator, UpRecordingCalibrator))
    _feed_still_board(processor, [2e-5, -1e-5, -4e-5], seconds=12.0)
    late = [value for t, value in processor.channels['mag'].calibrator.ups if value is not None]
    # The up tracker's raw specific force (m/s^2), not a unit vector; the tilt tracker
    # does not run for a 3D magnetometer.
    assert late and all(np.linalg.norm(value) == pytest.approx(9.80665, rel=1e-3)
                        for value in late)
    assert not processor._tilt.started


def test_hip_worn_2d_compass_calibrates_with_its_tilt():
    from calib3d_ros.simulation.scenarios import simulate_scenario
    recording = simulate_scenario('compass_2d_walk', 2)
    processor = CalibrationProcessor({'calibration_file': ''})
    imu_index = 0
    cov = np.eye(3) * 1e-4
    for t, field in zip(recording.mag_t, recording.mag):
        while imu_index < len(recording.imu_t) and recording.imu_t[imu_index] <= t:
            processor.calibrate_imu(recording.imu_t[imu_index], 'imu_link',
                                    recording.accel[imu_index], recording.gyro[imu_index],
                                    cov, cov)
            imu_index += 1
        processor.calibrate_mag(t + 1e-4, 'imu_link', field, np.eye(3) * 1e-14)
    calibrator = processor.channels['mag'].calibrator
    estimate = calibrator.estimate
    truth = recording.true_calibration['mag']
    assert calibrator.state == 'converged'
    assert estimate.planar and estimate.extra['tilt_compensated']
    # The fit without the tilt leaves the offset 2.9 uT off (the mounting tilt's leakage)
    # and is refused for its residual; with it, within the accelerometer's tilt error.
    assert np.linalg.norm(estimate.offset - truth.offset) < 1.2e-6
    assert estimate.extra['inclination_deg'] == pytest.approx(68.0, abs=5.0)


def test_the_gyro_learns_from_no_disturbed_magnetometer():
    # A field a magnet bends does not turn with the body: while the magnetometer's
    # calibrator sees a disturbance, the gyro's samples come without the field.
    processor = CalibrationProcessor({'calibration_file': ''})
    seen = []
    gyro_calibrator = processor.channels['gyro'].calibrator
    original = gyro_calibrator.add_sample

    def recording(t, raw, accel_calibrated=None, mag_calibrated=None):
        seen.append(mag_calibrated is not None)
        return original(t, raw, accel_calibrated=accel_calibrated,
                        mag_calibrated=mag_calibrated)

    def feed(start):
        for k in range(100):
            t = start + 0.01 * k
            processor.calibrate_imu(t, 'imu_link', np.array([0.0, 0.0, 9.80665]),
                                    np.array([0.02, -0.01, 0.03]), np.eye(3) * 1e-4,
                                    np.eye(3) * 4e-6)
            if k % 10 == 5:
                processor.calibrate_mag(t + 0.001, 'imu_link', np.array([2e-5, -1e-5, 4e-5]),
                                        np.eye(3) * 1e-14)
        processor.flush()

    gyro_calibrator.add_sample = recording
    feed(10.0)
    assert any(seen[20:])
    mag_calibrator = processor.channels['mag'].calibrator
    mag_calibrator._episode_start_t = 11.0
    assert mag_calibrator.disturbed_now
    seen.clear()
    feed(11.0)
    assert len(seen) == 100 and not any(seen)


def test_a_misspelt_top_level_parameter_is_refused_by_name():
    # 'calibraton_file' silently ignored would load and save the default file instead.
    with pytest.raises(ProcessorConfigError, match="'calibraton_file' is not a calibration "
                       "processor parameter; did you mean 'calibration_file'"):
        CalibrationProcessor({'calibraton_file': ''})
    processor = CalibrationProcessor({'calibration_file': '', 'stale_timeout_s': 3.0})
    with pytest.raises(ProcessorConfigError, match="did you mean 'stale_timeout_s'"):
        processor.reconfigure({'stale_timeout': 5.0})
    assert processor.stale_timeout_s == 3.0


def test_a_driver_without_covariances_gets_the_noise_the_node_measured():
    # sensor_msgs reads an all-zero covariance as unknown. Published as it came, the
    # calibrated covariance held the calibration's part alone: at rest a gyro's 1-sigma
    # of about 1e-3 rad/s against its 2e-3 rad/s of noise. Now the stream's own noise
    # (noise_floor.py), and before that has a figure, the calibration's.
    from calib3d_ros.ros.cdr_messages import calibrate_imu_cdr, deterministic_cdr
    from calib3d_ros.ros.conversions import make_imu, make_magnetic_field
    from rclpy.serialization import serialize_message
    from test_node_stream import header
    zeros = np.zeros((3, 3))
    stream = make_stream(default_truth(), duration_s=40.0, seed=3, hold_s=2.0)
    processor = CalibrationProcessor({'calibration_file': ''})
    first = processor.on_imu(make_imu(header(stream.imu_t[0]), stream.accel_raw[0],
                                      stream.gyro_raw[0], zeros, zeros))
    text = values_of(statuses(processor, stream.imu_t[0], {
        'accel': stream.imu_t[0], 'gyro': stream.imu_t[0], 'mag': None})['calib3d: gyro'])
    assert text['input_covariance'].startswith('unknown (all zeros): no noise measured')
    # Nothing calibrated, nothing measured: the offset's tolerance (and the scale's, times
    # the small rate) alone.
    np.testing.assert_allclose(np.diag(np.reshape(first.angular_velocity_covariance,
                                                  (3, 3))), 0.035 ** 2, rtol=1e-3)
    imu_out, mag_out = [], []
    for index in range(1, len(stream.imu_t)):
        imu_out.append(processor.on_imu(make_imu(
            header(stream.imu_t[index]), stream.accel_raw[index], stream.gyro_raw[index],
            zeros, zeros)))
        while len(mag_out) < len(stream.mag_t) and stream.mag_t[len(mag_out)] <= \
                stream.imu_t[index]:
            mag_out.append(processor.on_mag(make_magnetic_field(
                header(stream.mag_t[len(mag_out)]), stream.mag_raw[len(mag_out)], zeros)))
    gyro = processor.channels['gyro'].applied
    assert gyro.extra['noise_stddev'] == pytest.approx(0.002, rel=0.15)
    still = int(np.argmin(np.linalg.norm(stream.gyro_true[-300:], axis=1))) - 300
    variance = np.diag(np.reshape(imu_out[still].angular_velocity_covariance, (3, 3)))
    bias_variance = np.square(gyro.offset_stddev)
    assert np.all(variance >= 0.9 * 0.002 ** 2 + bias_variance), variance
    assert np.all(variance <= 1.5 * 0.002 ** 2 + 2.0 * bias_variance), variance
    # A magnetometer fit's residual holds the noise (0.1 uT) and what its model leaves.
    mag = processor.channels['mag'].applied
    assert mag.model != 'identity'
    mag_variance = np.diag(np.reshape(mag_out[-1].magnetic_field_covariance, (3, 3)))
    assert np.all(mag_variance >= 0.9 * (0.1e-6) ** 2)
    now = stream.imu_t[-1]
    texts = {name: values_of(status)['input_covariance'] for name, status in statuses(
        processor, now, {'accel': now, 'gyro': now, 'mag': now}).items()
        if name != 'calib3d: calibration file'}
    assert texts['calib3d: gyro'].startswith('unknown (all zeros): the measured noise, '
                                             '1-sigma 0.00')
    assert texts['calib3d: mag'].endswith(' uT per axis')
    # A driver that gives a covariance keeps it (the noise part is the driver's).
    given = processor.on_imu(imu_message(now + 0.01, stream.accel_raw[-1],
                                         stream.gyro_raw[-1]))
    assert np.all(np.diag(np.reshape(given.angular_velocity_covariance, (3, 3)))
                  < 4e-6 + 2.0 * bias_variance + 1e-6)
    assert values_of(statuses(processor, now, {'accel': now, 'gyro': now, 'mag': now})[
        'calib3d: gyro'])['input_covariance'] == 'given'
    # The gyro's rest noise travels with the calibration: loaded elsewhere, before that
    # processor has measured its own stream, it is what goes in; the same bytes by CDR.
    loaded, twin = (CalibrationProcessor({'calibration_file': ''}) for _ in range(2))
    for each in (loaded, twin):
        each.load({sensor: channel.applied for sensor, channel in processor.channels.items()})
    unknown = make_imu(header(now + 0.02), stream.accel_raw[-1], stream.gyro_raw[-1], zeros,
                       zeros)
    by_message = twin.on_imu(unknown)
    assert np.all(np.diag(np.reshape(by_message.angular_velocity_covariance, (3, 3)))
                  >= gyro.extra['noise_stddev'] ** 2)
    assert calibrate_imu_cdr(loaded, serialize_message(unknown)) == deterministic_cdr(
        by_message)


@pytest.mark.parametrize('stored', ['loud', -1.0, float('nan'), [1e-3, 2e-3], None])
def test_a_hand_edited_noise_in_the_file_is_left_out(stored):
    from calib3d_ros.ros.conversions import make_imu
    from test_node_stream import header
    processor = CalibrationProcessor({'calibration_file': ''})
    processor.load({'gyro': CalibrationEstimate(
        sensor='gyro', model='gyro', offset=np.zeros(3), matrix=np.eye(3), field=0.0,
        offset_stddev=np.full(3, 1e-3), extra={'noise_stddev': stored})})
    out = processor.on_imu(make_imu(header(1.0), [0.0, 0.0, 9.8], [0.0, 0.0, 0.0],
                                    np.zeros((3, 3)), np.zeros((3, 3))))
    assert np.allclose(np.diag(np.reshape(out.angular_velocity_covariance, (3, 3))), 1e-6)
    now = 1.0
    text = values_of(statuses(processor, now, {'accel': now, 'gyro': now, 'mag': None})[
        'calib3d: gyro'])['input_covariance']
    assert text.startswith('unknown (all zeros): no noise measured yet')


def test_an_element_the_driver_does_not_provide_passes_through_and_teaches_nothing():
    # sensor_msgs: covariance[0] = -1 means no such data (a gyro-only Imu's acceleration).
    # Before, the -1 went through the matrix and out as a variance of -0.91, and the zero
    # vector of such an accelerometer had every message skipped, gyro and all.
    from calib3d_ros.ros.cdr_messages import calibrate_imu_cdr, deterministic_cdr
    from calib3d_ros.ros.conversions import make_imu, make_magnetic_field
    from rclpy.serialization import serialize_message
    from test_node_stream import header
    missing = np.diag([-1.0, 0.0, 0.0])
    by_message, by_bytes = (CalibrationProcessor({'calibration_file': ''}) for _ in range(2))
    rng = np.random.default_rng(2)
    bias = np.array([0.02, -0.01, 0.03])
    for k in range(600):
        msg = make_imu(header(1.0 + 0.01 * k), [0.0, 0.0, 0.0],
                       bias + rng.normal(scale=0.002, size=3), missing, np.eye(3) * 4e-6)
        out = by_message.on_imu(msg)
        assert calibrate_imu_cdr(by_bytes, serialize_message(msg)) == deterministic_cdr(out)
    assert [out.linear_acceleration.x, out.linear_acceleration.y,
            out.linear_acceleration.z] == [0.0, 0.0, 0.0]
    assert list(out.linear_acceleration_covariance) == list(missing.reshape(-1))
    # The gyro is calibrated as ever: its bias from the rest, its covariance positive.
    gyro = by_message.channels['gyro'].applied
    assert gyro.model == 'gyro' and np.allclose(gyro.offset, bias, atol=1e-3)
    assert np.all(np.diag(np.reshape(out.angular_velocity_covariance, (3, 3))) > 0.0)
    channels = by_message.channels
    assert not any(channels['gyro'].skipped.values())
    assert by_message.learning_counts('accel')['samples_seen'] == 0
    now = 7.0
    texts = {name: values_of(status)['input_covariance'] for name, status in statuses(
        by_message, now, {'accel': now, 'gyro': now, 'mag': None}).items()
        if name != 'calib3d: calibration file'}
    assert texts['calib3d: accel'] == ('not provided (covariance[0] = -1): values passed '
                                       'through as they came')
    assert texts['calib3d: gyro'] == 'given'
    # A gyro or field marked so: as it came, no scale variance added to the -1.
    gyro_missing = by_message.on_imu(make_imu(header(7.01), [0.0, 0.0, 9.8], [1.0, 2.0, 3.0],
                                              np.eye(3) * 1e-4, missing))
    assert [gyro_missing.angular_velocity.x, gyro_missing.angular_velocity.y,
            gyro_missing.angular_velocity.z] == [1.0, 2.0, 3.0]
    assert list(gyro_missing.angular_velocity_covariance) == list(missing.reshape(-1))
    field = by_message.on_mag(make_magnetic_field(header(7.02), [9e-3, 0.0, 0.0], missing))
    assert field.magnetic_field.x == 9e-3
    assert list(field.magnetic_field_covariance) == list(missing.reshape(-1))
    assert by_message.learning_counts('mag')['samples_seen'] == 0


def test_a_negative_input_variance_is_replaced_by_the_measured_noise_and_warned_about():
    # Before, a driver's -0.5 went out as a variance of -0.499.
    from calib3d_ros.ros.conversions import make_imu
    from test_node_stream import header
    processor = CalibrationProcessor({'calibration_file': ''})
    rng = np.random.default_rng(4)
    broken = np.diag([4e-6, 4e-6, -0.5])
    outputs = [processor.on_imu(make_imu(
        header(1.0 + 0.01 * k), [0.0, 0.0, 9.8] + rng.normal(scale=0.01, size=3),
        [0.01, 0.0, 0.0] + rng.normal(scale=0.002, size=3), np.eye(3) * 1e-4, broken))
        for k in range(1200)]
    variances = np.array([np.diag(np.reshape(out.angular_velocity_covariance, (3, 3)))
                          for out in outputs])
    assert np.all(variances > 0.0)
    # The stream's own noise goes in once measured (9 s at 100 Hz).
    assert processor.channels['gyro'].noise_floor.stddev == pytest.approx(0.002, rel=0.15)
    assert np.all(variances[-1] >= 0.75 * 0.002 ** 2)
    status = statuses(processor, 13.0, {'accel': 13.0, 'gyro': 13.0, 'mag': None})[
        'calib3d: gyro']
    assert status.level == DiagnosticStatus.WARN
    assert '1200 input covariances with a negative variance: the measured noise used in ' \
        'their place' in status.message
    values = values_of(status)
    assert values['invalid_covariances'] == '1200'
    assert values['input_covariance'].startswith('invalid (a negative variance): the '
                                                 'measured noise, 1-sigma 0.00')
    # Reported once: the next status says nothing new.
    again = statuses(processor, 14.0, {'accel': 14.0, 'gyro': 14.0, 'mag': None})[
        'calib3d: gyro']
    assert 'negative variance' not in again.message


def test_a_held_magnetometer_reading_is_published_and_learnt_from_once():
    # A magnetometer slower than its topic sends each reading five times (the x-io
    # recording's does, four of every five at 100 Hz): every message is calibrated and
    # published, the calibrator learns each reading once, and without covariances the
    # noise is measured on the distinct readings (held ones have no noise of their own).
    from calib3d_ros.ros.conversions import make_magnetic_field
    from test_node_stream import header
    stream = make_stream(default_truth(), duration_s=30.0, seed=5)
    results = {}
    for repeats in (1, 5):
        processor = CalibrationProcessor({'calibration_file': ''})
        published = 0
        for index, t in enumerate(stream.mag_t):
            for copy in range(repeats):
                out = processor.on_mag(make_magnetic_field(
                    header(t + 0.05 * copy / repeats), stream.mag_raw[index], np.zeros((3, 3))))
                published += out is not None
        processor.flush()
        channel = processor.channels['mag']
        assert published == repeats * len(stream.mag_t)
        assert channel.calibrator.samples_seen == len(stream.mag_t)
        assert channel.held == (repeats - 1) * len(stream.mag_t)
        now = stream.mag_t[-1]
        values = values_of(statuses(processor, now, {'accel': None, 'gyro': None, 'mag': now})[
            'calib3d: mag'])
        assert values['samples_held'] == str(channel.held)
        results[repeats] = (channel.measured_noise(), channel.applied.offset.tolist())
    assert results[5][0] == pytest.approx(results[1][0], rel=1e-9)
    assert results[5][1] == results[1][1]


def test_a_held_accelerometer_reading_is_learnt_from_once():
    # The LSM303DLH at its firmware's 50 Hz in a 100 Hz IMU stream sends each reading
    # twice, with a new gyro rate each time: every message is calibrated and published,
    # the accelerometer learns each reading once, the gyro every rate.
    stream = make_stream(default_truth(), duration_s=20.0, seed=6)
    processor = CalibrationProcessor({'calibration_file': ''})
    published = 0
    for index, t in enumerate(stream.imu_t):
        accel = stream.accel_raw[index - index % 2]
        published += processor.on_imu(imu_message(t, accel, stream.gyro_raw[index])) is not None
    processor.flush()
    accel, gyro = processor.channels['accel'], processor.channels['gyro']
    assert published == len(stream.imu_t)
    assert accel.held == len(stream.imu_t) // 2
    assert accel.calibrator.samples_seen == len(stream.imu_t) - accel.held
    assert gyro.calibrator.samples_seen == len(stream.imu_t)
    now = stream.imu_t[-1]
    values = values_of(statuses(processor, now, {'accel': now, 'gyro': now, 'mag': None})[
        'calib3d: accel'])
    assert values['samples_held'] == str(accel.held)


@pytest.mark.parametrize('data', [b'', b'\x00\x01\x00\x00garbage', bytes(range(256)) * 3])
def test_bytes_that_are_no_message_are_counted_and_shown_not_dropped_silently(data):
    # The node and replay take serialized bytes; undecodable ones used to vanish: no count,
    # no status, a replay of a bag of them said nothing.
    from calib3d_ros.ros.cdr_messages import calibrate_imu_cdr, calibrate_mag_cdr
    processor = CalibrationProcessor({'calibration_file': ''})
    assert calibrate_imu_cdr(processor, data) is None
    assert calibrate_mag_cdr(processor, data) is None
    assert [processor.channels[s].skipped['undecodable'] for s in ('accel', 'gyro', 'mag')] \
        == [1, 1, 1]
    statuses = processor.diagnostic_statuses(10.0, {'imu': 10.0, 'mag': 10.0})
    for level, _, message, _, values in statuses[:3]:
        assert level == DiagnosticStatus.WARN and '1 undecodable' in message
        assert dict(values)['skipped_undecodable'] == '1'


def test_a_compass_replaced_by_a_planar_one_is_learnt_afresh_in_its_dimension():
    # Found in review (session 25): adopted, the planar compass went to a new calibrator
    # together with the 3D readings still queued; the first of them set its dimension, and
    # every planar reading after it was refused (the real calibrators, replay's batch).
    solid = make_stream(default_truth(), duration_s=10.0, seed=6)
    flat = make_stream(default_truth(planar=True), duration_s=60.0, seed=7, planar=True)
    processor = CalibrationProcessor({'calibration_file': ''}, learn_batch=16)
    for k in range(37):
        processor.on_mag(mag_message(solid.mag_t[k], solid.mag_raw[k]))
    start = solid.mag_t[36] + 0.05 - flat.mag_t[0]
    outputs = [processor.on_mag(mag_message(start + t, field))
               for t, field in zip(flat.mag_t, flat.mag_raw)]
    processor.flush()
    channel = processor.channels['mag']
    assert channel.skipped['dimension_changed'] == 20
    assert all(out is not None for out in outputs[20:])
    assert channel.applied.planar and channel.calibrator.state == 'converged'


def test_reset_while_frozen_says_that_raw_values_pass_through(tmp_path):
    # Frozen, then reset: raw values went out and nothing was learnt, under a level OK
    # "frozen: adaptation stopped, calibration kept" (the real calibrators, not the fakes).
    truth = default_truth()
    save_calibration(tmp_path / 'calibration.yaml', {'accel': truth.accel, 'gyro': truth.gyro,
                                                     'mag': truth.mag})
    processor = CalibrationProcessor({'calibration_file': str(tmp_path / 'calibration.yaml')})
    stream = make_stream(truth, duration_s=4.0, seed=6)
    processor.freeze(True)
    assert 'still frozen' in processor.reset()
    feed(processor, stream)
    processor.flush()
    end = stream.imu_t[-1]
    found = statuses(processor, end, {'imu': end, 'mag': end})
    for sensor in ('accel', 'gyro', 'mag'):
        status = found[f'calib3d: {sensor}']
        assert status.level == DiagnosticStatus.WARN, sensor
        assert status.message.startswith('frozen with no calibration'), status.message
    processor.freeze(False)
    assert 'still frozen' not in processor.reset()


def test_each_board_gets_its_own_file_and_another_boards_file_is_warned_about(
        tmp_path, monkeypatch):
    # By default two boards (/hip, /wrist) shared one file: the second loaded the first's
    # calibration without a word, and the last to save overwrote the other's.
    from calib3d_ros.ros.calibration_processor import DEFAULT_CALIBRATION_FILE
    from calib3d_ros.storage.calibration_file import calibration_file_path
    monkeypatch.delenv('ROS_HOME', raising=False)
    assert calibration_file_path(DEFAULT_CALIBRATION_FILE, '/wrist') == \
        '~/.ros/calib3d_ros/wrist/calibration.yaml'
    for root in ('/', ''):
        assert calibration_file_path(DEFAULT_CALIBRATION_FILE, root) == \
            '~/.ros/calib3d_ros/calibration.yaml'
    # However the namespace is written (found in review: 'wrist' gave calib3d_roswrist).
    for wrist in ('wrist', '/wrist/', 'wrist/'):
        assert calibration_file_path(DEFAULT_CALIBRATION_FILE, wrist) == \
            '~/.ros/calib3d_ros/wrist/calibration.yaml'
    # ~/.ros is the ROS home's default: ROS_HOME moves the file as it moves the logs.
    monkeypatch.setenv('ROS_HOME', '/var/robot/ros/')
    assert calibration_file_path(DEFAULT_CALIBRATION_FILE, '/wrist') == \
        '/var/robot/ros/calib3d_ros/wrist/calibration.yaml'
    assert calibration_file_path('~/.rosy/c.yaml', '') == '~/.rosy/c.yaml'
    monkeypatch.delenv('ROS_HOME')
    template = str(tmp_path) + '{namespace}/calibration.yaml'
    hip = make_processor(calibration_file=template, hardware_id='/hip')
    hip.load({'mag': default_truth().mag})
    assert hip.save()[0] and (tmp_path / 'hip' / 'calibration.yaml').is_file()
    wrist = make_processor(calibration_file=template, hardware_id='/wrist')
    assert wrist.calibration_file == str(tmp_path / 'wrist' / 'calibration.yaml')
    assert wrist.estimates()['mag'].model == 'identity' and wrist.file_level == 'OK'
    # Pointed at the hip's file on purpose: loaded, and the file's status says whose it is.
    shared = make_processor(calibration_file=str(tmp_path / 'hip' / 'calibration.yaml'),
                            hardware_id='/wrist')
    assert shared.estimates()['mag'].model != 'identity'
    assert shared.file_level == 'WARN' and 'saved by the board in /hip' in shared.file_message
    for same_board in ('/hip', 'hip', '/hip/'):
        same = make_processor(calibration_file=str(tmp_path / 'hip' / 'calibration.yaml'),
                              hardware_id=same_board)
        assert same.file_level == 'OK', same_board
