"""
What the dead reckoning costs: per message, per replay, per evaluate.

- Per IMU message: ``DeadReckoningProcessor`` over the hip walk's calibrated stream (the
  replay's output, serialized), through the message path (deserialize, ``on_imu`` /
  ``on_mag``, serialize the Odometry: what an rclpy node with typed subscriptions does)
  and through the CDR path the node uses (``on_imu_cdr`` / ``on_mag_cdr``); the two
  alternate, median of ``--repeats``.
- Per replay: ``replay_bag(..., dead_reckoning=True)`` on every bag in ``bags/`` against the
  same replay without dead reckoning (x-io in ZUPT mode), median of ``--repeats``.
- Per evaluate: ``evaluate_bag`` on the hip walk with ``jobs=1`` and with one process per
  CPU, alternating, median of ``--repeats``.

Usage: ``python bench/bench_dead_reckoning_cost.py [--repeats 3]``; results in
``bench/results/dead_reckoning_cost.md``.
"""
import argparse
import os
from pathlib import Path
import statistics
import sys
import tempfile
import time

BENCH_DIR = Path(__file__).resolve().parent
REPO_ROOT = BENCH_DIR.parent
sys.path.insert(0, str(REPO_ROOT))
RESULTS_FILE = BENCH_DIR / 'results' / 'dead_reckoning_cost.md'
BAGS_DIR = REPO_ROOT / 'bags'
HIP_WALK = BAGS_DIR / 'hip_walk_loop'


def calibrated_stream(bag):
    """Return the replay's calibrated Imu / MagneticField as ``[(is_imu, cdr bytes)]``."""
    from calib3d_ros.ros.bag_replay import replay_bag
    from rclpy.serialization import serialize_message
    result = replay_bag(bag, keep_messages=True)
    stamped = [(m.header.stamp.sec, m.header.stamp.nanosec, True, m) for m in result.imu]
    stamped += [(m.header.stamp.sec, m.header.stamp.nanosec, False, m) for m in result.mag]
    stamped.sort(key=lambda item: item[:3])
    return [(is_imu, bytes(serialize_message(msg))) for _, _, is_imu, msg in stamped]


def message_path_s(stream, params):
    """Return the seconds the typed node's work takes over ``stream``."""
    from calib3d_ros.ros.dead_reckoning_processor import DeadReckoningProcessor
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import Imu, MagneticField
    processor = DeadReckoningProcessor(params)
    started = time.perf_counter()
    for is_imu, data in stream:
        if is_imu:
            odom = processor.on_imu(deserialize_message(data, Imu))
            if odom is not None:
                serialize_message(odom)
        else:
            processor.on_mag(deserialize_message(data, MagneticField))
    return time.perf_counter() - started


def cdr_path_s(stream, params):
    """Return the seconds ``dead_reckoning_node``'s work takes over ``stream``."""
    from calib3d_ros.ros.dead_reckoning_processor import DeadReckoningProcessor
    processor = DeadReckoningProcessor(params)
    started = time.perf_counter()
    for is_imu, data in stream:
        if is_imu:
            processor.on_imu_cdr(data)
        else:
            processor.on_mag_cdr(data)
    return time.perf_counter() - started


def replay_times(bag, params, repeats):
    """Return median seconds of the replay without and with dead reckoning."""
    from calib3d_ros.ros.bag_replay import replay_bag
    plain, with_dr = [], []
    with tempfile.TemporaryDirectory() as folder:
        for index in range(repeats):
            plain.append(replay_bag(bag, Path(folder) / f'p{index}',
                                    keep_messages=False).wall_time_s)
            with_dr.append(replay_bag(bag, Path(folder) / f'd{index}', keep_messages=False,
                                      dead_reckoning=True,
                                      dead_reckoning_params=params).wall_time_s)
    return statistics.median(plain), statistics.median(with_dr)


def evaluate_times(repeats):
    """Return ``{jobs: median seconds}`` of evaluate_bag on the hip walk."""
    from calib3d_ros.commands.evaluate import evaluate_bag
    times = {1: [], None: []}
    for index in range(repeats):
        for jobs in ((1, None) if index % 2 == 0 else (None, 1)):
            started = time.perf_counter()
            evaluate_bag(HIP_WALK, jobs=jobs)
            times[jobs].append(time.perf_counter() - started)
    return {jobs: statistics.median(values) for jobs, values in times.items()}


def main():
    """Measure, print and write the results file."""
    from calib3d_ros.commands.evaluate import default_dead_reckoning_params
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--repeats', type=int, default=3)
    args = parser.parse_args()
    started = time.monotonic()
    params = default_dead_reckoning_params()
    stream = calibrated_stream(HIP_WALK)
    imu_messages = sum(1 for is_imu, _ in stream if is_imu)
    message_runs, cdr_runs = [], []
    for index in range(args.repeats):
        runs = ((message_runs, message_path_s), (cdr_runs, cdr_path_s))
        for target, measure in (runs if index % 2 == 0 else runs[::-1]):
            target.append(measure(stream, params))
    per_message = {name: statistics.median(runs) / imu_messages * 1e6
                   for name, runs in (('message', message_runs), ('cdr', cdr_runs))}
    print(f'per IMU message: message path {per_message["message"]:.0f} us, CDR path '
          f'{per_message["cdr"]:.0f} us', flush=True)
    replays = []
    for bag in sorted(p for p in BAGS_DIR.iterdir() if (p / 'metadata.yaml').is_file()):
        mode = 'zupt' if bag.name.startswith('real_xio') else 'pdr'
        plain, with_dr = replay_times(bag, dict(params, mode=mode), args.repeats)
        replays.append((bag.name, mode, plain, with_dr))
        print(f'{bag.name}: replay {plain:.2f} s, with dead reckoning {with_dr:.2f} s',
              flush=True)
    evaluate = evaluate_times(args.repeats)
    print(f'evaluate hip_walk_loop: jobs=1 {evaluate[1]:.2f} s, one per CPU '
          f'{evaluate[None]:.2f} s', flush=True)
    load = os.getloadavg()
    lines = [
        '# What the dead reckoning costs', '',
        f'Written by `bench/bench_dead_reckoning_cost.py --repeats {args.repeats}` on '
        f'{os.uname().machine} ({os.cpu_count()} CPUs), Python {sys.version.split()[0]}, in '
        f'{time.monotonic() - started:.0f} s; load average at the end {load[0]:.1f}. '
        'Medians; the machine is shared.', '',
        '## Per IMU message (hip_walk_loop, its calibrated stream)', '',
        '| path | us per IMU message |', '|---|---|',
        f'| message objects (deserialize, on_imu / on_mag, serialize the Odometry) | '
        f'{per_message["message"]:.0f} |',
        f'| CDR bytes (on_imu_cdr / on_mag_cdr: dead_reckoning_node) | '
        f'{per_message["cdr"]:.0f} |',
        '', f'{imu_messages} IMU messages; the cost of the executor per message is not in '
        'either.', '',
        '## Replay with and without dead reckoning', '',
        '| bag | dead-reckoning mode | replay s | with dead reckoning s |',
        '|---|---|---|---|']
    lines += [f'| {name} | {mode} | {plain:.2f} | {with_dr:.2f} |'
              for name, mode, plain, with_dr in replays]
    lines += ['', '## evaluate on hip_walk_loop (in-process)', '',
              '| jobs | s |', '|---|---|',
              f'| 1 (one variant after the other) | {evaluate[1]:.2f} |',
              f'| one process per CPU | {evaluate[None]:.2f} |', '']
    RESULTS_FILE.write_text('\n'.join(lines))
    print(f'wrote {RESULTS_FILE}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
