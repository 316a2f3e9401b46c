"""Actuator-space references and their rates on a time grid (the paper's Eq. 7-8)."""

from __future__ import annotations

import torch

__all__ = ["min_jerk", "min_jerk_reference", "constant_reference"]


def min_jerk(t: torch.Tensor, tau: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Normalised minimum-jerk time base ``s(t)`` and ``ds/dt`` [1/s], held at 1 and 0 after ``tau``.

    ``s = 10 r^3 - 15 r^4 + 6 r^5`` and ``ds/dt = (30 r^2 - 60 r^3 + 30 r^4) / tau`` with
    ``r = clamp(t / tau, 0, 1)`` (the clamp is the definition of the time base beyond its
    duration, not a clip of user data).
    """
    if not tau > 0:
        raise ValueError(f"min-jerk duration tau must be positive, got {tau}")
    r = (t / tau).clamp(0.0, 1.0)
    s = r**3 * (10 - 15 * r + 6 * r**2)
    ds = r**2 * (30 - 60 * r + 30 * r**2) / tau
    return s, ds


def min_jerk_reference(q0: torch.Tensor, q_target: torch.Tensor, t: torch.Tensor, tau: float
                       ) -> tuple[torch.Tensor, torch.Tensor]:
    """``q_ref (steps, ..., n_act)`` and ``dq_ref`` from ``q0`` to ``q_target`` over ``tau`` [s].

    Args:
        q0, q_target: ``(..., n_act)`` start and goal actuator coordinates.
        t: ``(steps,)`` time grid [s].
    """
    s, ds = min_jerk(t, tau)
    shape = (-1,) + (1,) * q0.dim()
    delta = q_target - q0
    return q0 + s.reshape(shape) * delta, ds.reshape(shape) * delta


def constant_reference(q_target: torch.Tensor, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The target itself at every step (no time base), zero rate."""
    q = q_target.expand(len(t), *q_target.shape)
    return q, torch.zeros_like(q)
