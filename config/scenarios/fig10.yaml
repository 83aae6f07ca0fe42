# Paper Fig 10: Fig 8 (fig8.yaml) with model uncertainty and the disturbance observer on
# (MODEL.md §6-7). The plant's films differ from the controller's nominal model (the paper
# gives no numbers; chosen here): Yeoh C1 +15 %, relaxation c1 -15 % (c2 follows from
# c0 + c1 + c2 = 1), relaxation rate v1 +20 %, Maxwell correction chi (so alpha) +10 %.
# The unexplained force is F_dist; the DOB (L = 100 1/s) estimates it as L/(s + L) F_dist
# and the law cancels it, so the output follows the ideal Eq 28 response except during
# fast transients. Compare with `--set controller.dob_enabled=false`. The profiles are
# fig8's.
kind: closed_loop
description: "Fig 10: Fig 8 with a 10-20 % model mismatch, disturbance observer on (L = 100)"
duration: 60.0           # s
plant:
  films:
    C1: 35061.2          # Pa, nominal 30488
    c1: 0.187            # nominal 0.22
    c2: -0.017           # = 1 - c0 - c1 (nominal -0.05)
    v1: 5.16             # 1/s, nominal 4.30
    chi: 0.66            # nominal 0.6
controller:
  dob_enabled: true
  dob_gain: 100.0        # 1/s, L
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
