"""
Benchmark: closed-loop error of the foot-mounted dead reckoning (ZUPT INS) on real walks.

The foot-mounted real walks of ../shared/data (x-io gait tracking, MIT; OpenShoe, ISC):
closed-loop error as % of distance with the ZUPT INS (default ZuptConfig, one parameter set
for all walks; the distance is the estimate's own horizontal path length), in 3D and
horizontally, with the stance phases and the standstill blocks the zero angular rate update
used.

The hip-worn walks and their three calibration variants are measured through ``evaluate``'s
own code path by ``bench/bench_paper_table.py`` (``--known-step-length`` adds the walker's
step length given, which this benchmark used to measure on an array-level copy of that path).

Run: ``PYTHONPATH=. .venv/bin/python bench/bench_dead_reckoning.py`` (about 15 s); writes
bench/results/dead_reckoning.md, or ``--output FILE``; ``--print-only`` writes nothing.
"""
import argparse
from pathlib import Path
import platform
import time

from calib3d_ros.navigation.evaluation import closed_loop_error
from calib3d_ros.navigation.zupt_ins import ZuptIns
import numpy as np

REPO = Path(__file__).resolve().parents[1]

SHARED = REPO.parent / 'shared' / 'data'
STANDARD_GRAVITY = 9.80665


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


def foot_section(foot, note=''):
    lines = ['## Foot-mounted real walks (ZUPT INS, closed loop)', '']
    if note:
        lines += [note, '']
    lines += ['| walk | distance m | final error m | error % (3D) | error % (horizontal) | '
              'stance phases | standstill blocks (ZARU) | authors / source |',
              '|---|---|---|---|---|---|---|---|']
    for label, distance, final, percent, horizontal, steps, zaru, reference in foot:
        lines.append(f'| {label} | {distance:.1f} | {final:.3f} | {percent:.2f} | '
                     f'{horizontal:.2f} | {steps} | {zaru} | {reference} |')
    lines += ['', 'Goal (issue 6): foot-mounted closed loop <= 0.7 % of distance. The hip-worn '
              'walks: `paper_table.md`.', '']
    return lines


def main():
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--output', default=str(REPO / 'bench' / 'results' / 'dead_reckoning.md'))
    parser.add_argument('--print-only', action='store_true', help='print, write nothing')
    args = parser.parse_args()
    started = time.perf_counter()
    foot = foot_walks()
    note = (f'Measured {time.strftime("%Y-%m-%d %H:%M")} on {platform.machine()} '
            f'({platform.python_version()}) in {time.perf_counter() - started:.0f} s by '
            '`PYTHONPATH=. .venv/bin/python bench/bench_dead_reckoning.py`.')
    text = '\n'.join(['# Dead reckoning: foot-mounted real walks', ''] + foot_section(foot, note))
    if not args.print_only:
        Path(args.output).write_text(text)
    print(text)


if __name__ == '__main__':
    main()
