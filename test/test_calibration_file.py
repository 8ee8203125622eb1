"""Calibration file: round trip, every way a file can be wrong, and saves killed mid-way."""
import os
from pathlib import Path
import random
import signal
import subprocess
import sys
import textwrap
import time

from calib3d_ros.estimation.calibration_model import CalibrationEstimate
from calib3d_ros.storage.calibration_file import (
    CalibrationFileError, FILE_VERSION, load_calibration, read_metadata, save_calibration)
from hypothesis import given, HealthCheck, settings, strategies
import numpy as np
import pytest
import yaml

REPO_ROOT = Path(__file__).resolve().parents[1]


def _estimates(scale=1.0):
    accel = CalibrationEstimate(
        sensor='accel', model='full', offset=[0.1 * scale, -0.2, 0.05],
        matrix=[[1.01, 0.002, 0.0], [0.002, 0.99, 0.001], [0.0, 0.001, 1.02]],
        field=9.80665, rms_residual=0.01, samples_used=400,
        offset_stddev=[0.001, 0.001, 0.002], coverage=0.8)
    mag = CalibrationEstimate(
        sensor='mag', model='ellipse', offset=[2e-6 * scale, -1e-6],
        matrix=[[1.1, 0.05], [0.05, 0.95]], field=48e-6, rms_residual=1e-7,
        samples_used=300, offset_stddev=[1e-8, 1e-8], coverage=0.6)
    gyro = CalibrationEstimate(
        sensor='gyro', model='gyro', offset=[0.01, -0.02, 0.003], matrix=np.eye(3),
        field=0.0, samples_used=1000, offset_stddev=[1e-4, 1e-4, 1e-4], coverage=1.0)
    return {'accel': accel, 'gyro': gyro, 'mag': mag}


def _valid_document():
    document = {'version': FILE_VERSION, 'metadata': {'frame_id': 'imu_link'}}
    for sensor, estimate in _estimates().items():
        document[sensor] = estimate.to_dict()
    document['complete'] = True
    return document


def test_round_trip_keeps_every_field(tmp_path):
    path = tmp_path / 'sub' / 'calibration.yaml'
    save_calibration(path, _estimates(), metadata={'frame_id': 'imu_link', 'namespace': '/w'})
    loaded = load_calibration(path)
    assert sorted(loaded) == ['accel', 'gyro', 'mag']
    for sensor, original in _estimates().items():
        assert loaded[sensor].to_dict() == original.to_dict()
    metadata = read_metadata(path)
    assert metadata['frame_id'] == 'imu_link' and metadata['namespace'] == '/w'
    assert metadata['saved_at'].endswith('Z')
    assert not [p for p in path.parent.iterdir() if p.name.endswith('.tmp')]


def test_missing_file_is_a_clear_error(tmp_path):
    with pytest.raises(CalibrationFileError, match='no such file'):
        load_calibration(tmp_path / 'absent.yaml')


def _mutate(document, change):
    change(document)
    return document


def _set_offset_component(value):
    def change(document):
        document['accel']['offset'][1] = value
    return change


BAD_DOCUMENTS = {
    'empty': (None, 'empty'),
    'list': ([1, 2], 'mapping'),
    'no version': (_mutate(_valid_document(), lambda d: d.pop('version')), 'no version'),
    'wrong version': (_mutate(_valid_document(), lambda d: d.update(version=99)), 'version'),
    'version true': (_mutate(_valid_document(), lambda d: d.update(version=True)), 'version'),
    'not complete': (_mutate(_valid_document(), lambda d: d.pop('complete')), 'cut short'),
    'unknown key': (_mutate(_valid_document(), lambda d: d.update(magg={})), 'unknown key'),
    'nan offset': (_mutate(_valid_document(), _set_offset_component(float('nan'))), 'finite'),
    'inf offset': (_mutate(_valid_document(), _set_offset_component(float('inf'))), 'finite'),
    'text offset': (_mutate(_valid_document(), _set_offset_component('abc')), 'malformed'),
    'short offset': (_mutate(_valid_document(),
                             lambda d: d['accel'].update(offset=[1.0])), 'components'),
    'singular matrix': (_mutate(_valid_document(), lambda d: d['accel'].update(
        matrix=[[1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])), 'singular'),
    'matrix 2x3': (_mutate(_valid_document(), lambda d: d['accel'].update(
        matrix=[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])), 'matrix'),
    'sensor mismatch': (_mutate(_valid_document(),
                                lambda d: d['accel'].update(sensor='mag')), 'holds'),
    'rejected': (_mutate(_valid_document(),
                         lambda d: d['mag'].update(status='rejected')), 'rejected'),
    'nan residual': (_mutate(_valid_document(), lambda d: d['mag'].update(
        rms_residual=float('nan'))), 'rms_residual'),
    'nan stddev': (_mutate(_valid_document(), lambda d: d['gyro'].update(
        offset_stddev=[float('nan')] * 3)), 'offset_stddev'),
    'negative field': (_mutate(_valid_document(),
                               lambda d: d['accel'].update(field=-1.0)), 'field'),
    'missing matrix': (_mutate(_valid_document(), lambda d: d['accel'].pop('matrix')), 'lacks'),
    'block not mapping': (_mutate(_valid_document(), lambda d: d.update(mag=3)), 'mapping'),
    'metadata list': (_mutate(_valid_document(), lambda d: d.update(metadata=[1])), 'metadata'),
}


@pytest.mark.parametrize('name', sorted(BAD_DOCUMENTS))
def test_hand_edited_file_is_rejected_with_a_reason(tmp_path, name):
    document, reason = BAD_DOCUMENTS[name]
    path = tmp_path / 'calibration.yaml'
    path.write_text(yaml.safe_dump(document), encoding='utf-8')
    with pytest.raises(CalibrationFileError, match=reason) as error:
        load_calibration(path)
    assert '\n' not in str(error.value)


@pytest.mark.parametrize('content', [
    b'version: [1\n', b'\xff\xfe\x00garbage', b'!!python/object:os.system {}\n',
    b'a: &x [*x]\n'])
def test_garbage_and_unsafe_yaml_are_rejected(tmp_path, content):
    path = tmp_path / 'calibration.yaml'
    path.write_bytes(content)
    with pytest.raises(CalibrationFileError):
        load_calibration(path)


@pytest.mark.parametrize('field', ['offset', 'field', 'samples_used', 'coverage'])
def test_an_integer_too_large_for_a_float_is_rejected_with_a_reason(tmp_path, field):
    # YAML integers have no size limit; the float conversion overflows.
    document = _valid_document()
    document['accel'][field] = [10 ** 400, 0.0, 0.0] if field == 'offset' else 10 ** 400
    path = tmp_path / 'calibration.yaml'
    path.write_text(yaml.safe_dump(document), encoding='utf-8')
    with pytest.raises(CalibrationFileError, match='accel: malformed calibration'):
        load_calibration(path)


def test_deeply_nested_yaml_is_rejected_with_a_reason(tmp_path):
    # PyYAML composes nested collections recursively: a kilobyte of brackets overflowed it.
    path = tmp_path / 'calibration.yaml'
    path.write_text('version: 1\nmetadata: ' + '[' * 5000 + ']' * 5000 + '\n')
    with pytest.raises(CalibrationFileError, match='nested too deeply'):
        load_calibration(path)


def test_a_value_shared_by_two_keys_is_saved_so_that_it_loads(tmp_path):
    # PyYAML writes a shared list once, as an anchor and an alias, which the loader refuses:
    # the next start would have lost the calibration.
    path = tmp_path / 'calibration.yaml'
    shared = ['a', 'b']
    estimates = _estimates()
    estimates['accel'].extra = {'poorly_observed': shared, 'also': shared}
    save_calibration(path, estimates, {'x': shared, 'y': shared})
    assert '&' not in path.read_text()
    assert load_calibration(path)['accel'].extra['also'] == ['a', 'b']
    assert read_metadata(path)['y'] == ['a', 'b']


def test_numpy_scalars_and_paths_in_the_metadata_are_saved_as_plain_values(tmp_path):
    path = tmp_path / 'calibration.yaml'
    save_calibration(path, _estimates(), {'flag': np.bool_(True), 'name': np.str_('imu'),
                                          'count': np.int64(3), 'file': tmp_path / 'x'})
    metadata = read_metadata(path)
    assert (metadata['flag'], metadata['name'], metadata['count']) == (True, 'imu', 3)
    assert metadata['file'] == str(tmp_path / 'x')


def test_saving_something_yaml_cannot_hold_is_a_clear_error(tmp_path):
    path = tmp_path / 'calibration.yaml'
    save_calibration(path, _estimates())
    before = path.read_bytes()
    with pytest.raises(CalibrationFileError, match='cannot be written as YAML'):
        save_calibration(path, _estimates(), {'thing': object()})
    with pytest.raises(CalibrationFileError, match='magnetometer is no sensor'):
        save_calibration(path, {'magnetometer': _estimates()['mag']})
    assert path.read_bytes() == before


def test_file_cut_short_anywhere_is_rejected(tmp_path):
    path = tmp_path / 'calibration.yaml'
    save_calibration(path, _estimates())
    full = path.read_bytes()
    for cut in range(0, len(full) - 1, 7):
        path.write_bytes(full[:cut])
        with pytest.raises(CalibrationFileError):
            load_calibration(path)


def test_oversized_file_is_rejected(tmp_path):
    path = tmp_path / 'calibration.yaml'
    path.write_bytes(b'#' * 2_000_000)
    with pytest.raises(CalibrationFileError, match='too large'):
        load_calibration(path)


def test_a_device_or_a_pipe_is_refused_without_reading_it(tmp_path):
    # Found in review (session 21): calibration_file:=/dev/zero hung the node at start (a
    # device has no size to check), and a FIFO nobody writes would have too.
    fifo = tmp_path / 'fifo'
    os.mkfifo(fifo)
    for path in ('/dev/zero', fifo):
        with pytest.raises(CalibrationFileError, match='not a regular file'):
            load_calibration(path)


def test_save_refuses_an_unusable_estimate_and_keeps_the_old_file(tmp_path):
    path = tmp_path / 'calibration.yaml'
    save_calibration(path, _estimates())
    before = path.read_bytes()
    singular = CalibrationEstimate(sensor='accel', model='full', offset=np.zeros(3),
                                   matrix=np.zeros((3, 3)), field=9.8)
    with pytest.raises(CalibrationFileError, match='singular'):
        save_calibration(path, {'accel': singular})
    with pytest.raises(CalibrationFileError, match='holds'):
        save_calibration(path, {'mag': _estimates()['accel']})
    assert path.read_bytes() == before


def test_unwritable_directory_is_a_clear_error(tmp_path):
    blocker = tmp_path / 'file'
    blocker.write_text('x')
    with pytest.raises(CalibrationFileError, match='cannot write'):
        save_calibration(blocker / 'calibration.yaml', _estimates())


@settings(max_examples=150, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(strategies.binary(max_size=400) | strategies.text(max_size=400).map(str.encode))
def test_fuzzed_bytes_never_escape_as_another_error(tmp_path, content):
    path = tmp_path / 'fuzz.yaml'
    path.write_bytes(content)
    try:
        loaded = load_calibration(path)
    except CalibrationFileError:
        return
    assert isinstance(loaded, dict)


_SAVER = textwrap.dedent("""
    import sys
    import numpy as np
    from calib3d_ros.estimation.calibration_model import CalibrationEstimate
    from calib3d_ros.storage.calibration_file import save_calibration
    path, start = sys.argv[1], int(sys.argv[2])
    print('ready', flush=True)
    counter = start
    while True:
        counter += 1
        estimates = {s: CalibrationEstimate(
            sensor=s, model='full', offset=np.full(3, float(counter)),
            matrix=np.eye(3) * (1.0 + counter * 1e-6), field=1.0, samples_used=counter)
            for s in ('accel', 'gyro', 'mag')}
        save_calibration(path, estimates, metadata={'counter': counter})
""")


def test_sigkill_during_saves_never_leaves_a_broken_file(tmp_path):
    path = tmp_path / 'calibration.yaml'
    rng = random.Random(4)
    env = dict(os.environ, PYTHONPATH=str(REPO_ROOT))
    last_counter = 0
    for _ in range(20):
        process = subprocess.Popen(
            [sys.executable, '-c', _SAVER, str(path), str(last_counter)],
            stdout=subprocess.PIPE, env=env)
        assert process.stdout.readline().strip() == b'ready'
        # Sleep for random instants, to land anywhere in write / fsync / rename.
        try:
            process.wait(timeout=rng.uniform(0.0, 0.03))
        except subprocess.TimeoutExpired:
            pass
        process.send_signal(signal.SIGKILL)
        process.wait(timeout=10)
        process.stdout.close()
        if not path.exists():
            continue
        loaded = load_calibration(path)
        counters = {int(e.samples_used) for e in loaded.values()}
        assert sorted(loaded) == ['accel', 'gyro', 'mag'] and len(counters) == 1
        counter = counters.pop()
        assert counter >= last_counter
        assert np.all(loaded['mag'].offset == float(counter))
        last_counter = counter
    assert last_counter > 0, 'no save ever completed'


@pytest.mark.parametrize('name', ['calibration.yaml', 'cal[1].yaml'])
def test_a_stale_temporary_of_an_interrupted_save_is_removed(tmp_path, name):
    # A save killed between its temporary file and the rename leaves the temporary behind;
    # the next save removes it once it is old (a name with glob characters too).
    path = tmp_path / name
    stale = tmp_path / f'.{name}.abc123.tmp'
    stale.write_text('half a file')
    old = time.time() - 3600.0
    os.utime(stale, (old, old))
    save_calibration(path, _estimates())
    assert not stale.exists() and load_calibration(path)
