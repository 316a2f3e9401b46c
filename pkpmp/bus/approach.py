"""Getting to the start safely: a checked PMP motion from where the drives are to a trajectory's first set-point.

A trajectory is streamed from its first set-point. When the drives report another position (a machine parked
at home, a motion that stopped early), the streamer either refuses ("move there first") or, with
``approach``, first streams the motion built here:

1. the pose at the reported positions by CasADi forward kinematics (:func:`~pkpmp.kinematics.casadi_fk.solve_fk`);
2. a PMP run of the robot's geometric schema from that pose to the first set-point (actuator target), with the
   robot's limits on (:func:`~pkpmp.kinematics.safety.safety_model`: fields and step control), the paper's
   minimum-jerk reference over a duration chosen from the drive limits: ``tau`` such that the minimum-jerk
   peak velocity ``1.875 d / tau`` and peak acceleration ``5.774 d / tau^2`` of the largest actuator
   excursion ``d`` stay within :data:`APPROACH_SHARE` of each drive's velocity and acceleration limits, and at
   least :data:`MIN_APPROACH` s;
3. cut where every actuator is within :data:`ARRIVED` of the first set-point (one encoder count), and checked
   like every trajectory: strokes, velocities, every pose against every limit
   (:func:`~pkpmp.kinematics.safety.path_violation`).

Anything that fails (no pose at the reported positions, a run that ends ``limited`` or diverges, a path that
breaks a limit) raises :class:`~pkpmp.errors.LimitError` naming it: nothing has been sent.
"""

from __future__ import annotations

import math

import numpy as np

from pkpmp.errors import LimitError
from pkpmp.kinematics.casadi_fk import solve_fk
from pkpmp.kinematics.geometric import geometric_schema
from pkpmp.kinematics.limits import check_stroke
from pkpmp.kinematics.safety import path_violation, safety_model
from pkpmp.pmp.engine import PMPConfig, run_pmp
from pkpmp.robot.description import Robot

__all__ = ["APPROACH_SHARE", "ARRIVED", "MIN_APPROACH", "approach_path"]

#: the share of each drive's velocity and acceleration limit the approach's minimum-jerk profile may use
APPROACH_SHARE = 0.5
#: the shortest approach [s]
MIN_APPROACH = 0.5
#: an approach has arrived when every actuator is this close to the first set-point [m or rad]: one count
ARRIVED = 1e-6
#: time after the reference ends that the approach may take to settle [s]
SETTLE = 1.0


def approach_duration(robot: Robot, start: np.ndarray, first: np.ndarray, max_velocity: float) -> float:
    """The minimum-jerk duration ``tau`` [s] of an approach from ``start`` to ``first`` (module docstring)."""
    d = np.abs(np.asarray(first, float) - np.asarray(start, float))
    v = np.minimum(max_velocity, [dl.velocity for dl in robot.limits.drives]) * APPROACH_SHARE
    a = np.array([dl.acceleration for dl in robot.limits.drives]) * APPROACH_SHARE
    tau = max(MIN_APPROACH, float(np.max(1.875 * d / v)), float(np.max(np.sqrt(5.774 * d / a))))
    return tau


def approach_path(robot: Robot, start: np.ndarray, first: np.ndarray, dt: float, max_velocity: float) -> np.ndarray:
    """Set-points ``(steps, n_act)`` from the reported positions ``start`` to just before the first set-point
    ``first`` [m or rad] at period ``dt`` [s], no faster than ``max_velocity`` nor the drives' limits
    (module docstring); the first row is ``start``. The trajectory that follows begins at ``first``, within
    :data:`ARRIVED` of the last row.

    Raises:
        LimitError: the reported positions have no pose or break a limit, or no safe approach reaches ``first``.
    """
    start, first = np.asarray(start, float), np.asarray(first, float)
    try:
        check_stroke(robot, start[None])
    except LimitError as e:
        raise LimitError(f"the drives report positions outside the stroke ({e}): no approach from there") from None
    fk = solve_fk(robot, start)
    if not fk.ok:
        raise LimitError(
            f"the drives report {np.round(start, 6)}, where the robot has no pose in its working mode ({fk.status}): "
            "no approach from there"
        )
    tau = approach_duration(robot, start, first, max_velocity)
    cfg = PMPConfig(dt=dt, tau=tau, duration=tau + SETTLE)
    res = run_pmp(geometric_schema(robot), q_target=first, pose0=fk.pose, cfg=cfg, safety=safety_model(robot))
    status = res.status[0]
    if status != "ok":
        raise LimitError(f"the approach from the drives' positions to the first set-point ends {status}")
    q = res.q_a[:, 0].detach().cpu().numpy()
    near = np.max(np.abs(q - first), axis=1) <= ARRIVED
    after = np.flatnonzero(near & (np.arange(len(q)) * dt >= tau))
    if not len(after):
        gap = float(np.max(np.abs(q[-1] - first)))
        raise LimitError(
            f"the approach ends {gap:.3g} from the first set-point after {tau + SETTLE:.3g} s (it must come within "
            f"{ARRIVED:g}): the first set-point is not reachable from the drives' positions under the limits"
        )
    path = q[: int(after[0]) + 1]  # up to the first step that arrived
    path[0] = start
    steps = np.concatenate([path, first[None]])
    v = np.abs(np.diff(steps, axis=0)) / dt
    if (over := float(v.max(initial=0.0))) > max_velocity:
        raise LimitError(f"the approach moves at {over:.4g} per s > the streamer's limit {max_velocity:g}")
    if (why := path_violation(robot, steps, dt)) is not None:
        raise LimitError(f"the approach to the first set-point breaks a limit: {why}")
    if not math.isfinite(float(steps.sum())):  # nothing non-finite reaches the bus
        raise LimitError("the approach has non-finite set-points")
    return path
