"""
``simulate``: a scenario and a seed to a rosbag2 (mcap) bag with the raw topics and ground truth.

``simulate SCENARIO --seed N --output BAG [--board inemo|bodyguard] [--duration S]`` writes
one bag; ``--all-bags --output-dir bags`` regenerates the committed bags (and converts the
real recording); ``--from-recording xio_fusion_sensor_data --output BAG`` converts a real
recording of ../shared/data into a bag; ``--list`` shows the scenarios.
"""
import argparse
import csv
from pathlib import Path
import shutil
import sys

from calib3d_ros.commands import count_at_least, new_bag_path, not_applying
from calib3d_ros.simulation.scenarios import ScenarioError, SCENARIOS, simulate_scenario
import numpy as np

NAME = 'simulate'
HELP = 'simulate a scenario (person motion + board errors) into a rosbag2 bag'

# The committed bags: directory -> (scenario, seed, board, duration s or None = natural).
# Ground truth odometry at 25 Hz keeps them at a few MB (the IMU stays at 100 Hz).
COMMITTED_BAGS = {
    'wrist_small_motion': ('wrist_small_motion', 1, None, None),
    'hip_walk_loop': ('hip_walk_loop', 1, None, 100.0),
    'full_rotations': ('full_rotations', 1, None, None),
    'magnetic_disturbance': ('magnetic_disturbance', 1, None, None),
    'compass_2d_walk': ('compass_2d_walk', 1, 'bodyguard', None),
}
COMMITTED_ODOM_EVERY = 4
REAL_RECORDINGS = ('xio_fusion_sensor_data',)
STANDARD_GRAVITY = 9.80665


def add_arguments(parser):
    """Add the command's options to ``parser``."""
    parser.add_argument('scenario', nargs='?', help='scenario name (see --list)')
    parser.add_argument('--seed', type=count_at_least(0), default=1,
                        help='random seed, a whole number >= 0 (default 1)')
    parser.add_argument('--output', type=new_bag_path,
                        help='output bag directory (must not exist)')
    parser.add_argument('--board', choices=('inemo', 'bodyguard'),
                        help="board to simulate (default: the scenario's own)")
    parser.add_argument('--duration', type=float, help='seconds (default: the whole scenario)')
    parser.add_argument('--gesture', action=argparse.BooleanOptionalAction, default=None,
                        help='start the walk with the calibration gesture (default: as the '
                             'scenario does; the hip walks do); --no-gesture walks off at once')
    parser.add_argument('--odom-every', type=count_at_least(1), default=1,
                        help='ground truth on every N-th IMU sample (default 1)')
    parser.add_argument('--all-bags', action='store_true',
                        help='regenerate the committed bags into --output-dir')
    parser.add_argument('--output-dir', default='bags', help='directory for --all-bags')
    parser.add_argument('--from-recording', metavar='NAME', choices=REAL_RECORDINGS,
                        help='convert a real recording of ../shared/data into --output')
    parser.add_argument('--data-dir', help='folder of the real recordings '
                        '(default ../shared/data next to the repository)')
    parser.add_argument('--list', action='store_true', help='list the scenarios and exit')


def run(args):
    """Run the command; return the exit code."""
    from calib3d_ros.ros.simulated_bag import write_simulated_bag
    from calib3d_ros.storage.bags import BagError
    if args.list:
        for name, spec in SCENARIOS.items():
            print(f'{name:22s} {spec.board:9s} {spec.placement:6s} {spec.description}')
        return 0
    if args.all_bags:
        # The committed bags have fixed scenarios, seeds and lengths: these options were
        # dropped without a word.
        ignored = [option for option, given in (
            ('SCENARIO', args.scenario), ('--seed', args.seed != 1), ('--output', args.output),
            ('--board', args.board), ('--duration', args.duration is not None),
            ('--gesture', args.gesture is not None), ('--odom-every', args.odom_every != 1),
            ('--from-recording', args.from_recording)) if given]
        problem = not_applying(ignored, '--all-bags (the committed bags are fixed)')
        if problem:
            return _fail(problem)
        return _all_bags(Path(args.output_dir), args.data_dir)
    if args.from_recording:
        if not args.output:
            return _fail('--from-recording needs --output BAG')
        return _convert(args.from_recording, Path(args.output), args.data_dir)
    if not args.scenario or not args.output:
        return _fail('give a SCENARIO and --output BAG (or --all-bags / --list)')
    try:
        recording = simulate_scenario(args.scenario, args.seed, board=args.board,
                                      duration_s=args.duration, gesture=args.gesture)
    except ScenarioError as error:
        return _fail(str(error))
    if Path(args.output).exists():
        return _fail(f'{args.output} exists already; choose a new output path')
    try:
        counts = write_simulated_bag(recording, args.output, odom_every=args.odom_every)
    except (BagError, OSError) as error:
        return _fail(f'{args.output}: cannot write: {error}')
    print(f'{args.output}: {recording.name} seed {recording.seed} on {recording.board}, '
          f'{recording.duration_s:.1f} s, {recording.path_length_m:.1f} m; '
          + ', '.join(f'{topic} {count}' for topic, count in counts.items()))
    return 0


def _fail(reason):
    print(f'simulate: {reason}', file=sys.stderr)
    return 2


def _all_bags(output_dir, data_dir):
    from calib3d_ros.ros.simulated_bag import write_simulated_bag
    try:
        output_dir.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        return _fail(f'{output_dir}: cannot write: {error}')
    # Each bag is written beside the old one and takes its place only once whole: a bag
    # that cannot be made (its recording not here, a full disk) leaves the old one alone.
    for directory, (scenario, seed, board, duration) in COMMITTED_BAGS.items():
        path = output_dir / directory
        fresh = _fresh_path(path)
        recording = simulate_scenario(scenario, seed, board=board, duration_s=duration)
        counts = write_simulated_bag(recording, fresh, odom_every=COMMITTED_ODOM_EVERY)
        _replace(path, fresh)
        print(f'{path}: {recording.duration_s:.1f} s, {recording.path_length_m:.1f} m, '
              f'{sum(counts.values())} messages')
    for name in REAL_RECORDINGS:
        path = output_dir / ('real_' + name)
        source = _data_root(data_dir) / name / 'sensor_data.csv'
        if not source.is_file():
            print(f'{path}: left as it is: {source} not found (give --data-dir)',
                  file=sys.stderr)
            continue
        fresh = _fresh_path(path)
        code = _convert(name, fresh, data_dir, licences_root=output_dir)
        if code:
            return code
        _replace(path, fresh)
    return 0


def _fresh_path(path):
    # The same folder name in a scratch folder: the name is written inside the bag.
    fresh = path.parent / '.new_bags' / path.name
    if fresh.exists():
        shutil.rmtree(fresh)  # left by an interrupted run
    fresh.parent.mkdir(exist_ok=True)
    return fresh


def _replace(path, fresh):
    """Put the bag folder ``fresh`` in the place of ``path``."""
    if path.exists():
        shutil.rmtree(path)
    fresh.rename(path)
    try:
        fresh.parent.rmdir()
    except OSError:
        pass  # other bags still on their way


def _data_root(data_dir):
    if data_dir:
        return Path(data_dir)
    return Path(__file__).resolve().parents[3] / 'shared' / 'data'


def load_xio_fusion(csv_path):
    """
    Return ``(t, accel m/s^2, gyro rad/s, mag tesla)`` of x-io's Fusion ``sensor_data.csv``.

    Columns: time s, gyro deg/s, accel g, mag uT. Rows that do not parse are skipped.
    """
    rows = []
    with open(csv_path, newline='') as handle:
        reader = csv.reader(handle)
        next(reader, None)
        for record in reader:
            try:
                rows.append([float(v) for v in record[:10]])
            except ValueError:
                continue
    data = np.array(rows, dtype=float).reshape(-1, 10)
    if len(data) < 2:
        raise ValueError(f'{csv_path}: {len(data)} rows of time, gyro, accel and mag (need 2)')
    t = data[:, 0] - data[0, 0]
    gyro = np.radians(data[:, 1:4])
    accel = data[:, 4:7] * STANDARD_GRAVITY
    mag = data[:, 7:10] * 1e-6
    return t, accel, gyro, mag


def _convert(name, path, data_dir, licences_root=None):
    from calib3d_ros.ros.simulated_bag import real_recording_messages
    from calib3d_ros.ros.cdr_messages import DeterministicBagWriter
    from calib3d_ros.storage.bags import BagError
    folder = _data_root(data_dir) / name
    source = folder / 'sensor_data.csv'
    if not source.is_file():
        return _fail(f'{source}: not found (give --data-dir)')
    if path.exists():
        return _fail(f'{path} exists already; choose a new output path')
    try:
        t, accel, gyro, mag = load_xio_fusion(source)
    except (OSError, UnicodeDecodeError, csv.Error, ValueError) as error:
        return _fail(f'cannot read {source}: {error}')
    count = 0
    try:
        with DeterministicBagWriter(path) as writer:
            for topic, msg, stamp_ns in real_recording_messages(t, accel, gyro, mag):
                writer.write(topic, msg, stamp_ns)
                count += 1
    except (BagError, OSError) as error:
        return _fail(f'{path}: cannot write: {error}')
    # The upstream licence and source travel with the data, beside the bag directory.
    licences = (licences_root or path.parent) / 'licenses' / name
    licences.mkdir(parents=True, exist_ok=True)
    for licence in sorted(folder.glob('LICENSE*')) + [folder / 'SOURCE.txt']:
        if licence.is_file():
            shutil.copyfile(licence, licences / licence.name)
    print(f'{path}: converted {name} ({t[-1]:.1f} s, {count} messages); '
          f'licence and source in {licences}')
    return 0
