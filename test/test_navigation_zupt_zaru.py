"""
Zero angular rate update and process noise of the foot-mounted INS, on synthetic data.

The board lies level, so a rotation about the vertical leaves the specific force at +g on z and
the truth is known exactly: the gyro bias, the heading and the turn.
"""
import math

from calib3d_ros.navigation.zupt_ins import ZuptConfig, ZuptIns
import numpy as np

GRAVITY = 9.81
BIAS = np.array([0.003, -0.002, 0.004])  # rad/s, 0.1-0.2 deg/s


def level_board(rate_z, rate=200.0, seed=0, gyro_noise=0.002, accel_noise=0.005,
                rocking=None):
    """
    Return t, accel, gyro of a level board turning at ``rate_z(t)`` rad/s about the vertical.

    ``rocking(t)`` (rad/s about x), when given, adds a small rocking that keeps the board
    nearly level (its tilt is ignored in the accelerometer: it stays below a degree).
    """
    rng = np.random.default_rng(seed)
    duration = float(rate_z.duration)
    t = np.arange(0.0, duration, 1.0 / rate)
    accel = np.tile([0.0, 0.0, GRAVITY], (t.size, 1))
    accel = accel + rng.normal(0.0, accel_noise, (t.size, 3))
    gyro = np.tile(BIAS, (t.size, 1)) + rng.normal(0.0, gyro_noise, (t.size, 3))
    gyro[:, 2] += rate_z(t)
    if rocking is not None:
        gyro[:, 0] += rocking(t)
    return t, accel, gyro


class Profile:
    """Piecewise constant yaw rate: ``[(duration s, rate rad/s), ...]``."""

    def __init__(self, pieces):
        self.pieces = pieces
        self.duration = sum(d for d, _ in pieces)

    def __call__(self, t):
        out = np.zeros_like(t)
        start = 0.0
        for duration, value in self.pieces:
            out[(t >= start) & (t < start + duration)] = value
            start += duration
        return out


def run(t, accel, gyro, config=None, probe=None):
    ins = ZuptIns(config)
    yaws = np.full(t.size, np.nan)
    for k in range(t.size):
        ins.update_imu(t[k], accel[k], gyro[k])
        if ins.aligned:
            yaws[k] = ins.orientation.as_euler('ZYX')[0]
        if probe is not None:
            probe(k, ins)
    return ins, np.unwrap(np.nan_to_num(yaws))


def test_standstill_learns_the_bias_the_alignment_missed():
    # The foot settles during the alignment second (0.5 deg/s about the vertical), then stands
    # still for 10 s. The alignment's bias is 0.5 deg/s off in yaw, which zero-velocity updates
    # cannot see; the standstill blocks can.
    settling = math.radians(0.5)
    t, accel, gyro = level_board(Profile([(1.0, settling), (10.0, 0.0)]))
    ins, yaws = run(t, accel, gyro)
    # The first blocks disagree with the alignment beyond the gate, but with each other they
    # agree: once they outweigh the alignment's second, the bias restarts from them.
    assert ins.bias_restarts == 1
    assert ins.zaru_updates >= 40  # 10 s of 0.2 s blocks
    np.testing.assert_allclose(ins.gyro_bias, BIAS, atol=math.radians(0.03))
    last = t > t[-1] - 5.0
    assert abs(yaws[last][-1] - yaws[last][0]) < math.radians(0.2)
    frozen, frozen_yaws = run(t, accel, gyro, ZuptConfig(zaru=False))
    assert frozen.zaru_updates == 0
    assert abs(frozen.gyro_bias[2] - BIAS[2]) > math.radians(0.4)
    # Without ZARU the heading drifts at the bias error, 0.5 deg/s: 2.5 deg in 5 s.
    assert abs(frozen_yaws[last][-1] - frozen_yaws[last][0]) > math.radians(2.0)


def test_gate_keeps_a_slow_turn_out_of_the_bias():
    # Still for 6 s, then the foot turns on the spot at 1.5 deg/s for 4 s: flat, steady, so
    # the stance detector and the spread test both call it still, but the chi-square gate
    # sees a mean rate far from the learnt bias and keeps the turn.
    turn = math.radians(1.5)
    t, accel, gyro = level_board(Profile([(6.0, 0.0), (4.0, turn), (1.0, 0.0)]))
    before = {}

    def probe(k, ins):
        if abs(t[k] - 5.9) < 1e-9 or (not before and t[k] >= 5.9):
            before['yaw'] = ins.orientation.as_euler('ZYX')[0]
            before['bias'] = ins.gyro_bias
    ins, yaws = run(t, accel, gyro, probe=probe)
    # 4 s of turn weigh less than the 6 s of rest before it: no restart.
    assert ins.bias_restarts == 0
    np.testing.assert_allclose(ins.gyro_bias, before['bias'], atol=math.radians(0.02))
    turned = yaws[-1] - before['yaw']
    assert abs(turned - 4.0 * turn) < math.radians(0.3)
    # With the gate opened the blocks of the turn are learnt as bias and most of it is lost.
    ungated, ungated_yaws = run(t, accel, gyro, ZuptConfig(standstill_gate=1e12))
    assert ungated.gyro_bias[2] - BIAS[2] > math.radians(0.5)
    assert abs(ungated_yaws[-1] - ungated_yaws[0] - 4.0 * turn) > math.radians(2.0)


def test_a_rocking_foot_is_not_standing_still():
    # Flat on the ground (the stance detector's threshold is about 17 deg/s) but rocking at
    # 3 deg/s: the spread test rejects every block, the bias stays as the alignment left it.
    t, accel, gyro = level_board(
        Profile([(1.0, 0.0), (5.0, 0.0)]),
        rocking=lambda t: np.where(t > 1.0, math.radians(3.0) * np.sin(4.0 * math.pi * t),
                                   0.0))
    ins, _ = run(t, accel, gyro)
    assert ins.aligned and ins.stance and not ins.standstill
    assert ins.zaru_updates == 0
    # Without bias states there is nothing to update: no ZARU either.
    t, accel, gyro = level_board(Profile([(3.0, 0.0)]))
    nine, _ = run(t, accel, gyro, ZuptConfig(estimate_biases=False))
    assert nine.zaru_updates == 0 and not nine.standstill


def test_process_noise_does_not_depend_on_the_sample_rate():
    # Standing 1.5 s, then spinning on the spot at 2 rad/s (no stance: zero-velocity updates
    # stop) for 0.5 s: the position and velocity uncertainties grow as the noise densities say,
    # whatever the rate. A per-sample noise would grow 4 times more at 100 Hz than at 400 Hz.
    covariances = {}
    for rate in (100.0, 400.0):
        t, accel, gyro = level_board(Profile([(1.5, 0.0), (0.5, 2.0)]), rate=rate,
                                     gyro_noise=0.0, accel_noise=0.0)
        ins, _ = run(t, accel, gyro)
        assert not ins.stance
        covariances[rate] = (np.trace(ins.position_covariance),
                             np.trace(ins.velocity_covariance))
    # The tilt left uncertain at rest (it trades with the accelerometer bias) adds to the
    # velocity noise density.
    density_part = 3 * ZuptConfig().accel_noise_density ** 2 * 0.5
    for position, velocity in covariances.values():
        assert velocity > density_part
    np.testing.assert_allclose(covariances[100.0], covariances[400.0], rtol=0.1)
