"""A geometry learned by the PINN (:class:`~pkpmp.learn.models.GeometryPINNSchema`) written as a calibrated
description: the same parameters ``pkpmp calibrate`` writes (:mod:`pkpmp.calibration.parameters`), so the
machine the PINN learned loads and runs everything (closed form, Pinocchio, CasADi FK, PMP, the bus).

Each leg's learned offsets map onto the description: the anchor's (output frame) onto its closure frame's
origin (turned into the frame's parent joint's axes), the pivot's (reference frame) onto the origin of the leg's
first joint (turned into that joint's parent's axes; the joints after it at the pivot move with it), the zero
onto the actuator's ``zero``. The residual network has no place in a description: a description written from a
model that kept one carries the geometry only (:func:`learned_parameters` says so).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from pkpmp.calibration.parameters import Parameter, calibrated_urdf
from pkpmp.errors import PkpmpError
from pkpmp.learn.models import GeometryPINNSchema

__all__ = ["learned_description", "learned_parameters"]

_AXES = ("x", "y", "z")


def learned_parameters(model: GeometryPINNSchema) -> tuple[list[Parameter], np.ndarray]:
    """The learned geometry as calibration parameters and their values [m].

    Raises:
        PkpmpError: a robot without legs in its description (a CAD export read by the closed form's leg
            detection: its legs are not description elements pkpmp can write).
    """
    robot = model.robot
    if not robot.legs:
        raise PkpmpError(f"{robot.name} has no legs in its description: its learned geometry cannot be written back")
    m = robot.model
    d = m.createData()
    pin.forwardKinematics(m, d, robot.home_q)
    pin.updateFramePlacements(m, d)
    oMout, oMref = d.oMf[robot.frame_id(robot.task.frame)], d.oMf[robot.frame_id(robot.task.reference)]
    dA = model.d_anchor.detach().cpu().numpy()
    dB = model.d_pivot.detach().cpu().numpy()
    dl = model.d_zero.detach().cpu().numpy()
    params: list[Parameter] = []
    values: list[float] = []
    for i, leg in enumerate(robot.legs):
        frame = m.frames[leg.anchor_frame_id]
        R_anchor = d.oMi[frame.parentJoint].rotation.T @ oMout.rotation  # output axes -> the frame's parent's
        first = leg.joint_ids[0]
        R_pivot = d.oMi[int(m.parents[first])].rotation.T @ oMref.rotation  # reference axes -> the joint's parent's
        for k, v in enumerate(R_anchor @ dA[i]):
            params.append(Parameter(f"{frame.name}.{_AXES[k]}", "frame", leg.anchor_frame_id, k, "m"))
            values.append(float(v))
        for k, v in enumerate(R_pivot @ dB[i]):
            params.append(Parameter(f"{m.names[first]}.{_AXES[k]}", "joint", first, k, "m"))
            values.append(float(v))
        actuator = robot.actuators[leg.actuator]
        params.append(Parameter(f"{actuator.joint}.zero", "offset", leg.actuator, 0, actuator.unit))
        values.append(float(dl[i]))
    return params, np.array(values)


def learned_description(model: GeometryPINNSchema, note: str = "") -> str:
    """The robot's description with the learned geometry written into it (module docstring)."""
    params, values = learned_parameters(model)
    kept = bool(any(float(p.detach().abs().max()) > 0 for p in model.net[-1].parameters()))
    header = "geometry learned by a PINN (pkpmp train --learn-geometry)" + (
        "; its residual network is not part of this description" if kept else ""
    )
    return calibrated_urdf(model.robot, params, values, note=f"{header}{'; ' + note if note else ''}")
