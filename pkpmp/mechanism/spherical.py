"""Spherical joints: three concurrent revolutes merged into one Pinocchio ``JointModelSpherical``.

URDF has no spherical joint; descriptions write one as three revolutes in a chain joined by massless
links, their axes meeting in one point (CAD exports place each origin anywhere along its axis). The
``pkpmp`` block names such a triple (``<spherical joints="a b c"/>``) and the loader rebuilds the
Pinocchio model with one spherical joint at the point where the axes meet, oriented like the last
revolute's frame at zero: ``nq = 4`` (a quaternion), ``nv = 3``, no gimbal singularity, and the same
kinematics (any composition of rotations about three axes through a point is a rotation about it).

Frames on the two intermediate links have no meaning afterwards and are dropped; a closure or task
frame on one of them is refused.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pinocchio as pin

from pkpmp.errors import RobotDescriptionError
from pkpmp.mechanism.joints import axes_meet, joint_axis_local, joint_kind

__all__ = ["SPHERICAL_TOL", "merge_sphericals", "merged_start", "spherical_candidates"]

#: how far apart the three axes of a spherical joint may pass [m] (CAD tolerance)
SPHERICAL_TOL = 1e-6


def _is_chain(model: pin.Model, js: list[int]) -> bool:
    """Whether joints ``a, b, c`` form a chain, ``b`` the only child of ``a`` and ``c`` the only child of ``b``."""
    a, b, c = js
    children = {j: [k for k in range(1, model.njoints) if model.parents[k] == j] for j in (a, b)}
    return model.parents[b] == a and model.parents[c] == b and children[a] == [b] and children[b] == [c]


def _meeting_point(model: pin.Model, js: list[int]) -> tuple[np.ndarray, float, float, pin.SE3]:
    """Where three revolute axes come closest to meeting, at zero joint values, in the parent of the first.

    Returns:
        The least-squares point nearest to the three axes, its largest distance to one of them [m], the
        determinant of the three unit axes (0 when coplanar, 1 when orthogonal), and the third joint's frame.
    """
    for j in js:
        if joint_kind(model, j) not in ("revolute", "continuous"):
            raise RobotDescriptionError(f"spherical: joint {model.names[j]!r} is {model.joints[j].shortname()}, "
                                        "not a revolute")  # fmt: skip
    A1, A2, A3 = (model.jointPlacements[j] for j in js)
    frames = (A1, A1 * A2, A1 * A2 * A3)
    axes = [F.rotation @ joint_axis_local(model, j) for F, j in zip(frames, js)]
    centre, gap = axes_meet([F.translation for F in frames], axes)
    return centre, gap, abs(float(np.linalg.det(np.array(axes)))), frames[2]


def spherical_candidates(model: pin.Model) -> list[tuple[str, str, str]]:
    """Chains of three revolutes whose axes meet in a point: what a ``<spherical>`` element could name."""
    found = []
    for a in range(1, model.njoints):
        kids = [k for k in range(1, model.njoints) if model.parents[k] == a]
        if len(kids) != 1:
            continue
        grandkids = [k for k in range(1, model.njoints) if model.parents[k] == kids[0]]
        if len(grandkids) != 1:
            continue
        js = [a, kids[0], grandkids[0]]
        try:
            centre, gap, independence, _ = _meeting_point(model, js)
        except RobotDescriptionError:  # not three revolutes
            continue
        if gap <= SPHERICAL_TOL and independence >= 0.1:
            found.append(tuple(model.names[j] for j in js))
    return found


def merge_sphericals(model: pin.Model, groups: list[tuple[str, str, str]]) -> tuple[pin.Model, list[str]]:
    """A copy of ``model`` with each group of three revolutes merged into one spherical joint.

    Args:
        model: the Pinocchio model built from the URDF.
        groups: joint names ``(a, b, c)``: ``b`` the only child joint of ``a``'s link, ``c`` of ``b``'s.

    Returns:
        The new model, and the names of the frames dropped (on the intermediate links).

    Raises:
        RobotDescriptionError: a name is not a joint; the three are not a chain of revolutes; their axes
            do not meet within :data:`SPHERICAL_TOL` or are not independent (the message says by how much).
    """
    ids = {}
    for group in groups:
        if len(group) != 3 or len(set(group)) != 3:
            raise RobotDescriptionError(f"spherical joints={' '.join(group)!r}: name three different revolute joints")
        js = []
        for n in group:
            if not model.existJointName(n):
                raise RobotDescriptionError(f"spherical: unknown joint {n!r}")
            js.append(model.getJointId(n))
        a, b, c = js
        if not _is_chain(model, js):
            raise RobotDescriptionError(
                f"spherical {group}: the three joints must form a chain, each the only child of the previous"
            )
        centre, gap, independence, F3 = _meeting_point(model, js)
        if gap > SPHERICAL_TOL:
            raise RobotDescriptionError(
                f"spherical {group}: the axes miss each other by {gap * 1e6:.3g} um (they must meet within "
                f"{SPHERICAL_TOL * 1e6:g} um)"
            )
        if independence < 0.1:
            raise RobotDescriptionError(f"spherical {group}: the three axes are not independent (nearly coplanar)")
        ids[a] = (b, c, pin.SE3(F3.rotation, centre), pin.SE3(np.eye(3), F3.rotation.T @ (F3.translation - centre)))
    return _rebuild(model, ids)


def merged_start(model: pin.Model, groups: list[tuple[str, str, str]], start: dict[str, Any]) -> dict[str, Any]:
    """Start values of ``model`` (before :func:`merge_sphericals`) for the merged model: a group's three revolute
    values become the spherical joint's (named after the third) roll, pitch, yaw [rad], the rotation the three make
    (``R_s = F3^T A1 R1 A2 R2 A3 R3``, ``F3`` the merged joint's frame: the third revolute's at zero); a group none
    of whose joints has a start value is left out (neutral), one whose third has roll, pitch, yaw already (an MJCF
    ball joint) is kept."""
    out = dict(start)
    for a, b, c in groups:
        if not any(n in start for n in (a, b, c)) or (
            isinstance(start.get(c), tuple) and a not in start and b not in start
        ):
            continue  # neutral, or already the ball's (a reader that wrote a ball joint as the triple)
        M = pin.SE3.Identity()
        F3 = pin.SE3.Identity()
        for n in (a, b, c):
            j = model.getJointId(n)
            value = out.pop(n, 0.0)
            if isinstance(value, tuple):
                raise RobotDescriptionError(f"start value of revolute {n!r}: one angle, got {value}")
            A = model.jointPlacements[j]
            M = M * A * pin.SE3(pin.exp3(joint_axis_local(model, j) * float(value)), np.zeros(3))
            F3 = F3 * A
        rpy = pin.rpy.matrixToRpy(F3.rotation.T @ M.rotation)
        out[c] = (float(rpy[0]), float(rpy[1]), float(rpy[2]))
    return out


def _rebuild(model: pin.Model, merges: dict) -> tuple[pin.Model, list[str]]:
    new = pin.Model()
    new.name = model.name
    skipped = {j for b, c, _, _ in merges.values() for j in (b, c)}  # taken over by the spherical joint
    joint_map = {0: 0}
    offset = {0: pin.SE3.Identity()}  # old joint -> placement of its old frame in the new joint's frame
    for j in range(1, model.njoints):
        if j in skipped:
            continue
        parent = model.parents[j]
        if j in merges:
            b, c, placement, child_offset = merges[j]
            M = offset[parent] * placement
            new_id = new.addJoint(joint_map[parent], pin.JointModelSpherical(), M, model.names[c])
            joint_map[j] = joint_map[c] = new_id
            offset[c] = child_offset
            continue
        M = offset[parent] * model.jointPlacements[j]
        lo, hi = model.lowerPositionLimit, model.upperPositionLimit
        jm = model.joints[j]
        new_id = new.addJoint(
            joint_map[parent],
            jm,
            M,
            model.names[j],
            model.effortLimit[jm.idx_v : jm.idx_v + jm.nv],
            model.velocityLimit[jm.idx_v : jm.idx_v + jm.nv],
            lo[jm.idx_q : jm.idx_q + jm.nq],
            hi[jm.idx_q : jm.idx_q + jm.nq],
        )
        joint_map[j] = new_id
        offset[j] = pin.SE3.Identity()
    dropped = []
    intermediate = {j for a, (b, c, _, _) in merges.items() for j in (a, b)}
    frame_map = {0: 0}
    for fid in range(1, len(model.frames)):
        f = model.frames[fid]
        if f.parentJoint in intermediate:
            dropped.append(f.name)
            continue
        parent_frame = frame_map.get(f.parentFrame, 0)
        placement = offset[f.parentJoint] * f.placement
        frame_map[fid] = new.addFrame(pin.Frame(f.name, joint_map[f.parentJoint], parent_frame, placement, f.type))
    return new, dropped
