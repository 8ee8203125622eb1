# dead_reckoning_node parameters (SI units, radians). Load with --params-file.
/**:
  ros__parameters:
    mode: pdr                       # pdr (hip, trunk, wrist) or zupt (board on the foot)
    step_length: 0.0                # m; 0.0 = estimate each step (step_length_model)
    step_length_model: pendulum     # pendulum (trunk rise and cadence) or weinberg
    leg_length: 0.92                # m, greater trochanter to the floor: measure the wearer
    step_length_constant: 0.48      # Weinberg K: L = K * (a_max - a_min)^0.25, a in m/s^2
    declination: 0.0524             # rad, + east; 3 deg E as in Berlin and the simulator
    heading_offset: 0.0             # rad, walking direction minus the board's x heading
    forward_axis: x                 # the board axis the wearer walks along (-z: x vertical)
    frame_id: odom
    child_frame_id: base_link
    input_queue_depth: 200          # queued inputs a descheduled node can catch up on
    path:
      min_distance: 0.2             # m between two poses of the published path
    filter:
      estimate_gyro_bias: false     # the calibration node removes the gyro bias
      startup_gyro_bias: false      # true on a raw gyro only: zero it at its first 1 s of rest
      gyro_noise: 0.003             # rad/s/sqrt(Hz)
      gyro_bias_walk: 2.0e-05       # rad/s^2/sqrt(Hz)
      accel_noise: 0.02             # rad, one averaged gravity observation
      accel_gate: 0.4               # m/s^2 around the gravity reference
      gravity_reference_time_constant: 30.0  # s; the reference follows the averaged |a|
      mag_heading_noise: 0.05       # rad
      mag_magnitude_gate: 0.08      # fraction of the reference field
      mag_inclination_gate: 0.07    # rad
      mag_max_relative_stddev: 0.25 # readings less certain than this x |B| are left out
      planar_mag_inclination: 1.183 # rad (67.8 deg, Berlin) to tilt-compensate a 2D compass
    step:
      peak_threshold: 1.0           # m/s^2
      valley_threshold: 0.0         # m/s^2
      weak_peak_threshold: 0.5      # m/s^2: a slow walk's peaks, once three keep a rhythm
    zupt:
      detector_threshold: 30000.0
      noise: 0.01                   # m/s
      impact_accel_threshold: 3.0   # m/s^2 of linear acceleration: a heel strike
      impact_holdoff: 0.1           # s after a heel strike before a stance may begin
