# calibration_node settings for the ST iNEMO V2 (LSM303DLH, LPR430AL + LY330ALH), on top
# of calibration.yaml. Clip levels follow config/inemo.yaml's ranges: change them together.
/**:
  ros__parameters:
    accel:
      saturation: 19.6133         # LSM303DLH +-2 g (4 g: 39.2266, 8 g: 78.4532)
    gyro:
      saturation: 5.236           # LPR430AL / LY330ALH +-300 deg/s
    mag:
      saturation: 0.00013         # LSM303DLH +-1.3 gauss
