"""MJCF (MuJoCo) descriptions read as an import source, through Pinocchio's MJCF parser.

What is read: the body tree with ``hinge``, ``slide`` and ``ball`` joints, ``<equality><connect>`` (a 3-D
closure) and ``<weld>`` (a 6-D closure), and the joints the ``<actuator>`` elements drive (the motors, in
order). The tree is written out as URDF (ball joints as three revolutes merged by a ``<spherical>``
element, equality anchors as fixed links named ``<equality>_a`` / ``_b``) so that the pkpmp loader reads
it like any other description, and ``pkpmp import`` can write it as an editable file.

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
from pkpmp.robot.xmltree import parse_xml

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
    """class -> element tag -> attributes, nested classes inheriting from their parent (``main`` at the top)."""
    out: dict[str, dict[str, dict[str, str]]] = {}

    def walk(el: ET.Element, name: str, inherited: dict) -> None:
        if name in out:
            raise RobotDescriptionError(f"MJCF <default class={name!r}> is defined twice")
        mine = {tag: dict(attrs) for tag, attrs in inherited.items()}
        for child in el:
            if child.tag != "default":
                mine.setdefault(child.tag, {}).update(child.attrib)
        out[name] = mine
        for child in el:
            if child.tag == "default":
                walk(child, child.get("class", ""), mine)

    for top in root.findall("default"):
        walk(top, top.get("class", "main"), {})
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
    defaults = _defaults(root)
    defaults.setdefault("main", {})
    _apply_defaults(root, defaults)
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


def _check_supported(root: ET.Element) -> list[str]:
    """Refuse what pkpmp does not build on; return the actuated joints in actuator order."""
    for body in root.iter("body"):
        name = body.get("name", "?")
        if body.find("freejoint") is not None or any(j.get("type") == "free" for j in body.findall("joint")):
            raise RobotDescriptionError(f"MJCF body {name!r} has a free joint: a parallel robot is fixed to the world; "
                                        "remove it (pkpmp refuses floating bases)")  # fmt: skip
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
        if el.tag not in ("connect", "weld"):
            raise RobotDescriptionError(f"MJCF <equality><{el.tag}> is not supported: pkpmp reads loop closures as "
                                        "<connect> (3-D) and <weld> (6-D)")  # fmt: skip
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
) -> tuple[str, list[ClosurePair], list[tuple[str, str, str]]]:
    """URDF text of a Pinocchio model, the closures ``(a, b, kind)`` and the spherical groups."""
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
            urdf_kind = kind if lim or kind == "prismatic" else "continuous"
            if kind == "prismatic" and not lim:
                limit = '<limit lower="-1e3" upper="1e3" effort="0" velocity="0"/>'  # URDF needs one; no stroke
            joints.append(f'  <joint name="{jn}" type="{urdf_kind}">{_origin(M)}<parent link="{parent}"/>'
                          f'<child link="{link}"/><axis xyz="{axis}"/>{limit}</joint>')  # fmt: skip
        else:
            raise RobotDescriptionError(f"MJCF joint {jn!r} is {model.joints[j].shortname()}: pkpmp reads hinge, slide "
                                        "and ball joints")  # fmt: skip
        links.append(f'  <link name="{link}">{_inertial(model.inertias[j])}</link>')
    for f in model.frames:
        if f.type not in (pin.FrameType.BODY, pin.FrameType.OP_FRAME) or f.name in ("universe", "world"):
            continue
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
    return text, closures, groups


def read_mjcf(path: Path, text: str) -> ImportSource:
    """The import source of an MJCF file (see the module docstring).

    Raises:
        RobotDescriptionError: malformed MJCF, an unsupported feature, an undefined class, a file
            Pinocchio cannot parse (its message), no closure or no actuator.
    """
    root, resolved = resolve_mjcf(path, text)
    motors = _check_supported(root)
    ranges = _joint_ranges(root)
    with tempfile.TemporaryDirectory(prefix="pkpmp-mjcf-") as tmp:
        f = Path(tmp) / path.name
        f.write_text(resolved)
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
    urdf, closures, groups = _urdf_of(model, constraints, ranges, name)
    inferred = {"tree": "the MJCF bodies and joints written as URDF links and joints (ball joints as three "
                "revolutes merged into one spherical joint; equality anchors as fixed links *_a, *_b)"}  # fmt: skip
    return ImportSource(name=name, source=str(path), urdf_text=urdf, closures=closures, motors=motors,
                        sphericals=groups, inferred=inferred,
                        header=f"imported by pkpmp from the MJCF file {path.name}")  # fmt: skip
