"""
The accelerometer offset the calibration node applies, against the simulator's truth.

An offset-only accelerometer fit to samples from three or four orientations trades the
offset against the sensor's gain error in the directions those orientations do not span:
on the magnetic-disturbance bag the node applied an offset 1.4 m/s^2 off (8 deg of tilt)
with a 1-sigma of 0.06. This replays every simulated bag in ``bags/`` (the node's own code,
``replay_bag``) twice, side by side: as up to session 13 (the noise-only 1-sigma, no
gate: ``accel.soft_iron_sigma: 0``, ``accel.max_offset_stddev: 0``) and with the defaults
(the gain and cross-axis error in the 1-sigma, and no offset applied before its 1-sigma is
under 5 % of gravity on every axis). Per bag, from the status of every second: how long an
offset was applied, the error of the applied offset against the truth (largest and over the
bag's second half), and the error over the reported 1-sigma. Writes
bench/results/accel_offset.md. Usage: ``python bench/bench_accel_offset.py``.
"""
from pathlib import Path
import platform
import sys
import time

import numpy as np

REPO_ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO_ROOT))

RESULTS = REPO_ROOT / 'bench' / 'results' / 'accel_offset.md'
CASES = (('as before (noise-only 1-sigma, no gate)',
          {'accel': {'soft_iron_sigma': 0.0, 'max_offset_stddev': 0.0}}),
         ('defaults (gain error in the 1-sigma, 5 % gate)', None))


def truth_offset(bag):
    """Return the simulator's accelerometer offset stored in the bag, or None."""
    from calib3d_ros.storage.bags import open_bag_reader
    import yaml
    reader = open_bag_reader(bag)
    try:
        connections = [c for c in reader.connections
                       if c.topic == '/ground_truth/calibration']
        if not connections:
            return None
        for connection, _, raw in reader.messages(connections=connections):
            document = yaml.safe_load(reader.deserialize(raw, connection.msgtype).data)
            return np.array(document['accel']['offset'], dtype=float)
    finally:
        reader.close()
    return None


def _vector(text):
    return np.array([float(value) for value in text.strip('[]').split(',')])


def applied_offsets(result):
    """
    Return [(t, offset, offset 1-sigma, source)] of the accelerometer, one per second.

    ``source`` is 'levelling' while the turn-axis levelling's offset is applied (a hip
    walk's accelerometer, offset only, from the gyro's turn axis), else 'fit'.
    """
    series = []
    for array in result.diagnostics:
        t = array.header.stamp.sec + 1e-9 * array.header.stamp.nanosec
        for status in array.status:
            if status.name != 'calib3d: accel':
                continue
            values = {item.key: item.value for item in status.values}
            source = 'levelling' if 'levelled' in status.message else 'fit'
            if values.get('model', 'identity') == 'identity':
                series.append((t, None, None, None))
            else:
                series.append((t, _vector(values['offset']),
                               _vector(values['offset_stddev']), source))
    return series


def summarise(series, truth):
    """Return (share applied, sources, largest error, late median error, RMS err/sigma)."""
    applied = [item for item in series if item[1] is not None]
    half = series[len(series) // 2:]
    late = [float(np.linalg.norm((offset if offset is not None else 0.0) - truth))
            for _, offset, _, _ in half]
    if not applied:
        return 0.0, '-', float('nan'), float(np.median(late)), float('nan')
    errors = [float(np.linalg.norm(offset - truth)) for _, offset, _, _ in applied]
    ratios = np.concatenate([(offset - truth) / sigma for _, offset, sigma, _ in applied])
    sources = ', '.join(sorted({source for _, _, _, source in applied}))
    return (len(applied) / len(series), sources, max(errors), float(np.median(late)),
            float(np.sqrt(np.mean(np.square(ratios)))))


def main():
    from calib3d_ros.ros.bag_replay import replay_bag
    started = time.time()
    bags = sorted(path for path in (REPO_ROOT / 'bags').iterdir()
                  if (path / 'metadata.yaml').is_file() and truth_offset(path) is not None)
    rows = []
    for bag in bags:
        truth = truth_offset(bag)
        for label, params in CASES:
            result = replay_bag(bag, None, params=params, keep_messages=False,
                                keep_diagnostics=True)
            share, sources, largest, late, ratio = summarise(applied_offsets(result), truth)
            rows.append((bag.name, label, share, sources, largest, late, ratio,
                         float(np.linalg.norm(truth))))
            print(f'{bag.name:24s} {label:48s} applied {share:4.0%} ({sources}) largest '
                  f'{largest:.3f} late {late:.3f} err/sigma {ratio:.2f}', flush=True)
    lines = [
        '# The applied accelerometer offset against the truth', '',
        f'Measured {time.strftime("%Y-%m-%d %H:%M")} on {platform.machine()} '
        f'({platform.python_version()}) in {time.time() - started:.0f} s by '
        '`python bench/bench_accel_offset.py`; every simulated bag in `bags/`, replayed '
        "through the calibration node's code. Errors in m/s^2 (|applied - true offset|; "
        'identity counts as offset 0).', '',
        '| bag | calibration node | offset applied, share of the seconds | from | largest '
        'error while applied | median error, second half | RMS error / 1-sigma while '
        'applied | |true offset| |',
        '|---|---|---|---|---|---|---|---|']
    for name, label, share, sources, largest, late, ratio, size in rows:
        lines.append(f'| {name} | {label} | {share:.0%} | {sources} | {largest:.3f} | '
                     f'{late:.3f} | {ratio:.2f} | {size:.3f} |')
    lines += ['', 'An error / 1-sigma RMS near 1 is an honest 1-sigma; far above 1, the node '
              'applied an offset it believed far better known than it was. "levelling": the '
              "hip walks' turn-axis levelling (offset only, from the gyro's turn axis), "
              'which sets the offset across the vertical and leaves its vertical part, '
              'which a hip walk cannot see; a fit of its own is refused there.', '']
    RESULTS.write_text('\n'.join(lines))
    print(f'wrote {RESULTS}')


if __name__ == '__main__':
    main()
