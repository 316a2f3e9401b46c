"""Cross-solver check of a robot: every kinematic quantity computed two or more ways.

Used by ``pkpmp check`` and ``pkpmp demo``; the test suite runs the same comparisons
with its own asserts on more poses.
"""

from __future__ import annotations

from collections.abc import Callable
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


def central_difference_jacobian(
    q_a_fn: Callable[[np.ndarray], np.ndarray], pose: np.ndarray, eps: float = 1e-6
) -> np.ndarray:
    """``(..., n_act, n_pose)`` central differences of ``q_a_fn`` (float64, error ~eps^2)."""
    cols = []
    for k in range(pose.shape[-1]):
        d = np.zeros(pose.shape[-1])
        d[k] = eps
        cols.append((q_a_fn(pose + d) - q_a_fn(pose - d)) / (2 * eps))
    return np.stack(cols, axis=-1)


@dataclass(frozen=True)
class CrossCheckReport:
    """Largest disagreements over ``n_poses`` sampled workspace poses (SI units), with the scale of each
    quantity: agreement is judged relative to it (a 6-RSS head has ``J_inv`` entries of tens of rad/m).

    ``None`` marks a comparison that does not apply; ``closed_form`` and ``fk`` then say why.
    """

    n_poses: int
    home_q_a: np.ndarray
    assembly_converged: int
    q_a_closed_vs_pinocchio: float | None
    J_closed_vs_constraints: float | None
    J_frames_vs_constraints: float | None
    J_constraints_vs_differences: float
    fk_round_trip: float | None
    fk_ok: int | None
    worst_inverse_condition: float
    q_scale: float = 1.0
    J_scale: float = 1.0
    pose_scale: float = 1.0
    closed_form: str = "applies"
    fk: str = "CasADi"

    #: tolerance of two float64 methods, relative to the quantity's scale (and at least absolute)
    FLOAT64 = 1e-9
    #: tolerance of central differences (eps = 1e-6), relative
    DIFFERENCES = 1e-6

    @property
    def worst_float64(self) -> float:
        """The largest disagreement between float64 methods that apply, relative to each one's scale."""
        pairs = ((self.q_a_closed_vs_pinocchio, self.q_scale), (self.J_closed_vs_constraints, self.J_scale),
                 (self.J_frames_vs_constraints, self.J_scale), (self.fk_round_trip, self.pose_scale))  # fmt: skip
        return max((v / max(1.0, sc) for v, sc in pairs if v is not None), default=0.0)

    @property
    def agrees(self) -> bool:
        """Every pose assembled, every method within tolerance, every FK answer in the working mode."""
        return (
            self.assembly_converged == self.n_poses
            and self.worst_float64 < self.FLOAT64
            and self.J_constraints_vs_differences / max(1.0, self.J_scale) < self.DIFFERENCES
            and (self.fk_ok is None or self.fk_ok == self.assembly_converged)
        )

    def lines(self, robot: Robot) -> list[str]:
        def fmt(v: float | None, why: str) -> str:
            return "n/a" if v is None else f"{v:.2e}"

        cf = self.closed_form
        scale, unit = (1e3, "mm") if robot.actuator_kind == "prismatic" else (180 / np.pi, "deg")
        fk_line = (
            f"  FK       CasADi round trip |T - FK(q_a(T))|     {self.fk_round_trip:.2e}"
            f"   ({self.fk_ok}/{self.n_poses} converged in working mode)"
            if self.fk_round_trip is not None
            else f"  FK       n/a ({self.fk})"
        )
        why = [] if cf == "applies" else [f"closed form  not applicable: {cf}"]
        return [
            "home q_a   " + " ".join(f"{v * scale:.3f}" for v in self.home_q_a) + f" {unit}",
            *why,
            f"cross-check over {self.n_poses} seeded workspace poses (largest disagreement, SI units; scales: "
            f"q_a {self.q_scale:.3g}, J_inv {self.J_scale:.3g}, pose {self.pose_scale:.3g}):",
            f"  q_a      closed form vs Pinocchio assembly      {fmt(self.q_a_closed_vs_pinocchio, cf)}"
            f"   ({self.assembly_converged}/{self.n_poses} assembled)",
            f"  J_inv    closed form vs Pinocchio constraints   {fmt(self.J_closed_vs_constraints, cf)}",
            f"  J_inv    Pinocchio frames vs constraints (IFT)  {fmt(self.J_frames_vs_constraints, cf)}",
            f"  J_inv    constraints vs central differences     {self.J_constraints_vs_differences:.2e}",
            fk_line,
            f"conditioning  worst sigma_min/sigma_max of J_inv in the workspace: "
            f"{self.worst_inverse_condition:.4f} (0 = singular)",
        ]


def cross_check(robot: Robot, n_poses: int = 200, seed: int = 0) -> CrossCheckReport:
    """Compare closed form (where it applies), Pinocchio (frames, constraints), central differences and
    CasADi FK, for any mechanism.

    Raises:
        ConfigError: ``n_poses`` outside [1, 100000] (the Pinocchio loop costs about a millisecond a
            pose with the differences) or a negative seed.
    """
    n_poses = integer("number of poses", n_poses, lo=1, hi=100_000)
    T = sample_workspace(robot, n_poses, seed=seed)
    pk = PinocchioKinematics(robot)
    asm = pk.assemble(T)
    good = asm.converged
    J_c = pk.J_inv_constraints(asm.q)
    try:
        cf = ClosedFormKinematics(robot)
        cf_why = "applies"
    except KinematicsError as e:
        cf, cf_why = None, str(e).split(";")[0][:120]
    dq = dJ = dJf = None
    if cf is not None:
        q_cf, J_cf = (x.numpy() for x in cf.q_a_and_J_inv(torch.as_tensor(T)))
        dq = float(np.abs(q_cf - asm.q_a)[good].max(initial=0.0))
        dJ = float(np.abs(J_cf - J_c)[good].max(initial=0.0))
        if robot.legs:
            dJf = float(np.abs(pk.J_inv_frames(asm.q) - J_c)[good].max(initial=0.0))

        def q_fn(x: np.ndarray) -> np.ndarray:
            return cf.q_a(torch.as_tensor(x)).numpy()
    else:
        q_cf = asm.q_a

        def q_fn(x: np.ndarray) -> np.ndarray:
            return pk.assemble(x, q_seed=asm.q).q_a

    J_fd = central_difference_jacobian(q_fn, T)
    fk_rt = fk_ok = None
    fk_why = "CasADi"
    targets = good & asm.in_stroke
    try:
        # from home by continuation (4 steps): the FK solution on home's assembly branch, the one the
        # Pinocchio assembly (seeded from home) finds; one Newton solve may land on another branch
        fk = solve_fk(robot, q_cf[targets], seed=None, steps=4) if targets.any() else None
        if fk is not None:
            err = np.abs(fk.pose - T[targets]).max(axis=-1)
            fk_rt = float(err[fk.ok].max()) if fk.ok.any() else float("inf")
            fk_ok = int(fk.ok.sum())
    except KinematicsError as e:
        fk_why = str(e)[:120]
    home = pk.assemble(robot.home_pose)
    conditioning = inverse_condition_number(J_c[good], robot.characteristic_length, robot.angular_coordinates)
    return CrossCheckReport(
        n_poses=n_poses,
        home_q_a=home.q_a,
        assembly_converged=int(good.sum()),
        q_a_closed_vs_pinocchio=dq,
        J_closed_vs_constraints=dJ,
        J_frames_vs_constraints=dJf,
        J_constraints_vs_differences=float(np.abs(J_fd - J_c)[good].max(initial=0.0)),
        fk_round_trip=fk_rt,
        fk_ok=fk_ok,
        worst_inverse_condition=float(np.nanmin(conditioning, initial=np.inf)),
        q_scale=float(np.abs(robot.stroke_upper - robot.stroke_lower).max()),
        J_scale=float(np.abs(J_c[good]).max(initial=0.0)),
        pose_scale=float(np.abs(robot.workspace_upper - robot.workspace_lower).max()),
        closed_form=cf_why,
        fk=fk_why,
    )
