"""The closure equations, the task map and their solution in Pinocchio, for any closed-loop mechanism.

The loader uses it to assemble a mechanism (home configuration, workspace, mobility) and the
Pinocchio backend (:mod:`pkpmp.kinematics.pinocchio_backend`) to compute ``q_a(T)`` and ``J_inv(T)``.
It knows Pinocchio models and frame ids, nothing of description files or of :class:`pkpmp.robot.Robot`.

Unknowns are the velocity coordinates ``v`` of every joint that is not *held* (serial joints outside
the loops are held at a value); configurations are updated with ``pin.integrate``, so spherical
joints (``nq = 4``, ``nv = 3``) work like any other. Equations, stacked:

- a **3-D closure** between frames ``a`` and ``b``: ``R_a^T (p_b - p_a) = 0``, the position of ``b`` in
  ``a`` (Pinocchio's ``PointAnchorConstraintModel`` between the frames' parent joints, at the frames'
  placements; its Jacobian is the exact derivative of that error);
- a **6-D closure**: ``log6(oMa^-1 oMb) = 0`` (``FrameAnchorConstraintModel``'s position error); its
  Jacobian ``Jlog6(aMb) Ad(bMa) J_c``, with ``J_c`` Pinocchio's constraint Jacobian (the relative twist
  in ``a``, first order only) corrected to the exact derivative of the residual, so Newton converges from
  far away: the zero configuration of CAD exports is tens of centimetres and tens of degrees from
  assembled;
- the **task** (optional): ``x(q) - T`` for the task coordinates ``x`` of the output frame in the
  reference frame, ``[x, y, z, roll, pitch, yaw]`` of ``refMout`` with ``R = Rz(yaw) Ry(pitch) Rx(roll)``
  (a subset of them); a virtual pose chain gives ``x`` as joint values directly;
- **actuators held** (optional): ``q_a - value = 0``.

Planar loops (6-D closures whose rotation rows repeat), idle spins and redundant closures make the
Jacobian rank-deficient: steps are least-squares solutions (``numpy.linalg.lstsq``: SVD, minimum norm),
which is exactly right for them, and the implicit function theorem is applied the same way.

All closures are evaluated by one ``pin.getConstraintsJacobian`` call after one ``calc`` per closure,
instead of a Python loop over frame Jacobians (``benchmarks/kinematics.py`` times the result); a model
with mimic joints, which those algorithms refuse, uses that loop (the same equations).

Facts of Pinocchio 4.1 relied on (``tests/test_kinematics.py`` and ``tests/test_mechanisms.py`` check them
against central differences): ``calc`` needs ``forwardKinematics`` and ``getConstraintsJacobian``
``computeJointJacobians`` first; the typed data returned by ``ConstraintData.extract()`` is a view that
later ``calc`` calls update; the rows of ``getConstraintsJacobian`` follow the order of the constraint
vector; ``getFrameJacobian(..., LOCAL)`` is the body twist of the frame; ``pin.Jlog6`` is the derivative of
``log6`` with respect to a right perturbation ``M exp(nu)``; ``pin.rpy.computeRpyJacobianInverse(rpy,
pin.WORLD)`` maps an angular velocity in the reference frame to ``rpy`` rates.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, overload

import numpy as np
import pinocchio as pin

from pkpmp.mechanism.closures import ClosureSpec, constraint_models, frame_closure_residual
from pkpmp.mechanism.coordinates import TASK_COORDINATES, angular_mask, pose_vector
from pkpmp.mechanism.linalg import independent_rows, null_space

__all__ = ["Mechanism", "Mobility", "Output", "Solution", "SolvePattern"]

_LOCAL = pin.ReferenceFrame.LOCAL

#: which linear systems :meth:`Mechanism.set_pattern` reduces: closures + task, closures + actuators
SystemKind = Literal["task", "actuators"]


@dataclass(frozen=True)
class Solution:
    """A Newton solve: the configuration, the largest residual left (closures [m, rad], task, actuators),
    the iterations used, and the stacked Jacobian at ``q`` (rows: closures, then task, then actuators;
    columns: the free velocity coordinates), so that :meth:`Mechanism.J_inv_from` needs no second
    evaluation."""

    q: np.ndarray
    residual: float
    iterations: int
    jacobian: np.ndarray = field(repr=False, compare=False)


@dataclass(frozen=True)
class SolvePattern:
    """Independent rows and columns of a stacked system (:meth:`Mechanism.set_pattern`): the square part
    solved by LU instead of an SVD least-squares step. ``square`` is ``None`` when the whole system is square
    and regular (no reduction), else the ``np.ix_`` index of the square part."""

    rows: np.ndarray
    cols: np.ndarray
    square: tuple[np.ndarray, ...] | None


@dataclass(frozen=True)
class Mobility:
    """Degree-of-freedom counts of a mechanism at an assembled configuration (:meth:`Mechanism.mobility`).

    Attributes:
        mobility: free joint DoF left by the closures.
        task: task coordinates; ``actuated``: actuators.
        idle: DoF that move neither the task nor an actuator (a rod spinning about its own axis).
        closure_rank, closure_rows: rank and row count of the closure Jacobian.
        task_free: ``(k, nv)`` task directions the actuators leave free (joint-velocity vectors).
        actuators_free: ``(k, nv)`` actuator directions the task leaves free (actuators fighting each other
            or moving nothing).
    """

    mobility: int
    task: int
    actuated: int
    idle: int
    closure_rank: int
    closure_rows: int
    task_free: np.ndarray = field(repr=False, compare=False)
    actuators_free: np.ndarray = field(repr=False, compare=False)


@dataclass(frozen=True)
class Output:
    """One output of a task: ``coordinates`` (indices into :data:`TASK_COORDINATES`) of frame ``frame`` in
    frame ``reference`` (Pinocchio frame ids)."""

    frame: int
    reference: int
    coordinates: tuple[int, ...]


class Mechanism:
    """The equations of one mechanism (not thread-safe: it owns a ``pin.Data``).

    Args:
        model: the Pinocchio model of the open tree.
        closures: the loop closures.
        actuated_joints: Pinocchio ids of the actuated 1-DoF joints, actuator order.
        actuator_offsets: ``q_a = joint value + offset`` [m or rad].
        held_joints: ids of joints held at their value in the configuration (not unknowns).
        outputs: the task read off the frames: each output's coordinates, stacked in this order (several
            outputs: a quadruped's four feet); ``task_frame``, ``reference_frame`` and ``task_coordinates``
            give one output instead.
        task_joints: ids of the joints of a virtual pose chain whose values *are* the task coordinates
            (in task order); when given, the frame-based task is not used.
    """

    def __init__(
        self,
        model: pin.Model,
        closures: tuple[ClosureSpec, ...],
        actuated_joints: tuple[int, ...],
        actuator_offsets: np.ndarray,
        held_joints: tuple[int, ...] = (),
        task_frame: int | None = None,
        reference_frame: int | None = None,
        task_coordinates: tuple[int, ...] = (),
        task_joints: tuple[int, ...] = (),
        outputs: tuple[Output, ...] = (),
    ):
        self.model, self.data = model, model.createData()
        self.closures = tuple(closures)
        self.actuated_joints = tuple(actuated_joints)
        self.offsets = np.asarray(actuator_offsets, dtype=float)
        self.act_q = np.array([model.joints[j].idx_q for j in actuated_joints], dtype=int)
        self.act_v = np.array([model.joints[j].idx_v for j in actuated_joints], dtype=int)
        self.held_joints = tuple(held_joints)
        held = set(held_joints)
        self.free_v = np.array(
            [
                model.joints[j].idx_v + k
                for j in range(1, model.njoints)
                if j not in held
                for k in range(model.joints[j].nv)
            ],
            dtype=int,
        )
        if task_frame is not None and reference_frame is not None:
            outputs = (*outputs, Output(task_frame, reference_frame, tuple(task_coordinates)))
        self.outputs = tuple(outputs)
        self.task_joints = tuple(task_joints)
        self.task_q = np.array([model.joints[j].idx_q for j in task_joints], dtype=int)
        self.task_v = np.array([model.joints[j].idx_v for j in task_joints], dtype=int)
        self.n_task = len(task_joints) if task_joints else sum(len(o.coordinates) for o in self.outputs)
        self.n_closure_rows = sum(c.rows for c in self.closures)
        self._angular = angular_mask(TASK_COORDINATES[i] for o in self.outputs for i in o.coordinates)
        self._patterns: dict[SystemKind, SolvePattern] = {}
        # Pinocchio 4.1's constraint algorithms refuse mimic joints ("does not support Joint Mimic type")
        mimic = any(model.joints[j].shortname() == "JointModelMimic" for j in range(1, model.njoints))
        self._calc = None
        if not mimic:
            self._constraints, self._constraint_data, self._errors = constraint_models(model, self.closures)
            # the vectors' elements, listed once: iterating a bound std::vector makes a proxy per element
            self._calc = [(cm.calc, cd) for cm, cd in zip(self._constraints, self._constraint_data)]
        self._weld_rows = [(k, sum(c.all_rows for c in self.closures[:k])) for k, c in enumerate(self.closures)
                           if c.kind == "6d"]  # fmt: skip
        # the rows kept of the stacked closure residual (None: all of them)
        starts = np.cumsum([0] + [c.all_rows for c in self.closures])
        self._kept_rows = (
            np.concatenate([start + np.array(c.keep or range(c.all_rows)) for c, start in zip(self.closures, starts)])
            if any(c.keep for c in self.closures)
            else None
        )

    # --- kinematics at a configuration -------------------------------------------------------------
    def update(self, q: np.ndarray, jacobians: bool = True) -> None:
        """Forward kinematics, frame placements and (with ``jacobians``) joint Jacobians at ``q`` (call
        before the others; :meth:`closure_residual` with ``jacobian=True`` needs ``jacobians``)."""
        pin.forwardKinematics(self.model, self.data, q)
        if jacobians:
            pin.computeJointJacobians(self.model, self.data, q)
        pin.updateFramePlacements(self.model, self.data)

    @overload
    def closure_residual(self, jacobian: Literal[True] = ...) -> tuple[np.ndarray, np.ndarray]: ...

    @overload
    def closure_residual(self, jacobian: Literal[False]) -> tuple[np.ndarray, None]: ...

    @overload
    def closure_residual(self, jacobian: bool) -> tuple[np.ndarray, np.ndarray | None]: ...

    def closure_residual(self, jacobian: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        """``(n_closure_rows,)`` residual and its ``(n_closure_rows, nv)`` Jacobian at the updated ``q``."""
        m, d = self.model, self.data
        if not self.closures:
            return np.zeros(0), np.zeros((0, m.nv)) if jacobian else None
        if self._calc is None:
            return self._closure_residual_frames(jacobian)
        for calc, cd in self._calc:
            calc(m, d, cd)
        res = np.concatenate([e.constraint_position_error for e in self._errors])
        keep = self._kept_rows
        if not jacobian:
            return (res if keep is None else res[keep]), None
        J = pin.getConstraintsJacobian(m, d, self._constraints, self._constraint_data)
        for k, row in self._weld_rows:  # the exact derivative of log6 (see the module docstring)
            aMb = self._errors[k].c1Mc2
            J[row : row + 6] = pin.Jlog6(aMb) @ aMb.inverse().action @ J[row : row + 6]
        return (res, J) if keep is None else (res[keep], J[keep])

    def _closure_residual_frames(self, jacobian: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """The same equations from frame placements and frame Jacobians, for models Pinocchio's constraint
        algorithms refuse (mimic joints). ``tests/test_mechanisms.py`` checks that both agree."""
        return frame_closure_residual(self.model, self.data, self.closures, jacobian)

    def task_value(self, q: np.ndarray) -> np.ndarray:
        """``(n_task,)`` task coordinates at the updated ``q`` [m, rad] (the outputs' stacked)."""
        if self.task_joints:
            return q[self.task_q].copy()
        d = self.data
        if len(self.outputs) == 1:
            o = self.outputs[0]
            return pose_vector(d.oMf[o.reference].inverse() * d.oMf[o.frame])[list(o.coordinates)]
        parts = [pose_vector(d.oMf[o.reference].inverse() * d.oMf[o.frame])[list(o.coordinates)] for o in self.outputs]
        return np.concatenate(parts) if parts else np.zeros(0)

    def task_jacobian(self) -> np.ndarray:
        """``(n_task, nv)`` derivative of the task coordinates at the updated ``q``."""
        m = self.model
        if self.task_joints:
            J = np.zeros((len(self.task_joints), m.nv))
            J[np.arange(len(self.task_joints)), self.task_v] = 1.0
            return J
        if not self.outputs:  # closures only (an import being assembled)
            return np.zeros((0, m.nv))
        if len(self.outputs) == 1:
            return self._output_jacobian(self.outputs[0])
        return np.vstack([self._output_jacobian(o) for o in self.outputs])

    def _output_jacobian(self, o: Output) -> np.ndarray:
        """``(len(o.coordinates), nv)``: the output's coordinates, differentiated."""
        m, d = self.model, self.data
        oMref, oMout = d.oMf[o.reference], d.oMf[o.frame]
        refMout = oMref.inverse() * oMout
        Jout = pin.getFrameJacobian(m, d, o.frame, _LOCAL)
        Jref = pin.getFrameJacobian(m, d, o.reference, _LOCAL)
        nu = Jout - refMout.inverse().action @ Jref  # twist of out relative to ref, in out's frame
        R = refMout.rotation
        lin, ang = R @ nu[:3], R @ nu[3:]  # in the reference frame
        rates = pin.rpy.computeRpyJacobianInverse(pin.rpy.matrixToRpy(R), pin.ReferenceFrame.WORLD) @ ang
        return np.concatenate([lin, rates])[list(o.coordinates)]

    def actuator_value(self, q: np.ndarray) -> np.ndarray:
        return q[self.act_q] + self.offsets

    # --- the stacked system ---------------------------------------------------------------------------
    def _system(
        self, q: np.ndarray, task: np.ndarray | None, actuators: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray]:
        """The stacked residual and its Jacobian (columns: the free velocity coordinates) at ``q``."""
        r, J = self._stacked(q, task, actuators, jacobian=True)
        assert J is not None
        return r, J

    def _stacked(
        self, q: np.ndarray, task: np.ndarray | None, actuators: np.ndarray | None, jacobian: bool
    ) -> tuple[np.ndarray, np.ndarray | None]:
        self.update(q, jacobians=jacobian)
        r, J = self.closure_residual(jacobian)
        rs: list[np.ndarray] = [r]
        Js: list[np.ndarray] = [] if J is None else [J]
        if task is not None:
            e = self.task_value(q) - task
            if not self.task_joints:
                e = np.where(self._angular, np.remainder(e + np.pi, 2 * np.pi) - np.pi, e)
            rs.append(e)
            if jacobian:
                Js.append(self.task_jacobian())
        if actuators is not None:  # NaN entries: that actuator is free (a redundant one left to follow)
            held = np.isfinite(actuators)
            rs.append((self.actuator_value(q) - actuators)[held])
            if jacobian:
                Ja = np.zeros((int(held.sum()), self.model.nv))
                Ja[np.arange(int(held.sum())), self.act_v[held]] = 1.0
                Js.append(Ja)
        return np.concatenate(rs), (np.concatenate(Js)[:, self.free_v] if J is not None else None)

    def solve(
        self,
        q0: np.ndarray,
        task: np.ndarray | None = None,
        actuators: np.ndarray | None = None,
        tol: float = 1e-12,
        max_iter: int = 50,
        jacobian_hint: np.ndarray | None = None,
        rcond: float | None = None,
    ) -> Solution:
        """Newton (Gauss-Newton, least-squares steps, step halving) on the closures, plus the task
        and/or the actuators held at given values (NaN: that actuator is free), from ``q0``.

        Returns the last iterate; ``Solution.residual`` says whether it is assembled (callers decide).
        The stacked Jacobian at the returned configuration comes with it (:attr:`Solution.jacobian`).
        ``jacobian_hint``: a stacked Jacobian from a
        configuration near ``q0`` (the previous step of a trajectory) for the first step (a chord step:
        the residual there is tiny, so the Jacobian's own small error does not matter), which saves
        evaluating the Jacobian at ``q0``. ``rcond``: steps by the pseudo-inverse truncated at ``rcond`` times
        the largest singular value (least squares of a system that is inconsistent along nearly redundant
        rows: a loop drawn by CAD); default: the full least-squares step.
        """
        kind: SystemKind | None = (
            "task" if task is not None and actuators is None else "actuators" if task is None else None
        )
        if actuators is not None and not np.isfinite(actuators).all():
            kind = None  # the reduced pattern holds every actuator
        q = np.array(q0, dtype=float)
        if jacobian_hint is not None:
            r, J = self._stacked(q, task, actuators, jacobian=False)[0], jacobian_hint
        else:
            r, J = self._system(q, task, actuators)
        norm = float(np.max(np.abs(r))) if len(r) else 0.0
        it = 0
        fast = kind in self._patterns and rcond is None
        while np.isfinite(norm) and norm >= tol and it < max_iter:
            it += 1
            dv = np.zeros(self.model.nv)
            dv[self.free_v] = self._step(J, -r, kind if fast else None, rcond)
            step = 1.0
            while True:
                q_try = pin.integrate(self.model, q, step * dv)
                r_try, J_try = self._system(q_try, task, actuators)
                n_try = float(np.max(np.abs(r_try)))
                if n_try < norm or step < 1e-3:
                    break
                step *= 0.5
            if not n_try < norm and fast:  # the reduced system misled the step: plain least squares from here
                fast = False
                continue
            if fast and not n_try < 0.5 * norm:  # converging slowly: the square part chosen at set_pattern's
                fast = False  # configuration is near-singular here (rods' idle spins): least squares from here
            q, r, J, norm = q_try, r_try, J_try, n_try
        if J is jacobian_hint:  # converged at q0 without a step: the Jacobian there, not the hint
            J = self._system(q, task, actuators)[1]
        return Solution(q, norm if np.isfinite(norm) else np.inf, it, J)

    # --- linear solves: least squares, or a reduced square system when the structure is known -----------------
    def set_pattern(self, q: np.ndarray, tol: float = 1e-9) -> None:
        """Find, at an assembled ``q``, independent rows and columns of the task system (closures + task)
        and of the forward system (closures + actuators), so that later steps solve a square LU system
        instead of an SVD least-squares one (the rank structure of a mechanism is the same all over its
        workspace; a step that fails falls back to least squares)."""
        self.update(q)
        _, Jc = self.closure_residual()
        Jc = Jc[:, self.free_v]
        Jx = self.task_jacobian()[:, self.free_v]
        Ja = np.zeros((len(self.act_v), self.model.nv))
        Ja[np.arange(len(self.act_v)), self.act_v] = 1.0
        Ja = Ja[:, self.free_v]
        act_cols = [int(np.flatnonzero(self.free_v == v)[0]) for v in self.act_v]
        systems: tuple[tuple[SystemKind, np.ndarray], ...] = (
            ("task", np.vstack([Jc, Jx])),
            ("actuators", np.vstack([Jc, Ja])),
        )
        for kind, A in systems:
            rows = independent_rows(A, tol, first=range(len(Jc), len(A)))
            cols = independent_rows(A[rows].T, tol, first=act_cols)
            if len(rows) == len(cols):
                full = len(rows) == A.shape[0] == A.shape[1]  # square and regular: no reduction at all
                self._patterns[kind] = SolvePattern(
                    np.array(rows), np.array(cols), None if full else np.ix_(rows, cols)
                )

    def pattern(self, kind: SystemKind) -> SolvePattern | None:
        """The reduced square system :meth:`set_pattern` found for ``kind``, or ``None``."""
        return self._patterns.get(kind)

    def _step(self, A: np.ndarray, b: np.ndarray, kind: SystemKind | None, rcond: float | None = None) -> np.ndarray:
        """A solution of ``A x = b`` (least squares, minimum norm; or the reduced square solve)."""
        if kind is not None:
            rows, cols, square = (p := self._patterns[kind]).rows, p.cols, p.square
            try:
                if square is None:
                    return np.linalg.solve(A, b)
                x = np.zeros(A.shape[1] if b.ndim == 1 else (A.shape[1], b.shape[1]))
                x[cols] = np.linalg.solve(A[square], b[rows])
                return x
            except np.linalg.LinAlgError:
                pass
        return np.linalg.lstsq(A, b, rcond=rcond)[0]

    def J_inv_from(self, stacked: np.ndarray) -> np.ndarray:
        """``dq_a/dT (n_act, n_task)`` from the stacked closure + task Jacobian of a task solve
        (:attr:`Solution.jacobian`), by the implicit function theorem (see :meth:`J_inv`)."""
        return self.dv_dT_from(stacked)[self.act_v]

    def dv_dT_from(self, stacked: np.ndarray) -> np.ndarray:
        """``dv/dT (nv, n_task)``: how every joint moves with the task (held joints: zero)."""
        n = self.n_closure_rows + self.n_task
        A = stacked[:n]
        rhs = np.zeros((n, self.n_task))
        rhs[self.n_closure_rows :] = np.eye(self.n_task)
        pattern = self._patterns.get("task")
        dv = self._step(A, rhs, "task" if pattern else None)
        # A reduced solve leaves the dependent rows to the rank structure: check them (a singularity nearby
        # changes the structure); a full square solve is exact.
        if pattern is not None and pattern.square is not None and not np.abs(A @ dv - rhs).max() < 1e-9:
            dv = np.linalg.lstsq(A, rhs, rcond=None)[0]
        full = np.zeros((self.model.nv, self.n_task))
        full[self.free_v] = dv
        return full

    # --- first-order kinematics at an assembled configuration --------------------------------------------
    def jacobians(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Closure and task Jacobians ``(rows, n_free)`` at ``q`` (columns: the free velocity coordinates)."""
        self.update(q)
        _, Jc = self.closure_residual()
        return Jc[:, self.free_v], self.task_jacobian()[:, self.free_v]

    def J_inv(self, q: np.ndarray) -> np.ndarray:
        """``dq_a/dT (n_act, n_task)`` at an assembled ``q`` by the implicit function theorem.

        ``[Jc; Jx] dv = [0; dT]`` solved in the least-squares, minimum-norm sense (rank-deficient
        closures and idle DoFs included); the actuator rows of ``dv`` are unique when the task
        determines the actuators (the loader checks that mobility condition).
        """
        Jc, Jx = self.jacobians(q)
        return self.J_inv_from(np.vstack([Jc, Jx]))

    def mobility(self, q: np.ndarray, tol: float = 1e-7) -> Mobility:
        """Degrees of freedom at an assembled ``q`` (singular values relative to the largest, below ``tol``):
        see :class:`Mobility`."""
        Jc, Jx = self.jacobians(q)
        Ja = np.zeros((len(self.act_v), self.model.nv))
        Ja[np.arange(len(self.act_v)), self.act_v] = 1.0
        Ja = Ja[:, self.free_v]
        n = len(self.free_v)
        N = null_space(Jc, tol, n)  # motions the closures allow
        with_act = null_space(np.vstack([Jc, Ja]), tol, n)  # motions left with the actuators held
        with_task = null_space(np.vstack([Jc, Jx]), tol, n)  # motions left with the task held
        idle = null_space(np.vstack([Jc, Ja, Jx]), tol, n).shape[1]

        def leftover(K: np.ndarray, J: np.ndarray) -> np.ndarray:
            """Columns of K (a null-space basis) along which J changes: directions J leaves free."""
            if K.shape[1] == 0 or J.shape[0] == 0:
                return np.zeros((0, self.model.nv))
            _, s, vt = np.linalg.svd(J @ K, full_matrices=False)
            big = s > tol * max(1.0, np.abs(J).max())
            dirs = (K @ vt[big].T).T
            full = np.zeros((len(dirs), self.model.nv))
            full[:, self.free_v] = dirs
            return full

        return Mobility(
            mobility=N.shape[1],
            task=self.n_task,
            actuated=len(self.act_v),
            idle=idle,
            closure_rank=n - N.shape[1],
            closure_rows=len(Jc),
            task_free=leftover(with_act, Jx),
            actuators_free=leftover(with_task, Ja),
        )
