"""The tilt-compensated planar fit (ups given): synthetic hip-worn 2D compass with sway."""
from calib3d_ros.estimation.ellipsoid_fit import fit_calibration
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

INCLINATION = np.radians(68.0)
H = 18.5  # horizontal field, uT (Berlin)
Q = -np.tan(INCLINATION)  # leakage V / H with V the up component of the field
FIELD_ENU = np.array([0.0, H, Q * H])
OFFSET = np.array([3.4, -5.9])
NOISE = 0.4  # uT per axis: the HMC6352's one count
MOUNT_DEG = (-3.0, -2.0)


def hip_compass_walk(rng, count=600, sway_deg=1.5, matrix=np.eye(2), noise=NOISE):
    """Return (raw (N, 2), unit ups (N, 3), true horizontal directions (N, 2))."""
    yaw = np.linspace(0.0, 2.0 * np.pi, count, endpoint=False) + rng.normal(
        scale=0.05, size=count)
    roll = np.radians(MOUNT_DEG[0] + sway_deg * rng.normal(size=count))
    pitch = np.radians(MOUNT_DEG[1] + sway_deg * rng.normal(size=count))
    rotation = Rotation.from_euler('ZYX', np.column_stack([yaw, pitch, roll]))
    body = rotation.inv().apply(FIELD_ENU)
    ups = rotation.inv().apply([0.0, 0.0, 1.0])
    north = rotation.inv().apply([0.0, 1.0, 0.0])
    noise = rng.normal(scale=noise, size=(count, 2))
    raw = body[:, :2] @ np.linalg.inv(matrix).T + OFFSET + noise
    return raw, ups, north[:, :2]


def test_sway_and_mounting_tilt_bias_the_plain_fit_not_the_tilt_fit():
    raw, ups, _ = hip_compass_walk(np.random.default_rng(1))
    plain = fit_calibration(raw, 'mag', planar=True, gates={'max_rms_residual': None})
    # The plain circle takes the constant leakage V u_xy of the mounting tilt as offset
    # and spreads the sway into its residual.
    leak = -Q * H * np.linalg.norm(np.radians(MOUNT_DEG))
    assert np.linalg.norm(plain.offset - OFFSET) > 0.7 * leak
    assert plain.rms_residual / plain.field > 0.05
    tilted = fit_calibration(raw, 'mag', planar=True, ups=ups)
    assert tilted.status == 'ok', tilted.reason
    assert np.all(np.abs(tilted.offset - OFFSET) < 4.0 * tilted.offset_stddev)
    assert np.linalg.norm(tilted.offset - OFFSET) < 0.15
    assert tilted.field == pytest.approx(H, rel=0.01)
    assert tilted.rms_residual == pytest.approx(NOISE, rel=0.2)
    extra = tilted.extra
    assert extra['tilt_compensated'] and extra['dropped_no_up'] == 0
    assert abs(extra['leakage'] - Q) < 4.0 * extra['leakage_stddev']
    assert extra['inclination_deg'] == pytest.approx(68.0, abs=4.0 * extra[
        'inclination_stddev_deg'])


def test_soft_iron_and_unit_agnostic():
    matrix = np.array([[1.04, 0.02], [0.02, 0.97]])
    raw, ups, north = hip_compass_walk(np.random.default_rng(2), matrix=matrix)
    estimate = fit_calibration(raw, 'mag', planar=True, ups=ups, model='ellipse')
    assert estimate.model == 'ellipse'
    assert np.linalg.norm(estimate.offset - OFFSET) < 0.15
    # The calibrated reading is the body x-y field H n_xy + V u_xy: its horizontal part
    # points along the true north.
    horizontal = estimate.apply(raw) - estimate.extra['leakage'] * estimate.field * ups[:, :2]
    cosine = np.sum(horizontal * north, axis=1) / np.linalg.norm(horizontal, axis=1) / (
        np.linalg.norm(north, axis=1))
    assert np.degrees(np.median(np.arccos(np.clip(cosine, -1.0, 1.0)))) < 1.0
    # Counts instead of uT, ups of any length: the same relative result.
    scale = 256.0 / 100.0
    counts = fit_calibration(raw * scale, 'mag', planar=True, ups=ups * 9.81, model='ellipse')
    assert np.allclose(counts.offset / scale, estimate.offset, atol=1e-6)
    assert counts.extra['leakage'] == pytest.approx(estimate.extra['leakage'], abs=1e-6)


def _circle_offset_bound(ups, north, radius, leakage, noise):
    """
    Return the Cramer-Rao covariance of the offset of ``x = c + R (w + q a)`` (circle).

    Each sample has its own heading ``phi`` (a nuisance parameter): ``w(phi)`` is the x-y
    part of the unit horizontal vector at ``phi``. Its information on (c, R, q) is that of
    the measurement with the direction along ``dx/dphi`` projected out.
    """
    def position(parameters, phi, up):
        centre, scale, q = parameters[:2], parameters[2], parameters[3]
        direction = np.array([np.cos(phi), np.sin(phi)])
        along = up[:2]
        metric = np.sqrt(direction @ direction + (direction @ along) ** 2 / up[2] ** 2)
        return centre + scale * (direction / metric + q * along)

    truth = np.array([OFFSET[0], OFFSET[1], radius, leakage])
    information = np.zeros((4, 4))
    step = 1e-6
    for up, heading in zip(ups, north):
        phi = np.arctan2(heading[1], heading[0])
        jacobian = np.column_stack([
            (position(truth + step * np.eye(4)[k], phi, up)
             - position(truth - step * np.eye(4)[k], phi, up)) / (2.0 * step)
            for k in range(4)])
        tangent = (position(truth, phi + step, up) - position(truth, phi - step, up)) / (
            2.0 * step)
        normal = np.array([-tangent[1], tangent[0]]) / np.linalg.norm(tangent)
        row = normal @ jacobian
        information += np.outer(row, row) / noise ** 2
    return np.linalg.inv(information)[:2, :2]


def test_offset_error_matches_the_reported_sigma_and_the_bound():
    errors, normalised, bounds, leakage_z = [], [], [], []
    for seed in range(30):
        raw, ups, north = hip_compass_walk(np.random.default_rng(100 + seed))
        estimate = fit_calibration(raw, 'mag', planar=True, ups=ups, model='circle')
        assert estimate.status == 'ok', estimate.reason
        error = estimate.offset - OFFSET
        errors.append(error)
        normalised.append(error / estimate.offset_stddev)
        leakage_z.append((estimate.extra['leakage'] - Q) / estimate.extra['leakage_stddev'])
        bounds.append(np.trace(_circle_offset_bound(ups, north, H, Q, NOISE)))
    rmse = np.sqrt(np.mean(np.sum(np.square(errors), axis=1)))
    bound = np.sqrt(np.mean(bounds))
    # Efficient (at the bound) and honest (error / reported 1-sigma has unit RMS).
    assert 0.75 < rmse / bound < 1.3
    assert np.all((0.7 < np.sqrt(np.mean(np.square(normalised), axis=0)))
                  & (np.sqrt(np.mean(np.square(normalised), axis=0)) < 1.35))
    assert 0.7 < np.sqrt(np.mean(np.square(leakage_z))) < 1.35


def test_little_sway_leaves_the_leakage_to_the_inclination_prior():
    raw, ups, _ = hip_compass_walk(np.random.default_rng(3), sway_deg=0.05)
    free = fit_calibration(raw, 'mag', planar=True, ups=ups)
    # With the tilt nearly constant, q trades off against the offset: both are wide.
    assert free.extra['leakage_stddev'] > 0.5
    assert np.max(free.offset_stddev) > 0.5
    prior = (np.radians(67.0), np.radians(3.0))
    held = fit_calibration(raw, 'mag', planar=True, ups=ups, inclination_prior=prior)
    assert held.extra['leakage_from_prior'] is True
    assert held.extra['inclination_prior_deg'] == pytest.approx(67.0)
    # Mostly the prior's (the data, 1-sigma 1.05 in q, pull it a little towards 68 deg).
    assert held.extra['inclination_deg'] == pytest.approx(67.0, abs=1.5)
    assert held.extra['leakage_stddev'] < np.radians(3.0) / np.cos(np.radians(67.0)) ** 2
    assert np.max(held.offset_stddev) < 0.5 * np.max(free.offset_stddev)
    assert np.all(np.abs(held.offset - OFFSET) < 4.0 * held.offset_stddev)
    # With sway the data outweigh a prior that is 2 deg off.
    raw, ups, _ = hip_compass_walk(np.random.default_rng(4))
    swaying = fit_calibration(raw, 'mag', planar=True, ups=ups,
                              inclination_prior=(np.radians(66.0), np.radians(3.0)))
    assert swaying.extra['leakage_from_prior'] is False
    assert swaying.extra['inclination_deg'] == pytest.approx(68.0, abs=1.0)


def test_samples_without_a_usable_up_are_dropped_and_counted():
    raw, ups, _ = hip_compass_walk(np.random.default_rng(5))
    ups = ups.copy()
    ups[:40] = np.nan
    ups[40:45] = [1.0, 0.0, 0.2]  # lying on its side: no heading from a 2D compass
    estimate = fit_calibration(raw, 'mag', planar=True, ups=ups)
    assert estimate.extra['dropped_no_up'] == 45
    assert estimate.samples_used <= len(raw) - 45
    assert np.linalg.norm(estimate.offset - OFFSET) < 0.2
    with_z = np.column_stack([raw, np.full(len(raw), np.nan)])
    assert np.allclose(fit_calibration(with_z, 'mag', planar=True, ups=ups).offset,
                       estimate.offset)


def test_residual_gate_of_a_tilt_fit_is_against_the_whole_field():
    raw, ups, _ = hip_compass_walk(np.random.default_rng(6), noise=1.0)
    passed = fit_calibration(raw, 'mag', planar=True, ups=ups,
                             gates={'max_rms_residual': 0.03})
    # 1 uT of noise is 5 % of H but 2 % of the whole field.
    assert passed.rms_residual / passed.field > 0.04
    assert passed.status == 'ok', passed.reason
    refused = fit_calibration(raw, 'mag', planar=True, ups=ups,
                              gates={'max_rms_residual': 0.01})
    assert refused.status == 'rejected'
    assert 'of the total field (tilt-compensated)' in refused.reason


def test_malformed_tilt_arguments_are_refused():
    raw, ups, _ = hip_compass_walk(np.random.default_rng(7), count=100)
    with pytest.raises(ValueError, match='ups'):
        fit_calibration(raw, 'mag', planar=True, ups=ups[:50])
    with pytest.raises(ValueError, match='ups'):
        fit_calibration(raw, 'mag', planar=True, ups=ups[:, :2])
    spatial = np.column_stack([raw, np.ones(len(raw))])
    with pytest.raises(ValueError, match='planar'):
        fit_calibration(spatial, 'mag', ups=ups)
    with pytest.raises(ValueError, match='needs ups'):
        fit_calibration(raw, 'mag', planar=True, inclination_prior=(1.2, 0.05))
    for prior in ((2.0, 0.05), (1.2, 0.0), (1.2,), 'steep'):
        with pytest.raises(ValueError, match='inclination_prior'):
            fit_calibration(raw, 'mag', planar=True, ups=ups, inclination_prior=prior)
    with pytest.raises(ValueError, match='gauss-newton'):
        fit_calibration(raw, 'mag', planar=True, ups=ups, inclination_prior=(1.2, 0.05),
                        refine='scipy')


def test_the_ups_own_error_is_in_the_offsets_sigma():
    # Ups from a tracker are off by a fraction of a degree, and that error times the
    # vertical field does not average out: given its size, the offset's 1-sigma holds it.
    rng = np.random.default_rng(7)
    raw, ups, _ = hip_compass_walk(rng)
    tilted = Rotation.from_rotvec(np.radians(0.6) * np.array([1.0, -1.0, 0.0]) / np.sqrt(2))
    off_ups = tilted.apply(ups)
    exact = fit_calibration(raw, 'mag', planar=True, ups=off_ups)
    informed = fit_calibration(raw, 'mag', planar=True, ups=off_ups, up_sigma=np.radians(0.6))
    assert np.allclose(informed.offset, exact.offset)
    error = np.abs(informed.offset - OFFSET)
    assert np.any(error > 3.0 * exact.offset_stddev)
    assert np.all(error < 2.5 * informed.offset_stddev)
    assert informed.extra['up_sigma_deg'] == pytest.approx(0.6)
