"""The ``main()`` of the board and dead-reckoning nodes: init, create, spin, a one-line refusal."""
import sys

import rclpy
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException


def run_node(node_class, args=None, spin=rclpy.spin):
    """
    Create ``node_class()`` and ``spin(node)`` until Ctrl-C or shutdown; return the exit code.

    Unusable start parameters (out of range for their descriptor, or refused by the node
    while it is created) give one line on stderr and exit code 1 instead of a traceback.
    ``node.shutdown()`` (closing the port, stopping the board), where the node has one, runs
    before the node is destroyed.
    """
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
