"""
The source paper's Table I for any recording: estimates from the first N samples.

For growing N the calibration is fitted to the first N samples; the table lists each
estimate and, over the estimates that are confident, the spread (standard deviation) of
the radius and of the offset as a percentage of the radius, which is how the paper judged
its fit (0.5 % to 2.8 % of the radius). An estimate from too little motion is reported as
such: rejected by a gate, or with a 1-sigma above ``max_relative_stddev`` of the radius.
"""
from dataclasses import dataclass

from calib3d_ros.estimation.ellipsoid_fit import fit_calibration
from calib3d_ros.estimation.paper_sphere_fit import paper_sphere_fit
import numpy as np

# Our reading of the paper's sample counts: 200 to 5,800 in steps of 400.
PAPER_COUNTS = tuple(range(200, 5801, 400))
MAX_RELATIVE_STDDEV = 0.02


class NoFiniteSamplesError(ValueError):
    """Every sample has a NaN or Inf: there is nothing to fit, not a table of failed fits."""


@dataclass
class StabilityRow:
    """One estimate: sample count, the fit, and whether it is confident."""

    count: int
    estimate: object
    confident: bool
    note: str

    @property
    def radius(self):
        """Return the fitted radius in input units."""
        return float(self.estimate.extra.get('radius', self.estimate.field))


@dataclass
class StabilityTable:
    """All rows plus the spread of the confident estimates."""

    rows: list
    radius_spread: float
    offset_spread: float

    def to_markdown(self, unit=''):
        """Return the table as Markdown (values in input units, spreads in % of radius)."""
        suffix = f' [{unit}]' if unit else ''
        lines = [f'| N | model | offset{suffix} | offset 1-sigma{suffix} | radius{suffix} | '
                 'coverage | status |', '|---|---|---|---|---|---|---|']
        for row in self.rows:
            estimate = row.estimate
            offset = ', '.join(f'{v:.4g}' for v in estimate.offset)
            stddev = ', '.join(f'{v:.2g}' for v in estimate.offset_stddev)
            lines.append(f'| {row.count} | {estimate.model} | {offset} | {stddev} | '
                         f'{row.radius:.4g} | {estimate.coverage:.0%} | {row.note} |')
        lines.append('')
        lines.append(f'Spread of the confident estimates: radius {_percent(self.radius_spread)}'
                     f', offset {_percent(self.offset_spread)} of the radius '
                     f'({sum(r.confident for r in self.rows)} of {len(self.rows)} confident).')
        return '\n'.join(lines)


def _percent(value):
    return 'n/a' if not np.isfinite(value) else f'{100.0 * value:.2f} %'


def stability_table(samples, sensor, counts=PAPER_COUNTS, model='sphere', field=None,
                    method='ours', max_relative_stddev=MAX_RELATIVE_STDDEV,
                    soft_iron_sigma=None):
    """
    Return the StabilityTable of fits to the first N samples for each N in ``counts``.

    ``method`` is 'ours' (fit_calibration) or 'paper' (the paper's iterative sphere fit).
    ``soft_iron_sigma`` is fit_calibration's (ours only): the soft iron a sphere leaves out,
    in the 1-sigma that decides whether an estimate is confident.
    Counts beyond the number of samples are skipped. Raise NoFiniteSamplesError when no
    sample is finite (a table of N rejected fits would look like a result).
    """
    samples = np.asarray(samples, dtype=float)
    if samples.ndim != 2 or samples.shape[1] not in (2, 3):
        raise ValueError(f'samples must be (N, 3) or (N, 2), not {samples.shape}')
    if not np.any(np.all(np.isfinite(samples), axis=1)):
        raise NoFiniteSamplesError(
            f'no finite samples: all {len(samples)} samples have a NaN or Inf value')
    if method not in ('ours', 'paper'):
        raise ValueError(f"method must be 'ours' or 'paper', not {method!r}")
    counts = sorted({int(c) for c in counts if 0 < int(c) <= len(samples)})
    if not counts:
        raise ValueError(f'no sample count fits the {len(samples)} samples')
    rows = []
    for count in counts:
        head = samples[:count]
        if method == 'paper':
            try:
                # (As fit: 'full' is the paper's asymmetric fit too; it gave a sphere.)
                estimate = paper_sphere_fit(head, sensor, asymmetric=model in ('axis', 'full'),
                                            field=field)
            except ValueError as error:
                rows.append(_failed_row(count, sensor, str(error), samples.shape[1]))
                continue
        else:
            estimate = fit_calibration(head, sensor, model=model, field=field,
                                       soft_iron_sigma=soft_iron_sigma)
        rows.append(_judge(count, estimate, max_relative_stddev))
    confident = [row for row in rows if row.confident]
    radius_spread = offset_spread = float('nan')
    if len(confident) >= 2:
        radii = np.array([row.radius for row in confident])
        offsets = np.array([row.estimate.offset for row in confident])
        reference = float(np.mean(radii))
        radius_spread = float(np.std(radii, ddof=1)) / reference
        offset_spread = float(np.sqrt(np.sum(np.var(offsets, axis=0, ddof=1)))) / reference
    return StabilityTable(rows=rows, radius_spread=radius_spread, offset_spread=offset_spread)


def _judge(count, estimate, max_relative_stddev):
    if not estimate.accepted:
        return StabilityRow(count, estimate, False, 'rejected: ' + estimate.reason)
    radius = float(estimate.extra.get('radius', estimate.field)) or 1.0
    relative = float(np.max(estimate.offset_stddev)) / radius
    radius_relative = float(estimate.extra.get('radius_stddev', 0.0)) / radius
    worst = max(relative, radius_relative)
    if not np.isfinite(worst) or worst > max_relative_stddev:
        return StabilityRow(count, estimate, False,
                            f'too little motion: 1-sigma {100.0 * worst:.1f} % of the radius')
    return StabilityRow(count, estimate, True, 'ok')


def _failed_row(count, sensor, reason, dim):
    from calib3d_ros.estimation.calibration_model import CalibrationEstimate
    estimate = CalibrationEstimate(sensor=sensor, model='identity', offset=np.zeros(dim),
                                   matrix=np.eye(dim), field=0.0, status='rejected',
                                   reason=reason)
    return StabilityRow(count, estimate, False, 'rejected: ' + reason)
