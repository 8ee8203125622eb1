"""Gravity as a reference for band fits: the up tracker, the ring, the tilt alignment."""
from calib3d_ros.estimation.calibrator_config import CalibratorConfig
from calib3d_ros.estimation.gravity_alignment import (
    MAX_TILT_ALIGNMENT_DEG, MIN_ALIGNED_SAMPLES, tilt_alignment, UpTracker)
from calib3d_ros.estimation.online_calibrator import OnlineCalibrator
from calib3d_ros.estimation.ring import ring_geometry
from calib3d_ros.simulation.scenarios import simulate_scenario
import numpy as np
from scipy.spatial.transform import Rotation

FIELD = 50e-6
DIP = np.radians(68.0)


def _ring(count, rng, tilt=None, noise=0.2e-6):
    """Field samples of a board turning about up = z; ``tilt`` turns the calibrated frame."""
    yaw = rng.uniform(0.0, 2.0 * np.pi, count)
    world = FIELD * np.array([np.cos(DIP), 0.0, -np.sin(DIP)])
    body = Rotation.from_rotvec(np.outer(yaw, [0.0, 0.0, 1.0])).inv().apply(world)
    ups = np.tile([0.0, 0.0, 1.0], (count, 1))
    if tilt is not None:
        body = tilt.apply(body)
    return body + rng.normal(scale=noise, size=body.shape), ups


def test_tilt_alignment_undoes_a_tilted_frame_and_leaves_yaw_alone():
    rng = np.random.default_rng(3)
    tilt = Rotation.from_rotvec(np.radians([1.5, -2.0, 0.0]))
    samples, ups = _ring(400, rng, tilt)
    rotation = tilt_alignment(samples, ups)
    assert rotation is not None
    # The rotation gravity can see (about x and y) is undone to a few hundredths of a
    # degree; about up it stays zero.
    residual = Rotation.from_matrix(rotation) * tilt
    assert np.degrees(np.abs(residual.as_rotvec()[:2])).max() < 0.05
    assert abs(np.degrees(Rotation.from_matrix(rotation).as_rotvec()[2])) < 0.05
    aligned = samples @ rotation.T
    assert np.std(aligned @ [0.0, 0.0, 1.0]) < 0.5e-6


def test_tilt_alignment_refuses_without_ups_or_beyond_its_bound():
    rng = np.random.default_rng(4)
    samples, ups = _ring(200, rng)
    ups[:190] = np.nan        # 10 left: fewer than MIN_ALIGNED_SAMPLES
    assert MIN_ALIGNED_SAMPLES > 10 and tilt_alignment(samples, ups) is None
    tilt = Rotation.from_rotvec(np.radians([MAX_TILT_ALIGNMENT_DEG + 10.0, 0.0, 0.0]))
    samples, ups = _ring(200, rng, tilt)
    assert tilt_alignment(samples, ups) is None


def test_up_tracker_averages_out_walking_and_holds_through_turns():
    tracker = UpTracker()
    rng = np.random.default_rng(5)
    up = np.array([0.05, -0.03, 1.0]) / np.linalg.norm([0.05, -0.03, 1.0])
    t = 0.0
    for k in range(2000):
        t = k * 0.01
        accel = 9.81 * up + rng.normal(scale=2.0, size=3)   # a walker's bounce and sway
        tracker.update(t, accel, rng.normal(scale=0.05, size=3))
    estimate = np.asarray(tracker.up_at(t))
    assert np.degrees(np.arccos(estimate @ up / np.linalg.norm(estimate))) < 1.0
    # Turning on the spot (90 deg/s) with a centripetal pull: held, as the attitude
    # filter holds its tilt in turns.
    for k in range(1, 400):
        tracker.update(t + k * 0.01, 9.81 * up + [0.4, 0.0, 0.0], [0.0, 0.0, 1.57])
    held = np.asarray(tracker.up_at(t + 3.99))
    assert np.degrees(np.arccos(held @ estimate / np.linalg.norm(held)
                                / np.linalg.norm(estimate))) < 0.3
    assert tracker.up_at(t + 3.99 + 0.6) is None    # stale
    fresh = UpTracker()
    fresh.update(0.0, [0.0, 0.0, 9.81], [0.0, 0.0, 0.0])
    assert fresh.up_at(0.0) is None        # not settled yet


def _rocking_walk(seconds, rng):
    """Raw specific force, rate and true up of a hip that pitches 3 deg as it bounces."""
    t = np.arange(int(seconds * 100)) * 0.01
    step = 2.0 * np.pi * 1.8
    pitch = np.radians(3.0) * np.sin(step * t)
    mount = Rotation.from_rotvec([-0.03, 0.05, 0.0])
    attitude = Rotation.from_rotvec(np.outer(pitch, [0.0, 1.0, 0.0])) * mount
    # The trunk is lowest (decelerating upwards, 2 m/s^2) where the hip pitches forward.
    bounce = np.outer(2.0 * np.sin(step * t), [0.0, 0.0, 1.0])
    force = attitude.inv().apply(bounce + [0.0, 0.0, 9.81])
    rate = mount.inv().apply(np.outer(np.radians(3.0) * step * np.cos(step * t), [0.0, 1.0, 0.0]))
    up = attitude.inv().apply([0.0, 0.0, 1.0])
    return t, force + rng.normal(scale=0.05, size=force.shape), rate, up


def _angle_deg(a, b):
    return float(np.degrees(np.arccos(np.clip(
        a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1.0, 1.0))))


def test_up_tracker_takes_off_what_the_gait_adds_in_the_body_frame():
    # Pitch and bounce in step: averaged in the body frame, the bounce leaves the specific
    # force 0.3 deg off the mean up; averaged in the world frame (as the attitude filter
    # does) it cancels. The tracker must give the filter's up, not the body-frame mean.
    rng = np.random.default_rng(8)
    t, force, rate, up = _rocking_walk(30.0, rng)
    tracker = UpTracker()
    ups = []
    for k in range(len(t)):
        tracker.update(t[k], force[k], rate[k])
        if t[k] >= 20.0:
            ups.append(tracker.up_at(t[k]))
    mean_up = up[t >= 20.0].mean(axis=0)
    assert _angle_deg(force[t >= 20.0].mean(axis=0), mean_up) > 0.25
    assert _angle_deg(np.mean(ups, axis=0), mean_up) < 0.03


def test_up_tracker_leaves_out_the_samples_around_a_turn():
    # A walking turn (90 deg in 2 s) pulls 1 m/s^2 towards its inside: the samples up to
    # CLEAR_OF_TURNS_S before the turn is detected and after it ends stay out.
    tracker = UpTracker()
    up = np.array([0.05, -0.03, 1.0]) / np.linalg.norm([0.05, -0.03, 1.0])
    t = 0.0
    for k in range(1000):
        t = k * 0.01
        tracker.update(t, 9.81 * up, [0.0, 0.0, 0.0])
    before = np.asarray(tracker.up_at(t))
    for k in range(1, 300):
        turning = k <= 200
        rate = [0.0, 0.0, 0.785 if turning else 0.0]
        pull = [0.0, 1.06, 0.0] if turning else [0.0, 0.0, 0.0]
        tracker.update(t + k * 0.01, 9.81 * up + pull, rate)
    after = np.asarray(tracker.up_at(t + 2.99))
    assert _angle_deg(before, up) < 0.01
    assert _angle_deg(after, up) < 0.05


def test_ring_geometry_tells_a_ring_from_a_cap_and_an_arc():
    rng = np.random.default_rng(6)
    samples, _ = _ring(300, rng)
    ring = ring_geometry(samples + [20e-6, -5e-6, 12e-6])
    assert ring.closed() and ring.planar()
    np.testing.assert_allclose(abs(ring.axis[2]), 1.0, atol=1e-3)
    assert abs(ring.radius - FIELD * np.cos(DIP)) < 0.3e-6
    centre_offset = ring.on_axis([0.0, 0.0, 0.0]) - [20e-6, -5e-6, 12e-6]
    assert np.hypot(*centre_offset[:2]) < 0.2e-6
    # Directions within 10 deg of one direction fill a disc, not a ring.
    directions = rng.normal(size=(300, 3)) * [0.1, 0.1, 0.0] + [0.0, 0.0, 1.0]
    directions /= np.linalg.norm(directions, axis=1)[:, None]
    assert not ring_geometry(FIELD * directions).closed()
    # A quarter turn is flat but open.
    arc = samples[np.arctan2(samples[:, 1], samples[:, 0]) > np.pi / 2]
    ring = ring_geometry(arc)
    assert ring.planar() and not ring.closed()


def _band_fit(recording, with_ups):
    calibrator = OnlineCalibrator(CalibratorConfig.default('mag'))
    tracker = UpTracker()
    gyro_bias = recording.gyro[:150].mean(axis=0)   # the lead-in stand
    row = 0
    ups = []
    for t, sample in zip(recording.mag_t, recording.mag):
        while row < recording.imu_t.size and recording.imu_t[row] <= t:
            tracker.update(recording.imu_t[row], recording.accel[row],
                           recording.gyro[row] - gyro_bias)
            row += 1
        up = tracker.up_at(t)
        ups.append(np.full(3, np.nan) if up is None else up)
        calibrator.add_sample(t, sample, up=up if with_ups else None)
        calibrator.update(t)
    ups = np.array(ups)
    usable = np.all(np.isfinite(ups), axis=1)
    mean_up = (ups[usable] / np.linalg.norm(ups[usable], axis=1)[:, None]).mean(axis=0)
    ring = ring_geometry(calibrator.estimate.apply(recording.mag[usable]))
    tilt = np.degrees(np.arccos(abs(ring.axis @ mean_up) / np.linalg.norm(mean_up)))
    return calibrator.estimate, float(tilt)


def test_gesture_walk_band_fit_is_gravity_aligned():
    recording = simulate_scenario('hip_walk_loop', 2, duration_s=60.0)
    estimate, tilt = _band_fit(recording, with_ups=True)
    assert estimate.extra.get('band') and estimate.extra.get('gravity_aligned')
    assert 0.0 < estimate.extra['gravity_alignment_deg'] < MAX_TILT_ALIGNMENT_DEG
    # Aligned, the calibrated ring lies square to the up the accelerometer measured; the
    # band fit alone leaves it tilted by what its prior guessed for the z terms.
    unaligned, unaligned_tilt = _band_fit(recording, with_ups=False)
    assert unaligned.extra.get('gravity_aligned') is False
    assert tilt < 0.6 < 1.5 < unaligned_tilt     # measured 0.45 and 1.95 deg
