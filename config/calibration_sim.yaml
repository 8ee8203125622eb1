# calibration_node settings for sim_board (a simulated iNEMO V2 by default): the same clip
# levels as the real board, and the simulator's earth field.
/**:
  ros__parameters:
    accel:
      saturation: 19.6133
    gyro:
      saturation: 5.236
    mag:
      saturation: 0.00013
      known_field: 4.95e-05       # sim_board's field.magnitude_t
