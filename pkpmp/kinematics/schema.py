"""The body-schema protocol: anything that maps poses to actuator coordinates and ``J_inv``.

The PMP engine takes any object with these methods; the analytic schema is
:class:`~pkpmp.kinematics.closed_form.ClosedFormKinematics` itself, and
:func:`pkpmp.kinematics.geometric.geometric_schema` picks a robot's own.

Optionally a schema also has ``pose_kernel() -> kernel`` with ``kernel(T (n_pose,)) ->
(q_a (n_act,), J_inv (n_act, n_pose))`` in numpy float64 for one pose (the closed form, Pinocchio and
the learned schemas do: :class:`PoseKernelSchema`); the engine then runs one robot through its numpy loop.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol, runtime_checkable

import numpy as np
import torch

from pkpmp.robot.description import Robot

__all__ = ["BodySchema", "PoseKernel", "PoseKernelSchema"]

#: ``kernel(T (n_pose,)) -> (q_a (n_act,), J_inv (n_act, n_pose))``, numpy float64, one pose
PoseKernel = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


@runtime_checkable
class BodySchema(Protocol):
    """``q_a(T)`` ``(..., n_act)`` and ``J_inv(T) = dq_a/dT`` ``(..., n_act, n_pose)``, batched torch."""

    robot: Robot

    def q_a(self, pose: torch.Tensor) -> torch.Tensor: ...

    def J_inv(self, pose: torch.Tensor) -> torch.Tensor: ...

    def q_a_and_J_inv(self, pose: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]: ...


@runtime_checkable
class PoseKernelSchema(BodySchema, Protocol):
    """A body schema with a one-pose numpy kernel (:data:`PoseKernel`) for the one-robot PMP loop."""

    def pose_kernel(self) -> PoseKernel: ...
