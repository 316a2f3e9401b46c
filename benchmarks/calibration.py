"""Calibration against simulated truth: nominal, learned schemas, parametric, hybrid (same data for each).

For each robot a true robot is drawn (pkpmp.calibration.truth: joint centres and closure points +-2 mm,
encoder zeros +-1 mm or mrad, tilts +-2 mrad) and measured at workspace poses with tracker noise (10 um,
20 urad). Scenario "geometric": nothing else. Scenario "non-geometric": plus a screw-lead error of 20 um
amplitude (lead 0.1 m) and a compliance of 2e-7 m/N under a 50 kg payload (about 20 um), measured at more
poses (800: what a scan on the bus collects in a minute; 200 do not separate a compliance from geometry on
sps6_prototype, whose compliance is 31 um per leg and largely representable by geometry). Every method sees
the same pairs (the PINN with learnable geometry too, on the length-leg robots); the held-out error is measured
against the truth at 200 fresh poses (noise-free,
including the non-geometric errors), the parameter error against the true values.

    python benchmarks/calibration.py [--poses 200] [--poses-non-geometric 800] [--epochs 60]

Results: benchmarks/results/calibration.json.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from record import write_results

from pkpmp.calibration import CalibrationError, identify
from pkpmp.calibration.plan import plan_poses
from pkpmp.calibration.residual import fit_residual
from pkpmp.calibration.truth import NON_GEOMETRIC, simulated_truth
from pkpmp.kinematics import geometric_schema
from pkpmp.kinematics.sampling import sample_workspace
from pkpmp.learn import RECIPES, build_model, train_schema
from pkpmp.learn.data import Dataset
from pkpmp.learn.geometry import train_geometry_schema
from pkpmp.robot.loader import load_robot


def _rms(a, b) -> float:
    ok = np.isfinite(a).all(1) & np.isfinite(b).all(1)
    return float(np.sqrt(np.mean((a[ok] - b[ok]) ** 2)))


def scenario(
    name: str, non_geometric: bool, n: int, epochs: int, learned: bool = True, geometry_pinn: bool = True
) -> dict:
    robot = load_robot(name)
    truth = simulated_truth(robot, seed=0)
    poses, q = truth.measure(n, seed=1, **(NON_GEOMETRIC if non_geometric else {}))
    T_test = sample_workspace(robot, 200, seed=99)
    q_test = truth.reported_q_a(T_test, **(NON_GEOMETRIC if non_geometric else {}))
    out: dict = {"poses": n}

    def score(label, schema, seconds, extra=None):
        pred = schema.q_a(torch.as_tensor(T_test)).detach().numpy()
        err = _rms(pred, q_test)
        out[label] = {"vs_truth_rms_um": err * 1e6, "seconds": seconds, **(extra or {})}
        print(f"  {label:28s} {err * 1e6:9.2f} um (or urad) RMS against the truth   {seconds:6.1f} s")

    score("nominal", geometric_schema(robot), 0.0)
    if learned:
        data = Dataset(torch.as_tensor(poses), torch.as_tensor(q), None, "simulated measurements")
        for kind in ("legwise", "pinn"):
            t0 = time.perf_counter()
            res = train_schema(robot, build_model(robot, kind), RECIPES["quick"].with_overrides(epochs=epochs),
                               data=data, progress=False)  # fmt: skip
            score(f"{kind} (measured pairs)", res.model.double(), time.perf_counter() - t0)
    if geometry_pinn:  # the PINN whose transform layer's geometry is learned (pkpmp.learn.geometry)
        data = Dataset(torch.as_tensor(poses), torch.as_tensor(q), None, "simulated measurements")
        t0 = time.perf_counter()
        res = train_geometry_schema(robot, data)
        kept = {"residual_kept": res.extra["residual_kept"], "residual_epochs": res.extra["residual_epochs"]}
        score("pinn, learnable geometry", res.model, time.perf_counter() - t0, kept)
    t0 = time.perf_counter()
    cal = identify(robot, poses, q)
    seconds = time.perf_counter() - t0
    calibrated = cal.calibrated_robot()
    z = (cal.values - truth.true_values(cal.parameters)) / cal.sigma
    score("parametric", geometric_schema(calibrated), seconds, {
        "parameters": len(cal.parameters), "within_3_sigma": float(np.mean(np.abs(z) < 3)),
        "max_abs_z": float(np.abs(z).max()), "condition": cal.condition, "O1": cal.observability,
        "heldout_measured_rms_um": cal.heldout_after * 1e6, "weakest": cal.weakest[0],
    })  # fmt: skip
    print(f"    {len(cal.parameters)} parameters, {np.mean(np.abs(z) < 3) * 100:.0f} % within 3 sigma of the truth "
          f"(max |z| {np.abs(z).max():.2f}); weakest: {cal.weakest[0]}")  # fmt: skip
    t0 = time.perf_counter()
    held = np.random.default_rng(0).permutation(n)[: n // 5]
    hybrid = fit_residual(calibrated, poses, q, held, calibration=cal)
    seconds += time.perf_counter() - t0
    if hybrid.kept:
        score("hybrid", hybrid.schema, seconds, {"harmonics": hybrid.harmonics})
    else:
        out["hybrid"] = {**out["parametric"], "kept": False}
        print("  hybrid                       = parametric (the residual model did not lower the held-out error)")
    return out


def planning(name: str, n: int) -> dict:
    """Planned against random poses of the same count: observability and the error against the truth."""
    robot = load_robot(name)
    truth = simulated_truth(robot, seed=0)
    plan = plan_poses(robot, n=n, candidates=1000)
    T_test = sample_workspace(robot, 200, seed=99)
    q_test = truth.true_q_a(T_test)
    out = {"poses": n, "planned": {"O1": plan.o1, "condition": plan.condition},
           "random": {"O1": plan.random_o1, "condition": plan.random_condition}}  # fmt: skip
    for label, poses in (("planned", plan.poses), ("random", sample_workspace(robot, n, seed=5))):
        P, Q = truth.measure(n, seed=2, poses=poses)
        cal = identify(robot, P, Q, holdout=0.0)
        out[label]["vs_truth_rms_um"] = _rms(geometric_schema(cal.calibrated_robot()).q_a(torch.as_tensor(T_test))
                                             .numpy(), q_test) * 1e6  # fmt: skip
    print(f"  {n} poses: planned O1 {plan.o1:.4f} cond {plan.condition:.0f} -> {out['planned']['vs_truth_rms_um']:.2f} "
          f"um; random O1 {plan.random_o1:.4f} cond {plan.random_condition:.0f} -> "
          f"{out['random']['vs_truth_rms_um']:.2f} um")  # fmt: skip
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--poses", type=int, default=200, help="poses of the geometric scenarios (default 200)")
    ap.add_argument("--poses-non-geometric", type=int, default=800, help="poses with non-geometric errors (800)")
    ap.add_argument(
        "--epochs", type=int, default=1000, help="epochs of the learned schemas (1000: converged on 200 pairs)"
    )
    args = ap.parse_args()
    torch.set_num_threads(2)
    results = {}
    for name in ("stewart_sim", "sps6_prototype"):
        for ng in (False, True):
            label = f"{name} {'non-geometric' if ng else 'geometric'}"
            n = args.poses_non_geometric if ng else args.poses
            print(f"== {label}, {n} poses ==")
            results[label] = scenario(name, ng, n, args.epochs, learned=name == "stewart_sim")
    for name in ("delta_rotary", "cad_hexapod"):  # a rotary Delta; a CAD-drawn hexapod of the general model
        print(f"== {name} geometric, {args.poses} poses ==")
        try:
            results[f"{name} geometric"] = scenario(name, False, args.poses, args.epochs, learned=False,
                                                    geometry_pinn=False)  # fmt: skip
        except CalibrationError as e:  # reported, not hidden: the fit's own verdict
            print(f"  not calibrated: {e}")
            results[f"{name} geometric"] = {"error": str(e)}
    print("== pose planning, stewart_sim ==")
    results["planning stewart_sim"] = planning("stewart_sim", 60)
    write_results("calibration", results)


if __name__ == "__main__":
    main()
