"""
The command-line tool on bad input: a one-line reason and a non-zero exit, never a traceback.

Every command that reads a file is given the broken versions a user produces by accident:
missing files, empty or non-CSV files, wrong columns, rows of NaN, a directory that is not a
bag, a bag cut in half, unusable or misspelt parameters. A misspelt parameter or node name
and a recording without one finite sample are usage errors (exit 2). Most cases run
``main()`` in-process (fast); three run ``python -m calib3d_ros`` as a real process, where a
traceback would be visible.
"""
from pathlib import Path
import shutil
import subprocess
import sys

from calib3d_ros.__main__ import main
import numpy as np
import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
SMALL_BAG = REPO_ROOT / 'bags' / 'wrist_small_motion'


@pytest.fixture(scope='module')
def broken(tmp_path_factory):
    """Return a folder of broken inputs, named by what is wrong with them."""
    root = tmp_path_factory.mktemp('broken')
    rng = np.random.default_rng(3)
    (root / 'empty.csv').write_text('')
    (root / 'header_only.csv').write_text('t,x,y,z\n')
    (root / 'wrong_columns.csv').write_text('t,a,b\n0,1,2\n1,2,3\n')
    (root / 'nan_rows.csv').write_text('t,x,y,z\n' + ''.join(
        f'{i},nan,nan,nan\n' for i in range(100)))
    (root / 'inf_rows.csv').write_text('t,x,y,z\n' + ''.join(
        f'{i},inf,1,2\n' for i in range(100)))
    (root / 'short_rows.csv').write_text('t,x,y,z\n' + ''.join(f'{i},1,2\n' for i in range(100)))
    (root / 'prose.csv').write_text('Dear user,\nthis is a letter, not a table.\n')
    (root / 'random.csv').write_bytes(rng.integers(0, 256, 4000, dtype=np.uint8).tobytes())
    (root / 'plain.txt').write_text('not a bag\n')
    (root / 'not_a_bag').mkdir()
    (root / 'not_a_bag' / 'notes.txt').write_text('hello\n')
    (root / 'random_mcap').mkdir()
    (root / 'random_mcap' / 'x.mcap').write_bytes(
        rng.integers(0, 256, 4000, dtype=np.uint8).tobytes())
    truncated = root / 'truncated_bag'
    shutil.copytree(SMALL_BAG, truncated)
    mcap = next(truncated.glob('*.mcap'))
    data = mcap.read_bytes()
    mcap.write_bytes(data[:len(data) // 2])
    # metadata.yaml damaged: cut short (a YAML error of several lines), or with a count
    # that is no count (a TypeError after the whole replay).
    for name, edit in (('cut_metadata', lambda text: text[:500]),
                       ('text_count_metadata', lambda text: text.replace(
                           'message_count: 1654', 'message_count: abc')),
                       ('negative_count_metadata', lambda text: text.replace(
                           'message_count: 1654', 'message_count: -1654')),
                       # More than the file holds: what a damaged chunk mid-file looks like.
                       ('raised_count_metadata', lambda text: text.replace(
                           'message_count: 1654', 'message_count: 5000'))):
        shutil.copytree(SMALL_BAG, root / name)
        metadata = root / name / 'metadata.yaml'
        metadata.write_text(edit(metadata.read_text()))
    (root / 'bad_yaml.yaml').write_text('{{{ not yaml\n')
    (root / 'out_of_range.yaml').write_text(
        '/**:\n  ros__parameters:\n    mag.window_size: 1\n')
    (root / 'typo_sensor_key.yaml').write_text(
        '/**:\n  ros__parameters:\n    mag: {min_coverag: 0.1}\n')
    (root / 'typo_node_key.yaml').write_text(
        '/**:\n  ros__parameters:\n    stale_timeout: 3.0\n')
    (root / 'typo_section.yaml').write_text(
        '/**:\n  ros__parameters:\n    mag.window_size: 300\n'
        'calibration_nodee:\n  ros__parameters:\n    mag.min_coverage: 0.2\n')
    (root / 'no_calibration_section.yaml').write_text(
        'dead_reckoning_node:\n  ros__parameters:\n    mode: pdr\n')
    (root / 'typo_dead_reckoning_key.yaml').write_text(
        '/**:\n  ros__parameters:\n    filter:\n      gyro_nois: 0.003\n')
    (root / 'binary.yaml').write_bytes(b'\xff\xfe\x00\x81 not text')
    for name, (line, _) in WRONG_TYPE_PARAMS.items():
        (root / f'{name}.yaml').write_text(f'/**:\n  ros__parameters:\n    {line}\n')
    empty_recording = root / 'recordings' / 'xio_fusion_sensor_data'
    empty_recording.mkdir(parents=True)
    (empty_recording / 'sensor_data.csv').write_text('')
    return root


# Parameter values of the wrong type (YAML decides the type; a running node's declared
# parameters would refuse them): each named in the reason.
WRONG_TYPE_PARAMS = {
    'empty_value': ('gyro:\n      saturation:', 'gyro.saturation must be a number, not None'),
    'list_value': ('accel:\n      saturation: [1, 2]',
                   'accel.saturation must be a number, not [1, 2]'),
    'quoted_bool': ('accel:\n      enabled: "false"',
                    "accel.enabled must be true or false, not 'false'"),
    'text_count': ('mag:\n      window_size: big',
                   "mag.window_size must be a whole number, not 'big'"),
    'null_timeout': ('stale_timeout_s: null', 'stale_timeout_s must be a number, not None'),
    # Settings the replay does not use, refused as the node refuses them (they passed).
    'negative_period': ('diagnostics_period_s: -1.0',
                        'diagnostics_period_s must be within 0.001..3600, not -1.0'),
    'text_period': ('diagnostics_period_s: often',
                    "diagnostics_period_s must be a number, not 'often'"),
    'negative_queue': ('input_queue_depth: -3',
                       'input_queue_depth must be within 1..100000, not -3'),
    'quoted_markers': ('markers:\n      enabled: "x"',
                       "markers.enabled must be true or false, not 'x'"),
    'quoted_sim_time': ('use_sim_time: "maybe"',
                        "use_sim_time must be true or false, not 'maybe'"),
}
FIT = ['fit', '--sensor', 'mag']
CASES = [
    # (case id, argv with {d} for the broken folder and {bag} for a good bag, reason part)
    ('fit-missing-file', FIT + ['{d}/absent.csv', '--output', '{d}/o.yaml'], 'does not exist'),
    ('fit-empty-file', FIT + ['{d}/empty.csv', '--output', '{d}/o.yaml'], 'is empty'),
    ('fit-header-only', FIT + ['{d}/header_only.csv', '--output', '{d}/o.yaml'], 'no data'),
    ('fit-wrong-columns', FIT + ['{d}/wrong_columns.csv', '--output', '{d}/o.yaml'],
     'header lacks'),
    ('fit-nan-rows', FIT + ['{d}/nan_rows.csv', '--output', '{d}/o.yaml'], 'valid samples'),
    ('fit-inf-rows', FIT + ['{d}/inf_rows.csv', '--output', '{d}/o.yaml'], 'valid samples'),
    ('fit-short-rows', FIT + ['{d}/short_rows.csv', '--output', '{d}/o.yaml'],
     'valid samples'),
    ('fit-prose', FIT + ['{d}/prose.csv', '--output', '{d}/o.yaml'], 'header lacks'),
    ('fit-random-bytes', FIT + ['{d}/random.csv', '--output', '{d}/o.yaml'], 'cannot read'),
    ('fit-not-a-bag', FIT + ['{d}/not_a_bag', '--topic', '/imu/mag', '--output',
                             '{d}/o.yaml'], 'not a readable bag'),
    ('fit-truncated-bag', FIT + ['{d}/truncated_bag', '--topic', '/imu/mag', '--output',
                                 '{d}/o.yaml'], 'not a readable bag'),
    ('fit-absent-topic', FIT + ['{bag}', '--topic', '/nosuch', '--output', '{d}/o.yaml'],
     'no messages on /nosuch'),
    ('fit-negative-field', FIT + ['{bag}', '--topic', '/imu/mag', '--field', '-1',
                                  '--output', '{d}/o.yaml'], 'field must be'),
    ('fit-unwritable-output', FIT + ['{bag}', '--topic', '/imu/mag', '--output',
                                     '/proc/absent/o.yaml'], 'cannot write'),
    # Writing the output over the input destroyed the data (the CSV became the YAML).
    ('fit-output-is-input', FIT + ['{d}/header_only.csv', '--output', '{d}/header_only.csv'],
     'is the input itself'),
    ('fit-output-in-the-bag', FIT + ['{bag}', '--topic', '/imu/mag', '--output',
                                     '{bag}/calibration.yaml'], 'lies inside the input bag'),
    ('stability-output-is-input', ['stability', '--sensor', 'mag', '{d}/header_only.csv',
                                   '--output', '{d}/header_only.csv'], 'is the input itself'),
    ('replay-missing-bag', ['replay', '{d}/absent', '--output', '{d}/r1'], 'no such bag'),
    ('replay-plain-file', ['replay', '{d}/plain.txt', '--output', '{d}/r2'],
     'not a readable bag'),
    ('replay-not-a-bag', ['replay', '{d}/not_a_bag', '--output', '{d}/r3'],
     'not a readable bag'),
    ('replay-random-mcap', ['replay', '{d}/random_mcap', '--output', '{d}/r4'],
     'not a readable bag'),
    ('replay-truncated-bag', ['replay', '{d}/truncated_bag', '--output', '{d}/r5'], 'bag'),
    ('replay-output-exists', ['replay', '{bag}', '--output', '{d}/plain.txt'],
     'exists already'),
    ('replay-output-is-the-input', ['replay', '{bag}', '--output', '{bag}'],
     'is the input itself'),
    ('replay-cut-metadata', ['replay', '{d}/cut_metadata', '--output', '{d}/r10'],
     'not a readable bag: Could not load YAML'),
    ('replay-text-count-metadata', ['replay', '{d}/text_count_metadata', '--output',
                                    '{d}/r11'], 'not a readable bag: the metadata gives '),
    ('evaluate-negative-count-metadata', ['evaluate', '{d}/negative_count_metadata'],
     'not a count'),
    ('fit-text-count-metadata', FIT + ['{d}/text_count_metadata', '--topic', '/imu/mag',
                                       '--output', '{d}/o.yaml'], 'not a count'),
    # fit took what the reader gave of a damaged bag as all of it (replay said so).
    ('fit-damaged-bag', FIT + ['{d}/raised_count_metadata', '--topic', '/imu/mag',
                               '--output', '{d}/o.yaml'], 'damaged: read only 1654 of the 5000'),
    ('stability-damaged-bag', ['stability', '--sensor', 'mag', '{d}/raised_count_metadata',
                               '--topic', 'imu/mag'], 'damaged: read only'),
    ('fit-topic-on-a-csv', FIT + ['{d}/header_only.csv', '--output', '{d}/o.yaml',
                                  '--topic', '/imu/mag'], 'is for a bag'),
    ('stability-topic-on-a-csv', ['stability', '--sensor', 'mag', '{d}/header_only.csv',
                                  '--topic', '/imu/mag'], 'is for a bag'),
    # A mistyped bag folder is missing, not a CSV.
    ('fit-missing-bag-with-topic', FIT + ['{d}/no_such_bag', '--topic', '/imu/mag',
                                          '--output', '{d}/o.yaml'], 'does not exist'),
    # A 2D compass fitted in 3D: 'N of N samples left out for a non-finite value'.
    ('fit-planar-without-planar', FIT + [str(REPO_ROOT / 'bags' / 'compass_2d_walk'),
                                         '--topic', '/imu/mag', '--output', '{d}/o.yaml'],
     'a 2D compass; fit it with --planar'),
    ('replay-missing-params', ['replay', '{bag}', '--output', '{d}/r6', '--params',
                               '{d}/absent.yaml'], 'cannot read'),
    ('replay-bad-yaml-params', ['replay', '{bag}', '--output', '{d}/r7', '--params',
                                '{d}/bad_yaml.yaml'], 'not valid YAML'),
    ('replay-out-of-range-params', ['replay', '{bag}', '--output', '{d}/r8', '--params',
                                    '{d}/out_of_range.yaml'], 'window_size'),
    ('replay-binary-params', ['replay', '{bag}', '--output', '{d}/r9', '--params',
                              '{d}/binary.yaml'], 'cannot read'),
    ('evaluate-missing-bag', ['evaluate', '{d}/absent'], 'no such bag'),
    # Checked before the calibration session replays: a typo costs no waiting.
    ('evaluate-typo-params', ['evaluate', '{bag}', '--params',
                              '{d}/typo_dead_reckoning_key.yaml'],
     "'filter.gyro_nois' is not a dead_reckoning_node parameter; did you mean "
     "'filter.gyro_noise'?"),
    ('evaluate-bad-yaml-params', ['evaluate', '{bag}', '--params', '{d}/bad_yaml.yaml'],
     'not valid YAML'),
    ('evaluate-binary-params', ['evaluate', '{bag}', '--params', '{d}/binary.yaml'],
     'cannot read'),
    ('evaluate-truncated-bag', ['evaluate', '{d}/truncated_bag'], 'not a readable bag'),
    ('demo-bad-yaml-params', ['demo', '--dead-reckoning-params', '{d}/bad_yaml.yaml',
                              '--output-dir', '{d}/demo1'], 'not valid YAML'),
    # (Both were tracebacks: FileExistsError, NotADirectoryError.)
    ('demo-output-dir-is-a-file', ['demo', '--output-dir', '{d}/plain.txt'],
     'cannot create it'),
    ('demo-output-dir-under-a-file', ['demo', '--output-dir', '{d}/plain.txt/sub'],
     'cannot create it'),
    ('replay-output-inside-the-input', ['replay', '{bag}', '--output', '{bag}/calibrated'],
     'lies inside the input bag'),
    # A table of rows all 'rejected: ... must be finite', exit 0, until session 25.
    ('stability-nan-field', ['stability', '--sensor', 'mag', '{d}/header_only.csv', '--field',
                             'nan'], '--field must be a finite magnitude > 0, not nan'),
    ('stability-wrong-columns', ['stability', '{d}/wrong_columns.csv', '--sensor', 'mag'],
     'header lacks'),
    ('simulate-unknown-scenario', ['simulate', 'nosuch', '--output', '{d}/s1'],
     'unknown scenario'),
    ('simulate-negative-duration', ['simulate', 'hip_walk_loop', '--duration', '-5',
                                    '--output', '{d}/s2'], 'duration must be'),
    ('simulate-huge-duration', ['simulate', 'hip_walk_loop', '--duration', '1e9',
                                '--output', '{d}/s5'], 'duration must be at most 21600 s'),
    ('evaluate-unwritable-json', ['evaluate', '{bag}', '--json', '{d}/absent/report.json'],
     'no such directory'),
    ('simulate-unwritable-output', ['simulate', 'hip_walk_loop', '--duration', '2',
                                    '--output', '{d}/plain.txt/bag'], 'cannot write'),
    ('simulate-empty-recording', ['simulate', '--from-recording', 'xio_fusion_sensor_data',
                                  '--data-dir', '{d}/recordings', '--output', '{d}/s3'],
     '0 rows of time, gyro, accel and mag'),
]
CASES += [(f'replay-{name}-params', ['replay', '{bag}', '--output', f'{{d}}/{name}_out',
                                     '--params', f'{{d}}/{name}.yaml'], reason)
          for name, (_, reason) in WRONG_TYPE_PARAMS.items()]
# Usage errors: exit 2, like a misspelt option. A misspelt parameter silently ignored would
# leave its default in force; the reason names the key and the nearest valid name.
EXIT_2_CASES = [
    # The committed bags are fixed: these were dropped without a word (session 25).
    ('simulate-all-bags-with-a-seed', ['simulate', '--all-bags', '--seed', '5',
                                       '--output-dir', '{d}/all_bags'],
     '--seed does not apply to --all-bags (the committed bags are fixed)'),
    # Ignored without a word by stability's paper method until session 25 (fit refused them).
    ('stability-paper-model-offset', ['stability', '--sensor', 'mag', '{d}/header_only.csv',
                                      '--method', 'paper', '--model', 'offset'],
     "--model offset does not apply to the paper's method"),
    ('stability-paper-soft-iron', ['stability', '--sensor', 'mag', '{d}/header_only.csv',
                                   '--method', 'paper', '--soft-iron-sigma', '0.03'],
     "--soft-iron-sigma does not apply to the paper's method"),
    # Options the fit would have ignored without a word (session 24).
    ('fit-gyro-with-a-model', ['fit', '--sensor', 'gyro', '{d}/header_only.csv', '--output',
                               '{d}/options1.yaml', '--model', 'full', '--field', '5'],
     '--model, --field do not apply to a gyro rest fit'),
    ('fit-gyro-with-fit-options', ['fit', '--sensor', 'gyro', '{d}/header_only.csv',
                                   '--output', '{d}/options4.yaml', '--noise', '-1',
                                   '--bias-correction'],
     '--noise, --bias-correction do not apply to a gyro rest fit'),
    ('fit-paper-with-noise', FIT + ['{d}/header_only.csv', '--output', '{d}/options2.yaml',
                                    '--method', 'paper', '--noise', '-1'],
     "--noise does not apply to the paper's method"),
    ('fit-paper-offset', FIT + ['{d}/header_only.csv', '--output', '{d}/options5.yaml',
                                '--method', 'paper', '--model', 'offset'],
     "--model offset does not apply to the paper's method"),
    ('replay-typo-sensor-key', ['replay', '{bag}', '--output', '{d}/u1', '--params',
                                '{d}/typo_sensor_key.yaml'],
     "'mag.min_coverag' is not a calibration_node parameter; did you mean "
     "'mag.min_coverage'?"),
    ('replay-typo-node-key', ['replay', '{bag}', '--output', '{d}/u2', '--params',
                              '{d}/typo_node_key.yaml'],
     "'stale_timeout' is not a calibration_node parameter; did you mean 'stale_timeout_s'?"),
    ('replay-typo-section', ['replay', '{bag}', '--output', '{d}/u3', '--params',
                             '{d}/typo_section.yaml'],
     "section 'calibration_nodee' is neither '/**' nor a calibration_node; did you mean "
     "'calibration_node'?"),
    # Checked before the live walk starts.
    ('demo-typo-params', ['demo', '--dead-reckoning-params',
                          '{d}/typo_dead_reckoning_key.yaml', '--output', '{d}/demo2'],
     "'filter.gyro_nois' is not a dead_reckoning_node parameter; did you mean "
     "'filter.gyro_noise'?"),
    ('replay-no-calibration-section', ['replay', '{bag}', '--output', '{d}/u4', '--params',
                                       '{d}/no_calibration_section.yaml'],
     "no '/**' or 'calibration_node' section (sections: 'dead_reckoning_node')"),
    # Enough rows for the smallest counts: before, this printed a table of rejected fits
    # and exited 0.
    ('stability-nan-rows', ['stability', '{d}/nan_rows.csv', '--sensor', 'mag', '--counts',
                            '50,100'], 'no finite samples: all 100 samples'),
    ('stability-inf-rows', ['stability', '{d}/inf_rows.csv', '--sensor', 'mag', '--counts',
                            '50,100'], 'no finite samples'),
]
# Refused by the option itself, as argparse refuses any bad option: a usage line, then the
# reason (a NaN duration had left a half-written output bag behind).
USAGE_CASES = [
    ('replay-nan-one-off-duration', ['replay', '{bag}', '--output', '{d}/v1', '--variant',
                                     'one-off', '--one-off-duration', 'nan'],
     'must be finite and >= 0, not nan'),
    ('evaluate-infinite-one-off-duration', ['evaluate', '{bag}', '--one-off-duration',
                                            'inf'], 'must be finite and >= 0, not inf'),
    ('replay-negative-one-off-duration', ['replay', '{bag}', '--output', '{d}/v2',
                                          '--variant', 'one-off', '--one-off-duration',
                                          '-5'], 'must be finite and >= 0, not -5'),
    ('evaluate-no-jobs', ['evaluate', '{bag}', '--jobs', '0'], 'must be at least 1, not 0'),
    # Found in review (session 21): '' replayed into nothing and exited 0; a '.bag' folder
    # could not be read back (readers take it for a ROS 1 file).
    ('replay-empty-output', ['replay', '{bag}', '--output', ''], 'must name a folder to create'),
    ('replay-ros1-named-output', ['replay', '{bag}', '--output', '{d}/out.bag'],
     'name the rosbag2 folder otherwise'),
    ('simulate-ros1-named-output', ['simulate', 'hip_walk_loop', '--output', '{d}/s.bag'],
     'name the rosbag2 folder otherwise'),
    ('simulate-negative-seed', ['simulate', 'hip_walk_loop', '--seed', '-1', '--output',
                                '{d}/s4'], 'must be at least 0, not -1'),
]


@pytest.mark.parametrize('case, argv, reason', USAGE_CASES, ids=[c[0] for c in USAGE_CASES])
def test_a_bad_option_value_is_a_usage_error(broken, capsys, case, argv, reason):
    with pytest.raises(SystemExit) as stopped:
        main(_fill(argv, broken))
    assert stopped.value.code == 2, case
    err = capsys.readouterr().err
    assert 'Traceback' not in err and err.splitlines()[-1].endswith(reason), err
    output = argv[argv.index('--output') + 1] if '--output' in argv else None
    if output:
        assert not Path(_fill([output], broken)[0]).exists()


def _fill(argv, broken):
    return [a.replace('{d}', str(broken)).replace('{bag}', str(SMALL_BAG)) for a in argv]


def _one_line_reason(err, out):
    """Return the single line that explains the failure (stderr first)."""
    text = err.strip() or out.strip()
    assert 'Traceback' not in err + out
    lines = [line for line in text.splitlines() if line.strip()]
    assert len(lines) == 1, f'expected one line of reason, got: {text!r}'
    return lines[0]


@pytest.mark.parametrize('case, argv, reason', CASES + EXIT_2_CASES,
                         ids=[c[0] for c in CASES + EXIT_2_CASES])
def test_bad_input_gives_one_line_and_a_non_zero_exit(broken, capsys, case, argv, reason):
    before = (broken / 'header_only.csv').read_bytes()
    code = main(_fill(argv, broken))
    assert (broken / 'header_only.csv').read_bytes() == before
    assert not (SMALL_BAG / 'calibration.yaml').exists()
    captured = capsys.readouterr()
    assert code != 0, f'{case}: exit 0 on bad input'
    line = _one_line_reason(captured.err, captured.out)
    assert reason in line, line
    assert line.split(':', 1)[0] == argv[0], f'the reason should name the command: {line}'


@pytest.mark.parametrize('case, argv, reason', EXIT_2_CASES, ids=[c[0] for c in EXIT_2_CASES])
def test_a_misspelt_parameter_or_no_finite_sample_exits_2(broken, capsys, case, argv,
                                                          reason):
    assert main(_fill(argv, broken)) == 2, case
    captured = capsys.readouterr()
    line = _one_line_reason(captured.err, captured.out)
    assert reason in line, line
    # Refused before anything ran: no output bag was started.
    output = argv[argv.index('--output') + 1] if '--output' in argv else None
    if output is not None:
        assert not Path(_fill([output], broken)[0]).exists()


def test_the_shipped_calibration_configs_pass_the_parameter_check(tmp_path):
    # The check must refuse typos only: every config/calibration*.yaml names real parameters.
    from calib3d_ros.ros.bag_replay import parse_parameters_file
    configs = sorted((REPO_ROOT / 'config').glob('calibration*.yaml'))
    assert len(configs) >= 2
    for config in configs:
        assert parse_parameters_file(config), config
    merged = tmp_path / 'merged.yaml'
    merged.write_text('/**:\n  ros__parameters:\n    use_sim_time: true\n'
                      '    diagnostics_period_s: 0.5\n    markers.enabled: true\n'
                      'board/calibration_node:\n  ros__parameters:\n    gyro:\n'
                      '      static_gyro_std: 0.02\n'
                      'dead_reckoning_node:\n  ros__parameters:\n    mode: zupt\n')
    assert parse_parameters_file(merged) == {'markers': {'enabled': True},
                                             'gyro': {'static_gyro_std': 0.02}}


@pytest.mark.parametrize('argv, reason, code', [
    (['replay', '{d}/truncated_bag', '--output', '{d}/p1'], 'bag', 1),
    (FIT + ['{d}/random.csv', '--output', '{d}/p.yaml'], 'cannot read', 1),
    (['replay', '{bag}', '--output', '{d}/p2', '--params', '{d}/typo_sensor_key.yaml'],
     "did you mean 'mag.min_coverage'?", 2),
])
def test_as_a_process_the_reason_is_on_stderr_without_traceback(broken, argv, reason, code):
    result = subprocess.run([sys.executable, '-m', 'calib3d_ros'] + _fill(argv, broken),
                            capture_output=True, text=True, timeout=120, cwd=REPO_ROOT)
    assert result.returncode == code
    assert 'Traceback' not in result.stderr + result.stdout
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and reason in lines[0], result.stderr


def test_an_unknown_command_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(['nosuchcommand'])
    assert exit_info.value.code == 2
    assert "invalid choice: 'nosuchcommand'" in capsys.readouterr().err


def test_a_parameter_file_for_several_nodes_gives_evaluate_its_own_sections(tmp_path):
    # A launch-style file: the calibration node's section must not be read as the dead
    # reckoning's (it raised "'mag.min_coverage' is not a dead_reckoning_node parameter").
    from calib3d_ros.commands.evaluate import load_dead_reckoning_params
    path = tmp_path / 'both.yaml'
    path.write_text('/**:\n  ros__parameters:\n    declination: 0.1\n'
                    '    filter:\n      gyro_noise: 0.004\n      accel_gate: 0.5\n'
                    '/**/calibration_node:\n  ros__parameters:\n'
                    '    mag:\n      min_coverage: 0.05\n'
                    '/**/dead_reckoning_node:\n  ros__parameters:\n'
                    '    filter:\n      gyro_noise: 0.005\n')
    assert load_dead_reckoning_params(path) == {
        'declination': 0.1, 'filter': {'gyro_noise': 0.005, 'accel_gate': 0.5}}
    wrist = Path(__file__).resolve().parents[1] / 'config' / 'placement_wrist.yaml'
    assert load_dead_reckoning_params(wrist) == {'step_length_model': 'weinberg'}
