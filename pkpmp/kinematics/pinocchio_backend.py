"""Ground-truth kinematics of any closed-loop mechanism through Pinocchio 4, and a body schema.

:class:`PinocchioKinematics` solves the mechanism's equations (:class:`pkpmp.mechanism.Mechanism`:
3-D and 6-D closures, the task, held joints):

- :meth:`PinocchioKinematics.assemble` -- inverse kinematics: Newton on the closures *and the task*
  for given task poses; gives the full configuration, hence ``q_a`` and every passive joint;
- :meth:`PinocchioKinematics.J_inv_constraints` -- ``dq_a/dT`` by the implicit function theorem on
  the closure and task Jacobians (any mechanism, rank-deficient ones included);
- :meth:`PinocchioKinematics.J_inv_frames` -- platform robots only: anchor-frame Jacobians in
  ``LOCAL_WORLD_ALIGNED`` (length and rotary legs), an independent second method;
- :meth:`q_a`, :meth:`J_inv`, :meth:`q_a_and_J_inv` -- the body-schema protocol (batched torch), so
  ``run_pmp(PinocchioKinematics(robot), ...)`` drives any mechanism; each call is warm-started from the
  previous solution of the same sample (a PMP step moves a little), and :meth:`pose_kernel` gives the
  one-robot PMP loop the same, warm-started, for one pose in numpy.

A pose that cannot be assembled (outside the reachable set, or a Newton that does not converge) gives
NaN ``q_a`` and ``J_inv``: kernels do not branch on values, the PMP guard stops such a sample.

Facts of Pinocchio 4.1 relied on are listed in :mod:`pkpmp.mechanism.mechanism`; ``LOCAL_WORLD_ALIGNED``
frame Jacobians have the world velocity of the frame origin as linear rows (``J_inv_frames``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
import torch

from pkpmp.kinematics.legs import leg_geometry
from pkpmp.kinematics.schema import PoseKernel
from pkpmp.robot.description import Robot

__all__ = ["ASSEMBLED", "SCHEMA_TOL", "Assembly", "PinocchioKinematics"]

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED

#: largest closure and task residual of an assembled configuration [m, rad]
ASSEMBLED = 1e-10
#: Newton tolerance of the body-schema evaluations [m, rad]: the residual is a length, and a joint turns by about
#: residual / lever, so 1e-11 m leaves ``q_a`` within about 1e-10 of the exact assembly on links of 0.1 m (1e-10
#: m left 1.1e-9 rad on the five-bar: ``tests/test_codegen.py`` compares against the generated C, which solves to
#: rounding); a warm-started chord step reaches it in one or two iterations along a PMP trajectory
SCHEMA_TOL = 1e-11


@dataclass(frozen=True)
class Assembly:
    """Result of assembling the mechanism at given poses (leading batch axes kept).

    Attributes:
        q: ``(..., nq)`` full Pinocchio configurations.
        q_a: ``(..., n_act)`` actuator coordinates [m or rad].
        residual: ``(...,)`` largest closure or task residual [m, rad].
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
    """Pinocchio backend for one robot, and a body schema (not thread-safe: it owns one ``pin.Data``).

    Args:
        robot: any loaded robot.
        max_iter: Newton iteration limit of one solve.
    """

    def __init__(self, robot: Robot, max_iter: int = 30):
        self.robot = robot
        self.model = robot.model
        self.mech = robot.build_mechanism()
        self.data = self.mech.data
        self.max_iter = max_iter
        self._home_q = robot.home_q.copy()
        self.mech.set_pattern(self._home_q)
        self._warm: dict[int, np.ndarray] = {}  # batch size -> last configurations (warm starts)

    # --- assembly (inverse kinematics) ------------------------------------------------------------------
    def _solve_one(
        self,
        pose: np.ndarray,
        seed: np.ndarray,
        tol: float,
        hint: np.ndarray | None = None,
        max_iter: int | None = None,
    ) -> tuple[np.ndarray, float, int, np.ndarray]:
        max_iter = max_iter or self.max_iter
        sol = self.mech.solve(seed, task=pose, tol=tol, max_iter=max_iter, jacobian_hint=hint)
        if not sol.residual < 1e3 * tol and not np.array_equal(seed, self._home_q):
            sol = self.mech.solve(self._home_q, task=pose, tol=tol, max_iter=max_iter)  # a far jump: from home
        return sol.q, sol.residual, sol.iterations, sol.jacobian

    def assemble(
        self, pose: np.ndarray, q_seed: np.ndarray | None = None, tol: float = 1e-12, max_iter: int | None = None
    ) -> Assembly:
        """Solve the closures and the task for the full configuration at poses ``(..., n_pose)``.

        Args:
            pose: ``(..., n_pose)`` task poses [m, rad].
            q_seed: ``(nq,)`` or ``(..., nq)`` starting configurations; default the assembled home.
            tol: tolerance on the largest residual; ``max_iter``: Newton iteration limit.
        """
        pose = np.asarray(pose, dtype=float)
        batch = pose.shape[:-1]
        flat = pose.reshape(-1, pose.shape[-1])
        seeds = np.broadcast_to(self._home_q if q_seed is None else np.asarray(q_seed, float), (*batch, self.model.nq))
        seeds = seeds.reshape(-1, self.model.nq)
        out = [self._solve_one(T, qs0, tol, max_iter=max_iter)[:3] for T, qs0 in zip(flat, seeds)]
        q = np.array([o[0] for o in out]).reshape(*batch, self.model.nq)
        residual = np.array([o[1] for o in out]).reshape(batch)
        iterations = np.array([o[2] for o in out]).reshape(batch)
        q_a = q[..., self.mech.act_q] + self.robot.actuator_offsets
        r = self.robot
        in_stroke = np.all((q_a >= r.stroke_lower) & (q_a <= r.stroke_upper), axis=-1)
        return Assembly(q, q_a, residual, residual < max(ASSEMBLED, 10 * tol), iterations, in_stroke)

    def J_inv_constraints(self, q: np.ndarray) -> np.ndarray:
        """``dq_a/dT`` by the implicit function theorem on the closure and task Jacobians.

        Args:
            q: ``(..., nq)`` assembled configurations (from :meth:`assemble`).

        Returns:
            ``(..., n_act, n_pose)``.
        """
        q = np.asarray(q, dtype=float)
        flat = q.reshape(-1, self.model.nq)
        out = np.array([self.mech.J_inv(qk) for qk in flat])
        return out.reshape(*q.shape[:-1], self.robot.n_act, self.robot.n_pose)

    def constraint_jacobian(self) -> np.ndarray:
        """``(closure rows, nv)`` closure Jacobian at the last updated configuration."""
        return self.mech.closure_residual()[1]

    # --- the body-schema protocol ---------------------------------------------------------------------------
    def _evaluate(self, pose: np.ndarray, warm_key: int | None) -> tuple[np.ndarray, np.ndarray]:
        flat = pose.reshape(-1, pose.shape[-1])
        n = len(flat)
        seeds = self._warm.get(warm_key) if warm_key is not None else None
        if seeds is None or len(seeds) != n:
            seeds = np.broadcast_to(self._home_q, (n, self.model.nq))
        qs = np.empty((n, self.model.nq))
        q_a = np.full((n, self.robot.n_act), np.nan)
        J = np.full((n, self.robot.n_act, self.robot.n_pose), np.nan)
        for k, (T, seed) in enumerate(zip(flat, seeds)):
            if not np.all(np.isfinite(T)):
                qs[k] = seed
                continue
            q, res, _, stacked = self._solve_one(T, seed, SCHEMA_TOL)
            if res < ASSEMBLED:
                qs[k] = q
                q_a[k] = self.mech.actuator_value(q)
                J[k] = self.mech.J_inv_from(stacked)
            else:
                qs[k] = seed  # keep the last good warm start; this sample is NaN
        if warm_key is not None:
            self._warm[warm_key] = qs
        return q_a.reshape(*pose.shape[:-1], -1), J.reshape(*pose.shape[:-1], self.robot.n_act, self.robot.n_pose)

    def q_a_and_J_inv(self, pose: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``q_a (..., n_act)`` and ``J_inv (..., n_act, n_pose)`` of task poses (torch in and out, float64
        inside), warm-started from the previous call with the same number of poses."""
        T = torch.as_tensor(pose)
        x = T.detach().cpu().double().numpy()
        n = int(np.prod(x.shape[:-1], dtype=int))
        q_a, J = self._evaluate(x, warm_key=n)
        return (
            torch.as_tensor(q_a, dtype=T.dtype, device=T.device),
            torch.as_tensor(J, dtype=T.dtype, device=T.device),
        )

    def q_a(self, pose: torch.Tensor) -> torch.Tensor:
        return self.q_a_and_J_inv(pose)[0]

    def J_inv(self, pose: torch.Tensor) -> torch.Tensor:
        return self.q_a_and_J_inv(pose)[1]

    def pose_kernel(self) -> PoseKernel:
        """``T (n_pose,) -> (q_a (n_act,), J_inv (n_act, n_pose))`` in numpy for one pose, warm-started
        from the previous call of this kernel (the one-robot PMP loop's evaluator) with a first-order
        predictor: the seed is the last configuration moved by ``dv/dT`` times the change of pose, so a
        small step converges in one Newton iteration."""
        nan_q, nan_J = np.full(self.robot.n_act, np.nan), np.full((self.robot.n_act, self.robot.n_pose), np.nan)
        last = {"q": self._home_q.copy(), "T": None, "dv_dT": None, "J": None}

        def kernel(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            if not np.all(np.isfinite(T)):
                return nan_q, nan_J
            seed, hint = last["q"], None
            if last["T"] is not None:
                seed, hint = pin.integrate(self.model, seed, last["dv_dT"] @ (T - last["T"])), last["J"]
            q, res, _, stacked = self._solve_one(T, seed, SCHEMA_TOL, hint)
            if not res < ASSEMBLED:
                last["T"] = None
                return nan_q, nan_J
            dv_dT = self.mech.dv_dT_from(stacked)
            last.update(q=q, T=np.array(T, dtype=float), dv_dT=dv_dT, J=stacked)
            return self.mech.actuator_value(q), dv_dT[self.mech.act_v]

        return kernel

    # --- platform robots: a second, independent Jacobian --------------------------------------
    def J_inv_frames(self, q: np.ndarray) -> np.ndarray:
        """``dq_a/dT`` from anchor-frame (and elbow) Jacobians in ``LOCAL_WORLD_ALIGNED`` (platform robots).

        Length leg: ``u^T J_anchor`` with ``u`` the unit vector pivot -> anchor.
        Rotary leg: ``w^T J_anchor / (w^T J_elbow[:, motor])`` with ``w = P_anchor - elbow``.

        Raises:
            KinematicsError: a leg is in neither family, or the robot has no legs (use :meth:`J_inv_constraints`).
        """
        from pkpmp.errors import KinematicsError

        if not self.robot.legs:
            raise KinematicsError(f"{self.robot.name} has no platform legs: use J_inv_constraints")
        q = np.asarray(q, dtype=float)
        flat = q.reshape(-1, self.model.nq)
        geos = [leg_geometry(self.robot, leg) for leg in self.robot.legs]
        out = np.empty((len(flat), self.robot.n_act, self.robot.n_pose))
        m, d = self.model, self.data
        pose_v = self.robot.pose_idx_v
        for k, qk in enumerate(flat):
            self.mech.update(qk)
            for i, (leg, geo) in enumerate(zip(self.robot.legs, geos)):
                p_anchor = d.oMf[leg.anchor_frame_id].translation
                J_anchor = pin.getFrameJacobian(m, d, leg.anchor_frame_id, _LWA)[:3, pose_v]
                if geo.kind == "length":
                    v = p_anchor - d.oMi[leg.joint_ids[0]].translation
                    out[k, i] = (v / np.linalg.norm(v)) @ J_anchor
                else:
                    w = p_anchor - d.oMi[geo.elbow_joint_id].translation
                    J_elbow = pin.getJointJacobian(m, d, geo.elbow_joint_id, _LWA)[:3]
                    motor_v = m.joints[leg.joint_ids[0]].idx_v
                    out[k, i] = (w @ J_anchor) / (w @ J_elbow[:, motor_v])
        return out.reshape(*q.shape[:-1], self.robot.n_act, self.robot.n_pose)
