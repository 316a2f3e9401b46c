study: table2
description: >
  The paper's Table II: seven targets at K = 300 (two inside the training workspace, five outside it) with
  ANN-PMP, PINN-PMP and the analytic schema (pkpmp reproduce table2 runs the same cells).
task: paper
fixed:
  table: 2
  K: 300
  recipe: default
grid:
  target: [1, 2, 3, 4, 5, 6, 7]
  schema: [ANN, PINN, analytic]
