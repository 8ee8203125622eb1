"""Counts <-> SI of the boards' chips against the datasheet figures in SENSORS.md."""
import math

from calib3d_ros.protocols import chip_models as chips
import numpy as np
import pytest


def test_lsm303dlh_accel_sensitivity_and_saturation():
    accel = chips.Lsm303dlhAccel(range_g=2)
    assert accel.to_si(1000) == pytest.approx(chips.STANDARD_GRAVITY)  # 1 mg/LSB
    assert chips.Lsm303dlhAccel(range_g=8).si_per_count == pytest.approx(
        3.9e-3 * chips.STANDARD_GRAVITY)
    assert accel.to_counts([100.0, -100.0, 0.0]).tolist() == [2047, -2048, 0]
    with pytest.raises(chips.ChipConfigError):
        chips.Lsm303dlhAccel(range_g=16)


def test_lsm303dlh_mag_gain_table_and_overflow():
    mag = chips.Lsm303dlhMag(gain_code=1)
    field = mag.to_si([1055, 1055, 950])
    assert field == pytest.approx([1e-4, 1e-4, 1e-4])  # 1 gauss on every axis
    assert chips.Lsm303dlhMag(gain_code=2).counts_per_tesla[0] == pytest.approx(795e4)
    assert mag.to_counts([1e-3, 0.0, 0.0]).tolist() == [-4096, 0, 0]  # chip's overflow code


def test_st_analog_gyro_counts_match_the_firmware_factors():
    gyro = chips.StAnalogGyro()
    counts_per_dps = gyro.counts_per_rad_s * math.pi / 180.0
    assert counts_per_dps[0] == pytest.approx(4.13, abs=0.01)  # LPR430AL, firmware 4.13
    assert counts_per_dps[2] == pytest.approx(4.657, abs=0.01)  # LY330ALH theory
    low, high = gyro.count_limits
    assert high[0] == pytest.approx(300 * 4.133, abs=1)
    wide = chips.StAnalogGyro(range_dps=1200.0)
    assert wide.count_limits[1][2] == high[2]  # the yaw part has no 1200 deg/s output


def test_mma7260_and_enc03r_through_the_adc():
    accel = chips.Mma7260Accel(range_g=1.5, adc_bits=12)
    assert accel.counts_per_si * chips.STANDARD_GRAVITY == pytest.approx(993, abs=1)
    assert accel.to_si(accel.zero_counts) == pytest.approx(0.0)
    assert chips.Mma7260Accel(range_g=6.0, adc_bits=10).counts_per_si * \
        chips.STANDARD_GRAVITY == pytest.approx(62, abs=0.5)
    gyro = chips.Enc03rGyro(amplifier_gain=1.0, adc_bits=12)
    assert gyro.counts_per_si * math.pi / 180 == pytest.approx(0.83, abs=0.01)
    values = np.array([0.5, -1.0, 2.0])
    assert np.abs(gyro.to_si(gyro.to_counts(values)) - values).max() < 1 / gyro.counts_per_si


def test_hmc6352_is_two_axis():
    compass = chips.Hmc6352Compass()
    assert compass.to_counts([20e-6, -20e-6]).tolist() == [51, -51]
    assert compass.to_counts([1e-3, 0.0]).tolist() == [511, 0]


def test_noise_figures_are_positive_and_plausible():
    assert 0.01 < chips.Lsm303dlhAccel().noise_std_si < 0.05  # m/s^2 at 100 Hz
    assert 0.002 < chips.StAnalogGyro().noise_std_si < 0.01  # rad/s
    assert np.all(chips.Lsm303dlhMag().noise_std_si < 0.5e-6)
