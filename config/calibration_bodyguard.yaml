# calibration_node settings for the Bodyguard-System (MMA7260QT, ENC-03R, HMC6352 2D
# compass), on top of calibration.yaml. Clip levels follow config/bodyguard.yaml.
/**:
  ros__parameters:
    accel:
      saturation: 19.6133         # MMA7260QT g-select 2 g
    gyro:
      saturation: 5.236           # ENC-03R +-300 deg/s
    mag:
      saturation: 0.0002          # HMC6352 +-2 Oe; z is NaN, the planar model is used
