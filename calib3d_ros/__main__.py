"""Command-line entry point: ``python -m calib3d_ros <command>`` (or ``calib3d``)."""
import argparse
import importlib
import sys

from calib3d_ros.commands import COMMAND_MODULES


def build_parser():
    """Return the top-level parser with one subparser per available command."""
    parser = argparse.ArgumentParser(
        prog='calib3d',
        description='Continuous IMU calibration from natural motion: fit, replay, simulate, '
                    'evaluate.')
    subparsers = parser.add_subparsers(dest='command', metavar='COMMAND')
    for module_name in COMMAND_MODULES:
        try:
            module = importlib.import_module('calib3d_ros.commands.' + module_name)
        except ModuleNotFoundError as error:
            if error.name != 'calib3d_ros.commands.' + module_name:
                raise
            continue
        sub = subparsers.add_parser(module.NAME, help=module.HELP, description=module.HELP)
        module.add_arguments(sub)
        sub.set_defaults(handler=module.run)
    return parser


def main(argv=None):
    """Parse ``argv`` (without ROS arguments) and run the chosen command; return its exit code."""
    if argv is None:
        argv = sys.argv[1:]
    argv = _strip_ros_arguments(argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, 'handler', None) is None:
        parser.print_help()
        return 2
    try:
        return int(args.handler(args) or 0)
    except KeyboardInterrupt:
        # (Said, so that a script's log shows why nothing came out; replay removes its
        # partial output bag.)
        print(f'{argv[0]}: interrupted', file=sys.stderr)
        return 130


def _strip_ros_arguments(argv):
    """Drop ``--ros-args ... [--]`` that ``ros2 run`` may append."""
    if '--ros-args' not in argv:
        return list(argv)
    start = argv.index('--ros-args')
    rest = argv[start + 1:]
    end = rest.index('--') + 1 if '--' in rest else len(rest)
    return list(argv[:start]) + list(rest[end:])


if __name__ == '__main__':
    sys.exit(main())
