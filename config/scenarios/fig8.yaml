# Paper Fig 8: non-null interaction force, constant impedance (MODEL.md §7).
# F_int steps (measured by the load cell) give steady errors e = F_int / S_d exactly; the
# output stays within a few mm of 0, where S_d = 50 N/m needs no stiffness raise. At
# t = 30 s an abrupt 8 mm step of delta_d (4 times the range before it) forces the
# controller to raise the co-contraction (S_c > S_d) with one input at u_min = (1 V)^2. The
# step is sized so that the output (up to 10 mm with F_int) needs no more than ~8 kV,
# inside the controller's field limit.
kind: closed_loop
description: "Fig 8: F_int steps with S_d = 50 N/m, b = 10 N s/m; abrupt 8 mm step at 30 s"
duration: 60.0           # s
delta_d:                 # m
  step_times: [30.0]
  step_values: [0.008]
  ramp_time: 0.0         # abrupt
S_d:                     # N/m
  offset: 50.0
b:                       # N s/m
  offset: 10.0
external_force:          # N, F_int seen by the load cell
  step_times: [5.0, 12.0, 20.0, 45.0]
  step_values: [0.05, -0.05, 0.1, -0.1]
