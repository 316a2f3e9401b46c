"""CasADi cross-check of PMP final poses: does FK of the target land where PMP did?"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pkpmp.errors import ConfigError
from pkpmp.kinematics.casadi_fk import solve_fk
from pkpmp.pmp.engine import PMPResult
from pkpmp.robot.description import Robot

__all__ = ["FKCrossCheck", "fk_cross_check"]


@dataclass(frozen=True)
class FKCrossCheck:
    """Per sample ``(B,)``.

    Attributes:
        fk_pose: CasADi FK of the target actuator coordinates (seeded at the home pose).
        position_disagreement: ``|t_fk - t_pmp|`` over the translational task coordinates [m].
        rotation_disagreement: max ``|rpy_fk - rpy_pmp|`` over the angular ones [rad] (0 if none).
        fk_ok: FK converged in the working assembly mode.
        same_mode: PMP's final pose is in the same assembly mode as the FK answer.
    """

    fk_pose: np.ndarray
    position_disagreement: np.ndarray
    rotation_disagreement: np.ndarray
    fk_ok: np.ndarray
    same_mode: np.ndarray


def fk_cross_check(robot: Robot | PMPResult, result: PMPResult | None = None) -> FKCrossCheck:
    """Solve FK from ``result.q_target`` (independently of PMP) and compare with the final poses.

    Call as ``fk_cross_check(result)`` (the result knows its robot) or ``fk_cross_check(robot, result)``.
    """
    if isinstance(robot, PMPResult):  # fk_cross_check(result): the result knows its robot
        result = robot
        robot = result.schema.robot
    if result is None:
        raise ConfigError("fk_cross_check(robot, result): give the PMP result to check")
    q_t = result.q_target.detach().cpu().numpy()
    final = result.final_pose.detach().cpu().numpy()
    fk = solve_fk(robot, q_t)
    # PMP's own mode: FK seeded at PMP's final pose says which mode that pose is in.
    own = solve_fk(robot, q_t, seed=final)
    linear = ~robot.angular_coordinates
    dpos = np.linalg.norm(fk.pose[..., linear] - final[..., linear], axis=-1)
    drot = np.abs(fk.pose[..., ~linear] - final[..., ~linear]).max(-1) if (~linear).any() else np.zeros(len(final))
    return FKCrossCheck(fk.pose, dpos, drot, fk.ok, own.working_mode == fk.working_mode)
