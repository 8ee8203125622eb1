"""
The iNEMO V2 (STEVAL-MKI062V2) serial protocol of ST's UM1017: frames, commands, stream parser.

A frame is ``[FrameControl][Length][MessageID][Payload]`` where Length counts the ID and
the payload. The protocol has no sync word and no checksum, so the stream parser validates
every candidate frame by its control byte, its message ID and a length that fits the
message (a data frame must have exactly the length of the configured output mode), and it
confirms a data frame whose counter does not continue the previous one by looking at the
next frame's first bytes. Anything else is dropped one byte at a time and counted, so the
parser resynchronises after garbage or a truncated frame, never raises, and holds at most
``max_buffer`` bytes. Facts: SENSORS.md section 6 (ST firmware V2.2, all [V]).
"""
from dataclasses import dataclass, field as dataclass_field
import struct

from calib3d_ros.protocols.bounded_stream import BoundedStreamParser

# FrameControl bytes.
CONTROL_COMMAND = 0x20  # control frame, ACK required
CONTROL_DATA = 0x40
CONTROL_TRACE = 0x41
CONTROL_ACK = 0x80
CONTROL_NACK = 0xC0
BOARD_CONTROLS = (CONTROL_DATA, CONTROL_TRACE, CONTROL_ACK, CONTROL_NACK)

# Message IDs.
MSG_CONNECT = 0x00
MSG_DISCONNECT = 0x01
MSG_RESET = 0x02
MSG_LED = 0x08
MSG_GET_FW_VERSION = 0x13
MSG_GET_HW_VERSION = 0x14
MSG_SET_SENSOR_PARAMETER = 0x20
MSG_GET_SENSOR_PARAMETER = 0x21
MSG_SET_OUT_MODE = 0x50
MSG_GET_OUT_MODE = 0x51
MSG_START_ACQUISITION = 0x52
MSG_STOP_ACQUISITION = 0x53
KNOWN_MESSAGES = (0x00, 0x01, 0x02, 0x03, 0x07, 0x08, 0x10, 0x12, 0x13, 0x14, 0x15, 0x17,
                  0x18, 0x20, 0x21, 0x22, 0x50, 0x51, 0x52, 0x53)

# NACK error codes.
ERROR_UNSUPPORTED = 0x01
ERROR_OUT_OF_RANGE = 0x02
ERROR_NOT_EXECUTABLE = 0x03
ERROR_WRONG_SYNTAX = 0x04
ERROR_NOT_CONNECTED = 0x05
ERROR_NAMES = {1: 'command unsupported', 2: 'value out of range', 3: 'not executable',
               4: 'wrong syntax', 5: 'board not connected'}

# SetOutMode sensor-selection bits.
SELECT_AHRS = 0x80
SELECT_RAW = 0x20
SELECT_ACCEL = 0x10
SELECT_GYRO = 0x08
SELECT_MAG = 0x04
SELECT_PRESSURE = 0x02
SELECT_TEMPERATURE = 0x01
SELECT_ALL_SENSORS = 0x1F
# SetOutMode frequency codes (bits 5:3 of the frequency byte).
RATE_CODES = {1: 0, 10: 1, 25: 2, 50: 3, 30: 4, 100: 5, 400: 6}
RATE_BY_CODE = {code: rate for rate, code in RATE_CODES.items()}

# Set_Sensor_Parameter sensor numbers and parameters (SENSORS.md section 6: ST's Android
# host constants). The accelerometer and the magnetometer take the data rate as parameter 0
# and the full scale as 1; the two-axis gyro takes its full scale as parameter 0.
SENSOR_ACCEL = 0
SENSOR_MAG = 1
SENSOR_GYRO_XY = 2
PARAM_ODR = 0
PARAM_FULL_SCALE = 1
PARAM_GYRO_FULL_SCALE = 0

# ACK lengths (ID + reply) of the commands whose reply has a fixed size; the rest are 1.
ACK_LENGTHS = {0x10: 2, 0x12: 13, 0x15: 13, 0x18: 2, MSG_GET_OUT_MODE: 5}
# Replies of variable length (ASCII strings, parameter values).
VARIABLE_ACKS = (MSG_GET_FW_VERSION, MSG_GET_HW_VERSION, 0x17, MSG_GET_SENSOR_PARAMETER)


class ProtocolError(ValueError):
    """A frame or command that cannot be built or decoded."""


@dataclass(frozen=True)
class Frame:
    """One UM1017 frame: control byte, message ID and payload (after the ID)."""

    control: int
    message_id: int
    payload: bytes = b''

    @property
    def kind(self):
        """Return 'control', 'data', 'trace', 'ack' or 'nack' (type bits; 0x41 is a trace)."""
        if self.control == CONTROL_TRACE:
            return 'trace'  # type bits say data, but it carries firmware text, not samples
        return ('control', 'data', 'ack', 'nack')[self.control >> 6]

    def encode(self):
        """Return the frame's bytes."""
        return encode_frame(self.control, self.message_id, self.payload)


def encode_frame(control, message_id, payload=b''):
    """Return ``[control][len][id][payload]``; raise ProtocolError if it does not fit."""
    payload = bytes(payload)
    if not (0 <= control <= 0xFF and 0 <= message_id <= 0xFF):
        raise ProtocolError('control and message ID must be bytes')
    if len(payload) > 254:
        raise ProtocolError(f'payload of {len(payload)} bytes exceeds the 254-byte limit')
    return bytes([control, len(payload) + 1, message_id]) + payload


def command(message_id, payload=b''):
    """Return a host command frame (control 0x20, ACK required)."""
    return encode_frame(CONTROL_COMMAND, message_id, payload)


def connect_command():
    """Return Connect (``20 01 00``)."""
    return command(MSG_CONNECT)


def disconnect_command():
    """Return Disconnect."""
    return command(MSG_DISCONNECT)


def start_command():
    """Return Start acquisition (``20 01 52``)."""
    return command(MSG_START_ACQUISITION)


def stop_command():
    """Return Stop acquisition (``20 01 53``)."""
    return command(MSG_STOP_ACQUISITION)


def set_out_mode_command(rate_hz=100, sensors=SELECT_ALL_SENSORS, raw=True, samples=0):
    """
    Return SetOutMode (``20 05 50 <sel> <freq> <nH> <nL>``).

    ``sensors`` is a mask of SELECT_ACCEL ... SELECT_TEMPERATURE; ``samples`` = 0 streams
    continuously. Raise ProtocolError for a rate the firmware lacks.
    """
    if rate_hz not in RATE_CODES:
        raise ProtocolError(f'output rate must be one of {sorted(RATE_CODES)} Hz, not {rate_hz}')
    if not 0 <= samples <= 0xFFFF:
        raise ProtocolError('sample count must fit 16 bits')
    select = (sensors & (SELECT_ALL_SENSORS | SELECT_AHRS)) | (SELECT_RAW if raw else 0)
    frequency = RATE_CODES[rate_hz] << 3
    return command(MSG_SET_OUT_MODE, bytes([select, frequency]) + struct.pack('>H', samples))


def set_sensor_parameter_command(sensor, parameter, value):
    """Return Set_Sensor_Parameter ``[sensor][parameter][value]`` (one value byte)."""
    if not all(0 <= v <= 0xFF for v in (sensor, parameter, value)):
        raise ProtocolError('sensor, parameter and value must be bytes')
    return command(MSG_SET_SENSOR_PARAMETER, bytes([sensor, parameter, value]))


@dataclass(frozen=True)
class OutMode:
    """A decoded SetOutMode: which sensors, raw or calibrated, rate, samples."""

    sensors: int
    raw: bool
    rate_hz: int
    samples: int = 0

    @property
    def data_length(self):
        """Return the Length byte of a data frame in this mode (ID + counter + fields)."""
        length = 1 + 2
        length += 6 if self.sensors & SELECT_ACCEL else 0
        length += 6 if self.sensors & SELECT_GYRO else 0
        length += 6 if self.sensors & SELECT_MAG else 0
        length += 2 if self.sensors & SELECT_PRESSURE else 0
        length += 2 if self.sensors & SELECT_TEMPERATURE else 0
        length += 28 if self.sensors & SELECT_AHRS else 0
        return length


def decode_out_mode(payload):
    """Return the OutMode of a SetOutMode / GetOutMode payload; raise ProtocolError if bad."""
    if len(payload) < 4:
        raise ProtocolError(f'SetOutMode needs 4 payload bytes, got {len(payload)}')
    select, frequency = payload[0], payload[1]
    code = (frequency >> 3) & 0x07
    if code not in RATE_BY_CODE:
        raise ProtocolError(f'unknown rate code {code}')
    samples = struct.unpack('>H', bytes(payload[2:4]))[0]
    return OutMode(sensors=select & (SELECT_ALL_SENSORS | SELECT_AHRS),
                   raw=bool(select & SELECT_RAW), rate_hz=RATE_BY_CODE[code], samples=samples)


@dataclass(frozen=True)
class DataSample:
    """One decoded data frame: counter and the raw counts of each enabled sensor."""

    counter: int
    accel: tuple = None
    gyro: tuple = None
    mag: tuple = None
    pressure: int = None
    temperature: int = None
    ahrs: tuple = None


def encode_data_frame(mode, counter, accel=None, gyro=None, mag=None, pressure=None,
                      temperature=None, ahrs=None):
    """Return a data frame (``40 LL 52 ...``) for ``mode``; every enabled field is required."""
    payload = struct.pack('>H', counter & 0xFFFF)
    for bit, values, fmt in ((SELECT_ACCEL, accel, '>3h'), (SELECT_GYRO, gyro, '>3h'),
                             (SELECT_MAG, mag, '>3h')):
        if mode.sensors & bit:
            payload += struct.pack(fmt, *(_clamp16(v) for v in values))
    if mode.sensors & SELECT_PRESSURE:
        payload += struct.pack('>H', max(0, min(0xFFFF, int(pressure))))
    if mode.sensors & SELECT_TEMPERATURE:
        payload += struct.pack('>h', _clamp16(temperature))
    if mode.sensors & SELECT_AHRS:
        payload += struct.pack('>7f', *ahrs)
    return encode_frame(CONTROL_DATA, MSG_START_ACQUISITION, payload)


def _clamp16(value):
    return max(-32768, min(32767, int(value)))


def decode_data_payload(payload, mode):
    """Return the DataSample of a data-frame payload; raise ProtocolError on a wrong length."""
    if len(payload) + 1 != mode.data_length:
        raise ProtocolError(f'data payload of {len(payload)} bytes does not fit the output '
                            f'mode (expects {mode.data_length - 1})')
    counter = struct.unpack_from('>H', payload, 0)[0]
    offset = 2
    fields = {}
    for bit, name in ((SELECT_ACCEL, 'accel'), (SELECT_GYRO, 'gyro'), (SELECT_MAG, 'mag')):
        if mode.sensors & bit:
            fields[name] = struct.unpack_from('>3h', payload, offset)
            offset += 6
    if mode.sensors & SELECT_PRESSURE:
        fields['pressure'] = struct.unpack_from('>H', payload, offset)[0]
        offset += 2
    if mode.sensors & SELECT_TEMPERATURE:
        fields['temperature'] = struct.unpack_from('>h', payload, offset)[0]
        offset += 2
    if mode.sensors & SELECT_AHRS:
        fields['ahrs'] = struct.unpack_from('>7f', payload, offset)
    return DataSample(counter=counter, **fields)


# What each sensor's raw counts can be (SENSORS.md sections 1 and 6): the LSM303DLH's 12-bit
# accelerometer and magnetometer outputs (the magnetometer flags an overflow as -4096), and
# the analog gyros' ADC(axis) - ADC(ref) of a 12-bit ADC. The protocol has no checksum, so a
# frame holding counts no chip can give is a misframed one.
RAW_COUNT_LIMITS = {'accel': (-2048, 2047), 'gyro': (-4095, 4095), 'mag': (-4096, 2047)}


def gyro_count_limits(adc_bits):
    """Return the raw gyro counts' (min, max) for an ADC of ``adc_bits`` (axis minus reference)."""
    top = 2 ** int(adc_bits) - 1
    return -top, top


@dataclass
class ParserStats:
    """Counters of what a stream parser saw."""

    frames: int = 0
    data_frames: int = 0
    implausible_frames: int = 0
    discarded_bytes: int = 0
    resyncs: int = 0
    overflows: int = 0


@dataclass
class StreamParser(BoundedStreamParser):
    """
    Incremental parser of the board -> host byte stream.

    ``feed(data)`` returns the complete frames found so far. ``mode`` (OutMode) fixes the
    expected data-frame length; until it is set, data frames are accepted by their
    length bounds alone. In a raw mode a data frame must also hold counts inside
    ``count_limits`` (``{sensor: (min, max)}``, default RAW_COUNT_LIMITS; None: no check).
    Never raises on any input; keeps at most ``max_buffer`` bytes.
    """

    mode: OutMode = None
    max_buffer: int = 4096
    stats: ParserStats = dataclass_field(default_factory=ParserStats)
    count_limits: dict = dataclass_field(default_factory=lambda: dict(RAW_COUNT_LIMITS))

    def __post_init__(self):
        """Start with an empty buffer."""
        self._buffer = bytearray()
        self._last_counter = None
        self._in_sync = False

    def reset(self):
        """Forget buffered bytes and the counter (after a reconnect or a new mode)."""
        self._buffer.clear()
        self._last_counter = None
        self._in_sync = False

    def _feed_slice(self, data):
        if self._append(data):
            self._in_sync = False
        frames = []
        while True:
            verdict = self._candidate()
            if verdict is None:
                break
            if verdict == 'skip':
                del self._buffer[0]
                self.stats.discarded_bytes += 1
                if self._in_sync:
                    self.stats.resyncs += 1
                self._in_sync = False
                continue
            frame, size = verdict
            del self._buffer[:size]
            self._in_sync = True
            self.stats.frames += 1
            if frame.kind == 'data':
                self.stats.data_frames += 1
                self._last_counter = _counter(frame)
            frames.append(frame)
        return frames

    def _candidate(self):
        """Return (Frame, size), 'skip' for a bad first byte, or None to wait for more."""
        buffer = self._buffer
        if not buffer:
            return None
        control = buffer[0]
        if control not in BOARD_CONTROLS:
            return 'skip'
        if len(buffer) < 3:
            return None
        length, message_id = buffer[1], buffer[2]
        if length < 1 or message_id not in KNOWN_MESSAGES:
            return 'skip'
        if not self._length_plausible(control, length, message_id):
            return 'skip'
        size = 2 + length
        if len(buffer) < size:
            return None
        frame = Frame(control, message_id, bytes(buffer[3:size]))
        if control == CONTROL_NACK and frame.payload[0] not in ERROR_NAMES:
            return 'skip'
        followed = len(buffer) > size
        if control == CONTROL_DATA:
            if self._holds_data_header(size):
                return 'skip'  # a truncated frame running into the next one
            if self._may_end_in_a_data_header(size):
                return None  # wait for the bytes that tell
            if not self._counts_plausible(frame.payload):
                self.stats.implausible_frames += 1
                return 'skip'
            if self._continues(frame):
                return frame, size
            # An unexpected counter (first frame, a gap, or a false start in garbage):
            # confirm it by the start of the following frame.
            if not followed:
                return None
            return (frame, size) if self._looks_like_frame_start(size) else 'skip'
        if control == CONTROL_TRACE and self._holds_data_header(size):
            # Firmware text never holds a data header (its length byte is not printable):
            # garbage starting with 0x41 that would swallow the data frames after it.
            return 'skip'
        if (control == CONTROL_TRACE or (control == CONTROL_ACK and message_id in VARIABLE_ACKS)) \
                and not _printable(frame.payload):
            if not followed:
                return None
            return (frame, size) if self._looks_like_frame_start(size) else 'skip'
        return frame, size

    def _holds_data_header(self, size):
        """
        Return True when a data-frame header starts inside the candidate frame.

        One that starts in its last two bytes counts too, once the buffer holds the rest:
        a frame cut by a byte or two ends with the next frame's first bytes.
        """
        if self.mode is None:
            return False
        header = bytes([CONTROL_DATA, self.mode.data_length, MSG_START_ACQUISITION])
        return self._buffer.find(header, 1, size + len(header) - 1) >= 0

    def _may_end_in_a_data_header(self, size):
        """Return True when the candidate's last bytes begin a data header not yet complete."""
        if self.mode is None:
            return False
        header = bytes([CONTROL_DATA, self.mode.data_length, MSG_START_ACQUISITION])
        buffer = self._buffer
        for start in (size - 2, size - 1):
            available = len(buffer) - start
            if available < len(header) and buffer[start:] == header[:available]:
                return True
        return False

    def _counts_plausible(self, payload):
        """Return False when a raw data payload holds counts outside ``count_limits``."""
        mode, limits = self.mode, self.count_limits
        if mode is None or not mode.raw or not limits:
            return True
        offset = 2
        for bit, name in ((SELECT_ACCEL, 'accel'), (SELECT_GYRO, 'gyro'), (SELECT_MAG, 'mag')):
            if mode.sensors & bit:
                low, high = limits.get(name, (-32768, 32767))
                if not all(low <= value <= high
                           for value in struct.unpack_from('>3h', payload, offset)):
                    return False
                offset += 6
        return True

    def _length_plausible(self, control, length, message_id):
        if control == CONTROL_DATA:
            if message_id != MSG_START_ACQUISITION:
                return False
            if self.mode is not None:
                return length == self.mode.data_length
            return 3 <= length <= OutMode(SELECT_ALL_SENSORS | SELECT_AHRS, True, 50).data_length
        if control == CONTROL_NACK:
            return length == 2
        if control == CONTROL_ACK:
            if message_id in VARIABLE_ACKS:
                return length <= 64
            return length == ACK_LENGTHS.get(message_id, 1)
        return length <= 64  # trace frames

    def _continues(self, frame):
        if self._last_counter is None or len(frame.payload) < 2:
            return False
        return _counter(frame) == (self._last_counter + 1) & 0xFFFF

    def _looks_like_frame_start(self, position):
        """Check the 1..3 bytes available at ``position`` against a frame header."""
        header = self._buffer[position:position + 3]
        if header[0] not in BOARD_CONTROLS:
            return False
        if len(header) < 3:
            return len(header) < 2 or header[1] >= 1
        control, length, message_id = header
        if message_id not in KNOWN_MESSAGES or length < 1:
            return False
        return self._length_plausible(control, length, message_id)

    @property
    def buffered(self):
        """Return the number of bytes waiting for the rest of a frame."""
        return len(self._buffer)


def _printable(payload):
    return all(32 <= byte < 127 for byte in payload)


def _counter(frame):
    if len(frame.payload) < 2:
        return None
    return struct.unpack_from('>H', frame.payload, 0)[0]


@dataclass
class CommandParser:
    """
    Incremental parser of the host -> board stream (what the board firmware does).

    Accepts control frames (type bits 00) of at most 64 bytes with a known ID; other bytes
    are dropped and counted. Never raises.
    """

    max_buffer: int = 1024
    discarded_bytes: int = 0

    def __post_init__(self):
        """Start with an empty buffer."""
        self._buffer = bytearray()

    def feed(self, data):
        """Add received bytes; return the complete command Frames."""
        self._buffer.extend(bytes(data or b''))
        if len(self._buffer) > self.max_buffer:
            excess = len(self._buffer) - self.max_buffer
            del self._buffer[:excess]
            self.discarded_bytes += excess
        frames = []
        while len(self._buffer) >= 3:
            control, length, message_id = self._buffer[0], self._buffer[1], self._buffer[2]
            if control >> 6 != 0 or not 1 <= length <= 62 or message_id not in KNOWN_MESSAGES:
                del self._buffer[0]
                self.discarded_bytes += 1
                continue
            size = 2 + length
            if len(self._buffer) < size:
                break
            frames.append(Frame(control, message_id, bytes(self._buffer[3:size])))
            del self._buffer[:size]
        return frames


@dataclass
class SessionConfig:
    """What the host asks the board for: output mode, and each chip's full scale and rate."""

    rate_hz: int = 100
    sensors: int = SELECT_ALL_SENSORS
    accel_range_g: int = 2
    accel_odr_hz: int = 100
    mag_gain_code: int = 1
    mag_odr_hz: float = 30.0
    gyro_range_dps: float = 300.0
    reply_timeout_s: float = 0.5
    # A streaming board silent this long (its port still open) gets the handshake again.
    stall_timeout_s: float = 2.0
    retry_backoff_s: float = 0.5
    max_backoff_s: float = 5.0


ACCEL_FS_CODES = {2: 0, 4: 1, 8: 3}
# Set_Sensor_Parameter accel ODR codes [V]; the firmware default is 50 Hz, which a 100 Hz
# stream would show as every sample twice.
ACCEL_ODR_CODES = {50: 0, 100: 1, 400: 2, 1000: 3}
# The magnetometer's GN code is sent as it is (the firmware shifts it into CRB_REG_M): its
# own power-up value is GN 2 (+-1.9 G) under the name of 1.3 G (SENSORS.md section 1), so
# counts converted with the 1.3 G gains would read about 25 % low unless it is sent.
MAG_GAIN_CODES = tuple(range(1, 8))
MAG_ODR_CODES = {0.75: 0, 1.5: 1, 3.0: 2, 7.5: 3, 15.0: 4, 30.0: 5, 75.0: 6}
# LPR430AL: its 4x output (300 deg/s) or its 1x output (1200 deg/s).
GYRO_FS_CODES = {300.0: 0x04, 1200.0: 0x08}
# Settings the firmware may not take: a refusal is reported, and streaming goes on with the
# conversion the host assumes (the settings before them are required).
OPTIONAL_STATES = ('configuring_mag_gain', 'configuring_mag_odr', 'configuring_gyro_range')


@dataclass
class HostSession:
    """
    The host side of UM1017: connect, configure, start, then stream; stop on request.

    ``poll(now)`` returns the bytes to send (a command, a retry after a timeout or NACK);
    ``handle(frame, now)`` consumes a received frame and returns a DataSample for data
    frames while streaming. States: 'idle', 'stopping', 'connecting', 'configuring_range',
    'configuring_odr', 'configuring_mag_gain', 'configuring_mag_odr',
    'configuring_gyro_range', 'configuring_mode', 'starting', 'streaming', 'closed'. Counts
    NACKs and timeouts. A NACK of one of OPTIONAL_STATES' settings (other than "not
    connected") moves on, the setting named in ``refused_settings``. A board that sends no
    data for ``stall_timeout_s`` while streaming gets the handshake again (``stalls``).
    """

    config: SessionConfig = dataclass_field(default_factory=SessionConfig)

    def __post_init__(self):
        """Start idle."""
        self.state = 'idle'
        self.mode = OutMode(self.config.sensors, True, self.config.rate_hz)
        self.nacks = 0
        self.timeouts = 0
        self.last_error = ''
        self.refused_settings = []
        self.stalls = 0
        self._last_data_at = 0.0
        self._pending = None
        self._sent_at = 0.0
        self._retry_at = 0.0
        self._backoff = self.config.retry_backoff_s
        if self.config.accel_range_g not in ACCEL_FS_CODES:
            raise ProtocolError(f'accel range must be one of {sorted(ACCEL_FS_CODES)} g')
        if self.config.accel_odr_hz not in ACCEL_ODR_CODES:
            raise ProtocolError(f'accel ODR must be one of {sorted(ACCEL_ODR_CODES)} Hz')
        if self.config.mag_gain_code not in MAG_GAIN_CODES:
            raise ProtocolError('mag gain code must be 1..7')
        if self.config.mag_odr_hz not in MAG_ODR_CODES:
            raise ProtocolError(f'mag ODR must be one of {sorted(MAG_ODR_CODES)} Hz')
        if self.config.gyro_range_dps not in GYRO_FS_CODES:
            raise ProtocolError(f'gyro range must be one of {sorted(GYRO_FS_CODES)} deg/s')
        set_out_mode_command(self.config.rate_hz, self.config.sensors)  # validates the rate

    def restart(self, now=0.0):
        """Begin the handshake again (a reopened port)."""
        self.state = 'idle'
        self.refused_settings = []
        self._pending = None
        self._retry_at = now

    def _command_for(self, state):
        if state == 'stopping':
            return MSG_STOP_ACQUISITION, stop_command()
        if state == 'connecting':
            return MSG_CONNECT, connect_command()
        if state == 'configuring_range':
            return MSG_SET_SENSOR_PARAMETER, set_sensor_parameter_command(
                SENSOR_ACCEL, PARAM_FULL_SCALE, ACCEL_FS_CODES[self.config.accel_range_g])
        if state == 'configuring_odr':
            return MSG_SET_SENSOR_PARAMETER, set_sensor_parameter_command(
                SENSOR_ACCEL, PARAM_ODR, ACCEL_ODR_CODES[self.config.accel_odr_hz])
        if state == 'configuring_mag_gain':
            return MSG_SET_SENSOR_PARAMETER, set_sensor_parameter_command(
                SENSOR_MAG, PARAM_FULL_SCALE, self.config.mag_gain_code)
        if state == 'configuring_mag_odr':
            return MSG_SET_SENSOR_PARAMETER, set_sensor_parameter_command(
                SENSOR_MAG, PARAM_ODR, MAG_ODR_CODES[self.config.mag_odr_hz])
        if state == 'configuring_gyro_range':
            return MSG_SET_SENSOR_PARAMETER, set_sensor_parameter_command(
                SENSOR_GYRO_XY, PARAM_GYRO_FULL_SCALE, GYRO_FS_CODES[self.config.gyro_range_dps])
        if state == 'configuring_mode':
            return MSG_SET_OUT_MODE, set_out_mode_command(self.config.rate_hz,
                                                          self.config.sensors)
        if state == 'starting':
            return MSG_START_ACQUISITION, start_command()
        return None, b''

    _NEXT = {'stopping': 'connecting', 'connecting': 'configuring_range',
             'configuring_range': 'configuring_odr', 'configuring_odr': 'configuring_mag_gain',
             'configuring_mag_gain': 'configuring_mag_odr',
             'configuring_mag_odr': 'configuring_gyro_range',
             'configuring_gyro_range': 'configuring_mode',
             'configuring_mode': 'starting',
             'starting': 'streaming'}
    _SETTING_NAMES = {'configuring_mag_gain': 'mag gain code {c.mag_gain_code}',
                      'configuring_mag_odr': 'mag data rate {c.mag_odr_hz:g} Hz',
                      'configuring_gyro_range': 'gyro range {c.gyro_range_dps:g} deg/s'}

    def poll(self, now):
        """Return the bytes to send now (empty when nothing is due)."""
        if self.state == 'streaming' and now - self._last_data_at > self.config.stall_timeout_s:
            self.stalls += 1
            self.last_error = (f'no data for {now - self._last_data_at:.1f} s while streaming: '
                               'handshake again')
            self.restart(now)
        if self.state == 'idle':
            if now < self._retry_at:
                return b''
            # A board left streaming by an earlier run must stop before it will listen.
            self.state = 'stopping'
        if self.state in self._NEXT:
            if self._pending is None:
                if now < self._retry_at:
                    return b''
                message_id, data = self._command_for(self.state)
                self._pending = message_id
                self._sent_at = now
                return data
            if now - self._sent_at > self.config.reply_timeout_s:
                self.timeouts += 1
                self.last_error = f'no reply to command 0x{self._pending:02x}'
                if self.state == 'stopping':
                    self._advance(now)  # a silent board is not streaming either
                    return self.poll(now)
                self._fail(now)
        return b''

    def _advance(self, now):
        self.state = self._NEXT[self.state]
        self._pending = None
        self._retry_at = now
        if self.state == 'streaming':
            self._backoff = self.config.retry_backoff_s
            self._last_data_at = now

    def _fail(self, now):
        self._pending = None
        self._retry_at = now + self._backoff
        self._backoff = min(self.config.max_backoff_s, 2.0 * self._backoff)
        self.state = 'idle' if self.state == 'connecting' else self.state

    def handle(self, frame, now):
        """Consume a board frame; return a DataSample for a data frame while streaming."""
        if frame.kind == 'trace':
            return None
        if frame.kind == 'data':
            if (self.state == 'streaming' and frame.control == CONTROL_DATA
                    and len(frame.payload) + 1 == self.mode.data_length):
                self._last_data_at = now
                return decode_data_payload(frame.payload, self.mode)
            return None
        if self._pending is None or frame.message_id != self._pending:
            return None
        if frame.kind == 'ack':
            self._advance(now)
        elif frame.kind == 'nack':
            self.nacks += 1
            code = frame.payload[0] if frame.payload else 0
            self.last_error = (f'command 0x{frame.message_id:02x} refused: '
                               f'{ERROR_NAMES.get(code, "unknown error")}')
            if self.state == 'stopping':
                self._advance(now)  # "not connected": nothing was streaming
            elif self.state in OPTIONAL_STATES and code != ERROR_NOT_CONNECTED:
                setting = self._SETTING_NAMES[self.state].format(c=self.config)
                refused = f'{setting} ({ERROR_NAMES.get(code, "unknown error")})'
                if refused not in self.refused_settings:
                    self.refused_settings.append(refused)
                self._advance(now)
            elif code == ERROR_NOT_CONNECTED:
                self._pending = None
                self.state = 'connecting'
                self._retry_at = now + self._backoff
            else:
                self._fail(now)
        return None

    def stop(self):
        """Return the Stop command to send on shutdown and close the session."""
        self.state = 'closed'
        self._pending = None
        return stop_command()
