"""
Faults met in the field, through the calibration node's own code path (CalibrationProcessor).

A board turned in the hand (B's ``full_rotations`` scenario, iNEMO V2 error models) meets
a magnet held near it for 10 s, and a sudden hard-iron step (something magnetised fixed to
the board, as a temperature jump shifts an offset). The measured recovery times are printed
(``pytest -s``) and bounded by the assertions; docs/bad_input.md quotes them.
"""
from dataclasses import dataclass

from calib3d_ros.ros.calibration_processor import CalibrationProcessor
from calib3d_ros.ros.conversions import make_imu, make_magnetic_field, seconds_to_stamp
from calib3d_ros.simulation.scenarios import simulate_scenario
from calib3d_ros.simulation.sensor_errors import magnet_disturbance
import numpy as np
import pytest
from std_msgs.msg import Header

# Stamps start well after zero, as a driver's receive-time stamps do.
STAMP_ORIGIN_S = 5000.0
OBSERVE_EVERY_S = 0.25
MAGNET_START_S = 40.0
MAGNET_DURATION_S = 10.0
MAGNET_FIELD_T = 40e-6
# Bound on the time back to 'converged' after the magnet is gone (it fades out over 1 s).
RECONVERGE_BOUND_S = 5.0
STEP_AT_S = 30.0
STEP_DIRECTION = np.array([9.0, -7.0, 6.0]) / np.linalg.norm([9.0, -7.0, 6.0])
# The magnetometer relearns a step once it has lasted relearn_after_s (20 s by default) and
# the samples since the step pass every gate; 10 s more covers the motion it needs.
RELEARN_BOUND_S = 30.0
OFFSET_TOLERANCE_T = 1.0e-6
# Long enough for the 10 s magnet at 40 s and for a step at 30 s plus the bound.
RECORDING_S = 66.0


@dataclass
class Observation:
    """The magnetometer's diagnostics and applied calibration at one moment."""

    t: float
    state: str
    level: int
    message: str
    offset: np.ndarray


def replay(recording, mag):
    """Feed the recording (with ``mag`` replacing its raw field) through a processor."""
    processor = CalibrationProcessor({'calibration_file': ''})
    events = sorted([(t, 0, i) for i, t in enumerate(recording.imu_t)]
                    + [(t, 1, i) for i, t in enumerate(recording.mag_t)])
    observations = []
    next_observation = 0.0
    for t, kind, index in events:
        header = Header(frame_id='imu_link', stamp=seconds_to_stamp(STAMP_ORIGIN_S + t))
        if kind == 0:
            output = processor.on_imu(make_imu(header, recording.accel[index],
                                               recording.gyro[index]))
        else:
            output = processor.on_mag(make_magnetic_field(header, mag[index]))
        assert output is not None, f'a clean message was skipped at t = {t:.2f} s'
        if t >= next_observation:
            next_observation += OBSERVE_EVERY_S
            now = STAMP_ORIGIN_S + t
            array = processor.diagnostics(now, {'imu': now, 'mag': now})
            status = next(s for s in array.status if s.name.endswith(': mag'))
            values = {kv.key: kv.value for kv in status.values}
            # DiagnosticStatus.level is a one-byte ``bytes`` in rclpy.
            observations.append(Observation(t, values['state'], status.level[0], status.message,
                                            processor.estimates()['mag'].offset.copy()))
    return observations


def during(observations, start, end):
    """Return the observations with start <= t < end."""
    return [o for o in observations if start <= o.t < end]


@pytest.fixture(scope='module')
def tumbling():
    """Return an iNEMO V2 turned through every orientation by hand, with pauses."""
    return simulate_scenario('full_rotations', 3, duration_s=RECORDING_S)


def test_a_magnet_for_10_s_is_reported_and_does_not_move_the_calibration(tumbling):
    recording = tumbling
    distortion = recording.error_models['mag'].distortion
    direction = np.array([0.6, -0.3, 0.74])
    magnet_body = magnet_disturbance(recording.mag_t, MAGNET_START_S, MAGNET_DURATION_S,
                                     MAGNET_FIELD_T * direction / np.linalg.norm(direction))
    # The magnet's field goes through the same soft iron as the earth's.
    observations = replay(recording, recording.mag + magnet_body @ distortion.T)
    true_offset = recording.true_calibration['mag'].offset

    before = during(observations, MAGNET_START_S - 1.0, MAGNET_START_S)
    assert before and all(o.state == 'converged' for o in before), \
        'the test needs a converged magnetometer before the magnet comes'
    accepted = before[-1].offset
    assert np.linalg.norm(accepted - true_offset) < OFFSET_TOLERANCE_T

    magnet = during(observations, MAGNET_START_S + 1.0, MAGNET_START_S + MAGNET_DURATION_S)
    disturbed = [o for o in magnet if o.state == 'disturbed']
    assert len(disturbed) >= 0.8 * len(magnet), \
        f'only {len(disturbed)} of {len(magnet)} observations said disturbed'
    assert all(o.message.startswith('disturbed: field') for o in disturbed)
    assert all(o.level == 1 for o in disturbed)  # WARN

    after_start = during(observations, MAGNET_START_S, recording.imu_t[-1] + 1.0)
    moved = max(np.linalg.norm(o.offset - accepted) for o in after_start)
    assert moved < 0.05 * MAGNET_FIELD_T, f'the calibration moved by {moved * 1e6:.2f} uT'

    gone = MAGNET_START_S + MAGNET_DURATION_S
    converged_again = next(o.t for o in during(observations, gone, 1e9)
                           if o.state == 'converged')
    print(f'\nmagnet: {len(disturbed)}/{len(magnet)} observations disturbed, calibration '
          f'moved {moved * 1e6:.3f} uT, converged again {converged_again - gone:.2f} s after '
          'the magnet left')
    assert converged_again - gone <= RECONVERGE_BOUND_S
    assert all(o.state == 'converged' for o in during(observations, converged_again + 1.0, 1e9))


# 13 uT (a quarter of the field) leaves the tolerance in only some orientations: the
# episode lasts while the calibrated magnitudes spread wide, so the new offset does not
# leak into the window (a mixed fit 6 uT from both offsets was accepted before).
@pytest.mark.parametrize('step_t', [26e-6, 13e-6])
def test_a_sudden_hard_iron_step_is_relearned_within_the_bound(tumbling, step_t):
    recording = tumbling
    step_vector = step_t * STEP_DIRECTION
    step = np.where((recording.mag_t >= STEP_AT_S)[:, None], step_vector, 0.0)
    observations = replay(recording, recording.mag + step)
    true_offset = recording.true_calibration['mag'].offset

    before = during(observations, STEP_AT_S - 1.0, STEP_AT_S)
    assert before and before[-1].state == 'converged'
    assert np.linalg.norm(before[-1].offset - true_offset) < OFFSET_TOLERANCE_T

    # First it looks like a disturbance: the old calibration stays until the step is proven.
    first_seconds = during(observations, STEP_AT_S + 1.0, STEP_AT_S + 10.0)
    assert any(o.state == 'disturbed' for o in first_seconds)
    assert all(np.linalg.norm(o.offset - before[-1].offset) < OFFSET_TOLERANCE_T
               for o in first_seconds)

    new_offset = true_offset + step_vector
    after = during(observations, STEP_AT_S, 1e9)
    errors = np.array([np.linalg.norm(o.offset - new_offset) for o in after])
    outside = np.flatnonzero(errors >= OFFSET_TOLERANCE_T)
    assert outside.size < len(after), 'the step was never relearned'
    relearned_at = after[outside[-1] + 1].t if outside.size else after[0].t
    print(f'\nhard-iron step of {step_t * 1e6:.1f} uT relearned '
          f'{relearned_at - STEP_AT_S:.2f} s after it happened (offset within '
          f'{OFFSET_TOLERANCE_T * 1e6:.1f} uT of the new truth, and stays there)')
    assert relearned_at - STEP_AT_S <= RELEARN_BOUND_S
    assert after[-1].state == 'converged'
