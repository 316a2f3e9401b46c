"""Physics benchmark: the MuJoCo plant behind the CANopen drives, against the kinematic fake drives of the same run.

    python benchmarks/physics.py [--repeats 3]

1. Real-time factor at 250 Hz x 6 axes: a 3 s stewart_sim trajectory streamed in lockstep onto the plant (gravity
   on), simulated time over wall time; the same stream onto the kinematic fake drives as the peer (their ratio is
   what the physics costs).
2. MuJoCo as the fourth solver, per bundled robot and example: the worst settled-pose difference from pkpmp's
   forward kinematics over 5 seeded poses (gravity off), and the wall time per solve.
3. Closed-loop PMP on the plant (gravity on, nominal model): the tracker's final distance from the target.
4. A plant that is not the model (the simulated truth exported to MuJoCo): calibration from the plant's tracker
   through the bus, then closed-loop PMP with the nominal and the calibrated model (the nominal's error over the
   calibrated's is the ratio).
Medians over repeats. Results: benchmarks/results/physics.json.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from record import median_time, write_results
from scan import calibrate_300, interior_targets, scan_path

from pkpmp import load_robot
from pkpmp.bus import FakeDrives, Streamer, collect_calibration, run_pmp_on_bus, stream_trajectory
from pkpmp.calibration.truth import simulated_truth
from pkpmp.kinematics import ClosedFormKinematics
from pkpmp.kinematics.geometric import geometric_schema
from pkpmp.kinematics.sampling import sample_workspace
from pkpmp.pmp import PMPConfig, run_pmp
from pkpmp.sim import MujocoSolver
from pkpmp.sim.plant import MujocoPlant

ROBOTS = ("stewart_sim", "sps6_prototype", "delta_kr3_legs", "delta_rotary", "five_bar", "five_bar_3d",
          "robot_delta", "cad_hexapod", "serial_parallel_leg")  # fmt: skip


def calibrated_on_plant(n_waypoints: int) -> dict:
    """The plant is a machine that is not the nominal model: the simulated truth of stewart_sim (joint centres
    +-2 mm, encoder zeros +-1 mm, tilts +-2 mrad; pkpmp.calibration.truth) exported to MuJoCo, gravity on. A
    scanning path streamed onto it records (tracker pose, reported q) pairs; the parametric calibration fits 300
    of them; closed-loop PMP on the bus then goes to 5 targets with the nominal and the calibrated model, and the
    plant's tracker says how far each lands."""
    robot = load_robot("stewart_sim")
    truth = simulated_truth(robot, seed=0)
    cf = ClosedFormKinematics(robot)
    plant = MujocoPlant(truth.true)
    with (
        FakeDrives(robot, channel="bench-cal", plant=plant, initial_reported=truth.true.home_q_a) as drives,
        Streamer(robot, channel="bench-cal", drives=drives) as streamer,
    ):
        path = scan_path(robot, drives.true_positions, n_waypoints, 1.5)  # 1.5 s segments: within 0.25 m/s
        poses, q_meas = collect_calibration(streamer, drives, path, 0.004)
        cal, calibrated = calibrate_300(robot, poses, q_meas)
        print(f"calibration on the plant: {len(poses)} pairs, {len(cal.parameters)} parameters, held-out residual "
              f"{cal.heldout_after * 1e6:.1f} um")  # fmt: skip
        targets = interior_targets(robot)
        errs: dict[str, list[float]] = {"nominal": [], "calibrated": []}
        for T in targets:
            for name, schema in (("nominal", cf), ("calibrated", calibrated)):
                start = torch.as_tensor(drives.tracker_pose())  # PMP starts where the machine is
                cfg = PMPConfig(K=50.0, duration=3.0, B_Q=0.02)
                run_pmp_on_bus(schema, schema.q_a(torch.as_tensor(T)), start, cfg, streamer)
                errs[name].append(float(np.linalg.norm(drives.tracker_pose()[:3] - T[:3])))
    for name, e in errs.items():
        print(f"closed loop on the plant, {name:10s} model: tracker position error mean {np.mean(e) * 1e3:.4f} mm, "
              f"max {np.max(e) * 1e3:.4f} mm")  # fmt: skip
    return {
        "pairs": len(poses),
        "parameters": len(cal.parameters),
        "heldout_residual_m": cal.heldout_after,
        "target_position_error_m": {n: {"mean": float(np.mean(e)), "max": float(np.max(e))} for n, e in errs.items()},
        "nominal_per_calibrated": float(np.mean(errs["nominal"]) / np.mean(errs["calibrated"])),
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--waypoints", type=int, default=40, help="poses of the calibration scan (1.5 s each)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    robot = load_robot("stewart_sim")
    target = robot.home_pose + np.array([0.01, 0.02, 0.014, 0.05, -0.03, 0.08])
    q = run_pmp(geometric_schema(robot), target_pose=target, cfg=PMPConfig(duration=3.0)).q_a[:, 0].numpy()
    simulated = (len(q) - 1) * 0.004
    t_plant = median_time(lambda: stream_trajectory(robot, q, 0.004, plant=MujocoPlant(robot)), args.repeats)
    t_kin = median_time(lambda: stream_trajectory(robot, q, 0.004), args.repeats)
    res: dict = {
        "stream_250hz_6_axes": {
            "simulated_s": simulated,
            "plant_wall_s": t_plant,
            "kinematic_drives_wall_s": t_kin,
            "plant_real_time_factor": simulated / t_plant,
            "kinematic_real_time_factor": simulated / t_kin,
            "plant_per_kinematic": t_plant / t_kin,
        }
    }
    agreement = {}
    for name in ROBOTS:
        r = load_robot(name)
        solver = MujocoSolver(r)
        poses = sample_workspace(r, 5, seed=1)
        q_a = geometric_schema(r).q_a(torch.as_tensor(poses)).numpy()
        t0 = time.perf_counter()
        worst = max(float(np.abs(solver.solve(qi).pose - T).max()) for T, qi in zip(poses, q_a))
        agreement[name] = {"worst_m_or_rad": worst, "solve_wall_s": (time.perf_counter() - t0) / len(poses)}
    res["fourth_solver"] = agreement
    cf = ClosedFormKinematics(robot)
    plant = MujocoPlant(robot)
    with (
        FakeDrives(robot, channel="bench", plant=plant) as drives,
        Streamer(robot, channel="bench", drives=drives) as s,
    ):
        out, _ = run_pmp_on_bus(
            cf, cf.q_a(torch.as_tensor(target)[None]), torch.as_tensor(robot.home_pose), PMPConfig(duration=3.0), s
        )
    err = plant.tracker_pose() - target
    res["closed_loop_on_plant"] = {
        "status": out.status[0],
        "position_error_m": float(np.linalg.norm(err[:3])),
        "orientation_error_rad": float(np.abs(err[3:]).max()),
    }
    res["calibrated_on_plant"] = calibrated_on_plant(args.waypoints)
    for k, v in res.items():
        print(k, v)
    print("wrote", write_results("physics", res))


if __name__ == "__main__":
    main()
