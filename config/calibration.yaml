# calibration_node parameters (SI units: m/s^2, rad/s, tesla). Load with --params-file;
# config/calibration_<board>.yaml then sets what depends on the board's chips.
# Every parameter is described by `ros2 param describe /calibration_node <name>`.
/**:
  ros__parameters:
    calibration_file: '~/.ros/calib3d_ros{namespace}/calibration.yaml'  # {namespace}: one per board; '' = none
    save_min_interval_s: 60.0     # least time between two saves after accepted fits
    stale_timeout_s: 2.0          # a sensor silent this long is STALE on /diagnostics
    diagnostics_period_s: 1.0     # /diagnostics (and ~/markers) period, read-only
    markers:
      enabled: false              # ~/markers: window samples + fitted ellipsoid for RViz
    accel:
      enabled: true
      model: auto                 # auto, offset, sphere, axis or full
      window_size: 600            # quasi-static samples kept for the fit
      refit_period_s: 2.0
      known_field: 9.80665        # local gravity; e.g. 9.8128 in Berlin
      min_samples: 20
      min_coverage: 0.0
      max_rms_residual: 0.02      # fraction of the field
      disturbance_tolerance: 0.1  # |calibrated| off gravity by more: not a static sample
      saturation: 156.9           # per-axis clip level of the chip (16 g)
    gyro:
      enabled: true
      window_size: 3000
      refit_period_s: 1.0
      min_samples: 200
      saturation: 34.9            # 2000 deg/s
    mag:
      enabled: true
      model: auto                 # a planar compass (z = NaN) gets the 2D model
      window_size: 1500
      refit_period_s: 1.0
      known_field: 0.0            # local earth field in tesla (e.g. 4.945e-05); 0.0 = unknown
      min_samples: 100
      min_coverage: 0.1
      max_rms_residual: 0.03
      disturbance_tolerance: 0.15 # a magnet or steel nearby: samples kept out, fit kept
      saturation: 0.0013          # 13 gauss
      soft_iron_sigma: 0.03       # soft iron a sphere fit leaves out, in its 1-sigma
