"""
Are the published covariances honest? The calibration's part against the output's error.

Every simulated bag in ``bags/`` is replayed through the node's own code (``replay_bag``).
For each calibrated message, the error of the output against the true vector (the bag's
ground-truth calibration applied to the same raw sample, the offset at the logged
temperature, the misalignment included) is divided by the calibration's part of the
published 1-sigma (the published variance less the input noise carried through the applied
matrix). RMS per axis: near 1 is an honest covariance, far above 1 an over-confident one.
The magnetometer is judged by direction: without a known field its magnitude is by
definition the fitted radius, so the true vector is scaled to the calibrated magnitude.
Two windows: the first 5 s, while nothing is calibrated yet (the input noise carried
unchanged), and the last 30 s, under the calibration the replay ends with.

Side by side, the same replays as until session 16: no scale or couplings in the gyro's
covariance and no offset tolerance in an uncalibrated output (``gyro.scale_sigma``,
``gyro.coupling_sigma``, ``<sensor>.uncalibrated_offset_sigma`` all 0). A bag with a 2D
compass is replayed with ``config/calibration_bodyguard.yaml``, as its board would be.

Then a driver that publishes no covariance (all zeros, unknown in sensor_msgs, as the x-io
recording's): each bag is copied with its raw covariances zeroed and replayed; the noise the
node measured and put into the published covariance in their place (from the stream
itself, ``noise_floor.py``), and its fallback, what the calibration measured (the gyro's
rest noise, a fit's RMS residual), are set against the simulator's noise.
Writes bench/results/covariance.md. Usage: ``python bench/bench_covariance.py``.
"""
from pathlib import Path
import platform
import sys
import time

import numpy as np

REPO_ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO_ROOT))
sys.path.insert(0, str(REPO_ROOT / 'bench'))

RESULTS = REPO_ROOT / 'bench' / 'results' / 'covariance.md'
SENSORS = ('accel', 'gyro', 'mag')
FIRST_S, LAST_S = 5.0, 30.0
BEFORE = {'accel': {'uncalibrated_offset_sigma': 0.0},
          'gyro': {'scale_sigma': 0.0, 'coupling_sigma': 0.0,
                   'uncalibrated_offset_sigma': 0.0}}
BOARD_CONFIG = REPO_ROOT / 'config' / 'calibration_bodyguard.yaml'


def _vector(vector):
    return np.array([vector.x, vector.y, vector.z])


def _samples(messages):
    """Return {sensor: {stamp ns: (vector, covariance diagonal)}} of Imu / MagneticField."""
    from calib3d_ros.ros.conversions import stamp_to_nanoseconds
    samples = {sensor: {} for sensor in SENSORS}
    for msg in messages:
        stamp = stamp_to_nanoseconds(msg.header.stamp)
        if hasattr(msg, 'magnetic_field'):
            samples['mag'][stamp] = (_vector(msg.magnetic_field), np.diag(
                np.reshape(msg.magnetic_field_covariance, (3, 3))))
            continue
        samples['gyro'][stamp] = (_vector(msg.angular_velocity), np.diag(
            np.reshape(msg.angular_velocity_covariance, (3, 3))))
        samples['accel'][stamp] = (_vector(msg.linear_acceleration), np.diag(
            np.reshape(msg.linear_acceleration_covariance, (3, 3))))
    return samples


def scores(raw, calibrated, truth, temperatures, final, sensor, first):
    """
    Return the RMS per axis of error / the calibration's 1-sigma, or None without samples.

    ``first``: the first FIRST_S (nothing applied: the noise goes through unchanged), else
    the last LAST_S (``final``, the estimate the replay ends with, applied).
    """
    from bench_applied_calibration import truth_at
    block = truth[sensor]
    dim = len(block['offset'])
    true_matrix = np.array(block['matrix'], dtype=float)
    stamps = sorted(set(raw[sensor]) & set(calibrated[sensor]))
    if not stamps:
        return None
    if first:
        chosen = [s for s in stamps if s < stamps[0] + FIRST_S * 1e9]
        matrix = np.eye(dim)
    else:
        chosen = [s for s in stamps if s >= stamps[-1] - LAST_S * 1e9]
        matrix = final.matrix[:dim, :dim]
    ratios = []
    for stamp in chosen:
        (raw_vector, raw_variance), (out, out_variance) = raw[sensor][stamp], \
            calibrated[sensor][stamp]
        offset = truth_at(block, temperatures, stamp * 1e-9)
        expected = true_matrix @ (raw_vector[:dim] - offset)
        if sensor == 'mag':
            expected *= np.linalg.norm(out[:dim]) / np.linalg.norm(expected)
        noise = np.diag(matrix @ np.diag(raw_variance[:dim]) @ matrix.T)
        ratios.append((out[:dim] - expected) / np.sqrt(
            np.clip(out_variance[:dim] - noise, 1e-300, None)))
    return np.sqrt(np.mean(np.square(ratios), axis=0))


def bench_bag(bag, params):
    """Return {(sensor, window): RMS per axis} of one replay."""
    from bench_applied_calibration import bag_truth
    from calib3d_ros.ros.bag_replay import replay_bag
    from calib3d_ros.storage.bags import read_bag
    truth, temperatures = bag_truth(bag)
    result = replay_bag(bag, None, params=params, keep_messages=True)
    raw = _samples(item.msg for item in read_bag(bag, topics=['/imu/data_raw', '/imu/mag']))
    calibrated = _samples(result.imu + result.mag)
    figures = {}
    for sensor in SENSORS:
        for first in (True, False):
            model = result.estimates[sensor].model
            if not first and model == 'identity':
                continue
            figures[sensor, 'first' if first else 'last'] = scores(
                raw, calibrated, truth, temperatures, result.estimates[sensor], sensor,
                first)
    return figures


def _without_covariances(bag, copy):
    """Write ``bag`` to ``copy`` with the covariances of its raw IMU and field zeroed."""
    from calib3d_ros.storage.bags import BagWriter, read_bag
    with BagWriter(copy) as writer:
        for item in read_bag(bag):
            msg = item.msg
            if item.topic == '/imu/data_raw':
                msg.linear_acceleration_covariance = np.zeros(9)
                msg.angular_velocity_covariance = np.zeros(9)
            elif item.topic == '/imu/mag':
                msg.magnetic_field_covariance = np.zeros(9)
            writer.write(item.topic, msg, item.log_time_ns)


def measured_noise(bag, params, truth):
    """
    Return {sensor: (published, calibration's, true noise)} of ``bag`` without covariances.

    Published: the node's measurement that went into the covariance; the calibration's:
    its fallback (None where there is none).
    """
    import tempfile
    from calib3d_ros.estimation.calibration_model import measured_noise_stddev
    from calib3d_ros.ros.bag_replay import replay_bag
    with tempfile.TemporaryDirectory() as scratch:
        copy = Path(scratch) / 'bag'
        _without_covariances(bag, copy)
        result = replay_bag(copy, None, params=params, keep_messages=False)
    return {sensor: (result.published_noise[sensor],
                     measured_noise_stddev(result.estimates[sensor]),
                     float(np.max(truth[sensor]['extra']['noise_std']))) for sensor in SENSORS}


def _cell(values):
    if values is None:
        return '-'
    return ' / '.join(f'{value:.2g}' if value < 1e3 else f'{value:.1e}' for value in values)


def main():
    """Replay every simulated bag twice, print and write the results table."""
    from bench_applied_calibration import bag_truth
    from calib3d_ros.ros.bag_replay import parse_parameters_file
    from calib3d_ros.ros.parameter_names import merged_parameters
    started = time.perf_counter()
    board_params = parse_parameters_file(BOARD_CONFIG)
    rows, noise_rows = [], []
    for bag in sorted(p for p in (REPO_ROOT / 'bags').iterdir()
                      if (p / 'metadata.yaml').is_file()):
        truth, _ = bag_truth(bag)
        if not truth:
            continue
        board = board_params if len(truth['mag']['offset']) == 2 else {}
        now = bench_bag(bag, board or None)
        before = bench_bag(bag, merged_parameters(board, BEFORE))
        for key in sorted(now, key=lambda k: (SENSORS.index(k[0]), k[1] != 'first')):
            rows.append((bag.name, *key, before.get(key), now[key]))
        noise_rows.append((bag.name, measured_noise(bag, board or None, truth)))
        print(bag.name, 'done', flush=True)
    lines = [
        '# Published covariances against the output error', '',
        f'`python bench/bench_covariance.py`, {time.strftime("%Y-%m-%d")}, '
        f'{platform.machine()}, {time.perf_counter() - started:.0f} s.', '',
        "RMS per axis (x / y / z; a 2D compass x / y) of the calibrated output's error "
        "over the calibration's part of its published 1-sigma (the published variance "
        'less the input noise carried through the applied matrix): near 1 is honest. '
        f'"first": the first {FIRST_S:.0f} s, nothing calibrated yet; "last": the last '
        f'{LAST_S:.0f} s. The magnetometer by direction. "Before" has no gyro scale or '
        'couplings and no uncalibrated offset tolerance in the covariance (as until '
        'session 16); the 2D-compass bag runs with `config/calibration_bodyguard.yaml`. '
        'A ratio of 1e+14 and more is a calibration part of zero against an error.', '',
        '| bag | sensor | window | before | now |', '|---|---|---|---|---|']
    lines += [f'| {bag} | {sensor} | {window} | {_cell(before)} | {_cell(now)} |'
              for bag, sensor, window, before, now in rows]
    lines += [
        '', '## A driver that publishes no covariance', '',
        'Each bag copied with its raw covariances zeroed (unknown) and replayed. "published": '
        'the white noise (1-sigma per axis) the node measured from the stream itself '
        '(`noise_floor.py`: third differences, the low decile of their blocks) and put into '
        "the published covariance in the zeros' place; \"calibration\": the fallback "
        'before that has its first figure, what the applied calibration measured (the '
        "gyro's rest segments; a fit's RMS residual, which holds what the model leaves "
        'out, so at least the noise; "-": none). Each over the simulated noise (its '
        'largest axis).', '',
        '| bag | accel: published / calibration | gyro | mag |', '|---|---|---|---|']
    for bag, noise in noise_rows:
        cells = []
        for sensor in SENSORS:
            published, calibration, true = noise[sensor]
            cells.append(' / '.join('-' if value is None else f'{value / true:.2f}x'
                                    for value in (published, calibration)))
        lines.append(f'| {bag} | ' + ' | '.join(cells) + ' |')
    RESULTS.write_text('\n'.join(lines) + '\n')
    print('\n'.join(lines))


if __name__ == '__main__':
    main()
