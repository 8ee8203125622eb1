"""
Benchmark: position error of dead reckoning for raw, one-off and continuous calibration.

Simulated hip walks (closed loop, out-and-back, open path; many seeds) run through the
calibration node's processor (``CalibrationProcessor.calibrate_imu`` / ``calibrate_mag``,
the array level of ``replay_bag``, so no bag I/O) and the DeadReckoning core the node runs.
Variants:

* raw: no calibration;
* one-off: the continuous calibration's estimates at ``--one-off`` seconds, frozen and applied
  from then on (the replay's one-off variant freezes the same processor at that time);
* continuous: the processor adapting all the time;
* true calibration: the simulator's truth applied, i.e. what a perfect calibrator gives: the
  floor of the dead reckoning itself.

Step length: the walker's mean step length (as after one calibration walk of known length),
so that the table measures the sensors; the Weinberg estimate (K = 0.48) is shown for the
continuous and true-calibration variants as well.

Then the foot-mounted real walks of ../shared/data (x-io gait tracking, MIT; OpenShoe,
ISC): closed-loop error as % of distance with the ZUPT INS (default ZuptConfig, one parameter
set for all walks; the distance is the estimate's own horizontal path length).

Run: ``PYTHONPATH=. .venv/bin/python bench/bench_dead_reckoning.py [--seeds 20]``; writes
bench/results/dead_reckoning.md. ``--foot-only`` measures only the foot-mounted walks (about
15 s) and prints their table without writing anything; with an explicit ``--output FILE`` it
replaces that table in FILE.
"""
import argparse
import copy
from multiprocessing import Pool
from pathlib import Path
import platform
import time

from calib3d_ros.navigation.dead_reckoning import DeadReckoningConfig, run_dead_reckoning
from calib3d_ros.navigation.evaluation import closed_loop_error, evaluate_trajectory
from calib3d_ros.navigation.zupt_ins import ZuptIns
from calib3d_ros.simulation.scenarios import heading_of, simulate_scenario
import numpy as np

REPO = Path(__file__).resolve().parents[1]

SCENARIOS = ('hip_walk_loop', 'hip_out_and_back', 'hip_open_path')
VARIANTS = ('raw', 'one-off', 'continuous', 'true calibration')
WEINBERG_VARIANTS = ('continuous', 'true calibration')
SHARED = REPO.parent / 'shared' / 'data'
STANDARD_GRAVITY = 9.80665


def calibrate_with_processor(recording, one_off_s):
    """Return continuous outputs, one-off outputs and the final processor states."""
    from calib3d_ros.ros.calibration_processor import CalibrationProcessor

    processor = CalibrationProcessor({'calibration_file': ''}, background=False,
                                     learn_batch=16)
    zero = np.zeros((3, 3))
    n = recording.imu_t.size
    accel = np.full((n, 3), np.nan)
    gyro = np.full((n, 3), np.nan)
    mag = np.full(recording.mag.shape, np.nan)
    snapshot = None
    mag_index = 0
    stamps = recording.imu_t + 1.0
    mag_stamps = recording.mag_t + 1.0
    start = stamps[0]
    for k in range(n):
        if snapshot is None and stamps[k] - start >= one_off_s:
            processor.flush()
            snapshot = copy.deepcopy(processor.estimates())
            freeze_index, freeze_mag_index = k, mag_index
        while mag_index < mag_stamps.size and mag_stamps[mag_index] <= stamps[k]:
            out = processor.calibrate_mag(mag_stamps[mag_index], 'imu_link',
                                          recording.mag[mag_index], zero)
            if out is not None:
                mag[mag_index] = out[0]
            mag_index += 1
        out = processor.calibrate_imu(stamps[k], 'imu_link', recording.accel[k],
                                      recording.gyro[k], zero, zero)
        if out is not None:
            accel[k], gyro[k] = out[0], out[1]
    processor.flush()
    states = {s: c.calibrator.state for s, c in processor.channels.items()}
    one_off = (accel.copy(), gyro.copy(), mag.copy())
    if snapshot is not None:
        one_off[0][freeze_index:] = snapshot['accel'].apply(recording.accel[freeze_index:])
        one_off[1][freeze_index:] = snapshot['gyro'].apply(recording.gyro[freeze_index:])
        dim = snapshot['mag'].dim
        one_off[2][freeze_mag_index:, :dim] = snapshot['mag'].apply(
            recording.mag[freeze_mag_index:, :dim])
    processor.close()
    return (accel, gyro, mag), one_off, states


def true_calibration_outputs(recording):
    cal = recording.true_calibration
    mag = recording.mag.copy()
    dim = cal['mag'].dim
    mag[:, :dim] = cal['mag'].apply(recording.mag[:, :dim])
    return cal['accel'].apply(recording.accel), cal['gyro'].apply(recording.gyro), mag


def run_walk(job):
    """Run every variant on one simulated walk; return its metrics."""
    name, seed, one_off_s = job
    started = time.perf_counter()
    recording = simulate_scenario(name, seed)
    truth = recording.truth
    continuous, one_off, states = calibrate_with_processor(recording, one_off_s)
    inputs = {'raw': (recording.accel, recording.gyro, recording.mag), 'one-off': one_off,
              'continuous': continuous, 'true calibration': true_calibration_outputs(recording)}
    declination = np.radians(recording.metadata['declination_deg'])
    walker_step = recording.path_length_m / max(1, truth.step_times.size)
    true_heading = heading_of(truth)
    rows = {}
    for variant, (accel, gyro, mag) in inputs.items():
        lengths = [('walker', walker_step)]
        if variant in WEINBERG_VARIANTS:
            lengths.append(('weinberg', 0.0))
        for label, step_length in lengths:
            config = DeadReckoningConfig(declination_rad=declination, step_length=step_length)
            positions, headings, _ = run_dead_reckoning(recording.imu_t, accel, gyro,
                                                        recording.mag_t, mag, config)
            metrics = evaluate_trajectory(recording.imu_t, positions, truth.t, truth.position,
                                          headings, true_heading)
            rows[(variant, label)] = (metrics.final_error_percent, metrics.heading_rmse_deg,
                                      metrics.ate_m, metrics.distance_m)
    return name, seed, rows, states, time.perf_counter() - started


def foot_walks():
    """Return closed-loop metrics of the ZUPT INS on the real foot-mounted walks."""
    walks = []
    for name in ('short_walk', 'long_walk'):
        path = SHARED / 'xio_gait_tracking' / f'{name}.csv'
        if path.exists():
            data = np.loadtxt(path, delimiter=',', skiprows=1)
            walks.append((f'x-io {name}', data[:, 0], data[:, 4:7] * STANDARD_GRAVITY,
                          np.radians(data[:, 1:4]),
                          {'short_walk': '0.33 % (82 mm)', 'long_walk': '0.70 % (421 mm)'}[name]))
    for name in ('Measurement_100521_2', 'Measurement_100521_30'):
        path = SHARED / 'openshoe_microstrain_loops' / f'{name}_data_inert.txt'
        if path.exists():
            tokens = path.read_text().split()[32:]
            rows = np.array(tokens[:len(tokens) // 17 * 17]).reshape(-1, 17)
            t = rows[:, 10].astype(float)
            walks.append((f'OpenShoe {name}', t - t[0], rows[:, 1:4].astype(float)
                          * STANDARD_GRAVITY, rows[:, 4:7].astype(float), 'returned within 1 cm'))
    results = []
    for label, t, accel, gyro, reference in walks:
        ins = ZuptIns()
        positions = np.empty((t.size, 3))
        for k in range(t.size):
            ins.update_imu(t[k], accel[k], gyro[k])
            positions[k] = ins.position
        full = closed_loop_error(positions)
        horizontal = closed_loop_error(positions, horizontal=True)
        results.append((label, full.distance_m, full.final_error_m, full.final_error_percent,
                        horizontal.final_error_percent, ins.step_count, ins.zaru_updates,
                        reference))
    return results


def summarise(values):
    values = np.asarray(values, dtype=float)
    return np.median(values), np.percentile(values, 95)


def write_report(path, walks, foot, args, wall_s):
    lines = ['# Dead reckoning: position error by calibration variant', '',
             f'Measured {time.strftime("%Y-%m-%d %H:%M")} on {platform.machine()} '
             f'({platform.python_version()}), {args.seeds} seeds per scenario, '
             f'{args.workers} workers, wall time {wall_s:.0f} s (shared, noisy machine).',
             '', 'Run: `PYTHONPATH=. .venv/bin/python bench/bench_dead_reckoning.py`. '
             'Method in the script docstring: simulated iNEMO board on the hip, the '
             "calibration node's processor at array level (what `replay_bag` runs, without "
             'the bag I/O), the DeadReckoning core of `dead_reckoning_node`. One-off = the '
             f'continuous estimates at {args.one_off:.0f} s, frozen. Errors are horizontal, '
             '% of the true distance travelled; heading = RMS error of the board heading.',
             '']
    unchanged = all(w[2][('continuous', 'walker')] == w[2][('raw', 'walker')] for w in walks)
    if unchanged:
        lines += ['**Reading.** Continuous and one-off equal raw on every walk: the online '
                  'calibrator accepted no calibration during these hip walks (end states '
                  'below), so the processor passed the raw values through. The "true '
                  'calibration" rows are what the dead reckoning achieves once the '
                  'calibration is right; they are the figures the continuous variant can '
                  'reach.', '']
    groups = [(name, [w for w in walks if w[0] == name]) for name in SCENARIOS]
    groups.append(('all hip walks', walks))
    paper = {'raw': '10 %', 'one-off': '3 %', 'continuous': '1.5-2 %',
             'true calibration': '-'}
    for title, group in groups:
        lines += [f'## {title} ({len(group)} walks)', '',
                  '| variant | step length | median error % | p95 error % | median heading '
                  'RMSE deg | median ATE m | paper |', '|---|---|---|---|---|---|---|']
        for variant in VARIANTS:
            for label in ('walker', 'weinberg'):
                key = (variant, label)
                if key not in group[0][2]:
                    continue
                errors = [w[2][key][0] for w in group]
                headings = [w[2][key][1] for w in group]
                ates = [w[2][key][2] for w in group]
                median, p95 = summarise(errors)
                lines.append(f'| {variant} | {label} | {median:.2f} | {p95:.2f} | '
                             f'{np.median(headings):.2f} | {np.median(ates):.2f} | '
                             f'{paper[variant] if label == "walker" else ""} |')
        lines.append('')
    states = {}
    for walk in walks:
        for sensor, state in walk[3].items():
            states.setdefault(sensor, {}).setdefault(state, 0)
            states[sensor][state] += 1
    lines += ['## Calibrator state at the end of the continuous runs', '',
              '| sensor | states (walks) |', '|---|---|']
    for sensor, counts in sorted(states.items()):
        lines.append(f'| {sensor} | ' + ', '.join(f'{s}: {n}' for s, n in sorted(
            counts.items())) + ' |')
    lines.append('')
    path.write_text('\n'.join(lines + foot_section(foot)))


FOOT_HEADING = '## Foot-mounted real walks (ZUPT INS, closed loop)'


def foot_section(foot, note=''):
    lines = [FOOT_HEADING, '']
    if note:
        lines += [note, '']
    lines += ['| walk | distance m | final error m | error % (3D) | error % (horizontal) | '
              'stance phases | standstill blocks (ZARU) | authors / source |',
              '|---|---|---|---|---|---|---|---|']
    for label, distance, final, percent, horizontal, steps, zaru, reference in foot:
        lines.append(f'| {label} | {distance:.1f} | {final:.3f} | {percent:.2f} | '
                     f'{horizontal:.2f} | {steps} | {zaru} | {reference} |')
    lines += ['', 'Goals (issue 6): hip continuous median <= 1 %, p95 <= 1.5 %; raw about '
              '10 %; foot-mounted closed loop <= 0.7 %.', '']
    return lines


def main():
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--seeds', type=int, default=20)
    parser.add_argument('--workers', type=int, default=2)
    parser.add_argument('--one-off', type=float, default=60.0)
    parser.add_argument('--output', default=None,
                        help='results file (default bench/results/dead_reckoning.md; with '
                        '--foot-only nothing is written unless this is given)')
    parser.add_argument('--foot-only', action='store_true',
                        help='measure only the foot-mounted walks (the hip walks take many '
                        'minutes) and print their table')
    args = parser.parse_args()
    if args.foot_only:
        note = f'Re-measured alone on {time.strftime("%Y-%m-%d %H:%M")} (`--foot-only`).'
        section = '\n'.join(foot_section(foot_walks(), note))
        if args.output is not None:
            # Only into a file named on purpose: the default report stays whole and consistent.
            output = Path(args.output)
            head = output.read_text().split(FOOT_HEADING)[0] if output.exists() else ''
            output.write_text(head + section)
        print(section)
        return
    output = Path(args.output or REPO / 'bench' / 'results' / 'dead_reckoning.md')
    started = time.perf_counter()
    jobs = [(name, seed, args.one_off) for name in SCENARIOS for seed in range(args.seeds)]
    walks = []
    with Pool(args.workers) as pool:
        for walk in pool.imap_unordered(run_walk, jobs):
            walks.append(walk)
            print(f'{len(walks)}/{len(jobs)} {walk[0]} seed {walk[1]}: continuous '
                  f'{walk[2][("continuous", "walker")][0]:.2f} %, raw '
                  f'{walk[2][("raw", "walker")][0]:.2f} % ({walk[4]:.0f} s)', flush=True)
    walks.sort(key=lambda w: (w[0], w[1]))
    foot = foot_walks()
    output.parent.mkdir(parents=True, exist_ok=True)
    write_report(output, walks, foot, args, time.perf_counter() - started)
    print(output.read_text())


if __name__ == '__main__':
    main()
