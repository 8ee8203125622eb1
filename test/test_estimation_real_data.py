"""
The estimator on real recordings from ../shared/data (sources and licences in SOURCE.txt).

imucal (MIT): six static poses against its reference Ferraris calibration; imu_tk (BSD-2):
static poses in raw counts with local g = 9.81744; ck_explorer (Apache-2.0): a strongly
hard-iron magnetometer; x-io Fusion (MIT): a yaw-mostly recording that must come out as
low coverage, not as a confident full fit.
"""
import csv
import json

from calib3d_ros.estimation.ellipsoid_fit import fit_calibration
from calib3d_ros.estimation.static_detector import StaticDetector
import numpy as np


def test_imucal_static_poses_match_the_reference(shared_data):
    folder = shared_data / 'imucal_ferraris'
    with open(folder / 'annotated_session.csv', newline='') as stream:
        rows = [row for row in csv.DictReader(stream) if row['part'].endswith(('_p', '_a'))]
    samples = np.array([[float(row[f'acc_{axis}']) for axis in 'xyz'] for row in rows])
    reference = json.loads((folder / 'reference_cal_annotated_session.json').read_text())
    estimate = fit_calibration(samples, 'accel', field=9.81)
    assert estimate.accepted
    assert estimate.model == 'axis'  # six poses identify the axis gains, not a full matrix
    # The reference's own model adds a misalignment rotation, so allow 1 a.u. (~5 mm/s^2).
    assert np.allclose(estimate.offset, reference['b_a'], atol=1.0)
    gains = np.diag(estimate.matrix) * np.diag(reference['K_a'])
    assert np.allclose(gains, 1.0, atol=2e-3)
    assert estimate.coverage < 0.3 and 'coverage' in estimate.reason


def test_imu_tk_static_poses_in_counts(shared_data):
    data = np.loadtxt(shared_data / 'imu_tk_xsens' / 'xsens_acc.mat')
    times, counts = data[:, 0], data[:, 1:4]
    # imu_tk's rule: still means a variance near that of the initial 50 s still interval.
    initial_std = float(np.sqrt(np.sum(counts[times < 50.0].var(axis=0))))
    detector = StaticDetector(accel_std=3.0 * initial_std, gyro_std=1.0, window_s=0.5,
                              min_duration_s=1.0)
    still = np.array([detector.update(t, sample) for t, sample in zip(times, counts)])
    assert 0.2 < still.mean() < 0.6
    estimate = fit_calibration(counts[still], 'accel', field=9.81744)
    assert estimate.accepted
    assert estimate.model == 'full'
    magnitudes = np.linalg.norm(estimate.apply(counts[still]), axis=1)
    assert np.std(magnitudes) / 9.81744 < 0.002
    assert np.allclose(estimate.offset, 32768.0, rtol=0.02)


def test_ck_explorer_hard_iron_spread(shared_data):
    data = np.loadtxt(shared_data / 'ck_explorer_acc_mag' / 'acc_mag_log.csv', delimiter=',',
                      skiprows=1)
    field = data[:, 3:6]
    raw = np.linalg.norm(field, axis=1)
    assert np.std(raw) / np.mean(raw) > 0.3
    estimate = fit_calibration(field, 'mag')
    assert estimate.accepted and estimate.model == 'full'
    assert estimate.coverage > 0.9
    calibrated = np.linalg.norm(estimate.apply(field), axis=1)
    assert np.std(calibrated) / np.mean(calibrated) < 0.015


def test_xio_yaw_only_is_reported_as_low_coverage(shared_data):
    data = np.loadtxt(shared_data / 'xio_fusion_sensor_data' / 'sensor_data.csv',
                      delimiter=',', skiprows=1)
    estimate = fit_calibration(data[:, 7:10], 'mag')
    assert estimate.model != 'full'
    assert estimate.coverage < 0.4
    assert 'low coverage' in estimate.reason and 'rotate about' in estimate.reason
    gated = fit_calibration(data[:, 7:10], 'mag', gates={'min_coverage': 0.5})
    assert gated.status == 'rejected' and gated.reason.startswith('coverage')
