"""
Hip walks whose stops sway: the gyro bias and the position error, with and without sway.

The simulated walkers stand perfectly still at their stops unless told otherwise, and the
gyro calibrator learns its bias there. A person standing sways (postural sway;
``simulate_scenario(..., standing_sway_deg=...)``: pitch and roll by that amplitude at
0.23 / 0.31 Hz plus half of it at 0.61 / 0.53 Hz, yaw by half at 0.17 Hz). This runs the
paper table's three hip scenarios for N seeds: with still stops; with stops swaying 0.5 deg
(trunk rates of about 0.85 deg/s RMS) and 1 deg; and with 1 deg of sway and the gyro's
noise taken from the quietest rest only, as until session 15 (now also from the steps
between a segment's samples, which a sway barely changes: a walker who only ever stood
swaying has no quiet rest to compare with).
Per walk: the gyro bias error over the second half (median, against the truth at the logged
temperature), its error / 1-sigma, and the continuous variant's position error of
``evaluate`` (the dead reckoning's defaults). Writes bench/results/standing_sway.md.
Usage: ``python bench/bench_standing_sway.py [--seeds 4]``.
"""
import argparse
from concurrent.futures import ProcessPoolExecutor
import math
from pathlib import Path
import platform
import sys
import tempfile
import time

import numpy as np

REPO_ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO_ROOT))
sys.path.insert(0, str(REPO_ROOT / 'bench'))

RESULTS = REPO_ROOT / 'bench' / 'results' / 'standing_sway.md'
SCENARIOS = ('hip_walk_loop', 'hip_out_and_back', 'hip_open_path')
# (label, sway amplitude deg, the gyro noise from the quietest rest only)
CASES = (('still stops', 0.0, False), ('stops swaying 0.5 deg', 0.5, False),
         ('stops swaying 1 deg', 1.0, False),
         ('stops swaying 1 deg, noise from the quietest rest only', 1.0, True))


def run_one(job):
    """Return (case, scenario, seed, gyro late error, its error / sigma, continuous %)."""
    from bench_applied_calibration import bag_truth, sensor_ratios
    from calib3d_ros.commands.evaluate import evaluate_bag
    from calib3d_ros.estimation import gyro_calibration
    from calib3d_ros.ros.bag_replay import replay_bag
    from calib3d_ros.ros.simulated_bag import write_simulated_bag
    from calib3d_ros.simulation.scenarios import simulate_scenario

    label, sway_deg, quietest_only, scenario, seed = job
    calibrator = gyro_calibration.GyroCalibrator
    # A worker runs several jobs: the method is wrapped once and switched per job.
    if not hasattr(calibrator, 'bench_own_rest_mean_variance'):
        calibrator.bench_own_rest_mean_variance = calibrator._rest_mean_variance
    own = calibrator.bench_own_rest_mean_variance
    calibrator._rest_mean_variance = own if not quietest_only else (
        lambda self, segment: own(self, segment._replace(noise=math.inf)))
    recording = simulate_scenario(scenario, seed, standing_sway_deg=sway_deg)
    with tempfile.TemporaryDirectory() as folder:
        bag = Path(folder) / 'walk'
        write_simulated_bag(recording, bag)
        document, temperatures = bag_truth(bag)
        result = replay_bag(bag, None, keep_messages=False, keep_diagnostics=True)
        gyro = sensor_ratios(result, document, temperatures, ('gyro',))['gyro']
        report = evaluate_bag(bag, jobs=1).to_dict()
    continuous = report['variants']['continuous']['metrics']['final_error_percent']
    return label, scenario, seed, gyro[3], gyro[4], continuous


def main():
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--seeds', type=int, default=4)
    parser.add_argument('--workers', type=int, default=2)
    args = parser.parse_args()
    started = time.time()
    jobs = [(label, sway, quietest, scenario, seed) for label, sway, quietest in CASES
            for scenario in SCENARIOS for seed in range(1, args.seeds + 1)]
    with ProcessPoolExecutor(args.workers) as pool:
        results = list(pool.map(run_one, jobs))
    lines = [
        '# Hip walks whose stops sway', '',
        f'Measured {time.strftime("%Y-%m-%d %H:%M")} on {platform.machine()} '
        f'({platform.python_version()}) in {time.time() - started:.0f} s by '
        f'`python bench/bench_standing_sway.py --seeds {args.seeds}`; '
        f"{len(SCENARIOS) * args.seeds} walks per case (the paper table's hip scenarios), "
        'the dead reckoning with its defaults (no leg length given).', '',
        '| case | gyro bias error, 2nd half, median / max rad/s | gyro error / 1-sigma, median '
        '| continuous position error, median / p95 / max % |', '|---|---|---|---|']
    for label, _, _ in CASES:
        rows = [row for row in results if row[0] == label]
        errors = [row[3] for row in rows]
        ratios = [row[4] for row in rows]
        position = [row[5] for row in rows]
        lines.append(f'| {label} | {np.median(errors):.4f} / {max(errors):.4f} | '
                     f'{np.median(ratios):.2f} | {np.median(position):.2f} / '
                     f'{np.percentile(position, 95):.2f} / {max(position):.2f} |')
    lines += ['', '| case | walk | seed | gyro error rad/s | error / 1-sigma | continuous % |',
              '|---|---|---|---|---|---|']
    lines += [f'| {label} | {scenario} | {seed} | {error:.4f} | {ratio:.2f} | {cont:.2f} |'
              for label, scenario, seed, error, ratio, cont in results]
    RESULTS.write_text('\n'.join(lines) + '\n')
    print('\n'.join(lines))


if __name__ == '__main__':
    main()
