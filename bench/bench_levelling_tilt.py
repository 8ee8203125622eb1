"""
The levelled accelerometer's tilt against its 1-sigma, in the gyro's frame and its own.

A hip-worn accelerometer never sees another orientation: the node levels it from the gyro's
turn axis (turn_axis_leveling.py). Its offset then makes the calibrated specific force
point along the up the calibrated gyro measures while turning. This replays the paper
table's three hip scenarios for seeds 1-3, with still stops and with stops swaying 1 deg
(``simulate_scenario(..., standing_sway_deg=1)``), and compares the direction of the walk's
mean calibrated specific force (its last 30 s) with the truth, over the 1-sigma the levelled
offset gives across it:
- in the gyro's frame: the true up (the true accelerometer calibration, misalignment
  included) carried through the inverse of the true gyro matrix and the found gyro scale,
  which is what the levelling can reach;
- in the accelerometer's own frame (its symmetric calibration, as the demo's table).
The difference of the two is the gyro's misalignment to the accelerometer. Writes
bench/results/levelling_tilt.md. Usage: ``python bench/bench_levelling_tilt.py``.
"""
from concurrent.futures import ProcessPoolExecutor
import os
from pathlib import Path
import platform
import sys
import tempfile
import time

import numpy as np

REPO_ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO_ROOT))

RESULTS = REPO_ROOT / 'bench' / 'results' / 'levelling_tilt.md'
SCENARIOS = ('hip_walk_loop', 'hip_out_and_back', 'hip_open_path')
SEEDS = (1, 2, 3)
SWAYS_DEG = (0.0, 1.0)


def _unit(vector):
    return vector / np.linalg.norm(vector)


def _angle_deg(a, b):
    return float(np.degrees(np.arccos(np.clip(_unit(a) @ _unit(b), -1.0, 1.0))))


def run_one(job):
    """Return (sway, scenario, seed, own-frame deg, gyro-frame deg, 1-sigma deg) or None."""
    from calib3d_ros.commands.demo import read_recording
    from calib3d_ros.ros.bag_replay import replay_bag
    from calib3d_ros.ros.simulated_bag import write_simulated_bag
    from calib3d_ros.simulation.scenarios import simulate_scenario
    sway, scenario, seed = job
    recording = simulate_scenario(scenario, seed, standing_sway_deg=sway)
    with tempfile.TemporaryDirectory() as folder:
        bag = Path(folder) / 'walk'
        write_simulated_bag(recording, bag)
        result = replay_bag(bag, None, keep_messages=False)
        truth, _, _, recent = read_recording(bag)
    accel = result.estimates['accel']
    if not accel.extra.get('turn_axis'):
        return None
    true_accel, true_gyro = truth['accel'], truth['gyro']
    raw = recent['accel'].mean(axis=0) - np.asarray(true_accel.extra['offset_end'])
    found = recent['accel'].mean(axis=0) - accel.offset
    body_up = np.asarray(true_accel.matrix) @ raw
    own_up = np.asarray(true_accel.extra['symmetric_matrix']) @ raw
    gyro_up = np.asarray(result.estimates['gyro'].matrix) @ np.linalg.solve(
        np.asarray(true_gyro.matrix), body_up)
    unit = _unit(found)
    variance = np.diag(accel.offset_stddev ** 2)
    across = np.trace(variance) - unit @ variance @ unit
    sigma = float(np.degrees(np.sqrt(across) / np.linalg.norm(found)))
    return (sway, scenario, seed, _angle_deg(found, own_up), _angle_deg(found, gyro_up),
            sigma)


def main():
    """Run every walk in a pool, print and write the table."""
    started = time.perf_counter()
    jobs = [(sway, scenario, seed) for sway in SWAYS_DEG for scenario in SCENARIOS
            for seed in SEEDS]
    with ProcessPoolExecutor(max_workers=os.cpu_count()) as pool:
        rows = [row for row in pool.map(run_one, jobs) if row is not None]
    lines = ["# The levelled accelerometer's tilt against its 1-sigma", '',
             f'`python bench/bench_levelling_tilt.py`, {time.strftime("%Y-%m-%d")}, '
             f'{platform.machine()}, {time.perf_counter() - started:.0f} s. Tilt of the mean '
             'calibrated specific force over the last 30 s, deg; the ratio is error / '
             '1-sigma.', '',
             '| stops | scenario | seed | gyro frame | own frame | 1-sigma |',
             '|---|---|---|---|---|---|']
    for sway, scenario, seed, own, gyro, sigma in rows:
        lines.append(f'| sway {sway:g} deg | {scenario} | {seed} | {gyro:.2f} | {own:.2f} | '
                     f'{sigma:.2f} |')
    lines += ['', '| stops | walks | gyro frame, ratio RMS | own frame, ratio RMS |',
              '|---|---|---|---|']
    for sway in SWAYS_DEG:
        chosen = [row for row in rows if row[0] == sway]
        gyro = np.sqrt(np.mean([(row[4] / row[5]) ** 2 for row in chosen]))
        own = np.sqrt(np.mean([(row[3] / row[5]) ** 2 for row in chosen]))
        lines.append(f'| sway {sway:g} deg | {len(chosen)} | {gyro:.2f} | {own:.2f} |')
    RESULTS.write_text('\n'.join(lines) + '\n')
    print('\n'.join(lines))


if __name__ == '__main__':
    main()
