"""What a loaded robot is: the Pinocchio tree plus the closed-loop facts URDF cannot say.

:class:`Robot` is built by :func:`pkpmp.robot.loader.load_robot`; it holds the Pinocchio model
(ground truth for every kinematic quantity), the **task** (the coordinates of an output frame in a
reference frame that PMP moves: a subset of ``[x, y, z, roll, pitch, yaw]``), the loop closures
(3-D points or 6-D frames between any two frames), the actuators, the joints held outside the
loops, the assembled home configuration and the workspace box, with the index maps that the
kinematics backends need. Platform robots written with a virtual pose chain also have ``legs``
(the closed form needs them); their pose chain is a task like any other, whose coordinates are the
values of the chain's joints (:attr:`Task.joints`). Everything here is in SI units.

A :class:`Robot` is built once, complete (the loader computes its home, mobility, inferred values and
workspace first) and never changed; what other layers derive from it they cache themselves, keyed by it.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from functools import cached_property
from typing import Literal

import numpy as np
import pinocchio as pin

from pkpmp.mechanism.closures import CLOSURE_ROWS, ClosureSpec
from pkpmp.mechanism.coordinates import TASK_COORDINATES, angular_mask, is_angular, pose_vector
from pkpmp.mechanism.joints import frame_id, joint_kind
from pkpmp.mechanism.mechanism import Mechanism, Mobility, Output
from pkpmp.mechanism.spherical import spherical_candidates
from pkpmp.robot.limits import RobotLimits, read_limits

__all__ = [
    "HASH_RESOLUTION",
    "Actuator",
    "Closure",
    "HeldJoint",
    "Inferred",
    "Leg",
    "Robot",
    "Task",
    "build_mechanism",
    "task_names",
]

#: resolution of :attr:`Robot.geometry_hash` [m, rad, unit-axis components]
HASH_RESOLUTION = 1e-12
_HASH_DECIMALS = 12


@dataclass(frozen=True)
class Closure:
    """A loop closure between two frames (links, joints or fixed frames of the tree).

    ``kind`` ``"3d"``: the frame origins coincide (a point constraint: a spherical joint, 3 equations);
    ``"6d"``: the frames coincide (a weld, 6 equations). ``rows``: the equations kept, when not all
    (:data:`~pkpmp.mechanism.closures.CLOSURE_ROWS`: an over-constrained loop drawn by CAD). In a platform
    description ``frame_a`` is the leg's tip and ``frame_b`` the platform anchor (``tip`` and ``anchor``).
    """

    name: str
    frame_a: str
    frame_b: str
    kind: Literal["3d", "6d"] = "3d"
    rows: tuple[str, ...] = ()  # the rows kept (names of CLOSURE_ROWS, in order); empty: all

    @property
    def tip(self) -> str:
        return self.frame_a

    @property
    def anchor(self) -> str:
        return self.frame_b


@dataclass(frozen=True)
class Task:
    """What PMP moves: ``coordinates`` (a subset of ``x y z roll pitch yaw``, in that order) of the
    ``frame`` expressed in the ``reference`` frame, ``R = Rz(yaw) Ry(pitch) Rx(roll)``.

    ``joints``: for a platform on a virtual pose chain, the Pinocchio ids of the chain's joints in task
    order, whose values *are* the task coordinates; empty for a task read off the frames.
    """

    frame: str
    reference: str
    coordinates: tuple[str, ...]
    joints: tuple[int, ...] = ()


@dataclass(frozen=True)
class Inferred(Mapping[str, str]):
    """What a description did not state and pkpmp inferred: ``what -> source`` in the order found (printed
    by ``pkpmp check``), e.g. ``"home" -> "the mechanism assembled with every actuator at mid-stroke"``."""

    notes: tuple[tuple[str, str], ...] = ()

    @classmethod
    def of(cls, notes: Mapping[str, str]) -> Inferred:
        return cls(tuple((str(k), str(v)) for k, v in notes.items()))

    def __getitem__(self, what: str) -> str:
        for k, v in self.notes:
            if k == what:
                return v
        raise KeyError(what)

    def __iter__(self) -> Iterator[str]:
        return (k for k, _ in self.notes)

    def __len__(self) -> int:
        return len(self.notes)


@dataclass(frozen=True)
class HeldJoint:
    """A joint outside every loop, held at ``value`` [m or rad] (e.g. a yaw joint under the base)."""

    joint: str
    value: float


@dataclass(frozen=True)
class Actuator:
    """An actuated joint.

    The actuator coordinate is ``q_a = joint value + offset + zero``: a leg length [m] for a
    prismatic actuator, an arm angle [rad] for a revolute one. ``offset`` belongs to the
    geometry (a leg's pivot-to-tip distance at zero extension); ``zero`` is the encoder's
    zero error found by calibration (what the drive reports minus what the geometry says).
    ``lower``/``upper`` are the stroke limits of ``q_a``.
    """

    joint: str
    kind: Literal["prismatic", "revolute"]
    offset: float
    lower: float
    upper: float
    zero: float = 0.0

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
        outputs: what PMP moves: one output (for a pose-chain robot: the platform in the base, its pose
            coordinates, the chain's joints) or several (a quadruped's feet), their coordinates stacked
            into the task vector in this order.
        closures, actuators, legs: the closed-loop description (legs in actuator order; only platform robots
            on a pose chain have legs).
        held: joints outside the loops held at a value.
        home_q: ``(nq,)`` the assembled configuration at home.
        home_pose: ``(n_pose,)`` home pose [m, rad].
        workspace_lower, workspace_upper: ``(n_pose,)`` workspace box [m, rad].
        mobility: degree-of-freedom counts at home (:meth:`pkpmp.mechanism.Mechanism.mobility`).
        inferred: what the description did not state and was inferred, ``what -> source``
            (printed by ``pkpmp check``).
        sphericals: the revolute triples merged into spherical joints (``<spherical>``), URDF names.
    """

    name: str
    source: str
    urdf_xml: str
    model: pin.Model
    outputs: tuple[Task, ...]
    closures: tuple[Closure, ...]
    actuators: tuple[Actuator, ...]
    legs: tuple[Leg, ...]
    held: tuple[HeldJoint, ...]
    home_q: np.ndarray
    home_pose: np.ndarray
    workspace_lower: np.ndarray
    workspace_upper: np.ndarray
    mobility: Mobility
    inferred: Inferred = Inferred()
    sphericals: tuple[tuple[str, str, str], ...] = ()

    # --- the task ------------------------------------------------------------------------------
    @property
    def task(self) -> Task:
        """The (first) output: the only one unless the task is stacked (:attr:`outputs`)."""
        return self.outputs[0]

    @property
    def pose_names(self) -> tuple[str, ...]:
        """Task coordinate names in task-vector order: an output's coordinates, or for a stacked task every
        output's as ``FRAME.COORD``."""
        return task_names(self.outputs)

    @property
    def pose_joint_ids(self) -> tuple[int, ...]:
        """Pinocchio joint id of each pose coordinate of a virtual pose chain, task order; empty otherwise."""
        return self.task.joints

    @property
    def platform(self) -> str:
        """The output frame (the frame whose pose is ``T``): ``task.frame``."""
        return self.task.frame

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
    def angular_coordinates(self) -> np.ndarray:
        """``(n_pose,)`` bool: which task coordinates are angles (roll, pitch, yaw) [rad], the others lengths [m]."""
        return angular_mask(self.pose_names)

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
        return np.array([a.offset + a.zero for a in self.actuators])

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
    def held_joint_ids(self) -> tuple[int, ...]:
        return tuple(self.model.getJointId(h.joint) for h in self.held)

    @property
    def passive_joint_ids(self) -> tuple[int, ...]:
        """Joints that move but are neither actuated, nor pose chain, nor held: legs' passive joints
        (in leg order for a platform robot, in tree order otherwise)."""
        fixed = set(self.actuator_joint_ids) | set(self.pose_joint_ids) | set(self.held_joint_ids)
        order = [j for leg in self.legs for j in leg.joint_ids] if self.legs else range(1, self.model.njoints)
        return tuple(j for j in order if j not in fixed and self.model.joints[j].nv > 0)

    @property
    def passive_idx_q(self) -> np.ndarray:
        return np.array([self._joint_index(j)[0] for j in self.passive_joint_ids])

    @property
    def ball_joints(self) -> tuple[str, ...]:
        """The ball joints: every 3-D closure (by closure name) and every passive spherical joint (by joint name)."""
        closures = tuple(c.name for c in self.closures if c.kind == "3d")
        spherical = tuple(
            self.model.names[j] for j in self.passive_joint_ids if joint_kind(self.model, j) == "spherical"
        )
        return closures + spherical

    @cached_property
    def limits(self) -> RobotLimits:
        """Every safety limit of the description and where it comes from (:mod:`pkpmp.robot.limits`)."""
        kinds = {"revolute": "revolute", "continuous": "revolute", "prismatic": "prismatic"}
        passive = tuple(
            (self.model.names[j], kinds[kind])
            for j in self.passive_joint_ids
            if (kind := joint_kind(self.model, j)) in kinds
        )
        merged = {n: group[-1] for group in self.sphericals for n in group}
        return read_limits(self.urdf_xml, passive, self.ball_joints, tuple(a.joint for a in self.actuators), merged)

    def frame_id(self, name: str) -> int:
        """Pinocchio frame id of a link, joint or fixed frame (a link first when names collide)."""
        return frame_id(self.model, name)

    def build_mechanism(self, model: pin.Model | None = None, offsets: np.ndarray | None = None) -> Mechanism:
        """A new :class:`~pkpmp.mechanism.Mechanism` (closure equations and task map) with its own ``pin.Data``:
        one per user, as ``pin.Data`` is not shareable between threads or solvers.

        ``model`` and ``offsets`` replace the robot's Pinocchio model (same joints and frames, other
        placements: a calibration's trial geometry) and actuator offsets."""
        return build_mechanism(
            self.model if model is None else model,
            self.outputs,
            self.closures,
            self.actuators,
            self.held,
            self.actuator_offsets if offsets is None else offsets,
        )

    @cached_property
    def output_home_pose(self) -> np.ndarray:
        """``(6,)`` the output frame's full pose ``[x y z roll pitch yaw]`` in the reference frame at home."""
        if self.pose_joint_ids and self.n_pose == 6:
            return np.array(self.home_pose, dtype=float)
        data = self.model.createData()
        pin.framesForwardKinematics(self.model, data, self.home_q)
        full = pose_vector(
            data.oMf[self.frame_id(self.task.reference)].inverse() * data.oMf[self.frame_id(self.task.frame)]
        )
        if self.pose_joint_ids:  # a translation-only platform: its own coordinates, orientation fixed
            full[[TASK_COORDINATES.index(c) for c in self.pose_names]] = self.home_pose
        return full

    @property
    def home_q_a(self) -> np.ndarray:
        """``(n_act,)`` actuator coordinates at home [m or rad]."""
        return self.home_q[self.actuator_idx_q] + self.actuator_offsets

    @cached_property
    def characteristic_length(self) -> float:
        """Mean distance of the closure points from the output frame at home [m]: scales rotation
        columns for conditioning (the platform-anchor radius of a Stewart platform)."""
        data = self.model.createData()
        pin.framesForwardKinematics(self.model, data, self.home_q)
        outs = [data.oMf[self.frame_id(o.frame)].translation for o in self.outputs]
        # each closure point's distance from its nearest output (one output: from it)
        r = [
            min(np.linalg.norm(data.oMf[self.frame_id(c.frame_b)].translation - p) for p in outs) for c in self.closures
        ]
        return float(max(np.mean(r) if r else 0.0, 1e-3))

    @cached_property
    def geometry_hash(self) -> str:
        """SHA-256 (16 hex digits) of the whole kinematic description, at a resolution of 1e-12.

        Hashed: every joint's name, type, placement and motion subspace at the neutral configuration
        (its axis, whatever its type: ``-x`` and ``(1, 1e-7, 0)`` are both "unaligned" revolutes and
        differ only there), every frame's name and placement, the pose chain and platform (or the
        task), the closures and their kind, the held joints and their values, every actuator's joint,
        offset and stroke, the workspace box and the home pose.
        Numbers are rounded to :data:`HASH_RESOLUTION` (m, rad, unit-axis components), so the hash is
        stable under URDF formatting and separates geometries that differ by more than that.
        """
        h = hashlib.sha256()

        def num(x: object) -> None:
            # + 0.0 turns -0.0 into 0.0, so a rounded-away sign does not change the bytes
            h.update((np.round(np.asarray(x, dtype=float), _HASH_DECIMALS) + 0.0).tobytes())

        data = self.model.createData()
        pin.forwardKinematics(self.model, data, pin.neutral(self.model))
        for j in range(1, self.model.njoints):
            h.update(f"joint:{self.model.names[j]}:{self.model.joints[j].shortname()}:{self.model.parents[j]}".encode())
            num(self.model.jointPlacements[j].homogeneous)
            num(data.joints[j].S)
        for f in self.model.frames:
            h.update(f"frame:{f.name}:{f.parentJoint}".encode())
            num(f.placement.homogeneous)
        h.update(f"pose:{','.join(self.pose_names)}:{self.platform}:{self.pose_joint_ids}".encode())
        for a in self.actuators:
            h.update(f"actuator:{a.joint}:{a.kind}".encode())
            num([a.offset, a.lower, a.upper] + ([a.zero] if a.zero else []))
        for c in self.closures:  # a 3-D closure hashes as before the general model (checkpoints stay valid)
            h.update(f"closure:{c.name}:{c.tip}:{c.anchor}{'' if c.kind == '3d' else ':' + c.kind}".encode())
            if c.rows:
                h.update(f"rows:{','.join(c.rows)}".encode())
        if not self.pose_joint_ids:
            for o in self.outputs:  # one output hashes as before stacked tasks
                h.update(f"task:{o.frame}:{o.reference}:{','.join(o.coordinates)}".encode())
        for held in self.held:
            h.update(f"held:{held.joint}".encode())
            num(held.value)
        num(self.workspace_lower)
        num(self.workspace_upper)
        num(self.home_pose)
        return h.hexdigest()[:16]

    def neutral_configuration(self, pose: np.ndarray | None = None) -> np.ndarray:
        """Full Pinocchio configuration with all leg joints at zero and the pose chain at ``pose``."""
        q = pin.neutral(self.model)
        q[self.pose_idx_q] = self.home_pose if pose is None else pose
        return q

    def summary(self) -> str:
        """A few lines describing the robot, with every inferred value and its source (``pkpmp check``)."""
        unit = {"prismatic": "mm", "revolute": "deg"}
        scale = {"prismatic": 1e3, "revolute": 180.0 / np.pi}
        kinds = {k: sum(c.kind == k for c in self.closures) for k in ("3d", "6d")}
        chain = " (a virtual pose chain)" if self.pose_joint_ids else ""
        lines = [f"robot      {self.name}  ({self.source})"]
        lines += [
            f"task       [{' '.join(o.coordinates)}] of frame {o.frame!r} in {o.reference!r}{chain}"
            for o in self.outputs
        ]
        lines += [
            f"closures   {len(self.closures)} ({kinds['3d']} x 3-D point, {kinds['6d']} x 6-D frame)"
            + (f"; {len(self.legs)} platform legs" if self.legs else ""),
            f"actuators  {self.n_act} ({self.actuator_kind})",
        ]
        for a in self.actuators:
            s, u = scale[a.kind], unit[a.kind]
            lines.append(f"  {a.joint:<16s} stroke {a.lower * s:9.3f} .. {a.upper * s:9.3f} {u}")
        mob = self.mobility
        lines.append(
            f"mobility   {mob.mobility} DoF with the closures: {mob.actuated} actuated, {mob.task} task "
            f"coordinates, {mob.idle} idle (closure rank {mob.closure_rank} of {mob.closure_rows} rows)"
        )
        for h in self.held:
            lines.append(f"held       {h.joint} at {h.value:g}")
        if self.sphericals:
            lines.append(f"spherical  {len(self.sphericals)} revolute triples merged into spherical joints")
        if not self.pose_joint_ids and (found := spherical_candidates(self.model)):
            lines.append(
                f"note       {len(found)} chains of three revolutes meet in a point (first: {' '.join(found[0])}); "
                'declaring them <spherical joints="a b c"/> removes their gimbal singularities'
            )

        def value(n: str, v: float) -> str:
            return f"{np.degrees(v):.1f} deg" if is_angular(n) else f"{v * 1e3:.1f} mm"

        ws = [f"{n} {value(n, lo)}..{value(n, hi)}" for n, lo, hi in zip(self.pose_names, self.workspace_lower,
                                                                           self.workspace_upper)]  # fmt: skip
        lines.append("workspace  " + ", ".join(ws))
        lines.append("home       " + ", ".join(f"{n} {value(n, v)}" for n, v in zip(self.pose_names, self.home_pose)))
        for what, source in self.inferred.items():
            lines.append(f"inferred   {what}: {source}")
        return "\n".join(lines)


def task_names(outputs: tuple[Task, ...]) -> tuple[str, ...]:
    """The task vector's coordinate names: one output's coordinates, or ``FRAME.COORD`` of each output of a
    stacked task."""
    if len(outputs) == 1:
        return outputs[0].coordinates
    return tuple(f"{o.frame}.{c}" for o in outputs for c in o.coordinates)


def build_mechanism(
    model: pin.Model,
    outputs: tuple[Task, ...],
    closures: tuple[Closure, ...],
    actuators: tuple[Actuator, ...],
    held: tuple[HeldJoint, ...],
    offsets: np.ndarray,
) -> Mechanism:
    """The :class:`~pkpmp.mechanism.Mechanism` of a description's parts (the loader's, before the
    :class:`Robot` exists, and :meth:`Robot.build_mechanism`)."""
    specs = tuple(
        ClosureSpec(
            frame_id(model, c.frame_a), frame_id(model, c.frame_b), c.kind, tuple(CLOSURE_ROWS.index(r) for r in c.rows)
        )  # fmt: skip
        for c in closures
    )
    chain = outputs[0].joints if len(outputs) == 1 else ()
    return Mechanism(
        model,
        specs,
        tuple(model.getJointId(a.joint) for a in actuators),
        offsets,
        held_joints=tuple(model.getJointId(h.joint) for h in held),
        task_joints=chain,
        outputs=()
        if chain
        else tuple(
            Output(
                frame_id(model, o.frame),
                frame_id(model, o.reference),
                tuple(TASK_COORDINATES.index(c) for c in o.coordinates),
            )
            for o in outputs
        ),  # fmt: skip
    )
