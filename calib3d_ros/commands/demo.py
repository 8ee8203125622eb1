"""
``demo``: the main job on the built-in default, end to end through the real nodes.

A simulated iNEMO V2 board on a walking person serves its UM1017 byte stream on a
pseudo-terminal; the real ``inemo_driver`` reads it, ``calibration_node`` calibrates
continuously and ``dead_reckoning_node`` walks the path, all as separate processes over DDS,
on simulated time (``/clock`` from the simulator) so the walk runs faster than real time.
Everything is recorded into a bag; the report then compares the calibration found with the
simulator's truth and runs the paper's three-variant position-error test on the recording.
"""
import math
import os
from pathlib import Path
import random
import shutil
import signal
import subprocess
import sys
import time

from calib3d_ros.estimation.calibration_model import CalibrationEstimate
from calib3d_ros.navigation.evaluation import evaluate_trajectory
from calib3d_ros.ros.conversions import stamp_to_seconds
from calib3d_ros.storage.bags import BagError, read_bag
from calib3d_ros.storage.calibration_file import CalibrationFileError, load_calibration
import numpy as np

NAME = 'demo'
HELP = ('simulated iNEMO board on a walking person -> driver -> calibration -> dead '
        'reckoning over DDS, then the calibration and position-error report')

RECORDED_TOPICS = {
    '/imu/data_raw': 'sensor_msgs/msg/Imu',
    '/imu/mag': 'sensor_msgs/msg/MagneticField',
    # The offline variants replay it as the live node took it (the gyro bias follows it).
    '/imu/temperature': 'sensor_msgs/msg/Temperature',
    '/imu/data_calibrated': 'sensor_msgs/msg/Imu',
    '/imu/mag_calibrated': 'sensor_msgs/msg/MagneticField',
    '/odom': 'nav_msgs/msg/Odometry',
    '/ground_truth/odom': 'nav_msgs/msg/Odometry',
    '/ground_truth/calibration': 'std_msgs/msg/String',
    '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray',
}
LATCHED_TOPICS = ('/ground_truth/calibration',)
SENSOR_UNITS = {'accel': (1.0, 'm/s^2'), 'gyro': (180.0 / math.pi, 'deg/s'),
                'mag': (1e6, 'uT')}
# The report judges each calibration also by its output over the walk's last this many
# seconds, where the simulator's offset is the one at the end.
OUTPUT_ERROR_SPAN_S = 30.0
# Models whose output direction error (or, for the gyro, rate error) the offset's 1-sigma
# describes completely.
DIRECTION_BY_OFFSET_MODELS = ('offset', 'sphere', 'circle')

# Seconds of the walk the one-off calibration learns in (evaluate's default).
DEFAULT_ONE_OFF_S = 60.0


def one_off_seconds(duration_s):
    """
    Return the one-off calibration's session for a walk cut to ``duration_s`` (0: whole).

    The walk's first minute; a walk cut short keeps a third of it for one (60 s of a 30 s
    walk froze nothing: its one-off was the continuous calibration under another name).
    """
    if not duration_s:
        return DEFAULT_ONE_OFF_S
    return min(DEFAULT_ONE_OFF_S, float(duration_s) / 3.0)


def add_arguments(parser):
    """Add the demo's options."""
    parser.add_argument('--scenario', default='hip_walk_loop',
                        help='simulated scenario (default: hip_walk_loop, ~180 m indoor loop)')
    parser.add_argument('--seed', type=int, default=1, help='seed of the walk and the board')
    parser.add_argument('--speed', type=float, default=2.0,
                        help='simulated seconds per wall second (default 2: at 4 a busy '
                             '2-core machine drops a fifth of the calibrated messages)')
    parser.add_argument('--duration', type=float, default=0.0,
                        help='cut the scenario to this many seconds (0 = whole scenario)')
    parser.add_argument('--output-dir', default='demo_output',
                        help='where the bag, calibration file, report and plots go')
    parser.add_argument('--dead-reckoning-params', metavar='DR.yaml',
                        help='dead_reckoning_node parameter file for the live node and the '
                             'offline variants (default: config/dead_reckoning.yaml for both)')
    parser.add_argument('--skip-variants', action='store_true',
                        help='skip the offline three-variant position-error table')


def run(args):
    """Run the live pipeline, then the report; return 0 on success."""
    output = Path(args.output_dir).resolve()
    if args.speed <= 0.0 or not math.isfinite(args.speed):
        print('demo: --speed must be a positive number', file=sys.stderr)
        return 2
    from calib3d_ros.commands.evaluate import (
        checked_dead_reckoning_params, default_dead_reckoning_params_path)

    dead_reckoning_file = args.dead_reckoning_params or default_dead_reckoning_params_path()
    # Checked before the live run: a misspelt name must not cost the walk.
    dead_reckoning_params, code = checked_dead_reckoning_params('demo', dead_reckoning_file)
    if code:
        return code
    try:
        output.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        # (--output-dir naming a file gave a FileExistsError traceback.)
        print(f'demo: --output-dir {output}: cannot create it: {error.strerror or error}',
              file=sys.stderr)
        return 1
    bag_path = output / 'recorded'
    if bag_path.exists():
        shutil.rmtree(bag_path)
    calibration_file = output / 'calibration.yaml'
    if calibration_file.exists():
        calibration_file.unlink()
    environment = _isolated_environment()
    print(f'calib3d_ros demo: {args.scenario} (seed {args.seed}) at {args.speed:g}x real time, '
          f'ROS_DOMAIN_ID={environment["ROS_DOMAIN_ID"]}, output in {output}', flush=True)
    try:
        live = _run_live_pipeline(args, output, bag_path, calibration_file, environment,
                                  dead_reckoning_file)
    except DemoError as error:
        print(f'demo: {error}', file=sys.stderr)
        return 1
    report_lines = _report(args, bag_path, calibration_file, output, live,
                           dead_reckoning_params)
    report_path = output / 'report.md'
    report_path.write_text('\n'.join(report_lines) + '\n')
    print(f'\nreport written to {report_path}')
    return 0


class DemoError(RuntimeError):
    """A part of the live pipeline failed; the message says which and why."""


def _isolated_environment():
    environment = dict(os.environ)
    environment.setdefault('ROS_DOMAIN_ID', str(random.randint(110, 160)))
    environment.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    environment['PYTHONUNBUFFERED'] = '1'
    os.environ.update({k: environment[k] for k in ('ROS_DOMAIN_ID',
                                                   'ROS_AUTOMATIC_DISCOVERY_RANGE')})
    return environment


def _node_command(module, parameters, params_files=()):
    command = [sys.executable, '-m', f'calib3d_ros.ros.{module}', '--ros-args']
    for params_file in params_files:
        command += ['--params-file', str(params_file)]
    for name, value in parameters.items():
        command += ['-p', f'{name}:={_parameter_text(value)}']
    return command


def _parameter_text(value):
    if isinstance(value, bool):
        return 'true' if value else 'false'
    return str(value)


def _run_live_pipeline(args, output, bag_path, calibration_file, environment,
                       dead_reckoning_file):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from calib3d_ros.commands.evaluate import dead_reckoning_param_files
    from calib3d_ros.ros.bag_recorder_node import BagRecorderNode
    from calib3d_ros.ros.dead_reckoning_processor import DIAGNOSTIC_NAME
    from calib3d_ros.ros.demo_monitor_node import DemoMonitorNode

    port = output / 'board_port'
    logs = output / 'logs'
    logs.mkdir(exist_ok=True)
    simulator = {'scenario': args.scenario, 'seed': args.seed, 'mode': 'pty',
                 'port': str(port), 'speed': float(args.speed), 'publish_clock': True,
                 'exit_at_end': True, 'duration_s': float(args.duration),
                 # /clock is discovered over DDS a second or two after the board's bytes
                 # flow through the pty: without the lead the driver stamped the first
                 # 10 simulated seconds (the stand and the gesture) 0.
                 'clock_lead_s': 3.0}
    sim_time = {'use_sim_time': True}
    commands = {
        'sim_board': _node_command('sim_board_node', simulator),
        # The driver is up before the board appears and polls for it quickly, so the walk's
        # first seconds (the wearer standing still) are not lost to the start-up.
        'inemo_driver': _node_command('inemo_driver_node', dict(
            sim_time, port=str(port), **{'reopen.max_backoff_s': 0.1})),
        'calibration_node': _node_command('calibration_node', dict(
            sim_time, calibration_file=str(calibration_file))),
        # The file the offline variants use too, so live and offline differ only in timing.
        'dead_reckoning_node': _node_command('dead_reckoning_node', sim_time,
                                             dead_reckoning_param_files(dead_reckoning_file)),
    }
    rclpy.init(args=['--ros-args', '-p', 'use_sim_time:=true'])
    recorder = BagRecorderNode(bag_path, RECORDED_TOPICS, latched_topics=LATCHED_TOPICS)
    monitor = DemoMonitorNode()
    executor = SingleThreadedExecutor()
    executor.add_node(recorder)
    executor.add_node(monitor)
    processes = {}
    try:
        for name in ('calibration_node', 'dead_reckoning_node', 'inemo_driver'):
            processes[name] = _start(name, commands[name], logs, environment)
        # The board starts streaming when the simulator starts: wait until the driver and
        # the calibration node are up (their topics are in the graph), however slow the
        # first start of a fresh environment is.
        _wait_for_graph(executor, recorder, processes, logs, timeout_s=120.0)
        processes['sim_board'] = _start('sim_board', commands['sim_board'], logs, environment)
        _wait_for_path(port, processes['sim_board'], logs, timeout_s=60.0)
        started = time.monotonic()
        last_print = 0.0
        while processes['sim_board'].poll() is None:
            executor.spin_once(timeout_sec=0.05)
            for name, process in processes.items():
                if name != 'sim_board' and process.poll() is not None:
                    raise DemoError(f'{name} exited with {process.returncode}; see '
                                    f'{logs / (name + ".log")}:\n{_tail(logs, name)}')
            if time.monotonic() - last_print > 2.0:
                last_print = time.monotonic()
                print(monitor.progress_line(time.monotonic() - started, recorder.counts),
                      flush=True)
        if processes['sim_board'].returncode != 0:
            raise DemoError(f'sim_board exited with {processes["sim_board"].returncode}:\n'
                            f'{_tail(logs, "sim_board")}')
        drain_until = time.monotonic() + 3.0
        while time.monotonic() < drain_until:
            executor.spin_once(timeout_sec=0.05)
        print(monitor.progress_line(time.monotonic() - started, recorder.counts), flush=True)
    finally:
        for name, process in processes.items():
            _stop(name, process)
        recorder.close()
        executor.shutdown()
        recorder.destroy_node()
        monitor.destroy_node()
        rclpy.try_shutdown()
    if recorder.counts.get('/imu/data_raw', 0) == 0:
        raise DemoError('no imu/data_raw was recorded: the driver never published; see '
                        f'{logs}')
    return {'counts': dict(recorder.counts), 'wall_s': time.monotonic() - started,
            'last_status': monitor.last_status_lines(),
            'dead_reckoning_values': monitor.last_values(DIAGNOSTIC_NAME)}


def _start(name, command, logs, environment):
    log = open(logs / f'{name}.log', 'w')
    return subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, env=environment,
                            start_new_session=True)


def _stop(name, process):
    if process.poll() is not None:
        return
    process.send_signal(signal.SIGINT)
    try:
        process.wait(timeout=15.0)
    except subprocess.TimeoutExpired:
        print(f'demo: {name} did not stop on SIGINT, killing it', file=sys.stderr)
        process.kill()
        process.wait()


def _wait_for_graph(executor, node, processes, logs, timeout_s):
    deadline = time.monotonic() + timeout_s
    while not (node.count_publishers('/imu/data_raw') > 0
               and node.count_subscribers('/imu/data_raw') > 1
               and node.count_subscribers('/imu/data_calibrated') > 1):
        for name, process in processes.items():
            if process.poll() is not None:
                raise DemoError(f'{name} exited with {process.returncode} at start:\n'
                                f'{_tail(logs, name)}')
        if time.monotonic() > deadline:
            raise DemoError(f'the nodes did not come up within {timeout_s:.0f} s; see {logs}')
        executor.spin_once(timeout_sec=0.1)


def _wait_for_path(path, process, logs, timeout_s):
    deadline = time.monotonic() + timeout_s
    while not os.path.exists(path):
        if process.poll() is not None:
            raise DemoError(f'sim_board exited with {process.returncode} before serving '
                            f'{path}:\n{_tail(logs, "sim_board")}')
        if time.monotonic() > deadline:
            raise DemoError(f'sim_board did not create {path} within {timeout_s:.0f} s')
        time.sleep(0.1)


def _tail(logs, name, lines=15):
    try:
        return '\n'.join((logs / f'{name}.log').read_text().splitlines()[-lines:])
    except OSError:
        return '(no log)'


def _report(args, bag_path, calibration_file, output, live, dead_reckoning_params):
    lines = [f'# calib3d_ros demo: {args.scenario}, seed {args.seed}', '']
    counts = live['counts']
    lines.append(f'Live run: {live["wall_s"]:.0f} s wall; messages recorded: '
                 + ', '.join(f'{topic} {count}' for topic, count in sorted(counts.items())))
    lines += ['', "## Calibration found by calibration_node vs the simulator's truth", '']
    truth, odom, truth_odom, recent_raw = read_recording(bag_path)
    try:
        found = load_calibration(calibration_file)
    except CalibrationFileError as error:
        found = {}
        lines.append(f'(no saved calibration: {error})')
    lines += _calibration_table(found, truth, recent_raw)
    lines += ['', 'Last diagnostics:'] + [f'- {line}' for line in live['last_status']]
    lines += ['', '## Dead reckoning of the live pipeline (continuous calibration)', '']
    if len(odom[0]) > 1 and len(truth_odom[0]) > 1:
        metrics = evaluate_trajectory(np.array(odom[0]), np.array(odom[1]),
                                      np.array(truth_odom[0]), np.array(truth_odom[1]))
        lines.append(f'distance {metrics.distance_m:.1f} m, final error '
                     f'{metrics.final_error_m:.2f} m = {metrics.final_error_percent:.2f} % of '
                     f'distance, ATE {metrics.ate_m:.2f} m')
    else:
        lines.append('(no odometry recorded)')
    lines.append(_dead_reckoning_input_line(live.get('dead_reckoning_values', {}),
                                            counts.get('/imu/data_calibrated', 0)))
    if not args.skip_variants:
        from calib3d_ros.commands.evaluate import evaluate_bag
        from calib3d_ros.navigation.evaluation import EvaluationError

        lines += ['', "## Position error: raw / one-off / continuous (the paper's test)", '']
        print('\nreplaying the recording for the three variants ...', flush=True)
        one_off_s = one_off_seconds(args.duration)
        try:
            report = evaluate_bag(bag_path, plots_dir=output / 'plots',
                                  dead_reckoning_params=dead_reckoning_params, jobs=None,
                                  one_off_duration_s=one_off_s)
            lines += ['```', report.format_table(), '```', '',
                      f'- one-off: what the node learned in the first {one_off_s:g} s, '
                      'frozen for the whole walk; continuous starts from it and adapts']
            lines += [f'- plot: {path}' for path in report.plots]
            lines += [f'- warning: {warning}' for warning in report.warnings]
        except (EvaluationError, BagError) as error:
            lines.append(f'(evaluation failed: {error})')
    print('\n'.join(lines))
    return lines


def _dead_reckoning_input_line(values, calibrated_recorded):
    if 'imu_in' not in values:
        return 'dead-reckoning input: no status from dead_reckoning_node'
    taken = int(values['imu_in'])
    return (f'dead-reckoning input: {taken} calibrated IMU messages taken of '
            f'{calibrated_recorded} recorded ({calibrated_recorded - taken} not received); '
            f'{values.get("imu_gaps", "?")} gaps in their stamps, the longest '
            f'{values.get("imu_longest_gap_s", "?")} s')


def read_recording(bag_path):
    """
    Return the truth, the odometry and its truth, and the raw samples of the last part.

    Of a demo's recorded bag, or a simulated one (no odometry); bench_levelling_tilt reads
    its walks with it.
    """
    truth = {}
    odom = ([], [])
    truth_odom = ([], [])
    raw = {'accel': [], 'gyro': [], 'mag': []}
    topics = ['/ground_truth/calibration', '/odom', '/ground_truth/odom', '/imu/data_raw',
              '/imu/mag']
    for item in read_bag(bag_path, topics=topics):
        msg = item.msg
        if item.topic == '/ground_truth/calibration':
            truth = truth or _parse_truth(msg.data)
            continue
        t = stamp_to_seconds(msg.header.stamp)
        if item.topic == '/imu/data_raw':
            for sensor, vector in (('accel', msg.linear_acceleration),
                                   ('gyro', msg.angular_velocity)):
                raw[sensor].append((t, vector.x, vector.y, vector.z))
            continue
        if item.topic == '/imu/mag':
            field = msg.magnetic_field
            raw['mag'].append((t, field.x, field.y, field.z))
            continue
        target = odom if item.topic == '/odom' else truth_odom
        position = msg.pose.pose.position
        target[0].append(t)
        target[1].append((position.x, position.y, position.z))
    recent = {}
    for sensor, rows in raw.items():
        if rows:
            rows = np.array(rows)
            recent[sensor] = rows[rows[:, 0] >= rows[-1, 0] - OUTPUT_ERROR_SPAN_S, 1:]
    return truth, odom, truth_odom, recent


def _parse_truth(text):
    import yaml
    try:
        data = yaml.safe_load(text) or {}
        return {sensor: CalibrationEstimate.from_dict(block) for sensor, block in data.items()
                if isinstance(block, dict) and 'offset' in block}
    except (yaml.YAMLError, ValueError):
        return {}


def _calibration_table(found, truth, recent_raw=None):
    """
    Return the markdown table of the calibration found against the simulator's truth.

    ``recent_raw`` ({sensor: raw samples (N, dim) of the walk's last part}) adds the error
    of the calibrated output on them, beside the 1-sigma the found offset predicts for it.
    """
    # The simulated offsets follow the board's temperature: the found one, learnt to the
    # end, is compared with the truth at the end of the walk (the simulator's offset_end).
    header = ('| sensor | model | offset found | offset true (at the end) | offset error | '
              f'1-sigma | scale error RMS | output error, last {OUTPUT_ERROR_SPAN_S:.0f} s '
              '(RMS) | its 1-sigma |')
    lines = [header, '|' + '---|' * 9]
    for sensor in ('accel', 'gyro', 'mag'):
        estimate = found.get(sensor)
        true = truth.get(sensor)
        if estimate is None or true is None:
            lines.append(f'| {sensor} | {"-" if estimate is None else estimate.model} | '
                         + ' | '.join(['-'] * 7) + ' |')
            continue
        factor, unit = SENSOR_UNITS[sensor]
        dim = min(estimate.dim, true.dim)
        true_offset = np.asarray(true.extra.get('offset_end', true.offset), dtype=float)
        error = np.linalg.norm(estimate.offset[:dim] - true_offset[:dim]) * factor
        sigma = np.linalg.norm(np.where(np.isfinite(estimate.offset_stddev[:dim]),
                                        estimate.offset_stddev[:dim], np.nan)) * factor
        output = _output_error(sensor, estimate, true, (recent_raw or {}).get(sensor))
        lines.append(
            f'| {sensor} | {estimate.model} | {_vector(estimate.offset[:dim] * factor)} | '
            f'{_vector(true_offset[:dim] * factor)} | {error:.3g} {unit} | {sigma:.2g} {unit} '
            f'| {100.0 * _scale_error(estimate, true):.2f} % | {output[0]} | {output[1]} |')
    if recent_raw:
        lines += ['', 'Output error: the calibrated vectors of the same raw samples, found '
                  'against true (the misalignment, which no field fit sees, left out); '
                  'accelerometer and magnetometer by their direction (a levelled '
                  "accelerometer's offset also takes in the scale along up, which leaves "
                  'the direction right), the gyro by its rate against the true body rate '
                  '(scale, couplings and misalignment included). Its 1-sigma is what the '
                  "found offset's 1-sigma gives for it, where that describes it: for an "
                  'offset or a sphere, not where a fitted matrix has a part (its '
                  'uncertainty is not kept with the calibration); for the gyro, what its '
                  'published rate covariance gives (bias, and the scale and couplings '
                  'times the rate).']
    return lines


def _output_error(sensor, estimate, true, raw):
    """
    Return ``(error, 1-sigma)`` cells: the RMS error of the calibrated ``raw`` (N, dim).

    Accel and mag are judged by direction (deg) in the frame a field fit can see (the
    truth's symmetric factor, at the end temperature), with the 1-sigma the found offset's
    covariance gives across the vector; the gyro by rate (deg/s), see _rate_error_cells.
    """
    dim = min(estimate.dim, true.dim)
    if raw is None or not len(raw):
        return '-', '-'
    raw = np.asarray(raw, dtype=float)[:, :dim]
    raw = raw[np.isfinite(raw).all(axis=1)]
    stddev = np.asarray(estimate.offset_stddev[:dim], dtype=float)
    if not len(raw) or not np.isfinite(stddev).all():
        return '-', '-'
    extra = true.extra
    warming = float(extra.get('scale_per_kelvin', 0.0)) * (
        float(extra.get('temperature_c_end', extra.get('reference_temperature_c', 0.0)))
        - float(extra.get('reference_temperature_c', 0.0)))
    # The raw samples less the true offset, in the true scale at the end temperature.
    true_raw = (raw - np.asarray(extra.get('offset_end', true.offset), dtype=float)[:dim]) / (
        1.0 + warming)
    matrix = estimate.matrix[:dim, :dim]
    calibrated = (raw - estimate.offset[:dim]) @ matrix.T
    offset_covariance = matrix @ np.diag(stddev ** 2) @ matrix.T
    if sensor == 'gyro':
        return _rate_error_cells(estimate, true, true_raw, calibrated, offset_covariance)
    symmetric = np.asarray(extra.get('symmetric_matrix', true.matrix), dtype=float)[:dim, :dim]
    return _direction_error_cells(estimate, true_raw @ symmetric.T, calibrated,
                                  offset_covariance)


def _rate_error_cells(estimate, true, true_raw, calibrated, offset_covariance):
    # Against the true body rate, misalignment included: the published rate covariance
    # covers the scale and couplings (gyro.scale_sigma, coupling_sigma), so its 1-sigma is
    # given, with the defaults of those two.
    factor, unit = SENSOR_UNITS['gyro']
    expected = true_raw @ np.asarray(true.matrix, dtype=float).T
    error = np.sqrt(np.mean(np.sum((calibrated - expected) ** 2, axis=1))) * factor
    predicted = math.sqrt(np.mean(_rate_variance(estimate, calibrated)
                                  + np.trace(offset_covariance))) * factor
    return f'{error:.2g} {unit}', f'{predicted:.2g} {unit}'


def _direction_error_cells(estimate, expected, calibrated, offset_covariance):
    norms = np.linalg.norm(calibrated, axis=1)
    keep = (norms > 0.0) & (np.linalg.norm(expected, axis=1) > 0.0)
    calibrated, expected, norms = calibrated[keep], expected[keep], norms[keep]
    if not len(norms):
        return '-', '-'
    cosine = np.sum(calibrated * expected, axis=1) / (norms * np.linalg.norm(expected, axis=1))
    error = math.degrees(math.sqrt(np.mean(np.arccos(np.clip(cosine, -1.0, 1.0)) ** 2)))
    # Only an offset (or a sphere, whose scale leaves directions alone) is described by the
    # offset's 1-sigma; a fitted matrix's own uncertainty is not kept with the calibration.
    if estimate.model not in DIRECTION_BY_OFFSET_MODELS:
        return f'{error:.2g} deg', '-'
    units = calibrated / norms[:, None]
    # The offset's variance across each calibrated vector: its trace less the part along it.
    across = (np.trace(offset_covariance)
              - np.einsum('ni,ij,nj->n', units, offset_covariance, units)) / norms ** 2
    predicted = math.degrees(math.sqrt(np.mean(np.clip(across, 0.0, None))))
    return f'{error:.2g} deg', f'{predicted:.2g} deg'


def _rate_variance(estimate, rates):
    """Return the scale and coupling variance (N,) the node publishes for calibrated rates."""
    from calib3d_ros.estimation.calibrator_config import CalibratorConfig
    from calib3d_ros.estimation.gyro_calibration import GyroCalibrator
    calibrator = GyroCalibrator(CalibratorConfig.default('gyro'))
    if estimate.accepted and estimate.model == 'gyro' and estimate.dim == 3:
        calibrator.load(estimate)
    *scale, coupling = calibrator.rate_error_variances()
    squares = rates * rates
    # Summed over the axes, c^2 (|w|^2 - w_i^2) is 2 c^2 |w|^2.
    return squares @ np.array(scale) + 2.0 * coupling * squares.sum(axis=1)


def _scale_error(estimate, true):
    """
    Return the RMS relative length error of calibrated vectors over all directions.

    For each unit direction u the raw vector that the truth maps to u is calibrated with the
    found calibration; the length of the result should be 1. A rotation between the two
    (which a symmetric matrix cannot represent) does not count, scale and shear do.
    """
    dim = min(estimate.dim, true.dim)
    directions = np.random.default_rng(0).normal(size=(500, dim))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    raw_minus_offset = np.linalg.solve(true.matrix[:dim, :dim], directions.T).T
    lengths = np.linalg.norm(raw_minus_offset @ estimate.matrix[:dim, :dim].T, axis=1)
    return float(np.sqrt(np.mean((lengths - 1.0) ** 2)))


def _vector(values):
    return '(' + ', '.join(f'{v:.3g}' for v in values) + ')'
