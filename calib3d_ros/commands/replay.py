"""
The ``replay`` command: the calibration node's code path over a bag, offline.

``replay INPUT_BAG --output OUTPUT_BAG [--params P.yaml] [--dead-reckoning
[--dead-reckoning-params DR.yaml]] [--namespace NS]``

Runs the calibration node's code over a bag as fast as the CPU allows and writes the
calibrated topics, ``/diagnostics`` and (optionally) ``/odom`` into a new mcap bag, then
prints the final calibration of each sensor, its state and the speed versus real time.
"""
import sys

from calib3d_ros.commands import new_bag_path, overwrites_input, seconds

import numpy as np

NAME = 'replay'
HELP = ('run the calibration node over a rosbag2 (sqlite3 / mcap) or ROS 1 bag and write '
        'the calibrated topics into an mcap bag')


def add_arguments(parser):
    """Add the replay options to ``parser``."""
    parser.add_argument('input_bag', metavar='INPUT_BAG', help='bag to read')
    parser.add_argument('--output', required=True, metavar='OUTPUT_BAG', type=new_bag_path,
                        help='mcap bag directory to create (must not exist)')
    parser.add_argument('--params', metavar='PARAMS.yaml', action='append',
                        help='calibration node parameters (/**: ros__parameters: ...); '
                             'again for more files, each over the ones before')
    parser.add_argument('--dead-reckoning', action='store_true',
                        help='also run dead reckoning on the calibrated data and write /odom')
    parser.add_argument('--dead-reckoning-params', metavar='DR.yaml',
                        help='dead_reckoning_node parameters for --dead-reckoning (default: '
                             'the package config/dead_reckoning.yaml, as evaluate and the '
                             'node take)')
    parser.add_argument('--variant', choices=('continuous', 'one-off', 'raw'),
                        default='continuous',
                        help='continuous calibration (default), one-off (adapt, then freeze) '
                             'or raw (no calibration applied)')
    parser.add_argument('--one-off-duration', type=seconds, default=60.0, metavar='S',
                        help='seconds of bag time to adapt before freezing (one-off)')
    parser.add_argument('--namespace', metavar='NS',
                        help='the board to replay in a bag of several (/wrist for '
                             '/wrist/imu/data_raw and /wrist/imu/mag; default: the root, '
                             'else the first with both)')


def run(args):
    """
    Replay, print the summary; return 0, or non-zero with a one-line reason on failure.

    2: the parameter file names a parameter or node that does not exist (a usage error,
    like a misspelt option); 1: anything else that stops the replay.
    """
    from calib3d_ros.ros.bag_replay import (
        board_namespace, parse_parameters_file, replay_bag, ReplayError,
        UnknownParameterError)
    from calib3d_ros.ros.parameter_names import merged_parameters
    problem = overwrites_input(args.output, args.input_bag)
    if problem:
        # (A bag written into the input's folder: fit and evaluate already refused this.)
        print(f'replay: --output: {problem}', file=sys.stderr)
        return 1
    if args.dead_reckoning_params and not args.dead_reckoning:
        print('replay: --dead-reckoning-params applies only with --dead-reckoning',
              file=sys.stderr)
        return 2
    dead_reckoning_params = None
    if args.dead_reckoning:
        from calib3d_ros.commands.evaluate import (
            checked_dead_reckoning_params, default_dead_reckoning_params_path)
        # (The built-in defaults were used: a declination of 0, where evaluate, the node and
        # the launch file take config/dead_reckoning.yaml's 3 deg.)
        dead_reckoning_params, code = checked_dead_reckoning_params(
            'replay', args.dead_reckoning_params or default_dead_reckoning_params_path())
        if code:
            return code
    warnings = []
    try:
        params = None
        namespace = board_namespace(args.input_bag, args.namespace) if args.params else None
        # In order, each over the ones before: as the launch file loads calibration.yaml,
        # then the board's file, then the placement's.
        for path in args.params or ():
            params = merged_parameters(params or {}, parse_parameters_file(
                path, warnings, namespace=namespace))
    except UnknownParameterError as error:
        print(f'replay: {error}', file=sys.stderr)
        return 2
    except ReplayError as error:
        print(f'replay: {error}', file=sys.stderr)
        return 1
    for warning in warnings:
        print(f'replay: warning: {warning}', file=sys.stderr)
    try:
        result = replay_bag(args.input_bag, args.output, params=params,
                            dead_reckoning=args.dead_reckoning,
                            dead_reckoning_params=dead_reckoning_params, variant=args.variant,
                            one_off_duration_s=args.one_off_duration, keep_messages=False,
                            namespace=args.namespace)
    except ReplayError as error:
        print(f'replay: {error}', file=sys.stderr)
        return 1
    print(format_summary(result))
    for warning in result.warnings:
        print(f'replay: warning: {warning}', file=sys.stderr)
    if result.error:
        print(f'replay: incomplete: {result.error}', file=sys.stderr)
        return 1
    return 0


def format_summary(result):
    """Return the human summary of a ReplayResult."""
    counts = result.counts
    lines = [
        f'{result.input_bag} -> {result.output_bag or "(no output)"} '
        f'[{result.variant}]',
        f'  imu {counts["imu_out"]}/{counts["imu_in"]} messages, '
        f'mag {counts["mag_out"]}/{counts["mag_in"]}, odom {counts["odom_out"]}, '
        f'diagnostics {counts["diagnostics_out"]}',
        f'  {result.bag_duration_s:.1f} s of bag in {result.wall_time_s:.2f} s: '
        f'{result.speed_factor:.0f}x real time',
    ]
    for sensor, estimate in result.estimates.items():
        lines.append(f'  {sensor}: {result.states.get(sensor, "?")}, model {estimate.model}, '
                     f'offset {_vector(estimate.offset)}, field {estimate.field:.6g}, '
                     f'rms {estimate.rms_residual:.3g}, coverage {estimate.coverage:.2f}')
        if estimate.model != 'identity':
            lines.append(f'    matrix {_vector(estimate.matrix)}')
        message = result.status_messages.get(sensor)
        if message:
            lines.append(f'    {message}')
        skipped = counts.get('skipped', {}).get(sensor)
        if skipped:
            lines.append('    skipped: ' + ', '.join(f'{n} {k}' for k, n in
                                                     sorted(skipped.items())))
    return '\n'.join(lines)


def _vector(values):
    array = np.asarray(values, dtype=float)
    if array.ndim == 2:
        return '[' + ', '.join(_vector(row) for row in array) + ']'
    return '[' + ', '.join(f'{v:.6g}' for v in array) + ']'
