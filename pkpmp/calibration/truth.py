"""Simulated "true" robots and their measurements: what calibration is validated against.

:func:`simulated_truth` draws a true robot from a nominal one: every geometric parameter that poses spread
over the workspace can identify is changed (joint centres and closure points by up to ``centres`` [m],
encoder zeros by up to ``zeros`` [m or rad], orientations by up to ``tilts`` [rad]), and every joint on the
loops is tilted by up to ``tilts`` (invisible ones included: a real machine has them too). The true robot is
an ordinary description (:func:`pkpmp.calibration.parameters.calibrated_urdf`), so its kinematics are
pkpmp's own, exact to solver precision.

:meth:`SimulatedTruth.measure` measures it: poses sampled in the workspace, the true actuator coordinates
there, plus optional non-geometric errors (a periodic screw-lead error ``a sin(2 pi q / lead)``, a
compliance proportional to the static actuator force of a payload), tracker noise on the poses (position
and orientation), and a few outliers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pkpmp.calibration.parameters import Parameter, calibrated_urdf, candidate_parameters
from pkpmp.errors import PkpmpError
from pkpmp.robot.description import Robot
from pkpmp.validation import number

__all__ = ["NON_GEOMETRIC", "SimulatedTruth", "simulated_truth"]

#: the non-geometric errors of the calibration benchmark (:meth:`SimulatedTruth.measure`'s arguments): a screw-lead
#: error of 20 um amplitude (lead 0.1 m) and a compliance of 2e-7 m/N under the default 50 kg payload
NON_GEOMETRIC: dict[str, float] = {"screw_amplitude": 2e-5, "screw_lead": 0.1, "compliance": 2e-7}


@dataclass
class SimulatedTruth:
    """A nominal robot, the true one, and the parameter values that turn one into the other."""

    nominal: Robot
    true: Robot
    parameters: list[Parameter]
    values: np.ndarray

    def true_values(self, params: list[Parameter]) -> np.ndarray:
        """The true value of each of ``params`` (0 for a parameter the truth did not change)."""
        lookup = {(p.kind, p.index, p.component): v for p, v in zip(self.parameters, self.values)}
        return np.array([lookup.get((p.kind, p.index, p.component), 0.0) for p in params])

    def reported_q_a(
        self,
        poses: np.ndarray,
        screw_amplitude: float = 0.0,
        screw_lead: float = 0.005,
        compliance: float = 0.0,
        payload: float = 50.0,
    ) -> np.ndarray:
        """What the drives report at ``poses``, noise-free: the true coordinates plus the non-geometric errors
        (a periodic screw-lead error ``a sin(2 pi q / lead)``; a compliance [m/N or rad/(N m)] under the static
        force of ``payload`` [kg] held by the output)."""
        from pkpmp.calibration.residual import static_forces
        from pkpmp.kinematics.pinocchio_backend import PinocchioKinematics

        q = self.true_q_a(poses)
        if screw_amplitude:
            q = q + number("screw amplitude", screw_amplitude) * np.sin(2 * np.pi * q / screw_lead)
        if compliance:
            pk = PinocchioKinematics(self.true)
            J = pk.J_inv_constraints(pk.assemble(np.asarray(poses, dtype=float)).q)
            q = q + compliance * static_forces(J, self.nominal.pose_names, 9.81 * payload)
        return q

    def true_q_a(self, poses: np.ndarray) -> np.ndarray:
        """The true robot's actuator coordinates at ``poses`` (its Pinocchio assembly; NaN rows where it does
        not assemble inside its strokes)."""
        from pkpmp.kinematics.pinocchio_backend import PinocchioKinematics

        asm = PinocchioKinematics(self.true).assemble(np.asarray(poses, dtype=float))
        return np.where((asm.converged & asm.in_stroke)[:, None], asm.q_a, np.nan)

    def measure(
        self,
        n: int,
        seed: int = 0,
        position_noise: float = 1e-5,
        orientation_noise: float = 2e-5,
        outliers: int = 0,
        outlier_size: float = 1e-3,
        screw_amplitude: float = 0.0,
        screw_lead: float = 0.005,
        compliance: float = 0.0,
        payload: float = 50.0,
        poses: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """``n`` measured ``(poses, q_a)`` pairs: tracker poses [m, rad] and reported actuator coordinates.

        Args:
            position_noise: tracker noise of the positions, standard deviation [m].
            orientation_noise: tracker noise of the angles, standard deviation [rad].
            outliers: rows whose actuator coordinates are off by ``outlier_size`` [m or rad] (a glitch).
            screw_amplitude: the screw-lead error's amplitude [m or rad] (:meth:`reported_q_a`).
            screw_lead: the screw's lead [m or rad].
            compliance: [m/N or rad/(N m)] under the payload's static force.
            payload: [kg] held by the output.
            poses: where to measure (default: ``n`` poses sampled in the workspace).
        """
        from pkpmp.kinematics.sampling import sample_workspace

        rng = np.random.default_rng(seed)
        T = np.asarray(poses, dtype=float) if poses is not None else None
        if T is None:  # the nominal workspace; near its edges the true robot may not reach: sample more
            T = sample_workspace(self.nominal, 2 * n + 10, seed=seed + 1)
            ok = np.isfinite(self.true_q_a(T)).all(axis=1)
            if ok.sum() < n:
                raise ValueError(f"the true robot reaches only {int(ok.sum())} of {len(T)} nominal workspace poses")
            T = T[ok][:n]
        q = self.reported_q_a(T, screw_amplitude, screw_lead, compliance, payload)
        noise = np.where(self.nominal.angular_coordinates, orientation_noise, position_noise)
        measured = T + rng.normal(size=T.shape) * noise
        if outliers:
            rows = rng.choice(len(q), size=min(outliers, len(q)), replace=False)
            q = q.copy()
            q[rows, rng.integers(0, q.shape[1], len(rows))] += outlier_size * rng.choice([-1.0, 1.0], len(rows))
        return measured, q


def simulated_truth(
    robot: Robot, seed: int = 0, centres: float = 0.002, zeros: float = 0.001, tilts: float = 0.002
) -> SimulatedTruth:
    """A true robot drawn from ``robot`` (see the module docstring); each change uniform in ``[-a, a]``."""
    from pkpmp.calibration.identify import CalibrationError, generic_identifiable
    from pkpmp.robot.loader import parse_robot

    rng = np.random.default_rng(seed)
    candidates = candidate_parameters(robot)
    kept = generic_identifiable(robot, candidates, robot.characteristic_length)
    draws = rng.uniform(-1.0, 1.0, len(candidates))
    size = np.array([zeros if p.kind == "offset" else (centres if p.unit == "m" else tilts) for p in candidates])
    tilted = np.array([k in kept or (p.kind == "joint" and p.component >= 3) for k, p in enumerate(candidates)])
    identifiable = np.isin(np.arange(len(candidates)), kept)
    # an over-constrained mechanism (a planar loop closed by a 6-D weld) does not assemble once tilted out of
    # its plane: then only the identifiable parameters change
    for changed in (tilted, identifiable):
        values = np.where(changed, draws * size, 0.0)
        try:
            text = calibrated_urdf(robot, candidates, values, "a simulated true robot")
            return SimulatedTruth(robot, parse_robot(text, source="simulated truth"), candidates, values)
        except PkpmpError:
            continue
    raise CalibrationError(f"no true robot near {robot.name} assembles with changes of {centres * 1e3:g} mm / "
                           f"{tilts * 1e3:g} mrad: give smaller ones")  # fmt: skip
