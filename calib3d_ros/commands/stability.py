"""
``stability``: the source paper's Table I for a recording (estimates from the first N samples).

``stability --sensor {accel,mag} INPUT [--topic T] [--counts 200,600,...] [--model sphere]
[--field F] [--method ours|paper] [--output TABLE.md]`` prints a Markdown table of the
estimates for each N and the spread of the confident ones; estimates from too little
motion are marked as such. INPUT is read as by ``fit`` (CSV or bag).
"""
import math
from pathlib import Path
import sys

from calib3d_ros.commands import not_applying, overwrites_input
from calib3d_ros.commands.fit import (
    InputError, read_samples, soft_iron_sigma_or_node_default, without_held_readings)
from calib3d_ros.estimation.stability import (
    NoFiniteSamplesError, PAPER_COUNTS, stability_table)
import numpy as np

NAME = 'stability'
HELP = "the paper's Table I: fits from the first N samples for growing N, and their spread"


def add_arguments(parser):
    """Add the command's options to ``parser``."""
    parser.add_argument('input', help='CSV with header t,x,y,z (t,x,y with --planar) or bag')
    parser.add_argument('--sensor', required=True, choices=('accel', 'mag'))
    parser.add_argument('--topic', help='topic to read when INPUT is a bag')
    parser.add_argument('--planar', action='store_true', help='2D compass: x and y only')
    parser.add_argument('--counts', default=','.join(str(c) for c in PAPER_COUNTS),
                        help="comma-separated sample counts (default: the paper's 200..5800)")
    parser.add_argument('--model', default='sphere',
                        choices=('auto', 'offset', 'sphere', 'axis', 'full'),
                        help="model (default sphere, the paper's symmetric model)")
    parser.add_argument('--field', type=float, help='known field magnitude (input units)')
    parser.add_argument('--method', default='ours', choices=('ours', 'paper'))
    parser.add_argument('--soft-iron-sigma', type=float, metavar='S',
                        help='soft iron a sphere fit leaves out, taken into the 1-sigma that '
                             'marks an estimate confident (ours); default: what '
                             'calibration_node and fit use for the sensor')
    parser.add_argument('--unit', default='', help='unit label for the table')
    parser.add_argument('--output', help='write the Markdown table here (default: stdout)')


def run(args):
    """Run the command; return 0, 2 (bad --counts, no finite sample) or 1 (other failures)."""
    try:
        counts = [int(c) for c in args.counts.split(',') if c.strip()]
    except ValueError:
        print(f'stability: --counts must be integers, not {args.counts!r}', file=sys.stderr)
        return 2
    problem = _paper_option_problem(args)
    if problem:
        print(f'stability: {problem}', file=sys.stderr)
        return 2
    if args.field is not None and not (math.isfinite(args.field) and args.field > 0.0):
        # (A table of rows all 'rejected: field must be finite', exit 0.)
        print(f'stability: --field must be a finite magnitude > 0, not {args.field}',
              file=sys.stderr)
        return 1
    clash = args.output and overwrites_input(args.output, args.input)
    if clash:
        print(f'stability: --output {clash}: refusing to write there', file=sys.stderr)
        return 1
    try:
        samples, held_note = without_held_readings(
            read_samples(args.input, args.sensor, topic=args.topic, planar=args.planar))
        # As fit and the node: a cap's noise-only 1-sigma called a fit 4 uT off sure.
        soft_iron_sigma = soft_iron_sigma_or_node_default(args.soft_iron_sigma, args.sensor)
        with np.errstate(all='ignore'):
            # As fit: values near the float limit overflow inside the fits, whose reasons
            # say so, without numpy's warnings around the table.
            table = stability_table(samples, args.sensor, counts=counts, model=args.model,
                                    field=args.field, method=args.method,
                                    soft_iron_sigma=soft_iron_sigma or None)
    except NoFiniteSamplesError as error:
        print(f'stability: {args.input}: {error}', file=sys.stderr)
        return 2
    except (InputError, ValueError) as error:
        print(f'stability: {error}', file=sys.stderr)
        return 1
    if held_note:
        # (After the table: a failure stays one line of reason.)
        print(f'stability: {held_note}', file=sys.stderr)
    text = table.to_markdown(args.unit) + '\n'
    if args.output:
        try:
            Path(args.output).write_text(text)
        except OSError as error:
            print(f'stability: cannot write {args.output}: {error}', file=sys.stderr)
            return 1
    else:
        sys.stdout.write(text)
    return 0


def _paper_option_problem(args):
    """Return why an option does not apply to the paper's method ('' when all do)."""
    if args.method != 'paper':
        return ''
    if args.planar:
        return "the paper's method is 3D only"
    # As fit refuses them: the paper's sphere or axis fit has no offset-only model and no
    # soft-iron term (both were ignored without a word).
    ignored = [name for name, given in (('--model offset', args.model == 'offset'),
                                        ('--soft-iron-sigma', args.soft_iron_sigma
                                         is not None)) if given]
    return not_applying(ignored, "the paper's method")
