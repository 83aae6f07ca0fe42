# An identification experiment (see `identify` in the README): one 60 s run from which every
# default parameter of `identify` (C1, C3, c1, c2, v1, v2, chi, m) can be told apart.
# Open loop, motion imposed by a stage (as for Fig 5), supplies commanded, load cell measuring
# F_int = m delta'' + F_ve + F_em (Eq 21). What each part shows:
# - position steps (min-jerk, 0.3 s) held 4.7 s, over +-30 mm: the force-stretch curve of the
#   films (Yeoh C1, C3: the larger the stroke, the better C3 shows) and, after each step, the
#   force relaxing with the rates v1 (1/4.3 s) and v2 (1/0.7 s), weights c1, c2 (Eq 4);
# - voltage steps on each film, alone and together, at different positions: chi (F_em is
#   proportional to alpha V^2, Eq 20), apart from the films' stiffness;
# - a chirp of 1.5 mm from 0.3 to 8 Hz (47-59 s): the inertial force m delta'' (up to
#   0.4 N at 8 Hz) and the relaxation's frequency response.
# Safe field: at most 4 kV, where the thinnest film (x = 50 mm, 46 um) sees 87 MV/m, well
# below the 150 MV/m breakdown (MODEL.md §8); `sim` refuses a variant that would exceed it.
# Sensors: a 1 um encoder and a 2 mN load cell (white noise, seeded).
kind: imposed_motion
description: "Identification excitation: position steps, voltage steps, a 0.3-8 Hz chirp"
duration: 60.0                 # s
sample_rate_hz: 1000.0         # Hz, measurements and commands
plant:
  sensors:
    position_noise: 1.0e-6     # m
    force_noise: 2.0e-3        # N
delta:                         # m, imposed position
  step_times: [1.0, 6.0, 11.0, 16.0, 21.0, 26.0, 31.0, 36.0, 41.0]
  step_values: [0.012, 0.030, 0.0, -0.015, -0.030, 0.006, 0.022, -0.008, 0.0]
  ramp_time: 0.3               # s, min-jerk
chirp:                         # m, added to delta
  amplitude: 0.0015
  f_start: 0.3                 # Hz
  f_end: 8.0                   # Hz
  start: 47.0                  # s
  end: 59.0                    # s
V1:                            # V, supply 1 command
  step_times: [8.0, 14.0, 27.0, 33.0, 50.0, 56.0]
  step_values: [4000.0, 0.0, 3000.0, 0.0, 3500.0, 0.0]
V2:                            # V, supply 2 command
  step_times: [18.0, 24.0, 37.0, 43.0, 50.0, 56.0]
  step_values: [4000.0, 0.0, 3000.0, 0.0, 2500.0, 0.0]
