"""
The Bodyguard-System serial protocol, as designed here (the original is unpublished).

See docs/bodyguard_protocol.md for the full description. A frame is::

    0xAA 0x55 | version u8 | type u8 | sequence u16 | length u8 | payload | CRC-16 u16

All multi-byte fields are little-endian (what an ARM7 / Cortex-M microcontroller writes
from memory). The CRC is CRC-16/CCITT-FALSE (polynomial 0x1021, initial 0xFFFF, no
reflection, no final XOR) over version .. payload. The sequence counter counts each frame
type separately, so a lost IMU frame and a lost compass frame are told apart.

Frame types (version 1):
- 0x01 IMU (100 Hz): six u16 ADC counts ax, ay, az (MMA7260QT), gx, gy, gz (ENC-03R).
- 0x02 compass (10 Hz): s16 raw X, s16 raw Y (HMC6352 output mode 1/2), u16 sequence of
  the newest IMU frame when the compass was read (aligns the two streams).
- 0x03 status (1 Hz): u8 ADC bits, u8 g-select code, u16 IMU rate Hz, u16 compass rate Hz,
  s16 board temperature in 0.01 deg C, u16 flags (bit 0 compass missing, bit 1 ADC overrun).
"""
import binascii
from dataclasses import dataclass, field as dataclass_field
import struct

from calib3d_ros.protocols.bounded_stream import BoundedStreamParser

SYNC = b'\xaa\x55'
VERSION = 1
TYPE_IMU = 0x01
TYPE_COMPASS = 0x02
TYPE_STATUS = 0x03
PAYLOAD_LENGTHS = {TYPE_IMU: 12, TYPE_COMPASS: 6, TYPE_STATUS: 10}
HEADER_SIZE = 7  # sync 2, version, type, sequence 2, length
CRC_SIZE = 2
MAX_PAYLOAD = 64
FLAG_COMPASS_MISSING = 0x0001
FLAG_ADC_OVERRUN = 0x0002
# g-select code (GS2 GS1) -> range in g, MMA7260QT [V].
G_SELECT_RANGES = {0: 1.5, 1: 2.0, 2: 4.0, 3: 6.0}


class ProtocolError(ValueError):
    """A frame that cannot be built."""


def crc16_ccitt(data, crc=0xFFFF):
    """Return the CRC-16/CCITT-FALSE of ``data`` (``b'123456789'`` gives 0x29B1)."""
    # binascii's CRC-CCITT is this polynomial (0x1021, unreflected) in C, 30x faster.
    return binascii.crc_hqx(bytes(data), crc)


def encode_frame(frame_type, sequence, payload, version=VERSION):
    """Return one frame's bytes; raise ProtocolError if the payload does not fit."""
    payload = bytes(payload)
    if len(payload) > MAX_PAYLOAD:
        raise ProtocolError(f'payload of {len(payload)} bytes exceeds {MAX_PAYLOAD}')
    body = struct.pack('<BBHB', version, frame_type, sequence & 0xFFFF, len(payload)) + payload
    return SYNC + body + struct.pack('<H', crc16_ccitt(body))


def encode_imu(sequence, accel_counts, gyro_counts):
    """Return an IMU frame of unsigned ADC counts (3 accel, 3 gyro)."""
    values = [max(0, min(0xFFFF, int(v))) for v in list(accel_counts) + list(gyro_counts)]
    return encode_frame(TYPE_IMU, sequence, struct.pack('<6H', *values))


def encode_compass(sequence, x, y, imu_sequence):
    """Return a compass frame (raw HMC6352 X, Y and the IMU sequence it belongs to)."""
    x, y = (max(-32768, min(32767, int(v))) for v in (x, y))
    return encode_frame(TYPE_COMPASS, sequence,
                        struct.pack('<hhH', x, y, imu_sequence & 0xFFFF))


def encode_status(sequence, adc_bits, g_select, imu_rate_hz, compass_rate_hz, temperature_c,
                  flags=0):
    """Return a status frame."""
    centi = max(-32768, min(32767, int(round(temperature_c * 100.0))))
    return encode_frame(TYPE_STATUS, sequence,
                        struct.pack('<BBHHhH', adc_bits, g_select, int(imu_rate_hz),
                                    int(compass_rate_hz), centi, flags))


@dataclass(frozen=True)
class ImuSample:
    """Decoded IMU frame: sequence and unsigned ADC counts."""

    sequence: int
    accel: tuple
    gyro: tuple


@dataclass(frozen=True)
class CompassSample:
    """Decoded compass frame."""

    sequence: int
    x: int
    y: int
    imu_sequence: int


@dataclass(frozen=True)
class StatusSample:
    """Decoded status frame."""

    sequence: int
    adc_bits: int
    g_select: int
    imu_rate_hz: int
    compass_rate_hz: int
    temperature_c: float
    flags: int


def decode_payload(frame_type, sequence, payload):
    """Return the sample of a CRC-checked frame, or None for a type or length not known."""
    if PAYLOAD_LENGTHS.get(frame_type) != len(payload):
        return None
    if frame_type == TYPE_IMU:
        values = struct.unpack('<6H', payload)
        return ImuSample(sequence, values[:3], values[3:])
    if frame_type == TYPE_COMPASS:
        x, y, imu_sequence = struct.unpack('<hhH', payload)
        return CompassSample(sequence, x, y, imu_sequence)
    adc_bits, g_select, imu_rate, compass_rate, centi, flags = struct.unpack('<BBHHhH',
                                                                             payload)
    return StatusSample(sequence, adc_bits, g_select, imu_rate, compass_rate, centi / 100.0,
                        flags)


@dataclass
class ParserStats:
    """Counters of what the parser saw."""

    frames: int = 0
    crc_errors: int = 0
    unsupported: int = 0
    discarded_bytes: int = 0
    overflows: int = 0


@dataclass
class StreamParser(BoundedStreamParser):
    """
    Incremental parser of the Bodyguard byte stream.

    ``feed(data)`` returns the decoded samples (ImuSample, CompassSample, StatusSample).
    It hunts for the sync word, waits for the whole frame, checks the CRC and drops one
    byte to resynchronise on any failure. Never raises; keeps at most ``max_buffer`` bytes.
    """

    max_buffer: int = 2048
    stats: ParserStats = dataclass_field(default_factory=ParserStats)

    def __post_init__(self):
        """Start with an empty buffer."""
        self._buffer = bytearray()

    def reset(self):
        """Forget buffered bytes (after a reconnect)."""
        self._buffer.clear()

    @property
    def buffered(self):
        """Return the bytes waiting for the rest of a frame."""
        return len(self._buffer)

    def _feed_slice(self, data):
        self._append(data)
        samples = []
        buffer = self._buffer
        while True:
            start = buffer.find(SYNC)
            if start < 0:
                keep = 1 if buffer[-1:] == SYNC[:1] else 0
                self.stats.discarded_bytes += len(buffer) - keep
                del buffer[:len(buffer) - keep]
                break
            if start:
                self.stats.discarded_bytes += start
                del buffer[:start]
            if len(buffer) < HEADER_SIZE:
                break
            version, frame_type, sequence, length = struct.unpack_from('<BBHB', buffer, 2)
            if length > MAX_PAYLOAD:
                self._drop_one()
                continue
            size = HEADER_SIZE + length + CRC_SIZE
            if len(buffer) < size:
                break
            body = bytes(buffer[2:HEADER_SIZE + length])
            (received_crc,) = struct.unpack_from('<H', buffer, HEADER_SIZE + length)
            if crc16_ccitt(body) != received_crc:
                self.stats.crc_errors += 1
                self._drop_one()
                continue
            payload = body[HEADER_SIZE - 2:]
            sample = decode_payload(frame_type, sequence, payload) if version == VERSION \
                else None
            del buffer[:size]
            if sample is None:
                self.stats.unsupported += 1
                continue
            self.stats.frames += 1
            samples.append(sample)
        return samples

    def _drop_one(self):
        del self._buffer[0]
        self.stats.discarded_bytes += 1
