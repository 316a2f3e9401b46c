"""Write PMP results to CSV and NPZ, with units in the header."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from pkpmp.pmp.engine import PMPResult
from pkpmp.robot.description import Robot

__all__ = ["trajectory_columns", "write_csv", "write_npz"]


def trajectory_columns(robot: Robot) -> list[tuple[str, str]]:
    """``(name, unit)`` of every CSV column."""
    au = [a.unit for a in robot.actuators]
    cols = [("t", "s"), ("sample", "1")]
    cols += [(n, "m" if n in ("x", "y", "z") else "rad") for n in robot.pose_names]
    cols += [(f"q{i + 1}", u) for i, u in enumerate(au)]
    cols += [(f"q_ref{i + 1}", u) for i, u in enumerate(au)]
    cols += [(f"F{i + 1}", f"{u}/s") for i, u in enumerate(au)]
    cols += [("cond", "1")]  # sigma_min / sigma_max of the run's J_inv (PMPResult.conditioning)
    return cols


def write_csv(result: PMPResult, robot: Robot, path: str | Path) -> Path:
    """One row per (time step, sample); the first line names the unit of each column."""
    path = Path(path)
    steps, B = result.pose.shape[:2]
    t = np.repeat(result.time.cpu().numpy(), B)
    sample = np.tile(np.arange(B), steps)
    data = np.column_stack(
        [
            t,
            sample,
            result.pose.cpu().numpy().reshape(-1, robot.n_pose),
            result.q_a.cpu().numpy().reshape(-1, robot.n_act),
            result.q_ref.cpu().numpy().reshape(-1, robot.n_act),
            result.force.cpu().numpy().reshape(-1, robot.n_act),
            result.conditioning.reshape(-1),
        ]
    )
    cols = trajectory_columns(robot)
    header = (
        f"pkpmp PMP trajectory of {robot.name}; units: "
        + ", ".join(f"{n} [{u}]" for n, u in cols)
        + "\n"
        + ",".join(n for n, _ in cols)
    )
    np.savetxt(path, data, delimiter=",", header=header, comments="# ", fmt="%.12g")
    return path


def write_npz(result: PMPResult, robot: Robot, path: str | Path) -> Path:
    """Arrays ``time (S,)``, ``pose (S, B, n_pose)``, ``q_a``, ``q_ref``, ``force``, ``pose_rate``,
    ``conditioning (S, B)``, ``q_target (B, n_act)``, ``status (B,)`` and a JSON ``units`` string."""
    path = Path(path)
    units = {
        "time": "s",
        "pose": [u for _, u in trajectory_columns(robot)[2 : 2 + robot.n_pose]],
        "q_a": [a.unit for a in robot.actuators],
        "robot": robot.name,
        "geometry_hash": robot.geometry_hash,
    }
    np.savez(
        path,
        time=result.time.cpu().numpy(),
        pose=result.pose.cpu().numpy(),
        q_a=result.q_a.cpu().numpy(),
        q_ref=result.q_ref.cpu().numpy(),
        force=result.force.cpu().numpy(),
        pose_rate=result.pose_rate.cpu().numpy(),
        conditioning=result.conditioning,
        q_target=result.q_target.cpu().numpy(),
        status=np.array(result.status),
        units=json.dumps(units),
    )
    return path
