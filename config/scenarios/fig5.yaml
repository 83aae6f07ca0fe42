# Paper Fig 5: open-loop force-position (FP) curves (MODEL.md §7).
# The output is driven along delta = amplitude * sin(2 pi f t) from relaxed films, with m = 0
# and F_int = 0 otherwise; "force" is what a load cell must apply to impose the motion,
# F = F_ve + F_em (Eq 21). One curve per frequency and voltage set (v1[i], v2[i]).
kind: force_position
description: "Fig 5: FP curves at 1 mHz and 0.5 Hz for {0,0}, {6.7 kV,0}, {0,6.7 kV}"
amplitude: 0.04            # m, the paper's "40 mm amplitude" (0.02 is also sensible)
frequencies_hz: [0.001, 0.5]
v1: [0.0, 6700.0, 0.0]     # V
v2: [0.0, 0.0, 6700.0]     # V
cycles: 5                  # full cycles per curve; metrics use the last one
samples_per_cycle: 2000
plant:
  mass: 0.0                # kg: Fig 5 is quasi-static (the motion is imposed)
