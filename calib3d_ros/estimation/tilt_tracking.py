"""
The instantaneous up direction in the sensor frame, for tilt-compensating a 2D compass fit.

A 2D compass reads the body x and y components of the field, ``b_xy = H n_xy + V u_xy``
(``n``, ``u`` the body-frame horizontal north and up, ``H``, ``V`` the horizontal and the
vertical field). On the hip the board's tilt sways by 1-2 deg at step frequency and, with V
2.5x H (Berlin), that leaks several uT into the reading: a circle or ellipse fit cannot
take it (residual 3-8 % of the field), and its offset absorbs the constant part ``V u_xy``
of the mounting tilt. The planar fit of ellipsoid_fit.py takes ``u`` per sample instead and
fits the leakage; it needs ``u`` at the instant of each sample, with the sway. A low-passed
accelerometer (gravity_alignment.UpTracker, 2.2 s) does not follow the sway; a single
accelerometer sample carries the gait's accelerations (1-3 m/s^2 on the hip, 5-15 deg).

``TiltTracker`` is the attitude filter's tilt in the body frame: up carried along the gyro
(a world-fixed vector turns by ``-w dt`` in the body) and pulled towards the specific force
averaged in the world frame (carried alike, so the gait averages out), with the filter's
time constants and gates: no correction while turning (the low-passed rate about up above
``MAX_TURN_RATE``) or while the averaged magnitude is off its reference by ``ACCEL_GATE``.
The compass calibration should use the tilt the dead reckoning will use: a constant tilt
error then cancels between the calibration and the filter (to first order), while a tilt
the filter does not have turns into a heading error that follows the heading. It needs
the bias-corrected gyro: a 3 deg/s bias drags it by bias x time constant (6 deg).

Measured on the simulated compass walks (seeds 1-8, gyro with its true bias removed, error
about the walk's mean): with the true-calibrated accelerometer median 0.30-0.96 deg, p95
1.0-2.5 deg; with the raw one 0.41-2.07 deg, p95 1.0-5.8 deg, because an accelerometer
error ``d`` (a tilt the filter has too) is carried round with every turn (up to ``2 d``
during a turn on the spot). Variants that were not better, measured: removing the slow
mean of the rate (5 s; 0.6-1.3 deg), holding up in the body frame while turning (p95
3.3-4.5 deg: the sway is not followed), and carrying only the rate square to the turn axis
while turning (the end-to-end position error of the compass walks the same within their
spread). The first corrections average with a growing memory (a filter started with a
large covariance), so that it can give its up ``SETTLE_S`` after its start. The tracker is
pure Python floats: it runs once per IMU message.

The processor stores each compass sample with the tracker's up as it was, in the
accelerometer calibration of that moment; unlike the 3D path's ups they are not mapped
with the calibration of the fit. Measured: that re-mapping moved the fit by 3-5 uT on 2 of
8 walks when the turn-axis levelling landed mid-walk (a raw accelerometer's tilt error,
carried round in the turns of the window's samples, is not the static error the levelling
corrects), and the calibrator then took 20 s to relearn.
"""
import math

from calib3d_ros.estimation.ellipsoid_fit import MIN_UP_Z
from calib3d_ros.estimation.gravity_alignment import carry_world_vector
import numpy as np

STANDARD_GRAVITY = 9.80665
# The 1-sigma (rad) of the tracked up, for the planar fit's offset uncertainty.
TRACKED_UP_SIGMA = math.radians(0.6)
# The attitude filter's tilt correction: its steady gain with the default noise figures is
# about 0.045 per 10 Hz correction, a time constant of 2.2 s.
CORRECTION_TIME_CONSTANT_S = 2.2
# The filter's accel_time_constant (world-frame average of the specific force and the
# low-pass of its turn detector) and its gates.
ACCEL_TIME_CONSTANT_S = 1.0
MAX_TURN_RATE = 0.3
ACCEL_GATE = 0.4
# The magnitude reference follows the averaged magnitude while it is within this fraction of
# g (an uncalibrated accelerometer reads g 10 % off: the filter's 10 % left one simulated
# MMA7260 without any correction), over GRAVITY_REFERENCE_TIME_CONSTANT_S.
GRAVITY_ADOPT_FRACTION = 0.2
GRAVITY_REFERENCE_TIME_CONSTANT_S = 30.0
# Seconds of corrections before the up is given out: at rest (where the tracker starts, the
# first standstill gives the gyro its bias) half a second of averaged gravity is the tilt to
# the accelerometer's noise, and the calibration gesture's turns (10 s without corrections)
# follow at once, so a longer wait would lose the ring they trace.
SETTLE_S = 0.5
# An up older than this at a compass sample is not used; a gap longer than this restarts.
MAX_AGE_S = 0.5
MAX_GAP_S = 1.0


class TiltTracker:
    """Unit up (x, y, z) in the sensor frame from calibrated gyro and accelerometer."""

    def __init__(self, correction_time_constant_s=CORRECTION_TIME_CONSTANT_S,
                 accel_time_constant_s=ACCEL_TIME_CONSTANT_S, max_turn_rate=MAX_TURN_RATE,
                 accel_gate=ACCEL_GATE, gravity=STANDARD_GRAVITY):
        """Create a tracker with the attitude filter's time constants and gates."""
        for name, value in (('correction_time_constant_s', correction_time_constant_s),
                            ('accel_time_constant_s', accel_time_constant_s),
                            ('max_turn_rate', max_turn_rate), ('accel_gate', accel_gate),
                            ('gravity', gravity)):
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f'{name} must be finite and > 0, not {value}')
        self.correction_time_constant_s = float(correction_time_constant_s)
        self.accel_time_constant_s = float(accel_time_constant_s)
        self.max_turn_rate = float(max_turn_rate)
        self.accel_gate = float(accel_gate)
        self.gravity = float(gravity)
        self.reset()

    def reset(self):
        """Forget the tilt (a time jump, a new gyro calibration, a reset)."""
        self._t = None
        self._up = None
        self._average = None
        self._turn_rate = 0.0
        self._reference = self.gravity
        self._corrected_s = 0.0
        self._elapsed_s = 0.0
        self.corrections = 0
        self.holds = 0

    @property
    def started(self):
        """Return True once a sample has been fed since the last reset."""
        return self._t is not None

    @property
    def settled(self):
        """Return True once ``SETTLE_S`` of corrections have been averaged."""
        return self._up is not None and self._corrected_s >= SETTLE_S

    def update(self, t, accel, gyro):
        """Feed one sample: calibrated specific force (m/s^2) and angular rate (rad/s)."""
        ax, ay, az = float(accel[0]), float(accel[1]), float(accel[2])
        wx, wy, wz = float(gyro[0]), float(gyro[1]), float(gyro[2])
        norm = math.sqrt(ax * ax + ay * ay + az * az)
        if not (norm > 0.0 and math.isfinite(norm + wx + wy + wz) and math.isfinite(t)):
            return
        if self._t is None or not 0.0 < t - self._t < MAX_GAP_S:
            self.reset()
            self._t = t
            self._up = (ax / norm, ay / norm, az / norm)
            self._average = (ax, ay, az)
            self._reference = norm
            return
        dt = t - self._t
        self._t = t
        self._elapsed_s += dt
        ux, uy, uz = self._up
        # The rate about up, low-passed as the filter's turn detector does it; the average
        # with a growing memory too (it starts from one sample).
        about_up = wx * ux + wy * uy + wz * uz
        alpha = dt / min(self.accel_time_constant_s, self._elapsed_s + dt)
        self._turn_rate += alpha * (about_up - self._turn_rate)
        turning = abs(self._turn_rate) > self.max_turn_rate
        theta = (wx * dt, wy * dt, wz * dt)
        ux, uy, uz = carry_world_vector(theta, ux, uy, uz)
        gx, gy, gz = carry_world_vector(theta, *self._average)
        gx, gy, gz = gx + alpha * (ax - gx), gy + alpha * (ay - gy), gz + alpha * (az - gz)
        self._average = (gx, gy, gz)
        magnitude = math.sqrt(gx * gx + gy * gy + gz * gz)
        if abs(magnitude - self.gravity) < GRAVITY_ADOPT_FRACTION * self.gravity:
            self._reference += min(1.0, dt / GRAVITY_REFERENCE_TIME_CONSTANT_S) * (
                magnitude - self._reference)
        if (not turning and magnitude > 0.0
                and abs(magnitude - self._reference) <= self.accel_gate):
            # Growing memory first: the running mean of the corrections until the memory
            # reaches the steady time constant.
            gain = dt / min(self.correction_time_constant_s, self._corrected_s + dt)
            ux += gain * (gx / magnitude - ux)
            uy += gain * (gy / magnitude - uy)
            uz += gain * (gz / magnitude - uz)
            self._corrected_s += dt
            self.corrections += 1
        else:
            self.holds += 1
        length = math.sqrt(ux * ux + uy * uy + uz * uz)
        self._up = (ux / length, uy / length, uz / length)

    def up_at(self, t):
        """Return the settled unit up [x, y, z] if fresh at ``t``, else None."""
        if not self.settled or abs(t - self._t) > MAX_AGE_S:
            return None
        return list(self._up)


def planar_fit_arguments(ups, config=None):
    """
    Return the ``fit_calibration`` keywords of a planar window's stored ups ({} if none).

    ``ups`` (N, 3) are the trackers' ups (NaN rows: no up at that sample). A CalibratorConfig
    with ``planar_inclination_sigma`` > 0 adds the inclination prior.
    """
    ups = np.asarray(ups, dtype=float)
    if ups.ndim != 2 or ups.shape[1] != 3:
        return {}
    known = np.all(np.isfinite(ups), axis=1)
    if not known.any():
        return {}
    if not known.all():
        # The samples without an up are those of the first standstill, before the gyro
        # calibrator had a bias: standing, the board is at its mean tilt (no sway), and
        # they are a good part of the first 50 (the first fit came 3-5 s later without).
        directions = ups[known] / np.linalg.norm(ups[known], axis=1)[:, None]
        ups = ups.copy()
        ups[~known] = directions.mean(axis=0)
    # The tracker's ups are about 0.6 deg off (median 0.3-1.0 deg on the compass walks,
    # above): on compass_2d_walk the offset was 0.65 uT off with a 1-sigma of 0.15 uT
    # that left this out (bench_applied_calibration.py).
    arguments = {'ups': ups, 'up_sigma': TRACKED_UP_SIGMA}
    if config is not None and config.planar_inclination_sigma > 0.0:
        arguments['inclination_prior'] = (config.planar_inclination,
                                          config.planar_inclination_sigma)
    return arguments


def horizontal_magnitude(estimate, calibrated, up):
    """
    Return the horizontal field magnitude of one calibrated 2D reading, or None.

    For a tilt-compensated planar calibration (``extra['leakage']`` q) the reading is
    ``H n_xy + V u_xy``, whose length swings by ``V sin(tilt)`` (15 % of H at 3.6 deg of
    mounting tilt in Berlin); the length of ``H n`` is what stays at the field. None when
    the calibration has no leakage or there is no usable up.
    """
    leakage = estimate.extra.get('leakage') if estimate.planar else None
    if leakage is None or up is None:
        return None
    ux, uy, uz = float(up[0]), float(up[1]), float(up[2])
    length = math.sqrt(ux * ux + uy * uy + uz * uz)
    if not (length > 0.0 and math.isfinite(length)) or uz < MIN_UP_Z * length:
        return None
    ax, ay, az = ux / length, uy / length, uz / length
    dx = float(calibrated[0]) - leakage * estimate.field * ax
    dy = float(calibrated[1]) - leakage * estimate.field * ay
    projection = ax * dx + ay * dy
    return math.sqrt(dx * dx + dy * dy + projection * projection / (az * az))
