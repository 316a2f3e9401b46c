"""``pkpmp workspace``: where a robot may safely go, and what limits it elsewhere.

Poses are sampled beyond the workspace box (each side widened by ``widen`` of its width, default 1: a box three
times as wide) and classified by the
robot's limits (:class:`~pkpmp.kinematics.safety.SafetyModel`): ``safe``, or the kind of the constraint that is
violated the most (relative to its activation distance): ``stroke``, ``joint``, ``ball``, ``collision``,
``singularity``, ``effort``, or ``unreachable`` (no assembly). Three views are reported and drawn:

- the whole sampled box: the safe fraction, and per region the limiting kinds;
- the **constant-orientation workspace** at the home orientation: a grid of positions, its safe volume [m^3]
  and two slices through home (x-y at home z, x-z at home y) coloured by the limiting constraint;
- the **orientation workspace** at the home position: a roll-pitch grid (yaw at home), its safe area [deg^2].

Robots whose task is not ``x y z ...`` use their first two (three) coordinates for the slices.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from pkpmp.kinematics.safety import SafetyModel, safety_model
from pkpmp.mechanism.sampling import sample_box
from pkpmp.outputs import atomic_write
from pkpmp.robot.description import Robot

__all__ = ["KINDS", "WorkspaceAnalysis", "analyse_workspace", "classify", "write_workspace"]

#: the classes of a pose, ``safe`` first
KINDS = ("safe", "stroke", "joint", "ball", "collision", "singularity", "effort", "unreachable")


def classify(model: SafetyModel, poses: np.ndarray, chunk: int = 4096) -> tuple[np.ndarray, np.ndarray]:
    """``(labels (n,), worst (n,))``: each pose's class (an index into :data:`KINDS`) and the index of its most
    violated constraint (``-1`` when safe or unreachable)."""
    kinds = [KINDS.index(c.kind) for c in model.constraints]
    d = model.activation
    labels, worst = np.zeros(len(poses), dtype=int), np.full(len(poses), -1)
    with torch.no_grad():
        for i in range(0, len(poses), chunk):
            m = model.margins(torch.as_tensor(poses[i : i + chunk])).numpy()
            rel = m / d
            bad = ~np.isfinite(m).all(-1)
            k = np.argmin(np.where(np.isnan(rel), np.inf, rel), -1)
            violated = ~(m >= 0).all(-1) & ~bad
            labels[i : i + chunk] = np.where(bad, KINDS.index("unreachable"), np.where(violated, np.array(kinds)[k], 0))
            worst[i : i + chunk] = np.where(violated, k, -1)
    return labels, worst


@dataclass(frozen=True)
class WorkspaceAnalysis:
    """What :func:`analyse_workspace` found (SI units; angles in rad).

    Attributes:
        box_lower, box_upper: the sampled box (the workspace box widened).
        samples, labels: ``(n, n_pose)`` random poses in the box and their classes (:data:`KINDS`).
        safe_fraction: of the sampled box.
        grid_axes, grid_labels: the constant-orientation grid (each axis ``(g,)``, labels ``(g, g[, g])``).
        position_volume: safe volume of that grid [m^3] (area [m^2] for a planar task).
        orientation_axes, orientation_labels: the roll-pitch grid at the home position (``None`` without both).
        orientation_area: its safe area [rad^2].
        limiting: how many sampled poses each constraint limits, most first.
    """

    robot: Robot
    box_lower: np.ndarray
    box_upper: np.ndarray
    samples: np.ndarray
    labels: np.ndarray
    safe_fraction: float
    grid_names: tuple[str, ...]
    grid_axes: tuple[np.ndarray, ...]
    grid_labels: np.ndarray
    position_volume: float
    orientation_axes: tuple[np.ndarray, np.ndarray] | None
    orientation_labels: np.ndarray | None
    orientation_area: float
    limiting: tuple[tuple[str, int], ...]

    def lines(self) -> list[str]:
        r = self.robot
        counts = {k: int((self.labels == i).sum()) for i, k in enumerate(KINDS)}
        dims = len(self.grid_axes)
        unit = {3: "m^3", 2: "m^2", 1: "m"}[dims]
        out = [
            f"workspace  {r.name}: {len(self.samples)} poses sampled in the box widened beyond the workspace",
            f"safe       {self.safe_fraction * 100:.1f} % of the sampled box; "
            + ", ".join(f"{k} {v}" for k, v in counts.items() if v),
            f"position   safe volume at the home orientation ({' '.join(self.grid_names)} grid "
            f"{'x'.join(str(len(a)) for a in self.grid_axes)}): {self.position_volume:.6g} {unit}",
        ]
        if self.orientation_labels is not None:
            area = np.degrees(np.degrees(self.orientation_area))
            out.append(f"rotation   safe roll-pitch area at the home position: {area:.1f} deg^2")
        for name, n in self.limiting[:6]:
            out.append(f"limiting   {name}: {n} poses")
        return out


def _grid(lo: np.ndarray, hi: np.ndarray, n: int) -> tuple[np.ndarray, ...]:
    return tuple(np.linspace(a, b, n) for a, b in zip(lo, hi))


def analyse_workspace(
    robot: Robot, samples: int | None = None, grid: int | None = None, widen: float = 1.0, seed: int = 0
) -> WorkspaceAnalysis:
    """Sample, classify and measure a robot's safe workspace (module docstring).

    Args:
        samples: random poses in the widened box (default 20000 on the closed form, 500 on the Pinocchio path).
        grid: points per axis of the position and orientation grids (default 31 / 9).
        widen: how far beyond each side of the workspace box to sample, as a fraction of its width.
    """
    model = safety_model(robot)
    fast = model.differentiable
    samples = (20000 if fast else 500) if samples is None else samples
    grid = (31 if fast else 9) if grid is None else grid
    lo, hi = robot.workspace_lower, robot.workspace_upper
    pad = widen * (hi - lo)
    box_lo, box_hi = lo - pad, hi + pad
    poses = sample_box(box_lo, box_hi, samples, np.random.default_rng(seed))
    labels, worst = classify(model, poses)
    names = robot.pose_names
    angular = robot.angular_coordinates
    lin = [i for i in range(robot.n_pose) if not angular[i]][:3] or list(range(min(3, robot.n_pose)))
    axes = _grid(box_lo[lin], box_hi[lin], grid)
    mesh = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, len(lin))
    full = np.repeat(robot.home_pose[None], len(mesh), 0)
    full[:, lin] = mesh
    grid_labels = classify(model, full)[0].reshape((grid,) * len(lin))
    cell = float(np.prod([(a[-1] - a[0]) / max(len(a) - 1, 1) for a in axes]))
    volume = float((grid_labels == 0).sum()) * cell
    rot = [names.index(c) for c in ("roll", "pitch") if c in names]
    o_axes: tuple[np.ndarray, np.ndarray] | None = None
    o_labels: np.ndarray | None = None
    area = 0.0
    if len(rot) == 2:
        r0, r1 = _grid(box_lo[rot], box_hi[rot], grid)
        o_axes = (r0, r1)
        o_mesh = np.stack(np.meshgrid(*o_axes, indexing="ij"), -1).reshape(-1, 2)
        o_full = np.repeat(robot.home_pose[None], len(o_mesh), 0)
        o_full[:, rot] = o_mesh
        o_labels = classify(model, o_full)[0].reshape(grid, grid)
        area = float((o_labels == 0).sum()) * float(np.prod([(a[-1] - a[0]) / (grid - 1) for a in o_axes]))
    counts: dict[str, int] = {}
    for k in worst[worst >= 0]:
        counts[model.constraints[k].name] = counts.get(model.constraints[k].name, 0) + 1
    limiting = tuple(sorted(counts.items(), key=lambda x: -x[1]))
    return WorkspaceAnalysis(
        robot, box_lo, box_hi, poses, labels, float((labels == 0).mean()), tuple(names[i] for i in lin), axes,
        grid_labels, volume, o_axes, o_labels, area, limiting,
    )  # fmt: skip


_COLOURS = ("#2ca02c", "#1f77b4", "#9467bd", "#d62728", "#ff7f0e", "#8c564b", "#e377c2", "#7f7f7f")


def write_workspace(a: WorkspaceAnalysis, png: Path, npz: Path, force: bool = False) -> None:
    """The pictures (slices coloured by the limiting constraint) and the arrays of an analysis."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    cmap = ListedColormap(_COLOURS)
    panels = []
    g = a.grid_labels
    names = a.grid_names
    if g.ndim == 3:
        mid = [int(np.argmin(np.abs(ax - a.robot.home_pose[a.robot.pose_names.index(n)]))) for ax, n in
               zip(a.grid_axes, names)]  # fmt: skip
        panels.append((g[:, :, mid[2]], a.grid_axes[0], a.grid_axes[1], names[0], names[1], f"at home {names[2]}"))
        panels.append((g[:, mid[1], :], a.grid_axes[0], a.grid_axes[2], names[0], names[2], f"at home {names[1]}"))
    elif g.ndim == 2:
        panels.append((g, a.grid_axes[0], a.grid_axes[1], names[0], names[1], ""))
    if a.orientation_labels is not None and a.orientation_axes is not None:
        ax0, ax1 = (np.degrees(x) for x in a.orientation_axes)
        panels.append((a.orientation_labels, ax0, ax1, "roll [deg]", "pitch [deg]", "at the home position"))
    fig, axs = plt.subplots(1, max(len(panels), 1), figsize=(5 * max(len(panels), 1), 4.5), squeeze=False)
    for axis, (lab, x, y, xn, yn, note) in zip(axs[0], panels):
        axis.pcolormesh(x, y, lab.T, cmap=cmap, vmin=-0.5, vmax=len(KINDS) - 0.5, shading="nearest")
        axis.set_xlabel(xn if "deg" in xn else f"{xn} [m]")
        axis.set_ylabel(yn if "deg" in yn else f"{yn} [m]")
        axis.set_title(f"{a.robot.name} {note}".strip(), fontsize=10)
        axis.set_aspect("auto")
    present = sorted(set(np.unique(a.grid_labels)) | set(np.unique(a.labels)))
    fig.legend(handles=[Patch(color=_COLOURS[i], label=KINDS[i]) for i in present], loc="lower center",
               ncol=len(present), fontsize=9)  # fmt: skip
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    with atomic_write(png, "wb", force=force) as f:
        fig.savefig(f, format="png", dpi=110)
    plt.close(fig)
    arrays = {
        "box_lower": a.box_lower,
        "box_upper": a.box_upper,
        "samples": a.samples,
        "labels": a.labels,
        "grid_labels": a.grid_labels,
        "kinds": np.array(KINDS),
        "pose_names": np.array(a.robot.pose_names),
        **{f"grid_{n}": ax for n, ax in zip(a.grid_names, a.grid_axes)},
    }
    if a.orientation_labels is not None and a.orientation_axes is not None:
        arrays.update(orientation_labels=a.orientation_labels, grid_roll=a.orientation_axes[0],
                      grid_pitch=a.orientation_axes[1])  # fmt: skip
    with atomic_write(npz, "wb", force=force) as f:
        np.savez(f, **arrays)  # type: ignore[arg-type]  # numpy's stub takes the keyword for allow_pickle
