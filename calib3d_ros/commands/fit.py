"""
``fit``: one calibration from a recording, written as YAML (the calibration-file schema).

``fit --sensor {accel,gyro,mag} INPUT --output OUT.yaml [--model ...] [--field F]
[--planar] [--soft-iron-sigma S] [--bias-correction]``. INPUT is a CSV with a header
``t,x,y,z`` (``t,x,y`` with ``--planar``) in any consistent unit, or a rosbag2 bag with
``--topic`` (Imu: linear acceleration for accel, angular velocity for gyro; MagneticField
for mag). Exit 0 on an accepted fit; on bad input or a rejected fit, exit 1 (2 for usage
errors) with a one-line reason on stderr; a rejected fit is still written so the reason is
kept with the numbers.
"""
import argparse
import csv
import math
from pathlib import Path
import sys

from calib3d_ros.commands import not_applying, overwrites_input
from calib3d_ros.estimation.calibration_model import SENSORS
from calib3d_ros.estimation.calibrator_config import CalibratorConfig
from calib3d_ros.estimation.ellipsoid_fit import fit_calibration
from calib3d_ros.estimation.paper_sphere_fit import paper_sphere_fit
import numpy as np
import yaml

NAME = 'fit'
HELP = 'fit a calibration (offset, matrix, uncertainty) to a CSV or bag of raw samples'
# The largest per-axis standard deviation (rad/s) of a gyro recording taken for one at rest:
# 3 deg/s, several times the noise of the boards' gyros and of a standing wearer's sway.
REST_GYRO_SPREAD = 0.05


class InputError(ValueError):
    """An input file that cannot be read as samples, with a one-line reason."""


def add_arguments(parser):
    """Add the command's options to ``parser``."""
    parser.add_argument('input', help='CSV with header t,x,y,z (t,x,y with --planar) or bag')
    parser.add_argument('--sensor', required=True, choices=SENSORS)
    parser.add_argument('--output', required=True, help='YAML file to write')
    parser.add_argument('--model', default='auto',
                        choices=('auto', 'offset', 'sphere', 'axis', 'full'),
                        help='calibration model (default auto: the richest the data support;'
                        ' planar data use circle / ellipse)')
    parser.add_argument('--field', type=float,
                        help='known magnitude of the calibrated vectors (e.g. 9.80665); '
                        'default: the fitted radius, in input units')
    parser.add_argument('--planar', action='store_true', help='2D compass: x and y only')
    parser.add_argument('--topic', help='topic to read when INPUT is a bag')
    parser.add_argument('--noise', type=float,
                        help='per-axis noise sigma of the samples, input units '
                        '(default: estimated from the residuals)')
    node_defaults = ', '.join(f'{sensor} {soft_iron_sigma_or_node_default(None, sensor):g}'
                              for sensor in ('mag', 'accel'))
    parser.add_argument('--soft-iron-sigma', type=float, metavar='S',
                        help='soft iron a sphere or axis fit leaves out (a fraction, per gain '
                        'ratio or coupling), taken into the reported 1-sigma; default: what '
                        f'calibration_node uses for the sensor ({node_defaults})')
    parser.add_argument('--bias-correction', action=argparse.BooleanOptionalAction,
                        default=False,
                        help='take an estimated bias out of an axis or full ellipsoid fitted '
                        'to part of the sphere (coverage under 45 %%, about a +-50 deg cap; '
                        'a parametric bootstrap; default off: the fit has no bias to take '
                        'out beyond its own noise)')
    parser.add_argument('--method', default='ours', choices=('ours', 'paper'),
                        help="'paper': the source paper's iterative sphere fit (baseline)")


def run(args):
    """Run the command; return the exit code."""
    clash = overwrites_input(args.output, args.input)
    if clash:
        print(f'fit: --output {clash}: refusing to write there', file=sys.stderr)
        return 1
    try:
        _checked_options(args)
    except ValueError as error:
        print(f'fit: {error}', file=sys.stderr)
        return 2
    try:
        samples = read_samples(args.input, args.sensor, topic=args.topic, planar=args.planar)
    except InputError as error:
        print(f'fit: {error}', file=sys.stderr)
        return 1
    unusable = np.flatnonzero(~np.all(np.isfinite(samples), axis=1))
    # The fit's 'only N valid samples' would not say why the others were left out.
    unusable_note = (f'{unusable.size} of {len(samples)} samples left out for a missing, '
                     f'non-numeric or non-finite value (the first: sample {unusable[0] + 1})'
                     if unusable.size else '')
    held_note = ''
    if args.sensor != 'gyro':
        # A gyro at rest whose noise is below one count repeats its reading as often as
        # not, and every repeat is a measurement: dropping them shifts the mean (15 of its
        # standard errors at 0.35 counts of noise). calibration_node keeps them too.
        samples, held_note = without_held_readings(samples)
    left_out = '; '.join(note for note in (unusable_note, held_note) if note)
    try:
        with np.errstate(all='ignore'):
            # Values near the float limit overflow inside the fit: its reason says so, in
            # one line, without numpy's warnings before it.
            estimate = _fit(samples, args)
    except ValueError as error:
        print(f'fit: {error}' + (f'; {left_out}' if left_out else ''), file=sys.stderr)
        return 1
    try:
        Path(args.output).write_text(yaml.safe_dump(estimate.to_dict(), sort_keys=False))
    except OSError as error:
        print(f'fit: cannot write {args.output}: {error}', file=sys.stderr)
        return 1
    if not estimate.accepted:
        print(f'fit: rejected: {estimate.reason}' + (f'; {left_out}' if left_out else ''),
              file=sys.stderr)
        return 1
    print(f'fit: {estimate.model} fit of {estimate.samples_used} samples, offset '
          f'{np.array2string(estimate.offset, precision=5)} +- '
          f'{_significant(estimate.offset_stddev)}, coverage '
          f'{estimate.coverage:.0%}' + (f' ({estimate.reason})' if estimate.reason else '')
          + (f'; {left_out}' if left_out else ''))
    return 0


def _significant(values):
    """Return values as ``[a b c]`` with two significant digits (a 1-sigma of 9e-4 is no 0)."""
    return '[' + ' '.join(f'{value:.2g}' for value in np.asarray(values).reshape(-1)) + ']'


def without_held_readings(samples):
    """
    Return ``samples`` (N, dim) less each row that repeats the one before, and a note.

    A sensor slower than its topic repeats each reading: one measurement, counted once
    (counted five times, a fit would claim sqrt(5) times too small a 1-sigma). The note
    says how many were dropped ('' when none).
    """
    if len(samples) < 2:
        return samples, ''
    # (Rows of NaN or Inf are no readings: they are left out for that, not as repeats.)
    held = np.r_[False, np.all(samples[1:] == samples[:-1], axis=1)
                 & np.all(np.isfinite(samples[1:]), axis=1)]
    if not held.any():
        return samples, ''
    return samples[~held], (f'{int(held.sum())} of {len(samples)} samples repeat the one '
                            'before bit for bit (a sensor slower than its topic): counted once')


def _checked_options(args):
    """Refuse options this fit would silently ignore, or take without the checks it makes."""
    # What the ellipsoid fit takes beyond the samples.
    fit_options = (('--noise', args.noise is not None),
                   ('--soft-iron-sigma', args.soft_iron_sigma is not None),
                   ('--bias-correction', args.bias_correction))
    ignored = []
    if args.sensor == 'gyro':
        # A gyro fit is the mean of a rest: no model, field, method or fit options.
        ignored = [name for name, given in (('--model', args.model != 'auto'),
                                            ('--field', args.field is not None),
                                            ('--method', args.method != 'ours'),
                                            ('--planar', args.planar), *fit_options)
                   if given]
    elif args.method == 'paper':
        # (Its sphere or ellipsoid only: an 'offset' model became a sphere fit.)
        ignored = [name for name, given in (('--model offset', args.model == 'offset'),
                                            *fit_options) if given]
    problem = not_applying(ignored, 'a gyro rest fit' if args.sensor == 'gyro'
                           else "the paper's method")
    if problem:
        raise ValueError(problem)


def _fit(samples, args):
    if args.sensor == 'gyro':
        # A gyro's rates lie on no sphere; at rest its mean is the bias (see gyro_calibration).
        return _gyro_rest_bias(samples)
    if args.method == 'paper':
        if args.planar:
            raise ValueError("the paper's method is 3D only")
        if args.field is not None and not (math.isfinite(args.field) and args.field > 0.0):
            raise ValueError(f'--field must be a finite magnitude > 0, not {args.field}')
        return paper_sphere_fit(samples, args.sensor, asymmetric=args.model in ('axis', 'full'),
                                field=args.field)
    return fit_calibration(samples, args.sensor, model=args.model, field=args.field,
                           noise_sigma=args.noise, planar=args.planar,
                           soft_iron_sigma=soft_iron_sigma_or_node_default(
                               args.soft_iron_sigma, args.sensor),
                           bias_correction=args.bias_correction)


def soft_iron_sigma_or_node_default(given, sensor):
    """
    Return ``given``, or when it is None the ``soft_iron_sigma`` calibration_node uses.

    The same samples then get the same 1-sigma offline and online. Without it a sphere
    fitted to part of the sphere reports the noise's 1-sigma alone (0.03 uT on the x-io
    recording, whose sphere fits leave a 2.6 % residual).
    """
    if given is not None:
        return given
    return CalibratorConfig.default(sensor).soft_iron_sigma


def _gyro_rest_bias(samples):
    from calib3d_ros.estimation.calibration_model import CalibrationEstimate
    if samples.shape[1] != 3:
        raise ValueError('a gyro fit needs 3 axes')
    finite = samples[np.all(np.isfinite(samples), axis=1)]
    if len(finite) < 10:
        raise ValueError(f'only {len(finite)} valid gyro samples (need 10)')
    spread = finite.std(axis=0)
    resolutions = [_resolution(finite[:, axis]) for axis in range(3)]
    known = [step for step in resolutions if step is not None]
    # A count never seen bounds nothing: unbounded, as every refused fit writes it.
    offset_stddev = np.full(3, np.inf)
    if known:
        # An axis that never changes has the others' count (one chip, or its twin).
        steps = np.array([max(known) if step is None else step for step in resolutions])
        offset_stddev = np.hypot(spread / np.sqrt(len(finite)),
                                 _quantisation_bias_bound(steps, spread))
    estimate = CalibrationEstimate(
        sensor='gyro', model='gyro', offset=finite.mean(axis=0), matrix=np.eye(3), field=0.0,
        samples_used=len(finite), offset_stddev=offset_stddev,
        reason='bias = mean of a recording at rest')
    largest_spread = float(np.max(spread))
    if not known:
        estimate.status = 'rejected'
        estimate.reason = (f'the gyro reads one value on every axis in all {len(finite)} '
                           'samples: a stuck sensor or a driver repeating one reading (at '
                           'rest its noise moves the reading by a count now and then)')
    elif largest_spread > REST_GYRO_SPREAD:
        # A peak test let every ordinary motion through (its peak is 2-5 spreads): a
        # recording of turns gave a 9 deg/s "bias" marked ok.
        estimate.status = 'rejected'
        estimate.reason = (f'the gyro recording is not at rest: its rates spread by '
                           f'{largest_spread:.2g} rad/s (at rest, by its noise: under '
                           f'{REST_GYRO_SPREAD:g}); replay it through the calibration node, '
                           'which finds the rests in a moving recording')
    return estimate


def _resolution(values):
    """Return the smallest step between the distinct ``values`` (None: one value only)."""
    distinct = np.unique(values)
    return float(np.min(np.diff(distinct))) if distinct.size > 1 else None


def _quantisation_bias_bound(step, spread):
    """
    Return how far a mean of readings in counts of ``step`` may sit from the true mean.

    ``spread`` is the readings' 1-sigma, their counts' own step / sqrt(12) included. The
    noise under it dithers the counts: the mean's error is the first harmonic of the
    staircase, ``step / pi * exp(-2 pi^2 noise^2 / step^2)``, a third of a count for a
    reading that never moves, 0.002 of one with noise of half a count (the largest error
    of such a mean over the count's phase: 0.5 and 0.0035). Without it a gyro at rest
    that reads one count throughout had a 1-sigma of 0.
    """
    # The readings' spread holds the counts' own step / sqrt(12) (Sheppard's correction).
    noise_sq = np.maximum(spread * spread - step * step / 12.0, 0.0)
    return step / math.pi * np.exp(-2.0 * math.pi ** 2 * noise_sq / (step * step))


def read_samples(path, sensor, topic=None, planar=False):
    """
    Return the (N, 3) or (N, 2) raw samples of a CSV or a bag; raise InputError.

    CSV: a header row naming ``t,x,y,z`` (``t,x,y`` when planar); rows with missing or
    non-numeric values become NaN rows (the fit drops and counts them).
    """
    path = Path(path)
    if not path.exists():
        raise InputError(f'{path} does not exist')
    if path.is_dir() or path.suffix in ('.mcap', '.db3', '.bag'):
        if not topic:
            raise InputError('reading a bag needs --topic')
        return _read_bag(path, sensor, topic, planar)
    if topic:
        # (It was dropped without a word.)
        raise InputError(f'--topic {topic} is for a bag; {path} is read as a CSV')
    return _read_csv(path, planar)


def _read_csv(path, planar):
    columns = ['x', 'y'] if planar else ['x', 'y', 'z']
    try:
        # utf-8-sig: a spreadsheet's CSV export starts with a byte order mark.
        with open(path, newline='', encoding='utf-8-sig') as stream:
            reader = csv.reader(stream)
            header = next(reader, None)
            if header is None:
                raise InputError(f'{path} is empty')
            names = [name.strip().lower() for name in header]
            missing = [name for name in ['t'] + columns if name not in names]
            if missing:
                raise InputError(f'{path}: header lacks {",".join(missing)} (need '
                                 f'{",".join(["t"] + columns)})')
            indices = [names.index(name) for name in columns]
            rows = []
            for row in reader:
                if not row:
                    continue
                rows.append([_number(row, index) for index in indices])
    except (OSError, UnicodeDecodeError, csv.Error) as error:
        raise InputError(f'cannot read {path}: {error}') from error
    if not rows:
        raise InputError(f'{path} has no data rows')
    return np.array(rows, dtype=float)


def _number(row, index):
    try:
        return float(row[index])
    except (IndexError, ValueError):
        return float('nan')


def _read_bag(path, sensor, topic, planar):
    from calib3d_ros.ros.conversions import imu_to_arrays, magnetic_field_to_arrays
    from calib3d_ros.storage.bags import BagError, list_topics, read_bag, unread_messages
    rows = []
    try:
        wanted = 'MagneticField' if sensor == 'mag' else 'Imu'
        for message in read_bag(path, topics=[topic]):
            kind = message.msgtype.rsplit('/', 1)[-1]
            if kind not in ('Imu', 'MagneticField'):
                raise InputError(f'{topic} carries {message.msgtype}, not Imu or MagneticField')
            if kind != wanted:
                # An accelerometer fitted as a magnetometer is a fit of the wrong sensor,
                # with nothing in its figures to say so.
                raise InputError(f'{topic} carries {message.msgtype}; --sensor {sensor} needs '
                                 f'{wanted}')
            if kind == 'MagneticField':
                rows.append(magnetic_field_to_arrays(message.msg)[1])
            else:
                _, accel, gyro, _, _ = imu_to_arrays(message.msg)
                rows.append(gyro if sensor == 'gyro' else accel)
    except BagError as error:
        raise InputError(str(error)) from error
    if not rows:
        raise InputError(f'no messages on {topic} in {path}')
    # A damaged bag reads as far as it can without an error, as in replay.
    topics = list_topics(path)
    listed = next((name for name in topics if name.lstrip('/') == topic.lstrip('/')), None)
    damaged = unread_messages(path, topics, {listed: len(rows)})
    if damaged:
        raise InputError(damaged)
    samples = np.array(rows, dtype=float)
    if not planar and samples.shape[1] == 3 and np.isnan(samples[:, 2]).all() \
            and np.isfinite(samples[:, :2]).all(axis=1).any():
        # Said before the fit's 'N of N samples left out for a non-finite value'.
        raise InputError(f'{topic}: every reading has z NaN: a 2D compass; fit it with '
                         '--planar')
    return samples[:, :2] if planar else samples
