"""
The calibration file: versioned YAML, one block per sensor, loaded safely, saved atomically.

Layout (each sensor block is ``CalibrationEstimate.to_dict()``, the schema of ``fit``)::

    version: 1
    metadata: {saved_at: '2026-01-01T12:00:00Z', frame_id: imu_link, namespace: /wrist}
    accel: {sensor: accel, model: full, offset: [...], matrix: [[...], ...], ...}
    mag: {...}
    complete: true

``complete`` comes last so that a copy cut short anywhere (even inside a number of the last
block) is refused instead of silently loading a different calibration.

A robot may lose power at any instant, so ``save_calibration`` never overwrites the file in
place: it writes a temporary file in the same directory, fsyncs it, renames it over the old
one (atomic on POSIX) and fsyncs the directory. A reader sees the old file or the new one,
never a mix.
"""
from datetime import datetime, timezone
import glob
import math
import os
from pathlib import Path
import stat
import tempfile
import time

from calib3d_ros.estimation.calibration_model import (
    CalibrationError, CalibrationEstimate, SENSORS)
import numpy as np
import yaml

FILE_VERSION = 1
# A calibration file is a few kilobytes; anything far larger is not one, and reading it
# whole would let a stray file exhaust memory.
MAX_FILE_BYTES = 1_000_000
# Beyond this condition number the matrix cannot be inverted meaningfully: the file was
# hand-edited wrong or the fit was degenerate.
MAX_MATRIX_CONDITION = 1e8
_TOP_LEVEL_KEYS = ('version', 'metadata') + SENSORS + ('complete',)
_TEMP_SUFFIX = '.tmp'
# Temporary files older than this are leftovers of a killed save and may be removed.
_STALE_TEMP_AGE_S = 60.0


class CalibrationFileError(ValueError):
    """A calibration file that is missing, unreadable or malformed; the message says why."""


NAMESPACE_PLACEHOLDER = '{namespace}'


def calibration_file_path(template, namespace):
    """
    Return ``template`` with ``{namespace}`` put in: the node's namespace, '' at the root.

    ``~/.ros/calib3d_ros{namespace}/calibration.yaml`` gives each board its own file
    (``.../calib3d_ros/wrist/calibration.yaml``): two boards on one file loaded each
    other's calibration and overwrote it. A leading ``~/.ros`` stands for ``$ROS_HOME``
    when that is set.
    """
    path = str(template).replace(NAMESPACE_PLACEHOLDER, normal_namespace(namespace))
    ros_home = os.environ.get('ROS_HOME')
    if ros_home and (path == '~/.ros' or path.startswith('~/.ros/')):
        # ~/.ros is the ROS home's default: where ROS_HOME moves the logs, the file goes too.
        path = ros_home.rstrip('/') + path[len('~/.ros'):]
    return path


def normal_namespace(namespace):
    """Return ``namespace`` as ``/a/b`` ('' at the root), however it is written."""
    # (A 'wrist' from the Python API made '.../calib3d_roswrist/...', a '/wrist/' warned that
    # the file of '/wrist' was another board's.)
    parts = str(namespace or '').strip('/')
    return '/' + parts if parts else ''


def load_calibration(path):
    """
    Read a calibration file and return ``{sensor: CalibrationEstimate}``.

    Raise CalibrationFileError with a one-line reason when the file is missing, too large,
    not YAML, of another version, has an unknown key, or holds a block that could not be
    applied (non-finite numbers, singular matrix, rejected status, sensor name mismatch).
    """
    return load_calibration_and_metadata(path)[0]


def load_calibration_and_metadata(path):
    """Return ``load_calibration``'s estimates and the file's ``metadata``, read once."""
    path = Path(path).expanduser()
    data = _read_document(path)
    estimates = parse_calibration(data, source=str(path))
    return estimates, dict(data.get('metadata') or {})


def _read_document(path):
    """Return the parsed YAML of the calibration file ``path``; raise CalibrationFileError."""
    try:
        info = path.stat()
        if not stat.S_ISREG(info.st_mode) and not stat.S_ISDIR(info.st_mode):
            # A device or a pipe has no size to check: /dev/zero never ends, and opening
            # a FIFO nobody writes waits for ever.
            raise CalibrationFileError(f'{path}: not a regular file')
        if info.st_size > MAX_FILE_BYTES:
            raise CalibrationFileError(
                f'{path}: {info.st_size} bytes is too large for a calibration file')
        with open(path, 'rb') as stream:
            content = stream.read(MAX_FILE_BYTES + 1)  # a file growing as it is read
        if len(content) > MAX_FILE_BYTES:
            raise CalibrationFileError(f'{path}: too large for a calibration file')
        text = content.decode('utf-8')
    except FileNotFoundError:
        raise CalibrationFileError(f'{path}: no such file') from None
    except (OSError, UnicodeDecodeError) as error:
        raise CalibrationFileError(f'{path}: cannot read: {error}') from None
    try:
        data = _load_yaml_without_aliases(text)
    except yaml.YAMLError as error:
        reason = ' '.join(str(error).split())
        raise CalibrationFileError(f'{path}: not valid YAML: {reason}') from None
    except RecursionError:
        # PyYAML composes nested collections recursively: a kilobyte of brackets is enough.
        raise CalibrationFileError(f'{path}: not valid YAML: nested too deeply for a '
                                   'calibration file') from None
    return data


class _NoAliasSafeDumper(yaml.SafeDumper):
    """SafeDumper that writes a value shared by two keys twice instead of as an alias."""

    def ignore_aliases(self, data):
        """Never write an anchor: the loader refuses aliases (see _NoAliasSafeLoader)."""
        return True


class _NoAliasSafeLoader(yaml.SafeLoader):
    """SafeLoader that refuses aliases: a calibration never needs one, a bomb does."""

    def compose_node(self, parent, index):
        """Refuse an alias (``*name``) before it is expanded."""
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()
            raise yaml.YAMLError(f'aliases are not allowed in a calibration file '
                                 f'(line {event.start_mark.line + 1})')
        return super().compose_node(parent, index)


def _load_yaml_without_aliases(text):
    return yaml.load(text, Loader=_NoAliasSafeLoader)  # noqa: S506 - a SafeLoader subclass


def parse_calibration(data, source='calibration'):
    """Validate an already-parsed YAML document; return ``{sensor: CalibrationEstimate}``."""
    if not isinstance(data, dict):
        kind = 'empty' if data is None else f'a {type(data).__name__}'
        raise CalibrationFileError(f'{source}: expected a mapping with a version, got {kind}')
    if 'version' not in data:
        hint = ' (it looks like one `fit` output; put it under its sensor key)' \
            if 'sensor' in data else ''
        raise CalibrationFileError(f'{source}: no version key{hint}')
    version = data['version']
    if isinstance(version, bool) or version != FILE_VERSION:
        raise CalibrationFileError(
            f'{source}: version {version!r} is not supported (expected {FILE_VERSION})')
    unknown = sorted(str(k) for k in data if k not in _TOP_LEVEL_KEYS)
    if unknown:
        raise CalibrationFileError(
            f'{source}: unknown key {unknown[0]!r} (expected one of '
            + ', '.join(_TOP_LEVEL_KEYS) + ')')
    if data.get('complete') is not True:
        raise CalibrationFileError(
            f'{source}: no `complete: true` at the end (the file was cut short?)')
    if 'metadata' in data and data['metadata'] is not None \
            and not isinstance(data['metadata'], dict):
        raise CalibrationFileError(f'{source}: metadata must be a mapping')
    estimates = {}
    for sensor in SENSORS:
        if sensor not in data:
            continue
        try:
            estimate = CalibrationEstimate.from_dict(data[sensor])
        except CalibrationError as error:
            raise CalibrationFileError(f'{source}: {sensor}: {error}') from None
        _check_applicable(estimate, sensor, source)
        estimates[sensor] = estimate
    return estimates


def read_metadata(path):
    """Return the ``metadata`` mapping of a valid calibration file (empty if it has none)."""
    return load_calibration_and_metadata(path)[1]


def save_calibration(path, estimates, metadata=None):
    """
    Write ``{sensor: CalibrationEstimate}`` to ``path`` atomically; return the path.

    ``metadata`` (frame_id, namespace, ...) is stored with ``saved_at`` (UTC, ISO 8601).
    The parent directory is created if needed. Raise CalibrationFileError when an estimate is
    not applicable or the file cannot be written; the previous file is then left untouched.
    """
    path = Path(path).expanduser()
    unknown = sorted(str(sensor) for sensor in estimates if sensor not in SENSORS)
    if unknown:
        raise CalibrationFileError(f'calibration to save: {", ".join(unknown)} is no sensor '
                                   f'(one of {", ".join(SENSORS)})')
    document = {'version': FILE_VERSION,
                'metadata': _metadata_block(metadata)}
    for sensor, estimate in sorted(estimates.items(), key=lambda item: SENSORS.index(item[0])):
        _check_applicable(estimate, sensor, 'calibration to save')
        document[sensor] = estimate.to_dict()
    document['complete'] = True
    try:
        text = yaml.dump(document, Dumper=_NoAliasSafeDumper, sort_keys=False,
                         default_flow_style=None)
    except yaml.YAMLError as error:
        raise CalibrationFileError(f'calibration to save: cannot be written as YAML: '
                                   f'{error}') from None
    # Parsing our own output back, as load_calibration will, guarantees we never write a
    # file we would refuse to load.
    parse_calibration(_load_yaml_without_aliases(text), source='calibration to save')
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        _remove_stale_temporaries(path)
        _write_atomically(path, text.encode('utf-8'))
    except OSError as error:
        raise CalibrationFileError(f'{path}: cannot write: {error}') from None
    return path


def _metadata_block(metadata):
    block = {'saved_at': datetime.now(timezone.utc).strftime('%Y-%m-%dT%H:%M:%S.%fZ')}
    for key, value in (metadata or {}).items():
        if isinstance(value, np.generic):
            # A numpy scalar (float, int, bool, str) as the plain Python value it holds.
            value = value.item()
        elif isinstance(value, os.PathLike):
            value = os.fspath(value)
        block[str(key)] = value
    return block


def _check_applicable(estimate, sensor, source):
    if not isinstance(estimate, CalibrationEstimate):
        raise CalibrationFileError(
            f'{source}: {sensor}: expected a CalibrationEstimate, got {type(estimate).__name__}')
    if estimate.sensor != sensor:
        raise CalibrationFileError(
            f'{source}: block {sensor} holds a calibration of {estimate.sensor}')
    if not estimate.accepted:
        raise CalibrationFileError(
            f'{source}: {sensor}: status {estimate.status!r} may not be applied')
    for name in ('rms_residual',):
        value = getattr(estimate, name)
        if not math.isfinite(value) or value < 0.0:
            raise CalibrationFileError(f'{source}: {sensor}: {name} must be finite and >= 0')
    if estimate.samples_used < 0:
        raise CalibrationFileError(f'{source}: {sensor}: samples_used must be >= 0')
    stddev = estimate.offset_stddev
    if np.any(np.isnan(stddev)) or np.any(stddev < 0.0):
        raise CalibrationFileError(f'{source}: {sensor}: offset_stddev must be >= 0, not NaN')
    condition = np.linalg.cond(estimate.matrix)
    if not np.isfinite(condition) or condition > MAX_MATRIX_CONDITION:
        raise CalibrationFileError(
            f'{source}: {sensor}: matrix is singular (condition number {condition:.3g})')


def _write_atomically(path, payload):
    descriptor, temporary = tempfile.mkstemp(
        dir=path.parent, prefix='.' + path.name + '.', suffix=_TEMP_SUFFIX)
    try:
        with os.fdopen(descriptor, 'wb') as stream:
            stream.write(payload)
            stream.flush()
            os.fsync(stream.fileno())
        os.chmod(temporary, 0o644)
        os.replace(temporary, path)
    except BaseException:
        # Whatever interrupted us, the old file is intact; only the temporary goes.
        try:
            os.unlink(temporary)
        except FileNotFoundError:
            pass
        raise
    _fsync_directory(path.parent)


def _fsync_directory(directory):
    # The rename is durable only once the directory entry is on disk.
    try:
        descriptor = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(descriptor)
    except OSError:
        pass
    finally:
        os.close(descriptor)


def _remove_stale_temporaries(path):
    now = time.time()
    # (Escaped: a name such as cal[1].yaml holds glob characters.)
    for leftover in path.parent.glob(glob.escape('.' + path.name + '.') + '*' + _TEMP_SUFFIX):
        try:
            if now - leftover.stat().st_mtime > _STALE_TEMP_AGE_S:
                leftover.unlink()
        except OSError:
            continue
