"""The ``fit`` and ``stability`` commands: CSV and bag input, YAML schema, exit codes."""
import math
import os
from pathlib import Path
import subprocess
import sys
import warnings

from calib3d_ros.__main__ import main
from calib3d_ros.estimation import synthetic_samples as synthetic
from calib3d_ros.estimation.calibration_model import CalibrationEstimate
import numpy as np
import pytest
import yaml

REPO_ROOT = Path(__file__).resolve().parents[1]
OFFSET = np.array([0.2, -0.1, 0.3])
SCHEMA_KEYS = {'sensor', 'model', 'offset', 'matrix', 'field', 'rms_residual', 'samples_used',
               'offset_stddev', 'coverage', 'status', 'reason'}


def _write_csv(path, samples, planar=False):
    header = 't,x,y' if planar else 't,x,y,z'
    rows = [header] + [','.join([f'{0.01 * i:.2f}'] + [repr(float(v)) for v in row])
                       for i, row in enumerate(samples)]
    path.write_text('\n'.join(rows) + '\n')
    return path


def _full_sphere(count=1500, seed=0, noise=0.02):
    rng = np.random.default_rng(seed)
    matrix = synthetic.soft_iron_matrix(rng, 0.05)
    return synthetic.make_samples(synthetic.full_sphere_directions(count, rng), OFFSET, matrix,
                                  9.80665, noise, rng)


def test_fit_csv_writes_the_schema(tmp_path, capsys):
    samples = _full_sphere()
    source = _write_csv(tmp_path / 'accel.csv', samples.raw)
    output = tmp_path / 'accel.yaml'
    assert main(['fit', '--sensor', 'accel', str(source), '--output', str(output),
                 '--field', '9.80665']) == 0
    data = yaml.safe_load(output.read_text())
    assert SCHEMA_KEYS <= set(data)
    assert data['status'] == 'ok' and data['model'] == 'full'
    estimate = CalibrationEstimate.from_dict(data)
    assert np.allclose(estimate.offset, OFFSET, atol=0.01)
    assert estimate.field == pytest.approx(9.80665)
    assert np.allclose(estimate.matrix, estimate.matrix.T)
    assert 'full fit' in capsys.readouterr().out


def test_fit_planar_and_model_choice(tmp_path):
    rng = np.random.default_rng(1)
    planar = synthetic.make_samples(synthetic.planar_directions(800, rng), [5.0, -2.0],
                                    np.eye(2), 20.0, 0.1, rng).raw
    source = _write_csv(tmp_path / 'compass.csv', planar, planar=True)
    output = tmp_path / 'compass.yaml'
    assert main(['fit', '--sensor', 'mag', str(source), '--output', str(output), '--planar',
                 '--model', 'sphere']) == 0
    data = yaml.safe_load(output.read_text())
    assert data['model'] == 'circle'
    assert len(data['offset']) == 2
    paper = tmp_path / 'paper.yaml'
    sphere = _write_csv(tmp_path / 'mag.csv', _full_sphere().raw)
    assert main(['fit', '--sensor', 'mag', str(sphere), '--output', str(paper),
                 '--method', 'paper']) == 0
    assert yaml.safe_load(paper.read_text())['reason'] == 'paper method'


def test_fit_bad_input_and_rejected_fit(tmp_path, capsys):
    output = tmp_path / 'out.yaml'
    assert main(['fit', '--sensor', 'mag', str(tmp_path / 'missing.csv'),
                 '--output', str(output)]) == 1
    assert 'does not exist' in capsys.readouterr().err
    bad_header = tmp_path / 'bad.csv'
    bad_header.write_text('time,a,b,c\n0,1,2,3\n')
    assert main(['fit', '--sensor', 'mag', str(bad_header), '--output', str(output)]) == 1
    error = capsys.readouterr().err
    assert 'header lacks' in error and error.count('\n') == 1
    few = _write_csv(tmp_path / 'few.csv', _full_sphere().raw[:5])
    assert main(['fit', '--sensor', 'mag', str(few), '--output', str(output)]) == 1
    assert 'rejected: only 5 valid samples' in capsys.readouterr().err
    assert yaml.safe_load(output.read_text())['status'] == 'rejected'
    garbage = tmp_path / 'garbage.csv'
    garbage.write_text('t,x,y,z\n' + '0,nan,oops,1\n' * 50)
    assert main(['fit', '--sensor', 'mag', str(garbage), '--output', str(output)]) == 1
    assert capsys.readouterr().err == (
        'fit: rejected: only 0 valid samples (need 16); 50 of 50 samples left out for a '
        'missing, non-numeric or non-finite value (the first: sample 1)\n')
    # Rows short of a column are said too, with the first one's number.
    rows = _full_sphere().raw[:40]
    short = tmp_path / 'short.csv'
    short.write_text('t,x,y,z\n' + ''.join(
        f'{k},{x},{y}\n' if k == 6 else f'{k},{x},{y},{z}\n'
        for k, (x, y, z) in enumerate(rows)))
    assert main(['fit', '--sensor', 'mag', str(short), '--output', str(output)]) == 0
    assert capsys.readouterr().out.rstrip().endswith(
        '; 1 of 40 samples left out for a missing, non-numeric or non-finite value (the '
        'first: sample 7)')


def test_a_sphere_on_a_cap_reports_the_soft_iron_it_leaves_out(tmp_path):
    # A compass seen over a 30 deg cap with 3 % soft iron: the sphere's offset is off by
    # ~2.6 uT, far beyond the noise's 1-sigma alone.
    rng = np.random.default_rng(4)
    offset = np.array([5.0, -3.0, 4.0])
    soft_iron = synthetic.soft_iron_matrix(rng, 0.03)
    cap = synthetic.make_samples(synthetic.wrist_directions(1500, rng, angle_deg=30.0), offset,
                                 soft_iron, 50.0, 0.25, rng).raw
    source = _write_csv(tmp_path / 'cap.csv', cap)
    ratios = {}
    for name, extra in (('default', []), ('none', ['--soft-iron-sigma', '0'])):
        output = tmp_path / f'{name}.yaml'
        code = main(['fit', '--sensor', 'mag', str(source), '--output', str(output)] + extra)
        data = yaml.safe_load(output.read_text())
        assert data['model'] == 'sphere'
        assert 'the sphere leaves' in data['reason']
        ratios[name] = np.abs((np.array(data['offset']) - offset)
                              / np.array(data['offset_stddev'])).max()
        assert code == (0 if name == 'default' else 1)
    # The node's 0.03 by default: the error within its 1-sigma, and the sphere kept.
    # Without it, tens of sigma: the lack-of-fit test refuses it (since session 22, when
    # the full ellipsoid it is tested against is fitted to its optimum).
    assert ratios['default'] < 2.0
    assert ratios['none'] > 20.0
    assert data['status'] == 'rejected'


def test_fit_reads_a_bag(tmp_path):
    from calib3d_ros.ros.conversions import make_magnetic_field, seconds_to_stamp
    from calib3d_ros.storage.bags import BagWriter
    from std_msgs.msg import Header
    samples = _full_sphere(800).raw * 1e-6
    bag = tmp_path / 'mag_bag'
    with BagWriter(bag) as writer:
        for index, sample in enumerate(samples):
            header = Header(frame_id='imu_link', stamp=seconds_to_stamp(0.01 * index))
            writer.write('/imu/mag', make_magnetic_field(header, sample), 10_000_000 * index)
    output = tmp_path / 'mag.yaml'
    assert main(['fit', '--sensor', 'mag', str(bag), '--topic', 'imu/mag',
                 '--output', str(output)]) == 0
    data = yaml.safe_load(output.read_text())
    assert data['samples_used'] == 800
    assert np.allclose(data['offset'], OFFSET * 1e-6, atol=1e-8)
    assert main(['fit', '--sensor', 'mag', str(bag), '--output', str(output)]) == 1


def test_fit_gyro_at_rest(tmp_path):
    rng = np.random.default_rng(3)
    rest = np.array([0.01, -0.02, 0.005]) + rng.normal(scale=0.002, size=(500, 3))
    source = _write_csv(tmp_path / 'gyro.csv', rest)
    output = tmp_path / 'gyro.yaml'
    assert main(['fit', '--sensor', 'gyro', str(source), '--output', str(output)]) == 0
    data = yaml.safe_load(output.read_text())
    assert data['model'] == 'gyro'
    assert np.allclose(data['offset'], [0.01, -0.02, 0.005], atol=5e-4)


def test_stability_command(tmp_path):
    rng = np.random.default_rng(4)
    raw = synthetic.make_samples(synthetic.wrist_path_directions(3000, rng, 15.0),
                                 [10.0, -5.0, 20.0], np.eye(3), 50.0, 0.25, rng).raw
    source = _write_csv(tmp_path / 'wrist.csv', raw)
    table = tmp_path / 'table.md'
    assert main(['stability', '--sensor', 'mag', str(source), '--counts', '200,1000,3000',
                 '--output', str(table)]) == 0
    text = table.read_text()
    assert '| 200 |' in text and 'Spread of the confident estimates' in text
    assert main(['stability', '--sensor', 'mag', str(source), '--counts', 'x']) == 2


def test_stability_near_the_float_limit_says_so_without_numpy_warnings(tmp_path, capfd):
    # Values near 1e301 overflow inside the fits: numpy's RuntimeWarnings went to stderr
    # around the table (fit already kept them out).
    rng = np.random.default_rng(4)
    raw = synthetic.make_samples(synthetic.wrist_path_directions(600, rng, 15.0),
                                 [10.0, -5.0, 20.0], np.eye(3), 50.0, 0.25, rng).raw
    source = _write_csv(tmp_path / 'huge.csv', raw * 1e300)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter('always')
        assert main(['stability', '--sensor', 'mag', str(source), '--counts', '200,400']) == 0
    assert not [w for w in caught if issubclass(w.category, RuntimeWarning)], caught
    assert '(0 of 2 confident)' in capfd.readouterr().out


def test_fit_runs_as_a_module(tmp_path):
    source = _write_csv(tmp_path / 'accel.csv', _full_sphere(600).raw)
    output = tmp_path / 'out.yaml'
    environment = dict(os.environ, PYTHONPATH=str(REPO_ROOT))
    result = subprocess.run(
        [sys.executable, '-m', 'calib3d_ros', 'fit', '--sensor', 'accel', str(source),
         '--output', str(output)], capture_output=True, text=True, timeout=60,
        env=environment, cwd=str(tmp_path))
    assert result.returncode == 0, result.stderr
    assert yaml.safe_load(output.read_text())['status'] == 'ok'


def test_fit_corrects_a_cap_fit_for_its_bias_only_when_told_to(tmp_path):
    rng = np.random.default_rng(1)
    soft_iron = synthetic.soft_iron_matrix(rng, 0.03)
    cap = synthetic.make_samples(synthetic.wrist_directions(1500, rng, angle_deg=45.0),
                                 [5.0, -3.0, 4.0], soft_iron, 50.0, 0.25, rng).raw
    source = _write_csv(tmp_path / 'cap.csv', cap)
    extras = {}
    for name, extra in (('default', []), ('on', ['--bias-correction']),
                        ('off', ['--no-bias-correction'])):
        output = tmp_path / f'{name}.yaml'
        assert main(['fit', '--sensor', 'mag', str(source), '--output', str(output), '--model',
                     'full'] + extra) == 0
        extras[name] = yaml.safe_load(output.read_text()).get('extra', {})
    assert extras['on']['bias_correction']['replicates'] == 8
    assert 'bias_correction' not in extras['default']
    assert 'bias_correction' not in extras['off']


def test_fit_counts_a_held_reading_once(tmp_path, capsys):
    # A magnetometer slower than its topic sends each reading three times: one measurement
    # each, so the fit and its 1-sigma are those of the distinct readings (three copies
    # made the 1-sigma sqrt(3) times too small), and the summary says so.
    raw = _full_sphere(count=600).raw
    results = {}
    for copies in (1, 3):
        source = _write_csv(tmp_path / f'mag{copies}.csv', np.repeat(raw, copies, axis=0))
        output = tmp_path / f'mag{copies}.yaml'
        assert main(['fit', '--sensor', 'mag', str(source), '--output', str(output),
                     '--model', 'full']) == 0
        results[copies] = (yaml.safe_load(output.read_text()), capsys.readouterr().out)
    once, thrice = results[1][0], results[3][0]
    assert thrice['offset'] == once['offset'] and thrice['offset_stddev'] == once['offset_stddev']
    assert thrice['samples_used'] == once['samples_used']
    assert '1200 of 1800 samples repeat the one before bit for bit' in results[3][1]
    assert 'repeat' not in results[1][1]


def test_stability_counts_a_held_reading_once(tmp_path, capsys):
    raw = _full_sphere(count=600).raw
    tables = {}
    for copies in (1, 2):
        source = _write_csv(tmp_path / f'mag{copies}.csv', np.repeat(raw, copies, axis=0))
        assert main(['stability', '--sensor', 'mag', str(source), '--counts', '200,400']) == 0
        tables[copies] = capsys.readouterr()
    assert tables[2].out == tables[1].out
    assert '600 of 1200 samples repeat the one before bit for bit' in tables[2].err


@pytest.mark.parametrize('bag', ['full_rotations', 'hip_walk_loop'])
def test_a_gyro_recording_in_motion_is_refused(tmp_path, capsys, bag):
    # Found in review (session 21): every ordinary motion passed the rest check, and a bag
    # of turns gave a bias six times the true one, marked ok.
    bags = Path(__file__).resolve().parents[1] / 'bags'
    assert main(['fit', '--sensor', 'gyro', str(bags / bag), '--topic', '/imu/data_raw',
                 '--output', str(tmp_path / 'gyro.yaml')]) == 1
    assert 'not at rest' in capsys.readouterr().err
    # Written as every refused fit is, marked so: no node would load it.
    assert yaml.safe_load((tmp_path / 'gyro.yaml').read_text())['status'] == 'rejected'


def test_a_quantized_gyro_at_rest_keeps_its_repeated_readings(tmp_path, capsys):
    # Noise below one count: a gyro at rest reads the same count again and again, and each
    # is a measurement. Dropped as held readings, they moved the bias by about 15 of its
    # standard errors.
    rng = np.random.default_rng(4)
    counts = np.round(np.array([0.3, -0.2, 0.1]) + rng.normal(scale=0.35, size=(20000, 3)))
    rest = counts * 1e-3
    source = _write_csv(tmp_path / 'gyro.csv', rest)
    output = tmp_path / 'gyro.yaml'
    assert main(['fit', '--sensor', 'gyro', str(source), '--output', str(output)]) == 0
    data = yaml.safe_load(output.read_text())
    assert data['samples_used'] == 20000 and 'repeat' not in capsys.readouterr().out
    np.testing.assert_allclose(data['offset'], rest.mean(axis=0), rtol=0, atol=1e-12)


def test_a_gyro_that_never_moves_a_count_has_the_count_in_its_sigma(tmp_path, capsys):
    # Noise far below one count on z: every reading the same. Its 1-sigma was 0; the true
    # mean may lie anywhere within half a count (x's step tells the count).
    rng = np.random.default_rng(5)
    count = 1e-3
    rest = np.column_stack([np.round(0.3 + rng.normal(scale=0.35, size=2000)),
                            np.round(rng.normal(scale=0.05, size=2000)) - 2.0,
                            np.round(rng.normal(scale=0.6, size=2000))]) * count
    source = _write_csv(tmp_path / 'gyro.csv', rest)
    output = tmp_path / 'gyro.yaml'
    assert main(['fit', '--sensor', 'gyro', str(source), '--output', str(output)]) == 0
    sigma = np.array(yaml.safe_load(output.read_text())['offset_stddev']) / count
    assert 0.28 < sigma[1] < 0.33
    # Noise of a third of a count leaves a quantisation error of 0.03 count, half a count 0.
    assert 0.02 < sigma[0] < 0.045 and sigma[2] < 0.02


def test_a_gyro_that_reads_one_value_throughout_is_refused(tmp_path, capsys):
    source = _write_csv(tmp_path / 'gyro.csv', np.tile([0.01, -0.02, 0.005], (200, 1)))
    output = tmp_path / 'gyro.yaml'
    assert main(['fit', '--sensor', 'gyro', str(source), '--output', str(output)]) == 1
    assert 'one value on every axis' in capsys.readouterr().err
    # Its 1-sigma is unknown: written unbounded (.inf) like every refused fit's, never NaN.
    data = yaml.safe_load(output.read_text())
    assert data['status'] == 'rejected' and data['offset_stddev'] == [math.inf] * 3
    assert yaml.safe_load(output.read_text())['status'] == 'rejected'


def test_a_topic_of_another_sensor_is_refused(tmp_path, capsys):
    from calib3d_ros.ros.conversions import make_imu, make_magnetic_field, seconds_to_stamp
    from calib3d_ros.storage.bags import BagWriter
    from std_msgs.msg import Header
    bag = tmp_path / 'bag'
    with BagWriter(bag) as writer:
        for index in range(20):
            header = Header(frame_id='imu_link', stamp=seconds_to_stamp(0.01 * index))
            writer.write('/imu/mag', make_magnetic_field(header, np.array([2e-5, 0, 4e-5])),
                         10_000_000 * index)
            writer.write('/imu/data_raw', make_imu(header, np.array([0.0, 0.0, 9.8]),
                                                   np.zeros(3), np.zeros((3, 3)),
                                                   np.zeros((3, 3))), 10_000_000 * index)
    output = tmp_path / 'out.yaml'
    for sensor, topic, wanted in (('mag', '/imu/data_raw', 'MagneticField'),
                                  ('gyro', '/imu/mag', 'Imu'), ('accel', '/imu/mag', 'Imu')):
        capsys.readouterr()
        assert main(['fit', '--sensor', sensor, str(bag), '--topic', topic,
                     '--output', str(output)]) == 1
        assert f'--sensor {sensor} needs {wanted}' in capsys.readouterr().err
    assert not output.exists()


def test_a_csv_with_a_byte_order_mark_is_read(tmp_path):
    source = _write_csv(tmp_path / 'accel.csv', _full_sphere().raw)
    source.write_bytes(b'\xef\xbb\xbf' + source.read_bytes())
    output = tmp_path / 'accel.yaml'
    assert main(['fit', '--sensor', 'accel', str(source), '--output', str(output)]) == 0


def test_the_summary_gives_the_uncertainty_in_significant_digits(tmp_path, capsys):
    # Two decimals printed a 1-sigma of 9e-4 as 0.
    source = _write_csv(tmp_path / 'accel.csv', _full_sphere().raw)
    assert main(['fit', '--sensor', 'accel', str(source), '--output',
                 str(tmp_path / 'accel.yaml')]) == 0
    summary = capsys.readouterr().out
    stddev = yaml.safe_load((tmp_path / 'accel.yaml').read_text())['offset_stddev']
    assert '+- [' + ' '.join(f'{value:.2g}' for value in stddev) + ']' in summary


def test_values_near_the_float_limit_give_one_line(tmp_path, capsys):
    source = _write_csv(tmp_path / 'huge.csv', _full_sphere().raw * 1e160)
    assert main(['fit', '--sensor', 'accel', str(source), '--output',
                 str(tmp_path / 'huge.yaml')]) == 1
    error = capsys.readouterr().err
    assert error.count('\n') == 1 and 'Warning' not in error
    # The reason names the magnitude, not the geometry (it said "too few dimensions").
    assert 'sample values too large to fit' in error
    assert main(['fit', '--sensor', 'accel', str(source), '--method', 'paper', '--field',
                 'nan', '--output', str(tmp_path / 'paper.yaml')]) == 1
    assert '--field must be a finite magnitude > 0' in capsys.readouterr().err


def test_stability_takes_the_soft_iron_a_sphere_leaves_out(tmp_path, capsys):
    # Found in review (session 21): on the wrist bag's 4-9 % caps the table called its fits
    # ok with a noise-only 1-sigma (0.09 uT) while N = 1400 was 4 uT off; fit and the node
    # add the soft iron a sphere leaves out.
    bag = Path(__file__).resolve().parents[1] / 'bags' / 'wrist_small_motion'
    assert main(['stability', str(bag), '--sensor', 'mag', '--topic', '/imu/mag']) == 0
    assert '(0 of 4 confident)' in capsys.readouterr().out
    assert main(['stability', str(bag), '--sensor', 'mag', '--topic', '/imu/mag',
                 '--soft-iron-sigma', '0']) == 0
    assert '(0 of 4 confident)' not in capsys.readouterr().out
