# inemo_driver parameters: ST iNEMO V2 (STEVAL-MKI062V2) over its USB CDC port (UM1017).
# Factors are the datasheet ones (SENSORS.md): the calibration node corrects the rest.
/**:
  ros__parameters:
    port: /dev/ttyACM0
    baud: 115200              # USB CDC ignores it
    frame_id: imu_link
    rate_hz: 100              # SetOutMode frequency: 10, 25, 30, 50, 100 or 400
    accel:
      range_g: 2              # LSM303DLH full scale, set at connect: 2, 4 or 8 (wrist 4, foot 8)
      odr_hz: 100             # set at connect: 50 (firmware default), 100, 400 or 1000
    gyro:
      range_dps: 300.0        # set at connect: LPR430AL 4x output (300) or 1x (1200); LY330ALH stays 300
      adc_bits: 12            # STM32F103 ADC
      adc_reference_v: 3.3
    mag:
      gain_code: 1            # set at connect: LSM303DLH GN 1..7, 1 = +-1.3 G (1055 / 950 LSB/G)
      odr_hz: 30.0            # set at connect: 0.75, 1.5, 3, 7.5, 15, 30 or 75; the 100 Hz frames repeat it
    temperature:
      period_s: 1.0           # imu/temperature at most once a second (0 = every frame)
    poll_period_s: 0.005
    reopen:
      max_backoff_s: 5.0
    diagnostics_period_s: 1.0
