"""URDF + closure YAML (the Gepetto ``example-parallel-robots`` convention) read as an import source.

The YAML next to a URDF names what the URDF tree cannot say (``docs/robot-format.md``):

- ``closed_loop``: pairs ``[A, B]`` of frames (links *or joints*) that coincide when assembled;
- ``type``: one per pair, ``3d`` (the origins coincide) or ``6d`` (the frames coincide); when the key is
  missing every pair is ``6d`` (the convention's default, reported);
- ``name_mot``: the actuated joints;
- ``joint_name`` / ``joint_type`` (optional): joints to re-type, ``SPHERICAL`` (a ball joint at the joint's
  origin) or ``UJOINT_AB`` (a universal joint: about the joint frame's axis ``A``, then ``B`` of the rotated
  frame; ``A``, ``B`` in ``X Y Z``).

Re-typed joints are rewritten in the URDF text as chains of revolutes joined by massless links, which the
pkpmp format already reads (a ``SPHERICAL`` one as three revolutes about ``x y z`` through the joint's
origin, merged by a ``<spherical>`` element into one Pinocchio ``JointModelSpherical`` named like the joint),
so a re-typed description and the file ``pkpmp import`` writes from it are the same model.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import yaml

from pkpmp.errors import RobotDescriptionError, did_you_mean
from pkpmp.robot.source import ClosurePair, ImportSource
from pkpmp.robot.xmltree import joint_link, parse_xml

__all__ = ["find_closures_yaml", "read_urdf_yaml"]

_KEYS = {"closed_loop", "type", "name_mot", "joint_name", "joint_type"}
_MAX_YAML_BYTES = 4 * 1024**2
_AXES = {"X": "1 0 0", "Y": "0 1 0", "Z": "0 0 1"}


def find_closures_yaml(urdf: Path) -> Path | None:
    """The closure YAML of a URDF when none is given: ``<stem>.yaml`` beside it, else ``robot.yaml``
    (the Gepetto layout ``robots/<robot>/robot.{urdf,yaml}``); ``None`` when there is neither."""
    for cand in (urdf.with_suffix(".yaml"), urdf.with_suffix(".yml"), urdf.parent / "robot.yaml"):
        if cand.is_file():
            return cand
    return None


def _load_yaml(path: Path) -> dict:
    if not path.is_file():
        raise RobotDescriptionError(f"closure file {path} does not exist; give the YAML naming the loop closures")
    if path.stat().st_size > _MAX_YAML_BYTES:
        raise RobotDescriptionError(f"closure file {path} is {path.stat().st_size / 1e6:.0f} MB; a closure YAML is "
                                    "a few lines")  # fmt: skip
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, UnicodeDecodeError) as e:
        raise RobotDescriptionError(f"cannot read closure file {path}: {e}") from e
    except yaml.YAMLError as e:
        where = getattr(e, "problem_mark", None)
        at = f" at line {where.line + 1}" if where is not None else ""
        raise RobotDescriptionError(f"closure file {path} is not valid YAML{at}: {getattr(e, 'problem', e)}") from e
    if not isinstance(data, dict):
        raise RobotDescriptionError(
            f"closure file {path} must be a YAML mapping with keys closed_loop, type, name_mot; got "
            f"{type(data).__name__}"
        )
    unknown = set(data) - _KEYS
    if unknown:
        raise RobotDescriptionError(
            f"closure file {path}: unknown key(s) {sorted(map(str, unknown))}; valid: {', '.join(sorted(_KEYS))}"
        )
    return data


def _names(data: dict, key: str, path: Path, required: bool = True) -> list[str]:
    v = data.get(key)
    if v is None:
        if required:
            raise RobotDescriptionError(f"closure file {path}: missing key {key!r} (a list of names)")
        return []
    if not isinstance(v, list) or not all(isinstance(x, str) and x for x in v):
        raise RobotDescriptionError(f"closure file {path}: {key} must be a list of names, got {v!r}"[:300])
    return list(v)


def read_urdf_yaml(urdf_path: Path, text: str, yaml_path: Path) -> ImportSource:
    """The import source of a URDF tree (``text``, read from ``urdf_path``) and its closure YAML.

    Raises:
        RobotDescriptionError: malformed YAML, a closure pair that is not two names, a type other than
            3d/6d, a re-typing that is unknown or names a joint that is not a revolute.
    """
    data = _load_yaml(yaml_path)
    pairs = data.get("closed_loop")
    if not isinstance(pairs, list) or not pairs:
        raise RobotDescriptionError(f"closure file {yaml_path}: closed_loop must be a non-empty list of [A, B] frame "
                                    "pairs")  # fmt: skip
    for p in pairs:
        if not (isinstance(p, list) and len(p) == 2 and all(isinstance(x, str) and x for x in p)):
            raise RobotDescriptionError(f"closure file {yaml_path}: closed_loop entry {p!r} is not a pair [A, B] of "
                                        "frame names")  # fmt: skip
    inferred = {}
    if "type" in data:
        kinds = _names(data, "type", yaml_path)
        if len(kinds) != len(pairs):
            raise RobotDescriptionError(
                f"closure file {yaml_path}: {len(kinds)} types for {len(pairs)} closed_loop pairs; give one per pair"
            )
        kinds = [k.lower() for k in kinds]
        if bad := [k for k in kinds if k not in ("3d", "6d")]:
            raise RobotDescriptionError(f"closure file {yaml_path}: closure type {bad[0]!r} is not supported; valid: "
                                        "3d (the frame origins coincide), 6d (the frames coincide)")  # fmt: skip
    else:
        kinds = ["6d"] * len(pairs)
        inferred["closure types"] = "6d for every pair (the YAML has no 'type' key: the convention's default)"
    motors = _names(data, "name_mot", yaml_path)
    retype_names = _names(data, "joint_name", yaml_path, required=False)
    retype_types = _names(data, "joint_type", yaml_path, required=False)
    if len(retype_names) != len(retype_types):
        raise RobotDescriptionError(
            f"closure file {yaml_path}: {len(retype_names)} joint_name entries for {len(retype_types)} joint_type "
            "entries; give one type per joint"
        )
    root = parse_xml(text, str(urdf_path), "robot", "a URDF file")
    sphericals = []
    for jn, jt in zip(retype_names, retype_types):
        group = _retype(root, jn, jt.upper(), yaml_path)
        if group:
            sphericals.append(group)
        inferred[f"joint {jn}"] = f"re-typed {jt.upper()} by the YAML (written as revolutes joined by massless links)"
    urdf_text = ET.tostring(root, encoding="unicode") if retype_names else text
    closures: list[ClosurePair] = [(a, b, "3d" if k == "3d" else "6d") for (a, b), k in zip(pairs, kinds)]
    return ImportSource(
        name=root.get("name") or urdf_path.stem,
        source=f"{urdf_path} + {yaml_path.name}",
        urdf_text=urdf_text,
        closures=closures,
        motors=motors,
        sphericals=sphericals,
        inferred=inferred,
        header=f"imported by pkpmp from {urdf_path.name} and its closure file {yaml_path.name}",
    )


def _massless_link(name: str) -> ET.Element:
    link = ET.Element("link", name=name)
    inertial = ET.SubElement(link, "inertial")
    ET.SubElement(inertial, "mass", value="0")
    ET.SubElement(inertial, "inertia", ixx="0", ixy="0", ixz="0", iyy="0", iyz="0", izz="0")
    return link


def _retype(root: ET.Element, name: str, kind: str, yaml_path: Path) -> tuple[str, str, str] | None:
    """Rewrite joint ``name`` as the chain of revolutes of ``kind`` (in place); the spherical group, if any."""
    joints = {j.get("name", ""): j for j in root.findall("joint")}
    if name not in joints:
        raise RobotDescriptionError(f"closure file {yaml_path}: joint_name " + did_you_mean("joint", name, joints))
    j = joints[name]
    if j.get("type") not in ("revolute", "continuous", "fixed"):
        raise RobotDescriptionError(f"closure file {yaml_path}: joint {name!r} is {j.get('type')}; only a revolute, "
                                    "continuous or fixed joint can be re-typed")  # fmt: skip
    if kind == "SPHERICAL":
        axes = ["X", "Y", "Z"]
    elif kind.startswith("UJOINT_") and len(kind) == 9 and set(kind[7:]) <= set(_AXES) and kind[7] != kind[8]:
        axes = [kind[7], kind[8]]
    else:
        raise RobotDescriptionError(
            f"closure file {yaml_path}: joint_type {kind!r} of joint {name!r} is not supported; valid: SPHERICAL, "
            "UJOINT_AB with A != B in X Y Z (e.g. UJOINT_XY)"
        )
    existing = {el.get("name") for el in (*root.findall("joint"), *root.findall("link"))}
    chain = [f"{name}_{a.lower()}" for a in axes[:-1]]
    links = [f"{name}_link{k + 1}" for k in range(len(chain))]
    if clash := next((n for n in chain + links if n in existing), None):
        raise RobotDescriptionError(f"re-typing joint {name!r} needs the name {clash!r}, which the URDF already uses")
    parent = joint_link(j, "parent")
    origin = j.find("origin")
    index = list(root).index(j)
    for k, (jn, ax) in enumerate(zip(chain, axes)):
        new = ET.Element("joint", name=jn, type="continuous")
        if k == 0 and origin is not None:
            new.append(ET.Element("origin", dict(origin.attrib)))
        ET.SubElement(new, "parent", link=parent if k == 0 else links[k - 1])
        ET.SubElement(new, "child", link=links[k])
        ET.SubElement(new, "axis", xyz=_AXES[ax])
        root.insert(index, _massless_link(links[k]))
        root.insert(index + 1, new)
        index += 2
    # the joint itself becomes the last revolute of the chain, at the identity of the previous link
    j.set("type", "continuous")
    parent_el = j.find("parent")
    if parent_el is not None:  # the tree was checked: every joint has one
        parent_el.set("link", links[-1])
    if origin is not None:
        j.remove(origin)
    for el in j.findall("axis") + j.findall("limit"):
        j.remove(el)
    ET.SubElement(j, "axis", xyz=_AXES[axes[-1]])
    return (chain[0], chain[1], name) if kind == "SPHERICAL" else None
