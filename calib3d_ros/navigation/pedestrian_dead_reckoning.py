"""
Pedestrian dead reckoning for a hip-, trunk- or wrist-worn board: steps times heading.

Each detected step moves the position by its length along the heading the orientation filter
gives for the board's x axis (plus a fixed ``heading_offset`` for a board not mounted facing
forward), averaged over the step so the hip's yaw sway cancels. The average covers the step
itself, from the previous step's peak to this one's, at most ``heading_window`` seconds:
after standing and turning on the spot, the first step goes the new way, not the mean of the
turn. The position is 2D (z = 0): step models carry no height.

Until a magnetometer reading gives the heading (none trusted yet: the calibration node has
not calibrated the magnetometer), steps go along the gyro's heading from an arbitrary start.
The shape of that track is right, only its yaw is unknown, so when the first heading arrives
the track so far is turned about the start by the heading's correction, into ENU, and its
covariance becomes the steps' length part plus the new heading's variance about the start
(before, each step had widened it by the variance of an unknown yaw). A wearer
who starts walking straight away (no calibration gesture) is then placed from the first
step, not from the first compass fit: on the simulated hip loop without the gesture the
cold start's error fell from 31-35 % to 0.8-2.1 % of distance.
"""
from collections import deque
from dataclasses import dataclass, field as dataclass_field
import math

from calib3d_ros.navigation.orientation_filter import (
    OrientationFilter, OrientationFilterConfig, wrap_angle)
from calib3d_ros.navigation.step_detection import StepDetector, StepDetectorConfig
import numpy as np


# The body axis that points where the wearer walks (``forward_axis``), as a body vector.
FORWARD_AXES = {'x': (1.0, 0.0, 0.0), '-x': (-1.0, 0.0, 0.0), 'y': (0.0, 1.0, 0.0),
                '-y': (0.0, -1.0, 0.0), 'z': (0.0, 0.0, 1.0), '-z': (0.0, 0.0, -1.0)}


@dataclass
class PdrConfig:
    """Orientation filter, step detector and the uncertainty model of a step."""

    orientation: OrientationFilterConfig = dataclass_field(
        default_factory=OrientationFilterConfig)
    steps: StepDetectorConfig = dataclass_field(default_factory=StepDetectorConfig)
    heading_offset: float = 0.0
    step_length_stddev: float = 0.05
    heading_window: float = 0.8
    forward_axis: str = 'x'

    def validate(self):
        """Raise ValueError when a value is out of range."""
        self.orientation.validate()
        self.steps.validate()
        if not math.isfinite(self.heading_offset):
            raise ValueError('heading_offset must be finite')
        if self.forward_axis not in FORWARD_AXES:
            raise ValueError(f'forward_axis must be one of {tuple(FORWARD_AXES)}, not '
                             f'{self.forward_axis!r}')
        if not (math.isfinite(self.heading_window) and self.heading_window > 0.0):
            raise ValueError('heading_window must be finite and > 0 (s)')
        if not (math.isfinite(self.step_length_stddev) and self.step_length_stddev >= 0.0):
            raise ValueError('step_length_stddev must be finite and >= 0 (fraction of a step)')


class PedestrianDeadReckoning:
    """Streaming PDR; feed ``update_imu`` and ``update_mag`` in time order."""

    def __init__(self, config=None):
        """Create a PDR at the origin, heading unknown until the first magnetometer reading."""
        self.config = config or PdrConfig()
        self.config.validate()
        self.orientation_filter = OrientationFilter(self.config.orientation)
        self.step_detector = StepDetector(self.config.steps)
        self.reset()

    def reset(self):
        """Return to the origin and forget the filters' state."""
        self.orientation_filter.reset()
        self.step_detector.reset()
        self._position = np.zeros(3)
        self._velocity = np.zeros(3)
        self._covariance = np.zeros((3, 3))
        # The step-length part of the covariance alone: a heading found later replaces the
        # rest (module docstring).
        self._along_covariance = np.zeros((3, 3))
        self._headings = deque()
        self._last_step_time = None
        self._t = None
        self.distance_travelled = 0.0
        self.steps = []
        # The angle (rad) the track was turned by when the heading became known; None before.
        self.track_rotation = None

    @property
    def position(self):
        """Return the ENU position in metres; z stays 0."""
        return self._position.copy()

    @property
    def velocity(self):
        """Return the ENU velocity in m/s: the last step's length over its duration."""
        return self._velocity.copy()

    @property
    def orientation(self):
        """Return the attitude body to ENU (scipy Rotation)."""
        return self.orientation_filter.orientation

    @property
    def position_covariance(self):
        """Return the 3x3 position covariance (m^2) accumulated from step and heading errors."""
        return self._covariance.copy()

    @property
    def step_count(self):
        """Return the number of steps taken."""
        return len(self.steps)

    @property
    def walking_heading(self):
        """Return the ENU heading of travel (rad): the board's forward axis plus the offset."""
        axis = self.config.forward_axis
        if axis == 'x':
            return wrap_angle(self.orientation_filter.heading + self.config.heading_offset)
        # A board mounted with x vertical (on a belt clip's edge, in a chest pocket) has no
        # heading of x to walk along: 39 m off on a 51 m walk.
        return wrap_angle(self.orientation_filter.heading_of_body_axis(FORWARD_AXES[axis])
                          + self.config.heading_offset)

    def update_mag(self, t, field, covariance=None):
        """
        Pass one magnetometer reading (z NaN for a 2D compass) to the orientation filter.

        The first reading that sets the heading turns the track so far into ENU (module
        docstring); ``track_rotation`` then holds that angle.
        """
        orientation_filter = self.orientation_filter
        if self.track_rotation is not None or orientation_filter.heading_initialized:
            return orientation_filter.update_mag(t, field, covariance)
        heading_before = orientation_filter.heading
        used = orientation_filter.update_mag(t, field, covariance)
        if orientation_filter.heading_initialized:
            self._rotate_track(wrap_angle(orientation_filter.heading - heading_before))
        return used

    def _rotate_track(self, angle):
        self.track_rotation = angle
        c, s = math.cos(angle), math.sin(angle)
        rotation = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        self._position = rotation @ self._position
        self._velocity = rotation @ self._velocity
        # Before, the heading's variance was that of an unknown yaw (pi^2 and more) and each
        # step widened the position across the track by it. The track's yaw is now known to
        # the new heading's variance, which moves the whole track about the start at once.
        self._along_covariance = rotation @ self._along_covariance @ rotation.T
        lever = np.array([-self._position[1], self._position[0], 0.0])
        heading_var = float(self.orientation_filter.attitude_covariance[2, 2])
        self._covariance = self._along_covariance + heading_var * np.outer(lever, lever)
        # The step under way averages headings from before the turn too.
        self._headings = deque((t, c * cos_h - s * sin_h, s * cos_h + c * sin_h)
                               for t, cos_h, sin_h in self._headings)

    def update_imu(self, t, accel, gyro):
        """Process one IMU sample; return the Step it completed, if any (None otherwise)."""
        if not self.orientation_filter.update_imu(t, accel, gyro):
            return None
        self._t = t
        heading = self.walking_heading
        self._headings.append((t, math.cos(heading), math.sin(heading)))
        # Steps are reported a little after their peak: keep enough history to look back.
        while self._headings and self._headings[0][0] < t - 3.0 * self.config.heading_window:
            self._headings.popleft()
        step = self.step_detector.update(
            t, accel, vertical=self.orientation_filter.vertical_of(accel))
        if step is None:
            if (self._last_step_time is not None
                    and t - self._last_step_time > self.config.steps.max_step_interval):
                self._velocity[:] = 0.0
            return None
        self._take_step(step)
        return step

    def _take_step(self, step):
        oldest = step.t - self.config.heading_window
        if self._last_step_time is not None:
            oldest = max(oldest, self._last_step_time)
        window = [h for h in self._headings if oldest <= h[0] <= step.t]
        cos_sum = sum(h[1] for h in window)
        sin_sum = sum(h[2] for h in window)
        if cos_sum or sin_sum:
            heading = math.atan2(sin_sum, cos_sum)
        else:
            heading = self.walking_heading
        direction = np.array([math.cos(heading), math.sin(heading), 0.0])
        self._position = self._position + step.length * direction
        duration = None if self._last_step_time is None else step.t - self._last_step_time
        if duration is not None and 0.0 < duration <= self.config.steps.max_step_interval:
            self._velocity = step.length / duration * direction
        self._last_step_time = step.t
        self.distance_travelled += step.length
        self.steps.append(step)
        # Error of one step: along-track from its length, cross-track from the heading.
        heading_var = float(self.orientation_filter.attitude_covariance[2, 2])
        along = (self.config.step_length_stddev * step.length) ** 2
        across = step.length ** 2 * heading_var
        normal = np.array([-direction[1], direction[0], 0.0])
        along_part = along * np.outer(direction, direction)
        self._along_covariance = self._along_covariance + along_part
        self._covariance = self._covariance + along_part + across * np.outer(normal, normal)
