study: learned_ablation
description: >
  What makes the paper's ANN and PINN differ, on sps6_prototype: the ANN and the PINN with raw inputs in the
  paper's units (ann_paper, pinn_paper) or normalised ones (ann, pinn), without and with the J_inv term, and the
  PINN with learnable geometry; each trained with the paper's recipe (its box, Adam 1e-3 cosine to 1e-5, batch
  256) scaled for two CPU cores (50,000 poses, 40 epochs), evaluated in and outside the workspace, at Table II's
  targets, and run through Table II (without the J_inv term over three seeds). benchmarks/learned.py runs it
  and prints the table.
task: train
fixed:
  robot: sps6_prototype
  recipe: paper
  n_samples: 50000
  epochs: 40
  table2: true
grid:
  - model: [ann_paper, ann, pinn_paper, pinn]
    jac_weight: [0.0, 0.1]
  - model: [pinn_geometry]
  - model: [ann, pinn]            # the cheap cells where the ANN/PINN difference shows: two more seeds
    jac_weight: [0.0]
    seed: [1, 2]
