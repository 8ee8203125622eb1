"""
Replay a bag through the calibration node's own code path, offline and deterministic.

``replay_bag`` reads the raw IMU and magnetometer topics of a rosbag2 (sqlite3 or mcap) or
ROS 1 bag, runs CalibrationProcessor on every message as fast as the CPU allows, and
optionally writes an mcap bag with the calibrated topics, ``/diagnostics`` once per second
of bag time and, with dead reckoning, ``/odom`` and its status (in ``/diagnostics``), all
with the input stamps. Time inside the replay is the bag's: receive times are the recorded
log times, never the wall clock, so the same bag always gives the same bytes.

For speed the Imu and MagneticField messages stay CDR bytes (``cdr_messages``); a test
pins that this gives the bytes of the message path.
"""
from dataclasses import dataclass, field as dataclass_field
import difflib
import math
import shutil
import time

from calib3d_ros.protocols.sequence_counter import TIME_JUMP_BACK_S
from calib3d_ros.ros.calibration_processor import (
    CalibrationProcessor, default_parameters, inapplicable_setting_names, MEASURED_NOISE_KINDS,
    PROCESSOR_KEYS)
from calib3d_ros.ros.cdr_messages import (
    calibrate_imu_cdr, calibrate_mag_cdr, DeterministicBagWriter, diagnostics_cdr,
    DIAGNOSTICS_TYPE, IMU_TYPE, MAG_TYPE, ODOMETRY_TYPE)
from calib3d_ros.ros.conversions import (
    diagnostic_status_messages, nanoseconds_to_stamp, stamp_to_seconds)
from calib3d_ros.ros.parameter_names import nearest_name, unused_parameter_messages
from calib3d_ros.storage.bags import (
    BagError, BagWriteError, list_topics, open_bag_reader, reader_topics, TYPESTORE,
    unread_messages)
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import Imu, MagneticField, Temperature
import yaml

VARIANTS = ('continuous', 'one-off', 'raw')
# The start of a replay warning about the dead reckoning (evaluate passes these on).
DEAD_RECKONING_WARNING = 'dead reckoning: '
RAW_IMU_SUFFIX = 'imu/data_raw'
RAW_MAG_SUFFIX = 'imu/mag'
# The board temperature beside the IMU topic (the drivers publish it), for the gyro's bias.
TEMPERATURE_SUFFIX = 'imu/temperature'
TEMPERATURE_TYPE = 'sensor_msgs/msg/Temperature'
DIAGNOSTICS_PERIOD_NS = 1_000_000_000
# At most this many statuses fill one gap in the log times (more would show nothing new).
MAX_DIAGNOSTICS_PER_GAP = 10
# Top-level node parameters the replay's processor takes (the rest belongs to other nodes):
# the processor's own, less the learner process's scheduling (a replay learns inline) and
# the namespace the node fills in.
CALIBRATION_KEYS = tuple(key for key in PROCESSOR_KEYS
                         if key not in ('learner_priority', 'hardware_id'))
CALIBRATION_NODE = 'calibration_node'
# A section whose last name is this similar to calibration_node is taken for a typo of it,
# not for another node's section (dead_reckoning_node scores 0.51, calibration_nodee 0.97).
_SECTION_TYPO_RATIO = 0.8
# In a replay the queued samples are learned in batches of this many messages: the
# calibration applied lags by at most this many samples, and the replay runs faster.
REPLAY_LEARN_BATCH = 16
# A one-off learning time past any bag (a thousand years).
ONE_OFF_NEVER_S = 3.2e10


class ReplayError(Exception):
    """A replay that cannot start (no such bag, no raw topics, bad parameters)."""


class UnknownParameterError(ReplayError):
    """A parameter file naming a parameter (or node) that does not exist: a typo."""


@dataclass
class ReplayResult:
    """What a replay produced and how fast."""

    input_bag: str
    output_bag: str = None
    variant: str = 'continuous'
    imu: list = dataclass_field(default_factory=list)
    mag: list = dataclass_field(default_factory=list)
    odom: list = dataclass_field(default_factory=list)
    # (t, x, y, z, qx, qy, qz, qw) of every odometry output, kept messages or not.
    track: list = dataclass_field(default_factory=list)
    diagnostics: list = dataclass_field(default_factory=list)
    estimates: dict = dataclass_field(default_factory=dict)
    states: dict = dataclass_field(default_factory=dict)
    # {sensor: the message of its last /diagnostics status}: why the state is what it is.
    status_messages: dict = dataclass_field(default_factory=dict)
    # {sensor: the white noise (SI, per axis) the node measured and published in place of an
    # input covariance of all zeros or with a negative variance, or None}: sensors whose
    # last input gave none that could be used.
    published_noise: dict = dataclass_field(default_factory=dict)
    counts: dict = dataclass_field(default_factory=dict)
    topics: dict = dataclass_field(default_factory=dict)
    bag_duration_s: float = 0.0
    wall_time_s: float = 0.0
    error: str = ''
    # What the replay left out and why, one line each (a raw topic of another type).
    warnings: list = dataclass_field(default_factory=list)

    @property
    def speed_factor(self):
        """Return bag duration / wall time (how many times faster than real time)."""
        return self.bag_duration_s / self.wall_time_s if self.wall_time_s > 0.0 else 0.0

    @property
    def complete(self):
        """Return True when the whole bag was processed."""
        return not self.error


def parse_parameters_file(path, warnings=None, namespace=None):
    """
    Return the calibration node's parameters of a ROS parameter YAML as a nested dict.

    Sections ``/**`` and any node name ending in ``calibration_node`` are merged (in file
    order); ``a.b: 1`` and nested ``a: {b: 1}`` forms are both accepted. With ``namespace``
    (the replayed board's, '/wrist/') a section of another namespace
    (``/hip/calibration_node``) is left out, as the node in ``namespace`` would leave it,
    with a line in ``warnings``; ``/**``, ``/**/calibration_node`` and a name without a
    namespace apply everywhere. Raise ReplayError
    with the reason on a file that cannot be used, UnknownParameterError (naming the nearest
    valid name) on a parameter calibration_node does not have, on a section name that looks
    like a misspelt calibration_node, or when no section applies to calibration_node.
    A setting that sensor's calibrator does not read (``gyro.known_field``: earlier
    versions declared every setting for every sensor, so a parameter dump may hold it) is
    left out, with a line saying so appended to the list ``warnings`` when given.
    """
    document = _load_parameter_document(path)
    known = calibration_parameter_names()
    inapplicable = inapplicable_setting_names()
    flat = {}
    applied = []
    for node_name, section in document.items():
        name = str(node_name)
        if name != '/**' and not name.rstrip('/').endswith(CALIBRATION_NODE):
            _refuse_misspelt_section(path, name)
            continue
        if not isinstance(section, dict) or not isinstance(section.get('ros__parameters'),
                                                           dict):
            raise ReplayError(f'{path}: {name} has no ros__parameters mapping')
        section_namespace = name.rstrip('/')[:-len(CALIBRATION_NODE)] if name != '/**' else ''
        if (namespace is not None and section_namespace not in ('', '/')
                and '**' not in section_namespace and section_namespace != namespace):
            if warnings is not None:
                warnings.append(f'{path}: {name}: not the namespace of the replayed board '
                                f'({namespace}); not applied')
            continue
        section_flat = _flatten(section['ros__parameters'])
        for ignored in [key for key in section_flat if key in inapplicable]:
            del section_flat[ignored]
            if warnings is not None:
                warnings += [f'{path}: {name}: {line}' for line in unused_parameter_messages(
                    [ignored], known, CALIBRATION_NODE, inapplicable)]
        check_parameter_names(path, name, section_flat, known, CALIBRATION_NODE)
        flat.update(section_flat)
        applied.append(name)
    if not applied:
        sections = ', '.join(repr(str(name)) for name in document) or 'none'
        raise UnknownParameterError(
            f"{path}: no '/**' or '{CALIBRATION_NODE}' section (sections: {sections}); "
            'nothing in it applies to the calibration node')
    _check_node_level_values(flat, str(path))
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


def calibration_parameter_names():
    """Return every (dotted) parameter name calibration_node has, and ROS's use_sim_time."""
    # Imported here: the node module is only needed for its table of node-level names, and
    # the table keeps the replay and the node agreeing on what exists.
    from calib3d_ros.ros.calibration_node import NODE_PARAMETERS
    return set(_flatten(default_parameters())) | set(NODE_PARAMETERS) | {'use_sim_time'}


def check_parameter_names(path, section, flat, known, node):
    """
    Raise UnknownParameterError for the first name of ``flat`` that is not in ``known``.

    The message names the parameter, its section and file, and the nearest valid name: a
    typo silently ignored would leave the default in force without anybody noticing.
    """
    for name in flat:
        if name not in known:
            raise UnknownParameterError(
                f"{path}: {section}: '{name}' is not a {node} parameter; did you mean "
                f"'{nearest_name(name, known)}'?")


def _refuse_misspelt_section(path, name):
    namespace, _, last = name.rstrip('/').rpartition('/')
    if difflib.SequenceMatcher(None, last, CALIBRATION_NODE).ratio() >= _SECTION_TYPO_RATIO:
        suggestion = f'{namespace}/{CALIBRATION_NODE}' if namespace else CALIBRATION_NODE
        raise UnknownParameterError(
            f"{path}: section '{name}' is neither '/**' nor a {CALIBRATION_NODE}; did you "
            f"mean '{suggestion}'?")


def _load_parameter_document(path):
    try:
        with open(path, encoding='utf-8') as stream:
            document = yaml.safe_load(stream)
    except (OSError, UnicodeDecodeError) as error:
        raise ReplayError(f'{path}: cannot read: {error}') from None
    except yaml.YAMLError as error:
        raise ReplayError(f'{path}: not valid YAML: {" ".join(str(error).split())}') from None
    if not isinstance(document, dict):
        raise ReplayError(f'{path}: expected a mapping of node names to ros__parameters')
    return document


def _flatten(mapping, prefix=''):
    flat = {}
    for key, value in mapping.items():
        name = f'{prefix}{key}'
        if isinstance(value, dict):
            flat.update(_flatten(value, name + '.'))
        else:
            flat[name] = value
    return flat


def board_namespace(path, namespace=None):
    """
    Return the namespace ('/', '/wrist/') of the board a replay of ``path`` would take.

    None when the bag cannot be read: the replay itself then says why.
    """
    try:
        imu_topic, mag_topic = find_raw_topics(path, namespace)
    except (BagError, ReplayError):
        return None
    if imu_topic is not None:
        return _namespace(imu_topic, RAW_IMU_SUFFIX)
    return None if mag_topic is None else _namespace(mag_topic, RAW_MAG_SUFFIX)


def find_raw_topics(path, namespace=None):
    """Return ``(imu_topic, mag_topic)`` of a bag (either may be None if absent)."""
    return _raw_topics(list_topics(path), namespace)[:2]


def _raw_topics(topics, namespace=None):
    """
    Return ``(imu_topic, mag_topic, warnings)``: one board's raw topics of ``topics``.

    A bag of one board may have its IMU and its magnetometer in different namespaces; with
    more candidates both come from one namespace: ``namespace`` ('/wrist'), else the root,
    else the first (alphabetically) with both. The raw topics left out are named.
    """
    candidates = {kind: _candidates(topics, suffix, msgtype) for kind, suffix, msgtype in (
        ('imu', RAW_IMU_SUFFIX, IMU_TYPE), ('mag', RAW_MAG_SUFFIX, MAG_TYPE))}
    if namespace is not None:
        wanted = namespace_prefix(namespace)
        if not any(wanted in found for found in candidates.values()):
            spaces = sorted({ns for found in candidates.values() for ns in found})
            raise ReplayError(f'no {RAW_IMU_SUFFIX} or {RAW_MAG_SUFFIX} in namespace '
                              f'{wanted}; the bag has them in ' + (', '.join(spaces) or
                                                                   'no namespace'))
        chosen = {kind: found.get(wanted) for kind, found in candidates.items()}
    elif all(len(found) <= 1 for found in candidates.values()):
        chosen = {kind: next(iter(found.values()), None) for kind, found in candidates.items()}
    else:
        both = sorted(set(candidates['imu']) & set(candidates['mag']))
        spaces = sorted(set(candidates['imu']) | set(candidates['mag']))
        wanted = '/' if '/' in spaces else (both or spaces)[0]
        chosen = {kind: found.get(wanted) for kind, found in candidates.items()}
    left_out = sorted(topic for found in candidates.values() for topic in found.values()
                      if topic not in chosen.values())
    warnings = [f'raw topics of another board not replayed: {", ".join(left_out)} '
                '(choose one with --namespace)'] if left_out else []
    return chosen['imu'], chosen['mag'], warnings


def namespace_prefix(namespace):
    """Return a namespace as its topics' prefix: 'wrist' and '/wrist/' give '/wrist/', '' '/'."""
    inner = namespace.strip('/')
    return '/' + inner + '/' if inner else '/'


def _named_raw(topic, suffix):
    """Return True for ``<namespace>suffix`` ('/imu/mag', '/hip/imu/mag'; not '/myimu/mag')."""
    return topic == '/' + suffix or topic.endswith('/' + suffix)


def _candidates(topics, suffix, msgtype):
    """Return ``{namespace: topic}`` of the topics named ``<namespace>suffix`` of ``msgtype``."""
    found = {}
    for topic, (kind, _) in topics.items():
        if kind == msgtype and _named_raw(topic, suffix):
            found[_namespace(topic, suffix)] = topic
    return found


def _check_top_level_names(params):
    """Refuse a key of a nested parameter dict that calibration_node does not have."""
    if not params:
        # (The names come from the node module: 70 ms to import, for nothing to check.)
        return
    known = {name.split('.')[0] for name in calibration_parameter_names()}
    unknown = sorted(str(key) for key in params if key not in known)
    if not unknown:
        _check_node_level_values(_flatten(params))
        return
    name = unknown[0]
    head, _, rest = name.partition('.')
    hint = (f"; nest it: {{'{head}': {{'{rest}': ...}}}}" if rest and head in known
            else '')
    raise ReplayError(f'parameters: {name!r} is not a calibration_node parameter{hint}')


def _check_node_level_values(flat, source='parameters'):
    """
    Refuse what calibration_node would refuse of the settings the replay does not use.

    ``flat``: dotted names. The replay has no diagnostics period or input queue of its own,
    but a file it accepts should start the node: ``diagnostics_period_s: -1`` passed here
    and failed there.
    """
    from calib3d_ros.ros.calibration_node import node_level_problem
    for name in ('diagnostics_period_s', 'input_queue_depth', 'markers.enabled',
                 'use_sim_time'):
        if name in flat:
            problem = node_level_problem(name, flat[name])
            if problem:
                raise ReplayError(f'{source}: {problem}')


def replay_bag(input_bag, output_bag=None, params=None, dead_reckoning=False,
               variant='continuous', one_off_duration_s=60.0, keep_messages=True,
               dead_reckoning_params=None, initial_calibration=None, keep_diagnostics=None,
               namespace=None):
    """
    Run the calibration over a bag and return a ReplayResult.

    ``params`` is the node's nested parameter dict (``parse_parameters_file``). The replay
    never writes the calibration file; ``initial_calibration`` ({sensor: estimate}) starts
    from a known calibration instead of identity. ``variant``: 'continuous' adapts all the
    time, 'one-off' adapts for the first ``one_off_duration_s`` of bag time then freezes,
    'raw' applies no calibration (input screened for bad values, then passed through).
    ``keep_messages`` keeps every output as a message object in the result;
    ``keep_diagnostics`` (default: as ``keep_messages``) keeps only the DiagnosticArrays.
    ``result.track`` holds every odometry's stamp, position and orientation either way.
    A bag that breaks part-way is processed up to the break: ``result.error`` says why.
    ``namespace`` ('/wrist') picks one board of a bag that has several (see _raw_topics).
    Raise ReplayError when the replay cannot start.
    """
    if variant not in VARIANTS:
        raise ReplayError(f'variant must be one of {VARIANTS}, not {variant!r}')
    if not (isinstance(one_off_duration_s, (int, float)) and math.isfinite(one_off_duration_s)
            and one_off_duration_s >= 0.0):
        raise ReplayError(f'one_off_duration_s must be finite and >= 0, not '
                          f'{one_off_duration_s!r}')
    _check_top_level_names(params)
    try:
        # Opened once for the topics and the messages (an open parses the metadata and
        # the message definitions: 20-40 ms, a twentieth of a short bag's replay).
        reader = open_bag_reader(input_bag)
    except BagError as error:
        raise ReplayError(str(error)) from None
    try:
        return _replay_reader(reader, input_bag, output_bag, params, dead_reckoning, variant,
                              one_off_duration_s, keep_messages, dead_reckoning_params,
                              initial_calibration,
                              keep_messages if keep_diagnostics is None else keep_diagnostics,
                              namespace)
    finally:
        reader.close()


def _replay_reader(reader, input_bag, output_bag, params, dead_reckoning, variant,
                   one_off_duration_s, keep_messages, dead_reckoning_params,
                   initial_calibration, keep_diagnostics, namespace=None):
    """Do ``replay_bag`` on the bag's open AnyReader ``reader``."""
    topics = reader_topics(reader)
    imu_topic, mag_topic, topic_warnings = _raw_topics(topics, namespace)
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
                          topics={'imu': imu_topic, 'mag': mag_topic},
                          warnings=topic_warnings + _raw_topics_of_another_type(
                              topics, imu_topic, mag_topic))
    counts = dict.fromkeys(('imu_in', 'mag_in', 'imu_out', 'mag_out', 'odom_out',
                            'diagnostics_out'), 0)
    prefix = {'imu': _namespace(imu_topic, RAW_IMU_SUFFIX),
              'mag': _namespace(mag_topic, RAW_MAG_SUFFIX)}
    out_topics = {'imu': prefix['imu'] + 'imu/data_calibrated',
                  'mag': prefix['mag'] + 'imu/mag_calibrated',
                  'odom': (prefix['imu'] or '/') + 'odom'}
    try:
        writer = DeterministicBagWriter(output_bag).__enter__() if output_bag else None
    except BagError as error:
        raise ReplayError(str(error)) from None
    except OSError as error:
        raise ReplayError(f'{output_bag}: cannot write: {error}') from None
    started = time.perf_counter()
    receive_times = {'imu': None, 'mag': None}
    first_ns = last_ns = next_diagnostics_ns = None
    frozen_at_ns = None
    interrupted = False

    def emit(topic, msg, log_time_ns):
        if writer is not None:
            writer.write(topic, msg, log_time_ns)

    def navigation_statuses(log_time_ns):
        if navigator is None:
            return []
        received = receive_times['imu']
        return navigator.diagnostic_statuses(
            None if received is None else log_time_ns * 1e-9 - received)

    def emit_diagnostics(log_time_ns):
        counts['diagnostics_out'] += 1
        if keep_diagnostics:
            array = processor.diagnostics(log_time_ns * 1e-9, receive_times,
                                          stamp=nanoseconds_to_stamp(log_time_ns))
            array.status += diagnostic_status_messages(navigation_statuses(log_time_ns))
            result.diagnostics.append(array)
            emit('/diagnostics', array, log_time_ns)
        else:
            # Straight to CDR: a DiagnosticArray of ~100 KeyValue objects costs more to
            # build than to encode. (Built even without a writer: reporting resets the
            # counts of skipped samples the next status reports.)
            statuses = processor.diagnostic_statuses(log_time_ns * 1e-9, receive_times)
            statuses += navigation_statuses(log_time_ns)
            if writer is not None:
                writer.write_serialized('/diagnostics', DIAGNOSTICS_TYPE,
                                        diagnostics_cdr(log_time_ns, statuses), log_time_ns)

    def handle_imu(data, log_ns):
        counts['imu_in'] += 1
        receive_times['imu'] = log_ns * 1e-9
        out = calibrate_imu_cdr(processor, data)
        if out is None:
            return
        counts['imu_out'] += 1
        if writer is not None:
            writer.write_serialized(out_topics['imu'], IMU_TYPE, out, log_ns)
        if keep_messages:
            result.imu.append(deserialize_message(out, Imu))
        odom = navigator.on_imu_cdr(out) if navigator is not None else None
        if odom is not None:
            counts['odom_out'] += 1
            result.track.append((odom.t, *odom.floats[0:7].tolist()))
            if keep_messages:
                result.odom.append(deserialize_message(odom.cdr, Odometry))
            if writer is not None:
                writer.write_serialized(out_topics['odom'], ODOMETRY_TYPE, odom.cdr, log_ns)

    def handle_mag(data, log_ns):
        counts['mag_in'] += 1
        receive_times['mag'] = log_ns * 1e-9
        out = calibrate_mag_cdr(processor, data)
        if out is None:
            return
        counts['mag_out'] += 1
        if writer is not None:
            writer.write_serialized(out_topics['mag'], MAG_TYPE, out, log_ns)
        if keep_messages:
            result.mag.append(deserialize_message(out, MagneticField))
        if navigator is not None:
            navigator.on_mag_cdr(out)

    def handle_temperature(data, log_ns):
        try:
            message = deserialize_message(data, Temperature)
        except Exception:  # noqa: B902 - a damaged message is counted and left out
            processor.add_temperature(math.nan, math.nan)
            return
        processor.add_temperature(stamp_to_seconds(message.header.stamp),
                                  message.temperature)

    handlers = {imu_topic: handle_imu, mag_topic: handle_mag}
    temperature_topic = _namespace(imu_topic, RAW_IMU_SUFFIX) + TEMPERATURE_SUFFIX
    if imu_topic is not None and topics.get(temperature_topic, (None,))[0] == TEMPERATURE_TYPE:
        handlers[temperature_topic] = handle_temperature
    try:
        for topic, log_ns, data in _reader_records(reader, input_bag,
                                                   [t for t in handlers if t]):
            if first_ns is None:
                first_ns = log_ns
                next_diagnostics_ns = log_ns + DIAGNOSTICS_PERIOD_NS
                if variant == 'one-off':
                    # (Longer than any bag is never: 1e300 s overflowed the nanoseconds.)
                    frozen_at_ns = first_ns + int(min(one_off_duration_s, ONE_OFF_NEVER_S)
                                                  * 1e9)
            last_ns = log_ns if last_ns is None else max(last_ns, log_ns)
            backfilled = 0
            while log_ns >= next_diagnostics_ns:
                emit_diagnostics(next_diagnostics_ns)
                next_diagnostics_ns += DIAGNOSTICS_PERIOD_NS
                backfilled += 1
                if backfilled == MAX_DIAGNOSTICS_PER_GAP and log_ns >= next_diagnostics_ns:
                    # A silence of hours, or one message with a log time far off, is no
                    # status a second: after these (STALE by then) the next comes with
                    # the data again (one far-off message made 1.7e9 of them).
                    next_diagnostics_ns += DIAGNOSTICS_PERIOD_NS * (
                        (log_ns - next_diagnostics_ns) // DIAGNOSTICS_PERIOD_NS)
            if frozen_at_ns is not None and log_ns >= frozen_at_ns and not processor.frozen:
                processor.flush()
                processor.freeze(True)
            handlers[topic](data, log_ns)
    except BagError as error:
        result.error = str(error)
    except BagWriteError as error:
        interrupted = True
        raise ReplayError(str(error)) from None
    except BaseException:
        # Interrupted (Ctrl-C) or failed: closed as usual, it would be a complete-looking
        # bag of part of the input, its last diagnostics and all.
        interrupted = True
        raise
    else:
        read = {imu_topic: counts['imu_in'], mag_topic: counts['mag_in']}
        result.error = unread_messages(input_bag, topics, read)
        if not any(read.values()):
            result.warnings.append('no messages on ' + ' or '.join(t for t in read if t))
        else:
            # One sensor's topic empty or missing (it said 'collecting: 0% coverage, 0/50
            # samples, move the sensor', and evaluate gave a heading relative to the start,
            # without a word).
            board = (_namespace(imu_topic, RAW_IMU_SUFFIX) if imu_topic
                     else _namespace(mag_topic, RAW_MAG_SUFFIX))
            for topic, suffix, what in ((imu_topic, RAW_IMU_SUFFIX, 'IMU'),
                                        (mag_topic, RAW_MAG_SUFFIX, 'magnetometer')):
                name = topic or board + suffix
                said = any(warning.startswith(name + ' ') for warning in result.warnings)
                if not (topic and read[topic]) and not said:
                    result.warnings.append(f'no messages on {name}: the {what} is neither '
                                           'calibrated nor used')
        restarts = navigator.counts['imu_time_restarts'] if navigator is not None else 0
        if restarts:
            # (evaluate reported 43 % for a walk of 1.7 %: its track began again at the
            # origin after a 5 s jump back of the stamps.)
            result.warnings.append(
                f'{DEAD_RECKONING_WARNING}the IMU stamps went back by more than '
                f'{TIME_JUMP_BACK_S:g} s {restarts} time{"s" if restarts > 1 else ""}: it '
                'started again at the origin each time, so its track holds only the part '
                'after the last')
        if frozen_at_ns is not None and not processor.frozen and any(read.values()):
            result.warnings.append(
                f'one-off: the bag ends {(last_ns - first_ns) * 1e-9:.1f} s in, before the '
                f'{one_off_duration_s:g} s of learning: never frozen, so this one-off is the '
                'continuous calibration')
    finally:
        processor.close()
        if not interrupted and last_ns is not None:
            emit_diagnostics(last_ns)
        if writer is not None:
            close_error = None
            try:
                writer.__exit__(None, None, None)
            except BagWriteError as error:
                close_error = error  # (after a failed write the close fails too)
            if interrupted or close_error is not None:
                shutil.rmtree(output_bag, ignore_errors=True)
            if close_error is not None and not interrupted:
                raise ReplayError(str(close_error)) from None
    result.wall_time_s = time.perf_counter() - started
    result.bag_duration_s = (last_ns - first_ns) * 1e-9 if first_ns is not None else 0.0
    result.estimates = processor.estimates()
    result.states = {sensor: channel.calibrator.state
                     for sensor, channel in processor.channels.items()}
    # (The last diagnostics, emitted above, left each channel its status.)
    result.status_messages = {sensor: channel.status.message
                              for sensor, channel in processor.channels.items()
                              if channel.status is not None}
    result.published_noise = {sensor: channel.measured_noise()
                              for sensor, channel in processor.channels.items()
                              if channel.input_covariance in MEASURED_NOISE_KINDS}
    counts['skipped'] = {sensor: {k: v for k, v in channel.skipped.items() if v}
                         for sensor, channel in processor.channels.items()}
    result.counts = counts
    return result


def _raw_topics_of_another_type(topics, imu_topic, mag_topic):
    """Return a line for each raw-looking topic that is not replayed for its type."""
    lines = []
    for suffix, msgtype, taken in ((RAW_IMU_SUFFIX, IMU_TYPE, imu_topic),
                                   (RAW_MAG_SUFFIX, MAG_TYPE, mag_topic)):
        for topic, (kind, _) in sorted(topics.items()):
            if _named_raw(topic, suffix) and kind != msgtype and topic != taken:
                lines.append(f'{topic} is {kind}, not {msgtype}: not replayed')
    return lines


def _raw_records(path, topics):
    """Yield ``(topic, log_time_ns, cdr_bytes)`` of ``topics`` in time order (ROS 1 converted)."""
    reader = open_bag_reader(path)
    try:
        yield from _reader_records(reader, path, topics)
    finally:
        reader.close()


def _reader_records(reader, path, topics):
    """Yield ``_raw_records`` from an open AnyReader ``reader`` of the bag at ``path``."""
    connections = [c for c in reader.connections if c.topic in topics]
    is_ros1 = reader.is2 is False
    try:
        for connection, log_time_ns, rawdata in reader.messages(connections=connections):
            if is_ros1:
                # bytes, as the rosbag2 readers give: rclpy's deserializer takes no
                # memoryview (every board temperature of a ROS 1 bag was left out).
                rawdata = bytes(TYPESTORE.ros1_to_cdr(rawdata, connection.msgtype))
            yield connection.topic, int(log_time_ns), rawdata
    except Exception as error:  # noqa: B902 - any decoder failure means a damaged bag
        raise BagError(f'{path}: cannot read further: {error}') from None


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
