"""
Motion truth of a board worn by a walking person (hip, wrist, foot) or turned in the hand.

Every trajectory is built from smooth closed-form pieces carried as second-order jets
(value, first and second time derivative), so velocity, acceleration, angular velocity
and specific force are exact derivatives of the position and orientation: a perfect
strapdown integration of the truth reproduces the path. The only numerical integrals (the
walked path and the gait phase) use the derivative-corrected trapezoid rule, whose error
at 100 Hz is far below a micrometre.

Frames: world ENU (x east, y north, z up), body x forward / y left / z up, rotations body to
ENU. Specific force = R^T (a + g e_z), so at rest it reads +g on the body's up axis.
Gait figures are from SENSORS.md section 8 ([V] step frequency 1.9 Hz at 1.4 m/s, [U]
4-5 cm trunk excursion, swing amplitudes). The trunk's vertical excursion follows the inverted
pendulum of Zijlstra & Hof (2003, Gait & Posture 18:1-10): a leg of length l vaulting over
the stance foot lifts the trunk by h with ``step = 2 c sqrt(2 l h - h^2)``, where their
empirical factor c = 1.25 makes up for the double-support phase the pendulum leaves out. So
a longer step, or a shorter leg, bounces more (4.5 cm for a 0.71 m step on a 0.92 m leg),
as a walker's trunk does, and the step length can be told from the acceleration.
"""
from dataclasses import dataclass, field as dataclass_field
import math

import numpy as np
from scipy.spatial.transform import Rotation

GRAVITY = 9.81
STEP_FREQUENCY_HZ = 1.9
WALK_SPEED_M_S = 1.35
PLACEMENTS = ('hip', 'wrist', 'foot', 'hand')
LEG_LENGTH_M = 0.92
PENDULUM_STEP_FACTOR = 1.25
# max of 256 tau^4 (1 - tau)^4 (1 - 2 tau), at tau = 0.3333
SIGNED_BUMP_PEAK = 0.20809836


class MotionError(ValueError):
    """A motion description that cannot be simulated."""


@dataclass
class MotionTruth:
    """
    True motion of the board, sampled at the IMU times.

    ``rotation`` maps body to ENU; ``specific_force_body`` reads about +9.81 on the up axis
    at rest; ``step_times`` are the heel strikes (of either foot; of the sensor foot for
    ``placement == 'foot'``).
    """

    t: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    rotation: Rotation
    angular_velocity_body: np.ndarray
    specific_force_body: np.ndarray
    step_times: np.ndarray
    placement: str
    acceleration: np.ndarray = None
    extra: dict = dataclass_field(default_factory=dict)

    @property
    def path_length(self):
        """
        Return the distance walked, m.

        For walking this is the length of the walked centre line (``extra
        ['walked_distance_m']``), without the trunk's sway; otherwise the horizontal
        distance the board travelled.
        """
        if 'walked_distance_m' in self.extra:
            return float(self.extra['walked_distance_m'])
        steps = np.diff(self.position[:, :2], axis=0)
        return float(np.sum(np.linalg.norm(steps, axis=1)))


class Jet:
    """
    A signal with its first two time derivatives, closed under +, *, sin and cos.

    This is second-order forward-mode differentiation: composing jets gives exact
    velocities and accelerations without finite differences.
    """

    __slots__ = ('value', 'rate', 'accel')

    def __init__(self, value, rate=None, accel=None):
        """Wrap arrays (or scalars) of the value and its derivatives (zero if omitted)."""
        self.value = np.asarray(value, dtype=float)
        self.rate = np.zeros_like(self.value) if rate is None else np.asarray(rate, float)
        self.accel = np.zeros_like(self.value) if accel is None else np.asarray(accel, float)

    @staticmethod
    def _lift(other):
        return other if isinstance(other, Jet) else Jet(other)

    def __add__(self, other):
        """Return the sum."""
        other = self._lift(other)
        return Jet(self.value + other.value, self.rate + other.rate, self.accel + other.accel)

    __radd__ = __add__

    def __neg__(self):
        """Return the negation."""
        return Jet(-self.value, -self.rate, -self.accel)

    def __sub__(self, other):
        """Return the difference."""
        return self + (-self._lift(other))

    def __rsub__(self, other):
        """Return ``other - self``."""
        return self._lift(other) - self

    def __mul__(self, other):
        """Return the product (Leibniz rule)."""
        other = self._lift(other)
        return Jet(self.value * other.value,
                   self.rate * other.value + self.value * other.rate,
                   self.accel * other.value + 2.0 * self.rate * other.rate
                   + self.value * other.accel)

    __rmul__ = __mul__

    def sin(self):
        """Return sin of the jet."""
        s, c = np.sin(self.value), np.cos(self.value)
        return Jet(s, c * self.rate, -s * self.rate ** 2 + c * self.accel)

    def cos(self):
        """Return cos of the jet."""
        s, c = np.sin(self.value), np.cos(self.value)
        return Jet(c, -s * self.rate, -c * self.rate ** 2 - s * self.accel)

    def integral(self, t, initial=0.0):
        """
        Return the running integral of this jet over the sample times ``t``.

        Uses the trapezoid rule with the end-point derivative correction (fourth order).
        """
        h = np.diff(t)
        pieces = 0.5 * h * (self.value[1:] + self.value[:-1]) \
            + h ** 2 / 12.0 * (self.rate[:-1] - self.rate[1:])
        value = initial + np.concatenate([[0.0], np.cumsum(pieces)])
        return Jet(value, self.value, self.rate)


def min_jerk(t, start, duration):
    """Return the minimum-jerk ramp 0 -> 1 over [start, start + duration] as a jet."""
    if duration <= 0.0:
        raise MotionError(f'a ramp needs a positive duration, not {duration}')
    tau = np.clip((np.asarray(t, float) - start) / duration, 0.0, 1.0)
    inside = (tau > 0.0) & (tau < 1.0)
    value = tau ** 3 * (10.0 - 15.0 * tau + 6.0 * tau ** 2)
    rate = 30.0 * tau ** 2 * (1.0 - tau) ** 2 / duration
    accel = 60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau) / duration ** 2
    return Jet(value, np.where(inside, rate, 0.0), np.where(inside, accel, 0.0))


def smooth_ramp(t, start, duration):
    """
    Return the C3 ramp 0 -> 1 (35 tau^4 - 84 tau^5 + 70 tau^6 - 20 tau^7) as a jet.

    Its jerk is continuous too, so a 100 Hz strapdown integration of fast foot swings
    stays accurate (a minimum-jerk ramp has jerk steps at its ends).
    """
    if duration <= 0.0:
        raise MotionError(f'a ramp needs a positive duration, not {duration}')
    tau = np.clip((np.asarray(t, float) - start) / duration, 0.0, 1.0)
    value = tau ** 4 * (35.0 - 84.0 * tau + 70.0 * tau ** 2 - 20.0 * tau ** 3)
    rate = 140.0 * tau ** 3 * (1.0 - tau) ** 3 / duration
    accel = 420.0 * tau ** 2 * (1.0 - tau) ** 2 * (1.0 - 2.0 * tau) / duration ** 2
    return Jet(value, rate, accel)


def bump(t, start, duration):
    """Return the C3 bump 256 tau^4 (1 - tau)^4 (peak 1 at mid-interval) as a jet."""
    tau = np.clip((np.asarray(t, float) - start) / duration, 0.0, 1.0)
    u = tau * (1.0 - tau)
    du = (1.0 - 2.0 * tau) / duration
    value = 256.0 * u ** 4
    rate = 1024.0 * u ** 3 * du
    accel = 3072.0 * u ** 2 * du ** 2 - 2048.0 * u ** 3 / duration ** 2
    return Jet(value, rate, accel)


def signed_bump(t, start, duration):
    """Return a C3 wave, positive in the first half and negative in the second, peak 1."""
    tau = np.clip((np.asarray(t, float) - start) / duration, 0.0, 1.0)
    b = bump(t, start, duration)
    line = Jet(1.0 - 2.0 * tau, np.where((tau > 0) & (tau < 1), -2.0 / duration, 0.0))
    return (b * line) * (1.0 / SIGNED_BUMP_PEAK)


# ----------------------------------------------------------------------------------- plans


@dataclass(frozen=True)
class Segment:
    """
    One piece of a walking plan.

    ``kind`` is 'walk' (``amount`` = metres), 'turn' (degrees, left positive, taken while
    walking), 'turn_in_place' (degrees, standing) or 'stop' (seconds standing).
    """

    kind: str
    amount: float


def rectangle_loop(length_m, width_m, laps=1, stop_s=0.0):
    """Return a closed rectangular loop walked counter-clockwise, optionally stopping per lap."""
    plan = []
    for _ in range(laps):
        for leg in (length_m, width_m, length_m, width_m):
            plan += [Segment('walk', leg), Segment('turn', 90.0)]
        if stop_s > 0.0:
            plan.append(Segment('stop', stop_s))
    return plan


@dataclass
class Timeline:
    """Walking plan resolved into times: moving intervals and heading changes."""

    moving: list  # (start, end) of walking at full speed, with ramps at both ends
    turns: list   # (start, duration, angle_rad)
    duration: float
    ramp_s: float


def resolve_plan(plan, speed=WALK_SPEED_M_S, lead_in_s=4.0, lead_out_s=3.0, ramp_s=1.2,
                 turn_rate_deg_s=60.0):
    """Turn a list of ``Segment`` into a ``Timeline`` (stands still first and last)."""
    if speed <= 0.0:
        raise MotionError(f'walking speed must be positive, not {speed}')
    clock = lead_in_s
    moving, turns = [], []
    walking_since = None
    for segment in plan:
        if segment.kind in ('walk', 'turn'):
            if walking_since is None:
                # A ramp centred on the start covers as much ground as full speed from it.
                walking_since = clock
            if segment.kind == 'walk':
                if segment.amount <= 0.0:
                    raise MotionError('a walk segment needs a positive length')
                clock += segment.amount / speed
            else:
                turn_time = max(1.0, abs(segment.amount) / turn_rate_deg_s)
                turns.append((clock, turn_time, math.radians(segment.amount)))
                clock += turn_time
        elif segment.kind in ('stop', 'turn_in_place'):
            if walking_since is not None:
                moving.append((walking_since, clock))
                walking_since = None
                clock += ramp_s
            if segment.kind == 'stop':
                clock += max(0.0, segment.amount)
            else:
                turn_time = max(1.5, abs(segment.amount) / 90.0)
                turns.append((clock, turn_time, math.radians(segment.amount)))
                clock += turn_time + 0.5
        else:
            raise MotionError(f'unknown plan segment {segment.kind!r}')
    if walking_since is not None:
        moving.append((walking_since, clock))
        clock += ramp_s / 2.0
    return Timeline(moving=moving, turns=turns, duration=clock + lead_out_s, ramp_s=ramp_s)


def _walking_fraction(t, timeline):
    """Return w(t) in 0..1: 1 walking at full speed, 0 standing."""
    w = Jet(np.zeros_like(t))
    half = timeline.ramp_s / 2.0
    for start, end in timeline.moving:
        w = w + min_jerk(t, start - half, timeline.ramp_s) \
            - min_jerk(t, end - half, timeline.ramp_s)
    return w


def _heading(t, timeline, initial_heading):
    psi = Jet(np.full_like(t, initial_heading))
    for start, duration, angle in timeline.turns:
        psi = psi + angle * min_jerk(t, start, duration)
    return psi


def _rotation_and_rates(yaw, pitch, roll, mount):
    """Return body->ENU rotations and body angular velocity for R = Rz Ry Rx * mount."""
    rotation = Rotation.from_euler('ZYX', np.column_stack(
        [yaw.value, pitch.value, roll.value])) * mount
    sp, cp = np.sin(pitch.value), np.cos(pitch.value)
    sr, cr = np.sin(roll.value), np.cos(roll.value)
    omega = np.column_stack([
        roll.rate - yaw.rate * sp,
        pitch.rate * cr + yaw.rate * cp * sr,
        -pitch.rate * sr + yaw.rate * cp * cr,
    ])
    return rotation, omega @ mount.as_matrix()


def _truth(t, position, yaw, pitch, roll, mount, step_times, placement, **extra):
    """Assemble a MotionTruth from position jets (x, y, z) and Euler-angle jets."""
    rotation, omega = _rotation_and_rates(yaw, pitch, roll, mount)
    pos = np.column_stack([p.value for p in position])
    vel = np.column_stack([p.rate for p in position])
    acc = np.column_stack([p.accel for p in position])
    force_world = acc + np.array([0.0, 0.0, GRAVITY])
    force_body = rotation.inv().apply(force_world)
    return MotionTruth(t=t, position=pos, velocity=vel, rotation=rotation,
                       angular_velocity_body=omega, specific_force_body=force_body,
                       step_times=np.asarray(step_times, float), placement=placement,
                       acceleration=acc, extra=dict(extra))


def _gait(t, timeline, step_frequency):
    w = _walking_fraction(t, timeline)
    phase = (2.0 * math.pi * step_frequency * w).integral(t)
    # Heel strikes where the step phase passes a multiple of 2 pi while walking.
    cycles = np.floor(phase.value / (2.0 * math.pi))
    strikes = t[1:][np.diff(cycles) > 0]
    return w, phase, strikes


def trunk_bounce(step_length_m, leg_length_m=LEG_LENGTH_M):
    """
    Return the trunk's peak-to-peak vertical excursion (m) for a step on a leg (Zijlstra-Hof).

    Inverts ``step = 2 c sqrt(2 l h - h^2)`` (c = ``PENDULUM_STEP_FACTOR``) for h.
    """
    half_chord = step_length_m / (2.0 * PENDULUM_STEP_FACTOR)
    if not (0.0 < half_chord < leg_length_m):
        raise MotionError(f'a {step_length_m:.2f} m step cannot be taken on a '
                          f'{leg_length_m:.2f} m leg')
    return leg_length_m - math.sqrt(leg_length_m ** 2 - half_chord ** 2)


def walking_motion(t, plan, placement='hip', speed=WALK_SPEED_M_S,
                   step_frequency=STEP_FREQUENCY_HZ, initial_heading_deg=0.0,
                   mount_euler_deg=(0.0, 3.0, -2.0), arm_swing_deg=15.0, rng=None,
                   leg_length_m=LEG_LENGTH_M, standing_sway_deg=0.0, **plan_kw):
    """
    Return the MotionTruth of a person walking ``plan`` with the board on the hip or wrist.

    The trunk bounces once per step by ``trunk_bounce`` of the step length (speed / step
    frequency; 4.5 cm peak-to-peak for the default walker), sways 2 cm sideways and rocks
    (pitch 2 deg per step, roll 3 deg and yaw 4 deg per stride); everything scales with the
    walking fraction, so the person is perfectly still when stopped, unless
    ``standing_sway_deg`` > 0 (hip only): then the trunk sways while standing, in pitch and
    roll by that amplitude at 0.23 / 0.31 Hz plus half of it at 0.61 / 0.53 Hz, and in yaw by
    half of it at 0.17 Hz (random phases), fading in as the walk stops. On the wrist the arm
    (0.65 m) swings +-``arm_swing_deg`` once per stride and the forearm twists a few degrees.
    """
    if placement not in ('hip', 'wrist'):
        raise MotionError(f'walking_motion places the board on hip or wrist, not {placement!r}')
    if step_frequency <= 0.0:
        raise MotionError(f'step frequency must be positive, not {step_frequency}')
    bounce_m = trunk_bounce(speed / step_frequency, leg_length_m)
    t = np.asarray(t, float)
    timeline = resolve_plan(plan, speed=speed, **plan_kw)
    rng = np.random.default_rng(0) if rng is None else rng
    w, phase, strikes = _gait(t, timeline, step_frequency)
    psi = _heading(t, timeline, math.radians(initial_heading_deg))
    ground_speed = speed * w
    east = (ground_speed * psi.cos()).integral(t)
    north = (ground_speed * psi.sin()).integral(t)
    half_phase = 0.5 * phase
    bounce = -0.5 * bounce_m * w * phase.cos()
    sway = 0.02 * w * half_phase.sin()
    surge = 0.01 * w * phase.sin()
    cos_psi, sin_psi = psi.cos(), psi.sin()
    if placement == 'hip':
        # Hip: the board sits on the belt, 0.15 m to the left of the trunk's centre line.
        lateral = sway + 0.15
        x = east + surge * cos_psi - lateral * sin_psi
        y = north + surge * sin_psi + lateral * cos_psi
        z = 1.0 + bounce
        yaw = psi + math.radians(4.0) * w * half_phase.sin()
        pitch = math.radians(2.0) * w * (phase + 0.6).sin()
        roll = math.radians(3.0) * w * (half_phase + 0.4).cos()
        if standing_sway_deg > 0.0:
            # Drawn only when asked: the walks without sway keep their random streams.
            sway_yaw, sway_pitch, sway_roll = _standing_sway(
                t, math.radians(standing_sway_deg), rng)
            standing = 1.0 - w
            yaw = yaw + standing * sway_yaw
            pitch = pitch + standing * sway_pitch
            roll = roll + standing * sway_roll
        mount = Rotation.from_euler('ZYX', mount_euler_deg, degrees=True)
        return _truth(t, (x, y, z), yaw, pitch, roll, mount, strikes, 'hip',
                      walked_distance_m=float(ground_speed.integral(t).value[-1]),
                      leg_length_m=float(leg_length_m))
    # Wrist of the left arm: shoulder 0.2 m left of the centre line, 1.45 m high.
    arm_length = 0.65
    swing = math.radians(arm_swing_deg) * w * (half_phase + math.pi / 2).sin()
    twist_frequency = 0.37 + 0.05 * rng.random()
    twist = math.radians(6.0) * Jet(np.sin(2 * math.pi * twist_frequency * t),
                                    2 * math.pi * twist_frequency
                                    * np.cos(2 * math.pi * twist_frequency * t),
                                    -(2 * math.pi * twist_frequency) ** 2
                                    * np.sin(2 * math.pi * twist_frequency * t))
    forward = surge - arm_length * swing.sin()
    lateral = sway + 0.2
    x = east + forward * cos_psi - lateral * sin_psi
    y = north + forward * sin_psi + lateral * cos_psi
    z = 1.45 + bounce - arm_length * swing.cos()
    # The board lies on the back of the wrist, its z axis pointing out to the left.
    mount = Rotation.from_euler('ZYX', [0.0, 0.0, -90.0], degrees=True)
    return _truth(t, (x, y, z), psi, swing, twist, mount, strikes, 'wrist',
                  walked_distance_m=float(ground_speed.integral(t).value[-1]),
                  leg_length_m=float(leg_length_m))


def _standing_sway(t, amplitude, rng):
    """Return (yaw, pitch, roll) jets of a standing person's postural sway (rad)."""
    def oscillation(scale, frequency):
        rate = 2.0 * math.pi * frequency
        angle = rate * t + 2.0 * math.pi * rng.random()
        return Jet(scale * np.sin(angle), scale * rate * np.cos(angle),
                   -scale * rate * rate * np.sin(angle))

    pitch = oscillation(amplitude, 0.23) + oscillation(0.5 * amplitude, 0.61)
    roll = oscillation(amplitude, 0.31) + oscillation(0.5 * amplitude, 0.53)
    return oscillation(0.5 * amplitude, 0.17), pitch, roll


def foot_motion(t, plan, speed=WALK_SPEED_M_S, step_frequency=STEP_FREQUENCY_HZ,
                swing_fraction=0.4, lift_m=0.12, toe_pitch_deg=25.0, initial_heading_deg=0.0,
                lead_in_s=4.0):
    """
    Return the MotionTruth of a board on the right foot: stance phases at exactly zero velocity.

    One stride (two steps) per 2 / ``step_frequency`` s; the foot swings for
    ``swing_fraction`` of it along a minimum-jerk profile, lifts ``lift_m`` and pitches toe
    down then toe up. Turns are shared among three strides; a stop pauses the strides.
    """
    t = np.asarray(t, float)
    stride_period = 2.0 / step_frequency
    stride_length = speed * stride_period
    swing_time = swing_fraction * stride_period
    heading = math.radians(initial_heading_deg)
    clock = lead_in_s
    strides = []  # (start, displacement east, north, heading change)
    pending_turn = 0.0
    for segment in plan:
        if segment.kind == 'walk':
            count = max(1, int(round(segment.amount / stride_length)))
            for index in range(count):
                turn = pending_turn / 3.0 if pending_turn else 0.0
                mid = heading + turn / 2.0
                length = segment.amount / count
                strides.append((clock, length * math.cos(mid), length * math.sin(mid), turn))
                heading += turn
                if pending_turn and index >= 2:
                    pending_turn = 0.0
                clock += stride_period
        elif segment.kind == 'turn':
            pending_turn = math.radians(segment.amount)
            for _ in range(3):
                turn = pending_turn / 3.0
                mid = heading + turn / 2.0
                strides.append((clock, 0.6 * stride_length * math.cos(mid),
                                0.6 * stride_length * math.sin(mid), turn))
                heading += turn
                clock += stride_period
            pending_turn = 0.0
        elif segment.kind == 'turn_in_place':
            for _ in range(2):
                strides.append((clock, 0.0, 0.0, math.radians(segment.amount) / 2.0))
                heading += math.radians(segment.amount) / 2.0
                clock += stride_period
        elif segment.kind == 'stop':
            clock += max(0.0, segment.amount)
        else:
            raise MotionError(f'unknown plan segment {segment.kind!r}')
    zero = np.zeros_like(t)
    x, y, z = Jet(zero.copy()), Jet(zero.copy()), Jet(np.full_like(t, 0.05))
    yaw = Jet(np.full_like(t, math.radians(initial_heading_deg)))
    pitch = Jet(zero.copy())
    for start, dx, dy, dyaw in strides:
        progress = smooth_ramp(t, start, swing_time)
        x = x + dx * progress
        y = y + dy * progress
        yaw = yaw + dyaw * progress
        if dx or dy:
            z = z + lift_m * bump(t, start, swing_time)
            pitch = pitch + math.radians(toe_pitch_deg) * signed_bump(t, start, swing_time)
        else:
            z = z + 0.3 * lift_m * bump(t, start, swing_time)
    strikes = np.array([s[0] + swing_time for s in strides])
    strikes = strikes[strikes <= t[-1]]
    mount = Rotation.identity()
    walked = sum(math.hypot(dx, dy) for start, dx, dy, _ in strides
                 if start + swing_time <= t[-1])
    truth = _truth(t, (x, y, z), yaw, pitch, Jet(zero), mount, strikes, 'foot',
                   walked_distance_m=walked)
    truth.extra['duration_s'] = clock + 3.0
    return truth


def foot_plan_duration(plan, speed=WALK_SPEED_M_S, step_frequency=STEP_FREQUENCY_HZ,
                       lead_in_s=4.0):
    """Return the time the foot motion of ``plan`` needs, s (including 3 s standing at the end)."""
    stride_period = 2.0 / step_frequency
    stride_length = speed * stride_period
    clock = lead_in_s
    for segment in plan:
        if segment.kind == 'walk':
            clock += max(1, int(round(segment.amount / stride_length))) * stride_period
        elif segment.kind == 'turn':
            clock += 3 * stride_period
        elif segment.kind == 'turn_in_place':
            clock += 2 * stride_period
        elif segment.kind == 'stop':
            clock += max(0.0, segment.amount)
    return clock + 3.0


@dataclass(frozen=True)
class Rotation3:
    """A hand-held rotation step: Euler increments (deg) over ``duration`` s, then a pause."""

    yaw_deg: float
    pitch_deg: float
    roll_deg: float
    duration: float
    pause: float = 1.5


def handheld_rotations(t, steps, lead_in_s=3.0, rng=None, jitter_m=0.01):
    """
    Return the MotionTruth of a board turned in the hand through ``steps`` (Rotation3).

    The board pauses between rotations (quasi-static poses for the accelerometer); the hand
    drifts by ``jitter_m`` around a fixed point.
    """
    t = np.asarray(t, float)
    rng = np.random.default_rng(0) if rng is None else rng
    zero = np.zeros_like(t)
    yaw, pitch, roll = Jet(zero.copy()), Jet(zero.copy()), Jet(zero.copy())
    clock = lead_in_s
    for step in steps:
        ramp = min_jerk(t, clock, step.duration)
        yaw = yaw + math.radians(step.yaw_deg) * ramp
        pitch = pitch + math.radians(step.pitch_deg) * ramp
        roll = roll + math.radians(step.roll_deg) * ramp
        clock += step.duration + step.pause
    position = []
    for axis in range(3):
        frequency = 0.2 + 0.2 * rng.random()
        phase = rng.random() * 2 * math.pi
        omega = 2 * math.pi * frequency
        arg = omega * t + phase
        position.append(Jet(jitter_m * np.sin(arg) + (1.2 if axis == 2 else 0.0),
                            jitter_m * omega * np.cos(arg),
                            -jitter_m * omega ** 2 * np.sin(arg)))
    truth = _truth(t, position, yaw, pitch, roll, Rotation.identity(), [], 'hand')
    truth.extra['duration_s'] = clock + 2.0
    return truth


def rotations_duration(steps, lead_in_s=3.0):
    """Return the time ``steps`` need in ``handheld_rotations``, s."""
    return lead_in_s + sum(s.duration + s.pause for s in steps) + 2.0


def earth_field(magnitude_t=49.5e-6, inclination_deg=68.0, declination_deg=3.0):
    """Return the earth's field in ENU, tesla (Berlin by default: 49.5 uT, I 68 deg, D 3 deg E)."""
    inclination = math.radians(inclination_deg)
    declination = math.radians(declination_deg)
    horizontal = magnitude_t * math.cos(inclination)
    return np.array([horizontal * math.sin(declination), horizontal * math.cos(declination),
                     -magnitude_t * math.sin(inclination)])
