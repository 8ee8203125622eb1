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

A replay runs the same learner in lockstep (``LockstepLearner``): the child answers every
batch on its own, in order, at normal priority, and the parent applies the answer to batch k
when it hands over batch k + 1. The parent calibrates while the child learns, and every
accepted fit still takes effect at the same message, whatever either process's timing, so
the output stays deterministic. ``in_process`` runs the very same steps in the parent: the
same answers at the same points (a test compares the two).

The child is started with ``python -m calib3d_ros.ros.learner_process FD`` rather than by
``multiprocessing``: a spawned child would import the node's own ``__main__`` (rclpy and
the message packages) and a forked one would inherit the middleware's threads. Its imports
take most of a second, so ``prestart_lockstep_learner`` starts one ahead (the replay command
does so before its own imports) and a finished replay leaves its child idle for the next.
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
# Lower than any sensor pipeline: SCHED_BATCH (no wake-up preemption) at nice 19, which
# still learns on a saturated machine (SCHED_IDLE would not); nice 10 cost the node's hop
# about 0.2 ms of p99 in alternating rounds.
LEARNER_NICE = 19
STOP_TIMEOUT_S = 5.0
# A lockstep child that has not answered a batch for this long is taken for hung: a batch is
# milliseconds of work, a refit well under a second.
LOCKSTEP_REPLY_TIMEOUT_S = 60.0


class LearnerLostError(RuntimeError):
    """The lockstep learner child ended or stopped answering: a replay cannot go on."""


class LearnerProcess:
    """Parent-side handle of the learner child: start, send, receive, stop."""

    def __init__(self, init_message=None):
        """
        Start the child and hand it ``init_message`` (its parameters and estimates).

        Without one the child waits, its imports done, until ``send`` gives it one.
        """
        parent_socket, child_socket = socket.socketpair()
        env = dict(os.environ)
        # The child imports what this interpreter can import (tests put test/ on the path).
        env['PYTHONPATH'] = os.pathsep.join(
            [path for path in sys.path if isinstance(path, str) and path]
            + [env.get('PYTHONPATH', '')])
        self._process = subprocess.Popen(
            [sys.executable, '-m', 'calib3d_ros.ros.learner_process',
             str(child_socket.fileno())],
            pass_fds=(child_socket.fileno(),), env=env, stdin=subprocess.DEVNULL)
        child_socket.close()
        # The connection takes the descriptor over (and closes it).
        self._connection = Connection(parent_socket.detach())
        # Connection.poll builds a selector per call (tens of microseconds): poll the socket.
        self._readable = select.poll()
        self._readable.register(self._connection.fileno(), select.POLLIN)
        self._in_flight = deque()
        if init_message is not None:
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


def _lower_priority():
    # Inherited from a node started with chrt: a learner at the node's real-time priority
    # would preempt the message path it is meant to stay out of the way of.
    try:
        os.sched_setscheduler(0, os.SCHED_BATCH, os.sched_param(0))
    except (AttributeError, OSError):
        pass
    try:
        os.nice(LEARNER_NICE)
    except OSError:
        pass


def new_learner(params, api, estimates, frozen, epochs):
    """Return the learner side's CalibrationProcessor for an ``init`` message's contents."""
    from calib3d_ros.ros.calibration_processor import CalibrationProcessor
    learner = CalibrationProcessor(params, background=False, api=api, load_file=False,
                                   learner_side=True)
    learner.start_learning(estimates, frozen, epochs)
    return learner


def lockstep_reply(learner, message):
    """Run one lockstep message on ``learner``: a batch gets its report, a command none."""
    kind = message[0]
    if kind == 'samples':
        learner.queue_portable(message[1])
        learner.drain_guarded()
        return ('results', 1) + learner.take_learner_report()
    learner.learner_command(kind, *message[1:])
    return None


def serve(connection):
    """
    Run learner sessions on ``connection`` until told to stop or the parent goes away.

    A session starts with an ``init`` message; one with the lockstep flag set (a replay's)
    is followed by the next session after its ``stop``, any other is the node's and the last.
    """
    # Imported before the first message, so that a child started ahead is ready at once.
    from calib3d_ros.ros.calibration_processor import load_calibrator_api
    load_calibrator_api()
    while True:
        try:
            init = connection.recv()
        except (EOFError, OSError):
            return
        learner = new_learner(*init[1:6])
        if not (len(init) > 6 and init[6]):
            _lower_priority()
            _serve_node(connection, learner)
            return
        if not _serve_lockstep(connection, learner):
            return


def _serve_lockstep(connection, learner):
    """Answer each message on its own, in order; True after ``stop``, False at the end."""
    while True:
        try:
            message = connection.recv()
            if message[0] == 'stop':
                connection.send(('stopped',))
                return True
            reply = lockstep_reply(learner, message)
            if reply is not None:
                connection.send(reply)
        except (EOFError, OSError):
            return False


def _serve_node(connection, learner):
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


_idle_lockstep_child = None


def prestart_lockstep_learner():
    """Start a lockstep child now (if none waits) so that the next replay finds it ready."""
    global _idle_lockstep_child
    if _idle_lockstep_child is None or not _idle_lockstep_child.alive():
        try:
            _idle_lockstep_child = LearnerProcess()
        except OSError:
            _idle_lockstep_child = None


def _take_idle_lockstep_child():
    global _idle_lockstep_child
    child, _idle_lockstep_child = _idle_lockstep_child, None
    if child is not None and child.alive():
        return child
    return LearnerProcess()


def _keep_idle_lockstep_child(child):
    global _idle_lockstep_child
    if _idle_lockstep_child is None:
        _idle_lockstep_child = child
    else:
        child.kill()


class LockstepLearner:
    """
    A learner that answers every batch, in order: what keeps a replay deterministic.

    ``send`` hands over batches (``('samples', items)``) and commands in order;
    ``take_reply`` returns the report of the oldest batch not taken yet, waiting for the
    child if need be. With ``in_process`` the learner runs here, step for step the same.
    Raise LearnerLostError when the child ends or stops answering.
    """

    def __init__(self, init_message, in_process=False):
        """Start (or take the idle) child and hand it ``init_message`` with the lockstep flag."""
        self._replies = deque()
        self._unanswered = 0
        self._child = None
        self._learner = None
        if in_process:
            self._learner = new_learner(*init_message[1:6])
            return
        self._child = _take_idle_lockstep_child()
        self._send(tuple(init_message[:6]) + (True,))

    @property
    def unanswered(self):
        """Return how many batches were handed over and their reports not taken yet."""
        return self._unanswered

    def send(self, message):
        """Hand over a batch (``('samples', items)``) or a command."""
        if message[0] == 'samples':
            self._unanswered += 1
        if self._learner is not None:
            reply = lockstep_reply(self._learner, message)
            if reply is not None:
                self._replies.append(reply)
            return
        self._send(message)

    def take_reply(self):
        """Return the oldest batch's report (``('results', 1, accepted, statuses, errors)``)."""
        deadline = time.monotonic() + LOCKSTEP_REPLY_TIMEOUT_S
        if not self._replies and self._child is None:
            raise LearnerLostError('the learner process was lost before')
        while not self._replies:
            received = self._child.receive(timeout=0.5)
            self._replies.extend(message for message in received if message[0] == 'results')
            if self._replies:
                break
            if not self._child.alive() or time.monotonic() > deadline:
                self._lost('did not answer' if self._child.alive() else
                           f'ended (exit code {self._child.exit_code})')
        self._unanswered -= 1
        return self._replies.popleft()

    def stop(self):
        """End the session; a child that stopped cleanly waits idle for the next replay."""
        child, self._child = self._child, None
        if child is None:
            return
        if child.send(('stop',)):
            deadline = time.monotonic() + STOP_TIMEOUT_S
            while time.monotonic() < deadline and child.alive():
                if any(message[0] == 'stopped' for message in child.receive(timeout=0.05)):
                    _keep_idle_lockstep_child(child)
                    return
        child.kill()

    def _send(self, message):
        if self._child is None:
            raise LearnerLostError('the learner process was lost before')
        sent = (self._child.send_batch(message[1]) if message[0] == 'samples'
                else self._child.send(message))
        if not sent:
            self._lost(f'ended (exit code {self._child.exit_code})')

    def _lost(self, what):
        child, self._child = self._child, None
        child.kill()
        raise LearnerLostError(f'the learner process {what}; the replay cannot go on '
                               'deterministically')


def main(argv=None):
    """Child entry: ``python -m calib3d_ros.ros.learner_process FD``."""
    argv = sys.argv[1:] if argv is None else argv
    # Ctrl-C reaches the whole process group; the parent decides when learning ends.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    connection = Connection(int(argv[0]))
    try:
        serve(connection)
    finally:
        connection.close()
    return 0


if __name__ == '__main__':
    sys.exit(main())
