# bodyguard_driver parameters: the Bodyguard-System board (docs/bodyguard_protocol.md).
# The ADC and amplifier values are assumptions [U]; the status frame reports the firmware's
# ADC bits, g-select and rate, and a mismatch shows as an ERROR on /diagnostics.
/**:
  ros__parameters:
    port: /dev/ttyUSB0
    baud: 115200
    frame_id: imu_link
    imu_rate_hz: 100.0
    adc:
      bits: 12
      reference_v: 3.3
    accel:
      range_g: 2.0            # MMA7260QT g-select: 1.5, 2.0, 4.0 or 6.0
      zero_g_v: 1.65          # VDD / 2 (ratiometric)
    gyro:
      amplifier_gain: 5.0     # ENC-03R 0.67 mV/(deg/s) times this
      zero_rate_v: 1.65
    compass:
      counts_per_gauss: 256.0 # HMC6352 raw mode, 10 bit over +-2 Oe [U]
    poll_period_s: 0.005
    reopen:
      max_backoff_s: 5.0
    diagnostics_period_s: 1.0
