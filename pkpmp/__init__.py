"""pkpmp: physics-informed Passive Motion Paradigm for parallel robots.

The public API, bottom layer first: load a robot, compute its kinematics with the
closed form, Pinocchio (ground truth) or CasADi (forward kinematics).
"""

from pkpmp.errors import KinematicsError, LimitError, PkpmpError, RobotDescriptionError
from pkpmp.kinematics import (
    ClosedFormKinematics,
    FKResult,
    PinocchioKinematics,
    check_stroke,
    check_workspace,
    inverse_condition_number,
    sample_workspace,
    solve_fk,
)
from pkpmp.robot import Robot, designs, load_robot

__version__ = "0.1.0"

__all__ = [
    "ClosedFormKinematics", "FKResult", "KinematicsError", "LimitError", "PinocchioKinematics",
    "PkpmpError", "Robot", "RobotDescriptionError", "__version__", "check_stroke",
    "check_workspace", "designs", "inverse_condition_number", "load_robot", "sample_workspace",
    "solve_fk",
]
