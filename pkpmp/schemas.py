"""A body schema named the way users name one: ``analytic``, a learned checkpoint, or a residual model.

``pkpmp move --schema``, ``pkpmp export c --schema``, ``pkpmp reproduce --ann/--pinn`` and the study tasks
(:mod:`pkpmp.sweep.tasks`) all read a schema through :func:`load_body_schema`.
"""

from __future__ import annotations

from pathlib import Path

from pkpmp.kinematics.schema import BodySchema
from pkpmp.robot.description import Robot

__all__ = ["load_body_schema"]


def load_body_schema(robot: Robot, spec: str | Path | None) -> BodySchema:
    """``"analytic"`` (or ``None``): the robot's own geometry; a ``.npz`` file: a residual model of ``pkpmp calibrate
    --residual-net``; any other path: a learned schema's checkpoint (``pkpmp train``).

    Raises:
        InputFileError: a file that is missing, damaged, or made for another robot.
    """
    from pkpmp.kinematics.geometric import geometric_schema

    if spec is None or str(spec) == "analytic":
        return geometric_schema(robot)
    if str(spec).lower().endswith(".npz"):
        from pkpmp.calibration.residual import load_residual

        return load_residual(spec, robot)
    from pkpmp.learn import load_schema

    return load_schema(spec, robot)
