"""Training a PINN with learnable geometry from measured pairs: geometry first, then the residual network.

A few hundred noisy (tracker pose, actuator coordinate) pairs hold a few micrometres of information per
measurement; a 3 x 256 network trained from them learns noise. :class:`~pkpmp.learn.models.GeometryPINNSchema`
puts the machine's physics in the model (each leg's anchor, pivot and zero are parameters), and training runs
in two stages:

1. **geometry**: Levenberg-Marquardt on the 7 parameters per leg (anchor offset [m, output frame], pivot offset
   [m, reference frame], zero [m]) with the residual network at zero. The residual of leg ``i`` is
   ``q_i(T) - q_meas,i`` with ``q_i = l_i + s_i |R(T)(A_i + dA_i) + t(T) - (B_i + dB_i)|``, so its Jacobian is
   exact in closed form: ``s_i u_i^T R`` (anchor), ``-s_i u_i^T`` (pivot), ``1`` (zero), ``u_i`` the unit leg
   vector. The parameters' standard deviations are ``sigma sqrt(diag((J^T J)^-1))`` with ``sigma^2`` the residual
   variance (as ``pkpmp calibrate`` reports them);
2. **residual**: the network (last layer starting at zero, weight decay; its inputs each leg's length and the
   static force it carries, :class:`~pkpmp.learn.models.GeometryPINNSchema`) learns what geometry leaves (a
   screw-lead error, compliance) by AdamW on the training split, the geometry moving with it at
   :data:`GEOMETRY_LR` per step (a compliance that stage 1 absorbed into the geometry is given back); it is
   kept only if it lowers the held-out error by :data:`KEEP_GAIN`, otherwise the network stays at zero and the
   schema is the stage-1 geometry.

Self-supervised training of the other models is :func:`~pkpmp.learn.train.train_schema`, unchanged.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch

from pkpmp.errors import PkpmpError
from pkpmp.learn.data import Dataset
from pkpmp.learn.models import GeometryPINNSchema, build_model
from pkpmp.learn.train import RECIPES, TrainResult
from pkpmp.robot.description import Robot
from pkpmp.validation import integer

__all__ = ["GEOMETRY_LR", "KEEP_GAIN", "GeometryFit", "fit_geometry", "train_geometry_schema"]

#: the residual network is kept when it lowers the held-out RMSE by this fraction
KEEP_GAIN = 0.05
#: the geometry's step in stage 2 [m per step]: the residual and the geometry trade off (a compliance fitted by
#: geometry alone biases it), so the geometry keeps moving, slowly, while the residual learns
GEOMETRY_LR = 1e-6


@dataclass(frozen=True)
class GeometryFit:
    """The learned geometry: ``values`` and ``sigma`` per parameter ``names`` [m], the fit's RMS residual
    before and after [m or rad], its iterations and the Gauss-Newton matrix's condition number."""

    names: tuple[str, ...]
    values: np.ndarray
    sigma: np.ndarray
    rms_before: float
    rms_after: float
    iterations: int
    condition: float

    def summary(self, k: int = 4) -> list[str]:
        """The largest ``k`` corrections, each with its standard deviation, in micrometres."""
        order = np.argsort(-np.abs(self.values))[:k]
        return [f"{self.names[i]} {self.values[i] * 1e6:+.1f} +- {self.sigma[i] * 1e6:.1f} um" for i in order]


def _residual_and_jacobian(
    model: GeometryPINNSchema, pose: torch.Tensor, q: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """The geometric residual ``(N n,)`` and its exact Jacobian ``(N n, 7 n)`` in the parameter order anchor
    (x y z per leg), pivot (x y z per leg), zero (per leg)."""
    with torch.no_grad():
        R, t, _ = model.transform._platform_transform(model.transform._full(pose))
        A = model.anchor0 + model.d_anchor
        P = t.unsqueeze(-2) + A @ R.transpose(-1, -2)
        d = P - (model.pivot0 + model.d_pivot)
        length = torch.linalg.vector_norm(d, dim=-1)
        r = model.base0 + model.d_zero + model.sign * length - q  # (N, n)
        u = model.sign.unsqueeze(-1) * d / length.unsqueeze(-1)  # (N, n, 3)
        N, n = r.shape
        J = torch.zeros(N, n, 7 * n, dtype=r.dtype)
        legs = torch.arange(n)
        cols = 3 * legs[:, None] + torch.arange(3)  # (n, 3)
        J[:, legs[:, None], cols] = torch.einsum("Nnc,Nck->Nnk", u, R)  # d r / d dA = s u^T R
        J[:, legs[:, None], 3 * n + cols] = -u  # d r / d dB
        J[:, legs, 6 * n + legs] = 1.0  # d r / d dl
    return r.reshape(-1), J.reshape(N * n, 7 * n)


def fit_geometry(model: GeometryPINNSchema, data: Dataset, max_iter: int = 30) -> GeometryFit:
    """Stage 1 (module docstring): the geometry by Levenberg-Marquardt from ``data``, in place; the fit.

    Raises:
        PkpmpError: fewer measurements than parameters.
    """
    pose, q = data.pose.double(), data.q_a.double()
    n = model.robot.n_act
    if pose.shape[0] * n <= 7 * n:
        raise PkpmpError(f"{pose.shape[0]} pairs give {pose.shape[0] * n} measurements for {7 * n} geometry "
                         "parameters: measure at least 8 poses (hundreds are better)")  # fmt: skip
    names = tuple(
        [f"anchor {i + 1} {c}" for i in range(n) for c in "xyz"]
        + [f"pivot {i + 1} {c}" for i in range(n) for c in "xyz"]
        + [f"zero {i + 1}" for i in range(n)]
    )

    def get() -> torch.Tensor:
        return torch.cat(
            [model.d_anchor.detach().reshape(-1), model.d_pivot.detach().reshape(-1), model.d_zero.detach()]
        )

    def put(x: torch.Tensor) -> None:
        with torch.no_grad():
            model.d_anchor.copy_(x[: 3 * n].reshape(n, 3))
            model.d_pivot.copy_(x[3 * n : 6 * n].reshape(n, 3))
            model.d_zero.copy_(x[6 * n :])

    r, J = _residual_and_jacobian(model, pose, q)
    cost = float(r @ r)
    rms_before = float(r.pow(2).mean().sqrt())
    lam, it = 1e-3, 0
    for it in range(1, max_iter + 1):  # noqa: B007 (the count is reported)
        H, g = J.T @ J, J.T @ r
        x0 = get()
        accepted = False
        while lam < 1e12:
            step = torch.linalg.solve(H + lam * torch.diag(torch.diag(H).clamp_min(1e-18)), -g)
            put(x0 + step)
            r_new, J_new = _residual_and_jacobian(model, pose, q)
            if float(r_new @ r_new) < cost:
                accepted = True
                lam = max(lam / 10, 1e-12)
                break
            lam *= 10
        if not accepted:
            put(x0)
            break
        improvement = cost - float(r_new @ r_new)
        r, J, cost = r_new, J_new, float(r_new @ r_new)
        if improvement < 1e-12 * max(cost, 1e-30) or float(step.abs().max()) < 1e-12:
            break
    H = J.T @ J
    dof = max(1, r.numel() - H.shape[0])
    sigma2 = cost / dof
    cov = sigma2 * torch.linalg.pinv(H)
    eig = torch.linalg.eigvalsh(H)
    return GeometryFit(names, get().numpy(), cov.diagonal().clamp_min(0).sqrt().numpy(), rms_before,
                       float(r.pow(2).mean().sqrt()), it, float(eig[-1] / eig[0].clamp_min(1e-300)))  # fmt: skip


def _errors(model: GeometryPINNSchema, data: Dataset) -> tuple[float, float]:
    """RMS and largest ``|q_a - q_measured|`` over ``data`` [m or rad]."""
    with torch.no_grad():
        e = (model.q_a(data.pose.double()) - data.q_a.double()).abs()
    return float(e.pow(2).mean().sqrt()), float(e.max())


def _train_residual(
    model: GeometryPINNSchema, data: Dataset, scale: float, epochs: int, lr: float, weight_decay: float,
    val: Dataset, every: int = 10,
) -> tuple[list[tuple[int, float, float, float]], dict[str, torch.Tensor] | None]:  # fmt: skip
    """Full-batch AdamW on the residual network and, at :data:`GEOMETRY_LR` per step, the geometry with it (the
    loss in units of ``scale``, what geometry leaves). Returns ``(epoch, loss, val RMSE, val max)`` every
    ``every`` epochs, and the state (network and geometry) of the best held-out RMSE."""
    opt = torch.optim.AdamW([
        {"params": model.network_parameters(), "lr": lr, "weight_decay": weight_decay},
        {"params": model.geometry_parameters, "lr": GEOMETRY_LR, "weight_decay": 0.0},
    ])  # fmt: skip
    X, Y = data.pose.double(), data.q_a.double()
    out: list[tuple[int, float, float, float]] = []
    best, best_state = float("inf"), None
    for epoch in range(1, epochs + 1):
        loss = (((model.forward(X) - Y) / scale) ** 2).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if epoch % every == 0 or epoch == epochs:
            rmse, worst = _errors(model, val)
            out.append((epoch, float(loss.detach()), rmse, worst))
            if rmse < best:
                best, best_state = rmse, {k: v.detach().clone() for k, v in model.state_dict().items()}
    return out, best_state


def train_geometry_schema(
    robot: Robot,
    data: Dataset,
    seed: int = 0,
    hidden: tuple[int, ...] | None = None,
    residual_epochs: int = 1000,
    val_fraction: float = 0.2,
    lr: float = 3e-3,
    weight_decay: float = 0.3,
) -> TrainResult:
    """A :class:`~pkpmp.learn.models.GeometryPINNSchema` trained from measured ``data`` (module docstring): the
    geometry from every pair; the residual (with the geometry) on the training split, its epoch count chosen on
    the held-out ``val_fraction`` of the pairs, then trained again from the stage-1 geometry on every pair for
    that many epochs, kept if the held-out error fell by :data:`KEEP_GAIN`.

    Returns a :class:`~pkpmp.learn.train.TrainResult` (``val_rmse``: the held-out split's, with the residual as
    chosen) whose ``extra`` holds the geometry fit (:class:`GeometryFit` as ``"geometry"``), whether the residual
    was kept and the chosen epoch count.

    Raises:
        PkpmpError: a robot without length legs, or too few pairs.
    """
    residual_epochs = integer("residual epochs", residual_epochs, lo=0, hi=1_000_000)
    t0 = time.perf_counter()
    model = build_model(robot, "pinn_geometry", hidden=hidden, seed=seed)
    assert isinstance(model, GeometryPINNSchema)
    fresh = {k: v.clone() for k, v in model.net.state_dict().items()}
    train, val = data.split(val_fraction, seed)
    fit = fit_geometry(model, data)
    fitted = [p.detach().clone() for p in model.geometry_parameters]
    geometric_val, geometric_max = _errors(model, val)
    scale = max(fit.rms_after, 1e-12)  # the loss in units of what geometry leaves: O(1) at the start
    history = [(0, 1.0, geometric_val * 1e3, 0.0, time.perf_counter() - t0)]
    curve, best_state = (
        _train_residual(model, train, scale, residual_epochs, lr, weight_decay, val) if residual_epochs else ([], None)
    )
    history += [(e, loss, v * 1e3, lr, time.perf_counter() - t0) for e, loss, v, _ in curve]
    best_epoch, best, best_max = min(((e, v, m) for e, _, v, m in curve), key=lambda ev: ev[1],
                                     default=(0, geometric_val, geometric_max))  # fmt: skip
    kept = best < (1 - KEEP_GAIN) * geometric_val and best_state is not None
    model.net.load_state_dict(fresh)  # from the stage-1 geometry and a network at zero again
    with torch.no_grad():
        for p, v in zip(model.geometry_parameters, fitted):
            p.copy_(v)
    if kept:  # every pair, for the epochs the held-out split chose
        _train_residual(model, data, scale, best_epoch, lr, weight_decay, val, every=max(1, best_epoch))
    model.eval()
    recipe = RECIPES["quick"].with_overrides(
        name="geometry", n_samples=max(len(data), 10), epochs=max(1, residual_epochs), lr=lr, lr_final=lr,
        weight_decay=weight_decay, jac_weight=0.0,
    )  # fmt: skip
    extra = {"geometry": fit, "residual_kept": kept, "residual_epochs": best_epoch, "geometric_val_rmse": geometric_val}
    val_rmse, val_max = (best, best_max) if kept else (geometric_val, geometric_max)
    return TrainResult(model, recipe, np.array(history), val_rmse, val_max, None,
                       time.perf_counter() - t0, data.source, seed, extra=extra)  # fmt: skip
