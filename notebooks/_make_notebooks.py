import nbformat as nbf

def nb(cells):
    n = nbf.v4.new_notebook()
    n.cells = [nbf.v4.new_markdown_cell(c[1]) if c[0] == "md" else nbf.v4.new_code_cell(c[1]) for c in cells]
    n.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    return n

learned = nb([
("md", """# Learned body schemas: ANN vs PINN vs leg-wise

**What is compared.** Three learned body schemas of the same robot, trained self-supervised from
its description (labels `q_a` and Jacobian targets `J_inv` from the closed form, which the test
suite proves equal to Pinocchio): the paper's ANN (pose -> MLP), the paper's PINN (pose ->
pytorch-kinematics transform layer -> anchors `P_g` -> MLP -> Softplus) and a structure-aware
leg-wise network (one shared network on each leg's local anchor vector). Robots: `sps6_prototype`
(the paper's prototype) and `stewart_sim` (the paper's simulation).

**Settings.** `FAST=1` (set by the test suite) trains for seconds and shows the story only; the
numbers that meet the targets come from `python benchmarks/training.py` (default recipe)."""),
("code", """import os, numpy as np, torch, matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot as plt
from pkpmp import load_robot, sample_workspace
from pkpmp.kinematics import ClosedFormKinematics
from pkpmp.learn import RECIPES, build_model, train_schema, evaluate_schema

FAST = os.environ.get("PKPMP_NOTEBOOK_FAST") == "1"
recipe = RECIPES["quick"].with_overrides(n_samples=2000, epochs=1) if FAST else RECIPES["default"]
print(recipe)"""),
("code", """results = {}
for robot_name in ["sps6_prototype", "stewart_sim"]:
    robot = load_robot(robot_name)
    for kind in ["ann", "pinn", "legwise"]:
        results[robot_name, kind] = train_schema(robot, build_model(robot, kind), recipe, seed=0, progress=False)
        r = results[robot_name, kind]
        print(f"{robot_name:15s} {kind:8s} val RMSE {r.val_rmse * 1e3:8.4f} mm  max {r.val_max * 1e3:8.4f} mm  "
              f"J_inv rel {r.J_rel_error:.2e}  ({r.seconds:.0f} s)")"""),
("md", "## Convergence curves (the paper's Fig. 2d / 4c)"),
("code", """fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
for ax, robot_name in zip(axes, ["sps6_prototype", "stewart_sim"]):
    for kind in ["ann", "pinn", "legwise"]:
        h = results[robot_name, kind].history
        ax.semilogy(h[:, 0], h[:, 2], marker="o", label=kind)
    ax.set(title=robot_name, xlabel="epoch", ylabel="validation RMSE [mm]"); ax.grid(alpha=0.3); ax.legend()
fig.tight_layout(); fig.savefig("learned_curves.png", dpi=90)"""),
("md", "## Error table: inside the training workspace and on a band 20 % outside it"),
("code", """rows = []
for (robot_name, kind), r in results.items():
    robot = load_robot(robot_name)
    n = 200 if FAST else 20000
    inside = evaluate_schema(robot, r.model, n=n)
    outside = evaluate_schema(robot, r.model, n=n, band=0.2)
    rows.append((robot_name, kind, inside, outside))
print(f"{'robot':15s} {'model':8s} | {'RMSE in':>9s} {'max in':>9s} {'J rel in':>9s} | {'RMSE out':>9s} {'max out':>9s} {'J rel out':>9s}  [mm]")
for robot_name, kind, i, o in rows:
    print(f"{robot_name:15s} {kind:8s} | {i.rmse*1e3:9.4f} {i.max*1e3:9.4f} {i.J_rel_error:9.2e} | "
          f"{o.rmse*1e3:9.4f} {o.max*1e3:9.4f} {o.J_rel_error:9.2e}")"""),
("md", "## `J_inv` error map across the workspace (x-y plane at the home height, zero rotation)"),
("code", """robot = load_robot("sps6_prototype")
cf = ClosedFormKinematics(robot)
g = np.linspace(-0.12, 0.12, 9 if FAST else 25)  # 20 mm beyond the +-100 mm training box on each side
X, Y = np.meshgrid(g, g)
T = np.zeros((X.size, 6)); T[:, 0], T[:, 1] = X.ravel(), Y.ravel(); T[:, 2] = robot.home_pose[2]
T = torch.as_tensor(T)
J_true = cf.J_inv(T)
fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
for ax, kind in zip(axes, ["ann", "pinn", "legwise"]):
    J = results["sps6_prototype", kind].model.J_inv(T)
    rel = (torch.linalg.matrix_norm(J - J_true) / torch.linalg.matrix_norm(J_true)).reshape(X.shape).numpy()
    im = ax.pcolormesh(X * 1e3, Y * 1e3, np.log10(rel), shading="auto")
    ax.add_patch(plt.Rectangle((-100, -100), 200, 200, fill=False, ls="--", color="w"))
    ax.set(title=f"{kind}: log10 rel. J error", xlabel="x [mm]", ylabel="y [mm]"); fig.colorbar(im, ax=ax)
fig.tight_layout(); fig.savefig("learned_J_maps.png", dpi=90)"""),
("md", "## Behaviour outside the training range: error against distance beyond the box"),
("code", """bands = [0.0, 0.1, 0.2, 0.3]
for kind in ["ann", "pinn", "legwise"]:
    m = results["sps6_prototype", kind].model
    errs = [evaluate_schema(robot, m, n=200 if FAST else 5000, band=b).rmse * 1e3 for b in bands]
    print(f"{kind:8s} RMSE [mm] at bands {bands}: " + "  ".join(f"{e:.4f}" for e in errs))"""),
("md", """## Conclusion

Read the tables above together with `benchmarks/training.py`'s output (quoted in the project's
issue notes and README). With the paper's structure (transform layer in front of the MLP) the PINN
and the ANN reach similar accuracy when both get normalised inputs; the structure-aware leg-wise
network, which sees each leg's own anchor vector, learns fastest and is the most accurate, in and
outside the training box, because every leg teaches the shared network. With `FAST=1` the models
are barely trained and the numbers only show that the pipeline runs."""),
])

tables = nb([
("md", """# The paper's Tables I and II, reproduced

**What is compared.** PMP on `sps6_prototype` with three body schemas: ANN-PMP and PINN-PMP (the
paper's) and the analytic closed form. Minimum-jerk reference over 1.5 s, dt = 4 ms, 6 s
horizon, zero actuator damping, pose damping `B_Q = 0.02`, admittance normalised by the metric
along the path. Tracking metrics are averaged over the 1.5 s of the reference (the reading that
reproduces the paper's numbers; see `pkpmp/paper.py`). Each of our tables is printed next to
the paper's column.

`FAST=1` (tests) uses barely trained schemas and a reduced K sweep; the full run is
`pkpmp reproduce table1` / `pkpmp reproduce table2` (default recipe, cached)."""),
("code", """import os, numpy as np, torch, matplotlib
matplotlib.use("Agg")
from pkpmp import load_robot, paper
from pkpmp.kinematics import ClosedFormKinematics
from pkpmp.learn import RECIPES
from pkpmp.learn.cache import cached_schema
from pkpmp.pmp.plots import plot_tracking

FAST = os.environ.get("PKPMP_NOTEBOOK_FAST") == "1"
robot = load_robot("sps6_prototype")
recipe = RECIPES["quick"].with_overrides(n_samples=2000, epochs=1) if FAST else "default"
schemas = {k.upper(): cached_schema(robot, k, recipe, progress=False)[0] for k in ("ann", "pinn")}
schemas["analytic"] = ClosedFormKinematics(robot)
Ks = (5.0, 100.0, 500.0) if FAST else paper.TABLE1_K"""),
("md", "## Table I: stiffness sweep"),
("code", """rows1 = paper.table1(robot, schemas, Ks=Ks)
print(paper.format_table1(rows1))"""),
("md", """**Reading.** The tracking residual falls as 1/K (the first-order lag of the spring behind a
minimum-jerk reference: ~56/K mm for this 84 mm mean stroke over 1.5 s), and our analytic and PINN
columns sit within a few per cent of the paper's for K >= 20. Our final set-point errors are far
below the paper's ~1e-4 mm: the paper's values sit at float32 resolution of ~1 m legs, ours are
float64 PMP runs scored with the analytic geometry (a learned schema's final error is its own model
discrepancy at the target). At K = 500 the paper's step degrades; ours is still stable because
`B_Q = 0.02` keeps `dt K (1 - B_Q) = 1.96 < 2` — the stability check refuses K = 510 and above."""),
("code", """for K in Ks:
    res = {r.schema: r.result for r in rows1 if r.K == K and r.result is not None}
    settle = {r.schema: float(r.metrics.settling_time[0]) for r in rows1 if r.K == K}
    plot_tracking(res, robot, f"fig5_K{int(K)}.png", settling=settle)
print("Fig. 5 panels written")"""),
("md", "## Table II: generalisation at K = 300"),
("code", """rows2 = paper.table2(robot, schemas)
print(paper.format_table2(rows2))"""),
("md", """**Reading.** Targets 1-2 lie inside the training workspace, 3-7 outside (up to 25 mm in x/y and
5 deg in rotation; target 7 is the paper's). The paper does not publish targets 1-6, so those rows
compare in magnitude only. The paper's ANN-PMP went unstable on target 7; here a diverging sample
would be stopped by the engine's guard and reported as 'unstable' with its step, never as NaN. Whether
our ANN diverges depends on how well it was trained: with normalised inputs it extrapolates far
better than the paper's ANN."""),
])

nbf.write(learned, "notebooks/learned_schemas.ipynb")
nbf.write(tables, "notebooks/paper_tables.ipynb")
