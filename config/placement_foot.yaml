# What a foot-mounted board needs beyond its board's files (launch placement:=foot).
/**/dead_reckoning_node:
  ros__parameters:
    mode: zupt                      # zero-velocity-aided INS: the foot stands still each step
