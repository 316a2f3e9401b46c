"""The PINN's differentiable rigid-body transform layer, built by pytorch-kinematics from the URDF.

:class:`TransformLayer` maps poses ``(..., n_pose)`` to the global platform anchors
``P_g (..., n_legs, 3)`` [m]. It builds a pytorch-kinematics chain from the robot's own
URDF, reduced to the pose chain and the platform anchor frames (legs and the ``pkpmp``
block removed, so the chain is exactly ``base -> pose joints -> platform -> anchors``).

Two evaluators of that same chain:

- ``"pk"``: ``chain.forward_kinematics`` (pytorch-kinematics 0.10; wants 2-D joint input,
  first-order analytic backward, 10-100x slower than a direct composition);
- ``"direct"`` (default): the chain's own joint axes and offsets (read from the
  pytorch-kinematics frames, so there is no second geometry) composed with plain torch
  ops; twice differentiable and ``vmap``-able. ``tests/test_learn.py`` proves both agree.

pytorch-kinematics keeps URDF offsets in float32 even after ``.to(float64)``
(~1e-8 relative), which is far below what the learned models resolve.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from typing import Literal

import pytorch_kinematics as pk
import torch

from pkpmp.errors import KinematicsError
from pkpmp.robot.description import Robot

__all__ = ["TransformLayer", "pose_chain_urdf"]


def pose_chain_urdf(robot: Robot) -> str:
    """The robot's URDF reduced to base, pose chain, platform and the closures' anchor frames."""
    root = ET.fromstring(robot.urdf_xml)
    keep_joints = {robot.model.names[j] for j in robot.pose_joint_ids}
    anchors = {c.anchor for c in robot.closures}
    for j in root.findall("joint"):
        if j.find("child").get("link") in anchors:
            keep_joints.add(j.get("name"))
    keep_links = {"base", robot.platform} | anchors
    for j in root.findall("joint"):
        if j.get("name") in keep_joints:
            keep_links |= {j.find("parent").get("link"), j.find("child").get("link")}
    for el in list(root):
        if el.tag == "joint" and el.get("name") not in keep_joints:
            root.remove(el)
        elif el.tag == "link" and el.get("name") not in keep_links:
            root.remove(el)
        elif el.tag == "pkpmp":
            root.remove(el)
    return ET.tostring(root, encoding="unicode")


def _rodrigues(axis: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """Rotations ``(..., 3, 3)`` about a fixed unit ``axis`` by ``angle (...)``."""
    x, y, z = axis
    K = torch.stack([torch.stack([0 * x, -z, y]), torch.stack([z, 0 * x, -x]), torch.stack([-y, x, 0 * x])])
    s, c = torch.sin(angle)[..., None, None], torch.cos(angle)[..., None, None]
    eye = torch.eye(3, dtype=angle.dtype, device=angle.device)
    return eye + s * K + (1 - c) * (K @ K)


class TransformLayer(torch.nn.Module):
    """Pose ``(..., n_pose)`` -> global anchors ``P_g (..., n_legs, 3)`` [m], differentiable.

    Args:
        robot: the robot whose URDF defines the chain.
        evaluator: ``"direct"`` (default) or ``"pk"`` (pytorch-kinematics ``forward_kinematics``).
    """

    def __init__(self, robot: Robot, evaluator: Literal["direct", "pk"] = "direct"):
        super().__init__()
        if evaluator not in ("direct", "pk"):
            raise KinematicsError(f"evaluator must be 'direct' or 'pk', got {evaluator!r}")
        self.robot = robot
        self.evaluator = evaluator
        self.chain = pk.build_chain_from_urdf(pose_chain_urdf(robot).encode())
        names = self.chain.get_joint_parameter_names()
        pose_joint_names = [robot.model.names[j] for j in robot.pose_joint_ids]
        # pytorch-kinematics orders joints in tree order; the pose vector has its own order.
        self.register_buffer("_to_chain", torch.tensor([pose_joint_names.index(n) for n in names]))
        self.anchor_names = [leg.closure.anchor for leg in robot.legs]
        self._direct = self._build_direct(names)

    def _build_direct(self, names):
        """The platform's serial chain (shared by all anchors) and each anchor's fixed offset."""
        pose_index = {n: i for i, n in enumerate(names)}

        def matrix(f):
            if f.link.offset is not None and not torch.allclose(f.link.offset.get_matrix()[0], torch.eye(4),
                                                                atol=1e-12):
                raise KinematicsError(f"frame {f.name!r} has a link offset; use evaluator='pk'")
            j = f.joint
            return j.offset.get_matrix()[0].double() if j.offset is not None else torch.eye(4, dtype=torch.float64)

        platform_frames = pk.SerialChain(self.chain, self.robot.platform)._serial_frames
        steps = []
        for f in platform_frames:
            M = matrix(f)
            j = f.joint
            idx = self._to_chain[pose_index[j.name]].item() if j.joint_type != "fixed" else -1
            steps.append((j.joint_type, j.axis.double(), M[:3, :3], M[:3, 3], idx))
        offsets = []
        for a in self.anchor_names:
            frames = pk.SerialChain(self.chain, a)._serial_frames
            tail = frames[len(platform_frames):]
            if [f.name for f in frames[: len(platform_frames)]] != [f.name for f in platform_frames] or any(
                    f.joint.joint_type != "fixed" for f in tail):
                raise KinematicsError(f"anchor {a!r} is not rigidly fixed to the platform")
            M = torch.eye(4, dtype=torch.float64)
            for f in tail:
                M = M @ matrix(f)
            offsets.append(M[:3, 3])  # anchor orientation does not matter for a point
        return steps, torch.stack(offsets)

    def forward(self, pose: torch.Tensor) -> torch.Tensor:
        if self.evaluator == "pk":
            return self._forward_pk(pose)
        return self._forward_direct(pose)

    def _forward_pk(self, pose: torch.Tensor) -> torch.Tensor:
        flat = pose.reshape(-1, pose.shape[-1])
        chain = self.chain.to(dtype=pose.dtype, device=pose.device)
        frames = chain.forward_kinematics(flat[:, self._to_chain])
        P = torch.stack([frames[a].get_matrix()[:, :3, 3] for a in self.anchor_names], dim=1)
        return P.reshape(*pose.shape[:-1], len(self.anchor_names), 3)

    def _forward_direct(self, pose: torch.Tensor) -> torch.Tensor:
        steps, anchors = self._direct
        dt, dev = pose.dtype, pose.device
        R = torch.eye(3, dtype=dt, device=dev).expand(*pose.shape[:-1], 3, 3)
        t = torch.zeros(*pose.shape[:-1], 3, dtype=dt, device=dev)
        for kind, axis, oR, ot, idx in steps:
            t = t + R @ ot.to(dt) if ot.abs().max() > 0 else t
            R = R @ oR.to(dt) if not torch.equal(oR, torch.eye(3, dtype=oR.dtype)) else R
            if kind == "revolute":
                R = R @ _rodrigues(axis.to(dt), pose[..., idx])
            elif kind == "prismatic":
                t = t + (R @ axis.to(dt)) * pose[..., idx, None]
        return t.unsqueeze(-2) + anchors.to(dt) @ R.transpose(-1, -2)
