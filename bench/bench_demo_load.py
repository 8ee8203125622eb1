"""
The demo's live pipeline on a busy machine: what the dead reckoning's input queue depth buys.

Runs ``calib3d_ros demo --skip-variants`` (simulated board -> driver -> calibration node ->
dead reckoning, each its own process, over DDS) with ``--busy`` CPU-bound processes beside
it, once per ``input_queue_depth`` of dead_reckoning_node (the rest of
config/dead_reckoning.yaml unchanged), the depths alternating within each round. From each
run's report it takes the live position error, the ATE, how many calibrated IMU messages
the dead reckoning took of those the recorder got, the gaps in their stamps and the steps.

Usage: ``python bench/bench_demo_load.py [--busy 0 2] [--depths 5 200] [--rounds 2]``;
results in ``bench/results/demo_load.md``.
"""
import argparse
import multiprocessing
import os
from pathlib import Path
import re
import statistics
import subprocess
import sys
import tempfile
import time

import yaml

BENCH_DIR = Path(__file__).resolve().parent
REPO_ROOT = BENCH_DIR.parent
RESULTS_FILE = BENCH_DIR / 'results' / 'demo_load.md'
ERROR_LINE = re.compile(r'final error ([\d.]+) m = ([\d.]+) % of distance, ATE ([\d.]+) m')
INPUT_LINE = re.compile(r'dead-reckoning input: (\d+) calibrated IMU messages taken of (\d+) '
                        r'recorded .*; (\d+) gaps in their stamps, the longest ([\d.]+) s')
STEPS_LINE = re.compile(r'dead reckoning: \w+ tracking: (\d+) steps')


def busy_loop():
    """Spin forever: one core's worth of competing work."""
    while True:
        pass


def depth_params_file(directory, depth):
    """Write config/dead_reckoning.yaml with ``input_queue_depth`` set; return its path."""
    document = yaml.safe_load((REPO_ROOT / 'config' / 'dead_reckoning.yaml').read_text())
    document['/**']['ros__parameters']['input_queue_depth'] = int(depth)
    path = Path(directory) / f'dead_reckoning_depth{depth}.yaml'
    path.write_text(yaml.safe_dump(document))
    return path


def run_demo(params_file, output_dir):
    """Run the live demo; return the figures parsed from its report."""
    started = time.monotonic()
    completed = subprocess.run(
        [sys.executable, '-m', 'calib3d_ros', 'demo', '--skip-variants',
         '--dead-reckoning-params', str(params_file), '--output-dir', str(output_dir)],
        cwd=REPO_ROOT, capture_output=True, text=True, timeout=900)
    wall_s = time.monotonic() - started
    if completed.returncode != 0:
        raise RuntimeError(f'demo failed ({completed.returncode}):\n{completed.stderr[-2000:]}')
    report = (Path(output_dir) / 'report.md').read_text()
    error, inputs, steps = (ERROR_LINE.search(report), INPUT_LINE.search(report),
                            STEPS_LINE.search(report))
    if not (error and inputs):
        raise RuntimeError(f'unexpected report:\n{report}')
    taken, recorded = int(inputs.group(1)), int(inputs.group(2))
    return {'error_percent': float(error.group(2)), 'ate_m': float(error.group(3)),
            'taken': taken, 'recorded': recorded, 'not_received': recorded - taken,
            'gaps': int(inputs.group(3)), 'longest_gap_s': float(inputs.group(4)),
            'steps': int(steps.group(1)) if steps else None, 'wall_s': wall_s}


def main():
    """Run every (busy, depth) case; write the results table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--busy', type=int, nargs='+', default=[0, 2])
    parser.add_argument('--depths', type=int, nargs='+', default=[5, 200])
    parser.add_argument('--rounds', type=int, default=2)
    args = parser.parse_args()
    started = time.monotonic()
    rows = []
    with tempfile.TemporaryDirectory() as directory:
        files = {depth: depth_params_file(directory, depth) for depth in args.depths}
        for busy in args.busy:
            hogs = [multiprocessing.Process(target=busy_loop, daemon=True) for _ in range(busy)]
            for hog in hogs:
                hog.start()
            try:
                for round_index in range(args.rounds):
                    order = args.depths if round_index % 2 == 0 else args.depths[::-1]
                    for depth in order:
                        result = run_demo(files[depth], Path(directory) / 'demo')
                        result.update(busy=busy, depth=depth, round=round_index + 1)
                        print(result, flush=True)
                        rows.append(result)
            finally:
                for hog in hogs:
                    hog.terminate()
                    hog.join()
    write_results(rows, time.monotonic() - started, args)
    return 0


def write_results(rows, run_s, args):
    """Write bench/results/demo_load.md: every run, then the median per case."""
    load = os.getloadavg()
    lines = ['# The live demo on a busy machine', '',
             f'Written by `bench/bench_demo_load.py --busy {" ".join(map(str, args.busy))} '
             f'--depths {" ".join(map(str, args.depths))} --rounds {args.rounds}` on '
             f'{os.uname().machine} ({os.cpu_count()} CPUs), Python '
             f'{sys.version.split()[0]}, in {run_s:.0f} s; load average at the end '
             f'{load[0]:.1f}. "busy" = CPU-bound processes running beside the demo for the '
             'whole case; "not received" = calibrated IMU messages the recorder got and '
             'dead_reckoning_node did not; "gaps" = holes in the stamps the dead reckoning '
             'saw (lost messages, or the simulated driver clock jumping under /clock).', '',
             '| busy | input_queue_depth | round | live error % | ATE m | not received | '
             'gaps | longest gap s | steps | wall s |',
             '|---|---|---|---|---|---|---|---|---|---|']
    for row in rows:
        lines.append(f'| {row["busy"]} | {row["depth"]} | {row["round"]} | '
                     f'{row["error_percent"]:.2f} | {row["ate_m"]:.2f} | '
                     f'{row["not_received"]} | {row["gaps"]} | {row["longest_gap_s"]:.3f} | '
                     f'{row["steps"]} | {row["wall_s"]:.0f} |')
    lines += ['', '| busy | input_queue_depth | median live error % | median not received |',
              '|---|---|---|---|']
    for busy in args.busy:
        for depth in args.depths:
            case = [row for row in rows if row['busy'] == busy and row['depth'] == depth]
            lines.append(f'| {busy} | {depth} | '
                         f'{statistics.median(r["error_percent"] for r in case):.2f} | '
                         f'{statistics.median(r["not_received"] for r in case):.0f} |')
    RESULTS_FILE.write_text('\n'.join(lines) + '\n')
    print(f'wrote {RESULTS_FILE}')


if __name__ == '__main__':
    sys.exit(main())
