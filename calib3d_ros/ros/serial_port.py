"""
A serial link (pyserial) that survives a vanishing port: non-blocking reads, reopen with backoff.

USB CDC boards disappear when unplugged or reset and come back under the same name (or
the same udev symlink). The link turns every I/O failure into a closed state with a
reason, and ``poll_reopen(now)`` tries again after 0.2, 0.4, 0.8 ... up to
``max_backoff_s`` seconds. It never raises on I/O.
"""
import serial


class SerialLink:
    """A reopening, non-blocking serial port."""

    def __init__(self, port, baud=115200, initial_backoff_s=0.2, max_backoff_s=5.0):
        """Remember the settings; nothing is opened until ``poll_reopen``."""
        self.port = port
        self.baud = int(baud)
        self.initial_backoff_s = float(initial_backoff_s)
        self.max_backoff_s = float(max_backoff_s)
        self._serial = None
        self._backoff = self.initial_backoff_s
        self._next_attempt = 0.0
        self.opens = 0
        self.losses = 0
        self.failed_opens = 0
        self.bytes_read = 0
        self.last_error = ''
        self._reported_open_error = ''

    @property
    def is_open(self):
        """Return True while the port is open."""
        return self._serial is not None

    def poll_reopen(self, now):
        """Open the port if it is closed and an attempt is due; return True if it opened now."""
        if self._serial is not None or now < self._next_attempt:
            return False
        try:
            self._serial = serial.Serial(self.port, self.baud, timeout=0, write_timeout=0.1)
        except (serial.SerialException, OSError, ValueError) as error:
            self.failed_opens += 1
            self.last_error = f'cannot open {self.port}: {error}'
            self._next_attempt = now + self._backoff
            self._backoff = min(self.max_backoff_s, 2.0 * self._backoff)
            return False
        self.opens += 1
        self._reported_open_error = ''
        self._backoff = self.initial_backoff_s
        try:
            self._serial.reset_input_buffer()  # stale bytes from before we opened
        except (serial.SerialException, OSError):
            pass
        return True

    def open_error_to_report(self):
        """
        Return why the port cannot be opened, once per reason ('' when open or told already).

        A driver logs it, so a port that is missing from the start is said at once, not only
        in ``/diagnostics``; the retries every few seconds are not repeated in the log.
        """
        if self._serial is not None or not self.last_error.startswith('cannot open'):
            return ''
        if self.last_error == self._reported_open_error:
            return ''
        self._reported_open_error = self.last_error
        return self.last_error

    def read(self):
        """Return the bytes waiting (b'' when none or closed); a failure closes the link."""
        if self._serial is None:
            return b''
        try:
            waiting = self._serial.in_waiting
            data = self._serial.read(max(1, waiting)) if waiting else b''
        except (serial.SerialException, OSError) as error:
            self._lost(f'read failed: {error}')
            return b''
        self.bytes_read += len(data)
        return data

    def write(self, data):
        """Send bytes; return False (and close the link) if the port is gone."""
        if self._serial is None or not data:
            return False
        try:
            self._serial.write(data)
            self._serial.flush()
        except (serial.SerialException, serial.SerialTimeoutException, OSError) as error:
            self._lost(f'write failed: {error}')
            return False
        return True

    def close(self):
        """Close the port (no reopen is scheduled before the backoff)."""
        if self._serial is not None:
            try:
                self._serial.close()
            except (serial.SerialException, OSError):
                pass
        self._serial = None

    def _lost(self, reason):
        self.losses += 1
        self.last_error = f'{self.port}: {reason}'
        self.close()
        self._next_attempt = 0.0
