"""
The gyro bias on a board whose temperature changes, with and without the temperature.

Simulated walks of a scenario (default ``bias_step``: walking with stops while the ambient
drops by 12 K, the board cooling by about 10 K) are replayed through the calibration node's
code twice: with ``gyro.bias_per_kelvin`` 0 (the rests age by time alone, the node before
session 18) and with the default, which ties the rests to the board temperature the bag
carries (``/imu/temperature``). From the status of every second after the first 20 s: the
applied bias against the simulator's, which follows the logged temperature, as the largest
axis error (median and largest per walk) and the RMS of error / 1-sigma. Writes
bench/results/gyro_temperature.md. Usage: ``python bench/bench_gyro_temperature.py
[--scenario S] [--seeds N]``.
"""
import argparse
from pathlib import Path
import platform
import sys
import tempfile
import time

import numpy as np

REPO_ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO_ROOT))
sys.path.insert(0, str(REPO_ROOT / 'bench'))

RESULTS = REPO_ROOT / 'bench' / 'results' / 'gyro_temperature.md'
VARIANTS = {'rests age by time alone (bias_per_kelvin 0)': {'gyro': {'bias_per_kelvin': 0.0}},
            'tied to the temperature (default)': None}
SKIP_S = 20.0


def walk_scores(result, block, temperatures):
    """Return (median error, largest error) in deg/s and the RMS of error / 1-sigma."""
    from bench_applied_calibration import applied_offsets, truth_at
    series = applied_offsets(result, 'gyro')
    errors, ratios = [], []
    for t, offset, sigma, _ in series:
        if t < series[0][0] + SKIP_S:
            continue
        error = (np.zeros(3) if offset is None else offset) - truth_at(block, temperatures, t)
        errors.append(float(np.degrees(np.abs(error)).max()))
        if offset is not None:
            ratios.append(error / sigma)
    return (float(np.median(errors)), max(errors),
            float(np.sqrt(np.mean(np.square(ratios)))) if ratios else float('nan'))


def main():
    from bench_applied_calibration import bag_truth
    from calib3d_ros.ros.bag_replay import replay_bag
    from calib3d_ros.ros.simulated_bag import write_simulated_bag
    from calib3d_ros.simulation.scenarios import simulate_scenario
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--scenario', default='bias_step')
    parser.add_argument('--seeds', type=int, default=8)
    args = parser.parse_args()
    started = time.time()
    scores = {variant: [] for variant in VARIANTS}
    walks = []
    for seed in range(1, args.seeds + 1):
        with tempfile.TemporaryDirectory() as folder:
            bag = Path(folder) / 'walk'
            write_simulated_bag(simulate_scenario(args.scenario, seed), bag)
            document, temperatures = bag_truth(bag)
            results = {variant: replay_bag(bag, None, params=params, keep_messages=False,
                                           keep_diagnostics=True)
                       for variant, params in VARIANTS.items()}
        kelvin = [item[1] for item in temperatures]
        walks.append((seed, min(kelvin) - kelvin[0], max(kelvin) - kelvin[0],
                      np.degrees(document['gyro']['extra']['offset_per_kelvin'])))
        for variant, result in results.items():
            scores[variant].append(walk_scores(result, document['gyro'], temperatures))
        print(seed, {variant: tuple(round(value, 3) for value in values[-1])
                     for variant, values in scores.items()}, flush=True)
    lines = [
        '# The gyro bias on a board whose temperature changes', '',
        f'Measured {time.strftime("%Y-%m-%d %H:%M")} on {platform.machine()} '
        f'({platform.python_version()}) in {time.time() - started:.0f} s by '
        f'`python bench/bench_gyro_temperature.py --scenario {args.scenario} --seeds '
        f'{args.seeds}`: {args.seeds} simulated walks, each replayed through the calibration '
        "node's code both ways. Error = the largest axis of |applied - true bias| (deg/s), "
        f'from the status of every second after the first {SKIP_S:.0f} s; the true bias '
        'follows the temperature the bag logs.', '',
        '| variant | median error: median of the walks | largest error: median / worst | '
        'error / 1-sigma RMS: median / worst |', '|---|---|---|---|']
    for variant, values in scores.items():
        values = np.array(values)
        lines.append(f'| {variant} | {np.median(values[:, 0]):.3f} | '
                     f'{np.median(values[:, 1]):.3f} / {values[:, 1].max():.3f} | '
                     f'{np.median(values[:, 2]):.2f} / {values[:, 2].max():.2f} |')
    lines += ['', '| seed | temperature change (K, min / max) | simulated coefficient (deg/s '
              'per K) | ' + ' | '.join(f'{variant}: median / largest / err/sigma'
                                       for variant in VARIANTS) + ' |',
              '|---|---|---|' + '---|' * len(VARIANTS)]
    for index, (seed, low, high, coefficient) in enumerate(walks):
        cells = ' | '.join('{:.3f} / {:.3f} / {:.2f}'.format(*scores[variant][index])
                           for variant in VARIANTS)
        lines.append(f'| {seed} | {low:+.1f} / {high:+.1f} | '
                     f'{", ".join(f"{value:+.3f}" for value in coefficient)} | {cells} |')
    output = RESULTS if args.scenario == 'bias_step' else RESULTS.with_name(
        f'gyro_temperature_{args.scenario}.md')
    output.write_text('\n'.join(lines) + '\n')
    print('\n'.join(lines))


if __name__ == '__main__':
    main()
