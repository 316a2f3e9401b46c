"""Kinematics of a loaded robot: pose conventions, closed form, Pinocchio, CasADi FK, limits."""

from pkpmp.kinematics.casadi_fk import CasadiFK, FKResult, solve_fk
from pkpmp.kinematics.closed_form import ClosedFormKinematics
from pkpmp.kinematics.geometric import geometric_schema
from pkpmp.kinematics.limits import (
    LimitViolation,
    check_stroke,
    check_workspace,
    inverse_condition_number,
    stroke_violations,
    workspace_violations,
)
from pkpmp.kinematics.pinocchio_backend import Assembly, PinocchioKinematics
from pkpmp.kinematics.sampling import sample_workspace
from pkpmp.kinematics.schema import BodySchema

__all__ = [
    "Assembly",
    "BodySchema",
    "CasadiFK",
    "ClosedFormKinematics",
    "FKResult",
    "LimitViolation",
    "PinocchioKinematics",
    "check_stroke",
    "check_workspace",
    "geometric_schema",
    "inverse_condition_number",
    "sample_workspace",
    "solve_fk",
    "stroke_violations",
    "workspace_violations",
]
