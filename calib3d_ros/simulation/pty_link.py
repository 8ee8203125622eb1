"""
Serve a simulated board on a pseudo-terminal, so a real driver opens it like a USB port.

The runner owns the master side; the driver opens the slave path (``slave_path``, or a
symlink ``link_path`` that survives a simulated unplug). A background thread answers host
commands and writes the frames due, in real time times ``speed``. A FaultPlan with
``vanish_at_s`` closes the pty (the driver sees the port vanish), waits ``vanish_for_s``
and opens a new one behind the same symlink, as a re-enumerated USB device would.
"""
import errno
import os
import select
import threading
import time
import tty


class PtyBoardRunner:
    """Run ``board`` (InemoV2Board / BodyguardBoard) behind a pseudo-terminal."""

    def __init__(self, board, speed=1.0, link_path=None, clock=time.monotonic,
                 time_source=None):
        """
        Prepare the runner; ``start()`` opens the pty and starts the thread.

        ``time_source`` (a callable returning simulated seconds) replaces the runner's own
        paced clock, e.g. the last /clock time a simulator published, so that no frame is
        ever sent ahead of the time its receivers see.
        """
        if not speed > 0.0:
            raise ValueError(f'speed must be positive, not {speed}')
        self.board = board
        self.speed = float(speed)
        self.link_path = link_path
        self._clock = clock
        self._time_source = time_source
        self._master = self._slave = None
        self.slave_path = None
        self._thread = None
        self._stop = threading.Event()
        self._started_at = None
        self.vanished = 0
        self.max_pending = 1 << 20
        self._pending = bytearray()
        self.dropped_bytes = 0
        self.bytes_written = 0
        self.error = None

    @property
    def port(self):
        """Return the path a driver should open (the symlink if one was asked for)."""
        return self.link_path or self.slave_path

    def elapsed(self):
        """Return the simulated seconds since start."""
        if self._time_source is not None:
            return float(self._time_source())
        if self._started_at is None:
            return 0.0
        return (self._clock() - self._started_at) * self.speed

    def start(self):
        """Open the pty and start serving; return the port path."""
        self._open()
        self._started_at = self._clock()
        self._thread = threading.Thread(target=self._serve, name='sim-board', daemon=True)
        self._thread.start()
        return self.port

    def stop(self):
        """Stop serving, close the pty and remove the symlink."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self._close()
        if self.link_path and os.path.islink(self.link_path):
            os.unlink(self.link_path)

    @property
    def finished(self):
        """Return True when the board has sent its whole recording."""
        return bool(getattr(self.board, 'finished', False))

    def _open(self):
        if self.link_path:
            self._check_link_path()
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)  # no echo, no line discipline: a byte pipe like a CDC port
        os.set_blocking(self._master, False)
        self.slave_path = os.ttyname(self._slave)
        if self.link_path:
            temporary = self.link_path + '.tmp'
            if os.path.lexists(temporary):
                os.unlink(temporary)
            os.symlink(self.slave_path, temporary)
            os.replace(temporary, self.link_path)

    def _check_link_path(self):
        """Raise ValueError unless ``link_path`` is free to hold our symlink."""
        folder = os.path.dirname(os.path.abspath(self.link_path))
        if not os.path.isdir(folder):
            raise ValueError(f'port {self.link_path}: no such directory {folder}')
        # The symlink replaces what is there and is removed at the end: never a file, a
        # device (a port copied from the driver's config, /dev/ttyACM0, run as root) or a
        # link to one (/dev/serial/by-id/...); a link left by an earlier run may go.
        if not os.path.lexists(self.link_path):
            return
        target = os.path.realpath(self.link_path)
        if not os.path.islink(self.link_path) or (
                os.path.exists(target) and not target.startswith('/dev/pts/')):
            raise ValueError(f'port {self.link_path} exists and is not a link to a '
                             'pseudo-terminal; name a new path for the simulated board')

    def _close(self):
        for fd in (self._master, self._slave):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self._master = self._slave = None

    def _serve(self):
        plan = getattr(getattr(self.board, 'faults', None), 'plan', None)
        vanish_at = getattr(plan, 'vanish_at_s', None)
        try:
            while not self._stop.is_set():
                now = self.elapsed()
                if vanish_at is not None and now >= vanish_at:
                    vanish_at = None
                    self._vanish(plan.vanish_for_s)
                    continue
                readable, _, _ = select.select([self._master], [], [], 0.002)
                if readable:
                    try:
                        data = os.read(self._master, 4096)
                    except OSError:
                        data = b''
                    if data:
                        self._write(self.board.receive(data, now))
                self._write(self.board.advance(self.elapsed()))
                self._flush()
        except Exception as error:  # noqa: B902 - surfaced to the owner through .error
            self.error = error

    def _vanish(self, duration_s):
        self.vanished += 1
        self.dropped_bytes += len(self._pending)
        self._pending.clear()
        self._close()
        if self.link_path and os.path.islink(self.link_path):
            os.unlink(self.link_path)
        deadline = self._clock() + duration_s / self.speed
        while not self._stop.is_set() and self._clock() < deadline:
            time.sleep(0.005)
        # Frames due while unplugged went nowhere: a free-running board lost them.
        self.board.advance(self.elapsed())
        power_cycle = getattr(self.board, 'power_cycle', None)
        if power_cycle is not None:
            power_cycle()
        if not self._stop.is_set():
            self._open()

    def _write(self, data):
        """Queue bytes for the host; a slow reader holds them back like USB flow control."""
        if not data or self._master is None:
            return
        room = self.max_pending - len(self._pending)
        if len(data) > room:
            self.dropped_bytes += len(data) - max(0, room)
            data = data[:max(0, room)]
        self._pending.extend(data)
        self._flush()

    def _flush(self):
        while self._pending and self._master is not None:
            try:
                written = os.write(self._master, self._pending)
            except OSError as error:
                if error.errno in (errno.EAGAIN, errno.EIO):
                    return  # the tty buffer is full (or nobody has the slave open yet)
                raise
            self.bytes_written += written
            del self._pending[:written]
