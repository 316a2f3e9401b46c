"""See the robot move: the assembled mechanism, and a trajectory, in a 3-D page (``pkpmp view``).

- :mod:`pkpmp.viewer.scene`: the mechanism and the trajectory as meshcat drawing commands;
- :mod:`pkpmp.viewer.page`: the self-contained offline HTML page, and a server on 127.0.0.1.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from pkpmp.robot.description import Robot

__all__ = ["viewer_page"]

_MAX_FRAMES = 300


def viewer_page(robot: Robot, trajectory: str | Path | None = None, sample: int = 0) -> tuple[str, str]:
    """The viewer page of ``robot`` (and of a trajectory file, ``.npz`` or ``.csv`` from ``pkpmp move``), and a
    one-line description of what it shows.

    Raises:
        InputFileError: a trajectory that is damaged, not a trajectory, or made for another robot.
    """
    from pkpmp.viewer.page import page_html
    from pkpmp.viewer.scene import animate, robot_scene

    if trajectory is None:
        what = f"{robot.name} assembled at home"
        return page_html(robot_scene(robot).window.commands, f"pkpmp: {robot.name}", what), what
    frames, path, duration = _trajectory_frames(robot, Path(trajectory), sample)
    vis = robot_scene(robot, frames[0], path)
    fps = max((len(frames) - 1) / max(duration, 1e-9), 1.0)
    animate(robot, vis, frames, fps)
    worst = float(np.nanmin(path["conditioning"]))
    what = (
        f"{robot.name}: {Path(trajectory).name}, {duration:.2f} s ({len(frames)} frames); path coloured by the "
        f"conditioning of J_inv (worst sigma_min/sigma_max {worst:.3f}); blue: target, grey: reference"
    )
    return page_html(vis.window.commands, f"pkpmp: {robot.name}", what), what


def _trajectory_frames(robot: Robot, path: Path, sample: int) -> tuple[np.ndarray, dict[str, Any], float]:
    """Configurations ``(F, nq)`` along the trajectory, the drawn paths and the duration [s]."""
    import pinocchio as pin

    from pkpmp.errors import InputFileError
    from pkpmp.inputs import read_npz
    from pkpmp.kinematics.casadi_fk import solve_fk
    from pkpmp.kinematics.limits import inverse_condition_number
    from pkpmp.kinematics.pinocchio_backend import PinocchioKinematics
    from pkpmp.pmp.export import read_trajectory

    traj = read_trajectory(robot, path, sample=sample)  # checks the file and the robot it was made for
    extra = {}
    if path.suffix.lower() == ".npz":
        z = read_npz(path, "trajectory", ("time", "q_a"))
        for key in ("pose", "q_ref", "conditioning", "q_target"):
            if key in z:
                a = np.asarray(z[key], dtype=float)
                extra[key] = a[:, sample] if a.ndim >= 2 and key != "q_target" else (a[sample] if a.ndim == 2 else a)
    idx = np.unique(np.linspace(0, len(traj.time) - 1, min(_MAX_FRAMES, len(traj.time))).astype(int))
    if "pose" in extra and extra["pose"].shape == (len(traj.time), robot.n_pose):
        poses = extra["pose"][idx]
    else:
        fk = solve_fk(robot, traj.q_a[idx])
        if not fk.ok.all():
            raise InputFileError(f"{path.name}: the actuator coordinates have no assembly at {int((~fk.ok).sum())} "
                                 "of the drawn steps")  # fmt: skip
        poses = fk.pose
    pk = PinocchioKinematics(robot)
    asm = pk.assemble(poses)
    if not asm.converged.all():
        raise InputFileError(f"{path.name}: {int((~asm.converged).sum())} poses of the trajectory do not assemble")
    model = robot.model
    data = model.createData()
    fids = [robot.frame_id(o.frame) for o in robot.outputs]

    def output_points(qs: np.ndarray) -> np.ndarray:
        """``(len(qs), n_outputs, 3)``: every output frame's origin [m]."""
        out = []
        for q in qs:
            pin.framesForwardKinematics(model, data, q)
            out.append([data.oMf[fid].translation.copy() for fid in fids])
        return np.array(out).reshape(len(qs), len(fids), 3)

    cond = extra.get("conditioning")
    if cond is None or cond.shape != (len(traj.time),):
        cond_drawn = inverse_condition_number(
            pk.J_inv_constraints(asm.q), robot.characteristic_length, robot.angular_coordinates
        )
    else:
        cond_drawn = cond[idx]
    drawn = {"output": output_points(asm.q), "conditioning": cond_drawn}
    if "q_ref" in extra and extra["q_ref"].shape == traj.q_a.shape:
        ref = solve_fk(robot, np.clip(extra["q_ref"][idx], robot.stroke_lower, robot.stroke_upper))
        if ref.ok.any():
            drawn["reference"] = output_points(pk.assemble(ref.pose[ref.ok]).q)
    if "q_target" in extra and extra["q_target"].shape == (robot.n_act,):
        tgt = solve_fk(robot, extra["q_target"])
        if bool(np.all(tgt.ok)):
            drawn["target"] = output_points(pk.assemble(tgt.pose[None]).q)[0]
    return asm.q, drawn, float(traj.time[idx[-1]] - traj.time[idx[0]])
