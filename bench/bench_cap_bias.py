"""
The offset's error on part of the sphere: its bias against the 1-sigma the fit reports.

Samples on a cap about the earth field (``synthetic_samples.wrist_directions``: every
direction within the cap's half-angle), field 50, hard iron (5, -3, 4), soft iron drawn per
seed. Per case, over the seeds, the offset error in units of the fit's own 1-sigma: its
mean (a bias) and its standard deviation (1 when the 1-sigma describes the spread), per
axis; and the error itself, mean and RMSE, in the field's units. Then a sphere's and a full
ellipsoid's error with soft iron on a cap, and what ``soft_iron_sigma`` (``fit``'s default
for a magnetometer, the node's) does to a sphere's 1-sigma there.

    PYTHONPATH=. python bench/bench_cap_bias.py [--seeds 30]
"""
import argparse
from pathlib import Path
import platform
import time

from calib3d_ros.estimation import synthetic_samples as synthetic
from calib3d_ros.estimation.ellipsoid_fit import fit_calibration
import numpy as np

RESULTS = Path(__file__).resolve().parent / 'results' / 'cap_bias.md'
FIELD = 50.0
HARD_IRON = np.array([5.0, -3.0, 4.0])
# (title, cap half-angle deg, samples, noise as a fraction of the field, soft iron)
FULL_CASES = [
    ('+-40 deg', 40.0, 1500, 0.005, 0.0),
    ('+-45 deg', 45.0, 1500, 0.005, 0.0),
    ('+-45 deg, 3 % soft iron', 45.0, 1500, 0.005, 0.03),
    ('+-50 deg', 50.0, 1500, 0.005, 0.0),
    ('+-60 deg', 60.0, 1500, 0.005, 0.0),
    ('hemisphere (+-90 deg)', 90.0, 1500, 0.005, 0.0),
    ('+-45 deg, 500 samples', 45.0, 500, 0.005, 0.0),
    ('+-45 deg, 3,000 samples', 45.0, 3000, 0.005, 0.0),
    ('+-45 deg, noise 0.2 %', 45.0, 1500, 0.002, 0.0),
    ('+-45 deg, noise 1 %', 45.0, 1500, 0.01, 0.0),
]
MODEL_CASES = [
    ('sphere, soft_iron_sigma 0.03', {'model': 'sphere', 'soft_iron_sigma': 0.03}),
    ('full ellipsoid', {'model': 'full'}),
    ('full ellipsoid, bias_correction', {'model': 'full', 'bias_correction': True}),
]
SOFT_IRON_SIGMA_CASES = [('soft_iron_sigma 0.03 (default)', 0.03), ('soft_iron_sigma 0', 0.0)]


def cap_samples(seed, angle_deg, count, noise, soft_iron):
    """Return the raw samples of one seed's cap."""
    rng = np.random.default_rng(seed)
    matrix = synthetic.soft_iron_matrix(rng, soft_iron) if soft_iron else np.eye(3)
    directions = synthetic.wrist_directions(count, rng, angle_deg=angle_deg)
    return synthetic.make_samples(directions, HARD_IRON, matrix, FIELD, noise * FIELD,
                                  rng).raw


def offset_errors(seeds, angle_deg, count, noise, soft_iron, **options):
    """Return (errors (n, 3), 1-sigmas (n, 3), accepted count) over the seeds."""
    errors, sigmas = [], []
    for seed in range(seeds):
        estimate = fit_calibration(cap_samples(seed, angle_deg, count, noise, soft_iron),
                                   'mag', **options)
        if estimate.status != 'ok':
            continue
        errors.append(estimate.offset - HARD_IRON)
        sigmas.append(estimate.offset_stddev)
    return np.array(errors).reshape(-1, 3), np.array(sigmas).reshape(-1, 3), len(errors)


def triple(values, digits=2):
    """Return 'a / b / c'."""
    return ' / '.join(f'{value:.{digits}f}' for value in values)


def main():
    """Run the cases and write bench/results/cap_bias.md."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--seeds', type=int, default=30)
    args = parser.parse_args()
    started = time.monotonic()
    lines = ['# Offset bias on part of the sphere', '',
             f'`python bench/bench_cap_bias.py --seeds {args.seeds}` on {platform.machine()} / '
             f'Python {platform.python_version()}. Caps about the earth field direction of '
             '`synthetic_samples` (x east, y north, z up; the cap axis has y and z parts), '
             f'field {FIELD:g}, hard iron {tuple(HARD_IRON.tolist())}. x / y / z per cell.', '',
             '## The full ellipsoid (`model: full`), without and with `bias_correction`', '',
             '| cap | samples | noise | soft iron | correction | fits ok | '
             'error / 1-sigma: mean | error / 1-sigma: std | error mean | error RMSE |',
             '|---|---|---|---|---|---|---|---|---|---|']
    for title, angle, count, noise, soft_iron in FULL_CASES:
        for correction in (False, True):
            errors, sigmas, accepted = offset_errors(args.seeds, angle, count, noise,
                                                     soft_iron, model='full',
                                                     bias_correction=correction)
            ratio = errors / sigmas
            lines.append(
                f'| {title} | {count} | {noise:.1%} | {soft_iron:.0%} | '
                f'{"on" if correction else "off"} | {accepted}/{args.seeds} | '
                f'{triple(ratio.mean(axis=0))} | {triple(ratio.std(axis=0))} | '
                f'{triple(errors.mean(axis=0), 3)} | '
                f'{triple(np.sqrt((errors ** 2).mean(axis=0)), 3)} |')
    lines += ['', 'A mean of error / 1-sigma far from 0 with a std near 1 is a bias the '
              'reported 1-sigma does not cover. The correction (a parametric bootstrap, '
              '`ellipsoid_fit.bias_corrected`) applies below 45 % coverage only.', '',
              '## Sphere or full ellipsoid on a +-45 deg cap with 3 % soft iron', '',
              '| fit | fits ok | error RMSE | RMS of error / 1-sigma |', '|---|---|---|---|']
    for title, options in MODEL_CASES:
        errors, sigmas, accepted = offset_errors(args.seeds, 45.0, 1500, 0.005, 0.03,
                                                 **options)
        lines.append(f'| {title} | {accepted}/{args.seeds} | '
                     f'{triple(np.sqrt((errors ** 2).mean(axis=0)), 3)} | '
                     f'{triple(np.sqrt(((errors / sigmas) ** 2).mean(axis=0)))} |')
    lines += ['', "## A sphere's 1-sigma on a +-30 deg cap with 3 % soft iron (`auto`, as "
              '`fit --sensor mag` runs it)', '',
              '| fit | fits ok | error / 1-sigma, largest axis: median | max |',
              '|---|---|---|---|']
    for title, soft_iron_sigma in SOFT_IRON_SIGMA_CASES:
        errors, sigmas, accepted = offset_errors(args.seeds, 30.0, 1500, 0.005, 0.03,
                                                 soft_iron_sigma=soft_iron_sigma)
        largest = np.abs(errors / sigmas).max(axis=1)
        lines.append(f'| {title} | {accepted}/{args.seeds} | {np.median(largest):.2f} | '
                     f'{largest.max():.2f} |')
    lines += ['', f'Run time {time.monotonic() - started:.0f} s.', '']
    RESULTS.write_text('\n'.join(lines))
    print(RESULTS.read_text())


if __name__ == '__main__':
    main()
