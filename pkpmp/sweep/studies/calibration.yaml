study: calibration
description: >
  Geometric calibration against simulated true robots (pkpmp.calibration.truth: joint centres +-2 mm, encoder
  zeros +-1 mm, tilts +-2 mrad; tracker noise 10 um / 20 urad): the error against the truth at 200 fresh
  poses for 50 to 400 measured pairs, three true robots each, the Stewart platforms of benchmarks/calibration.
task: calibrate
grid:
  robot: [stewart_sim, sps6_prototype]
  poses: [50, 100, 200, 400]
  truth_seed: [0, 1, 2]
