"""The ``main()`` of the board and dead-reckoning nodes: init, create, spin, a one-line refusal."""
from pathlib import Path
import sys

import rclpy
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException


def printed_help(node_class, args=None):
    """
    Print the node's help and return True when its arguments ask for it (-h, --help).

    The arguments before ``--ros-args`` only: without this ``calibration_node --help``
    started the node.
    """
    argv = list(sys.argv[1:] if args is None else args[1:])
    own = argv[:argv.index('--ros-args')] if '--ros-args' in argv else argv
    if not {'-h', '--help'} & set(own):
        return False
    module = sys.modules.get(node_class.__module__)
    summary = ((module.__doc__ or '').strip().splitlines() or [''])[0] if module else ''
    print(f'{summary.replace("``", "")}\n\nusage: {Path(sys.argv[0]).name} [--ros-args '
          '-r __ns:=/NAMESPACE '
          '-p NAME:=VALUE --params-file FILE.yaml ...]\n\nIts parameters, with defaults, '
          'ranges and descriptions: docs/parameters.md, or `ros2 param describe` on the '
          'running node.')
    return True


def run_node(node_class, args=None, spin=rclpy.spin):
    """
    Create ``node_class()`` and ``spin(node)`` until Ctrl-C or shutdown; return the exit code.

    Unusable start parameters (out of range for their descriptor, or refused by the node
    while it is created) give one line on stderr and exit code 1 instead of a traceback.
    ``node.shutdown()`` (closing the port, stopping the board), where the node has one, runs
    before the node is destroyed.
    """
    if printed_help(node_class, args):
        return 0
    rclpy.init(args=args)
    node = None
    try:
        node = node_class()
        spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RuntimeError:
        # A publish in flight while Ctrl-C shuts the context down fails inside rclpy
        # ("publisher's context is invalid"): that is the shutdown, not an error. Anything
        # while the context is still up is.
        if rclpy.ok():
            raise
    except (ValueError, InvalidParameterTypeException, InvalidParameterValueException) as error:
        if node is not None:
            raise
        print(f'[{node_class.__name__}] refusing to start: {error}', file=sys.stderr)
        return 1
    finally:
        if node is not None:
            if hasattr(node, 'shutdown'):
                node.shutdown()
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
