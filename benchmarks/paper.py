"""The paper's Tables I and II on sps6_prototype, with the training benchmark's checkpoints.

    python benchmarks/paper.py [--ann CKPT] [--pinn CKPT]

Defaults: outputs/benchmark_training/sps6_prototype_{ann,pinn}.pt (written by benchmarks/training.py).
The same computation as ``pkpmp reproduce table1|table2``; results: benchmarks/results/paper.json
(tracking and final errors [mm] per schema and K, and per Table II target, beside the paper's).
"""

from __future__ import annotations

import argparse

from record import write_results

from pkpmp import load_robot, paper
from pkpmp.kinematics import ClosedFormKinematics
from pkpmp.learn import load_schema


def _row(r: paper.Row) -> dict:
    m = r.metrics
    return {
        "status": r.status,
        "final_mae_mm": float(m.final_mae[0]) * 1e3,
        "final_mad_mm": float(m.final_mad[0]) * 1e3,
        "tracking_mae_mm": float(m.tracking_mae[0]) * 1e3,
        "tracking_rmse_mm": float(m.tracking_rmse[0]) * 1e3,
        "fk_disagreement_mm": r.fk_disagreement * 1e3,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ann", default="outputs/benchmark_training/sps6_prototype_ann.pt")
    ap.add_argument("--pinn", default="outputs/benchmark_training/sps6_prototype_pinn.pt")
    args = ap.parse_args()
    robot = load_robot("sps6_prototype")
    schemas = {"ANN": load_schema(args.ann, robot), "PINN": load_schema(args.pinn, robot)}
    schemas["analytic"] = ClosedFormKinematics(robot)
    rows1 = paper.table1(robot, schemas)
    print(paper.format_table1(rows1))
    rows2 = paper.table2(robot, schemas)
    print(paper.format_table2(rows2))
    write_results(
        "paper",
        {
            "checkpoints": {"ANN": args.ann, "PINN": args.pinn},
            "table1": {f"K={r.K:g} {r.schema}": _row(r) for r in rows1},
            "table2": {f"target {r.target} {r.schema}": _row(r) for r in rows2},
            "paper_table1_mm": paper.PAPER_TABLE1,
            "paper_table2_mm": paper.PAPER_TABLE2,
        },
    )


if __name__ == "__main__":
    main()
