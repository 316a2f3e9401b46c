"""Training and evaluation of learned body schemas.

Loss (per batch)::

    L = mean(((q_pred - q) / span)^2) + w_J * mean(((J_pred - J) / s_col)^2)

with ``span`` the stroke of each actuator (the paper's models, ``ann_paper`` and ``pinn_paper``, square the error
in mm or degrees instead: :meth:`~pkpmp.learn.models.LearnedSchema.loss_residual`) and ``s_col`` the RMS of each
``J_inv`` column over the training set (rotation columns [m/rad] are ~100x translation ones; without the
per-column normalisation they would dominate). The Jacobian term is evaluated on the first
``jac_fraction`` of each batch (double backward is ~10x a plain step on a CPU).

Recipes: ``paper`` (500,000 poses, 80/20 split, Adam 1e-3 with cosine decay to 1e-5, batch
256, weight decay 1e-5, 100 epochs) and ``default`` (designed for a two-core CPU: fewer
poses, larger batches, a higher peak rate); ``demo`` trains in well under a minute for
``pkpmp demo``; ``quick`` is for tests.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pkpmp.errors import ConfigError, LimitError, PkpmpError
from pkpmp.kinematics.geometric import geometric_schema
from pkpmp.kinematics.limits import stroke_violations
from pkpmp.kinematics.sampling import sample_workspace
from pkpmp.learn.data import Dataset, self_supervised_dataset
from pkpmp.learn.models import LearnedSchema
from pkpmp.outputs import atomic_write, check_writable, save_figure
from pkpmp.robot.description import Robot
from pkpmp.validation import check_memory, integer, number

__all__ = ["Recipe", "RECIPES", "TrainResult", "train_schema", "Evaluation", "evaluate_schema", "write_curve"]


@dataclass(frozen=True)
class Recipe:
    """Hyper-parameters of a training run, checked when built (:class:`~pkpmp.errors.ConfigError`):
    ``n_samples >= 10``, ``epochs`` and ``batch_size`` in [1, 1e6], ``val_fraction`` in (0, 1) leaving
    both splits non-empty, ``lr`` in (0, 10] with ``lr_final <= lr``, ``weight_decay`` in [0, 1],
    ``jac_weight`` in [0, 1e6], ``jac_fraction`` in (0, 1]. The memory the data needs is checked when
    it is made (:func:`~pkpmp.learn.data.self_supervised_dataset`)."""

    name: str
    n_samples: int
    val_fraction: float = 0.2
    lr: float = 1e-3
    lr_final: float = 1e-5
    batch_size: int = 256
    weight_decay: float = 1e-5
    epochs: int = 100
    jac_weight: float = 0.1
    jac_fraction: float = 1.0
    #: self-supervised poses only inside every limit of the robot (passive joints, collisions, singularities,
    #: efforts): a schema learns where the machine can go. The paper's recipe samples its whole box, as the paper.
    within_limits: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ConfigError(f"recipe name must be a non-empty string; got {self.name!r}")
        for name, lo, hi in (("n_samples", 10, None), ("batch_size", 1, 1_000_000), ("epochs", 1, 1_000_000)):
            object.__setattr__(self, name, integer(f"recipe {name}", getattr(self, name), lo=lo, hi=hi))
        fields = (
            ("val_fraction", 0.0, 1.0, True, True),
            ("lr", 0.0, 10.0, True, False),
            ("lr_final", 0.0, 10.0, False, False),
            ("weight_decay", 0.0, 1.0, False, False),
            ("jac_weight", 0.0, 1e6, False, False),
            ("jac_fraction", 0.0, 1.0, True, False),
        )
        for name, low, high, lo_open, hi_open in fields:
            v = number(f"recipe {name}", getattr(self, name), lo=low, hi=high, lo_open=lo_open, hi_open=hi_open)
            object.__setattr__(self, name, v)
        if not isinstance(self.within_limits, bool):
            raise ConfigError(f"recipe within_limits must be true or false; got {self.within_limits!r}")
        if self.lr_final > self.lr:
            raise ConfigError(f"recipe lr_final {self.lr_final:g} must not exceed lr {self.lr:g}")
        if min(round(self.val_fraction * self.n_samples), self.n_samples - 1) < 1:
            raise ConfigError(
                f"recipe: {self.n_samples} samples with val_fraction {self.val_fraction:g} leave no validation "
                "or no training samples; use more samples"
            )

    def with_overrides(self, **kw: Any) -> Recipe:
        """A copy with the given fields replaced (``None`` keeps a field); checked like a new recipe."""
        return replace(self, **{k: v for k, v in kw.items() if v is not None})


#: what the three training recipes share (the paper's recipe is :class:`Recipe`'s defaults)
_SHARED: dict[str, Any] = {"lr": 3e-3, "batch_size": 1024, "weight_decay": 0.0, "jac_weight": 0.1, "jac_fraction": 0.25}

RECIPES = {
    "paper": Recipe("paper", n_samples=500_000, within_limits=False),
    "default": Recipe("default", n_samples=200_000, lr_final=1e-6, epochs=60, **_SHARED),
    "demo": Recipe("demo", n_samples=40_000, lr_final=1e-5, epochs=15, **_SHARED),
    "quick": Recipe("quick", n_samples=20_000, lr_final=1e-5, epochs=8, **{**_SHARED, "batch_size": 512}),
}


@dataclass(frozen=True)
class TrainResult:
    """A trained model and its training curve.

    ``history`` rows: epoch, train loss, validation RMSE of ``q_a`` [mm or mrad], learning rate,
    wall time [s].
    """

    model: LearnedSchema
    recipe: Recipe
    history: np.ndarray
    val_rmse: float  # [m or rad]
    val_max: float
    J_rel_error: float | None
    seconds: float
    data_source: str
    seed: int = 0
    extra: dict = field(default_factory=dict)


def _jacobian_column_scale(J: torch.Tensor) -> torch.Tensor:
    return J.pow(2).mean(dim=(0, 1)).sqrt().clamp_min(1e-12)


def train_schema(
    robot: Robot,
    model: LearnedSchema,
    recipe: Recipe | str = "default",
    data: Dataset | None = None,
    seed: int = 0,
    progress: bool = True,
    device: str | torch.device = "cpu",
    time_limit: float | None = None,
) -> TrainResult:
    """Train ``model`` on self-supervised labels (default) or on measured ``data``.

    Args:
        robot: the robot (its description gives the workspace and the labels).
        model: a fresh or pre-trained learned schema for ``robot``.
        recipe: a :class:`Recipe` or a name in :data:`RECIPES`.
        data: measured pairs (:func:`~pkpmp.learn.data.load_measured`); ``None`` for self-supervised.
        seed: seeds sampling, the split, initialisation order and shuffling.
        progress: show a tqdm progress bar (epoch, loss, validation RMSE in mm).
        device: where to train.
        time_limit: stop after this many seconds (the last finished epoch counts).

    Raises:
        PkpmpError: unknown recipe, a model for another robot, or too little data.
    """
    if isinstance(recipe, str):
        if recipe not in RECIPES:
            raise PkpmpError(f"unknown recipe {recipe!r}; valid: {', '.join(RECIPES)}")
        recipe = RECIPES[recipe]
    if model.robot.geometry_hash != robot.geometry_hash:
        raise PkpmpError(
            f"model was built for {model.robot.name} ({model.robot.geometry_hash}), "
            f"not {robot.name} ({robot.geometry_hash})"
        )
    seed = integer("seed", seed, lo=0, hi=2**63 - 1)
    if time_limit is not None:
        time_limit = number("time_limit", time_limit, lo=0.0, lo_open=True, unit="s")
    torch.manual_seed(seed)
    if data is None:
        data = self_supervised_dataset(robot, recipe.n_samples, seed=seed, within_limits=recipe.within_limits)
    elif (
        not isinstance(data, Dataset) or data.pose.shape[1:] != (robot.n_pose,) or data.q_a.shape[1:] != (robot.n_act,)
    ):
        raise ConfigError(
            f"data must be a Dataset of poses (N, {robot.n_pose}) and q_a (N, {robot.n_act}) for {robot.name} "
            "(load_measured or measured_dataset make one)"
        )
    train, val = data.split(recipe.val_fraction, seed)
    if len(train) < recipe.batch_size:
        recipe = replace(recipe, batch_size=max(8, len(train) // 4))
    model = model.to(device)
    dt = model.q_lo.dtype
    X, Y = train.pose.to(device, dt), train.q_a.to(device, dt)
    JY = train.J_inv.to(device, dt) if train.J_inv is not None and recipe.jac_weight > 0 else None
    col = None if JY is None else _jacobian_column_scale(JY)
    opt = torch.optim.Adam(model.parameters(), lr=recipe.lr, weight_decay=recipe.weight_decay)
    n_batches = math.ceil(len(X) / recipe.batch_size)
    total = recipe.epochs * n_batches
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=total, eta_min=recipe.lr_final)
    n_jac = max(1, int(recipe.batch_size * recipe.jac_fraction))
    gen = torch.Generator(device="cpu").manual_seed(seed)
    history = []
    t0 = time.perf_counter()
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=recipe.epochs, desc=f"train {model.kind}", unit="epoch", leave=True)
    for epoch in range(recipe.epochs):
        perm = torch.randperm(len(X), generator=gen).to(device)
        model.train()
        running = 0.0
        for b in range(n_batches):
            idx = perm[b * recipe.batch_size : (b + 1) * recipe.batch_size]
            x, y = X[idx], Y[idx]
            if JY is not None and col is not None:
                xj = x[:n_jac]
                q_j, J_pred = model.q_a_and_J_inv(xj.detach().requires_grad_(True), create_graph=True)
                q_rest = model.forward(x[n_jac:])
                q = torch.cat([q_j, q_rest])
                loss_J = (((J_pred - JY[idx[:n_jac]]) / col) ** 2).mean()
            else:
                q = model.forward(x)
                loss_J = torch.zeros((), dtype=dt, device=device)
            loss = model.loss_residual(q, y).pow(2).mean() + recipe.jac_weight * loss_J
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            running += loss.item()
        rmse, _ = _q_errors(model, val)
        elapsed = time.perf_counter() - t0
        history.append((epoch + 1, running / n_batches, rmse * 1e3, sched.get_last_lr()[0], elapsed))
        if bar is not None:
            bar.set_postfix(loss=f"{running / n_batches:.3g}", val_rmse_mm=f"{rmse * 1e3:.4f}")
            bar.update(1)
        if time_limit is not None and elapsed > time_limit:
            break
    if bar is not None:
        bar.close()
    model.eval()
    rmse, mx = _q_errors(model, val)
    jrel = None
    if val.J_inv is not None:
        jrel = _J_rel_error(model, val.pose, val.J_inv)
    return TrainResult(model, recipe, np.array(history), rmse, mx, jrel, time.perf_counter() - t0, data.source, seed)


def _q_errors(model: LearnedSchema, data: Dataset, chunk: int = 65536) -> tuple[float, float]:
    errs = []
    with torch.no_grad():
        for i in range(0, len(data), chunk):
            p = data.pose[i : i + chunk].to(model.q_lo.device)
            errs.append((model.q_a(p).cpu() - data.q_a[i : i + chunk]).abs())
    e = torch.cat(errs)
    return float(e.pow(2).mean().sqrt()), float(e.max())


def _J_rel_error(model: LearnedSchema, pose: torch.Tensor, J_true: torch.Tensor, chunk: int = 8192) -> float:
    """Median over samples of ``||J_pred - J||_F / ||J||_F``."""
    rel = []
    for i in range(0, len(pose), chunk):
        J = model.J_inv(pose[i : i + chunk].to(model.q_lo.device)).cpu()
        Jt = J_true[i : i + chunk]
        rel.append(torch.linalg.matrix_norm(J - Jt) / torch.linalg.matrix_norm(Jt))
    return float(torch.cat(rel).median())


@dataclass(frozen=True)
class Evaluation:
    """Errors of a schema against the analytic one [m or rad; J: relative Frobenius, median]."""

    rmse: float
    mae: float
    max: float
    J_rel_error: float
    n: int

    def row(self, scale: float) -> str:
        return (
            f"RMSE {self.rmse * scale:.4f}  MAE {self.mae * scale:.4f}  max {self.max * scale:.4f}  "
            f"J_inv rel {self.J_rel_error:.2e}  ({self.n} poses)"
        )


def evaluate_schema(robot: Robot, model: LearnedSchema, n: int = 20000, seed: int = 1, band: float = 0.0) -> Evaluation:
    """Compare with the analytic schema on seeded poses.

    Args:
        n: number of poses (>= 1).
        band: 0 for the training workspace; in ``(0, 10]`` for the band outside it: poses in the box
            widened by ``band`` times its half-range on each side, minus the box itself, and only
            those whose actuator coordinates stay inside the stroke.

    Raises:
        ConfigError: ``n`` or ``band`` out of range.
        LimitError: no pose of the band is inside the stroke.
    """
    n = integer("number of poses", n, lo=1)
    band = number("band", band, lo=0.0, hi=10.0)
    per_pose = robot.n_pose + 2 * robot.n_act + 2 * robot.n_act * robot.n_pose  # poses, q_a, J_inv twice
    check_memory(8 * per_pose * n * (4 if band > 0 else 1), f"evaluating on {n} poses", "use fewer poses")
    cf = geometric_schema(robot)
    half = (robot.workspace_upper - robot.workspace_lower) / 2
    if band > 0:
        T = sample_workspace(robot, 4 * n, seed=seed, margin=band * half)
        outside = ((T < robot.workspace_lower) | (T > robot.workspace_upper)).any(1)
        T = T[outside]
        q = cf.q_a(torch.as_tensor(T)).numpy()
        bad = {v.sample[0] for v in stroke_violations(robot, q)}
        T = T[[i for i in range(len(T)) if i not in bad]][:n]
        if len(T) == 0:
            raise LimitError(
                f"no pose of the band {band:g} x the half-range outside the workspace is inside the stroke; "
                "use a smaller band"
            )
    else:
        T = sample_workspace(robot, n, seed=seed)
    poses = torch.as_tensor(T)
    q_true, J = cf.q_a_and_J_inv(poses)
    with torch.no_grad():
        e = (model.q_a(poses) - q_true).abs()
    return Evaluation(float(e.pow(2).mean().sqrt()), float(e.mean()), float(e.max()), _J_rel_error(model, poses, J),
                      len(poses))  # fmt: skip


def write_curve(
    result: TrainResult, folder: str | Path, stem: str = "training", force: bool = False
) -> tuple[Path, Path]:
    """The training curve as CSV and PNG (like the paper's Fig. 2d / 4c).

    Raises:
        OutputError: a file exists that pkpmp did not write (without ``force``), or cannot be written.
    """
    folder = Path(folder)
    csv, png = folder / f"{stem}.csv", folder / f"{stem}.png"
    check_writable([csv, png], force=force)
    with atomic_write(csv, "w", force=force) as f:
        np.savetxt(
            f, result.history, delimiter=",", fmt="%.8g", header="epoch,train_loss,val_rmse_mm,lr,wall_s", comments=""
        )
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.6))
    epoch, rmse = result.history[:, 0], result.history[:, 2]
    if (rmse > 0).any():  # a log axis; a schema exact to rounding (learnable geometry on its own labels) is all 0
        ax.semilogy(epoch, rmse, label=f"{result.model.kind} validation RMSE")
    else:
        ax.plot(epoch, rmse, "o-", label=f"{result.model.kind} validation RMSE (exact to rounding)")
    ax.set(
        xlabel="epoch", ylabel="validation RMSE [mm]", title=f"{result.model.robot.name}: {result.recipe.name} recipe"
    )
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    save_figure(fig, png, force=force)
    return csv, png
