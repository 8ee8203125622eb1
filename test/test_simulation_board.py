"""Board simulators: what they answer and stream, and the faults they inject (no pty)."""
from calib3d_ros.protocols import bodyguard, inemo_v2
from calib3d_ros.simulation.board_simulator import BodyguardBoard, FaultPlan, InemoV2Board
from calib3d_ros.simulation.scenarios import simulate_scenario
import numpy as np
import pytest

MODE = inemo_v2.OutMode(inemo_v2.SELECT_ALL_SENSORS, True, 100)


@pytest.fixture(scope='module')
def inemo_recording():
    return simulate_scenario('hip_walk_loop', 2, duration_s=5)


def replies(board, command, elapsed=0.0):
    return inemo_v2.StreamParser().feed(board.receive(command, elapsed))


def test_inemo_refuses_everything_before_connect(inemo_recording):
    board = InemoV2Board(inemo_recording)
    (nack,) = replies(board, inemo_v2.start_command())
    assert nack.kind == 'nack' and nack.payload == bytes([inemo_v2.ERROR_NOT_CONNECTED])
    assert board.advance(1.0) == b''
    (ack,) = replies(board, inemo_v2.connect_command())
    assert ack.kind == 'ack' and ack.message_id == inemo_v2.MSG_CONNECT
    (fw,) = replies(board, inemo_v2.command(inemo_v2.MSG_GET_FW_VERSION))
    assert fw.payload == b'iNEMO Firmware_Version_2.2'


def test_inemo_streams_the_recording_from_the_current_sample(inemo_recording):
    board = InemoV2Board(inemo_recording)
    for command in (inemo_v2.connect_command(), inemo_v2.set_sensor_parameter_command(0, 0, 1),
                    inemo_v2.set_out_mode_command(100), inemo_v2.start_command()):
        assert replies(board, command, 1.0)[0].kind == 'ack'
    parser = inemo_v2.StreamParser(mode=MODE)
    frames = parser.feed(board.advance(2.0))
    samples = [inemo_v2.decode_data_payload(f.payload, MODE) for f in frames]
    assert len(samples) == 100  # 1.0 s < t <= 2.0 s at 100 Hz
    assert [s.counter for s in samples[:3]] == [1, 2, 3]
    first_row = int(np.searchsorted(inemo_recording.imu_t, 1.0, side='right'))
    assert samples[0].accel == tuple(inemo_recording.accel_counts[first_row])
    assert samples[5].gyro == tuple(inemo_recording.gyro_counts[first_row + 5])
    assert replies(board, inemo_v2.stop_command(), 2.0)[0].kind == 'ack'
    assert board.advance(3.0) == b''


def test_inemo_at_the_default_50_hz_accel_rate_repeats_every_sample(inemo_recording):
    board = InemoV2Board(inemo_recording)
    for command in (inemo_v2.connect_command(), inemo_v2.set_out_mode_command(100),
                    inemo_v2.start_command()):
        replies(board, command)
    frames = inemo_v2.StreamParser(mode=MODE).feed(board.advance(0.5))
    accel = [inemo_v2.decode_data_payload(f.payload, MODE).accel for f in frames]
    first = board.start_row % 2  # the chip samples on even rows; frames begin anywhere
    assert all(accel[k] == accel[k + 1] for k in range(first, 40, 2))
    assert len({accel[k] for k in range(first, 40, 2)}) > 5


def test_inemo_range_command_requantises_the_accelerometer(inemo_recording):
    board = InemoV2Board(inemo_recording)
    replies(board, inemo_v2.connect_command())
    assert replies(board, inemo_v2.set_sensor_parameter_command(0, 1, 1))[0].kind == 'ack'
    assert replies(board, inemo_v2.set_sensor_parameter_command(0, 1, 2))[0].kind == 'nack'
    replies(board, inemo_v2.set_sensor_parameter_command(0, 0, 1))
    replies(board, inemo_v2.set_out_mode_command(100))
    replies(board, inemo_v2.start_command())
    (frame,) = inemo_v2.StreamParser(mode=MODE).feed(board.advance(0.01) + board.advance(0.02))[:1]
    sample = inemo_v2.decode_data_payload(frame.payload, MODE)
    expected = np.round(inemo_recording.accel[1] / (2e-3 * 9.80665))
    assert np.array_equal(sample.accel, expected)


def test_inemo_mag_gain_and_gyro_range_requantise_and_a_foreign_mag_rate_is_refused(
        inemo_recording):
    board = InemoV2Board(inemo_recording)
    replies(board, inemo_v2.connect_command())
    assert replies(board, inemo_v2.set_sensor_parameter_command(1, 1, 4))[0].kind == 'ack'
    assert replies(board, inemo_v2.set_sensor_parameter_command(2, 0, 0x08))[0].kind == 'ack'
    # The recording's magnetometer sampled at 30 Hz: that rate is taken, no other.
    assert replies(board, inemo_v2.set_sensor_parameter_command(1, 0, 5))[0].kind == 'ack'
    (refused,) = replies(board, inemo_v2.set_sensor_parameter_command(1, 0, 6))
    assert refused.kind == 'nack' and refused.payload == bytes([inemo_v2.ERROR_NOT_EXECUTABLE])
    assert replies(board, inemo_v2.set_sensor_parameter_command(1, 1, 8))[0].kind == 'nack'
    replies(board, inemo_v2.set_out_mode_command(100))
    replies(board, inemo_v2.start_command())
    frames = inemo_v2.StreamParser(mode=MODE).feed(board.advance(0.5))
    samples = [inemo_v2.decode_data_payload(f.payload, MODE) for f in frames]
    row = board.start_row + 10
    mag_row = int(inemo_recording.mag_index[row])
    # GN 4 (+-4.0 G): 430 / 385 LSB per gauss; the LPR430AL's 1x output: 0.83 mV/(deg/s).
    expected_mag = np.round(inemo_recording.mag[mag_row] * 1e4 * np.array([430, 430, 385]))
    assert np.array_equal(samples[10].mag, expected_mag)
    gyro_counts_per_rad_s = np.array([0.83, 0.83, 3.752]) * 1e-3 * 4096 / 3.3 * 180 / np.pi
    expected_gyro = np.round(inemo_recording.gyro[row] * gyro_counts_per_rad_s)
    assert np.array_equal(samples[10].gyro, expected_gyro)


def test_injected_nacks_and_faults_are_reported(inemo_recording):
    plan = FaultPlan(nack_commands=2, garbage_rate_hz=20.0, truncate_probability=0.05,
                     drop_probability=0.05, seed=3)
    board = InemoV2Board(inemo_recording, plan)
    assert replies(board, inemo_v2.connect_command())[0].kind == 'nack'
    assert replies(board, inemo_v2.connect_command())[0].kind == 'nack'
    assert replies(board, inemo_v2.connect_command())[0].kind == 'ack'
    replies(board, inemo_v2.set_out_mode_command(100))
    replies(board, inemo_v2.start_command())
    data = board.advance(5.0)
    injected = board.injected
    assert injected.nacks == 2
    assert injected.garbage_bursts > 50 and injected.truncated > 10 and injected.dropped > 10
    parser = inemo_v2.StreamParser(mode=MODE)
    frames = parser.feed(data)
    assert parser.stats.discarded_bytes >= injected.garbage_bytes * 0.5
    assert len(frames) >= board.frames_sent - injected.dropped - 3 * (
        injected.truncated + injected.garbage_bursts)


def test_bodyguard_free_runs_imu_compass_and_status():
    recording = simulate_scenario('compass_2d_walk', 2, duration_s=3)
    board = BodyguardBoard(recording)
    samples = bodyguard.StreamParser().feed(board.advance(3.0))
    imu = [s for s in samples if isinstance(s, bodyguard.ImuSample)]
    compass = [s for s in samples if isinstance(s, bodyguard.CompassSample)]
    status = [s for s in samples if isinstance(s, bodyguard.StatusSample)]
    assert len(imu) == 300 and len(compass) == 30 and len(status) == 3
    assert imu[10].accel == tuple(recording.accel_counts[10])
    assert (compass[3].x, compass[3].y) == tuple(recording.mag_counts[3])
    assert compass[3].imu_sequence == 31  # the compass read at sample 30 (sequence 31)
    assert status[0].adc_bits == 12 and status[0].g_select == 1
    assert board.finished


def test_bodyguard_corruption_is_caught_by_the_crc():
    recording = simulate_scenario('compass_2d_walk', 2, duration_s=3)
    board = BodyguardBoard(recording, FaultPlan(corrupt_probability=0.1, seed=1))
    parser = bodyguard.StreamParser()
    samples = parser.feed(board.advance(3.0))
    corrupted = board.injected.corrupted
    assert corrupted > 10
    # A corrupted length byte beyond 64 is rejected before the CRC is even computed.
    assert corrupted - 3 <= parser.stats.crc_errors <= corrupted
    assert len(samples) == 300 + 30 + 3 - board.injected.corrupted


def test_a_board_refuses_the_wrong_recording(inemo_recording):
    with pytest.raises(ValueError):
        BodyguardBoard(inemo_recording)
