"""
The live node's learner, in a process of its own below the message path's priority.

Learning (sample windows, static detection, refits) is Python that holds the interpreter
lock for most of its run. In a thread beside the message path it delayed messages: the
executor waited for the lock each time it woke (p99 of the node's hop 3.1 ms against
2.1 ms with learning switched off). Here it runs in a child interpreter, so the message
path never waits for it, and the child lowers its own scheduling class, so on a busy
machine the kernel runs the message path first.

The parent (``CalibrationProcessor`` with ``background=True``) sends batches of queued
samples and the commands that change learning state, in order, over one socket pair; the
child drains each batch through the same ``CalibrationProcessor._drain`` as replay and
sends back what ``_publish_accepted`` saw, status snapshots, error counts and an
acknowledgement per batch. Messages are tuples, pickled by ``multiprocessing.connection``.

The child is started with ``python -m calib3d_ros.ros.learner_process FD`` rather than by
``multiprocessing``: a spawned child would import the node's own ``__main__`` (rclpy and
the message packages) and a forked one would inherit the middleware's threads.
"""
from collections import deque
from multiprocessing.connection import Connection
import os
import select
import signal
import socket
import subprocess
import sys
import time

# Batches the parent may have sent and not had acknowledged: bounded (about 80 kB), so the
# socket's buffer (about 200 kB) never fills and a send never blocks the node.
MAX_BATCHES_IN_FLIGHT = 8
# How the child runs below the message path (the node's learner_priority). 'idle'
# (SCHED_IDLE) takes only CPU time no other task wants; the kernel places a waking message
# path on a core that runs only such work as on a free one, and preempts it at once. The
# node's hop p99 was 1.80-1.93 ms against 2.35-2.40 ms with 'batch' (SCHED_BATCH at nice
# 19) in alternating DDS rounds (README). 'batch' keeps about 1.5 % of a saturated core
# where 'idle' gets 0.3 %. An unprivileged process cannot go back from SCHED_IDLE, so the
# choice is made once, at the start.
LEARNER_PRIORITIES = ('idle', 'batch')
DEFAULT_LEARNER_PRIORITY = 'idle'
LEARNER_NICE = 19
STOP_TIMEOUT_S = 5.0


class LearnerProcess:
    """Parent-side handle of the learner child: start, send, receive, stop."""

    def __init__(self, init_message, priority=DEFAULT_LEARNER_PRIORITY):
        """
        Start the child and hand it ``init_message`` (its parameters and estimates).

        ``priority`` is one of LEARNER_PRIORITIES.
        """
        if priority not in LEARNER_PRIORITIES:
            raise ValueError(f'learner priority must be one of {LEARNER_PRIORITIES}, '
                             f'not {priority!r}')
        parent_socket, child_socket = socket.socketpair()
        env = dict(os.environ)
        # The child imports what this interpreter can import (tests put test/ on the path).
        env['PYTHONPATH'] = os.pathsep.join(
            [path for path in sys.path if isinstance(path, str) and path]
            + [env.get('PYTHONPATH', '')])
        self._process = subprocess.Popen(
            [sys.executable, '-m', 'calib3d_ros.ros.learner_process',
             str(child_socket.fileno()), priority],
            pass_fds=(child_socket.fileno(),), env=env, stdin=subprocess.DEVNULL)
        child_socket.close()
        # The connection takes the descriptor over (and closes it).
        self._connection = Connection(parent_socket.detach())
        # Connection.poll builds a selector per call (tens of microseconds): poll the socket.
        self._readable = select.poll()
        self._readable.register(self._connection.fileno(), select.POLLIN)
        self._in_flight = deque()
        self.send(init_message)

    @property
    def pid(self):
        """Return the child's process id."""
        return self._process.pid

    def alive(self):
        """Return True while the child runs."""
        return self._process.poll() is None

    @property
    def exit_code(self):
        """Return the child's exit code (None while it runs)."""
        return self._process.poll()

    def send(self, message):
        """Send one message; return False when the child is gone."""
        try:
            self._connection.send(message)
        except OSError:
            return False
        return True

    @property
    def batches_in_flight(self):
        """Return how many batches were sent and not acknowledged yet."""
        return len(self._in_flight)

    @property
    def samples_in_flight(self):
        """Return how many samples were sent and not acknowledged yet."""
        return sum(self._in_flight)

    def can_take_batch(self):
        """Return True when one more batch fits the in-flight bound."""
        return len(self._in_flight) < MAX_BATCHES_IN_FLIGHT

    def send_batch(self, items):
        """Send queued samples; return False when the child is gone."""
        if not self.send(('samples', items)):
            return False
        self._in_flight.append(len(items))
        return True

    def receive(self, timeout=0.0):
        """Return the messages the child has sent so far (waiting up to ``timeout`` s)."""
        messages = []
        try:
            while self._readable.poll(0 if messages else int(timeout * 1000)):
                message = self._connection.recv()
                if message[0] == 'results':
                    for _ in range(message[1]):
                        self._in_flight.popleft()
                messages.append(message)
        except (EOFError, OSError):
            pass
        return messages

    def stop(self):
        """Ask the child to finish; return its last messages (after its final drain)."""
        messages = []
        if self.send(('stop',)):
            deadline = time.monotonic() + STOP_TIMEOUT_S
            while time.monotonic() < deadline:
                received = self.receive(timeout=0.05)
                messages.extend(received)
                if any(message[0] == 'stopped' for message in received) or not self.alive():
                    break
        self.kill()
        return messages

    def kill(self):
        """End the child now and release the socket."""
        if self.alive():
            self._process.kill()
        try:
            self._process.wait(timeout=STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            pass
        self._connection.close()


def _lower_priority(priority):
    """Put every thread of this process under ``priority`` (LEARNER_PRIORITIES)."""
    # Inherited from a node started with chrt: a learner at the node's real-time priority
    # would preempt the message path it is meant to stay out of the way of.
    policy = os.SCHED_IDLE if priority == 'idle' else os.SCHED_BATCH
    try:
        threads = [int(tid) for tid in os.listdir('/proc/self/task')]
    except OSError:
        threads = [0]
    for thread in threads:
        try:
            os.sched_setscheduler(thread, policy, os.sched_param(0))
        except (AttributeError, OSError):
            pass
    if os.getpriority(os.PRIO_PROCESS, 0) < LEARNER_NICE:
        try:
            os.nice(LEARNER_NICE)
        except OSError:
            pass


def serve(connection, priority=DEFAULT_LEARNER_PRIORITY):
    """Run the learner on ``connection`` until told to stop or the parent goes away."""
    from calib3d_ros.ros.calibration_processor import CalibrationProcessor
    _, params, api, estimates, frozen, epochs = connection.recv()
    learner = CalibrationProcessor(params, background=False, api=api, load_file=False,
                                   learner_side=True)
    learner.start_learning(estimates, frozen, epochs)
    if priority == 'idle':
        # Only now: the imports above take seconds of CPU, which an idle-class process on a
        # saturated machine would not get for minutes.
        _lower_priority(priority)
    while True:
        try:
            messages = [connection.recv()]
            while connection.poll(0.0):
                messages.append(connection.recv())
        except (EOFError, OSError):
            return
        batches = 0
        replies = []
        stop = False
        for message in messages:
            kind = message[0]
            if kind == 'samples':
                learner.queue_portable(message[1])
                batches += 1
                continue
            learner.drain_guarded()
            if kind == 'stop':
                stop = True
                break
            if kind == 'sync':
                replies.append(('synced', message[1]))
            else:
                learner.learner_command(kind, *message[1:])
        learner.drain_guarded()
        try:
            connection.send(('results', batches) + learner.take_learner_report())
            for reply in replies:
                connection.send(reply)
            if stop:
                connection.send(('stopped',))
                return
        except OSError:
            return


def main(argv=None):
    """Child entry: ``python -m calib3d_ros.ros.learner_process FD [idle|batch]``."""
    argv = sys.argv[1:] if argv is None else argv
    # Ctrl-C reaches the whole process group; the parent decides when learning ends.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _lower_priority('batch')
    connection = Connection(int(argv[0]))
    try:
        serve(connection, argv[1] if len(argv) > 1 else DEFAULT_LEARNER_PRIORITY)
    finally:
        connection.close()
    return 0


if __name__ == '__main__':
    sys.exit(main())
