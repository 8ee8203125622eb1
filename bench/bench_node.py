"""
Benchmark of the calibration node: added latency, replay speed, magnetometer accuracy.

Writes bench/results/node.md with, measured in one run:

1. Processor time per message at 1 kHz IMU + 100 Hz magnetometer while refits run, in
   the replay's inline mode (refits on the message path) and in the node's background
   mode (refits in the learner process, messages paced in real time, the node's 20 Hz
   exchange with the learner between messages, as the node does it after a publish).
2. End-to-end over DDS: ``calibration_node`` in its own process between a 1 kHz / 100 Hz
   publisher and a subscriber in this process; the subscriber also takes the raw topic
   straight from the publisher, so the node's added latency is the difference of the two
   latencies of the same message (stamps are the send time, the node copies them).
3. ``replay`` speed factor (bag time / wall time) on every bag in bags/, with the share of
   the time spent inside the online calibrators.
4. Magnetometer direction error after convergence, online (the replay's published output
   over the second half of each simulated bag) versus the offline ``fit`` on all of the
   bag's samples, both against the bag's ground-truth calibration (its symmetric part:
   what any field fit can see).

Run: ``PYTHONPATH=. .venv/bin/python bench/bench_node.py [--dds-seconds 30] [--dds-priority
10]`` (about five minutes, eight with the real-time rounds); ``--only replay`` or ``--only
dds`` runs and prints section 3 or 2 alone (the results file is untouched).
"""
import argparse
import faulthandler
import importlib
import os
from pathlib import Path
import platform
import random
import struct
import subprocess
import sys
import tempfile
import threading
import time

from calib3d_ros.estimation.calibration_model import CalibrationEstimate
from calib3d_ros.estimation.ellipsoid_fit import fit_calibration
from calib3d_ros.ros.bag_replay import replay_bag
from calib3d_ros.ros.calibration_node import LEARNER_EXCHANGE_PERIOD_S
from calib3d_ros.ros.calibration_processor import CalibrationProcessor
from calib3d_ros.storage.bags import read_bag
import numpy as np
import yaml

REPO = Path(__file__).resolve().parents[1]
# The known-truth stream generator of the node tests drives the benchmark too.
sys.path.insert(0, str(REPO / 'test'))
node_stream = importlib.import_module('test_node_stream')

RESULTS = REPO / 'bench' / 'results' / 'node.md'
BAGS = REPO / 'bags'
# Replays of each bag, their median reported: one replay swings by a third on a shared machine.
REPLAY_REPEATS = 3
IMU_RATE = 1000.0
MAG_RATE = 100.0
# The header stamp of an Imu / MagneticField CDR payload: right after the 4-byte
# encapsulation header, int32 seconds and uint32 nanoseconds.
CDR_STAMP = struct.Struct('<iI')
CDR_STAMP_OFFSET = 4


def percentiles(values_s):
    """Return (p50, p99, max) of durations in milliseconds."""
    values = np.asarray(values_s, dtype=float) * 1e3
    return float(np.percentile(values, 50)), float(np.percentile(values, 99)), float(
        values.max())


def stream_items(duration_s, seed=1):
    """Return ``(kind, t_offset, raw values)`` of a 1 kHz / 100 Hz stream in time order."""
    stream = node_stream.make_stream(
        node_stream.default_truth(), duration_s=duration_s, imu_rate=IMU_RATE,
        mag_rate=MAG_RATE, seed=seed, hold_s=1.5, turn_s=0.5, start_s=0.0)
    items = [('imu', t, (a, g))
             for t, a, g in zip(stream.imu_t, stream.accel_raw, stream.gyro_raw)]
    items += [('mag', t, m) for t, m in zip(stream.mag_t, stream.mag_raw)]
    items.sort(key=lambda item: (item[1], item[0] == 'imu'))
    return items


def message_for(kind, t, values):
    """Return the raw message of one stream item stamped ``t``."""
    if kind == 'imu':
        return node_stream.imu_message(t, values[0], values[1])
    return node_stream.mag_message(t, values)


def fits_tried(processor):
    """Return the fits accepted and rejected so far over all sensors."""
    return sum(counts['fits_accepted'] + counts['fits_rejected']
               for counts in map(processor.learning_counts, processor.channels))


def bench_processor_inline(duration_s=60.0):
    """Time every on_imu / on_mag call with refits inline (the replay's mode)."""
    processor = CalibrationProcessor({'calibration_file': ''})
    items = stream_items(duration_s)
    messages = [(kind, message_for(kind, 1000.0 + t, values)) for kind, t, values in items]
    durations = {'imu': [], 'mag': []}
    for kind, msg in messages:
        started = time.perf_counter()
        (processor.on_imu if kind == 'imu' else processor.on_mag)(msg)
        durations[kind].append(time.perf_counter() - started)
    return durations, fits_tried(processor)


def bench_processor_background(duration_s=20.0):
    """Time on_imu / on_mag on the message thread, paced in real time, learner refitting."""
    processor = CalibrationProcessor({'calibration_file': ''}, background=True)
    items = stream_items(duration_s, seed=2)
    messages = [(kind, t, message_for(kind, 1000.0 + t, values)) for kind, t, values in items]
    durations = {'imu': [], 'mag': []}
    late = 0
    start = time.perf_counter()
    exchanged = start
    try:
        for kind, t, msg in messages:
            # As the node after a publish: samples to the learner, accepted fits back.
            if time.perf_counter() - exchanged >= LEARNER_EXCHANGE_PERIOD_S:
                processor.exchange_with_learner()
                exchanged = time.perf_counter()
            delay = start + t - time.perf_counter()
            if delay > 0.0:
                time.sleep(delay)
            else:
                late += 1
            began = time.perf_counter()
            (processor.on_imu if kind == 'imu' else processor.on_mag)(msg)
            durations[kind].append(time.perf_counter() - began)
    finally:
        processor.close()
    return durations, fits_tried(processor), late / len(messages)


DDS_PATHS = ('direct', 'relay', 'node')
# Discovery (up to 30 s), the hop process's shutdown (up to 40 s) and margin.
DDS_RUN_HANG_S = 120.0


def dds_run(duration_s, path, priority=0):
    """
    Publish 1 kHz IMU + 100 Hz mag for ``duration_s``; return per-topic latency records.

    ``path`` 'node': a calibration_node process sits between publisher and subscriber (the
    subscriber takes the calibrated topics); 'relay': the raw pass-through relay of
    bench/relay_node.py does (what any Python hop costs); 'direct': the subscriber takes
    the raw topics straight from the publisher (the baseline of the same machine and moment).
    Arrival is the middleware's reception timestamp (``received_timestamp`` of the message
    info), not the time this process's executor got round to the callback. In every path
    the subscriber takes the raw topics too, so each message through a node also has the
    time it reached this process directly: their difference is the hop's own added latency,
    free of the publisher's stalls that both copies share. Publisher and subscriber move
    serialized bytes, so the instrument itself costs little.
    ``priority`` > 0 runs the hop's process real-time (SCHED_FIFO at that priority, through
    ``chrt``), as a robot would run its sensor pipeline ahead of other work.
    """
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.qos import QoSProfile
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import Imu, MagneticField

    env = dict(os.environ, ROS_DOMAIN_ID=str(random.Random().randint(120, 200)),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', PYTHONPATH=str(REPO))
    # The node saves its calibration here at shutdown; removed after it has ended (or at
    # exit, should the run fail).
    scratch = tempfile.TemporaryDirectory(prefix='bench_node_')
    workdir = scratch.name
    through_node = path != 'direct'
    node_process = None
    if path == 'node':
        command = [sys.executable, '-m', 'calib3d_ros.ros.calibration_node', '--ros-args',
                   '-r', '__ns:=/bench', '-p', f'calibration_file:={workdir}/calibration.yaml']
    else:
        command = [sys.executable, str(REPO / 'bench' / 'relay_node.py'), '--raw',
                   '--ros-args', '-r', '__ns:=/bench']
    if through_node:
        if priority:
            command = ['chrt', '-f', str(priority)] + command
        node_process = subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL,
                                        stderr=subprocess.DEVNULL)
    context = Context()
    rclpy.init(context=context, domain_id=int(env['ROS_DOMAIN_ID']))
    node = Node('bench_node_io', namespace='/bench', context=context)
    received = {'imu': {}, 'mag': {}}
    received_direct = {'imu': {}, 'mag': {}}

    def recorder(book):
        # The middleware's reception time, stamped in its receive thread: what reached this
        # process when, whatever this process's own executor was doing at the moment.
        def record(data, message_info):
            sec, nanosec = CDR_STAMP.unpack_from(data, CDR_STAMP_OFFSET)
            book[sec * 1_000_000_000 + nanosec] = message_info['received_timestamp']
        return record

    sink_qos = QoSProfile(depth=1000)
    for kind, message_type, raw_topic, output_topic in (
            ('imu', Imu, 'imu/data_raw', 'imu/data_calibrated'),
            ('mag', MagneticField, 'imu/mag', 'imu/mag_calibrated')):
        node.create_subscription(message_type, raw_topic, recorder(received_direct[kind]),
                                 sink_qos, raw=True)
        if through_node:
            node.create_subscription(message_type, output_topic, recorder(received[kind]),
                                     sink_qos, raw=True)
    if not through_node:
        received = received_direct
    imu_publisher = node.create_publisher(Imu, 'imu/data_raw', QoSProfile(depth=100))
    mag_publisher = node.create_publisher(MagneticField, 'imu/mag', QoSProfile(depth=100))
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    # Twice this run hung with its hop process defunct and this process spinning (cause not
    # found): past the deadline every thread's stack is printed and the bench exits.
    faulthandler.dump_traceback_later(duration_s + DDS_RUN_HANG_S, exit=True)
    # Stopped by a flag and joined before anything is destroyed, rather than an
    # executor.spin() that shutdown() may leave running.
    spinning = threading.Event()
    spinning.set()

    def spin():
        while spinning.is_set():
            executor.spin_once(timeout_sec=0.1)
    spinner = threading.Thread(target=spin, daemon=True)
    spinner.start()
    deadline = time.monotonic() + 30.0
    wanted = 2 if through_node else 1
    while imu_publisher.get_subscription_count() < wanted and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(1.0)
    items = [(kind, t, bytearray(serialize_message(message_for(kind, 0.0, values))))
             for kind, t, values in stream_items(duration_s, seed=3)]
    sent = {'imu': [], 'mag': []}
    start = time.perf_counter()
    for kind, t, data in items:
        delay = start + t - time.perf_counter()
        if delay > 0.0:
            time.sleep(delay)
        stamp_ns = time.time_ns()
        CDR_STAMP.pack_into(data, CDR_STAMP_OFFSET, *divmod(stamp_ns, 1_000_000_000))
        (imu_publisher if kind == 'imu' else mag_publisher).publish(bytes(data))
        sent[kind].append(stamp_ns)
    time.sleep(1.0)
    hop_ended_early = node_process is not None and node_process.poll() is not None
    spinning.clear()
    spinner.join(timeout=5.0)
    executor.shutdown(timeout_sec=1.0)
    node.destroy_node()
    rclpy.try_shutdown(context=context)
    if node_process is not None:
        node_process.terminate()
        try:
            node_process.wait(timeout=20)
        except subprocess.TimeoutExpired:
            # rclpy now and then sits in its shutdown after SIGTERM (seen with the relay):
            # the measurement is complete, the process is not needed any more.
            node_process.kill()
            node_process.wait(timeout=20)
    scratch.cleanup()
    faulthandler.cancel_dump_traceback_later()
    if hop_ended_early:
        raise RuntimeError(f'{path} process ended during the run (exit code '
                           f'{node_process.returncode}): {" ".join(command)}')
    return sent, received, received_direct


def bench_dds(duration_s, repeats=3, priority=0):
    """
    Return per-topic DDS figures of ``repeats`` rounds of direct, relay, node runs.

    Round-robin, so that every path sees the same spread of machine load; per round the
    percentiles of each path, what the node adds over direct and over the relay (as
    differences of percentiles), and per message (paired with its direct copy).
    """
    rounds = []
    for _ in range(repeats):
        runs = {path: dds_run(duration_s, path, priority) for path in DDS_PATHS}
        figures = {}
        for kind in ('imu', 'mag'):
            # The first tenth includes discovery and warm-up: measure the steady state.
            def steady(sent):
                return sent[len(sent) // 10:]

            def latencies(sent, received):
                return [(received[s] - s) * 1e-9 for s in steady(sent) if s in received]

            def paired(sent, received, received_direct):
                return [(received[s] - received_direct[s]) * 1e-9 for s in steady(sent)
                        if s in received and s in received_direct]
            p = {path: percentiles(latencies(sent[kind], received[kind]))
                 for path, (sent, received, _) in runs.items()}
            hop = {path: percentiles(paired(sent[kind], received[kind], direct[kind]))
                   for path, (sent, received, direct) in runs.items() if path != 'direct'}
            figures[kind] = {
                'sent': len(runs['node'][0][kind]),
                'lost': {path: len(sent[kind]) - len(received[kind])
                         for path, (sent, received, _) in runs.items()},
                'p': p,
                'hop': hop,
                'added': (p['node'][0] - p['direct'][0], p['node'][1] - p['direct'][1]),
                'added_over_relay': (p['node'][0] - p['relay'][0],
                                     p['node'][1] - p['relay'][1])}
        rounds.append(figures)
    return rounds


def bench_replay(repeats=REPLAY_REPEATS):
    """
    Return one row per bag: duration, wall time, speed factor, messages, CPU time, its factor.

    Times are the medians of ``repeats`` replays. The CPU time is this process's (the replay
    is single-threaded): on a shared machine the wall time also holds the time other work
    took the core, the CPU time does not.
    """
    rows = []
    for bag in sorted(p for p in BAGS.iterdir() if (p / 'metadata.yaml').is_file()):
        walls, cpus = [], []
        for _ in range(repeats):
            with tempfile.TemporaryDirectory() as directory:
                cpu_started = time.process_time()
                result = replay_bag(bag, Path(directory) / 'out', keep_messages=False)
                cpus.append(time.process_time() - cpu_started)
            walls.append(result.wall_time_s)
        wall, cpu = float(np.median(walls)), float(np.median(cpus))
        duration = result.bag_duration_s
        rows.append((bag.name, duration, wall, duration / wall,
                     result.counts['imu_in'] + result.counts['mag_in'], cpu, duration / cpu))
    return rows


def bench_calibrators_alone(bag_name='hip_walk_loop'):
    """
    Return ``(bag seconds, wall seconds)`` of the three online calibrators fed a bag directly.

    The samples go straight into add_sample / update as the processor feeds them (accel
    with the gyro, gyro with the accel): a lower bound of any replay of this bag.
    """
    from calib3d_ros.estimation.calibrator_config import CalibratorConfig
    from calib3d_ros.estimation.online_calibrator import make_calibrator
    from calib3d_ros.ros.conversions import stamp_to_seconds, vector3_to_array
    bag = BAGS / bag_name
    samples = []
    for item in read_bag(bag, topics=['/imu/data_raw', '/imu/mag']):
        msg = item.msg
        t = stamp_to_seconds(msg.header.stamp)
        if item.topic == '/imu/data_raw':
            samples.append((t, vector3_to_array(msg.linear_acceleration),
                            vector3_to_array(msg.angular_velocity)))
        else:
            samples.append((t, vector3_to_array(msg.magnetic_field), None))
    calibrators = {sensor: make_calibrator(CalibratorConfig.default(sensor))
                   for sensor in ('accel', 'gyro', 'mag')}
    started = time.perf_counter()
    for t, first, gyro in samples:
        if gyro is None:
            calibrators['mag'].add_sample(t, first)
            calibrators['mag'].update(t)
        else:
            calibrators['accel'].add_sample(t, first, gyro=gyro)
            calibrators['gyro'].add_sample(t, gyro, accel_calibrated=first)
            calibrators['accel'].update(t)
            calibrators['gyro'].update(t)
    return samples[-1][0] - samples[0][0], time.perf_counter() - started


def ground_truth(bag):
    """Return the bag's true mag calibration as a field fit can see it, or None."""
    for item in read_bag(bag, topics=['/ground_truth/calibration']):
        data = yaml.safe_load(item.msg.data).get('mag')
        if data is None:
            return None
        symmetric = data.get('extra', {}).get('symmetric_matrix')
        if symmetric is not None:
            data = dict(data, matrix=symmetric)
        data = {k: v for k, v in data.items() if k != 'extra'}
        return CalibrationEstimate.from_dict(data)
    return None


def angle_deg(a, b):
    """Return the angles between rows of a and b (degrees); planar rows use x, y only."""
    cosine = np.sum(a * b, axis=1) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))
    return np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0)))


# Walking covers about a tenth of the sphere, right at the default coverage gate.
ACCURACY_VARIANTS = {'defaults': None, 'mag.min_coverage 0.05': {'mag': {'min_coverage': 0.05}}}


def bench_accuracy():
    """Return one row per simulated bag and variant: online and offline mag direction errors."""
    rows = []
    bags = sorted(p for p in BAGS.iterdir() if (p / 'metadata.yaml').is_file())
    for (variant, params), bag in ((v, b) for v in ACCURACY_VARIANTS.items() for b in bags):
        truth = ground_truth(bag)
        if truth is None:
            continue
        raw = np.array([[m.msg.magnetic_field.x, m.msg.magnetic_field.y,
                         m.msg.magnetic_field.z] for m in read_bag(bag, topics=['/imu/mag'])])
        dim = truth.dim
        raw = raw[:, :dim]
        result = replay_bag(bag, params=params, keep_messages=True)
        online = np.array([[m.magnetic_field.x, m.magnetic_field.y, m.magnetic_field.z]
                           for m in result.mag])[:, :dim]
        if len(online) != len(raw):
            continue
        half = slice(len(raw) // 2, None)
        offline = fit_calibration(raw, 'mag', model='auto', planar=dim == 2)
        true_values = truth.apply(raw[half])
        online_error = angle_deg(online[half], true_values)
        offline_error = angle_deg(offline.apply(raw[half]), true_values)
        uncalibrated = angle_deg(raw[half], true_values)
        rows.append((bag.name, variant, result.states['mag'], float(np.median(uncalibrated)),
                     float(np.median(online_error)), float(np.median(offline_error)),
                     float(np.percentile(online_error, 95)),
                     float(np.percentile(offline_error, 95)), offline.status))
    return rows


def replay_lines(replay, calibrators_alone):
    """Return the markdown lines of section 3 (replay speed)."""
    lines = ['## 3. replay speed (bag time / wall time), goal >= 100x', '',
             f'Median of {REPLAY_REPEATS} replays a bag; the CPU time is the replaying '
             "process's (the wall time also holds what other work on the machine took).", '',
             '| bag | bag s | wall s | speed | messages | CPU s | speed in CPU time |',
             '|---|---|---|---|---|---|---|']
    for name, duration, wall, speed, count, cpu, cpu_speed in replay:
        lines.append(f'| {name} | {duration:.1f} | {wall:.2f} | {speed:.0f}x | {count} | '
                     f'{cpu:.2f} | {cpu_speed:.0f}x |')
    speeds = [row[3] for row in replay]
    if speeds:
        lines += ['', f'Median speed factor: {np.median(speeds):.0f}x (in CPU time '
                  f'{np.median([row[6] for row in replay]):.0f}x).', '']
    bag_s, wall_s = calibrators_alone
    lines += [f'The three online calibrators alone (add_sample + update, no ROS, no I/O) take '
              f'{wall_s:.2f} s for the {bag_s:.0f} s of hip_walk_loop: {bag_s / wall_s:.0f}x '
              'real time at best, whatever the replay around them does.', '']
    return lines


def dds_lines(dds, priority=0):
    """Return the markdown lines of one section 2 table (over DDS) at ``priority``."""
    title = f'real-time hop (SCHED_FIFO {priority})' if priority else 'normal priority'
    lines = [f'## 2. Over DDS: calibration_node in its own process, {title}', '',
             '| round | topic | sent | lost direct / relay / node | direct p50 / p99 ms '
             '| relay p50 / p99 ms | node p50 / p99 ms | added over direct p50 / p99 ms '
             '| added over relay p50 / p99 ms | relay hop per message p50 / p99 ms '
             '| node hop per message p50 / p99 ms |',
             '|---|---|---|---|---|---|---|---|---|---|---|']
    for index, figures in enumerate(dds, 1):
        for kind, row in figures.items():
            lost, p = row['lost'], row['p']
            lines.append(
                f'| {index} | {kind} | {row["sent"]} | {lost["direct"]} / {lost["relay"]} / '
                f'{lost["node"]} | ' + ' | '.join(f'{p[path][0]:.3f} / {p[path][1]:.3f}'
                                                  for path in DDS_PATHS)
                + f' | {row["added"][0]:.3f} / {row["added"][1]:.3f} | '
                f'{row["added_over_relay"][0]:.3f} / {row["added_over_relay"][1]:.3f} | '
                + ' | '.join(f'{row["hop"][path][0]:.3f} / {row["hop"][path][1]:.3f}'
                             for path in ('relay', 'node')) + ' |')
    for kind in ('imu', 'mag'):
        added = np.median([figures[kind]['added'][1] for figures in dds])
        over_relay = np.median([figures[kind]['added_over_relay'][1] for figures in dds])
        hops = [np.median([figures[kind]['hop'][path][1] for figures in dds])
                for path in ('relay', 'node')]
        lines.append(f'| median | {kind} |' + ' |' * 5 + f' p99 {added:.3f} | '
                     f'p99 {over_relay:.3f} | p99 {hops[0]:.3f} | p99 {hops[1]:.3f} |')
    lines += ['', f'{len(dds)} rounds, each three runs of the same publisher (this process, '
              'reliable QoS, stamps = send time): straight to a subscriber, through the raw '
              'pass-through relay (`bench/relay_node.py --raw`: the cost of any Python hop), '
              'and through `calibration_node` (refits running in its learner process). Arrival '
              "= the middleware's reception timestamp in the subscriber (not when its "
              'executor ran the callback). Added = difference of the percentiles. Hop per '
              'message = when a message came out of the relay or node minus when the same '
              'message reached the subscriber directly (it takes both topics), so stalls of '
              'the publisher, which both copies share, are not charged to the hop; goal p99 '
              '< 2 ms. "Lost" counts messages that never arrived (node and relay subscribe '
              'best effort, depth 50).', '']
    return lines


def write_results(inline, background, dds, replay, calibrators_alone, accuracy, elapsed_s):
    """Write bench/results/node.md."""
    load = os.getloadavg()
    lines = [
        '# Calibration node benchmark',
        '',
        f'Measured by `bench/bench_node.py` on {platform.node()} ({platform.processor() or "?"}'
        f', {os.cpu_count()} CPUs, Python {platform.python_version()}), load average '
        f'{load[0]:.1f} / {load[1]:.1f} at the end; the machine is shared, so medians and '
        f'ratios matter, not the last digit. Run time {elapsed_s:.0f} s.',
        '',
        '## 1. Processor time per message, 1 kHz IMU + 100 Hz magnetometer, refits running',
        '',
        '| mode | topic | messages | p50 ms | p99 ms | max ms | fits during the run |',
        '|---|---|---|---|---|---|---|',
    ]
    for label, (durations, fits) in (('inline (replay)', inline),
                                     ('background learner process (node)', background[:2])):
        for kind in ('imu', 'mag'):
            p50, p99, peak = percentiles(durations[kind])
            lines.append(f'| {label} | {kind} | {len(durations[kind])} | {p50:.3f} | '
                         f'{p99:.3f} | {peak:.1f} | {fits} |')
    lines += ['', f'Background run: {background[2]:.1%} of the messages were sent late by the '
              'pacing loop (the machine was busy).', '']
    for priority, rounds in dds:
        lines += dds_lines(rounds, priority)
    lines += replay_lines(replay, calibrators_alone)
    lines += ['## 4. Magnetometer direction error after convergence (second half of each bag)',
              '', '| bag | node parameters | final state | raw median deg | online median deg '
              '| offline fit median deg | online / offline | online p95 | offline p95 | '
              'offline status |',
              '|---|---|---|---|---|---|---|---|---|---|']
    for (name, variant, state, raw_error, online, offline, online95, offline95,
         status) in accuracy:
        ratio = online / offline if offline > 0 else float('inf')
        lines.append(f'| {name} | {variant} | {state} | {raw_error:.2f} | {online:.3f} | '
                     f'{offline:.3f} | {ratio:.2f} | {online95:.3f} | {offline95:.3f} | '
                     f'{status} |')
    lines += ['', 'Goal: online within 1.2x of the offline fit on the same samples. Truth is '
              "the bag's ground-truth calibration with its symmetric matrix (a field fit "
              'cannot see the misalignment rotation).', '']
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text('\n'.join(lines), encoding='utf-8')


def main():
    """Run every part and write the results file."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--dds-seconds', type=float, default=20.0)
    parser.add_argument('--dds-rounds', type=int, default=3)
    parser.add_argument('--dds-priority', type=int, default=0, metavar='N',
                        help='also run the rounds with relay and node SCHED_FIFO at priority '
                             'N (chrt; root or CAP_SYS_NICE): the sensor pipeline ahead of '
                             'other work')
    parser.add_argument('--inline-seconds', type=float, default=60.0)
    parser.add_argument('--background-seconds', type=float, default=20.0)
    parser.add_argument('--only', choices=('replay', 'dds'),
                        help='run only this section and print it; the results file is '
                             'left as it is (it holds one complete run)')
    args = parser.parse_args()
    if args.only == 'replay':
        print('\n'.join(replay_lines(bench_replay(), bench_calibrators_alone())))
        return
    priorities = [0] + ([args.dds_priority] if args.dds_priority else [])
    if args.only == 'dds':
        for priority in priorities:
            rounds = bench_dds(args.dds_seconds, args.dds_rounds, priority)
            print('\n'.join(dds_lines(rounds, priority)))
        return
    started = time.perf_counter()
    inline = bench_processor_inline(args.inline_seconds)
    print('inline done', flush=True)
    background = bench_processor_background(args.background_seconds)
    print('background done', flush=True)
    dds = [(priority, bench_dds(args.dds_seconds, args.dds_rounds, priority))
           for priority in priorities]
    print('dds done', flush=True)
    replay = bench_replay()
    calibrators_alone = bench_calibrators_alone()
    print('replay done', flush=True)
    accuracy = bench_accuracy()
    write_results(inline, background, dds, replay, calibrators_alone, accuracy,
                  time.perf_counter() - started)
    print(RESULTS.read_text())


if __name__ == '__main__':
    main()
