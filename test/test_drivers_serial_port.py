"""SerialLink on a pseudo-terminal: read, write, a vanished port, reopening with backoff."""
import os
import time
import tty

from calib3d_ros.ros import driver_common as common
from calib3d_ros.ros.serial_port import SerialLink


def read_for(link, seconds=0.5):
    data, deadline = b'', time.monotonic() + seconds
    while time.monotonic() < deadline:
        data += link.read()
        time.sleep(0.005)
    return data


def test_link_reads_writes_survives_a_vanished_port_and_reopens(tmp_path):
    master, slave = os.openpty()
    tty.setraw(slave)
    path = str(tmp_path / 'board')
    os.symlink(os.ttyname(slave), path)
    link = SerialLink(path, initial_backoff_s=0.05, max_backoff_s=0.2)
    assert link.poll_reopen(0.0) and link.is_open
    os.write(master, b'\x01\x02\x03')
    assert read_for(link) == b'\x01\x02\x03'
    assert link.write(b'hello')
    assert os.read(master, 16) == b'hello'
    os.close(master)
    os.close(slave)
    os.unlink(path)
    assert read_for(link, 0.2) == b''
    assert not link.is_open and link.losses == 1 and 'read failed' in link.last_error
    assert not link.poll_reopen(1.0) and link.failed_opens == 1  # still gone
    assert not link.poll_reopen(1.01)  # backing off
    master, slave = os.openpty()
    tty.setraw(slave)
    os.symlink(os.ttyname(slave), path)
    try:
        assert link.poll_reopen(2.0) and link.opens == 2
        os.write(master, b'back')
        assert read_for(link) == b'back'
    finally:
        link.close()
        os.close(master)
        os.close(slave)


def test_why_a_port_cannot_be_opened_is_told_once_per_reason(tmp_path):
    # Found in review (session 21): a driver on a missing port logged nothing at all; only
    # /diagnostics said why.
    link = SerialLink(str(tmp_path / 'missing'), initial_backoff_s=0.0)
    assert link.open_error_to_report() == ''  # nothing tried yet
    assert not link.poll_reopen(0.0)
    first = link.open_error_to_report()
    assert first.startswith(f'cannot open {tmp_path / "missing"}')
    assert not link.poll_reopen(1.0) and link.open_error_to_report() == ''
    (tmp_path / 'missing').mkdir()  # another reason: told again
    assert not link.poll_reopen(2.0)
    assert link.open_error_to_report() not in ('', first)


def test_parameter_validation_explains_the_refusal():
    specs = (common.ParameterSpec('accel.range_g', 2, 'range', choices=(2, 4, 8)),
             common.ParameterSpec('rate', 1.0, 'rate', low=0.5, high=2.0),
             common.ParameterSpec('frame_id', 'imu_link', 'frame', read_only=False))
    assert common.validate_values(specs, {'accel.range_g': 4, 'rate': 1.5}) == ''
    assert 'one of' in common.validate_values(specs, {'accel.range_g': 3})
    assert 'within' in common.validate_values(specs, {'rate': 3.0})
    assert 'empty' in common.validate_values(specs, {'frame_id': ''})
    meter = common.RateMeter()
    assert meter.rate(10.0) == 0.0
    meter.tick(50)
    assert meter.rate(10.5) == 100.0
