"""The learned-schema ablation: what makes the paper's ANN and PINN differ (the shipped study learned_ablation).

    python benchmarks/learned.py [--engine process] [--workers 2] [--out runs/learned_ablation]

Thirteen cells on sps6_prototype, each trained self-supervised with the paper's recipe (its whole box, Adam 1e-3 with
cosine decay to 1e-5, batch 256, weight decay 1e-5, the J_inv term on every sample when on) scaled for two CPU
cores: 50,000 poses (80/20) and 40 epochs, 1.6 M sample-epochs against the paper's 40 M (4 %):

- ANN and PINN with raw inputs in the paper's units (``ann_paper``: the pose in mm and degrees; ``pinn_paper``:
  ``P_g`` in mm; outputs and loss in mm) or normalised inputs (``ann``, ``pinn``: pkpmp's own), each without and
  with the ``J_inv`` term (weight 0.1);
- the PINN with learnable geometry (``pinn_geometry``: geometry fitted first, then a residual network);
- the normalised ANN and PINN without the ``J_inv`` term again with seeds 1 and 2 (where the two differ).

Each cell reports the ``q_a`` RMSE in the workspace and 10 % outside it, at Table II's five targets outside the
workspace, the ``J_inv`` relative error, and the paper's Table II run with the schema (learned ``J_inv``, real
leg lengths): the loop's real gain at each target (the largest eigenvalue of ``J_true J_learned^-1``: explicit
Euler is unstable above 2 / (dt K) = 1.67 there), how many of the seven targets are stable (the engine's guard:
no divergence, no undamped oscillation), which are not, the worst final error of the stable ones. The cells run
through pkpmp's study runner (stored in ``--out``: a rerun computes nothing); Table II is rerun from each cell's
checkpoint. Results: benchmarks/results/learned.json.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch
from record import write_results

from pkpmp import paper
from pkpmp.kinematics import ClosedFormKinematics
from pkpmp.learn import load_schema
from pkpmp.robot.loader import load_robot
from pkpmp.sweep import load_study, run_study
from pkpmp.sweep.tasks import table2_metrics

LABELS = {
    "ann_paper": ("ANN", "raw (mm, deg)", "fixed"),
    "ann": ("ANN", "normalised", "fixed"),
    "pinn_paper": ("PINN", "raw (mm)", "fixed"),
    "pinn": ("PINN", "normalised", "fixed"),
    "pinn_geometry": ("PINN", "normalised", "learnable"),
}


def _table2(robot, path) -> dict:
    """Table II with the cell's checkpoint, on this engine (the record's own Table II ran on the engine of its day:
    rerunning it from the checkpoint keeps the table current when the engine's guard improves), by the study task's
    own scoring (:func:`pkpmp.sweep.tasks.table2_metrics`), plus the loop's real gain at each target."""
    schema = load_schema(path, robot)
    m = table2_metrics(robot, schema)
    # with the metric admittance the step is dq = dt K J_true J_learned^-1 e: explicit Euler's limit is
    # dt K lambda < 2, i.e. lambda < 1.67 at K = 300, dt = 4 ms
    T = torch.as_tensor(paper.TABLE2_TARGETS, dtype=torch.float64)
    J_true = ClosedFormKinematics(robot).J_inv(T)
    gain = torch.linalg.eigvals(J_true @ torch.linalg.inv(schema.J_inv(T).double())).real.amax(-1)
    targets = {k: {"status": m[f"target{k}"], "final_mae": m[f"target{k}_final_mae"],
                   "tracking_mae": m[f"target{k}_tracking_mae"]} for k in range(1, len(T) + 1)}  # fmt: skip
    ok = [t for t in targets.values() if t["status"] == "ok"]
    return {"ood_rmse": m["ood_rmse"], "ood_max": m["ood_max"], "ood_J_rel": m["ood_J_rel"], "targets": targets,
            "loop_gain": gain.tolist(), "stable": m["table2_stable"],
            "final_mae_max_ok": max(t["final_mae"] for t in ok) if ok else float("nan"),
            "unstable_targets": [k for k, t in targets.items() if t["status"] != "ok"]}  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--engine", default="process")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default="runs/learned_ablation")
    args = ap.parse_args()
    torch.set_num_threads(1)
    study = load_study("learned_ablation")
    t0 = time.perf_counter()
    result = run_study(study, args.out, engine=args.engine, workers=args.workers, progress=print)
    wall = time.perf_counter() - t0
    robot = load_robot("sps6_prototype")
    rows = []
    print("\nmodel inputs         J term geometry seed in-ws RMSE   +10 %   TableII 3-7  J_inv rel in/3-7     "
          "stable  unstable at   gain 6 / 7   final max (ok)  train")  # fmt: skip
    for r in result.records:
        p, m = r["params"], r["metrics"]
        model, inputs, geometry = LABELS[p["model"]]
        j = "n/a" if p["model"] == "pinn_geometry" else ("on" if p["jac_weight"] else "off")
        row = {"model": model, "kind": p["model"], "inputs": inputs, "J_term": j, "geometry": geometry,
               "seed": p["seed"], "status": r["status"], "error": r["error"]}  # fmt: skip
        if r["status"] != "ok":
            rows.append(row)
            print(f"{model:5s} {inputs:14s} {j:6s} {geometry:9s} {p['seed']:2d}  failed: {r['error']}")
            continue
        t2 = _table2(robot, Path(args.out) / "cells" / r["key"] / "schema.pt")
        keep = ("inside_rmse", "inside_max", "inside_J_rel", "outside_rmse", "outside_J_rel", "train_seconds")
        row.update({k: m[k] for k in keep}, table2=t2)
        rows.append(row)
        unstable = ",".join(map(str, t2["unstable_targets"])) or "-"
        print(f"{model:5s} {inputs:14s} {j:6s} {geometry:9s} {p['seed']:2d} {m['inside_rmse'] * 1e3:8.4f} mm "
              f"{m['outside_rmse'] * 1e3:8.4f} {t2['ood_rmse'] * 1e3:9.4f} mm  {m['inside_J_rel']:8.1e} / "
              f"{t2['ood_J_rel']:8.1e}  {t2['stable']}/7   "
              f"{unstable:11s}  {t2['loop_gain'][5]:4.2f} / {t2['loop_gain'][6]:4.2f}  "
              f"{t2['final_mae_max_ok'] * 1e3:9.1e} mm  {m['train_seconds']:5.0f} s")  # fmt: skip
    cells = sum(r["seconds"] for r in result.records)
    print(f"\nthe study: {result.summary()}; {wall:.0f} s wall on {args.workers} workers, {cells:.0f} s in its cells "
          "(a rerun reads the cells from the store)")  # fmt: skip
    scale = "50,000 poses x 40 epochs (the paper: 500,000 x 100)"
    write_results("learned", {"rows": rows, "wall_s": wall, "cell_seconds": cells, "engine": args.engine,
                              "workers": args.workers, "scale": scale})  # fmt: skip


if __name__ == "__main__":
    main()
