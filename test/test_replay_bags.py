"""
Replay: the node's code over bags, deterministic, every storage format, broken bags, CLI.

Synthetic bags are written from the known-truth stream of test_node_stream.py; every bag
found in bags/ is replayed too (none there: those tests skip).
"""
import math
from pathlib import Path

from calib3d_ros.__main__ import main as cli_main
from calib3d_ros.commands.evaluate import evaluate_bag
from calib3d_ros.navigation.evaluation import EvaluationError
from calib3d_ros.ros.bag_replay import (
    parse_parameters_file, replay_bag, ReplayError, VARIANTS)
from calib3d_ros.ros.conversions import stamp_to_nanoseconds
from calib3d_ros.storage.bags import BagWriter, read_bag, type_name, TYPESTORE
import numpy as np
import pytest
from rclpy.serialization import serialize_message
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.rosbag2 import StoragePlugin, Writer as Ros2Writer
from sensor_msgs.msg import Imu
from test_node_stream import default_truth, direction_error_deg, make_stream, messages

BAGS_DIR = Path(__file__).resolve().parents[1] / 'bags'
TOPICS = {'imu': '/imu/data_raw', 'mag': '/imu/mag'}
# Parameters that converge on a one-minute synthetic stream (see test_node_dds.py).
FAST_PARAMS = {'accel': {'window_size': 400, 'refit_period_s': 2.0, 'min_samples': 15,
                         'static_window_s': 0.1},
               'mag': {'window_size': 400, 'refit_period_s': 2.0}}


def _stream_items(seed=31, duration_s=60.0, namespace=''):
    stream = make_stream(default_truth(), duration_s=duration_s, imu_rate=100.0,
                         mag_rate=20.0, seed=seed, hold_s=1.5, turn_s=0.5)
    items = [(namespace + TOPICS[kind], msg) for kind, msg in messages(stream)]
    return stream, items


def write_mcap(path, items):
    """Write ``(topic, msg)`` items, logged at their header stamps, into an mcap bag."""
    with BagWriter(path) as writer:
        for topic, msg in items:
            writer.write(topic, msg, stamp_to_nanoseconds(msg.header.stamp))
    return path


def write_sqlite3(path, items):
    """Write the items into a sqlite3 rosbag2 bag."""
    writer = Ros2Writer(path, version=8, storage_plugin=StoragePlugin.SQLITE3)
    writer.open()
    connections = {}
    for topic, msg in items:
        if topic not in connections:
            connections[topic] = writer.add_connection(topic, type_name(msg),
                                                       typestore=TYPESTORE)
        writer.write(connections[topic], stamp_to_nanoseconds(msg.header.stamp),
                     serialize_message(msg))
    writer.close()
    return path


def write_ros1(path, items):
    """Write the items into a ROS 1 bag (CDR converted to ROS 1 serialization)."""
    writer = Ros1Writer(path)
    writer.open()
    connections = {}
    for topic, msg in items:
        msgtype = type_name(msg)
        if topic not in connections:
            connections[topic] = writer.add_connection(topic, msgtype, typestore=TYPESTORE)
        writer.write(connections[topic], stamp_to_nanoseconds(msg.header.stamp),
                     TYPESTORE.cdr_to_ros1(serialize_message(msg), msgtype))
    writer.close()
    return path


@pytest.fixture(scope='module')
def synthetic_bag(tmp_path_factory):
    """Return ``(stream, path)`` of a one-minute 100 Hz mcap bag with known truth."""
    stream, items = _stream_items()
    path = tmp_path_factory.mktemp('bags') / 'synthetic'
    return stream, write_mcap(path, items)


def _bag_records(path):
    return [(m.topic, m.log_time_ns, m.msg) for m in read_bag(path)]


def _mag_array(msgs):
    return np.array([[m.magnetic_field.x, m.magnetic_field.y, m.magnetic_field.z]
                     for m in msgs])


def test_replay_calibrates_and_writes_every_topic(synthetic_bag, tmp_path):
    stream, path = synthetic_bag
    result = replay_bag(path, tmp_path / 'out', params=FAST_PARAMS)
    assert result.complete and result.counts['imu_in'] == len(stream.imu_t)
    assert result.counts['imu_out'] == len(stream.imu_t)
    assert result.states['mag'] == 'converged' and result.states['accel'] == 'converged'
    tail = slice(-100, None)
    error = direction_error_deg(_mag_array(result.mag[tail]), stream.mag_true[tail])
    assert np.median(error) < 1.0
    records = _bag_records(tmp_path / 'out')
    topics = {topic for topic, _, _ in records}
    assert topics == {'/imu/data_calibrated', '/imu/mag_calibrated', '/diagnostics'}
    diagnostics_times = [t for topic, t, _ in records if topic == '/diagnostics']
    # One per second of bag time plus a final one at the end.
    assert len(diagnostics_times) == int(result.bag_duration_s) + 1
    imu_stamps = [stamp_to_nanoseconds(m.header.stamp) for m in result.imu]
    assert imu_stamps == [int(round(t * 1e9)) for t in stream.imu_t]


def test_replay_twice_gives_identical_bytes(tmp_path):
    # Twenty seconds hold several accepted refits, which is what could differ.
    path = write_mcap(tmp_path / 'in', _stream_items(seed=38, duration_s=20.0)[1])
    # Same bag name in two folders: the name is written into the mcap's metadata.
    outputs = [tmp_path / 'first' / 'out', tmp_path / 'second' / 'out']
    for output in outputs:
        output.parent.mkdir()
        assert replay_bag(path, output, params=FAST_PARAMS, keep_messages=False).complete
    assert _bag_records(outputs[0]) == _bag_records(outputs[1])
    assert (outputs[0] / 'out.mcap').read_bytes() == (outputs[1] / 'out.mcap').read_bytes()


def test_kept_messages_do_not_change_the_bytes(tmp_path):
    # keep_messages builds DiagnosticArray objects, without it the statuses go straight to
    # CDR: both must write the same bag. Bad values make the statuses report skips.
    _, items = _stream_items(seed=40, duration_s=20.0)
    for index in range(0, len(items), 97):
        topic, msg = items[index]
        if topic == TOPICS['imu']:
            msg.linear_acceleration.x = math.nan
    path = write_mcap(tmp_path / 'in', items)
    outputs = [tmp_path / 'kept' / 'out', tmp_path / 'dropped' / 'out']
    for output, keep in zip(outputs, (True, False)):
        output.parent.mkdir()
        result = replay_bag(path, output, params=FAST_PARAMS, keep_messages=keep)
        assert result.complete and result.counts['skipped']['accel']['nonfinite'] > 0
    assert len(result.diagnostics) == 0 and result.counts['diagnostics_out'] >= 20
    assert (outputs[0] / 'out.mcap').read_bytes() == (outputs[1] / 'out.mcap').read_bytes()


@pytest.mark.parametrize('writer', [write_sqlite3, write_ros1])
def test_sqlite3_and_ros1_bags_give_the_same_output_as_mcap(tmp_path, writer):
    _, items = _stream_items(seed=32, duration_s=12.0)
    reference = replay_bag(write_mcap(tmp_path / 'mcap', items), params=FAST_PARAMS)
    name = 'input.bag' if writer is write_ros1 else 'sqlite'
    other = replay_bag(writer(tmp_path / name, items), params=FAST_PARAMS)
    assert other.complete and len(other.imu) == len(reference.imu) > 0
    assert [serialize_message(m) for m in other.imu] == \
        [serialize_message(m) for m in reference.imu]
    assert [serialize_message(m) for m in other.mag] == \
        [serialize_message(m) for m in reference.mag]


def _with_temperatures(items):
    """Return the items with a board temperature beside the IMU once a second."""
    from sensor_msgs.msg import Temperature
    out = []
    for topic, msg in items:
        out.append((topic, msg))
        if topic == TOPICS['imu'] and msg.header.stamp.nanosec < 10_000_000:
            out.append(('/imu/temperature', Temperature(
                header=msg.header, temperature=25.0 + 0.01 * msg.header.stamp.sec)))
    return out


@pytest.mark.parametrize('writer', [write_sqlite3, write_ros1])
def test_board_temperatures_reach_the_gyro_from_every_bag_format(tmp_path, writer):
    # Found in review (session 21): a ROS 1 bag's converted records were memoryviews,
    # which rclpy's deserializer refuses: every temperature was counted bad and left out.
    _, items = _stream_items(seed=36, duration_s=8.0)
    items = _with_temperatures(items)
    reference = replay_bag(write_mcap(tmp_path / 'mcap', items), params=FAST_PARAMS)
    name = 'input.bag' if writer is write_ros1 else 'sqlite'
    other = replay_bag(writer(tmp_path / name, items), params=FAST_PARAMS)

    def temperatures_used(result):
        gyro = [s for array in result.diagnostics for s in array.status
                if s.name == 'calib3d: gyro'][-1]
        return {kv.key: kv.value for kv in gyro.values}['temperatures_used']

    assert temperatures_used(reference) == temperatures_used(other) == '8'
    assert [serialize_message(m) for m in other.imu] == \
        [serialize_message(m) for m in reference.imu]


def test_a_log_time_far_off_gives_a_few_statuses_not_one_a_second(tmp_path):
    # Found in review (session 21): every second of a gap was filled with a status, so
    # one message logged 1e5 s late wrote 100,005 of them (343 MB).
    _, items = _stream_items(seed=37, duration_s=3.0)
    path = tmp_path / 'far'
    with BagWriter(path) as writer:
        for index, (topic, msg) in enumerate(items):
            late = 100_000 * 10 ** 9 if index == len(items) - 1 else 0
            writer.write(topic, msg, stamp_to_nanoseconds(msg.header.stamp) + late)
    result = replay_bag(path, tmp_path / 'out', keep_messages=False)
    assert result.counts['diagnostics_out'] <= 3 + 10 + 2


def test_two_boards_in_one_bag_are_not_mixed(tmp_path):
    # Found in review (session 21): the IMU came from /a and the magnetometer from /b,
    # alphabetically, and nothing was said.
    _, b_items = _stream_items(seed=38, duration_s=3.0, namespace='/b')
    _, a_items = _stream_items(seed=39, duration_s=3.0, namespace='/a')
    items = b_items + [(topic, msg) for topic, msg in a_items if topic.endswith('data_raw')]
    path = write_mcap(tmp_path / 'two', sorted(
        items, key=lambda item: stamp_to_nanoseconds(item[1].header.stamp)))
    result = replay_bag(path, keep_messages=False)
    # /b has both: the board; /a's IMU alone is named, not mixed in.
    assert result.topics == {'imu': '/b/imu/data_raw', 'mag': '/b/imu/mag'}
    assert any('/a/imu/data_raw' in w and '--namespace' in w for w in result.warnings)
    chosen = replay_bag(path, keep_messages=False, namespace='/a')
    assert chosen.topics == {'imu': '/a/imu/data_raw', 'mag': None}
    with pytest.raises(ReplayError, match='no imu/data_raw or imu/mag in namespace /c/'):
        replay_bag(path, keep_messages=False, namespace='c')
    # One board whose magnetometer sits at the root is still one board.
    _, items = _stream_items(seed=40, duration_s=2.0)
    split = [('/robot' + topic if topic.endswith('data_raw') else topic, msg)
             for topic, msg in items]
    result = replay_bag(write_mcap(tmp_path / 'split', split), keep_messages=False)
    assert result.topics == {'imu': '/robot/imu/data_raw', 'mag': '/imu/mag'}
    assert not result.warnings


def test_params_files_layer_and_a_section_of_another_namespace_is_left_out(
        tmp_path, capsys):
    # Found in review (session 21): a second --params replaced the first (the launch file
    # layers calibration.yaml, the board's file and the placement's), and a section for
    # /hip/calibration_node applied to a /wrist board.
    from calib3d_ros.__main__ import main
    _, items = _stream_items(seed=41, duration_s=2.0, namespace='/wrist')
    bag = write_mcap(tmp_path / 'wrist', items)
    base, board = tmp_path / 'base.yaml', tmp_path / 'board.yaml'
    base.write_text('/**:\n  ros__parameters:\n    mag: {min_samples: 60, window_size: 800}\n')
    board.write_text('/wrist/calibration_node:\n  ros__parameters:\n    mag:\n'
                     '      min_samples: 70\n/hip/calibration_node:\n  ros__parameters:\n'
                     '    mag:\n      min_samples: 90\n')
    assert main(['replay', str(bag), '--output', str(tmp_path / 'out'), '--params', str(base),
                 '--params', str(board)]) == 0
    captured = capsys.readouterr()
    assert '/70 samples' in captured.out and '/90 samples' not in captured.out
    assert '/hip/calibration_node: not the namespace of the replayed board (/wrist/)' \
        in captured.err
    params = parse_parameters_file(board, namespace='/wrist/')
    assert params == {'mag': {'min_samples': 70}}


def test_namespaced_topics_keep_their_namespace(tmp_path):
    _, items = _stream_items(seed=33, duration_s=3.0, namespace='/wrist')
    result = replay_bag(write_mcap(tmp_path / 'in', items), tmp_path / 'out')
    assert result.topics == {'imu': '/wrist/imu/data_raw', 'mag': '/wrist/imu/mag'}
    topics = {topic for topic, _, _ in _bag_records(tmp_path / 'out')}
    assert '/wrist/imu/data_calibrated' in topics and '/wrist/imu/mag_calibrated' in topics


def test_truncated_bag_is_processed_up_to_the_break(tmp_path):
    _, items = _stream_items(seed=34, duration_s=20.0)
    path = write_mcap(tmp_path / 'in', items)
    mcap = sorted(path.glob('*.mcap'))[0]
    data = mcap.read_bytes()
    mcap.write_bytes(data[:len(data) // 2])
    try:
        result = replay_bag(path, tmp_path / 'out')
    except ReplayError as error:
        # The summary section is gone too: refusing with a reason is also acceptable.
        assert str(error)
        return
    assert not result.complete and 'cannot read further' in result.error
    assert 0 < result.counts['imu_in'] < sum(1 for t, _ in items if t == TOPICS['imu'])
    assert sum(1 for topic, _, _ in _bag_records(tmp_path / 'out')
               if topic == '/imu/data_calibrated') == result.counts['imu_out']


def test_bag_with_bad_values_never_gives_nan(tmp_path):
    stream, items = _stream_items(seed=35, duration_s=5.0)
    for index in range(0, len(items), 7):
        topic, msg = items[index]
        if topic == TOPICS['imu']:
            msg.linear_acceleration.y = math.nan if index % 2 else math.inf
        else:
            msg.magnetic_field.x = math.nan
    result = replay_bag(write_mcap(tmp_path / 'in', items))
    values = [v for m in result.imu for v in (m.linear_acceleration.x, m.linear_acceleration.y,
                                              m.linear_acceleration.z, m.angular_velocity.x)]
    values += [v for m in result.mag for v in (m.magnetic_field.x, m.magnetic_field.z)]
    assert values and all(math.isfinite(v) for v in values)
    skipped = result.counts['skipped']
    assert skipped['accel']['nonfinite'] + skipped['mag']['nonfinite'] == \
        len(range(0, len(items), 7))


def test_variants_raw_and_one_off(synthetic_bag):
    stream, path = synthetic_bag
    raw = replay_bag(path, variant='raw')
    assert np.allclose(_mag_array(raw.mag), stream.mag_raw)
    one_off = replay_bag(path, params=FAST_PARAMS, variant='one-off', one_off_duration_s=30.0)
    assert one_off.states['mag'] == 'frozen'
    frozen_from = next(i for i, t in enumerate(stream.mag_t) if t - stream.mag_t[0] >= 30.5)
    tail = _mag_array(one_off.mag[frozen_from:])
    assert np.allclose(tail, one_off.estimates['mag'].apply(stream.mag_raw[frozen_from:]))
    with pytest.raises(ReplayError, match='variant'):
        replay_bag(path, variant='sometimes')
    assert set(VARIANTS) == {'continuous', 'one-off', 'raw'}
    assert not one_off.warnings
    # Longer than the bag: never frozen, and said so (a 1e300 s one raised OverflowError).
    for duration in (1e300, 1e4):
        never = replay_bag(path, params=FAST_PARAMS, variant='one-off',
                           one_off_duration_s=duration, keep_messages=False)
        assert never.states['mag'] != 'frozen'
        assert any('never frozen' in warning for warning in never.warnings), never.warnings


def test_an_interrupted_replay_leaves_no_output_bag(tmp_path, synthetic_bag, monkeypatch,
                                                    capsys):
    # Ctrl-C part-way left a complete-looking bag of part of the input (its metadata, a
    # last /diagnostics), which a rerun then refused as existing; exit 130 said nothing.
    from calib3d_ros.ros import bag_replay
    _, path = synthetic_bag
    calibrate, calls = bag_replay.calibrate_imu_cdr, []

    def interrupted_after_500(processor, data):
        calls.append(None)
        if len(calls) == 500:
            raise KeyboardInterrupt
        return calibrate(processor, data)
    monkeypatch.setattr(bag_replay, 'calibrate_imu_cdr', interrupted_after_500)
    output = tmp_path / 'out'
    assert cli_main(['replay', str(path), '--output', str(output)]) == 130
    assert capsys.readouterr().err.strip() == 'replay: interrupted'
    assert not output.exists()
    monkeypatch.setattr(bag_replay, 'calibrate_imu_cdr', calibrate)
    assert cli_main(['replay', str(path), '--output', str(output)]) == 0
    assert (output / 'metadata.yaml').is_file()


def test_replay_dead_reckons_with_the_packages_dead_reckoning_settings(
        tmp_path, synthetic_bag, capsys):
    # replay --dead-reckoning used the built-in defaults (a declination of 0) where
    # evaluate, the node and the launch file take config/dead_reckoning.yaml (3 deg).
    from calib3d_ros.commands.evaluate import default_dead_reckoning_params
    _, path = synthetic_bag
    settings = default_dead_reckoning_params()
    assert settings['declination'] != 0.0
    expected = replay_bag(path, None, dead_reckoning=True, keep_messages=False,
                          dead_reckoning_params=settings).track
    assert cli_main(['replay', str(path), '--output', str(tmp_path / 'odom'),
                     '--dead-reckoning']) == 0
    poses = [item.msg.pose.pose for item in read_bag(tmp_path / 'odom')
             if item.topic == '/odom']
    assert len(poses) == len(expected) > 0
    last = poses[-1].orientation
    # (t, x, y, z, qx, qy, qz, qw): the same heading, declination included.
    assert [last.x, last.y, last.z, last.w] == list(expected[-1][4:8])
    assert cli_main(['replay', str(path), '--output', str(tmp_path / 'no'),
                     '--dead-reckoning-params', 'x.yaml']) == 2
    assert 'applies only with --dead-reckoning' in capsys.readouterr().err


def test_a_jump_back_of_the_stamps_that_restarts_the_dead_reckoning_is_warned_of(tmp_path):
    # evaluate gave 43 % for a walk of 1.7 % without a word: a 5 s jump back of the header
    # stamps started the dead reckoning again at the origin.
    from calib3d_ros.ros.conversions import seconds_to_stamp, stamp_to_seconds
    _, items = _stream_items(duration_s=12.0)
    middle = len(items) // 2
    for _, msg in items[middle:]:
        msg.header.stamp = seconds_to_stamp(stamp_to_seconds(msg.header.stamp) - 5.0)
    path = tmp_path / 'jump'
    with BagWriter(path) as writer:
        for k, (topic, msg) in enumerate(items):
            writer.write(topic, msg, 1_000_000_000 + k * 1_000_000)
    result = replay_bag(path, None, dead_reckoning=True, keep_messages=False)
    assert [w for w in result.warnings if w.startswith('dead reckoning: the IMU stamps went '
                                                       'back by more than 1 s 1 time: ')]
    assert not [w for w in replay_bag(path, None, keep_messages=False).warnings
                if w.startswith('dead reckoning')]
    # evaluate passes it on, once for its four variants.
    report = evaluate_bag(path, closed_loop=True, jobs=1, one_off_duration_s=4.0)
    assert len([w for w in report.warnings if w.startswith('dead reckoning: ')]) == 1


def test_a_replay_whose_disk_fills_up_says_so_in_one_line_and_leaves_no_bag(
        tmp_path, synthetic_bag, monkeypatch, capsys):
    # Found in review (session 25): a full disk (or a file size limit) gave two tracebacks
    # and left the partial bag, which a rerun refused as existing.
    from rosbags.rosbag2 import Writer
    _, path = synthetic_bag
    write, calls = Writer.write, []

    def full_after_300(self, *args):
        calls.append(None)
        if len(calls) > 300:
            raise OSError(28, 'No space left on device')
        return write(self, *args)
    monkeypatch.setattr(Writer, 'write', full_after_300)
    output = tmp_path / 'out'
    assert cli_main(['replay', str(path), '--output', str(output)]) == 1
    err = capsys.readouterr().err
    assert 'Traceback' not in err and err.strip().splitlines() == [
        f'replay: {output}: cannot write: [Errno 28] No space left on device']
    assert not output.exists()


def test_replay_refuses_what_it_cannot_start(tmp_path, synthetic_bag):
    with pytest.raises(ReplayError, match='no such bag'):
        replay_bag(tmp_path / 'absent')
    (tmp_path / 'junk').mkdir()
    (tmp_path / 'junk' / 'x.mcap').write_bytes(b'\x00garbage')
    with pytest.raises(ReplayError):
        replay_bag(tmp_path / 'junk')
    _, path = synthetic_bag
    with pytest.raises(ReplayError, match='exists already'):
        replay_bag(path, output_bag=path)
    with pytest.raises(ReplayError, match='window_size'):
        replay_bag(path, params={'mag': {'window_size': 1}})
    # A window of 1e11 samples asked numpy for 2 TiB mid-replay.
    with pytest.raises(ReplayError, match=r'window_size must be within 10\.\.1000000'):
        replay_bag(path, tmp_path / 'huge', params={'mag': {'window_size': 10 ** 11}})
    assert not (tmp_path / 'huge').exists()
    # A dotted name at the top of the nested dict was dropped without a word, its default
    # left in force.
    with pytest.raises(ReplayError, match=r"'gyro.bias_drift_per_s' is not a calibration_node "
                                          r"parameter; nest it: \{'gyro'"):
        replay_bag(path, params={'gyro.bias_drift_per_s': 5e-5})
    with pytest.raises(ReplayError, match="'no_such' is not a calibration_node parameter$"):
        replay_bag(path, params={'no_such': 1})
    # A NaN freeze time raised out of the replay and left a half-written output bag.
    for duration in (math.nan, math.inf, -1.0, '60'):
        with pytest.raises(ReplayError, match='one_off_duration_s must be finite and >= 0'):
            replay_bag(path, tmp_path / 'frozen', variant='one-off',
                       one_off_duration_s=duration)
        assert not (tmp_path / 'frozen').exists()


def test_parameters_file_both_forms(tmp_path):
    path = tmp_path / 'params.yaml'
    path.write_text('/**:\n  ros__parameters:\n    mag:\n      window_size: 300\n'
                    '    stale_timeout_s: 3.0\n'
                    'board/calibration_node:\n  ros__parameters:\n'
                    '    accel.known_field: 9.81\n'
                    'dead_reckoning_node:\n  ros__parameters:\n    mode: foot\n')
    assert parse_parameters_file(path) == {
        'mag': {'window_size': 300}, 'stale_timeout_s': 3.0, 'accel': {'known_field': 9.81}}
    path.write_text('/**: [1, 2]\n')
    with pytest.raises(ReplayError, match='ros__parameters'):
        parse_parameters_file(path)
    path.write_text('{{{')
    with pytest.raises(ReplayError, match='YAML'):
        parse_parameters_file(path)


def test_command_line_replay(synthetic_bag, tmp_path, capsys):
    _, path = synthetic_bag
    params = tmp_path / 'params.yaml'
    params.write_text('/**:\n  ros__parameters:\n    mag:\n      window_size: 400\n'
                      '      refit_period_s: 2.0\n')
    code = cli_main(['replay', str(path), '--output', str(tmp_path / 'out'),
                     '--params', str(params)])
    out = capsys.readouterr().out
    assert code == 0, out
    assert 'x real time' in out and 'mag: converged' in out
    assert (tmp_path / 'out' / 'metadata.yaml').exists()
    code = cli_main(['replay', str(tmp_path / 'absent'), '--output', str(tmp_path / 'o2')])
    assert code == 1 and 'no such bag' in capsys.readouterr().err


def test_dead_reckoning_writes_odom_and_its_status(tmp_path):
    from calib3d_ros.ros.dead_reckoning_processor import DIAGNOSTIC_NAME

    path = write_mcap(tmp_path / 'in', _stream_items(seed=39, duration_s=8.0)[1])
    result = replay_bag(path, tmp_path / 'out', dead_reckoning=True)
    assert result.counts['odom_out'] > 0
    records = _bag_records(tmp_path / 'out')
    assert '/odom' in {topic for topic, _, _ in records}
    # The status goes into the same /diagnostics arrays as the calibrators', once a second;
    # written straight to CDR or built as messages, they are the same.
    diagnostics = [msg for topic, _, msg in records if topic == '/diagnostics']
    status = next(s for s in diagnostics[-1].status if s.name == DIAGNOSTIC_NAME)
    assert {v.key: v.value for v in status.values}['mode'] == 'pdr'
    kept = replay_bag(path, tmp_path / 'kept', dead_reckoning=True, keep_messages=True)
    assert DIAGNOSTIC_NAME in {s.name for s in kept.diagnostics[-1].status}
    # The track (what evaluate reads) is the odometry's own stamps and poses.
    assert kept.odom and kept.track == [
        (o.header.stamp.sec + o.header.stamp.nanosec * 1e-9, o.pose.pose.position.x,
         o.pose.pose.position.y, o.pose.pose.position.z, o.pose.pose.orientation.x,
         o.pose.pose.orientation.y, o.pose.pose.orientation.z, o.pose.pose.orientation.w)
        for o in kept.odom]
    lean = replay_bag(path, dead_reckoning=True, keep_messages=False, keep_diagnostics=True)
    assert lean.track == kept.track and not lean.odom and not lean.imu
    assert len(lean.diagnostics) == len(kept.diagnostics)
    assert [msg for topic, _, msg in _bag_records(tmp_path / 'kept')
            if topic == '/diagnostics'] == diagnostics


def _bags_in_repository():
    if not BAGS_DIR.is_dir():
        return []
    return sorted(p for p in BAGS_DIR.iterdir()
                  if (p / 'metadata.yaml').is_file() or p.suffix == '.bag')


@pytest.mark.parametrize('bag', _bags_in_repository() or [None],
                         ids=lambda p: p.name if p else 'no-bags')
def test_every_repository_bag_replays(bag, tmp_path):
    if bag is None:
        pytest.skip('bags/ holds no bag yet')
    from calib3d_ros.commands.replay import format_summary
    from calib3d_ros.ros.bag_replay import _raw_records
    result = replay_bag(bag, tmp_path / 'out', keep_messages=False)
    assert result.complete, result.error
    assert result.counts['imu_in'] + result.counts['mag_in'] > 0
    # Read the written floats straight from the CDR: every output value must be finite,
    # but for the z of a planar compass.
    written = {'imu': 0, 'mag': 0, 'diagnostics': 0}
    topics = ['/imu/data_calibrated', '/imu/mag_calibrated', '/diagnostics']
    for topic, _, data in _raw_records(tmp_path / 'out', topics):
        if topic == '/diagnostics':
            written['diagnostics'] += 1
            continue
        kind = 'imu' if topic == topics[0] else 'mag'
        count = 37 if kind == 'imu' else 12
        values = np.frombuffer(bytes(data[-8 * count:]), dtype='<f8')
        if kind == 'mag':
            values = np.delete(values, 2) if math.isnan(values[2]) else values
        assert np.all(np.isfinite(values)), f'{topic}: non-finite output'
        written[kind] += 1
    assert written['imu'] == result.counts['imu_out']
    assert written['mag'] == result.counts['mag_out']
    assert written['diagnostics'] == result.counts['diagnostics_out'] > 0
    summary = format_summary(result)
    assert 'real time' in summary
    # Each sensor's state comes with why (its last /diagnostics message).
    assert set(result.status_messages) == {'accel', 'gyro', 'mag'}
    assert all(f'    {message}' in summary for message in result.status_messages.values())


def test_fast_path_gives_the_bytes_of_the_message_path():
    from calib3d_ros.ros.cdr_messages import (
        calibrate_imu_cdr, calibrate_mag_cdr, deterministic_cdr)
    from calib3d_ros.ros.calibration_processor import CalibrationProcessor
    from test_node_stream import imu_message, mag_message
    stream, items = _stream_items(seed=37, duration_s=20.0)
    extra = [imu_message(2000.0, [math.nan, 0.0, 9.8], [0.0, 0.0, 0.0], 'a_longer_frame'),
             mag_message(2000.0, [1e-5, 2e-5, math.nan], 'x')]
    with_orientation = imu_message(2001.0, [0.1, 0.2, 9.7], [0.0, 0.0, 0.0])
    with_orientation.orientation.w, with_orientation.orientation.x = 0.6, 0.8
    with_orientation.orientation_covariance[0] = 0.01
    by_message = CalibrationProcessor({'calibration_file': '', **FAST_PARAMS})
    by_bytes = CalibrationProcessor({'calibration_file': '', **FAST_PARAMS})
    for msg in [m for _, m in items] + extra + [with_orientation]:
        data = serialize_message(msg)
        if isinstance(msg, Imu):
            expected, got = by_message.on_imu(msg), calibrate_imu_cdr(by_bytes, data)
        else:
            expected, got = by_message.on_mag(msg), calibrate_mag_cdr(by_bytes, data)
        assert (got is None) == (expected is None)
        if expected is not None:
            assert got == deterministic_cdr(expected)
    assert by_bytes.estimates()['mag'].model != 'identity'


def test_deterministic_cdr_round_trips_and_zeroes_padding():
    from calib3d_ros.ros.cdr_messages import deterministic_cdr
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import MagneticField
    _, items = _stream_items(seed=36, duration_s=0.2)
    for _, msg in items:
        data = deterministic_cdr(msg)
        assert deserialize_message(data, type(msg)) == msg
        assert isinstance(msg, (Imu, MagneticField))
        frame_end = 16 + len(msg.header.frame_id) + 1
        aligned = 4 + -(-(frame_end - 4) // 8) * 8
        assert data[frame_end:aligned] == bytes(aligned - frame_end)
    from diagnostic_msgs.msg import KeyValue
    array = DiagnosticArray(status=[DiagnosticStatus(
        level=DiagnosticStatus.WARN, name='calib3d: mag', message='disturbed: 71 \u00b5T',
        hardware_id='/wrist', values=[KeyValue(key='state', value='disturbed')] * 3)] * 3)
    array.header.stamp.sec, array.header.stamp.nanosec = 12, 345
    data = deterministic_cdr(array)
    assert deserialize_message(data, DiagnosticArray) == array
    assert data == bytes(TYPESTORE.serialize_cdr(TYPESTORE.deserialize_cdr(
        bytes(serialize_message(array)), 'diagnostic_msgs/msg/DiagnosticArray'),
        'diagnostic_msgs/msg/DiagnosticArray'))


def test_command_line_refuses_bad_parameters_and_existing_output(synthetic_bag, tmp_path,
                                                                 capsys):
    _, path = synthetic_bag
    params = tmp_path / 'params.yaml'
    params.write_text('/**:\n  ros__parameters:\n    mag:\n      window_size: 3\n')
    assert cli_main(['replay', str(path), '--output', str(tmp_path / 'o1'),
                     '--params', str(params)]) == 1
    error = capsys.readouterr().err.strip()
    assert error.startswith('replay: parameters:') and 'window_size' in error
    assert '\n' not in error
    assert cli_main(['replay', str(path), '--output', str(path)]) == 1
    assert 'is the input itself' in capsys.readouterr().err
    (tmp_path / 'taken').mkdir()
    assert cli_main(['replay', str(path), '--output', str(tmp_path / 'taken')]) == 1
    assert 'exists already' in capsys.readouterr().err
    assert cli_main(['replay', str(path), '--output', str(tmp_path / 'o2'),
                     '--params', str(tmp_path / 'absent.yaml')]) == 1
    assert 'cannot read' in capsys.readouterr().err


def _vectors(msg, field):
    vector = getattr(msg, field)
    return np.array([vector.x, vector.y, vector.z])


def test_the_calibrated_gyro_covariance_covers_its_error_on_the_hip_walk():
    # The calibration's part of the published rate covariance (output less input) against
    # the error of the calibrated rate from the true body rate (the simulator's calibration,
    # misalignment included, at the end temperature), over the last 30 s of the walk. Bias
    # and noise alone gave 5.4 / 3.5 / 7.5 times the 1-sigma (RMS): a turning hip's rate
    # times the scale and couplings nobody estimated. Now 0.74 / 0.57 / 0.80.
    from calib3d_ros.commands.demo import _parse_truth
    bag = BAGS_DIR / 'hip_walk_loop'
    if not (bag / 'metadata.yaml').is_file():
        pytest.skip('bags/hip_walk_loop is not there')
    result = replay_bag(bag, None, keep_messages=True)
    truth, raw = None, {}
    for item in read_bag(bag, topics=['/imu/data_raw', '/ground_truth/calibration']):
        if item.topic == '/ground_truth/calibration':
            truth = _parse_truth(item.msg.data)['gyro']
            continue
        raw[stamp_to_nanoseconds(item.msg.header.stamp)] = (
            _vectors(item.msg, 'angular_velocity'),
            np.diag(np.reshape(item.msg.angular_velocity_covariance, (3, 3))))
    end = stamp_to_nanoseconds(result.imu[-1].header.stamp)
    offset = np.asarray(truth.extra['offset_end'])
    scale_squared = np.diag(result.estimates['gyro'].matrix) ** 2
    scores = []
    for msg in result.imu:
        stamp = stamp_to_nanoseconds(msg.header.stamp)
        if stamp < end - 30_000_000_000:
            continue
        rate, raw_variance = raw[stamp]
        error = _vectors(msg, 'angular_velocity') - truth.matrix @ (rate - offset)
        # The input's noise comes out through the applied scale (0.976 on z since session
        # 22, against the truth's 0.975; 1.0 before): what is left is the calibration's.
        variance = np.diag(np.reshape(msg.angular_velocity_covariance, (3, 3))) \
            - scale_squared * raw_variance
        scores.append(error / np.sqrt(variance))
    rms = np.sqrt(np.mean(np.square(scores), axis=0))
    assert len(scores) > 2000
    assert np.all(rms < 1.5) and np.all(rms > 0.3), rms


def test_the_x_io_magnetometer_repeats_are_no_new_samples():
    # The recording's magnetometer repeats four of every five of its 100 Hz messages bit
    # for bit (a sensor slower than its topic). Its noise measured over every message came
    # out 0.09 uT, a third of its distinct readings' 0.29-0.32: the held ones have no
    # noise of their own. A held reading is published as ever and learnt from once.
    bag = BAGS_DIR / 'real_xio_fusion_sensor_data'
    if not (bag / 'metadata.yaml').is_file():
        pytest.skip('bags/real_xio_fusion_sensor_data is not there')
    fields = np.array([_vectors(item.msg, 'magnetic_field')
                       for item in read_bag(bag, topics=['/imu/mag'])])
    held = np.all(fields[1:] == fields[:-1], axis=1)
    assert held.mean() > 0.75
    distinct = fields[np.r_[True, ~held]]
    third = np.diff(distinct, n=3, axis=0)
    blocks = [float(np.mean(np.var(third[start:start + 50], axis=0))) / 20.0
              for start in range(0, len(third) - 50, 50)]
    quiet = math.sqrt(float(np.percentile(blocks, 10)))
    result = replay_bag(bag, None, keep_messages=False, keep_diagnostics=True)
    assert result.counts['mag_out'] == len(fields)
    noise = result.published_noise['mag']
    assert 0.9 * quiet < noise < 1.3 * quiet, (noise, quiet)
    mag_status = {item.key: item.value for status in result.diagnostics[-1].status
                  if status.name == 'calib3d: mag' for item in status.values}
    assert int(mag_status['samples_held']) == int(held.sum())


def test_the_x_io_recording_publishes_its_measured_gyro_noise():
    # Its driver gave no covariance (all zeros, unknown): the published gyro covariance
    # held the calibration's part alone. Now the noise the node measured goes in, set here
    # against the recording's own quietest 1 s windows (a handheld board: its motion's
    # tremor is in most of them).
    bag = BAGS_DIR / 'real_xio_fusion_sensor_data'
    if not (bag / 'metadata.yaml').is_file():
        pytest.skip('bags/real_xio_fusion_sensor_data is not there')
    rates = []
    for item in read_bag(bag, topics=['/imu/data_raw']):
        assert not any(item.msg.angular_velocity_covariance)
        rates.append(_vectors(item.msg, 'angular_velocity'))
    rates = np.array(rates)
    scatter = sorted(float(np.max(rates[start:start + 100].std(axis=0)))
                     for start in range(0, len(rates) - 100, 50))
    quietest = float(np.median(scatter[:5]))
    result = replay_bag(bag, None, keep_messages=True)
    # The stream's own figure (noise_floor.py), and the rests' the calibration keeps.
    noise = result.published_noise['gyro']
    assert 0.8 * quietest < noise < 1.25 * quietest, (noise, quietest)
    rests = result.estimates['gyro'].extra['noise_stddev']
    assert 0.8 * quietest < rests < 1.25 * quietest, (rests, quietest)
    calibrated = [msg for msg in result.imu if stamp_to_nanoseconds(msg.header.stamp)
                  >= stamp_to_nanoseconds(result.imu[-1].header.stamp) - 30_000_000_000]
    variances = np.array([np.diag(np.reshape(msg.angular_velocity_covariance, (3, 3)))
                          for msg in calibrated])
    assert np.all(variances >= 0.99 * noise ** 2)
    gyro_status = [status for status in result.diagnostics[-1].status
                   if status.name == 'calib3d: gyro'][0]
    text = {item.key: item.value for item in gyro_status.values}['input_covariance']
    assert text.startswith('unknown (all zeros): the measured noise, 1-sigma 0.00')


def test_messages_the_bag_lists_but_cannot_give_are_reported(tmp_path):
    # A damaged chunk in the middle of an mcap file is skipped by the reader without an
    # error; the bag's own counts still list its messages. Here the counts are raised.
    _, items = _stream_items(duration_s=5.0)
    path = write_mcap(tmp_path / 'bag', items)
    metadata = path / 'metadata.yaml'
    text = metadata.read_text()
    listed = sum(1 for topic, _ in items if topic == '/imu/data_raw')
    assert f'message_count: {listed}' in text
    metadata.write_text(text.replace(f'message_count: {listed}',
                                     f'message_count: {listed + 7}'))
    result = replay_bag(path, tmp_path / 'out', keep_messages=False)
    assert not result.complete
    assert f'read only {listed} of the {listed + 7} on /imu/data_raw' in result.error
    with pytest.raises(EvaluationError, match='damaged: read only .* no position error'):
        evaluate_bag(path, closed_loop=True, jobs=1)
    # The command says so and exits 1; what could be read is in the output bag.
    assert cli_main(['replay', str(path), '--output', str(tmp_path / 'out2')]) == 1
    assert next(read_bag(tmp_path / 'out2', topics=['/imu/data_calibrated']), None) is not None


def test_a_raw_topic_of_another_type_is_named_not_replayed(tmp_path, capsys):
    from std_msgs.msg import String
    _, items = _stream_items(duration_s=3.0)
    path = tmp_path / 'bag'
    with BagWriter(path) as writer:
        for topic, msg in items:
            stamp = stamp_to_nanoseconds(msg.header.stamp)
            if topic == '/imu/data_raw':
                writer.write(topic, String(data='not an Imu'), stamp)
                # Only a name's last two parts make a raw topic: this one is no board's.
                writer.write('/status/myimu/data_raw', String(data='a log line'), stamp)
            else:
                writer.write(topic, msg, stamp)
    result = replay_bag(path, None, keep_messages=False)
    warning = '/imu/data_raw is std_msgs/msg/String, not sensor_msgs/msg/Imu: not replayed'
    assert result.warnings == [warning] and result.counts['imu_in'] == 0
    assert cli_main(['replay', str(path), '--output', str(tmp_path / 'out')]) == 0
    assert f'replay: warning: {warning}' in capsys.readouterr().err


def test_a_bag_without_messages_says_so(tmp_path):
    path = tmp_path / 'empty'
    writer = Ros2Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    writer.add_connection('/imu/data_raw', 'sensor_msgs/msg/Imu', typestore=TYPESTORE)
    writer.close()
    result = replay_bag(path, None, keep_messages=False)
    assert result.complete and result.warnings == ['no messages on /imu/data_raw']


def test_a_bag_whose_magnetometer_topic_is_empty_or_missing_says_so(tmp_path):
    # It said only 'mag: collecting: 0% coverage, 0/50 samples, move the sensor', and
    # evaluate gave a heading relative to the start without a word.
    items = [item for item in _stream_items(duration_s=6.0)[1] if item[0] == '/imu/data_raw']
    missing = tmp_path / 'imu_only'
    write_mcap(missing, items)
    expected = 'no messages on /imu/mag: the magnetometer is neither calibrated nor used'
    assert replay_bag(missing, None, keep_messages=False).warnings == [expected]
    empty = tmp_path / 'empty_mag'
    writer = Ros2Writer(empty, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    imu = writer.add_connection('/imu/data_raw', 'sensor_msgs/msg/Imu', typestore=TYPESTORE)
    writer.add_connection('/imu/mag', 'sensor_msgs/msg/MagneticField', typestore=TYPESTORE)
    for _, msg in items:
        writer.write(imu, stamp_to_nanoseconds(msg.header.stamp), serialize_message(msg))
    writer.close()
    assert replay_bag(empty, None, keep_messages=False).warnings == [expected]


def test_a_topic_of_two_publishers_counts_both(tmp_path):
    # A ROS 1 bag keeps a connection per publisher: the topic's count was one of them, so a
    # count compared with what was read could not find messages missing.
    from calib3d_ros.storage.bags import list_topics
    stream = make_stream(default_truth(), duration_s=2.0, seed=5)
    mags = [msg for kind, msg in messages(stream) if kind == 'mag']
    writer = Ros1Writer(tmp_path / 'two.bag')
    writer.open()
    publishers = [writer.add_connection('/imu/mag', 'sensor_msgs/msg/MagneticField',
                                        typestore=TYPESTORE, callerid=name)
                  for name in ('/first', '/second')]
    for index, msg in enumerate(mags):
        writer.write(publishers[index % 2], stamp_to_nanoseconds(msg.header.stamp),
                     TYPESTORE.cdr_to_ros1(serialize_message(msg),
                                           'sensor_msgs/msg/MagneticField'))
    writer.close()
    assert list_topics(tmp_path / 'two.bag')['/imu/mag'] == (
        'sensor_msgs/msg/MagneticField', len(mags))
