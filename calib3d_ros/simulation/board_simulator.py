"""
Board simulators: the bytes an iNEMO V2 or a Bodyguard board would send for a recording.

``InemoV2Board`` answers the host's UM1017 commands (NACK 05 before Connect, ACKs, the
output mode, the accelerometer range) and, once started, emits a data frame per sample
at the output rate. ``BodyguardBoard`` free-runs: IMU frames at 100 Hz, compass frames at
10 Hz and a status frame each second. Both are driven by ``advance(elapsed_s)``
(simulated seconds since power-up), so the same object serves a test that pumps bytes
by hand, a pseudo-terminal in real time and a sped-up demo. ``FaultPlan`` injects what
real links do: garbage bytes, truncated frames, corrupted bytes (bad CRCs), lost frames,
refused commands and a port that vanishes.
"""
from dataclasses import dataclass, replace as dataclass_replace

from calib3d_ros.protocols import bodyguard
from calib3d_ros.protocols import chip_models
from calib3d_ros.protocols import inemo_v2
import numpy as np

# LPS001DL: 16 LSB per mbar [V]; STLM75: 0.5 deg C in bits 15..7 of its register [U].
PRESSURE_COUNTS_PER_PA = 16.0 / 100.0
TEMPERATURE_COUNTS_PER_C = 256.0


@dataclass
class FaultPlan:
    """
    Link faults to inject (all off by default).

    Rates are per second of stream, probabilities per frame. ``nack_commands`` refuses
    that many host commands (with ``nack_code``) before obeying. ``vanish_at_s`` /
    ``vanish_for_s`` make the port disappear (the pty runner closes it) for a while.
    """

    garbage_rate_hz: float = 0.0
    garbage_max_bytes: int = 24
    truncate_probability: float = 0.0
    corrupt_probability: float = 0.0
    drop_probability: float = 0.0
    nack_commands: int = 0
    nack_code: int = inemo_v2.ERROR_NOT_EXECUTABLE
    vanish_at_s: float = None
    vanish_for_s: float = 1.0
    seed: int = 0


@dataclass
class InjectedFaults:
    """What was injected, to compare with what a driver counted."""

    garbage_bursts: int = 0
    garbage_bytes: int = 0
    truncated: int = 0
    corrupted: int = 0
    dropped: int = 0
    nacks: int = 0


class _FaultInjector:
    def __init__(self, plan):
        self.plan = plan or FaultPlan()
        self.rng = np.random.default_rng(self.plan.seed)
        self.injected = InjectedFaults()
        self._nacks_left = self.plan.nack_commands

    def refuse_command(self):
        if self._nacks_left > 0:
            self._nacks_left -= 1
            self.injected.nacks += 1
            return True
        return False

    def mangle(self, frame, period_s, protected=0):
        """Return the bytes to send for one frame (possibly dropped, cut or corrupted)."""
        plan, rng = self.plan, self.rng
        out = b''
        if plan.garbage_rate_hz > 0.0 and rng.random() < plan.garbage_rate_hz * period_s:
            count = int(rng.integers(1, plan.garbage_max_bytes + 1))
            out += bytes(rng.integers(0, 256, size=count, dtype=np.uint8))
            self.injected.garbage_bursts += 1
            self.injected.garbage_bytes += count
        if plan.drop_probability > 0.0 and rng.random() < plan.drop_probability:
            self.injected.dropped += 1
            return out
        if plan.truncate_probability > 0.0 and rng.random() < plan.truncate_probability:
            self.injected.truncated += 1
            return out + frame[:int(rng.integers(1, len(frame)))]
        if plan.corrupt_probability > 0.0 and rng.random() < plan.corrupt_probability:
            self.injected.corrupted += 1
            data = bytearray(frame)
            index = int(rng.integers(protected, len(data)))
            data[index] ^= int(rng.integers(1, 256))
            return out + bytes(data)
        return out + frame


class InemoV2Board:
    """
    A simulated iNEMO V2 streaming ``recording`` (a SimulatedRecording with board 'inemo').

    ``receive(data, elapsed_s)`` takes host bytes and returns the replies;
    ``advance(elapsed_s)`` returns the data frames due by then. The accelerometer range
    the host selects re-quantises the recorded values, as the chip would. By default the
    wearer has been moving since power-up, so Start streams the sample due now;
    ``from_first_sample`` makes the first Start begin at the recording's first sample
    (tests that must not depend on how long the handshake took).
    """

    def __init__(self, recording, faults=None, from_first_sample=False):
        """Wrap a recording; the board powers up disconnected with firmware defaults."""
        if recording.board != 'inemo':
            raise ValueError(f'an iNEMO board cannot play a {recording.board} recording')
        self.recording = recording
        self.faults = _FaultInjector(faults)
        self.commands = inemo_v2.CommandParser()
        self.connected = False
        self.streaming = False
        self.mode = inemo_v2.OutMode(inemo_v2.SELECT_ALL_SENSORS, False, 50)
        self.accel_chip = chip_models.Lsm303dlhAccel(range_g=2)
        self.accel_odr_hz = 50  # firmware default [V]
        self.mag_chip = recording.chips['mag']
        self.gyro_chip = recording.chips['gyro']
        self.counter = 0
        self.row = 0
        self.start_row = 0
        self.frames_sent = 0
        self.finished = False
        self._time_shift = None if from_first_sample else 0.0

    @property
    def injected(self):
        """Return the InjectedFaults so far."""
        return self.faults.injected

    def power_cycle(self):
        """Reboot the firmware (a USB re-plug): disconnected, not streaming, defaults."""
        self.connected = self.streaming = False
        self.commands = inemo_v2.CommandParser()
        self.mode = inemo_v2.OutMode(inemo_v2.SELECT_ALL_SENSORS, False, 50)
        self.accel_chip = chip_models.Lsm303dlhAccel(range_g=2)
        self.accel_odr_hz = 50
        self.mag_chip = self.recording.chips['mag']
        self.gyro_chip = self.recording.chips['gyro']

    def receive(self, data, elapsed_s=0.0):
        """Handle host bytes; return the reply bytes."""
        replies = b''
        for frame in self.commands.feed(data):
            replies += self._reply(frame, elapsed_s)
        return replies

    def _reply(self, frame, elapsed_s):
        message_id = frame.message_id
        if self.faults.refuse_command():
            return inemo_v2.encode_frame(inemo_v2.CONTROL_NACK, message_id,
                                         bytes([self.faults.plan.nack_code]))
        if message_id == inemo_v2.MSG_CONNECT:
            self.connected = True
            return _ack(message_id)
        if not self.connected:
            return inemo_v2.encode_frame(inemo_v2.CONTROL_NACK, message_id,
                                         bytes([inemo_v2.ERROR_NOT_CONNECTED]))
        if message_id == inemo_v2.MSG_DISCONNECT:
            self.connected = self.streaming = False
            return _ack(message_id)
        if message_id == inemo_v2.MSG_SET_OUT_MODE:
            try:
                mode = inemo_v2.decode_out_mode(frame.payload)
            except inemo_v2.ProtocolError:
                return _nack(message_id, inemo_v2.ERROR_WRONG_SYNTAX)
            if self.streaming:
                return _nack(message_id, inemo_v2.ERROR_NOT_EXECUTABLE)
            self.mode = mode
            return _ack(message_id)
        if message_id == inemo_v2.MSG_GET_OUT_MODE:
            select = self.mode.sensors | (inemo_v2.SELECT_RAW if self.mode.raw else 0)
            payload = bytes([select, inemo_v2.RATE_CODES[self.mode.rate_hz] << 3, 0, 0])
            return inemo_v2.encode_frame(inemo_v2.CONTROL_ACK, message_id, payload)
        if message_id == inemo_v2.MSG_SET_SENSOR_PARAMETER:
            return self._set_parameter(frame.payload)
        if message_id == inemo_v2.MSG_START_ACQUISITION:
            if not self.mode.raw:
                # Only raw output is simulated: calibrated output needs the firmware's
                # own (quirky) calibration.
                return _nack(message_id, inemo_v2.ERROR_UNSUPPORTED)
            self.streaming = True
            self.counter = 0
            if self._time_shift is None:
                self._time_shift = elapsed_s - self.recording.imu_t[0] + 1e-6
            # The wearer has been moving since power-up: stream from the sample due next.
            self.row = int(np.searchsorted(self.recording.imu_t, elapsed_s - self._time_shift,
                                           side='right'))
            self.start_row = self.row
            return _ack(message_id)
        if message_id == inemo_v2.MSG_STOP_ACQUISITION:
            self.streaming = False
            return _ack(message_id)
        if message_id == inemo_v2.MSG_GET_FW_VERSION:
            return inemo_v2.encode_frame(inemo_v2.CONTROL_ACK, message_id,
                                         b'iNEMO Firmware_Version_2.2')
        if message_id == inemo_v2.MSG_LED:
            return _ack(message_id)
        return _nack(message_id, inemo_v2.ERROR_UNSUPPORTED)

    def _set_parameter(self, payload):
        message_id = inemo_v2.MSG_SET_SENSOR_PARAMETER
        if len(payload) < 3:
            return _nack(message_id, inemo_v2.ERROR_WRONG_SYNTAX)
        sensor, parameter, value = payload[0], payload[1], payload[2]
        if sensor == inemo_v2.SENSOR_ACCEL and parameter == inemo_v2.PARAM_FULL_SCALE:
            ranges = {code: g for g, code in inemo_v2.ACCEL_FS_CODES.items()}
            if value not in ranges:
                return _nack(message_id, inemo_v2.ERROR_OUT_OF_RANGE)
            self.accel_chip = chip_models.Lsm303dlhAccel(range_g=ranges[value])
            return _ack(message_id)
        if sensor == inemo_v2.SENSOR_ACCEL and parameter == inemo_v2.PARAM_ODR:
            rates = {code: hz for hz, code in inemo_v2.ACCEL_ODR_CODES.items()}
            if value not in rates:
                return _nack(message_id, inemo_v2.ERROR_OUT_OF_RANGE)
            self.accel_odr_hz = rates[value]
            return _ack(message_id)
        if sensor == inemo_v2.SENSOR_MAG and parameter == inemo_v2.PARAM_FULL_SCALE:
            if value not in inemo_v2.MAG_GAIN_CODES:
                return _nack(message_id, inemo_v2.ERROR_OUT_OF_RANGE)
            self.mag_chip = dataclass_replace(self.mag_chip, gain_code=value)
            return _ack(message_id)
        if sensor == inemo_v2.SENSOR_MAG and parameter == inemo_v2.PARAM_ODR:
            rates = {code: hz for hz, code in inemo_v2.MAG_ODR_CODES.items()}
            if value not in rates:
                return _nack(message_id, inemo_v2.ERROR_OUT_OF_RANGE)
            if rates[value] != self.recording.chips['mag'].odr_hz:
                # The recording's magnetometer samples came at its own rate.
                return _nack(message_id, inemo_v2.ERROR_NOT_EXECUTABLE)
            return _ack(message_id)
        if sensor == inemo_v2.SENSOR_GYRO_XY and parameter == inemo_v2.PARAM_GYRO_FULL_SCALE:
            ranges = {code: dps for dps, code in inemo_v2.GYRO_FS_CODES.items()}
            if value not in ranges:
                return _nack(message_id, inemo_v2.ERROR_OUT_OF_RANGE)
            self.gyro_chip = dataclass_replace(self.gyro_chip, range_dps=ranges[value])
            return _ack(message_id)
        return _nack(message_id, inemo_v2.ERROR_UNSUPPORTED)

    def advance(self, elapsed_s):
        """Return the data frames due by ``elapsed_s`` (empty when not streaming)."""
        if not self.streaming or self.finished:
            return b''
        out = b''
        period = 1.0 / self.mode.rate_hz
        times = self.recording.imu_t
        elapsed_s -= self._time_shift or 0.0
        while self.row < times.size and times[self.row] <= elapsed_s:
            self.counter = (self.counter + 1) & 0xFFFF
            frame = self.data_frame(self.row, self.counter)
            out += self.faults.mangle(frame, period, protected=0)
            self.frames_sent += 1
            self.row += 1
        self.finished = self.row >= times.size
        return out

    def data_frame(self, row, counter):
        """Return the data frame of recording row ``row`` with ``counter``."""
        recording = self.recording
        # A chip slower than the frames repeats its last sample (50 Hz ODR: each one twice).
        hold = max(1, int(round(self.mode.rate_hz / self.accel_odr_hz)))
        accel_row = row - row % hold
        if self.accel_chip == recording.chips['accel']:
            accel = recording.accel_counts[accel_row]
        else:
            accel = self.accel_chip.to_counts(recording.accel[accel_row])
        # A range the host chose over the recording's re-quantises, as the chip would.
        gyro = (recording.gyro_counts[row] if self.gyro_chip == recording.chips['gyro']
                else self.gyro_chip.to_counts(recording.gyro[row]))
        mag_row = max(0, int(recording.mag_index[row]))
        if not recording.mag_counts.size:
            mag = (0, 0, 0)
        elif self.mag_chip == recording.chips['mag']:
            mag = recording.mag_counts[mag_row]
        else:
            mag = self.mag_chip.to_counts(recording.mag[mag_row])
        pressure = int(round(recording.pressure_pa[row] * PRESSURE_COUNTS_PER_PA))
        temperature = int(round(recording.temperature_c[row] * 2.0)) * 128
        return inemo_v2.encode_data_frame(
            self.mode, counter, accel=accel, gyro=gyro, mag=mag,
            pressure=pressure, temperature=temperature, ahrs=(0.0,) * 7)


def _ack(message_id):
    return inemo_v2.encode_frame(inemo_v2.CONTROL_ACK, message_id)


def _nack(message_id, code):
    return inemo_v2.encode_frame(inemo_v2.CONTROL_NACK, message_id, bytes([code]))


class BodyguardBoard:
    """
    A simulated Bodyguard board streaming ``recording`` (board 'bodyguard').

    Free-running from power-up: ``advance(elapsed_s)`` returns the frames due. Host
    bytes are ignored (``receive`` returns nothing): the board has no command channel.
    """

    STATUS_PERIOD_S = 1.0

    def __init__(self, recording, faults=None, imu_rate_hz=100.0):
        """Wrap a recording."""
        if recording.board != 'bodyguard':
            raise ValueError(f'a Bodyguard board cannot play a {recording.board} recording')
        self.recording = recording
        self.faults = _FaultInjector(faults)
        self.imu_rate_hz = imu_rate_hz
        self.row = 0
        self.imu_sequence = 0
        self.compass_sequence = 0
        self.status_sequence = 0
        self._compass_row = 0
        self._next_status_s = 0.0
        self.frames_sent = 0
        self.finished = False
        accel_chip = recording.chips['accel']
        self._g_select = {g: code for code, g in bodyguard.G_SELECT_RANGES.items()}[
            accel_chip.range_g]

    @property
    def injected(self):
        """Return the InjectedFaults so far."""
        return self.faults.injected

    def receive(self, data, elapsed_s=0.0):
        """Ignore host bytes (a free-running board); return no reply."""
        return b''

    def advance(self, elapsed_s):
        """Return the frames due by ``elapsed_s``."""
        recording = self.recording
        out = b''
        period = 1.0 / self.imu_rate_hz
        protect = len(bodyguard.SYNC)  # corrupting the sync word would only hide a frame
        while self.row < recording.imu_t.size and recording.imu_t[self.row] <= elapsed_s:
            sample_time = recording.imu_t[self.row]
            if sample_time >= self._next_status_s:
                frame = bodyguard.encode_status(
                    self.status_sequence, recording.chips['accel'].adc_bits, self._g_select,
                    self.imu_rate_hz, recording.chips['mag'].rate_hz,
                    recording.temperature_c[self.row])
                self.status_sequence = (self.status_sequence + 1) & 0xFFFF
                self._next_status_s += self.STATUS_PERIOD_S
                out += frame
            self.imu_sequence = (self.imu_sequence + 1) & 0xFFFF
            frame = bodyguard.encode_imu(self.imu_sequence, recording.accel_counts[self.row],
                                         recording.gyro_counts[self.row])
            out += self.faults.mangle(frame, period, protected=protect)
            self.frames_sent += 1
            while (self._compass_row < recording.mag_t.size
                   and recording.mag_t[self._compass_row] <= sample_time + 1e-9):
                x, y = recording.mag_counts[self._compass_row][:2]
                frame = bodyguard.encode_compass(self.compass_sequence, x, y,
                                                 self.imu_sequence)
                self.compass_sequence = (self.compass_sequence + 1) & 0xFFFF
                out += self.faults.mangle(frame, 0.0, protected=protect)
                self.frames_sent += 1
                self._compass_row += 1
            self.row += 1
        self.finished = self.row >= recording.imu_t.size
        return out


def make_board(recording, faults=None):
    """Return the board simulator matching ``recording.board``."""
    if recording.board == 'inemo':
        return InemoV2Board(recording, faults)
    return BodyguardBoard(recording, faults)
