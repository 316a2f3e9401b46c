"""Identify a robot's geometry from measured (pose, actuator coordinate) pairs.

The model: for a pose ``T`` the mechanism assembles (Pinocchio, the general path of every robot) and reads
``q_a(T; p)``, ``p`` the geometric parameters of :mod:`pkpmp.calibration.parameters`. The residuals are
``q_a(T_i; p) - q_measured_i``. Their derivative with respect to ``p`` comes from the implicit function
theorem at each assembled configuration ``q_i``: the closures ``C(q, p) = 0`` with the task held give
``[dC/dq; dx/dq] dq = -[dC/dp; 0]``, ``dC/dp`` by central differences of the closure residuals at fixed
``q_i`` (forward kinematics only, no assembly), solved in the least-squares sense like ``J_inv``.

1. **Identifiable set**: of the candidate parameters, in their order of preference, each whose column of
   the identification Jacobian (at the measured poses) is not a combination of the ones kept before
   (Gram-Schmidt, relative tolerance :data:`RANK_TOL`); the others are reported as unidentifiable at these
   poses (gauge freedoms, first-order invisible offsets, parameters equivalent to kept ones).
2. **Fit**: Levenberg-Marquardt from the nominal geometry, optionally with a Huber loss (iteratively
   reweighted, scale from the median absolute deviation) so that a few outliers do not pull the fit.
3. **Uncertainty**: ``Cov = s^2 (J^T W J)^-1`` with ``s^2`` the weighted residual variance; each parameter
   ``estimate +- sigma``; the singular values of the column-scaled Jacobian, its condition number, the
   observability index O1 = (prod sigma_i)^(1/n) / sqrt(m) of the pose set, and the weakest directions
   (the parameters that dominate the smallest singular vectors).
4. **Validation**: residual RMS before and after on the fitted poses and on held-out poses.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from pkpmp.calibration.parameters import Parameter, apply_parameters, calibrated_urdf, candidate_parameters
from pkpmp.errors import KinematicsError
from pkpmp.mechanism.analysis import ASSEMBLY_TOL
from pkpmp.mechanism.closures import frame_closure_residual
from pkpmp.mechanism.linalg import independent_rows
from pkpmp.mechanism.mechanism import Mechanism
from pkpmp.robot.description import Robot

__all__ = [
    "Calibration",
    "CalibrationError",
    "assemble_at_poses",
    "generic_identifiable",
    "identification_jacobian",
    "identify",
    "length_scales",
    "select_identifiable",
]

#: a parameter whose Jacobian column keeps less than this fraction of its norm after removing the kept ones
#: is not identifiable at the poses
RANK_TOL = 1e-4
_FD_STEP = 1e-6  # central differences of the closures [m, rad]
_HUBER = 1.345


class CalibrationError(KinematicsError):
    """A calibration that cannot be carried out: too few or degenerate poses, a fit that does not converge."""


def assemble_at_poses(
    mech: Mechanism, poses: np.ndarray, seeds: np.ndarray
) -> tuple[np.ndarray, list[np.ndarray], np.ndarray]:
    """Configurations ``(N, nq)``, stacked Jacobians and ``q_a (N, n_act)`` at the poses."""
    qs, stacks, qa = [], [], []
    for T, q0 in zip(poses, seeds):
        sol = mech.solve(q0, task=T, max_iter=50)
        if not sol.residual < ASSEMBLY_TOL:
            raise CalibrationError(f"the model does not assemble at pose {np.round(T, 6).tolist()} (residual "
                                   f"{sol.residual:.2g}): the geometry left the mechanism's range")  # fmt: skip
        qs.append(sol.q)
        stacks.append(sol.jacobian.copy())
        qa.append(mech.actuator_value(sol.q))
    return np.array(qs), stacks, np.array(qa)


def identification_jacobian(
    robot: Robot, params: list[Parameter], values: np.ndarray, qs: np.ndarray, stacks: list
) -> np.ndarray:
    """``d q_a / d p`` at the assembled configurations ``qs``: ``(N * n_act, n_params)``, rows pose-major."""
    mech = robot.build_mechanism(*apply_parameters(robot, params, values))
    n_act, N = robot.n_act, len(qs)
    act_cols = np.array([int(np.flatnonzero(mech.free_v == v)[0]) for v in mech.act_v])
    n_task = mech.n_task
    J = np.zeros((N, n_act, len(params)))
    geometric = [k for k, p in enumerate(params) if p.kind != "offset"]
    dC = np.zeros((N, mech.n_closure_rows, len(geometric)))
    for col, k in enumerate(geometric):
        for sign in (1.0, -1.0):
            v = np.array(values, dtype=float)
            v[k] += sign * _FD_STEP
            model, _ = apply_parameters(robot, params, v)
            data = model.createData()
            for i, q in enumerate(qs):
                pin.forwardKinematics(model, data, q)
                pin.updateFramePlacements(model, data)
                dC[i, :, col] += sign * frame_closure_residual(model, data, mech.closures)[0] / (2 * _FD_STEP)
    for i, A in enumerate(stacks):
        rhs = np.vstack([dC[i], np.zeros((n_task, len(geometric)))])
        dv = -np.linalg.lstsq(A, rhs, rcond=None)[0]
        J[i][:, geometric] = dv[act_cols]
    for k, p in enumerate(params):
        if p.kind == "offset":
            J[:, p.index, k] = 1.0
    return J.reshape(N * n_act, len(params))


def length_scales(params: list[Parameter], length: float) -> np.ndarray:
    """Column scales making every parameter a length: rotations times the robot's characteristic length."""
    return np.array([length if p.unit == "rad" and p.kind != "offset" else 1.0 for p in params])


def select_identifiable(J: np.ndarray, params: list[Parameter], length: float) -> tuple[list[int], list[int]]:
    """Indices of the identifiable parameters (preference order kept) and of the others: each parameter whose
    column (scaled to a length) keeps more than :data:`RANK_TOL` of its norm after removing the ones kept
    before (:func:`~pkpmp.mechanism.linalg.independent_rows`); columns of negligible norm are not identifiable."""
    A = J * length_scales(params, length)
    norms = np.linalg.norm(A, axis=0)
    big = norms.max(initial=0.0)
    visible = [k for k in range(len(params)) if norms[k] > 1e-9 * big]
    kept = [visible[i] for i in independent_rows(A[:, visible].T, RANK_TOL, floor=0.0)] if visible else []
    return kept, [k for k in range(len(params)) if k not in kept]


@dataclass
class Calibration:
    """An identified geometry (see the module docstring); :meth:`report` says everything about it."""

    robot: Robot
    parameters: list[Parameter]
    values: np.ndarray
    sigma: np.ndarray
    singular_values: np.ndarray
    observability: float
    unidentifiable: list[Parameter]
    weakest: list[str]
    rms_before: float
    rms_after: float
    heldout_before: float
    heldout_after: float
    n_fit: int
    n_heldout: int
    iterations: int
    seconds: float
    robust: bool
    outliers: int = 0

    @property
    def condition(self) -> float:
        s = self.singular_values
        return float(s[0] / s[-1]) if len(s) and s[-1] > 0 else float("inf")

    def calibrated_urdf(self) -> str:
        """The calibrated description (URDF + pkpmp block) as text."""
        note = (f"calibrated by pkpmp from {self.n_fit} measured poses: {len(self.parameters)} identified parameters, "
                f"held-out actuator residual {self.heldout_before * 1e6:.1f} -> {self.heldout_after * 1e6:.1f} um "
                "RMS (SI units)")  # fmt: skip
        return calibrated_urdf(self.robot, self.parameters, self.values, note)

    def calibrated_robot(self) -> Robot:
        from pkpmp.robot.loader import parse_robot

        return parse_robot(self.calibrated_urdf(), source=f"calibrated:{self.robot.name}")

    def report(self) -> str:
        """The fit, per parameter (estimate +- 1 sigma, SI and mm / mrad), and what could not be identified."""
        unit = {"m": (1e3, "mm"), "rad": (1e3, "mrad")}
        fam: dict[str, int] = {}
        for p in self.unidentifiable:
            fam[p.family] = fam.get(p.family, 0) + 1
        lines = [
            f"calibration of {self.robot.name}: {len(self.parameters)} identifiable parameters from {self.n_fit} poses "
            f"({self.n_heldout} held out), {self.iterations} Levenberg-Marquardt iterations, {self.seconds:.1f} s"
            + (f", Huber loss ({self.outliers} residuals down-weighted)" if self.robust else ""),
            f"residual RMS      fitted {self.rms_before * 1e6:.2f} -> {self.rms_after * 1e6:.2f} um (or urad); "
            f"held out {self.heldout_before * 1e6:.2f} -> {self.heldout_after * 1e6:.2f}",
            f"observability     O1 {self.observability:.3g}, condition number {self.condition:.3g}, singular values "
            f"{self.singular_values[0]:.3g} .. {self.singular_values[-1]:.3g}",
            "not identifiable  "
            + (", ".join(f"{n} {f}" for f, n in fam.items()) or "none")
            + " (invisible at these poses, or equivalent to identified ones: left at nominal)",
            "weakest           " + "; ".join(self.weakest),
        ]
        for p, v, s in zip(self.parameters, self.values, self.sigma):
            k, u = unit[p.unit]
            lines.append(f"  {p.name:<28s} {v * k:+10.4f} +- {s * k:8.4f} {u}")
        return "\n".join(lines)


def _split(n: int, holdout: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    perm = np.random.default_rng(seed).permutation(n)
    n_out = int(round(holdout * n))
    return np.sort(perm[n_out:]), np.sort(perm[:n_out])


def _check_data(robot: Robot, poses: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    from pkpmp.learn.data import measured_dataset

    data = measured_dataset(robot, poses, q, "calibration data")  # shapes, non-finite rows, units, stroke
    return data.pose.numpy(), data.q_a.numpy()


def identify(
    robot: Robot,
    poses: np.ndarray,
    q_measured: np.ndarray,
    robust: bool = False,
    holdout: float = 0.2,
    seed: int = 0,
    max_iter: int = 30,
) -> Calibration:
    """Identify the geometry of ``robot`` from measured ``poses (N, n_pose)`` [m, rad] and ``q_measured
    (N, n_act)`` (see the module docstring).

    Raises:
        InputFileError: the data's checks (:func:`pkpmp.learn.data.measured_dataset`).
        CalibrationError: fewer measurements than identifiable parameters (how many are needed), a degenerate
            pose set (the parameters it cannot see), or a fit that does not converge.
    """
    t0 = time.perf_counter()
    poses, q_meas = _check_data(robot, poses, q_measured)
    fit, out = _split(len(poses), holdout, seed) if holdout > 0 else (np.arange(len(poses)), np.arange(0))
    candidates = candidate_parameters(robot)
    length = robot.characteristic_length
    zeros = np.zeros(len(candidates))
    mech = robot.build_mechanism(*apply_parameters(robot, candidates, zeros))
    seeds = np.broadcast_to(robot.home_q, (len(poses), robot.model.nq))
    qs, stacks, qa0 = assemble_at_poses(mech, poses, seeds)
    J_all = identification_jacobian(robot, candidates, zeros, qs[fit], [stacks[i] for i in fit])
    kept, dropped = select_identifiable(J_all, candidates, length)
    generic = generic_identifiable(robot, candidates, length)
    n_meas = len(fit) * robot.n_act
    if n_meas <= len(generic):
        need = len(generic) // robot.n_act + 1
        raise CalibrationError(
            f"{len(fit)} fitted poses give {n_meas} measurements for {len(generic)} identifiable parameters: measure "
            f"at least {need} poses (plus held-out ones; 3x that is better)"
        )
    missing = [candidates[k].name for k in generic if k not in kept]
    if missing:
        raise CalibrationError(
            f"the poses cannot identify {len(missing)} of the {len(generic)} parameters that poses spread over the "
            f"workspace identify (e.g. {', '.join(missing[:4])}): measure at more distinct poses (pkpmp calibrate "
            "plan proposes a set)"
        )
    params = [candidates[k] for k in kept]
    x = np.zeros(len(params))
    q_fit = qs[fit]
    r = (qa0[fit] - q_meas[fit]).ravel()
    J = J_all[:, kept]
    w = _weights(r, robust)
    cost = float(np.sum(w * r**2))
    rms_before = float(np.sqrt(np.mean(r**2)))
    lam, iterations, converged = 1e-3, 0, False
    scale = length_scales(params, length)
    for iterations in range(1, max_iter + 1):  # noqa: B007 (the count is reported)
        Js = J * scale
        H = Js.T @ (w[:, None] * Js)
        g = Js.T @ (w * r)
        accepted = done = False
        for _ in range(12):
            step = -np.linalg.solve(H + lam * np.diag(np.diag(H) + 1e-30), g) * scale
            try:
                mech = robot.build_mechanism(*apply_parameters(robot, params, x + step))
                q_try, st_try, qa_try = assemble_at_poses(mech, poses[fit], q_fit)
            except CalibrationError:
                lam *= 10
                continue
            r_try = (qa_try - q_meas[fit]).ravel()
            w_try = _weights(r_try, robust)
            c_try = float(np.sum(w_try * r_try**2))
            if c_try < cost:
                x, q_fit, r, w, accepted = x + step, q_try, r_try, w_try, True
                J = identification_jacobian(robot, params, x, q_fit, st_try)
                done = cost - c_try < 1e-12 * cost or np.max(np.abs(step)) < 1e-12
                cost, lam = c_try, max(lam / 10, 1e-9)
                break
            lam *= 10
        if not accepted or done:  # no step lowers the cost any more, or the last one changed nothing
            converged = True
            break
    if not converged or not np.isfinite(cost):
        raise CalibrationError(
            f"the fit did not converge in {max_iter} Levenberg-Marquardt iterations (the cost still falls); check "
            "the data (units, robot) or give more iterations"
        )
    m = len(r)
    Js = J * scale
    sigma2 = cost / max(m - len(params), 1)  # the (weighted) residual variance
    cov = np.linalg.pinv(Js.T @ (w[:, None] * Js)) * sigma2
    sigma = np.sqrt(np.maximum(np.diag(cov), 0.0)) * scale
    s = np.linalg.svd(Js, compute_uv=False)
    o1 = float(np.exp(np.mean(np.log(np.maximum(s, 1e-300)))) / np.sqrt(m))
    weakest = _weakest(Js, params)
    heldout_before = heldout_after = float("nan")
    if len(out):
        heldout_before = float(np.sqrt(np.mean((qa0[out] - q_meas[out]) ** 2)))
        mech = robot.build_mechanism(*apply_parameters(robot, params, x))
        _, _, qa_out = assemble_at_poses(mech, poses[out], qs[out])
        heldout_after = float(np.sqrt(np.mean((qa_out - q_meas[out]) ** 2)))
    return Calibration(
        robot=robot, parameters=params, values=x, sigma=sigma, singular_values=s, observability=o1,
        unidentifiable=[candidates[k] for k in dropped], weakest=weakest, rms_before=rms_before,
        rms_after=float(np.sqrt(np.mean(r**2))), heldout_before=heldout_before, heldout_after=heldout_after,
        n_fit=len(fit), n_heldout=len(out), iterations=iterations, seconds=time.perf_counter() - t0, robust=robust,
        outliers=int(np.sum(w < 1.0)) if robust else 0,
    )  # fmt: skip


def _weights(r: np.ndarray, robust: bool) -> np.ndarray:
    if not robust:
        return np.ones_like(r)
    s = 1.4826 * np.median(np.abs(r - np.median(r))) + 1e-15
    a = np.abs(r) / s
    return np.where(a <= _HUBER, 1.0, _HUBER / np.maximum(a, 1e-300))


def _weakest(Js: np.ndarray, params: list[Parameter], k: int = 3) -> list[str]:
    """The smallest singular directions, each by the parameters that make most of it."""
    _, s, Vt = np.linalg.svd(Js, full_matrices=False)
    out = []
    for row, sv in zip(Vt[::-1][:k], s[::-1][:k]):
        top = np.argsort(-np.abs(row))[:3]
        out.append(f"sigma {sv:.3g}: " + " ".join(f"{row[i]:+.2f} {params[i].name}" for i in top))
    return out


def generic_identifiable(robot: Robot, candidates: list[Parameter], length: float) -> list[int]:
    """The parameters poses spread over the workspace identify (what a good pose set must see)."""
    from pkpmp.kinematics.sampling import sample_workspace

    T = sample_workspace(robot, 40, seed=12345)
    zeros = np.zeros(len(candidates))
    mech = robot.build_mechanism(*apply_parameters(robot, candidates, zeros))
    qs, stacks, _ = assemble_at_poses(mech, T, np.broadcast_to(robot.home_q, (len(T), robot.model.nq)))
    return select_identifiable(identification_jacobian(robot, candidates, zeros, qs, stacks), candidates, length)[0]
