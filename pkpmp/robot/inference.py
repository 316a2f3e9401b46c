"""What a description does not state, worked out by assembling the mechanism, and its mobility check.

- **home**: the mechanism assembled with the actuators at mid-stroke (or at the task home the file
  gives, reached from there), by :meth:`pkpmp.mechanism.Mechanism.solve`;
- **mobility**: at home, the actuators must determine the task (no task direction left free with every
  actuator held), the task must determine the actuators (no actuator that moves without moving the
  task), and every task coordinate must be able to move; idle DoFs (a rod spinning about its own axis)
  are allowed and counted;
- **workspace**: a box around home sized from the strokes: the task coordinates reached by forward
  kinematics from seeded actuator values inside the strokes, shrunk towards home until every seeded
  pose of the box (and its corners) assembles with the actuators inside their strokes.

Every failure is a :class:`~pkpmp.errors.RobotDescriptionError` naming the closure, joint or
coordinate concerned and what would be valid.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import numpy as np
import pinocchio as pin

from pkpmp.errors import RobotDescriptionError
from pkpmp.mechanism.analysis import ASSEMBLY_TOL, closure_gaps, continuation, independent_actuators
from pkpmp.mechanism.linalg import null_space
from pkpmp.mechanism.mechanism import Mechanism, Mobility
from pkpmp.mechanism.sampling import box_corners, sample_box

__all__ = ["assemble_home", "check_mobility", "infer_workspace", "worst_closure"]


def worst_closure(mech: Mechanism, q: np.ndarray, names: Sequence[str]) -> str:
    """``closure 'NAME' stays GAP (m or rad) apart``: the closure left most open at ``q``, for an error."""
    gaps = closure_gaps(mech, q)
    k = int(np.argmax(gaps)) if len(gaps) else 0
    return (
        f"closure {names[k] if len(names) else ''!r} stays {float(gaps[k]) if len(gaps) else 0.0:.3g} (m or rad) apart"
    )


def assemble_home(
    mech: Mechanism,
    closure_names: Sequence[str],
    stroke_mid: np.ndarray,
    task_home: np.ndarray | None,
    q0: np.ndarray | None = None,
    substeps: int = 10,
) -> np.ndarray:
    """The assembled home configuration, on the assembly branch nearest the file's zero configuration.

    First the closures alone from ``q0`` (default: the neutral configuration; held joints at their
    values) -- least-squares steps move the joints as little as possible, so this lands on the
    assembly nearest the configuration the file was drawn in; then, by continuation in ``substeps``
    steps (staying on that branch), the actuators to mid-stroke (with redundant actuation, an
    independent set of them: the others follow), or the task to ``task_home`` if given.

    Raises:
        RobotDescriptionError: the closures cannot be closed (the message names the closure left open).
    """
    q0 = pin.neutral(mech.model) if q0 is None else q0
    sol = mech.solve(q0, max_iter=200)
    if not sol.residual < ASSEMBLY_TOL:
        raise RobotDescriptionError(
            "cannot assemble the mechanism: " + worst_closure(mech, sol.q, closure_names)
            + "; check the closure frames (and that the zero configuration is near an assembled one)"
        )  # fmt: skip
    q = sol.q
    key: Literal["actuators", "task"]
    if task_home is None:
        # Redundant actuation: only an independent set of actuators can be placed at mid-stroke; the
        # others follow (and must stay inside their strokes: the caller checks).
        independent = independent_actuators(mech, q)
        goal = np.full(len(stroke_mid), np.nan)
        goal[independent] = stroke_mid[independent]
        start = np.where(np.isfinite(goal), mech.actuator_value(q), np.nan)
        key = "actuators"
    else:
        mech.update(q)
        start, goal, key = mech.task_value(q), task_home, "task"
    q, failed = continuation(mech, q, start, goal, key, substeps)
    if failed is not None:
        what = "the actuators to mid-stroke" if task_home is None else f"the task to home {np.round(goal, 6).tolist()}"
        raise RobotDescriptionError(
            f"cannot move {what} from the assembled configuration ({worst_closure(mech, failed.q, closure_names)}, "
            f"residual {failed.residual:.3g}); give strokes (--stroke JOINT=MIN:MAX, <actuator min max>) around the "
            "configuration the file is drawn in, or the configuration to start from (--home JOINT=VALUE, <home>)"
        )
    return q


def _joint_names(mech: Mechanism, direction: np.ndarray, k: int = 3) -> str:
    """The joints with the largest components of a joint-velocity direction."""
    m = mech.model
    weights: dict[str, float] = {}
    for j in range(1, m.njoints):
        jm = m.joints[j]
        if jm.nv:
            weights[m.names[j]] = float(np.linalg.norm(direction[jm.idx_v : jm.idx_v + jm.nv]))
    top = sorted(weights, key=lambda n: weights[n], reverse=True)[:k]
    return ", ".join(n for n in top if weights[n] > 1e-6 * max(weights.values()))


def check_mobility(
    mech: Mechanism, q_home: np.ndarray, actuator_names: Sequence[str], coordinates: tuple[str, ...]
) -> Mobility:
    """Degree-of-freedom counts at home, after refusing a mechanism PMP cannot drive.

    Raises:
        RobotDescriptionError: a task coordinate cannot move; the actuators leave a task direction free
            (the message names the joints that move along it); an actuator moves without moving the task.
    """
    info = mech.mobility(q_home)
    Jc, Jx = mech.jacobians(q_home)
    N = null_space(Jc, 1e-7, len(mech.free_v))
    JxN = Jx @ N
    row = np.linalg.norm(JxN, axis=1)
    frozen = [c for c, r in zip(coordinates, row) if r < 1e-7 * max(1.0, row.max(initial=0.0))]
    if frozen:
        moving = [c for c in coordinates if c not in frozen]
        raise RobotDescriptionError(
            f"task coordinate(s) {frozen} cannot move: the closures keep them constant (the mechanism moves "
            f"only in {moving or 'nothing'}{' and other coordinates' if moving else ''}); leave them out of the "
            "task coordinates"
        )
    if np.linalg.matrix_rank(JxN, tol=1e-7 * max(1.0, row.max())) < len(coordinates):
        raise RobotDescriptionError(
            f"the task coordinates {list(coordinates)} are not independent for this mechanism: choose fewer"
        )
    if len(info.task_free):
        raise RobotDescriptionError(
            f"the actuators do not determine the task: with every actuator held the mechanism can still move "
            f"{len(info.task_free)} DoF, along joints {_joint_names(mech, info.task_free[0])}; actuate one "
            "of them, add a closure, or hold it (--hold JOINT=VALUE, <hold joint=... value=...>)"
        )
    if len(info.actuators_free):
        d = info.actuators_free[0]
        moving = [n for n, v in zip(actuator_names, d[mech.act_v]) if abs(v) > 1e-6 * np.abs(d[mech.act_v]).max()]
        raise RobotDescriptionError(
            f"actuator(s) {moving} can move while the task stays: they drive no task coordinate (only idle "
            "motion); remove them from the actuators"
        )
    return info


def infer_workspace(
    mech: Mechanism,
    q_home: np.ndarray,
    stroke_lower: np.ndarray,
    stroke_upper: np.ndarray,
    known_lower: np.ndarray,
    known_upper: np.ndarray,
    names: Sequence[str],
    n_samples: int = 300,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray, str]:
    """A workspace box around home for the coordinates whose bounds are NaN in ``known_*``.

    Returns ``(lower, upper, how)``; ``how`` says how the box was found (for ``pkpmp check``).

    Raises:
        RobotDescriptionError: forward kinematics reaches nothing around home.
    """
    rng = np.random.default_rng(seed)
    mech.update(q_home)
    x_home = mech.task_value(q_home)
    span = stroke_upper - stroke_lower
    samples = stroke_lower + 0.1 * span + 0.8 * span * rng.random((n_samples, len(span)))  # the 10-90 % of each
    redundant = np.setdiff1d(np.arange(len(span)), independent_actuators(mech, q_home))
    samples[:, redundant] = np.nan  # redundant actuators follow the independent ones
    reached = []
    for qa in samples:
        sol = mech.solve(q_home, actuators=qa, max_iter=30)
        if sol.residual < ASSEMBLY_TOL:
            mech.update(sol.q)
            reached.append(mech.task_value(sol.q))
    if len(reached) < 10:
        raise RobotDescriptionError(
            f"the workspace cannot be sized: forward kinematics from {n_samples} actuator values inside the strokes "
            f"assembled only {len(reached)}; give the workspace (--workspace COORD=MIN:MAX, <coordinate name=... "
            "min=... max=...>)"
        )
    X = np.array(reached)
    lo = np.where(np.isnan(known_lower), np.percentile(X, 10, axis=0), known_lower)
    hi = np.where(np.isnan(known_upper), np.percentile(X, 90, axis=0), known_upper)
    lo, hi = np.minimum(lo, x_home), np.maximum(hi, x_home)
    free = np.isnan(known_lower) | np.isnan(known_upper)
    # Task coordinates are correlated through the mechanism (a box of their ranges has unreachable corners):
    # scale the box so that, to first order (J_inv at home), no corner drives an actuator past 90 % of its
    # distance to the stroke limit; then check by assembling poses of the box, shrinking if needed.
    J = np.abs(mech.J_inv(q_home))
    qa = mech.actuator_value(q_home)
    margin = 0.9 * np.minimum(qa - stroke_lower, stroke_upper - qa)
    reach = np.maximum(hi - x_home, x_home - lo)
    fixed_use = J[:, ~free] @ reach[~free] if (~free).any() else np.zeros(len(qa))
    free_use = J[:, free] @ reach[free]
    ratios = (margin - fixed_use) / np.maximum(free_use, 1e-300)
    if not np.all(margin - fixed_use > 0):
        raise RobotDescriptionError(
            "the workspace given for some coordinates already takes the actuators past their strokes"
        )
    first = float(min(1.0, ratios.min()))
    for scale in first * np.array([1.0, 0.7, 0.5, 0.35, 0.25]):
        box_lo = np.where(free, x_home + scale * (lo - x_home), lo)
        box_hi = np.where(free, x_home + scale * (hi - x_home), hi)
        if _box_reachable(mech, q_home, box_lo, box_hi, stroke_lower, stroke_upper, rng):
            sized = ", ".join(n for n, f in zip(names, free) if f)
            how = (
                f"sized from the strokes: the 10-90 % range of {sized} reached by forward kinematics of {len(reached)} "
                f"seeded actuator values, scaled by {scale:.3g} about home so that the actuators stay inside their "
                "strokes (first order, then checked by assembling poses of the box)"
            )
            return box_lo, box_hi, how
    raise RobotDescriptionError(
        "no workspace box around home assembles inside the strokes; give the workspace (--workspace COORD=MIN:MAX, "
        "<coordinate name=... min=... max=...>)"
    )


def _box_reachable(
    mech: Mechanism,
    q_home: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    s_lo: np.ndarray,
    s_hi: np.ndarray,
    rng: np.random.Generator,
    n: int = 60,
) -> bool:
    points = np.vstack([box_corners(lo, hi)[:64], sample_box(lo, hi, n, rng)])
    for x in points:
        sol = mech.solve(q_home, task=x, max_iter=30)
        if not sol.residual < ASSEMBLY_TOL:
            return False
        qa = mech.actuator_value(sol.q)
        if np.any(qa < s_lo) or np.any(qa > s_hi):
            return False
    return True
