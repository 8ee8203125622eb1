"""
Position-error metrics of a dead-reckoned trajectory: the paper's test and the usual ones.

* final error: distance between the estimated and the true end point;
* error as % of distance travelled (the true path length when there is ground truth);
* ATE: RMS of the position error over the walk after time alignment (the truth is
  interpolated at the estimate's stamps and both start at the origin). There is no rotation
  or scale alignment: the odom frame is defined by ENU and the start point, so a heading
  error at the start is an error of the system and must count;
* heading RMSE (wrap-aware, degrees);
* closed-loop error when there is no ground truth but the walk returns to its start.

Horizontal (x, y) errors by default: the PDR has no height and the paper's figure is 2D.
"""
from dataclasses import asdict, dataclass
import math

import numpy as np


class EvaluationError(ValueError):
    """Trajectories that cannot be compared (empty, no overlap in time, bad shapes)."""


@dataclass
class TrajectoryMetrics:
    """Position and heading errors of one trajectory (metres, %, degrees)."""

    final_error_m: float
    final_error_percent: float
    ate_m: float
    max_error_m: float
    distance_m: float
    heading_rmse_deg: float = float('nan')
    samples: int = 0
    heading_rmse_walked_deg: float = float('nan')

    def to_dict(self):
        """Return the metrics as plain floats (JSON-ready, NaN as None)."""
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                for k, v in asdict(self).items()}


def path_length(positions, horizontal=True):
    """Return the length (m) of a polyline of positions (N, 3)."""
    positions = _as_positions(positions)
    if horizontal:
        positions = positions[:, :2]
    if positions.shape[0] < 2:
        return 0.0
    return float(np.sum(np.linalg.norm(np.diff(positions, axis=0), axis=1)))


def wrap_angles(angles):
    """Return angles (rad) wrapped into [-pi, pi)."""
    return (np.asarray(angles, dtype=float) + np.pi) % (2.0 * np.pi) - np.pi


def interpolate_positions(t_query, t, positions):
    """Return positions (N, 3) linearly interpolated at ``t_query`` (clamped at the ends)."""
    positions = _as_positions(positions)
    t = np.asarray(t, dtype=float)
    return np.column_stack([np.interp(t_query, t, positions[:, k]) for k in range(3)])


def interpolate_headings(t_query, t, headings):
    """Return headings (rad) interpolated at ``t_query`` without a jump at +-pi."""
    unwrapped = np.unwrap(np.asarray(headings, dtype=float))
    return wrap_angles(np.interp(t_query, np.asarray(t, dtype=float), unwrapped))


def position_errors(est_t, est_positions, true_t, true_positions, horizontal=True):
    """
    Return the per-sample position error norms (m) of the estimate against the truth.

    The truth is shifted so that it starts, at the estimate's first stamp, at the origin; only
    the estimate stamps that lie within the truth's time span are compared.
    """
    est_t, est_positions, true_t, true_positions = _overlap(
        est_t, est_positions, true_t, true_positions)
    truth = interpolate_positions(est_t, true_t, true_positions)
    truth = truth - truth[0]
    difference = est_positions - est_positions[0] - truth
    if horizontal:
        difference = difference[:, :2]
    return np.linalg.norm(difference, axis=1)


def _heading_errors(est_t, est_headings, true_t, true_headings, min_samples=1):
    """Return ``(times, errors rad)`` of the finite estimated headings inside the truth's span."""
    est_t = np.asarray(est_t, dtype=float)
    est_headings = np.asarray(est_headings, dtype=float)
    true_t = np.asarray(true_t, dtype=float)
    inside = (est_t >= true_t[0]) & (est_t <= true_t[-1]) & np.isfinite(est_headings)
    if np.count_nonzero(inside) < min_samples:
        raise EvaluationError('the estimated and true headings do not overlap in time')
    times = est_t[inside]
    truth = interpolate_headings(times, true_t, true_headings)
    return times, wrap_angles(est_headings[inside] - truth)


def heading_rmse_deg(est_t, est_headings, true_t, true_headings):
    """Return the RMS heading error (degrees) over the common time span."""
    _, error = _heading_errors(est_t, est_headings, true_t, true_headings)
    return float(np.degrees(np.sqrt(np.mean(error ** 2))))


def heading_rmse_walked_deg(est_t, est_headings, true_t, true_positions, true_headings):
    """
    Return the RMS heading error (degrees) weighted by the true distance walked meanwhile.

    What turns a heading error into position error: a heading wrong while the wearer stands
    (a cold start's uncalibrated compass at the start) costs nothing, one while walking costs
    1.75 % of the distance per degree. NaN when the truth does not move.
    """
    times, error = _heading_errors(est_t, est_headings, true_t, true_headings, min_samples=2)
    positions = interpolate_positions(times, true_t, true_positions)[:, :2]
    walked = np.concatenate([[0.0], np.linalg.norm(np.diff(positions, axis=0), axis=1)])
    if not walked.sum() > 0.0:
        return float('nan')
    return float(np.degrees(np.sqrt(np.sum(walked * error ** 2) / walked.sum())))


def evaluate_trajectory(est_t, est_positions, true_t, true_positions, est_headings=None,
                        true_headings=None, horizontal=True):
    """Return the TrajectoryMetrics of an estimate against ground truth."""
    est_t_in, est_in, true_t_in, true_in = _overlap(est_t, est_positions, true_t,
                                                    true_positions)
    errors = position_errors(est_t_in, est_in, true_t_in, true_in, horizontal)
    truth = interpolate_positions(est_t_in, true_t_in, true_in)
    # The true path length, from the full-rate truth inside the compared span.
    span = (true_t_in >= est_t_in[0]) & (true_t_in <= est_t_in[-1])
    distance = path_length(true_in[span], horizontal) if np.count_nonzero(span) > 1 else \
        path_length(truth, horizontal)
    heading = heading_walked = float('nan')
    if est_headings is not None and true_headings is not None:
        try:
            heading = heading_rmse_deg(est_t, est_headings, true_t, true_headings)
            heading_walked = heading_rmse_walked_deg(est_t, est_headings, true_t,
                                                     true_positions, true_headings)
        except EvaluationError:
            # Headings too few to compare (NaN while the filter was not ready): unknown, and
            # the position figures stand on their own.
            heading = heading_walked = float('nan')
    final = float(errors[-1])
    return TrajectoryMetrics(
        final_error_m=final,
        final_error_percent=_percent(final, distance),
        ate_m=float(np.sqrt(np.mean(errors ** 2))),
        max_error_m=float(np.max(errors)),
        distance_m=distance,
        heading_rmse_deg=heading,
        samples=int(errors.size),
        heading_rmse_walked_deg=heading_walked)


def closed_loop_error(positions, horizontal=False):
    """
    Return the TrajectoryMetrics of a walk known to end where it started (no ground truth).

    The error is the distance from the first to the last estimated position; the distance
    travelled is the estimate's own path length (horizontal). ATE and heading are unknown.
    """
    positions = _as_positions(positions)
    # (run_dead_reckoning gives NaN rows until its estimator is ready.)
    positions = positions[np.all(np.isfinite(positions), axis=1)]
    if positions.shape[0] < 2:
        raise EvaluationError('a closed loop needs at least two finite positions')
    gap = positions[-1] - positions[0]
    if horizontal:
        gap = gap[:2]
    final = float(np.linalg.norm(gap))
    distance = path_length(positions, horizontal=True)
    return TrajectoryMetrics(final_error_m=final, final_error_percent=_percent(final, distance),
                             ate_m=float('nan'), max_error_m=float('nan'), distance_m=distance,
                             samples=int(positions.shape[0]))


def error_against_distance(est_t, est_positions, true_t, true_positions, horizontal=True):
    """Return ``(distance travelled (m), position error (m))`` along the walk, for plots."""
    est_t, est_positions, true_t, true_positions = _overlap(
        est_t, est_positions, true_t, true_positions)
    errors = position_errors(est_t, est_positions, true_t, true_positions, horizontal)
    truth = interpolate_positions(est_t, true_t, true_positions)
    step = np.linalg.norm(np.diff(truth[:, :2] if horizontal else truth, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(step)]), errors


def _percent(error, distance):
    return 100.0 * error / distance if distance > 0.0 else float('nan')


def _as_positions(positions):
    positions = np.asarray(positions, dtype=float)
    if positions.ndim != 2 or positions.shape[1] not in (2, 3):
        raise EvaluationError(f'positions must be (N, 3) or (N, 2), not {positions.shape}')
    if positions.shape[1] == 2:
        positions = np.column_stack([positions, np.zeros(positions.shape[0])])
    return positions


def _overlap(est_t, est_positions, true_t, true_positions):
    est_t = np.asarray(est_t, dtype=float)
    true_t = np.asarray(true_t, dtype=float)
    est_positions = _as_positions(est_positions)
    true_positions = _as_positions(true_positions)
    if est_t.size == 0 or true_t.size == 0:
        raise EvaluationError('a trajectory is empty')
    if est_t.size != est_positions.shape[0] or true_t.size != true_positions.shape[0]:
        raise EvaluationError('times and positions differ in length')
    keep = np.all(np.isfinite(est_positions), axis=1) & np.isfinite(est_t)
    inside = keep & (est_t >= true_t[0]) & (est_t <= true_t[-1])
    if not np.any(inside):
        raise EvaluationError('the estimate and the ground truth do not overlap in time')
    return est_t[inside], est_positions[inside], true_t, true_positions
