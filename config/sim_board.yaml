# sim_board parameters: a simulated wearer and board (the demo's default source).
# mode direct publishes imu/data_raw + imu/mag itself; mode pty serves the board's bytes
# on a pseudo-terminal (symlink `port`) for inemo_driver / bodyguard_driver.
/**:
  ros__parameters:
    scenario: hip_walk_loop   # see `python -m calib3d_ros simulate --list`
    seed: 1
    board: ''                 # '' = the scenario's own board (bodyguard for compass_2d_walk)
    duration_s: 0.0           # 0.0 = the whole scenario
    mode: direct
    port: ''                  # pty mode: e.g. /tmp/sim_inemo (the driver's `port`)
    speed: 1.0                # simulated seconds per wall second
    publish_clock: false      # true: drive /clock, run the other nodes with use_sim_time
    frame_id: imu_link
    exit_at_end: false
    field:
      magnitude_t: 4.95e-05   # Berlin 2012 (WMM: 49.45 uT)
      inclination_deg: 68.0
      declination_deg: 3.0
    fault:
      garbage_rate_hz: 0.0
      truncate_probability: 0.0
      corrupt_probability: 0.0
      drop_probability: 0.0
      nack_commands: 0
      vanish_at_s: -1.0       # -1.0 = never
      vanish_for_s: 1.0
