"""
Subcommands of `python -m calib3d_ros` (one module per command).

Each module defines ``NAME``, ``HELP``, ``add_arguments(parser)`` and ``run(args) -> int``.
"""

import argparse
import math
import os
from pathlib import Path


def seconds(text):
    """Parse a finite number of seconds, at least 0: an argparse ``type``."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'not a number of seconds: {text!r}') from None
    if not (math.isfinite(value) and value >= 0.0):
        raise argparse.ArgumentTypeError(f'must be finite and >= 0, not {text}')
    return value


def new_bag_path(text):
    """Parse the path of an mcap bag folder to create: an argparse ``type``."""
    if not text.strip():
        raise argparse.ArgumentTypeError('must name a folder to create')
    if text.rstrip('/').endswith('.bag'):
        # Readers (rosbags' AnyReader among them) take a '.bag' for a ROS 1 file: a rosbag2
        # folder of that name could not be read back.
        raise argparse.ArgumentTypeError(f'{text!r}: a .bag name is a ROS 1 bag file; name '
                                         'the rosbag2 folder otherwise')
    return text


def count_at_least(minimum):
    """Return an argparse ``type``: a whole number of at least ``minimum``."""
    def parse(text):
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f'not a whole number: {text!r}') from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f'must be at least {minimum}, not {value}')
        return value
    return parse


def overwrites_input(output, input_path):
    """
    Return why writing ``output`` would destroy ``input_path``, or '' when it would not.

    The same file (by any name), or a file inside the input bag's folder: ``fit --output``
    naming its own CSV replaced the data with the YAML.
    """
    output, source = Path(output).expanduser(), Path(input_path).expanduser()
    try:
        if output.exists() and source.exists() and os.path.samefile(output, source):
            return f'{output} is the input itself'
        if source.is_dir() and source.resolve() in output.resolve().parents:
            return f'{output} lies inside the input bag {source}'
    except OSError:
        return ''
    return ''


def not_applying(ignored, what):
    """Return 'A, B do not apply to ``what``' for the options named in ``ignored``, or ''."""
    if not ignored:
        return ''
    return f'{", ".join(ignored)} {"does" if len(ignored) == 1 else "do"} not apply to {what}'


COMMAND_MODULES = (
    'fit',
    'stability',
    'simulate',
    'replay',
    'evaluate',
    'demo',
)
