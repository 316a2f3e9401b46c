"""Training data: self-supervised labels from the description, or measured pairs from a file.

Self-supervised: poses sampled uniformly in the workspace box; labels ``q_a`` from the
analytic schema and Jacobian targets ``J_inv`` from the closed form, which the foundation
tests prove equal to Pinocchio's constraint Jacobian to 1e-12 (the fast path for the
Pinocchio-grade Jacobian).

Measured data files (the paper's "trained on data collected from the physical prototype"):

- **CSV**: a header line naming the columns, then one row per sample. Columns: the pose
  coordinates by name (``x, y, z[, roll, pitch, yaw]``, metres and radians) and the
  actuator coordinates ``q1 .. qn`` (metres for prismatic, radians for revolute
  actuators, in the robot's actuator order). Lines starting with ``#`` are comments.
- **NPZ**: arrays ``pose (N, n_pose)`` [m, rad] and ``q_a (N, n_act)`` [m or rad].

Measured data carries no Jacobian; training on it uses the actuator loss only.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from pkpmp.errors import PkpmpError
from pkpmp.kinematics.closed_form import ClosedFormKinematics
from pkpmp.kinematics.sampling import sample_workspace
from pkpmp.robot.description import Robot

__all__ = ["Dataset", "self_supervised_dataset", "load_measured", "save_measured"]


@dataclass(frozen=True)
class Dataset:
    """Poses ``(N, n_pose)``, labels ``q_a (N, n_act)`` and optional ``J_inv (N, n_act, n_pose)``, float64."""

    pose: torch.Tensor
    q_a: torch.Tensor
    J_inv: torch.Tensor | None
    source: str

    def __len__(self) -> int:
        return len(self.pose)

    def split(self, val_fraction: float, seed: int) -> tuple[Dataset, Dataset]:
        if not 0 < val_fraction < 1:
            raise PkpmpError(f"validation fraction must be in (0, 1), got {val_fraction}")
        g = torch.Generator().manual_seed(seed)
        perm = torch.randperm(len(self), generator=g)
        n_val = max(1, int(round(val_fraction * len(self))))
        parts = []
        for idx in (perm[n_val:], perm[:n_val]):
            parts.append(
                Dataset(self.pose[idx], self.q_a[idx], None if self.J_inv is None else self.J_inv[idx], self.source)
            )
        return parts[0], parts[1]


def self_supervised_dataset(robot: Robot, n: int, seed: int = 0, margin: float | np.ndarray = 0.0) -> Dataset:
    """``n`` workspace poses labelled by the analytic schema (``q_a`` and ``J_inv``)."""
    poses = torch.as_tensor(sample_workspace(robot, n, seed=seed, margin=margin))
    q, J = ClosedFormKinematics(robot).q_a_and_J_inv(poses)
    return Dataset(poses, q, J, f"self-supervised from {robot.name} ({n} poses, seed {seed})")


def _check(robot: Robot, pose: np.ndarray, q: np.ndarray, src: str) -> Dataset:
    if pose.ndim != 2 or pose.shape[1] != robot.n_pose or q.ndim != 2 or q.shape[1] != robot.n_act:
        raise PkpmpError(
            f"{src}: need pose (N, {robot.n_pose}) and q_a (N, {robot.n_act}); got {pose.shape} and {q.shape}"
        )
    if len(pose) != len(q) or len(pose) < 2:
        raise PkpmpError(f"{src}: {len(pose)} poses and {len(q)} actuator rows; need equal counts >= 2")
    bad = ~(np.isfinite(pose).all(1) & np.isfinite(q).all(1))
    if bad.any():
        raise PkpmpError(f"{src}: rows {np.nonzero(bad)[0][:5].tolist()} contain non-finite values")
    return Dataset(
        torch.as_tensor(pose, dtype=torch.float64),
        torch.as_tensor(q, dtype=torch.float64),
        None,
        f"measured ({src}, {len(pose)} samples)",
    )


def load_measured(robot: Robot, path: str | Path) -> Dataset:
    """Load measured (pose, actuator coordinate) pairs from CSV or NPZ (see the module docstring).

    Raises:
        PkpmpError: missing file, unknown extension, missing columns, non-finite values.
    """
    path = Path(path)
    if not path.is_file():
        raise PkpmpError(f"no data file {str(path)!r}")
    q_cols = [f"q{i + 1}" for i in range(robot.n_act)]
    if path.suffix.lower() == ".npz":
        try:
            z = np.load(path, allow_pickle=False)
            return _check(robot, np.asarray(z["pose"], float), np.asarray(z["q_a"], float), path.name)
        except KeyError as e:
            raise PkpmpError(f"{path.name}: NPZ needs arrays 'pose' and 'q_a' (missing {e})") from e
    if path.suffix.lower() == ".csv":
        lines = [ln for ln in path.read_text().splitlines() if ln.strip() and not ln.startswith("#")]
        header = [h.strip() for h in lines[0].split(",")]
        need = list(robot.pose_names) + q_cols
        missing = [c for c in need if c not in header]
        if missing:
            raise PkpmpError(f"{path.name}: missing columns {missing}; a measured CSV needs {need}")
        data = np.loadtxt(lines[1:], delimiter=",", ndmin=2)
        col = {h: i for i, h in enumerate(header)}
        return _check(robot, data[:, [col[c] for c in robot.pose_names]], data[:, [col[c] for c in q_cols]], path.name)
    raise PkpmpError(f"{path.name}: unknown data format {path.suffix!r}; use .csv or .npz")


def save_measured(robot: Robot, path: str | Path, pose: np.ndarray, q_a: np.ndarray) -> Path:
    """Write pairs in the documented CSV (``.csv``) or NPZ (``.npz``) format."""
    path = Path(path)
    if path.suffix.lower() == ".npz":
        np.savez(path, pose=pose, q_a=q_a)
        return path
    cols = list(robot.pose_names) + [f"q{i + 1}" for i in range(robot.n_act)]
    units = ["m" if c in ("x", "y", "z") else "rad" for c in robot.pose_names] + [a.unit for a in robot.actuators]
    header = "units: " + ", ".join(f"{c} [{u}]" for c, u in zip(cols, units))
    with path.open("w") as f:
        f.write(f"# {header}\n" + ",".join(cols) + "\n")
        np.savetxt(f, np.column_stack([pose, q_a]), delimiter=",", fmt="%.12g")
    return path
