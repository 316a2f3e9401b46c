"""What a loaded robot is: the Pinocchio tree plus the closed-loop facts URDF cannot say.

:class:`Robot` is built by :func:`pkpmp.robot.loader.load_robot`; it holds the
Pinocchio model (ground truth for every kinematic quantity), the virtual pose chain,
the loop closures, the actuators and the workspace, with the index maps that the
kinematics backends need. Everything here is in SI units.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import pinocchio as pin

__all__ = ["HASH_RESOLUTION", "Actuator", "Closure", "Leg", "Robot"]

#: resolution of :attr:`Robot.geometry_hash` [m, rad, unit-axis components]
HASH_RESOLUTION = 1e-12
_HASH_DECIMALS = 12


@dataclass(frozen=True)
class Closure:
    """A loop closure: the leg ``tip`` frame coincides with the platform ``anchor`` frame (3-D point)."""

    name: str
    tip: str
    anchor: str


@dataclass(frozen=True)
class Actuator:
    """An actuated joint.

    The actuator coordinate is ``q_a = joint value + offset``: a leg length [m] for a
    prismatic actuator, an arm angle [rad] for a revolute one. ``lower``/``upper`` are
    the stroke limits of ``q_a``.
    """

    joint: str
    kind: Literal["prismatic", "revolute"]
    offset: float
    lower: float
    upper: float

    @property
    def unit(self) -> str:
        return "m" if self.kind == "prismatic" else "rad"


@dataclass(frozen=True)
class Leg:
    """One serial leg from the base to a closure tip, with its Pinocchio indices.

    Attributes:
        closure: the closure that ends this leg.
        actuator: index of this leg's actuator in ``Robot.actuators``.
        joint_ids: Pinocchio joint ids from the base to the tip's parent joint.
        tip_frame_id, anchor_frame_id: Pinocchio frame ids of the closure frames.
    """

    closure: Closure
    actuator: int
    joint_ids: tuple[int, ...]
    tip_frame_id: int
    anchor_frame_id: int


@dataclass(frozen=True, eq=False)
class Robot:
    """A parallel robot: URDF tree, loop closures, actuators, workspace.

    Attributes:
        name: robot name from the URDF.
        source: where it was loaded from (a path, or ``bundled:<name>``).
        urdf_xml: the URDF text (tree + ``pkpmp`` block).
        model: the Pinocchio model of the open tree.
        pose_names: pose coordinate names in pose-vector order.
        pose_joint_ids: Pinocchio joint id of each pose coordinate, pose-vector order.
        platform: name of the platform link (the frame whose pose is ``T``).
        closures, actuators, legs: the closed-loop description (legs in actuator order).
        workspace_lower, workspace_upper: ``(n_pose,)`` workspace box [m, rad].
        home_pose: ``(n_pose,)`` home pose [m, rad].
    """

    name: str
    source: str
    urdf_xml: str
    model: pin.Model
    pose_names: tuple[str, ...]
    pose_joint_ids: tuple[int, ...]
    platform: str
    closures: tuple[Closure, ...]
    actuators: tuple[Actuator, ...]
    legs: tuple[Leg, ...]
    workspace_lower: np.ndarray
    workspace_upper: np.ndarray
    home_pose: np.ndarray
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    # --- sizes and index maps -------------------------------------------------------------
    @property
    def n_pose(self) -> int:
        return len(self.pose_names)

    @property
    def n_act(self) -> int:
        return len(self.actuators)

    @property
    def translation_only(self) -> bool:
        return self.n_pose == 3

    @property
    def actuator_kind(self) -> str:
        kinds = {a.kind for a in self.actuators}
        return kinds.pop() if len(kinds) == 1 else "mixed"

    @property
    def stroke_lower(self) -> np.ndarray:
        return np.array([a.lower for a in self.actuators])

    @property
    def stroke_upper(self) -> np.ndarray:
        return np.array([a.upper for a in self.actuators])

    @property
    def actuator_offsets(self) -> np.ndarray:
        return np.array([a.offset for a in self.actuators])

    def _joint_index(self, joint_id: int) -> tuple[int, int]:
        j = self.model.joints[joint_id]
        return j.idx_q, j.idx_v

    @property
    def pose_idx_q(self) -> np.ndarray:
        """Configuration index of each pose coordinate, pose-vector order."""
        return np.array([self._joint_index(j)[0] for j in self.pose_joint_ids])

    @property
    def pose_idx_v(self) -> np.ndarray:
        return np.array([self._joint_index(j)[1] for j in self.pose_joint_ids])

    @property
    def actuator_joint_ids(self) -> tuple[int, ...]:
        return tuple(self.model.getJointId(a.joint) for a in self.actuators)

    @property
    def actuator_idx_q(self) -> np.ndarray:
        return np.array([self._joint_index(j)[0] for j in self.actuator_joint_ids])

    @property
    def actuator_idx_v(self) -> np.ndarray:
        return np.array([self._joint_index(j)[1] for j in self.actuator_joint_ids])

    @property
    def leg_idx_v(self) -> np.ndarray:
        """Velocity indices of every leg joint (actuated and passive), legs in order."""
        return np.array([self._joint_index(j)[1] for leg in self.legs for j in leg.joint_ids])

    @property
    def leg_idx_q(self) -> np.ndarray:
        return np.array([self._joint_index(j)[0] for leg in self.legs for j in leg.joint_ids])

    @property
    def passive_joint_ids(self) -> tuple[int, ...]:
        act = set(self.actuator_joint_ids)
        return tuple(j for leg in self.legs for j in leg.joint_ids if j not in act)

    @property
    def passive_idx_q(self) -> np.ndarray:
        return np.array([self._joint_index(j)[0] for j in self.passive_joint_ids])

    @property
    def characteristic_length(self) -> float:
        """Mean platform-anchor radius [m]: scales rotation columns for conditioning."""
        r = [np.linalg.norm(self.model.frames[leg.anchor_frame_id].placement.translation) for leg in self.legs]
        return float(max(np.mean(r), 1e-3))

    @property
    def geometry_hash(self) -> str:
        """SHA-256 (16 hex digits) of the whole kinematic description, at a resolution of 1e-12.

        Hashed: every joint's name, type, placement and motion subspace at the neutral configuration
        (its axis, whatever its type: ``-x`` and ``(1, 1e-7, 0)`` are both "unaligned" revolutes and
        differ only there), every frame's name and placement, the pose chain and platform, the
        closures, every actuator's joint, offset and stroke, the workspace box and the home pose.
        Numbers are rounded to :data:`HASH_RESOLUTION` (m, rad, unit-axis components), so the hash is
        stable under URDF formatting and separates geometries that differ by more than that.
        """
        if "hash" not in self._cache:
            h = hashlib.sha256()

            def num(x) -> None:
                # + 0.0 turns -0.0 into 0.0, so a rounded-away sign does not change the bytes
                h.update((np.round(np.asarray(x, dtype=float), _HASH_DECIMALS) + 0.0).tobytes())

            data = self.model.createData()
            pin.forwardKinematics(self.model, data, pin.neutral(self.model))
            for j in range(1, self.model.njoints):
                h.update(
                    f"joint:{self.model.names[j]}:{self.model.joints[j].shortname()}:{self.model.parents[j]}".encode()
                )
                num(self.model.jointPlacements[j].homogeneous)
                num(data.joints[j].S)
            for f in self.model.frames:
                h.update(f"frame:{f.name}:{f.parentJoint}".encode())
                num(f.placement.homogeneous)
            h.update(f"pose:{','.join(self.pose_names)}:{self.platform}:{self.pose_joint_ids}".encode())
            for a in self.actuators:
                h.update(f"actuator:{a.joint}:{a.kind}".encode())
                num([a.offset, a.lower, a.upper])
            for c in self.closures:
                h.update(f"closure:{c.name}:{c.tip}:{c.anchor}".encode())
            num(self.workspace_lower)
            num(self.workspace_upper)
            num(self.home_pose)
            self._cache["hash"] = h.hexdigest()[:16]
        return self._cache["hash"]

    def neutral_configuration(self, pose: np.ndarray | None = None) -> np.ndarray:
        """Full Pinocchio configuration with all leg joints at zero and the pose chain at ``pose``."""
        q = pin.neutral(self.model)
        q[self.pose_idx_q] = self.home_pose if pose is None else pose
        return q

    def summary(self) -> str:
        """A few lines describing the robot (used by ``pkpmp check``)."""
        unit = {"prismatic": "mm", "revolute": "deg"}
        scale = {"prismatic": 1e3, "revolute": 180.0 / np.pi}
        lines = [
            f"robot      {self.name}  ({self.source})",
            f"legs       {len(self.legs)} closures, {self.n_act} actuators ({self.actuator_kind}), "
            f"pose {'[x y z]' if self.translation_only else '[x y z roll pitch yaw]'}",
        ]
        for a in self.actuators:
            s, u = scale[a.kind], unit[a.kind]
            lines.append(f"  {a.joint:<16s} stroke {a.lower * s:9.3f} .. {a.upper * s:9.3f} {u}")
        ws = []
        for n, lo, hi in zip(self.pose_names, self.workspace_lower, self.workspace_upper):
            if n in ("x", "y", "z"):
                ws.append(f"{n} {lo * 1e3:.1f}..{hi * 1e3:.1f} mm")
            else:
                ws.append(f"{n} {np.degrees(lo):.1f}..{np.degrees(hi):.1f} deg")
        lines.append("workspace  " + ", ".join(ws))
        return "\n".join(lines)
