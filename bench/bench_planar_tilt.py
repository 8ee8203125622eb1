"""
A tilted 2D compass against the start heading: how often the attitude filter's heading ends off.

A 2D compass (the Bodyguard's HMC6352, z = NaN) is completed from the filter's tilt and the
assumed inclination. Tilted more than 90 deg less the inclination (22.2 deg for 67.8 deg),
a reading fits two z; near that tilt one of them runs off to infinity and the compass sees
little of the field. Each case here is a board held at a tilt (about its x or y axis,
swaying with the gait or not), standing 5 s and then turning at 0.5 rad/s, from 72 start
headings 5 deg apart, fed to ``OrientationFilter`` with or without the driver's covariance.
Per case: how many end more than 10 deg off, the largest and the median final attitude
error (of the runs with a heading), how many have no heading at the end, and when the first
heading came. Writes
bench/results/planar_tilt.md. Usage: ``python bench/bench_planar_tilt.py``.
"""
from concurrent.futures import ProcessPoolExecutor
import math
import os
from pathlib import Path
import platform
import sys
import time

import numpy as np
from scipy.spatial.transform import Rotation

REPO_ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO_ROOT))

RESULTS = REPO_ROOT / 'bench' / 'results' / 'planar_tilt.md'
RATE_HZ = 100.0
GRAVITY = np.array([0.0, 0.0, 9.80665])
INCLINATION_DEG = 67.8
# Berlin-like field (T), as the orientation tests.
FIELD = np.array([0.0, 18.66e-6, -45.79e-6])
NOISE_T = 0.3e-6
START_YAWS_DEG = tuple(range(0, 360, 5))
# (tilt deg, axis, sway deg, turn rate rad/s, duration s, noise, with covariance)
CASES = (
    (10.0, 'y', 0.0, 0.5, 40.0, False, False),
    (30.0, 'y', 0.0, 0.0, 20.0, False, False),
    (30.0, 'y', 0.0, 0.5, 40.0, False, False),
    (30.0, 'y', 5.0, 0.5, 40.0, True, False),
    (21.0, 'y', 0.0, 0.5, 40.0, True, True),
    (22.0, 'y', 0.0, 0.5, 40.0, True, True),
    (23.5, 'y', 0.0, 0.5, 40.0, True, True),
    (22.0, 'x', 1.0, 0.5, 40.0, True, True),
    (18.0, 'y', 5.0, 0.5, 40.0, True, True),
    (20.0, 'y', 5.0, 0.5, 40.0, True, True),
    (22.0, 'y', 5.0, 0.5, 40.0, True, True),
    (24.0, 'y', 5.0, 0.5, 40.0, True, True),
    (20.0, 'y', 8.0, 0.5, 40.0, True, True),
    (25.0, 'x', 8.0, 0.5, 40.0, True, True),
    (35.0, 'x', 8.0, 0.5, 40.0, True, True),
)


def run_one(case, start_yaw_deg):
    """Return (final error deg, first heading's time or None, heading at the end?) of a run."""
    from calib3d_ros.navigation.orientation_filter import (
        OrientationFilter, OrientationFilterConfig)

    tilt_deg, axis, sway_deg, turn_rate, duration_s, noisy, with_covariance = case
    rng = np.random.default_rng(int(start_yaw_deg))
    t = np.arange(int(duration_s * RATE_HZ)) / RATE_HZ
    yaw = math.radians(start_yaw_deg) + turn_rate * np.clip(t - 5.0, 0.0, None)
    tilt = math.radians(tilt_deg) + math.radians(sway_deg) * np.sin(2 * math.pi * 1.8 * t)
    truth = Rotation.from_euler('z', yaw[:, None]) * Rotation.from_euler(axis, tilt[:, None])
    rates = np.vstack([(truth[:-1].inv() * truth[1:]).as_rotvec() * RATE_HZ, np.zeros((1, 3))])
    accel = truth.inv().apply(GRAVITY) + rng.normal(0, 0.02 if noisy else 0.0, (t.size, 3))
    mag = truth.inv().apply(FIELD) + rng.normal(0, NOISE_T if noisy else 0.0, (t.size, 3))
    mag[:, 2] = np.nan
    covariance = np.eye(3) * NOISE_T ** 2 if with_covariance else None
    orientation_filter = OrientationFilter(
        OrientationFilterConfig(planar_mag_inclination=math.radians(INCLINATION_DEG)))
    first_heading_s = None
    for k in range(t.size):
        orientation_filter.update_imu(t[k], accel[k], rates[k])
        if k % 2 == 0:
            orientation_filter.update_mag(t[k], mag[k], covariance)
        if first_heading_s is None and orientation_filter.heading_initialized:
            first_heading_s = float(t[k])
    error = math.degrees((orientation_filter.orientation * truth[-1].inv()).magnitude())
    return error, first_heading_s, orientation_filter.heading_initialized


def run_case(case):
    """Return the row of one case over every start heading."""
    runs = [run_one(case, yaw) for yaw in START_YAWS_DEG]
    # A run that ends without a heading has only its relative yaw: not counted as off.
    errors = np.array([run[0] for run in runs if run[2]])
    firsts = [run[1] for run in runs if run[1] is not None]
    return {
        'off': int(np.sum(errors > 10.0)),
        'max': float(errors.max()) if errors.size else math.nan,
        'median': float(np.median(errors)) if errors.size else math.nan,
        'no_heading': sum(not run[2] for run in runs),
        'first_median': float(np.median(firsts)) if firsts else math.nan,
        'first_max': float(max(firsts)) if firsts else math.nan,
    }


def main():
    """Run every case (in parallel, one process per CPU) and write the results file."""
    started = time.monotonic()
    with ProcessPoolExecutor(max_workers=os.cpu_count() or 1) as pool:
        rows = list(pool.map(run_case, CASES))
    lines = [
        '# A tilted 2D compass against the start heading',
        '',
        f'`python bench/bench_planar_tilt.py`; {len(START_YAWS_DEG)} start headings per case, '
        f'inclination {INCLINATION_DEG} deg (root boundary at a tilt of '
        f'{90.0 - INCLINATION_DEG:.1f} deg), readings at 50 Hz, noise {NOISE_T * 1e6:.1f} uT '
        "and 0.02 m/s^2 where noisy, covariance the noise's where given; turning at 0.5 rad/s "
        'after 5 s standing. Errors are the final attitude error (deg) of the runs that '
        'end with a heading; a run without one (its yaw only relative to the start, as the '
        'dead reckoning then says) is counted apart.',
        '',
        '| tilt (deg) | axis | sway (deg) | turn (rad/s) | s | noisy | covariance | > 10 deg off '
        '| max | median | no heading | first heading (s): median / max |',
        '|---|---|---|---|---|---|---|---|---|---|---|---|',
    ]

    def shown(value, digits):
        return '-' if math.isnan(value) else f'{value:.{digits}f}'

    for case, row in zip(CASES, rows):
        tilt_deg, axis, sway_deg, turn_rate, duration_s, noisy, with_covariance = case
        lines.append(
            f'| {tilt_deg:g} | {axis} | {sway_deg:g} | {turn_rate:g} | {duration_s:g} | '
            f'{"yes" if noisy else "no"} | {"yes" if with_covariance else "no"} | '
            f'{row["off"]}/{len(START_YAWS_DEG)} | {shown(row["max"], 1)} | '
            f'{shown(row["median"], 2)} | {row["no_heading"]} | '
            f'{shown(row["first_median"], 2)} / {shown(row["first_max"], 2)} |')
    lines += ['', f'{platform.python_implementation()} {platform.python_version()}, '
              f'{os.cpu_count()} CPUs; {time.monotonic() - started:.0f} s.', '']
    RESULTS.write_text('\n'.join(lines))
    print('\n'.join(lines))


if __name__ == '__main__':
    main()
