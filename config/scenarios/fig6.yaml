# Paper Fig 6: F_int = 0, large damping b = 50 N s/m, S_d a sinusoid of mean 25 N/m and
# amplitude 12.5 N/m (MODEL.md §7). The paper gives no reference trajectory; this one steps
# delta_d abruptly between +-2 mm. Where S_d is large (near t = 5, 25 s)
# the inputs stay admissible and S_c = S_d; where it is small (near t = 15, 35 s) the
# controller raises the co-contraction S_c > S_d and one input sits at u_min = (1 V)^2.
kind: closed_loop
description: "Fig 6: F_int = 0, b = 50 N s/m, S_d = 25 + 12.5 sin(2 pi t / 20 s) N/m"
duration: 40.0           # s
delta_d:                 # m
  step_times: [2.0, 12.0, 22.0, 32.0]
  step_values: [0.002, -0.002, 0.002, 0.0]
  ramp_time: 0.0          # abrupt steps: the response shows the impedance
S_d:                     # N/m
  offset: 25.0
  sine_amplitude: 12.5
  sine_frequency_hz: 0.05
b:                       # N s/m
  offset: 50.0
