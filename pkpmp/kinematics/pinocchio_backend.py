"""Ground-truth kinematics of any closed-loop mechanism through Pinocchio 4.

Facts of Pinocchio 4.1 relied on here (checked in ``tests/test_kinematics.py``):

- Loop closures are ``pin.PointAnchorConstraintModel(model, joint1, placement1, joint2,
  placement2)``; after ``forwardKinematics`` + ``computeJointJacobians`` and each
  constraint's ``calc``, ``constraint_data.constraint_position_error`` is the 3-D gap
  between the two points and ``pin.getConstraintsJacobian`` (with the models wrapped
  in ``pin.ConstraintModel`` inside a ``pin.StdVec_ConstraintModel``) is its derivative
  with respect to the velocity vector.
- Frame Jacobians are taken in ``LOCAL_WORLD_ALIGNED`` (origin of the frame, world axes):
  their linear rows are the world velocity of the frame origin.
- The pose-chain joints have velocity = pose-coordinate rate, so pose columns of any
  Jacobian are ``d/dT`` directly (Euler rates, no ``E(rpy)`` needed).

Methods:

- :meth:`PinocchioKinematics.assemble` -- Newton on the constraint residual over the leg
  joints for a fixed pose: gives ``q_a`` and the passive joints.
- :meth:`PinocchioKinematics.J_inv_frames` -- anchor-frame Jacobians (length and rotary legs).
- :meth:`PinocchioKinematics.J_inv_constraints` -- constraint Jacobian and the implicit
  function theorem: ``Jc[:, legs] dq_legs = -Jc[:, pose] dT`` (any mechanism).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from pkpmp.kinematics.legs import leg_geometry
from pkpmp.robot.description import Robot

__all__ = ["Assembly", "PinocchioKinematics"]

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


@dataclass(frozen=True)
class Assembly:
    """Result of assembling the mechanism at given poses (leading batch axes kept).

    Attributes:
        q: ``(..., nq)`` full Pinocchio configurations.
        q_a: ``(..., n_act)`` actuator coordinates [m or rad].
        residual: ``(...,)`` largest closure gap [m].
        converged: ``(...,)`` residual below tolerance.
        iterations: ``(...,)`` Newton iterations used.
        in_stroke: ``(...,)`` every actuator coordinate inside its stroke (a converged
            assembly on another branch, e.g. a leg pointing backwards, is not).
    """

    q: np.ndarray
    q_a: np.ndarray
    residual: np.ndarray
    converged: np.ndarray
    iterations: np.ndarray
    in_stroke: np.ndarray


class PinocchioKinematics:
    """Pinocchio backend for one robot (not thread-safe: it owns one ``pin.Data``)."""

    def __init__(self, robot: Robot):
        self.robot = robot
        self.model = robot.model
        self.data = self.model.createData()
        m = self.model
        self._constraints = pin.StdVec_ConstraintModel()
        for leg in robot.legs:
            tip, anc = m.frames[leg.tip_frame_id], m.frames[leg.anchor_frame_id]
            c = pin.PointAnchorConstraintModel(m, tip.parentJoint, tip.placement, anc.parentJoint, anc.placement)
            self._constraints.append(pin.ConstraintModel(c))
        self._cdatas = pin.StdVec_ConstraintData()
        for c in self._constraints:
            self._cdatas.append(c.createData())
        self._leg_v = robot.leg_idx_v
        self._leg_q = robot.leg_idx_q
        self._pose_v = robot.pose_idx_v
        self._pose_q = robot.pose_idx_q
        self._act_q = robot.actuator_idx_q
        self._act_rows = np.array([list(self._leg_v).index(v) for v in robot.actuator_idx_v])
        self._q_seed = robot.neutral_configuration()

    # --- low level ------------------------------------------------------------------------
    def _update(self, q: np.ndarray) -> None:
        pin.forwardKinematics(self.model, self.data, q)
        pin.computeJointJacobians(self.model, self.data, q)
        pin.updateFramePlacements(self.model, self.data)
        for c, cd in zip(self._constraints, self._cdatas):
            c.calc(self.model, self.data, cd)

    def _residual(self) -> np.ndarray:
        return np.concatenate([cd.extract().constraint_position_error for cd in self._cdatas])

    def constraint_jacobian(self) -> np.ndarray:
        """``(3 n_closures, nv)`` constraint Jacobian at the last updated configuration."""
        return pin.getConstraintsJacobian(self.model, self.data, self._constraints, self._cdatas)

    def _assemble_one(self, pose, q_seed, tol, max_iter):
        q = q_seed.copy()
        q[self._pose_q] = pose
        it = 0
        for it in range(max_iter + 1):  # noqa: B007 -- `it` is the iteration count on exit
            self._update(q)
            r = self._residual()
            if not np.all(np.isfinite(r)):
                break
            if np.max(np.abs(r)) < tol or it == max_iter:
                break
            J = self.constraint_jacobian()[:, self._leg_v]
            dq = np.linalg.lstsq(J, -r, rcond=None)[0]
            q[self._leg_q] += dq
        res = float(np.max(np.abs(r))) if np.all(np.isfinite(r)) else np.inf
        return q, res, it

    # --- public ---------------------------------------------------------------------------
    def assemble(
        self, pose: np.ndarray, q_seed: np.ndarray | None = None, tol: float = 1e-12, max_iter: int = 50
    ) -> Assembly:
        """Solve the loop closures for the leg joints at fixed poses (Newton, least squares).

        Args:
            pose: ``(..., n_pose)`` platform poses [m, rad].
            q_seed: ``(nq,)`` or ``(..., nq)`` starting configurations; default: leg joints
                at zero (the URDF's home-aligned configuration).
            tol: convergence tolerance on the largest closure gap [m].
            max_iter: Newton iteration limit.
        """
        pose = np.asarray(pose, dtype=float)
        batch = pose.shape[:-1]
        flat = pose.reshape(-1, pose.shape[-1])
        seeds = np.broadcast_to(
            self._q_seed if q_seed is None else np.asarray(q_seed, float), (*batch, self.model.nq)
        ).reshape(-1, self.model.nq)
        qs, res, its = [], [], []
        for T, qs0 in zip(flat, seeds):
            q, r, it = self._assemble_one(T, qs0, tol, max_iter)
            qs.append(q)
            res.append(r)
            its.append(it)
        q = np.array(qs).reshape(*batch, self.model.nq)
        residual = np.array(res).reshape(batch)
        q_a = q[..., self._act_q] + self.robot.actuator_offsets
        r = self.robot
        in_stroke = np.all((q_a >= r.stroke_lower) & (q_a <= r.stroke_upper), axis=-1)
        return Assembly(q, q_a, residual, residual < tol * 10, np.array(its).reshape(batch), in_stroke)

    def J_inv_constraints(self, q: np.ndarray) -> np.ndarray:
        """``dq_a/dT`` by the implicit function theorem on the constraint Jacobian.

        Args:
            q: ``(..., nq)`` assembled configurations (from :meth:`assemble`).

        Returns:
            ``(..., n_act, n_pose)``.
        """
        q = np.asarray(q, dtype=float)
        flat = q.reshape(-1, self.model.nq)
        out = np.empty((len(flat), self.robot.n_act, self.robot.n_pose))
        for k, qk in enumerate(flat):
            self._update(qk)
            Jc = self.constraint_jacobian()
            X = np.linalg.lstsq(Jc[:, self._leg_v], -Jc[:, self._pose_v], rcond=None)[0]
            out[k] = X[self._act_rows]
        return out.reshape(*q.shape[:-1], self.robot.n_act, self.robot.n_pose)

    def J_inv_frames(self, q: np.ndarray) -> np.ndarray:
        """``dq_a/dT`` from anchor-frame (and elbow) Jacobians in ``LOCAL_WORLD_ALIGNED``.

        Length leg: ``u^T J_anchor`` with ``u`` the unit vector pivot -> anchor.
        Rotary leg: ``w^T J_anchor / (w^T J_elbow[:, motor])`` with ``w = P_anchor - elbow``.

        Raises:
            KinematicsError: a leg is in neither family (use :meth:`J_inv_constraints`).
        """
        q = np.asarray(q, dtype=float)
        flat = q.reshape(-1, self.model.nq)
        geos = [leg_geometry(self.robot, leg) for leg in self.robot.legs]
        out = np.empty((len(flat), self.robot.n_act, self.robot.n_pose))
        m, d = self.model, self.data
        for k, qk in enumerate(flat):
            self._update(qk)
            for i, (leg, geo) in enumerate(zip(self.robot.legs, geos)):
                p_anchor = d.oMf[leg.anchor_frame_id].translation
                J_anchor = pin.getFrameJacobian(m, d, leg.anchor_frame_id, _LWA)[:3, self._pose_v]
                if geo.kind == "length":
                    v = p_anchor - d.oMi[leg.joint_ids[0]].translation
                    out[k, i] = (v / np.linalg.norm(v)) @ J_anchor
                else:
                    w = p_anchor - d.oMi[geo.elbow_joint_id].translation
                    J_elbow = pin.getJointJacobian(m, d, geo.elbow_joint_id, _LWA)[:3]
                    motor_v = m.joints[leg.joint_ids[0]].idx_v
                    out[k, i] = (w @ J_anchor) / (w @ J_elbow[:, motor_v])
        return out.reshape(*q.shape[:-1], self.robot.n_act, self.robot.n_pose)

    def anchors_world(self, pose: np.ndarray) -> np.ndarray:
        """Platform anchor positions ``(..., n_legs, 3)`` [m] from Pinocchio's frames."""
        pose = np.asarray(pose, dtype=float)
        flat = pose.reshape(-1, pose.shape[-1])
        out = np.empty((len(flat), len(self.robot.legs), 3))
        for k, T in enumerate(flat):
            q = self._q_seed.copy()
            q[self._pose_q] = T
            pin.framesForwardKinematics(self.model, self.data, q)
            for i, leg in enumerate(self.robot.legs):
                out[k, i] = self.data.oMf[leg.anchor_frame_id].translation
        return out.reshape(*pose.shape[:-1], len(self.robot.legs), 3)
