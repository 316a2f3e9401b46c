"""Physics: any robot pkpmp loads as a MuJoCo model (``pkpmp export mjcf``), and MuJoCo as a fourth solver.

Above :mod:`pkpmp.kinematics` (it reads the robot's limits); MuJoCo is imported only when a model is built
(``pip install "pkpmp[sim]"``).
"""

from pkpmp.sim.mjcf_export import EXPORT_DEFAULTS, ExportDefaults, MjcfExport, export_mjcf, mujoco_model, write_mjcf
from pkpmp.sim.solver import MujocoSolve, MujocoSolver

__all__ = [
    "EXPORT_DEFAULTS",
    "ExportDefaults",
    "MjcfExport",
    "MujocoSolve",
    "MujocoSolver",
    "export_mjcf",
    "mujoco_model",
    "write_mjcf",
]
