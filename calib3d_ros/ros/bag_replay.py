"""
Replay a bag through the calibration node's own code path, offline and deterministic.

``replay_bag`` reads the raw IMU and magnetometer topics of a rosbag2 (sqlite3 or mcap) or
ROS 1 bag, runs CalibrationProcessor on every message as fast as the CPU allows, and
optionally writes an mcap bag with the calibrated topics, ``/diagnostics`` once per second
of bag time and, with dead reckoning, ``/odom``, all with the input stamps. Time inside the
replay is the bag's: receive times are the recorded log times, never the wall clock, so the
same bag always gives the same bytes.
"""
from dataclasses import dataclass, field as dataclass_field
import time

from calib3d_ros.ros.calibration_processor import CalibrationProcessor
from calib3d_ros.ros.conversions import nanoseconds_to_stamp
from calib3d_ros.storage.bags import BagError, BagWriter, list_topics, read_bag
import yaml

VARIANTS = ('continuous', 'one-off', 'raw')
IMU_TYPE = 'sensor_msgs/msg/Imu'
MAG_TYPE = 'sensor_msgs/msg/MagneticField'
RAW_IMU_SUFFIX = 'imu/data_raw'
RAW_MAG_SUFFIX = 'imu/mag'
DIAGNOSTICS_PERIOD_NS = 1_000_000_000
# Top-level node parameters the processor understands (the rest belongs to other nodes).
CALIBRATION_KEYS = ('accel', 'gyro', 'mag', 'calibration_file', 'save_min_interval_s',
                    'stale_timeout_s', 'markers')
# In a replay the queued samples are learned in batches of this many messages: the
# calibration applied lags by at most this many samples, and the replay runs faster.
REPLAY_LEARN_BATCH = 16


class ReplayError(Exception):
    """A replay that cannot start (no such bag, no raw topics, bad parameters)."""


@dataclass
class ReplayResult:
    """What a replay produced and how fast."""

    input_bag: str
    output_bag: str = None
    variant: str = 'continuous'
    imu: list = dataclass_field(default_factory=list)
    mag: list = dataclass_field(default_factory=list)
    odom: list = dataclass_field(default_factory=list)
    diagnostics: list = dataclass_field(default_factory=list)
    estimates: dict = dataclass_field(default_factory=dict)
    states: dict = dataclass_field(default_factory=dict)
    counts: dict = dataclass_field(default_factory=dict)
    topics: dict = dataclass_field(default_factory=dict)
    bag_duration_s: float = 0.0
    wall_time_s: float = 0.0
    error: str = ''

    @property
    def speed_factor(self):
        """Return bag duration / wall time (how many times faster than real time)."""
        return self.bag_duration_s / self.wall_time_s if self.wall_time_s > 0.0 else 0.0

    @property
    def complete(self):
        """Return True when the whole bag was processed."""
        return not self.error


def parse_parameters_file(path):
    """
    Return the calibration node's parameters of a ROS parameter YAML as a nested dict.

    Sections ``/**`` and any node name ending in ``calibration_node`` are merged (in file
    order); ``a.b: 1`` and nested ``a: {b: 1}`` forms are both accepted. Raise ReplayError
    with the reason on a file that cannot be used.
    """
    try:
        with open(path, encoding='utf-8') as stream:
            document = yaml.safe_load(stream)
    except OSError as error:
        raise ReplayError(f'{path}: cannot read: {error}') from None
    except yaml.YAMLError as error:
        raise ReplayError(f'{path}: not valid YAML: {" ".join(str(error).split())}') from None
    if not isinstance(document, dict):
        raise ReplayError(f'{path}: expected a mapping of node names to ros__parameters')
    flat = {}
    for node_name, section in document.items():
        name = str(node_name)
        if name != '/**' and not name.rstrip('/').endswith('calibration_node'):
            continue
        if not isinstance(section, dict) or not isinstance(section.get('ros__parameters'),
                                                           dict):
            raise ReplayError(f'{path}: {name} has no ros__parameters mapping')
        flat.update(_flatten(section['ros__parameters']))
    nested = {}
    for name, value in flat.items():
        parts = name.split('.')
        if parts[0] not in CALIBRATION_KEYS:
            continue
        node = nested
        for part in parts[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ReplayError(f'{path}: {name} mixes a value and a group')
        node[parts[-1]] = value
    return nested


def _flatten(mapping, prefix=''):
    flat = {}
    for key, value in mapping.items():
        name = f'{prefix}{key}'
        if isinstance(value, dict):
            flat.update(_flatten(value, name + '.'))
        else:
            flat[name] = value
    return flat


def find_raw_topics(path):
    """Return ``(imu_topic, mag_topic)`` of a bag (either may be None if absent)."""
    topics = list_topics(path)
    return (_pick(topics, RAW_IMU_SUFFIX, IMU_TYPE), _pick(topics, RAW_MAG_SUFFIX, MAG_TYPE))


def _pick(topics, suffix, msgtype):
    exact = '/' + suffix
    if exact in topics and topics[exact][0] == msgtype:
        return exact
    candidates = sorted(t for t, (kind, _) in topics.items()
                        if kind == msgtype and t.endswith(suffix))
    return candidates[0] if candidates else None


def replay_bag(input_bag, output_bag=None, params=None, dead_reckoning=False,
               variant='continuous', one_off_duration_s=60.0, keep_messages=True,
               dead_reckoning_params=None, initial_calibration=None):
    """
    Run the calibration over a bag and return a ReplayResult.

    ``params`` is the node's nested parameter dict (``parse_parameters_file``). The replay
    never writes the calibration file; ``initial_calibration`` ({sensor: estimate}) starts
    from a known calibration instead of identity. ``variant``: 'continuous' adapts all the
    time, 'one-off' adapts for the first ``one_off_duration_s`` of bag time then freezes,
    'raw' applies no calibration (input screened for bad values, then passed through).
    A bag that breaks part-way is processed up to the break: ``result.error`` says why.
    Raise ReplayError when the replay cannot start.
    """
    if variant not in VARIANTS:
        raise ReplayError(f'variant must be one of {VARIANTS}, not {variant!r}')
    try:
        imu_topic, mag_topic = find_raw_topics(input_bag)
    except BagError as error:
        raise ReplayError(str(error)) from None
    if imu_topic is None and mag_topic is None:
        raise ReplayError(f'{input_bag}: no {RAW_IMU_SUFFIX} (Imu) or {RAW_MAG_SUFFIX} '
                          '(MagneticField) topic')
    processor_params = {k: v for k, v in (params or {}).items() if k in CALIBRATION_KEYS}
    processor_params['calibration_file'] = ''
    if variant == 'raw':
        for sensor in ('accel', 'gyro', 'mag'):
            processor_params[sensor] = dict(processor_params.get(sensor) or {}, enabled=False)
    try:
        processor = CalibrationProcessor(processor_params, background=False,
                                         learn_batch=REPLAY_LEARN_BATCH)
    except ValueError as error:
        raise ReplayError(f'parameters: {error}') from None
    if initial_calibration:
        processor.load(initial_calibration)
    navigator = _make_dead_reckoning(dead_reckoning_params) if dead_reckoning else None
    result = ReplayResult(input_bag=str(input_bag),
                          output_bag=str(output_bag) if output_bag else None,
                          variant=variant,
                          topics={'imu': imu_topic, 'mag': mag_topic})
    counts = dict.fromkeys(('imu_in', 'mag_in', 'imu_out', 'mag_out', 'odom_out',
                            'diagnostics_out'), 0)
    prefix = {'imu': _namespace(imu_topic, RAW_IMU_SUFFIX),
              'mag': _namespace(mag_topic, RAW_MAG_SUFFIX)}
    out_topics = {'imu': prefix['imu'] + 'imu/data_calibrated',
                  'mag': prefix['mag'] + 'imu/mag_calibrated',
                  'odom': (prefix['imu'] or '/') + 'odom'}
    try:
        writer = BagWriter(output_bag).__enter__() if output_bag else None
    except BagError as error:
        raise ReplayError(str(error)) from None
    except OSError as error:
        raise ReplayError(f'{output_bag}: cannot write: {error}') from None
    started = time.perf_counter()
    receive_times = {'imu': None, 'mag': None}
    first_ns = last_ns = next_diagnostics_ns = None
    frozen_at_ns = None

    def emit(topic, msg, log_time_ns):
        if writer is not None:
            writer.write(topic, msg, log_time_ns)

    def emit_diagnostics(log_time_ns):
        array = processor.diagnostics(log_time_ns * 1e-9, receive_times,
                                      stamp=nanoseconds_to_stamp(log_time_ns))
        counts['diagnostics_out'] += 1
        if keep_messages:
            result.diagnostics.append(array)
        emit('/diagnostics', array, log_time_ns)

    topics = [t for t in (imu_topic, mag_topic) if t]
    try:
        for item in read_bag(input_bag, topics=topics):
            log_ns = item.log_time_ns
            if first_ns is None:
                first_ns = log_ns
                next_diagnostics_ns = log_ns + DIAGNOSTICS_PERIOD_NS
                if variant == 'one-off':
                    frozen_at_ns = first_ns + int(one_off_duration_s * 1e9)
            last_ns = max(last_ns or log_ns, log_ns)
            while log_ns >= next_diagnostics_ns:
                emit_diagnostics(next_diagnostics_ns)
                next_diagnostics_ns += DIAGNOSTICS_PERIOD_NS
            if frozen_at_ns is not None and log_ns >= frozen_at_ns and not processor.frozen:
                processor.flush()
                processor.freeze(True)
            if item.topic == imu_topic:
                counts['imu_in'] += 1
                receive_times['imu'] = log_ns * 1e-9
                out = processor.on_imu(item.msg)
                if out is None:
                    continue
                counts['imu_out'] += 1
                if keep_messages:
                    result.imu.append(out)
                emit(out_topics['imu'], out, log_ns)
                if navigator is not None:
                    odom = navigator.on_imu(out)
                    if odom is not None:
                        counts['odom_out'] += 1
                        if keep_messages:
                            result.odom.append(odom)
                        emit(out_topics['odom'], odom, log_ns)
            else:
                counts['mag_in'] += 1
                receive_times['mag'] = log_ns * 1e-9
                out = processor.on_mag(item.msg)
                if out is None:
                    continue
                counts['mag_out'] += 1
                if keep_messages:
                    result.mag.append(out)
                emit(out_topics['mag'], out, log_ns)
                if navigator is not None:
                    navigator.on_mag(out)
    except BagError as error:
        result.error = str(error)
    finally:
        processor.close()
        if last_ns is not None:
            emit_diagnostics(last_ns)
        if writer is not None:
            writer.__exit__(None, None, None)
    result.wall_time_s = time.perf_counter() - started
    result.bag_duration_s = (last_ns - first_ns) * 1e-9 if first_ns is not None else 0.0
    result.estimates = processor.estimates()
    result.states = {sensor: channel.calibrator.state
                     for sensor, channel in processor.channels.items()}
    counts['skipped'] = {sensor: {k: v for k, v in channel.skipped.items() if v}
                         for sensor, channel in processor.channels.items()}
    result.counts = counts
    return result


def _namespace(topic, suffix):
    if topic is None:
        return '/'
    return topic[:-len(suffix)]


def _make_dead_reckoning(params):
    try:
        from calib3d_ros.ros.dead_reckoning_processor import DeadReckoningProcessor
    except ImportError as error:
        raise ReplayError(
            f'--dead-reckoning needs calib3d_ros.ros.dead_reckoning_processor: {error}') \
            from None
    return DeadReckoningProcessor(params)
