"""Kinematics benchmark: ratios measured in the same run on this machine.

    python benchmarks/kinematics.py [--robot sps6_prototype] [--repeats 5]

1. q_a + J_inv for 100k poses: closed form (batched torch, float64) vs Pinocchio per-pose
   loop (assembly + constraint/IFT Jacobian; timed on a subset and reported per pose).
2. FK per target: CasADi rootfinder mapped over the batch vs one CasADi call per target.
3. The generic (Pinocchio) path, the one every mechanism without a closed form takes, on a 6-6
   Stewart platform (stewart_sim, against its closed form) and on the planar five-bar: q_a + J_inv
   per pose warm-started along a path (the PMP case), and cold over seeded poses (labels); labels for
   200,000 training poses; one generic PMP step for one robot against the closed-form step; FK per
   target through the generic CasADi system. Targets: warm <= 100 us per pose on the Stewart platform,
   200,000 labels <= 2 min on two cores, a generic PMP step <= 300 us.
Medians over repeats; the ratio is the figure to quote (absolute times are noisy).
Results: benchmarks/results/kinematics.json.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch
from record import median_time, write_results

from pkpmp import load_robot
from pkpmp.kinematics import ClosedFormKinematics, PinocchioKinematics, sample_workspace
from pkpmp.kinematics.casadi_fk import CasadiFK


def _warm_us(kernel, robot, n: int = 1500) -> float:
    """Median per-pose cost of a one-pose kernel along a smooth path inside the workspace (a 0.25 Hz
    sinusoid over 40 % of the box, sampled every 4 ms: what a PMP trajectory asks of it)."""
    half = 0.2 * (robot.workspace_upper - robot.workspace_lower)
    t = np.arange(n) * 0.004
    path = robot.home_pose + half * np.sin(2 * np.pi * 0.25 * t[:, None] + np.arange(robot.n_pose))
    kernel(path[0])
    times = []
    for chunk in np.array_split(path, 5):
        t0 = time.perf_counter()
        for x in chunk:
            kernel(x)
        times.append((time.perf_counter() - t0) / len(chunk))
    return statistics.median(times) * 1e6


def generic_path(n_labels: int) -> dict:
    from pkpmp.kinematics import solve_fk
    from pkpmp.learn.data import self_supervised_dataset
    from pkpmp.pmp import PMPConfig, run_pmp

    out = {}
    print("\n== 3. the generic (Pinocchio) path ==")
    for name in ("stewart_sim", "five_bar"):
        robot = load_robot(name)
        pk = PinocchioKinematics(robot)
        row = {"warm_us_per_pose": _warm_us(pk.pose_kernel(), robot)}
        T = sample_workspace(robot, 500, seed=1)
        t0 = time.perf_counter()
        PinocchioKinematics(robot).q_a_and_J_inv(torch.as_tensor(T))
        row["cold_us_per_pose"] = (time.perf_counter() - t0) / len(T) * 1e6
        target = robot.home_pose + 0.3 * (robot.workspace_upper - robot.home_pose)
        cfg = PMPConfig(K=60.0, duration=1.5)
        row["pmp_step_us"] = (
            statistics.median(
                run_pmp(PinocchioKinematics(robot), target_pose=target, cfg=cfg).step_time for _ in range(3)
            )
            * 1e6
        )
        try:
            cf = ClosedFormKinematics(robot)
            row["closed_form_warm_us_per_pose"] = _warm_us(cf.pose_kernel(), robot)
            row["closed_form_pmp_step_us"] = (
                statistics.median(run_pmp(cf, target_pose=target, cfg=cfg).step_time for _ in range(3)) * 1e6
            )
        except Exception:  # noqa: BLE001 -- the five-bar has no closed form
            pass
        q = pk.q_a(torch.as_tensor(T[:200])).numpy()
        solve_fk(robot, q[:2])
        t0 = time.perf_counter()
        fk = solve_fk(robot, q)
        row["fk_mapped_us_per_target"] = (time.perf_counter() - t0) / len(q) * 1e6
        row["fk_round_trip"] = float(np.abs(fk.pose - T[:200]).max())
        out[name] = row
        print(
            f"{name:12s} q_a + J_inv warm {row['warm_us_per_pose']:7.1f} us/pose, cold {row['cold_us_per_pose']:7.1f}"
            f" us/pose; PMP step {row['pmp_step_us']:6.1f} us; FK {row['fk_mapped_us_per_target']:6.1f} us/target"
            + (
                f"  (closed form: warm {row['closed_form_warm_us_per_pose']:.1f} us/pose, PMP step "
                f"{row['closed_form_pmp_step_us']:.1f} us)"
                if "closed_form_warm_us_per_pose" in row
                else ""
            )
        )
    robot = load_robot("five_bar")
    t0 = time.perf_counter()
    self_supervised_dataset(robot, n_labels)
    out["labels"] = {"robot": "five_bar", "poses": n_labels, "seconds": time.perf_counter() - t0}
    print(f"labels        {n_labels} poses of five_bar (q_a + J_inv, generic path) in {out['labels']['seconds']:.1f} s")
    print("targets: warm <= 100 us per pose (Stewart), PMP step <= 300 us, 200,000 labels <= 120 s")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default="sps6_prototype")
    ap.add_argument("--poses", type=int, default=100_000)
    ap.add_argument("--pin-poses", type=int, default=1000, help="subset for the Pinocchio loop")
    ap.add_argument("--fk-targets", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--label-poses", type=int, default=200_000, help="training labels timed on the generic path")
    args = ap.parse_args()
    torch.set_num_threads(max(1, torch.get_num_threads()))
    robot = load_robot(args.robot)
    T = sample_workspace(robot, args.poses, seed=0)
    cf = ClosedFormKinematics(robot)
    pk = PinocchioKinematics(robot)
    Tt = torch.as_tensor(T)
    t_cf = median_time(lambda: cf.q_a_and_J_inv(Tt), args.repeats) / args.poses
    sub = T[: args.pin_poses]

    def pin_loop():
        asm = pk.assemble(sub)
        pk.J_inv_constraints(asm.q)

    t_pin = median_time(pin_loop, max(1, args.repeats // 2)) / args.pin_poses
    # Pinocchio with the closed-form-free frame method needs the assembly too; report IFT only.
    print(f"robot {robot.name}, torch threads {torch.get_num_threads()}")
    print(f"q_a + J_inv   closed form batched   {t_cf * 1e6:9.3f} us/pose  ({args.poses} poses)")
    print(f"q_a + J_inv   Pinocchio loop        {t_pin * 1e6:9.3f} us/pose  (assembly + IFT, {args.pin_poses} poses)")
    print(f"ratio         Pinocchio / closed form = {t_pin / t_cf:,.0f}x")

    q = cf.q_a(torch.as_tensor(T[: args.fk_targets])).numpy()
    fk = CasadiFK(robot)
    fk.solve(q[:2])  # build the mapped function once outside the timing
    fk.solve(q, mapped=True)
    t_map = median_time(lambda: fk.solve(q, mapped=True), args.repeats) / len(q)
    n_loop = min(200, len(q))
    t_loop = median_time(lambda: fk.solve(q[:n_loop], mapped=False), args.repeats) / n_loop
    res = fk.solve(q, mapped=True)
    err = np.abs(res.pose - T[: args.fk_targets]).max()
    print(
        f"FK            CasADi mapped         {t_map * 1e6:9.3f} us/target ({len(q)} targets, "
        f"max |T - FK(q_a(T))| = {err:.1e}, ok {int(res.ok.sum())}/{len(q)})"
    )
    print(f"FK            CasADi call per target {t_loop * 1e6:8.3f} us/target ({n_loop} targets)")
    print(f"ratio         per-call / mapped = {t_loop / t_map:.2f}x")
    generic = generic_path(args.label_poses)
    write_results(
        "kinematics",
        {
            "generic": generic,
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
