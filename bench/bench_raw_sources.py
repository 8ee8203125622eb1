"""
Benchmark: what makes the raw (uncalibrated) hip walks so far off, one error source at a time.

The paper reports about 10 % of distance without calibration; the simulated hip walks give
about 40 %. This runs the raw variant alone (``replay --variant raw --dead-reckoning``, the
package's dead-reckoning parameters) on the paper table's 21 hip walks five times: as
simulated; with the magnetometer's hard iron replaced by the one ST's iNEMO demo hard-codes
for its board (3 / 13 / 0.2 uT, SENSORS.md); with the gyro's zero-rate offset taken out; with
both; and with that hard iron and the attitude filter's compass gates opened. Error = final
horizontal position error as % of the walked distance.

Run: ``PYTHONPATH=. .venv/bin/python bench/bench_raw_sources.py`` (about 6 minutes on two
workers); writes bench/results/raw_sources.md, or ``--output FILE``.
"""
import argparse
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
import platform
import tempfile
import time

from calib3d_ros.simulation.scenarios import HIP_WALK_SCENARIOS as SCENARIOS
import numpy as np

REPO = Path(__file__).resolve().parents[1]
INEMO_DEMO_HARD_IRON_T = np.array([3e-6, 13e-6, 0.2e-6])
CASES = ('as simulated', "the iNEMO demo's hard iron", 'gyro zero-rate offset removed',
         "the iNEMO demo's hard iron, gyro offset removed",
         "the iNEMO demo's hard iron, compass gates open")
# The attitude filter's disturbance gates, opened: an uncalibrated compass's magnitude and
# inclination swing with the heading, so the gates reject most of it and the heading is the
# raw gyro's.
OPEN_GATES = {'mag_magnitude_gate': 1.0, 'mag_inclination_gate': 1.5}


def final_error_percent(end_xy, recording):
    """Return the distance from ``end_xy`` to the walk's true end, % of the walked distance."""
    truth = recording.truth.position
    travelled = truth[-1, :2] - truth[0, :2]
    return 100.0 * float(np.linalg.norm(np.asarray(end_xy) - travelled)) \
        / recording.truth.path_length


def raw_replay_error_percent(recording, dead_reckoning_params):
    """Return ``final_error_percent`` of the raw variant, replayed from a bag of ``recording``."""
    from calib3d_ros.ros.bag_replay import replay_bag
    from calib3d_ros.ros.simulated_bag import write_simulated_bag

    with tempfile.TemporaryDirectory() as folder:
        bag = Path(folder) / 'walk'
        write_simulated_bag(recording, bag)
        result = replay_bag(bag, variant='raw', dead_reckoning=True, keep_messages=True,
                            dead_reckoning_params=dead_reckoning_params)
    end = result.odom[-1].pose.pose.position
    return final_error_percent((end.x, end.y), recording)


def raw_error(job):
    """Return (case, final error % of distance) of one walk's raw variant."""
    from calib3d_ros.commands.evaluate import default_dead_reckoning_params
    from calib3d_ros.simulation.scenarios import simulate_scenario

    scenario, seed, case = job
    recording = simulate_scenario(scenario, seed)
    if 'hard iron' in case:
        recording.mag = (recording.mag - recording.true_calibration['mag'].offset
                         + INEMO_DEMO_HARD_IRON_T)
    if 'offset removed' in case:
        recording.gyro = recording.gyro - recording.true_calibration['gyro'].offset
    params = dict(default_dead_reckoning_params())
    if 'gates open' in case:
        params['filter'] = dict(params.get('filter') or {}, **OPEN_GATES)
    return case, raw_replay_error_percent(recording, params)


def main(argv=None):
    """Run the four cases and write the table."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--seeds', type=int, default=7)
    parser.add_argument('--workers', type=int, default=2)
    parser.add_argument('--output', default=str(REPO / 'bench' / 'results' / 'raw_sources.md'))
    args = parser.parse_args(argv)
    started = time.monotonic()
    jobs = [(scenario, seed, case) for case in CASES for scenario in SCENARIOS
            for seed in range(1, args.seeds + 1)]
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        results = list(pool.map(raw_error, jobs))
    lines = ['# Raw hip walks: the error sources one at a time', '',
             f'Measured {time.strftime("%Y-%m-%d %H:%M")} on {platform.machine()} '
             f'({platform.python_version()}) in {time.monotonic() - started:.0f} s by '
             f'`PYTHONPATH=. .venv/bin/python bench/bench_raw_sources.py --seeds {args.seeds}`'
             f': {len(SCENARIOS) * args.seeds} walks per case, the raw variant only.', '',
             '| case | median error % | p95 error % | max error % |', '|---|---|---|---|']
    for case in CASES:
        errors = np.array([error for name, error in results if name == case])
        lines.append(f'| {case} | {np.median(errors):.1f} | {np.percentile(errors, 95):.1f} '
                     f'| {errors.max():.1f} |')
    lines += ['', 'The paper: about 10 % without calibration.']
    Path(args.output).write_text('\n'.join(lines) + '\n')
    print('\n'.join(lines))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
