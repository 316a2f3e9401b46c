study: stiffness
description: >
  PMP gains on the bundled Stewart platform: stiffness K against damping D, eight workspace targets per cell
  (one batched run), the limits on; final and tracking errors through the robot's geometry.
task: pmp
fixed:
  robot: stewart_sim
  targets: 8
  duration: 3.0
  tau: 1.0
grid:
  K: [20, 50, 100, 200, 400]
  D: [0.0, 2.0]
batch: 2
