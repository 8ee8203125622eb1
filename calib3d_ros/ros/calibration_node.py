"""
``calibration_node``: continuous accelerometer, gyroscope and magnetometer calibration.

In ``imu/data_raw`` (Imu), ``imu/mag`` (MagneticField); out ``imu/data_calibrated``,
``imu/mag_calibrated``, ``/diagnostics`` and, with ``markers.enabled``, ``~/markers``.
Services ``~/save``, ``~/reset`` (std_srvs/Trigger) and ``~/freeze`` (std_srvs/SetBool).
The logic lives in CalibrationProcessor; this node declares the parameters, wires topics,
timers and services, and saves the calibration at shutdown. Learning runs in a child
process below the node's priority (learner_process); the message thread only applies.
"""
import gc
import sys
import time

from calib3d_ros.estimation.calibration_model import SENSORS
from calib3d_ros.estimation.calibrator_config import MAX_SETTING, MAX_WINDOW_SIZE
from calib3d_ros.ros.calibration_processor import (
    CalibrationProcessor, default_parameters, inapplicable_setting_names, load_calibrator_api,
    processor_parameters, ProcessorConfigError, typed_parameter, validate_parameters)
from calib3d_ros.ros.cdr_messages import calibrate_imu_cdr, calibrate_mag_cdr, diagnostics_cdr
from calib3d_ros.ros.conversions import stamp_to_seconds
from calib3d_ros.ros.driver_common import (
    sensor_data_qos, silence_start, warn_of_unused_overrides)
from calib3d_ros.ros.markers import calibration_markers
from calib3d_ros.ros.node_runner import printed_help
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import (
    FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult)
import rclpy
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Imu, MagneticField, Temperature
from std_srvs.srv import SetBool, Trigger
from visualization_msgs.msg import MarkerArray

FLOAT_MAX = MAX_SETTING
# What each per-sensor parameter means, with its allowed range (None: no range).
SENSOR_PARAMETERS = {
    'enabled': ('calibrate this sensor (false: raw values passed through)', None),
    'model': ('model of the fit: auto, offset, sphere, axis or full (a planar compass gets '
              'the 2D counterpart); gyro for the gyroscope', None),
    'window_size': ('samples kept in the sliding window that is fitted',
                    (10, MAX_WINDOW_SIZE)),
    'refit_period_s': ('seconds of data between two refits', (1e-3, 3600.0)),
    'known_field': ('magnitude of the calibrated vectors (accel: local gravity in m/s^2, '
                    'mag: local earth field in tesla, 0.0 = unknown, use the fitted radius)',
                    (0.0, FLOAT_MAX)),
    'min_samples': ('samples needed in the window before a fit is tried (at most '
                    'window_size)', (10, 1_000_000)),
    'min_coverage': ('fraction 0..1 of directions that must be covered to accept a fit',
                     (0.0, 1.0)),
    'max_rms_residual': ('largest RMS residual / field of an accepted fit', (0.0, FLOAT_MAX)),
    'max_offset_stddev': ('largest offset 1-sigma / field of an applied fit, on any axis '
                          '(model error included, see soft_iron_sigma); a fit above it is '
                          'not applied and the sensor keeps collecting; 0.0 = no gate',
                          (0.0, FLOAT_MAX)),
    'disturbance_tolerance': ('relative field deviation flagged as a disturbance '
                              '(magnet, steel, motion), within 0..1', (1e-6, 0.999)),
    'saturation': ('per-axis reading at which the chip clips (same unit as the topic); '
                   'such samples are published but not learned from, and beyond twice '
                   'this a message is dropped as absurd', (1e-12, FLOAT_MAX)),
    'planar_inclination': ('2D compass only: field inclination (rad, + down) of the prior '
                           'on the tilt leakage; keep it equal to the dead-reckoning '
                           'parameter filter.planar_mag_inclination', (-1.57, 1.57)),
    'planar_inclination_sigma': ('2D compass only: 1-sigma (rad) of that prior; 0.0 = the '
                                 'leakage from the data alone', (0.0, 1.0)),
    'bias_correction': ('take a bias estimated by a parametric bootstrap (two levels of 8 '
                        'refits) out of an axis or full ellipsoid fitted to part of the sphere '
                        'before applying it; off: the fit has none beyond its noise', None),
    'soft_iron_sigma': ('shape error (per gain ratio or coupling; mag: soft iron, accel: '
                        'scale and cross-axis, and the gain of an offset-only fit) a simpler '
                        'fit leaves out, taken into its reported uncertainty; 0.0 = none',
                        (0.0, 1.0)),
    'bias_drift_per_s': ('least rate (rad/s per second) at which the bias may wander '
                         'with temperature: the 1-sigma an old rest loses with its age',
                         (0.0, 1.0)),
    'bias_per_kelvin': ("1-sigma (rad/s per K) of the bias's temperature coefficient "
                        "before the rests show it (the datasheet's zero-rate drift); with "
                        'imu/temperature, a rest at another temperature is moved by the '
                        'coefficient the rests show; the one a loaded file learnt '
                        'is the prior when its 1-sigma is smaller; 0.0 = ignore the '
                        'temperature',
                        (0.0, 1.0)),
    'scale_sigma': ("1-sigma of a scale factor not estimated yet (the sensor's tolerance); "
                    "the calibrated rate's covariance carries it times the rate",
                    (0.0, 0.999)),
    'uncalibrated_offset_sigma': ('1-sigma of the offset (bias) before any calibration is '
                                  "applied, the sensor's tolerance, in the output "
                                  'covariance until then; 0.0 = noise only', (0.0, FLOAT_MAX)),
    'coupling_sigma': ('1-sigma of the axis couplings and misalignment, which the gyro model '
                       "does not estimate; in the rate's covariance times the other axes' "
                       'rates', (0.0, 0.999)),
    'max_offset_ratio': ('largest offset / field of an accepted fit (a hard-iron or bias '
                         'bound); 0.0 = no gate', (0.0, FLOAT_MAX)),
    'min_separation': ('least distance between two samples kept in the window, as a '
                       'fraction of the field: a closer one replaces the stored one only '
                       'when that is older than refresh_age_s (the window keeps diverse '
                       'directions, not the last seconds)', (0.0, 0.999)),
    'refresh_age_s': ('age after which a stored sample gives way to a new one close to it '
                      '(see min_separation)', (1e-12, FLOAT_MAX)),
    'relearn_after_s': ('a disturbance that stays consistent this long is taken for a new '
                        'calibration (a hard-iron or bias step): the samples since it began '
                        'are refitted', (0.0, FLOAT_MAX)),
    'min_new_samples': ('samples new to the window since the last refit needed for the next',
                        (1, 1_000_000)),
    'static_accel_std': ('RMS accelerometer deviation (m/s^2, over static_window_s) below '
                         'which the board counts as still', (1e-12, FLOAT_MAX)),
    'static_gyro_std': ('RMS gyro deviation (rad/s, over static_window_s) below which the '
                        'board counts as still (the gyro follows its own noise floor, '
                        'this a cap)', (1e-12, FLOAT_MAX)),
    'static_window_s': ('time constant (s) of the still detection, and the least time '
                        'still before a sample counts', (1e-12, FLOAT_MAX)),
    'display_unit': ('unit the status shows offsets and fields in', None),
    'display_scale': ('factor from the topic unit to display_unit (mag: 1e6, tesla to uT)',
                      (1e-12, FLOAT_MAX)),
}
NODE_PARAMETERS = {
    'calibration_file': ('calibration YAML loaded at start and saved atomically; '
                         '{namespace} stands for the namespace of the node (one file per '
                         'board); empty: no file', None, False),
    'save_min_interval_s': ('least time between two saves triggered by accepted fits',
                            (0.0, 1e9), False),
    'stale_timeout_s': ('a sensor silent this long is reported STALE', (1e-3, 1e6), False),
    'diagnostics_period_s': ('period of /diagnostics (and of ~/markers)', (1e-3, 3600.0),
                             True),
    'markers.enabled': ('publish ~/markers (window samples and fitted ellipsoid)', None,
                        False),
    'learner_priority': ('scheduling of the learning process: idle (SCHED_IDLE, only CPU '
                         'time nothing else wants: the lowest message latency) or batch '
                         '(SCHED_BATCH at nice 19: keeps learning on a machine that is never '
                         'idle)', None, True),
    'input_queue_depth': ('history depth of the best-effort sensor-data subscriptions '
                          '(qos_profile_sensor_data has 5, 5 ms at 1 kHz: a node descheduled '
                          'longer loses messages)', (1, 100_000), True),
}
# History of the sensor-data subscriptions by default (input_queue_depth).
DEFAULT_INPUT_QUEUE_DEPTH = 50
# How long ~/save waits for the learner to learn what is queued: a healthy one answers in
# about 30 ms; at 1 kHz the input queue (50 messages by default) holds 50 ms.
SAVE_SYNC_TIMEOUT_S = 0.05
# At most this many queued messages are taken in one callback (see _drain_input).
MAX_MESSAGES_PER_CALLBACK = 64
# How often samples go to the learner process and its accepted fits come back. A short
# exchange delays the message behind it less: every 10 ms the node's hop p99 was 1.91 /
# 2.01 ms against 2.42 / 2.76 ms every 50 ms (IMU / mag, 5 alternating rounds, lower in
# each), for about 8 % more CPU per message (node and learner, median of 3 runs each).
LEARNER_EXCHANGE_PERIOD_S = 0.01


class CalibrationNode(Node):
    """Calibrate imu/data_raw and imu/mag continuously; report, persist, serve commands."""

    def __init__(self, calibrator_api=None, **kwargs):
        """
        Declare parameters, build the processor, create topics, timers and services.

        ``calibrator_api`` replaces the estimator's classes (tests); ``kwargs`` go to Node.
        """
        super().__init__('calibration_node', **kwargs)
        self._api = calibrator_api or load_calibrator_api()
        self._declare_parameters()
        self.unused_parameters = warn_of_unused_overrides(self, inapplicable_setting_names())
        params = processor_parameters(self._parameters_as_nested_dict())
        params['hardware_id'] = self.get_namespace()
        self.processor = CalibrationProcessor(params, background=True, api=self._api)
        level = self.processor.file_level
        log = self.get_logger().warning if level != 'OK' else self.get_logger().info
        log(self.processor.file_message)
        self._receive_times = {'imu': None, 'mag': None}
        reliable = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
        self._imu_publisher = self.create_publisher(Imu, 'imu/data_calibrated', reliable)
        self._mag_publisher = self.create_publisher(MagneticField, 'imu/mag_calibrated',
                                                    reliable)
        self._diagnostics_publisher = self.create_publisher(
            DiagnosticArray, '/diagnostics', QoSProfile(depth=10))
        self._markers_publisher = self.create_publisher(MarkerArray, '~/markers',
                                                        QoSProfile(depth=2))
        # Serialized in, serialized out: rclpy's conversion of an Imu to and from a Python
        # object costs more than calibrating it (see cdr_messages).
        sensor_qos = sensor_data_qos(self.get_parameter('input_queue_depth').value)
        # The executor serves ready subscriptions in creation order, and a driver sends the
        # magnetometer with an IMU sample: the short mag callback first, then the IMU's.
        self._mag_subscription = self.create_subscription(
            MagneticField, 'imu/mag', self._on_mag, sensor_qos, raw=True)
        self._imu_subscription = self.create_subscription(
            Imu, 'imu/data_raw', self._on_imu, sensor_qos, raw=True)
        # The board's temperature, which the gyro bias follows (gyro.bias_per_kelvin).
        self.create_subscription(Temperature, 'imu/temperature', self._on_temperature,
                                 sensor_qos)
        self.create_service(Trigger, '~/save', self._on_save)
        self.create_service(Trigger, '~/reset', self._on_reset)
        self.create_service(SetBool, '~/freeze', self._on_freeze)
        period = self.get_parameter('diagnostics_period_s').value
        self.create_timer(period, self._on_diagnostics_timer)
        self._exchanged_s = time.monotonic()
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)

    # ----------------------------------------------------------------- parameters

    def _declare_parameters(self):
        defaults = default_parameters(self._api)
        for sensor in SENSORS:
            for name, value in defaults[sensor].items():
                if not isinstance(value, (bool, int, float, str)):
                    continue
                description, limits = SENSOR_PARAMETERS.get(
                    name, (f'{name} of the {sensor} calibrator', None))
                self.declare_parameter(f'{sensor}.{name}', value,
                                       _descriptor(f'{sensor}: {description}', value, limits))
        for name, value in node_level_defaults(defaults).items():
            description, limits, read_only = NODE_PARAMETERS[name]
            self.declare_parameter(name, value,
                                   _descriptor(description, value, limits, read_only))

    def _parameters_as_nested_dict(self, overrides=()):
        names = self.list_parameters([], 0).names
        values = {parameter.name: parameter.value for parameter in self.get_parameters(names)}
        values.update({parameter.name: parameter.value for parameter in overrides})
        return nest_parameters(values)

    def _validate_parameters(self, parameters):
        # Judge the whole set as it would be after the change: limits can depend on others.
        try:
            validate_parameters(self._parameters_as_nested_dict(parameters), self._api)
        except ProcessorConfigError as error:
            return SetParametersResult(successful=False, reason=str(error))
        return SetParametersResult(successful=True)

    def _apply_parameters(self, parameters):
        try:
            self.processor.reconfigure(processor_parameters(self._parameters_as_nested_dict()))
        except ProcessorConfigError as error:
            self.get_logger().error(f'parameters not applied: {error}')

    # ----------------------------------------------------------------- topics

    def _now_s(self):
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_imu(self, data):
        self._calibrate_and_publish(data, calibrate_imu_cdr, self._imu_publisher, 'imu')
        self._drain_input(self._imu_subscription, calibrate_imu_cdr, self._imu_publisher,
                          'imu')
        self._exchange_with_learner_when_due()

    def _on_mag(self, data):
        self._calibrate_and_publish(data, calibrate_mag_cdr, self._mag_publisher, 'mag')
        self._drain_input(self._mag_subscription, calibrate_mag_cdr, self._mag_publisher,
                          'mag')
        self._exchange_with_learner_when_due()

    def _on_temperature(self, msg):
        self.processor.add_temperature(stamp_to_seconds(msg.header.stamp), msg.temperature)

    def _exchange_with_learner_when_due(self):
        # Right after a message went out, a millisecond before the next one comes at 1 kHz:
        # the exchange (pickling, the socket) then delays no message. On a timer it fired
        # at any moment, and messages arriving meanwhile waited for it.
        now = time.monotonic()
        if now - self._exchanged_s >= LEARNER_EXCHANGE_PERIOD_S:
            self._exchanged_s = now
            self.processor.exchange_with_learner()

    def _calibrate_and_publish(self, data, calibrate, publisher, topic):
        self._receive_times[topic] = self._now_s()
        out = calibrate(self.processor, data)
        if out is not None:
            publisher.publish(out)

    def _drain_input(self, subscription, calibrate, publisher, topic):
        # The executor pays a wait and a coroutine per callback, several times the cost of
        # calibrating: when messages have queued up behind a stall, take them here, in
        # order, and the node catches up instead of falling further behind.
        for _ in range(MAX_MESSAGES_PER_CALLBACK - 1):
            with subscription.handle:
                taken = subscription.handle.take_message(subscription.msg_type, True)
            if taken is None:
                return
            self._calibrate_and_publish(taken[0], calibrate, publisher, topic)

    def _on_diagnostics_timer(self):
        now = self.get_clock().now()
        now_s = now.nanoseconds * 1e-9
        for topic, received in self._receive_times.items():
            self._receive_times[topic] = silence_start(received, now_s)
        # As CDR bytes, like replay: building ~100 KeyValue messages and converting them in
        # rclpy took a millisecond of the message thread every second.
        self._diagnostics_publisher.publish(diagnostics_cdr(
            now.nanoseconds, self.processor.diagnostic_statuses(now_s, self._receive_times)))
        result = self.processor.maybe_save(now_s)
        if result is not None:
            (self.get_logger().info if result[0] else self.get_logger().error)(result[1])
        if self.processor.markers_enabled:
            self._markers_publisher.publish(
                calibration_markers(self.processor, self.processor.imu_frame_id or 'imu_link',
                                    now.nanoseconds))

    # ----------------------------------------------------------------- services

    def _on_save(self, request, response):
        # The node has one thread: a learner the machine starves must not hold every
        # message back for LEARNER_SYNC_TIMEOUT_S. What it has not learned yet reaches the
        # file with the next accepted fit's save.
        learned_all = self.processor.flush(timeout_s=SAVE_SYNC_TIMEOUT_S)
        response.success, response.message = self.processor.save()
        if response.success and not learned_all:
            response.message += (f' (the learner did not answer within '
                                 f'{SAVE_SYNC_TIMEOUT_S:g} s: samples of the last moment are '
                                 'not in it yet)')
        return response

    def _on_reset(self, request, response):
        response.message = self.processor.reset()
        response.success = True
        return response

    def _on_freeze(self, request, response):
        response.message = self.processor.freeze(request.data)
        response.success = True
        return response

    def destroy_node(self):
        """Save what is calibrated, stop learning, save again if that added a fit, destroy."""
        processor = getattr(self, 'processor', None)
        if processor is not None:
            # Saved first: stopping a learner the machine starves can outlast a launcher's
            # patience (ros2 launch kills 10 s after Ctrl-C), and the file must not wait.
            applied = processor.estimates()
            ok, message = processor.save()
            processor.close()
            if any(estimate is not applied[sensor]
                   for sensor, estimate in processor.estimates().items()):
                ok, message = processor.save()
            if self.context.ok():
                (self.get_logger().info if ok else self.get_logger().warning)(
                    f'at shutdown: {message}')
            else:
                # After Ctrl-C the context is gone and /rosout with it: say it plainly.
                print(f'[calibration_node] at shutdown: {message}', file=sys.stderr)
        return super().destroy_node()


def nest_parameters(flat):
    """Return ``{'a.b': v}`` parameter names as nested dicts ``{'a': {'b': v}}``."""
    nested = {}
    for name, value in flat.items():
        if name in ('use_sim_time', 'start_type_description_service'):
            continue
        node = nested
        parts = name.split('.')
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = value
    return nested


def node_level_defaults(defaults=None):
    """Return ``{name: default}`` of the node's own parameters (NODE_PARAMETERS)."""
    defaults = defaults or default_parameters()
    return {'calibration_file': defaults['calibration_file'],
            'save_min_interval_s': defaults['save_min_interval_s'],
            'stale_timeout_s': defaults['stale_timeout_s'],
            'diagnostics_period_s': 1.0,
            'markers.enabled': False,
            'learner_priority': defaults['learner_priority'],
            'input_queue_depth': DEFAULT_INPUT_QUEUE_DEPTH}


def node_level_problem(name, value):
    """
    Return why the node would refuse ``value`` for its own parameter ``name``, or ''.

    The type of its default (a whole number where a real one is expected, as ROS takes it)
    and its declared range: what `replay --params` checks of the settings it does not use.
    """
    defaults = dict(node_level_defaults(), use_sim_time=False)
    try:
        value = typed_parameter(name, value, defaults[name])
    except ProcessorConfigError as error:
        return str(error)
    limits = NODE_PARAMETERS.get(name, (None, None))[1]
    if limits is not None and not (isinstance(value, (int, float))
                                   and limits[0] <= value <= limits[1]):
        return f'{name} must be within {limits[0]:g}..{limits[1]:g}, not {value!r}'
    return ''


def _descriptor(description, value, limits, read_only=False):
    descriptor = ParameterDescriptor(description=description, read_only=read_only)
    if limits is None or isinstance(value, (bool, str)):
        return descriptor
    low, high = limits
    if isinstance(value, int):
        descriptor.integer_range = [IntegerRange(from_value=int(low), to_value=int(high))]
    else:
        descriptor.floating_point_range = [FloatingPointRange(from_value=float(low),
                                                              to_value=float(high))]
    return descriptor


def main(args=None):
    """Run the calibration node until shutdown."""
    if printed_help(CalibrationNode, args):
        return 0
    rclpy.init(args=args)
    node = None
    try:
        node = CalibrationNode()
        # What was built so far (rclpy, numpy, scipy, the node) lives as long as the node:
        # frozen, a full collection scans only what came later. Unfrozen, one ran about
        # every 20 s at 1 kHz and took 38 ms, with every message waiting for it.
        gc.collect()
        gc.freeze()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RuntimeError:
        # A message taken while Ctrl-C shuts the context down fails inside rclpy; that is
        # the shutdown, not an error. Anything while the context is still up is.
        if rclpy.ok():
            raise
    except (ProcessorConfigError, InvalidParameterTypeException,
            InvalidParameterValueException) as error:
        # Unusable parameters at start: one line that names them, not a traceback.
        print(f'[calibration_node] refusing to start: {error}', file=sys.stderr)
        return 1
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
