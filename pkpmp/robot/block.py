"""The ``<pkpmp>`` block of a URDF: parsed, checked, and completed into one :class:`~pkpmp.robot.Robot`.

Two forms (``docs/robot-format.md``), one construction: a platform on a **virtual pose chain**
(``<pose_chain>``: its pose coordinates are joint values, its legs get a closed form) and **any mechanism**
(``<task>``: an output frame and its coordinates in a reference frame -- several ``<task>`` elements: a stacked
task -- closures between any two frames). Both are read into the same parts -- the outputs
(:class:`~pkpmp.robot.description.Task`), closures, actuators, held joints, a workspace box, (perhaps) a home
and the configuration assembly starts from -- from which :func:`complete` computes, with free functions of
:mod:`pkpmp.robot.inference`, the assembled home, the mobility and what the block did not state, before the
frozen robot is built once.

The XML is checked before Pinocchio sees it, because Pinocchio's URDF parser accepts things that make a
corrupt model and ignores unknown tags (so it never looks at the ``pkpmp`` block).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import pinocchio as pin

from pkpmp.errors import RobotDescriptionError, did_you_mean
from pkpmp.mechanism.analysis import ASSEMBLY_TOL, loop_joints
from pkpmp.mechanism.closures import CLOSURE_ROWS
from pkpmp.mechanism.coordinates import (
    COORDINATE_AXIS,
    POSE_CHAIN_ORDER,
    TASK_COORDINATES,
    TRANSLATIONS,
    coordinate_unit,
)
from pkpmp.mechanism.joints import ONE_DOF, frame_id, joint_kind, set_joint_value
from pkpmp.mechanism.spherical import merge_sphericals
from pkpmp.robot.description import (
    Actuator,
    Closure,
    HeldJoint,
    Inferred,
    Leg,
    Robot,
    Task,
    build_mechanism,
    task_names,
)
from pkpmp.robot.inference import assemble_home, check_mobility, infer_workspace
from pkpmp.robot.source import NO_OPTIONS, JointValue, LoadOptions
from pkpmp.robot.xmltree import (
    UNLIMITED_LIMIT,
    build_urdf_model,
    check_tree,
    find_frame,
    number_attribute,
    parse_xml,
    root_link,
    urdf_limits,
)

__all__ = [
    "BLOCK_ELEMENTS",
    "BLOCK_VERSIONS",
    "COORDINATE_ATTRIBUTES",
    "Parts",
    "complete",
    "parse_robot",
    "read_block",
    "start_configuration",
]

#: the Pinocchio joint type of each pose-chain coordinate: prismatic or revolute along its axis (``PX``, ``RZ``...)
_POSE_JOINT = {c: ("P" if c in TRANSLATIONS else "R") + "XYZ"[COORDINATE_AXIS[c].index(1)] for c in TASK_COORDINATES}

#: what a ``<pkpmp>`` block may contain: element -> its attributes (docs/robot-format.md)
BLOCK_ELEMENTS: dict[str, set[str]] = {
    "pose_chain": {"platform"},
    "task": {"frame", "reference", "coordinates"},
    "closure": {"name", "tip", "anchor", "frame_a", "frame_b", "type", "rows"},
    "actuator": {"joint", "offset", "zero", "min", "max"},
    "hold": {"joint", "value"},
    "home": {"joint", "value"},
    "spherical": {"joints"},
    "limits": {"source"},  # its children: pkpmp.robot.limits.LIMIT_ELEMENTS
}
COORDINATE_ATTRIBUTES: set[str] = {"name", "joint", "min", "max", "home"}  # inside <pose_chain> or <task>


def _check_block_schema(block: ET.Element) -> None:
    """Refuse an element or attribute the block does not know: a typo (``<acuator>``, ``vaule=``) would
    otherwise be ignored and the robot silently built without it."""

    def check(el: ET.Element, where: str, allowed: set[str]) -> None:
        for attr in el.attrib:
            if attr not in allowed:
                raise RobotDescriptionError(f"{where}: unknown attribute {attr!r}; valid: {', '.join(sorted(allowed))}")

    check(block, "<pkpmp>", {"version"})
    for el in block:
        if not isinstance(el.tag, str):  # a comment or processing instruction
            continue
        if el.tag not in BLOCK_ELEMENTS:
            raise RobotDescriptionError(
                f"<pkpmp> block: unknown element <{el.tag}>; valid: " + ", ".join(f"<{t}>" for t in BLOCK_ELEMENTS)
            )
        check(el, f"<{el.tag}>", BLOCK_ELEMENTS[el.tag])
        for child in el:
            if not isinstance(child.tag, str):
                continue
            if el.tag == "limits":
                continue  # checked by pkpmp.robot.limits.read_limits
            if el.tag not in ("pose_chain", "task") or child.tag != "coordinate":
                raise RobotDescriptionError(f"<{el.tag}> cannot contain <{child.tag}>")
            check(child, f"<{el.tag}><coordinate>", COORDINATE_ATTRIBUTES)


@dataclass(frozen=True)
class Parts:
    """What a ``<pkpmp>`` block says, checked, before the robot is completed (:func:`complete`).

    ``workspace_lower``/``workspace_upper`` are NaN and ``home`` is ``None`` where the block does not give
    them; ``inferred`` holds what was inferred while reading (``what -> source``).
    """

    name: str
    source: str
    text: str
    model: pin.Model
    outputs: tuple[Task, ...]
    closures: tuple[Closure, ...]
    actuators: tuple[Actuator, ...]
    legs: tuple[Leg, ...]
    held: tuple[HeldJoint, ...]
    workspace_lower: np.ndarray
    workspace_upper: np.ndarray
    home: np.ndarray | None
    inferred: Mapping[str, str]
    sphericals: tuple[tuple[str, str, str], ...] = ()
    start: Mapping[str, JointValue] = field(default_factory=dict)


def parse_robot(
    text: str,
    source: str = "<string>",
    inferred: Mapping[str, str] | None = None,
    options: LoadOptions = NO_OPTIONS,
) -> Robot:
    """Parse and validate URDF text with a ``pkpmp`` block (see :func:`pkpmp.robot.loader.load_robot`).

    Args:
        text: the URDF text.
        source: where it came from (for messages and :attr:`Robot.source`).
        inferred: notes ``what -> source`` of an importer that wrote the block (reported first).
        options: what the user gives on top of the block (outputs, strokes, home, held joints, workspace).

    Raises:
        RobotDescriptionError: the message names the problem and what would be valid.
    """
    parts = read_block(text, source, options)
    if inferred:
        parts = replace(parts, inferred={**inferred, **parts.inferred})
    return complete(parts)


#: the versions of the ``<pkpmp>`` block this pkpmp reads
BLOCK_VERSIONS = ("1", "2")


def read_block(text: str, source: str, options: LoadOptions = NO_OPTIONS) -> Parts:
    """The checked :class:`Parts` of URDF text with a ``pkpmp`` block, the user's ``options`` applied.

    Raises:
        RobotDescriptionError: the message names the problem and what would be valid.
    """
    root = parse_xml(text, source, "robot", "a URDF file")
    links, joints = check_tree(root)
    blocks = root.findall("pkpmp")
    if not blocks:
        raise RobotDescriptionError(
            f"{source} has no <pkpmp> block: a parallel robot needs its pose chain, closures and "
            "actuators declared (see docs/robot-format.md)"
        )
    if len(blocks) > 1:
        raise RobotDescriptionError(
            f"{source} has {len(blocks)} <pkpmp> blocks; a description has one (merge them: pkpmp would read only "
            "one and ignore the others)"
        )
    block = blocks[0]
    version = block.get("version")
    if version is not None and version not in BLOCK_VERSIONS:
        raise RobotDescriptionError(
            f"<pkpmp version={version!r}>: this pkpmp reads block versions {', '.join(BLOCK_VERSIONS)} "
            "(docs/robot-format.md); a newer pkpmp wrote this file, or the version is a typo"
        )
    _check_block_schema(block)
    text, root, joints = _revolute_actuators(text, root, block, joints, source)
    model = build_urdf_model(text, source)
    name = root.get("name") or Path(source).stem
    task_el = block.find("task")
    if block.find("pose_chain") is None and task_el is not None:
        groups: list[tuple[str, str, str]] = []
        named = {el.get("joint", "") for el in (*block.findall("actuator"), *block.findall("hold"))}
        for el in block.findall("spherical"):
            group = tuple(el.get("joints", "").split())
            if clash := named.intersection(group):
                raise RobotDescriptionError(
                    f"joint {sorted(clash)[0]!r} is an actuator or held, and also in <spherical joints="
                    f"{' '.join(group)!r}>: a spherical joint is passive; name only passive revolutes"
                )
            groups.append(group)  # type: ignore[arg-type]  # merge_sphericals checks there are three
        if groups:
            model, dropped = merge_sphericals(model, groups)
            used = [el.get(k) for el in block.findall("task") for k in ("frame", "reference")]
            used += [el.get(k) for el in block.findall("closure") for k in ("frame_a", "frame_b")]
            if on_ball := next((f for f in used if f in dropped), None):
                raise RobotDescriptionError(
                    f"frame {on_ball!r} is on a link inside a <spherical> triple; after the merge it has no place: "
                    "use a frame after the third joint"
                )
        parts = _mechanism_parts(root, block, model, joints, text, source, name, tuple(groups), options)
    else:
        if options.tasks or options.hold:
            given = "--task" if options.tasks else "--hold"
            raise RobotDescriptionError(
                f"{given}: {source} is a pose-chain robot (<pose_chain>): its task is the pose of its platform and "
                "every joint outside the legs is the pose chain's; --task and --hold are for general mechanisms "
                "(<task>)"
            )
        parts = _pose_chain_parts(root, block, model, links, joints, text, source, name)
    return _with_options(parts, options)


def _pose_chain_parts(
    root: ET.Element,
    block: ET.Element,
    model: pin.Model,
    links: set[str],
    joints: dict[str, ET.Element],
    text: str,
    source: str,
    name: str,
) -> Parts:
    """A platform on a virtual pose chain: its coordinates, legs and workspace."""
    pose_names, pose_joint_ids, platform, lower, upper, home = _parse_pose_chain(block, model, joints)
    closures = _parse_closures(block, model, links)
    actuators = _parse_actuators(block, model, joints)
    n_pose = len(pose_names)
    if len(closures) < n_pose:
        raise RobotDescriptionError(
            f"fewer closures than needed: {len(closures)} closures for a {n_pose}-DoF platform; "
            f"each of the {n_pose} actuated legs needs a <closure> (3-D point constraint)"
        )
    if len(actuators) != n_pose:
        raise RobotDescriptionError(
            f"{len(actuators)} actuators for a {n_pose}-DoF pose; the robot needs exactly "
            f"{n_pose} (one per pose coordinate)"
        )
    legs = _build_legs(model, closures, actuators, pose_joint_ids, platform)
    # Mobility (Gruebler): with the pose fixed, the leg joints must be exactly determined by
    # the 3 point constraints of each closure.
    n_leg_dof = sum(model.joints[j].nv for leg in legs for j in leg.joint_ids)
    if n_leg_dof != 3 * len(closures):
        raise RobotDescriptionError(
            f"{len(closures)} closures impose {3 * len(closures)} constraints but the legs have "
            f"{n_leg_dof} joint DoF; with the pose fixed every leg must be exactly constrained "
            "(3 joint DoF per closed leg, e.g. universal + prismatic, or motor + universal elbow)"
        )
    task = Task(platform, root_link(root), pose_names, pose_joint_ids)
    return Parts(name, source, text, model, (task,), closures, actuators, legs, (), lower, upper, home, {},
                 start=_parse_start(block, model, joints))  # fmt: skip


def complete(parts: Parts) -> Robot:
    """The robot of checked parts: assembled at home, its mobility checked, its workspace and what else the
    block did not state inferred (:mod:`pkpmp.robot.inference`), built once.

    A pose chain's home and workspace are given by the block; the mechanism is assembled there. Any other
    mechanism is assembled from its zero configuration (held joints at their values) and moved to its actuators'
    mid-strokes, or to the task home the block gives; the workspace is sized from the strokes where not given.

    Raises:
        RobotDescriptionError: the mechanism does not assemble, PMP cannot drive it (mobility), home leaves the
            strokes or the workspace.
    """
    p = parts
    model, actuators = p.model, p.actuators
    task = p.outputs[0]
    coordinates = task_names(p.outputs)
    inferred = dict(p.inferred)
    offsets = np.array([a.offset + a.zero for a in actuators])
    mech = build_mechanism(model, p.outputs, p.closures, actuators, p.held, offsets)
    names = [a.joint for a in actuators]
    lower, upper = np.array([a.lower for a in actuators]), np.array([a.upper for a in actuators])
    ws_lo, ws_hi = p.workspace_lower, p.workspace_upper
    q = start_configuration(model, p.start, p.held)
    if task.joints:
        assert p.home is not None  # a pose chain gives its home (checked by _parse_pose_chain)
        q[[model.joints[j].idx_q for j in task.joints]] = p.home
        sol = mech.solve(q, task=p.home, max_iter=50)
        if not sol.residual < ASSEMBLY_TOL:
            raise RobotDescriptionError(
                f"the home pose does not assemble (closure gap {sol.residual:.3g} m): check the anchors and legs"
            )
        home_q, home = sol.q, p.home
        mobility = check_mobility(mech, home_q, names, coordinates)
        _check_home_strokes(mech.actuator_value(home_q), actuators)
    else:
        home_q = assemble_home(mech, [c.name for c in p.closures], (lower + upper) / 2, p.home, q0=q)
        mech.update(home_q)
        # a home the file gives is the definition (reached to Newton's 1e-12): keep it exactly, so that a file
        # written with its inferred home (pkpmp import) hashes like its source
        home = mech.task_value(home_q) if p.home is None else np.array(p.home, dtype=float)
        if p.home is None:
            inferred["home"] = "the mechanism assembled with every actuator at mid-stroke"
        mobility = check_mobility(mech, home_q, names, coordinates)
        _check_home_strokes(mech.actuator_value(home_q), actuators)
        if np.isnan(ws_lo).any() or np.isnan(ws_hi).any():
            ws_lo, ws_hi, how = infer_workspace(mech, home_q, lower, upper, ws_lo, ws_hi, coordinates)
            inferred["workspace"] = how
        if np.any(home < ws_lo) or np.any(home > ws_hi):
            out = [f"{c} {home[i]:.6g} not in {ws_lo[i]:.6g}..{ws_hi[i]:.6g} {coordinate_unit(c)}"
                   for i, c in enumerate(coordinates) if not ws_lo[i] <= home[i] <= ws_hi[i]]  # fmt: skip
            raise RobotDescriptionError(f"the home pose lies outside the workspace box: {'; '.join(out)}")
    robot = Robot(
        name=p.name,
        source=p.source,
        urdf_xml=p.text,
        model=model,
        outputs=p.outputs,
        closures=p.closures,
        actuators=actuators,
        legs=p.legs,
        held=p.held,
        home_q=home_q,
        home_pose=home,
        workspace_lower=ws_lo,
        workspace_upper=ws_hi,
        mobility=mobility,
        inferred=Inferred.of(inferred),
        sphericals=p.sphericals,
    )
    robot.limits  # noqa: B018  # read now, so that a bad <limits> is refused when the file loads
    return robot


def _check_home_strokes(qa_home: np.ndarray, actuators: tuple[Actuator, ...]) -> None:
    """Refuse a home outside the strokes, naming each actuator out, its value and its stroke."""
    out = [(a, v) for a, v in zip(actuators, qa_home) if not a.lower <= v <= a.upper]
    if out:
        scale = {"prismatic": (1e3, "mm"), "revolute": (180 / np.pi, "deg")}
        what = "; ".join(
            f"{a.joint} {v * scale[a.kind][0]:.3f} {scale[a.kind][1]} outside [{a.lower * scale[a.kind][0]:.3f}, "
            f"{a.upper * scale[a.kind][0]:.3f}]"
            for a, v in out
        )
        raise RobotDescriptionError(
            f"the home pose puts the actuators outside their strokes: {what}; give strokes that contain home "
            "(<actuator min max>, --stroke) or another home"
        )


def start_configuration(model: pin.Model, start: Mapping[str, JointValue], held: tuple[HeldJoint, ...]) -> np.ndarray:
    """The configuration assembly starts from: the neutral one, the ``start`` values set (a spherical joint's from
    its roll, pitch, yaw), the held joints at their values."""
    q = pin.neutral(model)
    for jn, value in start.items():
        jid = model.getJointId(jn)
        if isinstance(value, tuple):
            iq = model.joints[jid].idx_q
            q[iq : iq + 4] = pin.Quaternion(pin.rpy.rpyToMatrix(*value)).coeffs()
        else:
            set_joint_value(model, q, jid, value)
    for h in held:
        set_joint_value(model, q, model.getJointId(h.joint), h.value)
    return q


def _parse_pose_chain(
    block: ET.Element, model: pin.Model, joints: dict[str, ET.Element]
) -> tuple[tuple[str, ...], tuple[int, ...], str, np.ndarray, np.ndarray, np.ndarray]:
    chain = block.find("pose_chain")
    if chain is None:
        raise RobotDescriptionError(
            "the pkpmp block has no <pose_chain> (the virtual joints x, y, z[, roll, pitch, yaw] that carry a "
            "platform) and no <task> (any mechanism: an output frame and its coordinates); see docs/robot-format.md"
        )
    coords = chain.findall("coordinate")
    names = tuple(c.get("name", "") for c in coords)
    if names not in (TASK_COORDINATES, TRANSLATIONS):
        raise RobotDescriptionError(
            f"pose chain coordinates are {list(names)}; expected {list(TASK_COORDINATES)} or {list(TRANSLATIONS)} "
            "in that order"
        )
    platform = chain.get("platform")
    if not platform or not model.existBodyName(platform):
        raise RobotDescriptionError(
            "pose_chain platform: "
            + did_you_mean("link", str(platform), (f.name for f in model.frames if f.type == pin.FrameType.BODY))
        )
    ids, lo, hi, home = [], [], [], []
    for c, n in zip(coords, names):
        jn = c.get("joint", "")
        if jn not in joints or not model.existJointName(jn):
            raise RobotDescriptionError(f"pose coordinate {n!r}: " + did_you_mean("joint", jn, joints))
        jid = model.getJointId(jn)
        kind = model.joints[jid].shortname()
        if kind != f"JointModel{_POSE_JOINT[n]}":
            raise RobotDescriptionError(
                f"pose coordinate {n!r}: joint {jn!r} is {kind}; it must be "
                f"{'prismatic' if n in TRANSLATIONS else 'revolute'} about the {_POSE_JOINT[n][1]} axis"
            )
        if not np.allclose(model.jointPlacements[jid].homogeneous, np.eye(4), atol=1e-12):
            raise RobotDescriptionError(
                f"pose joint {jn!r} has a non-identity <origin>; pose-chain joints must have "
                "identity origins so that joint values equal pose coordinates"
            )
        what = f"pose coordinate {n!r}"
        lo.append(number_attribute(c, "min", what))
        hi.append(number_attribute(c, "max", what))
        home.append(number_attribute(c, "home", what))
        if not hi[-1] > lo[-1]:
            raise RobotDescriptionError(f"{what}: workspace max {hi[-1]} must exceed min {lo[-1]}")
        if not lo[-1] <= home[-1] <= hi[-1]:
            raise RobotDescriptionError(f"{what}: home {home[-1]} outside its workspace [{lo[-1]}, {hi[-1]}]")
        ids.append(jid)
    order = POSE_CHAIN_ORDER if len(names) == 6 else TRANSLATIONS
    by_name = dict(zip(names, ids))
    for a, b in zip(order, order[1:]):
        if model.parents[by_name[b]] != by_name[a]:
            raise RobotDescriptionError(
                f"pose chain order: joint of {b!r} must be the child of the joint of {a!r}; the tree "
                f"order must be {' -> '.join(order)} so that R = Rz(yaw) Ry(pitch) Rx(roll)"
            )
    if model.parents[by_name[order[0]]] != 0:
        raise RobotDescriptionError("the pose chain must start at the root (base) link")
    fid = model.getFrameId(platform, pin.FrameType.BODY)
    if model.frames[fid].parentJoint != by_name[order[-1]] or not np.allclose(
        model.frames[fid].placement.homogeneous, np.eye(4), atol=1e-12
    ):
        raise RobotDescriptionError(
            f"platform link {platform!r} must be the child of the last pose joint "
            f"({model.names[by_name[order[-1]]]!r}) with an identity origin"
        )
    return names, tuple(ids), platform, np.array(lo), np.array(hi), np.array(home)


def _body_frames(model: pin.Model) -> list[str]:
    return [f.name for f in model.frames if f.type == pin.FrameType.BODY]


def _parse_closures(block: ET.Element, model: pin.Model, links: set[str]) -> tuple[Closure, ...]:
    out: list[Closure] = []
    for el in block.findall("closure"):
        name = el.get("name", "")
        if any(c.name == name for c in out):
            raise RobotDescriptionError(f"duplicate closure name {name!r}")
        tip, anchor = el.get("tip", ""), el.get("anchor", "")
        for role, fr in (("tip", tip), ("anchor", anchor)):
            if fr not in links or not model.existBodyName(fr):
                raise RobotDescriptionError(
                    f"closure {name!r} {role}: " + did_you_mean("frame", fr, _body_frames(model))
                )
        out.append(Closure(name, tip, anchor))
    if not out:
        raise RobotDescriptionError("the pkpmp block declares no <closure>; a parallel robot needs one per leg")
    return tuple(out)


def _parse_actuators(block: ET.Element, model: pin.Model, joints: dict[str, ET.Element]) -> tuple[Actuator, ...]:
    """A pose-chain robot's actuators: as in the general model, and a leg length is positive."""
    out, _ = _parse_general_actuators(block, model, joints, {})
    for a in out:
        if a.kind == "prismatic" and a.lower <= 0:
            raise RobotDescriptionError(f"actuator {a.joint!r}: leg-length stroke min {a.lower} m must be positive")
    return out


def _build_legs(
    model: pin.Model,
    closures: tuple[Closure, ...],
    actuators: tuple[Actuator, ...],
    pose_joint_ids: tuple[int, ...],
    platform: str,
) -> tuple[Leg, ...]:
    # The last joint of the chain in tree order carries the platform (roll for 6-DoF, z for 3).
    platform_joint = model.frames[model.getFrameId(platform, pin.FrameType.BODY)].parentJoint
    pose_set = set(pose_joint_ids)
    act_ids = {model.getJointId(a.joint): i for i, a in enumerate(actuators)}
    supports = {
        c.name: {
            j for j in model.supports[model.frames[model.getFrameId(c.tip, pin.FrameType.BODY)].parentJoint] if j != 0
        }
        for c in closures
    }
    for a in actuators:
        jid = model.getJointId(a.joint)
        if not any(jid in s for s in supports.values()):
            raise RobotDescriptionError(
                f"actuator {a.joint!r} is not in any loop: no closure's leg passes through it "
                f"(closures: {', '.join(c.name for c in closures)})"
            )
    legs_by_act: dict[int, Leg] = {}
    for c in closures:
        tip_id = model.getFrameId(c.tip, pin.FrameType.BODY)
        anc_id = model.getFrameId(c.anchor, pin.FrameType.BODY)
        if model.frames[anc_id].parentJoint != platform_joint:
            raise RobotDescriptionError(
                f"closure {c.name!r}: anchor {c.anchor!r} must be fixed to the platform link {platform!r}"
            )
        support = [j for j in model.supports[model.frames[tip_id].parentJoint] if j != 0]
        if not support or any(j in pose_set for j in support):
            raise RobotDescriptionError(
                f"closure {c.name!r}: tip {c.tip!r} must be on a leg that hangs from the base, not on "
                "the platform or the pose chain"
            )
        acts = [act_ids[j] for j in support if j in act_ids]
        if len(acts) != 1:
            names = [actuators[i].joint for i in acts]
            raise RobotDescriptionError(
                f"closure {c.name!r}: its leg must contain exactly one actuator, found {names or 'none'}"
            )
        for j in support:
            if model.joints[j].nq != 1 or model.joints[j].nv != 1:
                raise RobotDescriptionError(
                    f"leg joint {model.names[j]!r} is {model.joints[j].shortname()}; leg joints must be "
                    "1-DoF revolute or prismatic (write a universal joint as two revolutes)"
                )
        if acts[0] in legs_by_act:
            raise RobotDescriptionError(
                f"actuator {actuators[acts[0]].joint!r} is in two closures "
                f"({legs_by_act[acts[0]].closure.name!r}, {c.name!r})"
            )
        legs_by_act[acts[0]] = Leg(c, acts[0], tuple(support), tip_id, anc_id)
    return tuple(legs_by_act[i] for i in range(len(actuators)))


def _parse_task(
    el: ET.Element, model: pin.Model, root_link: str
) -> tuple[Task, np.ndarray, np.ndarray, np.ndarray | None]:
    frame = el.get("frame", "")
    find_frame(model, frame, "task frame")
    reference = el.get("reference") or root_link
    find_frame(model, reference, "task reference")
    coords = tuple(el.get("coordinates", "").split())
    bad = [c for c in coords if c not in TASK_COORDINATES]
    if not coords or bad or len(set(coords)) != len(coords):
        raise RobotDescriptionError(
            f"task coordinates {list(coords)}: give distinct names from {' '.join(TASK_COORDINATES)}"
            + (f" ({bad} are not)" if bad else "")
        )
    canonical = tuple(c for c in TASK_COORDINATES if c in coords)
    if coords != canonical:
        raise RobotDescriptionError(f"task coordinates {list(coords)} must be in the order {list(canonical)}")
    lo, hi, home = (np.full(len(coords), np.nan) for _ in range(3))
    for c in el.findall("coordinate"):
        n = c.get("name", "")
        if n not in coords:
            raise RobotDescriptionError(
                f"task coordinate element {n!r} is not one of the task coordinates {list(coords)}"
            )
        i = coords.index(n)
        what = f"task coordinate {n!r}"
        if c.get("min") is not None or c.get("max") is not None:
            lo[i], hi[i] = number_attribute(c, "min", what), number_attribute(c, "max", what)
            if not hi[i] > lo[i]:
                raise RobotDescriptionError(f"{what}: workspace max {hi[i]} must exceed min {lo[i]}")
        if c.get("home") is not None:
            home[i] = number_attribute(c, "home", what)
    if np.isnan(home).any() and not np.isnan(home).all():
        raise RobotDescriptionError("task home: give a home for every task coordinate, or for none (then home is "
                                    "the mechanism assembled at mid-stroke)")  # fmt: skip
    return Task(frame, reference, coords), lo, hi, (None if np.isnan(home).all() else home)


def _parse_general_closures(block: ET.Element, model: pin.Model) -> tuple[Closure, ...]:
    out: list[Closure] = []
    for k, el in enumerate(block.findall("closure")):
        name = el.get("name") or f"closure{k + 1}"
        if any(c.name == name for c in out):
            raise RobotDescriptionError(f"duplicate closure name {name!r}")
        a = el.get("frame_a") or el.get("tip") or ""
        b = el.get("frame_b") or el.get("anchor") or ""
        kind = el.get("type", "3d" if el.get("tip") else None)
        if kind not in ("3d", "6d"):
            raise RobotDescriptionError(
                f'closure {name!r}: type {kind!r} is not supported; give type="3d" (the frame origins coincide) or '
                'type="6d" (the frames coincide)'
            )
        for role, fr in (("frame_a", a), ("frame_b", b)):
            find_frame(model, fr, f"closure {name!r} {role}")
        if a == b:
            raise RobotDescriptionError(f"closure {name!r} joins frame {a!r} to itself")
        valid = CLOSURE_ROWS[: 3 if kind == "3d" else 6]
        rows = tuple(el.get("rows", "").split())
        if el.get("rows") is not None and (not rows or any(r not in valid for r in rows)
                                           or list(rows) != sorted(set(rows), key=valid.index)):  # fmt: skip
            raise RobotDescriptionError(
                f"closure {name!r}: rows={el.get('rows')!r}: give the rows kept, distinct and in the order "
                f"{' '.join(valid)}"
            )
        out.append(Closure(name, a, b, "3d" if kind == "3d" else "6d", () if rows == valid else rows))
    return tuple(out)


def _revolute_actuators(
    text: str, root: ET.Element, block: ET.Element, joints: dict[str, ET.Element], source: str
) -> tuple[str, ET.Element, dict[str, ET.Element]]:
    """The text with every ``continuous`` actuator joint written as a revolute without limits
    (:data:`~pkpmp.robot.xmltree.UNLIMITED_LIMIT`): an actuator coordinate is an angle, not Pinocchio's
    ``(cos, sin)``; its stroke comes from the block or ``--stroke``."""
    names = {el.get("joint") for el in block.findall("actuator")}
    turned = [j for j in root.findall("joint") if j.get("name") in names and j.get("type") == "continuous"]
    if not turned:
        return text, root, joints
    for j in turned:
        j.set("type", "revolute")
        for old in j.findall("limit"):
            j.remove(old)
        j.append(ET.fromstring(UNLIMITED_LIMIT))
    text = ET.tostring(root, encoding="unicode")
    root = parse_xml(text, source, "robot", "a URDF file")
    return text, root, check_tree(root)[1]


def _parse_general_actuators(
    block: ET.Element, model: pin.Model, joints: dict[str, ET.Element], strokes: Mapping[str, tuple[float, float]]
) -> tuple[tuple[Actuator, ...], dict[str, str]]:
    out: list[Actuator] = []
    inferred: dict[str, str] = {}
    for el in block.findall("actuator"):
        jn = el.get("joint", "")
        if jn not in joints or not model.existJointName(jn):
            raise RobotDescriptionError("actuator: " + did_you_mean("joint", jn, joints))
        if any(a.joint == jn for a in out):
            raise RobotDescriptionError(f"joint {jn!r} is declared as an actuator twice")
        jid = model.getJointId(jn)
        kind = joint_kind(model, jid)
        if kind == "mimic":
            raise RobotDescriptionError(f"actuator {jn!r} is a <mimic> joint; actuate its primary joint instead")
        if kind not in ("prismatic", "revolute"):
            raise RobotDescriptionError(
                f"actuator joint {jn!r} is {model.joints[jid].shortname()}; an actuator is a prismatic or revolute "
                "joint with limits (a continuous joint needs a stroke: write it as a revolute with <limit lower upper>)"
            )
        what = f"actuator {jn!r}"
        offset = number_attribute(el, "offset", what) if el.get("offset") is not None else 0.0
        zero = number_attribute(el, "zero", what) if el.get("zero") is not None else 0.0
        if el.get("min") is not None or el.get("max") is not None:
            lo, hi = number_attribute(el, "min", what), number_attribute(el, "max", what)
        elif jn in strokes:
            lo, hi = strokes[jn]
        else:
            lim = urdf_limits(joints, jn)
            if lim is None:
                raise RobotDescriptionError(
                    f"{what} has no stroke: give min and max in the pkpmp block or --stroke {jn}=MIN:MAX (its URDF "
                    "joint has no usable <limit lower upper>: a continuous joint has none)"
                )
            lo, hi = lim[0] + offset + zero, lim[1] + offset + zero
            inferred[f"stroke {jn}"] = "the URDF joint limits"
        if not hi > lo:
            raise RobotDescriptionError(f"{what}: stroke max {hi} must be greater than min {lo} (non-positive stroke)")
        out.append(Actuator(jn, kind, offset, lo, hi, zero))
    if not out:
        raise RobotDescriptionError("the pkpmp block declares no <actuator>")
    return tuple(out), inferred


def _loop_joints(model: pin.Model, closures: tuple[Closure, ...]) -> set[int]:
    """Joints on the tree path between the two frames of some closure (the joints of the loops)."""
    return loop_joints(model, [(frame_id(model, c.frame_a), frame_id(model, c.frame_b)) for c in closures])


def _parse_held(
    block: ET.Element,
    model: pin.Model,
    joints: dict[str, ET.Element],
    closures: tuple[Closure, ...],
    actuators: tuple[Actuator, ...],
    given: Mapping[str, float],
) -> tuple[tuple[HeldJoint, ...], dict[str, str]]:
    """Joints held at a value: the ones the block names, and every moving joint outside the loops
    that is not actuated (at 0, reported)."""
    held, inferred = {}, {}
    for el in block.findall("hold"):
        jn = el.get("joint", "")
        if jn not in joints or not model.existJointName(jn):
            raise RobotDescriptionError("hold: " + did_you_mean("joint", jn, joints))
        if joint_kind(model, model.getJointId(jn)) not in ONE_DOF:
            raise RobotDescriptionError(
                f"hold joint {jn!r} is {model.joints[model.getJointId(jn)].shortname()}; only 1-DoF joints (revolute, "
                "continuous, prismatic) can be held at a value"
            )
        held[jn] = number_attribute(el, "value", f"hold {jn!r}") if el.get("value") is not None else 0.0
    for jn, value in given.items():  # --hold: on top of the block's
        if not model.existJointName(jn):
            raise RobotDescriptionError("hold: " + did_you_mean("joint", jn, joints))
        if joint_kind(model, model.getJointId(jn)) not in ONE_DOF:
            raise RobotDescriptionError(f"hold joint {jn!r}: only 1-DoF joints (revolute, continuous, prismatic) "
                                        "can be held at a value")  # fmt: skip
        held[jn] = float(value)
    loops = _loop_joints(model, closures)
    actuated = {a.joint for a in actuators}
    for a in actuators:
        if a.joint in held:
            raise RobotDescriptionError(f"joint {a.joint!r} is both an actuator and held")
    for j in range(1, model.njoints):
        n = model.names[j]
        if j not in loops and n not in actuated and n not in held and model.joints[j].nv > 0:
            if joint_kind(model, j) not in ONE_DOF:
                raise RobotDescriptionError(
                    f"joint {n!r} ({model.joints[j].shortname()}) is outside every loop and not actuated; pkpmp "
                    "holds such joints at a value, which needs a 1-DoF joint: actuate it or make it fixed"
                )
            held[n] = 0.0
            inferred[f"held {n}"] = (
                "outside every loop and not actuated: held at 0 (<hold joint=... value=...> to change)"
            )
    return tuple(HeldJoint(n, v) for n, v in held.items()), inferred


def _mechanism_parts(
    root: ET.Element,
    block: ET.Element,
    model: pin.Model,
    joints: dict[str, ET.Element],
    text: str,
    source: str,
    name: str,
    sphericals: tuple[tuple[str, str, str], ...],
    options: LoadOptions,
) -> Parts:
    """The general model: outputs and their task coordinates, closures between any two frames."""
    task_els = block.findall("task")
    if options.tasks:  # the user's outputs replace the block's: FRAME:COORDS each (no inference here)
        if missing := next((f for f, c in options.tasks if c is None), None):
            raise RobotDescriptionError(
                f"task {missing!r}: give its coordinates (--task {missing}:x,y,z...) for a pkpmp file; FRAME alone is "
                "for descriptions pkpmp imports, which infer them"
            )
        task_els = [ET.Element("task", frame=f, coordinates=" ".join(c or ())) for f, c in options.tasks]
    parsed = [_parse_task(el, model, root_link(root)) for el in task_els]
    frames = [t.frame for t, *_ in parsed]
    if len(set(frames)) != len(frames):
        raise RobotDescriptionError(f"outputs {frames}: each output frame once (a stacked task has distinct outputs)")
    outputs = tuple(t for t, *_ in parsed)
    ws_lo = np.concatenate([lo for _, lo, _, _ in parsed])
    ws_hi = np.concatenate([hi for _, _, hi, _ in parsed])
    homes = [h for *_, h in parsed]
    if any(h is None for h in homes) and not all(h is None for h in homes):
        raise RobotDescriptionError("task home: give a home for every output's coordinates, or for none")
    task_home = None if homes[0] is None else np.concatenate([h for h in homes if h is not None])
    closures = _parse_general_closures(block, model)
    actuators, inferred = _parse_general_actuators(block, model, joints, options.strokes)
    n_task = len(ws_lo)
    if len(actuators) < n_task:
        raise RobotDescriptionError(
            f"{len(actuators)} actuators for {n_task} task coordinates {list(task_names(outputs))}: "
            "a mechanism needs at least one actuator per task coordinate"
        )
    held, held_inferred = _parse_held(block, model, joints, closures, actuators, options.hold)
    inferred.update(held_inferred)
    return Parts(name, source, text, model, outputs, closures, actuators, (), held, ws_lo, ws_hi, task_home, inferred,
                 sphericals, start=_parse_start(block, model, joints))  # fmt: skip


def _parse_start(block: ET.Element, model: pin.Model, joints: dict[str, ET.Element]) -> dict[str, JointValue]:
    """``<home joint=... value=...>``: the configuration assembly starts from (a spherical joint's value is its
    roll, pitch, yaw)."""
    out: dict[str, JointValue] = {}
    for el in block.findall("home"):
        jn = el.get("joint", "")
        if not model.existJointName(jn):
            raise RobotDescriptionError("<home>: " + did_you_mean("joint", jn, [*joints, *model.names[1:]]))
        try:
            values = [float(v) for v in el.get("value", "").split()]
        except ValueError as e:
            raise RobotDescriptionError(f"<home joint={jn!r}>: value={el.get('value')!r} is not numbers") from e
        kind = joint_kind(model, model.getJointId(jn))
        want = 3 if kind == "spherical" else 1
        if len(values) != want or not np.all(np.isfinite(values)):
            raise RobotDescriptionError(
                f"<home joint={jn!r}>: give {'roll pitch yaw [rad]' if want == 3 else 'one finite value [m or rad]'} "
                f"for this {kind} joint, got {el.get('value')!r}"
            )
        out[jn] = (values[0], values[1], values[2]) if want == 3 else values[0]
    return out


def _with_options(parts: Parts, options: LoadOptions) -> Parts:
    """The user's strokes, workspace and start values applied on top of the block's (checked against it)."""
    p = parts
    model = p.model
    actuators = list(p.actuators)
    inferred = dict(p.inferred)
    for jn, (lo, hi) in options.strokes.items():
        k = next((i for i, a in enumerate(actuators) if a.joint == jn), None)
        if k is None:
            raise RobotDescriptionError(
                f"stroke given for {jn!r}, which is not an actuator ({', '.join(a.joint for a in actuators)})"
            )
        actuators[k] = replace(actuators[k], lower=lo, upper=hi)
        inferred[f"stroke {jn}"] = "given"
    ws_lo, ws_hi = p.workspace_lower.copy(), p.workspace_upper.copy()
    names = task_names(p.outputs)
    for coord, (lo, hi) in options.workspace.items():
        if coord not in names:
            raise RobotDescriptionError(f"workspace given for {coord!r}; the task coordinates are {', '.join(names)}")
        ws_lo[names.index(coord)], ws_hi[names.index(coord)] = lo, hi
    start = dict(p.start)
    for jn, value in options.home.items():
        if not model.existJointName(jn):
            raise RobotDescriptionError("home: " + did_you_mean("joint", jn, model.names[1:]))
        start[jn] = value
    if options.home:
        inferred["start"] = "the configuration given (--home), then assembled"
    return replace(p, actuators=tuple(actuators), workspace_lower=ws_lo, workspace_upper=ws_hi, start=start,
                   inferred=inferred)  # fmt: skip
