"""Chip error models: the true calibration maps the raw values back to the truth."""
from calib3d_ros.protocols import chip_models
from calib3d_ros.simulation import sensor_errors
from calib3d_ros.simulation.scenarios import simulate_scenario
import numpy as np
import pytest


@pytest.fixture(scope='module')
def loop():
    return simulate_scenario('hip_walk_loop', 5, duration_s=60)


def calibrated_error(recording, sensor, raw, truth, temperature_rows):
    estimate = recording.true_calibration[sensor]
    model = recording.error_models[sensor]
    drift = model.offset_at(recording.temperature_c[temperature_rows]) - model.offset
    return estimate.apply(raw - drift) - truth


def test_accel_and_gyro_return_to_truth_within_noise_and_quantisation(loop):
    truth = loop.truth
    rows = np.arange(loop.imu_t.size)
    accel_error = calibrated_error(loop, 'accel', loop.accel, truth.specific_force_body, rows)
    gyro_error = calibrated_error(loop, 'gyro', loop.gyro, truth.angular_velocity_body, rows)
    # Remaining: white noise and a quantisation step, plus the scale drift (1e-4/K, < 1e-3).
    accel_lsb = loop.chips['accel'].si_per_count
    assert np.abs(np.mean(accel_error, axis=0)).max() < 0.01
    assert np.std(accel_error) == pytest.approx(
        np.hypot(loop.chips['accel'].noise_std_si, accel_lsb / np.sqrt(12)), rel=0.25)
    assert np.abs(np.mean(gyro_error, axis=0)).max() < 0.003
    assert np.std(gyro_error) < 2 * loop.chips['gyro'].noise_std_si


def test_mag_returns_to_the_earth_field(loop):
    rows = np.searchsorted(loop.imu_t, loop.mag_t - 1e-9)
    field = loop.truth.rotation[rows].inv().apply(loop.earth_field_enu)
    error = loop.true_calibration['mag'].apply(loop.mag) - field
    assert np.abs(error).max() < 0.01 * 49.5e-6 + 1e-6  # held / interpolated samples + noise
    assert np.linalg.norm(loop.earth_field_enu) == pytest.approx(49.5e-6)
    inclination = np.degrees(np.arcsin(-loop.earth_field_enu[2] / 49.5e-6))
    assert inclination == pytest.approx(68.0)


def test_error_magnitudes_are_datasheet_plausible():
    offsets = {'accel': [], 'gyro': [], 'mag': []}
    for seed in range(12):
        recording = simulate_scenario('hip_out_and_back', seed, duration_s=5)
        for sensor in offsets:
            offsets[sensor].append(recording.true_calibration[sensor].offset)
    accel_mg = np.abs(offsets['accel']) / chip_models.STANDARD_GRAVITY * 1000
    gyro_dps = np.degrees(np.abs(offsets['gyro']))
    mag_ut = np.abs(offsets['mag']) * 1e6
    assert 10 < np.median(accel_mg) < 50
    assert 0.7 < np.median(gyro_dps) < 3.0
    assert 5 < np.median(mag_ut) < 30


def test_2d_compass_is_planar_with_nan_z():
    recording = simulate_scenario('compass_2d_walk', 2, duration_s=30)
    assert recording.board == 'bodyguard'
    assert np.isnan(recording.mag[:, 2]).all() and np.isfinite(recording.mag[:, :2]).all()
    calibration = recording.true_calibration['mag']
    assert calibration.planar and calibration.model == 'ellipse'
    assert np.diff(recording.mag_t).mean() == pytest.approx(0.1)
    rows = np.searchsorted(recording.imu_t, recording.mag_t - 1e-9)
    field = recording.truth.rotation[rows].inv().apply(recording.earth_field_enu)[:, :2]
    error = calibration.apply(recording.mag[:, :2]) - field
    noise = recording.chips['mag'].noise_std_si
    assert np.abs(error.mean(axis=0)).max() < 0.2 * noise
    assert np.std(error) == pytest.approx(np.hypot(noise, noise / np.sqrt(12)), rel=0.25)


def test_temperature_step_moves_the_gyro_offset():
    recording = simulate_scenario('bias_step', 3)
    temperature = recording.temperature_c
    assert temperature.max() - temperature.min() > 8.0
    calibration = recording.true_calibration['gyro']
    change = np.asarray(calibration.extra['offset_end']) - calibration.offset
    coefficient = np.asarray(calibration.extra['offset_per_kelvin'])
    assert change == pytest.approx(coefficient * (temperature[-1] - temperature[0]))
    assert np.degrees(np.abs(change)).max() > 0.2


def test_magnet_event_raises_the_field_only_while_it_is_there():
    recording = simulate_scenario('magnetic_disturbance', 1)
    start = recording.metadata['disturbance_start_s']
    rows = np.searchsorted(recording.imu_t, recording.mag_t - 1e-9)
    field = recording.truth.rotation[rows].inv().apply(recording.earth_field_enu)
    extra = np.linalg.norm(recording.true_calibration['mag'].apply(recording.mag) - field,
                           axis=1)
    during = (recording.mag_t > start + 2) & (recording.mag_t < start + 13)
    outside = (recording.mag_t < start - 1) | (recording.mag_t > start + 16)
    assert np.percentile(extra[outside], 99) < 2e-6
    assert extra[during].min() > 35e-6  # the 40 uT magnet


def test_saturation_and_temperature_model():
    t = np.linspace(0, 100, 1001)
    temperature = sensor_errors.board_temperature(t, ambient_c=20.0, self_heating_k=0.0,
                                                  ambient_steps=((50.0, -10.0),))
    assert temperature[0] == 20.0 and temperature[400] == 20.0
    assert temperature[-1] == pytest.approx(20.0 - 10.0 * (1 - np.exp(-50 / 40)), abs=1e-9)
    chip = chip_models.Lsm303dlhAccel(range_g=2)
    model = sensor_errors.SensorErrorModel(
        'accel', chip, np.eye(3), np.zeros(3), np.zeros(3), np.zeros(3))
    raw, counts = model.measure(np.array([[50.0, 0.0, -50.0]]), np.array([25.0]),
                                np.random.default_rng(0))
    assert counts.tolist() == [[2047, 0, -2048]]
