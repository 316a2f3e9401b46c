"""Seeded sampling of workspace poses."""

from __future__ import annotations

import numpy as np

from pkpmp.robot.description import Robot

__all__ = ["sample_workspace"]


def sample_workspace(robot: Robot, n: int, seed: int = 0, margin: np.ndarray | float = 0.0) -> np.ndarray:
    """``(n, n_pose)`` poses uniform in the workspace box widened by ``margin`` [m, rad].

    Args:
        robot: the robot whose ``workspace_lower``/``workspace_upper`` define the box.
        n: number of poses.
        seed: seed of ``numpy.random.default_rng``; the same seed gives the same poses.
        margin: widening of the box per coordinate (scalar or ``(n_pose,)``), may be negative.
    """
    rng = np.random.default_rng(seed)
    lo = robot.workspace_lower - margin
    hi = robot.workspace_upper + margin
    return lo + (hi - lo) * rng.random((n, robot.n_pose))
