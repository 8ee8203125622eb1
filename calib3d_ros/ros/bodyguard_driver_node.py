"""
``bodyguard_driver``: the Bodyguard-System board (our documented protocol) to ``imu/*`` topics.

The board free-runs: MMA7260QT + ENC-03R ADC counts at 100 Hz, HMC6352 raw X / Y at 10 Hz
and a status frame each second (docs/bodyguard_protocol.md). The driver checks every
frame's CRC, converts counts with the configured ADC and chip settings, publishes
``imu/data_raw`` and ``imu/mag`` (z = NaN: the compass has no z axis), stamps samples
from the sequence counter, and compares the board's status with its own parameters.
"""
from collections import OrderedDict
import math
import sys
import time

from calib3d_ros.protocols import bodyguard, chip_models
from calib3d_ros.protocols.sample_clock import SampleClock, stamp_counted_frame
from calib3d_ros.protocols.sequence_counter import SequenceCounter
from calib3d_ros.ros import driver_common as common
from calib3d_ros.ros.conversions import make_imu, make_magnetic_field, seconds_to_stamp
from calib3d_ros.ros.node_runner import run_node
from calib3d_ros.ros.serial_port import SerialLink
from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
from rclpy.clock import Clock as RosClock, ClockType
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Imu, MagneticField, Temperature
from std_msgs.msg import Header

PARAMETERS = (
    common.ParameterSpec('port', '/dev/ttyUSB0', 'serial device of the board'),
    common.ParameterSpec('baud', 115200, 'baud rate', low=1200, high=4000000),
    common.ParameterSpec('frame_id', 'imu_link', 'frame_id of the published messages',
                         read_only=False),
    common.ParameterSpec('imu_rate_hz', 100.0, 'IMU frame rate of the firmware', low=1.0,
                         high=1000.0),
    common.ParameterSpec('adc.bits', 12, 'microcontroller ADC resolution', low=8, high=16),
    common.ParameterSpec('adc.reference_v', 3.3, 'ADC full-scale voltage', low=1.0,
                         high=5.0),
    common.ParameterSpec('accel.range_g', 2.0, 'MMA7260QT g-select range, g',
                         choices=(1.5, 2.0, 4.0, 6.0)),
    common.ParameterSpec('accel.zero_g_v', 1.65, 'MMA7260QT zero-g output (VDD/2)',
                         low=0.5, high=3.0),
    common.ParameterSpec('gyro.amplifier_gain', 5.0, 'gain between ENC-03R and the ADC',
                         low=0.1, high=100.0),
    common.ParameterSpec('gyro.zero_rate_v', 1.65, 'amplified ENC-03R zero-rate voltage',
                         low=0.1, high=4.0),
    common.ParameterSpec('compass.counts_per_gauss', 256.0,
                         'HMC6352 raw counts per gauss', low=1.0, high=100000.0),
) + common.serial_link_parameters()


class BodyguardDriverNode(Node):
    """The Bodyguard-System driver node."""

    def __init__(self, **kwargs):
        """Declare parameters, create publishers, the link and the timers."""
        super().__init__('bodyguard_driver', **kwargs)
        values = common.declare_validated_parameters(self, PARAMETERS)
        self.accel_chip = chip_models.Mma7260Accel(
            range_g=values['accel.range_g'], adc_bits=values['adc.bits'],
            adc_reference_v=values['adc.reference_v'], zero_g_v=values['accel.zero_g_v'])
        self.gyro_chip = chip_models.Enc03rGyro(
            amplifier_gain=values['gyro.amplifier_gain'], adc_bits=values['adc.bits'],
            adc_reference_v=values['adc.reference_v'], zero_rate_v=values['gyro.zero_rate_v'])
        self.compass_chip = chip_models.Hmc6352Compass(
            counts_per_gauss=values['compass.counts_per_gauss'])
        self.imu_rate_hz = values['imu_rate_hz']
        self.accel_cov = common.diagonal_covariance(self.accel_chip.noise_std_si)
        self.gyro_cov = common.diagonal_covariance(self.gyro_chip.noise_std_si)
        compass_var = self.compass_chip.noise_std_si ** 2
        # The missing z axis is NaN in the field and 0 (unknown) in the covariance.
        self.mag_cov = np.diag([compass_var, compass_var, 0.0])

        self.link = SerialLink(values['port'], values['baud'],
                               max_backoff_s=values['reopen.max_backoff_s'])
        self.parser = bodyguard.StreamParser()
        self.imu_counter = SequenceCounter()
        self.compass_counter = SequenceCounter()
        self.clock = SampleClock(self.imu_rate_hz)
        self.imu_frames = common.RateMeter()
        self.compass_frames = common.RateMeter()
        self.recent_stamps = OrderedDict()  # IMU sequence -> stamp, for compass alignment
        self.status = None
        self.config_mismatch = ''

        qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        self.imu_pub = self.create_publisher(Imu, 'imu/data_raw', qos)
        self.mag_pub = self.create_publisher(MagneticField, 'imu/mag', qos)
        self.temperature_pub = self.create_publisher(Temperature, 'imu/temperature', qos)
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        # Port I/O runs on the host's steady clock even under use_sim_time: a /clock that
        # pauses must not stop the reading. Stamps still come from the node's clock.
        steady = RosClock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(values['poll_period_s'], self._poll, clock=steady)
        self.create_timer(values['diagnostics_period_s'], self._publish_diagnostics,
                          clock=steady)

    samples_before_clock = 0

    def _now(self):
        return self.get_clock().now().nanoseconds * 1e-9

    def _header(self, stamp_s):
        return Header(stamp=seconds_to_stamp(stamp_s),
                      frame_id=self.get_parameter('frame_id').value)

    def _poll(self):
        if self.link.poll_reopen(time.monotonic()):
            self.get_logger().info(f'opened {self.link.port}')
            self.parser.reset()
            self.imu_counter.reset()
            self.compass_counter.reset()
            self.clock.reset()
        if not self.link.is_open:
            error = self.link.open_error_to_report()
            if error:
                self.get_logger().warning(f'{error}; trying again every '
                                          f'{self.link.max_backoff_s:g} s at most')
            return
        now = self._now()
        for sample in self.parser.feed(self.link.read()):
            if now <= 0.0:
                # Under use_sim_time before the first /clock: a stamp of 0 is no stamp.
                self.samples_before_clock += 1
            elif isinstance(sample, bodyguard.ImuSample):
                self._on_imu(sample, now)
            elif isinstance(sample, bodyguard.CompassSample):
                self._on_compass(sample, now)
            else:
                self._on_status(sample, now)
        if not self.link.is_open:
            self.get_logger().warning(f'lost the board: {self.link.last_error}')

    def _on_imu(self, sample, received_s):
        stamp_s = stamp_counted_frame(self.clock, self.imu_counter, sample.sequence,
                                      received_s)
        self.recent_stamps[sample.sequence] = stamp_s
        while len(self.recent_stamps) > 256:
            self.recent_stamps.popitem(last=False)
        self.imu_frames.tick()
        accel = self.accel_chip.to_si(sample.accel)
        gyro = self.gyro_chip.to_si(sample.gyro)
        self.imu_pub.publish(make_imu(self._header(stamp_s), accel, gyro, self.accel_cov,
                                      self.gyro_cov))

    def _on_compass(self, sample, received_s):
        self.compass_counter.update(sample.sequence)
        self.compass_frames.tick()
        stamp_s = self.recent_stamps.get(sample.imu_sequence, received_s)
        x, y = self.compass_chip.to_si(np.array([sample.x, sample.y]))
        field = np.array([x, y, math.nan])
        self.mag_pub.publish(make_magnetic_field(self._header(stamp_s), field, self.mag_cov))

    def _on_status(self, status, received_s):
        self.status = status
        expected = {'adc bits': (status.adc_bits, self.accel_chip.adc_bits),
                    'g-select range': (bodyguard.G_SELECT_RANGES.get(status.g_select),
                                       self.accel_chip.range_g),
                    'IMU rate': (float(status.imu_rate_hz), self.imu_rate_hz)}
        mismatches = [f'{name} board {board} vs parameter {ours}'
                      for name, (board, ours) in expected.items() if board != ours]
        self.config_mismatch = '; '.join(mismatches)
        self.temperature_pub.publish(Temperature(
            header=self._header(received_s), temperature=float(status.temperature_c),
            variance=0.01 ** 2 / 12.0))

    def _publish_diagnostics(self):
        now = self._now()
        imu_rate = self.imu_frames.rate(now)
        compass_rate = self.compass_frames.rate(now)
        stats = self.parser.stats
        values = {
            'port': self.link.port, 'imu_rate_hz': imu_rate,
            'expected_imu_rate_hz': self.imu_rate_hz, 'compass_rate_hz': compass_rate,
            'imu_frames': self.imu_frames.total, 'compass_frames': self.compass_frames.total,
            'lost_imu_frames': self.imu_counter.lost,
            'lost_compass_frames': self.compass_counter.lost,
            'crc_errors': stats.crc_errors, 'unsupported_frames': stats.unsupported,
            'discarded_bytes': stats.discarded_bytes, 'buffer_overflows': stats.overflows,
            'port_opens': self.link.opens, 'port_losses': self.link.losses,
            'clock_reanchors': self.clock.reanchors,
            'clock_time_base_restarts': self.clock.time_base_restarts,
            'samples_before_clock': self.samples_before_clock, 'last_error': self.link.last_error,
        }
        if not self.link.is_open:
            level, message = common.ERROR, f'port closed: {self.link.last_error}'
        elif self.config_mismatch:
            level, message = common.ERROR, 'board settings differ: ' + self.config_mismatch
        elif imu_rate < 0.9 * self.imu_rate_hz:
            level, message = common.WARN, \
                f'IMU frame rate {imu_rate:.1f} Hz below {self.imu_rate_hz:.0f} Hz'
        elif self.status is not None and self.status.flags & bodyguard.FLAG_COMPASS_MISSING:
            level, message = common.WARN, 'board reports the compass missing'
        else:
            level, message = common.OK, 'streaming'
        array = DiagnosticArray()
        array.header.stamp = self.get_clock().now().to_msg()
        array.status = [common.diagnostic_status(
            f'{self.get_name()}: board link', self.link.port, level, message, values)]
        self.diagnostics_pub.publish(array)

    def shutdown(self):
        """Close the port (the board free-runs; there is nothing to stop)."""
        self.link.close()


def main(args=None):
    """Run the Bodyguard driver until interrupted."""
    return run_node(BodyguardDriverNode, args)


if __name__ == '__main__':
    sys.exit(main())
