"""A robot's own geometry as a body schema: the closed form where it applies, else Pinocchio."""

from __future__ import annotations

from pkpmp.errors import KinematicsError
from pkpmp.kinematics.closed_form import ClosedFormKinematics
from pkpmp.kinematics.pinocchio_backend import PinocchioKinematics
from pkpmp.kinematics.schema import BodySchema
from pkpmp.robot.description import Robot

__all__ = ["geometric_schema"]


def geometric_schema(robot: Robot) -> BodySchema:
    """The robot's own geometry as a body schema: the closed form where it applies (a detected fast
    path: platform legs of a known family), else the Pinocchio path, which handles any mechanism.

    A new instance each call: the Pinocchio member keeps warm starts and is not thread-safe.
    """
    try:
        return ClosedFormKinematics(robot)
    except KinematicsError:
        return PinocchioKinematics(robot)
