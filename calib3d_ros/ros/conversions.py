"""
Conversions between ROS messages and numpy arrays, shared by every node and by replay.

Only message packages are imported here (no rclpy node machinery), so bag tools can use it.
"""
import math

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from geometry_msgs.msg import Vector3
import numpy as np
from sensor_msgs.msg import Imu, MagneticField

UNKNOWN_COVARIANCE = np.zeros(9)


def stamp_to_seconds(stamp):
    """Return a ``builtin_interfaces/Time`` as float seconds."""
    return float(stamp.sec) + float(stamp.nanosec) * 1e-9


def stamp_to_nanoseconds(stamp):
    """Return a ``builtin_interfaces/Time`` as integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def seconds_to_stamp(seconds):
    """Return float seconds (>= 0) as a ``builtin_interfaces/Time``."""
    nanoseconds = int(round(float(seconds) * 1e9))
    return nanoseconds_to_stamp(nanoseconds)


def nanoseconds_to_stamp(nanoseconds):
    """Return integer nanoseconds (>= 0) as a ``builtin_interfaces/Time``."""
    nanoseconds = max(0, int(nanoseconds))
    return Time(sec=nanoseconds // 1_000_000_000, nanosec=nanoseconds % 1_000_000_000)


def vector3_to_array(vector):
    """Return a ``geometry_msgs/Vector3`` as a float array of shape (3,)."""
    return np.array([vector.x, vector.y, vector.z], dtype=float)


def array_to_vector3(values):
    """Return a length-3 sequence as a ``geometry_msgs/Vector3`` (NaN allowed, e.g. planar z)."""
    return Vector3(x=float(values[0]), y=float(values[1]), z=float(values[2]))


def covariance_to_matrix(covariance):
    """Return a row-major 9-element covariance as a 3x3 array."""
    return np.asarray(covariance, dtype=float).reshape(3, 3)


def matrix_to_covariance(matrix):
    """Return a 3x3 matrix as the row-major 9-element array a message field expects."""
    return np.ascontiguousarray(np.asarray(matrix, dtype=float).reshape(9))


def imu_to_arrays(msg):
    """Return ``(t, accel, gyro, accel_cov, gyro_cov)`` of a ``sensor_msgs/Imu``."""
    return (
        stamp_to_seconds(msg.header.stamp),
        vector3_to_array(msg.linear_acceleration),
        vector3_to_array(msg.angular_velocity),
        covariance_to_matrix(msg.linear_acceleration_covariance),
        covariance_to_matrix(msg.angular_velocity_covariance),
    )


def magnetic_field_to_arrays(msg):
    """Return ``(t, field, field_cov)`` of a ``sensor_msgs/MagneticField`` (tesla)."""
    return (
        stamp_to_seconds(msg.header.stamp),
        vector3_to_array(msg.magnetic_field),
        covariance_to_matrix(msg.magnetic_field_covariance),
    )


def make_imu(header, accel, gyro, accel_cov=None, gyro_cov=None):
    """Build an Imu without orientation (REP-145: ``orientation_covariance[0] = -1``)."""
    msg = Imu()
    msg.header = header
    msg.orientation_covariance = matrix_to_covariance(np.diag([-1.0, 0.0, 0.0]))
    msg.linear_acceleration = array_to_vector3(accel)
    msg.angular_velocity = array_to_vector3(gyro)
    if accel_cov is not None:
        msg.linear_acceleration_covariance = matrix_to_covariance(accel_cov)
    if gyro_cov is not None:
        msg.angular_velocity_covariance = matrix_to_covariance(gyro_cov)
    return msg


def make_magnetic_field(header, field, field_cov=None):
    """Build a MagneticField message (tesla; a missing axis is NaN)."""
    msg = MagneticField()
    msg.header = header
    msg.magnetic_field = array_to_vector3(field)
    if field_cov is not None:
        msg.magnetic_field_covariance = matrix_to_covariance(field_cov)
    return msg


def all_finite(*arrays):
    """Return True when every value of every array is finite."""
    return all(bool(np.all(np.isfinite(np.asarray(a, dtype=float)))) for a in arrays)


def is_planar_field(field):
    """Return True for a 2D compass reading: finite x, y and NaN z."""
    return math.isnan(field[2]) and math.isfinite(field[0]) and math.isfinite(field[1])


def diagnostic_status_messages(statuses):
    """
    Return DiagnosticStatus messages of ``(level, name, message, hardware_id, values)`` tuples.

    ``level`` is a DiagnosticStatus byte, ``values`` a list of (key, value) strings: the
    plain form the processors report in (a bag replay encodes it straight to CDR).
    """
    return [DiagnosticStatus(level=level, name=name, message=message, hardware_id=hardware_id,
                             values=[KeyValue(key=k, value=v) for k, v in values])
            for level, name, message, hardware_id, values in statuses]
