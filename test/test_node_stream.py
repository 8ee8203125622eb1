"""
A distorted IMU + magnetometer stream with known truth, for the node and replay tests.

The board turns between random orientations and holds each one (so the accelerometer has
quasi-static samples); raw readings are the true ones pushed through the inverse of a known
calibration, ``raw = inv(matrix) @ true + offset``, plus noise. Also tests itself.
"""
from dataclasses import dataclass

from builtin_interfaces.msg import Time
from calib3d_ros.estimation.calibration_model import CalibrationEstimate
from calib3d_ros.ros.conversions import make_imu, make_magnetic_field, seconds_to_stamp
import numpy as np
from scipy.spatial.transform import Rotation, Slerp
from std_msgs.msg import Header

GRAVITY = 9.80665
EARTH_FIELD_ENU = np.array([0.0, 20e-6, -45e-6])


@dataclass
class StreamTruth:
    """True calibrations (raw -> SI) of the stream's three sensors."""

    accel: CalibrationEstimate
    gyro: CalibrationEstimate
    mag: CalibrationEstimate


def default_truth(planar=False):
    """Return a distorted board: accel offset/scale, gyro bias, mag hard + soft iron."""
    accel = CalibrationEstimate(
        sensor='accel', model='full', offset=[0.35, -0.25, 0.4],
        matrix=np.diag([1.04, 0.97, 1.02]), field=GRAVITY)
    gyro = CalibrationEstimate(
        sensor='gyro', model='gyro', offset=[0.02, -0.015, 0.01], matrix=np.eye(3), field=0.0)
    soft_iron = np.array([[1.15, 0.05, 0.02], [0.05, 0.9, -0.03], [0.02, -0.03, 1.05]])
    mag_offset = np.array([12e-6, -8e-6, 5e-6])
    if planar:
        mag = CalibrationEstimate(sensor='mag', model='ellipse', offset=mag_offset[:2],
                                  matrix=soft_iron[:2, :2],
                                  field=float(np.hypot(*EARTH_FIELD_ENU[:2])))
    else:
        mag = CalibrationEstimate(sensor='mag', model='full', offset=mag_offset,
                                  matrix=soft_iron, field=float(np.linalg.norm(EARTH_FIELD_ENU)))
    return StreamTruth(accel=accel, gyro=gyro, mag=mag)


@dataclass
class StreamArrays:
    """Sampled stream: IMU times and raw accel/gyro, mag times and raw field, true values."""

    imu_t: np.ndarray
    accel_raw: np.ndarray
    gyro_raw: np.ndarray
    accel_true: np.ndarray
    gyro_true: np.ndarray
    mag_t: np.ndarray
    mag_raw: np.ndarray
    mag_true: np.ndarray


def make_stream(truth, duration_s=60.0, imu_rate=100.0, mag_rate=20.0, seed=0,
                hold_s=0.6, turn_s=0.6, start_s=1000.0, planar=False):
    """Return ``StreamArrays`` of random turns and holds (planar: turns about z only)."""
    rng = np.random.default_rng(seed)
    segments = int(np.ceil(duration_s / (hold_s + turn_s))) + 2
    if planar:
        keys = Rotation.from_euler('z', rng.uniform(-np.pi, np.pi, (segments, 1)))
    else:
        keys = Rotation.random(segments, random_state=rng.integers(1 << 31))
    key_times, rotations = [], []
    t = 0.0
    for index in range(segments):
        key_times.extend([t, t + hold_s])
        rotations.extend([keys[index], keys[index]])
        t += hold_s + turn_s
    slerp = Slerp(np.array(key_times), Rotation.concatenate(rotations))
    imu_rel = np.arange(0.0, duration_s, 1.0 / imu_rate)
    mag_rel = np.arange(0.0, duration_s, 1.0 / mag_rate)
    imu_attitude = slerp(imu_rel)
    step = 1e-3
    delta = slerp(imu_rel + step) * imu_attitude.inv()
    # Body-frame angular rate: the increment expressed in body axes over the step.
    gyro_true = (imu_attitude.inv() * delta * imu_attitude).as_rotvec() / step
    accel_true = imu_attitude.inv().apply([0.0, 0.0, GRAVITY])
    mag_true = slerp(mag_rel).inv().apply(EARTH_FIELD_ENU)
    accel_raw = _distort(truth.accel, accel_true) + rng.normal(0.0, 0.01, accel_true.shape)
    gyro_raw = gyro_true + truth.gyro.offset + rng.normal(0.0, 0.002, gyro_true.shape)
    if planar:
        mag_xy = _distort(truth.mag, mag_true[:, :2]) + rng.normal(
            0.0, 0.1e-6, (len(mag_rel), 2))
        mag_raw = np.column_stack([mag_xy, np.full(len(mag_rel), np.nan)])
    else:
        mag_raw = _distort(truth.mag, mag_true) + rng.normal(0.0, 0.1e-6, mag_true.shape)
    return StreamArrays(start_s + imu_rel, accel_raw, gyro_raw, accel_true, gyro_true,
                        start_s + mag_rel, mag_raw, mag_true)


def _distort(estimate, true_values):
    return true_values @ np.linalg.inv(estimate.matrix).T + estimate.offset


def header(t, frame_id='imu_link'):
    """Return a Header stamped ``t`` seconds."""
    return Header(stamp=seconds_to_stamp(t), frame_id=frame_id)


def imu_message(t, accel, gyro, frame_id='imu_link'):
    """Return a raw Imu message with a small known covariance."""
    return make_imu(header(t, frame_id), accel, gyro, np.eye(3) * 1e-4, np.eye(3) * 4e-6)


def mag_message(t, field, frame_id='imu_link'):
    """Return a raw MagneticField message (tesla)."""
    return make_magnetic_field(header(t, frame_id), field, np.eye(3) * 1e-14)


def messages(stream, frame_id='imu_link'):
    """Yield ``('imu' | 'mag', message)`` of the stream in stamp order."""
    imu_index = mag_index = 0
    while imu_index < len(stream.imu_t) or mag_index < len(stream.mag_t):
        take_mag = mag_index < len(stream.mag_t) and (
            imu_index >= len(stream.imu_t) or stream.mag_t[mag_index] <= stream.imu_t[imu_index])
        if take_mag:
            yield 'mag', mag_message(stream.mag_t[mag_index], stream.mag_raw[mag_index],
                                     frame_id)
            mag_index += 1
        else:
            yield 'imu', imu_message(stream.imu_t[imu_index], stream.accel_raw[imu_index],
                                     stream.gyro_raw[imu_index], frame_id)
            imu_index += 1


def direction_error_deg(calibrated, true_values):
    """Return the angles (degrees) between calibrated and true vectors, row by row."""
    calibrated = np.asarray(calibrated, dtype=float)
    true_values = np.asarray(true_values, dtype=float)
    cosine = np.sum(calibrated * true_values, axis=1) / (
        np.linalg.norm(calibrated, axis=1) * np.linalg.norm(true_values, axis=1))
    return np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0)))


def test_truth_inverts_the_distortion():
    truth = default_truth()
    stream = make_stream(truth, duration_s=5.0, seed=1)
    accel_back = truth.accel.apply(stream.accel_raw)
    assert np.max(np.abs(np.linalg.norm(accel_back, axis=1) - GRAVITY)) < 0.1
    mag_back = truth.mag.apply(stream.mag_raw)
    assert np.max(direction_error_deg(mag_back, stream.mag_true)) < 1.0
    raw_error = direction_error_deg(stream.mag_raw, stream.mag_true)
    assert np.median(raw_error) > 5.0


def test_gyro_truth_integrates_to_the_attitude():
    stream = make_stream(default_truth(), duration_s=3.0, imu_rate=200.0, seed=2)
    attitude = Rotation.identity()
    for rate in stream.gyro_true[:-1]:
        attitude = attitude * Rotation.from_rotvec(rate / 200.0)
    # Gravity seen in the body frame must follow the attitude integrated from the rates.
    predicted = attitude.inv().apply(stream.accel_true[0])
    angle = direction_error_deg(predicted[None, :], stream.accel_true[-1:])[0]
    assert angle < 3.0


def test_messages_come_in_stamp_order_and_planar_has_nan_z():
    stream = make_stream(default_truth(planar=True), duration_s=2.0, seed=3, planar=True)
    stamps, kinds = [], set()
    for kind, msg in messages(stream):
        stamps.append(msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9)
        kinds.add(kind)
        if kind == 'mag':
            assert np.isnan(msg.magnetic_field.z) and np.isfinite(msg.magnetic_field.x)
    assert kinds == {'imu', 'mag'} and np.all(np.diff(stamps) >= 0)
    assert isinstance(header(1.5).stamp, Time)
