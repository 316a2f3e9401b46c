"""Kinematics benchmark: ratios measured in the same run on this machine.

    python benchmarks/kinematics.py [--robot sps6_prototype] [--repeats 5]

1. q_a + J_inv for 100k poses: closed form (batched torch, float64) vs Pinocchio per-pose
   loop (assembly + constraint/IFT Jacobian; timed on a subset and reported per pose).
2. FK per target: CasADi rootfinder mapped over the batch vs one CasADi call per target.
Medians over repeats; the ratio is the figure to quote (absolute times are noisy).
Results: benchmarks/results/kinematics.json.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch
from record import write_results

from pkpmp import load_robot
from pkpmp.kinematics import ClosedFormKinematics, PinocchioKinematics, sample_workspace
from pkpmp.kinematics.casadi_fk import CasadiFK


def _median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default="sps6_prototype")
    ap.add_argument("--poses", type=int, default=100_000)
    ap.add_argument("--pin-poses", type=int, default=1000, help="subset for the Pinocchio loop")
    ap.add_argument("--fk-targets", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    torch.set_num_threads(max(1, torch.get_num_threads()))
    robot = load_robot(args.robot)
    T = sample_workspace(robot, args.poses, seed=0)
    cf = ClosedFormKinematics(robot)
    pk = PinocchioKinematics(robot)
    Tt = torch.as_tensor(T)
    t_cf = _median_time(lambda: cf.q_a_and_J_inv(Tt), args.repeats) / args.poses
    sub = T[: args.pin_poses]

    def pin_loop():
        asm = pk.assemble(sub)
        pk.J_inv_constraints(asm.q)

    t_pin = _median_time(pin_loop, max(1, args.repeats // 2)) / args.pin_poses
    # Pinocchio with the closed-form-free frame method needs the assembly too; report IFT only.
    print(f"robot {robot.name}, torch threads {torch.get_num_threads()}")
    print(f"q_a + J_inv   closed form batched   {t_cf * 1e6:9.3f} us/pose  ({args.poses} poses)")
    print(f"q_a + J_inv   Pinocchio loop        {t_pin * 1e6:9.3f} us/pose  (assembly + IFT, {args.pin_poses} poses)")
    print(f"ratio         Pinocchio / closed form = {t_pin / t_cf:,.0f}x")

    q = cf.q_a(torch.as_tensor(T[: args.fk_targets])).numpy()
    fk = CasadiFK(robot)
    fk.solve(q[:2])  # build the mapped function once outside the timing
    fk.solve(q, mapped=True)
    t_map = _median_time(lambda: fk.solve(q, mapped=True), args.repeats) / len(q)
    n_loop = min(200, len(q))
    t_loop = _median_time(lambda: fk.solve(q[:n_loop], mapped=False), args.repeats) / n_loop
    res = fk.solve(q, mapped=True)
    err = np.abs(res.pose - T[: args.fk_targets]).max()
    print(
        f"FK            CasADi mapped         {t_map * 1e6:9.3f} us/target ({len(q)} targets, "
        f"max |T - FK(q_a(T))| = {err:.1e}, ok {int(res.ok.sum())}/{len(q)})"
    )
    print(f"FK            CasADi call per target {t_loop * 1e6:8.3f} us/target ({n_loop} targets)")
    print(f"ratio         per-call / mapped = {t_loop / t_map:.2f}x")
    write_results(
        "kinematics",
        {
            "robot": robot.name,
            "q_a_J_inv_us_per_pose": {"closed_form_batched": t_cf * 1e6, "pinocchio_loop": t_pin * 1e6},
            "pinocchio_over_closed_form": t_pin / t_cf,
            "fk_us_per_target": {"casadi_mapped": t_map * 1e6, "casadi_per_call": t_loop * 1e6},
            "fk_per_call_over_mapped": t_loop / t_map,
            "fk_max_round_trip_error": err,
            "poses": args.poses,
            "pinocchio_poses": args.pin_poses,
            "fk_targets": len(q),
        },
    )


if __name__ == "__main__":
    main()
