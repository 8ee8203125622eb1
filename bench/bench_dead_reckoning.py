"""
Benchmark: closed-loop error of the foot-mounted dead reckoning (ZUPT INS) on real walks.

The foot-mounted real walks of ../shared/data (x-io gait tracking, MIT; OpenShoe, ISC):
closed-loop error as % of distance with the ZUPT INS (default ZuptConfig, one parameter set
for all walks; the distance is the estimate's own horizontal path length), in 3D and
horizontally, with the stance phases and the standstill blocks the zero angular rate update
used.

Next to it, as a reference and not as our method, the x-io authors' own method re-implemented
from its description (their Gait-Tracking README): Fusion AHRS (PyPI ``imufusion``, a bench-only
dependency; the column reads n/a without it) for the earth-frame acceleration, motion wherever
that acceleration exceeds 3 m/s^2 widened by 0.1 s either side, velocity integrated during
motion and zero otherwise, the velocity drift over each motion period removed linearly, then
integrated to position. The drift removal needs the end of each motion period: non-causal.

The hip-worn walks and their three calibration variants are measured through ``evaluate``'s
own code path by ``bench/bench_paper_table.py`` (``--known-step-length`` adds the walker's
step length given, which this benchmark used to measure on an array-level copy of that path).

Run: ``PYTHONPATH=. .venv/bin/python bench/bench_dead_reckoning.py`` (about 15 s); writes
bench/results/dead_reckoning.md, or ``--output FILE``; ``--print-only`` writes nothing.
"""
import argparse
import math
from pathlib import Path
import platform
import time

from calib3d_ros.navigation.evaluation import closed_loop_error
from calib3d_ros.navigation.zupt_ins import ZuptIns
import numpy as np

REPO = Path(__file__).resolve().parents[1]

SHARED = REPO.parent / 'shared' / 'data'
STANDARD_GRAVITY = 9.80665
# The x-io method's published settings: motion threshold on the earth-frame acceleration with
# gravity removed, the margin added before and after each motion, Fusion's gain, acceleration
# rejection (degrees) and recovery timeout.
XIO_MOTION_THRESHOLD = 3.0
XIO_MARGIN_S = 0.1
XIO_GAIN = 0.5
XIO_ACCEL_REJECTION_DEG = 10.0
XIO_REJECTION_TIMEOUT_S = 5.0


def fusion_earth_acceleration(t, accel, gyro):
    """
    Return the earth-frame acceleration (m/s^2, gravity removed) from Fusion AHRS, or None.

    ``accel`` in m/s^2 and ``gyro`` in rad/s; samples whose time does not increase must have
    been dropped. None when imufusion is not installed.
    """
    try:
        import imufusion
    except ImportError:
        return None
    dt = np.diff(t, prepend=t[0])
    rate = 1.0 / float(np.median(dt[1:]))
    settings = imufusion.AhrsSettings()
    settings.convention = imufusion.CONVENTION_ENU
    settings.gain = XIO_GAIN
    settings.gyroscope_range = 2000.0
    settings.acceleration_rejection = XIO_ACCEL_REJECTION_DEG
    settings.magnetic_rejection = 0.0
    settings.rejection_timeout = int(XIO_REJECTION_TIMEOUT_S * rate)
    settings.sample_rate = int(round(rate))
    ahrs = imufusion.Ahrs()
    ahrs.set_settings(settings)
    accel_g = accel / STANDARD_GRAVITY
    gyro_dps = np.degrees(gyro)
    earth = np.empty((t.size, 3))
    for k in range(t.size):
        if k:
            ahrs.set_sample_period(float(dt[k]))
        ahrs.update_no_magnetometer(gyro_dps[k], accel_g[k])
        earth[k] = ahrs.get_earth_acceleration()
    return earth * STANDARD_GRAVITY


def xio_reference_positions(t, accel, gyro):
    """
    Return (t, positions) of the x-io authors' method, or None without imufusion.

    Non-causal: the velocity drift of each motion period is removed once the period has ended.
    """
    keep = np.concatenate([[True], np.diff(t) > 0.0])
    t, accel, gyro = t[keep], accel[keep], gyro[keep]
    earth = fusion_earth_acceleration(t, accel, gyro)
    if earth is None:
        return None
    dt = np.diff(t, prepend=t[0])
    margin = int(round(XIO_MARGIN_S / float(np.median(dt[1:]))))
    above = np.linalg.norm(earth, axis=1) > XIO_MOTION_THRESHOLD
    # Widen every motion sample by the margin on both sides (a dilation of the mask).
    widened = np.convolve(above.astype(float), np.ones(2 * margin + 1), mode='same')
    moving = widened > 0.5
    velocity = np.zeros((t.size, 3))
    for k in range(1, t.size):
        if moving[k]:
            velocity[k] = velocity[k - 1] + earth[k] * dt[k]
    edges = np.diff(np.concatenate([[0], moving.astype(int), [0]]))
    for start, stop in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)):
        if stop < t.size:
            # The velocity at the end of a motion period is all drift: remove it as a ramp.
            ramp = np.arange(stop - start)[:, None] / max(stop - start - 1, 1)
            velocity[start:stop] -= velocity[stop - 1] * ramp
    return t, np.cumsum(velocity * dt[:, None], axis=0)


def foot_walks():
    """Return closed-loop metrics of the ZUPT INS on the real foot-mounted walks."""
    walks = []
    for name in ('short_walk', 'long_walk'):
        path = SHARED / 'xio_gait_tracking' / f'{name}.csv'
        if path.exists():
            data = np.loadtxt(path, delimiter=',', skiprows=1)
            walks.append((f'x-io {name}', data[:, 0], data[:, 4:7] * STANDARD_GRAVITY,
                          np.radians(data[:, 1:4]),
                          {'short_walk': '0.33 % (82 mm)', 'long_walk': '0.70 % (421 mm)'}[name]))
    for name in ('Measurement_100521_2', 'Measurement_100521_30'):
        path = SHARED / 'openshoe_microstrain_loops' / f'{name}_data_inert.txt'
        if path.exists():
            tokens = path.read_text().split()[32:]
            rows = np.array(tokens[:len(tokens) // 17 * 17]).reshape(-1, 17)
            t = rows[:, 10].astype(float)
            walks.append((f'OpenShoe {name}', t - t[0], rows[:, 1:4].astype(float)
                          * STANDARD_GRAVITY, rows[:, 4:7].astype(float), 'returned within 1 cm'))
    results = []
    for label, t, accel, gyro, reference in walks:
        ins = ZuptIns()
        positions = np.empty((t.size, 3))
        for k in range(t.size):
            ins.update_imu(t[k], accel[k], gyro[k])
            positions[k] = ins.position
        full = closed_loop_error(positions)
        horizontal = closed_loop_error(positions, horizontal=True)
        xio = (math.nan, math.nan)
        baseline = xio_reference_positions(t, accel, gyro)
        if baseline is not None:
            xio = (closed_loop_error(baseline[1]).final_error_percent,
                   closed_loop_error(baseline[1], horizontal=True).final_error_percent)
        results.append((label, full.distance_m, full.final_error_m, full.final_error_percent,
                        horizontal.final_error_percent, ins.step_count, ins.zaru_updates,
                        reference) + xio)
    return results


def foot_section(foot, note=''):
    lines = ['## Foot-mounted real walks (ZUPT INS, closed loop)', '']
    if note:
        lines += [note, '']
    lines += ['| walk | distance m | final error m | error % (3D) | error % (horizontal) | '
              'stance phases | standstill blocks (ZARU) | authors / source | '
              'x-io method here, % (3D) | x-io method here, % (horizontal) |',
              '|---|---|---|---|---|---|---|---|---|---|']
    for (label, distance, final, percent, horizontal, steps, zaru, reference, xio_full,
         xio_horizontal) in foot:
        xio = ('n/a (no imufusion) | n/a' if math.isnan(xio_full)
               else f'{xio_full:.2f} | {xio_horizontal:.2f}')
        lines.append(f'| {label} | {distance:.1f} | {final:.3f} | {percent:.2f} | '
                     f'{horizontal:.2f} | {steps} | {zaru} | {reference} | {xio} |')
    lines += ['', 'Goal (issue 6): foot-mounted closed loop <= 0.7 % of distance. The hip-worn '
              'walks: `paper_table.md`. "x-io method here": the x-io authors\' method '
              're-implemented from its description (Fusion AHRS, threshold on the earth-frame '
              'acceleration, linear removal of the velocity drift over each motion period), '
              'non-causal, a reference only; its distance is its own path length.', '']
    return lines


def main():
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--output', default=str(REPO / 'bench' / 'results' / 'dead_reckoning.md'))
    parser.add_argument('--print-only', action='store_true', help='print, write nothing')
    args = parser.parse_args()
    started = time.perf_counter()
    foot = foot_walks()
    note = (f'Measured {time.strftime("%Y-%m-%d %H:%M")} on {platform.machine()} '
            f'({platform.python_version()}) in {time.perf_counter() - started:.0f} s by '
            '`PYTHONPATH=. .venv/bin/python bench/bench_dead_reckoning.py`.')
    text = '\n'.join(['# Dead reckoning: foot-mounted real walks', ''] + foot_section(foot, note))
    if not args.print_only:
        Path(args.output).write_text(text)
    print(text)


if __name__ == '__main__':
    main()
