"""The ``pkpmp`` command: parse arguments, call the public API, turn errors into exit codes.

Exit codes: 0 done; 1 done but the result is not good (methods disagree, a run diverged, a stream
stopped on a fault); 2 bad input -- a :class:`~pkpmp.errors.PkpmpError`, printed as one line
``pkpmp: error: ...``, or an argument argparse refuses; 130 interrupted (Ctrl-C or SIGTERM: files
are complete or untouched, drives are quick-stopped, a stream's log is written). Warnings print as
one line ``pkpmp: warning: ...``. Anything else is a bug in pkpmp: one line saying so, exit code 3
(``PKPMP_DEBUG=1`` shows the traceback).
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import signal
import sys
import warnings
from types import FrameType
from typing import TYPE_CHECKING, Any, TextIO

from pkpmp.errors import ConfigError, PkpmpError

if TYPE_CHECKING:  # annotations only: the commands import what they need when they run
    from pkpmp.bus.streamer import StreamLog
    from pkpmp.robot.description import Robot

__all__ = ["main"]


def _cmd_check(args: argparse.Namespace) -> int:
    robot = _load(args)
    print(robot.summary(), flush=True)  # before the cross-check's libraries (torch, CasADi) are imported
    from pkpmp.kinematics.crosscheck import cross_check

    report = cross_check(robot, n_poses=args.poses, seed=args.seed)
    for line in report.lines(robot):
        print(line)
    if report.agrees:
        verdict = "all methods agree (float64 methods within 1e-9, differences within 1e-6, relative to each scale)"
    elif report.assembly_converged < report.n_poses:
        verdict = (f"WORKSPACE NOT REACHABLE: {report.n_poses - report.assembly_converged} sampled poses do not "
                   "assemble; shrink the workspace box")  # fmt: skip
    else:
        verdict = "METHODS DISAGREE: see the lines above"
    from pkpmp.kinematics.safety import safety_model, workspace_worst

    safety = safety_model(robot)
    print(safety.summary())
    for kind, (c, margin, _pose, n) in workspace_worst(safety).items():
        print(f"  worst {kind:<11s} over {n} workspace poses: {c.describe(margin)}")
    agrees = report.agrees
    if args.plant == "mujoco":
        agrees = _check_mujoco(robot, min(args.poses, 20), args.seed) and agrees
    print("result     " + verdict)
    return 0 if agrees else 1


#: MuJoCo's settled pose agrees with pkpmp's forward kinematics within this [m or rad]
MUJOCO_AGREEMENT = 1e-6


def _check_mujoco(robot: Robot, n: int, seed: int) -> bool:
    """``check --plant mujoco``: MuJoCo as the fourth solver at ``n`` seeded workspace poses (gravity off)."""
    import numpy as np
    import torch

    from pkpmp.kinematics.geometric import geometric_schema
    from pkpmp.kinematics.sampling import sample_workspace
    from pkpmp.sim import MujocoSolver

    solver = MujocoSolver(robot)
    for note in solver.export.notes:
        print(f"mujoco     {note}")
    poses = sample_workspace(robot, n, seed=seed)
    with torch.no_grad():
        q_a = geometric_schema(robot).q_a(torch.as_tensor(poses)).numpy()
    worst, unsettled = 0.0, 0
    for T, q in zip(poses, q_a):
        res = solver.solve(q)
        worst = max(worst, float(np.abs(res.pose - T).max()))
        unsettled += not res.settled
    ok = worst <= MUJOCO_AGREEMENT and not unsettled
    print(
        f"mujoco     settled output pose vs pkpmp's forward kinematics at {n} workspace poses (gravity off, servos "
        f"holding q_a): worst {worst:.2e} (m or rad), {unsettled} not settled: "
        + ("agrees" if ok else f"DISAGREES (limit {MUJOCO_AGREEMENT:g})")
    )
    return ok


def _cmd_export(args: argparse.Namespace) -> int:
    from pkpmp.outputs import check_writable
    from pkpmp.sim import export_mjcf, mujoco_model, write_mjcf

    check_writable([args.out], force=args.force)
    robot = _load(args)
    export = export_mjcf(robot, gravity=not args.no_gravity)
    mujoco_model(export)  # MuJoCo compiles it before it is written
    write_mjcf(export, args.out, force=args.force)
    for note in export.notes:
        print(f"note: {note}")
    print(
        f"wrote {args.out}: {robot.name} for MuJoCo at its assembled home; servo ctrl = q_a [m or rad], output site "
        f"{export.output_site}, force/torque sensors {', '.join(export.sensors)}"
    )
    return 0


def _cmd_export_c(args: argparse.Namespace) -> int:
    from pkpmp.codegen import build_export, export_c
    from pkpmp.pmp import PMPConfig

    cfg = PMPConfig(K=args.K, D=args.D, B_Q=args.B_Q, dt=args.dt, duration=args.duration, tau=args.tau,
                    mapping=args.mapping)  # fmt: skip
    robot = _load(args)
    from pkpmp.schemas import load_body_schema

    schema = None if args.schema == "analytic" else load_body_schema(robot, args.schema)
    meta = export_c(robot, cfg, args.out, force=args.force, schema=schema, newton_iterations=args.newton_iterations,
                    blas=args.blas, without_limits=args.no_limits)  # fmt: skip
    if meta.newton_iterations:
        kinematics = f"the closure equations by {meta.newton_iterations} Newton iterations per step"
    else:
        kinematics = "closed form" if schema is None else f"the {meta.schema} network"
    needs = "libm" if meta.blas is None else f"libm, {meta.blas}"
    print(f"wrote {args.out}: {robot.name} (geometry {robot.geometry_hash}) as C99 + {needs}: pkpmp_gen.c (CasADi: "
          f"kinematics ({kinematics}), PMP step), pkpmp_loop.c (the loop, pkpmp's guard), pkpmp_robot.h, example.c, "
          f"Makefile, README.md; dt {cfg.dt:g} s, {cfg.steps} steps, K {cfg.K:g}")  # fmt: skip
    if args.no_limits:
        print("limits: off (--no-limits): the C loop checks strokes, divergence and oscillation, not passive joints, "
              "collisions, singularities or drive limits")  # fmt: skip
    if args.build:
        print(f"built {build_export(args.out, 'example')} and {build_export(args.out)}")
    else:
        print(f"build: make -C {args.out}")
    return 0


def _cmd_train(args: argparse.Namespace) -> int:
    from pathlib import Path

    from pkpmp.learn import RECIPES, build_model, load_measured, save_schema, train_schema, write_curve
    from pkpmp.outputs import check_writable

    out = Path(args.out)
    curve = [out.parent / f"{out.stem}_curve.csv", out.parent / f"{out.stem}_curve.png"]
    if args.description and not args.learn_geometry:
        from pkpmp.errors import ConfigError

        raise ConfigError("--description writes a learned geometry: it needs --learn-geometry")
    check_writable([out, *curve, *([Path(args.description)] if args.description else [])], force=args.force)
    if args.learn_geometry and args.model != "pinn":
        from pkpmp.errors import ConfigError

        raise ConfigError("--learn-geometry learns the PINN's geometry: use --model pinn (with --data PAIRS.csv "
                          "for a machine's measured pairs: x,y,z,roll,pitch,yaw [m, rad], q1..qn)")  # fmt: skip
    robot = _load(args)
    data = load_measured(robot, args.data) if args.data else None
    scale, unit = (1e3, "mm") if robot.actuator_kind == "prismatic" else (1e3, "mrad")
    if args.learn_geometry:
        from pkpmp.learn.geometry import train_geometry_schema

        epochs = args.epochs or 1000
        if data is None:  # self-supervised: the description's labels (the geometry then is the description's)
            from pkpmp.learn.data import self_supervised_dataset

            recipe = RECIPES[args.recipe].with_overrides(epochs=args.epochs, n_samples=args.samples)
            data = self_supervised_dataset(robot, recipe.n_samples, seed=args.seed, within_limits=recipe.within_limits)
            epochs = recipe.epochs
        result = train_geometry_schema(robot, data, seed=args.seed, residual_epochs=epochs)
        fit = result.extra["geometry"]
        extra = {"geometry": {"names": list(fit.names), "values_m": fit.values.tolist(), "sigma_m": fit.sigma.tolist(),
                              "rms_before_m": fit.rms_before, "rms_after_m": fit.rms_after}}  # fmt: skip
        path = save_schema(result, out, extra=extra, force=args.force)
        if args.description:
            from pkpmp.calibration.learned import learned_description
            from pkpmp.learn.models import GeometryPINNSchema
            from pkpmp.outputs import atomic_write

            assert isinstance(result.model, GeometryPINNSchema)
            with atomic_write(args.description, force=args.force) as f:
                f.write(learned_description(result.model, note=f"from {args.data}"))
            print(f"description {args.description}: the learned geometry as a calibrated robot (loads everywhere)")
        print(f"learned geometry: {len(fit.names)} parameters (anchor, pivot, zero of each leg); RMS residual "
              f"{fit.rms_before * 1e6:.1f} -> {fit.rms_after * 1e6:.2f} um over {len(data)} pairs; largest: "
              + "; ".join(fit.summary()))  # fmt: skip
        kept, alone = result.extra["residual_kept"], result.extra["geometric_val_rmse"] * 1e6
        with_it = f", {result.val_rmse * 1e6:.2f} um with it ({result.extra['residual_epochs']} epochs)" if kept else ""
        print(f"residual network: {'kept' if kept else 'left at zero'} (held-out RMSE {alone:.2f} um with geometry "
              f"alone{with_it})")  # fmt: skip
    else:
        recipe = RECIPES[args.recipe].with_overrides(epochs=args.epochs, n_samples=args.samples)
        model = build_model(robot, args.model.replace("-", "_"), seed=args.seed)
        result = train_schema(robot, model, recipe, data=data, seed=args.seed)
        path = save_schema(result, out, force=args.force)
    csv, png = write_curve(result, path.parent, stem=path.stem + "_curve", force=args.force)
    jrel = "n/a (measured data)" if result.J_rel_error is None else f"{result.J_rel_error:.2e}"
    print(
        f"trained {result.model.kind} on {result.data_source} in {result.seconds:.1f} s: validation RMSE "
        f"{result.val_rmse * scale:.4f} {unit}, max {result.val_max * scale:.4f} {unit}, J_inv rel error {jrel}"
    )
    print(f"checkpoint {path}\ncurve      {csv}, {png}")
    return 0


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from pkpmp.learn import evaluate_schema, load_schema

    robot = _load(args)
    model = load_schema(args.checkpoint, robot)
    scale, unit = (1e3, "mm") if robot.actuator_kind == "prismatic" else (1e3, "mrad")
    inside = evaluate_schema(robot, model, n=args.poses, seed=args.seed)
    outside = evaluate_schema(robot, model, n=args.poses, seed=args.seed, band=args.band)
    print(f"{model.kind} schema for {robot.name} ({args.checkpoint}); q_a errors in {unit}")
    if model.kind == "pinn_geometry":  # a machine learned from measurements: the errors are its departure from
        geometry = (model.metadata or {}).get("geometry", {})  # the description, not the schema's mistakes
        values, sigma = geometry.get("values_m", []), geometry.get("sigma_m", [])
        order = sorted(range(len(values)), key=lambda i: -abs(values[i]))[:6]
        largest = [f"{geometry['names'][i]} {values[i] * 1e6:+.1f} +- {sigma[i] * 1e6:.1f} um" for i in order]
        print(f"learned geometry against the description (largest of {len(values)}): " + "; ".join(largest))
        print("(the rows below compare with the description's geometry: a schema of the real machine differs)")
    print("in workspace       " + inside.row(scale))
    print(f"outside (+{args.band:.0%})    " + outside.row(scale))
    if args.truth:
        from pkpmp.robot.loader import load_robot

        truth = load_robot(args.truth)
        if truth.n_act != robot.n_act or truth.n_pose != robot.n_pose:
            raise ConfigError(f"--truth {args.truth} has {truth.n_act} actuators and {truth.n_pose} task coordinates; "
                              f"{robot.name} has {robot.n_act} and {robot.n_pose}")  # fmt: skip
        print("against the truth  " + evaluate_schema(truth, model, n=args.poses, seed=args.seed).row(scale)
              + f"  ({args.truth})")  # fmt: skip
    if robot.name == "sps6_prototype":  # the paper's out-of-distribution targets
        from pkpmp.paper import outside_errors

        ood = outside_errors(robot, model)
        print(f"Table II 3-7       RMSE {ood.rmse * scale:.4f}  max {ood.max * scale:.4f}  J_inv rel "
              f"{ood.J_rel_error:.2e}  (the paper's five targets outside the workspace)")  # fmt: skip
    return 0


def _cmd_move(args: argparse.Namespace) -> int:
    from pathlib import Path

    import numpy as np
    import torch

    from pkpmp.bus import StreamInterrupted
    from pkpmp.errors import LimitError
    from pkpmp.kinematics.casadi_fk import solve_fk
    from pkpmp.kinematics.geometric import geometric_schema
    from pkpmp.kinematics.limits import check_stroke, workspace_violations
    from pkpmp.outputs import plan_outputs
    from pkpmp.pmp import PMPConfig, compute_metrics, fk_cross_check, run_pmp, write_csv, write_npz
    from pkpmp.pmp.plots import plot_motion

    if not args.bus and (args.plant != "none" or args.payload is not None or args.obstacle):
        from pkpmp.errors import ConfigError

        raise ConfigError("--plant, --payload and --obstacle are the fake drives' machine: add --bus")
    _check_plant_options(args)
    csv_path, npz_path, png_path = plan_outputs(
        args.out, ("trajectory.csv", "trajectory.npz", "motion.png"), force=args.force
    )
    cfg = PMPConfig(
        K=args.K, D=args.D, B_Q=args.B_Q, dt=args.dt, duration=args.duration, tau=args.tau, mapping=args.mapping
    )
    robot = _load(args)
    analytic = geometric_schema(robot)
    if args.target_pose is not None:
        T = np.array(args.target_pose, dtype=float)
        if len(T) != robot.n_pose:
            raise LimitError(
                f"--target-pose needs {robot.n_pose} values {list(robot.pose_names)} "
                f"(m, and degrees for angles), got {len(T)}"
            )
        T[robot.angular_coordinates] = np.radians(T[robot.angular_coordinates])
        outside = workspace_violations(robot, T)
        q_t = analytic.q_a(torch.as_tensor(T)).numpy()
        try:
            check_stroke(robot, q_t)
        except LimitError as e:
            raise LimitError(f"target pose is unreachable: {e}") from e
        for v in outside:
            print(f"warning: target outside the training workspace: {v.describe()}")
    else:
        q_t = np.array(args.target_lengths, dtype=float)
        if len(q_t) != robot.n_act:
            raise LimitError(f"--target-lengths needs {robot.n_act} actuator values, got {len(q_t)}")
        check_stroke(robot, q_t)
        fk = solve_fk(robot, q_t)
        if not fk.ok:
            raise LimitError(f"target actuator coordinates have no working-mode assembly ({fk.status})")
    from pkpmp.schemas import load_body_schema

    schema = load_body_schema(robot, args.schema)
    if args.backend == "c" and (not args.no_limits or args.target_pose is None):
        from pkpmp.errors import ConfigError

        raise ConfigError("--backend c runs without the robot's limits (pkpmp export c does not carry them yet): "
                          "use --no-limits --target-pose ...")  # fmt: skip
    safety = None
    if args.no_limits:
        print("limits: off (--no-limits): passive joints, collisions, singularities and drive limits are not checked")
    else:
        from pkpmp.kinematics.safety import safety_model

        safety = safety_model(robot)
        if args.target_pose is not None:
            beyond = safety.first_violation(torch.as_tensor(T)[None, None])[0]
            if beyond is not None:
                print(
                    f"limits: the target is beyond a limit ({beyond.constraint.describe(beyond.margin)}); the motion "
                    "stops at the nearest safe pose (status limited)"
                )
    home = torch.as_tensor(robot.home_pose)
    if args.backend == "c":  # the same motion by the C export of this robot and these settings
        import tempfile

        from pkpmp.codegen import export_c, load_export
        from pkpmp.codegen.compiled import run_pmp_c

        with tempfile.TemporaryDirectory() as tmp:
            export_c(robot, cfg, tmp, schema=None if args.schema == "analytic" else schema, without_limits=True)
            res = run_pmp_c(load_export(tmp, robot), T)
        print(f"backend c: the loop ran as C generated for {robot.name} (pkpmp export c), {res.step_time * 1e6:.2f} us "
              "per step")  # fmt: skip
    elif args.target_pose is not None:  # the target pose itself: a target inside every limit is reached
        res = run_pmp(schema, pose0=home, cfg=cfg, target_pose=torch.as_tensor(T), safety=safety)
    else:
        res = run_pmp(schema, torch.as_tensor(q_t), home, cfg, safety=safety)
    m = compute_metrics(res, analytic, schema=None if args.schema == "analytic" else schema, tracking_window=args.tau)
    x = fk_cross_check(robot, res)
    write_csv(res, robot, csv_path, force=args.force)
    write_npz(res, robot, npz_path, force=args.force)
    plot_motion(res, robot, png_path, force=args.force)
    s, u = (1e3, "mm") if robot.actuator_kind == "prismatic" else (1e3, "mrad")
    print(f"schema {args.schema}, K {args.K:g}, dt {args.dt:g} s, status {res.status[0]}")
    print(f"final    MAE {m.final_mae[0] * s:.3e} RMSE {m.final_rmse[0] * s:.3e} MAD {m.final_mad[0] * s:.3e} {u}")
    print(
        f"tracking MAE {m.tracking_mae[0] * s:.4f} RMSE {m.tracking_rmse[0] * s:.4f} {u}; settling "
        f"{m.settling_time[0]:.3f} s (band 0.02 {u})"
    )
    print(f"CasADi FK of the target: |dp| {x.position_disagreement[0] * 1e3:.2e} mm, same mode {x.same_mode[0]}")
    print(
        f"J_inv conditioning along the path (sigma_min/sigma_max, 0 = singular): worst "
        f"{res.conditioning[:, 0].min():.4f}; per step {res.step_time * 1e6:.0f} us"
    )
    if safety is not None:
        with torch.no_grad():
            margins = safety.margins(res.pose[:, 0].double()).numpy()
        c, margin = safety.worst(margins.min(0))
        print(f"limits: {len(safety.constraints)} constraints held at every step; nearest: {c.describe(margin)}")
    if args.bus:
        from pkpmp.bus import stream_result

        stopped = False
        if res.status[0] != "ok":
            print("bus: not streamed: the run did not reach its target")
        else:
            try:
                # From where the (fake) drives are, parked at home, to the run's start with a checked approach.
                plant = _plant(args, robot)
                log = stream_result(robot, res, approach=True, drives_at=robot.home_q_a, plant=plant,
                                    **_bus_options(args))  # fmt: skip
            except StreamInterrupted as e:
                print(e.log.summary())
                raise
            print(log.summary())
            stopped = log.stopped_at is not None
            if log.plant_pose is not None:
                _print_plant(robot, plant, log.plant_pose, res.pose[-1, 0].double().numpy(),
                             None if stopped else res.q_a[-1, 0].double().numpy())  # fmt: skip
    print(f"wrote {Path(args.out)}/trajectory.csv, trajectory.npz, motion.png")
    return 0 if res.status[0] == "ok" and not (args.bus and stopped) else 1


def _check_plant_options(args: argparse.Namespace) -> None:
    """``--payload`` and ``--obstacle`` need ``--plant mujoco``, which needs the fake drives (before anything runs)."""
    from pkpmp.errors import ConfigError

    physical = [f"--{k}" for k in ("payload", "obstacle") if getattr(args, k, None) is not None]
    if args.plant != "mujoco" and physical:
        raise ConfigError(f"{' and '.join(physical)}: physical faults of the MuJoCo plant; add --plant mujoco")
    if args.plant == "mujoco" and args.interface != "virtual":
        raise ConfigError(f"--plant mujoco drives the fake drives (interface 'virtual'); on {args.interface!r} the "
                          "real machine answers")  # fmt: skip


def _plant(args: argparse.Namespace, robot: Robot) -> Any:
    """``--plant mujoco``: the MuJoCo plant behind the fake drives (gravity on, ``--payload``, ``--obstacle``), or
    ``None``."""
    _check_plant_options(args)
    if args.plant != "mujoco":
        return None
    from pkpmp.sim.plant import MujocoPlant

    obstacles = tuple((tuple(o[:3]), tuple(o[3:])) for o in args.obstacle or ())
    plant = MujocoPlant(robot, obstacles=obstacles, payload=args.payload or 0.0)
    for note in plant.export.notes:
        if "payload" in note:
            print(f"plant: {note}")
    for k, (centre, half) in enumerate(obstacles):
        print(f"plant: obstacle {k + 1}, a box at {' '.join(f'{v * 1e3:g}' for v in centre)} mm, half sizes "
              f"{' '.join(f'{v * 1e3:g}' for v in half)} mm (the tool touches it)")  # fmt: skip
    return plant


def _print_plant(robot: Robot, plant: Any, measured: Any, target: Any, q_a: Any | None) -> None:
    """The plant's tracker at the end beside the target, how much of the difference is gravity's sag (the same
    actuator coordinates settled with gravity off; a payload's and a contact's included), and the tool's wrench."""
    import numpy as np

    from pkpmp.sim import MujocoSolver

    names = robot.pose_names
    fmt = lambda v: " ".join(f"{n} {x * (1e3 if n in 'xyz' else 57.29577951308232):+.4f}" for n, x in zip(names, v))  # noqa: E731
    print(f"plant: tracker at the end  {fmt(measured)}  (mm, deg)")
    print(f"plant: target              {fmt(target)}")
    print(f"plant: difference          {fmt(np.asarray(measured) - target)}")
    if q_a is None:
        print("plant: the stream stopped before the end: the machine is where the quick stop left it")
    else:
        weightless = MujocoSolver(robot).solve(q_a).pose
        print(f"plant: of which gravity    {fmt(np.asarray(measured) - weightless)}  (the same q_a settled "
              "weightless; a payload's and a contact's included)")  # fmt: skip
    _print_tool_wrench(plant)


def _print_tool_wrench(plant: Any) -> None:
    w = -plant.wrench()  # what the world (weight, payload, contact) exerts on the tool, tool frame
    print(f"plant: tool sensor         force {' '.join(f'{v:+.3f}' for v in w[:3])} N, torque "
          f"{' '.join(f'{v:+.4f}' for v in w[3:])} N m (what the world exerts on the tool, tool frame)")  # fmt: skip


def _bus_options(args: argparse.Namespace) -> dict:
    """The bus arguments of ``stream`` and ``move --bus``: interface, channel, clock, EDS files, node ids."""
    from pkpmp.errors import ConfigError

    node_ids = None
    if args.node_ids:
        try:
            node_ids = [int(t) for t in args.node_ids.split(",")]
        except ValueError:
            raise ConfigError(
                f"--node-ids takes integers separated by commas (e.g. 1,2,3,4,5,6), got {args.node_ids!r}"
            ) from None
    eds = None if not args.eds else args.eds[0] if len(args.eds) == 1 else list(args.eds)
    return {
        "interface": args.interface,
        "channel": args.channel,
        "clock": args.clock,
        "eds": eds,
        "node_ids": node_ids,
        "bitrate": args.bitrate,
    }


def _add_bus_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--interface", default="virtual", help="python-can interface (default virtual; e.g. socketcan)")
    p.add_argument("--channel", default="pkpmp", help="python-can channel (default pkpmp; e.g. can0)")
    p.add_argument("--clock", choices=["lockstep", "wall"], default="lockstep", help="lockstep (fake drives) or wall")
    p.add_argument("--eds", action="append", default=[], metavar="FILE",
                   help="the drives' EDS: once for all, or once per node in actuator order (default: pkpmp's "
                        "generic CiA 402 servo)")  # fmt: skip
    p.add_argument(
        "--node-ids", metavar="IDS", help="node id of each actuator's drive, e.g. 1,2,3,4,5,6 (default 1..n)"
    )
    p.add_argument("--bitrate", type=float, default=1e6, metavar="BIT/S",
                   help="the bus bit rate for the bus-load check (default 1000000; SocketCAN's is set with "
                        "ip link)")  # fmt: skip
    p.add_argument("--plant", choices=["none", "mujoco"], default="none",
                   help="mujoco: the fake drives move the robot exported to MuJoCo (gravity on; positions and the "
                        "tracker from the simulation; needs pip install 'pkpmp[sim]')")  # fmt: skip
    p.add_argument("--payload", type=float, metavar="KG", help="--plant mujoco: a mass the tool carries [kg]")
    p.add_argument("--obstacle", type=float, nargs=6, action="append", metavar=("CX", "CY", "CZ", "HX", "HY", "HZ"),
                   help="--plant mujoco: a box the tool touches, centre and half sizes [m] in the base frame "
                        "(repeatable)")  # fmt: skip


def _cmd_stream(args: argparse.Namespace) -> int:
    import numpy as np

    from pkpmp.bus import Fault, StreamInterrupted, stream_trajectory
    from pkpmp.errors import LimitError
    from pkpmp.outputs import check_writable
    from pkpmp.pmp.export import read_trajectory

    if args.log:
        check_writable([args.log], force=args.force)  # before anything moves
    _check_plant_options(args)
    robot = _load(args)
    traj = read_trajectory(robot, args.trajectory, sample=args.sample)
    faults = [Fault.parse(f, period=traj.dt) for f in args.fault]
    bus = _bus_options(args)
    for f in faults:
        f.check_nodes(bus["node_ids"] or robot.n_act)

    def write_log(log: StreamLog) -> None:
        if args.log:
            log.write_candump(args.log, force=args.force)
            print(f"frames written to {args.log} (candump format; decode with pkpmp/bus/pkpmp.dbc)")

    from pkpmp.bus import validate_trajectory
    from pkpmp.kinematics.safety import path_violation

    validate_trajectory(robot, traj.q_a, traj.dt, np.inf)  # finite, in stroke (the speed: the streamer's limit)
    if (why := path_violation(robot, traj.q_a, traj.dt)) is not None:
        raise LimitError(f"trajectory refused before the first set-point: {why} (pkpmp check lists the limits)")
    hz = 1.0 / traj.dt
    print(
        f"streaming {len(traj.q_a)} steps x {robot.n_act} axes at {hz:.4g} Hz ({args.clock} clock; "
        "Ctrl-C stops the drives)",
        flush=True,
    )
    try:
        log = stream_trajectory(
            robot,
            traj.q_a,
            traj.dt,
            faults=faults,
            recover=args.recover,
            check_limits=False,  # checked above, before the first line
            approach=args.approach,
            drives_at=robot.home_q_a,  # the fake drives: a machine parked at home
            plant=(plant := _plant(args, robot)),
            **bus,
        )
    except StreamInterrupted as e:
        print(e.log.summary())
        write_log(e.log)
        raise
    print(log.summary())
    if log.plant_pose is not None:
        names = robot.pose_names
        print("plant: tracker at the end  " + " ".join(f"{n} {x:.6f}" for n, x in zip(names, log.plant_pose)))
        _print_tool_wrench(plant)
    write_log(log)
    return 0 if log.stopped_at is None else 1


def _cmd_demo(args: argparse.Namespace) -> int:
    from pkpmp.demo import run_demo

    robot = _load(args) if _has_load_options(args) else args.robot
    run_demo(robot, out=args.out, seed=args.seed, device=args.device, retrain=args.retrain, force=args.force,
             plant=args.plant)  # fmt: skip
    return 0


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from pathlib import Path

    from pkpmp import paper
    from pkpmp.outputs import plan_outputs
    from pkpmp.pmp.plots import plot_tracking
    from pkpmp.robot.loader import load_robot
    from pkpmp.sweep import run_study
    from pkpmp.sweep.reproduce import paper_rows, paper_study, paper_tracking

    panels = plan_outputs(args.out, [f"fig5_K{int(K)}.png" for K in paper.TABLE1_K], force=args.force)
    robot = load_robot("sps6_prototype")
    print("limits: off (the paper's settings: its runs know no passive-joint, collision or drive limits)")
    checkpoints = {"ANN": args.ann, "PINN": args.pinn}
    from pkpmp.schemas import load_body_schema

    for ckpt in filter(None, checkpoints.values()):  # a file that is no checkpoint of this robot: refused here
        load_body_schema(robot, ckpt)
    study = paper_study(args.table, args.recipe, args.seed, checkpoints, args.analytic_only)
    if not args.analytic_only:  # trained here, once, into pkpmp's cache, where every cell then finds them
        from pkpmp.learn.cache import cached_schema
        from pkpmp.learn.train import RECIPES

        recipe = RECIPES[args.recipe].with_overrides(within_limits=False)  # the paper's box, beyond the limits
        for name, ckpt in checkpoints.items():
            if not ckpt:
                _, path, trained = cached_schema(robot, name.lower(), recipe, seed=args.seed)
                print(f"{name} schema {'trained' if trained else 'from cache'}: {path}")
    result = run_study(study, args.out, engine=args.engine, workers=args.workers, address=args.address,
                       force=args.force)  # fmt: skip
    rows = paper_rows(result)
    if args.table == "table1":
        print(paper.format_table1(rows))
        tracking = paper_tracking(result, args.out)
        for K, panel in zip(paper.TABLE1_K, panels):
            settle = {r.schema: float(r.metrics.settling_time[0]) for r in rows if r.K == K}
            if tracking.get(K):
                plot_tracking(tracking[K], robot, panel, settling=settle, title=f"K = {K:g}", force=args.force)
        print(f"wrote Fig. 5 panels to {Path(args.out)}/fig5_K*.png")
    else:
        print(paper.format_table2(rows))
    print(f"study: {result.summary()} ({args.engine}, {result.seconds:.1f} s)")
    return 0


def _cmd_sweep(args: argparse.Namespace) -> int:
    from pkpmp.sweep import load_study, run_study, shipped_studies

    if args.list:
        for name, path in shipped_studies().items():
            study = load_study(path)
            about = " ".join(study.description.split())
            print(f"{name:18s} {study.task:9s} {len(study.cells):3d} cells  {about[:110]}")
        return 0
    if not args.study or not args.out:
        raise ConfigError("pkpmp sweep STUDY --out DIR (STUDY: a .yaml file or a shipped study: pkpmp sweep --list)")
    study = load_study(args.study)
    print(f"study {study.name}: {study.task}, {len(study.cells)} cells over {', '.join(study.axes) or 'no axes'} "
          f"(batches of {study.batch}), engine {args.engine}")  # fmt: skip
    result = run_study(study, args.out, engine=args.engine, workers=args.workers, address=args.address,
                       force=args.force, progress=print)  # fmt: skip
    for r in result.records:
        if r["status"] != "ok":
            print(f"failed cell {r['key'][:16]}: {r['error']}")
    print(f"{result.summary()} ({result.seconds:.1f} s)")
    return 1 if result.failed else 0


_FORCE_HELP = "replace existing files even if pkpmp did not write them (default: refuse)"


def _load(args: argparse.Namespace) -> Robot:
    from pkpmp.robot.loader import load_robot

    return load_robot(args.robot, **_load_kwargs(args))


def _load_kwargs(args: argparse.Namespace) -> dict[str, Any]:
    """The description options of :func:`_robot_arguments`, as :func:`pkpmp.robot.loader.load_robot` takes them."""
    return {"closures": args.closures, "task": args.task, "strokes": args.stroke, "home": args.home,
            "hold": args.hold, "workspace": args.workspace, "closure_tolerance": args.closure_tolerance}  # fmt: skip


def _has_load_options(args: argparse.Namespace) -> bool:
    return any(v is not None for v in _load_kwargs(args).values())


def _robot_arguments(p: argparse.ArgumentParser, positional: bool = True) -> None:
    """ROBOT and the options that say what a description does not, or change what it says
    (docs/robot-format.md); every command that loads a robot takes them."""
    if positional:
        p.add_argument("robot", help="a .urdf (with a pkpmp block, or with a closure YAML) or MJCF .xml file, or a "
                       "bundled robot name (e.g. stewart_sim)")  # fmt: skip
    p.add_argument("--closures", metavar="YAML", help="closure file of a URDF without a pkpmp block (default: "
                   "STEM.yaml or robot.yaml beside it)")  # fmt: skip
    p.add_argument("--task", action="append", metavar="FRAME[:COORDS]", help="an output frame and its task "
                   "coordinates, e.g. foot:x,y,z,roll,pitch; repeatable (a stacked task of several outputs); "
                   "FRAME alone infers the coordinates (imported descriptions); default: the description's, or "
                   "inferred")  # fmt: skip
    p.add_argument("--stroke", action="append", metavar="JOINT=MIN:MAX", help="an actuator's stroke [m or rad], "
                   "repeatable (default: the description's limits, else +-0.25 rad / +-20 mm about the assembled "
                   "value)")  # fmt: skip
    p.add_argument("--home", action="append", metavar="JOINT=VALUE", help="a joint's value in the configuration "
                   "assembly starts from [m or rad; a spherical joint J=ROLL,PITCH,YAW], repeatable: the branch the "
                   "mechanism is assembled on (default: the block's <home>, an MJCF keyframe, qpos0)")  # fmt: skip
    p.add_argument("--hold", action="append", metavar="JOINT=VALUE", help="hold a joint at a value [m or rad] "
                   "instead of driving or inferring it, repeatable")  # fmt: skip
    p.add_argument("--workspace", action="append", metavar="COORD=MIN:MAX", help="a task coordinate's workspace "
                   "range [m; deg for angles, as --target-pose], repeatable (default: the description's, else "
                   "sized from the strokes)")  # fmt: skip
    p.add_argument("--closure-tolerance", metavar="M[:RAD]", help="largest closure gap at the start configuration "
                   "that is made exact by moving the closure frame (a drawing rounded by CAD), e.g. 1e-4:1e-3 "
                   "(default 1e-4 m, 1e-3 rad; 0 closes nothing)")  # fmt: skip


def _cmd_calibrate(args: argparse.Namespace) -> int:
    from pathlib import Path

    import numpy as np

    from pkpmp.outputs import atomic_write, check_writable

    if args.items[0] == "plan":
        if len(args.items) != 2:
            raise ConfigError("pkpmp calibrate plan ROBOT [--n N]: give one robot")
        from pkpmp.calibration.plan import plan_poses

        args.robot = args.items[1]
        robot = _load(args)
        out = Path(args.out or "calibration_poses.csv")
        check_writable([out], force=args.force)
        plan = plan_poses(robot, n=args.n, candidates=args.candidates, seed=args.seed)
        with atomic_write(out, force=args.force) as f:
            f.write(f"# {args.n} measurement poses planned by pkpmp (D-optimal) for {robot.name}; units m, rad\n")
            f.write(",".join(robot.pose_names) + "\n")
            np.savetxt(f, plan.poses, delimiter=",", fmt="%.12g")
        print(f"planned {len(plan.poses)} poses for {plan.n_parameters} identifiable parameters: O1 {plan.o1:.4g}, "
              f"condition {plan.condition:.4g} (random poses of the same count: O1 {plan.random_o1:.4g}, condition "
              f"{plan.random_condition:.4g})\nwrote {out}")  # fmt: skip
        return 0
    if len(args.items) != 2:
        raise ConfigError("pkpmp calibrate ROBOT DATA --out FILE, or pkpmp calibrate plan ROBOT")
    from pkpmp.calibration import identify
    from pkpmp.learn import load_measured

    if not args.out:
        raise ConfigError("pkpmp calibrate ROBOT DATA needs --out FILE (the calibrated .urdf)")
    args.robot = args.items[0]
    out = Path(args.out)
    report_path = out.with_name(out.stem + "_report.txt")
    check_writable([out, report_path], force=args.force)
    robot = _load(args)
    data = load_measured(robot, args.items[1])
    cal = identify(robot, data.pose.numpy(), data.q_a.numpy(), robust=args.robust, holdout=args.holdout,
                   seed=args.seed)  # fmt: skip
    text = cal.calibrated_urdf()
    from pkpmp.robot.loader import parse_robot

    calibrated = parse_robot(text, source=str(out))  # it loads, before anything is written
    print(cal.report())
    residual_path = out.with_name(out.stem + "_residual.npz")
    hybrid = None
    if args.residual_net:
        from pkpmp.calibration.residual import fit_residual

        check_writable([residual_path], force=args.force)
        held = np.random.default_rng(args.seed).permutation(len(data))[: max(1, len(data) // 5)]
        fit = fit_residual(calibrated, data.pose.numpy(), data.q_a.numpy(), held, calibration=cal)
        if fit.kept and fit.schema is not None:
            hybrid = fit.schema
            text = hybrid.robot.urdf_xml  # the geometry refitted with the residual model
            print(
                f"residual model kept: held-out residual {fit.heldout_geometric * 1e6:.2f} -> "
                f"{fit.heldout_hybrid * 1e6:.2f} um ({fit.harmonics} harmonics + static force per actuator)"
            )
        else:
            print(f"residual model not kept: it does not lower the held-out residual "
                  f"({fit.heldout_geometric * 1e6:.2f} um): the error is geometric")  # fmt: skip
    with atomic_write(out, force=args.force) as f:
        f.write(text)
    with atomic_write(report_path, force=args.force) as f:
        f.write(cal.report() + "\n")
    print(f"wrote {out} and {report_path} (what changed, by how much, +- 1 sigma)")
    if hybrid is not None:
        from pkpmp.calibration.residual import save_residual

        save_residual(hybrid, residual_path, force=args.force)
        print(f"wrote {residual_path} (use it as a schema: pkpmp move {out} --schema {residual_path} ...)")
    return 0


def _cmd_workspace(args: argparse.Namespace) -> int:
    from pathlib import Path

    from pkpmp.outputs import plan_outputs
    from pkpmp.validation import integer, number
    from pkpmp.workspace import analyse_workspace, write_workspace

    png, npz = plan_outputs(args.out, ("workspace.png", "workspace.npz"), force=args.force)
    samples = None if args.samples is None else integer("--samples", args.samples, lo=1, hi=10_000_000)
    grid = None if args.grid is None else integer("--grid", args.grid, lo=2, hi=401)
    robot = _load(args)
    widen = number("--widen", args.widen, lo=0.0, hi=100.0)
    analysis = analyse_workspace(robot, samples=samples, grid=grid, widen=widen, seed=args.seed)
    for line in analysis.lines():
        print(line)
    write_workspace(analysis, png, npz, force=args.force)
    print(f"wrote {Path(args.out)}/workspace.png, workspace.npz")
    return 0


def _cmd_view(args: argparse.Namespace) -> int:
    import time

    from pkpmp.viewer import viewer_page
    from pkpmp.viewer.page import serve, write_page

    if args.html:
        from pkpmp.outputs import check_writable

        check_writable([args.html], force=args.force)
    robot = _load(args)
    html, what = viewer_page(robot, args.trajectory, sample=args.sample)
    if args.html:
        print(f"wrote {write_page(args.html, html, force=args.force)}: {what} (self-contained, opens offline)")
        return 0
    server, url, notes = serve(html, port=args.port)
    for note in notes:
        print(f"pkpmp: {note}")
    print(f"viewer of {what}\nopen {url} (served on this machine only; Ctrl-C stops it)", flush=True)
    try:
        while True:
            time.sleep(3600)
    finally:
        server.shutdown()


def _cmd_import(args: argparse.Namespace) -> int:
    from pkpmp.importer import import_description

    path, gap = import_description(args.source, args.out, force=args.force, **_load_kwargs(args))
    print(f"wrote {path}: loads as the same robot as {args.source} (q_a and J_inv agree to {gap:.1e} at 20 seeded "
          "poses); the inferred values are in its <pkpmp> block, commented")  # fmt: skip
    return 0


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="pkpmp", description="Physics-informed Passive Motion Paradigm for parallel robots."
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    d = sub.add_parser(
        "demo",
        help="the whole pipeline on the built-in robot: kinematics, PINN, PMP, FK, bus",
        description="Load the robot through Pinocchio and cross-check it; train a PINN (demo recipe, "
        "cached in the user cache folder, keyed by geometry and recipe) or reuse it; run PMP to four "
        "targets in the workspace and one outside with the PINN and the analytic schema; cross-check "
        "each final pose with CasADi FK; stream the PINN trajectories to the fake CiA 402 bus; print "
        "a table and write trajectories, plots and report.md to --out.",
    )
    d.add_argument("--robot", default="stewart_sim", help="robot file or bundled name (default stewart_sim)")
    _robot_arguments(d, positional=False)
    d.add_argument("--out", default="pkpmp_demo", help="output folder (default ./pkpmp_demo)")
    d.add_argument("--seed", type=int, default=0, help="seed of the targets and the training (default 0)")
    d.add_argument("--device", default="cpu", help="torch device for training and PMP (default cpu)")
    d.add_argument("--retrain", action="store_true", help="train a new PINN even if one is cached")
    d.add_argument("--plant", choices=["none", "mujoco"], default="none",
                   help="mujoco: the fake drives move the robot exported to MuJoCo (gravity on); the table adds "
                        "the simulated tracker's distance from each final pose")  # fmt: skip
    d.add_argument("--force", action="store_true", help=_FORCE_HELP)
    d.set_defaults(func=_cmd_demo)

    c = sub.add_parser(
        "check",
        help="load a robot and cross-check its kinematics",
        description="Load a robot (URDF + pkpmp block, URDF + closure YAML, MJCF, or a bundled name), print it "
        "with every inferred value and its source, "
        "and compare closed form, Pinocchio (frames, constraints), central "
        "differences and CasADi FK over seeded workspace poses.",
    )
    _robot_arguments(c)
    c.add_argument("--poses", type=int, default=200, help="sampled workspace poses (default 200)")
    c.add_argument("--seed", type=int, default=0, help="sampling seed (default 0)")
    c.add_argument(
        "--plant",
        choices=["none", "mujoco"],
        default="none",
        help="mujoco: also solve with the robot exported to MuJoCo (gravity off, the servos holding q_a) at up to 20 "
        "of the poses, against pkpmp's forward kinematics (needs mujoco: pip install 'pkpmp[sim]')",
    )
    c.set_defaults(func=_cmd_check)

    ex = sub.add_parser(
        "export",
        help="write a robot for another tool: export mjcf ROBOT --out robot.xml",
        description="Write a robot pkpmp loads in another tool's format. mjcf: a MuJoCo model drawn at the "
        "assembled home (bodies, hinge/slide/ball joints with ref at home, closures as equality constraints between "
        "sites, inertias or stated defaults, joint ranges, one position servo per actuator whose ctrl is q_a, a tool "
        "body with force/torque sensors at the output, implicitfast integrator); docs/physics.md.",
    )
    exs = ex.add_subparsers(dest="format", required=True, metavar="FORMAT")
    mj = exs.add_parser("mjcf", help="a MuJoCo model (MJCF)")
    _robot_arguments(mj)
    mj.add_argument("--out", required=True, help="the MJCF file to write")
    mj.add_argument("--no-gravity", action="store_true", help="gravity off in the model's options")
    mj.add_argument("--force", action="store_true", help=_FORCE_HELP)
    mj.set_defaults(func=_cmd_export)
    cx = exs.add_parser("c", help="the kinematics and the PMP loop as dependency-free C (docs/codegen.md)")
    _robot_arguments(cx)
    _pmp_gain_arguments(cx)
    cx.add_argument("--schema", default="analytic", help="'analytic' (the closed form) or a checkpoint of an ann "
                    "or pinn schema (its layers and weights, computed in float64)")  # fmt: skip
    cx.add_argument(
        "--mapping",
        choices=["admittance", "transpose", "dls"],
        default="admittance",
        help="the map from actuator force to pose rate (default: the admittance, metric updated)",
    )
    cx.add_argument("--newton-iterations", type=int, default=3, metavar="N",  # codegen.export.NEWTON_ITERATIONS
                    help="a mechanism without a closed form: Newton iterations on its closure equations per step, "
                    "from the last solution (default 3)")  # fmt: skip
    cx.add_argument("--blas", choices=["blasfeo"], help="a learned schema's matrix products by this BLAS (CasADi's "
                    "libblasfeo, linked by the Makefile) instead of CasADi's own loops")  # fmt: skip
    cx.add_argument("--no-limits", action="store_true", help="export the loop without the robot's limits and their "
                    "fields, which the export does not carry (a robot with limits is refused without it)")  # fmt: skip
    cx.add_argument("--out", required=True, help="the folder to write (C sources, header, example, Makefile)")
    cx.add_argument("--build", action="store_true", help="also compile the example and libpkpmp.so there")
    cx.add_argument("--force", action="store_true", help=_FORCE_HELP)
    cx.set_defaults(func=_cmd_export_c)

    t = sub.add_parser(
        "train",
        help="train a learned body schema (ANN, PINN, leg-wise)",
        description="Train a learned schema self-supervised from the description, or on measured "
        "(pose, actuator) pairs (--data, CSV or NPZ: see pkpmp.learn.data), and save a checkpoint "
        "with its training curve (CSV, PNG) next to it.",
    )
    _robot_arguments(t)
    t.add_argument("--model", choices=["ann", "pinn", "legwise", "ann-paper", "pinn-paper"], default="pinn",
                   help="ann, pinn (normalised inputs), legwise; ann-paper, pinn-paper: the paper's networks as it "
                   "describes them (raw inputs in mm and degrees, loss in mm)")  # fmt: skip
    t.add_argument("--recipe", choices=["paper", "default", "demo", "quick"], default="default")
    t.add_argument("--data", help="measured pairs (.csv or .npz) instead of self-supervised labels")
    t.add_argument("--learn-geometry", action="store_true",
                   help="with --model pinn: learn the legs' anchors, pivots and zeros first, then a residual "
                        "network for what geometry leaves (length legs: Stewart / SPS platforms), from --data's "
                        "measured pairs (--epochs: the residual's most epochs, default 1000) or, without --data, "
                        "the description's labels (the recipe's poses and epochs)")  # fmt: skip
    t.add_argument(
        "--description",
        metavar="URDF",
        help="with --learn-geometry: also write the learned geometry as a calibrated description",
    )
    t.add_argument("--epochs", type=int, help="override the recipe's epochs")
    t.add_argument("--samples", type=int, help="override the recipe's number of poses")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--out", required=True, help="checkpoint path (.pt); the curve goes beside it (STEM_curve.csv/png)")
    t.add_argument("--force", action="store_true", help=_FORCE_HELP)
    t.set_defaults(func=_cmd_train)

    e = sub.add_parser(
        "evaluate",
        help="errors of a trained schema against the analytic one",
        description="RMSE, MAE, max error of q_a and median relative Frobenius error of J_inv, "
        "inside the training workspace and on a band outside it.",
    )
    _robot_arguments(e)
    e.add_argument("checkpoint")
    e.add_argument("--poses", type=int, default=20000)
    e.add_argument("--band", type=float, default=0.2, help="outside band as a fraction of the half-range (0.2)")
    e.add_argument("--seed", type=int, default=1)
    e.add_argument("--truth", metavar="ROBOT", help="a description of the real machine (a simulated truth, a "
                   "trusted calibration): the schema's errors against its geometry too")  # fmt: skip
    e.set_defaults(func=_cmd_evaluate)

    m = sub.add_parser(
        "move",
        help="generate a PMP motion to a target and report its metrics",
        description="Run PMP from the home pose to a target pose or target actuator coordinates, "
        "print the metrics table, cross-check the final pose with CasADi FK, and write the "
        "trajectory (CSV, NPZ) and a plot.",
    )
    _robot_arguments(m)
    g = m.add_mutually_exclusive_group(required=True)
    g.add_argument(
        "--target-pose",
        nargs="+",
        type=float,
        metavar="V",
        help="the task coordinates in order (pkpmp check ROBOT lists them): x y z [m], roll pitch yaw [deg]",
    )
    g.add_argument("--target-lengths", nargs="+", type=float, metavar="Q", help="actuator coordinates [m or rad]")
    m.add_argument("--schema", default="analytic", help="'analytic' or a checkpoint path")
    _pmp_gain_arguments(m)
    m.add_argument("--backend", choices=["python", "c"], default="python", help="c: the loop runs as C generated "
                   "for this robot and these settings (pkpmp export c), compiled and called here; --schema "
                   "analytic or an ann/pinn/legwise checkpoint, --no-limits, --target-pose")  # fmt: skip
    m.add_argument("--mapping", choices=["admittance", "transpose", "dls"], default="admittance")
    m.add_argument("--bus", action="store_true", help="also stream the set-points to the fake-hardware bus")
    m.add_argument(
        "--no-limits",
        action="store_true",
        help="ignore the robot's passive-joint, collision, singularity and drive limits (as the paper does); "
        "default: every step respects them and a target beyond one ends 'limited'",
    )
    _add_bus_options(m)
    m.add_argument("--out", default="pkpmp_move", help="output folder (default ./pkpmp_move)")
    m.add_argument("--force", action="store_true", help=_FORCE_HELP)
    m.set_defaults(func=_cmd_move)

    st = sub.add_parser(
        "stream",
        help="stream a trajectory to the (fake) drive bus and print the log summary",
        description="Send a trajectory's actuator set-points (NPZ or CSV from pkpmp move) to CiA 402 drives "
        "over CANopen (python-canopen master: NMT start-up, SDO configuration of cyclic synchronous position, "
        "synchronous PDOs). On the virtual interface fake drives answer; real drives: --interface socketcan "
        "--channel can0 --eds VENDOR.eds --node-ids 1,2,3,4,5,6. --fault injects faults on the fake drives "
        "(kind:node:frame[:count], kinds: drop_setpoint, drop_reply, delay_reply, drive_fault, heartbeat_loss, "
        "frozen_feedback, sdo_abort, reboot, never_boots, bus_off; frame = SYNC count since power-up, or a time "
        "such as 1.2s).",
    )
    _robot_arguments(st)
    st.add_argument("trajectory", help="trajectory.npz or trajectory.csv")
    st.add_argument("--sample", type=int, default=0, help="which sample of a batched trajectory (default 0)")
    _add_bus_options(st)
    st.add_argument(
        "--fault",
        action="append",
        default=[],
        metavar="KIND:NODE:FRAME[:COUNT]",
        help="e.g. drop_reply:2:100:3 (SYNC frames) or drive_fault:4:1.5s (seconds); repeatable",
    )
    st.add_argument("--recover", action="store_true", help="after a quick stop, reset and re-enable in place")
    st.add_argument(
        "--approach",
        action="store_true",
        help="if the drives are away from the first set-point, first move them there with a PMP motion checked "
        "against the robot's limits (without it such a trajectory is refused; the fake drives power up at the "
        "robot's home)",
    )
    st.add_argument("--log", help="write every frame to this candump log (also after a fault or Ctrl-C)")
    st.add_argument("--force", action="store_true", help=_FORCE_HELP)
    st.set_defaults(func=_cmd_stream)

    cal = sub.add_parser(
        "calibrate",
        help="identify a robot's geometry from measured poses, or plan where to measure",
        description="pkpmp calibrate ROBOT DATA --out calibrated.urdf: identify the geometry (encoder zeros, "
        "joint centres, closure points, axis tilts: the set the poses can identify) from measured (pose, actuator) "
        "pairs (CSV or NPZ, as for train --data) by Levenberg-Marquardt; print each parameter +- 1 sigma, the "
        "observability and the held-out residual; write the calibrated description. pkpmp calibrate plan ROBOT "
        "--n 60: propose measurement poses (D-optimal) and compare them with random ones.",
    )
    cal.add_argument("items", nargs="+", metavar="ROBOT DATA | plan ROBOT")
    _robot_arguments(cal, positional=False)
    cal.add_argument("--out", help="calibrated .urdf (calibrate) or poses .csv (plan, default calibration_poses.csv)")
    cal.add_argument("--robust", action="store_true", help="Huber loss: a few outliers do not pull the fit")
    cal.add_argument(
        "--residual-net",
        action="store_true",
        help="also fit a leg-wise residual model for what geometry cannot explain (kept only if it lowers the "
        "held-out error; written as OUT_residual.npz)",
    )
    cal.add_argument("--holdout", type=float, default=0.2, help="fraction of poses held out for validation (0.2)")
    cal.add_argument("--n", type=int, default=60, help="plan: number of poses (default 60)")
    cal.add_argument("--candidates", type=int, default=1500, help="plan: candidate poses sampled (default 1500)")
    cal.add_argument("--seed", type=int, default=0)
    cal.add_argument("--force", action="store_true", help=_FORCE_HELP)
    cal.set_defaults(func=_cmd_calibrate)

    ws = sub.add_parser(
        "workspace",
        help="map where the robot may safely go and which limit stops it elsewhere",
        description="Sample the task space beyond the workspace box and classify every pose by the robot's limits "
        "(strokes, passive joints, ball-joint cones, collisions, singularities, efforts); report the safe fraction, "
        "the safe volume at the home orientation, the safe roll-pitch area at the home position and the limiting "
        "constraints; write workspace.png (slices coloured by the limiting constraint) and workspace.npz.",
    )
    _robot_arguments(ws)
    ws.add_argument("--samples", type=int, help="random poses (default 20000 closed form, 500 Pinocchio path)")
    ws.add_argument("--grid", type=int, help="points per axis of the slices (default 31 / 9)")
    ws.add_argument("--seed", type=int, default=0, help="sampling seed (default 0)")
    ws.add_argument(
        "--widen", type=float, default=1.0, help="sample this fraction of the box's width beyond each side (default 1)"
    )
    ws.add_argument("--out", default="pkpmp_workspace", help="output folder (default ./pkpmp_workspace)")
    ws.add_argument("--force", action="store_true", help=_FORCE_HELP)
    ws.set_defaults(func=_cmd_workspace)

    vw = sub.add_parser(
        "view",
        help="show the assembled robot (and a trajectory) in 3-D in the browser",
        description="Serve, on 127.0.0.1, a 3-D page of the assembled mechanism (every link, joint and closure; "
        "base and output frames) and, with a trajectory (.npz or .csv from pkpmp move), its motion with play, "
        "pause and a time slider, the target, the reference and the path coloured by the conditioning of J_inv. "
        "--html FILE writes the same page as one self-contained file that opens offline.",
    )
    _robot_arguments(vw)
    vw.add_argument("trajectory", nargs="?", help="trajectory.npz or trajectory.csv (pkpmp move)")
    vw.add_argument("--sample", type=int, default=0, help="which sample of a batched trajectory (default 0)")
    vw.add_argument("--html", help="write the page to this file instead of serving it")
    vw.add_argument("--port", type=int, default=7010, help="first port to try (default 7010; a busy one is skipped)")
    vw.add_argument("--force", action="store_true", help=_FORCE_HELP)
    vw.set_defaults(func=_cmd_view)

    im = sub.add_parser(
        "import",
        help="write a URDF + closure YAML or MJCF description as an editable pkpmp-format URDF",
        description="Read a description written for another tool (URDF + closure YAML in the Gepetto convention, "
        "or MJCF with equality constraints), infer what it does not say (task, strokes, home, workspace, ball "
        "joints) and write a URDF with a pkpmp block holding every value, each commented with its source. "
        "Loading the written file gives the same robot as loading the source (checked before writing).",
    )
    im.add_argument("source", help="the .urdf (without a pkpmp block) or MJCF .xml file")
    _robot_arguments(im, positional=False)
    im.add_argument("--out", required=True, help="the pkpmp-format .urdf to write")
    im.add_argument("--force", action="store_true", help=_FORCE_HELP)
    im.set_defaults(func=_cmd_import)

    r = sub.add_parser(
        "reproduce",
        help="reproduce the paper's Table I or Table II",
        description="Table I: K sweep on sps6_prototype with ANN-PMP, PINN-PMP and the analytic "
        "schema, plus the Fig. 5 panels. Table II: seven targets at K = 300. Learned schemas come "
        "from the cache (trained on first use) unless checkpoints are given.",
    )
    r.add_argument("table", choices=["table1", "table2"])
    r.add_argument("--recipe", choices=["quick", "demo", "default", "paper"], default="default")
    r.add_argument("--ann", help="ANN checkpoint (default: cached/trained)")
    r.add_argument("--pinn", help="PINN checkpoint (default: cached/trained)")
    r.add_argument("--analytic-only", action="store_true", help="skip the learned schemas")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--out", default="pkpmp_reproduce", help="folder of the panels, the table's cells and CSV")
    _engine_arguments(r)
    r.add_argument("--force", action="store_true", help=_FORCE_HELP)
    r.set_defaults(func=_cmd_reproduce)

    sw = sub.add_parser(
        "sweep",
        help="run a study: one task over a grid or sample of parameters, resumable, one results table",
        description="A study (docs/sweeps.md) runs one task kind (pmp, paper, train, calibrate, workspace) over "
        "named axes. Finished cells are stored under --out and not computed again; the results table is "
        "OUT/STUDY.csv, its plot OUT/STUDY.png. Exit 1 when a cell failed.",
    )
    sw.add_argument("study", nargs="?", help="a study .yaml file, or a shipped study's name")
    sw.add_argument("--list", action="store_true", help="list the shipped studies")
    sw.add_argument("--out", help="the study's folder (cells, table, plot)")
    _engine_arguments(sw)
    sw.add_argument("--force", action="store_true", help=_FORCE_HELP)
    sw.set_defaults(func=_cmd_sweep)
    return p


def _pmp_gain_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--K", type=float, default=100.0, help="actuator stiffness (default 100)")
    p.add_argument("--D", type=float, default=0.0, help="actuator damping (default 0)")
    p.add_argument("--B-Q", dest="B_Q", type=float, default=0.02, help="pose damping (default 0.02)")
    p.add_argument("--dt", type=float, default=0.004, help="time step [s] (default 0.004)")
    p.add_argument("--tau", type=float, default=1.5, help="reference duration [s] (default 1.5)")
    p.add_argument("--duration", type=float, default=6.0, help="horizon [s] (default 6)")


def _engine_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--engine", choices=["serial", "process", "ray"], default="serial", help="where the cells "
                   "run: this process, local processes, or Ray tasks (default serial)")  # fmt: skip
    p.add_argument("--workers", type=int, help="processes, or CPUs of the local Ray (default: this machine's)")
    p.add_argument("--address", help="an existing Ray cluster (--engine ray), e.g. auto or ray://HEAD:10001")


def _one_line_warning(
    message: Warning | str,
    category: type[Warning],
    filename: str,
    lineno: int,
    file: TextIO | None = None,
    line: str | None = None,
) -> None:
    print(f"pkpmp: warning: {str(message).splitlines()[0] if str(message) else category.__name__}", file=sys.stderr)


def _sigterm_as_interrupt(signum: int, frame: FrameType | None) -> None:
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``pkpmp`` console script; returns the exit code (module docstring)."""
    args = _parser().parse_args(argv)
    # python-canopen logs what it handles (an SDO request its server aborted, with the traceback) through
    # Python's last-resort handler, i.e. to stderr; pkpmp reports the outcome itself, in one line.
    logging.getLogger("canopen").addHandler(logging.NullHandler())
    restore = {}
    try:
        restore[signal.SIGTERM] = signal.signal(signal.SIGTERM, _sigterm_as_interrupt)
    except ValueError:  # not the main thread (main() called from a worker): no handler to install
        pass
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("default")
            warnings.showwarning = _one_line_warning
            return args.func(args)
    except PkpmpError as e:
        print(f"pkpmp: error: {str(e).splitlines()[0] if str(e) else type(e).__name__}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("pkpmp: interrupted (files are complete or untouched; drives were quick-stopped)", file=sys.stderr)
        return 130
    except BrokenPipeError:  # the output went to a pager or `head` that closed early: nothing to report
        with contextlib.suppress(OSError):
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except MemoryError:
        print("pkpmp: error: out of memory; ask for less (fewer poses, samples or steps)", file=sys.stderr)
        return 2
    except Exception as e:  # a bug in pkpmp: say so in one line, keep the traceback for PKPMP_DEBUG
        if os.environ.get("PKPMP_DEBUG"):
            raise
        print(
            f"pkpmp: internal error: {type(e).__name__}: {str(e).splitlines()[0][:200] if str(e) else ''} "
            "-- this is a bug in pkpmp; please report it with the command line (PKPMP_DEBUG=1 shows the traceback)",
            file=sys.stderr,
        )
        return 3
    finally:
        for sig, handler in restore.items():
            signal.signal(sig, handler)


if __name__ == "__main__":
    sys.exit(main())
