"""
Pieces the drivers (and partly the other nodes) share: parameters, covariances, rate, QoS.

Message types only (no node classes), so the drivers stay thin and these parts are tested
without DDS.
"""
import copy
from dataclasses import dataclass

from calib3d_ros.ros.parameter_names import unused_parameter_messages
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
import numpy as np
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.qos import qos_profile_sensor_data


@dataclass(frozen=True)
class ParameterSpec:
    """A parameter to declare: name, default, description, read-only flag, numeric range."""

    name: str
    default: object
    description: str
    read_only: bool = True
    low: float = None
    high: float = None
    choices: tuple = None


def serial_link_parameters():
    """Return the polling, reopen and diagnostics parameters every serial driver has."""
    return (
        ParameterSpec('poll_period_s', 0.005, 'how often the port is read', low=0.001,
                      high=0.1),
        ParameterSpec('reopen.max_backoff_s', 5.0, 'longest wait between reopen tries',
                      low=0.1, high=60.0),
        ParameterSpec('diagnostics_period_s', 1.0, 'diagnostics publication period',
                      low=0.1, high=60.0),
    )


def declare_parameters(node, specs):
    """Declare every ParameterSpec on ``node``; return ``{name: value}``."""
    values = {}
    for spec in specs:
        descriptor = ParameterDescriptor(description=spec.description,
                                         read_only=spec.read_only)
        if spec.choices:
            descriptor.additional_constraints = 'one of ' + ', '.join(map(str, spec.choices))
        if spec.low is not None and isinstance(spec.default, float):
            descriptor.floating_point_range = [FloatingPointRange(
                from_value=float(spec.low), to_value=float(spec.high))]
        elif spec.low is not None and isinstance(spec.default, int):
            descriptor.integer_range = [IntegerRange(from_value=int(spec.low),
                                                     to_value=int(spec.high), step=1)]
        node.declare_parameter(spec.name, spec.default, descriptor)
        values[spec.name] = node.get_parameter(spec.name).value
    return values


def validate_values(specs, values):
    """Return '' when ``values`` ({name: value}) satisfy the specs, else a reason."""
    by_name = {spec.name: spec for spec in specs}
    for name, value in values.items():
        spec = by_name.get(name)
        if spec is None:
            continue
        if spec.choices and value not in spec.choices:
            return f'{name} must be one of {list(spec.choices)}, not {value}'
        if spec.low is not None and not (spec.low <= value <= spec.high):
            return f'{name} must be within [{spec.low}, {spec.high}], not {value}'
        if isinstance(spec.default, str) and name.endswith('frame_id') and not value:
            return f'{name} must not be empty'
    return ''


def parameters_callback(specs):
    """Return a set-parameters callback that rejects values outside the specs."""
    def callback(parameters):
        reason = validate_values(specs, {p.name: p.value for p in parameters})
        return SetParametersResult(successful=not reason, reason=reason)
    return callback


def declare_validated_parameters(node, specs):
    """
    Declare ``specs`` on ``node``, validate later changes, and return the start values.

    Raise ValueError with the reason when a start value (``--ros-args -p``) is unusable.
    """
    values = declare_parameters(node, specs)
    node.unused_parameters = warn_of_unused_overrides(node)
    node.add_on_set_parameters_callback(parameters_callback(specs))
    reason = validate_values(specs, values)
    if reason:
        raise ValueError(reason)
    return values


def warn_of_unused_overrides(node, inapplicable=()):
    """
    Log each parameter override ``node`` does not declare; return the lines.

    Call it once every parameter is declared. rclpy keeps the overrides meant for this node
    (its sections of a parameter file, ``/**`` included, ``-p``, a launch file's) in this
    attribute; without it there is nothing to check.
    """
    overrides = getattr(node, '_parameter_overrides', None) or {}
    lines = unused_parameter_messages(overrides, node.list_parameters([], 0).names,
                                      node.get_name(), inapplicable)
    for line in lines:
        node.get_logger().warning(line)
    return lines


def diagonal_covariance(std):
    """Return the 3x3 covariance of independent axes with standard deviations ``std``."""
    std = np.broadcast_to(np.asarray(std, dtype=float), (3,))
    return np.diag(std ** 2)


class RateMeter:
    """Count events and report their rate over the time since the last report."""

    def __init__(self):
        """Start at zero."""
        self.count = 0
        self.total = 0
        self._since = None

    def tick(self, count=1):
        """Count ``count`` events."""
        self.count += count
        self.total += count

    def rate(self, now):
        """Return events per second since the previous call (0.0 on the first) and restart."""
        if self._since is None or now <= self._since:
            self._since = now
            self.count = 0
            return 0.0
        value = self.count / (now - self._since)
        self._since = now
        self.count = 0
        return value


def diagnostic_status(name, hardware_id, level, message, values):
    """Return a DiagnosticStatus with ``values`` ({key: value}) as key-value pairs."""
    status = DiagnosticStatus()
    status.name = name
    status.hardware_id = hardware_id
    status.level = level
    status.message = message
    status.values = [KeyValue(key=str(k), value=_format(v)) for k, v in values.items()]
    return status


def _format(value):
    if isinstance(value, float):
        return f'{value:.6g}'
    return str(value)


OK = DiagnosticStatus.OK
WARN = DiagnosticStatus.WARN
ERROR = DiagnosticStatus.ERROR
STALE = DiagnosticStatus.STALE


def silence_start(received_s, now_s):
    """
    Return when the silence after a message received at ``received_s`` counts from.

    From ``now_s`` when the clock went back past it (a bag played again under use_sim_time:
    else no STALE until the old time), or when it came at time zero, before the first
    /clock ('stale: no data for 11.9 s' at the first tick of a simulated board's clock).
    None: nothing received yet.
    """
    if received_s is not None and (received_s > now_s or received_s == 0.0):
        return now_s
    return received_s


def sensor_data_qos(depth):
    """Return rclpy's sensor-data profile (best effort, keep last) with ``depth`` history."""
    profile = copy.copy(qos_profile_sensor_data)
    profile.depth = int(depth)
    return profile
