"""
``evaluate``: the paper's position-error test on a bag, for raw, one-off and continuous.

Each variant replays the bag through the calibration node's code and the dead-reckoning
node's code (``replay_bag``) and compares the odometry with ``/ground_truth/odom``, or, with
``--closed-loop``, with the start point of a walk that returned to it. Prints the table with
the paper's figures beside it and writes PNG plots.
"""
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field as dataclass_field
import json
import math
import multiprocessing
import os
from pathlib import Path
import sys

from calib3d_ros.commands import count_at_least, overwrites_input, seconds
from calib3d_ros.estimation.calibration_model import CalibrationEstimate
from calib3d_ros.navigation.dead_reckoning import MODES
from calib3d_ros.navigation.evaluation import (
    closed_loop_error, error_against_distance, evaluate_trajectory, EvaluationError)
from calib3d_ros.ros.bag_replay import (
    DEAD_RECKONING_WARNING, namespace_prefix, replay_bag, ReplayError, UnknownParameterError)
from calib3d_ros.ros.cdr_messages import DeterministicBagWriter
from calib3d_ros.ros.conversions import (
    make_imu, make_magnetic_field, seconds_to_stamp, stamp_to_seconds)
from calib3d_ros.storage.bags import BagError, list_topics, read_bag
import numpy as np
import yaml

NAME = 'evaluate'
HELP = ('position-error test of a bag (ground truth or closed loop) for raw, one-off and '
        'continuous calibration')
VARIANTS = ('raw', 'one-off', 'continuous', 'cold-start')
# With a simulated bag's ground-truth calibration: the same dead reckoning on perfectly
# calibrated input, the floor that no calibration can go below.
TRUTH_VARIANT = 'true calibration'
PAPER_FIGURES = {'raw': '10 %', 'one-off': '3 %', 'continuous': '1.5-2 %', 'cold-start': '-',
                 TRUTH_VARIANT: 'floor'}
TRUTH_ODOM_TOPIC = '/ground_truth/odom'
TRUTH_CALIBRATION_TOPIC = '/ground_truth/calibration'
# Units the calibrator's diagnostics may show offsets in, to compare them with SI truth.
DISPLAY_UNITS = {'T': 1.0, 'tesla': 1.0, 'uT': 1e-6, 'µT': 1e-6, 'G': 1e-4, 'gauss': 1e-4,
                 'mG': 1e-7, 'm/s^2': 1.0, 'm/s2': 1.0, 'g': 9.80665, 'rad/s': 1.0,
                 'deg/s': math.pi / 180.0, 'dps': math.pi / 180.0}


@dataclass
class VariantResult:
    """One variant: its trajectory, metrics and the calibration it ended with."""

    variant: str
    t: np.ndarray
    positions: np.ndarray
    headings: np.ndarray
    metrics: object
    estimates: dict = dataclass_field(default_factory=dict)
    calibration_history: dict = dataclass_field(default_factory=dict)


@dataclass
class EvaluationReport:
    """The three variants of one bag, the ground truth used and the plots written."""

    bag: str
    mode: str
    closed_loop: bool
    variants: dict
    true_calibration: dict = dataclass_field(default_factory=dict)
    truth_t: np.ndarray = None
    truth_positions: np.ndarray = None
    plots: list = dataclass_field(default_factory=list)
    # What the replay found odd in the bag (a raw topic of another type, no messages).
    warnings: list = dataclass_field(default_factory=list)

    def format_table(self):
        """Return the paper-style table as text."""
        reference = 'closed loop' if self.closed_loop else 'ground truth'
        # As wide as the longest name ('true calibration' pushed its row's columns right).
        width = max([12] + [len(name) + 1 for name in self.variants])
        lines = [f'Position error, {self.mode.upper()}, {Path(self.bag).name} ({reference})',
                 f'{"variant":<{width}}{"distance m":>11}{"final m":>9}{"% dist":>8}'
                 f'{"ATE m":>8}{"heading RMSE deg":>18}{"walked":>8}{"paper":>10}']
        for name in self.variants:
            m = self.variants[name].metrics
            lines.append(f'{name:<{width}}{m.distance_m:>11.1f}{m.final_error_m:>9.2f}'
                         f'{_fmt(m.final_error_percent):>8}{_fmt(m.ate_m):>8}'
                         f'{_fmt(m.heading_rmse_deg):>18}{_fmt(m.heading_rmse_walked_deg):>8}'
                         f'{PAPER_FIGURES[name]:>10}')
        lines.append('paper: % of distance travelled on its walks; ATE without rotation '
                     'alignment (the odom frame is ENU from the start point).')
        if not self.closed_loop:
            lines.append('heading RMSE: over the whole recording, standing included; walked: '
                         'weighted by the distance walked meanwhile (what costs position).')
        return '\n'.join(lines)

    def to_dict(self):
        """Return the report as JSON-ready plain data."""
        return {
            'bag': self.bag, 'mode': self.mode, 'closed_loop': self.closed_loop,
            'variants': {name: {'metrics': v.metrics.to_dict(),
                                'estimates': {s: e.to_dict() for s, e in v.estimates.items()}}
                         for name, v in self.variants.items()},
            'true_calibration': {s: e.to_dict() for s, e in self.true_calibration.items()},
            'plots': [str(p) for p in self.plots],
            'warnings': list(self.warnings),
        }


def read_ground_truth(bag_path, namespace=None):
    """
    Return ``(t, positions (N,3), headings (N,), {sensor: CalibrationEstimate})`` of a bag.

    ``namespace`` ('/wrist'): that board's ``/wrist/ground_truth/...`` topics when the bag
    has them, else the root's (one walker, several boards).
    """
    odom_topic, calibration_topic = _truth_topics(bag_path, namespace)
    t, positions, headings, calibration = [], [], [], {}
    for item in read_bag(bag_path, topics=[odom_topic, calibration_topic]):
        if item.topic == odom_topic:
            pose = item.msg.pose.pose
            t.append(stamp_to_seconds(item.msg.header.stamp))
            positions.append((pose.position.x, pose.position.y, pose.position.z))
            q = pose.orientation
            headings.append(_yaw_of_x_axis(q.x, q.y, q.z, q.w))
        elif not calibration:
            calibration = _parse_calibration(item.msg.data)
    return np.array(t), np.array(positions).reshape(-1, 3), np.array(headings), calibration


def _truth_topics(bag_path, namespace):
    """Return the (odometry, calibration) truth topics of the board in ``namespace``."""
    prefix = namespace_prefix(namespace or '').rstrip('/')
    if not prefix:
        return TRUTH_ODOM_TOPIC, TRUTH_CALIBRATION_TOPIC
    names = set(list_topics(bag_path))
    return tuple(prefix + topic if prefix + topic in names else topic
                 for topic in (TRUTH_ODOM_TOPIC, TRUTH_CALIBRATION_TOPIC))


def evaluate_bag(bag_path, mode=None, plots_dir=None, one_off_duration_s=60.0,
                 closed_loop=False, dead_reckoning_params=None, calibration_params=None,
                 with_truth=False, jobs=1, namespace=None):
    """
    Run the variants on ``bag_path`` and return an EvaluationReport.

    raw: no calibration. one-off: the calibration the node learned in the first
    ``one_off_duration_s`` (the calibration session), frozen, applied to the whole walk.
    continuous: starts from that same calibration (the file the node saved) and keeps
    adapting. cold-start: continuous from nothing, learning while it walks. ``with_truth``
    adds the 'true calibration' row when the bag carries ``/ground_truth/calibration``.

    ``dead_reckoning_params`` are dead_reckoning_node parameters (None = the package's
    config/dead_reckoning.yaml, e.g. its declination); ``mode`` ('pdr' or 'zupt') overrides
    theirs, and None takes theirs ('pdr' when they set none);
    ``calibration_params`` the calibration node's. The variants replay in ``jobs``
    processes at once (None: one per CPU this process may use; 1: one after the other, in
    this process); each replay is deterministic, so the report is the same either way.
    A pool's workers import the caller's ``__main__`` (multiprocessing's forkserver), so a
    script that passes ``jobs`` other than 1 needs an ``if __name__ == '__main__':`` guard.
    ``namespace`` ('/wrist') evaluates that board of a bag of several (replay_bag's).
    Raise EvaluationError when the bag has no ground truth (and ``closed_loop`` is False)
    or gives no odometry.
    """
    if dead_reckoning_params is None:
        dead_reckoning_params = default_dead_reckoning_params()
    params = dict(dead_reckoning_params)
    if mode is None:
        # A placement file's mode (config/placement_foot.yaml: zupt) was overridden by the
        # option's default 'pdr' without a word.
        mode = params.get('mode', 'pdr')
    if mode not in MODES:
        raise EvaluationError(f'mode must be one of {MODES}, not {mode!r}')
    params['mode'] = mode
    truth_t, truth_positions, truth_headings, true_calibration = read_ground_truth(
        bag_path, namespace)
    if not closed_loop and truth_t.size < 2:
        # (One pose is no trajectory: 'no ground truth' would send the user looking for a
        # topic that is there.)
        odom_topic = _truth_topics(bag_path, namespace)[0]
        found = (f'only {truth_t.size} message on {odom_topic} (a trajectory needs 2)'
                 if truth_t.size else f'no {odom_topic}')
        raise EvaluationError(f'{bag_path}: {found}; use --closed-loop for a walk that '
                              'returns to its start')
    runs = {'raw': {'variant': 'raw'}, 'cold-start': {'variant': 'continuous'}}
    if with_truth and true_calibration:
        runs[TRUTH_VARIANT] = {'variant': 'one-off', 'one_off_duration_s': 0.0,
                               'initial_calibration': true_calibration}
    with _VariantRunner(bag_path, calibration_params, params, jobs, namespace) as runner:
        # These need no calibration session: they replay while it runs.
        pending = {variant: runner.submit(variant, run) for variant, run in runs.items()}
        # The calibration session: what the node learns in the first one_off_duration_s. A
        # one-off calibration is made like that once and then applied frozen to the walk; a
        # continuous calibrator starts from it (the file it saved last time) and keeps
        # adapting.
        session = replay_bag(bag_path, params=calibration_params, variant='one-off',
                             one_off_duration_s=one_off_duration_s, keep_messages=False,
                             namespace=namespace)
        if session.error:
            # Dead reckoning across missing messages is no measure of the calibration.
            raise EvaluationError(f'{session.error}: no position error of a walk with '
                                  'messages missing')
        prior = {sensor: estimate for sensor, estimate in session.estimates.items()
                 if estimate.accepted and estimate.model != 'identity'}
        for variant, run in (('one-off', {'variant': 'one-off', 'one_off_duration_s': 0.0,
                                          'initial_calibration': prior}),
                             ('continuous', {'variant': 'continuous',
                                             'initial_calibration': prior})):
            pending[variant] = runner.submit(variant, run)
        outcomes = {variant: runner.result(variant)
                    for variant in (*VARIANTS, TRUTH_VARIANT) if variant in pending}
    variants = {}
    dead_reckoning_warnings = []
    for variant, (track, estimates, history, warnings) in outcomes.items():
        # (The same stamps in every variant: each warning once.)
        dead_reckoning_warnings += [w for w in warnings if w not in dead_reckoning_warnings]
        if not len(track):
            raise EvaluationError(f'{bag_path}: the {variant} replay gave no odometry')
        t, positions = track[:, 0], track[:, 1:4]
        headings = np.array([_yaw_of_x_axis(*q) for q in track[:, 4:8].tolist()])
        if closed_loop:
            metrics = closed_loop_error(positions, horizontal=(mode == 'pdr'))
        else:
            metrics = evaluate_trajectory(t, positions, truth_t, truth_positions,
                                          headings, truth_headings)
        variants[variant] = VariantResult(
            variant=variant, t=t, positions=positions, headings=headings, metrics=metrics,
            estimates=estimates, calibration_history=history)
    report = EvaluationReport(bag=str(bag_path), mode=mode, closed_loop=closed_loop,
                              variants=variants, true_calibration=true_calibration,
                              truth_t=truth_t if truth_t.size else None,
                              truth_positions=truth_positions if truth_t.size else None,
                              warnings=list(session.warnings) + dead_reckoning_warnings)
    if with_truth and not true_calibration:
        # (Dropped without a word: the table simply lacked the row asked for.)
        report.warnings.append(f'--with-truth: {bag_path} has no ground-truth calibration '
                               '(/ground_truth/calibration, which simulated bags carry): no '
                               f'{TRUTH_VARIANT} row')
    if plots_dir is not None:
        report.plots = write_plots(report, plots_dir)
    return report


def replay_variant(bag_path, calibration_params, dead_reckoning_params, namespace, run):
    """
    Replay one variant with dead reckoning; return ``(track, estimates, history, warnings)``.

    ``track`` is the (N, 8) array of ``ReplayResult.track``, ``history`` the calibration's
    offsets over time from its diagnostics (``_calibration_history``), ``warnings`` the
    replay's about the dead reckoning.
    """
    result = replay_bag(bag_path, params=calibration_params, dead_reckoning=True,
                        dead_reckoning_params=dead_reckoning_params, keep_messages=False,
                        keep_diagnostics=True, namespace=namespace, **run)
    return (np.array(result.track).reshape(-1, 8), dict(result.estimates),
            _calibration_history(result.diagnostics),
            [w for w in result.warnings if w.startswith(DEAD_RECKONING_WARNING)])


class _VariantRunner:
    """Run ``replay_variant`` calls in a process pool, or here when that is not possible."""

    def __init__(self, bag_path, calibration_params, dead_reckoning_params, jobs,
                 namespace=None):
        self._arguments = (str(bag_path), calibration_params, dead_reckoning_params,
                           namespace)
        if jobs is None:
            jobs = len(os.sched_getaffinity(0)) if hasattr(os, 'sched_getaffinity') \
                else (os.cpu_count() or 1)
        self._pool = None
        self._runs, self._futures, self._results = {}, {}, {}
        if jobs > 1:
            try:
                # forkserver, not fork: the caller may hold middleware threads (the demo).
                # The server imports the replay once; each worker forks from it ready.
                context = multiprocessing.get_context('forkserver')
                context.set_forkserver_preload([__name__])
                self._pool = ProcessPoolExecutor(max_workers=min(jobs, len(VARIANTS)),
                                                 mp_context=context)
            except (OSError, ValueError):
                self._pool = None

    def submit(self, variant, run):
        """Start the replay of ``variant`` (here and now without a pool)."""
        self._runs[variant] = run
        if self._pool is not None:
            try:
                self._futures[variant] = self._pool.submit(replay_variant, *self._arguments,
                                                           run)
                return
            except (BrokenProcessPool, OSError, RuntimeError):
                self._pool = None
        self._results[variant] = replay_variant(*self._arguments, run)

    def result(self, variant):
        """Return ``replay_variant``'s result for ``variant``; a lost worker's is redone here."""
        if variant not in self._results:
            try:
                self._results[variant] = self._futures[variant].result()
            except BrokenProcessPool:
                self._results[variant] = replay_variant(*self._arguments, self._runs[variant])
        return self._results[variant]

    def __enter__(self):
        return self

    def __exit__(self, *exc_info):
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=exc_info[0] is not None)
        return False


def trajectory_label(name, metrics):
    """Return a variant's legend entry: its name and final error ('-' when unknown)."""
    # (A walk of no distance labelled every variant 'nan %'.)
    return f'{name} ({_fmt(metrics.final_error_percent)} %)'


def write_plots(report, plots_dir):
    """Write trajectories.png, error_vs_distance.png and calibration.png; return the paths."""
    import matplotlib
    matplotlib.use('Agg')
    from matplotlib import pyplot

    plots_dir = Path(plots_dir)
    plots_dir.mkdir(parents=True, exist_ok=True)
    written = []
    colors = {'raw': 'tab:red', 'one-off': 'tab:orange', 'continuous': 'tab:green',
              'cold-start': 'tab:blue', TRUTH_VARIANT: 'tab:gray'}

    figure, axes = pyplot.subplots(figsize=(7, 6))
    if report.truth_positions is not None:
        truth = report.truth_positions - report.truth_positions[0]
        axes.plot(truth[:, 0], truth[:, 1], 'k-', linewidth=2, label='ground truth')
    for name, variant in report.variants.items():
        axes.plot(variant.positions[:, 0], variant.positions[:, 1], color=colors[name],
                  label=trajectory_label(name, variant.metrics))
    axes.plot([0.0], [0.0], 'ko', label='start')
    axes.set_xlabel('east (m)')
    axes.set_ylabel('north (m)')
    axes.set_aspect('equal', adjustable='datalim')
    axes.grid(True)
    axes.legend()
    axes.set_title(f'Dead reckoning ({report.mode}): {Path(report.bag).name}')
    written.append(_save(figure, plots_dir / 'trajectories.png', pyplot))

    if report.truth_positions is not None:
        figure, axes = pyplot.subplots(figsize=(7, 4))
        for name, variant in report.variants.items():
            distance, errors = error_against_distance(variant.t, variant.positions,
                                                      report.truth_t, report.truth_positions)
            axes.plot(distance, errors, color=colors[name], label=name)
        axes.set_xlabel('distance travelled (m)')
        axes.set_ylabel('position error (m)')
        axes.grid(True)
        axes.legend()
        written.append(_save(figure, plots_dir / 'error_vs_distance.png', pyplot))

    shown = [name for name in ('cold-start', 'continuous')
             if name in report.variants and report.variants[name].calibration_history]
    if shown:
        written.append(_plot_calibration(report, shown, plots_dir, pyplot))
    return written


def _plot_calibration(report, shown, plots_dir, pyplot):
    """
    Write calibration.png: each sensor's offset against the truth, with its 1-sigma.

    One column per variant in ``shown``: the cold start learns from nothing, the
    continuous variant starts from the one-off calibration. With a simulator's truth the
    lines are the offset's error per axis (the truth taken linearly in time between its
    values at the start and the end, which the temperature moves), on a symmetric log
    scale that shows the start's error and the converged one alike; without, the offsets.
    The shading is the published +-1-sigma about the line's zero (the truth) or about the
    offset.
    """
    # The demo report's units (its module imports this one only when it runs it).
    from calib3d_ros.commands.demo import SENSOR_UNITS
    sensors = sorted({sensor for name in shown
                      for sensor in report.variants[name].calibration_history})
    figure, grid = pyplot.subplots(len(sensors), len(shown),
                                   figsize=(5.2 * len(shown), 2.6 * len(sensors)),
                                   squeeze=False, sharex=True)
    with_truth = False
    for column, name in enumerate(shown):
        history = report.variants[name].calibration_history
        for row, sensor in enumerate(sensors):
            axes = grid[row, column]
            factor, unit = SENSOR_UNITS.get(sensor, (1.0, 'SI'))
            if sensor not in history:
                axes.set_visible(False)
                continue
            t, offsets, stddevs = history[sensor]
            truth = _true_offsets(report.true_calibration.get(sensor), t, offsets.shape[1])
            with_truth = with_truth or truth is not None
            shown_values = (offsets if truth is None else offsets - truth) * factor
            band = np.where(np.isfinite(stddevs), stddevs, np.nan) * factor
            elapsed = t - t[0]
            for k in range(offsets.shape[1]):
                line, = axes.plot(elapsed, shown_values[:, k], label='xyz'[k])
                centre = 0.0 if truth is not None else shown_values[:, k]
                axes.fill_between(elapsed, centre - band[:, k], centre + band[:, k],
                                  color=line.get_color(), alpha=0.15, linewidth=0.0)
            if truth is not None:
                settled = np.abs(band[len(band) // 2:])
                floor = np.nanmedian(settled) if np.isfinite(settled).any() else 0.0
                linthresh = floor if floor > 0.0 else 1e-3
                axes.set_yscale('symlog', linthresh=linthresh, linscale=2.0)
                axes.axhline(0.0, color='k', linewidth=0.8)
                # A decade next to the linear part would print over the 0 label.
                low, high = axes.get_ylim()
                zero = axes.transData.transform((0.0, 0.0))[1]
                axes.set_yticks([v for v in axes.get_yticks() if v == 0.0 or abs(
                    axes.transData.transform((0.0, v))[1] - zero) >= 14.0])
                axes.set_ylim(low, high)
            axes.set_ylabel(f'{sensor} ({unit})')
            axes.grid(True)
            if row == 0:
                axes.set_title(f'{name}' + (' (from nothing)' if name == 'cold-start'
                                            else ' (from the one-off calibration)'))
            if row == 0 and column == 0:
                axes.legend(fontsize='small', ncol=3)
    for axes in grid[-1]:
        axes.set_xlabel('time (s)')
    figure.suptitle('Calibration offsets: error against the simulator truth, shaded '
                    '+-1-sigma' if with_truth else
                    'Calibration offsets over time, shaded +-1-sigma')
    return _save(figure, plots_dir / 'calibration.png', pyplot)


def _true_offsets(truth, t, dim):
    """Return the true offset (N, dim) at ``t``, linear between start and end, or None."""
    if truth is None or truth.offset.size < dim:
        return None
    start = truth.offset[:dim]
    end = np.asarray(truth.extra.get('offset_end', start), dtype=float).reshape(-1)
    end = end[:dim] if end.size >= dim else start
    span = float(t[-1] - t[0])
    fraction = (t - t[0]) / span if span > 0.0 else np.zeros_like(t)
    return start + np.outer(fraction, end - start)


def write_recording_bag(recording, path):
    """
    Write a SimulatedRecording as a bag: raw topics, ground-truth odom and calibration.

    Topics: ``/imu/data_raw``, ``/imu/mag``, ``/ground_truth/odom`` (every IMU sample),
    ``/ground_truth/calibration`` (std_msgs/String, YAML, first). For tests and the bench.
    """
    from nav_msgs.msg import Odometry
    from std_msgs.msg import Header, String

    truth = recording.truth
    quaternions = truth.rotation.as_quat()
    start = truth.position[0]
    events = [(float(t), 0, k) for k, t in enumerate(recording.imu_t)]
    events += [(float(t), 1, k) for k, t in enumerate(recording.mag_t)]
    events.sort()
    offset_ns = 1_000_000_000
    with DeterministicBagWriter(path) as writer:
        calibration = {s: e.to_dict() for s, e in recording.true_calibration.items()}
        writer.write(TRUTH_CALIBRATION_TOPIC, String(data=yaml.safe_dump(calibration)),
                     offset_ns)
        for t, kind, k in events:
            stamp = seconds_to_stamp(t + 1.0)
            log_ns = offset_ns + int(round(t * 1e9))
            header = Header(stamp=stamp, frame_id='imu_link')
            if kind == 1:
                writer.write('/imu/mag', make_magnetic_field(header, recording.mag[k]), log_ns)
                continue
            writer.write('/imu/data_raw', make_imu(header, recording.accel[k],
                                                   recording.gyro[k]), log_ns)
            odom = Odometry()
            odom.header = Header(stamp=stamp, frame_id='odom')
            odom.child_frame_id = 'base_link'
            p = truth.position[k] - start
            odom.pose.pose.position.x, odom.pose.pose.position.y, odom.pose.pose.position.z = (
                float(p[0]), float(p[1]), float(p[2]))
            q = quaternions[k]
            (odom.pose.pose.orientation.x, odom.pose.pose.orientation.y,
             odom.pose.pose.orientation.z, odom.pose.pose.orientation.w) = (float(v) for v in q)
            writer.write(TRUTH_ODOM_TOPIC, odom, log_ns)


def add_arguments(parser):
    """Add the command's arguments."""
    parser.add_argument('bag', help='rosbag2 bag with /imu/data_raw, /imu/mag and '
                        '/ground_truth/odom (or a closed-loop walk)')
    parser.add_argument('--mode', choices=MODES, default=None,
                        help='pdr (hip, trunk, wrist) or zupt (foot-mounted); default: the '
                             'mode of the --params file, else pdr')
    parser.add_argument('--one-off-duration', type=seconds, default=60.0, metavar='S',
                        help='seconds of calibration before the one-off variant freezes')
    parser.add_argument('--closed-loop', action='store_true',
                        help='no ground truth: the walk ends where it started')
    parser.add_argument('--params', metavar='YAML',
                        help='dead_reckoning_node parameters file (/**: ros__parameters:); '
                        'default: the package config/dead_reckoning.yaml')
    parser.add_argument('--jobs', type=count_at_least(1), default=None, metavar='N',
                        help='variants replayed at once, each in its own process (default: '
                             'one per CPU; 1: one after the other)')
    parser.add_argument('--plots', metavar='DIR', help='write PNG plots into DIR')
    parser.add_argument('--json', metavar='OUT', help='write the report as JSON')
    parser.add_argument('--namespace', metavar='NS',
                        help='the board to evaluate in a bag of several (as replay '
                             '--namespace; its NS/ground_truth/odom when the bag has one)')
    parser.add_argument('--with-truth', action='store_true',
                        help="add a 'true calibration' row from the bag's "
                             '/ground_truth/calibration (simulated bags): the floor')


def run(args):
    """Run the evaluation; return the exit code."""
    params, code = checked_dead_reckoning_params('evaluate', args.params)
    if code:
        return code
    # Found out before the replays, not after them.
    inputs = [args.bag] + ([args.params] if args.params else [])
    for option, output in (('--json', args.json), ('--plots', args.plots)):
        for source in inputs if output else ():
            problem = overwrites_input(output, source)
            if problem:
                # --json naming the bag's metadata.yaml replaced it with the report.
                print(f'evaluate: {option}: {problem}', file=sys.stderr)
                return 1
    if args.json and not Path(args.json).resolve().parent.is_dir():
        print(f'evaluate: cannot write {args.json}: no such directory', file=sys.stderr)
        return 1
    if args.json and Path(args.json).is_dir():
        print(f'evaluate: --json {args.json} is a directory; name the file to write',
              file=sys.stderr)
        return 1
    if args.plots and Path(args.plots).exists() and not Path(args.plots).is_dir():
        print(f'evaluate: --plots {args.plots} is a file; name the directory to write the '
              'plots into', file=sys.stderr)
        return 1
    try:
        report = evaluate_bag(args.bag, mode=args.mode, plots_dir=args.plots,
                              one_off_duration_s=args.one_off_duration,
                              closed_loop=args.closed_loop, dead_reckoning_params=params,
                              with_truth=args.with_truth, jobs=args.jobs,
                              namespace=args.namespace)
    except (EvaluationError, ReplayError, BagError, OSError, ValueError) as error:
        print(f'evaluate: {error}', file=sys.stderr)
        return 1
    print(report.format_table())
    for warning in report.warnings:
        print(f'evaluate: warning: {warning}', file=sys.stderr)
    for path in report.plots:
        print(f'plot: {path}')
    if args.json:
        try:
            # Strict JSON: an unknown 1-sigma went out as Infinity, which parsers refuse.
            Path(args.json).write_text(json.dumps(_strict_json(report.to_dict()), indent=2,
                                                  allow_nan=False))
        except OSError as error:
            print(f'evaluate: cannot write {args.json}: {error}', file=sys.stderr)
            return 1
        print(f'report: {args.json}')
    return 0


def checked_dead_reckoning_params(command, path):
    """
    Return ``(parameters, 0)`` of a dead_reckoning_node file (None without ``path``).

    The file's settings lie over those of the package's config/dead_reckoning.yaml.

    On a file that cannot be used, print ``command: reason`` and return ``(None, code)``:
    2 for a misspelt name (a usage error), 1 otherwise.
    """
    if not path:
        return None, 0
    from calib3d_ros.ros.parameter_names import merged_parameters
    try:
        # Over the package's file, as the launch file layers a placement's: alone,
        # config/placement_foot.yaml lost the declination and every other setting.
        params = {}
        for each in dead_reckoning_param_files(path):
            params = merged_parameters(params, load_dead_reckoning_params(each))
        return params, 0
    except UnknownParameterError as error:
        reason, code = error, 2
    except (ReplayError, OSError, ValueError) as error:
        reason, code = error, 1
    print(f'{command}: {reason}', file=sys.stderr)
    return None, code


def dead_reckoning_param_files(path):
    """Return the files a dead_reckoning_node loads: the package's, then ``path`` over it."""
    default = default_dead_reckoning_params_path()
    files = [default] if default is not None else []
    if path and (default is None or not _same_file(default, path)):
        files.append(Path(path))
    return files


def _same_file(first, second):
    try:
        return os.path.samefile(first, second)
    except OSError:
        return False


def default_dead_reckoning_params_path():
    """Return the path of config/dead_reckoning.yaml (source tree or install), or None."""
    candidates = [Path(__file__).resolve().parents[2] / 'config' / 'dead_reckoning.yaml']
    try:
        from ament_index_python.packages import get_package_share_directory
        candidates.append(Path(get_package_share_directory('calib3d_ros')) / 'config'
                          / 'dead_reckoning.yaml')
    except (ImportError, LookupError, ValueError, OSError):
        pass
    return next((path for path in candidates if path.is_file()), None)


def default_dead_reckoning_params():
    """Return the parameters of config/dead_reckoning.yaml (source tree or install), or {}."""
    path = default_dead_reckoning_params_path()
    return load_dead_reckoning_params(path) if path is not None else {}


def load_dead_reckoning_params(path):
    """
    Return the dead_reckoning_node parameters of a ROS parameter file as a nested dict.

    Sections ``/**`` and any node name ending in ``dead_reckoning_node`` are merged in file
    order (a file for several nodes, such as config/placement_wrist.yaml, keeps the others'
    sections to them); a file with neither gives its first section, as a file written for
    this node alone under another name. Checked here, before any replay runs: a misspelt
    name raises UnknownParameterError with the nearest valid name, unreadable YAML a
    ValueError, instead of failing minutes later (or, for YAML, with a traceback).
    """
    from calib3d_ros.ros.bag_replay import check_parameter_names
    from calib3d_ros.ros.dead_reckoning_processor import flatten_parameters, PARAMETER_NAMES
    from calib3d_ros.ros.parameter_names import merged_parameters
    try:
        with open(path, encoding='utf-8') as stream:
            data = yaml.safe_load(stream) or {}
    except UnicodeDecodeError as error:
        raise ValueError(f'{path}: cannot read: {error}') from None
    except yaml.YAMLError as error:
        raise ValueError(f'{path}: not valid YAML: {" ".join(str(error).split())}') from None
    if not isinstance(data, dict):
        raise ValueError(f'{path}: expected a mapping of node names to ros__parameters')
    sections = [(str(name), value['ros__parameters']) for name, value in data.items()
                if isinstance(value, dict) and isinstance(value.get('ros__parameters'), dict)]
    if not sections:
        raise ValueError(f'{path}: no ros__parameters block')
    chosen = [(name, params) for name, params in sections
              if name == '/**' or name.rstrip('/').endswith('dead_reckoning_node')]
    merged = {}
    for name, params in chosen or sections[:1]:
        check_parameter_names(path, name, flatten_parameters(params), PARAMETER_NAMES,
                              'dead_reckoning_node')
        merged = merged_parameters(merged, params)
    return merged


def _yaw_of_x_axis(x, y, z, w):
    # Heading of the body x axis in ENU, from the quaternion (x, y, z, w).
    return math.atan2(2.0 * (x * y + z * w), 1.0 - 2.0 * (y * y + z * z))


def _parse_calibration(text):
    try:
        data = yaml.safe_load(text) or {}
    except yaml.YAMLError:
        return {}
    calibration = {}
    for sensor, block in (data.items() if isinstance(data, dict) else ()):
        try:
            calibration[sensor] = CalibrationEstimate.from_dict(block)
        except ValueError:
            continue
    return calibration


def _calibration_history(diagnostics):
    """
    Return ``{sensor: (t, offsets, stddevs)}`` from the calibrators' diagnostics.

    Offsets and their 1-sigma are (N, dim) in SI; a 1-sigma not known yet is inf.
    """
    history = {}
    for array in diagnostics:
        t = stamp_to_seconds(array.header.stamp)
        for status in array.status:
            if not status.name.startswith('calib3d: '):
                continue
            sensor = status.name[len('calib3d: '):]
            values = {kv.key: kv.value for kv in status.values}
            if 'offset' not in values:
                continue
            scale = DISPLAY_UNITS.get(values.get('unit', ''), 1.0)
            numbers = _numbers(values['offset'])
            if numbers is None or len(numbers) not in (2, 3):
                continue
            stddevs = _numbers(values.get('offset_stddev', ''))
            if stddevs is None or len(stddevs) != len(numbers):
                stddevs = [math.inf] * len(numbers)
            history.setdefault(sensor, []).append(
                (t, np.array(numbers) * scale, np.array(stddevs) * scale))
    result = {}
    for sensor, rows in history.items():
        dims = {r[1].size for r in rows}
        if len(dims) == 1:
            result[sensor] = tuple(np.array([r[k] for r in rows]) for k in range(3))
    return result


def _numbers(text):
    """Return the floats of a key-value's ``[a, b, c]`` (inf and nan too), or None."""
    try:
        return [float(item) for item in text.strip().strip('[]').split(',')]
    except ValueError:
        return None


def _save(figure, path, pyplot):
    figure.tight_layout()
    figure.savefig(path, dpi=100)
    pyplot.close(figure)
    return path


def _strict_json(value):
    """Return plain data with every non-finite float as None (JSON has no NaN or inf)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {key: _strict_json(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [_strict_json(item) for item in value]
    return value


def _fmt(value):
    return f'{value:.2f}' if value is not None and math.isfinite(value) else '-'
