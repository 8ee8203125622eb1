"""
The live node's learner process: it learns what the message path queues.

The commands that change learning (reset, freeze, load) reach it in order.

The processor here runs with ``background=True`` exactly as calibration_node builds it,
on the real estimator, without DDS.
"""
import os
from pathlib import Path
import signal
import subprocess
import sys
import time

from calib3d_ros.estimation.calibration_model import CalibrationEstimate
from calib3d_ros.ros.calibration_processor import CalibrationProcessor
from conftest import flush_learner
import numpy as np
import pytest
from test_node_stream import default_truth, make_stream, messages

# Fast enough to converge on a short stream (the node tests use the same).
FAST = {'calibration_file': '', 'mag': {'refit_period_s': 0.5, 'min_samples': 50},
        'accel': {'refit_period_s': 0.5, 'min_samples': 50}}


def _feed(processor, stream):
    for kind, msg in messages(stream):
        assert (processor.on_imu(msg) if kind == 'imu' else processor.on_mag(msg)) \
            is not None


@pytest.fixture
def learner_processor():
    processor = CalibrationProcessor(FAST, background=True, load_file=False)
    yield processor
    processor.close()


def _scheduling_of_every_thread(pid):
    threads = [int(tid) for tid in os.listdir(f'/proc/{pid}/task')]
    return {(os.sched_getscheduler(tid), os.getpriority(os.PRIO_PROCESS, tid))
            for tid in threads}, len(threads)


def test_the_learner_process_runs_below_the_message_path(learner_processor):
    pid = learner_processor._learner.pid
    assert pid != os.getpid()
    assert flush_learner(learner_processor)
    # Every thread, numpy's included: they start after the child lowered itself.
    scheduling, threads = _scheduling_of_every_thread(pid)
    assert threads >= 1
    assert {policy for policy, _ in scheduling} == {os.SCHED_IDLE}
    # Ctrl-C reaches the whole process group: the node decides when learning ends.
    os.kill(pid, signal.SIGINT)
    assert flush_learner(learner_processor)
    assert learner_processor._learner.alive()


def test_a_batch_learner_keeps_a_share_of_a_busy_machine_at_nice_19():
    processor = CalibrationProcessor(dict(FAST, learner_priority='batch'), background=True,
                                     load_file=False)
    try:
        assert flush_learner(processor)
        scheduling, _ = _scheduling_of_every_thread(processor._learner.pid)
        assert {policy for policy, _ in scheduling} == {os.SCHED_BATCH}
        assert {nice for _, nice in scheduling} == {19}
    finally:
        processor.close()


def test_what_the_learner_accepts_is_applied_and_matches_inline_learning():
    truth = default_truth()
    stream = make_stream(truth, duration_s=20.0, seed=21)
    inline = CalibrationProcessor(FAST, load_file=False)
    _feed(inline, stream)
    background = CalibrationProcessor(FAST, background=True, load_file=False)
    try:
        _feed(background, stream)
        assert flush_learner(background)
        learned, reference = background.estimates()['mag'], inline.estimates()['mag']
        assert reference.model == learned.model == 'full' and learned.accepted
        # Batched learning refits at slightly different moments: the same calibration to
        # within its own uncertainty, not the same bits.
        assert np.all(np.abs(learned.offset - reference.offset)
                      < 3.0 * reference.offset_stddev)
        np.testing.assert_allclose(learned.matrix, reference.matrix, atol=0.01)
        counts = background.learning_counts('mag')
        assert counts['state'] == 'converged'
        assert counts['samples_seen'] > 0 and counts['fits_accepted'] >= 1
        assert background.channels['mag'].last_accept_t is not None
    finally:
        background.close()


def test_reset_discards_what_the_learner_accepted_before_it(learner_processor):
    stream = make_stream(default_truth(), duration_s=12.0, seed=22)
    _feed(learner_processor, stream)
    # No flush: fits accepted before the reset may still be on their way back.
    learner_processor.reset()
    assert flush_learner(learner_processor)
    assert all(estimate.model == 'identity'
               for estimate in learner_processor.estimates().values())
    assert learner_processor.learning_counts('mag')['state'] == 'collecting'


def test_freeze_stops_the_learner_and_close_learns_what_was_queued():
    stream = make_stream(default_truth(), duration_s=12.0, seed=23)
    processor = CalibrationProcessor(FAST, background=True, load_file=False)
    _feed(processor, stream)
    # close() sends what is still queued and applies what comes back before it returns.
    processor.close()
    learned = processor.estimates()['mag']
    assert learned.model != 'identity'

    processor = CalibrationProcessor(FAST, background=True, load_file=False)
    try:
        processor.load({'mag': learned})
        processor.freeze(True)
        shifted = make_stream(default_truth(), duration_s=12.0, seed=24)
        shifted.mag_raw += 5e-6     # a new hard iron the frozen calibration must not follow
        _feed(processor, shifted)
        assert flush_learner(processor)
        assert processor.estimates()['mag'] is not None
        np.testing.assert_array_equal(processor.estimates()['mag'].offset, learned.offset)
        assert processor.learning_counts('mag')['state'] == 'frozen'
    finally:
        processor.close()


def test_fits_the_learner_accepts_after_a_reconfigure_are_applied():
    # Both sides move a reconfigured sensor to a new epoch; they must stay in step.
    processor = CalibrationProcessor(FAST, background=True, load_file=False)
    try:
        _feed(processor, make_stream(default_truth(), duration_s=3.0, seed=27))
        assert flush_learner(processor)
        before = processor.estimates()['mag']
        processor.reconfigure({'mag': {'window_size': 600}})
        _feed(processor, make_stream(default_truth(), duration_s=12.0, seed=28, start_s=100.0))
        assert flush_learner(processor)
        after = processor.estimates()['mag']
        assert after.model != 'identity' and after is not before
    finally:
        processor.close()


def test_a_loaded_calibration_reaches_the_learner():
    # No accelerometer refit in this short run: what the learner reports rests on the load.
    params = dict(FAST, accel={'refit_period_s': 1000.0})
    processor = CalibrationProcessor(params, background=True, load_file=False)
    try:
        loaded = CalibrationEstimate(sensor='accel', model='offset',
                                     offset=np.array([0.1, -0.2, 0.05]), matrix=np.eye(3),
                                     field=9.81)
        processor.load({'accel': loaded})
        _feed(processor, make_stream(default_truth(), duration_s=2.0, seed=25))
        assert flush_learner(processor)
        assert processor.estimates()['accel'] is loaded
        # Without the load the learner would still be collecting.
        assert processor.learning_counts('accel')['state'] == 'converged'
        assert processor.learning_counts('accel')['samples_seen'] > 0
    finally:
        processor.close()


def test_the_learner_process_ends_with_its_node_even_when_the_node_is_killed(tmp_path):
    # A node that crashes or is SIGKILLed must not leave its learner behind on the robot.
    script = ('import sys, time\n'
              'from calib3d_ros.ros.calibration_processor import CalibrationProcessor\n'
              "processor = CalibrationProcessor({'calibration_file': ''}, background=True,\n"
              '                                 load_file=False)\n'
              'assert processor.flush()\n'
              'print(processor._learner.pid, flush=True)\n'
              'time.sleep(60)\n')
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p))
    node = subprocess.Popen([sys.executable, '-c', script], env=env, stdout=subprocess.PIPE,
                            text=True)
    try:
        learner_pid = int(node.stdout.readline())
        assert _running(learner_pid)
        node.kill()
        node.wait(timeout=10)
        deadline = time.monotonic() + 10.0
        while _running(learner_pid) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not _running(learner_pid)
    finally:
        if node.poll() is None:
            node.kill()
        node.stdout.close()


def _running(pid):
    # A zombie has exited (its parent, killed, no longer reaps it: init does).
    try:
        state = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()[0]
    except OSError:
        return False
    return state != 'Z'


def test_a_starved_learner_holds_neither_a_save_nor_the_shutdown_save_back(
        rclpy_context, tmp_path):
    # Found in review (session 21): with the learner starved (here: stopped), ~/save held
    # the node's only thread for 5 s (450 of 460 IMU messages lost at 100 Hz) and the
    # shutdown save came 10 s after Ctrl-C, after ros2 launch's SIGKILL.
    import threading
    from calib3d_ros.ros.calibration_node import CalibrationNode, SAVE_SYNC_TIMEOUT_S
    from calib3d_ros.storage.calibration_file import load_calibration, save_calibration
    from rclpy.parameter import Parameter
    from std_srvs.srv import Trigger
    path = tmp_path / 'calibration.yaml'
    known = default_truth().mag
    save_calibration(path, {'mag': known})
    node = CalibrationNode(context=rclpy_context, parameter_overrides=[
        Parameter('calibration_file', value=str(path))])
    learner_pid = node.processor._learner.pid
    stream = make_stream(default_truth(), duration_s=2.0, seed=31)
    for kind, msg in messages(stream):
        node.processor.on_imu(msg) if kind == 'imu' else node.processor.on_mag(msg)
    os.kill(learner_pid, signal.SIGSTOP)
    try:
        path.unlink()
        started = time.monotonic()
        response = node._on_save(Trigger.Request(), Trigger.Response())
        assert time.monotonic() - started < SAVE_SYNC_TIMEOUT_S + 0.5
        assert response.success and 'did not answer' in response.message
        assert np.allclose(load_calibration(path)['mag'].offset, known.offset)
        path.unlink()
        stopping = threading.Thread(target=node.destroy_node)
        started = time.monotonic()
        stopping.start()
        while not path.exists() and time.monotonic() - started < 5.0:
            time.sleep(0.01)
        assert time.monotonic() - started < 1.0, 'the shutdown save waited for the learner'
        stopping.join(timeout=15.0)
        assert not stopping.is_alive() and time.monotonic() - started < 10.0
    finally:
        try:
            os.kill(learner_pid, signal.SIGCONT)
            os.kill(learner_pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
