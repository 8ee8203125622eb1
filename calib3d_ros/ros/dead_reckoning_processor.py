"""
The dead-reckoning node's logic without rclpy: calibrated Imu / MagneticField in, Odometry out.

``dead_reckoning_node`` and ``replay --dead-reckoning`` both run this class, so a bag replay
produces exactly what the live node would. Frames: ``odom`` is ENU (x east, y north, origin
at the start), the orientation is body to ENU, the twist is in the child (body) frame as
nav_msgs/Odometry defines it. Every output is stamped with its input's stamp.
"""
import math
import numbers
from typing import NamedTuple

from builtin_interfaces.msg import Time
from calib3d_ros.navigation.dead_reckoning import (
    DeadReckoning, DeadReckoningConfig, DeadReckoningError, PARAMETERS)
from calib3d_ros.navigation.orientation_filter import (
    quaternion_multiply, rotation_vector_to_quaternion)
from calib3d_ros.protocols.sequence_counter import StampGapCounter, TIME_JUMP_BACK_S
from calib3d_ros.ros.cdr_messages import (
    imu_arrays_cdr, magnetic_field_arrays_cdr, odometry_cdr)
from calib3d_ros.ros.conversions import (
    diagnostic_status_messages, imu_to_arrays, magnetic_field_to_arrays)
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry, Path
import numpy as np

DEFAULT_FRAME_ID = 'odom'
DEFAULT_CHILD_FRAME_ID = 'base_link'
OUTPUT_KEYS = ('frame_id', 'child_frame_id', 'path.min_distance', 'path.max_poses')
# dead_reckoning_node's subscription settings: accepted in a parameter file, no effect here.
NODE_KEYS = ('input_queue_depth',)
# Every name a dead_reckoning_node parameter file may hold (evaluate checks files with it).
PARAMETER_NAMES = frozenset({spec.name for spec in PARAMETERS} | set(OUTPUT_KEYS)
                            | set(NODE_KEYS))
# Used when the estimator has no velocity uncertainty of its own (PDR): about a tenth of
# walking speed, 1-sigma.
PDR_VELOCITY_VARIANCE = 0.15 ** 2
_PDR_VELOCITY_COVARIANCE = np.eye(3) * PDR_VELOCITY_VARIANCE
# (m^2) PDR steps in the horizontal plane and estimates no height: its z (0) is marked not
# measured, as diff_drive_controller marks the axes it does not measure. A variance of 0
# told a consumer (robot_localization) that the walker never left the start's floor.
PDR_HEIGHT_VARIANCE = 1e6
# Without IMU input for this long (s) the status is STALE, as the calibration node's.
STALE_TIMEOUT_S = 2.0
DIAGNOSTIC_NAME = 'calib3d: dead reckoning'
# A hole in the IMU stamps at least this long (s) makes the status WARN: about a fifth of a
# walking step, long enough to blur a heel strike. Shorter ones are only counted: a lost
# sample or a stamp that jitters by a period costs the integration next to nothing.
GAP_WARN_S = 0.1
_INPUT_SKIPS = ('imu_skipped_bad_value', 'imu_skipped_time', 'mag_skipped')


class OdometryOutput(NamedTuple):
    """One odometry: stamp (s), odometry_cdr's 85 floats, and the Odometry's CDR bytes."""

    t: float
    floats: np.ndarray
    cdr: bytes


def flatten_parameters(params, prefix=''):
    """Return a nested parameter dict as ``{'a.b': value}`` (flat dicts pass through)."""
    flat = {}
    for key, value in (params or {}).items():
        name = f'{prefix}{key}'
        if isinstance(value, dict):
            flat.update(flatten_parameters(value, name + '.'))
        else:
            flat[name] = value
    return flat


class DeadReckoningProcessor:
    """
    Turn calibrated IMU and magnetometer messages into odometry and a path.

    ``params``: the node's parameters, nested (``{'filter': {'gyro_noise': ...}}``) or with
    dotted names; keys of ``PARAMETERS`` plus ``frame_id``, ``child_frame_id``,
    ``path.min_distance`` (m between path poses) and ``path.max_poses``. A bad value raises
    DeadReckoningError (a ValueError) with the reason.
    """

    def __init__(self, params=None):
        """Create the estimator from ``params`` (None = defaults)."""
        flat = flatten_parameters(params)
        unknown = sorted(set(flat) - PARAMETER_NAMES)
        if unknown:
            raise DeadReckoningError('unknown dead-reckoning parameters: ' + ', '.join(unknown))
        for name in NODE_KEYS:
            flat.pop(name, None)
        self.frame_id = str(flat.pop('frame_id', DEFAULT_FRAME_ID))
        self.child_frame_id = str(flat.pop('child_frame_id', DEFAULT_CHILD_FRAME_ID))
        min_distance = flat.pop('path.min_distance', 0.2)
        max_poses = flat.pop('path.max_poses', 20000)
        if not self.frame_id or not self.child_frame_id:
            raise DeadReckoningError('frame_id and child_frame_id must not be empty')
        # (A list, or .inf for the poses, raised TypeError / OverflowError out of evaluate.)
        if isinstance(min_distance, bool) or not isinstance(min_distance, numbers.Real) \
                or not (math.isfinite(min_distance) and min_distance >= 0.0):
            raise DeadReckoningError(
                f'path.min_distance must be a finite number >= 0, not {min_distance!r}')
        whole = isinstance(max_poses, numbers.Integral) or (
            isinstance(max_poses, numbers.Real) and math.isfinite(max_poses)
            and float(max_poses).is_integer())
        if isinstance(max_poses, bool) or not whole or max_poses < 2:
            raise DeadReckoningError(
                f'path.max_poses must be a whole number >= 2, not {max_poses!r}')
        self.path_min_distance, self.path_max_poses = float(min_distance), int(max_poses)
        # The node's namespace: with several boards in a domain it tells their statuses apart.
        self.hardware_id = ''
        self.config = DeadReckoningConfig.from_parameters(flat)
        self.dead_reckoning = DeadReckoning(self.config)
        self._path_poses = []
        self._last_path_position = None
        self._last_stamp = None
        self.counts = dict.fromkeys(('imu_in', 'odom_out', 'imu_skipped_bad_value',
                                     'imu_skipped_time', 'imu_gaps', 'imu_time_restarts',
                                     'mag_in', 'mag_skipped'), 0)
        self._planar_mag_seen = False
        self._counts_reported = dict(self.counts)
        # Every IMU sample is integrated, so a hole in the stream (lost messages, a jumping
        # stamp) is a hole in the attitude and maybe a missed step: the status says so.
        self._imu_gaps = StampGapCounter()
        self._longest_gap_since_status_s = 0.0

    def reset(self):
        """Restart at the origin (a new walk), keeping the configuration."""
        self.dead_reckoning.reset()
        self._path_poses = []
        self._last_path_position = None
        self._last_stamp = None
        self._imu_gaps.reset()

    def on_imu(self, msg):
        """Process a calibrated Imu; return the Odometry at its stamp, or None if skipped."""
        t, accel, gyro, _, gyro_cov = imu_to_arrays(msg)
        stamp = msg.header.stamp
        floats = self.on_imu_arrays(t, stamp.sec, stamp.nanosec, accel, gyro, gyro_cov)
        return None if floats is None else self._odometry_message(stamp, floats)

    def on_imu_cdr(self, data):
        """
        Process calibrated Imu CDR bytes; return an OdometryOutput, or None if skipped.

        Its ``cdr`` is ``deterministic_cdr(on_imu(msg))`` byte for byte, made without
        message objects (they cost the node and the replay more than the dead reckoning
        itself).
        """
        fields = imu_arrays_cdr(data)
        if fields is None:
            self.counts['imu_in'] += 1
            self.counts['imu_skipped_bad_value'] += 1
            return None
        t, sec, nanosec, accel, gyro, gyro_cov = fields
        floats = self.on_imu_arrays(t, sec, nanosec, accel, gyro, gyro_cov)
        if floats is None:
            return None
        return OdometryOutput(
            t, floats, odometry_cdr(sec, nanosec, self.frame_id, self.child_frame_id, floats))

    def on_imu_arrays(self, t, sec, nanosec, accel, gyro, gyro_cov):
        """
        Process one calibrated IMU sample stamped ``sec``, ``nanosec`` (``t`` in seconds).

        Return the odometry as the 85 floats of ``cdr_messages.odometry_cdr`` (position,
        orientation, pose covariance, body velocity, rate, twist covariance), or None when
        the sample was skipped or there is no pose to give yet.
        """
        self.counts['imu_in'] += 1
        if not math.isfinite(float(accel.sum() + gyro.sum() + t)):
            self.counts['imu_skipped_bad_value'] += 1
            return None
        if self._last_stamp is not None and t <= self._last_stamp:
            if self._last_stamp - t <= TIME_JUMP_BACK_S:
                self.counts['imu_skipped_time'] += 1
                return None
            # Skipped until the clock passed the old stamp, nothing would come out again.
            self.reset()
            self.counts['imu_time_restarts'] += 1
        if not self.dead_reckoning.update_imu(t, accel, gyro):
            self.counts['imu_skipped_bad_value'] += 1
            return None
        self._last_stamp = t
        gap_s = self._imu_gaps.update(t)
        if gap_s:
            self.counts['imu_gaps'] += 1
            self._longest_gap_since_status_s = max(self._longest_gap_since_status_s, gap_s)
        if not self.dead_reckoning.ready:
            return None
        floats = self._odometry_floats(gyro, gyro_cov)
        if floats is None:
            self.counts['imu_skipped_bad_value'] += 1
            return None
        self._extend_path(sec, nanosec, floats)
        self.counts['odom_out'] += 1
        return floats

    def on_mag(self, msg):
        """Process a calibrated MagneticField (z NaN for a 2D compass); return True if used."""
        t, field, covariance = magnetic_field_to_arrays(msg)
        return self.on_mag_arrays(t, field, covariance)

    def on_mag_cdr(self, data):
        """Process calibrated MagneticField CDR bytes; return True if used."""
        fields = magnetic_field_arrays_cdr(data)
        if fields is None:
            self.counts['mag_in'] += 1
            self.counts['mag_skipped'] += 1
            return False
        return self.on_mag_arrays(*fields)

    def on_mag_arrays(self, t, field, covariance):
        """Process one calibrated field reading (z NaN for a 2D compass); True if used."""
        self.counts['mag_in'] += 1
        if not (math.isfinite(t) and math.isfinite(field[0]) and math.isfinite(field[1])):
            self.counts['mag_skipped'] += 1
            return False
        if not np.isfinite(field[2]) and not math.isnan(field[2]):
            self.counts['mag_skipped'] += 1
            return False
        self._planar_mag_seen = self._planar_mag_seen or math.isnan(field[2])
        if not np.all(np.isfinite(covariance)):
            self.counts['mag_skipped'] += 1
            return False
        # An all-zero covariance means "unknown" (sensor_msgs/MagneticField): no gate then.
        if not covariance.any():
            covariance = None
        aligned_before = self.dead_reckoning.track_rotation is not None
        used = bool(self.dead_reckoning.update_mag(t, field, covariance))
        if not aligned_before and self.dead_reckoning.track_rotation is not None:
            self._rotate_path(self.dead_reckoning.track_rotation)
        return used

    def _rotate_path(self, angle):
        """Turn the path so far about the start by ``angle`` (the heading became known)."""
        c, s = math.cos(angle), math.sin(angle)
        yaw = rotation_vector_to_quaternion([0.0, 0.0, angle])
        rotated = []
        # New poses: the old ones are the published odometry's own (a replay keeps those).
        for old in self._path_poses:
            pose = PoseStamped()
            pose.header = old.header
            x, y = old.pose.position.x, old.pose.position.y
            pose.pose.position.x, pose.pose.position.y = c * x - s * y, s * x + c * y
            pose.pose.position.z = old.pose.position.z
            q = old.pose.orientation
            (pose.pose.orientation.x, pose.pose.orientation.y, pose.pose.orientation.z,
             pose.pose.orientation.w) = (float(v) for v in quaternion_multiply(
                 yaw, np.array([q.x, q.y, q.z, q.w])))
            rotated.append(pose)
        self._path_poses = rotated
        if self._last_path_position is not None:
            x, y, z = self._last_path_position
            self._last_path_position = np.array([c * x - s * y, s * x + c * y, z])

    def diagnostics(self, seconds_since_imu, stamp=None):
        """
        Return a DiagnosticArray with the dead reckoning's status (see ``diagnostic_status``).

        ``seconds_since_imu``: how long ago the last Imu arrived (None: never).
        """
        array = DiagnosticArray()
        if stamp is not None:
            array.header.stamp = stamp
        array.status = diagnostic_status_messages(self.diagnostic_statuses(seconds_since_imu))
        return array

    def diagnostic_statuses(self, seconds_since_imu):
        """Return ``diagnostics``' statuses as CalibrationProcessor.diagnostic_statuses does."""
        level, message, values = self.diagnostic_status(seconds_since_imu)
        return [(level, DIAGNOSTIC_NAME, message, self.hardware_id, values)]

    def diagnostic_status(self, seconds_since_imu):
        """
        Return ``(level byte, message, [(key, value), ...])``: why the pose can be trusted.

        STALE without IMU input; WARN while initialising, while the heading is only relative
        to the start (no trusted magnetometer reading yet) and when bad input was skipped or
        the IMU stamps had a gap of GAP_WARN_S or more since the last status; OK while
        tracking with an absolute heading.
        """
        dr = self.dead_reckoning
        pdr = self.config.mode == 'pdr'
        untrusted = dr.engine.orientation_filter.mag_untrusted if pdr else 0
        if seconds_since_imu is None:
            level, state = DiagnosticStatus.STALE, 'stale'
            message = 'stale: no imu/data_calibrated received yet'
        elif seconds_since_imu > STALE_TIMEOUT_S:
            level, state = DiagnosticStatus.STALE, 'stale'
            message = f'stale: no IMU data for {seconds_since_imu:.1f} s'
        elif not dr.ready:
            level, state = DiagnosticStatus.WARN, 'initialising'
            message = ('aligning: hold the foot still' if not pdr
                       else 'initialising: tilt and first magnetometer reading')
        elif not dr.heading_absolute:
            level, state = DiagnosticStatus.WARN, 'relative heading'
            if untrusted:
                message = (f'heading relative to the start: magnetometer not calibrated yet '
                           f'({untrusted} readings left out)')
            elif pdr and dr.engine.orientation_filter.planar_heading_ambiguous:
                message = ('heading relative to the start: the 2D compass is tilted past 90 deg '
                           'less the inclination, where a reading fits two headings; a turn '
                           'tells them apart')
            elif pdr and dr.engine.orientation_filter.mag_ill_conditioned:
                message = (f'heading relative to the start: at this tilt the 2D compass gives '
                           f'no heading ({dr.engine.orientation_filter.mag_ill_conditioned} '
                           f'readings left out)')
            elif not pdr and self._planar_mag_seen:
                # On a foot the stance tilt of a few degrees would turn a 2D compass's
                # heading by ten or more (its z is unknown): the foot's INS does without.
                message = 'heading relative to the start: a 2D compass gives none in zupt mode'
            else:
                message = 'heading relative to the start: no trusted magnetometer reading'
            message += '; the track turns into ENU when one comes'
        else:
            level, state = DiagnosticStatus.OK, 'tracking'
            unit = 'steps' if pdr else 'stances'
            message = f'tracking: {dr.step_count} {unit}, {dr.distance_travelled:.1f} m'
        skipped_now = {key: self.counts[key] - self._counts_reported[key] for key in _INPUT_SKIPS
                       if self.counts[key] != self._counts_reported[key]}
        if skipped_now and level != DiagnosticStatus.STALE:
            level = max(level, DiagnosticStatus.WARN)
            message += '; skipped bad input: ' + ', '.join(
                f'{count} {key.replace("_", " ")}' for key, count in sorted(skipped_now.items()))
        restarts_now = (self.counts['imu_time_restarts']
                        - self._counts_reported['imu_time_restarts'])
        if restarts_now and level != DiagnosticStatus.STALE:
            level = max(level, DiagnosticStatus.WARN)
            message += ('; restarted at the origin: the IMU stamps went back by more than '
                        f'{TIME_JUMP_BACK_S:g} s (a new time base)')
        gaps_now = self.counts['imu_gaps'] - self._counts_reported['imu_gaps']
        if self._longest_gap_since_status_s >= GAP_WARN_S and level != DiagnosticStatus.STALE:
            level = max(level, DiagnosticStatus.WARN)
            message += (f'; {gaps_now} gap{"s" * (gaps_now != 1)} in the IMU stamps (longest '
                        f'{self._longest_gap_since_status_s:.3f} s): messages lost or a '
                        f'jumping clock')
        self._longest_gap_since_status_s = 0.0
        self._counts_reported = dict(self.counts)
        position = dr.position
        covariance, attitude_covariance = self._pose_covariances(position)
        yaw_variance = float(attitude_covariance[2, 2])
        rotation = dr.track_rotation
        horizontal_stddev = math.sqrt(max(0.0, covariance[0, 0] + covariance[1, 1]))
        values = [
            ('mode', self.config.mode), ('state', state),
            ('heading_reference', 'magnetometer' if dr.heading_absolute else 'start'),
            ('position_m', ', '.join(f'{v:.2f}' for v in position)),
            ('position_stddev_m', f'{horizontal_stddev:.2f}'),
            ('heading_deg', f'{math.degrees(dr.heading):.1f}'),
            ('heading_stddev_deg', f'{math.degrees(math.sqrt(max(0.0, yaw_variance))):.1f}'),
            ('distance_m', f'{dr.distance_travelled:.1f}'), ('steps', str(dr.step_count)),
            ('track_rotation_deg',
             'none' if rotation is None else f'{math.degrees(rotation):.1f}'),
        ]
        values += [(key, str(count)) for key, count in self.counts.items()]
        values.append(('imu_longest_gap_s', f'{self._imu_gaps.longest_gap_s:.3f}'))
        if pdr:
            attitude = dr.engine.orientation_filter
            values += [('mag_updates', str(attitude.mag_updates)),
                       ('mag_rejected_disturbed', str(attitude.mag_rejections)),
                       ('mag_untrusted', str(untrusted)),
                       ('mag_ill_conditioned', str(attitude.mag_ill_conditioned)),
                       ('tilt_updates', str(attitude.accel_updates)),
                       ('tilt_rejected', str(attitude.accel_rejections))]
        return level, message, values

    def path(self):
        """Return the decimated nav_msgs/Path of the walk so far (frame ``frame_id``)."""
        path = Path()
        path.header.frame_id = self.frame_id
        if self._path_poses:
            path.header.stamp = self._path_poses[-1].header.stamp
        path.poses = list(self._path_poses)
        return path

    def _odometry_floats(self, gyro, gyro_cov):
        dr = self.dead_reckoning
        position = dr.position
        quaternion = dr.quaternion
        matrix = dr.rotation_matrix
        # The twist of nav_msgs/Odometry is in the child (body) frame.
        velocity_body = matrix.T @ dr.velocity
        position_cov, attitude_cov = self._pose_covariances(position)
        # One sum is finite exactly when every term is (NaN and inf propagate).
        if not math.isfinite(float(position.sum() + velocity_body.sum() + quaternion.sum()
                                   + position_cov.sum() + attitude_cov.sum())):
            return None
        floats = np.zeros(85)
        floats[0:3] = position
        floats[3:7] = quaternion
        # Finite already (the sum above): the covariance blocks go in as they are.
        pose_cov = floats[7:43].reshape(6, 6)
        pose_cov[:3, :3] = position_cov
        pose_cov[3:, 3:] = attitude_cov
        floats[43:46] = velocity_body
        floats[46:49] = gyro
        twist_cov = floats[49:85].reshape(6, 6)
        if self.config.mode == 'zupt':
            world_cov = dr.engine.velocity_covariance
            twist_cov[:3, :3] = matrix.T @ world_cov @ matrix
        else:
            twist_cov[:3, :3] = _PDR_VELOCITY_COVARIANCE
        # (-1 first: not provided, REP-145; no variance is negative.)
        if math.isfinite(float(gyro_cov.sum())) and np.all(np.diag(gyro_cov) >= 0.0) \
                and gyro_cov.any():
            twist_cov[3:, 3:] = gyro_cov
        elif self._imu_gaps.period:
            # Not provided, or all zeros (unknown): a rate of zero variance would claim a
            # perfect gyro. The filter's own noise model over one sample period stands in.
            twist_cov[3:, 3:] = np.eye(3) * (self._gyro_noise_density() ** 2
                                             / self._imu_gaps.period)
        if not math.isfinite(float(twist_cov.sum())):
            twist_cov[~np.isfinite(twist_cov)] = 0.0
        return floats

    def _gyro_noise_density(self):
        """Return the gyro noise density (rad/s/sqrt(Hz)) the mode's filter assumes."""
        if self.config.mode == 'zupt':
            return self.dead_reckoning.engine.config.gyro_noise_density
        return self.config.gyro_noise

    def _odometry_message(self, stamp, floats):
        odom = Odometry()
        odom.header.stamp = stamp
        odom.header.frame_id = self.frame_id
        odom.child_frame_id = self.child_frame_id
        pose = odom.pose.pose
        pose.position.x, pose.position.y, pose.position.z = floats[0:3].tolist()
        (pose.orientation.x, pose.orientation.y, pose.orientation.z,
         pose.orientation.w) = floats[3:7].tolist()
        odom.pose.covariance = floats[7:43]
        twist = odom.twist.twist
        twist.linear.x, twist.linear.y, twist.linear.z = floats[43:46].tolist()
        twist.angular.x, twist.angular.y, twist.angular.z = floats[46:49].tolist()
        odom.twist.covariance = floats[49:85]
        return odom

    def _pose_covariances(self, position):
        """Return the (position, attitude) covariances, 3x3 each, of the ENU pose."""
        dr = self.dead_reckoning
        position_cov = dr.position_covariance
        attitude_cov = dr.orientation_covariance
        if self.config.mode == 'pdr':
            position_cov[2, 2] = PDR_HEIGHT_VARIANCE
        if not dr.heading_absolute:
            # The frame is ENU only once a heading is known: until then the yaw could be
            # anything, and so could the direction of the position from the start.
            attitude_cov[2, 2] = max(float(attitude_cov[2, 2]), math.pi ** 2)
            position_cov[:2, :2] += np.eye(2) * float(position[:2] @ position[:2])
        return position_cov, attitude_cov

    def _extend_path(self, sec, nanosec, floats):
        current = floats[0:3]
        if (self._last_path_position is not None
                and np.linalg.norm(current - self._last_path_position) < self.path_min_distance):
            return
        self._last_path_position = current.copy()
        pose = PoseStamped()
        pose.header.stamp = Time(sec=sec, nanosec=nanosec)
        pose.header.frame_id = self.frame_id
        pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = current.tolist()
        (pose.pose.orientation.x, pose.pose.orientation.y, pose.pose.orientation.z,
         pose.pose.orientation.w) = floats[3:7].tolist()
        self._path_poses.append(pose)
        if len(self._path_poses) > self.path_max_poses:
            # Keep the start and thin the rest: a long walk stays a whole, coarser path.
            self._path_poses = self._path_poses[:1] + self._path_poses[1::2]
