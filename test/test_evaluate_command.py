"""The evaluate command on a short simulated bag: three variants via replay, table, plots."""
import json
import math

from calib3d_ros.__main__ import main
from calib3d_ros.commands.evaluate import (
    evaluate_bag, PAPER_FIGURES, read_ground_truth, TRUTH_VARIANT, VARIANTS,
    write_recording_bag)
from calib3d_ros.simulation.scenarios import simulate_scenario
import numpy as np
import pytest


def make_bag(tmp_path_factory, duration_s, seed=3):
    recording = simulate_scenario('hip_walk_loop', seed, duration_s=duration_s)
    path = tmp_path_factory.mktemp('evaluate') / 'walk'
    write_recording_bag(recording, path)
    return path, recording


@pytest.fixture(scope='module')
def short_walk_bag(tmp_path_factory):
    return make_bag(tmp_path_factory, 33.0)


@pytest.fixture(scope='module')
def tiny_walk_bag(tmp_path_factory):
    return make_bag(tmp_path_factory, 8.0)


def test_ground_truth_round_trips_through_the_bag(short_walk_bag):
    path, recording = short_walk_bag
    t, positions, headings, calibration = read_ground_truth(path)
    assert t.size == recording.imu_t.size
    np.testing.assert_allclose(positions[-1], recording.truth.position[-1]
                               - recording.truth.position[0], atol=1e-9)
    assert set(calibration) == {'accel', 'gyro', 'mag'}
    np.testing.assert_allclose(calibration['mag'].offset,
                               recording.true_calibration['mag'].offset)


def test_three_variants_table_plots_and_json(short_walk_bag, tmp_path):
    path, _ = short_walk_bag
    report = evaluate_bag(path, plots_dir=tmp_path / 'plots', one_off_duration_s=21.0,
                          dead_reckoning_params={'declination': 0.0524})
    assert list(report.variants) == list(VARIANTS)
    for variant in report.variants.values():
        metrics = variant.metrics
        assert np.isfinite(metrics.final_error_m) and np.isfinite(metrics.ate_m)
        assert 8.0 < metrics.distance_m < 30.0
        assert np.isfinite(metrics.heading_rmse_deg)
    table = report.format_table()
    for name in VARIANTS:
        assert name in table and PAPER_FIGURES[name] in table
    names = {p.name for p in report.plots}
    assert {'trajectories.png', 'error_vs_distance.png', 'calibration.png'} <= names
    assert all(p.stat().st_size > 1000 for p in report.plots)
    # The cold start's history, which the calibration plot draws: offsets with their
    # 1-sigma, unknown (inf) before the first fit and finite once one is applied.
    t, offsets, stddevs = report.variants['cold-start'].calibration_history['gyro']
    assert offsets.shape == stddevs.shape == (t.size, 3)
    assert np.isinf(stddevs[0]).all() and np.isfinite(stddevs[-1]).all()
    data = report.to_dict()
    json.dumps(data)
    assert data['variants']['raw']['metrics']['final_error_m'] >= 0.0


def test_command_line_closed_loop_and_errors(tiny_walk_bag, tmp_path, capsys):
    path, _ = tiny_walk_bag
    out = tmp_path / 'report.json'
    assert main(['evaluate', str(path), '--closed-loop', '--json', str(out)]) == 0
    printed = capsys.readouterr().out
    assert 'closed loop' in printed and 'continuous' in printed
    # Strict JSON: unknown 1-sigmas went out as Infinity, which JSON parsers refuse.
    text = out.read_text()

    def refuse(constant):
        raise AssertionError(f'{constant} in the JSON report')
    assert json.loads(text, parse_constant=refuse)['closed_loop'] is True
    assert 'null' in text
    assert main(['evaluate', str(tmp_path / 'missing_bag')]) == 1
    assert 'evaluate:' in capsys.readouterr().err
    # One truth pose is no trajectory, and the reason says that, not 'no ground truth'.
    from calib3d_ros.storage.bags import BagWriter, read_bag
    one_pose = tmp_path / 'one_pose'
    with BagWriter(one_pose) as writer:
        poses = 0
        for item in read_bag(path):
            poses += item.topic == '/ground_truth/odom'
            if item.topic != '/ground_truth/odom' or poses == 1:
                writer.write(item.topic, item.msg, item.log_time_ns)
    assert main(['evaluate', str(one_pose)]) == 1
    assert 'only 1 message on /ground_truth/odom (a trajectory needs 2)' in \
        capsys.readouterr().err
    # Refused before the replays (they failed only after all of them).
    assert main(['evaluate', str(path), '--closed-loop', '--json', str(tmp_path)]) == 1
    assert 'is a directory' in capsys.readouterr().err
    assert main(['evaluate', str(path), '--closed-loop', '--plots', str(out)]) == 1
    assert 'is a file' in capsys.readouterr().err


def test_reports_never_write_over_the_bag_or_the_params(tiny_walk_bag, tmp_path, capsys):
    # --json naming the bag's metadata.yaml replaced it with the report: the bag was lost.
    import shutil
    path, _ = tiny_walk_bag
    bag = tmp_path / 'walk'
    shutil.copytree(path, bag)
    metadata = (bag / 'metadata.yaml').read_bytes()
    params = tmp_path / 'dr.yaml'
    params.write_text('/**:\n  ros__parameters:\n    mode: pdr\n')
    for option, output, expected in (
            ('--json', bag / 'metadata.yaml', 'is the input itself'),
            ('--json', bag / 'report.json', 'lies inside the input bag'),
            ('--json', params, 'is the input itself'),
            ('--plots', bag, 'is the input itself')):
        assert main(['evaluate', str(bag), '--closed-loop', '--params', str(params), option,
                     str(output)]) == 1
        assert f'evaluate: {option}: ' in capsys.readouterr().err
    assert (bag / 'metadata.yaml').read_bytes() == metadata
    assert params.read_text().endswith('mode: pdr\n')
    assert sorted(p.name for p in bag.iterdir()) == sorted(p.name for p in path.iterdir())


def test_a_params_file_lies_over_the_packages_dead_reckoning_settings():
    # Found in review (session 25): --params config/placement_foot.yaml replaced the
    # package's file, so the declination (and every other setting) was lost; the launch
    # file layers the placement over it.
    from pathlib import Path
    from calib3d_ros.commands.evaluate import (
        checked_dead_reckoning_params, dead_reckoning_param_files,
        default_dead_reckoning_params, default_dead_reckoning_params_path)
    foot = Path(__file__).resolve().parents[1] / 'config' / 'placement_foot.yaml'
    params, code = checked_dead_reckoning_params('evaluate', foot)
    assert code == 0 and params['mode'] == 'zupt'
    assert params['declination'] == default_dead_reckoning_params()['declination'] != 0.0
    default = default_dead_reckoning_params_path()
    assert dead_reckoning_param_files(foot) == [default, foot]
    assert dead_reckoning_param_files(default) == [default]
    assert dead_reckoning_param_files(None) == [default]


def test_the_params_files_mode_is_used_unless_mode_is_given(tiny_walk_bag, tmp_path):
    # evaluate --params config/placement_foot.yaml ran PDR: the option's default replaced
    # the file's mode: zupt without a word.
    path, _ = tiny_walk_bag
    foot = {'mode': 'zupt'}
    kwargs = {'closed_loop': True, 'jobs': 1, 'one_off_duration_s': 4.0}
    assert evaluate_bag(path, dead_reckoning_params=foot, **kwargs).mode == 'zupt'
    assert evaluate_bag(path, mode='pdr', dead_reckoning_params=foot, **kwargs).mode == 'pdr'
    assert evaluate_bag(path, dead_reckoning_params={}, **kwargs).mode == 'pdr'


def test_what_the_replay_found_odd_in_the_bag_is_reported(tiny_walk_bag, tmp_path, capsys):
    # A recording whose magnetometer went out as a String: the walk still evaluates (its
    # heading relative to the start), and the report says why there is no compass.
    from calib3d_ros.storage.bags import BagWriter, read_bag
    from std_msgs.msg import String
    path, _ = tiny_walk_bag
    odd = tmp_path / 'mag_as_string'
    with BagWriter(odd) as writer:
        for item in read_bag(path):
            msg = String(data='12 34 56') if item.topic == '/imu/mag' else item.msg
            writer.write(item.topic, msg, item.log_time_ns)
    out = tmp_path / 'report.json'
    # (An 8 s walk: a one-off of 4 s, so that it freezes.)
    assert main(['evaluate', str(odd), '--json', str(out), '--one-off-duration', '4']) == 0
    expected = '/imu/mag is std_msgs/msg/String, not sensor_msgs/msg/MagneticField'
    assert f'evaluate: warning: {expected}: not replayed' in capsys.readouterr().err
    assert json.loads(out.read_text())['warnings'] == [f'{expected}: not replayed']
    assert evaluate_bag(path, jobs=1, one_off_duration_s=4.0).warnings == []
    # A one-off longer than the walk never freezes: the report says its row is continuous.
    assert [w for w in evaluate_bag(path, jobs=1).warnings if 'never frozen' in w]


def test_with_truth_on_a_bag_without_a_true_calibration_says_so(tiny_walk_bag, tmp_path):
    # The row asked for was left out without a word.
    from calib3d_ros.storage.bags import BagWriter, read_bag
    path, _ = tiny_walk_bag
    plain = tmp_path / 'no_truth_calibration'
    with BagWriter(plain) as writer:
        for item in read_bag(path):
            if item.topic != '/ground_truth/calibration':
                writer.write(item.topic, item.msg, item.log_time_ns)
    report = evaluate_bag(plain, with_truth=True, jobs=1, one_off_duration_s=4.0)
    assert TRUTH_VARIANT not in report.variants
    assert [w for w in report.warnings if w.startswith('--with-truth: ')]


def test_true_calibration_row_is_the_floor(short_walk_bag):
    path, _ = short_walk_bag
    report = evaluate_bag(path, one_off_duration_s=21.0, with_truth=True,
                          dead_reckoning_params={'declination': 0.0524})
    assert list(report.variants) == list(VARIANTS) + [TRUTH_VARIANT]
    truth = report.variants[TRUTH_VARIANT]
    raw = report.variants['raw']
    # The simulator's own calibration, frozen: the heading is right from the first step.
    assert truth.metrics.heading_rmse_deg < 3.0 < raw.metrics.heading_rmse_deg
    assert truth.estimates['mag'].reason == 'simulation ground truth'
    assert TRUTH_VARIANT in report.format_table() and 'floor' in report.format_table()
    # One column layout for every row: 'true calibration' is longer than the others, and
    # its row's columns sat to the right of the header's (found in review, session 22).
    rows = report.format_table().splitlines()[1:2 + len(report.variants)]
    assert len({len(row) for row in rows}) == 1


def test_variants_in_parallel_processes_give_the_same_report(short_walk_bag):
    # Each replay is deterministic: run in a pool of processes or one after the other here,
    # the report must be the same to the last bit.
    path, _ = short_walk_bag
    kwargs = {'one_off_duration_s': 21.0, 'with_truth': True,
              'dead_reckoning_params': {'declination': 0.0524}}
    in_pool = evaluate_bag(path, jobs=2, **kwargs).to_dict()
    here = evaluate_bag(path, jobs=1, **kwargs).to_dict()
    assert json.dumps(in_pool, sort_keys=True) == json.dumps(here, sort_keys=True)
    assert list(in_pool['variants']) == list(VARIANTS) + [TRUTH_VARIANT]


def test_a_failing_replay_in_the_pool_is_raised_as_itself(short_walk_bag):
    from calib3d_ros.commands.evaluate import _VariantRunner
    from calib3d_ros.ros.bag_replay import ReplayError
    path, _ = short_walk_bag
    with _VariantRunner(path, {'mag': {'window_size': 1}}, {}, jobs=2) as runner:
        runner.submit('raw', {'variant': 'raw'})
        with pytest.raises(ReplayError, match='window_size'):
            runner.result('raw')
    with pytest.raises(ReplayError, match='window_size'):
        evaluate_bag(path, calibration_params={'mag': {'window_size': 1}}, jobs=2)


def test_one_board_of_a_bag_of_several_is_evaluated_with_its_own_truth(
        tiny_walk_bag, tmp_path_factory, tmp_path, capsys):
    # Two walkers' boards in one bag, /a with the root's ground truth, /b with its own.
    from calib3d_ros.storage.bags import BagWriter, read_bag
    first, _ = tiny_walk_bag
    second, _ = make_bag(tmp_path_factory, 8.0, seed=4)
    both = tmp_path / 'both'
    items = [(item.topic if item.topic.startswith('/ground_truth') else '/a' + item.topic,
              item.msg, item.log_time_ns) for item in read_bag(first)]
    items += [('/b' + item.topic, item.msg, item.log_time_ns) for item in read_bag(second)]
    with BagWriter(both) as writer:
        for topic, msg, log_time_ns in sorted(items, key=lambda item: item[2]):
            writer.write(topic, msg, log_time_ns)

    def variants(path, namespace=None):
        report = evaluate_bag(path, jobs=1, one_off_duration_s=4.0, namespace=namespace)
        return json.dumps(report.to_dict()['variants'], sort_keys=True)

    assert variants(both, '/a') == variants(first)
    assert variants(both, 'b') == variants(second)
    assert main(['evaluate', str(both), '--namespace', '/b', '--jobs', '1',
                 '--one-off-duration', '4']) == 0
    assert 'continuous' in capsys.readouterr().out
    assert main(['evaluate', str(both), '--namespace', '/c', '--jobs', '1']) == 1
    assert 'namespace /c/' in capsys.readouterr().err


def test_a_walk_of_no_distance_shows_no_nan_in_the_table():
    # A board that never moved: % of distance is unknown, shown as '-' (it printed nan).
    from calib3d_ros.commands.evaluate import EvaluationReport, VariantResult
    from calib3d_ros.navigation.evaluation import TrajectoryMetrics
    still = TrajectoryMetrics(final_error_m=0.01, final_error_percent=math.nan, ate_m=0.01,
                              max_error_m=0.01, distance_m=0.0)
    report = EvaluationReport(bag='still', mode='pdr', closed_loop=False, variants={
        name: VariantResult(name, np.zeros(2), np.zeros((2, 3)), np.zeros(2), still)
        for name in VARIANTS})
    table = report.format_table()
    assert 'nan' not in table.lower()
    assert all(line.split()[3] == '-' for line in table.splitlines()[2:5])
    from calib3d_ros.commands.evaluate import trajectory_label
    assert trajectory_label('raw', still) == 'raw (- %)'
