"""
Both serial stream parsers under long hostile streams: bounded memory, nothing false out.

B's protocol tests cover garbage, truncation and CRC errors frame by frame; these feed
megabytes of what a broken or hostile serial peer sends (random bytes, frame starts that
never finish, bit errors) in random read sizes and check that the buffer stays within its
bound and that the traced allocations do not grow with the length of the stream; and two
defects the fuzzing run found stay fixed (trace frames taken for data, large reads losing
frames).
"""
import tracemalloc

from calib3d_ros.protocols import bodyguard, inemo_v2
import numpy as np
import pytest

# A quarter of a megabyte: long enough for any growth to show against the 2-4 KiB bounds.
STREAM_BYTES = 1 << 18
MODE = inemo_v2.OutMode(inemo_v2.SELECT_ALL_SENSORS, True, 100)


def inemo_frames(count, start=0):
    """Return ``count`` consecutive UM1017 data frames."""
    return [inemo_v2.encode_data_frame(MODE, start + n, accel=(1, 2, 3), gyro=(4, 5, 6),
                                       mag=(7, 8, 9), pressure=1000, temperature=250)
            for n in range(count)]


def bodyguard_frames(count, start=0):
    """Return ``count`` consecutive Bodyguard IMU frames."""
    return [bodyguard.encode_imu(start + n, (2048, 2048, 3000), (2000, 2000, 2000))
            for n in range(count)]


def hostile_stream(kind, parser_name, rng):
    """Return about STREAM_BYTES of one kind of hostile stream for one parser."""
    if kind == 'random':
        return rng.integers(0, 256, STREAM_BYTES, dtype=np.uint8).tobytes()
    if kind == 'endless_headers':
        header = (b'\x40\xff\x52' if parser_name == 'inemo_v2'
                  else b'\xaa\x55\x01\x01\x00\x00\x40')
        return header * (STREAM_BYTES // len(header))
    frames = inemo_frames(64) if parser_name == 'inemo_v2' else bodyguard_frames(64)
    stream = bytearray(b''.join(frames) * (STREAM_BYTES // len(b''.join(frames))))
    for position in rng.integers(0, len(stream), len(stream) // 200):
        stream[position] ^= 1 << int(rng.integers(0, 8))
    return bytes(stream)


def new_parser(parser_name):
    """Return a fresh parser as the drivers configure it."""
    if parser_name == 'inemo_v2':
        return inemo_v2.StreamParser(mode=MODE)
    return bodyguard.StreamParser()


@pytest.mark.parametrize('kind', ['random', 'endless_headers', 'bit_errors'])
@pytest.mark.parametrize('parser_name', ['inemo_v2', 'bodyguard'])
def test_a_long_hostile_stream_keeps_memory_bounded(parser_name, kind):
    rng = np.random.default_rng(17)
    stream = hostile_stream(kind, parser_name, rng)
    parser = new_parser(parser_name)
    sizes = rng.integers(1, 1025, len(stream) // 256)
    cuts = np.minimum(np.cumsum(sizes), len(stream))
    largest = 0
    tracemalloc.start()
    try:
        start = 0
        checkpoints = []
        for index, cut in enumerate(cuts):
            parser.feed(stream[start:cut])
            start = cut
            largest = max(largest, parser.buffered)
            if index in (len(cuts) // 4, len(cuts) - 1):
                checkpoints.append(tracemalloc.get_traced_memory()[0])
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert largest <= parser.max_buffer
    # What the parser holds after a quarter of the stream is all it ever holds: frames
    # returned are dropped by this loop, so any growth would be the parser's own.
    assert checkpoints[1] - checkpoints[0] < 64 * 1024
    assert peak < 2 * 1024 * 1024


def test_a_trace_frame_is_never_taken_for_sensor_data():
    """A UM1017 trace frame (control 0x41) of the data length must not become a sample."""
    session = inemo_v2.HostSession()
    session.state = 'streaming'
    parser = inemo_v2.StreamParser(mode=MODE)
    trace = bytes([inemo_v2.CONTROL_TRACE, MODE.data_length, 0x13]) + bytes(
        range(100, 100 + MODE.data_length - 1))
    # Two data frames: the first after garbage is confirmed by the start of the next.
    frames = parser.feed(trace + b''.join(inemo_frames(2)))
    samples = [session.handle(frame, 0.0) for frame in frames]
    assert frames[0].control == inemo_v2.CONTROL_TRACE and samples[0] is None
    assert samples[1:] and all(isinstance(s, inemo_v2.DataSample) for s in samples[1:])


@pytest.mark.parametrize('parser_name', ['inemo_v2', 'bodyguard'])
def test_one_read_larger_than_the_buffer_bound_loses_no_valid_frame(parser_name):
    """A driver catching up after a stall reads more than max_buffer at once."""
    parser = new_parser(parser_name)
    frames = inemo_frames(400) if parser_name == 'inemo_v2' else bodyguard_frames(400)
    burst = b''.join(frames)
    assert len(burst) > parser.max_buffer
    decoded = parser.feed(burst)
    assert len(decoded) >= len(frames) - 1
