# calibration_node settings for the Bodyguard-System (MMA7260QT, ENC-03R, HMC6352 2D
# compass), on top of calibration.yaml. Clip levels follow config/bodyguard.yaml.
/**:
  ros__parameters:
    accel:
      saturation: 19.6133         # MMA7260QT g-select 2 g
      uncalibrated_offset_sigma: 0.4   # zero-g offset 40 mg as simulated
    gyro:
      saturation: 5.236           # ENC-03R +-300 deg/s
      # The ENC-03R's bias is modelled to drift with temperature 2.5x the iNEMO gyros' (0.15
      # against 0.06 deg/s per K, unverified figures: simulation/sensor_errors.py): with the
      # default 2e-5 rad/s per s its bias error on the compass_2d_walk bag outgrows its
      # 1-sigma, with this it matches it (the README's gyro.bias_drift_per_s row has the
      # figures).
      bias_drift_per_s: 5.0e-5
      # Its temperature coefficient before the rests show it: 0.15 deg/s per K as modelled.
      bias_per_kelvin: 2.6e-3
      # Three single-axis ENC-03R parts: 4 % scale (linearity +-5 % FS) and 2 % couplings,
      # as simulated; the rate's covariance carries them until the scale is estimated.
      scale_sigma: 0.04
      coupling_sigma: 0.02
      uncalibrated_offset_sigma: 0.052   # null offset 3 deg/s as simulated
    mag:
      saturation: 0.0002          # HMC6352 +-2 Oe; z is NaN, the planar model is used
      # The board's HMC6352 soft iron (a few %) is identifiable from a walk's turns (gain
      # 1-sigma 0.5-0.7 %) but under auto's 0.2 % bar; fitting the ellipse took 16 simulated
      # hip walks from 1.78 % to 1.51 % median continuous error.
      model: full
