"""A loaded robot's geometry as parameters: what calibration can change, and a robot rebuilt from values.

Parameters (SI units, each a small change from the nominal description, in this order of preference):

1. **encoder zeros**: ``q_a = joint value + offset + zero`` [m or rad], written as the ``<actuator zero>``
   attribute (``offset`` stays the geometry's);
2. **closure frames**: where each loop closes on its two bodies -- the frame's origin moved by
   ``(x, y, z)`` in its parent joint's frame [m] (and, for 6-D closures, turned by a rotation vector [rad]);
   on a Stewart platform: the platform joint centres (and the leg tips); a frame that is a link on a fixed
   joint (a joint's own frame moves with that joint's origin);
3. **joint origins**: each joint on a loop path moved by ``(x, y, z)`` in its parent's frame [m]; on a
   Stewart platform the first joint of a leg is its base joint centre;
4. **joint orientations**: each such joint's frame turned by a rotation vector ``(rx, ry, rz)`` in its own
   frame [rad]: the tilt of its axis (and, for a prismatic joint, of its line).

The virtual joints of a pose chain are the task, not geometry, and merged ball joints are kept out of 3 and 4.
Joints are ideal: a revolute at the origin of its parent revolute (the second axis of a universal joint, the
second and third of a spherical one written as revolutes) has no parameters of its own -- its axes meet its
parent's by design; the joint is placed by its first revolute.
Which of these a pose set can identify is decided numerically (:mod:`pkpmp.calibration.identify`): the
preference order makes the chosen set the classic one where it exists (42 parameters on a 6-6 Stewart
platform: 6 encoder zeros, 18 platform and 18 base joint centres).

:func:`calibrated_urdf` writes a robot with changed values as a description pkpmp loads like any other.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from pkpmp.errors import KinematicsError
from pkpmp.mechanism.joints import ONE_DOF, joint_kind
from pkpmp.robot.description import Robot
from pkpmp.robot.xmltree import joint_link, xml_comment

__all__ = ["Parameter", "apply_parameters", "calibrated_urdf", "candidate_parameters"]

_AXES = ("x", "y", "z", "rx", "ry", "rz")


@dataclass(frozen=True)
class Parameter:
    """One geometric parameter: ``kind`` is ``"offset"`` (``index`` an actuator), ``"frame"`` (a frame id)
    or ``"joint"`` (a joint id); ``component`` 0..5 = x y z rx ry rz (0 for an offset)."""

    name: str
    kind: str
    index: int
    component: int
    unit: str

    @property
    def family(self) -> str:
        """``encoder zero``, ``closure frame``, ``joint origin`` or ``joint orientation``."""
        if self.kind == "offset":
            return "encoder zero"
        if self.kind == "frame":
            return "closure frame"
        return "joint origin" if self.component < 3 else "joint orientation"


def _ideal_follower(model: pin.Model, j: int) -> bool:
    """Whether revolute ``j`` sits at the origin of its parent revolute: the second (third) axis of a universal
    (spherical) joint written as revolutes, whose axes meet in a point by design."""
    p = model.parents[j]
    rotary = ("revolute", "continuous")
    return (p > 0 and joint_kind(model, j) in rotary and joint_kind(model, p) in rotary
            and float(np.linalg.norm(model.jointPlacements[j].translation)) < 1e-9)  # fmt: skip


def _loop_joints(robot: Robot) -> list[int]:
    """The joints whose placement is geometry: on a loop path, 1-DoF, not virtual, not an ideal follower."""
    from pkpmp.mechanism.analysis import loop_joints

    m = robot.model
    pairs = [(robot.frame_id(c.frame_a), robot.frame_id(c.frame_b)) for c in robot.closures]
    virtual = set(robot.pose_joint_ids)
    return sorted(j for j in loop_joints(m, pairs)
                  if j not in virtual and joint_kind(m, j) in ONE_DOF and not _ideal_follower(m, j))  # fmt: skip


def candidate_parameters(robot: Robot) -> list[Parameter]:
    """Every parameter calibration may change, in the module's order of preference."""
    m = robot.model
    out = [Parameter(f"{a.joint}.zero", "offset", i, 0, a.unit) for i, a in enumerate(robot.actuators)]
    root = ET.fromstring(robot.urdf_xml)
    fixed_links = {joint_link(j, "child") for j in root.findall("joint") if j.get("type") == "fixed"}
    for c in robot.closures:
        for name in (c.frame_a, c.frame_b):
            fid = robot.frame_id(name)
            if m.frames[fid].type != pin.FrameType.BODY or name not in fixed_links:
                continue  # a joint's own frame (Gepetto closures): its joint's origin carries it
            comps = range(6) if c.kind == "6d" else range(3)
            out += [Parameter(f"{name}.{_AXES[k]}", "frame", fid, k, "m" if k < 3 else "rad") for k in comps]
    joints = _loop_joints(robot)
    out += [Parameter(f"{m.names[j]}.{_AXES[k]}", "joint", j, k, "m") for j in joints for k in range(3)]
    out += [Parameter(f"{m.names[j]}.{_AXES[k]}", "joint", j, k, "rad") for j in joints for k in range(3, 6)]
    return out


def _moved(M: pin.SE3, d: np.ndarray) -> pin.SE3:
    """``M`` with its origin moved by ``d[:3]`` (in the parent's frame) and turned by ``d[3:]`` (own frame)."""
    return pin.SE3(M.rotation @ pin.exp3(d[3:]), M.translation + d[:3])


def apply_parameters(robot: Robot, params: list[Parameter], values: np.ndarray) -> tuple[pin.Model, np.ndarray]:
    """A copy of the robot's Pinocchio model with the geometric ``values`` applied, and the actuator offsets."""
    model = pin.Model(robot.model)
    offsets = robot.actuator_offsets.copy()
    joint_d: dict[int, np.ndarray] = {}
    frame_d: dict[int, np.ndarray] = {}
    for p, v in zip(params, np.asarray(values, dtype=float)):
        if p.kind == "offset":
            offsets[p.index] += v
        else:
            d = (joint_d if p.kind == "joint" else frame_d).setdefault(p.index, np.zeros(6))
            d[p.component] += v
    for j, d in joint_d.items():
        model.jointPlacements[j] = _moved(robot.model.jointPlacements[j], d)
    for fid, d in frame_d.items():
        f = model.frames[fid]
        f.placement = _moved(robot.model.frames[fid].placement, d)
        model.frames[fid] = f
    return model, offsets


def _origin(el: ET.Element) -> pin.SE3:
    o = el.find("origin")
    xyz = [float(v) for v in (o.get("xyz", "0 0 0") if o is not None else "0 0 0").split()]
    rpy = [float(v) for v in (o.get("rpy", "0 0 0") if o is not None else "0 0 0").split()]
    return pin.SE3(pin.rpy.rpyToMatrix(*rpy), np.array(xyz))


def _set_origin(el: ET.Element, M: pin.SE3) -> None:
    o = el.find("origin")
    if o is None:
        o = ET.Element("origin")
        el.insert(0, o)
    o.set("xyz", " ".join(repr(float(v)) for v in M.translation))
    o.set("rpy", " ".join(repr(float(v)) for v in pin.rpy.matrixToRpy(M.rotation)))


def calibrated_urdf(robot: Robot, params: list[Parameter], values: np.ndarray, note: str = "") -> str:
    """The robot's description with the geometric ``values`` written into it: joint and closure-frame origins
    in the URDF, encoder zeros as ``<actuator zero>`` (strokes written as they are, in q_a units).

    A joint's Pinocchio placement is its URDF origin after the fixed joints above it (``F O``); the new origin
    is ``F^-1 M'``. A closure frame's placement is its fixed joint's origin after the fixed joints above it.
    """
    model, offsets = apply_parameters(robot, params, values)
    root = ET.fromstring(robot.urdf_xml)
    by_child = {joint_link(j, "child"): j for j in root.findall("joint")}
    by_name = {j.get("name"): j for j in root.findall("joint")}
    changed_joints = {p.index for p in params if p.kind == "joint"}
    for j in changed_joints:
        el = by_name[robot.model.names[j]]
        O0 = _origin(el)
        F = robot.model.jointPlacements[j] * O0.inverse()
        _set_origin(el, F.inverse() * model.jointPlacements[j])
    for fid in {p.index for p in params if p.kind == "frame"}:
        name = robot.model.frames[fid].name
        frame_el = by_child.get(name) or by_name.get(name)
        if frame_el is None:
            raise KinematicsError(f"frame {name!r} has no joint in the URDF text to write its placement to")
        el = frame_el
        O0 = _origin(el)
        G = robot.model.frames[fid].placement * O0.inverse()
        _set_origin(el, G.inverse() * model.frames[fid].placement)
    block = root.find("pkpmp")
    if block is None:
        raise KinematicsError(f"{robot.name}: its URDF text has no <pkpmp> block to write the calibration to")
    for el, a, off in zip(block.findall("actuator"), robot.actuators, offsets):
        el.set("zero", repr(float(off - a.offset)))  # the encoder zero; the geometry's offset is unchanged
        el.set("min", repr(float(a.lower)))
        el.set("max", repr(float(a.upper)))
    text = ET.tostring(root, encoding="unicode")
    return (f"<!-- {xml_comment(note)} -->\n" if note else "") + text + "\n"
