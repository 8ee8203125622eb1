# What a wrist-worn board needs beyond its board's files (launch placement:=wrist). Load
# after calibration.yaml / calibration_<board>.yaml and dead_reckoning.yaml.
/**/calibration_node:
  ros__parameters:
    mag:
      # A wrist swings through a cap of 6-9 % of the sphere: with the default 0.1 the wrist
      # bag stays collecting; with 0.05 its direction error is 1.09x the offline fit's.
      min_coverage: 0.05
/**/dead_reckoning_node:
  ros__parameters:
    # The trunk's rise does not reach the wrist: the pendulum's steps came out 28-33 % short
    # on the simulated wrist walks, Weinberg's 8-11 %. Better still: set step_length.
    step_length_model: weinberg
