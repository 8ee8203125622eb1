"""
Run every benchmark of the package, one after the other, and list the results files.

Each ``bench/bench_*.py`` writes its own Markdown file into ``bench/results/``; the README
quotes those files. Usage: ``python bench/run_all.py [name ...]`` (names without ``bench_``).
"""
from pathlib import Path
import subprocess
import sys
import time

BENCH_DIR = Path(__file__).resolve().parent


def main(argv):
    """Run the selected (default: all) benchmark scripts; return the number that failed."""
    scripts = sorted(BENCH_DIR.glob('bench_*.py'))
    if argv:
        scripts = [s for s in scripts if s.stem[len('bench_'):] in argv]
    failures = 0
    for script in scripts:
        started = time.monotonic()
        print(f'== {script.name}', flush=True)
        result = subprocess.run([sys.executable, str(script)], cwd=BENCH_DIR.parent)
        print(f'== {script.name}: exit {result.returncode}, '
              f'{time.monotonic() - started:.0f} s', flush=True)
        failures += result.returncode != 0
    for results_file in sorted((BENCH_DIR / 'results').glob('*.md')):
        print('results:', results_file.relative_to(BENCH_DIR.parent))
    return failures


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
