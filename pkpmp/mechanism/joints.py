"""What a Pinocchio joint is, where joint axes meet, and which frame a name means: one implementation for the
loader, the closed-form detection, spherical merging and CasADi FK.

Facts of Pinocchio 4.1 relied on (``JointModel.shortname()``): URDF ``revolute`` joints load as
``JointModelR{X,Y,Z}`` or ``JointModelRevoluteUnaligned`` (``nq = nv = 1``); ``continuous`` ones as
``JointModelRUB{X,Y,Z}`` or ``JointModelRevoluteUnboundedUnaligned`` with ``q = (cos, sin)`` (``nq = 2``,
``nv = 1``); ``prismatic`` as ``JointModelP{X,Y,Z}`` or ``JointModelPrismaticUnaligned``; with
``mimic=True`` a mimicking joint is ``JointModelMimic`` (``nv = 0``).
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import pinocchio as pin

from pkpmp.errors import RobotDescriptionError

__all__ = [
    "ONE_DOF",
    "JointKind",
    "axes_meet",
    "body_name",
    "frame_id",
    "joint_axis_local",
    "joint_kind",
    "joint_values",
    "set_joint_value",
]

#: what a joint is to pkpmp (:func:`joint_kind`)
JointKind = Literal["revolute", "continuous", "prismatic", "spherical", "mimic", "other"]

_AXIS = {"X": (1.0, 0.0, 0.0), "Y": (0.0, 1.0, 0.0), "Z": (0.0, 0.0, 1.0)}
_KINDS: dict[str, JointKind] = {
    "JointModelR": "revolute",
    "JointModelRevoluteUnaligned": "revolute",
    "JointModelRUB": "continuous",
    "JointModelRevoluteUnboundedUnaligned": "continuous",
    "JointModelP": "prismatic",
    "JointModelPrismaticUnaligned": "prismatic",
    "JointModelSpherical": "spherical",
    "JointModelMimic": "mimic",
}


#: the joint kinds with one scalar value (an angle or a length)
ONE_DOF = ("revolute", "continuous", "prismatic")


def _stem(short: str) -> str:
    """``JointModelRX -> JointModelR``, ``JointModelRUBZ -> JointModelRUB``; other names unchanged."""
    return short[:-1] if short[-1] in _AXIS and short[:-1] in _KINDS else short


def joint_kind(model: pin.Model, jid: int) -> JointKind:
    """The kind of joint ``jid``: ``"other"`` for anything pkpmp does not build on (free flyer, planar...)."""
    return _KINDS.get(_stem(model.joints[jid].shortname()), "other")


def joint_axis_local(model: pin.Model, jid: int) -> np.ndarray:
    """Unit axis of a 1-DoF revolute, continuous or prismatic joint, in its own frame.

    Raises:
        RobotDescriptionError: the joint is not one of those (the message names its type).
    """
    jm = model.joints[jid]
    short = jm.shortname()
    kind = joint_kind(model, jid)
    if kind not in ONE_DOF:
        raise RobotDescriptionError(f"joint {model.names[jid]!r} ({short}) is not a 1-DoF revolute or prismatic joint")
    if short[-1] in _AXIS and _stem(short) != short:
        return np.array(_AXIS[short[-1]])
    # an unaligned axis: the joint's motion subspace at the neutral configuration (its linear part for a
    # slider, its angular part for a revolute); JointModelRevoluteUnboundedUnaligned has no ``axis`` attribute
    data = jm.createData()
    jm.calc(data, pin.neutral(model))
    S = np.asarray(data.S, dtype=float).reshape(6)
    return S[:3] if kind == "prismatic" else S[3:]


def axes_meet(points: list[np.ndarray], axes: list[np.ndarray]) -> tuple[np.ndarray, float]:
    """The point nearest to every line ``p + s a`` (least squares, unit ``a``) and its largest distance to
    one of them [same unit as ``p``]."""
    projectors = [np.eye(3) - np.outer(a, a) for a in axes]  # onto the plane normal to each axis
    c = np.linalg.lstsq(sum(projectors), sum(P @ p for P, p in zip(projectors, points)), rcond=None)[0]
    return c, max(float(np.linalg.norm(P @ (c - p))) for P, p in zip(projectors, points))


def joint_values(model: pin.Model, q: np.ndarray) -> dict[str, float | tuple[float, float, float]]:
    """Every moving joint's value in configuration ``q``, by name: a 1-DoF joint's [m or rad] (a continuous
    joint's angle), a spherical joint's roll, pitch, yaw [rad]; mimic joints (no value of their own) left out."""
    out: dict[str, float | tuple[float, float, float]] = {}
    for j in range(1, model.njoints):
        kind, iq = joint_kind(model, j), model.joints[j].idx_q
        if kind == "spherical":
            rpy = pin.rpy.matrixToRpy(pin.Quaternion(q[iq : iq + 4]).normalized().matrix())
            out[model.names[j]] = (float(rpy[0]), float(rpy[1]), float(rpy[2]))
        elif kind == "continuous":
            out[model.names[j]] = float(np.arctan2(q[iq + 1], q[iq]))
        elif kind in ONE_DOF:
            out[model.names[j]] = float(q[iq])
    return out


def set_joint_value(model: pin.Model, q: np.ndarray, jid: int, value: float) -> None:
    """Write a 1-DoF joint's value into configuration ``q`` (in place): ``(cos, sin)`` for a continuous joint."""
    iq = model.joints[jid].idx_q
    if joint_kind(model, jid) == "continuous":
        q[iq : iq + 2] = np.cos(value), np.sin(value)
    else:
        q[iq] = value


_FRAME_PREFERENCE = (pin.FrameType.BODY, pin.FrameType.JOINT, pin.FrameType.FIXED_JOINT, pin.FrameType.OP_FRAME)


def frame_id(model: pin.Model, name: str) -> int:
    """Id of the frame called ``name``: a link first, then a joint, then a fixed frame; -1 if none."""
    for kind in _FRAME_PREFERENCE:
        if model.existFrame(name, kind):
            return model.getFrameId(name, kind)
    return -1


def body_name(model: pin.Model, jid: int) -> str:
    """The name of the body joint ``jid`` carries: its URDF link (the first BODY frame on it), else the joint's
    name; ``0``: the root link (``"base"`` when it has none)."""
    if jid == 0:
        return next((f.name for f in model.frames if f.parentJoint == 0 and f.type == pin.FrameType.BODY), "base")
    return next(
        (f.name for f in model.frames if f.parentJoint == jid and f.type == pin.FrameType.BODY), model.names[jid]
    )
