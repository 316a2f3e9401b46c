"""Where to measure: a pose set that makes the geometry observable (``pkpmp calibrate plan``).

Greedy D-optimal design over candidate poses sampled in the workspace: each step adds the pose whose
identification-Jacobian rows ``A_i`` (at the nominal geometry, for the parameters poses spread over the
workspace identify) most increase ``log det`` of the information matrix ``M = sum A_i^T A_i``, i.e. the one
maximising ``log det(I + A_i M^-1 A_i^T)``. Columns are scaled to lengths (rotations times the robot's
characteristic length) so that the criterion does not depend on units. The result is compared with random
poses of the same count by the observability index O1 = (prod sigma)^(1/n) / sqrt(m) and the condition number.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pkpmp.calibration.identify import (
    CalibrationError,
    assemble_at_poses,
    generic_identifiable,
    identification_jacobian,
    length_scales,
)
from pkpmp.calibration.parameters import apply_parameters, candidate_parameters
from pkpmp.robot.description import Robot
from pkpmp.validation import integer

__all__ = ["PosePlan", "observability", "plan_poses"]


@dataclass
class PosePlan:
    """Planned poses ``(n, n_pose)`` [m, rad], with the observability of the plan and of random poses."""

    poses: np.ndarray
    n_parameters: int
    o1: float
    condition: float
    random_o1: float
    random_condition: float


def observability(J: np.ndarray) -> tuple[float, float]:
    """O1 and the condition number of a (column-scaled) identification Jacobian."""
    s = np.linalg.svd(J, compute_uv=False)
    if len(s) == 0 or s[-1] <= 0:
        return 0.0, float("inf")
    return float(np.exp(np.mean(np.log(s))) / np.sqrt(len(J))), float(s[0] / s[-1])


def plan_poses(robot: Robot, n: int = 60, candidates: int = 1500, seed: int = 0) -> PosePlan:
    """``n`` measurement poses chosen greedily (D-optimal) from ``candidates`` sampled workspace poses.

    Raises:
        ConfigError: ``n`` or ``candidates`` out of range.
        CalibrationError: ``n`` poses cannot identify the parameters (too few measurements).
    """
    from pkpmp.kinematics.sampling import sample_workspace

    n = integer("number of poses", n, lo=1, hi=10_000)
    candidates = integer("number of candidate poses", candidates, lo=n, hi=200_000)
    params = candidate_parameters(robot)
    kept = generic_identifiable(robot, params, robot.characteristic_length)
    sub = [params[k] for k in kept]
    zero = np.zeros(len(sub))
    T = sample_workspace(robot, candidates, seed=seed)
    mech = robot.build_mechanism(*apply_parameters(robot, sub, zero))
    qs, stacks, _ = assemble_at_poses(mech, T, np.broadcast_to(robot.home_q, (len(T), robot.model.nq)))
    J = identification_jacobian(robot, sub, zero, qs, stacks)
    if n * robot.n_act <= len(kept):
        raise CalibrationError(
            f"{n} poses give {n * robot.n_act} measurements for {len(kept)} identifiable parameters: plan at least "
            f"{len(kept) // robot.n_act + 1} poses"
        )
    A = (J * length_scales(sub, robot.characteristic_length)).reshape(candidates, robot.n_act, len(kept))
    M = 1e-9 * np.trace(np.einsum("kij,kil->jl", A, A)) / len(kept) * np.eye(len(kept))
    chosen: list[int] = []
    free = np.ones(candidates, dtype=bool)
    for _ in range(n):
        Minv = np.linalg.inv(M)
        G = np.einsum("kij,jl,kml->kim", A, Minv, A)  # A_i M^-1 A_i^T for every candidate
        gain = np.linalg.slogdet(np.eye(robot.n_act) + G)[1]
        gain[~free] = -np.inf
        best = int(np.argmax(gain))
        chosen.append(best)
        free[best] = False
        M = M + A[best].T @ A[best]
    o1, cond = observability(A[chosen].reshape(-1, len(kept)))
    rand = np.random.default_rng(seed + 1).choice(candidates, size=n, replace=False)
    r_o1, r_cond = observability(A[rand].reshape(-1, len(kept)))
    return PosePlan(T[chosen], len(kept), o1, cond, r_o1, r_cond)
