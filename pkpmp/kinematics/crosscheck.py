"""Cross-solver check of a robot: every kinematic quantity computed two or more ways.

Used by ``pkpmp check`` and ``pkpmp demo``; the test suite runs the same comparisons
with its own asserts on more poses.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from pkpmp.errors import KinematicsError
from pkpmp.kinematics.casadi_fk import solve_fk
from pkpmp.kinematics.closed_form import ClosedFormKinematics
from pkpmp.kinematics.limits import inverse_condition_number
from pkpmp.kinematics.pinocchio_backend import PinocchioKinematics
from pkpmp.kinematics.sampling import sample_workspace
from pkpmp.robot.description import Robot
from pkpmp.validation import integer

__all__ = ["CrossCheckReport", "cross_check", "central_difference_jacobian"]


def central_difference_jacobian(q_a_fn, pose: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    """``(..., n_act, n_pose)`` central differences of ``q_a_fn`` (float64, error ~eps^2)."""
    cols = []
    for k in range(pose.shape[-1]):
        d = np.zeros(pose.shape[-1])
        d[k] = eps
        cols.append((q_a_fn(pose + d) - q_a_fn(pose - d)) / (2 * eps))
    return np.stack(cols, axis=-1)


@dataclass(frozen=True)
class CrossCheckReport:
    """Largest disagreements over ``n_poses`` sampled workspace poses (SI units).

    ``None`` marks a comparison that does not apply (no closed form for this mechanism).
    """

    n_poses: int
    home_q_a: np.ndarray
    assembly_converged: int
    q_a_closed_vs_pinocchio: float | None
    J_closed_vs_constraints: float | None
    J_frames_vs_constraints: float | None
    J_constraints_vs_differences: float
    fk_round_trip: float
    fk_ok: int
    worst_inverse_condition: float

    @property
    def worst_float64(self) -> float:
        """The largest disagreement between float64 methods that apply (closed form, frames, FK round trip)."""
        values = (self.q_a_closed_vs_pinocchio, self.J_closed_vs_constraints, self.J_frames_vs_constraints,
                  self.fk_round_trip)  # fmt: skip
        return max(v for v in values if v is not None)

    def lines(self, robot: Robot) -> list[str]:
        def fmt(v):
            return "n/a (no closed form)" if v is None else f"{v:.2e}"

        scale, unit = (1e3, "mm") if robot.actuator_kind == "prismatic" else (180 / np.pi, "deg")
        return [
            "home q_a   " + " ".join(f"{v * scale:.3f}" for v in self.home_q_a) + f" {unit}",
            f"cross-check over {self.n_poses} seeded workspace poses (largest disagreement, SI units):",
            f"  q_a      closed form vs Pinocchio assembly      {fmt(self.q_a_closed_vs_pinocchio)}"
            f"   ({self.assembly_converged}/{self.n_poses} assembled)",
            f"  J_inv    closed form vs Pinocchio constraints   {fmt(self.J_closed_vs_constraints)}",
            f"  J_inv    Pinocchio frames vs constraints (IFT)  {fmt(self.J_frames_vs_constraints)}",
            f"  J_inv    constraints vs central differences     {self.J_constraints_vs_differences:.2e}",
            f"  FK       CasADi round trip |T - FK(q_a(T))|     {self.fk_round_trip:.2e}"
            f"   ({self.fk_ok}/{self.n_poses} converged in working mode)",
            f"conditioning  worst sigma_min/sigma_max of J_inv in the workspace: "
            f"{self.worst_inverse_condition:.4f} (0 = singular)",
        ]


def cross_check(robot: Robot, n_poses: int = 200, seed: int = 0) -> CrossCheckReport:
    """Compare closed form, Pinocchio (frames, constraints), differences and CasADi FK.

    Raises:
        ConfigError: ``n_poses`` outside [1, 100000] (the Pinocchio loop costs about a millisecond a
            pose with the differences) or a negative seed.
    """
    n_poses = integer("number of poses", n_poses, lo=1, hi=100_000)
    T = sample_workspace(robot, n_poses, seed=seed)
    pk = PinocchioKinematics(robot)
    asm = pk.assemble(T)
    J_c = pk.J_inv_constraints(asm.q)
    try:
        cf = ClosedFormKinematics(robot)
    except KinematicsError:
        cf = None
    if cf is not None:
        q_cf, J_cf = (x.numpy() for x in cf.q_a_and_J_inv(torch.as_tensor(T)))
        dq = float(np.abs(q_cf - asm.q_a).max())
        dJ = float(np.abs(J_cf - J_c).max())
        J_f = pk.J_inv_frames(asm.q)
        dJf = float(np.abs(J_f - J_c).max())

        def q_fn(x):
            return cf.q_a(torch.as_tensor(x)).numpy()
    else:
        q_cf, dq, dJ, dJf = asm.q_a, None, None, None

        def q_fn(x):
            return pk.assemble(x, q_seed=asm.q).q_a

    J_fd = central_difference_jacobian(q_fn, T)
    fk = solve_fk(robot, q_cf, seed=None)
    err = np.abs(fk.pose - T).max(axis=-1)
    home = pk.assemble(robot.home_pose)
    return CrossCheckReport(
        n_poses=n_poses,
        home_q_a=home.q_a,
        assembly_converged=int(asm.converged.sum()),
        q_a_closed_vs_pinocchio=dq,
        J_closed_vs_constraints=dJ,
        J_frames_vs_constraints=dJf,
        J_constraints_vs_differences=float(np.abs(J_fd - J_c).max()),
        fk_round_trip=float(err[fk.ok].max()) if fk.ok.any() else float("inf"),
        fk_ok=int(fk.ok.sum()),
        worst_inverse_condition=float(inverse_condition_number(J_c, robot.characteristic_length).min()),
    )
