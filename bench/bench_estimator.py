"""
Benchmark of the calibration estimator, side by side with the alternatives, in one run.

Writes bench/results/estimator.md: accuracy against the Cramer-Rao bound per scenario,
honesty of the reported 1-sigma, speed of a 3,000-sample fit, the per-sample cost of the
online calibrator, the paper's Table I on simulated wrist data and the ck_explorer
magnetometer. Compared: ours (calib3d_ros.estimation), the source paper's method, a plain
scipy.optimize.least_squares ellipsoid fit as a user would write it, and the PyPI packages
magcal (ellipsoid and sphere fits) and imucal (Ferraris, on its own recording) where they
apply. Run: ``PYTHONPATH=. .venv/bin/python bench/bench_estimator.py [--seeds N]``
(magcal and imucal from bench/requirements-bench.txt). Takes about two minutes.
"""
import argparse
import contextlib
import csv
import io
import json
import os
from pathlib import Path
import platform
import time

# Single-threaded BLAS (set before numpy loads): the products here are small, and on a
# shared machine a threaded BLAS contending with other processes slows every method by a
# random factor.
os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')
os.environ.setdefault('OMP_NUM_THREADS', '1')

from calib3d_ros.estimation import synthetic_samples as synthetic  # noqa: E402
from calib3d_ros.estimation.calibrator_config import CalibratorConfig  # noqa: E402
from calib3d_ros.estimation.cramer_rao import cramer_rao_bound  # noqa: E402
from calib3d_ros.estimation.ellipsoid_fit import fit_calibration  # noqa: E402
from calib3d_ros.estimation.online_calibrator import OnlineCalibrator  # noqa: E402
from calib3d_ros.estimation.paper_sphere_fit import paper_sphere_fit  # noqa: E402
from calib3d_ros.estimation.stability import stability_table  # noqa: E402
import numpy as np  # noqa: E402
import scipy  # noqa: E402
from scipy.optimize import least_squares  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
DATA = REPO.parent / 'shared' / 'data'
RESULTS = REPO / 'bench' / 'results' / 'estimator.md'
FIELD = 50.0
NOISE = 0.005 * FIELD
OFFSET = np.array([12.0, -7.0, 25.0])
COUNT = 3000
SCENARIOS = {
    'full coverage, soft iron': ('full', 0.1),
    'walking: yaw 360, tilt +-15': ('walking', 0.0),
    'wrist +-15': ('wrist15', 0.0),
    'wrist +-45': ('wrist45', 0.0),
}


def directions_of(kind, rng, count):
    """Return the sample directions of a scenario kind."""
    if kind == 'full':
        return synthetic.full_sphere_directions(count, rng)
    if kind == 'walking':
        return synthetic.walking_directions(count, rng, 15.0)
    if kind == 'wrist15':
        return synthetic.wrist_directions(count, rng, 15.0)
    return synthetic.wrist_directions(count, rng, 45.0)


# --- the alternatives ----------------------------------------------------------------------

def plain_scipy_ellipsoid(samples):
    """
    Fit |A (x - c)| = 1 with A symmetric: least_squares, numeric Jacobian, naive start.

    Capped at 100 evaluations: on a small cap the problem is not identifiable and the
    uncapped fit wanders for over a minute.
    """
    centre = samples.mean(axis=0)
    radius = np.mean(np.linalg.norm(samples - centre, axis=1))
    start = np.concatenate([centre, np.array([1, 1, 1, 0, 0, 0]) / radius])

    def residual(p):
        a = np.array([[p[3], p[6], p[7]], [p[6], p[4], p[8]], [p[7], p[8], p[5]]])
        return np.linalg.norm((samples - p[:3]) @ a, axis=1) - 1.0

    solution = least_squares(residual, start, max_nfev=100)
    p = solution.x
    a = np.array([[p[3], p[6], p[7]], [p[6], p[4], p[8]], [p[7], p[8], p[5]]])
    return p[:3], float(np.abs(np.linalg.det(a)) ** (-1.0 / 3.0))


def plain_scipy_sphere(samples):
    """Fit |x - c| = r with least_squares, numeric Jacobian, naive start."""
    centre = samples.mean(axis=0)
    start = np.concatenate([centre, [np.mean(np.linalg.norm(samples - centre, axis=1))]])
    solution = least_squares(lambda p: np.linalg.norm(samples - p[:3], axis=1) - p[3], start)
    return solution.x[:3], float(solution.x[3])


def magcal_calibrator():
    """Return a magcal MagnetometerCalibrator (its fits only; no serial port is opened)."""
    from magcal.core import MagnetometerCalibrator
    return MagnetometerCalibrator()


def magcal_ellipsoid(calibrator, samples):
    """Return magcal's ellipsoid fit offset and radius."""
    with contextlib.redirect_stdout(io.StringIO()):
        result = calibrator.ellipsoid_fit(samples)
    radius = float(np.exp(np.mean(np.log(result['scale_factors']))))
    return np.asarray(result['center']), radius


def magcal_sphere(calibrator, samples):
    """Return magcal's sphere fit offset and radius."""
    with contextlib.redirect_stdout(io.StringIO()):
        result = calibrator.sphere_fit(samples.copy())
    return np.asarray(result['center']), float(result['radius'])


# --- accuracy ------------------------------------------------------------------------------

def accuracy(seeds, alternative_seeds):
    """Return Markdown rows: per scenario and method, offset RMSE vs the CRB."""
    try:
        magcal = magcal_calibrator()
    except ImportError:
        magcal = None
    lines = ['| scenario | method | model | offset RMSE [% field] | CRB [% field] | ratio | '
             'error/sigma RMS | radius RMSE [%] |', '|---|---|---|---|---|---|---|---|']
    for name, (kind, strength) in SCENARIOS.items():
        ours_model = 'full' if kind == 'full' else 'sphere'
        methods = [('ours', ours_model, None), ('ours auto', 'auto', None)]
        if kind != 'full':
            methods.append(('ours, known field', 'offset', FIELD))
        methods += [('paper', 'axis' if kind == 'full' else 'sphere', None),
                    ('plain scipy ellipsoid', 'full', None)]
        if kind != 'full':
            methods.append(('plain scipy sphere', 'sphere', None))
        if magcal is not None:
            methods += [('magcal ellipsoid', 'full', None), ('magcal sphere', 'sphere', None)]
        results = {label: {'errors': [], 'z': [], 'crb': [], 'radius': [], 'models': set()}
                   for label, _, _ in methods}
        for seed in range(seeds):
            rng = np.random.default_rng(seed)
            matrix = synthetic.soft_iron_matrix(rng, strength) if strength else np.eye(3)
            data = synthetic.make_samples(directions_of(kind, rng, COUNT), OFFSET, matrix,
                                          FIELD, NOISE, rng)
            for label, model, field in methods:
                # The slow alternatives run on fewer seeds to keep the benchmark short.
                if seed >= alternative_seeds and not label.startswith(('ours', 'paper')):
                    continue
                stddev = None
                if label.startswith('ours'):
                    estimate = fit_calibration(data.raw, 'mag', model=model, field=field)
                    offset, radius = estimate.offset, estimate.extra.get('radius', FIELD)
                    stddev = estimate.offset_stddev
                    used = estimate.model
                elif label == 'paper':
                    estimate = paper_sphere_fit(data.raw, 'mag', asymmetric=model == 'axis')
                    offset, radius = estimate.offset, estimate.extra['radius']
                    stddev = estimate.offset_stddev
                    used = model
                elif label == 'plain scipy ellipsoid':
                    (offset, radius), used = plain_scipy_ellipsoid(data.raw), 'full'
                elif label == 'plain scipy sphere':
                    (offset, radius), used = plain_scipy_sphere(data.raw), 'sphere'
                elif label == 'magcal ellipsoid':
                    (offset, radius), used = magcal_ellipsoid(magcal, data.raw), 'full'
                else:
                    (offset, radius), used = magcal_sphere(magcal, data.raw), 'sphere'
                entry = results[label]
                entry['models'].add(used)
                entry['errors'].append(offset - OFFSET)
                entry['radius'].append(radius / FIELD - 1.0)
                if stddev is not None:
                    entry['z'].append((offset - OFFSET) / stddev)
                entry['crb'].append(cramer_rao_bound(OFFSET, matrix, FIELD, data.directions,
                                                     NOISE, used).offset_rms)
        for label, model, field in methods:
            entry = results[label]
            rmse = float(np.sqrt(np.mean(np.sum(np.square(entry['errors']), axis=1))))
            bound = float(np.mean(entry['crb']))
            honesty = (f'{np.sqrt(np.mean(np.square(entry["z"]))):.2f}' if entry['z']
                       else 'n/a')
            radius = (f'{100 * np.sqrt(np.mean(np.square(entry["radius"]))):.2f}'
                      if field is None else 'known')
            models = '/'.join(sorted(entry['models']))
            lines.append(f'| {name} | {label} | {models} | {100 * rmse / FIELD:.3f} | '
                         f'{100 * bound / FIELD:.3f} | {rmse / bound:.2f} | {honesty} | '
                         f'{radius} |')
    return lines


# --- speed ---------------------------------------------------------------------------------

def median_ms(function, repeats):
    """Return the median wall time of ``function()`` in ms (first call discarded)."""
    function()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return 1e3 * float(np.median(times))


def speed(repeats):
    """
    Return Markdown rows: per 3,000-sample fit, median and best time, ratio to plain scipy.

    The methods are timed round-robin (one call of each per round, in a fresh random order
    every round) so that a load change on the shared machine, and the caches another method
    left cold, hit all of them alike; the best time is the closest to an idle machine.
    """
    rng = np.random.default_rng(100)
    matrix = synthetic.soft_iron_matrix(rng, 0.1)
    data = synthetic.make_samples(synthetic.full_sphere_directions(COUNT, rng), OFFSET, matrix,
                                  FIELD, NOISE, rng).raw
    cap = synthetic.make_samples(synthetic.wrist_directions(COUNT, rng, 15.0), OFFSET,
                                 np.eye(3), FIELD, NOISE, rng).raw
    # A 45 deg cap with soft iron: 'auto' fits the full ellipsoid there, and Gauss-Newton
    # walks its flat valley (session 21's review: 5-8 ms, above the 5 ms of the goal).
    wide = synthetic.full_sphere_directions(12 * COUNT, rng)
    wide = wide[wide[:, 2] > np.cos(np.radians(45.0))][:COUNT]
    wide_cap = synthetic.make_samples(wide, OFFSET, synthetic.soft_iron_matrix(rng, 0.05),
                                      FIELD, NOISE, rng).raw
    candidates = [
        ('ours auto', 'full', lambda: fit_calibration(data, 'mag')),
        ('ours full', 'full', lambda: fit_calibration(data, 'mag', model='full')),
        ('ours full, scipy refinement', 'full',
         lambda: fit_calibration(data, 'mag', model='full', refine='scipy')),
        ('paper (asymmetric)', 'full', lambda: paper_sphere_fit(data, 'mag', asymmetric=True)),
        ('plain scipy ellipsoid', 'full', lambda: plain_scipy_ellipsoid(data)),
        ('ours auto', 'cap', lambda: fit_calibration(cap, 'mag')),
        ('paper (sphere)', 'cap', lambda: paper_sphere_fit(cap, 'mag')),
        ('plain scipy ellipsoid', 'cap', lambda: plain_scipy_ellipsoid(cap)),
        ('ours auto', 'wide cap', lambda: fit_calibration(wide_cap, 'mag')),
        ('ours auto, soft_iron_sigma 0.03 (the node)', 'wide cap',
         lambda: fit_calibration(wide_cap, 'mag', soft_iron_sigma=0.03)),
        ('plain scipy ellipsoid', 'wide cap', lambda: plain_scipy_ellipsoid(wide_cap)),
    ]
    try:
        magcal = magcal_calibrator()
        candidates += [('magcal ellipsoid (algebraic, offset = mean)', 'full',
                        lambda: magcal_ellipsoid(magcal, data))]
    except ImportError:
        pass
    times = {(label, case): [] for label, case, _ in candidates}
    for _, _, function in candidates:
        function()
    order_rng = np.random.default_rng(0)
    for _ in range(repeats):
        # A fresh order every round: a fit finds the CPU caches as the previous method left
        # them (cold after a long scipy fit, warm after a run of our own code), and a fixed
        # order would hand the same predecessor to the same method every round.
        for index in order_rng.permutation(len(candidates)):
            label, case, function = candidates[index]
            start = time.perf_counter()
            function()
            times[(label, case)].append(1e3 * (time.perf_counter() - start))
    lines = ['| data | fit of 3,000 samples | median ms | best ms | speed-up vs plain scipy '
             '(median / best) |', '|---|---|---|---|---|']
    summary = {}
    for label, case, _ in candidates:
        values = np.array(times[(label, case)])
        reference = np.array(times[('plain scipy ellipsoid', case)])
        median, best = float(np.median(values)), float(np.min(values))
        summary[(label, case)] = (median, best)
        data_name = {'full': 'full coverage, soft iron', 'cap': 'wrist +-15 cap',
                     'wide cap': '45 deg cap, 5 % soft iron'}[case]
        lines.append(f'| {data_name} | {label} | {median:.2f} | {best:.2f} | '
                     f'{np.median(reference) / median:.1f}x / {np.min(reference) / best:.1f}x |')
    return lines, summary


def online_cost():
    """Return Markdown rows: per-sample cost of the online calibrator, and a window refit."""
    rng = np.random.default_rng(200)
    matrix = synthetic.soft_iron_matrix(rng, 0.05)
    stream = synthetic.make_samples(synthetic.tumbling_directions(12000, rng),
                                    OFFSET * 1e-6, matrix, FIELD * 1e-6, NOISE * 1e-6,
                                    rng).raw
    config = CalibratorConfig.default('mag')
    config.window_size = COUNT
    calibrator = OnlineCalibrator(config)
    add_times, update_times = [], []
    for index, sample in enumerate(stream):
        t = index / 100.0
        start = time.perf_counter()
        calibrator.add_sample(t, sample)
        middle = time.perf_counter()
        calibrator.update(t)
        end = time.perf_counter()
        add_times.append(middle - start)
        update_times.append(end - middle)
    window = calibrator.window_samples
    refits_ms = []
    for _ in range(20):
        start = time.perf_counter()
        fit_calibration(window, 'mag')
        refits_ms.append(1e3 * (time.perf_counter() - start))
    add = np.array(add_times) * 1e6
    update = np.array(update_times) * 1e6
    refits = update[update > 200.0]
    return [
        '| online calibrator (window 3,000, smooth tumbling at 100 Hz, refit every 1 s) '
        '| value |', '|---|---|',
        f'| add_sample, median | {np.median(add):.1f} us |',
        f'| add_sample, 99th percentile | {np.percentile(add, 99):.1f} us |',
        f'| update without a refit, median | {np.median(update[update <= 200.0]):.1f} us |',
        f'| update with a refit, median ({len(refits)} refits) | '
        f'{np.median(refits) / 1e3 if len(refits) else float("nan"):.2f} ms |',
        f'| total per sample, amortised | {np.mean(add + update):.1f} us |',
        f'| full refit of the {len(window)}-sample window, median / best | '
        f'{np.median(refits_ms):.2f} / {np.min(refits_ms):.2f} ms |',
        f'| final state / model | {calibrator.state} / {calibrator.estimate.model} |',
    ]


# --- stability, real recordings ------------------------------------------------------------

def stability_section():
    """Return the Table I of ours and of the paper's method on simulated wrist motion."""
    rng = np.random.default_rng(300)
    raw = synthetic.make_samples(synthetic.wrist_path_directions(5800, rng, 15.0), OFFSET,
                                 np.eye(3), FIELD, NOISE, rng).raw
    lines = []
    for title, kwargs in (('ours, sphere', {}),
                          ('ours, known field (offset only)', {'model': 'offset',
                                                               'field': FIELD}),
                          ("paper's method", {'method': 'paper'})):
        table = stability_table(raw, 'mag', **kwargs)
        lines += [f'#### {title}', '', table.to_markdown('uT'), '']
    return lines


def ck_explorer_section(magcal):
    """Return the raw vs calibrated magnitude spread of the ck_explorer magnetometer."""
    path = DATA / 'ck_explorer_acc_mag' / 'acc_mag_log.csv'
    if not path.exists():
        return ['(ck_explorer recording not found)']
    field = np.loadtxt(path, delimiter=',', skiprows=1)[:, 3:6]

    def spread(vectors):
        norms = np.linalg.norm(vectors, axis=1)
        return 100.0 * np.std(norms) / np.mean(norms)

    ours = fit_calibration(field, 'mag')
    lines = ['| ck_explorer magnetometer (12,000 samples) | magnitude std / mean |',
             '|---|---|', f'| raw | {spread(field):.1f} % |',
             f'| ours ({ours.model}, coverage {ours.coverage:.0%}) | '
             f'{spread(ours.apply(field)):.2f} % |']
    paper = paper_sphere_fit(field, 'mag', asymmetric=True)
    lines.append(f'| paper (asymmetric) | {spread(paper.apply(field)):.2f} % |')
    centre, _ = plain_scipy_sphere(field)
    lines.append(f'| plain scipy sphere | {spread(field - centre):.2f} % |')
    if magcal is not None:
        with contextlib.redirect_stdout(io.StringIO()):
            result = magcal.ellipsoid_fit(field)
        calibrated = (field - result['center']) @ np.asarray(result['transform_matrix']).T
        lines.append(f'| magcal ellipsoid | {spread(calibrated):.2f} % |')
    return lines


def imucal_section():
    """Return ours vs imucal's Ferraris calibration on imucal's own annotated session."""
    folder = DATA / 'imucal_ferraris'
    if not folder.exists():
        return ['(imucal recording not found)']
    with open(folder / 'annotated_session.csv', newline='') as stream:
        rows = list(csv.DictReader(stream))
    reference = json.loads((folder / 'reference_cal_annotated_session.json').read_text())
    static = np.array([[float(r[f'acc_{a}']) for a in 'xyz'] for r in rows
                       if r['part'].endswith(('_p', '_a'))])
    ours = fit_calibration(static, 'accel', field=9.81)
    ours_ms = median_ms(lambda: fit_calibration(static, 'accel', field=9.81), 10)
    lines = ['| imucal annotated session (accelerometer) | offset b_a [a.u.] | gains x K_a | '
             'time |', '|---|---|---|---|']
    reference_gains = np.diag(reference['K_a'])
    lines.append(f'| reference calibration (JSON) | {_vector(reference["b_a"])} | 1, 1, 1 | |')
    lines.append(f'| ours ({ours.model}, static poses only) | {_vector(ours.offset)} | '
                 f'{_vector(np.diag(ours.matrix) * reference_gains, 4)} | {ours_ms:.1f} ms |')
    try:
        import pandas as pd
        from imucal import ferraris_regions_from_df, FerrarisCalibration
    except ImportError:
        lines.append('| imucal | not installed | | |')
        return lines
    frame = pd.DataFrame(rows)
    frame = frame.set_index('part')[['acc_x', 'acc_y', 'acc_z', 'gyr_x', 'gyr_y',
                                     'gyr_z']].astype(float)

    def imucal_fit():
        return FerrarisCalibration().compute(ferraris_regions_from_df(frame), 204.8, 'a.u.',
                                             'a.u.')

    info = imucal_fit()
    imucal_ms = median_ms(imucal_fit, 10)
    lines.append(f'| imucal FerrarisCalibration (poses + rotations) | {_vector(info.b_a)} | '
                 f'{_vector(reference_gains / np.diag(info.K_a), 4)} | {imucal_ms:.1f} ms |')
    return lines


def _vector(values, digits=2):
    return ', '.join(f'{float(v):.{digits}f}' for v in values)


def main():
    """Run every section and write the results file."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--seeds', type=int, default=30)
    parser.add_argument('--repeats', type=int, default=30)
    parser.add_argument('--alternative-seeds', type=int, default=8,
                        help='seeds for plain scipy and magcal (slow on caps)')
    args = parser.parse_args()
    began = time.perf_counter()
    try:
        magcal = magcal_calibrator()
    except ImportError:
        magcal = None
    speed_lines, timings = speed(args.repeats)
    sections = [
        '# Calibration estimator benchmark', '',
        f'Generated by `bench/bench_estimator.py` on {platform.machine()} / Python '
        f'{platform.python_version()} / numpy {np.__version__} / scipy {scipy.__version__}; '
        f'{args.seeds} seeds ({min(args.seeds, args.alternative_seeds)} for plain scipy and '
        f'magcal), {COUNT} samples per fit, noise 0.5 % of the field per axis. '
        'The machine is shared (2 cores, other test suites running; the load average is '
        f'{os.getloadavg()[0]:.1f} at the start of this run): read timings as ratios, and the '
        'best time as the closest to an idle machine.', '',
        '## Accuracy against the Cramer-Rao bound', '',
        'Offset RMSE over seeds divided by the bound of the model the method fits (ratio 1 '
        'is the physical limit); error/sigma RMS near 1 means the reported 1-sigma is '
        'honest. Methods that fit a model the data do not support show large RMSE even at '
        'a ratio near 1.', '',
    ] + accuracy(args.seeds, min(args.seeds, args.alternative_seeds)) + [
        '', '## Speed', '',
    ] + speed_lines + [
        '', '## Online cost', '',
    ] + online_cost() + [
        '', "## The paper's Table I on simulated wrist motion (+-15 degrees, 100 Hz)", '',
        'Estimates from the first N samples; the paper reports a spread of 0.5 % to 2.8 % '
        'of the radius. Rows marked "too little motion" are not counted in the spread.', '',
    ] + stability_section() + [
        '## Real recordings', '',
    ] + ck_explorer_section(magcal) + [''] + imucal_section() + [
        '', f'Total benchmark time: {time.perf_counter() - began:.0f} s.', '']
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text('\n'.join(sections))
    print('\n'.join(sections))
    print('ours full (median, best ms):', timings[('ours full', 'full')],
          'plain scipy:', timings[('plain scipy ellipsoid', 'full')])


if __name__ == '__main__':
    main()
