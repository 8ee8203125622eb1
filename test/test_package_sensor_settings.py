"""
Each sensor's parameters are the settings its calibrator reads: no knob that does nothing.

The calibrators run on the real estimator, inline, over distorted 3D and planar streams;
a configuration class that records every attribute read tells what they use.
"""
from dataclasses import replace

from calib3d_ros.estimation.calibration_model import SENSORS
from calib3d_ros.estimation.calibrator_config import CalibratorConfig
from calib3d_ros.estimation.online_calibrator import GyroCalibrator, OnlineCalibrator
from calib3d_ros.estimation.tilt_tracking import planar_fit_arguments
from calib3d_ros.ros import calibration_processor
from calib3d_ros.ros.bag_replay import parse_parameters_file
from calib3d_ros.ros.calibration_processor import (
    CalibrationProcessor, default_parameters, ProcessorConfigError)
import numpy as np
import pytest
from test_node_stream import default_truth, make_stream, messages

SETTINGS = {name for sensor in ('accel', 'gyro', 'mag')
            for name in CalibratorConfig.setting_names(sensor)}


class RecordingConfig(CalibratorConfig):
    """CalibratorConfig noting, per sensor, which of its settings are read."""

    reads = {'accel': set(), 'gyro': set(), 'mag': set()}
    # Off while the processor builds and checks configurations (validate and
    # dataclasses.replace read every field): on only while the calibrators work.
    recording = False

    def __getattribute__(self, name):
        """Note a read of a setting, then read it."""
        if name in SETTINGS and RecordingConfig.recording:
            RecordingConfig.reads[object.__getattribute__(self, 'sensor')].add(name)
        return object.__getattribute__(self, name)

    def validate(self):
        """Check every field, unrecorded."""
        return _unrecorded(super().validate)


def _unrecorded(function, *args, **kwargs):
    recording, RecordingConfig.recording = RecordingConfig.recording, False
    try:
        return function(*args, **kwargs)
    finally:
        RecordingConfig.recording = recording


def _read_settings(monkeypatch):
    for reads in RecordingConfig.reads.values():
        reads.clear()
    monkeypatch.setattr(calibration_processor, 'replace',
                        lambda *args, **kwargs: _unrecorded(replace, *args, **kwargs))
    api = (RecordingConfig, OnlineCalibrator, GyroCalibrator)
    for planar in (False, True):
        RecordingConfig.recording = True
        try:
            processor = CalibrationProcessor(
                {'calibration_file': '', 'mag': {'refit_period_s': 0.5},
                 'accel': {'refit_period_s': 0.5}}, api=api, load_file=False)
            stream = make_stream(default_truth(planar), duration_s=20.0, seed=31,
                                 planar=planar)
            for kind, msg in messages(stream):
                assert (processor.on_imu(msg) if kind == 'imu'
                        else processor.on_mag(msg)) is not None
            processor.flush()
            processor.diagnostics(1020.0, {'imu': 1020.0, 'mag': 1020.0})
        finally:
            RecordingConfig.recording = False
        assert processor.estimates()['mag'].model != 'identity'
    return {sensor: set(reads) for sensor, reads in RecordingConfig.reads.items()}


def test_every_setting_read_is_a_parameter_and_the_gyro_has_no_idle_ones(monkeypatch):
    reads = _read_settings(monkeypatch)
    params = default_parameters()
    for sensor, names in reads.items():
        offered = set(CalibratorConfig.setting_names(sensor))
        assert names <= offered, (sensor, names - offered)
        assert offered <= set(params[sensor]), sensor
    # The gyro's calibrator fits no ellipsoid: every setting it is offered, it uses.
    assert reads['gyro'] == set(CalibratorConfig.setting_names('gyro'))
    assert not {'known_field', 'model', 'min_coverage', 'bias_correction'} & set(
        params['gyro'])
    assert 'planar_inclination' not in params['accel']
    # The magnetometer's tilt prior is read when a 2D compass window has ups (a walk).
    config = RecordingConfig.default('mag')
    RecordingConfig.recording = True
    try:
        assert planar_fit_arguments(np.tile([0.0, 0.0, 1.0], (5, 1)), config)[
            'inclination_prior'] == (config.planar_inclination,
                                     config.planar_inclination_sigma)
    finally:
        RecordingConfig.recording = False
    assert {'planar_inclination', 'planar_inclination_sigma'} <= RecordingConfig.reads['mag']


def test_a_setting_the_sensor_does_not_read_is_refused_by_the_processor_and_skipped_by_replay(
        tmp_path):
    with pytest.raises(ProcessorConfigError, match='gyro.known_field is not a parameter'):
        CalibrationProcessor({'calibration_file': '', 'gyro': {'known_field': 1.0}},
                             load_file=False)
    # A parameter dump of an earlier version declared it: replay leaves it out and says so.
    dump = tmp_path / 'dump.yaml'
    dump.write_text('calibration_node:\n  ros__parameters:\n    gyro:\n'
                    '      known_field: 0.0\n      window_size: 2000\n'
                    '    accel:\n      planar_inclination: 1.183\n')
    warnings = []
    assert parse_parameters_file(dump, warnings) == {'gyro': {'window_size': 2000}}
    assert len(warnings) == 2
    assert "'gyro.known_field' is ignored: the gyro calibrator has no such setting" \
        in warnings[0]
    assert 'accel.planar_inclination' in warnings[1]


def test_every_numeric_setting_declares_a_range_that_validation_accepts_throughout():
    # ``ros2 param describe`` shows the declared range: every value in it must be usable
    # (min_samples was declared from 0 and disturbance_tolerance up to 1e300, both refused).
    from calib3d_ros.ros.calibration_node import SENSOR_PARAMETERS
    for sensor in SENSORS:
        config = CalibratorConfig.default(sensor)
        for name in CalibratorConfig.setting_names(sensor):
            value = getattr(config, name)
            if isinstance(value, (bool, str)):
                continue
            limits = SENSOR_PARAMETERS[name][1]
            assert limits is not None, (sensor, name)
            low, high = limits
            assert low <= value <= high, (sensor, name, value)
            for end in (low, high):
                # (min_samples is bounded by the window too: the two are tried together.)
                extra = {'window_size': end} if name == 'min_samples' else {
                    'min_samples': min(config.min_samples, end)} \
                    if name == 'window_size' else {}
                replace(config, **{name: type(value)(end)}, **extra).validate()


def test_every_numeric_setting_at_its_range_ends_runs_a_stream_to_finite_output():
    # A static_gyro_std of 1e300 (in its declared range then) stopped the node inside its
    # parameter callback, a mag.known_field of 1e200 at the next message (OverflowError),
    # and an uncalibrated_offset_sigma of 1e155 published no IMU message at all.
    from calib3d_ros.ros.calibration_node import SENSOR_PARAMETERS
    stream = make_stream(default_truth(), duration_s=4.0, imu_rate=50.0, seed=3)
    tried = 0
    for sensor in SENSORS:
        for name in CalibratorConfig.setting_names(sensor):
            value = getattr(CalibratorConfig.default(sensor), name)
            if isinstance(value, (bool, str)) or name == 'saturation':
                continue  # (a saturation of 1e-12 drops every message as absurd: its job)
            default_min_samples = CalibratorConfig.default(sensor).min_samples
            for end in SENSOR_PARAMETERS[name][1]:
                block = {name: type(value)(end)}
                if name in ('window_size', 'min_samples'):
                    # (min_samples is bounded by the window: the two go together.)
                    block = {'window_size': max(10, int(end)),
                             'min_samples': min(default_min_samples, int(end))}
                processor = CalibrationProcessor({'calibration_file': '', sensor: block},
                                                 load_file=False)
                mag_index = published = 0
                for i, t in enumerate(stream.imu_t):
                    while mag_index < len(stream.mag_t) and stream.mag_t[mag_index] <= t:
                        out = processor.calibrate_mag(stream.mag_t[mag_index], 'imu_link',
                                                      stream.mag_raw[mag_index],
                                                      np.eye(3) * 1e-14)
                        assert out is not None and all(np.isfinite(o).all() for o in out)
                        mag_index += 1
                        published += 1
                    out = processor.calibrate_imu(t, 'imu_link', stream.accel_raw[i],
                                                  stream.gyro_raw[i], np.eye(3) * 1e-4,
                                                  np.eye(3) * 4e-6)
                    assert out is not None and all(np.isfinite(o).all() for o in out), (
                        sensor, name, end)
                    published += 1
                processor.flush()
                statuses = processor.diagnostic_statuses(stream.imu_t[-1], {
                    'imu': stream.imu_t[-1], 'mag': stream.imu_t[-1]})
                assert not any('nan' in text for status in statuses
                               for text in [status[2]] + [v for _, v in status[4]]), (
                    sensor, name, end)
                assert published == len(stream.imu_t) + len(stream.mag_t)
                tried += 1
    assert tried > 60
    with pytest.raises(ValueError, match='static_gyro_std must be at most 1e[+]50, not 1e[+]300'):
        replace(CalibratorConfig.default('gyro'), static_gyro_std=1e300).validate()
