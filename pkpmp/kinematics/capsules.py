"""Distances between capsules (segments swept by a sphere), batched in torch, and coal as their reference.

:func:`segment_distance` is the closest-point computation of Ericson, *Real-Time Collision Detection*
(2005), section 5.1.9, written with ``torch.where`` instead of branches so that a batch of segment
pairs runs as a few tensor operations (and autograd gives the gradient, almost everywhere). A capsule
pair's clearance is the segment distance minus both radii. :func:`coal_capsule_distance` computes the
same clearance with coal 3 (``pin.GeometryModel`` + ``pin.computeDistances``) for the tests and the
benchmark; coal's ``Capsule(radius, lz)`` is centred on its frame and aligned with its ``z`` axis.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from pkpmp.kinematics.arrays import Ops, TorchOps

__all__ = ["coal_capsule_distance", "segment_distance"]

Array = Any

_EPS = 1e-18


def segment_distance(p1: Array, q1: Array, p2: Array, q2: Array, xp: Ops = TorchOps) -> Array:
    """Smallest distance between segments ``p1 q1`` and ``p2 q2`` (``(..., 3)`` each, broadcast) [m]: torch
    tensors, or numpy arrays with ``xp=NumpyOps``.

    A segment of zero length is a point. The result is differentiable wherever the closest points are
    unique and apart (``sqrt`` is taken of the squared distance plus 1e-30, so touching segments give a
    finite gradient).
    """
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2

    dot = xp.dot
    a, e = dot(d1, d1), dot(d2, d2)
    b, c, f = dot(d1, d2), dot(d1, r), dot(d2, r)
    a_ok, e_ok = a > _EPS, e > _EPS
    a_s, e_s = xp.clip(a, _EPS), xp.clip(e, _EPS)
    denom = a * e - b * b
    zero = xp.zeros_like(denom)
    # general case: s on the infinite lines, clamped to the first segment (parallel lines: s = 0)
    s = xp.where(denom > _EPS * (a_s * e_s), xp.clip((b * f - c * e) / xp.clip(denom, _EPS), 0, 1), zero)
    t = (b * s + f) / e_s
    # t outside [0, 1]: clamp it and recompute s for that end of the second segment
    s = xp.where(t < 0, xp.clip(-c / a_s, 0, 1), xp.where(t > 1, xp.clip((b - c) / a_s, 0, 1), s))
    t = xp.clip(t, 0, 1)
    # degenerate segments (points)
    s = xp.where(a_ok, s, zero)
    t = xp.where(a_ok, t, xp.clip(f / e_s, 0, 1))
    s = xp.where(e_ok, s, xp.clip(-c / a_s, 0, 1))
    t = xp.where(e_ok, t, zero)
    s = xp.where(a_ok | e_ok, s, zero)
    gap = p1 + s[..., None] * d1 - (p2 + t[..., None] * d2)
    return xp.sqrt(dot(gap, gap) + 1e-30)


def coal_capsule_distance(
    segments_a: np.ndarray, radius_a: float, segments_b: np.ndarray, radius_b: float
) -> np.ndarray:
    """Clearance between capsule pairs computed by coal through Pinocchio's geometry model (the reference).

    Args:
        segments_a: ``(n, 2, 3)`` segment end points of the first capsules [m].
        segments_b: ``(n, 2, 3)`` segment end points of the second capsules [m].
        radius_a: the first capsules' radius [m].
        radius_b: the second capsules' radius [m].

    Returns:
        ``(n,)`` clearances [m] (negative: penetration depth as coal reports it).
    """
    import coal  # type: ignore[import-untyped]
    import pinocchio as pin

    out = np.empty(len(segments_a))
    model = pin.Model()
    data = model.createData()
    for k, (sa, sb) in enumerate(zip(np.asarray(segments_a, float), np.asarray(segments_b, float))):
        geom = pin.GeometryModel()
        for i, (seg, radius) in enumerate(((sa, radius_a), (sb, radius_b))):
            axis = seg[1] - seg[0]
            length = float(np.linalg.norm(axis))
            z = axis / length if length > 0 else np.array([0.0, 0.0, 1.0])
            x = np.cross(z, [1.0, 0.0, 0.0])
            if np.linalg.norm(x) < 1e-6:
                x = np.cross(z, [0.0, 1.0, 0.0])
            x /= np.linalg.norm(x)
            R = np.column_stack([x, np.cross(z, x), z])
            placement = pin.SE3(R, (seg[0] + seg[1]) / 2)
            geom.addGeometryObject(pin.GeometryObject(f"capsule{i}", 0, placement, coal.Capsule(radius, length)))
        geom.addCollisionPair(pin.CollisionPair(0, 1))
        gdata = pin.GeometryData(geom)
        pin.updateGeometryPlacements(model, data, geom, gdata, pin.neutral(model))
        pin.computeDistances(geom, gdata)
        out[k] = gdata.distanceResults[0].min_distance
    return out
