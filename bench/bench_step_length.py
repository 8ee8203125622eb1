"""
Benchmark: the step-length models on the simulated hip walks, steps alone (no heading).

For each of the paper table's 21 hip walks (hip_walk_loop, hip_out_and_back, hip_open_path x
seeds 1..7): the distance the detected steps add up to, against the walked distance, for
Weinberg (K = 0.48, on ``|a|``), the pendulum with the default leg (0.92 m) and with the
walker's own leg, on the vertical specific force as the dead reckoning gives it (here
through the true attitude), and the latter on ``|a|`` alone. Once on the true specific force
(the model and the detector alone) and once on the raw accelerometer (its scale error
included: a hip walk cannot calibrate the vertical scale, because gravity is seen from one
direction only). The walkers' legs spread +-8 % around 0.92 m, their speed +-8 % and their
cadence +-4 %.

Run: ``PYTHONPATH=. .venv/bin/python bench/bench_step_length.py`` (about a minute); writes
bench/results/step_length.md, or ``--output FILE``.
"""
import argparse
from pathlib import Path
import platform
import time

from calib3d_ros.navigation.step_detection import count_steps, StepDetectorConfig
from calib3d_ros.simulation.scenarios import HIP_WALK_SCENARIOS as SCENARIOS, simulate_scenario
import numpy as np

REPO = Path(__file__).resolve().parents[1]
MODELS = ('weinberg', 'pendulum, default leg', "pendulum, walker's leg",
          "pendulum, walker's leg, magnitude only")


def distance_errors(seeds):
    """Return {(input, model): [distance error %]} over the walks."""
    errors = {}
    for scenario in SCENARIOS:
        for seed in range(1, seeds + 1):
            recording = simulate_scenario(scenario, seed)
            truth = recording.truth
            own_leg = StepDetectorConfig(leg_length=truth.extra['leg_length_m'])
            runs = ((StepDetectorConfig(step_length_model='weinberg'), False),
                    (StepDetectorConfig(), True), (own_leg, True), (own_leg, False))
            for source, accel in (('true specific force', truth.specific_force_body),
                                  ('raw accelerometer', recording.accel)):
                vertical = truth.rotation.apply(accel)[:, 2]
                for model, (config, use_vertical) in zip(MODELS, runs):
                    steps = count_steps(recording.imu_t, accel, config,
                                        vertical if use_vertical else None)
                    distance = sum(step.length for step in steps)
                    errors.setdefault((source, model), []).append(
                        100.0 * (distance / truth.path_length - 1.0))
    return errors


def main(argv=None):
    """Measure and write the table."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--seeds', type=int, default=7)
    parser.add_argument('--output', default=str(REPO / 'bench' / 'results' / 'step_length.md'))
    args = parser.parse_args(argv)
    started = time.monotonic()
    errors = distance_errors(args.seeds)
    lines = ['# Step length on the simulated hip walks (steps alone)', '',
             f'Measured {time.strftime("%Y-%m-%d %H:%M")} on {platform.machine()} '
             f'({platform.python_version()}) in {time.monotonic() - started:.0f} s by '
             f'`PYTHONPATH=. .venv/bin/python bench/bench_step_length.py --seeds {args.seeds}`'
             f': {len(SCENARIOS) * args.seeds} walks.', '',
             'Distance error = detected steps summed / walked distance - 1. An open path '
             'carries it into the position error whole; a closed loop cancels it.', '',
             '| input | model | median error % | median abs error % | p95 abs error % | '
             'max abs error % |', '|---|---|---|---|---|---|']
    for (source, model), values in errors.items():
        values = np.array(values)
        magnitude = np.abs(values)
        lines.append(f'| {source} | {model} | {np.median(values):+.2f} | '
                     f'{np.median(magnitude):.2f} | {np.percentile(magnitude, 95):.2f} | '
                     f'{magnitude.max():.2f} |')
    Path(args.output).write_text('\n'.join(lines) + '\n')
    print('\n'.join(lines))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
