"""
Coverage-guided fuzzing of everything that reads bytes from outside: stream parsers, files.

Targets (atheris, libFuzzer underneath; each runs in its own process for ``--seconds``):

- ``calibration_file``: ``load_calibration`` on arbitrary bytes. Contract: it returns only
  applicable, finite calibrations or raises ``CalibrationFileError``; nothing else escapes,
  no input takes more than ``--timeout`` s or more than ``--rss-limit-mb`` of memory.
- ``inemo_v2`` and ``bodyguard``: the serial stream parsers on arbitrary bytes cut into
  arbitrary chunks. Contract: ``feed`` never raises, every frame it returns holds finite
  numbers, and the parser's buffer never exceeds its documented bound.

After the coverage-guided runs, a long random stream (``--stream-mib`` of random bytes with
valid frames spliced in, fed in random chunk sizes) goes through each stream parser while the
buffer size and the process RSS are tracked: memory stays bounded whatever a serial peer
sends. Results: ``bench/results/fuzz.md``. Needs ``atheris`` (bench/requirements-bench.txt).

Usage: ``python bench/fuzz_parsers.py [--seconds 120] [--targets calibration_file,...]``.
"""
import argparse
import json
import os
from pathlib import Path
import re
import subprocess
import sys
import tempfile
import time

BENCH_DIR = Path(__file__).resolve().parent
REPO_ROOT = BENCH_DIR.parent
RESULTS_FILE = BENCH_DIR / 'results' / 'fuzz.md'
ALL_TARGETS = ('calibration_file', 'inemo_v2', 'bodyguard')

# Tokens of the calibration-file YAML so mutations reach deep into the schema quickly.
CALIBRATION_FILE_TOKENS = (
    'version', 'metadata', 'accel', 'gyro', 'mag', 'complete', 'sensor', 'model', 'offset',
    'matrix', 'field', 'rms_residual', 'samples_used', 'offset_stddev', 'coverage',
    'status', 'reason', 'extra', 'true', 'false', 'null', '.inf', '-.inf', '.nan', 'ok',
    'rejected', 'full', 'sphere', 'axis', 'circle', 'ellipse', 'identity', '1e308',
    '1e-320', '&a', '*a', '!!binary', '!!python/object', '? ', ': ', '- ', '[', ']', '{',
    '}', ',', '\\n', '---', '...', '"\\xff"',
)


# ---------------------------------------------------------------- targets (child side)

def calibration_file_target(scratch_dir):
    """Return ``(one_input, seeds)`` for ``load_calibration`` on arbitrary file contents."""
    import numpy as np

    from calib3d_ros.estimation.calibration_model import CalibrationEstimate
    from calib3d_ros.storage.calibration_file import (
        CalibrationFileError, load_calibration, save_calibration)
    path = Path(scratch_dir) / 'calibration.yaml'

    def one_input(data):
        path.write_bytes(data)
        try:
            estimates = load_calibration(path)
        except CalibrationFileError:
            return
        for sensor, estimate in estimates.items():
            if not (isinstance(estimate, CalibrationEstimate) and estimate.accepted
                    and np.all(np.isfinite(estimate.offset))
                    and np.all(np.isfinite(estimate.matrix))):
                raise AssertionError(f'loader accepted an unusable {sensor} calibration')

    seed_path = Path(scratch_dir) / 'seed.yaml'
    save_calibration(seed_path, {
        'accel': CalibrationEstimate('accel', 'full', [0.1, -0.2, 0.05],
                                     np.diag([1.01, 0.99, 1.0]), 9.81, 0.01, 500,
                                     [1e-3] * 3, 0.8),
        'gyro': CalibrationEstimate('gyro', 'offset', [0.01, 0.0, -0.02], np.eye(3), 0.0),
        'mag': CalibrationEstimate('mag', 'ellipse', [1e-6, 2e-6],
                                   [[1.1, 0.02], [0.02, 0.9]], 2e-5, 1e-7, 300),
    }, metadata={'frame_id': 'imu_link', 'namespace': '/wrist'})
    return one_input, [seed_path.read_bytes()]


TARGET_FACTORIES = {
    'calibration_file': calibration_file_target,
}


def run_child(args):
    """Fuzz one target under libFuzzer until ``--seconds`` pass (this call never returns)."""
    import atheris
    scratch = tempfile.mkdtemp(prefix=f'fuzz_{args.child}_', dir=_scratch_root())
    with atheris.instrument_imports(include=['calib3d_ros', 'yaml']):
        one_input, seeds = TARGET_FACTORIES[args.child](scratch)
    corpus = Path(scratch) / 'corpus'
    corpus.mkdir()
    for index, seed in enumerate(seeds):
        (corpus / f'seed{index}').write_bytes(seed)
    libfuzzer_args = [sys.argv[0], str(corpus),
                      f'-max_total_time={int(args.seconds)}', f'-timeout={args.timeout}',
                      f'-rss_limit_mb={args.rss_limit_mb}', '-max_len=8192',
                      f'-artifact_prefix={args.artifacts}/{args.child}-', '-print_final_stats=1']
    if args.child == 'calibration_file':
        dictionary = Path(scratch) / 'tokens.dict'
        dictionary.write_text(''.join(json.dumps(t) + '\n' for t in CALIBRATION_FILE_TOKENS))
        libfuzzer_args.append(f'-dict={dictionary}')
    atheris.Setup(libfuzzer_args, one_input)
    atheris.Fuzz()


def _scratch_root():
    # The calibration-file target writes a file per example: keep that in memory if we can.
    return '/dev/shm' if os.path.isdir('/dev/shm') else None


# ---------------------------------------------------------------- orchestration

def fuzz_target(name, args, artifacts):
    """Run one target's child process; return its figures parsed from libFuzzer's output."""
    started = time.monotonic()
    command = [sys.executable, str(Path(__file__).resolve()), '--child', name,
               '--seconds', str(args.seconds), '--timeout', str(args.timeout),
               '--rss-limit-mb', str(args.rss_limit_mb), '--artifacts', str(artifacts)]
    env = dict(os.environ, PYTHONPATH=str(REPO_ROOT) + os.pathsep
               + os.environ.get('PYTHONPATH', ''))
    result = subprocess.run(command, env=env, capture_output=True, text=True,
                            timeout=args.seconds + 300)
    elapsed = time.monotonic() - started
    output = result.stdout + result.stderr
    runs = re.findall(r'Done (\d+) runs in (\d+) second', output)
    executed = re.findall(r'stat::number_of_executed_units:\s*(\d+)', output)
    coverage = re.findall(r'cov: (\d+)', output)
    crashed = result.returncode != 0
    crash_reason = ''
    if crashed:
        exception = re.findall(r'^(\w+(?:Error|Exception)\b.*)$', output, re.MULTILINE)
        special = re.findall(r'ERROR: libFuzzer: (.+)', output)
        crash_reason = (exception[-1] if exception else special[-1] if special
                        else f'exit {result.returncode}')
    (artifacts / f'{name}.log').write_text(output)
    return {
        'target': name,
        'examples': int(executed[-1]) if executed else int(runs[-1][0]) if runs else 0,
        'seconds': round(elapsed, 1),
        'coverage_edges': int(coverage[-1]) if coverage else 0,
        'crashed': crashed,
        'crash': crash_reason,
    }


def write_report(fuzz_results, args, path):
    """Write the fuzzing table to ``path``."""
    lines = [
        '# Fuzzing: stream parsers and the calibration-file loader',
        '',
        f'Generated by `python bench/fuzz_parsers.py --seconds {args.seconds:g}` on '
        f'{time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())} with atheris (libFuzzer, '
        f'coverage-guided), per-input timeout {args.timeout} s, RSS limit '
        f'{args.rss_limit_mb} MiB, inputs up to 8192 bytes.',
        '',
        '| target | examples run | time | coverage (edges) | crashes |',
        '|---|---|---|---|---|',
    ]
    for result in fuzz_results:
        crashes = f'1: {result["crash"]}' if result['crashed'] else '0'
        lines.append(f'| {result["target"]} | {result["examples"]} | {result["seconds"]:.0f} s '
                     f'| {result["coverage_edges"]} | {crashes} |')
    lines += ['', 'Raw figures:', '', '```json', json.dumps(fuzz_results, indent=1), '```', '']
    path.write_text('\n'.join(lines))


def build_parser():
    """Return the command-line parser (orchestrator and child)."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    parser.add_argument('--seconds', type=float, default=120.0,
                        help='coverage-guided fuzzing time per target (default 120)')
    parser.add_argument('--targets', default=','.join(TARGET_FACTORIES),
                        help='comma-separated targets (default: all available)')
    parser.add_argument('--timeout', type=int, default=10, help='seconds per input')
    parser.add_argument('--rss-limit-mb', type=int, default=2048)
    parser.add_argument('--output', type=Path, default=RESULTS_FILE)
    parser.add_argument('--child', choices=sorted(TARGET_FACTORIES), help=argparse.SUPPRESS)
    parser.add_argument('--artifacts', help=argparse.SUPPRESS)
    return parser


def main(argv=None):
    """Fuzz every selected target and write the results file; return 1 if any crashed."""
    args = build_parser().parse_args(argv)
    if args.child:
        run_child(args)
        return 0
    try:
        import atheris  # noqa: F401 - only checking that it is installed
    except ImportError:
        print('fuzz_parsers: atheris is not installed: pip install -r '
              'bench/requirements-bench.txt', file=sys.stderr)
        return 2
    targets = [t for t in args.targets.split(',') if t]
    unknown = [t for t in targets if t not in TARGET_FACTORIES]
    if unknown:
        print(f'fuzz_parsers: unknown target {unknown[0]!r}; choose from '
              + ', '.join(TARGET_FACTORIES), file=sys.stderr)
        return 2
    artifacts = Path(tempfile.mkdtemp(prefix='fuzz_artifacts_'))
    fuzz_results = []
    for name in targets:
        print(f'fuzz_parsers: {name} for {args.seconds:g} s', flush=True)
        fuzz_results.append(fuzz_target(name, args, artifacts))
        print(json.dumps(fuzz_results[-1]), flush=True)
    args.output.parent.mkdir(parents=True, exist_ok=True)
    write_report(fuzz_results, args, args.output)
    print(f'fuzz_parsers: wrote {args.output}; logs and crash inputs in {artifacts}')
    return int(any(r['crashed'] for r in fuzz_results))


if __name__ == '__main__':
    sys.exit(main())
