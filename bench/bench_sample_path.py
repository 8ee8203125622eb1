"""
Per-sample cost of the calibrators' sample path, against a plain numpy baseline.

Every IMU message reaches StaticDetector.update twice (the accelerometer calibrator's
detector and the gyro calibrator's own) and GyroCalibrator.add_sample once; they were the
largest part of bag replay's cost per message. The script feeds a simulated hip walk
(30 000 samples at 100 Hz, raw accel, gyro and the held raw mag, as the node does before any
fit) through each path and reports the median of 5 repeats in us/sample, and as a multiple
of a numpy running-mean update of one 3-vector: that ratio carries over between machines
and loads, the absolute figure does not.

With ``--against REV`` (default: the last revision with the numpy sample path) the two
modules of that revision are loaded from git and timed the same way, and both versions are
run over three scenarios to show that they give the same flags and estimates.

    PYTHONPATH=. python bench/bench_sample_path.py [--repeats 5] [--against REV|none]
"""
import argparse
import math
from pathlib import Path
import statistics
import subprocess
import time
import types

from calib3d_ros.estimation import gyro_calibration, static_detector
from calib3d_ros.estimation.calibrator_config import CalibratorConfig
from calib3d_ros.estimation.online_calibrator import OnlineCalibrator
from calib3d_ros.simulation.scenarios import simulate_scenario
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
# The last commit whose StaticDetector and GyroCalibrator did numpy on 3-vectors per sample.
BEFORE_REV = '0b3e31e'
MODULES = ('static_detector', 'gyro_calibration')
EQUIVALENCE_SCENARIOS = ('hip_walk_loop', 'full_rotations', 'bias_step')


def load_revision(rev):
    """Return (static_detector, gyro_calibration) modules as of git revision ``rev``."""
    modules = {}
    for name in MODULES:
        path = f'calib3d_ros/estimation/{name}.py'
        source = subprocess.run(['git', 'show', f'{rev}:{path}'], cwd=ROOT, check=True,
                                capture_output=True, text=True).stdout
        module = types.ModuleType(f'{name}_at_{rev}')
        module.__file__ = f'{rev}:{path}'
        exec(compile(source, module.__file__, 'exec'), module.__dict__)
        modules[name] = module
    # The old calibrator must use the old detector, not the one of the work tree.
    modules['gyro_calibration'].StaticDetector = modules['static_detector'].StaticDetector
    return modules['static_detector'], modules['gyro_calibration']


class Stream:
    """One recording's IMU stream as the processor hands it on: per-sample arrays."""

    def __init__(self, name, seed, duration_s=None):
        """Simulate the scenario and split it into per-sample rows."""
        recording = simulate_scenario(name, seed, duration_s=duration_s)
        self.t = recording.imu_t.tolist()
        self.accel = list(recording.accel)
        self.gyro = list(recording.gyro)
        self.mag = [recording.mag[index] if index >= 0 else None
                    for index in recording.mag_index]

    def __len__(self):
        """Return the number of IMU samples."""
        return len(self.t)


def _accel_detector(module):
    config = CalibratorConfig.default('accel')
    return module.StaticDetector(accel_std=config.static_accel_std,
                                 gyro_std=config.static_gyro_std,
                                 window_s=config.static_window_s)


def time_baseline(stream):
    """Return s/sample of a numpy exponentially weighted mean and variance of the gyro."""
    clock = time.perf_counter
    mean, variance, alpha, total = None, 0.0, 1.0 - math.exp(-0.01 / 0.3), 0.0
    for gyro in stream.gyro:
        start = clock()
        value = np.asarray(gyro, dtype=float)
        if mean is None:
            mean = value.copy()
        else:
            deviation = value - mean
            mean = mean + alpha * deviation
            variance = (1.0 - alpha) * (variance + alpha * float(deviation @ deviation))
        total += clock() - start
    return total / len(stream)


def _time_detector(detector, stream):
    """Return s/sample of ``detector.update`` over the stream's accel and gyro."""
    clock, total = time.perf_counter, 0.0
    for t, accel, gyro in zip(stream.t, stream.accel, stream.gyro):
        start = clock()
        detector.update(t, accel, gyro)
        total += clock() - start
    return total / len(stream)


def time_accel_detector(stream, module):
    """Return s/sample of the accelerometer calibrator's StaticDetector (accel + gyro)."""
    return _time_detector(_accel_detector(module), stream)


def time_gyro_detector(stream, module):
    """Return s/sample of a StaticDetector set up as GyroCalibrator sets up its own."""
    template = module.GyroCalibrator(CalibratorConfig.default('gyro'))._static
    detector = type(template)(accel_std=template.accel_std, gyro_std=template.gyro_std,
                              window_s=template.window_s,
                              min_duration_s=template.min_duration_s,
                              noise_ratio=template.noise_ratio)
    return _time_detector(detector, stream)


def time_gyro(stream, module):
    """Return s/sample of GyroCalibrator.add_sample and of update (called every sample)."""
    calibrator = module.GyroCalibrator(CalibratorConfig.default('gyro'))
    clock, add, update = time.perf_counter, 0.0, 0.0
    for t, accel, gyro, mag in zip(stream.t, stream.accel, stream.gyro, stream.mag):
        start = clock()
        calibrator.add_sample(t, gyro, accel_calibrated=accel, mag_calibrated=mag)
        middle = clock()
        calibrator.update(t)
        update += clock() - middle
        add += middle - start
    return add / len(stream), update / len(stream)


def time_accel_calibrator(stream):
    """Return s/sample of OnlineCalibrator('accel').add_sample (window included)."""
    calibrator = OnlineCalibrator(CalibratorConfig.default('accel'))
    clock, total = time.perf_counter, 0.0
    for t, accel, gyro in zip(stream.t, stream.accel, stream.gyro):
        start = clock()
        calibrator.add_sample(t, accel, gyro=gyro)
        total += clock() - start
    return total / len(stream)


def measure(stream, implementations, repeats):
    """Return {row: {implementation: median us/sample}} over ``repeats`` interleaved runs."""
    runs = {}
    for _ in range(repeats):
        # Interleaved, so that a change of machine load hits every figure alike.
        runs.setdefault(('baseline', ''), []).append(time_baseline(stream))
        for label, (detector_module, gyro_module) in implementations.items():
            runs.setdefault(('accel_detector', label), []).append(
                time_accel_detector(stream, detector_module))
            runs.setdefault(('gyro_detector', label), []).append(
                time_gyro_detector(stream, gyro_module))
            add, update = time_gyro(stream, gyro_module)
            runs.setdefault(('gyro_add', label), []).append(add)
            runs.setdefault(('gyro_update', label), []).append(update)
            runs.setdefault(('gyro_total', label), []).append(add + update)
        runs.setdefault(('accel_calibrator', 'work tree'), []).append(
            time_accel_calibrator(stream))
    return {key: 1e6 * statistics.median(values) for key, values in runs.items()}


def _estimate_values(estimate):
    return np.concatenate([estimate.offset, estimate.offset_stddev, np.diag(estimate.matrix)])


def _relative(a, b):
    scale = np.maximum(np.maximum(np.abs(a), np.abs(b)), 1e-300)
    return float(np.max(np.abs(a - b) / scale))


def compare(name, implementations):
    """Run both versions over one scenario; return how far their flags and estimates differ."""
    stream = Stream(name, 1)
    results = []
    for detector_module, gyro_module in implementations.values():
        calibrator = gyro_module.GyroCalibrator(CalibratorConfig.default('gyro'))
        detector = _accel_detector(detector_module)
        flags, accepted, variances = [], [], []
        for t, accel, gyro, mag in zip(stream.t, stream.accel, stream.gyro, stream.mag):
            flags.append(detector.update(t, accel, gyro))
            flags.append(calibrator.add_sample(t, gyro, accel_calibrated=accel,
                                               mag_calibrated=mag))
            flags.append(calibrator._static.is_static)
            variances.append((detector._accel_var, detector._gyro_var,
                              calibrator._static._gyro_var))
            if calibrator.update(t):
                accepted.append((t, _estimate_values(calibrator.estimate)))
        results.append((flags, accepted, calibrator.estimate, np.array(variances)))
    (flags_a, accepted_a, final_a, var_a), (flags_b, accepted_b, final_b, var_b) = results
    same_fits = [ta for ta, _ in accepted_a] == [tb for tb, _ in accepted_b]
    fit_difference = max((_relative(a, b) for (_, a), (_, b) in zip(accepted_a, accepted_b)),
                         default=0.0) if same_fits else math.inf
    return {
        'samples': len(stream),
        'flags_differ': sum(a != b for a, b in zip(flags_a, flags_b)),
        'fits': (len(accepted_a), len(accepted_b)),
        'fit_rel': fit_difference,
        'final_rel': _relative(_estimate_values(final_a), _estimate_values(final_b)),
        'variance_rel': _relative(var_a, var_b),
        'offset': final_b.offset, 'stddev': final_b.offset_stddev,
    }


ROWS = (
    ('accel_detector', 'StaticDetector.update, accel calibrator (accel + gyro)'),
    ('gyro_detector', 'StaticDetector.update as GyroCalibrator sets it up (noise floor)'),
    ('gyro_add', 'GyroCalibrator.add_sample (its detector included)'),
    ('gyro_update', 'GyroCalibrator.update per sample (refit every 1 s amortised)'),
    ('gyro_total', 'GyroCalibrator add_sample + update'),
)


def main():
    """Time the sample path (and the earlier revision), write bench/results/sample_path.md."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--repeats', type=int, default=5)
    parser.add_argument('--against', default=BEFORE_REV,
                        help="git revision to compare with, or 'none'")
    args = parser.parse_args()
    implementations = {'work tree': (static_detector, gyro_calibration)}
    note = ''
    if args.against != 'none':
        try:
            implementations = {args.against: load_revision(args.against), **implementations}
        except (OSError, subprocess.CalledProcessError, ImportError, SyntaxError) as error:
            note = f'(revision {args.against} not loadable: {error}; work tree only)'
    stream = Stream('hip_walk_loop', 1, duration_s=300.0)
    costs = measure(stream, implementations, args.repeats)
    baseline = costs[('baseline', '')]
    labels = list(implementations)
    header = '| path | ' + ' | '.join(f'{label} us/sample | x baseline' for label in labels)
    if len(labels) == 2:
        header += ' | speed-up'
    lines = ["# Per-sample cost of the calibrators' sample path", '',
             f'hip_walk_loop seed 1, {len(stream)} samples at 100 Hz (raw accel, gyro, held '
             f'raw mag), median of {args.repeats} interleaved repeats. Baseline: one numpy '
             'exponentially weighted mean + variance update of a 3-vector '
             f'(`np.asarray`, 3 array operations, a dot) = **{baseline:.2f} us/sample** on '
             'this run; the "x baseline" columns are what carries over to another machine.',
             '', header + ' |', '|---' * (1 + 2 * len(labels) + (len(labels) == 2)) + '|']
    for key, title in ROWS:
        cells = []
        for label in labels:
            value = costs[(key, label)]
            cells.append(f'{value:.2f} | {value / baseline:.1f}')
        row = f'| {title} | ' + ' | '.join(cells)
        if len(labels) == 2:
            row += f' | {costs[(key, labels[0])] / costs[(key, labels[1])]:.1f}x'
        lines.append(row + ' |')
    accel_calibrator = costs[('accel_calibrator', 'work tree')]
    lines += ['', f"For scale: OnlineCalibrator('accel').add_sample as a whole (its detector "
              f'plus the diverse sample window, work tree) costs {accel_calibrator:.2f} '
              f'us/sample ({accel_calibrator / baseline:.1f} x baseline).']
    if note:
        lines += ['', note]
    if len(labels) == 2:
        lines += ['', f'## Same results as {labels[0]}', '',
                  'Both versions over three scenarios (seed 1, raw inputs): accel-detector, '
                  'gyro add_sample and gyro-detector flags per sample, every accepted gyro fit '
                  '(time, offset, offset 1-sigma, scale) and the final one, and the running '
                  'variances of both detectors at every sample; relative differences are the '
                  'largest over all components and samples.', '',
                  '| scenario | samples | flags differing | fits accepted old / new | '
                  'max rel. diff, fits | final | detector variances | final offset, deg/s '
                  '| final 1-sigma, deg/s |',
                  '|---|---|---|---|---|---|---|---|---|']
        for name in EQUIVALENCE_SCENARIOS:
            result = compare(name, implementations)
            lines.append(
                f"| {name} | {result['samples']} | {result['flags_differ']} | "
                f"{result['fits'][0]} / {result['fits'][1]} | {result['fit_rel']:.1e} | "
                f"{result['final_rel']:.1e} | {result['variance_rel']:.1e} | "
                + ', '.join(f'{v:+.4f}' for v in np.degrees(result['offset'])) + ' | '
                + ', '.join(f'{v:.4f}' for v in np.degrees(result['stddev'])) + ' |')
        lines += ['', 'The differences are rounding: the work tree sums 3-vector products in '
                  "Python floats (`x*x + y*y + z*z`) where numpy's dot uses fused "
                  "multiply-adds, and the magnetometer preintegration forms an interval's "
                  'rotation as one prefix product instead of one 3x3 product per sample.']
    out = ROOT / 'bench' / 'results' / 'sample_path.md'
    out.write_text('\n'.join(lines) + '\n')
    print('\n'.join(lines))


if __name__ == '__main__':
    main()
