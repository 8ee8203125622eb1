"""
The paper's position-error table on simulated hip walks, through evaluate's own code path.

For each scenario and seed: simulate the walk, write it as a bag, run ``evaluate_bag``
(raw / one-off / continuous / cold-start, each a replay of the calibration node's and the
dead-reckoning node's code) and collect the error as % of distance. Writes
bench/results/paper_table.md. Usage: ``python bench/bench_paper_table.py [--seeds 7]
[--no-known-step-length] [--scenarios A,B] [--calibration-params YAML] [--no-gesture]
[--output FILE]``;
the 2D-compass walks: ``--scenarios compass_2d_walk --seeds 16 --no-known-step-length
--calibration-params config/calibration_bodyguard.yaml --output
bench/results/paper_table_compass.md``.

Every walk is also evaluated with the wearer's leg length given to the dead reckoning
(``leg_length``, which a user measures with a tape; the default 0.92 m is the simulated
walkers' mean, and their legs spread +-8 %), and with ``step_length`` set to that walker's
mean step (distance / heel strikes), as a user sets it after walking a measured distance
(``--no-known-step-length`` skips both). The simulated trunk bounces as an inverted pendulum
over the leg (``person_motion.trunk_bounce``), so the step length can be told from the
acceleration and the cadence once the leg is known; on an open path a step-length error
does not cancel. The last table takes it out and leaves what the calibration and the
heading contribute.
"""
import argparse
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
import platform
import sys
import tempfile
import time

import numpy as np

REPO_ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO_ROOT))

SCENARIOS = ('hip_walk_loop', 'hip_out_and_back', 'hip_open_path')
COLUMNS = ('raw', 'one-off', 'continuous', 'cold-start', 'true calibration')
RESULTS = REPO_ROOT / 'bench' / 'results' / 'paper_table.md'


def evaluate_one(job):
    """
    Simulate one walk; return (scenario, seed, {variant: (error %, heading RMSE deg)}, ...).

    Then the same with the walker's leg length given and with its mean step length given,
    or two Nones when not asked.
    """
    from calib3d_ros.commands.evaluate import default_dead_reckoning_params, evaluate_bag
    from calib3d_ros.ros.simulated_bag import write_simulated_bag
    from calib3d_ros.simulation.scenarios import simulate_scenario

    scenario, seed, known_step_length, calibration_yaml, gesture = job
    calibration_params = None
    if calibration_yaml:
        from calib3d_ros.ros.bag_replay import parse_parameters_file
        calibration_params = parse_parameters_file(calibration_yaml)
    recording = simulate_scenario(scenario, seed, gesture=None if gesture else False)
    with tempfile.TemporaryDirectory() as folder:
        bag = Path(folder) / 'walk'
        write_simulated_bag(recording, bag)
        figures = _figures(evaluate_bag(bag, mode='pdr', with_truth=True, jobs=None,
                                        calibration_params=calibration_params))
        known = []
        if known_step_length:
            truth = recording.truth
            for name, value in (('leg_length', truth.extra['leg_length_m']),
                                ('step_length',
                                 truth.path_length / max(len(truth.step_times), 1))):
                params = dict(default_dead_reckoning_params())
                params[name] = value
                known.append(_figures(evaluate_bag(bag, mode='pdr', with_truth=True,
                                                   jobs=None, dead_reckoning_params=params,
                                                   calibration_params=calibration_params)))
        else:
            known = [None, None]
    return (scenario, seed, figures, *known)


def _figures(report):
    return {name: (report.variants[name].metrics.final_error_percent,
                   report.variants[name].metrics.heading_rmse_deg) for name in COLUMNS}


def _summary_rows(results, index):
    from calib3d_ros.commands.evaluate import PAPER_FIGURES

    lines = []
    for name in COLUMNS:
        errors = np.array([r[index][name][0] for r in results])
        headings = np.array([r[index][name][1] for r in results])
        lines.append(f'| {name} | {np.median(errors):.2f} | {np.percentile(errors, 95):.2f} | '
                     f'{errors.max():.2f} | {np.median(headings):.1f} | {PAPER_FIGURES[name]} |')
    return lines


def _per_walk_rows(results, index):
    return [f'| {scenario} | {seed} | ' + ' | '.join(f'{r[index][name][0]:.2f}'
                                                     for name in COLUMNS) + ' |'
            for r in results for scenario, seed in [r[:2]]]


def main(argv=None):
    """Run the walks on two workers and write the results table."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--seeds', type=int, default=7)
    parser.add_argument('--workers', type=int, default=2)
    parser.add_argument('--known-step-length', action=argparse.BooleanOptionalAction,
                        default=True,
                        help="also evaluate with each walker's leg length and mean step "
                             'length given (default on; the README quotes all tables)')
    parser.add_argument('--scenarios', default=','.join(SCENARIOS),
                        help='comma-separated simulation scenarios (default: the hip walks)')
    parser.add_argument('--calibration-params', default='', metavar='YAML',
                        help="calibration_node parameters, e.g. a board's config file")
    parser.add_argument('--gesture', action=argparse.BooleanOptionalAction, default=True,
                        help='start each hip walk with the calibration gesture (default); '
                             '--no-gesture: the wearer walks off at once')
    parser.add_argument('--output', default=str(RESULTS))
    args = parser.parse_args(argv)
    scenarios = tuple(name for name in args.scenarios.split(',') if name)

    started = time.monotonic()
    jobs = [(scenario, seed, args.known_step_length, args.calibration_params, args.gesture)
            for scenario in scenarios for seed in range(1, args.seeds + 1)]
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        results = list(pool.map(evaluate_one, jobs))
    flag = '' if args.known_step_length else ' --no-known-step-length'
    if scenarios != SCENARIOS:
        flag += f' --scenarios {args.scenarios}'
    if args.calibration_params:
        flag += f' --calibration-params {args.calibration_params}'
    if not args.gesture:
        flag += ' --no-gesture'
    lines = ["# The paper's position-error test on simulated hip walks", '',
             f'`python bench/bench_paper_table.py --seeds {args.seeds}{flag}` on '
             f'{platform.machine()} '
             f'/ Python {platform.python_version()}, {len(jobs)} walks ({", ".join(scenarios)}'
             f' x seeds 1..{args.seeds}), {time.monotonic() - started:.0f} s wall on a shared '
             '2-core machine.', '',
             'Each walk goes through `evaluate_bag`: raw = no calibration; one-off = what the '
             'calibration node learned in the first 60 s, frozen, applied to the whole walk; '
             'continuous = starts from that same calibration and keeps adapting; cold-start = '
             "continuous from nothing; true calibration = the simulator's own calibration, frozen "
             '(the floor the dead reckoning sets). Error = final horizontal position error '
             'as % of the true distance; heading = RMS error of the board heading.', '',
             '| variant | median error % | p95 error % | max error % | median heading RMSE deg '
             '| paper |', '|---|---|---|---|---|---|']
    lines += _summary_rows(results, 2)
    header = ['', '| scenario | seed | ' + ' | '.join(COLUMNS) + ' |',
              '|---|---|' + '---|' * len(COLUMNS)]
    lines += header + _per_walk_rows(results, 2)
    if args.known_step_length:
        for index, title, text in (
                (3, "## With the wearer's leg length known",
                 "The same walks with `leg_length` set to each walker's (the step length still "
                 "estimated, from the trunk's rise and the cadence)."),
                (4, "## With the walker's step length known",
                 "The same walks with `step_length` set to each walker's mean step "
                 '(distance / heel strikes), as after walking a measured distance once: '
                 'what is left is the calibration and the heading.')):
            lines += ['', title, '', text, '',
                      '| variant | median error % | p95 error % | max error % | median heading '
                      'RMSE deg | paper |', '|---|---|---|---|---|---|']
            lines += _summary_rows(results, index) + header + _per_walk_rows(results, index)
    Path(args.output).write_text('\n'.join(lines) + '\n')
    print('\n'.join(lines))
    return 0


if __name__ == '__main__':
    sys.exit(main())
