"""Closed-form inverse kinematics and inverse Jacobian, batched and differentiable (torch).

For a pose ``T`` the platform anchors are ``P_g = t + R P_i`` and their pose Jacobian is
``dP_g/dT = [I, -[R P_i]x E(rpy)]`` (``E`` maps Euler rates to angular velocity). Then
per leg family (see :mod:`pkpmp.kinematics.legs`):

- length leg: ``q_a = |P_g - B|``; ``dq_a/dP_g = u^T`` with ``u`` the unit leg vector,
  so the row is ``[u^T, ((R P_i) x u)^T E]``.
- rotary leg: the elbow ``E(th) = C + cos(th) r0 + sin(th) (n x r0)`` and
  ``|P_g - E(th)| = l_f``; with ``d = P_g - C``, ``A cos th + B sin th = c`` where
  ``A = 2 d.r0``, ``B = 2 d.(n x r0)``, ``c = |d|^2 + |r0|^2 - l_f^2``, so
  ``th = atan2(B, A) + s acos(c / hypot(A, B))`` (``s`` the working branch) and, by the
  implicit function theorem, ``dth/dP_g = w^T / (w . E'(th))`` with ``w = P_g - E``.

Unreachable poses give NaN (``acos`` of a value beyond 1); kernels do not branch on
values, callers check with :func:`pkpmp.kinematics.limits.stroke_violations`.

:meth:`ClosedFormKinematics.pose_kernel` is the same formulas for one pose in numpy (the
one-robot PMP loop's evaluator): a batch-1 torch evaluation makes ~160 aten calls, views
included, whose dispatch dominates its cost; the numpy kernel makes far fewer.
"""

from __future__ import annotations

import numpy as np
import torch

from pkpmp.errors import KinematicsError
from pkpmp.kinematics.legs import LegGeometry, detect_length_legs, leg_geometry
from pkpmp.kinematics.pose import anchor_kernel, euler_rate_to_angular_velocity, split_pose
from pkpmp.kinematics.schema import PoseKernel
from pkpmp.mechanism.legs import rotary_angle
from pkpmp.robot.description import Robot

__all__ = ["ClosedFormKinematics"]


class ClosedFormKinematics:
    """Batched closed-form ``q_a(T)`` and ``J_inv(T) = dq_a/dT`` of a robot.

    Args:
        robot: a loaded robot whose legs all have a closed form.

    Raises:
        KinematicsError: a leg has no closed form (the message names it).
    """

    def __init__(self, robot: Robot):
        self.robot = robot
        if robot.legs:
            self.geometry: tuple[LegGeometry, ...] = tuple(leg_geometry(robot, leg) for leg in robot.legs)
        else:
            try:
                self.geometry = detect_length_legs(robot)
            except KinematicsError as e:
                raise KinematicsError(f"no closed form for {robot.name}: {e}; the Pinocchio path applies") from e
        g = self.geometry
        self._np = {
            "anchor": np.stack([x.anchor for x in g]),
            "pivot": np.stack([x.pivot for x in g]),
            "rotary": np.array([x.kind == "rotary" for x in g]),
            "axis": np.stack([x.motor_axis if x.motor_axis is not None else np.zeros(3) for x in g]),
            "arm": np.stack([x.arm if x.arm is not None else np.zeros(3) for x in g]),
            "forearm": np.array([x.forearm for x in g]),
            "branch": np.array([x.branch for x in g]),
            "offset": robot.actuator_offsets,
            "base": np.array([x.length_base for x in g]),
            "sign": np.array([x.length_sign for x in g]),
        }
        self._buffers: dict = {}
        self._all_length = not self._np["rotary"].any()
        # a pose-chain platform's q_a is the length itself: skip the affine map (three ops on a batch)
        self._plain_length = self._all_length and not self._np["base"].any() and (self._np["sign"] == 1).all()

    def _buf(self, ref: torch.Tensor) -> dict[str, torch.Tensor]:
        key = (ref.dtype, ref.device)
        if key not in self._buffers:
            self._buffers[key] = {
                k: torch.as_tensor(v, device=ref.device).to(dtype=torch.bool if v.dtype == bool else ref.dtype)
                for k, v in self._np.items()
            }
        return self._buffers[key]

    def _evaluate(self, pose: torch.Tensor, need_jacobian: bool) -> tuple[torch.Tensor, torch.Tensor | None]:
        b = self._buf(pose)
        t, R = split_pose(pose)
        RP = b["anchor"] @ R.transpose(-1, -2)  # (..., n, 3) anchors rotated into the base frame
        P_g = RP + t.unsqueeze(-2)
        v = P_g - b["pivot"]
        length = torch.linalg.vector_norm(v, dim=-1)
        u = v / length.unsqueeze(-1)
        if self._plain_length:
            q_a, g = length, u
        elif self._all_length:  # q_a = base + sign |P_g - B| (signed sliders of a CAD file)
            q_a, g = b["base"] + b["sign"] * length, b["sign"].unsqueeze(-1) * u
        else:
            q_a, g = self._rotary(b, P_g, v, length, u, need_jacobian)
        if not need_jacobian:
            return q_a, None
        if pose.shape[-1] == 3:
            return q_a, g  # dP_g/dT = I
        # dq/d(rpy) = g . (omega x RP) / d(rpy) = (RP x g)^T E(rpy)
        E = euler_rate_to_angular_velocity(pose[..., 3:])
        J_rot = torch.linalg.cross(RP, g, dim=-1) @ E
        return q_a, torch.cat([g, J_rot], -1)

    def _rotary(
        self,
        b: dict[str, torch.Tensor],
        P_g: torch.Tensor,
        v: torch.Tensor,
        length: torch.Tensor,
        u: torch.Tensor,
        need_jacobian: bool,
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Rotary legs (computed for all legs, selected by mask)."""
        r0, n, lf = b["arm"], b["axis"], b["forearm"]
        nxr = torch.linalg.cross(n, r0, dim=-1)
        rot = b["rotary"]
        # Length legs get dummy A = 1, B = 0, c = 0 so that sqrt/atan2/acos and their
        # gradients stay finite there (a NaN gradient would leak through torch.where).
        A = torch.where(rot, 2 * (v * r0).sum(-1), torch.ones_like(length))
        B = torch.where(rot, 2 * (v * nxr).sum(-1), torch.zeros_like(length))
        c = torch.where(rot, (v * v).sum(-1) + (r0 * r0).sum(-1) - lf**2, torch.zeros_like(length))
        theta = torch.atan2(B, A) + b["branch"] * torch.acos(c / torch.sqrt(A * A + B * B))
        q_a = torch.where(rot, theta + b["offset"], b["base"] + b["sign"] * length)
        if not need_jacobian:
            return q_a, None
        ct, st = torch.cos(theta).unsqueeze(-1), torch.sin(theta).unsqueeze(-1)
        elbow = b["pivot"] + ct * r0 + st * nxr
        d_elbow = -st * r0 + ct * nxr
        w = P_g - elbow
        denom = (w * d_elbow).sum(-1, keepdim=True)
        g_rot = w / torch.where(rot.unsqueeze(-1), denom, torch.ones_like(denom))
        return q_a, torch.where(rot.unsqueeze(-1), g_rot, b["sign"].unsqueeze(-1) * u)  # dq_a / dP_g, (..., n, 3)

    def pose_kernel(self) -> PoseKernel:
        """``q_a`` and ``J_inv`` of one pose ``(n_pose,)`` in numpy float64 (see the module docstring).

        The formulas of :meth:`q_a_and_J_inv` for one pose: anchors by
        :func:`~pkpmp.kinematics.pose.anchor_kernel`, then ``J_inv = (dq/dP_g) (dP_g/dT)`` per leg.
        """
        g = self._np
        anchors = anchor_kernel(g["anchor"], self.robot.n_pose)
        pivot = g["pivot"]
        rot = np.flatnonzero(g["rotary"])
        r0, ax, lf = g["arm"][rot], g["axis"][rot], g["forearm"][rot]
        branch, offset = g["branch"][rot], g["offset"][rot]
        base, sign = g["base"], g["sign"]
        nxr = np.cross(ax, r0)

        def kernel(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            P, dP = anchors(T)
            v = P - pivot
            length = np.sqrt((v * v).sum(-1))
            q = base + sign * length
            grad = (sign / length)[:, None] * v  # dq/dP_g of a length leg: the unit leg vector (signed)
            if len(rot):
                vr = v[rot]
                theta = rotary_angle(vr, r0, nxr, lf, branch)  # unreachable: NaN, as in the batched kernel
                ct, st = np.cos(theta)[:, None], np.sin(theta)[:, None]
                w = vr - ct * r0 - st * nxr  # elbow -> tip, P_g - E(theta)
                grad[rot] = w / (w * (ct * nxr - st * r0)).sum(-1, keepdims=True)
                q[rot] = theta + offset
            return q, (grad[:, None, :] @ dP)[:, 0]  # row n: dq_n/dP_n dP_n/dT

        return kernel

    def q_a(self, pose: torch.Tensor) -> torch.Tensor:
        """Actuator coordinates ``(..., n_act)`` [m or rad] of poses ``(..., n_pose)``."""
        return self._evaluate(pose, need_jacobian=False)[0]

    def J_inv(self, pose: torch.Tensor) -> torch.Tensor:
        """Inverse Jacobian ``dq_a/dT``, ``(..., n_act, n_pose)``."""
        return self.q_a_and_J_inv(pose)[1]

    def q_a_and_J_inv(self, pose: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Both at once (one evaluation of the anchors)."""
        q, J = self._evaluate(pose, need_jacobian=True)
        assert J is not None  # asked for
        return q, J
