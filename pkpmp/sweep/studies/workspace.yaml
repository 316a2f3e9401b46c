study: workspace
description: >
  The safe workspace of the bundled robots of three kinds: the share of a box around each workspace that every
  limit allows, the safe volume at the home orientation and the constraint that limits most.
task: workspace
grid:
  robot: [stewart_sim, sps6_prototype, delta_rotary, five_bar]
