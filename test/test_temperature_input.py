"""
The board temperature (imu/temperature) into the gyro's bias, through the node's code.

The calibration processor takes it at most once a second and refuses what no board reads;
replay takes it from the bag beside the raw IMU topic. The estimator's own behaviour with a
temperature is tested in test_estimation_gyro_calibration.py.
"""
from pathlib import Path
import shutil

from calib3d_ros.estimation.calibration_model import CalibrationEstimate
from calib3d_ros.ros.bag_replay import replay_bag
from calib3d_ros.ros.calibration_processor import CalibrationProcessor
from calib3d_ros.storage.bags import BagWriter, read_bag
from calib3d_ros.storage.calibration_file import save_calibration
from diagnostic_msgs.msg import DiagnosticStatus
import numpy as np
import pytest

HIP_BAG = Path(__file__).resolve().parents[1] / 'bags' / 'hip_walk_loop'


def _gyro_status(processor, now_s):
    statuses = processor.diagnostic_statuses(now_s, {'imu': now_s, 'mag': now_s})
    level, name, message, _, values = next(status for status in statuses
                                           if status[1] == 'calib3d: gyro')
    return level, message, dict(values)


@pytest.mark.parametrize('reading', [float('nan'), float('inf'), -273.15, 400.0, True,
                                     '25', None])
def test_an_implausible_temperature_is_counted_and_left_out(reading):
    processor = CalibrationProcessor({'calibration_file': ''}, background=False)
    assert processor.add_temperature(10.0, reading) is False
    level, message, values = _gyro_status(processor, 10.0)
    assert level == DiagnosticStatus.WARN
    assert '1 board temperatures left out (not finite, outside -60..150 C, or a jump)' in message
    assert values['temperatures_skipped'] == '1' and values['temperatures_used'] == '0'
    # Reported once: the next status has no new ones.
    assert 'board temperatures' not in _gyro_status(processor, 11.0)[1]


def test_a_temperature_glitch_is_left_out_and_a_lasting_change_taken():
    # A reading 40 K off the one before: no board changes so fast. The next good one is
    # taken again (it is compared with the glitch, and refused, then with itself).
    processor = CalibrationProcessor({'calibration_file': ''}, background=False)
    readings = [(100.0, 24.0), (101.0, 64.0), (102.0, 24.1), (103.0, 24.2), (104.0, 36.0),
                (105.0, 36.1), (106.0, 36.2)]
    used = [processor.add_temperature(t, celsius) for t, celsius in readings]
    assert used == [True, False, False, True, False, True, True]
    assert processor.temperatures_skipped == 3


def test_a_temperature_is_taken_once_a_second():
    processor = CalibrationProcessor({'calibration_file': ''}, background=False)
    used = [processor.add_temperature(100.0 + 0.01 * k, 24.5) for k in range(250)]
    assert sum(used) == 3 and used[0] and used[100] and used[200]
    assert _gyro_status(processor, 103.0)[2]['temperatures_used'] == '3'


@pytest.mark.parametrize('gyro', [{'enabled': False}, {'bias_per_kelvin': 0.0}])
def test_no_temperature_is_queued_for_a_gyro_that_does_not_use_it(gyro):
    processor = CalibrationProcessor({'calibration_file': '', 'gyro': gyro}, background=False)
    assert processor.add_temperature(10.0, 24.5) is False
    # Nor is a bad reading held against it: the gyro's status has nothing to warn about.
    assert processor.add_temperature(11.0, float('nan')) is False
    assert processor.add_temperature(12.0, 90.0) is False
    level, message, values = _gyro_status(processor, 12.0)
    assert values['temperatures_skipped'] == '0' and values['temperatures_used'] == '0'
    assert 'board temperatures' not in message and level == DiagnosticStatus.OK


@pytest.mark.skipif(not (HIP_BAG / 'metadata.yaml').is_file(), reason='bags/ has no hip walk')
def test_replay_takes_the_temperature_from_the_bag(tmp_path):
    result = replay_bag(HIP_BAG, None, keep_messages=False)
    gyro = result.estimates['gyro']
    temperatures = [item.msg.temperature
                    for item in read_bag(HIP_BAG, topics=['/imu/temperature'])]
    assert gyro.extra['temperature_c'] == pytest.approx(temperatures[-1], abs=0.6)
    assert len(gyro.extra['bias_per_kelvin']) == 3
    # The same bag without its temperature topic: the rests age by time alone.
    stripped = tmp_path / 'no_temperature'
    with BagWriter(stripped) as writer:
        for item in read_bag(HIP_BAG):
            if item.topic != '/imu/temperature':
                writer.write(item.topic, item.msg, item.log_time_ns)
    without = replay_bag(stripped, None, keep_messages=False).estimates['gyro']
    assert 'temperature_c' not in without.extra
    assert without.offset.tolist() != gyro.offset.tolist()
    shutil.rmtree(stripped)


@pytest.mark.skipif(not (HIP_BAG / 'metadata.yaml').is_file(), reason='bags/ has no hip walk')
def test_a_damaged_temperature_message_is_counted_not_fatal(tmp_path):
    damaged = tmp_path / 'damaged'
    with BagWriter(damaged) as writer:
        for item in read_bag(HIP_BAG):
            if item.topic == '/imu/temperature':
                writer.write_serialized(item.topic, item.msgtype, b'\x00\x01\x00',
                                        item.log_time_ns)
            else:
                writer.write(item.topic, item.msg, item.log_time_ns)
    result = replay_bag(damaged, None, keep_messages=False, keep_diagnostics=True)
    assert result.complete, result.error
    last = {status.name: {kv.key: kv.value for kv in status.values}
            for status in result.diagnostics[-1].status}
    assert int(last['calib3d: gyro']['temperatures_skipped']) > 50
    assert 'temperature_c' not in result.estimates['gyro'].extra


def test_a_restarted_node_keeps_the_coefficient_its_file_saved(tmp_path):
    # The coefficient a run learnt goes into the file with its 1-sigma; the next start loads
    # it, and its first solve at a new temperature moves the file's bias by it (the
    # status shows it, not the datasheet's 0 +- 0.06 deg/s per K).
    coefficient, stddev = [2e-3, -1.5e-3, 1e-3], 1e-4
    bias = np.array([0.01, -0.02, 0.005])
    saved = CalibrationEstimate(
        sensor='gyro', model='gyro', offset=bias, matrix=np.eye(3), field=0.0,
        offset_stddev=np.full(3, 1e-3), reason='bias from rest',
        extra={'temperature_c': 20.0, 'bias_per_kelvin': coefficient,
               'bias_per_kelvin_stddev': stddev})
    path = tmp_path / 'calibration.yaml'
    first = CalibrationProcessor({'calibration_file': str(path)}, background=False)
    first.load({'gyro': saved})
    assert first.save()[0]
    restarted = CalibrationProcessor({'calibration_file': str(path)}, background=False)
    rng = np.random.default_rng(2)
    at_30_c = bias + 10.0 * np.array(coefficient)
    for k in range(300):
        t = 50.0 + 0.01 * k
        if k % 100 == 0:
            restarted.add_temperature(t, 30.0)
        restarted.calibrate_imu(t, 'imu', np.array([0.0, 0.0, 9.81]),
                                at_30_c + rng.normal(scale=0.002, size=3),
                                np.eye(3) * 1e-4, np.eye(3) * 1e-6)
    restarted.flush()
    values = _gyro_status(restarted, 53.0)[2]
    assert values['bias_per_kelvin'].endswith('+- 0.0001 rad/s per K')
    applied = restarted.estimates()['gyro']
    assert np.linalg.norm(applied.offset - at_30_c) < 2e-3


def test_a_damaged_saved_coefficient_is_reported_and_the_rest_loaded(tmp_path):
    # A hand-edited file: the gyro's bias loads, its coefficient cannot; the file's status
    # says so (WARN) until the next save writes a whole calibration.
    path = tmp_path / 'calibration.yaml'
    saved = CalibrationEstimate(
        sensor='gyro', model='gyro', offset=np.array([0.01, -0.02, 0.005]),
        matrix=np.eye(3), field=0.0, offset_stddev=np.full(3, 1e-3), reason='bias from rest',
        extra={'temperature_c': 20.0, 'bias_per_kelvin': [2e-3, None, 1e-3],
               'bias_per_kelvin_stddev': 1e-4})
    save_calibration(path, {'gyro': saved}, {'frame_id': 'imu', 'hardware_id': ''})
    restarted = CalibrationProcessor({'calibration_file': str(path)}, background=False)
    assert restarted.estimates()['gyro'].offset.tolist() == [0.01, -0.02, 0.005]
    statuses = restarted.diagnostic_statuses(1.0, {'imu': 1.0, 'mag': 1.0})
    level, _, message, _, _ = next(s for s in statuses if s[1] == 'calib3d: calibration file')
    assert level == DiagnosticStatus.WARN
    assert 'gyro: its bias_per_kelvin is not three finite values' in message
    assert restarted.save()[0]
    assert restarted.file_level == 'OK' and 'bias_per_kelvin' not in restarted.file_message
    again = CalibrationProcessor({'calibration_file': str(path)}, background=False)
    assert again.file_level == 'OK'
    assert 'bias_per_kelvin' not in again.estimates()['gyro'].extra
    assert again.estimates()['gyro'].extra['temperature_c'] == 20.0
