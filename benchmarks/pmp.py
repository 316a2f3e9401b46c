"""PMP benchmark: accuracy, 1/K tracking, one-step cost vs the paper-style loop, batched throughput.

    python benchmarks/pmp.py [--pinn CKPT]

Without --pinn the PINN is the demo-recipe one from the cache (trained on first use, about a minute);
a step costs the same whatever the weights, but an untrained PINN puts the start pose out of stroke.
Results: benchmarks/results/pmp.json.

1. Analytic schema, float64, sps6_prototype, min-jerk 1.5 s, 6 s horizon (1,500 steps of 4 ms):
   final set-point error for K in {20 ... 400} and the log-log slope of the tracking MAE over
   K = 5 ... 300.
2. One PMP step for one robot: pkpmp (analytic, PINN) vs a reference loop written the way the
   paper's authors do it (numpy, forward-difference Jacobian, one sample at a time), same run.
   pkpmp runs one robot through its one-robot numpy loop (the schemas' one-pose kernels); the
   batched tensor loop at batch 1 is printed beside it (the same schema behind a wrapper that
   hides its kernel), for comparison.
3. Batched: 10,000 targets x 375 steps with the analytic schema; samples*steps per second.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch
from record import write_results

from pkpmp import load_robot, paper, sample_workspace
from pkpmp.kinematics import ClosedFormKinematics
from pkpmp.learn import load_schema
from pkpmp.learn.cache import cached_schema
from pkpmp.pmp import PMPConfig, compute_metrics, run_pmp


def reference_step_loop(robot, q_target: np.ndarray, steps: int, K: float, dt: float = 0.004, tau: float = 1.5):
    """The paper-style loop: numpy, forward-difference Jacobian of the IK, one sample, returns s/step."""
    cf = ClosedFormKinematics(robot)
    B = np.array([g.pivot for g in cf.geometry])
    P = np.array([g.anchor for g in cf.geometry])

    def ik(T):
        r, p, y = T[3:]
        cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
        R = np.array(
            [
                [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                [-sp, cp * sr, cp * cr],
            ]
        )
        return np.linalg.norm(P @ R.T + T[:3] - B, axis=1)

    T = robot.home_pose.copy()
    q0 = ik(T)
    q = q0.copy()
    t0 = time.perf_counter()
    for k in range(steps):
        t = k * dt
        r = min(t / tau, 1.0)
        s = r**3 * (10 - 15 * r + 6 * r**2)
        q_ref = q0 + s * (q_target - q0)
        h = 1e-6
        J = np.empty((6, 6))
        for j in range(6):
            d = np.zeros(6)
            d[j] = h
            J[:, j] = (ik(T + d) - q) / h
        F = K * (q_ref - q)
        dT = np.linalg.solve(J, F)
        T = T + dT * dt
        q = ik(T)
    return (time.perf_counter() - t0) / steps


class TensorOnly:
    """A schema with its one-pose kernel hidden: run_pmp then uses the batched tensor loop."""

    def __init__(self, schema):
        self.schema, self.robot = schema, schema.robot

    def q_a(self, pose):
        return self.schema.q_a(pose)

    def J_inv(self, pose):
        return self.schema.J_inv(pose)

    def q_a_and_J_inv(self, pose):
        return self.schema.q_a_and_J_inv(pose)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pinn", help="a PINN checkpoint for sps6_prototype (default: the cached demo-recipe PINN)")
    ap.add_argument("--batch", type=int, default=10_000)
    ap.add_argument("--device", default="cpu", help="device of the batched run (section 3), e.g. cuda")
    ap.add_argument("--results", help="folder of the results file (default benchmarks/results)")
    args = ap.parse_args()
    robot = load_robot("sps6_prototype")
    cf = ClosedFormKinematics(robot)
    home = torch.as_tensor(robot.home_pose)
    q_t = cf.q_a(torch.as_tensor(paper.TABLE1_TARGET, dtype=torch.float64))

    out = {}
    print("== 1. accuracy (analytic, float64, 1,500 steps of 4 ms) ==")
    Ks = [5, 20, 40, 100, 200, 300, 400]
    mae, final = [], []
    for K in Ks:
        res = run_pmp(cf, q_t, home, PMPConfig(K=float(K), B_Q=0.0))
        m = compute_metrics(res, cf, tracking_window=1.5)
        mae.append(m.tracking_mae[0])
        final.append(m.final_mad[0])
        print(
            f"K {K:4d}: final MAD {m.final_mad[0] * 1e3:.2e} mm, tracking MAE {m.tracking_mae[0] * 1e3:.4f} mm "
            f"(x K = {m.tracking_mae[0] * 1e3 * K:.1f})"
        )
    sel = [i for i, K in enumerate(Ks) if K <= 300]
    slope = np.polyfit(np.log(np.array(Ks)[sel]), np.log(np.array(mae)[sel]), 1)[0]
    print(f"log-log slope of tracking MAE over K = 5..300: {slope:.4f} (target -1 +- 0.05)")
    out["accuracy"] = {
        "K": Ks,
        "final_mad_mm": [v * 1e3 for v in final],
        "tracking_mae_mm": [v * 1e3 for v in mae],
        "tracking_mae_loglog_slope_K5_300": slope,
        "max_final_mad_mm_K20_400": max(v for K, v in zip(Ks, final) if K >= 20) * 1e3,
    }

    print("\n== 2. one PMP step, one robot ==")
    steps, reps = 375, 5
    if args.pinn:
        pinn, pinn_source = load_schema(args.pinn, robot), args.pinn
    else:
        pinn, path, _ = cached_schema(robot, "pinn", "demo")
        pinn_source = f"cached demo-recipe PINN ({path.name})"
    print(f"PINN: {pinn_source}")
    cfg = PMPConfig(K=100.0, duration=1.5)

    def step_us(schema) -> float:
        return statistics.median(run_pmp(schema, q_t, home, cfg).step_time for _ in range(reps)) * 1e6

    t_ref = statistics.median(reference_step_loop(robot, q_t.numpy(), steps, 100.0) for _ in range(reps)) * 1e6
    rows = [
        ("reference loop (numpy, FD Jacobian)", t_ref),
        ("pkpmp analytic", step_us(cf)),
        ("pkpmp PINN (chain-rule J_inv)", step_us(pinn)),
        ("batched tensor loop at batch 1, analytic", step_us(TensorOnly(cf))),
        ("batched tensor loop at batch 1, PINN", step_us(TensorOnly(pinn))),
    ]
    for name, us in rows:
        ratio = "" if us is t_ref else f"  ({t_ref / us:.2f}x the reference)"
        print(f"{name:42s} {us:8.1f} us/step{ratio}")
    print("targets: analytic <= 50 us, PINN <= 300 us (medians of 5 runs of 375 steps)")
    out["one_step_us"] = {name: us for name, us in rows}
    out["one_step_speedup_vs_reference"] = {name: t_ref / us for name, us in rows[1:]}
    out["pinn"] = pinn_source

    print(f"\n== 3. batched: {args.batch} targets x 375 steps, analytic, {args.device} ==")
    T = torch.as_tensor(
        sample_workspace(robot, args.batch, seed=0, margin=-0.5 * (robot.workspace_upper - robot.workspace_lower) / 2)
    )
    q_b = cf.q_a(T).to(args.device)
    run_pmp(cf, q_b[:16], home.to(args.device), PMPConfig(K=100.0, duration=0.1))  # warm-up (CUDA context)
    t0 = time.perf_counter()
    res = run_pmp(cf, q_b, home.to(args.device), PMPConfig(K=100.0, duration=1.5))
    wall = time.perf_counter() - t0
    print(f"{wall:.2f} s wall ({args.batch * 375 / wall:,.0f} samples*steps/s), ok {int(res.ok.sum())}/{args.batch}")
    out["batched"] = {
        "targets": args.batch,
        "steps": 375,
        "device": args.device,
        "wall_s": wall,
        "samples_steps_per_s": args.batch * 375 / wall,
        "ok": int(res.ok.sum()),
    }
    write_results("pmp", out, folder=args.results)


if __name__ == "__main__":
    main()
