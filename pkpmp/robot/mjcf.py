"""MJCF (MuJoCo) descriptions read as an import source, through Pinocchio's MJCF parser.

What is read: the body tree with ``hinge``, ``slide`` and ``ball`` joints, ``<equality><connect>`` (a 3-D
closure) and ``<weld>`` (a 6-D closure), and the joints the ``<actuator>`` elements drive (the motors, in
order; an affine position servo's ``ctrl`` is the actuator coordinate, offset included: ``pkpmp export mjcf``
writes one, and its files re-import as the same mechanism). The tree is written out as URDF (ball joints as
three revolutes merged by a ``<spherical>`` element, equality anchors as fixed links named ``<equality>_a`` /
``_b``) so that the pkpmp loader reads it like any other description, and ``pkpmp import`` can write it as an
editable file.

Before Pinocchio sees the file, pkpmp resolves what Pinocchio 4.1's parser mishandles (measured):

- ``class=`` / ``childclass=`` naming a class that ``<default>`` does not define makes it raise a bare
  ``IndexError: unordered_map::at``: pkpmp expands every default itself (nested classes inherit from their
  parent; an element takes its ``class``, else the nearest ancestor body's ``childclass``, else ``main``) and
  names an undefined class in a one-line error;
- ``<include file=...>`` is inlined (relative to the including file);
- joint ranges are read from the XML (with ``<compiler angle>``, degrees by default): Pinocchio converts a
  ``slide`` joint's range as if it were an angle under ``angle="degree"``.

Refused with a one-line reason: free joints, several joints in one body, equality constraints other than
connect and weld, actuators on tendons or sites.
"""

from __future__ import annotations

import math
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any, Literal

import pinocchio as pin

from pkpmp.errors import RobotDescriptionError
from pkpmp.mechanism.joints import joint_axis_local, joint_kind
from pkpmp.robot.source import ClosurePair, ImportSource
from pkpmp.robot.xmltree import UNLIMITED_LIMIT, parse_xml

__all__ = ["read_mjcf", "resolve_mjcf"]

_ACTUATORS = {"motor", "position", "velocity", "general", "intvelocity", "damper", "cylinder", "muscle", "adhesion"}
_MAX_INCLUDES = 32


def _inline_includes(root: ET.Element, folder: Path, depth: int = 0) -> None:
    for parent in list(root.iter()):
        for k, child in enumerate(list(parent)):
            if child.tag != "include":
                continue
            path = folder / child.get("file", "")
            if depth > _MAX_INCLUDES or not path.is_file():
                raise RobotDescriptionError(f"MJCF <include file={child.get('file')!r}>: no such file {path}")
            try:
                inc = ET.parse(path).getroot()
            except ET.ParseError as e:
                raise RobotDescriptionError(f"MJCF include {path} is not XML: {e}") from e
            _inline_includes(inc, path.parent, depth + 1)
            parent.remove(child)
            for j, el in enumerate(inc if inc.tag == "mujocoinclude" or inc.tag == "mujoco" else [inc]):
                parent.insert(k + j, el)


def _defaults(root: ET.Element) -> dict[str, dict[str, dict[str, str]]]:
    """class -> element tag -> attributes, as MuJoCo reads ``<default>`` (``main`` at the top).

    A section's own elements are read first, then its nested classes, each starting from a copy of its
    parent as it is at that moment; several top-level sections all add to ``main`` in order (valid MJCF,
    which onshape-to-robot writes), so a class of an earlier section does not see what a later one adds.

    Raises:
        RobotDescriptionError: a class defined twice (MuJoCo refuses it too).
    """
    out: dict[str, dict[str, dict[str, str]]] = {"main": {}}

    def walk(el: ET.Element, name: str, inherited: dict[str, dict[str, str]] | None) -> None:
        if inherited is not None:  # a nested class: new, from a copy of its parent
            if name in out:
                raise RobotDescriptionError(f"MJCF <default class={name!r}> is defined twice")
            out[name] = {tag: dict(attrs) for tag, attrs in inherited.items()}
        mine = out[name]
        for child in el:
            if isinstance(child.tag, str) and child.tag != "default":
                mine.setdefault(child.tag, {}).update(child.attrib)
        for child in el:
            if child.tag == "default":
                walk(child, child.get("class", ""), mine)

    for top in root.findall("default"):
        if top.get("class", "main") != "main":
            raise RobotDescriptionError(
                f"MJCF top-level <default class={top.get('class')!r}>: a top-level default is the class 'main'"
            )
        walk(top, "main", None)
    return out


def _apply_defaults(root: ET.Element, defaults: dict) -> None:
    known = sorted(defaults)

    def cls(name: str, where: str) -> dict:
        if name not in defaults:
            raise RobotDescriptionError(f"MJCF {where}: class {name!r} is not defined in <default> (defined: "
                                        f"{', '.join(known) or 'none'})")  # fmt: skip
        return defaults[name]

    def visit(el: ET.Element, childclass: str) -> None:
        for child in el:
            if not isinstance(child.tag, str) or child.tag == "default":
                continue
            where = f"<{child.tag} name={child.get('name', '?')!r}>"
            name = child.get("class") or childclass
            merged = dict(cls(name, where).get(child.tag, {}))
            merged.update(child.attrib)
            merged.pop("class", None)
            child.attrib.clear()
            child.attrib.update(merged)
            inner = child.attrib.pop("childclass", None) if child.tag == "body" else None
            if inner is not None:
                cls(inner, where)
            visit(child, inner or childclass)

    for section in ("worldbody", "equality", "actuator", "tendon", "contact", "sensor"):
        for el in root.findall(section):
            visit(el, "main")
    for el in root.findall("default"):
        root.remove(el)


def resolve_mjcf(path: Path, text: str) -> tuple[ET.Element, str]:
    """The MJCF tree with includes inlined and defaults expanded, and its text.

    Raises:
        RobotDescriptionError: not XML, not ``<mujoco>``, a missing include, an undefined class.
    """
    root = parse_xml(text, str(path), "mujoco", "an MJCF file")
    _inline_includes(root, path.parent)
    _apply_defaults(root, _defaults(root))
    return root, ET.tostring(root, encoding="unicode")


def _angle_scale(root: ET.Element) -> float:
    comp = root.find("compiler")
    angle = comp.get("angle", "degree") if comp is not None else "degree"
    if angle not in ("degree", "radian"):
        raise RobotDescriptionError(f"MJCF <compiler angle={angle!r}>: expected degree or radian")
    return math.pi / 180.0 if angle == "degree" else 1.0


def _joint_ranges(root: ET.Element) -> dict[str, tuple[float, float]]:
    """Joint name -> range in SI units, for limited hinge and slide joints (``limited`` true, or ``auto``
    with a range, MuJoCo's default)."""
    scale = _angle_scale(root)
    out = {}
    for j in root.iter("joint"):
        kind = j.get("type", "hinge")
        limited = j.get("limited", "auto")
        if kind not in ("hinge", "slide") or j.get("range") is None or limited == "false":
            continue
        try:
            lo, hi = (float(v) for v in j.get("range", "").split())
        except ValueError as e:
            raise RobotDescriptionError(
                f"MJCF joint {j.get('name')!r}: range {j.get('range')!r} is not two numbers"
            ) from e
        s = scale if kind == "hinge" else 1.0
        if hi > lo:
            out[j.get("name", "")] = (lo * s, hi * s)
    return out


#: the body pkpmp wraps MuJoCo's world in, so that Pinocchio places the root bodies as MuJoCo does
WORLD_BODY = "pkpmp_world"
_QPOS_SIZE = {"free": 7, "ball": 4, "hinge": 1, "slide": 1}


def _joints_in_order(root: ET.Element) -> list[tuple[ET.Element, ET.Element, str]]:
    """``(body, joint, type)`` of every joint in MuJoCo's order (the bodies depth first, a body's joints in order):
    the order of ``qpos``."""
    out = []

    def visit(body: ET.Element) -> None:
        for el in body:
            if el.tag == "freejoint":
                out.append((body, el, "free"))
            elif el.tag == "joint":
                out.append((body, el, el.get("type", "hinge")))
        for child in body.findall("body"):
            visit(child)

    for wb in root.findall("worldbody"):
        for body in wb.findall("body"):
            visit(body)
    return out


def _numbers(el: ET.Element, attr: str, what: str) -> list[float]:
    try:
        values = [float(v) for v in el.get(attr, "").split()]
    except ValueError as e:
        raise RobotDescriptionError(f"MJCF {what}: {attr}={el.get(attr)!r} is not a list of numbers") from e
    if not all(math.isfinite(v) for v in values):
        raise RobotDescriptionError(f"MJCF {what}: {attr}={el.get(attr)!r} must be finite")
    return values


def _start_qpos(root: ET.Element, joints: list[tuple[ET.Element, ET.Element, str]]) -> tuple[list[float], str]:
    """The configuration the mechanism is in before assembly, as MuJoCo's ``qpos``, and where it comes from:
    the keyframe named ``home``, else the first keyframe, else ``qpos0`` (each joint at its ``ref``, each ball
    and free joint as drawn): the pose the file is drawn in."""
    scale = _angle_scale(root)
    qpos0: list[float] = []
    for body, j, kind in joints:
        if kind == "free":
            qpos0 += _numbers(body, "pos", "body") or [0.0, 0.0, 0.0]
            qpos0 += _numbers(body, "quat", "body") or [1.0, 0.0, 0.0, 0.0]
        elif kind == "ball":
            qpos0 += [1.0, 0.0, 0.0, 0.0]
        else:
            ref = float(j.get("ref", "0"))
            qpos0.append(ref * scale if kind == "hinge" else ref)
    keys = [k for kf in root.findall("keyframe") for k in kf.findall("key")]
    key = next((k for k in keys if k.get("name") == "home"), keys[0] if keys else None)
    if key is None or key.get("qpos") is None:
        return qpos0, "qpos0 (the joints' ref values: the configuration the file is drawn in)"
    qpos = _numbers(key, "qpos", f"<key name={key.get('name', '')!r}>")
    if len(qpos) != len(qpos0):
        raise RobotDescriptionError(f"MJCF <key name={key.get('name', '')!r}>: qpos has {len(qpos)} values, the model "
                                    f"{len(qpos0)} (its joints' positions in order)")  # fmt: skip
    which = "'home'" if key.get("name") == "home" else f"{key.get('name', '')!r} (the first)"
    return qpos, f"the MJCF keyframe {which}"


def _for_pinocchio(root: ET.Element) -> tuple[ET.Element, dict[str, list[float]], str, dict[str, str]]:
    """The resolved MJCF tree rewritten so that Pinocchio 4.1's parser reads it as MuJoCo does, the start
    values of its joints (``name -> qpos slice``), where they come from, and notes for ``pkpmp check``.

    - the world's bodies are wrapped in one body (:data:`WORLD_BODY`): Pinocchio drops the placement of a body
      directly in ``<worldbody>`` (measured: a root body at ``pos="0.1 0 0.5"`` came out at the origin);
    - a free joint is removed and its body placed where the start configuration puts it (pkpmp fixes a
      floating base for kinematics);
    - keyframes are removed (pkpmp reads them itself: Pinocchio refuses one whose size no longer matches);
    - geoms kinematics does not need and Pinocchio cannot read (``sdf`` plugins, ``plugin`` children) are
      removed; ``<equality><joint>`` is read by pkpmp (as a mimic joint), not by Pinocchio.
    """
    import copy

    tree = copy.deepcopy(root)
    joints = _joints_in_order(tree)
    qpos, source = _start_qpos(tree, joints)
    start: dict[str, list[float]] = {}
    notes: dict[str, str] = {}
    k = 0
    for body, j, kind in joints:
        size = _QPOS_SIZE.get(kind, 1)
        values = qpos[k : k + size]
        k += size
        if kind == "free":
            if source.startswith("the MJCF keyframe"):  # else qpos0: the body stays as drawn
                for attr in ("pos", "quat", "euler", "axisangle", "xyaxes", "zaxis"):
                    body.attrib.pop(attr, None)
                body.set("pos", " ".join(repr(v) for v in values[:3]))
                body.set("quat", " ".join(repr(v) for v in values[3:]))
            body.remove(j)
            notes[f"fixed {body.get('name', '?')}"] = (f"its free joint fixed at the pose of {source} (a parallel "
                                                      "robot's base does not float)")  # fmt: skip
        elif j.get("name"):
            start[j.get("name", "")] = values
    for kf in tree.findall("keyframe"):
        tree.remove(kf)
    for parent in list(tree.iter()):
        for geom in [g for g in parent if g.tag == "geom"]:
            if geom.get("type") == "sdf" or geom.find("plugin") is not None:
                parent.remove(geom)
    for eq in tree.findall("equality"):
        for el in [e for e in eq if e.tag == "joint"]:
            eq.remove(el)
    for wb in tree.findall("worldbody"):
        world = ET.Element("body", name=WORLD_BODY)
        for child in list(wb):
            wb.remove(child)
            world.append(child)
        wb.append(world)
    return tree, start, source, notes


def _mimics(root: ET.Element, start0: dict[str, float]) -> tuple[dict[str, tuple[str, float, float]], dict[str, float]]:
    """``<equality><joint>``: linear couplings as mimic joints ``joint1 -> (joint2, multiplier, offset)`` and
    joints fixed at a value (no ``joint2``). MuJoCo's constraint is ``y - y0 = c0 + c1 (x - x0)`` with ``y0``, ``x0``
    the joints' ``qpos0`` values (their ``ref``: ``start0``, not a keyframe's), so ``y = c1 x + (c0 + y0 - c1 x0)``.

    Raises:
        RobotDescriptionError: a coupling that is not linear (``polycoef`` beyond the first two), or a joint
            that is not there.
    """
    mimics: dict[str, tuple[str, float, float]] = {}
    fixed: dict[str, float] = {}
    for eq in root.findall("equality"):
        for el in eq.findall("joint"):
            if el.get("active", "true") == "false":
                continue
            a, b = el.get("joint1", ""), el.get("joint2")
            coef = (_numbers(el, "polycoef", f"<equality><joint joint1={a!r}>") or [0.0, 1.0]) + [0.0] * 5
            if a not in start0 or (b is not None and b not in start0):
                missing = a if a not in start0 else b
                raise RobotDescriptionError(f"MJCF <equality><joint>: no hinge or slide joint {missing!r}")
            if any(abs(c) > 0 for c in coef[2:5]):
                raise RobotDescriptionError(
                    f"MJCF <equality><joint joint1={a!r}>: polycoef {coef[:5]} is not linear; pkpmp reads linear "
                    "couplings (a mimic joint: polycoef c0 c1 0 0 0)"
                )
            if b is None:
                fixed[a] = coef[0] + start0[a]
            else:
                mimics[a] = (b, coef[1], coef[0] + start0[a] - coef[1] * start0[b])
    return mimics, fixed


def _primaries_first(
    urdf: str, mimics: dict[str, tuple[str, float, float]], motors: set[str]
) -> dict[str, tuple[str, float, float]]:
    """The couplings turned round where the follower comes first in the tree Pinocchio builds from the URDF
    (its parser needs a mimic joint's primary built before it): ``y = m x + o`` as ``x = y / m - o / m``.

    Raises:
        RobotDescriptionError: a follower that comes first and cannot be turned round (its primary is a motor,
            or ``m = 0``).
    """
    order = {n: j for j, n in enumerate(pin.buildModelFromXML(urdf).names)}
    out: dict[str, tuple[str, float, float]] = {}
    for a, (b, m, o) in mimics.items():
        if order[b] < order[a]:
            out[a] = (b, m, o)
        elif b not in motors and m != 0.0:
            out[b] = (a, 1.0 / m, -o / m)
        else:
            raise RobotDescriptionError(
                f"MJCF <equality><joint joint1={a!r} joint2={b!r}>: Pinocchio builds {a!r} before {b!r} and a mimic "
                f"joint needs its primary first; {b!r} {'is a motor' if b in motors else 'has multiplier 0'}, so the "
                "coupling cannot be turned round: make the motor joint2's joint come first in the body tree"
            )
    return out


def _check_supported(root: ET.Element) -> list[str]:
    """Refuse what pkpmp does not build on; return the actuated joints in actuator order."""
    for body in root.iter("body"):
        name = body.get("name", "?")
        joints = body.findall("joint")
        if len(joints) > 1:
            raise RobotDescriptionError(f"MJCF body {name!r} has {len(joints)} joints: write each as a nested body "
                                        "(pkpmp reads one joint per body)")  # fmt: skip
        for j in joints:
            if not j.get("name"):
                raise RobotDescriptionError(f"MJCF body {name!r}: its joint has no name (pkpmp names joints in errors, "
                                            "strokes and trajectories)")  # fmt: skip
    eq = root.find("equality")
    for el in eq if eq is not None else []:
        if el.tag not in ("connect", "weld", "joint"):
            raise RobotDescriptionError(f"MJCF <equality><{el.tag}> is not supported: pkpmp reads loop closures as "
                                        "<connect> (3-D) and <weld> (6-D), and linear <joint> couplings")  # fmt: skip
    motors: list[str] = []
    act = root.find("actuator")
    for el in act if act is not None else []:
        if el.tag not in _ACTUATORS:
            continue
        if el.get("joint") is None:
            what = next((k for k in ("tendon", "site", "body", "jointinparent") if el.get(k)), "no joint")
            raise RobotDescriptionError(f"MJCF actuator {el.get('name', el.tag)!r} drives a {what}: pkpmp reads "
                                        "actuators on joints")  # fmt: skip
        motors.append(el.get("joint", ""))
    if not motors:
        raise RobotDescriptionError("the MJCF file has no <actuator> on a joint: pkpmp needs the actuated joints")
    return motors


def _servo_offsets(root: ET.Element) -> dict[str, float]:
    """The actuator coordinate of each joint driven by an affine position servo, as MuJoCo defines its ``ctrl``: a
    ``<general gaintype="fixed" biastype="affine">`` with ``gainprm = kp`` and ``biasprm = (b0, -kp, b2)`` pushes
    with ``kp (ctrl - length) + b0 + b2 dq``, so it holds ``length = ctrl + b0 / kp``: ``ctrl`` is the joint value
    plus ``-b0 / kp`` (``gear`` 1). pkpmp's actuator coordinate is that ``ctrl`` (a ``<position>`` servo: the joint
    value)."""
    out: dict[str, float] = {}
    act = root.find("actuator")
    for el in act if act is not None else []:
        if el.tag != "general" or el.get("joint") is None or el.get("biastype") != "affine":
            continue
        if el.get("gaintype", "fixed") != "fixed":
            continue
        what = f"MJCF actuator {el.get('name', el.get('joint'))!r}"
        gain = (_numbers(el, "gainprm", what) or [1.0])[0]
        bias = _numbers(el, "biasprm", what) + [0.0] * 3
        gear = (_numbers(el, "gear", what) or [1.0])[0]
        if gain != 0.0 and gear == 1.0 and math.isclose(bias[1], -gain, rel_tol=1e-9) and bias[0] != 0.0:
            out[el.get("joint", "")] = -bias[0] / gain
    return out


def _origin(M: pin.SE3) -> str:
    xyz = " ".join(repr(float(v)) for v in M.translation)
    rpy = " ".join(repr(float(v)) for v in pin.rpy.matrixToRpy(M.rotation))
    return f'<origin xyz="{xyz}" rpy="{rpy}"/>'


def _inertial(inertia: pin.Inertia) -> str:
    if inertia.mass <= 0:
        return ""
    I = inertia.inertia
    c = " ".join(repr(float(v)) for v in inertia.lever)
    entries = {"ixx": (0, 0), "ixy": (0, 1), "ixz": (0, 2), "iyy": (1, 1), "iyz": (1, 2), "izz": (2, 2)}
    terms = " ".join(f'{k}="{float(I[ij])!r}"' for k, ij in entries.items())
    return f'<inertial><origin xyz="{c}"/><mass value="{float(inertia.mass)!r}"/><inertia {terms}/></inertial>'


def _urdf_of(
    model: pin.Model,
    constraints: list[tuple[Any, Literal["3d", "6d"]]],
    ranges: dict[str, tuple[float, float]],
    name: str,
    motors: set[str],
    mimics: dict[str, tuple[str, float, float]],
) -> tuple[str, list[ClosurePair], list[tuple[str, str, str]], dict[str, str]]:
    """URDF text of a Pinocchio model, the closures ``(a, b, kind)``, the spherical groups, and the MJCF body
    name of each link pkpmp named after its joint (``passive_7_link -> xl_330``)."""
    links: list[str] = []
    joints: list[str] = []
    groups: list[tuple[str, str, str]] = []
    link_of = {0: "world"}
    names = {f.name for f in model.frames} | set(model.names)

    def fresh(n: str) -> str:
        k, out = 1, n
        while out in names:
            k, out = k + 1, f"{n}{k}"
        names.add(out)
        return out

    links.append('  <link name="world"/>')
    for j in range(1, model.njoints):
        jn, kind = model.names[j], joint_kind(model, j)
        link = fresh(f"{jn}_link")
        link_of[j] = link
        parent, M = link_of[model.parents[j]], model.jointPlacements[j]
        if kind == "spherical":
            chain = [fresh(f"{jn}_x"), fresh(f"{jn}_y"), jn]
            mids = [fresh(f"{jn}_link1"), fresh(f"{jn}_link2")]
            for k, (cj, ax) in enumerate(zip(chain, ("1 0 0", "0 1 0", "0 0 1"))):
                p, c = (parent if k == 0 else mids[k - 1]), (mids[k] if k < 2 else link)
                o = _origin(M) if k == 0 else ""
                joints.append(f'  <joint name="{cj}" type="continuous">{o}<parent link="{p}"/><child link="{c}"/>'
                              f'<axis xyz="{ax}"/></joint>')  # fmt: skip
            links.extend(f'  <link name="{m}"/>' for m in mids)
            groups.append(tuple(chain))
        elif kind in ("revolute", "prismatic"):
            axis = " ".join(repr(float(v)) for v in joint_axis_local(model, j))
            lim = ranges.get(jn)
            limit = f'<limit lower="{lim[0]!r}" upper="{lim[1]!r}" effort="0" velocity="0"/>' if lim else ""
            # an unlimited hinge is a continuous joint, unless it is a motor (an actuator coordinate is an angle)
            urdf_kind = kind if lim or kind == "prismatic" or jn in motors else "continuous"
            if not lim and urdf_kind != "continuous":
                limit = UNLIMITED_LIMIT  # URDF needs one; the stroke: the importer default (ImportSource.limits)
            mimic = ""
            if jn in mimics:
                primary, multiplier, offset = mimics[jn]
                mimic = f'<mimic joint="{primary}" multiplier="{multiplier!r}" offset="{offset!r}"/>'
            joints.append(f'  <joint name="{jn}" type="{urdf_kind}">{_origin(M)}<parent link="{parent}"/>'
                          f'<child link="{link}"/><axis xyz="{axis}"/>{limit}{mimic}</joint>')  # fmt: skip
        else:
            raise RobotDescriptionError(f"MJCF joint {jn!r} is {model.joints[j].shortname()}: pkpmp reads hinge, slide "
                                        "and ball joints")  # fmt: skip
        links.append(f'  <link name="{link}">{_inertial(model.inertias[j])}</link>')
    body_names: dict[str, str] = {}
    for f in model.frames:
        if f.type not in (pin.FrameType.BODY, pin.FrameType.OP_FRAME) or f.name in ("universe", "world", WORLD_BODY):
            continue
        if f.type == pin.FrameType.BODY and f.placement.isIdentity() and f.parentJoint > 0:
            body_names.setdefault(link_of[f.parentJoint], f.name)
        links.append(f'  <link name="{f.name}"/>')
        joints.append(f'  <joint name="{fresh(f.name + "_frame")}" type="fixed">{_origin(f.placement)}'
                      f'<parent link="{link_of[f.parentJoint]}"/><child link="{f.name}"/></joint>')  # fmt: skip
    closures: list[ClosurePair] = []
    for k, (c, closure_kind) in enumerate(constraints):
        label = c.name or f"equality{k + 1}"
        ends = []
        for side, jid, M in (("a", c.joint1_id, c.joint1_placement), ("b", c.joint2_id, c.joint2_placement)):
            ln = fresh(f"{label}_{side}")
            links.append(f'  <link name="{ln}"/>')
            joints.append(f'  <joint name="{fresh(ln + "_frame")}" type="fixed">{_origin(M)}<parent '
                          f'link="{link_of[jid]}"/><child link="{ln}"/></joint>')  # fmt: skip
            ends.append(ln)
        closures.append((ends[0], ends[1], closure_kind))
    text = f'<robot name="{name}">\n' + "\n".join(links + joints) + "\n</robot>\n"
    return text, closures, groups, body_names


def read_mjcf(path: Path, text: str) -> ImportSource:
    """The import source of an MJCF file (see the module docstring).

    Raises:
        RobotDescriptionError: malformed MJCF, an unsupported feature, an undefined class, a file
            Pinocchio cannot parse (its message), no closure or no actuator.
    """
    root, _ = resolve_mjcf(path, text)
    motors = _check_supported(root)
    ranges = _joint_ranges(root)
    tree, start, start_source, notes = _for_pinocchio(root)
    scale = _angle_scale(root)
    refs = {j.get("name", ""): float(j.get("ref", "0")) * (scale if kind == "hinge" else 1.0)
            for _, j, kind in _joints_in_order(root) if kind in ("hinge", "slide")}  # fmt: skip
    mimics, fixed = _mimics(root, refs)
    with tempfile.TemporaryDirectory(prefix="pkpmp-mjcf-") as tmp:
        f = Path(tmp) / path.name
        f.write_text(ET.tostring(tree, encoding="unicode"))
        try:
            model, points, frames = pin.buildModelAndConstraintsFromMJCF(str(f))
        except Exception as e:  # Pinocchio raises bare RuntimeError / IndexError / ValueError
            raise RobotDescriptionError(
                f"Pinocchio could not read the MJCF file {path}: {type(e).__name__}: {e}"
            ) from e
    constraints: list[tuple[Any, Literal["3d", "6d"]]] = [(c, "3d") for c in points] + [(c, "6d") for c in frames]
    if not constraints:
        raise RobotDescriptionError(f"{path} has no <equality><connect> or <weld>: pkpmp loads closed-loop mechanisms")
    name = root.get("model") or path.stem
    urdf, closures, groups, body_names = _urdf_of(model, constraints, ranges, name, set(motors), {})
    if mimics:
        mimics = _primaries_first(urdf, mimics, set(motors))
        urdf, closures, groups, body_names = _urdf_of(model, constraints, ranges, name, set(motors), mimics)
    inferred = {
        "tree": "the MJCF bodies and joints written as URDF links and joints (ball joints as three revolutes merged "
        "into one spherical joint; equality anchors as fixed links *_a, *_b)",
        **notes,
    }
    for a, (b, m, o) in mimics.items():
        inferred[f"mimic {a}"] = f"<equality><joint>: {a} = {m:g} {b} + {o:g} (a mimic joint)"
    home = {n: _home_value(v) for n, v in start.items() if n not in mimics}
    offsets = {m: v for m, v in _servo_offsets(root).items() if m in motors}
    for motor, off in offsets.items():
        inferred[f"offset {motor}"] = (f"the position servo's ctrl: {motor} + {off:g} (its biasprm b0 = -kp x "
                                       f"{off:g}), the actuator coordinate")  # fmt: skip
    return ImportSource(name=name, source=str(path), urdf_text=urdf, closures=closures, motors=motors,
                        sphericals=groups, inferred=inferred, limits={m: ranges.get(m) for m in motors},
                        start=home, start_source=start_source, fixed=fixed, body_names=body_names, offsets=offsets,
                        header=f"imported by pkpmp from the MJCF file {path.name}")  # fmt: skip


def _home_value(qpos: list[float]) -> float | tuple[float, float, float]:
    """A joint's start value for pkpmp: a hinge or slide value, or a ball joint's quaternion (``w x y z``) as
    roll, pitch, yaw [rad]."""
    if len(qpos) == 1:
        return float(qpos[0])
    w, x, y, z = qpos
    rpy = pin.rpy.matrixToRpy(pin.Quaternion(w, x, y, z).normalized().matrix())
    return (float(rpy[0]), float(rpy[1]), float(rpy[2]))
