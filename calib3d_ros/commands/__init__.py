"""
Subcommands of `python -m calib3d_ros` (one module per command).

Each module defines ``NAME``, ``HELP``, ``add_arguments(parser)`` and ``run(args) -> int``.
"""

COMMAND_MODULES = (
    'fit',
    'stability',
    'simulate',
    'replay',
    'evaluate',
    'demo',
)
