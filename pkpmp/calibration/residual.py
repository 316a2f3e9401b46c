"""The hybrid body schema: the calibrated geometry plus a leg-wise model of what geometry cannot explain.

``q_a,i(T) = q_geo,i(T) + r_i(T)``: ``q_geo`` the calibrated robot's own kinematics (closed form where it
applies, else Pinocchio); ``r_i`` actuator ``i``'s residual, linear in physics features of that leg alone:

- a Fourier series of its own coordinate over twice the measured range, ``u = (q_geo,i - q_min) / (q_max -
  q_min)``:
  ``sum_k a_k sin(pi k u) + b_k cos(pi k u)``, ``k = 1..K`` -- a screw-lead error is periodic in ``q``, with a
  period that need not divide the stroke (the half frequencies fit what is not periodic over the stroke);
- its static force under a unit weight held by the output, ``f_i = (J_inv^-T w)_i`` with ``w`` along ``-z``
  (when ``z`` is a task coordinate) -- a compliance is proportional to the load.

It is fitted by ridge regression on the residuals the parametric fit leaves, ``K`` chosen on held-out poses,
and kept only if it brings the held-out residual below :data:`KEEP_GAIN` of the geometric one: a purely
geometric error ends with no residual model. A generic MLP on the pose (tried first) over-fits the tracker
noise from a few hundred poses and is worse held-out; these features need a few coefficients per leg.

``J_inv = J_geo + dr/dT``: the Fourier part by the chain rule through ``J_geo``, the force part by central
differences of ``f`` (its effect on ``J_inv`` is of the order of the compliance, micrometres per metre).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

from pkpmp.kinematics.geometric import geometric_schema
from pkpmp.robot.description import Robot

if TYPE_CHECKING:
    from pkpmp.calibration.identify import Calibration

__all__ = ["KEEP_GAIN", "HybridSchema", "ResidualFit", "fit_residual", "load_residual", "save_residual",
           "static_forces"]  # fmt: skip

#: the residual model is kept only if it brings the held-out RMS below this fraction of the geometric one
KEEP_GAIN = 0.9
_HARMONICS = (0, 2, 4, 8, 16, 32, 64)
_RIDGE = 1e-8
_FD = 1e-6


def static_forces(J_inv: np.ndarray, pose_names: tuple[str, ...], weight: float = 1.0) -> np.ndarray:
    """Actuator forces ``(..., n_act)`` [N or N m] holding ``weight`` [N] at the output along ``-z``, from
    ``J_inv (..., n_act, n_pose)`` by virtual work (``J_inv^T f = w``; least squares for redundant actuation);
    zero without a ``z`` task coordinate."""
    J = np.asarray(J_inv, dtype=float)
    if "z" not in pose_names:
        return np.zeros(J.shape[:-1])
    w = np.zeros(len(pose_names))
    w[pose_names.index("z")] = -weight
    return np.linalg.pinv(np.swapaxes(J, -1, -2)) @ w


class HybridSchema:
    """A body schema (``q_a``, ``J_inv``, ``q_a_and_J_inv``; batched torch, float64): the calibrated robot's
    kinematics plus the leg-wise residual model (coefficients ``(n_act, n_features)``)."""

    kind = "hybrid"

    def __init__(self, robot: Robot, harmonics: int, coefficients: np.ndarray, use_force: bool,
                 q_range: tuple[np.ndarray, np.ndarray] | None = None):  # fmt: skip
        self.robot = robot
        self.geometry = geometric_schema(robot)
        self.harmonics, self.use_force = harmonics, use_force
        self.coefficients = np.asarray(coefficients, dtype=float)
        lo, hi = q_range if q_range is not None else (robot.stroke_lower, robot.stroke_upper)
        self.q_range = (np.asarray(lo, dtype=float), np.asarray(hi, dtype=float))
        self._lo, self._span = self.q_range[0], np.maximum(self.q_range[1] - self.q_range[0], 1e-9)

    # --- features ------------------------------------------------------------------------------------
    def _fourier(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Features ``(..., n, 2K)`` of each coordinate and their derivative with respect to it."""
        k = np.arange(1, self.harmonics + 1)
        w = np.pi * k / self._span[:, None]  # (n, K): periods 2 span / k, so a non-periodic error fits too
        arg = w * (q - self._lo)[..., None]
        return (np.concatenate([np.sin(arg), np.cos(arg)], -1),
                np.concatenate([w * np.cos(arg), -w * np.sin(arg)], -1))  # fmt: skip

    def unit_weight_forces(self, T: np.ndarray) -> np.ndarray:
        """Static actuator forces ``(..., n)`` under a unit weight along ``-z``."""
        J = self.geometry.J_inv(torch.as_tensor(T)).numpy()
        return static_forces(J, self.robot.pose_names) if self.use_force else np.zeros(J.shape[:-1])

    def _residual(self, T: np.ndarray, q: np.ndarray) -> np.ndarray:
        F, _ = self._fourier(q)
        r = np.einsum("...nf,nf->...n", F, self.coefficients[:, : F.shape[-1]])
        if self.use_force:
            r = r + self.coefficients[:, -1] * self.unit_weight_forces(T)
        return r

    # --- the body-schema interface -----------------------------------------------------------------
    def q_a(self, pose: torch.Tensor) -> torch.Tensor:
        T = torch.as_tensor(pose, dtype=torch.float64)
        q = self.geometry.q_a(T)
        return q + torch.as_tensor(self._residual(T.numpy(), q.numpy()))

    def q_a_and_J_inv(self, pose: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        T = torch.as_tensor(pose, dtype=torch.float64)
        q, J = self.geometry.q_a_and_J_inv(T)
        qn, Jn = q.numpy(), J.numpy()
        _, dF = self._fourier(qn)
        dr_dq = np.einsum("...nf,nf->...n", dF, self.coefficients[:, : dF.shape[-1]])
        dJ = dr_dq[..., None] * Jn
        if self.use_force:
            Tn = T.numpy()
            cols = []
            for k in range(Tn.shape[-1]):
                e = np.zeros(Tn.shape[-1])
                e[k] = _FD
                cols.append((self.unit_weight_forces(Tn + e) - self.unit_weight_forces(Tn - e)) / (2 * _FD))
            dJ = dJ + self.coefficients[:, -1][:, None] * np.stack(cols, -1)
        return q + torch.as_tensor(self._residual(T.numpy(), qn)), J + torch.as_tensor(dJ)

    def J_inv(self, pose: torch.Tensor) -> torch.Tensor:
        return self.q_a_and_J_inv(pose)[1]


@dataclass
class ResidualFit:
    """The residual model (``None`` when it did not help) and the held-out RMS without and with it."""

    schema: HybridSchema | None
    heldout_geometric: float
    heldout_hybrid: float
    harmonics: int

    @property
    def kept(self) -> bool:
        return self.schema is not None


def fit_residual(
    robot: Robot, poses: np.ndarray, q_measured: np.ndarray, heldout: np.ndarray, calibration: Calibration | None = None
) -> ResidualFit:
    """Fit the residual model of the calibrated ``robot`` on the poses not in ``heldout`` (an index array) and
    judge it on those in ``heldout`` (see the module docstring).

    With ``calibration`` (the :class:`~pkpmp.calibration.identify.Calibration` that made ``robot``), the
    geometry is refitted with the residual model in one joint linear least-squares step: a compliance is in
    part representable by geometry, so a parametric fit alone absorbs it into biased parameters; jointly,
    each part takes what is its own. The returned schema then stands on the refitted geometry.
    """
    T, Q = np.asarray(poses, dtype=float), np.asarray(q_measured, dtype=float)
    fit = np.setdiff1d(np.arange(len(T)), heldout)
    use_force = "z" in robot.pose_names
    n = robot.n_act
    probe = HybridSchema(robot, max(_HARMONICS), np.zeros((n, 2 * max(_HARMONICS) + 1)), use_force)
    q_geo = probe.geometry.q_a(torch.as_tensor(T)).numpy()
    q_range = (q_geo[fit].min(0), q_geo[fit].max(0))  # the series over the measured range: fewer harmonics
    E = Q - q_geo
    force = probe.unit_weight_forces(T) if use_force else np.zeros_like(q_geo)
    J = _geometry_jacobian(calibration, T) if calibration is not None else np.zeros((len(T), n, 0))
    rms = lambda e: float(np.sqrt(np.mean(e**2)))  # noqa: E731
    before = rms(E[heldout])
    best = (before, 0, None, None)
    for K in _HARMONICS[1:]:
        F, _ = HybridSchema(robot, K, np.zeros((n, 2 * K + 1)), use_force, q_range)._fourier(q_geo)
        X = np.concatenate([F, force[..., None]], -1)  # (N, n, f): leg i's own features
        f = X.shape[-1]
        D = np.zeros((len(T), n, J.shape[-1] + n * f))  # [geometry | leg 1 features | leg 2 ... ]
        D[..., : J.shape[-1]] = J
        for i in range(n):
            D[:, i, J.shape[-1] + i * f : J.shape[-1] + (i + 1) * f] = X[:, i]
        A, b = D[fit].reshape(-1, D.shape[-1]), E[fit].ravel()
        scale = np.maximum(np.abs(A).max(0), 1e-300)
        As = A / scale
        ridge = np.r_[np.zeros(J.shape[-1]), np.full(n * f, _RIDGE * len(A))]
        x = np.linalg.solve(As.T @ As + np.diag(ridge + 1e-14 * len(A)), As.T @ b) / scale
        err = E[heldout] - D[heldout] @ x
        if rms(err) < best[0]:
            best = (rms(err), K, x[J.shape[-1] :].reshape(n, f), x[: J.shape[-1]])
    if best[2] is None or not best[0] < KEEP_GAIN * before:
        return ResidualFit(None, before, before, 0)
    base = robot
    if calibration is not None:  # the refitted geometry
        from pkpmp.calibration.parameters import calibrated_urdf
        from pkpmp.robot.loader import parse_robot

        values = calibration.values + best[3]
        base = parse_robot(calibrated_urdf(calibration.robot, calibration.parameters, values, "refitted with the "
                                           "residual model"), source=f"hybrid:{robot.name}")  # fmt: skip
    return ResidualFit(HybridSchema(base, best[1], best[2], use_force, q_range), before, best[0], best[1])


def _geometry_jacobian(calibration: Calibration, T: np.ndarray) -> np.ndarray:
    """``d q_a / d p`` of the calibration's parameters at its values, at poses ``T``: ``(N, n_act, n_params)``."""
    from pkpmp.calibration.identify import assemble_at_poses, identification_jacobian
    from pkpmp.calibration.parameters import apply_parameters

    r, params, values = calibration.robot, calibration.parameters, calibration.values
    mech = r.build_mechanism(*apply_parameters(r, params, values))
    qs, stacks, _ = assemble_at_poses(mech, T, np.broadcast_to(r.home_q, (len(T), r.model.nq)))
    return identification_jacobian(r, params, values, qs, stacks).reshape(len(T), r.n_act, len(params))


def save_residual(schema: HybridSchema, path: str | Path, force: bool = False) -> Path:
    """Write the residual model (an NPZ with the geometry hash of the robot it stands on), atomically."""
    from pkpmp.outputs import atomic_write

    with atomic_write(path, "wb", force=force) as f:
        np.savez(f, kind=np.array("pkpmp-residual"), geometry_hash=np.array(schema.robot.geometry_hash),
                 harmonics=np.array(schema.harmonics), use_force=np.array(schema.use_force),
                 coefficients=schema.coefficients, q_lo=schema.q_range[0], q_hi=schema.q_range[1])  # fmt: skip
    return Path(path)


def load_residual(path: str | Path, robot: Robot) -> HybridSchema:
    """The hybrid schema of ``robot`` (the calibrated description the residual model was fitted on).

    Raises:
        InputFileError: not a residual-model file, or damaged.
        PkpmpError: a residual model for another geometry.
    """
    from pkpmp.errors import InputFileError, PkpmpError
    from pkpmp.inputs import read_npz

    z = read_npz(path, "residual model", ("kind", "geometry_hash", "harmonics", "use_force", "coefficients", "q_lo",
                                          "q_hi"))  # fmt: skip
    if str(z["kind"]) != "pkpmp-residual":
        raise InputFileError(f"{path} is not a pkpmp residual model (kind {str(z['kind'])!r})")
    if str(z["geometry_hash"]) != robot.geometry_hash:
        raise PkpmpError(f"{path} was fitted on geometry {str(z['geometry_hash'])}; {robot.name} is "
                         f"{robot.geometry_hash}: load the calibrated description it was written with")  # fmt: skip
    K, coef = int(z["harmonics"]), np.asarray(z["coefficients"], dtype=float)
    if coef.shape != (robot.n_act, 2 * K + 1) or not np.isfinite(coef).all():
        raise InputFileError(f"{path}: coefficients of shape {coef.shape}, expected ({robot.n_act}, {2 * K + 1})")
    return HybridSchema(robot, K, coef, bool(z["use_force"]), (z["q_lo"], z["q_hi"]))
