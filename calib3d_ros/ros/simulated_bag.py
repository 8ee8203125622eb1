"""
Messages of a SimulatedRecording (raw topics + ground truth), and a bag of them.

The same builders serve ``sim_board`` (publishing live) and ``simulate`` (writing a bag), so
a bag and a live run carry identical messages. Stamps are simulated time plus
``STAMP_OFFSET_S`` (a zero stamp means "unset" in ROS, and /clock must not start at 0).
"""
import math

from calib3d_ros.ros.cdr_messages import DeterministicBagWriter
from calib3d_ros.ros.conversions import make_imu, make_magnetic_field, seconds_to_stamp
from geometry_msgs.msg import Point, Quaternion, Vector3
from nav_msgs.msg import Odometry
import numpy as np
from sensor_msgs.msg import Temperature
from std_msgs.msg import Header, String
import yaml

STAMP_OFFSET_S = 10.0
ODOM_FRAME = 'odom'
BODY_FRAME = 'base_link'
IMU_FRAME = 'imu_link'


def sensor_covariances(recording):
    """Return ``(accel_cov, gyro_cov, mag_cov)`` 3x3 from the chips' datasheet noise."""
    chips = recording.chips
    accel = np.diag(np.broadcast_to(chips['accel'].noise_std_si, (3,)) ** 2)
    gyro = np.diag(np.broadcast_to(chips['gyro'].noise_std_si, (3,)) ** 2)
    mag_std = np.asarray(chips['mag'].noise_std_si, dtype=float).reshape(-1)
    if recording.error_models['mag'].dim == 2:
        mag_std = np.array([mag_std[0], mag_std[0], 0.0])  # z unknown on the 2D compass
    else:
        mag_std = np.broadcast_to(mag_std, (3,))
    return accel, gyro, np.diag(mag_std ** 2)


def calibration_yaml(recording):
    """Return the YAML text of ``{sensor: CalibrationEstimate.to_dict()}`` (the true one)."""
    blocks = {sensor: estimate.to_dict()
              for sensor, estimate in recording.true_calibration.items()}
    return yaml.safe_dump(blocks, sort_keys=False)


def calibration_message(recording):
    """Return the ground-truth calibration as a std_msgs/String."""
    return String(data=calibration_yaml(recording))


def imu_message(recording, row, covariances, frame_id=IMU_FRAME):
    """Return the Imu message of IMU row ``row``."""
    header = Header(stamp=seconds_to_stamp(recording.imu_t[row] + STAMP_OFFSET_S),
                    frame_id=frame_id)
    return make_imu(header, recording.accel[row], recording.gyro[row], covariances[0],
                    covariances[1])


def mag_message(recording, row, covariances, frame_id=IMU_FRAME):
    """Return the MagneticField message of mag row ``row``."""
    header = Header(stamp=seconds_to_stamp(recording.mag_t[row] + STAMP_OFFSET_S),
                    frame_id=frame_id)
    return make_magnetic_field(header, recording.mag[row], covariances[2])


def temperature_message(recording, row, frame_id=IMU_FRAME):
    """Return the board temperature of IMU row ``row`` as sensor_msgs/Temperature."""
    header = Header(stamp=seconds_to_stamp(recording.imu_t[row] + STAMP_OFFSET_S),
                    frame_id=frame_id)
    return Temperature(header=header, temperature=float(recording.temperature_c[row]),
                       variance=0.0)


def odometry_message(recording, row):
    """Return the true pose and twist (twist in the body frame, REP-105) of IMU row ``row``."""
    truth = recording.truth
    msg = Odometry()
    msg.header = Header(stamp=seconds_to_stamp(truth.t[row] + STAMP_OFFSET_S),
                        frame_id=ODOM_FRAME)
    msg.child_frame_id = BODY_FRAME
    position = truth.position[row] - truth.position[0]
    msg.pose.pose.position = Point(x=float(position[0]), y=float(position[1]),
                                   z=float(position[2]))
    x, y, z, w = truth.rotation[row].as_quat()
    msg.pose.pose.orientation = Quaternion(x=float(x), y=float(y), z=float(z), w=float(w))
    body_velocity = truth.rotation[row].inv().apply(truth.velocity[row])
    msg.twist.twist.linear = Vector3(x=float(body_velocity[0]), y=float(body_velocity[1]),
                                     z=float(body_velocity[2]))
    omega = truth.angular_velocity_body[row]
    msg.twist.twist.angular = Vector3(x=float(omega[0]), y=float(omega[1]),
                                      z=float(omega[2]))
    return msg


def recording_messages(recording, odom_every=1, temperature_every=100):
    """
    Yield ``(topic, message, stamp_ns)`` of a recording in time order.

    ``/ground_truth/calibration`` comes first; the odometry is on every ``odom_every``-th
    IMU row and the temperature on every ``temperature_every``-th.
    """
    covariances = sensor_covariances(recording)
    start_ns = _ns(recording.imu_t[0])
    yield '/ground_truth/calibration', calibration_message(recording), start_ns
    mag_row = 0
    for row in range(recording.imu_t.size):
        stamp_ns = _ns(recording.imu_t[row])
        while mag_row < recording.mag_t.size and recording.mag_t[mag_row] <= \
                recording.imu_t[row] + 1e-9:
            yield '/imu/mag', mag_message(recording, mag_row, covariances), \
                _ns(recording.mag_t[mag_row])
            mag_row += 1
        yield '/imu/data_raw', imu_message(recording, row, covariances), stamp_ns
        if row % odom_every == 0:
            yield '/ground_truth/odom', odometry_message(recording, row), stamp_ns
        if row % temperature_every == 0:
            yield '/imu/temperature', temperature_message(recording, row), stamp_ns


def _ns(seconds):
    return int(round((float(seconds) + STAMP_OFFSET_S) * 1e9))


def write_simulated_bag(recording, path, odom_every=1):
    """Write ``recording`` into a new mcap bag at ``path``; return ``{topic: count}``."""
    counts = {}
    with DeterministicBagWriter(path) as writer:
        for topic, msg, stamp_ns in recording_messages(recording, odom_every=odom_every):
            writer.write(topic, msg, stamp_ns)
            counts[topic] = counts.get(topic, 0) + 1
    return counts


def real_recording_messages(t, accel, gyro, mag, frame_id=IMU_FRAME):
    """
    Yield ``(topic, message, stamp_ns)`` for a real recording already in SI units.

    ``mag`` may hold NaN rows (dropped); stamps are ``t`` plus STAMP_OFFSET_S.
    """
    unknown = np.zeros((3, 3))
    for row in range(len(t)):
        stamp_ns = _ns(t[row])
        header = Header(stamp=seconds_to_stamp(t[row] + STAMP_OFFSET_S), frame_id=frame_id)
        if np.all(np.isfinite(accel[row])) and np.all(np.isfinite(gyro[row])):
            yield '/imu/data_raw', make_imu(header, accel[row], gyro[row], unknown,
                                            unknown), stamp_ns
        if mag is not None and np.all(np.isfinite(mag[row])):
            yield '/imu/mag', make_magnetic_field(header, mag[row], unknown), stamp_ns


def degrees_to_radians(values):
    """Return degrees as radians (array)."""
    return np.asarray(values, dtype=float) * (math.pi / 180.0)
