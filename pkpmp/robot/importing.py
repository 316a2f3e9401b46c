"""From a description written for another tool to a pkpmp robot: what the source says, what is inferred.

An importer (:mod:`pkpmp.robot.closure_yaml` for URDF + closure YAML, :mod:`pkpmp.robot.mjcf` for MJCF)
reads its source into an :class:`~pkpmp.robot.source.ImportSource`: a URDF tree, the loop closures, the
actuated joints and the ball joints. :func:`build_pkpmp_text` completes it into a pkpmp-format URDF -- the
tree unchanged, a ``<pkpmp>`` block with every inferred value, each with an XML comment saying where it
came from -- which the ordinary loader then reads. Loading a source and loading the file ``pkpmp import``
writes from it are therefore the same computation on the same text.

What the source does not say, and the rule for it (each reported by ``pkpmp check``):

- **ball joints**: chains of three revolutes whose axes meet in a point, joined by massless links (below
  :data:`MASSLESS_KG`), become one spherical joint (the Gepetto loader's rule), unless a closure or the
  task is on an intermediate link;
- **assembly**: the closures are closed by Newton from the zero configuration (in general open by tens of
  centimetres): every other inference is made at that assembled configuration;
- **task frame** (unless given): the deepest link that ends the tree on a fixed joint, moves with the
  actuators and is not a closure frame (an ``effector`` or ``foot`` marker); without one, the link on which
  the most closures end (a platform);
- **task coordinates** (unless given): of ``x y z roll pitch yaw`` in that order, each one that the
  actuators move independently of the ones before (greedy rank), as many as there are independent
  actuators;
- **task reference**: the root link; with angles in the task, its axes turned by the quarter turns nearest
  the output frame at home (a ``task_axes`` link), so that roll, pitch and yaw start near 0 -- CAD frames often
  sit at pitch 90 deg, the rpy singularity, or at roll 180 deg, the wrap;
- **strokes** (unless given or in the URDF ``<limit>``): a default of :data:`STROKE_HALF` either side of the
  assembled value, moved where ``J_inv`` is better conditioned when the drawing is near a singularity
  (:func:`_better_centre`);
- **home** and **workspace**: as for any pkpmp mechanism (:mod:`pkpmp.robot.inference`).
"""

from __future__ import annotations

import itertools
import re
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np
import pinocchio as pin

from pkpmp.errors import RobotDescriptionError, did_you_mean
from pkpmp.mechanism.analysis import (
    ASSEMBLY_TOL,
    closure_null_space,
    continuation,
    independent_actuators,
    loop_joints,
    moving_joints,
)
from pkpmp.mechanism.closures import CLOSURE_ROWS, ClosureSpec
from pkpmp.mechanism.coordinates import ANGULAR, TASK_COORDINATES, TRANSLATIONS, angular_mask
from pkpmp.mechanism.joints import ONE_DOF, frame_id, joint_kind, joint_values
from pkpmp.mechanism.linalg import independent_rows, inverse_condition_number
from pkpmp.mechanism.mechanism import Mechanism, Output
from pkpmp.mechanism.spherical import merge_sphericals, merged_start, spherical_candidates
from pkpmp.robot.block import start_configuration
from pkpmp.robot.description import HeldJoint
from pkpmp.robot.inference import worst_closure
from pkpmp.robot.source import CAD_TOLERANCE, NO_OPTIONS, ImportSource, JointValue, LoadOptions
from pkpmp.robot.xmltree import (
    UNLIMITED_LIMIT,
    build_urdf_model,
    check_tree,
    find_frame,
    joint_link,
    parse_xml,
    root_link,
    urdf_limits,
    xml_comment,
)

__all__ = ["MASSLESS_KG", "STROKE_HALF", "build_pkpmp_text"]

#: a link lighter than this joins the revolutes of a ball joint (CAD exports write 1e-9 kg) [kg]
MASSLESS_KG = 1e-6
#: half-stroke of an actuator without limits: revolute [rad], prismatic [m]
STROKE_HALF = {"revolute": 0.25, "prismatic": 0.02}
#: step and largest move of the centre of a default stroke from the assembled value [rad, m]
CENTRE_STEP = {"revolute": 0.1, "prismatic": 0.005}
CENTRE_SHIFT = {"revolute": 1.0, "prismatic": 0.025}


def _auto_sphericals(model: pin.Model, src: ImportSource, used_frames: set[str]) -> list[tuple[str, str, str]]:
    """Revolute triples in a loop meeting in a point, joined by massless links, carrying no motor nor used
    frame."""
    groups = list(src.sphericals)
    taken = {n for g in groups for n in g}
    loops = loop_joints(model, [(frame_id(model, a), frame_id(model, b)) for a, b, _ in src.closures])
    for group in spherical_candidates(model):
        if taken.intersection(group) or set(src.motors).intersection(group):
            continue
        ids = [model.getJointId(n) for n in group]
        if not loops.issuperset(ids):
            continue
        if any(model.inertias[j].mass > MASSLESS_KG for j in ids[:2]):
            continue
        on_link = {f.name for f in model.frames if f.parentJoint in ids[:2]}
        if on_link & used_frames:
            continue
        groups.append(group)
        taken.update(group)
    return groups


def _task_frame_rule(model: pin.Model, root: ET.Element, src: ImportSource, moving: set[int]) -> tuple[str, str]:
    """The output frame by the module's rule, and the rule's statement for the report: a platform (the moving
    body on which two or more closures end), else the deepest marker (a link ending the tree on a fixed joint
    that moves and is not a closure frame, not beyond a motor outside the loops: an antenna's tip is not the
    output), else the body on which the most closures end."""
    parents = {joint_link(j, "child"): j for j in root.findall("joint")}
    has_child = {joint_link(j, "parent") for j in root.findall("joint")}
    closure_frames = {f for c in src.closures for f in c[:2]}
    counts: dict[int, int] = {}
    for a, b, _ in src.closures:
        for f in (a, b):
            j = model.frames[frame_id(model, f)].parentJoint
            counts[j] = counts.get(j, 0) + 1
    platform = max((j for j in counts if j in moving), key=lambda j: (counts[j], len(model.supports[j])), default=None)
    if platform is not None and counts[platform] >= 2:
        return _platform_body(model, parents, closure_frames, platform, src.body_names), (
            f"the moving body on which the most closures end ({counts[platform]}): a platform"
        )
    loops = loop_joints(model, [(frame_id(model, a), frame_id(model, b)) for a, b, _ in src.closures])
    serial_motors = {model.getJointId(m) for m in src.motors} - loops
    best: tuple[int, str] | None = None
    for el in root.findall("link"):
        name = el.get("name", "")
        j = parents.get(name)
        if name in has_child or name in closure_frames or j is None or j.get("type") != "fixed":
            continue
        fid = frame_id(model, name)
        joint = model.frames[fid].parentJoint if fid >= 0 else 0
        if fid < 0 or joint not in moving or serial_motors.intersection(model.supports[joint]):
            continue
        depth = len(model.supports[joint])
        if best is None or depth > best[0]:
            best = (depth, name)
    if best is not None:
        return best[1], "the deepest link ending the tree on a fixed joint that moves and is not a closure frame"
    if platform is None:
        raise RobotDescriptionError("no task frame can be inferred: no link moves with the actuators; give --task")
    return _platform_body(model, parents, closure_frames, platform, src.body_names), (
        f"the link on which the most closures end ({counts[platform]})"
    )


def _platform_body(
    model: pin.Model, parents: dict[str, ET.Element], closure_frames: set[str], joint: int, body_names: dict[str, str]
) -> str:
    """Of the links rigid with ``joint``, the one the closure frames hang from (a platform, not a ball's link), by
    the source's name for it."""
    hangs: dict[str, int] = {}
    for f in closure_frames:
        j = parents.get(f)
        if j is not None and j.get("type") == "fixed":
            hangs[joint_link(j, "parent")] = hangs.get(joint_link(j, "parent"), 0) + 1
    bodies = [f.name for f in model.frames if f.parentJoint == joint and f.type == pin.FrameType.BODY]
    body = max(bodies, key=lambda b: hangs.get(b, 0))
    return body_names.get(body, body)


def _greedy_coordinates(mech: Mechanism, q: np.ndarray, n: int) -> tuple[str, ...]:
    _, Jx = mech.jacobians(q)
    rows = Jx @ closure_null_space(mech, q)
    chosen = independent_rows(rows, 1e-6)  # greedy in row order, tolerance relative to the largest row
    return tuple(TASK_COORDINATES[i] for i in chosen[:n])


def _default_stroke(a: float, a0: float, kind: str, conditioning: tuple[float, float]) -> tuple[float, float, str]:
    """The stroke of an actuator the source gives no limits for: :data:`STROKE_HALF` either side of ``a``,
    the assembled value ``a0`` moved towards better conditioning (:func:`_better_centre`)."""
    half = STROKE_HALF[kind]
    unit = "rad" if kind == "revolute" else "m"
    moved = (f", the assembled value {a0:.6g} moved by {a - a0:+.3g} {unit} where J_inv is better conditioned "
             f"(sigma_min/sigma_max {conditioning[0]:.3g} -> {conditioning[1]:.3g})" if abs(a - a0) > 1e-12 else
             " (the assembled value)")  # fmt: skip
    how = f"no limits in the source: a default of +-{half:g} {unit} about {a:.6g} {unit}{moved}; edit it"
    return a - half, a + half, how


def _better_centre(mech: Mechanism, q0: np.ndarray, movable: list[int], kinds: Sequence[str], angular: np.ndarray,
                   length: float) -> tuple[np.ndarray, float, float]:  # fmt: skip
    """Where the default strokes are centred: CAD files are often drawn at a singular or nearly singular
    configuration (a straight knee, aligned hip axes). Coordinate search from ``q0``: move one actuator of
    ``movable`` (those without limits) by a step (:data:`CENTRE_STEP`) while that improves the conditioning
    of ``J_inv`` by 10 %, at most :data:`CENTRE_SHIFT` from the assembled value, and only to where the
    straight line from ``q0`` (the loader's way to mid-stroke) passes.

    Returns the configuration reached, and the conditioning before and after."""
    a0 = mech.actuator_value(q0)
    free = independent_actuators(mech, q0)
    movable = [i for i in movable if i in free]

    def conditioning(q: np.ndarray) -> float:
        return float(np.nan_to_num(inverse_condition_number(mech.J_inv(q), length, angular)))

    q, a, best = q0, a0.copy(), conditioning(q0)
    before = best
    start = np.where(np.isin(np.arange(len(a0)), free), a0, np.nan)
    for _ in range(8):
        improved = False
        for i in movable:
            for sign in (1.0, -1.0):
                trial = np.full(len(a), np.nan)
                trial[free] = a[free]
                trial[i] += sign * CENTRE_STEP[kinds[i]]
                if abs(trial[i] - a0[i]) > CENTRE_SHIFT[kinds[i]] + 1e-12:
                    continue
                sol = mech.solve(q, actuators=trial, max_iter=30)
                if not sol.residual < ASSEMBLY_TOL:
                    continue
                score = conditioning(sol.q)
                if not score > 1.1 * best:
                    continue
                # the loader reaches mid-stroke along the straight line from q0: that line must be passable
                reached, failed = continuation(mech, q0, start, trial, "actuators")
                if failed is None:
                    q, a, best, improved = reached, mech.actuator_value(reached), score, True
                    break
        if not improved:
            break
    return q, before, best


#: the workspace and home ``pkpmp import`` writes: ``(lower, upper, home, notes what -> source)``
WorkspaceNotes = tuple[np.ndarray, np.ndarray, np.ndarray, Mapping[str, str]]
#: names a declared output carries (case-insensitively, as a word): ``docs/robot-format.md``
OUTPUT_WORDS = ("effector", "end_effector", "tcp", "tool", "foot", "toe", "platform", "ee")
#: a task coordinate the actuators move less than this (relative to the largest) is not moved: a planar
#: mechanism's out-of-plane coordinate drawn by CAD moves by the rounding only (the angle of CAD_TOLERANCE)
GREEDY_TOL = CAD_TOLERANCE[1]
#: seeded restarts of an assembly that does not close from the start configuration
RESTARTS = 5


@dataclass(frozen=True)
class _Output:
    frame: str
    reference: str
    coordinates: tuple[str, ...]
    axes_link: str = ""  # URDF text of a task_axes link, if one was added
    note: str = ""  # how the reference was chosen


@dataclass(frozen=True)
class _Loop:
    """A closure as the block will say it: frames, kind, the rows kept (names; empty: all)."""

    frame_a: str
    frame_b: str
    kind: Literal["3d", "6d"]
    rows: tuple[str, ...] = ()


def build_pkpmp_text(
    src: ImportSource,
    options: LoadOptions = NO_OPTIONS,
    workspace: WorkspaceNotes | None = None,
    home_q: Mapping[str, JointValue] | None = None,
) -> tuple[str, dict[str, str]]:
    """The pkpmp-format URDF text of an import source, and what was inferred (``what -> source``).

    Args:
        src: what the importer read.
        options: the user's outputs, strokes, start configuration and held joints, instead of inferring them.
        workspace: ``(lower, upper, home, notes)`` of the task coordinates to write in the block (what
            ``pkpmp import`` found by loading the text once without them); ``notes``: ``what -> source``.
        home_q: joint values to write as the block's start configuration instead of the source's (``pkpmp
            import`` writes the assembled home, so the file assembles on the same branch as its source).

    Raises:
        RobotDescriptionError: a closure frame or motor that does not exist (close names listed), a motor
            that is not a revolute or prismatic joint, closures that cannot be assembled (the gap reached, the
            pair, and how to give a start configuration), a task that cannot be inferred.
    """
    root = parse_xml(src.urdf_text, src.source, "robot", "a URDF file")
    if root.find("pkpmp") is not None:
        raise RobotDescriptionError(f"{src.source} already has a <pkpmp> block; load it without a closure file")
    src, root = _revolute_motors(src, root)
    _, joints = check_tree(root)
    inferred = dict(src.inferred)
    model = build_urdf_model(src.urdf_text, src.source)
    _check_names(model, src, joints, options)
    used = {f for c in src.closures for f in c[:2]} | {f for f, _ in options.tasks}
    groups = _auto_sphericals(model, src, used)
    for g in groups[len(src.sphericals) :]:
        inferred[f"spherical {g[-1]}"] = (f"revolutes {' '.join(g)} meet in a point and are joined by massless links: "
                                          "one ball joint")  # fmt: skip
    start = {**src.start, **options.home}
    if groups:  # the revolutes' start values as the ball joints' (an MJCF file drawn with a triple turned)
        start = merged_start(model, groups, start)
        model = merge_sphericals(model, groups)[0]
    specs = tuple(ClosureSpec(frame_id(model, a), frame_id(model, b), k) for a, b, k in src.closures)
    loops = loop_joints(model, [(c.frame_a, c.frame_b) for c in specs])
    if src.start_source and any(np.any(np.asarray(v) != 0.0) for v in src.start.values()):
        inferred["start"] = f"{src.start_source}, then assembled"
    if options.home:
        inferred["start"] = "the configuration given (--home), then assembled"
    held_values = _held_motors(src, options, inferred)

    def driven(held_now: Mapping[str, float]) -> tuple[list[str], tuple[int, ...], tuple[int, ...]]:
        """The motors still driven, their joint ids, and every joint held (outside the loops, not driven)."""
        ms = [m for m in src.motors if m not in held_now]
        ids = tuple(model.getJointId(m) for m in ms)
        named = {model.getJointId(n) for n in held_now}  # --hold and the source's fixed joints, in loops too
        still = tuple(j for j in range(1, model.njoints)
                      if j in named or (j not in loops and j not in ids and model.joints[j].nv))  # fmt: skip
        return ms, ids, still

    motors, motor_ids, held = driven(held_values)
    for j in held:
        if joint_kind(model, j) not in ONE_DOF:
            raise RobotDescriptionError(
                f"joint {model.names[j]!r} ({model.joints[j].shortname()}) is outside every loop and not actuated: "
                "pkpmp would hold it, which needs a 1-DoF joint"
            )
        held_values.setdefault(model.names[j], _scalar(start.get(model.names[j], 0.0)))
    q_start = start_configuration(model, {k: v for k, v in start.items() if k not in held_values},
                                  tuple(HeldJoint(k, v) for k, v in held_values.items()))  # fmt: skip
    plain = Mechanism(model, specs, motor_ids, np.zeros(len(motor_ids)), held_joints=held)
    # motors outside the loops do not enter the closures: assembly leaves them at their start values
    tolerance = options.closure_tolerance or CAD_TOLERANCE
    where = "the configuration given (--home)" if options.home else src.start_source or "the zero configuration"
    q0, exact = _assemble(plain, q_start, src, where, inferred, tolerance)
    loops_ = [_Loop(a, b, k) for a, b, k in src.closures]
    cad_links = ""
    if not exact:  # open within the tolerance: the closure frames moved onto their partners at q0
        loops_, cad_links = _close_gaps(model, root, plain, q0, loops_, tolerance, inferred)
    loops_ = _independent_closure_rows(model, plain, q0, loops_, tolerance[1], inferred)
    specs = tuple(_spec(model, c) for c in loops_)
    plain = Mechanism(model, specs, motor_ids, np.zeros(len(motor_ids)), held_joints=held)
    frames, given, rule = _output_frames(model, root, src, options, plain, q0)
    appendages = _serial_appendages(model, motors, loops, specs, frames, start, inferred)
    if appendages:
        held_values.update(appendages)
        motors, motor_ids, held = driven(held_values)
        plain = Mechanism(model, specs, motor_ids, np.zeros(len(motor_ids)), held_joints=held)
    outputs = _outputs(model, root, frames, given, rule, plain, q0, inferred)

    def task_mechanism(outs: list[_Output], actuated: tuple[int, ...]) -> Mechanism:
        o = tuple(Output(frame_id(model, x.frame), frame_id(model, x.reference),
                         tuple(TASK_COORDINATES.index(c) for c in x.coordinates)) for x in outs)  # fmt: skip
        return Mechanism(model, specs, actuated, np.zeros(len(actuated)), held_joints=held, outputs=o)

    # redundant serial motors (a yaw joint under a full 6-DoF mechanism): held, outside the loops only
    free = task_mechanism(outputs, motor_ids).mobility(q0).actuators_free
    if len(free):
        serial = [i for i, j in enumerate(motor_ids) if j not in loops]
        redundant = [motors[i] for i in serial if any(abs(d[plain.act_v[i]]) > 1e-6 for d in free)]
        for m in redundant:
            held_values[m] = _scalar(start.get(m, 0.0))
            inferred[f"held {m}"] = (
                "an actuated joint outside every loop that the other actuators make redundant for the task: held at "
                f"{held_values[m]:g} (--hold {m}=VALUE to change)"
            )
        if redundant:
            motors, motor_ids, held = driven(held_values)
            plain = Mechanism(model, specs, motor_ids, np.zeros(len(motor_ids)), held_joints=held)
    kinds = [joint_kind(model, j) for j in motor_ids]
    limits = {m: _motor_limits(m, src, options, joints) for m in motors}
    centre, conditioning = q0, (0.0, 0.0)
    if any(v is None for v in limits.values()):
        mech = task_mechanism(outputs, motor_ids)
        mech.update(q0)
        outs = [mech.data.oMf[frame_id(model, o.frame)].translation for o in outputs]
        length = max(float(np.mean([min(np.linalg.norm(mech.data.oMf[c.frame_b].translation - p) for p in outs)
                                    for c in specs])), 1e-3)  # fmt: skip
        angular = angular_mask([c for o in outputs for c in o.coordinates])
        movable = [i for i, m in enumerate(motors) if limits[m] is None]
        centre, before, after = _better_centre(mech, q0, movable, kinds, angular, length)
        conditioning = (before, after)
    a0, a = plain.actuator_value(q0), plain.actuator_value(centre)
    stroke_lines = []
    for i, m in enumerate(motors):
        limit = limits[m]
        off = src.offsets.get(m, 0.0)  # strokes are actuator coordinates: joint value + offset
        if m in options.strokes:
            (lo, hi), how = options.strokes[m], "given"
        elif limit is not None:
            (lo, hi), how = (limit[0] + off, limit[1] + off), "the source's joint limits"
        else:
            lo, hi, how = _default_stroke(float(a[i]), float(a0[i]), kinds[i], conditioning)
            lo, hi = lo + off, hi + off
        inferred[f"stroke {m}"] = how
        stroke_lines.append((m, lo, hi, how))
    # the block starts where this assembly ended (the branch it chose, restarts included): loading the text
    # lands on the same assembly; pkpmp import writes the assembled home instead
    assembled = joint_values(model, q0)
    start_written = dict(home_q) if home_q is not None else {k: v for k, v in assembled.items() if k not in held_values}
    block = _block_xml(src, loops_, outputs, stroke_lines, groups, inferred, held_values, start_written, workspace)
    return _with_block(src, cad_links + "".join(o.axes_link for o in outputs) + block), inferred


def _revolute_motors(src: ImportSource, root: ET.Element) -> tuple[ImportSource, ET.Element]:
    """URDF ``continuous`` motors written as revolute joints (an actuator coordinate is an angle, not Pinocchio's
    ``(cos, sin)``) with :data:`UNLIMITED_LIMIT`: their stroke is the default or ``--stroke``, reported."""
    turned = [j for j in root.findall("joint") if j.get("name") in src.motors and j.get("type") == "continuous"]
    if not turned:
        return src, root
    inferred, limits = dict(src.inferred), dict(src.limits)
    for j in turned:
        j.set("type", "revolute")
        for old in j.findall("limit"):
            j.remove(old)
        j.append(ET.fromstring(UNLIMITED_LIMIT))
        limits[j.get("name", "")] = None
        inferred[f"motor {j.get('name')}"] = ("a continuous joint in the source: read as a revolute motor (its "
                                              "coordinate an angle) without limits")  # fmt: skip
    text = ET.tostring(root, encoding="unicode")
    return replace(src, urdf_text=text, inferred=inferred, limits=limits), parse_xml(text, src.source, "robot", "")


def _scalar(value: JointValue) -> float:
    return float(value if not isinstance(value, tuple) else value[0])


def _held_motors(src: ImportSource, options: LoadOptions, inferred: dict[str, str]) -> dict[str, float]:
    """Motors held rather than driven before anything is inferred: those the source fixes and the user's
    (``--hold``)."""
    held: dict[str, float] = {}
    for m, v in src.fixed.items():
        held[m] = v
        inferred[f"held {m}"] = f"fixed by the source at {v:g}"
    for m, v in options.hold.items():
        held[m] = float(v)
        inferred[f"held {m}"] = "given (--hold)"
    return held


def _serial_appendages(
    model: pin.Model,
    motors: Sequence[str],
    loops: set[int],
    specs: tuple[ClosureSpec, ...],
    frames: Sequence[str],
    start: Mapping[str, JointValue],
    inferred: dict[str, str],
) -> dict[str, float]:
    """Motors outside every loop whose subtree carries no closure and no output (an antenna, a gripper beside
    the mechanism): held at their start values."""
    carried = {model.frames[f].parentJoint for c in specs for f in (c.frame_a, c.frame_b)}
    carried |= {model.frames[frame_id(model, f)].parentJoint for f in frames}
    held: dict[str, float] = {}
    for m in motors:
        j = model.getJointId(m)
        subtree = {k for k in range(1, model.njoints) if j in model.supports[k]}
        if j not in loops and not subtree & carried:
            held[m] = _scalar(start.get(m, 0.0))
            inferred[f"held {m}"] = (
                "an actuated joint outside every loop that carries neither a closure nor an output (a serial "
                f"appendage): held at {held[m]:g} (--hold {m}=VALUE to change)"
            )
    return held


def _motor_limits(
    m: str, src: ImportSource, options: LoadOptions, joints: dict[str, ET.Element]
) -> tuple[float, float] | None:
    if m in options.strokes:  # actuator coordinates; the source's limits are joint values
        lo, hi = options.strokes[m]
        return lo - src.offsets.get(m, 0.0), hi - src.offsets.get(m, 0.0)
    if m in src.limits:
        return src.limits[m]
    return urdf_limits(joints, m)


def _assemble(
    plain: Mechanism,
    q_start: np.ndarray,
    src: ImportSource,
    where: str,
    inferred: dict[str, str],
    tolerance: tuple[float, float],
) -> tuple[np.ndarray, bool]:
    """The closures closed from the start configuration (least-squares Newton: the assembly nearest it); where
    that fails, from :data:`RESTARTS` seeded perturbations of it, the one used reported. Returns the
    configuration and whether it is exact; a least-squares one whose every closure is within ``tolerance``
    (``(m, rad)``: a drawing rounded by CAD) is returned as not exact.

    Raises:
        RobotDescriptionError: none closes: the closure left most open, and how to give a start configuration.
    """
    sol = plain.solve(q_start, max_iter=200)
    if sol.residual < ASSEMBLY_TOL:
        return sol.q, True
    rng = np.random.default_rng(0)
    best = sol
    for k in range(RESTARTS):
        dv = np.zeros(plain.model.nv)
        dv[plain.free_v] = rng.normal(0.0, 0.3, len(plain.free_v))
        trial = plain.solve(pin.integrate(plain.model, q_start, dv), max_iter=60)  # Newton converges in < 20
        if trial.residual < ASSEMBLY_TOL:
            inferred["assembly"] = (f"Newton from the start configuration did not close the loops; restart {k + 1} "
                                    f"of {RESTARTS} (seeded perturbations of 0.3 rad or m) did: check the branch, or "
                                    "give the start (--home JOINT=VALUE)")  # fmt: skip
            return trial.q, True
        if trial.residual < best.residual:
            best = trial
    if tolerance[1] > 0 and best.residual < 10 * max(tolerance):  # a drawing rounded by CAD: least squares
        # along what the rounding leaves consistent (not tried for a mechanism left centimetres open)
        near = plain.solve(q_start, max_iter=200, rcond=tolerance[1])
        if _within(plain, near.q, tolerance):
            return near.q, False
    pairs = [f"[{a}, {b}] ({k})" for a, b, k in src.closures]
    raise RobotDescriptionError(
        f"cannot assemble {src.source}: {worst_closure(plain, best.q, pairs)} after Newton from {where} and "
        f"{RESTARTS} seeded restarts (closure tolerance {tolerance[0]:g} m, {tolerance[1]:g} rad); give the "
        "configuration the mechanism is in (--home JOINT=VALUE, repeatable; a <home joint= value=> in a pkpmp block; "
        "an MJCF keyframe named 'home'), a larger --closure-tolerance for a drawing rounded by CAD, or check the "
        "closure pairs and their types"
    )


def _gap(plain: Mechanism, c: ClosureSpec) -> tuple[float, float]:
    """Distance [m] and angle [rad] between a closure's frames at the updated configuration (the angle: 0 for
    a 3-D closure)."""
    oMa, oMb = plain.data.oMf[c.frame_a], plain.data.oMf[c.frame_b]
    dist = float(np.linalg.norm(oMb.translation - oMa.translation))
    angle = float(np.linalg.norm(pin.log3(oMa.rotation.T @ oMb.rotation))) if c.kind == "6d" else 0.0
    return dist, angle


def _within(plain: Mechanism, q: np.ndarray, tolerance: tuple[float, float]) -> bool:
    plain.update(q)
    return all(d <= tolerance[0] and a <= tolerance[1] for d, a in (_gap(plain, c) for c in plain.closures))


def _spec(model: pin.Model, c: _Loop) -> ClosureSpec:
    keep = tuple(CLOSURE_ROWS.index(r) for r in c.rows)
    return ClosureSpec(frame_id(model, c.frame_a), frame_id(model, c.frame_b), c.kind, keep)


def _close_gaps(
    model: pin.Model,
    root: ET.Element,
    plain: Mechanism,
    q0: np.ndarray,
    loops: list[_Loop],
    tolerance: tuple[float, float],
    inferred: dict[str, str],
) -> tuple[list[_Loop], str]:
    """Closures left open at ``q0`` within the tolerance made exact there: each open closure's ``frame_b``
    replaced by a new fixed link on the same body, placed where ``frame_a`` is (a 3-D closure: at its
    origin, ``frame_b``'s orientation kept). Returns the closures and the URDF text of the new links (the
    frames are added to ``model`` too); each correction is reported."""
    plain.update(q0)
    d = plain.data
    links = {el.get("name") for el in root.findall("link")}
    child_of = {j.get("name"): joint_link(j, "child") for j in root.findall("joint")}
    taken = links | set(child_of) | {f.name for f in model.frames}
    out, text = [], ""
    for k, (c, spec) in enumerate(zip(loops, plain.closures)):
        dist, angle = _gap(plain, spec)
        if max(dist, angle) < ASSEMBLY_TOL:
            out.append(c)
            continue
        oMa, oMb = d.oMf[spec.frame_a], d.oMf[spec.frame_b]
        target = oMa if c.kind == "6d" else pin.SE3(oMb.rotation, oMa.translation)
        parent = c.frame_b if c.frame_b in links else child_of.get(c.frame_b, c.frame_b)
        pid = frame_id(model, parent)
        M = d.oMf[pid].inverse() * target
        name, n = f"{c.frame_b}_cad", 1
        while name in taken or f"{name}_joint" in taken:
            n, name = n + 1, f"{c.frame_b}_cad{n + 1}"
        taken |= {name, f"{name}_joint"}
        rpy = " ".join(repr(float(v)) for v in pin.rpy.matrixToRpy(M.rotation))
        xyz = " ".join(repr(float(v)) for v in M.translation)
        text += (f'  <link name="{name}"/>\n  <joint name="{name}_joint" type="fixed">\n    <origin xyz="{xyz}" '
                 f'rpy="{rpy}"/>\n    <parent link="{parent}"/>\n    <child link="{name}"/>\n  </joint>\n')  # fmt: skip
        f = model.frames[pid]
        model.addFrame(pin.Frame(name, f.parentJoint, pid, f.placement * M, pin.FrameType.BODY))
        what = f"{dist:.3g} m" + (f", {angle:.3g} rad" if c.kind == "6d" else "")
        inferred[f"closure loop{k + 1}"] = (
            f"open by {what} at the start configuration, within the closure tolerance ({tolerance[0]:g} m, "
            f"{tolerance[1]:g} rad: a drawing rounded by CAD): {c.frame_b!r} replaced by {name!r}, placed on "
            f"{c.frame_a!r} (--closure-tolerance 0 to refuse instead)"
        )
        out.append(replace(c, frame_b=name))
    return out, text


def _independent_closure_rows(
    model: pin.Model, plain: Mechanism, q0: np.ndarray, loops: list[_Loop], band: float, inferred: dict[str, str]
) -> list[_Loop]:
    """An over-constrained loop drawn by CAD (a planar loop whose axes are parallel to the drawing's rounding)
    has closure rows that are redundant by design but not numerically: singular values of the closure
    Jacobian (translation rows over the mechanism's size) between ``1e-7`` and ``band`` of the largest.
    Then only an independent subset of rows is kept (greedy, relative tolerance ``band``), so that the
    mechanism has the mobility it was designed with; reported. Exactly redundant rows (an exact planar loop)
    are left alone: the solvers handle them."""
    if band <= 0 or not plain.closures:
        return loops
    specs = tuple(_spec(model, c) for c in loops)
    mech = Mechanism(model, specs, plain.actuated_joints, plain.offsets, held_joints=plain.held_joints)
    Jc, _ = mech.jacobians(q0)
    # rows in one unit: translations over the mechanism's size (a small robot's legitimate constraints are
    # not mistaken for rounding), so singular values compare with the angle tolerance
    size = max(1e-3, *(float(np.linalg.norm(mech.data.oMf[c.frame_a].translation)) for c in specs))
    names = [CLOSURE_ROWS[i] for c in specs for i in (c.keep or range(c.all_rows))]
    Jc = Jc / np.where([n in TRANSLATIONS for n in names], size, 1.0)[:, None]
    sv = np.linalg.svd(Jc, compute_uv=False)
    near = sv[(sv > 1e-7 * sv.max(initial=0.0)) & (sv <= band * sv.max(initial=0.0))]
    if not len(near):
        return loops
    kept = set(independent_rows(Jc, band))
    out, start = [], 0
    for k, (c, spec) in enumerate(zip(loops, specs)):
        names = [CLOSURE_ROWS[i] for i in (spec.keep or range(spec.all_rows))]
        mine = tuple(n for i, n in enumerate(names) if start + i in kept)
        start += spec.rows
        if len(mine) == len(names):
            out.append(c)
            continue
        if not mine:
            raise RobotDescriptionError(
                f"closure [{c.frame_a}, {c.frame_b}] is redundant: the other closures already impose it; remove it"
            )
        inferred[f"closure loop{k + 1} rows"] = (
            f"rows {' '.join(mine)} kept of {' '.join(names)}: the others are redundant by design but not "
            f"numerically (closure Jacobian singular values {', '.join(f'{v / sv.max():.2g}' for v in near)} of the "
            f"largest, within the angle tolerance {band:g}): an over-constrained loop as drawn"
        )
        out.append(replace(c, rows=mine))
    return out


def _declared_outputs(model: pin.Model, root: ET.Element, src: ImportSource, moving: set[int]) -> list[str]:
    """Links and frames whose name carries one of :data:`OUTPUT_WORDS` as a word, that move with the actuators
    and are not closure frames: what the source declares as its outputs, one per moving body. Markers first
    (links that end the tree: a ``foot`` frame fixed to ``foot_part``), then bodies in file order (a linkage
    bar that CAD named after the part it drives comes after the marker of that part)."""
    closure_frames = {f for c in src.closures for f in c[:2]}
    has_child = {joint_link(j, "parent") for j in root.findall("joint")}
    out: dict[int, str] = {}
    for el in sorted(root.findall("link"), key=lambda el: el.get("name", "") in has_child):  # stable: markers first
        name = el.get("name", "")
        words = {w.rstrip("0123456789") for w in re.split(r"[^a-z0-9]+", name.lower())}  # tool0, foot_1: words
        words |= {"end_effector"} if "end_effector" in name.lower() else set()
        fid = frame_id(model, name)
        if name in closure_frames or not words & set(OUTPUT_WORDS) or fid < 0:
            continue
        joint = model.frames[fid].parentJoint
        if joint in moving and joint not in out:
            out[joint] = name
    return list(out.values())


def _output_frames(
    model: pin.Model, root: ET.Element, src: ImportSource, options: LoadOptions, plain: Mechanism, q0: np.ndarray
) -> tuple[list[str], dict[str, tuple[str, ...]], str]:
    """The output frames, the coordinates given for them, and the rule that chose them: the user's, else the
    source's declared outputs (:data:`OUTPUT_WORDS`), else the module's rule."""
    if options.tasks:
        for f, _ in options.tasks:
            find_frame(model, f, "task frame")
        return [f for f, _ in options.tasks], {f: c for f, c in options.tasks if c}, "given"
    moving = moving_joints(plain, q0)
    frames = _declared_outputs(model, root, src, moving)
    if frames:
        return frames, {}, f"declared by name (one of {', '.join(OUTPUT_WORDS)} as a word)"
    frame, rule = _task_frame_rule(model, root, src, moving)
    return [frame], {}, rule


def _outputs(
    model: pin.Model,
    root: ET.Element,
    frames: Sequence[str],
    given: Mapping[str, tuple[str, ...]],
    rule: str,
    plain: Mechanism,
    q0: np.ndarray,
    inferred: dict[str, str],
) -> list[_Output]:
    """The outputs on ``frames``: each one's reference (the root link, its axes turned by quarter turns where
    the task has angles) and coordinates (``given``, else greedy across the outputs in order)."""
    n_free = len(independent_actuators(plain, q0))
    ref = root_link(root)
    taken = {el.get("name") for el in (*root.findall("link"), *root.findall("joint"))}
    outputs: list[_Output] = []
    unused: list[str] = []
    for f in frames:
        if sum(len(o.coordinates) for o in outputs) >= n_free and rule != "given":
            unused.append(f)
            continue
        coords = given.get(f)
        probe = list(outputs) + [_Output(f, ref, coords or TASK_COORDINATES)]
        pick = coords or _greedy(model, plain, q0, probe, n_free)
        out = _Output(f, ref, pick)
        if any(c in ANGULAR for c in pick):
            out = _turned_axes(model, plain, q0, out, taken)
            if coords is None:
                pick = _greedy(model, plain, q0, [*outputs, replace(out, coordinates=TASK_COORDINATES)], n_free)
                out = replace(out, coordinates=pick)
        if not out.coordinates:
            raise RobotDescriptionError(
                f"output {f!r}: the actuators move none of its coordinates (the other outputs take every independent "
                "actuator); give its coordinates (--task FRAME:COORDS)"
            )
        outputs.append(out)
    for o in outputs:
        what = "task" if len(outputs) == 1 else f"task {o.frame}"
        inferred[what] = rule if rule == "given" and given.get(o.frame) else (
            f"frame {o.frame!r}: {rule}; coordinates {' '.join(o.coordinates)}: each that the actuators move "
            "independently of the ones before, one per independent actuator")  # fmt: skip
        if o.note:
            inferred["task reference" if len(outputs) == 1 else f"task reference {o.frame}"] = o.note
    if unused:
        inferred["task unused"] = (f"declared by name but not outputs, the ones before taking every independent "
                                   f"actuator: {', '.join(unused)} (--task to choose)")  # fmt: skip
    return outputs


def _greedy(model: pin.Model, plain: Mechanism, q0: np.ndarray, outs: list[_Output], n: int) -> tuple[str, ...]:
    """The last output's coordinates: of its candidates, each that the actuators move independently of the
    coordinates before it (the earlier outputs' chosen ones first), up to ``n`` in all."""
    specs = tuple(
        Output(
            frame_id(model, o.frame),
            frame_id(model, o.reference),
            tuple(TASK_COORDINATES.index(c) for c in o.coordinates),
        )
        for o in outs
    )
    mech = Mechanism(model, plain.closures, plain.actuated_joints, plain.offsets, held_joints=plain.held_joints,
                     outputs=specs)  # fmt: skip
    _, Jx = mech.jacobians(q0)
    rows = Jx @ closure_null_space(mech, q0)
    before = sum(len(o.coordinates) for o in outs[:-1])
    chosen = independent_rows(rows, GREEDY_TOL, first=range(before))  # tolerance relative to the largest row
    mine = [i - before for i in chosen if i >= before][: max(0, n - before)]
    return tuple(outs[-1].coordinates[i] for i in mine)


def _turned_axes(model: pin.Model, plain: Mechanism, q0: np.ndarray, out: _Output, taken: set[str | None]) -> _Output:
    """The output expressed in its reference's axes turned by the quarter turns nearest the output frame at
    home (a ``task_axes`` link added to the model and, as text, to the file), so that roll, pitch and yaw start
    near 0: CAD frames often sit at pitch +-90 deg (the rpy singularity) or roll 180 deg (the wrap)."""
    plain.update(q0)
    d = plain.data
    R = (d.oMf[frame_id(model, out.reference)].inverse() * d.oMf[frame_id(model, out.frame)]).rotation
    P = _nearest_quarter_turns(R)
    if np.allclose(P, np.eye(3)):
        return out
    axes, k = "task_axes", 1
    while axes in taken or f"{axes}_joint" in taken:
        k, axes = k + 1, f"task_axes{k}"
    taken |= {axes, f"{axes}_joint"}
    rpy = pin.rpy.matrixToRpy(P)
    link = (f'  <link name="{axes}"/>\n  <joint name="{axes}_joint" type="fixed">\n    <origin xyz="0 0 0" '
            f'rpy="{" ".join(repr(float(v)) for v in rpy)}"/>\n    <parent link="{out.reference}"/>\n'
            f'    <child link="{axes}"/>\n  </joint>\n')  # fmt: skip
    # the frame the URDF link will make (plain's pin.Data predates it: it is not used for frames after this)
    model.addFrame(pin.Frame(axes, 0, 0, pin.SE3(P, np.zeros(3)), pin.FrameType.BODY))
    turn = np.round(np.degrees(rpy), 1).tolist()
    note = (f"axes {axes!r}: the axes of {out.reference!r} turned by rpy {turn} deg (the quarter turns nearest "
            f"{out.frame!r} at home), so that roll, pitch and yaw start near 0, away from the rpy singularity at "
            "pitch +-90 deg")  # fmt: skip
    return _Output(out.frame, axes, out.coordinates, link, note)


def _check_names(model: pin.Model, src: ImportSource, joints: dict[str, ET.Element], options: LoadOptions) -> None:
    if not src.closures:
        raise RobotDescriptionError(f"{src.source} declares no loop closure: pkpmp loads closed-loop mechanisms")
    for a, b, _ in src.closures:
        find_frame(model, a, f"closure [{a}, {b}]")
        find_frame(model, b, f"closure [{a}, {b}]")
    if not src.motors:
        raise RobotDescriptionError(f"{src.source} names no actuated joint")
    for m in src.motors:
        if m not in joints:
            raise RobotDescriptionError("actuated joint: " + did_you_mean("joint", m, joints, limit=20))
        if src.motors.count(m) > 1:
            raise RobotDescriptionError(f"joint {m!r} is named as an actuator twice")
        if joint_kind(model, model.getJointId(m)) not in ("revolute", "prismatic"):
            raise RobotDescriptionError(f"actuated joint {m!r} is {joints[m].get('type')}; an actuator is a revolute "
                                        "or prismatic joint")  # fmt: skip
    for name in options.strokes:
        if name not in src.motors:
            raise RobotDescriptionError(
                f"stroke given for {name!r}, which is not an actuator ({', '.join(src.motors)})"
            )
    for name in [*options.hold, *options.home]:
        if name not in joints and not model.existJointName(name):
            raise RobotDescriptionError("hold or home: " + did_you_mean("joint", name, joints, limit=20))
    for f, _ in options.tasks:
        find_frame(model, f, "task frame")


def _nearest_quarter_turns(R: np.ndarray) -> np.ndarray:
    """The rotation made of quarter turns (a signed permutation matrix, det +1) nearest ``R``."""
    best, best_trace = np.eye(3), -np.inf
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            P = np.zeros((3, 3))
            P[range(3), perm] = signs
            if np.linalg.det(P) > 0 and np.trace(P.T @ R) > best_trace:
                best, best_trace = P, np.trace(P.T @ R)
    return best


def _unused_name(root: ET.Element, name: str) -> str:
    taken = {el.get("name") for el in (*root.findall("link"), *root.findall("joint"))}
    k, out = 1, name
    while out in taken or f"{out}_joint" in taken:
        k, out = k + 1, f"{name}{k}"
    return out


def _block_xml(
    src: ImportSource,
    loops: list[_Loop],
    outputs: list[_Output],
    strokes: list[tuple[str, float, float, str]],
    groups: list[tuple[str, str, str]],
    inferred: Mapping[str, str],
    held: Mapping[str, float],
    start: Mapping[str, JointValue],
    workspace: WorkspaceNotes | None = None,
) -> str:
    """The ``<pkpmp>`` block, each value preceded by a comment saying where it came from."""
    ind = "    "
    lines = ['  <pkpmp version="2">']
    offset = 0
    for o in outputs:
        key = "task" if len(outputs) == 1 else f"task {o.frame}"
        lines.append(f"{ind}<!-- {key}: {xml_comment(inferred[key])} -->")
        ref_key = "task reference" if len(outputs) == 1 else f"task reference {o.frame}"
        if ref_key in inferred:
            lines.append(f"{ind}<!-- task reference: {xml_comment(inferred[ref_key])} -->")
        task = f'{ind}<task frame="{o.frame}" reference="{o.reference}" coordinates="{" ".join(o.coordinates)}"'
        if workspace is None:
            lines.append(task + "/>")
            continue
        ws_lo, ws_hi, home, notes = workspace
        for what in ("workspace", "home"):
            lines.append(f"{ind}<!-- {what}: {xml_comment(notes.get(what, 'given'))} -->")
        lines.append(task + ">")
        n = len(o.coordinates)
        for c, a, b, h in zip(o.coordinates, ws_lo[offset : offset + n], ws_hi[offset : offset + n],
                              home[offset : offset + n]):  # fmt: skip
            lines.append(f'{ind}  <coordinate name="{c}" min="{float(a)!r}" max="{float(b)!r}" home="{float(h)!r}"/>')
        lines.append(f"{ind}</task>")
        offset += n
    for k, loop in enumerate(loops):
        for key in (f"closure loop{k + 1}", f"closure loop{k + 1} rows"):
            if key in inferred:
                lines.append(f"{ind}<!-- loop{k + 1}: {xml_comment(inferred[key])} -->")
        rows = f' rows="{" ".join(loop.rows)}"' if loop.rows else ""
        lines.append(f'{ind}<closure name="loop{k + 1}" frame_a="{loop.frame_a}" frame_b="{loop.frame_b}" '
                     f'type="{loop.kind}"{rows}/>')  # fmt: skip
    for m, lo, hi, how in strokes:
        lines.append(f"{ind}<!-- stroke of {m}: {xml_comment(how)} -->")
        offset_attr = f' offset="{src.offsets[m]!r}"' if src.offsets.get(m, 0.0) else ""
        if offset_attr:
            lines.append(f"{ind}<!-- offset of {m}: {xml_comment(src.inferred.get(f'offset {m}', 'the source'))} -->")
        lines.append(f'{ind}<actuator joint="{m}"{offset_attr} min="{float(lo)!r}" max="{float(hi)!r}"/>')
    for jn, v in held.items():
        if f"held {jn}" in inferred:
            lines.append(f"{ind}<!-- held {jn}: {xml_comment(inferred[f'held {jn}'])} -->")
        if jn in src.motors or abs(v) > 0:  # a passive joint outside the loops is held at 0 by the loader
            lines.append(f'{ind}<hold joint="{jn}" value="{float(v)!r}"/>')
    for g in groups:
        what = inferred.get(f"spherical {g[-1]}", "a ball joint of the source")
        lines.append(f"{ind}<!-- {xml_comment(what)} -->")
        lines.append(f'{ind}<spherical joints="{" ".join(g)}"/>')
    if start:
        lines.append(
            f"{ind}<!-- the configuration assembly starts from: {xml_comment(inferred.get('start', 'given'))} -->"
        )
    for jn, value in start.items():
        text = " ".join(repr(float(x)) for x in value) if isinstance(value, tuple) else repr(float(value))
        lines.append(f'{ind}<home joint="{jn}" value="{text}"/>')
    lines.append("  </pkpmp>")
    return "\n".join(lines)


def _with_block(src: ImportSource, block: str) -> str:
    text = src.urdf_text.rstrip()
    end = text.rfind("</robot>")
    return text[:end].rstrip() + "\n" + block + "\n</robot>\n"
