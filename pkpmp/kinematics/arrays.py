"""The few array operations the safety margins need, for torch tensors and for numpy arrays.

Margins are written once against this namespace (``xp``): the batched tensor form (any batch, device,
autograd and forward-mode differentiation) and the numpy form for a handful of poses on the CPU, where
eager torch's per-operation dispatch and not arithmetic is the cost (``benchmarks/safety.py``), as in the
PMP engine's one-robot loop. ``tests/test_safety.py`` proves both give the same margins.
"""

from __future__ import annotations

from typing import Any, TypeAlias

import numpy as np
import pinocchio as pin
import torch

from pkpmp.kinematics.pose import euler_rate_to_angular_velocity, rotation_from_rpy

__all__ = ["NumpyOps", "Ops", "TorchOps"]

Array = Any


class TorchOps:
    """Torch tensors."""

    @staticmethod
    def cross(a: Array, b: Array) -> Array:
        a, b = torch.broadcast_tensors(a, b)
        return torch.linalg.cross(a, b, dim=-1)

    @staticmethod
    def dot(a: Array, b: Array) -> Array:
        """``(a * b).sum(-1)`` with broadcasting; einsum is 2-3x faster for a last axis of 3."""
        shape = torch.broadcast_shapes(a.shape, b.shape)
        return torch.einsum("...i,...i->...", a.broadcast_to(shape), b.broadcast_to(shape))

    atan2 = staticmethod(torch.atan2)
    sqrt = staticmethod(torch.sqrt)
    where = staticmethod(torch.where)
    minimum = staticmethod(torch.minimum)
    einsum = staticmethod(torch.einsum)
    full_like = staticmethod(torch.full_like)
    zeros_like = staticmethod(torch.zeros_like)
    broadcast_to = staticmethod(torch.broadcast_to)

    @staticmethod
    def cat(xs: list[Array]) -> Array:
        return torch.cat(xs, -1)

    @staticmethod
    def stack(xs: list[Array]) -> Array:
        return torch.stack(xs, -1)

    @staticmethod
    def clip(x: Array, lo: float | None = None, hi: float | None = None) -> Array:
        return torch.clamp(x, lo, hi)

    @staticmethod
    def amin(x: Array, axis: int) -> Array:
        return x.amin(axis)

    @staticmethod
    def mean(x: Array, axis: int) -> Array:
        return x.mean(axis, keepdim=True)

    @staticmethod
    def svdvals(x: Array) -> Array:
        return torch.linalg.svdvals(x)

    @staticmethod
    def solve(a: Array, b: Array) -> Array:
        """NaN for a singular system (never raises)."""
        x, info = torch.linalg.solve_ex(a, b)
        return torch.where((info == 0)[..., None, None], x, torch.full_like(x, torch.nan))

    rotation = staticmethod(rotation_from_rpy)
    euler_rate = staticmethod(euler_rate_to_angular_velocity)


class NumpyOps:
    """Numpy arrays (float64, CPU)."""

    @staticmethod
    def cross(a: Array, b: Array) -> Array:  # np.cross spends most of its time moving axes
        a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
        b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
        out = np.empty(np.broadcast_shapes(a.shape, b.shape))
        out[..., 0] = a1 * b2 - a2 * b1
        out[..., 1] = a2 * b0 - a0 * b2
        out[..., 2] = a0 * b1 - a1 * b0
        return out

    @staticmethod
    def dot(a: Array, b: Array) -> Array:
        return (a * b).sum(-1)

    atan2 = staticmethod(np.arctan2)
    sqrt = staticmethod(np.sqrt)
    where = staticmethod(np.where)
    minimum = staticmethod(np.minimum)
    full_like = staticmethod(np.full_like)
    zeros_like = staticmethod(np.zeros_like)
    broadcast_to = staticmethod(np.broadcast_to)

    @staticmethod
    def einsum(spec: str, *xs: Array) -> Array:
        return np.einsum(spec, *xs, optimize=False)

    @staticmethod
    def cat(xs: list[Array]) -> Array:
        return np.concatenate(xs, -1)

    @staticmethod
    def stack(xs: list[Array]) -> Array:
        return np.stack(xs, -1)

    @staticmethod
    def clip(x: Array, lo: float | None = None, hi: float | None = None) -> Array:  # np.clip's wrappers are slow
        if lo is not None:
            x = np.maximum(x, lo)
        return x if hi is None else np.minimum(x, hi)

    @staticmethod
    def amin(x: Array, axis: int) -> Array:
        return x.min(axis)

    @staticmethod
    def mean(x: Array, axis: int) -> Array:
        return x.mean(axis, keepdims=True)

    @staticmethod
    def svdvals(x: Array) -> Array:
        return np.linalg.svd(x, compute_uv=False)

    @staticmethod
    def solve(a: Array, b: Array) -> Array:
        """NaN for a singular system (never raises)."""
        try:
            return np.linalg.solve(a, b)
        except np.linalg.LinAlgError:
            out = np.full(np.broadcast_shapes(a.shape[:-1], b.shape[:-2] + (a.shape[-1],)) + b.shape[-1:], np.nan)
            for idx in np.ndindex(a.shape[:-2]):
                try:
                    out[idx] = np.linalg.solve(a[idx], b[idx])
                except np.linalg.LinAlgError:
                    pass
            return out

    @staticmethod
    def rotation(rpy: Array) -> Array:
        flat = rpy.reshape(-1, 3)
        return np.stack([pin.rpy.rpyToMatrix(*r) for r in flat]).reshape(*rpy.shape[:-1], 3, 3)

    @staticmethod
    def euler_rate(rpy: Array) -> Array:
        flat = rpy.reshape(-1, 3)
        return np.stack([pin.rpy.computeRpyJacobian(r, pin.WORLD) for r in flat]).reshape(*rpy.shape[:-1], 3, 3)


#: either namespace (the margins are written once against it; duck-typed: the two libraries' signatures differ)
Ops: TypeAlias = Any
