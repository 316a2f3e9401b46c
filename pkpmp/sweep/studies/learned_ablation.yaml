study: learned_ablation
description: >
  Learned body schemas on sps6_prototype: ANN and PINN, without and with the J_inv term, two seeds, trained
  self-supervised with the quick recipe; each evaluated in the workspace and in a band 10 % outside it.
task: train
fixed:
  robot: sps6_prototype
  recipe: quick
grid:
  model: [ann, pinn]
  jac_weight: [0.0, 0.1]
  seed: [0, 1]
