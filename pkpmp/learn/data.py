"""Training data: self-supervised labels from the description, or measured pairs from a file.

Self-supervised: poses sampled uniformly in the workspace box (by default of a recipe, only those inside
every limit of the robot: ``Recipe.within_limits``); labels ``q_a`` from the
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

import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from numpy.typing import ArrayLike

from pkpmp.errors import InputFileError, PkpmpError, PkpmpWarning
from pkpmp.inputs import read_csv_table, read_npz
from pkpmp.kinematics.geometric import geometric_schema
from pkpmp.kinematics.safety import sample_safe_workspace
from pkpmp.kinematics.sampling import sample_workspace
from pkpmp.mechanism.coordinates import coordinate_unit
from pkpmp.outputs import atomic_write
from pkpmp.robot.description import Robot
from pkpmp.validation import check_memory, integer

__all__ = ["Dataset", "self_supervised_dataset", "measured_dataset", "load_measured", "save_measured"]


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


def self_supervised_dataset(
    robot: Robot, n: int, seed: int = 0, margin: float | np.ndarray = 0.0, within_limits: bool = False
) -> Dataset:
    """``n`` workspace poses labelled by the analytic schema (``q_a`` and ``J_inv``); ``within_limits``: only
    poses inside every limit of the robot (:func:`~pkpmp.kinematics.safety.sample_safe_workspace`: the same
    poses where the whole box is safe), so that a schema learns where the machine can go.

    Raises:
        BudgetError: the labels would not fit in the memory budget.
        LimitError: ``within_limits`` and the box is almost entirely beyond the limits.
    """
    n = integer("number of samples", n, lo=1)
    per_sample = robot.n_pose + robot.n_act + robot.n_act * robot.n_pose
    # float64 labels, their float32 training copies and the split's index copies
    check_memory(n * per_sample * (8 + 4 + 8), f"{n} training samples", "use fewer samples")
    where = ""
    if within_limits:
        safe, fraction = sample_safe_workspace(robot, n, seed=seed, margin=margin)
        poses = torch.as_tensor(safe)
        where = f", inside every limit: {100 * fraction:.1f} % of the box"
    else:
        poses = torch.as_tensor(sample_workspace(robot, n, seed=seed, margin=margin))
    q, J = geometric_schema(robot).q_a_and_J_inv(poses)
    return Dataset(poses, q, J, f"self-supervised from {robot.name} ({n} poses, seed {seed}{where})")


#: measured actuator coordinates beyond the stroke by more than this fraction of the span are refused
#: (no machine reports that: wrong units, wrong column order or another robot); closer ones are warned
STROKE_MARGIN = 0.10
#: measured poses: refused when more than this fraction lies outside the workspace box widened by 10 %
WORKSPACE_OUTSIDE_LIMIT = 0.5


def measured_dataset(robot: Robot, pose: ArrayLike, q_a: ArrayLike, src: str = "measured data") -> Dataset:
    """Check measured ``(pose (N, n_pose), q_a (N, n_act))`` pairs for ``robot`` and wrap them.

    Raises:
        InputFileError: wrong shapes, fewer than 10 rows, non-finite rows, actuator coordinates far
            outside the stroke, or poses mostly outside the workspace (the message says how many and
            suggests the likely cause). Rows slightly outside either are accepted with a
            :class:`~pkpmp.errors.PkpmpWarning`.
    """
    try:
        pose, q = np.asarray(pose, dtype=float), np.asarray(q_a, dtype=float)
    except (TypeError, ValueError) as e:
        raise InputFileError(f"{src}: pose and q_a must be numeric arrays") from e
    if pose.ndim != 2 or pose.shape[1] != robot.n_pose or q.ndim != 2 or q.shape[1] != robot.n_act:
        raise InputFileError(
            f"{src}: need pose (N, {robot.n_pose}) and q_a (N, {robot.n_act}); got {pose.shape} and {q.shape}"
        )
    if len(pose) != len(q) or len(pose) < 10:
        raise InputFileError(f"{src}: {len(pose)} poses and {len(q)} actuator rows; need equal counts >= 10")
    bad = ~(np.isfinite(pose).all(1) & np.isfinite(q).all(1))
    if bad.any():
        raise InputFileError(f"{src}: rows {np.nonzero(bad)[0][:5].tolist()} contain non-finite values")
    lo, hi = robot.stroke_lower, robot.stroke_upper
    excess = np.maximum(lo - q, q - hi) / (hi - lo)  # (N, n_act), > 0 outside the stroke
    far = (excess > STROKE_MARGIN).any(1)
    if far.any():
        i = int(np.argmax(far))
        j = int(np.argmax(excess[i]))
        raise InputFileError(
            f"{src}: {int(far.sum())} of {len(q)} rows have actuator coordinates far outside the stroke (row {i}: "
            f"{robot.actuators[j].joint} = {q[i, j]:g} {robot.actuators[j].unit}, stroke {lo[j]:g}..{hi[j]:g}); "
            "check the units (metres and radians), the column order q1..qn and the robot"
        )
    if (excess > 0).any():
        warnings.warn(
            f"{src}: {int((excess > 0).any(1).sum())} rows are slightly outside the nominal stroke (encoder "
            "offsets?); training uses them as they are",
            PkpmpWarning,
            stacklevel=2,
        )
    span = robot.workspace_upper - robot.workspace_lower
    outside = ((pose < robot.workspace_lower - 0.1 * span) | (pose > robot.workspace_upper + 0.1 * span)).any(1)
    if outside.mean() > WORKSPACE_OUTSIDE_LIMIT:
        raise InputFileError(
            f"{src}: {int(outside.sum())} of {len(pose)} poses lie outside the workspace box (widened by 10 %); a "
            "schema cannot be trained for this robot from them: check the units (metres and radians) and the robot"
        )
    if outside.any():
        warnings.warn(
            f"{src}: {int(outside.sum())} of {len(pose)} poses lie outside the workspace box; the schema will "
            "extrapolate there",
            PkpmpWarning,
            stacklevel=2,
        )
    return Dataset(
        torch.as_tensor(pose, dtype=torch.float64),
        torch.as_tensor(q, dtype=torch.float64),
        None,
        f"measured ({src}, {len(pose)} samples)",
    )


def load_measured(robot: Robot, path: str | Path) -> Dataset:
    """Load measured (pose, actuator coordinate) pairs from CSV or NPZ (see the module docstring),
    checked by :func:`measured_dataset`.

    Raises:
        InputFileError: missing, damaged or foreign file; unknown extension; missing columns; the
            checks of :func:`measured_dataset`.
    """
    path = Path(path)
    q_cols = [f"q{i + 1}" for i in range(robot.n_act)]
    suffix = path.suffix.lower()
    if suffix == ".npz":
        z = read_npz(path, "measured data", ("pose", "q_a"))
        return measured_dataset(robot, z["pose"], z["q_a"], path.name)
    if suffix == ".csv":
        table = read_csv_table(path, "measured data")
        need = list(robot.pose_names) + q_cols
        missing = [c for c in need if c not in table.columns]
        if missing:
            raise InputFileError(f"{path.name}: missing columns {missing}; a measured CSV needs {need}")
        pose = np.column_stack([table.column(c) for c in robot.pose_names])
        q = np.column_stack([table.column(c) for c in q_cols])
        return measured_dataset(robot, pose, q, path.name)
    if not path.is_file():
        raise InputFileError(f"no data file {str(path)!r}")
    raise InputFileError(f"{path.name}: unknown data format {path.suffix!r}; use .csv or .npz")


def save_measured(robot: Robot, path: str | Path, pose: np.ndarray, q_a: np.ndarray, force: bool = False) -> Path:
    """Write pairs in the documented CSV (``.csv``) or NPZ (``.npz``) format, atomically.

    Raises:
        OutputError: ``path`` exists and pkpmp did not write it (without ``force``), or cannot be written.
    """
    path = Path(path)
    if path.suffix.lower() == ".npz":
        with atomic_write(path, "wb", force=force) as f:
            np.savez(f, pose=pose, q_a=q_a)
        return path
    cols = list(robot.pose_names) + [f"q{i + 1}" for i in range(robot.n_act)]
    units = [coordinate_unit(c) for c in robot.pose_names] + [a.unit for a in robot.actuators]
    header = "units: " + ", ".join(f"{c} [{u}]" for c, u in zip(cols, units))
    with atomic_write(path, "w", force=force) as f:
        f.write(f"# {header}\n" + ",".join(cols) + "\n")
        np.savetxt(f, np.column_stack([pose, q_a]), delimiter=",", fmt="%.12g")
    return path
