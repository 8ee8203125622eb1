"""The demo's progress monitor: simulated time, distance walked and each calibrator's state."""
from calib3d_ros.ros.conversions import stamp_to_seconds
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
import numpy as np
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

LEVEL_NAMES = {0: 'OK', 1: 'WARN', 2: 'ERROR', 3: 'STALE'}


class DemoMonitorNode(Node):
    """Keep the latest calibration diagnostics and the true distance for a progress line."""

    def __init__(self, **kwargs):
        """Subscribe /diagnostics and ground_truth/odom."""
        super().__init__('calib3d_demo_monitor', **kwargs)
        qos = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE)
        self.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics, qos)
        self.create_subscription(Odometry, 'ground_truth/odom', self._on_truth, qos)
        self._status = {}
        self._values = {}
        self._last_position = None
        self.distance_m = 0.0
        self.sim_time_s = 0.0

    def _on_diagnostics(self, msg):
        for status in msg.status:
            if 'calib3d' in status.name:
                level = status.level[0] if isinstance(status.level, bytes) else status.level
                self._status[status.name] = (int(level), status.message)
                self._values[status.name] = {item.key: item.value for item in status.values}

    def _on_truth(self, msg):
        position = msg.pose.pose.position
        current = np.array([position.x, position.y])
        if self._last_position is not None:
            self.distance_m += float(np.linalg.norm(current - self._last_position))
        self._last_position = current
        self.sim_time_s = stamp_to_seconds(msg.header.stamp)

    def last_status_lines(self):
        """Return 'name: LEVEL message' for every calibrator seen."""
        return [f'{name}: {LEVEL_NAMES.get(level, level)} {message}'
                for name, (level, message) in sorted(self._status.items())]

    def last_values(self, name):
        """Return the key-values of the last status called ``name`` ({} before any)."""
        return dict(self._values.get(name, {}))

    def progress_line(self, wall_s, counts):
        """Return one progress line for the terminal."""
        states = '; '.join(f'{name.split(":")[-1].strip()}: {message}'
                           for name, (_, message) in sorted(self._status.items()))
        raw = counts.get('/imu/data_raw', 0)
        calibrated = counts.get('/imu/data_calibrated', 0)
        odom = counts.get('/odom', 0)
        return (f'[{wall_s:5.0f} s] walked {self.distance_m:6.1f} m | imu raw {raw} -> '
                f'calibrated {calibrated} -> odom {odom} | {states or "waiting for nodes"}')
