"""Our Bodyguard protocol: CRC, framing, resynchronisation, bounded parser."""
from calib3d_ros.protocols import bodyguard
from hypothesis import given, settings, strategies as st
import pytest


def imu(sequence):
    return bodyguard.encode_imu(sequence, (2048, 2100, 2792), (2048, 2050, 2047))


def test_crc_is_ccitt_false():
    assert bodyguard.crc16_ccitt(b'123456789') == 0x29B1
    assert bodyguard.crc16_ccitt(b'') == 0xFFFF


def test_documented_example_frame():
    frame = bodyguard.encode_imu(5, (2048, 2048, 2792), (2048, 2050, 2047))
    assert frame.hex(' ').upper() == (
        'AA 55 01 01 05 00 0C 00 08 00 08 E8 0A 00 08 02 08 FF 07 B3 67')


def test_round_trip_of_every_frame_type():
    stream = (imu(1) + bodyguard.encode_compass(3, -120, 45, 1)
              + bodyguard.encode_status(0, 12, 1, 100, 10, 24.56, 0))
    samples = bodyguard.StreamParser().feed(stream)
    assert samples[0] == bodyguard.ImuSample(1, (2048, 2100, 2792), (2048, 2050, 2047))
    assert samples[1] == bodyguard.CompassSample(3, -120, 45, 1)
    status = samples[2]
    assert (status.adc_bits, status.g_select, status.imu_rate_hz) == (12, 1, 100)
    assert status.temperature_c == pytest.approx(24.56)


@pytest.mark.parametrize('chunk', [1, 3, 21, 1000])
def test_bad_crc_truncation_and_garbage_cost_only_the_damaged_frame(chunk):
    corrupted = bytearray(imu(2))
    corrupted[9] ^= 0x10
    stream = b'\x00\xaa\xff' + imu(1) + bytes(corrupted) + imu(3)[:11] + imu(4) + b'\xaa' \
        + imu(5)
    parser = bodyguard.StreamParser()
    samples = []
    for start in range(0, len(stream), chunk):
        samples += parser.feed(stream[start:start + chunk])
    assert [s.sequence for s in samples] == [1, 4, 5]
    assert parser.stats.crc_errors >= 1
    assert parser.stats.discarded_bytes > 0


def test_unknown_version_or_type_is_skipped_and_counted():
    future = bodyguard.encode_frame(0x01, 1, b'\x00' * 12, version=2)
    other = bodyguard.encode_frame(0x7F, 1, b'\x01\x02')
    parser = bodyguard.StreamParser()
    samples = parser.feed(future + other + imu(9))
    assert [s.sequence for s in samples] == [9]
    assert parser.stats.unsupported == 2


def test_encode_rejects_an_oversized_payload():
    with pytest.raises(bodyguard.ProtocolError):
        bodyguard.encode_frame(bodyguard.TYPE_IMU, 0, b'\x00' * 65)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.binary(max_size=400), max_size=20))
def test_parser_never_raises_and_stays_bounded(chunks):
    parser = bodyguard.StreamParser(max_buffer=256)
    for chunk in chunks:
        parser.feed(chunk)
        assert parser.buffered <= 256


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=200), st.integers(0, 20))
def test_frames_after_any_garbage_are_recovered(garbage, cut):
    parser = bodyguard.StreamParser()
    samples = parser.feed(garbage + imu(1)[:cut] + b''.join(imu(s) for s in range(2, 8)))
    assert set(range(3, 8)) <= {s.sequence for s in samples}
