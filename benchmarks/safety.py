"""Safety-limits benchmark: the cost of the checks and fields, as ratios against the PMP step of the same run.

    python benchmarks/safety.py [--repeats 5]

1. Margins of every constraint (strokes, passive joints, ball cones, clearances, conditioning, efforts) for one
   pose and for a batch of 1000 on stewart_sim's closed form, against the closed-form schema (q_a + J_inv) of the
   same poses: the checks' share of a batched closed-form step. Target: <= 25 %.
2. Collision distances alone (15 leg pairs + the plates) per pose, batched. Target: <= 50 us per pose.
3. The same margins on the Pinocchio path (any mechanism), per pose.
4. A whole PMP run to a target far from the limits with the limits on and off (one robot), and to the 60-degree
   tilt (fields and step control active): the overhead of the fields.
5. Workspace analysis: poses classified per second.
Medians over repeats. Results: benchmarks/results/safety.json.
"""

from __future__ import annotations

import argparse
import math

import numpy as np
import torch
from record import median_time, write_results

from pkpmp import load_robot
from pkpmp.kinematics import ClosedFormKinematics
from pkpmp.kinematics.arrays import NumpyOps, TorchOps
from pkpmp.kinematics.safety import SafetyModel
from pkpmp.pmp import PMPConfig, run_pmp
from pkpmp.workspace import classify


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    torch.set_num_threads(1)
    r = load_robot("stewart_sim")
    closed = SafetyModel(r)
    pin_path = SafetyModel(r, path="pinocchio")
    schema = ClosedFormKinematics(r)
    rng = np.random.default_rng(0)
    T = r.home_pose + rng.uniform(-1, 1, (1000, 6)) * np.array([0.05, 0.05, 0.04, 0.3, 0.3, 0.3])
    Tt = torch.as_tensor(T)
    one = Tt[:1]
    res: dict = {"robot": r.name, "constraints": len(closed.constraints)}
    with torch.no_grad():
        t_schema_batch = median_time(lambda: schema.q_a_and_J_inv(Tt), args.repeats)
        t_margin_batch = median_time(lambda: closed._impl.margins(Tt, TorchOps), args.repeats)
        t_schema_one = median_time(lambda: [schema.q_a_and_J_inv(one) for _ in range(20)], args.repeats) / 20
        t_margin_one = median_time(lambda: [closed.margins(one) for _ in range(20)], args.repeats) / 20
        t_margin_one_torch = (
            median_time(lambda: [closed._impl.margins(one, TorchOps) for _ in range(20)], args.repeats) / 20
        )
        impl = closed._impl
        P = impl._geometry(TorchOps, Tt, impl._buf(Tt))[1]
        t_col_batch = median_time(lambda: impl._clearances(TorchOps, impl._buf(Tt), P), args.repeats)
        P1 = impl._geometry(NumpyOps, T[:1], impl._np)[1]
        fifty = lambda: [impl._clearances(NumpyOps, impl._np, P1) for _ in range(50)]  # noqa: E731
        t_col_one = median_time(fifty, args.repeats) / 50
        t_pin = median_time(lambda: pin_path.margins(Tt[:20]), args.repeats) / 20
        t_classify = median_time(lambda: classify(closed, T), args.repeats)
    res["batch_1000"] = {
        "schema_s": t_schema_batch,
        "margins_s": t_margin_batch,
        "margins_per_schema": t_margin_batch / t_schema_batch,
        "target_margins_per_schema": 0.25,
        "collision_per_pose_s": t_col_batch / 1000,
        "target_collision_per_pose_s": 50e-6,
    }
    res["one_pose"] = {
        "schema_s": t_schema_one,
        "margins_numpy_s": t_margin_one,
        "margins_torch_s": t_margin_one_torch,
        "margins_per_schema": t_margin_one / t_schema_one,
        "collision_numpy_s": t_col_one,
    }
    res["pinocchio_path_per_pose_s"] = t_pin
    res["workspace_poses_per_s"] = len(T) / t_classify
    sch = ClosedFormKinematics(r)
    far = torch.tensor([0.01, 0.0, 0.46, 0.0, math.radians(5.0), 0.0], dtype=torch.float64)
    tilt = torch.tensor([0.0, 0.0, 0.45, 0.0, math.radians(60.0), 0.0], dtype=torch.float64)
    cfg = PMPConfig(duration=2.0)
    off = median_time(lambda: run_pmp(sch, target_pose=far, cfg=cfg), 3)
    on = median_time(lambda: run_pmp(sch, target_pose=far, cfg=cfg, safety=closed), 3)
    limited = median_time(lambda: run_pmp(sch, target_pose=tilt, cfg=cfg, safety=closed), 1)
    status = run_pmp(sch, target_pose=tilt, cfg=cfg, safety=closed).status[0]
    res["pmp_run_500_steps"] = {
        "limits_off_s": off,
        "limits_on_far_s": on,
        "limits_on_far_per_off": on / off,
        "limited_tilt_s": limited,
        "limited_tilt_per_off": limited / off,
        "limited_status": status,
    }
    for k, v in res.items():
        print(k, v)
    print("wrote", write_results("safety", res))


if __name__ == "__main__":
    main()
