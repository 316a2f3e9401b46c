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
stroke, error growing without bound, or a bounded oscillation: the pose step reversing every period
for :data:`OSCILLATION_STEPS` periods without decaying -- explicit Euler past its limit where ``J_inv``
is wrong, which a bound on the error never sees) while the rest of the batch goes on; its trajectory
holds its last valid state, so a result never contains NaN set-points.

Two loops run these equations: the batched tensor loop (any batch size, device, dtype) and,
for one robot on the CPU in float64 with a schema that has a one-pose kernel
(``schema.pose_kernel()``: the analytic and learned schemas), the same step in numpy: at batch 1
eager torch's per-operation dispatch, not arithmetic, is the cost, and numpy needs far fewer calls
(``benchmarks/pmp.py`` times both; ``benchmarks/results/pmp.json``). Tests prove both give the same
trajectories, statuses and guard decisions.
"""

from __future__ import annotations

import functools
import math
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, Literal, TypeAlias

import numpy as np
import torch

from pkpmp.errors import ConfigError, LimitError, PkpmpWarning
from pkpmp.kinematics.geometric import geometric_schema
from pkpmp.kinematics.limits import check_stroke, inverse_condition_number
from pkpmp.kinematics.safety import SafetyModel
from pkpmp.kinematics.schema import BodySchema, PoseKernel, PoseKernelSchema
from pkpmp.pmp.references import (
    constant_reference,
    min_jerk_reference,
    terminal_attractor_gain,
    vtgs_reference,
)
from pkpmp.robot.description import Robot
from pkpmp.validation import check_memory, number

__all__ = [
    "MeasureCallback",
    "PMPConfig",
    "PMPPlan",
    "PMPResult",
    "UnstableGainError",
    "plan_pmp",
    "run_plan",
    "run_pmp",
    "stable_gain_limit",
    "divergence_reason",
    "OSCILLATION_STEPS",
    "step_floor",
    "WrenchCallback",
]

#: an array of either loop: a torch tensor (the batched loop) or a numpy array (the one-robot loop)
Array: TypeAlias = Any
#: an array a user passes: a tensor, a numpy array, a list or a number
ArrayLike: TypeAlias = "torch.Tensor | np.ndarray | list[Any] | tuple[Any, ...] | float"
#: ``measure(k, pose_k+1 (B, n_pose)) -> q (B, n_act)``: measured actuator coordinates for step ``k``
MeasureCallback: TypeAlias = Callable[[int, torch.Tensor], Any]
#: ``wrench(k, pose_k (B, n_pose)) -> w (B, n_pose)``: the external wrench on the output at step ``k`` in task
#: coordinates [N along x, y, z; N m about the roll, pitch, yaw coordinates] (a force/torque sensor, a model)
WrenchCallback: TypeAlias = Callable[[int, torch.Tensor], Any]
#: what a loop returns: pose, q_a, force, rate (time-major tensors), statuses, valid steps, step time [s]
LoopOutput: TypeAlias = tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, list[str], np.ndarray, float]


#: largest gain, damping, participation or admittance accepted (see :class:`PMPConfig`)
_MAX_GAIN = 1e9


class UnstableGainError(ConfigError):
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
        field_gain: strength of the limits' repulsive fields (a run with ``safety``), ``kappa = field_gain
            * max(K)`` [m^2/s]: the pose force is ``-kappa grad U`` of the barrier potential ``U``
            (:meth:`~pkpmp.kinematics.safety.SafetyModel.potential`); the step control keeps every margin
            >= 0 whatever the gain.
        wrench_admittance: ``A_w``, how fast an external wrench moves the pose (a run with ``wrench``):
            ``dT += A_w w_ext``, scalar or ``(n_pose,)`` diagonal [m/(N s) for positions, rad/(N m s) for angles].
            At equilibrium against the actuator spring a steady push ``f`` moves the pose by about ``A_w f / K``
            (the metric admittance makes the spring's pose stiffness ``K``): the default 1e-3 yields 0.1 mm to a
            10 N push at K = 100.
        environment_stiffness: the stiffest contact the wrench may come from [N/m or N m/rad] (0: none stated):
            the stability check requires ``dt A_w k_env <= 1`` (explicit Euler on ``dT = -A_w k_env T``).

    Every value is checked when the config is built (:class:`~pkpmp.errors.ConfigError` names the
    field, the value and the valid range): ``dt`` in (0, 1] s, ``duration`` and ``tau`` in
    (0, 1e6] s with at least one step, gains ``K``, ``D``, ``C``, a numeric ``admittance`` and
    ``dls_lambda`` finite and in [0, 1e9] (larger values cannot be stable at any usable ``dt`` and
    overflow the linear algebra), ``B_Q`` in [0, 1), ``divergence_factor`` in (0, 1e6].
    Per-actuator and per-coordinate lengths are checked against the robot in :func:`run_pmp`.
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
    field_gain: float = 1e-4
    wrench_admittance: float | tuple[float, ...] = 1e-3
    environment_stiffness: float = 0.0

    def __post_init__(self) -> None:
        def choice(name: str, value: object, valid: tuple[str, ...]) -> None:
            if not isinstance(value, str) or value not in valid:
                raise ConfigError(f"{name} must be one of {', '.join(map(repr, valid))}; got {value!r}")

        def gain(name: str, value: object, hi: float = _MAX_GAIN, hi_open: bool = False) -> None:
            arr = np.asarray(value, dtype=object)
            if arr.ndim > 1 or arr.size == 0:
                raise ConfigError(f"{name} must be a scalar or one value per coordinate; got {value!r}")
            vals = [number(name, v, lo=0.0, hi=hi, hi_open=hi_open) for v in arr.ravel()]
            object.__setattr__(self, name, vals[0] if arr.ndim == 0 else tuple(vals))

        for name, hi in (("dt", 1.0), ("duration", 1e6), ("tau", 1e6)):
            object.__setattr__(self, name, number(name, getattr(self, name), lo=0.0, lo_open=True, hi=hi, unit="s"))
        if self.steps < 1:
            raise ConfigError(
                f"duration {self.duration:g} s is shorter than half a step of dt = {self.dt:g} s: the run would "
                f"have 0 steps; give duration >= dt"
            )
        choice("reference", self.reference, ("min_jerk", "vtgs", "constant"))
        choice("time_base", self.time_base, ("none", "terminal_attractor"))
        choice("mapping", self.mapping, ("admittance", "transpose", "dls"))
        choice("feedback", self.feedback, ("model", "integrated", "measured"))
        for name in ("K", "D", "C"):
            gain(name, getattr(self, name))
        if max(np.atleast_1d(self.K)) == 0:
            raise ConfigError(
                "K is 0 for every actuator: the spring has no stiffness and nothing would move; give K > 0"
            )
        gain("B_Q", self.B_Q, hi=1.0, hi_open=True)
        if isinstance(self.admittance, str):
            choice("admittance", self.admittance, ("metric", "metric_updated"))
        else:
            gain("admittance", self.admittance)
        object.__setattr__(self, "dls_lambda", number("dls_lambda", self.dls_lambda, lo=0.0, hi=_MAX_GAIN))
        object.__setattr__(
            self, "divergence_factor", number("divergence_factor", self.divergence_factor, lo=0.0, lo_open=True, hi=1e6)
        )
        object.__setattr__(self, "field_gain", number("field_gain", self.field_gain, lo=0.0, hi=1e3, unit="m^2"))
        gain("wrench_admittance", self.wrench_admittance)
        object.__setattr__(
            self, "environment_stiffness", number("environment_stiffness", self.environment_stiffness, lo=0.0, hi=1e12)
        )
        A_w = float(np.max(np.atleast_1d(self.wrench_admittance)))
        if self.check_stability and self.dt * A_w * self.environment_stiffness > 1.0:
            raise UnstableGainError(
                f"wrench_admittance {A_w:g} against an environment of stiffness {self.environment_stiffness:g} is "
                f"unstable at dt = {self.dt:g} s (dt A_w k_env = {self.dt * A_w * self.environment_stiffness:.3g} "
                f"> 1); the largest stable wrench_admittance is {1.0 / (self.dt * self.environment_stiffness):.3g}"
            )
        if not isinstance(self.check_stability, bool):
            raise ConfigError(f"check_stability must be True or False; got {self.check_stability!r}")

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
        safety: the limits the run respected (``None``: limits off); with them a status may be
            ``"limited: <constraint> <value> <op> limit <limit>"``: the target lies beyond a limit and the run
            ended at the safe pose nearest it that the fields reach.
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
    safety: SafetyModel | None = field(default=None, repr=False, compare=False)

    @cached_property
    def conditioning(self) -> np.ndarray:
        """``(steps + 1, B)`` conditioning of the run's ``J_inv`` along each trajectory,
        ``sigma_min / sigma_max`` (0 = singular, NaN where the schema's ``J_inv`` is not finite;
        rotation columns scaled by the robot's characteristic length). Computed on first use from
        the stored poses, one chunk at a time (only the ratios are kept), so the loop never pays for
        an SVD per step and the Jacobians of a long batched run are never all in memory."""
        flat = self.pose.reshape(-1, self.pose.shape[-1])
        robot = self.schema.robot
        chunks = []
        with torch.no_grad():
            for i in range(0, len(flat), 65536):
                J = self.schema.J_inv(flat[i : i + 65536]).cpu().numpy()
                chunks.append(inverse_condition_number(J, robot.characteristic_length, robot.angular_coordinates))
        return np.concatenate(chunks).reshape(self.pose.shape[:2])

    @property
    def ok(self) -> np.ndarray:
        return np.array([s == "ok" for s in self.status])

    @property
    def final_pose(self) -> torch.Tensor:
        return self.pose[-1]


def _vec(v: float | tuple[float, ...] | str, n: int, like: torch.Tensor, name: str) -> torch.Tensor:
    """A config value (scalar or ``n`` values, range-checked by :class:`PMPConfig`) as an ``(n,)`` tensor."""
    t = torch.as_tensor(v, dtype=like.dtype, device=like.device)
    if t.dim() == 0:
        t = t.expand(n)
    if t.shape != (n,):
        raise ConfigError(f"{name} must be a scalar or {n} values for this robot, got {len(t)} values: {v!r}")
    return t


def _finite_rows(X: torch.Tensor) -> torch.Tensor:
    """``(...,)`` mask of the matrices ``(..., m, n)`` whose entries are all finite."""
    return torch.isfinite(X).all(-1).all(-1)


def _finite_or_zero(X: torch.Tensor) -> torch.Tensor:
    """``X`` with its non-finite matrices zeroed, so batched linear algebra runs for the whole batch:
    LAPACK's eigenvalue and SVD routines crash the interpreter on NaN input (MKL's DGEBAL: signal 11)
    and never return on infinities. The step itself still uses the true ``J``, so such a sample goes
    non-finite and the guard stops it."""
    return torch.where(_finite_rows(X)[..., None, None], X, torch.zeros_like(X))


def _metric(J: torch.Tensor) -> torch.Tensor:
    """``(J^T J)^+``; zero for a sample whose ``J`` or ``J^T J`` is not finite (overflow)."""
    Js = _finite_or_zero(J)
    return torch.linalg.pinv(_finite_or_zero(Js.transpose(-1, -2) @ Js))


def _nan_where_failed(X: torch.Tensor, info: torch.Tensor) -> torch.Tensor:
    """The result of a ``*_ex`` solve with NaN wherever it failed (singular), for the guard to see."""
    return torch.where((info == 0).reshape(*info.shape, *([1] * (X.dim() - info.dim()))), X, torch.nan)


class _TorchOps:
    """Linear algebra of the batched loop: ``(B, m, n)`` tensors; a failed (singular) solve gives NaN for that
    sample. LU (``solve_ex``, ``inv_ex``) passes NaN and infinities through as NaN without raising, so only
    the SVD-based metric needs :func:`_finite_or_zero`."""

    @staticmethod
    def solve(A: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        return _nan_where_failed(*torch.linalg.solve_ex(A, b))

    @staticmethod
    def inv(A: torch.Tensor) -> torch.Tensor:
        return _nan_where_failed(*torch.linalg.inv_ex(A))

    metric = staticmethod(_metric)


class _NumpyOps:
    """The same for one robot: ``(m, n)`` float64 arrays (numpy's solve already passes NaN through)."""

    @staticmethod
    def solve(A: np.ndarray, b: np.ndarray) -> np.ndarray:
        try:
            return np.linalg.solve(A, b)
        except np.linalg.LinAlgError:  # exactly singular: a NaN step, which the guard stops
            return np.full(np.broadcast_shapes(A.shape[:-1], b.shape), np.nan)

    @staticmethod
    def inv(A: np.ndarray) -> np.ndarray:
        try:
            return np.linalg.inv(A)
        except np.linalg.LinAlgError:
            return np.full_like(A, np.nan)

    @staticmethod
    def metric(J: np.ndarray) -> np.ndarray:
        JtJ = J.T @ J
        return np.linalg.pinv(JtJ) if np.isfinite(JtJ).all() else np.zeros_like(JtJ)


def _matvec(M: Array, v: Array) -> Array:
    """``M @ v`` for a matrix and a vector, batched or not, torch or numpy."""
    return (M @ v[..., None])[..., 0]


def _mapping(ops: type[_TorchOps] | type[_NumpyOps], cfg: PMPConfig, J: Array, A: Array | None) -> Array:
    """The map ``M`` from actuator force to pose rate (paper eq. 3: ``A J_inv^T``; or ``J_inv^-1``,
    ``J_inv^T``, damped least squares), for either loop's arrays."""
    Jt = J.swapaxes(-1, -2)
    if cfg.mapping == "transpose":
        return Jt
    if cfg.mapping == "dls":
        return Jt @ ops.inv(J @ Jt + cfg.dls_lambda**2 * _eye_like(J, J.shape[-2]))
    if isinstance(cfg.admittance, str) and cfg.admittance == "metric_updated":
        A = ops.metric(J)
    return A @ Jt


def _eye_like(X: Array, n: int) -> Array:
    if isinstance(X, torch.Tensor):
        return torch.eye(n, dtype=X.dtype, device=X.device)
    return _np_eye(n)


@functools.cache
def _np_eye(n: int) -> np.ndarray:
    eye = np.eye(n)
    eye.flags.writeable = False
    return eye


def _pose_rate(
    ops: type[_TorchOps] | type[_NumpyOps],
    plan_flags: tuple[bool, bool],
    cfg: PMPConfig,
    S: Array,
    D: Array,
    J: Array,
    F: Array,
    A: Array | None,
) -> tuple[Array, Array]:
    """One PMP step's pose rate ``dT/dt`` and the actuator force after damping: the equations of both
    loops, written once (torch ``(B, ...)`` tensors with :class:`_TorchOps`, numpy with :class:`_NumpyOps`).

    ``dT = S M F`` with ``S = (I - B_Q) C``; with actuator damping ``D`` the force ``F - D J dT`` is
    implicit in ``dT``: ``(I + S M D J) dT = S M F``. With the updated metric and a square ``J`` the
    mapping is ``J^-1``: a solve, not an inverse.
    """
    exact_inverse, damped = plan_flags
    if exact_inverse and not damped:
        return S * ops.solve(J, F), F
    M = ops.inv(J) if exact_inverse else _mapping(ops, cfg, J, A)
    G = S[..., None] * M
    dT = _matvec(G, F)
    if damped:
        dT = ops.solve(_eye_like(J, J.shape[-1]) + G @ (D[:, None] * J), dT)
        F = F - D * _matvec(J, dT)
    return dT, F


def _admittance(cfg: PMPConfig, J0: torch.Tensor) -> torch.Tensor | None:
    if cfg.mapping != "admittance":
        return None
    if isinstance(cfg.admittance, str):
        return _metric(J0)
    diag = _vec(cfg.admittance, J0.shape[-1], J0, "admittance")
    return torch.diag_embed(diag).expand_as(J0.transpose(-1, -2) @ J0)


def stable_gain_limit(
    cfg: PMPConfig, J0: torch.Tensor, A: torch.Tensor | None, bq: torch.Tensor, c: torch.Tensor, K: torch.Tensor
) -> torch.Tensor:
    """Per sample, the factor by which ``K`` may be scaled before explicit Euler is unstable.

    ``dt * max|eig(J G diag(K))| < 2`` with ``G = (I - B_Q) C M(J)`` at the start pose. The matrix
    is scaled to unit size before the eigenvalue routine (its eigenvalues scale with it), so large
    but finite gains cannot overflow inside LAPACK; a sample whose matrix is not finite (a NaN
    Jacobian, or gains so large that the product overflows) gets ``0``: unstable.
    """
    finite_J = _finite_rows(J0)
    J0 = _finite_or_zero(J0)
    G = ((1 - bq) * c).unsqueeze(-1) * _mapping(_TorchOps, cfg, J0, A)
    P = J0 @ G * K
    finite = finite_J & _finite_rows(P)
    P = _finite_or_zero(P)
    scale = P.abs().amax((-1, -2)).clamp_min(1e-300)
    lam = torch.linalg.eigvals(P / scale[..., None, None]).abs().amax(-1) * scale
    limit = 2.0 / (cfg.dt * lam.clamp_min(1e-300))
    return torch.where(finite, limit, torch.zeros_like(limit))


def _wrench(w: object, like: torch.Tensor) -> torch.Tensor:
    """The wrench callback's answer as a ``like``-shaped tensor (a non-finite row: the guard stops that sample)."""
    w_t = _as_float_tensor(w, "the wrench callback's w", like=like)
    if w_t.numel() != like.numel():
        raise ConfigError(
            f"the wrench callback must return {tuple(like.shape)} values [N, N m]; got {tuple(w_t.shape)}"
        )
    return w_t.reshape(like.shape)


def _as_float_tensor(x: object, name: str, like: torch.Tensor | None = None) -> torch.Tensor:
    """A user array as a float tensor: integers and float16/bfloat16 become float64 (half precision with a
    warning stating the resolution it carried); float32 and float64 are kept (a float32 run is a choice);
    ``like`` fixes dtype and device."""
    try:  # lists and Python floats go through numpy, whose default is float64 (torch's is float32)
        t = x if isinstance(x, torch.Tensor) else torch.as_tensor(np.asarray(x))
    except (TypeError, ValueError, RuntimeError) as e:
        raise ConfigError(f"{name} must be an array of numbers; got {type(x).__name__}") from e
    if t.is_complex() or t.dtype == torch.bool:
        raise ConfigError(f"{name} must be real numbers; got dtype {t.dtype}")
    if t.dtype in (torch.float16, torch.bfloat16):
        _warn_half_precision(t, name)
    if like is not None:
        return t.to(dtype=like.dtype, device=like.device)
    if t.dtype not in (torch.float32, torch.float64):
        t = t.to(torch.float64)
    return t


def _warn_half_precision(t: torch.Tensor, name: str) -> None:
    """Warn that half-precision values were promoted, with the resolution they carried: half the spacing of
    representable numbers at their largest magnitude (m or rad). ``stacklevel`` names the caller of
    :func:`run_pmp` (through ``plan_pmp`` and its helpers)."""
    big = float(t.detach().abs().double().max()) if t.numel() else 0.0
    step = 0.5 * torch.finfo(t.dtype).eps * 2.0 ** math.floor(math.log2(big)) if big > 0 else 0.0
    warnings.warn(
        f"{name} is {str(t.dtype).replace('torch.', '')}: its values carry only {step:.3g} (m or rad) of resolution "
        f"at their largest magnitude {big:.3g}; promoted to float64 as they are (give float32 or float64 for "
        "the precision the run has)",
        PkpmpWarning,
        stacklevel=6,
    )


def run_pmp(
    schema: BodySchema,
    q_target: ArrayLike | None = None,
    pose0: ArrayLike | None = None,
    cfg: PMPConfig = PMPConfig(),
    measure: MeasureCallback | None = None,
    reference: tuple[ArrayLike, ArrayLike] | None = None,
    q0: ArrayLike | None = None,
    target_pose: ArrayLike | None = None,
    safety: SafetyModel | None = None,
    wrench: WrenchCallback | None = None,
) -> PMPResult:
    """Generate PMP trajectories from start poses towards target actuator coordinates.

    One robot (batch 1) on the CPU in float64 with a schema that has ``pose_kernel()`` runs through
    the one-robot numpy loop, everything else through the batched tensor loop: same equations, same
    results (module docstring).

    Args:
        schema: any body schema (analytic, Pinocchio, learned).
        q_target: ``(B, n_act)`` or ``(n_act,)`` target actuator coordinates (a tensor, array or list;
            integers and float16 are read as float64, float32 runs in float32); or give ``target_pose``.
        pose0: ``(B, n_pose)`` or ``(n_pose,)`` start poses (broadcast against the targets); default
            the robot's home pose.
        target_pose: ``(B, n_pose)`` or ``(n_pose,)`` target poses in task coordinates instead of
            ``q_target``: the actuator targets are the robot's own geometry at those poses
            (:func:`~pkpmp.kinematics.geometric.geometric_schema`, as the paper scores final poses), never
            a learned schema's belief.
        cfg: gains and settings.
        measure: for ``feedback="measured"``: ``measure(k, pose_k+1) -> q (B, n_act)``.
        reference: an explicit ``(q_ref, dq_ref)``, each ``(steps + 1, B, n_act)`` (e.g. from
            :func:`~pkpmp.pmp.references.pose_reference_to_actuator`); overrides ``cfg.reference``.
        q0: ``(B, n_act)`` or ``(n_act,)`` actuator state at the start (e.g. measured); default the
            schema's ``q_a(pose0)``. With measured feedback the loop then runs on measured actuator
            coordinates and uses the schema for ``J_inv`` only (the paper's setup: the learned network
            supplies the Jacobian, the spring acts on the real leg lengths).
        safety: the robot's limits (:func:`~pkpmp.kinematics.safety.safety_model`): repulsive fields near
            each limit and a step control that keeps every margin >= 0 at every step; a target beyond a limit
            ends ``limited`` at the nearest safe pose the fields reach. ``None`` (the default): limits off, as
            in the paper.
        wrench: ``wrench(k, pose_k) -> (B, n_pose)``, the external wrench on the output in task coordinates [N,
            N m] (:data:`WrenchCallback`; a force/torque sensor, e.g. the MuJoCo plant's): the admittance term
            ``dT += A_w w`` (``PMPConfig.wrench_admittance``), so a push moves the equilibrium and the motion
            yields and recovers. Runs through the batched loop.

    Raises:
        ConfigError: wrong shapes, an empty batch, a config that does not fit the robot, a run that
            exceeds the memory budget (:class:`~pkpmp.errors.BudgetError`).
        LimitError: non-finite or out-of-stroke targets or start poses; with ``safety``, a start pose that
            violates a limit.
        UnstableGainError: explicit Euler unstable at the start pose (``check_stability``); the
            message gives the largest stable gain for this ``dt``.
    """
    return run_plan(plan_pmp(schema, q_target, pose0, cfg, measure, reference, q0, target_pose, safety, wrench))


def plan_pmp(
    schema: BodySchema,
    q_target: ArrayLike | None = None,
    pose0: ArrayLike | None = None,
    cfg: PMPConfig = PMPConfig(),
    measure: MeasureCallback | None = None,
    reference: tuple[ArrayLike, ArrayLike] | None = None,
    q0: ArrayLike | None = None,
    target_pose: ArrayLike | None = None,
    safety: SafetyModel | None = None,
    wrench: WrenchCallback | None = None,
) -> PMPPlan:
    """Everything a PMP run needs, validated and on the run's device and dtype: the first half of
    :func:`run_pmp` (same arguments, same errors), which :func:`run_plan` then executes.

    Raises:
        ConfigError, LimitError, UnstableGainError: as :func:`run_pmp`.
    """
    if not isinstance(cfg, PMPConfig):
        raise ConfigError(f"cfg must be a PMPConfig, got {type(cfg).__name__}")
    if not isinstance(schema, BodySchema):
        raise ConfigError(
            f"schema must be a body schema (robot, q_a, J_inv, q_a_and_J_inv), got {type(schema).__name__}"
        )
    robot = schema.robot
    n_act, n_pose = robot.n_act, robot.n_pose
    targets, starts = _targets_and_starts(schema, q_target, pose0, target_pose)
    B, steps = max(targets.shape[0], starts.shape[0]), cfg.steps
    # Trajectory storage (pose, q_a, force, rate) and the reference (q_ref, dq_ref), before any of it exists.
    check_memory(
        (steps + 1) * B * (4 * n_act + 2 * n_pose + 1) * targets.element_size(),
        f"a PMP run of {B} sample(s) x {steps} steps",
        "use fewer targets per call, a shorter duration or a larger dt",
    )
    targets, starts = targets.expand(B, n_act).clone(), starts.expand(B, n_pose).clone()
    check_stroke(robot, targets.detach().cpu().numpy())
    if not torch.isfinite(starts).all():
        raise LimitError("start poses must be finite")
    if cfg.feedback == "measured" and measure is None:
        raise ConfigError("feedback='measured' needs a measure(k, pose) callback")
    if safety is not None:
        if not isinstance(safety, SafetyModel) or safety.robot is not robot:
            raise ConfigError(f"safety must be the SafetyModel of {robot.name} (pkpmp.kinematics.safety.safety_model)")
        with torch.no_grad():
            start_violation = safety.first_violation(starts.double()[None])
        if bad := next((v for v in start_violation if v is not None), None):
            raise LimitError(f"the start pose violates a limit: {bad.describe().split(': ', 1)[1]}")
    K = _vec(cfg.K, n_act, targets, "K")
    D = _vec(cfg.D, n_act, targets, "D")
    bq = _vec(cfg.B_Q, n_pose, targets, "B_Q")
    c = _vec(cfg.C, n_pose, targets, "C")
    t = torch.arange(steps + 1, dtype=targets.dtype, device=targets.device) * cfg.dt
    if cfg.time_base == "terminal_attractor":
        gain = terminal_attractor_gain(t, cfg.tau, cfg.dt * float(K.max()))
        K_peak = K * gain.max()
    else:
        gain, K_peak = None, K
    with torch.no_grad():
        q_start, J0 = _start_state(schema, starts, q0)
        A = _admittance(cfg, J0)
        if cfg.check_stability:
            _check_stable(cfg, J0, A, bq, c, K, K_peak)
        q_ref, dq_ref = _reference(robot, cfg, reference, q_start, targets, t)
        # Largest excursion the motion itself asks for: start error and reference excursion.
        e0 = torch.maximum((targets - q_start).abs().amax(-1), (q_ref - targets).abs().amax(0).amax(-1))
    return PMPPlan(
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
        q_target=targets,
        bound=cfg.divergence_factor * e0 + 0.01,
        lo=torch.as_tensor(robot.stroke_lower, dtype=q_start.dtype, device=q_start.device),
        hi=torch.as_tensor(robot.stroke_upper, dtype=q_start.dtype, device=q_start.device),
        time=t,
        pose0=starts,
        q0=q_start,
        J0=J0,
        safety=safety,
        repel=_repel(safety, target_pose, B),
        wrench=wrench,
        A_w=_vec(cfg.wrench_admittance, n_pose, targets, "wrench_admittance"),
    )


def run_plan(plan: PMPPlan) -> PMPResult:
    """Run a :class:`PMPPlan`: the one-robot numpy loop for one robot on the CPU in float64 with a schema that
    has a one-pose kernel (:class:`~pkpmp.kinematics.schema.PoseKernelSchema`), the batched tensor loop
    otherwise (module docstring)."""
    schema, q0 = plan.schema, plan.q0
    with torch.no_grad():
        one_robot = q0.shape[0] == 1 and q0.device.type == "cpu" and q0.dtype == torch.float64
        if one_robot and isinstance(schema, PoseKernelSchema) and plan.wrench is None:
            pose, qs, force, rate, status, valid, step_time = _loop_one_robot(plan, schema.pose_kernel())
        else:
            pose, qs, force, rate, status, valid, step_time = _loop_batched(plan)
        steps = plan.cfg.steps
        force[steps], rate[steps] = force[steps - 1], rate[steps - 1]
    return PMPResult(plan.time, pose, qs, plan.q_ref, force, rate, plan.q_target, tuple(status), valid, step_time,
                     schema, plan.safety)  # fmt: skip


def _targets_and_starts(
    schema: BodySchema, q_target: ArrayLike | None, pose0: ArrayLike | None, target_pose: ArrayLike | None
) -> tuple[torch.Tensor, torch.Tensor]:
    """The targets ``(B_t, n_act)`` and start poses ``(B_p, n_pose)`` as tensors, their shapes checked to
    broadcast (one of ``B_t``, ``B_p`` is 1, or both are equal)."""
    robot = schema.robot
    n_act, n_pose = robot.n_act, robot.n_pose
    if (q_target is None) == (target_pose is None):
        raise ConfigError("give exactly one of q_target (actuator coordinates) and target_pose (task coordinates)")
    if target_pose is not None:
        T = _as_float_tensor(target_pose, "target_pose")
        if T.dim() == 0 or T.shape[-1] != n_pose:
            raise ConfigError(f"target_pose must be (..., {n_pose}) {list(robot.pose_names)}; got {tuple(T.shape)}")
        q_target = geometric_schema(robot).q_a(T.double()).to(T.dtype)
        if not torch.isfinite(q_target).all():
            raise LimitError(f"target_pose {T.tolist()} cannot be assembled: it is outside what the mechanism reaches")
    targets = _as_float_tensor(q_target, "q_target")
    starts = _as_float_tensor(robot.home_pose if pose0 is None else pose0, "pose0", like=targets)
    if targets.dim() == 0 or starts.dim() == 0 or targets.shape[-1] != n_act or starts.shape[-1] != n_pose:
        raise ConfigError(
            f"q_target must be (..., {n_act}) and pose0 (..., {n_pose}) for {robot.name}; got "
            f"{tuple(targets.shape)} and {tuple(starts.shape)}"
        )
    targets, starts = targets.reshape(-1, n_act), starts.reshape(-1, n_pose)
    if 0 in (targets.shape[0], starts.shape[0]):
        raise ConfigError("run_pmp needs at least one target and one start pose; got an empty batch")
    if targets.shape[0] != starts.shape[0] and 1 not in (targets.shape[0], starts.shape[0]):
        raise ConfigError(f"{targets.shape[0]} targets and {starts.shape[0]} start poses do not broadcast")
    return targets, starts


def _start_state(schema: BodySchema, starts: torch.Tensor, q0: ArrayLike | None) -> tuple[torch.Tensor, torch.Tensor]:
    """The actuator state ``(B, n_act)`` and ``J_inv (B, n_act, n_pose)`` at the start poses."""
    robot = schema.robot
    n_act, n_pose, B = robot.n_act, robot.n_pose, starts.shape[0]
    q0_schema, J0 = schema.q_a_and_J_inv(starts)
    if tuple(q0_schema.shape) != (B, n_act) or tuple(J0.shape) != (B, n_act, n_pose):
        raise ConfigError(
            f"the schema returned q_a {tuple(q0_schema.shape)} and J_inv {tuple(J0.shape)} for {B} pose(s); "
            f"a body schema of {robot.name} must return ({B}, {n_act}) and ({B}, {n_act}, {n_pose})"
        )
    if q0 is None:
        q_start = q0_schema
    else:
        q_start = _as_float_tensor(q0, "q0", like=q0_schema)
        if q_start.dim() == 0 or q_start.shape[-1] != n_act or q_start.reshape(-1, n_act).shape[0] not in (1, B):
            raise ConfigError(f"q0 must be ({n_act},) or ({B}, {n_act}); got {tuple(q_start.shape)}")
        q_start = q_start.reshape(-1, n_act).expand(B, n_act).clone()
    try:
        check_stroke(robot, q_start.cpu().numpy())
    except LimitError as e:
        raise LimitError(f"start pose: the schema's actuator coordinates are not valid: {e}") from e
    return q_start, J0


def _check_stable(
    cfg: PMPConfig,
    J0: torch.Tensor,
    A: torch.Tensor | None,
    bq: torch.Tensor,
    c: torch.Tensor,
    K: torch.Tensor,
    K_peak: torch.Tensor,
) -> None:
    """Refuse gains for which explicit Euler is unstable at the start pose (a sample whose ``J_inv`` is not
    finite is the guard's case, not this check's)."""
    limit = stable_gain_limit(cfg, J0, A, bq, c, K_peak)
    limit = torch.where(_finite_rows(J0), limit, torch.full_like(limit, torch.inf))
    if not (limit <= 1.0).any():
        return
    k = int(torch.argmin(limit))
    if float(limit[k]) == 0.0:
        raise UnstableGainError(
            f"explicit Euler cannot be checked for K = {K.max().item():g} at dt = {cfg.dt:g} s (sample "
            f"{k}): dt * K * J M overflows; lower K, the admittance or C"
        )
    kmax = float(K.max() * limit[k])
    raise UnstableGainError(
        f"explicit Euler is unstable for K = {K.max().item():g} at dt = {cfg.dt:g} s (sample {k}: "
        f"dt * K * lambda_max(J M) = {2.0 / float(limit[k]):.3f} >= 2); the largest stable gain "
        f"for this dt is K < {kmax:.4g} (or lower dt, or pass check_stability=False)"
    )


def _reference(
    robot: Robot,
    cfg: PMPConfig,
    reference: tuple[ArrayLike, ArrayLike] | None,
    q_start: torch.Tensor,
    targets: torch.Tensor,
    t: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """``q_ref, dq_ref (steps + 1, B, n_act)``: the explicit reference, checked, or the configured one."""
    steps, (B, n_act) = cfg.steps, targets.shape
    if reference is None:
        if cfg.reference == "constant":
            return constant_reference(targets, t)
        if cfg.reference == "vtgs":
            return vtgs_reference(q_start, targets, t, cfg.tau)
        return min_jerk_reference(q_start, targets, t, cfg.tau)
    q_ref, dq_ref = (_as_float_tensor(r_, "reference", like=q_start) for r_ in reference)
    q_ref, dq_ref = (x if x.dim() == 3 else x.unsqueeze(1) for x in (q_ref, dq_ref))
    if any(x.shape[0] != steps + 1 or x.shape[-1] != n_act or x.shape[1] not in (1, B) for x in (q_ref, dq_ref)):
        raise ConfigError(
            f"the explicit reference needs (q_ref, dq_ref) arrays of ({steps + 1}, {B}, {n_act}) or "
            f"({steps + 1}, {n_act}); got {tuple(q_ref.shape)} and {tuple(dq_ref.shape)}"
        )
    q_ref, dq_ref = q_ref.expand(steps + 1, B, n_act), dq_ref.expand(steps + 1, B, n_act)
    if not (torch.isfinite(q_ref).all() and torch.isfinite(dq_ref).all()):
        raise LimitError("the explicit reference contains non-finite values")
    check_stroke(robot, q_ref.cpu().numpy())
    return q_ref, dq_ref


@dataclass(frozen=True)
class PMPPlan:
    """Everything a PMP run needs, validated and on the run's device and dtype (:func:`plan_pmp`): gains,
    reference, targets, divergence bounds, and the start (``pose0``, ``q0``, ``J0``, batch ``B``)."""

    cfg: PMPConfig
    schema: BodySchema
    measure: MeasureCallback | None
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
    time: torch.Tensor  # (steps + 1,) [s]
    pose0: torch.Tensor  # (B, n_pose) start poses
    q0: torch.Tensor  # (B, n_act) start actuator state
    J0: torch.Tensor  # (B, n_act, n_pose) J_inv at the start
    safety: SafetyModel | None = None  # the limits: fields and step control (None: off)
    repel: torch.Tensor | None = None  # (B,) whether the barrier field acts (off for a target pose inside the limits)
    wrench: WrenchCallback | None = None  # the external wrench (None: none)
    A_w: torch.Tensor | None = None  # (n_pose,) wrench admittance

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


#: a sample whose pose step reverses direction (cosine below :data:`REVERSED_COSINE`) this many periods in a row
#: while its size stays above :data:`UNDAMPED_RATIO` of the size it had when the reversals began is oscillating:
#: the step's eigenvalue lies at or beyond -1 (a stable but ringing step decays and is left alone)
OSCILLATION_STEPS = 50
REVERSED_COSINE = -0.5
UNDAMPED_RATIO = 0.9
#: pose steps below this [m or rad per period] are rounding at the fixed point, whose sign flips mean nothing (in
#: float64; :func:`step_floor` raises it to the rounding of a float32 run)
STEP_FLOOR = 1e-9


def step_floor(pose0: torch.Tensor) -> float:
    """The oscillation guard's floor for a run in ``pose0``'s dtype: :data:`STEP_FLOOR`, or 64 roundings of the
    largest pose coordinate where that is larger (float32: a period-2 rounding cycle at the fixed point)."""
    eps = torch.finfo(pose0.dtype).eps
    return max(STEP_FLOOR, 64 * eps * (1.0 + float(pose0.detach().abs().max())))


def divergence_reason(finite: bool, in_stroke: bool, finite_J: bool = True, oscillating: bool = False) -> str:
    """The guard's reason for stopping a sample, in the order it checks (the status's text after "diverged: ")."""
    if not finite:
        return "non-finite state"
    if not in_stroke:
        return "actuator left its stroke"
    if not finite_J:
        return "non-finite J_inv from the schema"
    if oscillating:
        return (f"oscillating (the pose step reversed every period for {OSCILLATION_STEPS} periods without decaying: "
                "J_inv along the path is too far from the machine's, or dt too large for the gains)")  # fmt: skip
    return "error growing without bound"


#: status of a sample whose schema gives no finite ``J_inv`` at its start pose (held there)
_BAD_START = "diverged: non-finite J_inv from the schema at the start pose at step 0"


def _loop_batched(plan: PMPPlan) -> LoopOutput:
    """The batched tensor loop (any batch, device and dtype)."""
    pose0, q0, J0 = plan.pose0, plan.q0, plan.J0
    cfg, schema, K, D, S, gain, lo, hi = plan.cfg, plan.schema, plan.K, plan.D, plan.S, plan.gain, plan.lo, plan.hi
    q_ref, dq_ref, q_target, bound, A = plan.q_ref, plan.dq_ref, plan.q_target, plan.bound, plan.A
    steps, (B, n_pose) = cfg.steps, pose0.shape
    pose = torch.empty(steps + 1, B, n_pose, dtype=q0.dtype, device=q0.device)
    qs = torch.empty(steps + 1, B, q0.shape[-1], dtype=q0.dtype, device=q0.device)
    force = torch.zeros_like(qs)
    rate = torch.zeros_like(pose)
    pose[0], qs[0] = pose0, q0
    T, q, J = pose0.clone(), q0.clone(), J0
    alive = _finite_rows(J0)
    valid = np.where(alive.cpu().numpy(), steps, 0)
    status = ["ok" if a else _BAD_START for a in alive.tolist()]
    flags = (plan.exact_inverse, plan.damped)
    all_alive = bool(alive.all())
    safety = plan.safety
    if safety is not None:
        margins = safety.margins(T).to(T.dtype)
        kappa, v_max = _field_settings(plan, T)
    prev, prev_n = torch.zeros_like(T), torch.zeros(B, dtype=T.dtype, device=T.device)  # the oscillation guard
    floor = step_floor(T)
    flips, amp0 = torch.zeros(B, dtype=torch.long, device=T.device), torch.zeros_like(prev_n)
    t_start = time.perf_counter()
    for k in range(steps):
        e = q_ref[k] - q
        F = (K if gain is None else K * gain[k]) * e + D * dq_ref[k]
        # solve_ex never raises: a singular or non-finite J gives NaN for that sample only, and the guard
        # stops it.
        dT, F = _pose_rate(_TorchOps, flags, cfg, S, D, J, F, A)
        if plan.wrench is not None:
            assert plan.A_w is not None
            dT = dT + plan.A_w * _wrench(plan.wrench(k, T), T)
        if safety is not None:
            T_new, dT, F, margins_new = _limited_step(plan, kappa, v_max, T, J, F, dT, margins, alive)
        else:
            T_new = T + dT * cfg.dt
        if cfg.feedback == "model":
            q_new, J_new = schema.q_a_and_J_inv(T_new)
        elif cfg.feedback == "integrated":
            q_new = q + (J @ dT.unsqueeze(-1)).squeeze(-1) * cfg.dt
            J_new = schema.J_inv(T_new)
        else:
            assert plan.measure is not None  # plan_pmp checks it is given for measured feedback
            q_new = _measured(plan.measure(k, T_new), q0)
            J_new = schema.J_inv(T_new)
        # NaN fails every comparison, so the stroke test also rejects a non-finite q_new.
        J_ok = _finite_rows(J_new)
        norm = torch.linalg.vector_norm(dT, dim=-1)
        flip = ((dT * prev).sum(-1) < REVERSED_COSINE * norm * prev_n) & (norm * cfg.dt > floor)
        amp0 = torch.where(flip & (flips == 0), prev_n, amp0)
        flips = torch.where(flip, flips + 1, 0)
        oscillating = (flips >= OSCILLATION_STEPS) & (norm >= UNDAMPED_RATIO * amp0)
        prev, prev_n = dT, norm
        good = (
            torch.isfinite(T_new).all(-1)
            & ((q_new >= lo) & (q_new <= hi)).all(-1)
            & ((q_target - q_new).abs().amax(-1) <= bound)
            & J_ok
            & ~oscillating
        )
        bad = alive & ~good
        any_bad = bool(bad.any())
        if any_bad:
            finite = torch.isfinite(T_new).all(-1) & torch.isfinite(q_new).all(-1)
            in_stroke = ((q_new >= lo) & (q_new <= hi)).all(-1)
            for i in torch.nonzero(bad).flatten().tolist():
                reason = divergence_reason(bool(finite[i]), bool(in_stroke[i]), bool(J_ok[i]), bool(oscillating[i]))
                status[i] = f"diverged: {reason} at step {k + 1}"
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
            if safety is not None:
                margins = torch.where(keep, margins_new, margins)
        else:
            T, q, J = T_new, q_new, J_new
            if safety is not None:
                margins = margins_new
        pose[k + 1], qs[k + 1] = T, q
        force[k], rate[k] = F, dT
    step_time = (time.perf_counter() - t_start) / max(steps, 1)
    if safety is not None:
        _limited_status(safety, status, margins, (q_target - q).abs().amax(-1))
    return pose, qs, force, rate, status, valid, step_time


#: an actuator error [m or rad] above which a run that ends against a limit has not reached its target
LIMITED_TOL = 1e-6
#: where a motion against a limit comes to rest, as a fraction of the constraint's activation distance
#: (0.05 deg from a ball joint's cone, 0.1 mm from a clearance): far enough that one step's curvature cannot
#: cross the limit (which would cost step halvings), near enough to be "at" it
STOP_DISTANCE = 0.01


def _repel(safety: SafetyModel | None, target_pose: ArrayLike | None, B: int) -> torch.Tensor | None:
    """``(B,)`` which samples the barrier field acts on: all, but a sample whose target pose is given and inside
    every limit, which the run must reach (the projection and the step control still keep every margin >= 0)."""
    if safety is None:
        return None
    if target_pose is None:
        return torch.ones(B, dtype=torch.bool)
    T = _as_float_tensor(target_pose, "target_pose").detach().cpu().double().reshape(-1, safety.robot.n_pose)
    with torch.no_grad():
        inside = (safety.margins(T) >= 0).all(-1)
    return (~inside).expand(B).clone()


def _field_settings(plan: PMPPlan, like: torch.Tensor) -> tuple[float, torch.Tensor | None]:
    """The field strength ``kappa`` and the drives' velocity limits ``(n_act,)`` (``None`` where none is given)."""
    assert plan.safety is not None
    speeds = np.array([d.velocity for d in plan.safety.robot.limits.drives])
    v_max = torch.as_tensor(speeds, dtype=like.dtype, device=like.device) if np.isfinite(speeds).any() else None
    return plan.cfg.field_gain * float(plan.K.max()), v_max


def _limited_step(
    plan: PMPPlan,
    kappa: float,
    v_max: torch.Tensor | None,
    T: torch.Tensor,
    J: torch.Tensor,
    F: torch.Tensor,
    dT: torch.Tensor,
    margins: torch.Tensor,
    alive: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """One step under the limits, for both loops: near a limit the field's share, the projection; the drives'
    velocity limits; the step control. Returns the new poses, the rates and forces applied and the new margins."""
    assert plan.safety is not None
    safety, cfg = plan.safety, plan.cfg
    if (near := _near_limits(safety, T, margins, alive)) is not None:
        flags = (plan.exact_inverse, plan.damped)
        F_field = _field_force(safety, kappa, J, near, F)
        if plan.repel is not None:
            F_field = F_field * plan.repel[: len(F_field), None].to(F_field.dtype)
        dT_field, F_field = _pose_rate(_TorchOps, flags, cfg, plan.S, plan.D, J, F_field, _rows(plan.A, len(T)))
        beta = _field_share(safety, dT_field, cfg.dt, near)
        dT, F = dT + beta[:, None] * dT_field, F + beta[:, None] * F_field
        dT = _project_step(safety, dT, cfg.dt, near)
    if v_max is not None:  # the drives' velocity limits: the step is scaled so that no actuator moves faster
        speed = (_matvec(J, dT).abs() / v_max).amax(-1)
        dT = torch.where((speed > 1)[:, None], dT / speed.clamp_min(1)[:, None], dT)
    T_new, dT, m_new = _step_control(safety, T, dT, cfg.dt, T + dT * cfg.dt, margins, alive)
    return T_new, dT, F, m_new


def _row(x: np.ndarray) -> torch.Tensor:
    """One sample's numpy array as a batch of one (no copy when contiguous)."""
    return torch.from_numpy(np.ascontiguousarray(x))[None]


def _rows(A: torch.Tensor | None, n: int) -> torch.Tensor | None:
    """The admittance of the batch (the one-robot loop passes its one row)."""
    return None if A is None else A[:n]


#: the samples near a limit: their indices, margins ``(a, k)`` and margin Jacobians ``(a, k, n_pose)``
Near: TypeAlias = tuple[torch.Tensor, torch.Tensor, torch.Tensor]


def _near_limits(safety: SafetyModel, T: torch.Tensor, margins: torch.Tensor, alive: torch.Tensor) -> Near | None:
    """The samples within the activation distance of some limit, with their margins' Jacobians; ``None``
    when no sample is (the step is then the plain PMP step, bit for bit)."""
    active = safety.active(margins) & alive & torch.isfinite(margins).all(-1)
    if not bool(active.any()):
        return None
    idx = torch.nonzero(active).flatten()
    m, G = safety.margins_and_jacobian(T[idx].double())
    return idx, m.to(T.dtype), G.to(T.dtype)


def _field_force(safety: SafetyModel, kappa: float, J: torch.Tensor, near: Near, like: torch.Tensor) -> torch.Tensor:
    """``(B, n_act)`` the actuator force of the limits' repulsive fields: the pose force ``f = -kappa grad U`` of
    the barrier potential, as the actuator force ``F_f`` with ``J_inv^T F_f = f`` (so the run's mapping takes it
    to the pose rate like the spring's); zero for samples far from every limit."""
    idx, m, G = near
    f = -kappa * safety.barrier_gradient(m, G)
    Jt = J[idx].transpose(-1, -2)
    if Jt.shape[-1] == Jt.shape[-2]:
        F = _nan_where_failed(*torch.linalg.solve_ex(Jt, f.unsqueeze(-1))).squeeze(-1)
    else:
        F = torch.linalg.lstsq(Jt, f.unsqueeze(-1)).solution.squeeze(-1)
    out = torch.zeros_like(like)
    out[idx] = torch.where(torch.isfinite(F), F, torch.zeros_like(F))
    return out


def _field_share(safety: SafetyModel, dT_field: torch.Tensor, dt: float, near: Near) -> torch.Tensor:
    """``(B,)`` the share of the field's pose rate taken this step: all of it unless it would push some margin past
    its activation distance in one step (an unbounded barrier under explicit Euler), then just enough to reach it."""
    idx, m, G = near
    beta = torch.ones(dT_field.shape[0], dtype=dT_field.dtype, device=dT_field.device)
    d = torch.as_tensor(safety.activation, dtype=m.dtype, device=m.device)
    rise = dt * (G @ dT_field[idx].unsqueeze(-1)).squeeze(-1)  # (a, k) margin change the field alone makes
    room = (d - m).clamp_min(0)
    share = torch.where((rise > 0) & (m < d), room / rise.clamp_min(1e-300), torch.ones_like(rise))
    beta[idx] = share.amin(-1).clamp(0, 1)
    return beta


def _project_step(safety: SafetyModel, dT: torch.Tensor, dt: float, near: Near, sweeps: int = 3) -> torch.Tensor:
    """The pose rate with, for each constraint within its activation distance, the part that would eat more
    than half the margin left above the stop distance ``m_s`` (:data:`STOP_DISTANCE` of the activation distance)
    in one step removed (linearised: ``m + dt grad m . dT >= m_s + (m - m_s) / 2``; below ``m_s``: ``>= m``), so
    the motion slides along the limit instead of hitting it and comes to rest ``m_s`` from it. Projected in the
    metric of the task coordinates with
    angles scaled by the robot's characteristic length; a few Gauss-Seidel sweeps over the active constraints."""
    idx, m, G = near
    robot = safety.robot
    w = torch.as_tensor(
        np.where(robot.angular_coordinates, 1.0 / robot.characteristic_length**2, 1.0), dtype=dT.dtype, device=dT.device
    )
    d = torch.as_tensor(safety.activation, dtype=m.dtype, device=m.device)
    active = m < d
    stop = STOP_DISTANCE * d
    floor = torch.where(m > stop, stop + (m - stop) / 2, m)
    rows = torch.nonzero(active.any(0)).flatten().tolist()
    step = dT[idx].clone()
    for _ in range(sweeps):
        for j in rows:
            g = G[:, j]
            short = floor[:, j] - (m[:, j] + dt * (g * step).sum(-1))
            norm = dt * (g * g * w).sum(-1)
            fix = active[:, j] & (short > 0) & (norm > 0)
            c = torch.where(fix, short / norm.clamp_min(1e-300), torch.zeros_like(short))
            step = step + c[:, None] * w * g
    out = dT.clone()
    out[idx] = step
    return out


def _step_control(
    safety: SafetyModel,
    T: torch.Tensor,
    dT: torch.Tensor,
    dt: float,
    T_new: torch.Tensor,
    margins: torch.Tensor,
    alive: torch.Tensor,
    halvings: int = 12,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Keep every margin >= 0: a step that would cross a limit is halved until it does not (at most
    ``halvings`` times), then not taken. Returns the new poses, the rates actually applied and their margins.
    A non-finite step is left to the divergence guard."""
    m_new = safety.margins(T_new)
    bad = ~(m_new >= 0).all(-1) & alive & torch.isfinite(T_new).all(-1)
    if not bool(bad.any()):
        return T_new, dT, m_new
    T_new, dT, m_new = T_new.clone(), dT.clone(), m_new.clone()
    idx = torch.nonzero(bad).flatten()
    alpha = torch.ones(len(idx), dtype=T.dtype, device=T.device)
    for _ in range(halvings):
        alpha = alpha / 2
        trial = T[idx] + alpha[:, None] * dT[idx] * dt
        m_trial = safety.margins(trial)
        ok = (m_trial >= 0).all(-1)
        T_new[idx[ok]], m_new[idx[ok]], dT[idx[ok]] = trial[ok], m_trial[ok], alpha[ok, None] * dT[idx[ok]]
        idx, alpha = idx[~ok], alpha[~ok]
        if len(idx) == 0:
            return T_new, dT, m_new
    T_new[idx], m_new[idx], dT[idx] = T[idx], margins[idx], 0.0
    return T_new, dT, m_new


def _limited_status(safety: SafetyModel, status: list[str], margins: torch.Tensor, error: torch.Tensor) -> None:
    """Mark ``limited`` the samples that ended against a limit short of their target, naming the constraint."""
    active = safety.active(margins).tolist()
    m = margins.detach().cpu().numpy()
    for i, (a, err) in enumerate(zip(active, error.tolist())):
        if status[i] == "ok" and a and err > LIMITED_TOL:
            c, margin = safety.worst(m[i])
            status[i] = f"limited: {c.describe(margin)}"


def _measured(q: object, like: torch.Tensor) -> torch.Tensor:
    """The measure callback's answer as a ``like``-shaped tensor (NaN rows are the guard's business)."""
    q = _as_float_tensor(q, "the measure callback's q", like=like)
    if q.numel() != like.numel():
        raise ConfigError(f"the measure callback must return {tuple(like.shape)} actuator values; got {tuple(q.shape)}")
    return q.reshape(like.shape)


def _loop_one_robot(plan: PMPPlan, kernel: PoseKernel) -> LoopOutput:
    """The same step for one robot on the CPU in float64 numpy, the schema evaluated by its one-pose
    kernel (``schema.pose_kernel()``): a batch-1 torch step makes hundreds of aten calls, numpy far
    fewer (``benchmarks/pmp.py`` times both). Every equation, branch and guard is the batched loop's;
    ``tests/test_one_robot_loop.py`` proves both give the same trajectories."""
    cfg, measure = plan.cfg, plan.measure
    pose0, q0, J0 = plan.pose0, plan.q0, plan.J0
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
    damped, flags = plan.damped, (plan.exact_inverse, plan.damped)
    if not np.isfinite(J).all():
        pose[1:], qs[1:] = T, q
        steps = steps_run = 0
        status, valid = _BAD_START, 0
    safety = plan.safety
    if safety is not None:
        margins = safety.margins(torch.from_numpy(T)[None])
        kappa, v_max = _field_settings(plan, margins)
        v_np = None if v_max is None else v_max.numpy()
        activation, alive = safety.activation, torch.ones(1, dtype=torch.bool)
    prev, prev_n, flips, amp0 = np.zeros(n_pose), 0.0, 0, 0.0  # the oscillation guard
    t_start = time.perf_counter()
    for k in range(steps):
        F = (K if gain is None else K * gain[k]) * (q_ref[k] - q)
        if damped:
            F = F + D * dq_ref[k]
        dT, F = _pose_rate(_NumpyOps, flags, cfg, S, D, J, F, A)
        if safety is None:
            T_new = T + dT * dt
        elif (margins[0].numpy() >= activation).all() and (v_np is None or (np.abs(J @ dT) <= v_np).all()):
            # far from every limit: the plain step, checked at its end (the step control's first test)
            T_new = T + dT * dt
            m_new = safety.margins(torch.from_numpy(T_new)[None])
            if not (m_new.numpy() >= 0).all():
                T_t, dT_t, m_new = _step_control(
                    safety, _row(T), _row(dT), dt, torch.from_numpy(T_new)[None], margins, alive
                )
                T_new, dT = T_t[0].numpy(), dT_t[0].numpy()
            margins = m_new
        else:  # near a limit: the batched loop's step on this one sample
            T_t, dT_t, F_t, margins = _limited_step(
                plan, kappa, v_max, _row(T), _row(J), _row(F), _row(dT), margins, alive
            )
            T_new, dT, F = T_t[0].numpy(), dT_t[0].numpy(), F_t[0].numpy()
        if cfg.feedback == "model":
            q_new, J_new = kernel(T_new)
        elif cfg.feedback == "integrated":
            q_new, J_new = q + (J @ dT) * dt, kernel(T_new)[1]
        else:
            assert measure is not None  # plan_pmp checks it is given for measured feedback
            q_new = _measured(measure(k, torch.from_numpy(T_new)[None]), q0).reshape(n_act).numpy()
            J_new = kernel(T_new)[1]
        # NaN fails every comparison, so the stroke test also rejects a non-finite q_new.
        finite = bool(np.isfinite(T_new).all())
        in_stroke = bool((q_new >= lo).all() and (q_new <= hi).all())
        finite_J = math.isfinite(J_new.sum())  # one reduction: NaN or inf anywhere makes the sum non-finite
        norm = math.sqrt(float(dT @ dT))
        if float(dT @ prev) < REVERSED_COSINE * norm * prev_n and norm * dt > STEP_FLOOR:
            amp0 = prev_n if flips == 0 else amp0
            flips += 1
        else:
            flips = 0
        oscillating = flips >= OSCILLATION_STEPS and norm >= UNDAMPED_RATIO * amp0
        prev, prev_n = dT, norm
        if not (finite and in_stroke and finite_J and np.abs(q_target - q_new).max() <= bound) or oscillating:
            finite = finite and bool(np.isfinite(q_new).all())
            reason = divergence_reason(finite, in_stroke, finite_J, oscillating)
            status, valid = f"diverged: {reason} at step {k + 1}", k
            pose[k + 1 :], qs[k + 1 :] = T, q  # the trajectory holds its last valid state
            force[k:], rate[k:] = 0.0, 0.0
            steps_run = k + 1
            break
        T, q, J = T_new, q_new, J_new
        pose[k + 1], qs[k + 1], force[k], rate[k] = T, q, F, dT
    step_time = (time.perf_counter() - t_start) / max(steps_run, 1)
    status_list = [status]
    if safety is not None:
        _limited_status(safety, status_list, margins, torch.as_tensor(np.abs(q_target - qs[-1]).max())[None])
    return (
        torch.from_numpy(pose)[:, None],
        torch.from_numpy(qs)[:, None],
        torch.from_numpy(force)[:, None],
        torch.from_numpy(rate)[:, None],
        status_list,
        np.array([valid]),
        step_time,
    )
