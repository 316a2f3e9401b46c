"""Pose conventions shared by every module.

A 6-DoF pose is ``T = [x, y, z, roll, pitch, yaw]`` [m, m, m, rad, rad, rad] with
``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)`` (ROS, URDF ``rpy`` and ``pin.rpy`` agree).
A translation-only robot (Delta) uses ``T = [x, y, z]`` and ``R = I``.
Arrays are batched on the leading axes.
"""

from __future__ import annotations

import torch

POSE_NAMES_6 = ("x", "y", "z", "roll", "pitch", "yaw")
POSE_NAMES_3 = ("x", "y", "z")


def rotation_from_rpy(rpy: torch.Tensor) -> torch.Tensor:
    """Rotation matrices ``Rz(yaw) Ry(pitch) Rx(roll)``.

    Args:
        rpy: ``(..., 3)`` roll, pitch, yaw [rad].

    Returns:
        ``(..., 3, 3)`` rotation matrices.
    """
    r, p, y = rpy.unbind(-1)
    cr, sr = torch.cos(r), torch.sin(r)
    cp, sp = torch.cos(p), torch.sin(p)
    cy, sy = torch.cos(y), torch.sin(y)
    row0 = torch.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], -1)
    row1 = torch.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], -1)
    row2 = torch.stack([-sp, cp * sr, cp * cr], -1)
    return torch.stack([row0, row1, row2], -2)


def euler_rate_to_angular_velocity(rpy: torch.Tensor) -> torch.Tensor:
    """Matrix ``E(rpy)`` with ``omega_world = E @ [roll_dot, pitch_dot, yaw_dot]``.

    For ``R = Rz Ry Rx`` the columns are ``Rz Ry e_x``, ``Rz e_y`` and ``e_z``; this is
    ``pin.rpy.computeRpyJacobian(rpy, pin.WORLD)``.

    Args:
        rpy: ``(..., 3)`` [rad].

    Returns:
        ``(..., 3, 3)``.
    """
    _, p, y = rpy.unbind(-1)
    cp, sp = torch.cos(p), torch.sin(p)
    cy, sy = torch.cos(y), torch.sin(y)
    zero, one = torch.zeros_like(p), torch.ones_like(p)
    row0 = torch.stack([cy * cp, -sy, zero], -1)
    row1 = torch.stack([sy * cp, cy, zero], -1)
    row2 = torch.stack([-sp, zero, one], -1)
    return torch.stack([row0, row1, row2], -2)


def split_pose(pose: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Translation ``(..., 3)`` [m] and rotation ``(..., 3, 3)`` of a 3- or 6-vector pose."""
    t = pose[..., :3]
    if pose.shape[-1] == 6:
        return t, rotation_from_rpy(pose[..., 3:])
    eye = torch.eye(3, dtype=pose.dtype, device=pose.device)
    return t, eye.expand(*pose.shape[:-1], 3, 3)
