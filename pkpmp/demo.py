"""``pkpmp demo``: the whole pipeline on one robot, with real pieces and nothing canned.

1. load the robot through Pinocchio and cross-check its kinematics (closed form, Pinocchio frames and
   constraints, central differences, CasADi FK);
2. get a PINN body schema: train it with the ``demo`` recipe or reuse the cached one -- the PINN with learnable
   geometry (:class:`~pkpmp.learn.models.GeometryPINNSchema`) on robots with length legs, else the paper's;
3. generate PMP motions from home to a few targets inside the workspace and one outside it, with the
   PINN and with the analytic schema;
4. cross-check every final pose with CasADi FK;
5. stream the PINN trajectories over CANopen to fake CiA 402 drives (lockstep) and account for every set-point;
   with ``plant="mujoco"`` the drives move the robot exported to MuJoCo (gravity on) and the table adds how far
   the simulated tracker ends from where the final set-points put a rigid machine (CasADi FK): the sag and lag a
   kinematic model leaves out;
6. print one table and write trajectories (CSV, NPZ), plots (PNG) and ``report.md`` into a folder.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
import torch

from pkpmp.bus import stream_result
from pkpmp.errors import ConfigError, LimitError, PkpmpError
from pkpmp.kinematics.casadi_fk import solve_fk
from pkpmp.kinematics.crosscheck import cross_check
from pkpmp.kinematics.geometric import geometric_schema
from pkpmp.kinematics.limits import check_stroke, workspace_violations
from pkpmp.kinematics.pinocchio_backend import PinocchioKinematics
from pkpmp.kinematics.safety import safety_model
from pkpmp.learn.cache import cached_schema
from pkpmp.outputs import atomic_write, plan_outputs, save_figure
from pkpmp.pmp import PMPConfig, compute_metrics, fk_cross_check, run_pmp, write_csv, write_npz
from pkpmp.pmp.plots import plot_motion
from pkpmp.robot.description import Robot
from pkpmp.robot.loader import load_robot
from pkpmp.validation import integer

__all__ = ["DemoRow", "demo_targets", "run_demo"]


@dataclass(frozen=True)
class DemoRow:
    schema: str
    target: str
    status: str
    final_error: float  # max |q_target - q_analytic(T_final)| [m or rad]
    tracking_mae: float
    settling: float
    fk_disagreement: float
    bus: dict[str, int] | None
    plant_error: float = math.nan  # max |tracker - FK(final q_a)| over x, y, z at the end [m] (plant="mujoco")


_SCHEMAS = ("PINN", "analytic")


def _mujoco_plant(robot: Robot) -> Any:
    """The MuJoCo plant (imported only when asked for: MuJoCo is an optional extra)."""
    from pkpmp.sim.plant import MujocoPlant

    return MujocoPlant(robot)


def _check_device(device: str) -> None:
    """Refuse a torch device that does not exist here, in one line."""
    valid = "cpu" + (f", cuda (cuda:0..cuda:{torch.cuda.device_count() - 1})" if torch.cuda.is_available() else "")
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError) as e:
        raise PkpmpError(f"device {device!r} is not a torch device; valid here: {valid}") from e
    ok = dev.type == "cpu" or (
        dev.type == "cuda" and torch.cuda.is_available() and (dev.index or 0) < torch.cuda.device_count()
    )
    if not ok:
        raise PkpmpError(f"device {device!r} is not available here; valid: {valid}")


def _pinn_kind(robot: Robot) -> str:
    """The PINN the demo trains: with learnable geometry (the physics of each leg in the model, so its leg lengths
    are the geometry's, not a network's approximation) where the robot has length legs, else the paper's PINN."""
    from pkpmp.learn.models import GeometryPINNSchema

    return "pinn" if GeometryPINNSchema.unsupported(robot) else "pinn_geometry"


def demo_targets(robot: Robot, seed: int) -> list[tuple[str, np.ndarray]]:
    """Four seeded targets in the central half of the workspace and one 25 % beyond its x edge."""
    rng = np.random.default_rng(integer("seed", seed, lo=0, hi=2**63 - 1))
    lo, hi = robot.workspace_lower, robot.workspace_upper
    mid, half = (lo + hi) / 2, (hi - lo) / 2
    cf = geometric_schema(robot)
    out = [(f"in {i + 1}", mid + half * rng.uniform(-0.5, 0.5, robot.n_pose)) for i in range(4)]
    outside = mid.copy()
    outside[0] = hi[0] + 0.25 * half[0]
    out.append(("outside", outside))
    for _, T in out:
        check_stroke(robot, cf.q_a(torch.as_tensor(T)).numpy())
    return out


def _fmt_pose(robot: Robot, T: np.ndarray) -> str:
    parts = [f"{v * 1e3:.1f}" for v in T[:3]]
    if len(T) == 6:
        parts += [f"{math.degrees(v):.1f}" for v in T[3:]]
    return "[" + ", ".join(parts) + "]"


def _plot_robot(robot: Robot, poses: dict[str, np.ndarray], path: Path, force: bool = False) -> None:
    """3-D stick figure of the assembled mechanism at each pose (Pinocchio's assembly): every joint
    origin joined to its parent's (the pose chain of a platform robot left out), the closures as red
    points, the output frame as a black square."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pk = PinocchioKinematics(robot)
    m, d = robot.model, pk.data
    virtual = set(robot.pose_joint_ids)
    fig = plt.figure(figsize=(5 * len(poses), 4.6))
    for k, (label, T) in enumerate(poses.items()):
        ax = fig.add_subplot(1, len(poses), k + 1, projection="3d")
        asm = pk.assemble(T)
        pin.forwardKinematics(m, d, asm.q)
        pin.updateFramePlacements(m, d)
        for j in range(1, m.njoints):
            parent = m.parents[j]
            if j in virtual or parent in virtual:
                continue
            seg = np.array([d.oMi[parent].translation, d.oMi[j].translation]) * 1e3
            ax.plot(seg[:, 0], seg[:, 1], seg[:, 2], "-o", color="tab:blue", ms=2, lw=1)
        for c in robot.closures:  # a closure point joins the two sides it closes
            for f in (c.frame_a, c.frame_b):
                fr = m.frames[robot.frame_id(f)]
                seg = np.array([d.oMi[fr.parentJoint].translation, d.oMf[robot.frame_id(f)].translation]) * 1e3
                ax.plot(seg[:, 0], seg[:, 1], seg[:, 2], color="tab:blue", lw=1)
            p = d.oMf[robot.frame_id(c.frame_b)].translation * 1e3
            ax.scatter(*p, color="tab:red", s=10)
        o = d.oMf[robot.frame_id(robot.task.frame)].translation * 1e3
        ax.scatter(*o, color="k", marker="s", s=20)
        ax.set(title=label, xlabel="x [mm]", ylabel="y [mm]", zlabel="z [mm]")
    fig.tight_layout()
    save_figure(fig, path, dpi=90, force=force)


def run_demo(
    robot_name: str | Robot = "stewart_sim",
    out: str | Path = "pkpmp_demo",
    seed: int = 0,
    device: str = "cpu",
    retrain: bool = False,
    recipe: str = "demo",
    print_fn: Callable[..., None] = print,
    force: bool = False,
    plant: str = "none",
) -> Path:
    """Run the demo and return the output folder (see the module docstring).

    Args:
        plant: ``"mujoco"``: the fake drives move a MuJoCo model of the robot (``pip install "pkpmp[sim]"``).

    Raises:
        PkpmpError: an unknown device, robot or plant; :class:`~pkpmp.errors.OutputError` when ``out`` is a
            file or holds files of the same names that pkpmp did not write (``force`` replaces them).
    """
    t_start = time.perf_counter()
    _check_device(device)
    if plant not in ("none", "mujoco"):
        raise ConfigError(f"plant {plant!r}: valid: 'none' (kinematic fake drives), 'mujoco'")
    if plant == "mujoco":
        from pkpmp.sim.mjcf_export import mujoco_module

        mujoco_module()  # says what to install before anything trains
    out = Path(out)
    robot = robot_name if isinstance(robot_name, Robot) else load_robot(robot_name)
    targets = demo_targets(robot, seed)
    stems = [f"{name.replace(' ', '')}_{sname}" for name, _ in targets for sname in _SCHEMAS]
    names = [f"trajectory_{stem}.{ext}" for stem in stems for ext in ("csv", "npz")]
    names += [f"motion_{stem}.png" for stem in stems if stem.endswith("_PINN")]
    plan_outputs(out, [*names, "robot_3d.png", "robot_3d.html", "training_curve.png", "report.md"], force=force)
    s, unit = (1e3, "mm") if robot.actuator_kind == "prismatic" else (1e3, "mrad")
    print_fn(f"== {robot.name}: {len(robot.legs)} legs, {robot.actuator_kind} actuators, loaded through Pinocchio")
    rep = cross_check(robot, n_poses=50, seed=seed)
    worst = rep.worst_float64
    print_fn(
        f"cross-check on 50 poses: closed form vs Pinocchio vs CasADi FK agree to {worst:.1e} "
        f"(differences {rep.J_constraints_vs_differences:.1e}); FK ok {rep.fk_ok}/50"
    )

    kind = _pinn_kind(robot)
    pinn, ckpt, trained = cached_schema(robot, kind, recipe, seed=seed, retrain=retrain)
    pinn = pinn.to(device)
    what = "learnable geometry: each leg's anchor, pivot and zero fitted to the labels, then a residual network"
    what = what if kind == "pinn_geometry" else "the transform layer's geometry fixed (a robot without length legs)"
    print_fn(f"PINN schema ({what}) {'trained now' if trained else 'reused from cache'}: {ckpt}")
    analytic = geometric_schema(robot)
    schemas = dict(zip(_SCHEMAS, (pinn, analytic)))
    home = torch.as_tensor(robot.home_pose, device=device)
    cfg = PMPConfig(K=100.0, B_Q=0.02, dt=0.004, duration=4.0, tau=1.5)
    safety = safety_model(robot)  # every motion inside the robot's limits (docs/limits.md)
    rows: list[DemoRow] = []
    motion_poses = {"start (home)": robot.home_pose}
    for name, T in targets:
        q_t = analytic.q_a(torch.as_tensor(T, device=device))
        outside = workspace_violations(robot, T)
        for sname, schema in schemas.items():
            try:
                res = run_pmp(schema, q_t, home, cfg, safety=safety)
            except PkpmpError as e:  # e.g. a poorly trained schema puts the start pose out of stroke
                rows.append(DemoRow(sname, name, "refused", math.nan, math.nan, math.inf, math.nan, None))
                print_fn(f"{sname} to {name}: refused: {e}")
                continue
            m = compute_metrics(res, analytic, schema=None if schema is analytic else schema, tracking_window=cfg.tau)
            x = fk_cross_check(robot, res)
            bus, plant_error = None, math.nan
            stem = f"{name.replace(' ', '')}_{sname}"
            write_csv(res, robot, out / f"trajectory_{stem}.csv", force=force)
            write_npz(res, robot, out / f"trajectory_{stem}.npz", force=force)
            if sname == "PINN":
                plot_motion(res, robot, out / f"motion_{stem}.png", force=force)
                if res.status[0] == "ok":
                    try:
                        machine = _mujoco_plant(robot) if plant == "mujoco" else None
                        log = stream_result(robot, res, channel=f"demo-{stem}", plant=machine)
                        bus = log.counts()
                        if log.plant_pose is not None:
                            xyz = [i for i, n in enumerate(robot.pose_names) if n in ("x", "y", "z")]
                            rigid = solve_fk(robot, res.q_a[-1, 0].double().cpu().numpy()).pose  # what a rigid
                            plant_error = float(np.abs(log.plant_pose - rigid)[xyz].max())  # machine reaches
                    except LimitError as e:  # the drives refuse it (too fast): said, not streamed
                        print_fn(f"bus refused {sname} to {name}: {e}")
                motion_poses[f"final {name}"] = res.final_pose[0].cpu().numpy()
            rows.append(
                DemoRow(
                    sname,
                    name + (" (outside)" if outside and name != "outside" else ""),
                    res.status[0],
                    float(m.final_mad[0]),
                    float(m.tracking_mae[0]),
                    float(m.settling_time[0]),
                    float(x.position_disagreement[0]),
                    bus,
                    plant_error,
                )
            )
    _plot_robot(robot, motion_poses, out / "robot_3d.png", force=force)
    first = out / f"trajectory_{stems[0]}.npz"
    if first.is_file():  # the first target's motion as a 3-D page that opens offline
        from pkpmp.viewer import viewer_page
        from pkpmp.viewer.page import write_page

        write_page(out / "robot_3d.html", viewer_page(robot, first)[0], force=force)
    curve = ckpt.parent / f"{ckpt.stem}_curve.png"
    if curve.is_file():
        with atomic_write(out / "training_curve.png", "wb", force=force) as f:
            f.write(curve.read_bytes())

    head = (
        f"{'schema':9s} {'target':9s} {'status':7s} {'final err':>10s} {'track MAE':>10s} {'settle':>7s} "
        f"{'FK dp':>9s} {'bus sent/acked/lost':>20s}" + (f" {'plant dp':>9s}" if plant == "mujoco" else "")
    )
    lines = [head, "-" * len(head)]
    for r in rows:
        frames = f"{r.bus['sent']}/{r.bus['acked']}/{r.bus['lost']}" if r.bus else "-"
        settle = f"{r.settling:.2f}s" if np.isfinite(r.settling) else "-"
        status = r.status if r.status in ("ok", "refused") else "stopped"
        lines.append(
            f"{r.schema:9s} {r.target:9s} {status:7s} {r.final_error * s:10.2e} {r.tracking_mae * s:10.4f} "
            f"{settle:>7s} {r.fk_disagreement * 1e3:9.1e} {frames:>20s}"
            + (f" {r.plant_error * 1e3:9.4f}" if plant == "mujoco" and np.isfinite(r.plant_error) else "")
        )
    table = "\n".join(lines)
    print_fn(
        f"\nPMP, K = {cfg.K:g}, dt = {cfg.dt * 1e3:g} ms, min-jerk {cfg.tau} s; errors in {unit}, "
        "FK dp in mm (CasADi FK of the target vs the PMP final pose)"
        + (
            "; plant dp in mm (MuJoCo's tracker at the end vs CasADi FK of the final set-points: gravity sag, "
            "servo lag)"
            if plant == "mujoco"
            else ""
        )  # fmt: skip
    )
    print_fn(table)
    elapsed = time.perf_counter() - t_start
    report = [
        f"# pkpmp demo: {robot.name}",
        "",
        f"Seed {seed}; {elapsed:.1f} s; PINN checkpoint `{ckpt}` ({'trained now' if trained else 'cached'}).",
        "",
        "## Cross-check",
        "",
        "```",
        *rep.lines(robot),
        "```",
        "",
        "## Targets",
        "",
        *[f"- {n}: {_fmt_pose(robot, T)} (mm, deg)" for n, T in targets],
        "",
        "## PMP results",
        "",
        f"Errors in {unit}; final error = max |q_target - q_analytic(final pose)|;",
        "tracking MAE over the 1.5 s reference; FK dp = CasADi FK of the target vs the final pose [mm]"
        + (
            "; plant dp = the MuJoCo plant's tracker at the end vs CasADi FK of the final set-points [mm]."
            if plant == "mujoco"
            else "."
        ),
        "",
        "```",
        table,
        "```",
        "",
        "## Files",
        "",
        "- `trajectory_*.csv|npz`: every run (units in the CSV header)",
        "- `motion_*_PINN.png`: platform height, actuators vs reference, final error per actuator",
        "- `robot_3d.png`: base, legs and platform at the start and at each final pose",
        "- `robot_3d.html`: the first target's motion in 3-D (play, pause, time slider; opens offline)",
        "- `training_curve.png`: the PINN's validation RMSE per epoch",
        "",
    ]
    with atomic_write(out / "report.md", "w", force=force) as f:
        f.write("\n".join(report))
    print_fn(f"\nwrote {out.resolve()} (report.md, trajectories, plots) in {elapsed:.1f} s")
    return out
