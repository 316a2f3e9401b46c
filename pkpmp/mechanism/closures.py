"""Loop closures between two frames of a Pinocchio model: their kinds, residuals and Jacobians.

- a **3-D closure** between frames ``a`` and ``b``: ``R_a^T (p_b - p_a) = 0``, the position of ``b`` in
  ``a`` (Pinocchio's ``PointAnchorConstraintModel`` between the frames' parent joints, at the frames'
  placements; its Jacobian is the exact derivative of that error);
- a **6-D closure**: ``log6(oMa^-1 oMb) = 0`` (``FrameAnchorConstraintModel``'s position error).

A closure may keep only some of its rows (``ClosureSpec.keep``, named by :data:`CLOSURE_ROWS`): an
over-constrained loop drawn by CAD (a planar loop whose axes are parallel only to the drawing's rounding)
has rows that are redundant by design but not numerically; keeping an independent subset gives the
mechanism the mobility it was designed with.

:func:`constraint_models` builds Pinocchio's constraint models (what :class:`~pkpmp.mechanism.mechanism.Mechanism`
evaluates in one ``getConstraintsJacobian`` call); :func:`frame_closure_residual` computes the same
equations from frame placements and frame Jacobians (models Pinocchio's constraint algorithms refuse:
mimic joints; calibration's trial geometries). ``tests/test_mechanisms.py`` checks both agree.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, overload

import numpy as np
import pinocchio as pin

__all__ = ["CLOSURE_ROWS", "ClosureSpec", "constraint_models", "frame_closure_residual"]

#: the rows of a closure's residual, in frame ``a``'s axes: the translation (a 3-D closure has only these) and,
#: for a 6-D closure, the rotation (``log6``'s linear and angular parts)
CLOSURE_ROWS = ("x", "y", "z", "rx", "ry", "rz")

_LOCAL = pin.ReferenceFrame.LOCAL
_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


@dataclass(frozen=True)
class ClosureSpec:
    """A closure between Pinocchio frames ``frame_a`` and ``frame_b``: ``"3d"`` (origins coincide)
    or ``"6d"`` (frames coincide); ``keep``: the indices (into :data:`CLOSURE_ROWS`) of the rows kept, in
    order (empty: all)."""

    frame_a: int
    frame_b: int
    kind: Literal["3d", "6d"]
    keep: tuple[int, ...] = ()

    @property
    def all_rows(self) -> int:
        """Rows of the closure's kind: 3 or 6."""
        return 3 if self.kind == "3d" else 6

    @property
    def rows(self) -> int:
        """Rows kept."""
        return len(self.keep) if self.keep else self.all_rows


def constraint_models(
    model: pin.Model, closures: tuple[ClosureSpec, ...]
) -> tuple[pin.StdVec_ConstraintModel, pin.StdVec_ConstraintData, list]:
    """Pinocchio constraint models of the closures (between the frames' parent joints, at the frames'
    placements), their data, and the typed views of that data the residuals are read from."""
    models, datas = pin.StdVec_ConstraintModel(), pin.StdVec_ConstraintData()
    for c in closures:
        fa, fb = model.frames[c.frame_a], model.frames[c.frame_b]
        kind = pin.PointAnchorConstraintModel if c.kind == "3d" else pin.FrameAnchorConstraintModel
        models.append(pin.ConstraintModel(kind(model, fa.parentJoint, fa.placement, fb.parentJoint, fb.placement)))
    for cm in models:
        datas.append(cm.createData())
    return models, datas, [cd.extract() for cd in datas]


@overload
def frame_closure_residual(
    model: pin.Model, data: pin.Data, closures: Sequence[ClosureSpec], jacobian: Literal[False] = ...
) -> tuple[np.ndarray, None]: ...


@overload
def frame_closure_residual(
    model: pin.Model, data: pin.Data, closures: Sequence[ClosureSpec], jacobian: Literal[True]
) -> tuple[np.ndarray, np.ndarray]: ...


@overload
def frame_closure_residual(
    model: pin.Model, data: pin.Data, closures: Sequence[ClosureSpec], jacobian: bool
) -> tuple[np.ndarray, np.ndarray | None]: ...


def frame_closure_residual(
    model: pin.Model, data: pin.Data, closures: Sequence[ClosureSpec], jacobian: bool = False
) -> tuple[np.ndarray, np.ndarray | None]:
    """The closure residuals (and Jacobian) of :class:`Mechanism` from the frame placements in ``data`` (after
    ``forwardKinematics`` and ``updateFramePlacements``; ``computeJointJacobians`` for the Jacobian): reads
    the model's current frame placements, so it serves calibration's changed geometries too."""
    m, d = model, data
    res, jac = [], []
    for c in closures:
        oMa, oMb = d.oMf[c.frame_a], d.oMf[c.frame_b]
        if c.kind == "3d":  # R_a^T (p_b - p_a); d/dq = R_a^T (v_b - v_a + (p_b - p_a) x w_a)
            gap = oMb.translation - oMa.translation
            res.append(oMa.rotation.T @ gap)
            if jacobian:
                Ja = pin.getFrameJacobian(m, d, c.frame_a, _LWA)
                Jb = pin.getFrameJacobian(m, d, c.frame_b, _LWA)
                jac.append(oMa.rotation.T @ (Jb[:3] - Ja[:3] + pin.skew(gap) @ Ja[3:]))
        else:
            aMb = oMa.inverse() * oMb
            res.append(pin.log6(aMb).vector)
            if jacobian:
                Ja = pin.getFrameJacobian(m, d, c.frame_a, _LOCAL)
                Jb = pin.getFrameJacobian(m, d, c.frame_b, _LOCAL)
                jac.append(pin.Jlog6(aMb) @ (Jb - aMb.inverse().action @ Ja))
        if c.keep:
            res[-1] = res[-1][list(c.keep)]
            if jacobian:
                jac[-1] = jac[-1][list(c.keep)]
    return np.concatenate(res), (np.concatenate(jac) if jacobian else None)
