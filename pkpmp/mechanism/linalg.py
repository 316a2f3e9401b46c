"""Rank-revealing linear algebra of mechanisms: independent rows (Gram-Schmidt), null spaces (SVD), and the
conditioning of ``J_inv``. One implementation each, for assembly, mobility, inference, closed-form
detection and calibration.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["independent_rows", "inverse_condition_number", "null_space"]


def independent_rows(A: np.ndarray, tol: float, first: Sequence[int] = (), floor: float | None = None) -> list[int]:
    """Indices (sorted) of a maximal set of linearly independent rows of ``A``, preferring ``first``.

    Greedy Gram-Schmidt (each projection done twice: "twice is enough", Kahan): rows are taken in the
    order ``first``, then the others in row order, and row ``a`` is kept when its part orthogonal to the
    rows kept before it exceeds ``tol * max(floor, |a|)``. ``floor`` defaults to the largest entry of ``A``
    (so a row much smaller than the matrix counts as zero: relative to the matrix for small rows, to the
    row itself for large ones); ``floor=0`` makes the test purely relative to each row.
    """
    A = np.asarray(A, dtype=float)
    order = list(first) + [i for i in range(len(A)) if i not in set(first)]
    scale = max(float(np.abs(A).max(initial=0.0)), 1e-300)
    base = scale if floor is None else floor
    basis: list[np.ndarray] = []
    kept = []
    for i in order:
        v = A[i] / scale
        for _ in range(2):
            for b in basis:
                v = v - (v @ b) * b
        n = float(np.linalg.norm(v))
        if n > tol * max(base, float(np.linalg.norm(A[i]))) / scale:
            basis.append(v / n)
            kept.append(i)
    return sorted(kept)


def null_space(A: np.ndarray, tol: float, n: int | None = None) -> np.ndarray:
    """``(n, k)`` orthonormal basis of the null space of ``A (m, n)``: the right singular vectors whose
    singular values are at most ``tol`` times the largest (all of them for an empty or zero ``A``)."""
    A = np.asarray(A, dtype=float)
    cols = A.shape[1] if n is None else n
    if A.shape[0] == 0:
        return np.eye(cols)
    _, s, Vt = np.linalg.svd(A)
    scale = s[0] if len(s) and s[0] > 0 else 1.0
    return Vt[int(np.sum(s > tol * scale)) :].T


def inverse_condition_number(
    J_inv: np.ndarray, characteristic_length: float, angular: np.ndarray | None = None
) -> np.ndarray:
    """Singularity proximity of ``J_inv``: ``sigma_min / sigma_max`` in ``[0, 1]``, 0 = singular.

    Rotation columns [m/rad] are divided by ``characteristic_length`` [m] (e.g. the platform
    radius, :attr:`pkpmp.robot.Robot.characteristic_length`) so that all columns have units of m/m. A
    non-finite ``J_inv`` gives NaN, an all-zero one 0.

    Args:
        J_inv: ``(..., n_act, n_pose)``.
        characteristic_length: length scale of rotations [m].
        angular: ``(n_pose,)`` bool, the rotation columns (:func:`pkpmp.mechanism.coordinates.angular_mask`);
            default: the last three of a 6-column ``J_inv``, none otherwise.
    """
    J = np.array(J_inv, dtype=float, copy=True)
    if angular is None:
        angular = np.arange(J.shape[-1]) >= 3 if J.shape[-1] == 6 else np.zeros(J.shape[-1], dtype=bool)
    J[..., np.asarray(angular, dtype=bool)] /= characteristic_length
    finite = np.isfinite(J).all(axis=(-1, -2))
    out = np.full(J.shape[:-2], np.nan)  # NaN where J_inv is not finite: LAPACK's SVD fails on it
    if finite.any():
        s = np.linalg.svd(J[finite], compute_uv=False)
        with np.errstate(invalid="ignore", divide="ignore"):
            out[finite] = np.where(s[..., 0] > 0, s[..., -1] / s[..., 0], 0.0)
    return out
