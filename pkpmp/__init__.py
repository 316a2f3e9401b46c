"""pkpmp: physics-informed Passive Motion Paradigm for parallel robots.

The public API, bottom layer first: robots (``load_robot``), kinematics (closed form, Pinocchio ground
truth, CasADi FK), learned body schemas, the PMP engine, the fake-hardware bus.

``import pkpmp`` imports only the errors and the version: every other public name is a PEP 562 lazy
attribute that imports its module on first use (``pkpmp.run_pmp`` loads torch, ``pkpmp.Streamer`` the bus
stack), so a command that needs none of them starts without them.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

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
from pkpmp.version import __version__

if TYPE_CHECKING:  # the names below, for type checkers and IDEs (at run time they are imported lazily)
    from pkpmp import paper
    from pkpmp.bus import FakeDrives, Fault, Streamer, run_pmp_on_bus, stream_result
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

#: public name -> the module that defines it (a module itself where the name is the module's last part)
_LAZY = {
    "BodySchema": "pkpmp.kinematics.schema",
    "ClosedFormKinematics": "pkpmp.kinematics",
    "FKResult": "pkpmp.kinematics",
    "FakeDrives": "pkpmp.bus",
    "Fault": "pkpmp.bus",
    "PMPConfig": "pkpmp.pmp",
    "PMPResult": "pkpmp.pmp",
    "PinocchioKinematics": "pkpmp.kinematics",
    "Robot": "pkpmp.robot",
    "Streamer": "pkpmp.bus",
    "UnstableGainError": "pkpmp.pmp",
    "build_model": "pkpmp.learn",
    "check_stroke": "pkpmp.kinematics",
    "check_workspace": "pkpmp.kinematics",
    "compute_metrics": "pkpmp.pmp",
    "designs": "pkpmp.robot.designs",
    "evaluate_schema": "pkpmp.learn",
    "fk_cross_check": "pkpmp.pmp",
    "inverse_condition_number": "pkpmp.kinematics",
    "load_measured": "pkpmp.learn",
    "load_robot": "pkpmp.robot",
    "load_schema": "pkpmp.learn",
    "paper": "pkpmp.paper",
    "run_pmp": "pkpmp.pmp",
    "run_pmp_on_bus": "pkpmp.bus",
    "sample_workspace": "pkpmp.kinematics",
    "save_schema": "pkpmp.learn",
    "solve_fk": "pkpmp.kinematics",
    "stream_result": "pkpmp.bus",
    "train_schema": "pkpmp.learn",
}

__all__ = [
    "BodySchema",
    "BudgetError",
    "ClosedFormKinematics",
    "ConfigError",
    "FKResult",
    "FakeDrives",
    "Fault",
    "InputFileError",
    "KinematicsError",
    "LimitError",
    "OutputError",
    "PMPConfig",
    "PMPResult",
    "PinocchioKinematics",
    "PkpmpError",
    "PkpmpWarning",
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


def __getattr__(name: str) -> Any:
    """Import a public name's module on first use (PEP 562) and keep the name in the package namespace."""
    module_name = _LAZY.get(name)
    if module_name is None:
        raise AttributeError(f"module 'pkpmp' has no attribute {name!r}")
    module = importlib.import_module(module_name)
    value = module if module_name.rpartition(".")[2] == name else getattr(module, name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
