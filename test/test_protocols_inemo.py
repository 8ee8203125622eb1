"""UM1017 (iNEMO V2) frames, commands, stream parser and host session."""
from calib3d_ros.protocols import inemo_v2
from calib3d_ros.protocols.sequence_counter import SequenceCounter
from hypothesis import example, given, settings, strategies as st
import pytest

MODE = inemo_v2.OutMode(inemo_v2.SELECT_ALL_SENSORS, True, 100)


def data_frame(counter):
    return inemo_v2.encode_data_frame(MODE, counter, accel=(1, -2, 1000), gyro=(4, 5, -6),
                                      mag=(7, -8, 9), pressure=16212, temperature=6400)


def feed_in_chunks(parser, stream, chunk):
    frames = []
    for start in range(0, len(stream), chunk):
        frames += parser.feed(stream[start:start + chunk])
    return frames


def counters(frames):
    return [inemo_v2.decode_data_payload(f.payload, MODE).counter for f in frames
            if f.kind == 'data']


def test_commands_have_the_documented_bytes():
    assert inemo_v2.connect_command() == bytes.fromhex('200100')
    assert inemo_v2.start_command() == bytes.fromhex('200152')
    assert inemo_v2.stop_command() == bytes.fromhex('200153')
    # raw (b5) + all five sensors = 0x3F; 100 Hz = code 5 << 3 = 0x28; continuous.
    assert inemo_v2.set_out_mode_command(100) == bytes.fromhex('2005503f280000')
    assert inemo_v2.set_sensor_parameter_command(0, 1, 1) == bytes.fromhex('2004200001' + '01')
    with pytest.raises(inemo_v2.ProtocolError):
        inemo_v2.set_out_mode_command(rate_hz=99)


def test_data_frame_round_trip_and_length():
    frame = data_frame(513)
    assert len(frame) == 27 and frame[:3] == bytes([0x40, 25, 0x52])
    sample = inemo_v2.decode_data_payload(frame[3:], MODE)
    assert sample.counter == 513
    assert sample.accel == (1, -2, 1000) and sample.gyro == (4, 5, -6)
    assert sample.mag == (7, -8, 9) and sample.pressure == 16212
    assert sample.temperature == 6400
    assert inemo_v2.OutMode(0x1F | inemo_v2.SELECT_AHRS, True, 50).data_length == 53
    mode = inemo_v2.decode_out_mode(bytes.fromhex('3f280000'))
    assert mode == MODE


def test_out_of_range_values_saturate_instead_of_raising():
    frame = inemo_v2.encode_data_frame(MODE, 70000, accel=(40000, -40000, 0), gyro=(0, 0, 0),
                                       mag=(0, 0, 0), pressure=-5, temperature=0)
    sample = inemo_v2.decode_data_payload(frame[3:], MODE)
    assert sample.counter == 70000 & 0xFFFF
    assert sample.accel[:2] == (32767, -32768) and sample.pressure == 0


@pytest.mark.parametrize('chunk', [1, 5, 27, 4096])
def test_parser_resynchronises_after_garbage_and_truncation(chunk):
    stream = (bytes.fromhex('800100') + b'garbage\x40\x19' + data_frame(1)
              + data_frame(2)[:10] + data_frame(3) + data_frame(4) + bytes.fromhex('800153'))
    parser = inemo_v2.StreamParser(mode=MODE)
    frames = feed_in_chunks(parser, stream, chunk)
    assert counters(frames) == [1, 3, 4]
    acks = [f.message_id for f in frames if f.kind == 'ack']
    assert acks == [inemo_v2.MSG_CONNECT, inemo_v2.MSG_STOP_ACQUISITION]
    assert parser.stats.discarded_bytes >= len('garbage') + 10
    assert parser.buffered == 0


def samples(frames):
    return [inemo_v2.decode_data_payload(f.payload, MODE) for f in frames if f.kind == 'data']


@pytest.mark.parametrize('chunk', [1, 7, 4096])
@pytest.mark.parametrize('damage', ['cut by 1', 'cut by 2', 'cut, then noise of its length'])
def test_a_damaged_frame_whose_counter_continues_is_not_delivered(damage, chunk):
    # Found in review (session 21): a frame whose counter continued the one before was taken
    # without a look at what followed, so a cut frame went out with the next frame's first
    # bytes as its temperature, or with noise as 244 m/s^2 and 107 rad/s.
    damaged = {'cut by 1': data_frame(2)[:-1], 'cut by 2': data_frame(2)[:-2],
               'cut, then noise of its length': data_frame(2)[:9] + bytes(range(0x61, 0x73))}
    stream = data_frame(1) + damaged[damage] + data_frame(3) + data_frame(4)
    frames = feed_in_chunks(inemo_v2.StreamParser(mode=MODE), stream, chunk)
    assert [s.counter for s in samples(frames)] == [1, 3, 4]
    assert all(s.temperature == 6400 and s.accel == (1, -2, 1000) for s in samples(frames))


def test_counts_no_chip_gives_mark_a_misframed_frame():
    parser = inemo_v2.StreamParser(mode=MODE)
    wild = inemo_v2.encode_data_frame(MODE, 2, accel=(1, -2, 24930), gyro=(4, 5, -6),
                                      mag=(7, -8, 9), pressure=16212, temperature=6400)
    overflow = inemo_v2.encode_data_frame(MODE, 3, accel=(1, -2, 1000), gyro=(4, 5, -6),
                                          mag=(-4096, -8, 9), pressure=16212, temperature=6400)
    frames = parser.feed(data_frame(1) + wild + overflow + data_frame(4))
    # The magnetometer's own overflow code is a real reading (the driver counts it).
    assert [s.counter for s in samples(frames)] == [1, 3, 4]
    assert parser.stats.implausible_frames == 1
    # A 16-bit ADC's gyro counts reach further; calibrated (not raw) modes are not checked.
    wide = inemo_v2.encode_data_frame(MODE, 1, accel=(1, -2, 1000), gyro=(30000, 5, -6),
                                      mag=(7, -8, 9), pressure=16212, temperature=6400)
    limits = dict(inemo_v2.RAW_COUNT_LIMITS, gyro=inemo_v2.gyro_count_limits(16))
    parser = inemo_v2.StreamParser(mode=MODE, count_limits=limits)
    assert len(parser.feed(wide + data_frame(2))) == 2
    calibrated = inemo_v2.OutMode(inemo_v2.SELECT_ALL_SENSORS, False, 100)
    stream = b''.join(inemo_v2.encode_data_frame(
        calibrated, counter, accel=(1, -2, 9810), gyro=(4, 5, -6), mag=(7, -8, 9),
        pressure=16212, temperature=6400) for counter in (1, 2))
    assert len(inemo_v2.StreamParser(mode=calibrated).feed(stream)) == 2


def test_noise_and_cut_frames_deliver_no_wrong_sensor_counts():
    # The simulator's faults at ten times their rate: 8 % of frames after noise, 2 % cut.
    import numpy as np
    rng = np.random.default_rng(11)
    stream = bytearray()
    for counter in range(1, 4001):
        if rng.random() < 0.08:
            stream += rng.integers(0, 256, int(rng.integers(1, 25)), dtype=np.uint8).tobytes()
        frame = data_frame(counter & 0xFFFF)
        stream += frame[:int(rng.integers(1, len(frame)))] if rng.random() < 0.02 else frame
    parser = inemo_v2.StreamParser(mode=MODE)
    delivered = []
    position = 0
    while position < len(stream):
        size = int(rng.integers(1, 200))
        delivered += samples(parser.feed(bytes(stream[position:position + size])))
        position += size
    wrong = [s for s in delivered
             if (s.accel, s.gyro, s.mag) != ((1, -2, 1000), (4, 5, -6), (7, -8, 9))]
    assert not wrong
    assert len(delivered) > 0.97 * 4000


def test_nack_carries_the_error_code():
    parser = inemo_v2.StreamParser(mode=MODE)
    (frame,) = parser.feed(bytes.fromhex('c0025205'))
    assert frame.kind == 'nack' and frame.payload == b'\x05'
    assert parser.feed(bytes.fromhex('c0025299')) == []  # an unknown error code is noise


def test_a_long_stream_with_a_counter_wrap_keeps_every_frame():
    stream = b''.join(data_frame(c & 0xFFFF) for c in range(65530, 65546))
    parser = inemo_v2.StreamParser(mode=MODE)
    assert len(feed_in_chunks(parser, stream, 13)) == 16
    tracker = SequenceCounter()
    lost = [tracker.update(c & 0xFFFF) for c in (65534, 65535, 0, 3, 4)]
    assert lost == [0, 0, 0, 2, 0] and tracker.lost == 2
    tracker.update(1)
    assert tracker.restarts == 1


@settings(max_examples=300, deadline=None)
@given(st.lists(st.binary(max_size=300), max_size=20))
def test_parser_never_raises_and_stays_bounded(chunks):
    parser = inemo_v2.StreamParser(mode=MODE, max_buffer=512)
    session = inemo_v2.HostSession()
    for chunk in chunks:
        frames = parser.feed(chunk)
        assert all(isinstance(f, inemo_v2.Frame) for f in frames)
        assert parser.buffered <= 512
        for frame in frames:
            session.handle(frame, 0.0)


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=200), st.integers(0, 26))
# Found by CI: 0x41 (a trace frame's control byte) with a length that swallowed two frames.
@example(garbage=b'A\x1d\x00', cut=0)
def test_garbage_then_frames_are_recovered(garbage, cut):
    parser = inemo_v2.StreamParser(mode=MODE)
    frames = parser.feed(garbage + data_frame(7)[:cut] + b''.join(
        data_frame(c) for c in range(8, 14)))
    # At most the frame next to the damage is lost.
    assert set(range(9, 14)) <= set(counters(frames))


@settings(max_examples=100, deadline=None)
@given(st.binary(max_size=300))
def test_command_parser_never_raises(data):
    parser = inemo_v2.CommandParser(max_buffer=128)
    parser.feed(data)
    assert len(parser._buffer) <= 128


def reply(frame_bytes):
    (frame,) = inemo_v2.StreamParser().feed(frame_bytes)
    return frame


def test_session_handshake_retries_after_nack_and_timeout():
    session = inemo_v2.HostSession(inemo_v2.SessionConfig(accel_range_g=4))
    assert session.poll(0.0) == inemo_v2.stop_command()
    session.handle(reply(bytes.fromhex('c0025305')), 0.01)  # not connected: nothing ran
    assert session.poll(0.02) == inemo_v2.connect_command()
    assert session.poll(1.0) == b''  # timeout -> back off
    assert session.timeouts == 1
    sent = b''
    now = 1.0
    while not sent.endswith(inemo_v2.connect_command()):
        now += 0.1
        sent += session.poll(now)
    session.handle(reply(bytes.fromhex('800100')), now)
    assert session.poll(now) == inemo_v2.set_sensor_parameter_command(0, 1, 1)
    session.handle(reply(bytes.fromhex('c0022003')), now)  # refused: retry later
    assert session.nacks == 2 and 'not executable' in session.last_error
    assert session.poll(now) == b''
    assert session.poll(now + 1.0) == inemo_v2.set_sensor_parameter_command(0, 1, 1)
    session.handle(reply(bytes.fromhex('800120')), now + 1.0)
    assert session.poll(now + 1.0) == inemo_v2.set_sensor_parameter_command(0, 0, 1)  # 100 Hz
    session.handle(reply(bytes.fromhex('800120')), now + 1.0)
    # The magnetometer's gain (GN 1) and rate (30 Hz: code 5), the gyro's range (300: 0x04).
    for setting in ('200420010101', '200420010005', '200420020004'):
        assert session.poll(now + 1.0) == bytes.fromhex(setting)
        session.handle(reply(bytes.fromhex('800120')), now + 1.0)
    assert session.poll(now + 1.0) == inemo_v2.set_out_mode_command(100)
    session.handle(reply(bytes.fromhex('800150')), now + 1.0)
    assert session.poll(now + 1.0) == inemo_v2.start_command()
    session.handle(reply(bytes.fromhex('800152')), now + 1.0)
    assert session.state == 'streaming'
    sample = session.handle(inemo_v2.Frame(0x40, 0x52, data_frame(9)[3:]), now + 1.0)
    assert sample.counter == 9
    assert session.stop() == inemo_v2.stop_command() and session.state == 'closed'


def handshake(session, refuse=()):
    """Answer every command of a handshake, refusing those in ``refuse`` as out of range."""
    sent = []
    for _ in range(20):
        command = session.poll(0.0)
        if not command:
            break
        sent.append(command)
        answer = 'c002%02x02' if command in refuse else '8001%02x'
        session.handle(reply(bytes.fromhex(answer % command[2])), 0.0)
    return sent


def test_every_chip_setting_is_sent_at_connect():
    # Found in review (session 21): only the accelerometer's were sent, so the magnetometer
    # stayed at the firmware's GN 2 while its counts were converted with GN 1's gains.
    session = inemo_v2.HostSession(inemo_v2.SessionConfig(
        accel_range_g=8, accel_odr_hz=400, mag_gain_code=7, mag_odr_hz=75.0,
        gyro_range_dps=1200.0))
    sent = handshake(session)
    assert sent[2:7] == [inemo_v2.set_sensor_parameter_command(*args) for args in (
        (0, 1, 3), (0, 0, 2), (1, 1, 7), (1, 0, 6), (2, 0, 0x08))]
    assert session.state == 'streaming' and session.refused_settings == []
    with pytest.raises(inemo_v2.ProtocolError, match='mag ODR'):
        inemo_v2.HostSession(inemo_v2.SessionConfig(mag_odr_hz=20.0))


def test_a_refused_optional_setting_is_named_and_streaming_goes_on():
    session = inemo_v2.HostSession(inemo_v2.SessionConfig(mag_gain_code=3))
    gain = inemo_v2.set_sensor_parameter_command(1, 1, 3)
    handshake(session, refuse=(gain,))
    assert session.state == 'streaming'
    assert session.refused_settings == ['mag gain code 3 (value out of range)']
    # An accelerometer setting is required: its refusal is retried, as before.
    session = inemo_v2.HostSession()
    handshake(session, refuse=(inemo_v2.set_sensor_parameter_command(0, 1, 0),))
    assert session.state == 'configuring_range'
    session.restart()
    assert session.refused_settings == []


def test_a_board_silent_while_streaming_gets_the_handshake_again():
    # Found in review (session 21): a board that stopped sending with its port still open
    # (a firmware hang, another program's Stop) left the session streaming for good.
    session = inemo_v2.HostSession()
    handshake(session)
    assert session.state == 'streaming'
    frame = inemo_v2.Frame(0x40, 0x52, data_frame(1)[3:])
    for k in range(100):  # one second of data keeps it streaming
        assert session.handle(frame, k * 0.01) is not None and session.poll(k * 0.01) == b''
    assert session.poll(0.99 + 2.0) == b'' and session.stalls == 0
    assert session.poll(0.99 + 2.1) == inemo_v2.stop_command()
    assert session.stalls == 1 and 'no data for 2.1 s' in session.last_error


def test_payload_helpers_reject_bad_input():
    with pytest.raises(inemo_v2.ProtocolError):
        inemo_v2.decode_data_payload(b'\x00' * 5, MODE)
    with pytest.raises(inemo_v2.ProtocolError):
        inemo_v2.encode_frame(0x20, 0x00, b'\x00' * 300)
    with pytest.raises(inemo_v2.ProtocolError):
        inemo_v2.decode_out_mode(b'\x3f')


def test_trace_frames_are_not_sensor_data():
    session = inemo_v2.HostSession()
    session.state = 'streaming'
    trace = inemo_v2.encode_frame(inemo_v2.CONTROL_TRACE, 0x13, b'x' * (MODE.data_length - 1))
    frames = inemo_v2.StreamParser(mode=MODE).feed(trace + data_frame(1) + data_frame(2))
    assert [f.kind for f in frames] == ['trace', 'data', 'data']
    assert [session.handle(f, 0.0) is None for f in frames] == [True, False, False]
