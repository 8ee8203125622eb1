"""
Named simulation scenarios: motion truth plus one board's raw sensor values and true calibration.

``simulate_scenario(name, seed)`` is deterministic for a (name, seed, board, duration). The
seed draws the board's errors and varies the walk (loop size, speed, step frequency,
heading) and the walker's leg length (which sets how much the trunk bounces), so many
seeds give a distribution of outcomes, not one tuned case.
"""
from dataclasses import dataclass, field as dataclass_field

from calib3d_ros.protocols import chip_models
from calib3d_ros.simulation import person_motion as motion
from calib3d_ros.simulation import sensor_errors as errors
import numpy as np

IMU_RATE_HZ = 100.0
# Six hours: a simulated second holds about 70 kB while its bag is written.
MAX_DURATION_S = 21600.0
BOARDS = ('inemo', 'bodyguard')
SEA_LEVEL_PRESSURE_PA = 101325.0
PRESSURE_PA_PER_M = 12.0  # near sea level
PRESSURE_NOISE_PA = 30.0  # LPS001DL ~0.3 mbar rms [U]
# Adults' leg length (greater trochanter to floor) spreads by about 5 % (1-sigma) around
# 0.92 m [U: an assumption, not a measured population]; +-8 % uniform has a 1-sigma of 4.6 %.
LEG_LENGTH_SPREAD = 0.08


class ScenarioError(ValueError):
    """An unknown scenario or board, or an impossible duration."""


@dataclass(frozen=True)
class ScenarioSpec:
    """One named scenario: a description, its default board and its placement."""

    description: str
    board: str
    placement: str


SCENARIOS = {
    'wrist_small_motion': ScenarioSpec(
        'walking with the board on the wrist: arm swings of +-15 deg, small twists', 'inemo',
        'wrist'),
    'hip_walk_loop': ScenarioSpec(
        'the calibration gesture, then two laps of an indoor rectangle (about 180 m) '
        'with a stop, board on the hip',
        'inemo', 'hip'),
    'hip_out_and_back': ScenarioSpec(
        'the calibration gesture, walk 60 m, turn round on the spot, walk back, '
        'board on the hip', 'inemo', 'hip'),
    'hip_open_path': ScenarioSpec(
        'the calibration gesture, an open path of about 150 m with four turns and a '
        'stop, board on the hip', 'inemo',
        'hip'),
    'full_rotations': ScenarioSpec(
        'board turned in the hand through full rotations about every axis, with pauses',
        'inemo', 'hand'),
    'magnetic_disturbance': ScenarioSpec(
        'hand-held tumbling with a magnet near the board for 15 s in the middle', 'inemo',
        'hand'),
    'compass_2d_walk': ScenarioSpec(
        'the calibration gesture, one indoor loop with the Bodyguard board (2D HMC6352 '
        'compass) on the hip',
        'bodyguard', 'hip'),
    'foot_walk': ScenarioSpec(
        'a rectangular loop with the board on the foot: stance phases at zero velocity',
        'inemo', 'foot'),
    'bias_step': ScenarioSpec(
        'walking with stops while the ambient temperature drops by 12 K (leaving a building)',
        'inemo', 'hip'),
}


@dataclass
class SimulatedRecording:
    """
    One simulated recording: truth, raw sensor values as a driver publishes them, calibration.

    ``accel`` (m/s^2), ``gyro`` (rad/s) at ``imu_t``; ``mag`` (tesla) at ``mag_t``, z = NaN
    for the 2D compass. ``*_counts`` are the chip counts the board sends (the board
    simulator encodes them). ``mag_index`` gives, for every IMU sample, the index of the
    newest mag sample (the held value a 100 Hz iNEMO frame carries), -1 before the first.
    ``true_calibration`` maps raw values back to truth: ``calibrated = matrix @ (raw - offset)``.
    """

    name: str
    seed: int
    board: str
    placement: str
    truth: motion.MotionTruth
    imu_t: np.ndarray
    accel: np.ndarray
    gyro: np.ndarray
    mag_t: np.ndarray
    mag: np.ndarray
    true_calibration: dict
    earth_field_enu: np.ndarray
    temperature_c: np.ndarray
    pressure_pa: np.ndarray
    accel_counts: np.ndarray
    gyro_counts: np.ndarray
    mag_counts: np.ndarray
    mag_index: np.ndarray
    chips: dict
    error_models: dict
    path_length_m: float
    description: str = ''
    metadata: dict = dataclass_field(default_factory=dict)

    @property
    def imu_rate_hz(self):
        """Return the IMU sample rate."""
        return IMU_RATE_HZ

    @property
    def duration_s(self):
        """Return the recording length."""
        return float(self.imu_t[-1] - self.imu_t[0]) if self.imu_t.size else 0.0


def _jitter(rng, nominal, fraction):
    return nominal * (1.0 + fraction * (2.0 * rng.random() - 1.0))


# What the README asks of a wearer after switching on: turn on the spot once each way. With
# the board on the hip that is the one full ring of magnetometer samples a walk that never
# turns full circle (out and back, an open path) gets; the calibration session learns it.
CALIBRATION_GESTURE = (motion.Segment('stop', 2.0), motion.Segment('turn_in_place', 360.0),
                       motion.Segment('turn_in_place', -360.0), motion.Segment('stop', 2.0))
# The paper table's hip-worn walks: a loop, out and back, an open path.
HIP_WALK_SCENARIOS = ('hip_walk_loop', 'hip_out_and_back', 'hip_open_path')
GESTURE_SCENARIOS = HIP_WALK_SCENARIOS + ('compass_2d_walk',)


def _walk_plan(name, rng, gesture=None):
    """
    Return (plan, speed, step frequency, initial heading deg) of a walking scenario.

    ``gesture``: start with CALIBRATION_GESTURE (None: as the scenario does).
    """
    speed = _jitter(rng, motion.WALK_SPEED_M_S, 0.08)
    step_frequency = _jitter(rng, motion.STEP_FREQUENCY_HZ, 0.04)
    heading = 360.0 * rng.random()
    if name in ('hip_walk_loop', 'foot_walk', 'compass_2d_walk'):
        length = _jitter(rng, 30.0 if name == 'hip_walk_loop' else 18.0, 0.15)
        width = _jitter(rng, 15.0 if name == 'hip_walk_loop' else 9.0, 0.15)
        laps = 2 if name == 'hip_walk_loop' else 1
        plan = motion.rectangle_loop(length, width, laps=laps, stop_s=5.0 if laps > 1 else 0.0)
        if laps > 1:
            plan = plan[:-1]  # no stop after the last lap: the lead-out stands still
    elif name == 'hip_out_and_back':
        leg = _jitter(rng, 60.0, 0.1)
        plan = [motion.Segment('walk', leg), motion.Segment('stop', 2.0),
                motion.Segment('turn_in_place', 180.0), motion.Segment('stop', 1.0),
                motion.Segment('walk', leg)]
    elif name == 'hip_open_path':
        turns = [_jitter(rng, angle, 0.2) for angle in (45.0, -90.0, 30.0, 60.0)]
        legs = [_jitter(rng, length, 0.15) for length in (35.0, 30.0, 30.0, 25.0, 30.0)]
        plan = [motion.Segment('walk', legs[0]), motion.Segment('turn', turns[0]),
                motion.Segment('walk', legs[1]), motion.Segment('turn', turns[1]),
                motion.Segment('walk', legs[2]), motion.Segment('stop', 4.0),
                motion.Segment('walk', legs[3]), motion.Segment('turn', turns[2]),
                motion.Segment('turn', turns[3]), motion.Segment('walk', legs[4])]
    elif name == 'wrist_small_motion':
        leg = _jitter(rng, 30.0, 0.1)
        plan = [motion.Segment('walk', leg), motion.Segment('stop', 2.0),
                motion.Segment('turn_in_place', 180.0), motion.Segment('walk', leg)]
    elif name == 'bias_step':
        plan = []
        for index in range(4):
            plan += [motion.Segment('walk', _jitter(rng, 30.0, 0.2)),
                     motion.Segment('stop', 8.0),
                     motion.Segment('turn_in_place', 180.0 if index % 2 == 0 else -180.0)]
        plan.append(motion.Segment('walk', 20.0))
    else:
        raise ScenarioError(f'{name} is not a walking scenario')
    if name in GESTURE_SCENARIOS if gesture is None else gesture:
        plan = list(CALIBRATION_GESTURE) + plan
    return plan, speed, step_frequency, heading


def _rotation_steps(name, rng):
    if name == 'full_rotations':
        steps = [motion.Rotation3(0, 0, 360, 6.0), motion.Rotation3(0, 360, 0, 6.0),
                 motion.Rotation3(360, 0, 0, 6.0), motion.Rotation3(0, 90, 0, 2.0),
                 motion.Rotation3(360, 0, 0, 6.0), motion.Rotation3(0, -135, 0, 3.0),
                 motion.Rotation3(0, 0, 360, 6.0), motion.Rotation3(0, 45, 0, 2.0)]
        poses = 10
    else:
        steps = []
        poses = 24
    for _ in range(poses):
        yaw, pitch, roll = rng.uniform(-120, 120), rng.uniform(-70, 70), rng.uniform(-120, 120)
        duration = max(1.5, max(abs(yaw), abs(pitch), abs(roll)) / 60.0)
        steps.append(motion.Rotation3(yaw, pitch, roll, duration, pause=rng.uniform(1.0, 2.0)))
    return steps


def _motion(name, spec, rng, duration_s, leg_length, gesture=None, standing_sway_deg=0.0):
    """Return (MotionTruth, natural duration) sampled at the IMU rate."""
    if spec.placement == 'hand':
        steps = _rotation_steps(name, rng)
        natural = motion.rotations_duration(steps)
        t = _time_axis(natural if duration_s is None else duration_s)
        return motion.handheld_rotations(t, steps, rng=rng), natural
    plan, speed, step_frequency, heading = _walk_plan(name, rng, gesture)
    if spec.placement == 'foot':
        natural = motion.foot_plan_duration(plan, speed=speed, step_frequency=step_frequency)
        t = _time_axis(natural if duration_s is None else duration_s)
        return motion.foot_motion(t, plan, speed=speed, step_frequency=step_frequency,
                                  initial_heading_deg=heading), natural
    natural = motion.resolve_plan(plan, speed=speed).duration
    t = _time_axis(natural if duration_s is None else duration_s)
    truth = motion.walking_motion(t, plan, placement=spec.placement, speed=speed,
                                  step_frequency=step_frequency, initial_heading_deg=heading,
                                  rng=rng, leg_length_m=leg_length,
                                  standing_sway_deg=standing_sway_deg)
    return truth, natural


def _time_axis(duration_s):
    if not np.isfinite(duration_s) or duration_s < 1.0:
        raise ScenarioError(f'duration must be at least 1 s, not {duration_s}')
    if duration_s > MAX_DURATION_S:
        # (30 simulated minutes peaked at 280 MB.)
        raise ScenarioError(f'duration must be at most {MAX_DURATION_S:g} s (6 h), not '
                            f'{duration_s:g}; simulate a longer run as several bags')
    return np.arange(int(round(duration_s * IMU_RATE_HZ))) / IMU_RATE_HZ


def default_chips(board, placement):
    """Return the chip models (accel, gyro, mag) a board runs with for a placement."""
    if board == 'inemo':
        # The wrist and the foot exceed +-2 g; the driver selects the range at connect.
        accel_range = {'wrist': 4, 'foot': 8}.get(placement, 2)
        # Foot pitch rates pass 300 deg/s: the LPR430AL's 1x output reaches 1200 deg/s.
        gyro_range = 1200.0 if placement == 'foot' else 300.0
        return {'accel': chip_models.Lsm303dlhAccel(range_g=accel_range),
                'gyro': chip_models.StAnalogGyro(range_dps=gyro_range),
                'mag': chip_models.Lsm303dlhMag(gain_code=1, odr_hz=30.0)}
    if board == 'bodyguard':
        return {'accel': chip_models.Mma7260Accel(range_g=2.0 if placement != 'foot' else 6.0),
                'gyro': chip_models.Enc03rGyro(),
                'mag': chip_models.Hmc6352Compass()}
    raise ScenarioError(f'board must be one of {BOARDS}, not {board!r}')


def simulate_scenario(name, seed, board=None, duration_s=None, field_t=49.5e-6,
                      inclination_deg=68.0, declination_deg=3.0, gesture=None,
                      standing_sway_deg=0.0):
    """
    Return the SimulatedRecording of scenario ``name`` with random ``seed``.

    ``board`` defaults to the scenario's own board ('inemo', or 'bodyguard' for
    compass_2d_walk). ``duration_s`` cuts the scenario short or extends it standing still.
    ``gesture`` False leaves out the calibration gesture the hip walks start with (the same
    walk otherwise: a wearer who walks off at once); True adds it to any walk.
    ``standing_sway_deg`` > 0 makes a hip-worn walker sway while standing (walking_motion).
    """
    if name not in SCENARIOS:
        raise ScenarioError(f'unknown scenario {name!r}; choose one of {sorted(SCENARIOS)}')
    spec = SCENARIOS[name]
    board = spec.board if board is None else board
    if board not in BOARDS:
        raise ScenarioError(f'board must be one of {BOARDS}, not {board!r}')
    rng = np.random.default_rng([int(seed), sorted(SCENARIOS).index(name)])
    # The fourth stream (the walker's leg) came after the others, which it leaves as they were.
    motion_rng, error_rng, noise_rng, walker_rng = (np.random.default_rng(s) for s in
                                                    rng.bit_generator.seed_seq.spawn(4))
    leg_length = _jitter(walker_rng, motion.LEG_LENGTH_M, LEG_LENGTH_SPREAD)
    truth, natural_duration = _motion(name, spec, motion_rng, duration_s, leg_length, gesture,
                                      standing_sway_deg)
    chips = default_chips(board, spec.placement)
    ambient = 20.0 + 6.0 * error_rng.random()
    steps = ((0.3 * truth.t[-1], -12.0),) if name == 'bias_step' else ()
    temperature = errors.board_temperature(truth.t, ambient_c=ambient, ambient_steps=steps)
    factory = errors.inemo_error_models if board == 'inemo' else errors.bodyguard_error_models
    models = factory(error_rng, chips['accel'], chips['gyro'], chips['mag'], temperature[0])

    accel, accel_counts = models['accel'].measure(truth.specific_force_body, temperature,
                                                  noise_rng)
    gyro, gyro_counts = models['gyro'].measure(truth.angular_velocity_body, temperature,
                                               noise_rng)
    field_enu = motion.earth_field(field_t, inclination_deg, declination_deg)
    field_body = truth.rotation.inv().apply(field_enu)
    disturbance = None
    if name == 'magnetic_disturbance':
        # A small magnet ~15 cm away: ~40 uT, kept inside the +-1.3 G range of the chip.
        direction = noise_rng.normal(size=3)
        disturbance = errors.magnet_disturbance(
            truth.t, 0.45 * truth.t[-1], 15.0, 40e-6 * direction / np.linalg.norm(direction))
    mag_rate = chips['mag'].odr_hz if board == 'inemo' else chips['mag'].rate_hz
    stride = IMU_RATE_HZ / mag_rate
    mag_samples = np.arange(0.0, truth.t.size, stride)
    mag_rows = np.floor(mag_samples).astype(int)
    mag_t = truth.t[mag_rows] + (mag_samples - mag_rows) / IMU_RATE_HZ
    mag_truth = _interpolate_rows(field_body, mag_samples)
    mag_disturbance = None if disturbance is None else _interpolate_rows(disturbance,
                                                                         mag_samples)
    dim = models['mag'].dim
    mag_values, mag_counts = models['mag'].measure(
        mag_truth[:, :dim], temperature[mag_rows], noise_rng,
        disturbance=None if mag_disturbance is None else mag_disturbance[:, :dim])
    if board == 'inemo':
        valid = np.all(mag_counts != -4096, axis=1)
    else:
        low, high = chips['mag'].count_limits
        valid = np.all((mag_counts > low) & (mag_counts < high), axis=1)
    mag_t, mag_values, mag_counts = mag_t[valid], mag_values[valid], mag_counts[valid]
    if dim == 2:
        mag_values = np.column_stack([mag_values, np.full(len(mag_values), np.nan)])
    mag_index = np.searchsorted(mag_t, truth.t + 1e-9, side='right') - 1

    pressure = SEA_LEVEL_PRESSURE_PA - PRESSURE_PA_PER_M * truth.position[:, 2] \
        + noise_rng.normal(scale=PRESSURE_NOISE_PA, size=truth.t.size)
    horizontal = float(np.linalg.norm(field_enu[:2]))
    calibration = {
        'accel': models['accel'].true_calibration(motion.GRAVITY, truth.t.size, temperature),
        'gyro': models['gyro'].true_calibration(0.0, truth.t.size, temperature),
        'mag': models['mag'].true_calibration(field_t if dim == 3 else horizontal,
                                              mag_t.size, temperature),
    }
    metadata = {
        'natural_duration_s': float(natural_duration),
        'earth_field_t': float(field_t), 'inclination_deg': float(inclination_deg),
        'declination_deg': float(declination_deg), 'gravity_m_s2': motion.GRAVITY,
        'mag_overflow_samples': int(np.count_nonzero(~valid)),
        'mag_rate_hz': float(mag_rate),
    }
    if 'leg_length_m' in truth.extra:
        metadata['leg_length_m'] = truth.extra['leg_length_m']
    if disturbance is not None:
        metadata['disturbance_start_s'] = float(0.45 * truth.t[-1])
        metadata['disturbance_duration_s'] = 15.0
    return SimulatedRecording(
        name=name, seed=int(seed), board=board, placement=spec.placement, truth=truth,
        imu_t=truth.t.copy(), accel=accel, gyro=gyro, mag_t=mag_t, mag=mag_values,
        true_calibration=calibration, earth_field_enu=field_enu, temperature_c=temperature,
        pressure_pa=pressure, accel_counts=accel_counts, gyro_counts=gyro_counts,
        mag_counts=mag_counts, mag_index=mag_index, chips=chips, error_models=models,
        path_length_m=truth.path_length, description=spec.description, metadata=metadata)


def _interpolate_rows(values, fractional_rows):
    """Linearly interpolate (N, k) rows at fractional row indices."""
    rows = np.arange(values.shape[0])
    return np.column_stack([np.interp(fractional_rows, rows, values[:, k])
                            for k in range(values.shape[1])])


def heading_of(truth):
    """Return the yaw (rad, ENU, from east) of the body x axis, for plots and checks."""
    forward = truth.rotation.apply(np.array([1.0, 0.0, 0.0]))
    return np.arctan2(forward[:, 1], forward[:, 0])


def step_frequency_of(truth):
    """Return the median step frequency (Hz) from the step times; NaN-free, 0 with < 2 steps."""
    if truth.step_times.size < 2:
        return 0.0
    intervals = np.diff(truth.step_times)
    intervals = intervals[intervals < 1.5 * np.median(intervals)]
    return float(1.0 / np.median(intervals)) if intervals.size else 0.0
