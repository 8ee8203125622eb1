"""
Coverage-guided fuzzing of everything that reads bytes from outside: stream parsers, files.

Targets (atheris, libFuzzer underneath; each runs in its own process for ``--seconds``):

- ``calibration_file``: ``load_calibration`` on arbitrary bytes. Contract: it returns only
  applicable, finite calibrations or raises ``CalibrationFileError``; nothing else escapes,
  no input takes more than ``--timeout`` s or more than ``--rss-limit-mb`` of memory.
- ``inemo_v2`` and ``bodyguard``: the serial stream parsers on arbitrary bytes cut into
  arbitrary chunks. Contract: ``feed`` never raises, every frame it returns holds finite
  numbers, and the parser's buffer never exceeds its documented bound.

After the coverage-guided runs, a long random stream (``--stream-mib`` of random bytes with
valid frames spliced in, fed in random chunk sizes) goes through each stream parser while the
buffer size and the process RSS are tracked: memory stays bounded whatever a serial peer
sends. Results: ``bench/results/fuzz.md``. Needs ``atheris`` (bench/requirements-bench.txt).

Usage: ``python bench/fuzz_parsers.py [--seconds 120] [--targets calibration_file,...]``.
"""
import argparse
import json
import os
from pathlib import Path
import re
import resource
import shutil
import subprocess
import sys
import tempfile
import time
import traceback

import numpy as np

BENCH_DIR = Path(__file__).resolve().parent
REPO_ROOT = BENCH_DIR.parent
RESULTS_FILE = BENCH_DIR / 'results' / 'fuzz.md'
# Restarts after a hang or an out-of-memory stop, so one such input does not end the run.
MAX_RESTARTS = 5

# Tokens of the calibration-file YAML so mutations reach deep into the schema quickly.
CALIBRATION_FILE_TOKENS = (
    'version', 'metadata', 'accel', 'gyro', 'mag', 'complete', 'sensor', 'model', 'offset',
    'matrix', 'field', 'rms_residual', 'samples_used', 'offset_stddev', 'coverage',
    'status', 'reason', 'extra', 'true', 'false', 'null', '.inf', '-.inf', '.nan', 'ok',
    'rejected', 'full', 'sphere', 'axis', 'circle', 'ellipse', 'identity', '1e308',
    '1e-320', '&a', '*a', '!!binary', '!!python/object', '? ', ': ', '- ', '[', ']', '{',
    '}', ',', '\\n', '---', '...', '"\\xff"',
)


# ---------------------------------------------------------------- targets (child side)

def calibration_file_target(scratch_dir):
    """Return ``(one_input, seeds)`` for ``load_calibration`` on arbitrary file contents."""
    import numpy as np

    from calib3d_ros.estimation.calibration_model import CalibrationEstimate
    from calib3d_ros.storage.calibration_file import (
        CalibrationFileError, load_calibration, save_calibration)
    path = Path(scratch_dir) / 'calibration.yaml'

    def one_input(data):
        path.write_bytes(data)
        try:
            estimates = load_calibration(path)
        except CalibrationFileError:
            return
        for sensor, estimate in estimates.items():
            if not (isinstance(estimate, CalibrationEstimate) and estimate.accepted
                    and np.all(np.isfinite(estimate.offset))
                    and np.all(np.isfinite(estimate.matrix))):
                raise AssertionError(f'loader accepted an unusable {sensor} calibration')

    seed_path = Path(scratch_dir) / 'seed.yaml'
    save_calibration(seed_path, {
        'accel': CalibrationEstimate('accel', 'full', [0.1, -0.2, 0.05],
                                     np.diag([1.01, 0.99, 1.0]), 9.81, 0.01, 500,
                                     [1e-3] * 3, 0.8),
        'gyro': CalibrationEstimate('gyro', 'offset', [0.01, 0.0, -0.02], np.eye(3), 0.0),
        'mag': CalibrationEstimate('mag', 'ellipse', [1e-6, 2e-6],
                                   [[1.1, 0.02], [0.02, 0.9]], 2e-5, 1e-7, 300),
    }, metadata={'frame_id': 'imu_link', 'namespace': '/wrist'})
    valid = seed_path.read_bytes()
    # Hand-written hostile starting points: aliases (YAML's only way to make a small file
    # expand) and special floats in every numeric field.
    aliases = (b'version: 1\nmetadata:\n  a: &a [1.0, 1.0, 1.0]\n  b: &b [*a, *a, *a]\n'
               b'accel: {sensor: accel, model: full, offset: *a, matrix: *b, field: 9.8}\n'
               b'complete: true\n')
    specials = []
    block = ('sensor: accel, model: full, offset: [0.1, 0.2, 0.3], matrix: [[1.0, 0.0, 0.0], '
             '[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], field: 9.8, rms_residual: 0.01, '
             'samples_used: 12, coverage: 0.5, offset_stddev: [0.01, 0.01, 0.01]')
    for number in ('0.1', '1.0', '9.8', '0.01', '12', '0.5'):
        for value in ('.inf', '-.inf', '.nan', '1e999', '-1'):
            specials.append(('version: 1\naccel: {' + block.replace(number, value, 1)
                             + '}\ncomplete: true\n').encode())
    return one_input, [valid, aliases] + specials


class BufferWatch:
    """
    The largest parser buffer seen, kept in a file as it grows.

    libFuzzer ends the process without running atexit handlers, so the figure is written
    whenever it grows (rarely) rather than at the end.
    """

    def __init__(self, scratch_dir):
        """Watch into ``scratch_dir/max_buffer``."""
        self.path = Path(scratch_dir) / 'max_buffer'
        self.largest = int(self.path.read_text()) if self.path.exists() else 0

    def feed_all(self, provider, parser):
        """Feed the rest of the fuzz input to ``parser`` in fuzz-chosen chunk sizes."""
        outputs = []
        while provider.remaining_bytes():
            size = provider.ConsumeIntInRange(1, 600)
            outputs.extend(parser.feed(provider.ConsumeBytes(size)))
            if parser.buffered > self.largest:
                self.largest = parser.buffered
                self.path.write_text(str(self.largest))
                if parser.buffered > parser.max_buffer:
                    raise AssertionError(f'buffer grew to {parser.buffered} bytes, bound '
                                         f'{parser.max_buffer}')
        return outputs


def inemo_v2_target(scratch_dir):
    """Return ``(one_input, seeds)`` for the UM1017 parser and the host session behind it."""
    import atheris

    from calib3d_ros.protocols import inemo_v2
    watch = BufferWatch(scratch_dir)
    modes = (None, inemo_v2.OutMode(inemo_v2.SELECT_ALL_SENSORS, True, 100),
             inemo_v2.OutMode(inemo_v2.SELECT_ACCEL | inemo_v2.SELECT_MAG, True, 50))

    def one_input(data):
        provider = atheris.FuzzedDataProvider(data)
        mode = modes[provider.ConsumeIntInRange(0, len(modes) - 1)]
        parser = inemo_v2.StreamParser(mode=mode)
        session = inemo_v2.HostSession()
        streaming = provider.ConsumeBool()
        if streaming:
            session.state = 'streaming'
        else:
            session.poll(0.0)
        for index, frame in enumerate(watch.feed_all(provider, parser)):
            if len(frame.payload) + 1 > 255:
                raise AssertionError('parser returned a frame longer than the protocol allows')
            try:
                sample = session.handle(frame, 0.01 * index)
            except inemo_v2.ProtocolError:
                continue
            session.poll(0.01 * index)
            if sample is None:
                continue
            if not isinstance(sample, inemo_v2.DataSample):
                raise AssertionError(f'session returned {type(sample).__name__}')
            if (frame.control, frame.message_id) != (inemo_v2.CONTROL_DATA,
                                                     inemo_v2.MSG_START_ACQUISITION):
                raise AssertionError(f'frame 0x{frame.control:02x} 0x{frame.message_id:02x} '
                                     'was decoded as sensor data')

    mode = modes[1]
    stream = b''.join(inemo_v2.encode_data_frame(mode, counter, accel=(1, 2, 3),
                                                 gyro=(-4, 5, -6), mag=(7, -8, 9),
                                                 pressure=1000, temperature=250)
                      for counter in range(5))
    handshake = bytes([inemo_v2.CONTROL_ACK, 1, inemo_v2.MSG_STOP_ACQUISITION,
                       inemo_v2.CONTROL_NACK, 2, inemo_v2.MSG_CONNECT, 5])
    return one_input, [b'\x01\x01' + stream, b'\x00\x00' + handshake + stream,
                       b'\x02\x01' + stream[:40] + b'\xff' * 7 + stream]


def bodyguard_target(scratch_dir):
    """Return ``(one_input, seeds)`` for the Bodyguard parser."""
    import atheris

    from calib3d_ros.protocols import bodyguard
    watch = BufferWatch(scratch_dir)
    sample_types = (bodyguard.ImuSample, bodyguard.CompassSample, bodyguard.StatusSample)

    def one_input(data):
        provider = atheris.FuzzedDataProvider(data)
        parser = bodyguard.StreamParser()
        for sample in watch.feed_all(provider, parser):
            if not isinstance(sample, sample_types):
                raise AssertionError(f'parser returned {type(sample).__name__}')

    stream = b''.join(
        bodyguard.encode_imu(n, (2048, 2100, 3000), (1900, 2000, 2100))
        + (bodyguard.encode_compass(n, 120, -340, n) if n % 3 == 0 else b'')
        for n in range(6)) + bodyguard.encode_status(0, 12, 1, 100, 10, 24.5)
    return one_input, [b'\x10' + stream, b'\x03' + stream[:20] + b'\xaa\x55' + stream]


TARGET_FACTORIES = {
    'calibration_file': calibration_file_target,
    'inemo_v2': inemo_v2_target,
    'bodyguard': bodyguard_target,
}


class FailureLog:
    """
    Distinct failures of a target, by the place they were raised, kept in a file.

    libFuzzer stops at the first crash; catching failures here lets one run count every
    distinct bug (and how many inputs hit it) instead of the first only. Hangs and memory
    blow-ups still stop the run through libFuzzer's own timeout and RSS limit.
    """

    def __init__(self, scratch_dir):
        """Log into ``scratch_dir/failures.json``."""
        self.path = Path(scratch_dir) / 'failures.json'
        # A restarted run (after a hang or an out-of-memory stop) adds to what was found.
        self.failures = json.loads(self.path.read_text()) if self.path.exists() else {}
        self._written_at = 0.0

    def guard(self, one_input):
        """Return ``one_input`` wrapped so that an exception is logged, not raised."""
        def guarded(data):
            try:
                one_input(data)
            except Exception as error:  # noqa: B902 - any escape is a finding to record
                self.record(error, data)
        return guarded

    def record(self, error, data):
        """Count ``error`` under its raise site; save the first input that caused it."""
        site = traceback.extract_tb(error.__traceback__)[-1]
        key = f'{type(error).__name__} at {Path(site.filename).name}:{site.lineno}'
        entry = self.failures.setdefault(key, {'count': 0, 'message': str(error)[:300],
                                               'first_input': repr(bytes(data[:400]))})
        entry['count'] += 1
        # A new failure is written at once; counts at most once a second (to stay fast).
        if entry['count'] == 1 or time.monotonic() - self._written_at > 1.0:
            self.path.write_text(json.dumps(self.failures, indent=1))
            self._written_at = time.monotonic()


def run_child(args):
    """Fuzz one target under libFuzzer until ``--seconds`` pass (this call never returns)."""
    import atheris
    scratch = args.scratch
    with atheris.instrument_imports(include=['calib3d_ros', 'yaml']):
        one_input, seeds = TARGET_FACTORIES[args.child](scratch)
    corpus = Path(scratch) / 'corpus'
    if not corpus.is_dir():
        corpus.mkdir()
        for index, seed in enumerate(seeds):
            (corpus / f'seed{index}').write_bytes(seed)
    libfuzzer_args = [sys.argv[0], str(corpus),
                      f'-max_total_time={int(args.seconds)}', f'-timeout={args.timeout}',
                      f'-rss_limit_mb={args.rss_limit_mb}', '-max_len=8192',
                      f'-artifact_prefix={args.artifacts}/{args.child}-',
                      '-print_final_stats=1']
    if args.child == 'calibration_file':
        dictionary = Path(scratch) / 'tokens.dict'
        dictionary.write_text(''.join(json.dumps(t) + '\n' for t in CALIBRATION_FILE_TOKENS))
        libfuzzer_args.append(f'-dict={dictionary}')
    atheris.Setup(libfuzzer_args, FailureLog(scratch).guard(one_input))
    atheris.Fuzz()


def _scratch_root():
    # The calibration-file target writes a file per example: keep that in memory if we can.
    return '/dev/shm' if os.path.isdir('/dev/shm') else None


# ---------------------------------------------------------------- long random streams

# Recognisable values of the valid frames spliced into hostile streams (big-endian s16 for
# UM1017), so that frames found by chance in random bytes are not counted as recovered.
SPLICED_INEMO_ACCEL = b'\x00\x01\x00\x02\x00\x03'
SPLICED_BODYGUARD_ACCEL = (2048, 2048, 3000)


def _inemo_frames(rng, count):
    from calib3d_ros.protocols import inemo_v2
    mode = inemo_v2.OutMode(inemo_v2.SELECT_ALL_SENSORS, True, 100)
    start = int(rng.integers(0, 0xFFFF))
    return [inemo_v2.encode_data_frame(mode, start + n, accel=(1, 2, 3), gyro=(4, 5, 6),
                                       mag=(7, 8, 9), pressure=1000, temperature=250)
            for n in range(count)]


def _bodyguard_frames(rng, count):
    from calib3d_ros.protocols import bodyguard
    start = int(rng.integers(0, 0xFFFF))
    return [bodyguard.encode_imu(start + n, SPLICED_BODYGUARD_ACCEL, (2000, 2000, 2000))
            for n in range(count)]


def _stream_block(kind, parser_name, rng, size):
    """Return ``(bytes, valid frames spliced in)`` of one block of a hostile stream."""
    frames = (_inemo_frames if parser_name == 'inemo_v2' else _bodyguard_frames)(rng, 8)
    if kind == 'random':
        # A burst of consecutive frames, as a board sends them, somewhere in the noise.
        noise = rng.integers(0, 256, size=size, dtype=np.uint8).tobytes()
        position = int(rng.integers(0, size))
        return noise[:position] + b''.join(frames) + noise[position:], len(frames)
    if kind == 'headers':
        # Frame starts that announce the longest frame and never finish: the worst case for
        # a parser that waits for the rest of a frame.
        header = (b'\x40\xff\x52' if parser_name == 'inemo_v2'
                  else b'\xaa\x55\x01\x01\x00\x00\x40')
        return header * (size // len(header)), 0
    # 'flipped': valid frames with random bit errors, as a noisy cable delivers them.
    stream = bytearray(b''.join(frames * (size // (8 * len(frames[0])) + 1))[:size])
    flips = rng.integers(0, len(stream), size=max(1, len(stream) // 200))
    for position in flips:
        stream[position] ^= 1 << int(rng.integers(0, 8))
    return bytes(stream), None


def long_stream_run(parser_name, kind, mebibytes, seed):
    """Feed ``mebibytes`` of a hostile stream in random chunks; return buffer and memory use."""
    if parser_name == 'inemo_v2':
        from calib3d_ros.protocols.inemo_v2 import StreamParser
    else:
        from calib3d_ros.protocols.bodyguard import StreamParser
    rng = np.random.default_rng(seed)
    parser = StreamParser()
    total = int(mebibytes * 2**20)
    fed = outputs = spliced = recovered = 0
    largest = 0
    rss_start = None
    started = time.monotonic()
    while fed < total:
        block, frames = _stream_block(kind, parser_name, rng, 65536)
        spliced += frames or 0
        position = 0
        while position < len(block):
            size = int(rng.integers(1, 4097))
            decoded = parser.feed(block[position:position + size])
            outputs += len(decoded)
            recovered += sum(_is_spliced_frame(parser_name, item) for item in decoded)
            largest = max(largest, parser.buffered)
            position += size
        fed += len(block)
        if rss_start is None:
            rss_start = _max_rss_mib()
    elapsed = time.monotonic() - started
    return {
        'parser': parser_name, 'stream': kind, 'mib': round(fed / 2**20, 1),
        'mib_per_s': round(fed / 2**20 / elapsed, 2), 'frames_out': outputs,
        'valid_frames_spliced': spliced if kind == 'random' else None,
        'valid_frames_recovered': recovered if kind == 'random' else None,
        'max_buffer_bytes': largest, 'buffer_bound_bytes': parser.max_buffer,
        'max_rss_growth_mib': round(_max_rss_mib() - rss_start, 2),
    }


def _is_spliced_frame(parser_name, item):
    if parser_name == 'inemo_v2':
        return getattr(item, 'kind', None) == 'data' and item.payload[2:8] == SPLICED_INEMO_ACCEL
    return getattr(item, 'accel', None) == SPLICED_BODYGUARD_ACCEL


def _max_rss_mib():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


# ---------------------------------------------------------------- YAML alias expansion

def alias_expansion_file(depth):
    """
    Return a calibration file whose offset is ``depth`` levels of nine-fold aliases.

    The text grows by one short line per level, the list it denotes nine-fold: safe_load
    shares the aliased lists, but anything that walks the result (numpy here) visits 9**depth
    numbers. The anchors sit in ``metadata``, which accepts any mapping.
    """
    lines = ['version: 1', 'metadata:', '  l0: &l0 [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]']
    for level in range(1, depth):
        lines.append(f'  l{level}: &l{level} [' + ', '.join([f'*l{level - 1}'] * 9) + ']')
    lines.append(f'accel: {{sensor: accel, model: full, offset: *l{depth - 1}, '
                 'matrix: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], field: 9.8}')
    lines.append('complete: true')
    return ('\n'.join(lines) + '\n').encode()


def run_alias_child(depth, scratch):
    """Load one alias-expansion file; print its size, load time, peak RSS and outcome."""
    from calib3d_ros.storage.calibration_file import CalibrationFileError, load_calibration
    path = Path(scratch) / f'aliases_{depth}.yaml'
    path.write_bytes(alias_expansion_file(depth))
    rss_before = _max_rss_mib()
    started = time.monotonic()
    try:
        load_calibration(path)
        outcome = 'loaded'
    except CalibrationFileError as error:
        outcome = f'refused: {str(error).split(": ", 1)[1]}'
    except Exception as error:  # noqa: B902 - reporting what escapes is the point
        outcome = f'{type(error).__name__} escaped: {error}'
    print(json.dumps({'depth': depth, 'file_bytes': path.stat().st_size,
                      'elements': 9 ** depth, 'seconds': round(time.monotonic() - started, 2),
                      'rss_growth_mib': round(_max_rss_mib() - rss_before, 1),
                      'outcome': outcome[:160]}))


def alias_expansion_runs(depths, args):
    """Run ``run_alias_child`` per depth in a fresh process; return the parsed results."""
    env = dict(os.environ, PYTHONPATH=str(REPO_ROOT) + os.pathsep
               + os.environ.get('PYTHONPATH', ''))
    results = []
    with tempfile.TemporaryDirectory(prefix='fuzz_aliases_') as scratch:
        for depth in depths:
            command = [sys.executable, str(Path(__file__).resolve()), '--alias-child',
                       str(depth), '--scratch', scratch]
            try:
                result = subprocess.run(command, env=env, capture_output=True, text=True,
                                        timeout=300)
            except subprocess.TimeoutExpired:
                results.append({'depth': depth, 'outcome': 'still running after 300 s'})
                continue
            lines = [line for line in result.stdout.splitlines() if line.startswith('{')]
            results.append(json.loads(lines[-1]) if lines else {
                'depth': depth, 'outcome': f'process died (exit {result.returncode})'})
    return results


# ---------------------------------------------------------------- orchestration

def fuzz_target(name, args, artifacts):
    """
    Fuzz one target for ``args.seconds``; return its figures parsed from libFuzzer's output.

    A hang or an out-of-memory input stops libFuzzer: the stop is recorded and the target
    restarted on the corpus found so far (at most ``MAX_RESTARTS`` times) for the time left.
    """
    started = time.monotonic()
    scratch = Path(tempfile.mkdtemp(prefix=f'fuzz_{name}_', dir=_scratch_root()))
    env = dict(os.environ, PYTHONPATH=str(REPO_ROOT) + os.pathsep
               + os.environ.get('PYTHONPATH', ''))
    examples, coverage, stops, logs = 0, 0, [], []
    while len(stops) <= MAX_RESTARTS:
        remaining = args.seconds - (time.monotonic() - started)
        if remaining < 1.0:
            break
        command = [sys.executable, str(Path(__file__).resolve()), '--child', name,
                   '--seconds', str(remaining), '--timeout', str(args.timeout),
                   '--rss-limit-mb', str(args.rss_limit_mb), '--artifacts', str(artifacts),
                   '--scratch', str(scratch)]
        result = subprocess.run(command, env=env, capture_output=True, text=True,
                                timeout=remaining + 300)
        output = result.stdout + result.stderr
        logs.append(output)
        executed = re.findall(r'stat::number_of_executed_units:\s*(\d+)', output)
        progress = re.findall(r'^#(\d+)\s', output, re.MULTILINE)
        examples += int(executed[-1]) if executed else int(progress[-1]) if progress else 0
        edges = re.findall(r'cov: (\d+)', output)
        coverage = max([coverage] + [int(e) for e in edges])
        if result.returncode == 0:
            break
        special = re.findall(r'ERROR: libFuzzer: (.+)', output)
        exception = re.findall(r'^(\w+(?:Error|Exception)\b.*)$', output, re.MULTILINE)
        stops.append(special[-1].strip() if special else exception[-1] if exception
                     else f'exit {result.returncode}')
    (artifacts / f'{name}.log').write_text('\n'.join(logs))
    failures_file = scratch / 'failures.json'
    failures = json.loads(failures_file.read_text()) if failures_file.exists() else {}
    max_buffer_file = scratch / 'max_buffer'
    max_buffer = int(max_buffer_file.read_text()) if max_buffer_file.exists() else None
    shutil.rmtree(scratch, ignore_errors=True)
    return {
        'target': name,
        'examples': examples,
        'seconds': round(time.monotonic() - started, 1),
        'coverage_edges': coverage,
        'stops': stops,
        'failures': failures,
        'max_buffer_bytes': max_buffer,
    }


def write_report(fuzz_results, stream_results, alias_results, args, path):
    """Write the fuzzing and long-stream tables to ``path``."""
    lines = [
        '# Fuzzing: stream parsers and the calibration-file loader',
        '',
        f'Generated by `python bench/fuzz_parsers.py --seconds {args.seconds:g}` on '
        f'{time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())} with atheris (libFuzzer, '
        f'coverage-guided), per-input timeout {args.timeout} s, RSS limit '
        f'{args.rss_limit_mb} MiB, inputs up to 8192 bytes.',
        '',
        '| target | examples run | time | coverage (edges) | distinct failures | '
        'hangs / out of memory | max parser buffer |',
        '|---|---|---|---|---|---|---|',
    ]
    for result in fuzz_results:
        buffer = ('n/a' if result['max_buffer_bytes'] is None
                  else f'{result["max_buffer_bytes"]} bytes')
        stopped = '; '.join(result['stops']) + ' (restarted)' if result['stops'] else 'none'
        lines.append(f'| {result["target"]} | {result["examples"]} | {result["seconds"]:.0f} s '
                     f'| {result["coverage_edges"]} | {len(result["failures"])} | {stopped} '
                     f'| {buffer} |')
    details = [(result['target'], key, entry) for result in fuzz_results
               for key, entry in result['failures'].items()]
    if details:
        lines += ['', '| target | failure (raise site) | inputs (within 1 s of the end) | '
                  'message | first input (start) |', '|---|---|---|---|---|']
        for target, key, entry in details:
            message = entry['message'].replace('|', '/').replace('\n', ' ')
            shown = entry['first_input'][:160].replace('|', '/').replace('`', "'")
            lines.append(f'| {target} | {key} | {entry["count"]} | {message} | `{shown}` |')
    lines += [
        '',
        'Failures: an exception other than the documented one, or a broken invariant (a '
        'frame or sample of the wrong kind, a buffer above its bound, a calibration that is '
        'not finite), counted per raise site and the run goes on. A hang over the timeout or '
        'memory over the RSS limit stops libFuzzer: it is listed and the target restarted on '
        'its corpus. Max parser buffer: '
        'the largest `buffered` seen after any `feed` call.',
        '',
        f'## Long hostile streams ({args.stream_mib:g} MiB each, random chunks of 1..4096 '
        'bytes)',
        '',
        '| parser | stream | MiB | MiB/s | frames out | valid frames spliced in / recovered | '
        'max buffer (bound) | max RSS growth |',
        '|---|---|---|---|---|---|---|---|',
    ]
    for result in stream_results:
        spliced = result['valid_frames_spliced']
        lines.append(
            f'| {result["parser"]} | {result["stream"]} | {result["mib"]} | '
            f'{result["mib_per_s"]} | {result["frames_out"]} | '
            f'{"n/a" if spliced is None else spliced} / '
            f'{"n/a" if spliced is None else result["valid_frames_recovered"]} | '
            f'{result["max_buffer_bytes"]} '
            f'({result["buffer_bound_bytes"]}) bytes | {result["max_rss_growth_mib"]} MiB |')
    lines += [
        '',
        'Streams: `random` = uniform random bytes with a burst of 8 valid frames spliced in '
        'at a random place of every 64 KiB; `headers` = frame starts announcing the longest '
        'frame, never completed; `flipped` = valid frames with one bit error per 200 bytes.',
        '',
    ]
    if alias_results:
        lines += [
            '## YAML alias expansion in a calibration file',
            '',
            '`yaml.safe_load` executes no code, but aliases let a few hundred bytes denote a '
            'list of 9**depth numbers (see `alias_expansion_file`). Each depth loaded in a '
            'fresh process:',
            '',
            '| depth | file size | numbers denoted | load time | RSS growth | outcome |',
            '|---|---|---|---|---|---|',
        ]
        for result in alias_results:
            lines.append(f'| {result["depth"]} | {result.get("file_bytes", "")} bytes | '
                         f'{result.get("elements", "")} | {result.get("seconds", "")} s | '
                         f'{result.get("rss_growth_mib", "")} MiB | '
                         f'{result["outcome"].replace("|", "/")} |')
        lines.append('')
    lines += [
        'Raw figures:', '', '```json',
        json.dumps({'fuzz': fuzz_results, 'streams': stream_results,
                    'aliases': alias_results}, indent=1), '```', '']
    path.write_text('\n'.join(lines))


def build_parser():
    """Return the command-line parser (orchestrator and child)."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    parser.add_argument('--seconds', type=float, default=120.0,
                        help='coverage-guided fuzzing time per target (default 120)')
    parser.add_argument('--targets', default=','.join(TARGET_FACTORIES),
                        help='comma-separated targets (default: all available)')
    parser.add_argument('--timeout', type=int, default=10, help='seconds per input')
    parser.add_argument('--stream-mib', type=float, default=4.0,
                        help='MiB of each long hostile stream per parser (0: skip)')
    parser.add_argument('--rss-limit-mb', type=int, default=2048)
    parser.add_argument('--output', type=Path, default=RESULTS_FILE)
    parser.add_argument('--child', choices=sorted(TARGET_FACTORIES), help=argparse.SUPPRESS)
    parser.add_argument('--artifacts', help=argparse.SUPPRESS)
    parser.add_argument('--scratch', help=argparse.SUPPRESS)
    parser.add_argument('--alias-child', type=int, help=argparse.SUPPRESS)
    parser.add_argument('--alias-depths', default='5,6,7,8,9',
                        help='depths of the YAML alias-expansion files to load (empty: skip)')
    return parser


def main(argv=None):
    """Fuzz every selected target and write the results file; return 1 on any failure."""
    args = build_parser().parse_args(argv)
    if args.alias_child:
        run_alias_child(args.alias_child, args.scratch)
        return 0
    if args.child:
        run_child(args)
        return 0
    try:
        import atheris  # noqa: F401 - only checking that it is installed
    except ImportError:
        print('fuzz_parsers: atheris is not installed: pip install -r '
              'bench/requirements-bench.txt', file=sys.stderr)
        return 2
    targets = [t for t in args.targets.split(',') if t]
    unknown = [t for t in targets if t not in TARGET_FACTORIES]
    if unknown:
        print(f'fuzz_parsers: unknown target {unknown[0]!r}; choose from '
              + ', '.join(TARGET_FACTORIES), file=sys.stderr)
        return 2
    artifacts = Path(tempfile.mkdtemp(prefix='fuzz_artifacts_'))
    fuzz_results = []
    for name in targets:
        print(f'fuzz_parsers: {name} for {args.seconds:g} s', flush=True)
        fuzz_results.append(fuzz_target(name, args, artifacts))
        print(json.dumps(fuzz_results[-1]), flush=True)
    stream_results = []
    for parser_name in ('inemo_v2', 'bodyguard'):
        for kind in ('random', 'headers', 'flipped'):
            if args.stream_mib > 0:
                print(f'fuzz_parsers: {args.stream_mib:g} MiB {kind} stream into {parser_name}',
                      flush=True)
                stream_results.append(long_stream_run(parser_name, kind, args.stream_mib, 7))
                print(json.dumps(stream_results[-1]), flush=True)
    depths = [int(d) for d in args.alias_depths.split(',') if d]
    if depths:
        print(f'fuzz_parsers: YAML alias expansion, depths {depths}', flush=True)
    alias_results = alias_expansion_runs(depths, args)
    for result in alias_results:
        print(json.dumps(result), flush=True)
    args.output.parent.mkdir(parents=True, exist_ok=True)
    write_report(fuzz_results, stream_results, alias_results, args, args.output)
    print(f'fuzz_parsers: wrote {args.output}; logs and crash inputs in {artifacts}')
    return int(any(r['stops'] or r['failures'] for r in fuzz_results))


if __name__ == '__main__':
    sys.exit(main())
