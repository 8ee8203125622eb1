"""
Load benchmark: several boards, each 1 kHz IMU + 100 Hz magnetometer, through calibration nodes.

For each configuration (N boards through ``calibration_node``, then the same N boards through
the pass-through ``bench/relay_node.py``, typed and raw) the script starts, per board and each
in its own process: a sink (subscribes the calibrated topics), the node under test in
namespace ``/boardK``, and a publisher that plays a synthetic distorted stream of a board turning
through all orientations with pauses. It measures, over the same window for every kind:

- messages lost: publisher stamps (every stamp is unique) that never reached the sink;
- end-to-end latency: DDS receive time at the sink minus the header stamp, which the nodes
  copy from the input and the publisher sets to the send time;
- CPU per delivered message of the node process and its learner process (utime + stime
  from ``/proc/<pid>/stat``);
- RSS of the node process (with its learner process) every 5 s, and its slope by least
  squares after the warm-up.

The results go side by side into ``bench/results/load.md``. Usage:
``python bench/bench_load.py [--duration 180] [--boards 4] [--imu-rate 1000]``.
"""
import argparse
import json
import os
from pathlib import Path
import signal
import subprocess
import sys
import tempfile
import time

import numpy as np

BENCH_DIR = Path(__file__).resolve().parent
REPO_ROOT = BENCH_DIR.parent
RESULTS_FILE = BENCH_DIR / 'results' / 'load.md'
# Fixed so a benchmark run is reproducible and does not hear the test suite (random 10..100).
BENCH_DOMAIN_ID = '142'
RSS_SAMPLE_PERIOD_S = 5.0
CLOCK_TICKS_PER_S = os.sysconf('SC_CLK_TCK')
PAGE_SIZE = os.sysconf('SC_PAGE_SIZE')
GRAVITY = 9.80665
EARTH_FIELD_T = 49.5e-6 * np.array([0.0, np.cos(np.radians(68.0)), -np.sin(np.radians(68.0))])


# ---------------------------------------------------------------- synthetic board stream

def synthetic_board_stream(duration_s, imu_rate_hz, mag_rate_hz, seed):
    """
    Return raw ``(imu_t, accel, gyro, mag_t, mag)`` of a board turning with pauses.

    Segments of 1.5 s turning about a random axis at up to 2 rad/s alternate with 1.5 s at
    rest, so the accelerometer calibrator sees quasi-static samples, the magnetometer
    calibrator sees a full sphere, and both keep refitting for the whole run. Errors:
    accelerometer scale and offset, gyro bias, magnetometer hard and soft iron, white noise.
    """
    from scipy.spatial.transform import Rotation
    rng = np.random.default_rng(seed)
    segment_s = 1.5
    samples_per_segment = int(round(segment_s * imu_rate_hz))
    segments = int(np.ceil(duration_s / segment_s))
    orientation = Rotation.identity()
    local_t = np.arange(samples_per_segment) / imu_rate_hz
    rotations, rates = [], []
    for index in range(segments):
        if index % 2 == 0:
            axis = rng.normal(size=3)
            rate = axis / np.linalg.norm(axis) * rng.uniform(0.8, 2.0)
        else:
            rate = np.zeros(3)
        steps = Rotation.from_rotvec(np.outer(local_t, rate))
        rotations.append(orientation * steps)
        rates.append(np.tile(rate, (samples_per_segment, 1)))
        orientation = orientation * Rotation.from_rotvec(rate * segment_s)
    body_to_world = Rotation.concatenate(rotations)
    gyro_true = np.concatenate(rates)
    imu_t = np.arange(len(gyro_true)) / imu_rate_hz
    accel_true = body_to_world.inv().apply(np.array([0.0, 0.0, GRAVITY]))
    mag_true = body_to_world.inv().apply(EARTH_FIELD_T)
    accel_inverse_gain = np.diag([1.02, 0.98, 1.01])
    soft_iron_inverse = np.array([[1.10, 0.05, 0.0], [0.05, 0.92, 0.03], [0.0, 0.03, 1.04]])
    accel = accel_true @ accel_inverse_gain.T + [0.15, -0.1, 0.2]
    accel += rng.normal(scale=0.02, size=accel.shape)
    gyro = gyro_true + [0.01, -0.02, 0.005] + rng.normal(scale=0.002, size=gyro_true.shape)
    mag_every = int(round(imu_rate_hz / mag_rate_hz))
    mag = mag_true[::mag_every] @ soft_iron_inverse.T + [12e-6, -8e-6, 5e-6]
    mag += rng.normal(scale=0.2e-6, size=mag.shape)
    return imu_t, accel, gyro, imu_t[::mag_every], mag


# ---------------------------------------------------------------- child roles

def run_publisher(args):
    """Publish the synthetic stream on ``<ns>/imu/data_raw`` and ``imu/mag`` in real time."""
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Imu, MagneticField
    rclpy.init(args=['--ros-args', '-r', f'__ns:={args.ns}'])
    node = rclpy.create_node('bench_publisher')
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    imu_publisher = node.create_publisher(Imu, 'imu/data_raw', qos)
    mag_publisher = node.create_publisher(MagneticField, 'imu/mag', qos)
    _, accel, gyro, _, mag = synthetic_board_stream(
        args.duration + 1.0, args.imu_rate, args.mag_rate, args.seed)
    imu_msg = Imu(header=_header('imu_link'))
    imu_msg.orientation_covariance[0] = -1.0
    imu_msg.linear_acceleration_covariance[0::4] = 4e-4
    imu_msg.angular_velocity_covariance[0::4] = 4e-6
    mag_msg = MagneticField(header=_header('imu_link'))
    mag_msg.magnetic_field_covariance[0::4] = 4e-14
    deadline = time.time() + 60.0
    while time.time() < deadline and (imu_publisher.get_subscription_count() == 0
                                      or mag_publisher.get_subscription_count() == 0):
        time.sleep(0.05)
    while time.time() < args.start_at:
        time.sleep(0.01)
    sent_imu, sent_mag = [], []
    started = time.monotonic()
    imu_index = mag_index = 0
    imu_count = min(len(accel), int(args.duration * args.imu_rate))
    mag_count = min(len(mag), int(args.duration * args.mag_rate))
    # Publish whatever is due, then sleep to the next due time: the rate holds on average
    # even when the machine is busy, and the backlog shows up as latency, not as a slower run.
    while imu_index < imu_count:
        elapsed = time.monotonic() - started
        while imu_index < imu_count and imu_index <= elapsed * args.imu_rate:
            stamp_ns = _stamp(imu_msg.header.stamp)
            _set_vector(imu_msg.linear_acceleration, accel[imu_index])
            _set_vector(imu_msg.angular_velocity, gyro[imu_index])
            imu_publisher.publish(imu_msg)
            sent_imu.append(stamp_ns)
            imu_index += 1
        while mag_index < mag_count and mag_index <= elapsed * args.mag_rate:
            stamp_ns = _stamp(mag_msg.header.stamp)
            _set_vector(mag_msg.magnetic_field, mag[mag_index])
            mag_publisher.publish(mag_msg)
            sent_mag.append(stamp_ns)
            mag_index += 1
        next_due = (imu_index / args.imu_rate) - (time.monotonic() - started)
        if next_due > 0:
            time.sleep(next_due)
    np.savez(args.out, imu=np.array(sent_imu, dtype=np.int64),
             mag=np.array(sent_mag, dtype=np.int64))
    node.destroy_node()
    rclpy.try_shutdown()


def run_sink(args):
    """Record header stamp and DDS receive time of every calibrated message until SIGINT."""
    import struct

    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Imu, MagneticField
    rclpy.init(args=['--ros-args', '-r', f'__ns:={args.ns}'])
    node = rclpy.create_node('bench_sink')
    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    received = {'imu': [], 'mag': []}
    stamp_layout = struct.Struct('<iI')

    def recorder(kind):
        records = received[kind]

        def record(serialized, info):
            # Raw CDR: a 4-byte encapsulation header, then header.stamp (int32 sec, uint32
            # nanosec). Reading the stamp from the bytes keeps the sink far cheaper than the
            # nodes it measures.
            sec, nanosec = stamp_layout.unpack_from(serialized, 4)
            records.append((sec * 1_000_000_000 + nanosec, info['received_timestamp']))
        return record

    node.create_subscription(Imu, 'imu/data_calibrated', recorder('imu'), qos, raw=True)
    node.create_subscription(MagneticField, 'imu/mag_calibrated', recorder('mag'), qos,
                             raw=True)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        np.savez(args.out, **{k: np.array(v, dtype=np.int64).reshape(-1, 2)
                              for k, v in received.items()})
        node.destroy_node()
        rclpy.try_shutdown()


def _header(frame_id):
    from std_msgs.msg import Header
    return Header(frame_id=frame_id)


def _stamp(stamp):
    now_ns = time.time_ns()
    stamp.sec = now_ns // 1_000_000_000
    stamp.nanosec = now_ns % 1_000_000_000
    return now_ns


def _set_vector(vector, values):
    vector.x, vector.y, vector.z = float(values[0]), float(values[1]), float(values[2])


# ---------------------------------------------------------------- process measurement

def process_tree(pid):
    """Return ``pid`` and its live descendants (the calibration node's learner process)."""
    pids, index = [pid], 0
    while index < len(pids):
        for task in Path(f'/proc/{pids[index]}/task').glob('*/children'):
            try:
                pids += [int(child) for child in task.read_text().split()]
            except OSError:
                pass
        index += 1
    return pids


def cpu_seconds(pid):
    """Return utime + stime of process ``pid`` and its live descendants in seconds."""
    total = 0
    for member in process_tree(pid):
        try:
            fields = Path(f'/proc/{member}/stat').read_text().rsplit(')', 1)[1].split()
        except OSError:
            continue
        total += int(fields[11]) + int(fields[12])
    return total / CLOCK_TICKS_PER_S


def rss_mib(pid):
    """Return the resident set size of process ``pid`` and its live descendants in MiB."""
    pages = 0
    for member in process_tree(pid):
        try:
            pages += int(Path(f'/proc/{member}/statm').read_text().split()[1])
        except OSError:
            continue
    return pages * PAGE_SIZE / 2**20


def machine_busy_seconds():
    """Return ``(busy, total)`` CPU seconds of the whole machine from ``/proc/stat``."""
    values = [int(v) for v in Path('/proc/stat').read_text().split('\n')[0].split()[1:]]
    idle = values[3] + values[4]
    return (sum(values) - idle) / CLOCK_TICKS_PER_S, sum(values) / CLOCK_TICKS_PER_S


# ---------------------------------------------------------------- one configuration

def node_command(kind, namespace, workdir, tag):
    """Return the command line that starts node ``kind`` in ``namespace``."""
    ros_args = ['--ros-args', '-r', f'__ns:={namespace}']
    if kind in ('relay', 'relay_raw'):
        raw = ['--raw'] if kind == 'relay_raw' else []
        return [sys.executable, str(BENCH_DIR / 'relay_node.py')] + raw + ros_args
    # A file per configuration: every configuration starts uncalibrated, as the first did.
    calibration_file = Path(workdir) / f'{tag}_{namespace.strip("/")}_calibration.yaml'
    return ([sys.executable, '-m', 'calib3d_ros.ros.calibration_node'] + ros_args
            + ['-p', f'calibration_file:={calibration_file}'])


def run_configuration(kind, boards, imu_rate, mag_rate, args, workdir):
    """Run ``boards`` boards through nodes of ``kind`` and return the measured figures."""
    env = dict(os.environ, ROS_DOMAIN_ID=BENCH_DOMAIN_ID,
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PYTHONPATH=str(REPO_ROOT) + os.pathsep + os.environ.get('PYTHONPATH', ''))
    # Field-type checks are a test aid; a deployed node runs without them.
    env.pop('ROS_PYTHON_CHECK_FIELDS', None)
    namespaces = [f'/board{index}' for index in range(boards)]
    script = str(Path(__file__).resolve())
    tag = f'{kind}{boards}_{imu_rate:g}'
    log = open(Path(workdir) / f'{tag}.log', 'w')
    sinks = [subprocess.Popen([sys.executable, script, 'sink', '--ns', ns,
                               '--out', f'{workdir}/{tag}_sink_{ns[1:]}.npz'],
                              env=env, stdout=log, stderr=log) for ns in namespaces]
    nodes = [subprocess.Popen(node_command(kind, ns, workdir, tag), env=env, cwd=workdir,
                              stdout=log, stderr=log) for ns in namespaces]
    start_at = time.time() + args.startup
    publishers = [subprocess.Popen(
        [sys.executable, script, 'publish', '--ns', ns, '--start-at', repr(start_at),
         '--duration', str(args.duration), '--imu-rate', str(imu_rate),
         '--mag-rate', str(mag_rate), '--seed', str(index),
         '--out', f'{workdir}/{tag}_pub_{ns[1:]}.npz'],
        env=env, stdout=log, stderr=log) for index, ns in enumerate(namespaces)]
    window_start = start_at + args.warmup
    window_end = start_at + args.duration
    rss_samples = []
    cpu_start = busy_start = None
    try:
        while time.time() < window_start:
            _check_alive(nodes, kind)
            time.sleep(0.2)
        cpu_start = [cpu_seconds(p.pid) for p in nodes]
        harness_start = sum(cpu_seconds(p.pid) for p in sinks + publishers)
        busy_start = machine_busy_seconds()
        next_sample = time.time()
        while time.time() < window_end:
            _check_alive(nodes, kind)
            if time.time() >= next_sample:
                rss_samples.append([time.time() - window_start]
                                   + [rss_mib(p.pid) for p in nodes])
                next_sample += RSS_SAMPLE_PERIOD_S
            time.sleep(0.2)
        cpu_end = [cpu_seconds(p.pid) for p in nodes]
        harness_cpu_s = sum(cpu_seconds(p.pid) for p in sinks + publishers) - harness_start
        busy_end = machine_busy_seconds()
        rss_samples.append([time.time() - window_start] + [rss_mib(p.pid) for p in nodes])
        for publisher in publishers:
            publisher.wait(timeout=60)
        time.sleep(3.0)
    finally:
        for process in sinks + nodes + publishers:
            _interrupt(process)
        log.close()
    return _summarise(kind, boards, imu_rate, tag, namespaces, workdir, window_start,
                      window_end,
                      np.array(cpu_end) - np.array(cpu_start),
                      np.array(rss_samples), busy_start, busy_end, harness_cpu_s)


def _check_alive(processes, kind):
    for process in processes:
        if process.poll() is not None:
            raise RuntimeError(f'a {kind} node exited early with code {process.returncode}; '
                               'see the log in the work directory')


def _interrupt(process):
    if process.poll() is None:
        process.send_signal(signal.SIGINT)
        try:
            process.wait(timeout=15)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


def _summarise(kind, boards, imu_rate, tag, namespaces, workdir, window_start, window_end,
               cpu_used, rss_samples, busy_start, busy_end, harness_cpu_s):
    start_ns, end_ns = int(window_start * 1e9), int(window_end * 1e9)
    sent_total = lost_total = delivered_total = delivered_imu = 0
    latencies = []
    for ns in namespaces:
        sent = np.load(f'{workdir}/{tag}_pub_{ns[1:]}.npz')
        received = np.load(f'{workdir}/{tag}_sink_{ns[1:]}.npz')
        for topic in ('imu', 'mag'):
            stamps = sent[topic]
            stamps = stamps[(stamps >= start_ns) & (stamps < end_ns)]
            records = received[topic]
            records = records[(records[:, 0] >= start_ns) & (records[:, 0] < end_ns)]
            unique_received = np.unique(records[:, 0])
            delivered = np.intersect1d(stamps, unique_received).size
            sent_total += stamps.size
            delivered_total += delivered
            lost_total += stamps.size - delivered
            if topic == 'imu':
                delivered_imu += delivered
            latencies.append((records[:, 1] - records[:, 0]) * 1e-6)
    latencies = np.concatenate(latencies)
    window_s = window_end - window_start
    node_cpu_s = float(np.sum(cpu_used))
    rss_times_min = rss_samples[:, 0] / 60.0
    slopes = [float(np.polyfit(rss_times_min, rss_samples[:, 1 + i], 1)[0])
              for i in range(boards)]
    busy = (busy_end[0] - busy_start[0]) / max(busy_end[1] - busy_start[1], 1e-9)
    return {
        'kind': kind, 'boards': boards, 'imu_rate_offered': imu_rate, 'window_s': window_s,
        'sent': sent_total, 'delivered': delivered_total, 'lost': lost_total,
        'imu_rate_per_board': delivered_imu / window_s / boards,
        'latency_p50_ms': float(np.percentile(latencies, 50)) if latencies.size else None,
        'latency_p99_ms': float(np.percentile(latencies, 99)) if latencies.size else None,
        'cpu_us_per_message': node_cpu_s / max(delivered_total, 1) * 1e6,
        'node_cpu_fraction': node_cpu_s / window_s / boards,
        'machine_busy': busy,
        'harness_cpu_fraction': harness_cpu_s / window_s,
        'rss_first_mib': float(np.mean(rss_samples[0, 1:])),
        'rss_last_mib': float(np.mean(rss_samples[-1, 1:])),
        'rss_slope_mib_per_min': float(np.mean(slopes)),
        'rss_slope_max_mib_per_min': float(np.max(slopes)),
    }


# ---------------------------------------------------------------- report

def write_report(results, args, path):
    """Write the side-by-side Markdown table of every configuration to ``path``."""
    by_key = {(r['kind'], r['boards'], r['imu_rate_offered']): r for r in results}
    lines = [
        '# Load: calibration node vs pass-through relay',
        '',
        f'Generated by `python bench/bench_load.py --duration {args.duration:g} '
        f'--boards {args.boards}` on {time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}, '
        f'{os.cpu_count()} cores. Each board: Imu at the offered rate + MagneticField at a '
        'tenth of it, from its own publisher process, its own node process, its own sink '
        f'process (all Python, Fast DDS, LOCALHOST, domain {BENCH_DOMAIN_ID}). Measured over '
        f'{args.duration - args.warmup:g} s after a {args.warmup:g} s warm-up; all kinds in '
        'the same run, one after the other, on the same synthetic stream.',
        '',
        '| node | boards | IMU rate offered | msgs sent | lost | delivered IMU rate / board | '
        'latency p50 | latency p99 | node CPU / msg | CPU vs relay | CPU vs raw relay | '
        'node CPU (cores / board) | publishers + sinks (cores) | machine busy | '
        'RSS first -> last | RSS slope (mean, max) |',
        '|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|',
    ]
    for result in results:
        ratio, raw_ratio = (
            _cpu_ratio(result, by_key.get((kind, result['boards'], result['imu_rate_offered'])))
            for kind in ('relay', 'relay_raw'))
        lost_fraction = result['lost'] / max(result['sent'], 1)
        lines.append(
            f'| {result["kind"]} | {result["boards"]} | {result["imu_rate_offered"]:g} Hz | '
            f'{result["sent"]} | '
            f'{result["lost"]} ({100 * lost_fraction:.2f} %) | '
            f'{result["imu_rate_per_board"]:.0f} Hz | '
            f'{_ms(result["latency_p50_ms"])} | {_ms(result["latency_p99_ms"])} | '
            f'{result["cpu_us_per_message"]:.0f} us | {ratio} | {raw_ratio} | '
            f'{result["node_cpu_fraction"]:.2f} | {result["harness_cpu_fraction"]:.2f} | '
            f'{100 * result["machine_busy"]:.0f} % | '
            f'{result["rss_first_mib"]:.1f} -> {result["rss_last_mib"]:.1f} MiB | '
            f'{result["rss_slope_mib_per_min"]:+.3f}, '
            f'{result["rss_slope_max_mib_per_min"]:+.3f} MiB/min |')
    lines += [
        '',
        'Lost: publisher stamps in the window that never reached the sink (the node '
        'subscribes best effort, so an overloaded node drops rather than queues). Latency: '
        'DDS receive time at the sink minus the header stamp the publisher set at send time '
        '(two DDS hops plus the node). CPU / msg: utime + stime of the node processes over '
        'the window divided by the messages they delivered. RSS slope: least-squares slope '
        f'of the node RSS sampled every {RSS_SAMPLE_PERIOD_S:g} s after the warm-up. '
        'Machine busy: all cores, all processes (this machine is shared: other sessions '
        'may run at the same time, which is why only ratios within one run are compared). '
        'The relay converts each message to a Python object and back, as a relay written '
        'with rclpy does; the raw relay passes the serialized bytes through, the least any '
        'rclpy node can cost (the calibration node takes and publishes serialized bytes).',
        '',
    ] + _reading(results, by_key) + [
        'Raw figures:',
        '',
        '```json',
        json.dumps(results, indent=1),
        '```',
        '',
    ]
    path.write_text('\n'.join(lines))


def _reading(results, by_key):
    """Return the summary lines: the CPU ratios against the goal, memory, saturation."""
    lines = ['## Reading the numbers', '']
    for result in results:
        relay = by_key.get(('relay', result['boards'], result['imu_rate_offered']))
        if result['kind'] != 'calibration' or relay is None:
            continue
        ratio = result['cpu_us_per_message'] / relay['cpu_us_per_message']
        lost = result['lost'] / max(result['sent'], 1)
        lines.append(
            f'- {result["boards"]} board(s) at {result["imu_rate_offered"]:g} Hz: CPU per '
            f'message {ratio:.2f}x that of the relay (goal 1.5x: '
            f'{"met" if ratio <= 1.5 else "not met"}); {100 * lost:.1f} % lost against '
            f'{100 * relay["lost"] / max(relay["sent"], 1):.1f} % for the relay; RSS slope '
            f'{result["rss_slope_mib_per_min"]:+.2f} MiB/min against '
            f'{relay["rss_slope_mib_per_min"]:+.2f} for the relay.')
        raw_relay = by_key.get(('relay_raw', result['boards'], result['imu_rate_offered']))
        if raw_relay is not None:
            lines.append(
                f'  Against the raw relay (bytes through, {raw_relay["cpu_us_per_message"]:.0f}'
                f' us per message): {_cpu_ratio(result, raw_relay)}.')
        if result['rss_slope_mib_per_min'] > 0.2:
            grown = result['rss_last_mib'] - result['rss_first_mib']
            lines.append(
                f'  The node grew {grown:.1f} MiB over the window. What it holds is bounded '
                '(the learning queue at 10,000 samples, the windows at their capacity); '
                'this run is too short to see it level off; `bench/bench_memory.py` runs the '
                'same message path for 40 simulated minutes (`memory.md`).')
        if relay['lost'] / max(relay['sent'], 1) > 0.01:
            lines.append(
                '  Even the relay loses messages: the machine is saturated (Python rclpy '
                'costs the relay alone about '
                f'{relay["cpu_us_per_message"]:.0f} us per message), so the delivered rate is '
                'what this host sustains.')
    return lines + ['']


def _cpu_ratio(result, reference):
    if reference is None:
        return 'n/a'
    return f'{result["cpu_us_per_message"] / reference["cpu_us_per_message"]:.2f}x'


def _ms(value):
    return 'n/a' if value is None else f'{value:.2f} ms'


def _rates(text):
    return [float(value) for value in text.split(',') if value]


def build_parser():
    """Return the parser of the orchestrator and of its two child roles."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    parser.add_argument('role', nargs='?', default='run', choices=('run', 'publish', 'sink'))
    parser.add_argument('--duration', type=float, default=180.0,
                        help='seconds of publishing per configuration (default 180)')
    parser.add_argument('--warmup', type=float, default=30.0,
                        help='seconds excluded at the start of each configuration')
    parser.add_argument('--startup', type=float, default=20.0,
                        help='seconds given to the processes to start and discover')
    parser.add_argument('--boards', type=int, default=4)
    parser.add_argument('--single-board', action=argparse.BooleanOptionalAction, default=True,
                        help='also measure one board alone (default on)')
    parser.add_argument('--kinds', default='calibration,relay,relay_raw')
    parser.add_argument('--imu-rate', type=float, default=1000.0)
    parser.add_argument('--mag-rate', type=float, default=100.0)
    parser.add_argument('--also-rates', type=_rates, default=[200.0],
                        help='further IMU rates to run all boards at (default 200; '
                             'empty: none), the magnetometer at the same ratio')
    parser.add_argument('--output', type=Path, default=RESULTS_FILE)
    parser.add_argument('--ns', help=argparse.SUPPRESS)
    parser.add_argument('--out', help=argparse.SUPPRESS)
    parser.add_argument('--start-at', type=float, help=argparse.SUPPRESS)
    parser.add_argument('--seed', type=int, default=0, help=argparse.SUPPRESS)
    return parser


def main(argv=None):
    """Run the benchmark (or one of its child roles); return the exit code."""
    args = build_parser().parse_args(argv)
    if args.role == 'publish':
        run_publisher(args)
        return 0
    if args.role == 'sink':
        run_sink(args)
        return 0
    if args.warmup >= args.duration:
        print('bench_load: --warmup must be shorter than --duration', file=sys.stderr)
        return 2
    configurations = [(args.boards, args.imu_rate)]
    if args.single_board and args.boards != 1:
        configurations.append((1, args.imu_rate))
    configurations += [(args.boards, rate) for rate in args.also_rates]
    results = []
    with tempfile.TemporaryDirectory(prefix='bench_load_') as workdir:
        for boards, imu_rate in configurations:
            for kind in args.kinds.split(','):
                print(f'bench_load: {boards} board(s) at {imu_rate:g} Hz through {kind} '
                      f'nodes, {args.duration:g} s', flush=True)
                results.append(run_configuration(kind, boards, imu_rate,
                                                 imu_rate * args.mag_rate / args.imu_rate,
                                                 args, workdir))
                print(json.dumps(results[-1]), flush=True)
    args.output.parent.mkdir(parents=True, exist_ok=True)
    write_report(results, args, args.output)
    print(f'bench_load: wrote {args.output}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
