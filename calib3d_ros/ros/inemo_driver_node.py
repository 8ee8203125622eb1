"""
``inemo_driver``: the ST iNEMO V2 board (UM1017 over USB CDC) to ``imu/data_raw`` and ``imu/mag``.

It connects, sets the accelerometer's range and rate, the magnetometer's gain and rate and
the gyro's range (a board that refuses one of the last three streams on, with a WARN), sets
the raw 100 Hz output mode and starts acquisition; parses the stream (resynchronising after
garbage), converts LSM303DLH, LPR430AL and LY330ALH counts with the datasheet factors,
stamps every sample from the frame counter anchored on the receive times, and reopens a
lost port. Also publishes the
board's STLM75 temperature and LPS001DL pressure. Stops acquisition on shutdown.
"""
import math
import sys
import time

from calib3d_ros.protocols import chip_models, inemo_v2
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
from sensor_msgs.msg import FluidPressure, Imu, MagneticField, Temperature
from std_msgs.msg import Header

# Board temperature / pressure conversions (see board_simulator and SENSORS.md section 6).
TEMPERATURE_COUNTS_PER_C = 256.0  # STLM75 register, 0.5 deg C steps in bits 15..7 [U]
PRESSURE_COUNTS_PER_PA = 0.16  # LPS001DL 16 LSB/mbar [V]
PRESSURE_STD_PA = 30.0  # [U]

PARAMETERS = (
    common.ParameterSpec('port', '/dev/ttyACM0', 'serial device of the board (USB CDC)'),
    common.ParameterSpec('baud', 115200, 'baud rate (ignored by USB CDC, kept for adapters)',
                         low=1200, high=4000000),
    common.ParameterSpec('frame_id', 'imu_link', 'frame_id of the published messages',
                         read_only=False),
    common.ParameterSpec('rate_hz', 100, 'output rate requested with SetOutMode',
                         choices=(10, 25, 30, 50, 100, 400)),
    common.ParameterSpec('accel.range_g', 2, 'LSM303DLH accelerometer full scale, g',
                         choices=(2, 4, 8)),
    common.ParameterSpec('accel.odr_hz', 100, 'LSM303DLH accelerometer data rate set at '
                         'connect (the firmware default 50 Hz repeats samples at 100 Hz)',
                         choices=(50, 100, 400, 1000)),
    common.ParameterSpec('gyro.range_dps', 300.0,
                         'LPR430AL output, set at connect: 300 (4x) or 1200 (1x) deg/s',
                         choices=tuple(inemo_v2.GYRO_FS_CODES)),
    common.ParameterSpec('gyro.adc_bits', 12, 'board ADC resolution for the analog gyros',
                         low=8, high=16),
    common.ParameterSpec('gyro.adc_reference_v', 3.3, 'board ADC full-scale voltage',
                         low=1.0, high=5.0),
    common.ParameterSpec('mag.gain_code', 1, 'LSM303DLH magnetometer GN code, set at '
                         'connect (1 = 1.3 G; the firmware powers up at GN 2)',
                         choices=inemo_v2.MAG_GAIN_CODES),
    common.ParameterSpec('mag.odr_hz', 30.0,
                         'magnetometer data rate, set at connect (the frames repeat it)',
                         choices=tuple(inemo_v2.MAG_ODR_CODES)),
    # Every frame carries the STLM75's reading, but a board's temperature moves by well
    # under 0.1 K a second: at 100 Hz nearly every message would repeat the one before,
    # and each costs its subscribers (the calibration node, a recorder) a delivery.
    common.ParameterSpec('temperature.period_s', 1.0,
                         'publish imu/temperature at most once per this many seconds of '
                         'sample stamps (0 = every frame)', low=0.0, high=3600.0),
) + common.serial_link_parameters()


class InemoDriverNode(Node):
    """The iNEMO V2 driver node."""

    def __init__(self, **kwargs):
        """Declare parameters, create publishers, the link, the session and the timers."""
        super().__init__('inemo_driver', **kwargs)
        values = common.declare_validated_parameters(self, PARAMETERS)
        self.accel_chip = chip_models.Lsm303dlhAccel(range_g=values['accel.range_g'],
                                                     odr_hz=float(values['accel.odr_hz']))
        self.gyro_chip = chip_models.StAnalogGyro(
            range_dps=values['gyro.range_dps'], adc_bits=values['gyro.adc_bits'],
            adc_reference_v=values['gyro.adc_reference_v'])
        self.mag_chip = chip_models.Lsm303dlhMag(gain_code=values['mag.gain_code'],
                                                 odr_hz=values['mag.odr_hz'])
        self.rate_hz = values['rate_hz']
        self.accel_cov = common.diagonal_covariance(self.accel_chip.noise_std_si)
        self.gyro_cov = common.diagonal_covariance(self.gyro_chip.noise_std_si)
        self.mag_cov = common.diagonal_covariance(self.mag_chip.noise_std_si)
        self.mag_hold_frames = max(1, math.ceil(self.rate_hz / values['mag.odr_hz']))

        self.link = SerialLink(values['port'], values['baud'],
                               max_backoff_s=values['reopen.max_backoff_s'])
        self.session = inemo_v2.HostSession(inemo_v2.SessionConfig(
            rate_hz=self.rate_hz, accel_range_g=values['accel.range_g'],
            accel_odr_hz=values['accel.odr_hz'], mag_gain_code=values['mag.gain_code'],
            mag_odr_hz=float(values['mag.odr_hz']),
            gyro_range_dps=float(values['gyro.range_dps'])))
        self.parser = inemo_v2.StreamParser(
            mode=self.session.mode,
            count_limits=dict(inemo_v2.RAW_COUNT_LIMITS,
                              gyro=inemo_v2.gyro_count_limits(values['gyro.adc_bits'])))
        self.counter = SequenceCounter()
        self.clock = SampleClock(float(self.rate_hz))
        self.frames = common.RateMeter()
        self.mag_overflows = 0
        self._last_mag = None
        self._frames_since_mag = 0

        qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        self.imu_pub = self.create_publisher(Imu, 'imu/data_raw', qos)
        self.mag_pub = self.create_publisher(MagneticField, 'imu/mag', qos)
        self.temperature_pub = self.create_publisher(Temperature, 'imu/temperature', qos)
        self._temperature_period_s = float(values['temperature.period_s'])
        self._temperature_stamp_s = None
        self.pressure_pub = self.create_publisher(FluidPressure, 'imu/pressure', qos)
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

    def _poll(self):
        now = self._now()
        # The handshake's timeouts and the reopen backoff run on the host's steady clock.
        monotonic = time.monotonic()
        if self.link.poll_reopen(monotonic):
            self.get_logger().info(f'opened {self.link.port}')
            self.parser.reset()
            self.session.restart(monotonic)
            self.counter.reset()
            self.clock.reset()
        if not self.link.is_open:
            error = self.link.open_error_to_report()
            if error:
                self.get_logger().warning(f'{error}; trying again every '
                                          f'{self.link.max_backoff_s:g} s at most')
            return
        request = self.session.poll(monotonic)
        if request:
            self.link.write(request)
        for frame in self.parser.feed(self.link.read()):
            sample = self.session.handle(frame, monotonic)
            if sample is not None and now <= 0.0:
                # Under use_sim_time before the first /clock: a stamp of 0 is no stamp.
                self.samples_before_clock += 1
            elif sample is not None:
                self._publish_sample(sample, now)
        if not self.link.is_open:
            self.get_logger().warning(f'lost the board: {self.link.last_error}')

    def _publish_sample(self, sample, received_s):
        stamp_s = stamp_counted_frame(self.clock, self.counter, sample.counter, received_s)
        self.frames.tick()
        header = Header(stamp=seconds_to_stamp(stamp_s),
                        frame_id=self.get_parameter('frame_id').value)
        if sample.accel is not None and sample.gyro is not None:
            accel = self.accel_chip.to_si(sample.accel)
            gyro = self.gyro_chip.to_si(sample.gyro)
            self.imu_pub.publish(make_imu(header, accel, gyro, self.accel_cov, self.gyro_cov))
        if sample.mag is not None:
            self._publish_mag(header, sample.mag)
        if sample.temperature is not None and self._temperature_due(stamp_s):
            self.temperature_pub.publish(Temperature(
                header=header, temperature=sample.temperature / TEMPERATURE_COUNTS_PER_C,
                variance=0.5 ** 2 / 12.0))
        if sample.pressure is not None:
            self.pressure_pub.publish(FluidPressure(
                header=header, fluid_pressure=sample.pressure / PRESSURE_COUNTS_PER_PA,
                variance=PRESSURE_STD_PA ** 2))

    def _temperature_due(self, stamp_s):
        last = self._temperature_stamp_s
        if last is not None and 0.0 <= stamp_s - last < self._temperature_period_s:
            return False
        self._temperature_stamp_s = stamp_s
        return True

    def _publish_mag(self, header, counts):
        """Publish a new magnetometer sample; the 100 Hz frames repeat the 30 Hz chip value."""
        self._frames_since_mag += 1
        if -4096 in counts:
            self.mag_overflows += 1
            return
        if counts == self._last_mag and self._frames_since_mag < self.mag_hold_frames:
            return
        self._last_mag = counts
        self._frames_since_mag = 0
        field = self.mag_chip.to_si(np.asarray(counts))
        self.mag_pub.publish(make_magnetic_field(header, field, self.mag_cov))

    def _publish_diagnostics(self):
        now = self._now()
        rate = self.frames.rate(now)
        stats = self.parser.stats
        values = {
            'port': self.link.port, 'session': self.session.state,
            'frame_rate_hz': rate, 'expected_rate_hz': float(self.rate_hz),
            'frames': self.frames.total, 'lost_frames': self.counter.lost,
            'counter_restarts': self.counter.restarts,
            'discarded_bytes': stats.discarded_bytes, 'resyncs': stats.resyncs,
            'implausible_frames': stats.implausible_frames,
            'buffer_overflows': stats.overflows, 'nacks': self.session.nacks,
            'timeouts': self.session.timeouts, 'stalls': self.session.stalls,
            'port_opens': self.link.opens,
            'port_losses': self.link.losses, 'mag_overflows': self.mag_overflows,
            'clock_reanchors': self.clock.reanchors,
            'clock_time_base_restarts': self.clock.time_base_restarts,
            'samples_before_clock': self.samples_before_clock,
            'last_error': self.session.last_error or self.link.last_error,
            'refused_settings': '; '.join(self.session.refused_settings) or 'none',
        }
        if not self.link.is_open:
            level, message = common.ERROR, f'port closed: {self.link.last_error}'
        elif self.session.state != 'streaming':
            level, message = common.WARN, f'handshake: {self.session.state} ' \
                f'({self.session.last_error or "waiting for the board"})'
        elif rate < 0.9 * self.rate_hz:
            level, message = common.WARN, f'frame rate {rate:.1f} Hz below {self.rate_hz} Hz'
        elif self.session.refused_settings:
            level, message = common.WARN, (
                'streaming; the board refused ' + '; '.join(self.session.refused_settings)
                + ': its counts are converted as if it had taken them')
        else:
            level, message = common.OK, 'streaming'
        array = DiagnosticArray()
        array.header.stamp = self.get_clock().now().to_msg()
        array.status = [common.diagnostic_status(
            f'{self.get_name()}: board link', self.link.port, level, message, values)]
        self.diagnostics_pub.publish(array)

    def shutdown(self):
        """Stop acquisition and close the port."""
        if self.link.is_open:
            self.link.write(self.session.stop())
        self.link.close()


def main(args=None):
    """Run the iNEMO V2 driver until interrupted."""
    return run_node(InemoDriverNode, args)


if __name__ == '__main__':
    sys.exit(main())
