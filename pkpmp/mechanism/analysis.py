"""First-order analysis and continuation of an assembled mechanism: the motions its closures allow, which
actuators and joints move, the loops' joints, the worst-closed closure, and moving the actuators or the
task along a straight line while staying on one assembly branch.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Literal

import numpy as np
import pinocchio as pin

from pkpmp.mechanism.linalg import independent_rows, null_space
from pkpmp.mechanism.mechanism import Mechanism, Solution

__all__ = [
    "ASSEMBLY_TOL",
    "closure_gaps",
    "closure_null_space",
    "continuation",
    "independent_actuators",
    "loop_joints",
    "moving_joints",
]

#: largest closure residual of an assembled configuration [m, rad]
ASSEMBLY_TOL = 1e-9


def closure_gaps(mech: Mechanism, q: np.ndarray) -> np.ndarray:
    """``(n_closures,)`` largest residual of each closure at ``q`` [m or rad]."""
    mech.update(q)
    r, _ = mech.closure_residual(jacobian=False)
    ends = np.cumsum([0] + [c.rows for c in mech.closures])
    return np.array([float(np.max(np.abs(r[a:b]))) for a, b in zip(ends[:-1], ends[1:])])


def closure_null_space(mech: Mechanism, q: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """``(n_free, k)`` orthonormal basis of the joint motions the closures allow at an assembled ``q``
    (singular values of the closure Jacobian below ``tol`` times the largest count as zero)."""
    Jc, _ = mech.jacobians(q)
    return null_space(Jc, tol, len(mech.free_v))


def independent_actuators(mech: Mechanism, q: np.ndarray) -> list[int]:
    """Indices of a largest set of actuators that can be set independently at an assembled ``q`` (all of
    them unless the actuation is redundant)."""
    N = closure_null_space(mech, q)
    cols = [int(np.flatnonzero(mech.free_v == v)[0]) for v in mech.act_v]
    return independent_rows(N[cols], 1e-7)


def moving_joints(mech: Mechanism, q: np.ndarray) -> set[int]:
    """Joints whose subtree moves when the actuators move (at an assembled ``q``)."""
    N = closure_null_space(mech, q)
    v = np.zeros(mech.model.nv)
    v[mech.free_v] = np.abs(N).sum(axis=1)
    m = mech.model
    active = {
        j
        for j in range(1, m.njoints)
        if m.joints[j].nv and v[m.joints[j].idx_v : m.joints[j].idx_v + m.joints[j].nv].max() > 1e-9
    }
    return {j for j in range(1, m.njoints) if active.intersection(m.supports[j])}


def loop_joints(model: pin.Model, frame_pairs: Iterable[tuple[int, int]]) -> set[int]:
    """Joints on the tree path between the two frames (ids) of each pair: the joints of the loops."""
    out: set[int] = set()
    for fa, fb in frame_pairs:
        ja, jb = model.frames[fa].parentJoint, model.frames[fb].parentJoint
        out |= set(model.supports[ja]) ^ set(model.supports[jb])
    out.discard(0)
    return out


def continuation(
    mech: Mechanism,
    q: np.ndarray,
    start: np.ndarray,
    goal: np.ndarray,
    key: Literal["actuators", "task"],
    substeps: int = 10,
) -> tuple[np.ndarray, Solution | None]:
    """Move the actuators (``key="actuators"``, NaN entries free) or the task (``"task"``) from ``start`` to
    ``goal`` along the straight line, from the assembled ``q`` at ``start``: sub-steps of ``1/substeps``, halved
    where Newton does not converge (a tight passage of the mechanism) down to 1/64 of one, grown back after
    each success.

    Returns ``(q, None)`` at ``goal``, or ``(q, failed_solution)`` where it got stuck."""
    done, h = 0.0, 1.0 / substeps
    while done < 1.0:
        t = min(1.0, done + h)
        target = start + (goal - start) * t
        sol = mech.solve(q, task=target, max_iter=50) if key == "task" else mech.solve(q, actuators=target, max_iter=50)
        if sol.residual < ASSEMBLY_TOL:
            q, done, h = sol.q, t, min(1.0 / substeps, 2 * h)
        elif h > 1.0 / (64 * substeps):
            h /= 2
        else:
            return q, sol
    return q, None
