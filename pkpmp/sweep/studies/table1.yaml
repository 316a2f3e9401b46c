study: table1
description: >
  The paper's Table I: the K sweep on sps6_prototype to its target with ANN-PMP, PINN-PMP and the analytic
  schema (pkpmp reproduce table1 runs the same cells). The learned schemas come from pkpmp's cache (trained on
  first use with the default recipe: benchmarks/results/training.json has its time).
task: paper
fixed:
  table: 1
  recipe: default
grid:
  K: [5, 20, 40, 100, 200, 300, 400, 500]
  schema: [ANN, PINN, analytic]
