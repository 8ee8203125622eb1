"""
The offsets the calibration node applies, against the simulator's truth, and their 1-sigma.

Every simulated bag in ``bags/`` is replayed through the node's own code (``replay_bag``);
from the status of every second the applied offset and its reported 1-sigma are compared
with the bag's ground-truth calibration: the accelerometer offset, the gyro bias (at the
temperature the bag logs: the simulated bias follows it) and the magnetometer's hard iron.
Per bag and sensor: how long an offset was applied, its error (largest, and the median over
the bag's second half, identity counting as offset 0) and the RMS of error / 1-sigma while
applied (near 1: an honest 1-sigma).

The accelerometer is also replayed as up to session 13, side by side: the noise-only
1-sigma and no gate (``accel.soft_iron_sigma: 0``, ``accel.max_offset_stddev: 0``). An
offset-only fit to three or four orientations trades the offset against the sensor's gain
error in the directions those orientations do not span: on the magnetic-disturbance bag
that applied an offset 1.4 m/s^2 off (8 deg of tilt) with a 1-sigma of 0.06. Writes
bench/results/applied_calibration.md. Usage: ``python bench/bench_applied_calibration.py
[--walks N]``; ``--walks`` also simulates N seeds of each hip walk of the paper table
(loop, out and back, open path) and summarises their error / 1-sigma per sensor.
"""
import argparse
from pathlib import Path
import platform
import sys
import time

import numpy as np

REPO_ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO_ROOT))

RESULTS = REPO_ROOT / 'bench' / 'results' / 'applied_calibration.md'
SENSORS = ('accel', 'gyro', 'mag')
UNITS = {'accel': 'm/s^2', 'gyro': 'rad/s', 'mag': 'uT'}
# The status shows the magnetometer in uT; the truth is in tesla.
TRUTH_SCALE = {'accel': 1.0, 'gyro': 1.0, 'mag': 1e6}
ACCEL_BEFORE = ('as before (noise-only 1-sigma, no gate)',
                {'accel': {'soft_iron_sigma': 0.0, 'max_offset_stddev': 0.0}})


def bag_truth(bag):
    """Return (the ground-truth calibration document, [(t, temperature)]), or (None, [])."""
    from calib3d_ros.ros.conversions import stamp_to_seconds
    from calib3d_ros.storage.bags import open_bag_reader
    import yaml
    reader = open_bag_reader(bag)
    try:
        document, temperatures = None, []
        connections = [c for c in reader.connections
                       if c.topic in ('/ground_truth/calibration', '/imu/temperature')]
        # (No connections would mean every message.)
        for connection, _, raw in reader.messages(connections=connections) \
                if connections else ():
            message = reader.deserialize(raw, connection.msgtype)
            if connection.topic == '/imu/temperature':
                temperatures.append((stamp_to_seconds(message.header.stamp),
                                     message.temperature))
            else:
                document = yaml.safe_load(message.data)
        return document, temperatures
    finally:
        reader.close()


def truth_at(block, temperatures, t):
    """Return the true offset at time ``t`` (with the temperature drift, if logged)."""
    offset = np.array(block['offset'], dtype=float)
    extra = block.get('extra') or {}
    if temperatures and 'offset_per_kelvin' in extra:
        temperature = np.interp(t, [item[0] for item in temperatures],
                                [item[1] for item in temperatures])
        offset = offset + np.array(extra['offset_per_kelvin']) * (
            temperature - extra['reference_temperature_c'])
    return offset


def _vector(text):
    return np.array([float(value) for value in text.strip('[]').split(',')])


def applied_offsets(result, sensor):
    """
    Return [(t, offset, offset 1-sigma, source)] of ``sensor``, one per status second.

    ``source`` is 'levelling' while the accelerometer's turn-axis levelling is applied (a
    hip walk's accelerometer, offset only, from the gyro's turn axis), else 'fit'.
    """
    from calib3d_ros.ros.conversions import stamp_to_seconds
    series = []
    for array in result.diagnostics:
        t = stamp_to_seconds(array.header.stamp)
        for status in array.status:
            if status.name != f'calib3d: {sensor}':
                continue
            values = {item.key: item.value for item in status.values}
            source = 'levelling' if 'levelled' in status.message else 'fit'
            if values.get('model', 'identity') == 'identity':
                series.append((t, None, None, None))
            else:
                series.append((t, _vector(values['offset']),
                               _vector(values['offset_stddev']), source))
    return series


def summarise(series, truth_of):
    """Return (share applied, sources, largest error, late median error, RMS err/sigma)."""
    def error(t, offset):
        truth = truth_of(t)
        # Identity is offset 0; a planar compass has x and y only.
        return -truth if offset is None else offset - truth[:len(offset)]

    applied = [item for item in series if item[1] is not None]
    late = [float(np.linalg.norm(error(t, offset))) for t, offset, _, _ in
            series[len(series) // 2:]]
    if not applied:
        return 0.0, '-', float('nan'), float(np.median(late)), float('nan')
    errors = [float(np.linalg.norm(error(t, offset))) for t, offset, _, _ in applied]
    ratios = np.concatenate([error(t, offset) / sigma for t, offset, sigma, _ in applied])
    sources = ', '.join(sorted({source for _, _, _, source in applied}))
    return (len(applied) / len(series), sources, max(errors), float(np.median(late)),
            float(np.sqrt(np.mean(np.square(ratios)))))


def sensor_ratios(result, document, temperatures, sensors=SENSORS):
    """Return {sensor: summarise(...)} of one replay."""
    summaries = {}
    for sensor in sensors:
        block = document[sensor]

        def truth_of(t, block=block, sensor=sensor):
            return truth_at(block, temperatures, t) * TRUTH_SCALE[sensor]

        summaries[sensor] = summarise(applied_offsets(result, sensor), truth_of)
    return summaries


def simulated_walks(seeds):
    """Return [(scenario, seed, {sensor: summary})] of the paper table's hip walks."""
    from calib3d_ros.ros.bag_replay import replay_bag
    from calib3d_ros.ros.simulated_bag import write_simulated_bag
    from calib3d_ros.simulation.scenarios import simulate_scenario
    import tempfile
    walks = []
    for scenario in ('hip_walk_loop', 'hip_out_and_back', 'hip_open_path'):
        for seed in range(1, seeds + 1):
            with tempfile.TemporaryDirectory() as folder:
                bag = Path(folder) / 'walk'
                write_simulated_bag(simulate_scenario(scenario, seed), bag)
                document, temperatures = bag_truth(bag)
                result = replay_bag(bag, None, keep_messages=False, keep_diagnostics=True)
            walks.append((scenario, seed, sensor_ratios(result, document, temperatures)))
            print(scenario, seed, {sensor: round(summary[4], 2)
                                   for sensor, summary in walks[-1][2].items()}, flush=True)
    return walks


def walk_lines(walks):
    """Return the markdown of the simulated walks' error / 1-sigma."""
    lines = [f"## {len(walks)} simulated hip walks (the paper table's scenarios)", '',
             '| sensor | RMS error / 1-sigma while applied: median | max | walks with an '
             'offset applied |', '|---|---|---|---|']
    for sensor in SENSORS:
        ratios = [summaries[sensor][4] for _, _, summaries in walks
                  if summaries[sensor][0] > 0.0]
        if ratios:
            lines.append(f'| {sensor} | {np.median(ratios):.2f} | {max(ratios):.2f} | '
                         f'{len(ratios)} of {len(walks)} |')
    return lines + ['', 'The accelerometer of a hip walk is levelled (offset only): its '
                    'offset along up carries the scale along up by design, which its '
                    '1-sigma does not cover.', '']


def main():
    from calib3d_ros.ros.bag_replay import replay_bag
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--walks', type=int, default=0, metavar='N')
    args = parser.parse_args()
    started = time.time()
    rows = []
    for bag in sorted(path for path in (REPO_ROOT / 'bags').iterdir()
                      if (path / 'metadata.yaml').is_file()):
        document, temperatures = bag_truth(bag)
        if document is None:
            continue
        for label, params, sensors in (('defaults', None, SENSORS),
                                       ACCEL_BEFORE + (('accel',),)):
            result = replay_bag(bag, None, params=params, keep_messages=False,
                                keep_diagnostics=True)
            for sensor, summary in sensor_ratios(result, document, temperatures,
                                                 sensors).items():
                rows.append((sensor, bag.name, label) + summary)
                share, sources, largest, late, ratio = summary
                print(f'{sensor:5s} {bag.name:22s} {label:40s} applied {share:4.0%} '
                      f'({sources}) largest {largest:.4g} late {late:.4g} '
                      f'err/sigma {ratio:.2f}', flush=True)
    walks = simulated_walks(args.walks) if args.walks else []
    lines = [
        '# The applied offsets against the truth', '',
        f'Measured {time.strftime("%Y-%m-%d %H:%M")} on {platform.machine()} '
        f'({platform.python_version()}) in {time.time() - started:.0f} s by '
        '`python bench/bench_applied_calibration.py`; every simulated bag in `bags/`, '
        "replayed through the calibration node's code. Error = |applied - true offset| "
        '(identity counts as offset 0; the gyro bias at the logged temperature)'
        + (f'; and {3 * args.walks} simulated hip walks (`--walks {args.walks}`).'
           if args.walks else '.'), '']
    for sensor in SENSORS:
        lines += [f'## {sensor} (offset in {UNITS[sensor]})', '',
                  '| bag | calibration node | offset applied, share of the seconds | from | '
                  'largest error while applied | median error, second half | RMS error / '
                  '1-sigma while applied |', '|---|---|---|---|---|---|---|']
        for row_sensor, name, label, share, sources, largest, late, ratio in rows:
            if row_sensor == sensor:
                lines.append(f'| {name} | {label} | {share:.0%} | {sources} | {largest:.4g} '
                             f'| {late:.4g} | {ratio:.2f} |')
        lines.append('')
    if walks:
        lines += walk_lines(walks)
    lines += ['An error / 1-sigma RMS near 1 is an honest 1-sigma; far above 1, the node '
              'applied an offset it believed far better known than it was. "levelling": the '
              "hip walks' turn-axis levelling of the accelerometer (offset only, from the "
              "gyro's turn axis), which sets the offset across the vertical and leaves its "
              'vertical part, which a hip walk cannot see; a fit of its own is refused there. '
              'A planar compass is compared in x and y.', '']
    RESULTS.write_text('\n'.join(lines))
    print(f'wrote {RESULTS}')


if __name__ == '__main__':
    main()
