"""
Gyro bias on the simulated hip walks: acceptance time, error vs truth, honesty of sigma.

Feeds GyroCalibrator the raw gyro with the raw accel and mag (on a hip walk the accel
calibrator rightly rejects, so that is what the node passes on) over hip_walk_loop,
hip_out_and_back and hip_open_path, and writes bench/results/gyro_walk.md.

    PYTHONPATH=. python bench/bench_gyro_walk.py [--seeds 5]
"""
import argparse
from pathlib import Path
import time

from calib3d_ros.estimation.calibrator_config import CalibratorConfig
from calib3d_ros.estimation.gyro_calibration import GyroCalibrator
from calib3d_ros.simulation.scenarios import HIP_WALK_SCENARIOS as SCENARIOS, simulate_scenario
import numpy as np

DEG = np.pi / 180.0
CHECK_AT_S = 63.0  # 60 s of walking after the 3 s the simulated person stands first


def true_bias(recording, index):
    """Return the simulated gyro bias at sample ``index`` (temperature drift included)."""
    truth = recording.true_calibration['gyro']
    drift = np.asarray(truth.extra['offset_per_kelvin'])
    return truth.offset + drift * (recording.temperature_c[index]
                                   - truth.extra['reference_temperature_c'])


def run(name, seed):
    """Return first-accept time, error and sigma at 60 s of walking, cost per sample."""
    recording = simulate_scenario(name, seed)
    calibrator = GyroCalibrator(CalibratorConfig.default('gyro'))
    mag_index = np.searchsorted(recording.mag_t, recording.imu_t, side='right') - 1
    first_accept, at_check, cost = None, None, 0.0
    for index, t in enumerate(recording.imu_t):
        mag = recording.mag[mag_index[index]] if mag_index[index] >= 0 else None
        start = time.perf_counter()
        calibrator.add_sample(t, recording.gyro[index],
                              accel_calibrated=recording.accel[index], mag_calibrated=mag)
        accepted = calibrator.update(t)
        cost += time.perf_counter() - start
        if accepted and first_accept is None:
            first_accept = t
        if at_check is None and t >= CHECK_AT_S:
            estimate = calibrator.estimate
            at_check = ((estimate.offset - true_bias(recording, index)) / DEG,
                        estimate.offset_stddev / DEG)
    return first_accept, at_check[0], at_check[1], cost / recording.imu_t.size * 1e6


def main():
    """Run every scenario and seed, write the Markdown table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--seeds', type=int, default=5)
    args = parser.parse_args()
    lines = ['# Gyro bias on simulated hip walks', '',
             'Raw gyro + raw accel + raw mag into GyroCalibrator (defaults). Error and 1-sigma '
             'after 60 s of walking, deg/s, vs the temperature-drifting simulated bias.', '',
             '| scenario | seed | accepted at s | error x, y, z | sigma x, y, z | us/sample |',
             '|---|---|---|---|---|---|']
    ratios, costs, errors = [], [], []
    for name in SCENARIOS:
        for seed in range(1, args.seeds + 1):
            first, error, sigma, cost = run(name, seed)
            ratios.append(error / sigma)
            errors.append(np.abs(error))
            costs.append(cost)
            lines.append(f'| {name} | {seed} | {first:.1f} | '
                         + ', '.join(f'{v:+.3f}' for v in error) + ' | '
                         + ', '.join(f'{v:.3f}' for v in sigma) + f' | {cost:.0f} |')
    ratios, errors = np.array(ratios), np.array(errors)
    lines += ['', '- error/sigma RMS per axis: '
              + ', '.join(f'{v:.2f}' for v in np.sqrt(np.mean(ratios ** 2, axis=0))),
              '- max |error| per axis: ' + ', '.join(f'{v:.3f}' for v in errors.max(axis=0)),
              f'- cost per sample (add_sample + update), median: {np.median(costs):.0f} us']
    out = Path(__file__).resolve().parent / 'results' / 'gyro_walk.md'
    out.write_text('\n'.join(lines) + '\n')
    print('\n'.join(lines))


if __name__ == '__main__':
    main()
