"""
Imu, MagneticField, Odometry and DiagnosticArray as CDR bytes, without rclpy messages.

Building an rclpy Imu (three float64[9] arrays) and serializing it costs more than
calibrating it, so the node's subscriptions and the replay take the serialized bytes: the
fixed layout (a Header, then float64 fields only) is read with numpy, handed to the
processor's array methods (``calibrate_imu`` / ``calibrate_mag``, what ``on_imu`` /
``on_mag`` call) and written back after a copy of the input Header. Anything that is not
little-endian plain CDR goes through the message path. Padding is always written as
zeros, so the same input gives the same bytes (a replay is deterministic).
"""
import struct

from calib3d_ros.ros.calibration_processor import orientation_passed_through
from calib3d_ros.ros.conversions import (
    imu_to_arrays, magnetic_field_to_arrays, nanoseconds_to_stamp)
from calib3d_ros.storage.bags import BagWriter, type_name, TYPESTORE
import numpy as np
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import Imu, MagneticField

IMU_TYPE = 'sensor_msgs/msg/Imu'
MAG_TYPE = 'sensor_msgs/msg/MagneticField'
ODOMETRY_TYPE = 'nav_msgs/msg/Odometry'
DIAGNOSTICS_TYPE = 'diagnostic_msgs/msg/DiagnosticArray'
# Messages laid out as a Header, then ``n`` more strings, then only float64 fields.
_STRINGS_BEFORE_FLOATS = {'sensor_msgs/msg/Imu': 0, 'sensor_msgs/msg/MagneticField': 0,
                          'nav_msgs/msg/Odometry': 1}
# Float64 fields after the Header: orientation 4 + 9, gyro 3 + 9, accel 3 + 9; mag 3 + 9.
_IMU_FLOATS = 37
_MAG_FLOATS = 12
# What an Imu without orientation carries there (REP-145), as CDR float64 bytes.
_NO_ORIENTATION_CDR = np.array([0.0, 0.0, 0.0, 1.0, -1.0] + [0.0] * 8, dtype='<f8').tobytes()
_F8 = np.dtype('<f8')
_STAMP_AND_LENGTH = struct.Struct('<iII')
_STAMP = struct.Struct('<iI')
# Alignment padding (at most 7 bytes before a float64) is written as zeros.
_ZEROS = tuple(bytes(count) for count in range(8))


def calibrate_imu_cdr(processor, data):
    """
    Return the calibrated Imu as CDR bytes for raw Imu CDR ``data``, or None if skipped.

    Byte for byte what ``deterministic_cdr(processor.on_imu(msg))`` gives, without building
    message objects (the hot path of the node and the replay).
    """
    layout = _float_layout(data, _IMU_FLOATS)
    if layout is None:
        return _calibrate_via_message(processor, 'imu', processor.on_imu, data, Imu)
    t, frame_id, frame_end, offset = layout
    # One private copy of the float block: the processor queues views of it for learning.
    floats = np.frombuffer(data, dtype=_F8, count=_IMU_FLOATS, offset=offset).copy()
    result = processor.calibrate_imu_shared(
        t, frame_id, floats[25:28], floats[13:16], floats[28:37].reshape(3, 3),
        floats[16:25].reshape(3, 3), covariances=False)
    if result is None:
        return None
    accel, gyro = result[0], result[1]
    channels = processor.channels
    quaternion, orientation_cov = orientation_passed_through(floats[0:4], floats[4:13])
    orientation = _NO_ORIENTATION_CDR if quaternion is None else \
        _f8_bytes(quaternion) + _f8_bytes(orientation_cov)
    # The Header is copied as it came (stamp, frame_id), the padding after it zeroed. The
    # covariances' bytes come cached with them (they repeat from message to message).
    return b''.join((data[:frame_end], _ZEROS[offset - frame_end], orientation,
                     _f8_bytes(gyro), channels['gyro'].cov_out_bytes, _f8_bytes(accel),
                     channels['accel'].cov_out_bytes))


def calibrate_mag_cdr(processor, data):
    """Return the calibrated MagneticField as CDR bytes for raw CDR ``data``, or None."""
    layout = _float_layout(data, _MAG_FLOATS)
    if layout is None:
        return _calibrate_via_message(processor, 'mag', processor.on_mag, data, MagneticField)
    t, frame_id, frame_end, offset = layout
    floats = np.frombuffer(data, dtype=_F8, count=_MAG_FLOATS, offset=offset).copy()
    result = processor.calibrate_mag_shared(t, frame_id, floats[0:3],
                                            floats[3:12].reshape(3, 3))
    if result is None:
        return None
    return b''.join((data[:frame_end], _ZEROS[offset - frame_end], _f8_bytes(result[0]),
                     processor.channels['mag'].cov_out_bytes))


def imu_arrays_cdr(data):
    """
    Return ``(t, sec, nanosec, accel, gyro, gyro_cov)`` of Imu CDR ``data``, or None.

    None only for bytes that are no Imu; other encodings than little-endian plain CDR go
    through the message path.
    """
    layout = _float_layout(data, _IMU_FLOATS)
    if layout is None:
        msg = _deserialized(data, Imu)
        if msg is None:
            return None
        t, accel, gyro, _, gyro_cov = imu_to_arrays(msg)
        return t, msg.header.stamp.sec, msg.header.stamp.nanosec, accel, gyro, gyro_cov
    t, _, _, offset = layout
    sec, nanosec = _STAMP.unpack_from(data, 4)
    floats = np.frombuffer(data, dtype=_F8, count=_IMU_FLOATS, offset=offset).copy()
    return t, sec, nanosec, floats[25:28], floats[13:16], floats[16:25].reshape(3, 3)


def magnetic_field_arrays_cdr(data):
    """Return ``(t, field, covariance)`` of MagneticField CDR ``data``, or None."""
    layout = _float_layout(data, _MAG_FLOATS)
    if layout is None:
        msg = _deserialized(data, MagneticField)
        return None if msg is None else magnetic_field_to_arrays(msg)
    floats = np.frombuffer(data, dtype=_F8, count=_MAG_FLOATS, offset=layout[3]).copy()
    return layout[0], floats[0:3], floats[3:12].reshape(3, 3)


def odometry_cdr(sec, nanosec, frame_id, child_frame_id, floats):
    """
    Return nav_msgs/Odometry CDR: the Header, child_frame_id, then ``floats`` (85 float64).

    ``floats``: position 3, orientation 4, pose covariance 36, linear 3, angular 3, twist
    covariance 36, as laid out in the message; padding zeroed, as deterministic_cdr writes.
    """
    writer = _CdrWriter()
    writer.uint32(sec & 0xFFFFFFFF)
    writer.uint32(nanosec)
    writer.string(frame_id)
    writer.string(child_frame_id)
    writer.buffer += bytes(-(len(writer.buffer) - 4) % 8)
    writer.buffer += _f8_bytes(np.asarray(floats, dtype=float))
    return bytes(writer.buffer)


def _f8_bytes(array):
    """Return an array's values as little-endian float64 bytes, row-major."""
    return array.astype(_F8, copy=False).tobytes()


def _float_layout(data, float_count):
    """Return ``(t, frame_id, frame_end, float_offset)`` of Header + floats CDR, or None."""
    if len(data) < 20 or data[:2] != b'\x00\x01':
        return None
    sec, nanosec, length = _STAMP_AND_LENGTH.unpack_from(data, 4)
    frame_end = 16 + length
    offset = 4 + -(-(frame_end - 4) // 8) * 8
    if length < 1 or offset + 8 * float_count > len(data) or data[frame_end - 1] != 0:
        return None
    try:
        frame_id = str(data[16:frame_end - 1], 'utf-8')
    except UnicodeDecodeError:
        return None
    return float(sec) + float(nanosec) * 1e-9, frame_id, frame_end, offset


def _calibrate_via_message(processor, topic, handler, data, message_type):
    msg = _deserialized(data, message_type)
    if msg is None:
        # Counted and shown like any other bad input (it used to vanish without a word).
        processor.skip_undecodable(topic)
        return None
    out = handler(msg)
    return None if out is None else deterministic_cdr(out)


def _deserialized(data, message_type):
    # Big-endian or odd encodings are rare: the general path handles them.
    try:
        return deserialize_message(bytes(data), message_type)
    except Exception:  # noqa: B902 - rclpy raises several types on malformed bytes
        return None


def deterministic_cdr(msg):
    """
    Return the CDR bytes of an rclpy message with every alignment padding byte zeroed.

    rclpy's serializer leaves padding bytes as whatever the fresh buffer held, so the same
    message can serialize to different bytes. For the hot types the few padding bytes
    (after the strings) are zeroed in place; other types go through the rosbags
    serializer, which writes zeros.
    """
    name = type_name(msg)
    if name == DIAGNOSTICS_TYPE:
        return _diagnostic_array_cdr(msg)
    data = bytearray(serialize_message(msg))
    strings = _STRINGS_BEFORE_FLOATS.get(name)
    if strings is None or data[:2] != b'\x00\x01':
        return bytes(TYPESTORE.serialize_cdr(TYPESTORE.deserialize_cdr(bytes(data), name),
                                             name))
    # Offsets count from the CDR body, after the 4-byte encapsulation header.
    position = 4 + 8
    for _ in range(1 + strings):
        position = _zero_to_alignment(data, position, 4)
        length = int.from_bytes(data[position:position + 4], 'little')
        position += 4 + length
    _zero_to_alignment(data, position, 8)
    return bytes(data)


def _diagnostic_array_cdr(array):
    """Encode a DiagnosticArray as little-endian CDR with zero padding (1 Hz, many strings)."""
    stamp = array.header.stamp
    statuses = [(status.level, status.name, status.message, status.hardware_id,
                 [(item.key, item.value) for item in status.values])
                for status in array.status]
    return _diagnostics_cdr(stamp.sec, stamp.nanosec, array.header.frame_id, statuses)


def diagnostics_cdr(log_time_ns, statuses):
    """
    Return the CDR of the DiagnosticArray stamped ``log_time_ns`` holding ``statuses``.

    ``statuses`` as ``CalibrationProcessor.diagnostic_statuses`` gives them; the bytes are
    those of ``deterministic_cdr(processor.diagnostics(...))`` at the same stamp.
    """
    stamp = nanoseconds_to_stamp(log_time_ns)
    return _diagnostics_cdr(stamp.sec, stamp.nanosec, '', statuses)


def _diagnostics_cdr(sec, nanosec, frame_id, statuses):
    writer = _CdrWriter()
    writer.uint32(sec & 0xFFFFFFFF)
    writer.uint32(nanosec)
    writer.string(frame_id)
    writer.uint32(len(statuses))
    for level, name, message, hardware_id, values in statuses:
        writer.buffer += bytes(level)
        for text in (name, message, hardware_id):
            writer.string(text)
        writer.uint32(len(values))
        for key, value in values:
            writer.string(key)
            writer.string(value)
    return bytes(writer.buffer)


class _CdrWriter:
    """The few CDR primitives a DiagnosticArray needs; padding is always zero."""

    def __init__(self):
        self.buffer = bytearray(b'\x00\x01\x00\x00')

    def uint32(self, value):
        self.buffer += bytes(-(len(self.buffer) - 4) % 4)
        self.buffer += struct.pack('<I', value)

    def string(self, text):
        data = text.encode('utf-8') + b'\x00'
        self.uint32(len(data))
        self.buffer += data


def _zero_to_alignment(data, position, alignment):
    aligned = 4 + -(-(position - 4) // alignment) * alignment
    data[position:aligned] = bytes(aligned - position)
    return aligned


class DeterministicBagWriter(BagWriter):
    """BagWriter whose records are byte-for-byte reproducible (zeroed CDR padding)."""

    def write(self, topic, msg, log_time_ns):
        """Append ``msg`` on ``topic`` at receive time ``log_time_ns``."""
        self.write_serialized(topic, type_name(msg), deterministic_cdr(msg), log_time_ns)
