"""Training benchmark: accuracy reached with the default recipe, and training throughput.

    python benchmarks/training.py [--robot sps6_prototype] [--budget 900] [--models pinn ann legwise]

1. Each model trained with the default recipe (self-supervised, seed 0) under a wall-clock
   budget [s]; prints validation RMSE / max of q_a [mm] and the median relative Frobenius
   error of J_inv, in and outside the workspace, and writes the curves to --out.
2. Throughput of one training step [samples/s] with and without the Jacobian term, and the
   PINN's transform layer with the pytorch-kinematics evaluator vs the direct one, all
   measured in the same run.
Results: benchmarks/results/training.json (checkpoints and curves in --out).
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import torch
from record import write_results

from pkpmp import load_robot, sample_workspace
from pkpmp.learn import RECIPES, build_model, evaluate_schema, save_schema, train_schema, write_curve
from pkpmp.learn.models import PINNSchema


def throughput(robot, model, batch: int, with_J: bool, repeats: int = 5) -> float:
    x = torch.as_tensor(sample_workspace(robot, batch, seed=0), dtype=torch.float32)
    opt = torch.optim.Adam(model.parameters())
    times = []
    for _ in range(repeats + 1):
        t0 = time.perf_counter()
        if with_J:
            q, J = model.q_a_and_J_inv(x.clone().requires_grad_(True), create_graph=True)
            loss = q.square().mean() + J.square().mean()
        else:
            loss = model.forward(x).square().mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        times.append(time.perf_counter() - t0)
    return batch / statistics.median(times[1:])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default="sps6_prototype")
    ap.add_argument("--budget", type=float, default=900.0, help="seconds per model (default 900 = 15 min)")
    ap.add_argument("--models", nargs="+", default=["pinn", "ann", "legwise"])
    ap.add_argument("--epochs", type=int, help="override the default recipe's epochs")
    ap.add_argument("--out", default="outputs/benchmark_training")
    args = ap.parse_args()
    robot = load_robot(args.robot)
    folder = Path(args.out)
    print(f"robot {robot.name}, torch threads {torch.get_num_threads()}, recipe default {RECIPES['default']}")
    out = {"robot": robot.name, "recipe": RECIPES["default"].__dict__, "budget_s": args.budget, "throughput": {}}
    print("\n== throughput (samples/s, one Adam step, batch 1024) ==")
    for kind in ("ann", "pinn", "legwise"):
        m = build_model(robot, kind)
        a, b = throughput(robot, m, 1024, False), throughput(robot, m, 1024, True)
        print(f"{kind:8s} without J term {a:10.0f}   with J term {b:10.0f}   ratio {a / b:.1f}x")
        out["throughput"][kind] = {"samples_per_s_without_J": a, "samples_per_s_with_J": b}
    pk_model = PINNSchema(robot, evaluator="pk")
    d_model = PINNSchema(robot, evaluator="direct")
    a, b = throughput(robot, pk_model, 1024, False), throughput(robot, d_model, 1024, False)
    print(
        f"pinn transform layer: pytorch-kinematics {a:10.0f}   direct {b:10.0f}   direct/pk {b / a:.2f}x "
        "(without J term; pytorch-kinematics' backward is first-order only, so the J term needs 'direct')"
    )
    out["throughput"]["pinn_transform_direct_over_pk"] = b / a
    out["accuracy"] = {}

    print(f"\n== accuracy, default recipe, budget {args.budget:.0f} s per model ==")
    recipe = RECIPES["default"].with_overrides(epochs=args.epochs)
    for kind in args.models:
        res = train_schema(robot, build_model(robot, kind), recipe, seed=0, progress=False, time_limit=args.budget)
        save_schema(res, folder / f"{robot.name}_{kind}.pt", force=True)
        write_curve(res, folder, stem=f"{robot.name}_{kind}_curve", force=True)
        inside = evaluate_schema(robot, res.model, n=20000)
        outside = evaluate_schema(robot, res.model, n=20000, band=0.2)
        print(
            f"{kind:8s} {int(res.history[-1, 0])} epochs in {res.seconds:.0f} s: "
            f"val RMSE {res.val_rmse * 1e3:.4f} mm, "
            f"max {res.val_max * 1e3:.4f} mm, J_inv rel {res.J_rel_error:.2e}"
        )
        print(f"         in workspace  {inside.row(1e3)}")
        print(f"         outside +20%  {outside.row(1e3)}")
        out["accuracy"][kind] = {
            "epochs": int(res.history[-1, 0]),
            "train_s": res.seconds,
            "val_rmse_mm": res.val_rmse * 1e3,
            "val_max_mm": res.val_max * 1e3,
            "J_rel_error": res.J_rel_error,
            "in_workspace": {"rmse_mm": inside.rmse * 1e3, "max_mm": inside.max * 1e3, "J_rel": inside.J_rel_error},
            "outside_20pct": {"rmse_mm": outside.rmse * 1e3, "max_mm": outside.max * 1e3, "J_rel": outside.J_rel_error},
        }
    write_results("training", out)


if __name__ == "__main__":
    main()
