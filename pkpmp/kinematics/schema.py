"""The body-schema protocol: anything that maps poses to actuator coordinates and ``J_inv``.

The PMP engine takes any object with these methods; the analytic schema is
:class:`~pkpmp.kinematics.closed_form.ClosedFormKinematics` itself.

Optionally a schema also has ``pose_kernel() -> kernel`` with ``kernel(T (n_pose,)) ->
(q_a (n_act,), J_inv (n_act, n_pose))`` in numpy float64 for one pose (the closed form and
the learned schemas do); the engine then runs one robot through its numpy loop.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import torch

from pkpmp.robot.description import Robot

__all__ = ["BodySchema", "geometric_schema"]


@runtime_checkable
class BodySchema(Protocol):
    """``q_a(T)`` ``(..., n_act)`` and ``J_inv(T) = dq_a/dT`` ``(..., n_act, n_pose)``, batched torch."""

    robot: Robot

    def q_a(self, pose: torch.Tensor) -> torch.Tensor: ...

    def J_inv(self, pose: torch.Tensor) -> torch.Tensor: ...

    def q_a_and_J_inv(self, pose: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]: ...


def geometric_schema(robot: Robot) -> BodySchema:
    """The robot's own geometry as a body schema: the closed form where it applies (a detected fast
    path: platform legs of a known family), else the Pinocchio path, which handles any mechanism.

    A new instance each call: the Pinocchio member keeps warm starts and is not thread-safe.
    """
    from pkpmp.errors import KinematicsError
    from pkpmp.kinematics.closed_form import ClosedFormKinematics
    from pkpmp.kinematics.pinocchio_backend import PinocchioKinematics

    try:
        return ClosedFormKinematics(robot)
    except KinematicsError:
        return PinocchioKinematics(robot)
