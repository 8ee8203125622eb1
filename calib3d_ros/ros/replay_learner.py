"""
A replay's learning on a second core, with the same bytes out as learning inline.

Inline, a replay learns between the messages (sample windows, static detection, refits:
about half of its time), and every fit accepted after message i applies from message
i + 1. Here the replay's processor ``follow``s: it screens each message, forwards what it
accepted (and the commands that change learning) to a forked copy of itself, and applies
a message only once that copy has learnt from every message before it. The copy runs
the same code on the same samples, so it applies what inline learning would have, and
tells the parent after each message whenever that changes (the estimates, compared by
identity), together with the ``/diagnostics`` statuses whenever the parent asks. The
parent applies each message with what the copy applied at it: the outputs are the same
bytes (a test compares them on every bag).

The parent's side is ``ForkedLearner``; the messages it forwards go in groups
``(tag, items)``: once the copy has learnt from a group, what it applies holds from
message ``tag`` on. An item is one of ``CalibrationProcessor.learn_forwarded``'s, or
``('statuses', screening, now_s, receive_times)``, answered with the statuses, or
``('finish', screening)``, answered with the replay's outcome and the end of the copy.

``os.fork`` is only safe in a process with a single thread: a process that holds others
(middleware threads, a pool's) learns inline (``can_fork``). A copy that fails, ends or
stops answering raises ``LearnerFailed``; the caller then replays inline.
"""
from multiprocessing.connection import Connection
import math
import os
import signal
import socket
import traceback

# Groups the copy learns between two reports of how far it got (it also reports before it
# waits for more, so the parent never waits on a report that is not coming).
REPORT_EVERY_GROUPS = 64
# Silence from the copy that means it hangs.
SILENCE_TIMEOUT_S = 60.0


class LearnerFailed(Exception):
    """The learning copy died, raised or stopped answering: its results are unknown."""


def can_fork():
    """Return True when this process may fork its replay learner (Linux, one thread)."""
    if not hasattr(os, 'fork'):
        return False
    try:
        # Native threads too (the middleware's): threading.active_count sees Python's only.
        return len(os.listdir('/proc/self/task')) == 1
    except OSError:
        return False


class ForkedLearner:
    """The parent's side: fork the copy, forward groups, take its reports in order."""

    def __init__(self, processor, outcome):
        """
        Fork the copy of ``processor`` (before it follows) that learns what is forwarded.

        ``outcome(processor)`` makes, in the copy at the end, what ``finish`` returns.
        """
        parent_socket, child_socket = socket.socketpair()
        pid = os.fork()
        if pid == 0:
            parent_socket.close()
            _run_copy(Connection(child_socket.detach()), processor, outcome)
        child_socket.close()
        self.pid = pid
        self._connection = Connection(parent_socket.detach())
        self._processor = processor
        # The copy has learnt every group tagged up to this (none yet).
        self.passed = -1
        self._estimates = []
        self._statuses = []
        self._outcome = None
        self._finished = False

    def send(self, groups):
        """Forward ``groups`` (a list of ``(tag, items)``)."""
        try:
            self._connection.send(groups)
        except OSError as error:
            raise LearnerFailed(f'the learning copy ended: {error}') from None

    def poll(self):
        """Take the reports that have arrived, without waiting."""
        while not self._finished and self._connection.poll(0):
            self._receive()

    def wait_passed(self, tag):
        """Wait until the copy has learnt every group tagged up to ``tag``."""
        while self.passed < tag:
            self._receive()

    def adopt_until(self, index):
        """Apply here what the copy applied at message ``index`` (already reported)."""
        estimates = self._estimates
        while estimates and estimates[0][0] <= index:
            self._processor.adopt(estimates.pop(0)[1])

    def statuses(self):
        """Return the statuses the copy took for the next ``statuses`` item (waiting)."""
        while not self._statuses:
            if self._finished:
                raise LearnerFailed('the learning copy sent fewer statuses than asked for')
            self._receive()
        return self._statuses.pop(0)

    def finish(self):
        """Wait for the copy's end; apply its last calibration and return its outcome."""
        while not self._finished:
            self._receive()
        self.adopt_until(float('inf'))
        self.close()
        return self._outcome

    def close(self):
        """End the copy (killed unless it finished) and collect it."""
        if self.pid is None:
            return
        pid, self.pid = self.pid, None
        self._connection.close()
        try:
            # A copy that finished is ending by itself; any other is stopped.
            if not self._finished:
                os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
        except (ChildProcessError, ProcessLookupError):
            pass

    def _receive(self):
        try:
            if not self._connection.poll(SILENCE_TIMEOUT_S):
                raise LearnerFailed('the learning copy sent nothing for '
                                    f'{SILENCE_TIMEOUT_S:.0f} s')
            reports = self._connection.recv()
        except (EOFError, OSError) as error:
            raise LearnerFailed(f'the learning copy ended ({type(error).__name__})') from None
        for kind, *payload in reports:
            if kind == 'passed':
                self.passed = payload[0]
            elif kind == 'estimates':
                self._estimates.append((payload[0], payload[1]))
            elif kind == 'statuses':
                self._statuses.append(payload[0])
            elif kind == 'finished':
                # (Having learnt everything.)
                self._outcome, self._finished, self.passed = payload[0], True, math.inf
            else:
                raise LearnerFailed(f'the learning copy failed:\n{payload[0]}')


def _run_copy(connection, processor, outcome):
    """Learn in the forked copy until told to finish; never return (os._exit)."""
    code = 0
    try:
        _learn(connection, processor, outcome)
    except BaseException:  # noqa: B902 - whatever ends the copy, the parent must hear of it
        code = 1
        try:
            connection.send([('failed', traceback.format_exc())])
        except (OSError, ValueError):
            pass
    finally:
        # Not the parent's code after the fork: no atexit, no flushing of its buffers.
        os._exit(code)


def _learn(connection, processor, outcome):
    applied = processor.applied_state()
    reports = []
    since_report = 0
    while True:
        if reports and not connection.poll(0):
            # About to wait for the parent: first tell it all there is.
            connection.send(reports)
            reports, since_report = [], 0
        for tag, items in connection.recv():
            for item in items:
                kind = item[0]
                if kind == 'statuses':
                    with processor.screened_as(item[1]):
                        reports.append(('statuses', processor.diagnostic_statuses(
                            item[2], item[3])))
                elif kind == 'finish':
                    with processor.screened_as(item[1]):
                        reports.append(('finished', outcome(processor)))
                    connection.send(reports)
                    return
                else:
                    processor.learn_forwarded(item)
            now = processor.applied_state()
            changed = {sensor: state[1] for sensor, state in now.items()
                       if any(a is not b for a, b in zip(state, applied[sensor]))}
            applied = now
            if changed:
                reports.append(('estimates', tag, changed))
            since_report += 1
            if since_report >= REPORT_EVERY_GROUPS:
                reports.append(('passed', tag))
                connection.send(reports)
                reports, since_report = [], 0
        if reports or since_report:
            reports.append(('passed', tag))
