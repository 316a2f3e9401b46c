"""The batched PMP engine: an actuator-space spring relaxed through ``J_inv`` into a pose trajectory.

Per step ``k`` (DESIGN.md, "PMP engine")::

    F_L     = K (q_ref - q) + D (dq_ref - dq)          actuator-space spring / damper
    dT      = (I - B_Q) C M(J) F_L                      M = J^T | DLS | A J^T
    T_k+1   = T_k + dT dt                               explicit Euler
    q_k+1   = schema q_a(T_k+1) | q_k + J dT dt | measured(k, T_k+1)

The damper acts on ``dq = J dT`` of the same step and is solved implicitly,
``(I + G D J) dT = G (K e + D dq_ref)`` with ``G = (I - B_Q) C M``, so it cannot
destabilise the step. Explicit Euler is stable while ``dt * max|eig(J G K)| < 2``;
:func:`run_pmp` checks that at the start pose and refuses unstable gains unless told not to.
A guard stops a diverging sample (non-finite values, actuator coordinates leaving the
stroke, error growing without bound) while the rest of the batch goes on; its trajectory
holds its last valid state, so a result never contains NaN set-points.

Two loops run these equations: the batched tensor loop (any batch size, device, dtype) and,
for one robot on the CPU in float64 with a schema that has a one-pose kernel
(``schema.pose_kernel()``: the analytic and learned schemas), the same step in numpy --
eager torch costs ~1-3 us per operation and the closed form alone makes ~160 aten calls (views
included) per batch-1 evaluation, so the numpy loop is 6-8x faster per step (analytic; PINN
4-6x; ``benchmarks/pmp.py``). Tests prove both give the same trajectories, statuses and guard decisions.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from typing import Literal

import numpy as np
import torch

from pkpmp.errors import LimitError, PkpmpError
from pkpmp.kinematics.limits import check_stroke, inverse_condition_number
from pkpmp.kinematics.schema import BodySchema
from pkpmp.pmp.references import (
    constant_reference,
    min_jerk_reference,
    terminal_attractor_gain,
    vtgs_reference,
)

__all__ = ["PMPConfig", "PMPResult", "UnstableGainError", "run_pmp", "stable_gain_limit"]


class UnstableGainError(PkpmpError, ValueError):
    """The explicit-Euler step would be unstable for the requested gains and time step."""


@dataclass(frozen=True)
class PMPConfig:
    """Gains and settings of a PMP run (SI units).

    Attributes:
        dt: time step [s].
        duration: horizon [s]; ``round(duration / dt)`` steps.
        tau: duration of the reference / time base [s].
        reference: ``"min_jerk"`` (the paper's), ``"vtgs"`` (virtual target pulled by the
            terminal-attractor gain) or ``"constant"`` (the goal itself, no time base).
        time_base: ``"none"``, or ``"terminal_attractor"``: the spring force is scaled by
            Morasso's ``Gamma(t) = s'/(1 - s)``, capped so that ``dt K Gamma <= 1`` (the guard
            of its singular end; without it the step diverges at dt = 4 ms for large K).
        K: actuator stiffness [1/s for the normalised admittance], scalar or ``(n_act,)``.
        D: actuator damping on the reference-velocity error, scalar or ``(n_act,)``.
        mapping: ``"admittance"`` (``A J^T``), ``"transpose"`` (``J^T``) or ``"dls"``.
        admittance: ``"metric"`` (``A = (J0^T J0)^-1`` at the start pose, so ``J0 A J0^T = I``),
            ``"metric_updated"`` (the same metric re-evaluated every step: ``J A J^T = I`` along
            the path; the default: the stability check at the start pose then holds along the
            whole path), a scalar, or an ``(n_pose,)`` diagonal. With ``"metric"`` a far target
            can leave the stable region at high K.
        dls_lambda: damping of ``J^T (J J^T + lambda^2 I)^-1``.
        B_Q: pose damping, ``(n_pose,)`` diagonal in ``[0, 1)`` or scalar.
        C: participation of each pose coordinate, ``(n_pose,)`` diagonal or scalar.
        feedback: ``"model"`` (schema ``q_a(T)``), ``"integrated"`` (``q += J dT dt``, the
            paper's Step 5) or ``"measured"`` (the ``measure`` callback of :func:`run_pmp`).
        check_stability: refuse gains for which explicit Euler is unstable at the start pose.
        divergence_factor: a sample whose actuator error exceeds this many times the largest
            excursion its motion asks for (start error or reference excursion, plus 10 mm) is
            stopped as diverging.
    """

    dt: float = 0.004
    duration: float = 6.0
    tau: float = 1.5
    reference: Literal["min_jerk", "vtgs", "constant"] = "min_jerk"
    time_base: Literal["none", "terminal_attractor"] = "none"
    K: float | tuple[float, ...] = 100.0
    D: float | tuple[float, ...] = 0.0
    mapping: Literal["admittance", "transpose", "dls"] = "admittance"
    admittance: str | float | tuple[float, ...] = "metric_updated"
    dls_lambda: float = 1e-3
    B_Q: float | tuple[float, ...] = 0.0
    C: float | tuple[float, ...] = 1.0
    feedback: Literal["model", "integrated", "measured"] = "model"
    check_stability: bool = True
    divergence_factor: float = 10.0

    @property
    def steps(self) -> int:
        return int(round(self.duration / self.dt))


@dataclass(frozen=True)
class PMPResult:
    """A batch of PMP trajectories (leading axis time, then batch).

    Attributes:
        time: ``(steps + 1,)`` [s].
        pose: ``(steps + 1, B, n_pose)`` [m, rad].
        q_a: ``(steps + 1, B, n_act)`` actuator state used by the loop.
        q_ref: ``(steps + 1, B, n_act)`` reference.
        force: ``(steps + 1, B, n_act)`` spring/damper force ``F_L`` (last row repeats).
        pose_rate: ``(steps + 1, B, n_pose)`` ``dT`` [m/s, rad/s] (last row repeats).
        q_target: ``(B, n_act)``.
        status: ``(B,)`` ``"ok"`` or ``"diverged: <reason> at step k"``.
        valid_steps: ``(B,)`` number of valid steps (``steps`` when ok).
        step_time: mean wall-clock time of one step (of the whole batch) [s].
        schema: the body schema that drove the run.
    """

    time: torch.Tensor
    pose: torch.Tensor
    q_a: torch.Tensor
    q_ref: torch.Tensor
    force: torch.Tensor
    pose_rate: torch.Tensor
    q_target: torch.Tensor
    status: tuple[str, ...]
    valid_steps: np.ndarray
    step_time: float
    schema: BodySchema = field(repr=False, compare=False)

    @cached_property
    def conditioning(self) -> np.ndarray:
        """``(steps + 1, B)`` conditioning of the run's ``J_inv`` along each trajectory,
        ``sigma_min / sigma_max`` (0 = singular; rotation columns scaled by the robot's
        characteristic length). Computed on first use from the stored poses, in chunks, so the
        loop never pays for an SVD per step (33 ms per step for 10,000 samples here)."""
        flat = self.pose.reshape(-1, self.pose.shape[-1])
        with torch.no_grad():
            J = [self.schema.J_inv(flat[i : i + 65536]).cpu().numpy() for i in range(0, len(flat), 65536)]
        cond = inverse_condition_number(np.concatenate(J), self.schema.robot.characteristic_length)
        return cond.reshape(self.pose.shape[:2])

    @property
    def ok(self) -> np.ndarray:
        return np.array([s == "ok" for s in self.status])

    @property
    def final_pose(self) -> torch.Tensor:
        return self.pose[-1]


def _vec(v, n: int, like: torch.Tensor, name: str) -> torch.Tensor:
    t = torch.as_tensor(v, dtype=like.dtype, device=like.device)
    if t.dim() == 0:
        t = t.expand(n)
    if t.shape != (n,) or not torch.isfinite(t).all():
        raise LimitError(f"{name} must be a finite scalar or {n} values, got {v!r}")
    return t


def _finite_or_zero(J: torch.Tensor) -> torch.Tensor:
    """``J`` with the matrices of non-finite samples zeroed, so batched linear algebra (SVD,
    eigenvalues) does not fail for the whole batch; the step itself still uses the true ``J``,
    so such a sample goes non-finite and the guard stops it."""
    ok = torch.isfinite(J).all(-1).all(-1)
    return torch.where(ok[..., None, None], J, torch.zeros_like(J))


def _metric(J: torch.Tensor) -> torch.Tensor:
    Js = _finite_or_zero(J)
    return torch.linalg.pinv(Js.transpose(-1, -2) @ Js)


def _mapping(cfg: PMPConfig, J: torch.Tensor, A: torch.Tensor | None) -> torch.Tensor:
    Jt = J.transpose(-1, -2)
    if cfg.mapping == "transpose":
        return Jt
    if cfg.mapping == "dls":
        eye = torch.eye(J.shape[-2], dtype=J.dtype, device=J.device)
        return Jt @ torch.linalg.inv(J @ Jt + cfg.dls_lambda**2 * eye)
    return A @ Jt


def _admittance(cfg: PMPConfig, J0: torch.Tensor) -> torch.Tensor | None:
    if cfg.mapping != "admittance":
        return None
    n_pose = J0.shape[-1]
    if isinstance(cfg.admittance, str):
        if cfg.admittance not in ("metric", "metric_updated"):
            raise LimitError(
                f"admittance must be 'metric', 'metric_updated', a scalar or {n_pose} values, got {cfg.admittance!r}"
            )
        return _metric(J0)
    return torch.diag_embed(_vec(cfg.admittance, n_pose, J0, "admittance")).expand_as(J0.transpose(-1, -2) @ J0)


def stable_gain_limit(
    cfg: PMPConfig, J0: torch.Tensor, A: torch.Tensor | None, bq: torch.Tensor, c: torch.Tensor, K: torch.Tensor
) -> torch.Tensor:
    """Per sample, the factor by which ``K`` may be scaled before explicit Euler is unstable.

    ``dt * max|eig(J G diag(K))| < 2`` with ``G = (I - B_Q) C M(J)`` at the start pose.
    """
    J0 = _finite_or_zero(J0)
    G = ((1 - bq) * c).unsqueeze(-1) * _mapping(cfg, J0, A)
    lam = torch.linalg.eigvals(J0 @ G * K).abs().amax(-1).clamp_min(1e-300)
    return 2.0 / (cfg.dt * lam)


def run_pmp(
    schema: BodySchema,
    q_target: torch.Tensor,
    pose0: torch.Tensor,
    cfg: PMPConfig = PMPConfig(),
    measure: Callable[[int, torch.Tensor], torch.Tensor] | None = None,
    reference: tuple[torch.Tensor, torch.Tensor] | None = None,
    q0: torch.Tensor | None = None,
) -> PMPResult:
    """Generate PMP trajectories from start poses towards target actuator coordinates.

    One robot (batch 1) on the CPU in float64 with a schema that has ``pose_kernel()`` runs through
    the one-robot numpy loop, everything else through the batched tensor loop: same equations, same
    results (module docstring).

    Args:
        schema: any body schema (analytic, Pinocchio, learned).
        q_target: ``(B, n_act)`` or ``(n_act,)`` target actuator coordinates.
        pose0: ``(B, n_pose)`` or ``(n_pose,)`` start poses (broadcast against the targets).
        cfg: gains and settings.
        measure: for ``feedback="measured"``: ``measure(k, pose_k+1) -> q (B, n_act)``.
        reference: an explicit ``(q_ref, dq_ref)``, each ``(steps + 1, B, n_act)`` (e.g. from
            :func:`~pkpmp.pmp.references.pose_reference_to_actuator`); overrides ``cfg.reference``.
        q0: ``(B, n_act)`` or ``(n_act,)`` actuator state at the start (e.g. measured); default the
            schema's ``q_a(pose0)``. With measured feedback the loop then runs on measured actuator
            coordinates and uses the schema for ``J_inv`` only (the paper's setup: the learned network
            supplies the Jacobian, the spring acts on the real leg lengths).

    Raises:
        LimitError: non-finite or out-of-stroke targets, wrong shapes, bad gains.
        UnstableGainError: explicit Euler unstable at the start pose (``check_stability``); the
            message gives the largest stable gain for this ``dt``.
    """
    robot = schema.robot
    n_act, n_pose = robot.n_act, robot.n_pose
    q_target = torch.as_tensor(q_target)
    pose0 = torch.as_tensor(pose0, dtype=q_target.dtype, device=q_target.device)
    if q_target.shape[-1] != n_act or pose0.shape[-1] != n_pose:
        raise LimitError(
            f"q_target must be (..., {n_act}) and pose0 (..., {n_pose}); got "
            f"{tuple(q_target.shape)} and {tuple(pose0.shape)}"
        )
    q_target, pose0 = q_target.reshape(-1, n_act), pose0.reshape(-1, n_pose)
    if q_target.shape[0] != pose0.shape[0] and 1 not in (q_target.shape[0], pose0.shape[0]):
        raise LimitError(f"{q_target.shape[0]} targets and {pose0.shape[0]} start poses do not broadcast")
    B = max(q_target.shape[0], pose0.shape[0])
    q_target = q_target.expand(B, n_act).clone()
    pose0 = pose0.expand(B, n_pose).clone()
    check_stroke(robot, q_target.detach().cpu().numpy())
    if not torch.isfinite(pose0).all():
        raise LimitError("start poses must be finite")
    if not (cfg.dt > 0 and cfg.duration > 0):
        raise LimitError(f"dt and duration must be positive, got dt={cfg.dt}, duration={cfg.duration}")
    if cfg.feedback == "measured" and measure is None:
        raise LimitError("feedback='measured' needs a measure(k, pose) callback")
    if cfg.feedback not in ("model", "integrated", "measured"):
        raise LimitError(f"feedback must be 'model', 'integrated' or 'measured', got {cfg.feedback!r}")
    if cfg.mapping not in ("admittance", "transpose", "dls"):
        raise LimitError(f"mapping must be 'admittance', 'transpose' or 'dls', got {cfg.mapping!r}")
    K = _vec(cfg.K, n_act, q_target, "K")
    D = _vec(cfg.D, n_act, q_target, "D")
    bq = _vec(cfg.B_Q, n_pose, q_target, "B_Q")
    c = _vec(cfg.C, n_pose, q_target, "C")
    if (K < 0).any() or (D < 0).any() or (bq < 0).any() or (bq >= 1).any():
        raise LimitError("K and D must be >= 0 and B_Q in [0, 1)")

    if cfg.reference not in ("min_jerk", "vtgs", "constant") or cfg.time_base not in ("none", "terminal_attractor"):
        raise LimitError(
            f"reference must be 'min_jerk', 'vtgs' or 'constant' and time_base 'none' or "
            f"'terminal_attractor'; got {cfg.reference!r}, {cfg.time_base!r}"
        )
    steps = cfg.steps
    t = torch.arange(steps + 1, dtype=q_target.dtype, device=q_target.device) * cfg.dt
    if cfg.time_base == "terminal_attractor":
        gain = terminal_attractor_gain(t, cfg.tau, cfg.dt * float(K.max()))
        K_peak = K * gain.max()
    else:
        gain, K_peak = None, K

    with torch.no_grad():
        q0_schema, J0 = schema.q_a_and_J_inv(pose0)
        q0 = (
            q0_schema
            if q0 is None
            else torch.as_tensor(q0, dtype=q0_schema.dtype, device=q0_schema.device).expand_as(q0_schema).clone()
        )
        try:
            check_stroke(robot, q0.cpu().numpy())
        except LimitError as e:
            raise LimitError(f"start pose: the schema's actuator coordinates are not valid: {e}") from e
        A = _admittance(cfg, J0)
        if cfg.check_stability:
            limit = stable_gain_limit(cfg, J0, A, bq, c, K_peak)
            if (limit <= 1.0).any():
                k = int(torch.argmin(limit))
                kmax = float(K.max() * limit[k])
                raise UnstableGainError(
                    f"explicit Euler is unstable for K = {K.max().item():g} at dt = {cfg.dt:g} s (sample {k}: "
                    f"dt * K * lambda_max(J M) = {2.0 / float(limit[k]):.3f} >= 2); the largest stable gain "
                    f"for this dt is K < {kmax:.4g} (or lower dt, or pass check_stability=False)"
                )
        if reference is not None:
            q_ref, dq_ref = (
                x if x.dim() == 3 else x.unsqueeze(1)
                for x in (torch.as_tensor(r_, dtype=q0.dtype, device=q0.device) for r_ in reference)
            )
            if q_ref.shape[0] != steps + 1 or dq_ref.shape[0] != steps + 1:
                raise LimitError(f"the explicit reference needs {steps + 1} time steps, got {q_ref.shape[0]}")
            q_ref, dq_ref = q_ref.expand(steps + 1, B, n_act), dq_ref.expand(steps + 1, B, n_act)
            if not (torch.isfinite(q_ref).all() and torch.isfinite(dq_ref).all()):
                raise LimitError("the explicit reference contains non-finite values")
            check_stroke(robot, q_ref.cpu().numpy())
        elif cfg.reference == "constant":
            q_ref, dq_ref = constant_reference(q_target, t)
        elif cfg.reference == "vtgs":
            q_ref, dq_ref = vtgs_reference(q0, q_target, t, cfg.tau)
        else:
            q_ref, dq_ref = min_jerk_reference(q0, q_target, t, cfg.tau)
        # Largest excursion the motion itself asks for: start error and reference excursion.
        e0 = torch.maximum((q_target - q0).abs().amax(-1), (q_ref - q_target).abs().amax(0).amax(-1))
        plan = _Plan(
            cfg=cfg,
            schema=schema,
            measure=measure,
            K=K,
            D=D,
            S=(1 - bq) * c,
            gain=gain,
            A=A,
            q_ref=q_ref,
            dq_ref=dq_ref,
            q_target=q_target,
            bound=cfg.divergence_factor * e0 + 0.01,
            lo=torch.as_tensor(robot.stroke_lower, dtype=q0.dtype, device=q0.device),
            hi=torch.as_tensor(robot.stroke_upper, dtype=q0.dtype, device=q0.device),
        )
        kernel = getattr(schema, "pose_kernel", None)
        if B == 1 and q0.device.type == "cpu" and q0.dtype == torch.float64 and kernel is not None:
            pose, qs, force, rate, status, valid, step_time = _loop_one_robot(plan, kernel(), pose0, q0, J0)
        else:
            pose, qs, force, rate, status, valid, step_time = _loop_batched(plan, pose0, q0, J0)
        force[steps], rate[steps] = force[steps - 1], rate[steps - 1]
    return PMPResult(t, pose, qs, q_ref, force, rate, q_target, tuple(status), valid, step_time, schema)


@dataclass(frozen=True)
class _Plan:
    """Everything a loop needs, validated and on the run's device and dtype."""

    cfg: PMPConfig
    schema: BodySchema
    measure: Callable | None
    K: torch.Tensor  # (n_act,)
    D: torch.Tensor  # (n_act,)
    S: torch.Tensor  # (n_pose,) diagonal of (I - B_Q) C
    gain: torch.Tensor | None  # (steps + 1,) time-base gain
    A: torch.Tensor | None  # (B, n_pose, n_pose) admittance at the start pose
    q_ref: torch.Tensor  # (steps + 1, B, n_act)
    dq_ref: torch.Tensor
    q_target: torch.Tensor  # (B, n_act)
    bound: torch.Tensor  # (B,) divergence bound on the actuator error
    lo: torch.Tensor  # (n_act,) stroke
    hi: torch.Tensor

    @property
    def damped(self) -> bool:
        return bool((self.D > 0).any())

    @property
    def exact_inverse(self) -> bool:
        """With the updated metric and a square ``J``, ``M = (J^T J)^-1 J^T = J^-1``: solve, don't invert."""
        cfg = self.cfg
        return (
            cfg.mapping == "admittance"
            and cfg.admittance == "metric_updated"
            and self.schema.robot.n_act == self.schema.robot.n_pose
        )


def _divergence_reason(finite: bool, in_stroke: bool) -> str:
    return (
        "non-finite state"
        if not finite
        else "actuator left its stroke"
        if not in_stroke
        else "error growing without bound"
    )


def _loop_batched(plan: _Plan, pose0: torch.Tensor, q0: torch.Tensor, J0: torch.Tensor):
    """The batched tensor loop (any batch, device and dtype)."""
    cfg, schema, K, D, S, gain, lo, hi = plan.cfg, plan.schema, plan.K, plan.D, plan.S, plan.gain, plan.lo, plan.hi
    q_ref, dq_ref, q_target, bound, A = plan.q_ref, plan.dq_ref, plan.q_target, plan.bound, plan.A
    steps, (B, n_pose) = cfg.steps, pose0.shape
    pose = torch.empty(steps + 1, B, n_pose, dtype=q0.dtype, device=q0.device)
    qs = torch.empty(steps + 1, B, q0.shape[-1], dtype=q0.dtype, device=q0.device)
    force = torch.zeros_like(qs)
    rate = torch.zeros_like(pose)
    pose[0], qs[0] = pose0, q0
    T, q, J = pose0.clone(), q0.clone(), J0
    alive = torch.ones(B, dtype=torch.bool, device=q0.device)
    valid = np.full(B, steps)
    status = ["ok"] * B
    eye = torch.eye(n_pose, dtype=q0.dtype, device=q0.device)
    damped, exact_inverse = plan.damped, plan.exact_inverse
    all_alive = True
    t_start = time.perf_counter()
    for k in range(steps):
        e = q_ref[k] - q
        F = (K if gain is None else K * gain[k]) * e + D * dq_ref[k]
        if exact_inverse and not damped:
            # solve_ex never raises: a singular or non-finite J gives info != 0 or NaN, and the
            # NaN step is caught by the guard for that sample only.
            sol, info = torch.linalg.solve_ex(J, F)
            dT = S * torch.where((info == 0).unsqueeze(-1), sol, torch.full_like(sol, float("nan")))
        else:
            if exact_inverse:
                M, info = torch.linalg.inv_ex(J)
                M = torch.where((info == 0)[..., None, None], M, torch.full_like(M, float("nan")))
            else:
                if cfg.admittance == "metric_updated" and cfg.mapping == "admittance":
                    A = _metric(J)
                M = _mapping(cfg, J, A)
            G = S.unsqueeze(-1) * M
            rhs = (G @ F.unsqueeze(-1)).squeeze(-1)
            if damped:
                dT = torch.linalg.solve(eye + G @ (D.unsqueeze(-1) * J), rhs)
                F = F - D * (J @ dT.unsqueeze(-1)).squeeze(-1)
            else:
                dT = rhs
        T_new = T + dT * cfg.dt
        if cfg.feedback == "model":
            q_new, J_new = schema.q_a_and_J_inv(T_new)
        elif cfg.feedback == "integrated":
            q_new = q + (J @ dT.unsqueeze(-1)).squeeze(-1) * cfg.dt
            J_new = schema.J_inv(T_new)
        else:
            q_new = torch.as_tensor(plan.measure(k, T_new), dtype=q0.dtype, device=q0.device)
            J_new = schema.J_inv(T_new)
        # NaN fails every comparison, so the stroke test also rejects a non-finite q_new.
        good = (
            torch.isfinite(T_new).all(-1)
            & ((q_new >= lo) & (q_new <= hi)).all(-1)
            & ((q_target - q_new).abs().amax(-1) <= bound)
        )
        bad = alive & ~good
        any_bad = bool(bad.any())
        if any_bad:
            finite = torch.isfinite(T_new).all(-1) & torch.isfinite(q_new).all(-1)
            in_stroke = ((q_new >= lo) & (q_new <= hi)).all(-1)
            for i in torch.nonzero(bad).flatten().tolist():
                status[i] = f"diverged: {_divergence_reason(bool(finite[i]), bool(in_stroke[i]))} at step {k + 1}"
                valid[i] = k
            alive = alive & ~bad
        if any_bad or not all_alive:
            all_alive = False
            keep = alive.unsqueeze(-1)
            T = torch.where(keep, T_new, T)
            q = torch.where(keep, q_new, q)
            J = torch.where(keep.unsqueeze(-1), J_new, J)
            F = torch.where(keep, F, torch.zeros_like(F))
            dT = torch.where(keep, dT, torch.zeros_like(dT))
        else:
            T, q, J = T_new, q_new, J_new
        pose[k + 1], qs[k + 1] = T, q
        force[k], rate[k] = F, dT
    step_time = (time.perf_counter() - t_start) / max(steps, 1)
    return pose, qs, force, rate, status, valid, step_time


def _np_solve(J: np.ndarray, F: np.ndarray) -> np.ndarray:
    try:
        return np.linalg.solve(J, F)
    except np.linalg.LinAlgError:  # exactly singular: a NaN step, which the guard stops
        return np.full(np.broadcast_shapes(J.shape[:-1], F.shape), np.nan)


def _np_inv(J: np.ndarray) -> np.ndarray:
    try:
        return np.linalg.inv(J)
    except np.linalg.LinAlgError:
        return np.full_like(J, np.nan)


def _loop_one_robot(plan: _Plan, kernel, pose0: torch.Tensor, q0: torch.Tensor, J0: torch.Tensor):
    """The same step for one robot on the CPU in float64 numpy, the schema evaluated by its one-pose
    kernel (``schema.pose_kernel()``): eager torch costs ~1-3 us per operation and a batch-1 step makes
    hundreds of aten calls; numpy ~1 us per call and far fewer calls (the ``benchmarks/pmp.py``
    one-step figures). Every
    equation, branch and guard is the batched loop's; ``tests/test_one_robot_loop.py`` proves both
    give the same trajectories."""
    cfg, measure = plan.cfg, plan.measure
    K, D, S, lo, hi = (x.numpy() for x in (plan.K, plan.D, plan.S, plan.lo, plan.hi))
    gain = None if plan.gain is None else plan.gain.tolist()
    q_ref, dq_ref = plan.q_ref[:, 0].numpy(), plan.dq_ref[:, 0].numpy()
    q_target, bound = plan.q_target[0].numpy(), float(plan.bound[0])
    A = None if plan.A is None else plan.A[0].numpy()
    T, q, J = pose0[0].numpy().copy(), q0[0].numpy().copy(), J0[0].numpy().copy()
    steps, n_pose, n_act, dt = cfg.steps, len(T), len(q), cfg.dt
    pose, qs = np.empty((steps + 1, n_pose)), np.empty((steps + 1, n_act))
    force, rate = np.zeros((steps + 1, n_act)), np.zeros((steps + 1, n_pose))
    pose[0], qs[0] = T, q
    status, valid, steps_run = "ok", steps, steps
    damped, exact_inverse = plan.damped, plan.exact_inverse
    updated = cfg.mapping == "admittance" and cfg.admittance == "metric_updated"
    eye_pose, eye_act = np.eye(n_pose), np.eye(n_act)
    DJ = D[:, None]
    t_start = time.perf_counter()
    for k in range(steps):
        F = (K if gain is None else K * gain[k]) * (q_ref[k] - q)
        if damped:
            F = F + D * dq_ref[k]
        if exact_inverse and not damped:
            dT = S * _np_solve(J, F)
        else:
            if exact_inverse:
                M = _np_inv(J)
            elif cfg.mapping == "transpose":
                M = J.T
            elif cfg.mapping == "dls":
                M = J.T @ _np_inv(J @ J.T + cfg.dls_lambda**2 * eye_act)
            else:
                if updated:
                    A = np.linalg.pinv(J.T @ J) if np.isfinite(J).all() else np.zeros((n_pose, n_pose))
                M = A @ J.T
            G = S[:, None] * M
            dT = G @ F
            if damped:
                dT = _np_solve(eye_pose + G @ (DJ * J), dT)
                F = F - D * (J @ dT)
        T_new = T + dT * dt
        if cfg.feedback == "model":
            q_new, J_new = kernel(T_new)
        elif cfg.feedback == "integrated":
            q_new, J_new = q + (J @ dT) * dt, kernel(T_new)[1]
        else:
            q_new = torch.as_tensor(measure(k, torch.from_numpy(T_new)[None]), dtype=torch.float64)
            q_new, J_new = q_new.reshape(n_act).numpy(), kernel(T_new)[1]
        # NaN fails every comparison, so the stroke test also rejects a non-finite q_new.
        finite = bool(np.isfinite(T_new).all())
        in_stroke = bool((q_new >= lo).all() and (q_new <= hi).all())
        if not (finite and in_stroke and np.abs(q_target - q_new).max() <= bound):
            finite = finite and bool(np.isfinite(q_new).all())
            status, valid = f"diverged: {_divergence_reason(finite, in_stroke)} at step {k + 1}", k
            pose[k + 1 :], qs[k + 1 :] = T, q  # the trajectory holds its last valid state
            force[k:], rate[k:] = 0.0, 0.0
            steps_run = k + 1
            break
        T, q, J = T_new, q_new, J_new
        pose[k + 1], qs[k + 1], force[k], rate[k] = T, q, F, dT
    step_time = (time.perf_counter() - t_start) / max(steps_run, 1)
    return (
        torch.from_numpy(pose)[:, None],
        torch.from_numpy(qs)[:, None],
        torch.from_numpy(force)[:, None],
        torch.from_numpy(rate)[:, None],
        [status],
        np.array([valid]),
        step_time,
    )
