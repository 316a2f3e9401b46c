"""Seeded sampling of workspace poses."""

from __future__ import annotations

import numpy as np

from pkpmp.errors import ConfigError
from pkpmp.mechanism.sampling import sample_box
from pkpmp.robot.description import Robot
from pkpmp.validation import check_memory, integer, vector

__all__ = ["sample_workspace"]


def sample_workspace(robot: Robot, n: int, seed: int = 0, margin: np.ndarray | float = 0.0) -> np.ndarray:
    """``(n, n_pose)`` poses uniform in the workspace box widened by ``margin`` [m, rad].

    Args:
        robot: the robot whose ``workspace_lower``/``workspace_upper`` define the box.
        n: number of poses.
        seed: seed of ``numpy.random.default_rng``; the same seed gives the same poses.
        margin: widening of the box per coordinate (scalar or ``(n_pose,)``), may be negative.

    Raises:
        ConfigError: a negative ``n`` or ``seed``, a margin that empties the box.
        BudgetError: ``n`` poses would not fit in the memory budget.
    """
    n = integer("number of poses", n, lo=0)
    seed = integer("seed", seed, lo=0)
    check_memory(16 * n * robot.n_pose, f"{n} sampled poses", "sample fewer poses")
    margin = vector("margin", margin, robot.n_pose)
    lo = robot.workspace_lower - margin
    hi = robot.workspace_upper + margin
    if not (hi >= lo).all():
        raise ConfigError(f"margin {margin.tolist()} empties the workspace box (it shrinks a side below zero)")
    return sample_box(lo, hi, n, np.random.default_rng(seed))
