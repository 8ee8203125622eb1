"""
Memory soak: whether the calibration node's message path levels off over a long run.

``bench_load.py`` sees the node for a couple of minutes over DDS, too short to tell a
filling cache from a leak. This feeds the node's own per-message code (raw CDR in, as the
subscriptions deliver it: ``cdr_messages.calibrate_imu_cdr`` / ``calibrate_mag_cdr`` on a
``CalibrationProcessor``) with ``--minutes`` of the load benchmark's synthetic board (1 kHz
IMU + 100 Hz magnetometer, turning through all orientations with pauses, so every
calibrator keeps refitting), as fast as the CPU allows, and samples the process RSS once per
simulated minute. Writes bench/results/memory.md. Usage:
``PYTHONPATH=. .venv/bin/python bench/bench_memory.py [--minutes 30]``.
"""
import argparse
from pathlib import Path
import platform
import sys
import time

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / 'bench'))
RESULTS = REPO / 'bench' / 'results' / 'memory.md'


def rss_mib():
    """Return this process's resident set size in MiB (Linux /proc)."""
    for line in Path('/proc/self/status').read_text().splitlines():
        if line.startswith('VmRSS:'):
            return int(line.split()[1]) / 1024.0
    return float('nan')


def soak(minutes, imu_rate=1000.0, mag_rate=100.0, seed=4):
    """Return ``[(simulated minute, RSS MiB, messages so far)]`` and the wall time."""
    from bench_load import synthetic_board_stream
    from calib3d_ros.ros.calibration_processor import CalibrationProcessor
    from calib3d_ros.ros.cdr_messages import calibrate_imu_cdr, calibrate_mag_cdr
    from calib3d_ros.ros.conversions import make_imu, make_magnetic_field, seconds_to_stamp
    from rclpy.serialization import serialize_message
    from std_msgs.msg import Header

    processor = CalibrationProcessor({'calibration_file': ''}, background=False,
                                     learn_batch=16)
    samples = []
    messages = 0
    started = time.perf_counter()
    # One simulated minute at a time keeps the stream's own arrays out of the figure.
    for minute in range(minutes):
        imu_t, accel, gyro, mag_t, mag = synthetic_board_stream(60.0, imu_rate, mag_rate,
                                                                seed + minute)
        offset = 60.0 * minute + 1.0
        mag_every = int(round(imu_rate / mag_rate))
        accel_cov, gyro_cov, mag_cov = np.eye(3) * 4e-4, np.eye(3) * 4e-6, np.eye(3) * 4e-14
        for k in range(imu_t.size):
            header = Header(stamp=seconds_to_stamp(offset + imu_t[k]), frame_id='imu_link')
            calibrate_imu_cdr(processor, serialize_message(
                make_imu(header, accel[k], gyro[k], accel_cov, gyro_cov)))
            messages += 1
            if k % mag_every == 0 and k // mag_every < len(mag):
                calibrate_mag_cdr(processor, serialize_message(
                    make_magnetic_field(header, mag[k // mag_every], mag_cov)))
                messages += 1
        processor.diagnostics(offset + 60.0, {'imu': offset + 60.0, 'mag': offset + 60.0})
        samples.append((minute + 1, rss_mib(), messages))
        print(f'minute {minute + 1}: RSS {samples[-1][1]:.1f} MiB, {messages} messages',
              flush=True)
    processor.close()
    return samples, time.perf_counter() - started


def write_report(samples, minutes, wall_s):
    """Write the RSS table and the slope over the second half of the run."""
    minute = np.array([s[0] for s in samples], float)
    rss = np.array([s[1] for s in samples], float)
    half = minute > minutes / 2
    slope = float(np.polyfit(minute[half], rss[half], 1)[0]) if half.sum() >= 2 else \
        float('nan')
    lines = ['# Memory soak of the calibration node message path', '',
             f'`bench/bench_memory.py --minutes {minutes}` on {platform.machine()} / Python '
             f'{platform.python_version()}: {minutes} simulated minutes of one board (1 kHz '
             "IMU + 100 Hz magnetometer, refits all the time) through the node's CDR "
             f'message path in {wall_s:.0f} s of wall time. RSS of the whole process, sampled '
             'at the end of each simulated minute.', '',
             '| simulated minute | RSS MiB | messages |', '|---|---|---|']
    lines += [f'| {m} | {r:.1f} | {n} |' for m, r, n in samples]
    lines += ['', f'Slope over the second half: {slope:+.3f} MiB per simulated minute '
              f'(first sample {rss[0]:.1f} MiB, peak {rss.max():.1f} MiB, last {rss[-1]:.1f} '
              'MiB).', '']
    RESULTS.write_text('\n'.join(lines))
    print('\n'.join(lines))


def main():
    """Run the soak and write the results file."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--minutes', type=int, default=30)
    args = parser.parse_args()
    samples, wall_s = soak(args.minutes)
    write_report(samples, args.minutes, wall_s)


if __name__ == '__main__':
    main()
