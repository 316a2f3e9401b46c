"""Forward kinematics (actuator coordinates -> pose) with CasADi, for any mechanism pkpmp loads.

The equations are :class:`pkpmp.kinematics.symbolic.SymbolicMechanism`'s (the Pinocchio model's own joint
placements, joint axes and frame placements; the closure gaps). Parameters are the actuated joint values
(``q_a - offset``); unknowns the other moving joints; equations the closures.

A platform robot's system is square (pose + passive leg joints: 6 + 12 = 18 for a Stewart
platform). For any other mechanism the square part is chosen at home from the rank structure of the
forward system (:meth:`pkpmp.mechanism.Mechanism.set_pattern`): independent closure rows and
as many unknowns; the other joints (idle spins) stay at their home values, which moves no actuator
and no task coordinate. The task coordinates of a solution are then read by Pinocchio's forward
kinematics. It is solved with ``casadi.rootfinder('newton')``; batches use ``.map``.

Facts of CasADi 3.8 relied on: ``rootfinder`` with ``error_on_fail=False`` returns the
last iterate instead of raising; ``stats()['iter_count']`` is available after a single
call but a mapped function reports no stats, so batched solves report ``iterations = -1``.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import casadi as ca
import numpy as np
import pinocchio as pin
import torch

from pkpmp.errors import KinematicsError, LimitError
from pkpmp.kinematics.limits import check_stroke
from pkpmp.kinematics.pinocchio_backend import PinocchioKinematics
from pkpmp.kinematics.symbolic import SymbolicMechanism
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
        working_mode: ``(...,)`` the answer is in the robot's working assembly mode: the same sign of
            ``det J_inv`` as at home where ``J_inv`` is square (no leg branch switched), else of the
            forward system's determinant (no parallel singularity crossed); for a platform on a pose
            chain, the platform on the same side of the base.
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


class CasadiFK:
    """Reusable FK solver for one robot: build it once, solve many times (``benchmarks/kinematics.py``).

    Raises:
        KinematicsError: a joint type the expression builder does not know (mimic: the Pinocchio path
            handles it), or no square forward system at home.
    """

    def __init__(self, robot: Robot, tol: float = 1e-12, max_iter: int = 50):
        self.robot = robot
        self.tol = tol
        m = robot.model
        self._pin = PinocchioKinematics(robot)
        mech = self._pin.mech
        self._home_q = robot.home_q.copy()
        act = set(robot.actuator_joint_ids)
        held = set(robot.held_joint_ids)
        if robot.legs:  # platform on a pose chain: the square system of pose + passive leg joints
            unknown_v = [m.joints[j].idx_v for j in list(robot.pose_joint_ids) + list(robot.passive_joint_ids)]
            rows = np.arange(mech.n_closure_rows)
        else:
            pattern = mech.pattern("actuators")
            if pattern is None:
                raise KinematicsError(f"{robot.name}: no square forward system at home (CasADi FK)")
            prow, pcol = pattern.rows, pattern.cols
            rows = prow[prow < mech.n_closure_rows]
            fixed = {m.joints[j].idx_v for j in act} | {m.joints[j].idx_v for j in held}
            unknown_v = sorted(int(mech.free_v[c]) for c in pcol if int(mech.free_v[c]) not in fixed)
        self._unknown_v = unknown_v
        # the joint of each unknown and its index among that joint's velocity coordinates
        owner = {m.joints[j].idx_v + i: (j, i) for j in range(1, m.njoints) for i in range(m.joints[j].nv)}
        self._unknown_owner = [owner[v] for v in unknown_v]
        x = ca.SX.sym("x", len(unknown_v))
        p = ca.SX.sym("p", robot.n_act)
        values = {v: x[k] for k, v in enumerate(unknown_v)}
        values.update({m.joints[j].idx_v: p[k] for k, j in enumerate(robot.actuator_joint_ids)})
        try:
            sym = SymbolicMechanism(mech, values, self._home_q)
        except KinematicsError as e:
            raise KinematicsError(f"CasADi FK: {e}") from None
        # a continuous joint's configuration is (cos, sin) (Pinocchio's JointModelRUB*); its unknown is the angle
        self._continuous = {j for j, kind in sym.kinds.items() if kind == "continuous"}
        # a spherical joint turns by exp(w) from its home rotation; w's components are unknowns (or 0: idle)
        self._spherical = list(sym.R_ref)
        self._R_home = sym.R_ref
        g_all = sym.closure_gaps()
        g = ca.vertcat(*[g_all[int(i)] for i in rows])
        if g.shape[0] != x.shape[0]:
            raise KinematicsError(f"FK system is not square: {g.shape[0]} closure equations, {x.shape[0]} unknowns")
        self._residual = ca.Function("closure_gap", [x, p], [g_all])
        self._solver = ca.rootfinder(
            "fk", "newton", {"x": x, "p": p, "g": g}, {"abstol": tol, "max_iter": max_iter, "error_on_fail": False}
        )
        self._maps: dict[int, tuple[ca.Function, ca.Function]] = {}
        self._x_home = self.unknowns_from(self._home_q[None])[0]
        self._fk_jacobian = ca.Function("fk_jacobian", [x, p], [ca.jacobian(g, x)])
        # The task coordinates of a solution: the pose joints of a platform's pose chain, else the output
        # frame in the reference frame, [x y z] and R = Rz(yaw) Ry(pitch) Rx(roll) (pin.rpy's convention).
        task = sym.task()
        self._task = ca.Function("task", [x, p], [task])
        self._task_maps: dict[int, tuple[ca.Function, ca.Function]] = {}
        p_home = self._home_q[robot.actuator_idx_q]
        self._home_fk_sign = np.sign(np.linalg.det(np.array(self._fk_jacobian(self._x_home, p_home))))
        J_home = self._pin.J_inv_constraints(self._home_q)
        self._square = robot.n_act == robot.n_pose
        self._home_sign = np.sign(np.linalg.det(J_home)) if self._square else 1.0
        self._home_side = np.sign(robot.home_pose[2]) or 1.0 if robot.pose_joint_ids else None
        try:
            from pkpmp.kinematics.closed_form import ClosedFormKinematics

            self._closed_form: ClosedFormKinematics | None = ClosedFormKinematics(robot)
        except KinematicsError:
            self._closed_form = None

    def _mapped(self, n: int) -> tuple[ca.Function, ca.Function]:
        if n not in self._maps:
            self._maps[n] = (self._solver.map(n), self._residual.map(n))
        return self._maps[n]

    def unknowns_from(self, q: np.ndarray) -> np.ndarray:
        """The unknown vectors ``(N, n_x)`` of configurations ``(N, nq)``."""
        m = self.robot.model
        X = np.empty((len(q), len(self._unknown_v)))
        for k, (j, i) in enumerate(self._unknown_owner):
            if j in self._R_home:
                iq = m.joints[j].idx_q
                X[:, k] = [pin.log3(self._R_home[j].T @ pin.Quaternion(qq[iq : iq + 4]).matrix())[i] for qq in q]
            else:
                X[:, k] = self._angle_or_value(q, j)
        return X

    def _angle_or_value(self, q: np.ndarray, j: int) -> np.ndarray:
        """A 1-DoF joint's value in configurations ``(N, nq)``: the angle of a continuous joint's (cos, sin)."""
        iq = self.robot.model.joints[j].idx_q
        return np.arctan2(q[:, iq + 1], q[:, iq]) if j in self._continuous else q[:, iq]

    def seed_from_pose(self, pose: np.ndarray) -> np.ndarray:
        """Unknown-vector seeds ``(N, n_x)`` from pose seeds: the other joints from Pinocchio assembly."""
        asm = self._pin.assemble(pose, q_seed=self._home_q)
        return self.unknowns_from(asm.q.reshape(-1, self.robot.model.nq))

    def _configurations(self, X: np.ndarray, Q: np.ndarray) -> np.ndarray:
        r, m = self.robot, self.robot.model
        q = np.broadcast_to(self._home_q, (len(X), m.nq)).copy()
        X = np.where(np.isfinite(X), X, self._x_home)
        w = {j: np.zeros((len(X), 3)) for j in self._spherical}
        for k, (j, i) in enumerate(self._unknown_owner):
            if j in w:
                w[j][:, i] = X[:, k]
            elif j in self._continuous:
                q[:, m.joints[j].idx_q], q[:, m.joints[j].idx_q + 1] = np.cos(X[:, k]), np.sin(X[:, k])
            else:
                q[:, m.joints[j].idx_q] = X[:, k]
        for j, wj in w.items():
            iq = m.joints[j].idx_q
            q[:, iq : iq + 4] = [pin.Quaternion(self._R_home[j] @ pin.exp3(a)).coeffs() for a in wj]
        q[:, r.actuator_idx_q] = Q - r.actuator_offsets
        return q

    def solve(
        self, q_a: np.ndarray, seed: np.ndarray | None = None, mapped: bool | None = None, steps: int = 1
    ) -> FKResult:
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
                X0 = self.unknowns_from(np.broadcast_to(seed, (*batch, nq)).reshape(N, nq))
            else:
                X0 = self.seed_from_pose(np.broadcast_to(seed, (*batch, r.n_pose)).reshape(N, r.n_pose))
        P = Q - r.actuator_offsets
        mapped = N > 1 if mapped is None else mapped
        if seed is None and steps > 1:  # continuation from home: stay on home's assembly branch
            p_home = self._home_q[r.actuator_idx_q]
            for k in range(1, steps):
                X0, _, _ = self._newton(X0, p_home + (P - p_home) * k / steps, mapped)
                X0 = np.where(np.isfinite(X0), X0, self._x_home)
        X, G, iters = self._newton(X0, P, mapped)
        finite = np.all(np.isfinite(X), axis=1)
        residual = np.where(finite, np.abs(G).max(axis=1), np.inf)
        converged = residual < 10 * self.tol
        if N not in self._task_maps:
            self._task_maps[N] = (self._task.map(N), self._fk_jacobian.map(N))
        task_map, jac_map = self._task_maps[N]
        Xs = np.where(finite[:, None], X, self._x_home)
        pose = np.array(task_map(Xs.T, P.T)).T.reshape(N, r.n_pose)
        jac = None
        if not self._square:  # the forward system's determinant tells the assembly mode
            jac = np.array(jac_map(Xs.T, P.T)).reshape(len(self._x_home), N, len(self._x_home)).transpose(1, 0, 2)
        mode = self._working_mode(pose, finite, jac, self._configurations(X, Q)) & converged
        return FKResult(
            pose.reshape(*batch, r.n_pose),
            residual.reshape(batch),
            converged.reshape(batch),
            iters.reshape(batch),
            mode.reshape(batch),
        )

    def _newton(self, X0: np.ndarray, P: np.ndarray, mapped: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """CasADi's Newton rootfinder from ``X0 (N, n_x)`` at joint values ``P (N, n_act)``: the solutions,
        their closure gaps and iteration counts (-1 when mapped)."""
        N = len(X0)
        if mapped:
            solve, resid = self._mapped(N)
            X = np.array(solve(X0.T, P.T)).T.reshape(N, -1)
            return X, np.array(resid(X.T, P.T)).T.reshape(N, -1), np.full(N, -1)
        X, G = np.empty_like(X0), np.empty((N, self._residual.size1_out(0)))
        iters = np.empty(N, dtype=int)
        for k in range(N):
            X[k] = np.array(self._solver(X0[k], P[k])).ravel()
            iters[k] = self._solver.stats()["iter_count"]
            G[k] = np.array(self._residual(X[k], P[k])).ravel()
        return X, G, iters

    def _working_mode(
        self, pose: np.ndarray, finite: np.ndarray, fk_jac: np.ndarray | None, q: np.ndarray
    ) -> np.ndarray:
        ok = finite.copy()
        if fk_jac is not None:
            ok &= np.sign(np.linalg.det(fk_jac)) == self._home_fk_sign
        if self._square:
            if self._closed_form is not None:
                J = self._closed_form.J_inv(
                    torch.as_tensor(np.where(finite[:, None], pose, self.robot.home_pose))
                ).numpy()
            else:
                J = self._pin.J_inv_constraints(np.where(finite[:, None], q, self._home_q))
            ok &= np.sign(np.linalg.det(J)) == self._home_sign
        if self._home_side is not None:
            ok &= np.sign(pose[:, 2]) == self._home_side
        return ok


def solve_fk(
    robot: Robot, q_a: np.ndarray, seed: np.ndarray | None = None, mapped: bool | None = None, steps: int = 1
) -> FKResult:
    """Forward kinematics: the pose at which the actuators read ``q_a``.

    Args:
        robot: a loaded robot.
        q_a: ``(..., n_act)`` actuator coordinates [m or rad], finite and inside the stroke.
        seed: starting poses ``(..., n_pose)`` (passive joints then come from a Pinocchio
            assembly at that pose), or full Pinocchio configurations ``(..., nq)`` (e.g.
            ``Assembly.q``) to choose the leg branches too; default the home assembly.
        mapped: solve the batch with one mapped CasADi call (fast, no iteration counts);
            default ``True`` for more than one target.
        steps: without a seed, reach ``q_a`` from home's actuator values in this many equal steps, each
            seeded by the last (continuation): a mechanism with several assembly modes close together (a
            small planar Delta, a leg drawn near a singularity) then stays on home's; 1 = one Newton solve.

    Returns:
        :class:`FKResult`; check ``result.ok`` -- a non-converged or wrong-mode answer is
        reported as such, never as success.

    Raises:
        LimitError: ``q_a`` has the wrong shape, is non-finite, or leaves the stroke (the
            message names the actuator, the value and the stroke).
    """
    solver = _SOLVERS.get(robot)
    if solver is None:
        solver = _SOLVERS[robot] = CasadiFK(robot)
    return solver.solve(q_a, seed=seed, mapped=mapped, steps=steps)


#: one CasADi FK solver per robot, built on first use (building it costs more than many solves)
_SOLVERS: weakref.WeakKeyDictionary[Robot, CasadiFK] = weakref.WeakKeyDictionary()
