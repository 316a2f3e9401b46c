"""Leg geometry read off the Pinocchio model (one source of truth for every backend).

Two leg families have a closed form:

- ``length``: revolute joints whose axes meet in one *pivot* point, then a prismatic
  actuator along a line through the pivot, ending at the tip (U-P-S / S-P-S legs).
  ``q_a = |P_anchor - B_pivot|``.
- ``rotary``: a revolute motor first, then revolute joints meeting in one *elbow* point
  (universal or spherical elbow), then a rigid forearm to the tip. ``q_a`` is the motor
  angle; the elbow lies on a circle about the motor axis and the forearm length is fixed.

Any other leg is still handled by the Pinocchio and CasADi backends, which need no
closed form. Geometry is extracted at the neutral configuration of the leg joints.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass
from typing import Literal

import numpy as np
import pinocchio as pin

from pkpmp.errors import KinematicsError, RobotDescriptionError
from pkpmp.mechanism.coordinates import TASK_COORDINATES, place_points
from pkpmp.mechanism.joints import axes_meet, joint_axis_local, joint_kind
from pkpmp.mechanism.legs import rotary_angle
from pkpmp.robot.description import Leg, Robot

__all__ = ["CAD_TOL", "LegGeometry", "detect_length_legs", "leg_geometry"]

_TOL = 1e-9
#: how far apart the axes of a "concurrent" set of joints may pass, and a slider's line from the pivots [m]:
#: CAD exports place joint origins anywhere along their axes (36 mm apart in one file), which the closed form
#: allows; the axes themselves must meet to float64 round-off, because the closed form's error is the miss:
#: a file whose axes meet within 0.3 um (rounded to six digits) gave q_a 7e-8 m from the exact Pinocchio
#: assembly, and takes the Pinocchio path
CAD_TOL = 1e-9


@dataclass(frozen=True)
class LegGeometry:
    """Closed-form parameters of one leg, base frame [m], platform frame for the anchor.

    Attributes:
        kind: ``"length"`` or ``"rotary"``.
        anchor: platform anchor in the platform frame ``(3,)``.
        pivot: base pivot (``length``) or motor centre (``rotary``) ``(3,)``.
        motor_axis: unit motor axis (``rotary``), positive rotation direction ``(3,)``.
        arm: vector motor centre -> elbow at motor joint zero, orthogonal to the axis (``rotary``).
        forearm: elbow -> tip distance [m] (``rotary``).
        elbow_joint_id: Pinocchio id of the first joint after the motor (``rotary``).
        branch: +1 or -1, the sign of the ``acos`` term that gives the working mode (``rotary``).
        length_base, length_sign: ``q_a = length_base + length_sign * |P - B|`` (``length``): ``0, +1`` when
            the actuator coordinate is the leg length; a CAD slider measures from its own zero and may
            point from the tip to the pivot (``-1``).
    """

    kind: Literal["length", "rotary"]
    anchor: np.ndarray
    pivot: np.ndarray
    motor_axis: np.ndarray | None = None
    arm: np.ndarray | None = None
    forearm: float = 0.0
    elbow_joint_id: int = 0
    branch: float = 1.0
    length_base: float = 0.0
    length_sign: float = 1.0


#: the closed-form geometry of each robot's legs, by closure name (a robot never changes once built)
_LEG_GEOMETRY: weakref.WeakKeyDictionary[Robot, dict[str, LegGeometry]] = weakref.WeakKeyDictionary()


def _is_revolute(model: pin.Model, jid: int) -> bool:
    return joint_kind(model, jid) in ("revolute", "continuous")


def leg_geometry(robot: Robot, leg: Leg) -> LegGeometry:
    """Closed-form geometry of ``leg``.

    Raises:
        KinematicsError: the leg belongs to neither closed-form family.
        RobotDescriptionError: the declared actuator offset contradicts the geometry.
    """
    cache = _LEG_GEOMETRY.setdefault(robot, {})
    if leg.closure.name in cache:
        return cache[leg.closure.name]
    model = robot.model
    data = model.createData()
    q0 = robot.neutral_configuration()
    pin.forwardKinematics(model, data, q0)
    pin.updateFramePlacements(model, data)
    act = robot.actuators[leg.actuator]
    act_id = model.getJointId(act.joint)
    ids = list(leg.joint_ids)
    k = ids.index(act_id)
    tip = data.oMf[leg.tip_frame_id].translation
    anchor = model.frames[leg.anchor_frame_id].placement.translation.copy()
    name = leg.closure.name

    def same_point(joint_ids: list[int]) -> np.ndarray | None:
        pts = [data.oMi[j].translation for j in joint_ids]
        return pts[0].copy() if all(np.linalg.norm(p - pts[0]) < _TOL for p in pts) else None

    if act.kind == "prismatic" and k == len(ids) - 1 and all(_is_revolute(model, j) for j in ids[:-1]):
        pivot = same_point(ids[:-1]) if k > 0 else data.oMi[act_id].translation.copy()
        axis = data.oMi[act_id].rotation @ joint_axis_local(model, act_id)
        if pivot is not None:
            d = tip - pivot
            along = float(d @ axis)
            if np.linalg.norm(d - along * axis) < _TOL and along > 0:
                if abs(along - act.offset) > 1e-9:
                    raise RobotDescriptionError(
                        f"leg {name!r}: actuator {act.joint!r} offset {act.offset} m does not match the "
                        f"geometry: the pivot-to-tip distance at zero extension is {along:.9f} m"
                    )
                geo = LegGeometry("length", anchor, pivot, length_base=act.zero)  # q_a = |P - B| + zero
                cache[name] = geo
                return geo
    if act.kind == "revolute" and k == 0 and len(ids) > 1 and all(_is_revolute(model, j) for j in ids[1:]):
        elbow = same_point(ids[1:])
        if elbow is not None:
            centre = data.oMi[act_id].translation.copy()
            axis = data.oMi[act_id].rotation @ joint_axis_local(model, act_id)
            arm = elbow - centre
            if abs(arm @ axis) < _TOL:
                forearm = float(np.linalg.norm(tip - elbow))
                geo = LegGeometry("rotary", anchor, centre, axis, arm, forearm, ids[1], 1.0)
                # Working mode: the acos branch nearest the URDF's zero configuration at home.
                home = robot.home_pose
                angles = [_rotary_angle(geo, home, s) for s in (1.0, -1.0)]
                branch = 1.0 if abs(angles[0]) <= abs(angles[1]) else -1.0
                geo = LegGeometry("rotary", anchor, centre, axis, arm, forearm, ids[1], branch)
                cache[name] = geo
                return geo
    raise KinematicsError(
        f"leg {name!r} has no closed form (neither a length leg: revolutes through one pivot then a "
        "prismatic along a line through it, nor a rotary leg: motor then an elbow of revolutes "
        "meeting in one point); use the Pinocchio or CasADi backends"
    )


def _rotary_angle(geo: LegGeometry, pose: np.ndarray, branch: float) -> float:
    assert geo.motor_axis is not None and geo.arm is not None  # a rotary leg's
    v = place_points(pose, geo.anchor[None])[0] - geo.pivot
    return float(rotary_angle(v, geo.arm, np.cross(geo.motor_axis, geo.arm), geo.forearm, branch))


def _pivot(model: pin.Model, data: pin.Data, joints: list[int]) -> tuple[np.ndarray, float]:
    """Where a group of joints pivots (world frame, at ``data``'s configuration) and how far it is from one
    point: the axes of revolutes meet there, a spherical joint's centre is there."""
    centres = [data.oMi[j].translation for j in joints if joint_kind(model, j) == "spherical"]
    lines = [(data.oMi[j].translation, data.oMi[j].rotation @ joint_axis_local(model, j))
             for j in joints if joint_kind(model, j) != "spherical"]  # fmt: skip
    if not centres:
        return axes_meet([p for p, _ in lines], [a for _, a in lines])
    c = centres[0]
    gaps = [float(np.linalg.norm(x - c)) for x in centres]
    gaps += [float(np.linalg.norm(np.cross(c - p, a))) for p, a in lines]
    return c, max(gaps)


def detect_length_legs(robot: Robot) -> tuple[LegGeometry, ...]:
    """Closed-form length legs of a mechanism without a virtual pose chain (a CAD export of a Stewart
    platform), one per actuator, with the geometric tolerance of :data:`CAD_TOL`.

    For each prismatic actuator, its leg is the path through the tree from the reference body to the
    output body through the actuator (the tree path itself, or a loop closed on the output body
    minus the output body's own support). Before the slider the joints must be revolutes whose axes
    meet in one point (the pivot ``B``), after it revolutes meeting in one point (the anchor ``P``, on
    the output body); the slider's line must pass through both. Then ``q_a = a + s |P - B|`` with ``s``
    the slider's direction relative to ``B -> P``. Measured at the assembled home configuration.

    Raises:
        KinematicsError: the task is not the output's full pose, or a leg is not of this family; the
            message names the leg and the condition that failed, with the distance measured.
    """
    if robot.pose_names != TASK_COORDINATES:
        raise KinematicsError(f"a closed form needs the output's full pose as the task, not {list(robot.pose_names)}")
    m = robot.model
    d = m.createData()
    pin.forwardKinematics(m, d, robot.home_q)
    pin.updateFramePlacements(m, d)
    out_fid, ref_fid = robot.frame_id(robot.task.frame), robot.frame_id(robot.task.reference)
    oMout, oMref = d.oMf[out_fid], d.oMf[ref_fid]
    out_support = set(m.supports[m.frames[out_fid].parentJoint])
    held = set(robot.held_joint_ids)
    # (joints from the base to the output body, how many of them are on the base side in tree order)
    tree = [j for j in m.supports[m.frames[out_fid].parentJoint] if j]
    paths = [(tree, len(tree))]
    for c in robot.closures:
        sa, sb = (list(m.supports[m.frames[robot.frame_id(f)].parentJoint]) for f in (c.frame_a, c.frame_b))
        loop = set(sa) ^ set(sb)
        base = [j for j in sa if j in loop and j not in out_support]
        tip = [j for j in sb if j in loop and j not in out_support]
        if not base:
            base, tip = tip, base
        paths.append((base + tip[::-1], len(base)))
    legs = []
    for a in robot.actuators:
        jid = m.getJointId(a.joint)
        if a.kind != "prismatic":
            raise KinematicsError(f"actuator {a.joint!r} is revolute: the CAD closed form knows length legs only")
        found = next(((p, n) for p, n in paths if jid in p), None)
        if found is None:
            raise KinematicsError(f"actuator {a.joint!r} is on no leg from the base to the output body")
        path, n_base = found
        k = path.index(jid)
        moving = [j for j in path if j not in held and m.joints[j].nv > 0]
        before, after = [j for j in moving if path.index(j) < k], [j for j in moving if path.index(j) > k]
        pivots = ("revolute", "continuous", "spherical")
        if not before or not after or any(joint_kind(m, j) not in pivots for j in before + after):
            raise KinematicsError(
                f"leg of {a.joint!r}: revolutes (or a spherical joint), then the slider, then revolutes are needed"
            )
        B, gap_b = _pivot(m, d, before)
        P, gap_p = _pivot(m, d, after)
        for where, gap in (("base-side", gap_b), ("output-side", gap_p)):
            if gap > CAD_TOL:
                raise KinematicsError(
                    f"leg of {a.joint!r}: the {where} joint axes miss each other by {gap * 1e6:.3g} um (a closed "
                    f"form needs them to meet within {CAD_TOL * 1e6:g} um: it would be off by about the miss)"
                )
        axis = d.oMi[jid].rotation @ joint_axis_local(m, jid)
        off_line = max(float(np.linalg.norm(np.cross(x - d.oMi[jid].translation, axis))) for x in (B, P))
        if off_line > CAD_TOL:
            raise KinematicsError(
                f"leg of {a.joint!r}: the slider's line passes {off_line * 1e6:.3g} um from the pivots (tolerance "
                f"{CAD_TOL * 1e6:g} um)"
            )
        # dL/ds = +-1: the slider moves its child side along its axis; the child side is the output's if
        # the slider is on the base side of the path (in tree order), the base's otherwise.
        L = float(np.linalg.norm(P - B))
        sign = float(np.sign(axis @ (P - B))) * (1.0 if k < n_base else -1.0)
        q_home = robot.home_q[m.joints[jid].idx_q] + a.offset + a.zero
        legs.append(LegGeometry("length", oMout.actInv(P), oMref.actInv(B), length_base=q_home - sign * L,
                                length_sign=sign))  # fmt: skip
    return tuple(legs)
