"""
Counts <-> SI conversions of every chip on the two boards, with their nominal noise.

The factors are the datasheet (nominal) ones a driver must use: a real part deviates from
them, which is what the calibration estimates. Provenance tags follow SENSORS.md: [V] read
in a datasheet / vendor source, [D] derived from [V] numbers, [U] assumed (a family or
typical value). Every class converts whole arrays: ``to_si(counts)`` and
``to_counts(si)`` (rounded, clipped to the chip's output range: that is the quantisation
and saturation the simulator applies).
"""
from dataclasses import dataclass
import math

import numpy as np

STANDARD_GRAVITY = 9.80665
GAUSS_TO_TESLA = 1e-4
DEG_TO_RAD = math.pi / 180.0

# LSM303DLH accelerometer, 12-bit right-justified values: mg per LSB by full scale [V].
LSM303DLH_ACCEL_MG_PER_LSB = {2: 1.0, 4: 2.0, 8: 3.9}
# CTRL_REG4_A FS field value by full scale [V] (01 = 4 g, 11 = 8 g).
LSM303DLH_ACCEL_FS_CODE = {2: 0, 4: 1, 8: 3}
# LSM303DLH magnetometer gain code GN -> (range gauss, XY LSB/gauss, Z LSB/gauss) [V].
LSM303DLH_MAG_GAINS = {
    1: (1.3, 1055.0, 950.0),
    2: (1.9, 795.0, 710.0),
    3: (2.5, 635.0, 570.0),
    4: (4.0, 430.0, 385.0),
    5: (4.7, 375.0, 335.0),
    6: (5.6, 320.0, 285.0),
    7: (8.1, 230.0, 205.0),
}
# MMA7260QT sensitivity in mV/g by g-select range [V].
MMA7260_MV_PER_G = {1.5: 800.0, 2.0: 600.0, 4.0: 300.0, 6.0: 200.0}


class ChipConfigError(ValueError):
    """A chip setting that the part does not support."""


def _as_array(values):
    return np.asarray(values, dtype=float)


@dataclass(frozen=True)
class Lsm303dlhAccel:
    """
    LSM303DLH accelerometer: 12-bit counts (already shifted right by 4) <-> m/s^2.

    Noise density 220 ug/sqrt(Hz) is the DLHC figure [U]; the sensitivity table is [V].
    """

    range_g: int = 2
    odr_hz: float = 100.0
    noise_density_g: float = 220e-6

    def __post_init__(self):
        """Reject a full scale the chip does not have."""
        if self.range_g not in LSM303DLH_ACCEL_MG_PER_LSB:
            raise ChipConfigError(
                f'LSM303DLH accel range must be one of {sorted(LSM303DLH_ACCEL_MG_PER_LSB)} g, '
                f'not {self.range_g}')

    @property
    def si_per_count(self):
        """Return m/s^2 per LSB."""
        return LSM303DLH_ACCEL_MG_PER_LSB[self.range_g] * 1e-3 * STANDARD_GRAVITY

    @property
    def count_limits(self):
        """Return the (min, max) 12-bit two's-complement output."""
        return -2048, 2047

    def to_si(self, counts):
        """Return m/s^2 for counts."""
        return _as_array(counts) * self.si_per_count

    def to_counts(self, si):
        """Return rounded, saturated counts for m/s^2."""
        low, high = self.count_limits
        return np.clip(np.round(_as_array(si) / self.si_per_count), low, high).astype(np.int64)

    @property
    def noise_std_si(self):
        """Return the per-sample 1-sigma noise (density over the ODR/2 bandwidth), m/s^2."""
        return self.noise_density_g * STANDARD_GRAVITY * math.sqrt(self.odr_hz / 2.0)


@dataclass(frozen=True)
class Lsm303dlhMag:
    """
    LSM303DLH magnetometer: counts (X, Y, Z register order on the DLH) <-> tesla.

    Gains by GN code are [V]; noise about 2 LSB rms at 1.3 G is [U].
    """

    gain_code: int = 1
    odr_hz: float = 30.0
    noise_counts: float = 2.0

    def __post_init__(self):
        """Reject a gain code outside 1..7."""
        if self.gain_code not in LSM303DLH_MAG_GAINS:
            raise ChipConfigError(f'LSM303DLH mag gain code must be 1..7, not {self.gain_code}')

    @property
    def counts_per_tesla(self):
        """Return LSB per tesla for the x, y, z axes (z has its own gain)."""
        _, xy, z = LSM303DLH_MAG_GAINS[self.gain_code]
        return np.array([xy, xy, z]) / GAUSS_TO_TESLA

    @property
    def count_limits(self):
        """Return the valid output range (-2048..2047; -4096 flags an overflow)."""
        return -2048, 2047

    def to_si(self, counts):
        """Return tesla for counts (shape (..., 3))."""
        return _as_array(counts) / self.counts_per_tesla

    def to_counts(self, si):
        """Return rounded counts for tesla; an overflowing axis reads -4096 as the chip does."""
        raw = np.round(_as_array(si) * self.counts_per_tesla)
        low, high = self.count_limits
        return np.where((raw < low) | (raw > high), -4096, raw).astype(np.int64)

    @property
    def noise_std_si(self):
        """Return the per-sample 1-sigma noise per axis, tesla (3,)."""
        return self.noise_counts / self.counts_per_tesla


@dataclass(frozen=True)
class StAnalogGyro:
    """
    LPR430AL (x, y) and LY330ALH (z) through the iNEMO's 12-bit 3.3 V ADC, minus the Vref channel.

    Sensitivities 3.33 (LPR, 4x output) and 3.752 mV/(deg/s) (LY) are [V], ADC 12 bit at
    3.3 V full scale [D]; noise density 0.035 deg/s/sqrt(Hz) and 140 Hz bandwidth are [U].
    The raw-rate counts are ADC(axis) - ADC(ref) with the firmware's Y negation already
    applied, so they are in the board frame.
    """

    range_dps: float = 300.0
    adc_bits: int = 12
    adc_reference_v: float = 3.3
    sensitivity_mv_per_dps: tuple = (3.33, 3.33, 3.752)
    noise_density_dps: float = 0.035
    bandwidth_hz: float = 140.0

    def __post_init__(self):
        """Reject a range other than 300 / 1200 deg/s (LPR430AL 4x / 1x output) or a bad ADC."""
        if self.range_dps not in (300.0, 1200.0):
            raise ChipConfigError(f'gyro range must be 300 or 1200 deg/s, not {self.range_dps}')
        if not 8 <= self.adc_bits <= 16 or self.adc_reference_v <= 0.0:
            raise ChipConfigError('ADC must have 8..16 bits and a positive reference')

    @property
    def counts_per_rad_s(self):
        """Return LSB per rad/s for x, y, z."""
        sensitivity = np.array(self.sensitivity_mv_per_dps, dtype=float)
        if self.range_dps == 1200.0:
            sensitivity[:2] = 0.83  # LPR430AL 1x output [V]
        counts_per_dps = sensitivity * 1e-3 * (2 ** self.adc_bits) / self.adc_reference_v
        return counts_per_dps / DEG_TO_RAD

    @property
    def count_limits(self):
        """Return per-axis (min, max) counts inside the chip range (the LY330ALH stays 300)."""
        ranges = np.array([self.range_dps, self.range_dps, 300.0])
        limit = np.round(ranges * DEG_TO_RAD * self.counts_per_rad_s)
        return -limit, limit

    def to_si(self, counts):
        """Return rad/s for counts (shape (..., 3))."""
        return _as_array(counts) / self.counts_per_rad_s

    def to_counts(self, si):
        """Return rounded counts for rad/s, saturated at the chip's full scale."""
        low, high = self.count_limits
        return np.clip(np.round(_as_array(si) * self.counts_per_rad_s), low, high).astype(
            np.int64)

    @property
    def noise_std_si(self):
        """Return the per-sample 1-sigma rate noise (density over the bandwidth), rad/s."""
        return self.noise_density_dps * DEG_TO_RAD * math.sqrt(self.bandwidth_hz * math.pi / 2)


@dataclass(frozen=True)
class Mma7260Accel:
    """
    MMA7260QT through a microcontroller ADC: unsigned ADC counts <-> m/s^2.

    Sensitivity per g-select and the 1.65 V zero-g level (VDD/2 at 3.3 V) are [V];
    the ADC width and reference are board choices (default 12 bit, 3.3 V) [U];
    noise density 350 ug/sqrt(Hz) and 150 Hz (z) bandwidth are [U].
    """

    range_g: float = 1.5
    adc_bits: int = 12
    adc_reference_v: float = 3.3
    zero_g_v: float = 1.65
    noise_density_g: float = 350e-6
    bandwidth_hz: float = 150.0

    def __post_init__(self):
        """Reject a g-select range the part lacks or a bad ADC."""
        if self.range_g not in MMA7260_MV_PER_G:
            raise ChipConfigError(
                f'MMA7260 range must be one of {sorted(MMA7260_MV_PER_G)} g, not {self.range_g}')
        if not 8 <= self.adc_bits <= 16 or self.adc_reference_v <= 0.0:
            raise ChipConfigError('ADC must have 8..16 bits and a positive reference')

    @property
    def volts_per_count(self):
        """Return the ADC step in volts."""
        return self.adc_reference_v / (2 ** self.adc_bits)

    @property
    def counts_per_si(self):
        """Return ADC counts per m/s^2."""
        return MMA7260_MV_PER_G[self.range_g] * 1e-3 / STANDARD_GRAVITY / self.volts_per_count

    @property
    def zero_counts(self):
        """Return the nominal zero-g ADC reading."""
        return self.zero_g_v / self.volts_per_count

    @property
    def count_limits(self):
        """Return the ADC's (min, max) reading."""
        return 0, 2 ** self.adc_bits - 1

    def to_si(self, counts):
        """Return m/s^2 for unsigned ADC counts."""
        return (_as_array(counts) - self.zero_counts) / self.counts_per_si

    def to_counts(self, si):
        """Return rounded ADC counts for m/s^2, clipped to the ADC range (rails)."""
        low, high = self.count_limits
        raw = np.round(_as_array(si) * self.counts_per_si + self.zero_counts)
        return np.clip(raw, low, high).astype(np.int64)

    @property
    def noise_std_si(self):
        """Return the per-sample 1-sigma noise, m/s^2."""
        return self.noise_density_g * STANDARD_GRAVITY * math.sqrt(
            self.bandwidth_hz * math.pi / 2)


@dataclass(frozen=True)
class Enc03rGyro:
    """
    Murata ENC-03R through an amplifier and a microcontroller ADC: counts <-> rad/s.

    0.67 mV/(deg/s), +-300 deg/s and the 1.35 V null are [V]. The Bodyguard amplifier is
    unpublished: a DC-coupled gain (default 5) re-centred on ``zero_rate_v`` = 1.65 V is [U];
    the noise density of 0.05 deg/s/sqrt(Hz) over a 50 Hz response is [U].
    """

    amplifier_gain: float = 5.0
    adc_bits: int = 12
    adc_reference_v: float = 3.3
    zero_rate_v: float = 1.65
    range_dps: float = 300.0
    noise_density_dps: float = 0.05
    bandwidth_hz: float = 50.0

    def __post_init__(self):
        """Reject a non-positive gain or a bad ADC."""
        if self.amplifier_gain <= 0.0:
            raise ChipConfigError(f'amplifier gain must be > 0, not {self.amplifier_gain}')
        if not 8 <= self.adc_bits <= 16 or self.adc_reference_v <= 0.0:
            raise ChipConfigError('ADC must have 8..16 bits and a positive reference')

    @property
    def counts_per_si(self):
        """Return ADC counts per rad/s."""
        volts_per_dps = 0.67e-3 * self.amplifier_gain
        return volts_per_dps / DEG_TO_RAD * (2 ** self.adc_bits) / self.adc_reference_v

    @property
    def zero_counts(self):
        """Return the nominal zero-rate ADC reading."""
        return self.zero_rate_v * (2 ** self.adc_bits) / self.adc_reference_v

    @property
    def count_limits(self):
        """Return the reachable (min, max) reading: chip range and ADC rails."""
        span = self.range_dps * DEG_TO_RAD * self.counts_per_si
        return (max(0, int(round(self.zero_counts - span))),
                min(2 ** self.adc_bits - 1, int(round(self.zero_counts + span))))

    def to_si(self, counts):
        """Return rad/s for unsigned ADC counts."""
        return (_as_array(counts) - self.zero_counts) / self.counts_per_si

    def to_counts(self, si):
        """Return rounded ADC counts for rad/s, saturated."""
        low, high = self.count_limits
        raw = np.round(_as_array(si) * self.counts_per_si + self.zero_counts)
        return np.clip(raw, low, high).astype(np.int64)

    @property
    def noise_std_si(self):
        """Return the per-sample 1-sigma noise, rad/s."""
        return self.noise_density_dps * DEG_TO_RAD * math.sqrt(self.bandwidth_hz * math.pi / 2)


@dataclass(frozen=True)
class Hmc6352Compass:
    """
    HMC6352 raw X / Y output (10-bit two's complement ADC counts) <-> tesla.

    The datasheet gives no counts-per-gauss figure; 10 bits over its +-2 Oe range gives
    256 counts/gauss [U]. Output rate 10 Hz (continuous mode) is [V]; noise 1 count is [U].
    """

    counts_per_gauss: float = 256.0
    rate_hz: float = 10.0
    noise_counts: float = 1.0

    def __post_init__(self):
        """Reject a non-positive scale."""
        if self.counts_per_gauss <= 0.0:
            raise ChipConfigError(f'counts per gauss must be > 0, not {self.counts_per_gauss}')

    @property
    def counts_per_tesla(self):
        """Return LSB per tesla."""
        return self.counts_per_gauss / GAUSS_TO_TESLA

    @property
    def count_limits(self):
        """Return the 10-bit signed range."""
        return -512, 511

    def to_si(self, counts):
        """Return tesla for (..., 2) counts."""
        return _as_array(counts) / self.counts_per_tesla

    def to_counts(self, si):
        """Return rounded, saturated counts for (..., 2) tesla."""
        low, high = self.count_limits
        return np.clip(np.round(_as_array(si) * self.counts_per_tesla), low, high).astype(
            np.int64)

    @property
    def noise_std_si(self):
        """Return the per-sample 1-sigma noise per axis, tesla."""
        return self.noise_counts / self.counts_per_tesla
