"""A mechanism's frames, closure gaps and task as CasADi expressions of its joint values.

Built from the **Pinocchio model's own joint placements, joint axes and frame placements** (no second,
hand-written geometry), for the CasADi forward kinematics (:mod:`pkpmp.kinematics.casadi_fk`) and the C export's
generic path (:mod:`pkpmp.codegen.expressions`), which choose different unknowns from the same equations:

- each moving joint's value is a symbol the caller gives (by velocity index) or its value in a reference
  configuration (home); a continuous joint's value is its angle (Pinocchio stores ``(cos, sin)``); a
  spherical joint turns by ``exp(w)`` from its reference rotation, ``w``'s components symbols or 0;
- a 3-D closure: ``R_a^T (p_b - p_a)`` (``b``'s origin in frame ``a``, as on the Pinocchio path);
- a 6-D closure: ``R_a^T (p_b - p_a)`` and ``vee(R_a^T R_b - R_b^T R_a) / 2`` -- Pinocchio's ``log6(aMb)`` to
  first order (the same zero set, the same Jacobian there), so the rank analysis of the Pinocchio path applies;
- the task: a pose chain's joint values, or each output frame in its reference frame, ``[x y z]`` and
  ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (``pin.rpy``'s convention) read by ``atan2``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import casadi as ca
import numpy as np
import pinocchio as pin

from pkpmp.errors import KinematicsError
from pkpmp.mechanism.joints import joint_axis_local, joint_kind
from pkpmp.mechanism.mechanism import Mechanism

__all__ = ["SymbolicMechanism"]

#: joint kinds the expression builder knows
_KINDS = ("revolute", "continuous", "prismatic", "spherical")


def _exp3(w: Any) -> Any:
    """Rotation matrix of a rotation vector (symbolic), smooth through 0: ``sin(t)/t`` and
    ``(1 - cos t)/t^2 = sinc(t/2)^2 / 2`` with ``t = sqrt(w.w + 1e-200)``."""
    t = ca.sqrt(ca.dot(w, w) + 1e-200)
    K = ca.vertcat(ca.horzcat(0, -w[2], w[1]), ca.horzcat(w[2], 0, -w[0]), ca.horzcat(-w[1], w[0], 0))
    half = ca.sin(t / 2) / (t / 2)
    return ca.DM.eye(3) + (ca.sin(t) / t) * K + 0.5 * half**2 * (K @ K)


def _rot(axis: np.ndarray, angle: Any) -> Any:
    """Rodrigues rotation about a unit axis (numeric) by a symbolic angle."""
    K = ca.DM([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return ca.DM.eye(3) + ca.sin(angle) * K + (1 - ca.cos(angle)) * (K @ K)


class SymbolicMechanism:
    """The frames of ``mech``'s model as expressions of the symbols in ``values`` (velocity index -> ``SX``).

    Args:
        mech: the mechanism (closures, outputs, pose chain).
        values: a symbol (or number) per velocity index; the others keep their value in ``q_ref``.
        q_ref: the reference configuration (home): the values of the joints not in ``values``, and the rotation
            a spherical joint's ``w`` turns from.

    Raises:
        KinematicsError: a joint type the builder does not know (mimic: the Pinocchio path handles it).
    """

    def __init__(self, mech: Mechanism, values: Mapping[int, Any], q_ref: np.ndarray):
        m = self.model = mech.model
        self.mech, self.values, self.q_ref = mech, dict(values), np.asarray(q_ref, dtype=float)
        self.kinds = {j: joint_kind(m, j) for j in range(1, m.njoints) if m.joints[j].nv > 0}
        for j, kind in self.kinds.items():
            if kind not in _KINDS:
                raise KinematicsError(f"joint {m.names[j]!r} is {m.joints[j].shortname()}; the CasADi expressions "
                                      "build revolute, continuous, prismatic and spherical joints only")  # fmt: skip
        self.R_ref = {j: pin.Quaternion(self.q_ref[m.joints[j].idx_q : m.joints[j].idx_q + 4]).matrix()
                      for j, kind in self.kinds.items() if kind == "spherical"}  # fmt: skip
        self._placements: dict[int, tuple[Any, Any]] = {0: (ca.DM.eye(3), ca.DM.zeros(3))}

    def reference_value(self, j: int) -> float:
        """A 1-DoF joint's value in ``q_ref`` (a continuous joint's angle)."""
        iq = self.model.joints[j].idx_q
        if self.kinds.get(j) == "continuous":
            return float(np.arctan2(self.q_ref[iq + 1], self.q_ref[iq]))
        return float(self.q_ref[iq])

    def joint_value(self, j: int) -> Any:
        v = self.model.joints[j].idx_v
        return self.values[v] if v in self.values else self.reference_value(j)

    def oMi(self, j: int) -> tuple[Any, Any]:
        """Joint ``j``'s placement in the world: ``(R (3, 3), t (3,))``."""
        if j in self._placements:
            return self._placements[j]
        m = self.model
        R0, t0 = self.oMi(m.parents[j])
        M = m.jointPlacements[j]
        R, t = R0 @ ca.DM(M.rotation), R0 @ ca.DM(M.translation) + t0
        if j in self.R_ref:
            v = m.joints[j].idx_v
            w = ca.vertcat(*[self.values.get(v + i, 0.0) for i in range(3)])
            R = R @ ca.DM(self.R_ref[j]) @ _exp3(w)
        elif m.joints[j].nv:
            axis = joint_axis_local(m, j)
            if self.kinds[j] != "prismatic":
                R = R @ _rot(axis, self.joint_value(j))
            else:
                t = t + R @ (ca.DM(axis) * self.joint_value(j))
        self._placements[j] = (R, t)
        return R, t

    def oMf(self, fid: int) -> tuple[Any, Any]:
        """Frame ``fid``'s placement in the world."""
        f = self.model.frames[fid]
        R, t = self.oMi(f.parentJoint)
        return R @ ca.DM(f.placement.rotation), R @ ca.DM(f.placement.translation) + t

    def closure_gaps(self) -> Any:
        """The stacked closure residual (every closure's kept rows, in :class:`Mechanism`'s order)."""
        gaps = []
        for c in self.mech.closures:
            (Ra, pa), (Rb, pb) = self.oMf(c.frame_a), self.oMf(c.frame_b)
            gap = Ra.T @ (pb - pa)
            if c.kind == "6d":
                S = Ra.T @ Rb
                gap = ca.vertcat(gap, 0.5 * ca.vertcat(S[2, 1] - S[1, 2], S[0, 2] - S[2, 0], S[1, 0] - S[0, 1]))
            gaps += [gap[i] for i in (c.keep or range(c.all_rows))]
        return ca.vertcat(*gaps)

    def task(self) -> Any:
        """The task coordinates: the pose chain's joint values, else the outputs' coordinates, stacked."""
        if self.mech.task_joints:
            return ca.vertcat(*[self.joint_value(j) for j in self.mech.task_joints])
        parts = []
        for o in self.mech.outputs:
            (Rr, pr), (Ro, po) = self.oMf(o.reference), self.oMf(o.frame)
            R, t = Rr.T @ Ro, Rr.T @ (po - pr)
            rpy = [ca.atan2(R[2, 1], R[2, 2]), ca.atan2(-R[2, 0], ca.sqrt(R[0, 0] ** 2 + R[1, 0] ** 2)),
                   ca.atan2(R[1, 0], R[0, 0])]  # fmt: skip
            full = ca.vertcat(t, *rpy)
            parts += [full[i] for i in o.coordinates]
        return ca.vertcat(*parts)
