"""pkpmp: physics-informed Passive Motion Paradigm for parallel robots.

The public API, bottom layer first: robots (``load_robot``), kinematics (closed form,
Pinocchio ground truth, CasADi FK), learned body schemas, the PMP engine, the fake-hardware bus.
"""

from pkpmp import paper
from pkpmp.bus import FakeDrives, Fault, Streamer, run_pmp_on_bus, stream_result
from pkpmp.errors import (
    BudgetError,
    ConfigError,
    InputFileError,
    KinematicsError,
    LimitError,
    OutputError,
    PkpmpError,
    PkpmpWarning,
    RobotDescriptionError,
)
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
from pkpmp.kinematics.schema import BodySchema
from pkpmp.learn import build_model, evaluate_schema, load_measured, load_schema, save_schema, train_schema
from pkpmp.pmp import PMPConfig, PMPResult, UnstableGainError, compute_metrics, fk_cross_check, run_pmp
from pkpmp.robot import Robot, designs, load_robot

__version__ = "0.1.0"

__all__ = [
    "BodySchema",
    "BudgetError",
    "ConfigError",
    "InputFileError",
    "OutputError",
    "PkpmpWarning",
    "ClosedFormKinematics",
    "FKResult",
    "FakeDrives",
    "Fault",
    "KinematicsError",
    "LimitError",
    "PMPConfig",
    "PMPResult",
    "PinocchioKinematics",
    "PkpmpError",
    "Robot",
    "RobotDescriptionError",
    "Streamer",
    "UnstableGainError",
    "__version__",
    "build_model",
    "check_stroke",
    "check_workspace",
    "compute_metrics",
    "designs",
    "evaluate_schema",
    "fk_cross_check",
    "inverse_condition_number",
    "load_measured",
    "load_robot",
    "load_schema",
    "paper",
    "run_pmp",
    "run_pmp_on_bus",
    "sample_workspace",
    "save_schema",
    "solve_fk",
    "stream_result",
    "train_schema",
]
