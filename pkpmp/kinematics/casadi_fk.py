"""Forward kinematics (actuator coordinates -> pose) with CasADi.

The CasADi expression is built from the **Pinocchio model's own joint placements,
joint axes and frame placements** (no second, hand-written geometry): unknowns are the
pose and the passive leg joints, parameters the actuated joint values
(``q_a - offset``), equations the 3-D gap of every loop closure. For the bundled
robots the system is square (6 + 12 = 18 for a Stewart platform, 3 + 6 = 9 for a
Delta). It is solved with ``casadi.rootfinder('newton')``; batches use ``.map``.

Facts of CasADi 3.8 relied on: ``rootfinder`` with ``error_on_fail=False`` returns the
last iterate instead of raising; ``stats()['iter_count']`` is available after a single
call but a mapped function reports no stats, so batched solves report ``iterations = -1``.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
import torch

from pkpmp.errors import KinematicsError, LimitError
from pkpmp.kinematics.legs import joint_axis_local
from pkpmp.kinematics.limits import check_stroke
from pkpmp.kinematics.pinocchio_backend import PinocchioKinematics
from pkpmp.robot.description import Robot

__all__ = ["FKResult", "CasadiFK", "solve_fk"]


@dataclass(frozen=True)
class FKResult:
    """Forward-kinematics answer, batched like the input.

    Attributes:
        pose: ``(..., n_pose)`` [m, rad].
        residual: ``(...,)`` largest closure gap at the answer [m].
        converged: ``(...,)`` Newton reached the tolerance with a finite answer.
        iterations: ``(...,)`` Newton iterations, ``-1`` where a mapped solve does not report them.
        working_mode: ``(...,)`` the answer is in the robot's working assembly mode (platform on
            the same side of the base as at home, same sign of ``det J_inv`` as at home).
    """

    pose: np.ndarray
    residual: np.ndarray
    converged: np.ndarray
    iterations: np.ndarray
    working_mode: np.ndarray

    @property
    def ok(self) -> np.ndarray:
        """Converged *and* in the working mode: the only answers to use."""
        return self.converged & self.working_mode

    @property
    def status(self) -> np.ndarray:
        """Per sample: ``"ok"``, ``"not converged"`` or ``"wrong assembly mode"``."""
        s = np.where(self.converged, np.where(self.working_mode, "ok", "wrong assembly mode"), "not converged")
        return s


def _rot(axis: np.ndarray, angle) -> ca.SX:
    """Rodrigues rotation about a unit axis (numeric) by a symbolic angle."""
    K = ca.DM([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return ca.DM.eye(3) + ca.sin(angle) * K + (1 - ca.cos(angle)) * (K @ K)


class CasadiFK:
    """Reusable FK solver for one robot: build it once, solve many times (``benchmarks/kinematics.py``)."""

    def __init__(self, robot: Robot, tol: float = 1e-12, max_iter: int = 50):
        self.robot = robot
        self.tol = tol
        m = robot.model
        n_pose = robot.n_pose
        passive = robot.passive_joint_ids
        self._passive_q = robot.passive_idx_q
        x = ca.SX.sym("x", n_pose + len(passive))
        p = ca.SX.sym("p", robot.n_act)
        value: dict[int, ca.SX] = {}
        for k, j in enumerate(robot.pose_joint_ids):
            value[j] = x[k]
        for k, j in enumerate(passive):
            value[j] = x[n_pose + k]
        for k, j in enumerate(robot.actuator_joint_ids):
            value[j] = p[k]
        placements: dict[int, tuple] = {0: (ca.DM.eye(3), ca.DM.zeros(3))}

        def oMi(j: int):
            if j in placements:
                return placements[j]
            R0, t0 = oMi(m.parents[j])
            M = m.jointPlacements[j]
            R, t = R0 @ ca.DM(M.rotation), R0 @ ca.DM(M.translation) + t0
            if j not in value:
                raise KinematicsError(f"joint {m.names[j]!r} is neither pose, leg nor actuator joint")
            axis = joint_axis_local(m, j)
            if m.joints[j].shortname().startswith("JointModelR"):
                R = R @ _rot(axis, value[j])
            else:
                t = t + R @ (ca.DM(axis) * value[j])
            placements[j] = (R, t)
            return placements[j]

        def frame_point(fid: int):
            f = m.frames[fid]
            R, t = oMi(f.parentJoint)
            return R @ ca.DM(f.placement.translation) + t

        g = ca.vertcat(*[frame_point(leg.tip_frame_id) - frame_point(leg.anchor_frame_id) for leg in robot.legs])
        if g.shape[0] != x.shape[0]:
            raise KinematicsError(f"FK system is not square: {g.shape[0]} closure equations, {x.shape[0]} unknowns")
        self._residual = ca.Function("closure_gap", [x, p], [g])
        self._solver = ca.rootfinder(
            "fk", "newton", {"x": x, "p": p, "g": g}, {"abstol": tol, "max_iter": max_iter, "error_on_fail": False}
        )
        self._maps: dict[int, tuple[ca.Function, ca.Function]] = {}
        self._pin = PinocchioKinematics(robot)
        home = self._pin.assemble(robot.home_pose)
        if not home.converged:
            raise KinematicsError(f"{robot.name}: the home pose does not assemble (closure gap {home.residual:.3g} m)")
        self._home_q = home.q
        self._x_home = np.concatenate([robot.home_pose, home.q[self._passive_q]])
        self._home_sign = np.sign(np.linalg.det(self._pin.J_inv_constraints(home.q)))
        self._home_side = np.sign(robot.home_pose[2]) or 1.0
        self._closed_form = None
        try:
            from pkpmp.kinematics.closed_form import ClosedFormKinematics

            self._closed_form = ClosedFormKinematics(robot)
        except KinematicsError:
            pass  # generic mechanism: mode check through Pinocchio

    def _mapped(self, n: int):
        if n not in self._maps:
            self._maps[n] = (self._solver.map(n), self._residual.map(n))
        return self._maps[n]

    def seed_from_pose(self, pose: np.ndarray) -> np.ndarray:
        """Unknown-vector seeds ``(N, n_x)`` from pose seeds: passive joints from Pinocchio assembly."""
        asm = self._pin.assemble(pose, q_seed=self._home_q)
        return np.concatenate([pose, asm.q[..., self._passive_q]], axis=-1)

    def solve(self, q_a: np.ndarray, seed: np.ndarray | None = None, mapped: bool | None = None) -> FKResult:
        """See :func:`solve_fk`."""
        r = self.robot
        q_a = np.asarray(q_a, dtype=float)
        if q_a.ndim == 0 or q_a.shape[-1] != r.n_act:
            raise LimitError(f"q_a must have shape (..., {r.n_act}) for {r.name}, got {q_a.shape}")
        check_stroke(r, q_a)
        batch = q_a.shape[:-1]
        Q = q_a.reshape(-1, r.n_act)
        N = len(Q)
        if seed is None:
            X0 = np.broadcast_to(self._x_home, (N, len(self._x_home)))
        else:
            seed = np.asarray(seed, dtype=float)
            nq = r.model.nq
            if seed.shape[-1] not in (r.n_pose, nq) or not np.all(np.isfinite(seed)):
                raise LimitError(
                    f"seed must be finite poses (..., {r.n_pose}) or configurations (..., {nq}), got shape {seed.shape}"
                )
            if seed.shape[-1] == nq:
                S = np.broadcast_to(seed, (*batch, nq)).reshape(N, nq)
                X0 = np.concatenate([S[:, r.pose_idx_q], S[:, self._passive_q]], axis=1)
            else:
                X0 = self.seed_from_pose(np.broadcast_to(seed, (*batch, r.n_pose)).reshape(N, r.n_pose))
        P = Q - r.actuator_offsets
        mapped = N > 1 if mapped is None else mapped
        if mapped:
            solve, resid = self._mapped(N)
            X = np.array(solve(X0.T, P.T)).T.reshape(N, -1)
            G = np.array(resid(X.T, P.T)).T.reshape(N, -1)
            iters = np.full(N, -1)
        else:
            X, G, iters = np.empty_like(X0), np.empty((N, X0.shape[1])), np.empty(N, dtype=int)
            for k in range(N):
                X[k] = np.array(self._solver(X0[k], P[k])).ravel()
                iters[k] = self._solver.stats()["iter_count"]
                G[k] = np.array(self._residual(X[k], P[k])).ravel()
        residual = np.where(np.all(np.isfinite(X), axis=1), np.abs(G).max(axis=1), np.inf)
        converged = residual < 10 * self.tol
        pose = X[:, : r.n_pose]
        mode = self._working_mode(pose, X, Q) & converged
        return FKResult(
            pose.reshape(*batch, r.n_pose),
            residual.reshape(batch),
            converged.reshape(batch),
            iters.reshape(batch),
            mode.reshape(batch),
        )

    def _working_mode(self, pose: np.ndarray, X: np.ndarray, q_a: np.ndarray) -> np.ndarray:
        r = self.robot
        finite = np.all(np.isfinite(X), axis=1)
        safe_pose = np.where(finite[:, None], pose, r.home_pose)
        if self._closed_form is not None:
            J = self._closed_form.J_inv(torch.as_tensor(safe_pose)).numpy()
        else:
            q = np.broadcast_to(self._home_q, (len(pose), r.model.nq)).copy()
            q[:, r.pose_idx_q] = safe_pose
            q[:, self._passive_q] = np.where(finite[:, None], X[:, r.n_pose :], 0.0)
            q[:, r.actuator_idx_q] = q_a - r.actuator_offsets
            J = self._pin.J_inv_constraints(q)
        side = np.sign(safe_pose[:, 2]) == self._home_side
        return finite & side & (np.sign(np.linalg.det(J)) == self._home_sign)


def solve_fk(robot: Robot, q_a: np.ndarray, seed: np.ndarray | None = None, mapped: bool | None = None) -> FKResult:
    """Forward kinematics: the pose at which the actuators read ``q_a``.

    Args:
        robot: a loaded robot.
        q_a: ``(..., n_act)`` actuator coordinates [m or rad], finite and inside the stroke.
        seed: starting poses ``(..., n_pose)`` (passive joints then come from a Pinocchio
            assembly at that pose), or full Pinocchio configurations ``(..., nq)`` (e.g.
            ``Assembly.q``) to choose the leg branches too; default the home assembly.
        mapped: solve the batch with one mapped CasADi call (fast, no iteration counts);
            default ``True`` for more than one target.

    Returns:
        :class:`FKResult`; check ``result.ok`` -- a non-converged or wrong-mode answer is
        reported as such, never as success.

    Raises:
        LimitError: ``q_a`` has the wrong shape, is non-finite, or leaves the stroke (the
            message names the actuator, the value and the stroke).
    """
    cache = robot._cache
    if "casadi_fk" not in cache:
        cache["casadi_fk"] = CasadiFK(robot)
    return cache["casadi_fk"].solve(q_a, seed=seed, mapped=mapped)
