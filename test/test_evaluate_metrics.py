"""Position-error metrics: final error, % of distance, ATE, heading RMSE, closed loop."""
import math

from calib3d_ros.navigation.evaluation import (
    closed_loop_error, error_against_distance, evaluate_trajectory, EvaluationError,
    heading_rmse_deg, heading_rmse_walked_deg, path_length)
import numpy as np
import pytest


def square_walk(n=401):
    t = np.linspace(0.0, 40.0, n)
    s = np.linspace(0.0, 40.0, n)
    x = np.clip(s, 0, 10) - np.clip(s - 20, 0, 10)
    y = np.clip(s - 10, 0, 10) - np.clip(s - 30, 0, 10)
    return t, np.column_stack([x, y, np.zeros(n)])


def test_perfect_estimate_has_zero_error():
    t, truth = square_walk()
    metrics = evaluate_trajectory(t, truth, t, truth + [5.0, -2.0, 0.0])
    assert metrics.final_error_m == pytest.approx(0.0, abs=1e-12)
    assert metrics.ate_m == pytest.approx(0.0, abs=1e-12)
    assert metrics.distance_m == pytest.approx(40.0)


def test_constant_offset_and_percent_of_distance():
    t, truth = square_walk()
    estimate = truth.copy()
    estimate[1:] += [0.3, 0.4, 0.0]
    metrics = evaluate_trajectory(t, estimate, t, truth)
    assert metrics.final_error_m == pytest.approx(0.5)
    assert metrics.final_error_percent == pytest.approx(100 * 0.5 / 40.0)
    assert metrics.ate_m == pytest.approx(0.5 * math.sqrt(400 / 401))


def test_time_alignment_interpolates_the_truth():
    t, truth = square_walk(4001)
    t_est = np.linspace(0.05, 39.95, 100)
    estimate = np.column_stack([np.interp(t_est, t, truth[:, k]) for k in range(3)])
    # The estimate starts at the origin, the truth there is 0.05 m along: shift removed.
    estimate -= estimate[0]
    metrics = evaluate_trajectory(t_est, estimate, t, truth)
    assert metrics.ate_m < 1e-9


def test_heading_rmse_wraps():
    t = np.linspace(0, 1, 11)
    truth = np.full(t.size, math.pi - 0.01)
    estimate = np.full(t.size, -math.pi + 0.01)
    assert heading_rmse_deg(t, estimate, t, truth) == pytest.approx(math.degrees(0.02))


def test_heading_wrong_while_standing_costs_nothing_walked():
    # Ten seconds standing with the heading 150 deg off (an uncalibrated compass at a cold
    # start), then ten seconds walking east at 1 m/s with it 2 deg off.
    t = np.linspace(0.0, 20.0, 2001)
    positions = np.zeros((t.size, 3))
    positions[:, 0] = np.clip(t - 10.0, 0.0, None)
    truth = np.zeros(t.size)
    estimate = np.where(t < 10.0, math.radians(150.0), math.radians(2.0))
    walked = heading_rmse_walked_deg(t, estimate, t, positions, truth)
    assert walked == pytest.approx(2.0, abs=0.05)
    assert heading_rmse_deg(t, estimate, t, truth) > 100.0
    metrics = evaluate_trajectory(t, positions, t, positions, estimate, truth)
    assert metrics.heading_rmse_walked_deg == pytest.approx(walked)
    # Standing only: no distance to weigh by.
    assert math.isnan(heading_rmse_walked_deg(t, estimate, t, np.zeros((t.size, 3)), truth))


def test_closed_loop_error_and_path_length():
    _, loop = square_walk()
    assert path_length(loop) == pytest.approx(40.0)
    loop = loop.copy()
    loop[-1] += [0.2, 0.0, 0.1]
    assert closed_loop_error(loop, horizontal=True).final_error_m == pytest.approx(0.2)
    assert closed_loop_error(loop).final_error_m == pytest.approx(math.hypot(0.2, 0.1))
    # The rows before an estimator is ready are NaN (run_dead_reckoning): left out, as
    # evaluate_trajectory leaves them out.
    waiting = np.vstack([np.full((5, 3), np.nan), loop])
    assert closed_loop_error(waiting).final_error_m == pytest.approx(math.hypot(0.2, 0.1))


def test_error_against_distance_is_monotonic_in_distance():
    t, truth = square_walk()
    distance, errors = error_against_distance(t, truth * 1.01, t, truth)
    assert np.all(np.diff(distance) >= 0) and distance[-1] == pytest.approx(40.0)
    assert errors[-1] == pytest.approx(0.0, abs=1e-9)


def test_bad_inputs_raise():
    t, truth = square_walk()
    with pytest.raises(EvaluationError):
        evaluate_trajectory(t + 100.0, truth, t, truth)
    with pytest.raises(EvaluationError):
        evaluate_trajectory(t, truth[:, :1], t, truth)
    with pytest.raises(EvaluationError):
        closed_loop_error(truth[:1])


def test_headings_too_few_to_compare_leave_the_position_figures():
    # Found in review (session 21): estimated headings all NaN (or one finite) raised, and
    # the final error, % of distance and ATE went with them.
    t, truth = square_walk()
    headings = np.zeros(len(t))
    for estimated in (np.full(len(t), np.nan), np.where(np.arange(len(t)) == 7, 0.0, np.nan)):
        metrics = evaluate_trajectory(t, truth, t, truth, estimated, headings)
        assert metrics.final_error_m == pytest.approx(0.0, abs=1e-12)
        assert math.isnan(metrics.heading_rmse_deg)
        assert math.isnan(metrics.heading_rmse_walked_deg)
