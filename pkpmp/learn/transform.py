"""The PINN's differentiable rigid-body transform layer, built by pytorch-kinematics from the URDF.

:class:`TransformLayer` maps poses ``(..., n_pose)`` to the global platform anchors
``P_g (..., n_legs, 3)`` [m]. It builds a pytorch-kinematics chain from the robot's own
URDF, reduced to the pose chain and the platform anchor frames (legs and the ``pkpmp``
block removed, so the chain is exactly ``base -> pose joints -> platform -> anchors``).
A mechanism without a virtual pose chain gets a convention chain (x, y, z, yaw, pitch, roll)
carrying its output body's points (:func:`output_points`: the
closure points rigid with the output frame); its task coordinates drive that chain with the
other coordinates held at their home values -- exact when the task is the output's full pose, a
physics-shaped feature map otherwise (a planar task whose output also turns).

Two evaluators of that same chain:

- ``"pk"``: ``chain.forward_kinematics`` (pytorch-kinematics 0.10; wants 2-D joint input,
  first-order analytic backward, so it cannot carry the Jacobian term of the training loss);
- ``"direct"`` (default): the chain's own joint axes and offsets (read from the
  pytorch-kinematics frames, so there is no second geometry) composed with plain torch
  ops; twice differentiable and ``vmap``-able, and it also gives ``dP_g/dT`` without autograd
  (:meth:`TransformLayer.forward_with_jacobian`). ``tests/test_learn.py`` proves both agree.
  Faster than ``"pk"`` (``benchmarks/training.py`` compares the training throughput of both;
  the MLP dominates a training step).

:meth:`TransformLayer.pose_kernel` evaluates the same chain and Jacobian for one pose in numpy
float64 (the one-robot PMP loop's evaluator).

pytorch-kinematics keeps URDF offsets in float32 even after ``.to(float64)``
(~1e-8 relative), which is far below what the learned models resolve.
"""

from __future__ import annotations

import weakref
import xml.etree.ElementTree as ET
from collections.abc import Callable
from typing import Literal

import numpy as np
import pinocchio as pin
import pytorch_kinematics as pk
import torch

from pkpmp.errors import ConfigError, KinematicsError
from pkpmp.kinematics.pose import anchor_kernel
from pkpmp.mechanism.coordinates import COORDINATE_AXIS, POSE_CHAIN_ORDER, TASK_COORDINATES, TRANSLATIONS
from pkpmp.robot.description import Robot
from pkpmp.robot.xmltree import joint_link

__all__ = ["TransformLayer", "output_points", "pose_chain_urdf"]

_OUTPUT_POINTS: weakref.WeakKeyDictionary[Robot, tuple[tuple[str, ...], np.ndarray]] = weakref.WeakKeyDictionary()


def output_points(robot: Robot) -> tuple[tuple[str, ...], np.ndarray]:
    """Points rigid with the output frame that describe where the mechanism closes on it, in the
    output frame [m]: ``(names, (n, 3))`` (the PINN's transform layer places them from the task pose).

    A platform robot's are its anchors. Otherwise: every closure frame origin, then every joint origin
    (where a spherical joint written as revolutes meets the output body), that keeps its place in the
    output frame as the mechanism moves (found at home and at assembled poses around it); and, if that
    leaves fewer than three, the output origin and points along its x and y axes (at the characteristic
    length), so that the points fix the output body's pose. Cached per robot (a robot never changes).
    """
    if robot in _OUTPUT_POINTS:
        return _OUTPUT_POINTS[robot]
    if robot.legs:
        names = tuple(leg.closure.anchor for leg in robot.legs)
        pts = np.array([robot.model.frames[leg.anchor_frame_id].placement.translation for leg in robot.legs])
        _OUTPUT_POINTS[robot] = (names, pts)
        return names, pts
    mech = robot.build_mechanism()
    rng = np.random.default_rng(0)
    half = 0.25 * (robot.workspace_upper - robot.workspace_lower)
    configs = [robot.home_q]
    for _ in range(3):
        sol = mech.solve(robot.home_q, task=robot.home_pose + half * rng.uniform(-1, 1, robot.n_pose), max_iter=30)
        if sol.residual < 1e-9:
            configs.append(sol.q)
    out_id = robot.frame_id(robot.task.frame)
    m, d = robot.model, mech.data
    candidates: dict[str, list[np.ndarray]] = {f: [] for c in robot.closures for f in (c.frame_a, c.frame_b)}
    joints: dict[str, list[np.ndarray]] = {f"joint {m.names[j]}": [] for j in range(1, m.njoints)}
    for q in configs:
        pin.framesForwardKinematics(m, d, q)
        oMout = d.oMf[out_id]
        for f in candidates:
            candidates[f].append(oMout.actInv(d.oMf[robot.frame_id(f)].translation))
        for j in range(1, m.njoints):  # the joint's origin before its own motion: fixed in its parent
            joints[f"joint {m.names[j]}"].append(oMout.actInv((d.oMi[m.parents[j]] * m.jointPlacements[j]).translation))
    candidates.update(joints)
    found: list[str] = []
    points: list[np.ndarray] = []
    for f, seen in candidates.items():
        xs = np.array(seen)
        if np.abs(xs - xs[0]).max() < 1e-9 and not any(np.linalg.norm(xs[0] - p) < 1e-9 for p in points):
            found.append(f)
            points.append(xs[0])
    if len(points) < 3:
        L = robot.characteristic_length
        for name, p in (("output_origin", np.zeros(3)), ("output_x", np.array([L, 0, 0])),
                        ("output_y", np.array([0, L, 0]))):  # fmt: skip
            if not any(np.linalg.norm(p - x) < 1e-9 for x in points):
                found.append(name)
                points.append(p)
    _OUTPUT_POINTS[robot] = (tuple(found), np.array(points))
    return _OUTPUT_POINTS[robot]


#: the convention pose chain: joint name, type and axis of each coordinate, in tree order
_CHAIN = tuple((f"pose_{c}", "prismatic" if c in TRANSLATIONS else "revolute", " ".join(map(str, COORDINATE_AXIS[c])))
               for c in POSE_CHAIN_ORDER)  # fmt: skip
#: its joint names in task-vector order
_FULL_POSE_JOINTS = tuple(f"pose_{c}" for c in TASK_COORDINATES)


def _task_chain_urdf(robot: Robot) -> str:
    """A convention pose chain (x, y, z, yaw, pitch, roll) carrying the output body's points
    (:func:`output_points`), for a mechanism without a virtual pose chain of its own."""
    names, pts = output_points(robot)
    parts = ['<robot name="pkpmp_task_chain">', '<link name="base"/>']
    parent = "base"
    for name, kind, axis in _CHAIN:
        child = "platform" if name == "pose_roll" else f"{name}_link"
        parts += [f'<link name="{child}"/>', f'<joint name="{name}" type="{kind}"><parent link="{parent}"/>'
                  f'<child link="{child}"/><axis xyz="{axis}"/><limit lower="-100" upper="100" effort="1" '
                  'velocity="1"/></joint>']  # fmt: skip
        parent = child
    for k, p in enumerate(pts):
        xyz = " ".join(repr(float(v)) for v in p)
        parts += [f'<link name="pkpmp_point{k}"/>', f'<joint name="pkpmp_point{k}_fixed" type="fixed"><parent '
                  f'link="platform"/><child link="pkpmp_point{k}"/><origin xyz="{xyz}"/></joint>']  # fmt: skip
    return "".join(parts) + "</robot>"


def pose_chain_urdf(robot: Robot) -> str:
    """The robot's URDF reduced to base, pose chain, platform and the closures' anchor frames; for a
    mechanism without a pose chain, a convention chain carrying its output body's points."""
    if not robot.pose_joint_ids:
        return _task_chain_urdf(robot)
    root = ET.fromstring(robot.urdf_xml)
    keep_joints = {robot.model.names[j] for j in robot.pose_joint_ids}
    anchors = {c.anchor for c in robot.closures}
    for j in root.findall("joint"):
        if joint_link(j, "child") in anchors:
            keep_joints.add(j.get("name"))
    keep_links = {"base", robot.platform} | anchors
    for j in root.findall("joint"):
        if j.get("name") in keep_joints:
            keep_links |= {joint_link(j, "parent"), joint_link(j, "child")}
    for el in list(root):
        if el.tag == "joint" and el.get("name") not in keep_joints:
            root.remove(el)
        elif el.tag == "link" and el.get("name") not in keep_links:
            root.remove(el)
        elif el.tag == "pkpmp":
            root.remove(el)
    return ET.tostring(root, encoding="unicode")


def _frames_to(chain: pk.Chain, name: str) -> list[pk.Frame]:
    """The frames of a pytorch-kinematics chain from its root to frame ``name``, root first.

    Through the chain's public index maps (``get_frame_indices``, ``parents_indices``, ``idx_to_frame``,
    ``find_frame``; pytorch-kinematics 0.10, the floor in ``pyproject.toml``), not ``SerialChain``'s private
    frame list."""
    index = int(chain.get_frame_indices(name)[0])
    return [chain.find_frame(chain.idx_to_frame[int(i)]) for i in chain.parents_indices[index]]


#: one joint of the direct chain: type, axis, fixed rotation and translation before it, pose index (-1: fixed)
_Step = tuple[str, torch.Tensor, torch.Tensor, torch.Tensor, int]
#: the same, cast: type, axis, (K, K^2) of the axis, rotation or None (identity), translation or None, index
_CastStep = tuple[str, torch.Tensor, tuple[torch.Tensor, torch.Tensor], torch.Tensor | None, torch.Tensor | None, int]


class TransformLayer(torch.nn.Module):
    """Pose ``(..., n_pose)`` -> global anchors ``P_g (..., n_legs, 3)`` [m], differentiable.

    Args:
        robot: the robot whose URDF defines the chain.
        evaluator: ``"direct"`` (default) or ``"pk"`` (pytorch-kinematics ``forward_kinematics``).
    """

    _to_chain: torch.Tensor  # buffers, declared for the type checker
    _full_home: torch.Tensor

    def __init__(self, robot: Robot, evaluator: Literal["direct", "pk"] = "direct"):
        super().__init__()
        if evaluator not in ("direct", "pk"):
            raise ConfigError(f"evaluator must be 'direct' or 'pk', got {evaluator!r}")
        self.robot = robot
        self.evaluator = evaluator
        self.chain = pk.build_chain_from_urdf(pose_chain_urdf(robot).encode())
        names = self.chain.get_joint_parameter_names()
        if robot.pose_joint_ids:  # the robot's own pose chain: the pose vector is the chain's input
            pose_joint_names = [robot.model.names[j] for j in robot.pose_joint_ids]
            self.platform_link = robot.platform
            self.anchor_names = [leg.closure.anchor for leg in robot.legs]
            self._task_index = None
        else:  # any mechanism: the task coordinates, the others held at home, drive a convention chain
            if len(robot.outputs) > 1:
                raise ConfigError(
                    f"the PINN's transform layer places one rigid output body; {robot.name}'s task stacks "
                    f"{len(robot.outputs)} outputs ({', '.join(o.frame for o in robot.outputs)}): train an ANN "
                    "(--model ann), or give one output (--task FRAME)"
                )
            pose_joint_names = list(_FULL_POSE_JOINTS)
            self.platform_link = "platform"
            self.anchor_names = [f"pkpmp_point{k}" for k in range(len(output_points(robot)[0]))]
            self._task_index = torch.tensor([TASK_COORDINATES.index(c) for c in robot.pose_names])
            self.register_buffer("_full_home", torch.as_tensor(robot.output_home_pose, dtype=torch.float64))
        # pytorch-kinematics orders joints in tree order; the pose vector has its own order.
        self.register_buffer("_to_chain", torch.tensor([pose_joint_names.index(n) for n in names]))
        self._direct = self._build_direct(names)
        self._cast_cache: dict[tuple[torch.dtype, torch.device], tuple[list[_CastStep], torch.Tensor]] = {}
        kinds = [k for k, *_ in self._direct[0]]
        # forward_with_jacobian assumes the convention chain: prismatic joints before revolute ones.
        self.prismatic_first = all(
            k != "prismatic" for k in kinds[next((i for i, k in enumerate(kinds) if k == "revolute"), len(kinds)) :]
        )

    def _build_direct(self, names: list[str]) -> tuple[list[_Step], torch.Tensor]:
        """The platform's serial chain (shared by all anchors) and each anchor's fixed offset."""
        pose_index = {n: i for i, n in enumerate(names)}

        def matrix(f: pk.Frame) -> torch.Tensor:
            if f.link.offset is not None and not torch.allclose(
                f.link.offset.get_matrix()[0], torch.eye(4), atol=1e-12
            ):
                raise KinematicsError(f"frame {f.name!r} has a link offset; use evaluator='pk'")
            j = f.joint
            return j.offset.get_matrix()[0].double() if j.offset is not None else torch.eye(4, dtype=torch.float64)

        platform_frames = _frames_to(self.chain, self.platform_link)
        steps = []
        for f in platform_frames:
            M = matrix(f)
            j = f.joint
            idx = int(self._to_chain[pose_index[j.name]]) if j.joint_type != "fixed" else -1
            steps.append((j.joint_type, j.axis.double(), M[:3, :3], M[:3, 3], idx))
        offsets = []
        for a in self.anchor_names:
            frames = _frames_to(self.chain, a)
            tail = frames[len(platform_frames) :]
            if [f.name for f in frames[: len(platform_frames)]] != [f.name for f in platform_frames] or any(
                f.joint.joint_type != "fixed" for f in tail
            ):
                raise KinematicsError(f"anchor {a!r} is not rigidly fixed to the platform")
            M = torch.eye(4, dtype=torch.float64)
            for f in tail:
                M = M @ matrix(f)
            offsets.append(M[:3, 3])  # anchor orientation does not matter for a point
        return steps, torch.stack(offsets)

    def _full(self, pose: torch.Tensor) -> torch.Tensor:
        """The chain's input: the pose itself, or the task coordinates placed in the full output pose."""
        if self._task_index is None:
            return pose
        full = self._full_home.to(pose.dtype).expand(*pose.shape[:-1], 6).clone()
        full[..., self._task_index] = pose
        return full

    def forward(self, pose: torch.Tensor) -> torch.Tensor:
        pose = self._full(pose)
        if self.evaluator == "pk":
            return self._forward_pk(pose)
        return self._forward_direct(pose)

    def _forward_pk(self, pose: torch.Tensor) -> torch.Tensor:
        flat = pose.reshape(-1, pose.shape[-1])
        chain = self.chain.to(dtype=pose.dtype, device=pose.device)
        frames = chain.forward_kinematics(flat[:, self._to_chain])
        P = torch.stack([frames[a].get_matrix()[:, :3, 3] for a in self.anchor_names], dim=1)
        return P.reshape(*pose.shape[:-1], len(self.anchor_names), 3)

    def _cast(self, dtype: torch.dtype, device: torch.device) -> tuple[list[_CastStep], torch.Tensor]:
        """The direct chain's constants in ``dtype`` on ``device`` (cached; no casts in the hot path)."""
        key = (dtype, device)
        if key not in self._cast_cache:
            steps, anchors = self._direct
            cast = []
            for kind, axis, oR, ot, idx in steps:
                x, y, z = axis.tolist()
                K = torch.tensor([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]], dtype=dtype, device=device)
                cast.append(
                    (
                        kind,
                        axis.to(device, dtype),
                        (K, K @ K),
                        None if torch.equal(oR, torch.eye(3, dtype=oR.dtype)) else oR.to(device, dtype),
                        None if not ot.abs().max() > 0 else ot.to(device, dtype),
                        idx,
                    )
                )
            self._cast_cache[key] = (cast, anchors.to(device, dtype))
        return self._cast_cache[key]

    def chain_constants(self) -> tuple[list[_CastStep], torch.Tensor]:
        """The direct chain in float64 on the CPU: per step ``(kind, axis, (K, K^2), origin rotation or None,
        origin translation or None, pose index)`` and the anchors ``(n, 3)`` in the platform frame -- what
        :meth:`forward` composes (``pkpmp.codegen`` writes the same composition as C)."""
        return self._cast(torch.float64, torch.device("cpu"))

    @property
    def task_is_pose_chain(self) -> bool:
        """The pose vector drives the chain directly (the robot's own pose chain), not through a held output pose."""
        return self._task_index is None

    def _platform_transform(
        self, pose: torch.Tensor, with_axes: bool = False
    ) -> tuple[torch.Tensor, torch.Tensor, dict[int, tuple[str, torch.Tensor]]]:
        """Platform rotation ``R``, translation ``t`` and (optionally) each pose joint's world axis."""
        steps, _ = self._cast(pose.dtype, pose.device)
        R = None
        t = torch.zeros(*pose.shape[:-1], 3, dtype=pose.dtype, device=pose.device)
        axes = {}
        eye = torch.eye(3, dtype=pose.dtype, device=pose.device)
        for kind, axis, (K, K2), oR, ot, idx in steps:
            if ot is not None:
                t = t + (ot if R is None else R @ ot)
            if oR is not None:
                R = oR if R is None else R @ oR
            if kind == "revolute":
                if with_axes:
                    axes[idx] = ("revolute", axis if R is None else R @ axis)
                q = pose[..., idx, None, None]
                Rj = eye + torch.sin(q) * K + (1 - torch.cos(q)) * K2  # Rodrigues about the fixed axis
                R = Rj if R is None else R @ Rj
            elif kind == "prismatic":
                world = axis if R is None else R @ axis
                if with_axes:
                    axes[idx] = ("prismatic", world)
                t = t + world * pose[..., idx, None]
        if R is None:
            R = torch.eye(3, dtype=pose.dtype, device=pose.device).expand(*pose.shape[:-1], 3, 3)
        return R, t, axes

    def _forward_direct(self, pose: torch.Tensor) -> torch.Tensor:
        R, t, _ = self._platform_transform(pose)
        anchors = self._cast(pose.dtype, pose.device)[1]
        return t.unsqueeze(-2) + anchors @ R.transpose(-1, -2)

    def forward_with_jacobian(
        self, pose: torch.Tensor, anchors: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``P_g (..., n, 3)`` and ``dP_g/dT (..., n, 3, n_pose)`` from the same chain, without autograd.

        A prismatic pose joint moves every anchor along its world axis; a revolute one turns it about its
        world axis through the joint's origin: ``dP_i/dq_j = a_j x (P_i - o_j)``. The pose chain has its
        joint origins at the base origin (the loader checks identity origins), so ``o_j`` is the
        translation accumulated before joint ``j``: here the prismatic joints come first and
        ``o_j = t``. ``anchors``: other output-body points ``(n, 3)`` than the chain's own (learned ones;
        differentiable in them and in the pose).
        """
        pose = self._full(pose)
        R, t, axes = self._platform_transform(pose, with_axes=True)
        if anchors is None:
            anchors = self._cast(pose.dtype, pose.device)[1]
        RP = anchors @ R.transpose(-1, -2)  # (..., n, 3), = P_g - t
        cols = []
        for k in range(pose.shape[-1]) if self._task_index is None else self._task_index.tolist():
            kind, a = axes[k]
            a = a.expand(*RP.shape[:-2], 3).unsqueeze(-2).expand_as(RP)
            cols.append(a if kind == "prismatic" else torch.linalg.cross(a, RP, dim=-1))
        return t.unsqueeze(-2) + RP, torch.stack(cols, dim=-1)

    def pose_kernel(self) -> Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]:
        """``T (n_pose,) -> (P_g (n, 3), dP_g/dT (n, 3, n_pose))`` for one pose, numpy float64.

        The loader admits only the convention chain (prismatic x, y, z, then revolute yaw, pitch,
        roll about z, y, x, identity origins: ``R = Rz Ry Rx``), so this chain is
        :func:`~pkpmp.kinematics.pose.anchor_kernel` on the anchor offsets read from the
        pytorch-kinematics frames; the chain read here is checked to be that one.
        """
        chain = [(kind, axis.tolist(), idx) for kind, axis, _, _, idx in self._direct[0] if kind != "fixed"]
        unit = {"x": [1.0, 0.0, 0.0], "y": [0.0, 1.0, 0.0], "z": [0.0, 0.0, 1.0]}
        expected = [("prismatic", unit[c], i) for i, c in enumerate("xyz")]
        if self.robot.n_pose == 6 or self._task_index is not None:
            expected += [("revolute", unit[c], i) for i, c in ((5, "z"), (4, "y"), (3, "x"))]
        offsets = [(oR, ot) for kind, _, oR, ot, _ in self._direct[0]]
        if chain != expected or any(
            not torch.equal(oR, torch.eye(3, dtype=oR.dtype)) or ot.abs().max() > 0 for oR, ot in offsets
        ):
            raise KinematicsError(f"pose chain {chain} is not the convention chain {expected}")
        if self._task_index is None:
            return anchor_kernel(self._direct[1].numpy(), self.robot.n_pose)
        full_kernel = anchor_kernel(self._direct[1].numpy(), 6)
        index, full = self._task_index.numpy(), self._full_home.numpy().copy()

        def kernel(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            full[index] = T
            P, dP = full_kernel(full)
            return P, dP[..., index]

        return kernel
