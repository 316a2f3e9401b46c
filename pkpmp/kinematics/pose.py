"""Pose conventions shared by every module.

A 6-DoF pose is ``T = [x, y, z, roll, pitch, yaw]`` [m, m, m, rad, rad, rad] with
``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)`` (ROS, URDF ``rpy`` and ``pin.rpy`` agree).
A translation-only robot (Delta) uses ``T = [x, y, z]`` and ``R = I``.

One implementation per form: :func:`rotation_from_rpy` and :func:`euler_rate_to_angular_velocity` for
batched torch tensors (autograd; ``pytorch_kinematics.transforms.euler_angles_to_matrix(rpy.flip(-1),
"ZYX")`` gives the same matrices through three matrix products, slower on large batches), ``pin.rpy``
everywhere in numpy, CasADi's own expression in :mod:`pkpmp.kinematics.casadi_fk` (symbolic).
``tests/test_kinematics.py`` checks the torch forms against ``pin.rpy`` and pytorch-kinematics.
Arrays are batched on the leading axes.

:func:`anchor_kernel` is the one-pose numpy form used by the one-robot PMP loop.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pinocchio as pin
import torch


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


# eps[k, c, j] = epsilon_{c j k}: (r @ (_EPS_KCJ @ E).reshape(3, 9))[n, (c, m)] = (E[:, m] x r_n)_c
_EPS = np.zeros((3, 3, 3))
for _c, _j, _k in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
    _EPS[_k, _c, _j], _EPS[_j, _c, _k] = 1.0, -1.0
_EPS_KCJ = _EPS.reshape(9, 3)


def anchor_kernel(anchors: np.ndarray, n_pose: int) -> Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """One pose, numpy float64: ``T (n_pose,) -> (P_g (n, 3), dP_g/dT (n, 3, n_pose))``.

    ``P_g = t + R P_i`` and ``dP_g/dT = [I, -[R P_i]x E(rpy)]`` (column ``m`` of the rotation part is
    ``E_m x R P_i``), the rotation and ``E`` from ``pin.rpy`` (one C++ call each), so one pose takes a
    handful of calls where a batch-1 torch evaluation needs several times more.

    Args:
        anchors: ``(n, 3)`` platform anchors in the platform frame [m].
        n_pose: 6 (``[x, y, z, roll, pitch, yaw]``) or 3 (translation only).
    """
    anchors = np.array(anchors, dtype=float)
    n = len(anchors)
    eye = np.broadcast_to(np.eye(3), (n, 3, 3))
    if n_pose == 3:
        return lambda T: (anchors + T, eye.copy())

    def kernel(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        rpy = T[3:]
        Rt = pin.rpy.rpyToMatrix(rpy).T
        E = pin.rpy.computeRpyJacobian(rpy, pin.WORLD)  # = euler_rate_to_angular_velocity
        RP = anchors @ Rt
        dP = np.empty((n, 3, 6))
        dP[:, :, :3] = eye
        dP[:, :, 3:] = (RP @ (_EPS_KCJ @ E).reshape(3, 9)).reshape(n, 3, 3)
        return RP + T[:3], dP

    return kernel
