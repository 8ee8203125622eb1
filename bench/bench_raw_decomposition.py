"""
Benchmark: the raw (uncalibrated) hip walks' error, decomposed by simulated error source.

The simulator draws every error of the iNEMO board (sensor_errors.inemo_error_models) and
this zeroes some of them after the draw, so every other error, the walk and the noise stream
stay exactly as simulated. Two families of cases on the paper table's 21 hip walks, the raw
variant only (``replay --variant raw --dead-reckoning``, config/dead_reckoning.yaml): each
source removed (all the others kept) and each source alone (all the others removed), plus
all and none. Sources: accel offset, accel scale/cross-axis, gyro zero-rate offset, gyro
scale/cross-axis, mag hard iron, mag soft iron, temperature drift (offset and scale, all
three sensors), noise (all three; the chips' quantisation stays). A last group runs the
whole error set with the dead-reckoning node's start-up gyro zeroing
(``filter.startup_gyro_bias``) and with the two measured hard irons of SENSORS.md in place of
the drawn one. Error = final horizontal position error as % of the walked distance.

Run: ``PYTHONPATH=. .venv/bin/python bench/bench_raw_decomposition.py`` (bag replay, about
5 s a walk on each of two workers, ~25 min) or ``--direct`` (the same DeadReckoning class fed
from the arrays, no bag: about 1 s a walk); writes bench/results/raw_decomposition.md, or
``--output FILE``. ``--cases 'a;b'`` runs only some cases.
"""
import argparse
from concurrent.futures import ProcessPoolExecutor
import importlib
from pathlib import Path
import platform
import sys
import time

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
# The raw-variant replay and its error measure are bench_raw_sources', its walks too.
sys.path.insert(0, str(REPO / 'bench'))
raw_sources = importlib.import_module('bench_raw_sources')
SCENARIOS = raw_sources.SCENARIOS

SOURCES = ('accel offset', 'accel scale/cross', 'gyro offset', 'gyro scale/cross',
           'mag hard iron', 'mag soft iron', 'temperature drift', 'noise')
# Hard irons measured on real LSM303 boards (SENSORS.md): ST's iNEMO demo firmware hard-codes
# 3 / 13 / 0.2 uT; Pololu's stored min/max of one unit give +1 / -3.3 / -31 uT.
MEASURED_HARD_IRON_T = {'iNEMO demo': raw_sources.INEMO_DEMO_HARD_IRON_T,
                        'Pololu unit': np.array([1e-6, -3.3e-6, -31e-6])}
STARTUP_ZEROING = {'filter.startup_gyro_bias': True}


def _cases():
    cases = [('as simulated', frozenset(), {}, None)]
    cases += [(f'without {s}', frozenset([s]), {}, None) for s in SOURCES]
    cases += [(f'{s} alone', frozenset(SOURCES) - {s}, {}, None) for s in SOURCES]
    cases += [('none (the PDR floor)', frozenset(SOURCES), {}, None)]
    cases += [('as simulated, start-up gyro zeroing', frozenset(), STARTUP_ZEROING, None)]
    for name in MEASURED_HARD_IRON_T:
        cases += [(f'{name} hard iron, start-up gyro zeroing', frozenset(), STARTUP_ZEROING,
                   name)]
    return cases


CASES = _cases()


# Each sensor's offset and distortion, by the source names above.
OFFSET_SOURCE = {'accel': 'accel offset', 'gyro': 'gyro offset', 'mag': 'mag hard iron'}
DISTORTION_SOURCE = {'accel': 'accel scale/cross', 'gyro': 'gyro scale/cross',
                     'mag': 'mag soft iron'}


def zero_sources(models, removed):
    """Zero the ``removed`` sources of an inemo_error_models dict in place; return it."""
    for sensor, model in models.items():
        if OFFSET_SOURCE[sensor] in removed:
            model.offset = np.zeros(model.dim)
        if DISTORTION_SOURCE[sensor] in removed:
            model.distortion = np.eye(model.dim)
        if 'temperature drift' in removed:
            model.offset_per_kelvin = np.zeros(model.dim)
            model.scale_per_kelvin = 0.0
        if 'noise' in removed:
            model.noise_std = np.zeros_like(np.asarray(model.noise_std, dtype=float))
    return models


def _simulate(scenario, seed, removed, hard_iron):
    from calib3d_ros.simulation import scenarios, sensor_errors

    draw = sensor_errors.inemo_error_models

    def patched(*args, **kwargs):
        models = zero_sources(draw(*args, **kwargs), removed)
        if hard_iron is not None:
            models['mag'].offset = MEASURED_HARD_IRON_T[hard_iron].copy()
        return models

    sensor_errors.inemo_error_models = patched
    try:
        return scenarios.simulate_scenario(scenario, seed)
    finally:
        sensor_errors.inemo_error_models = draw


def _dead_reckoning_params(extra):
    from calib3d_ros.commands.evaluate import default_dead_reckoning_params

    params = dict(default_dead_reckoning_params())
    for name, value in extra.items():
        group, key = name.split('.')
        params[group] = dict(params.get(group) or {}, **{key: value})
    return params


def raw_error(job):
    """Return (case, scenario, seed, error % of distance) of one walk."""
    scenario, seed, case, direct = job
    name, removed, extra, hard_iron = next(c for c in CASES if c[0] == case)
    recording = _simulate(scenario, seed, removed, hard_iron)
    params = _dead_reckoning_params(extra)
    if direct:
        from calib3d_ros.navigation.dead_reckoning import DeadReckoningConfig, \
            run_dead_reckoning
        from calib3d_ros.ros.dead_reckoning_processor import flatten_parameters, OUTPUT_KEYS

        flat = {k: v for k, v in flatten_parameters(params).items() if k not in OUTPUT_KEYS}
        positions, _, _ = run_dead_reckoning(
            recording.imu_t, recording.accel, recording.gyro, recording.mag_t, recording.mag,
            DeadReckoningConfig.from_parameters(flat))
        error = raw_sources.final_error_percent(positions[-1, :2], recording)
    else:
        error = raw_sources.raw_replay_error_percent(recording, params)
    return case, scenario, seed, error


def main(argv=None):
    """Run the cases and write the table."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--seeds', type=int, default=7)
    parser.add_argument('--workers', type=int, default=2)
    parser.add_argument('--direct', action='store_true',
                        help='feed DeadReckoning from the arrays instead of a bag replay')
    parser.add_argument('--cases', default='', help='case names separated by ; (default all)')
    parser.add_argument('--output',
                        default=str(REPO / 'bench' / 'results' / 'raw_decomposition.md'))
    args = parser.parse_args(argv)
    names = [c[0] for c in CASES]
    chosen = [n.strip() for n in args.cases.split(';') if n.strip()] or names
    unknown = sorted(set(chosen) - set(names))
    if unknown:
        parser.error(f'unknown cases {unknown}; choose from {names}')
    started = time.monotonic()
    jobs = [(scenario, seed, case, args.direct) for case in chosen for scenario in SCENARIOS
            for seed in range(1, args.seeds + 1)]
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        results = list(pool.map(raw_error, jobs))
    command = ('PYTHONPATH=. .venv/bin/python bench/bench_raw_decomposition.py'
               + (' --direct' if args.direct else '') + f' --seeds {args.seeds}'
               + (f" --cases '{args.cases}'" if args.cases else ''))
    lines = ['# Raw hip walks: the error decomposed by simulated source', '',
             f'Measured {time.strftime("%Y-%m-%d %H:%M")} on {platform.machine()} '
             f'({platform.python_version()}) in {time.monotonic() - started:.0f} s by '
             f'`{command}`: {len(SCENARIOS) * args.seeds} walks per case (seeds 1..'
             f'{args.seeds}), the raw variant only'
             + (' (DeadReckoning fed from the arrays).' if args.direct
                else ' (bag replay).'), '',
             '| case | median error % | p95 error % | max error % |',
             '|---|---|---|---|']
    for case in chosen:
        rows = [r for r in results if r[0] == case]
        errors = np.array([r[3] for r in rows])
        lines.append(f'| {case} | {np.median(errors):.1f} | {np.percentile(errors, 95):.1f} '
                     f'| {errors.max():.1f} |')
    lines += ['', 'The paper: about 10 % without calibration.', '',
              '| case | ' + ' | '.join(f'{s[4:]} {k}' for s in SCENARIOS
                                       for k in range(1, args.seeds + 1)) + ' |',
              '|---|' + '---|' * (len(SCENARIOS) * args.seeds)]
    for case in chosen:
        by_walk = {(r[1], r[2]): r[3] for r in results if r[0] == case}
        lines.append(f'| {case} | ' + ' | '.join(
            f'{by_walk[(s, k)]:.0f}' for s in SCENARIOS for k in range(1, args.seeds + 1))
            + ' |')
    Path(args.output).write_text('\n'.join(lines) + '\n')
    print('\n'.join(lines))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
