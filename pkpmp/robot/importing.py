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
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence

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
from pkpmp.mechanism.closures import ClosureSpec
from pkpmp.mechanism.coordinates import ANGULAR, TASK_COORDINATES, angular_mask
from pkpmp.mechanism.joints import ONE_DOF, frame_id, joint_kind
from pkpmp.mechanism.linalg import independent_rows, inverse_condition_number
from pkpmp.mechanism.mechanism import Mechanism
from pkpmp.mechanism.spherical import merge_sphericals, spherical_candidates
from pkpmp.robot.inference import worst_closure
from pkpmp.robot.source import ImportSource, StrokeSpecs, parse_strokes, parse_task
from pkpmp.robot.xmltree import (
    build_urdf_model,
    check_tree,
    find_frame,
    joint_link,
    parse_xml,
    root_link,
    urdf_limits,
)

__all__ = ["MASSLESS_KG", "STROKE_HALF", "build_pkpmp_text", "xml_comment"]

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
    """The output frame by the module's rule, and the rule's statement for the report."""
    parents = {joint_link(j, "child"): j for j in root.findall("joint")}
    has_child = {joint_link(j, "parent") for j in root.findall("joint")}
    closure_frames = {f for c in src.closures for f in c[:2]}
    best: tuple[int, str] | None = None
    for el in root.findall("link"):
        name = el.get("name", "")
        j = parents.get(name)
        if name in has_child or name in closure_frames or j is None or j.get("type") != "fixed":
            continue
        fid = frame_id(model, name)
        if fid < 0 or model.frames[fid].parentJoint not in moving:
            continue
        depth = len(model.supports[model.frames[fid].parentJoint])
        if best is None or depth > best[0]:
            best = (depth, name)
    if best is not None:
        return best[1], "the deepest link ending the tree on a fixed joint that moves and is not a closure frame"
    counts: dict[int, int] = {}
    for a, b, _ in src.closures:
        for f in (a, b):
            j = model.frames[frame_id(model, f)].parentJoint
            counts[j] = counts.get(j, 0) + 1
    joint = max((j for j in counts if j in moving), key=lambda j: (counts[j], len(model.supports[j])), default=None)
    if joint is None:
        raise RobotDescriptionError("no task frame can be inferred: no link moves with the actuators; give --task")
    # of the links rigid with that joint, the one the closure frames hang from (a platform, not a ball's link)
    hangs: dict[str, int] = {}
    for f in closure_frames:
        j = parents.get(f)
        if j is not None and j.get("type") == "fixed":
            hangs[joint_link(j, "parent")] = hangs.get(joint_link(j, "parent"), 0) + 1
    bodies = [f.name for f in model.frames if f.parentJoint == joint and f.type == pin.FrameType.BODY]
    body = max(bodies, key=lambda b: hangs.get(b, 0))
    return body, f"the link on which the most closures end ({counts[joint]})"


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


def build_pkpmp_text(
    src: ImportSource,
    task: str | None = None,
    strokes: StrokeSpecs | None = None,
    workspace: WorkspaceNotes | None = None,
) -> tuple[str, dict[str, str]]:
    """The pkpmp-format URDF text of an import source, and what was inferred (``what -> source``).

    Args:
        src: what the importer read.
        task: ``"FRAME:COORDS"`` to give the task instead of inferring it.
        strokes: strokes to give instead of the URDF limits or the default (:func:`parse_strokes`).
        workspace: ``(lower, upper, home, notes)`` of the task coordinates to write in the block (what
            ``pkpmp import`` found by loading the text once without them); ``notes``: ``what -> source``.

    Raises:
        RobotDescriptionError: a closure frame or motor that does not exist (close names listed), a motor
            that is not a revolute or prismatic joint, closures that cannot be assembled (the gap reached and
            the pair), a task that cannot be inferred.
    """
    given_task, given_strokes = parse_task(task), parse_strokes(strokes)
    root = parse_xml(src.urdf_text, src.source, "robot", "a URDF file")
    if root.find("pkpmp") is not None:
        raise RobotDescriptionError(f"{src.source} already has a <pkpmp> block; load it without a closure file")
    _, joints = check_tree(root)
    inferred = dict(src.inferred)
    model = build_urdf_model(src.urdf_text, src.source)
    _check_names(model, src, joints, given_strokes)
    used = {f for c in src.closures for f in c[:2]} | ({given_task[0]} if given_task else set())
    groups = _auto_sphericals(model, src, used)
    for g in groups[len(src.sphericals) :]:
        inferred[f"spherical {g[-1]}"] = (f"revolutes {' '.join(g)} meet in a point and are joined by massless links: "
                                          "one ball joint")  # fmt: skip
    model = merge_sphericals(model, groups)[0] if groups else model
    specs = tuple(ClosureSpec(frame_id(model, a), frame_id(model, b), k) for a, b, k in src.closures)
    motor_ids = tuple(model.getJointId(m) for m in src.motors)
    loops = loop_joints(model, [(c.frame_a, c.frame_b) for c in specs])
    held = tuple(j for j in range(1, model.njoints) if j not in loops and j not in motor_ids and model.joints[j].nv)
    for j in held:
        if joint_kind(model, j) not in ONE_DOF:
            raise RobotDescriptionError(
                f"joint {model.names[j]!r} ({model.joints[j].shortname()}) is outside every loop and not actuated: "
                "pkpmp would hold it, which needs a 1-DoF joint"
            )
    zeros = np.zeros(len(motor_ids))
    plain = Mechanism(model, specs, motor_ids, zeros, held_joints=held)
    sol = plain.solve(pin.neutral(model), max_iter=200)
    if not sol.residual < ASSEMBLY_TOL:
        pairs = [f"[{a}, {b}] ({k})" for a, b, k in src.closures]
        raise RobotDescriptionError(
            f"cannot assemble {src.source}: {worst_closure(plain, sol.q, pairs)} after Newton from the zero "
            "configuration; check the closure pairs and their types"
        )
    q0 = sol.q
    if given_task:
        frame, coords = given_task
        find_frame(model, frame, "task frame")
        rule = "given"
    else:
        frame, rule = _task_frame_rule(model, root, src, moving_joints(plain, q0))
        coords = None
    n_free = len(independent_actuators(plain, q0))

    def task_mechanism(ref_frame: int, coordinates: tuple[int, ...]) -> Mechanism:
        return Mechanism(model, specs, motor_ids, zeros, held_joints=held, task_frame=frame_id(model, frame),
                         reference_frame=ref_frame, task_coordinates=coordinates)  # fmt: skip

    ref = root_link(root)
    pick = coords or _greedy_coordinates(task_mechanism(frame_id(model, ref), tuple(range(6))), q0, n_free)
    extra, axes_note = "", None
    if any(c in ANGULAR for c in pick):
        # rpy of a CAD frame is often near pitch = +-90 deg (the rpy singularity) or roll = 180 deg (the wrap):
        # express the task in the base's axes turned by the quarter turns nearest the output frame at home
        plain.update(q0)
        R = (plain.data.oMf[frame_id(model, ref)].inverse() * plain.data.oMf[frame_id(model, frame)]).rotation
        P = _nearest_quarter_turns(R)
        if not np.allclose(P, np.eye(3)):
            axes = _unused_name(root, "task_axes")
            rpy = pin.rpy.matrixToRpy(P)
            extra = (f'  <link name="{axes}"/>\n  <joint name="{axes}_joint" type="fixed">\n    <origin xyz="0 0 0" '
                     f'rpy="{" ".join(repr(float(v)) for v in rpy)}"/>\n    <parent link="{ref}"/>\n'
                     f'    <child link="{axes}"/>\n  </joint>\n')  # fmt: skip
            # the frame the URDF link will make; ``plain`` is not used after this (its pin.Data has one frame less)
            model.addFrame(pin.Frame(axes, 0, 0, pin.SE3(P, np.zeros(3)), pin.FrameType.BODY))
            turn = np.round(np.degrees(rpy), 1).tolist()
            axes_note = (f"axes {axes!r}: the axes of {ref!r} turned by rpy {turn} deg (the quarter turns nearest "
                         f"{frame!r} at home), so that roll, pitch and yaw start near 0, away from the rpy singularity "
                         "at pitch +-90 deg")  # fmt: skip
            ref = axes
            pick = coords or _greedy_coordinates(task_mechanism(frame_id(model, ref), tuple(range(6))), q0, n_free)
    coords = pick
    inferred["task"] = rule if given_task else (
        f"frame {frame!r}: {rule}; coordinates {' '.join(coords)}: each that the actuators move independently of "
        "the ones before, one per independent actuator")  # fmt: skip
    if axes_note:
        inferred["task reference"] = axes_note

    kinds = [joint_kind(model, j) for j in motor_ids]
    limits = {m: given_strokes.get(m) or urdf_limits(joints, m) for m in src.motors}
    centre, conditioning = q0, (0.0, 0.0)
    if any(v is None for v in limits.values()):
        mech = task_mechanism(frame_id(model, ref), tuple(TASK_COORDINATES.index(c) for c in coords))
        mech.update(q0)  # not ``plain``: its pin.Data predates the task-axes frame
        out = mech.data.oMf[frame_id(model, frame)].translation
        length = max(float(np.mean([np.linalg.norm(mech.data.oMf[c.frame_b].translation - out) for c in specs])),
                     1e-3)  # fmt: skip
        angular = angular_mask(coords)
        movable = [i for i, m in enumerate(src.motors) if limits[m] is None]
        centre, before, after = _better_centre(mech, q0, movable, kinds, angular, length)
        conditioning = (before, after)
    a0, a = plain.actuator_value(q0), plain.actuator_value(centre)
    stroke_lines = []
    for i, m in enumerate(src.motors):
        limit = limits[m]
        if m in given_strokes:
            (lo, hi), how = given_strokes[m], "given"
        elif limit is not None:
            (lo, hi), how = limit, "the URDF joint limits"
        else:
            lo, hi, how = _default_stroke(float(a[i]), float(a0[i]), kinds[i], conditioning)
        inferred[f"stroke {m}"] = how
        stroke_lines.append((m, lo, hi, how))
    block = _block_xml(src, frame, ref, coords, stroke_lines, groups, inferred, workspace)
    return _with_block(src, extra + block), inferred


def _check_names(
    model: pin.Model, src: ImportSource, joints: dict[str, ET.Element], given_strokes: dict[str, tuple[float, float]]
) -> None:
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
    for name in given_strokes:
        if name not in src.motors:
            raise RobotDescriptionError(
                f"stroke given for {name!r}, which is not an actuator ({', '.join(src.motors)})"
            )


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
    frame: str,
    ref: str,
    coords: tuple[str, ...],
    strokes: list[tuple[str, float, float, str]],
    groups: list[tuple[str, str, str]],
    inferred: Mapping[str, str],
    workspace: WorkspaceNotes | None = None,
) -> str:
    """The ``<pkpmp>`` block, each value preceded by a comment saying where it came from."""
    ind = "    "
    lines = ['  <pkpmp version="2">', f"{ind}<!-- task: {xml_comment(inferred['task'])} -->"]
    if "task reference" in inferred:
        lines.append(f"{ind}<!-- task reference: {xml_comment(inferred['task reference'])} -->")
    task = f'{ind}<task frame="{frame}" reference="{ref}" coordinates="{" ".join(coords)}"'
    if workspace is None:
        lines.append(task + "/>")
    else:
        ws_lo, ws_hi, home, notes = workspace
        for what in ("workspace", "home"):
            lines.append(f"{ind}<!-- {what}: {xml_comment(notes.get(what, 'given'))} -->")
        lines.append(task + ">")
        for c, a, b, h in zip(coords, ws_lo, ws_hi, home):
            lines.append(f'{ind}  <coordinate name="{c}" min="{float(a)!r}" max="{float(b)!r}" home="{float(h)!r}"/>')
        lines.append(f"{ind}</task>")
    for k, (a, b, kind) in enumerate(src.closures):
        lines.append(f'{ind}<closure name="loop{k + 1}" frame_a="{a}" frame_b="{b}" type="{kind}"/>')
    for m, lo, hi, how in strokes:
        lines.append(f"{ind}<!-- stroke of {m}: {xml_comment(how)} -->")
        lines.append(f'{ind}<actuator joint="{m}" min="{float(lo)!r}" max="{float(hi)!r}"/>')
    for g in groups:
        what = inferred.get(f"spherical {g[-1]}", "a ball joint of the source")
        lines.append(f"{ind}<!-- {xml_comment(what)} -->")
        lines.append(f'{ind}<spherical joints="{" ".join(g)}"/>')
    lines.append("  </pkpmp>")
    return "\n".join(lines)


def xml_comment(text: str) -> str:
    """Text safe inside an XML comment (which may not contain ``--``)."""
    while "--" in text:
        text = text.replace("--", "- -")
    return text


def _with_block(src: ImportSource, block: str) -> str:
    text = src.urdf_text.rstrip()
    end = text.rfind("</robot>")
    return text[:end].rstrip() + "\n" + block + "\n</robot>\n"
