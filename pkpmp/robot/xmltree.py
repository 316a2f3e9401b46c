"""Reading description files: XML with a known root, URDF trees checked before Pinocchio sees them, the
Pinocchio model of URDF text, attribute values and frame names in one-line errors.

Pinocchio's URDF parser accepts things that make a corrupt model (a link with two parents builds
silently) and urdfdom prints its errors to the process's stderr; every reader of a description file uses
these helpers, so every format reports the same problems the same way.
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Iterator
from pathlib import Path
from typing import Literal

import numpy as np
import pinocchio as pin

from pkpmp.errors import RobotDescriptionError, did_you_mean
from pkpmp.mechanism.joints import frame_id

__all__ = [
    "MAX_DESCRIPTION_BYTES",
    "UNLIMITED_LIMIT",
    "build_urdf_model",
    "check_tree",
    "find_frame",
    "frame_names",
    "joint_link",
    "number_attribute",
    "parse_xml",
    "read_text",
    "root_link",
    "urdf_limits",
    "xml_comment",
]

#: the ``<limit>`` pkpmp writes for an unlimited motor (URDF needs one on a revolute joint): not a stroke, and
#: :func:`urdf_limits` does not read it as one
UNLIMITED_LIMIT = '<limit lower="-1e3" upper="1e3" effort="0" velocity="0"/>'

#: the largest description file pkpmp reads [bytes]
MAX_DESCRIPTION_BYTES = 64 * 1024**2


def read_text(p: Path, what: str) -> str:
    """The text of file ``p`` (a ``what``, for the error), refusing one larger than a description can be.

    Raises:
        RobotDescriptionError: too large, unreadable, or not text.
    """
    if p.stat().st_size > MAX_DESCRIPTION_BYTES:
        raise RobotDescriptionError(f"{p} is {p.stat().st_size / 1e6:.0f} MB; a {what} is text of a few MB")
    try:
        return p.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise RobotDescriptionError(f"cannot read {p} as a {what} text file: {e}") from e


def parse_xml(text: str, source: str, expected_root: str | None, what: str) -> ET.Element:
    """The root element of XML ``text`` read from ``source`` (``what`` it should be, e.g. ``"a URDF file"``).

    Raises:
        RobotDescriptionError: not XML, or (with ``expected_root``) another root element.
    """
    try:
        root = ET.fromstring(text)
    except ET.ParseError as e:
        raise RobotDescriptionError(f"{source} is not {what}: XML parse error ({e})") from e
    if expected_root is not None and root.tag != expected_root:
        raise RobotDescriptionError(f"{source} is not {what}: root element is <{root.tag}>, expected <{expected_root}>")
    return root


def number_attribute(el: ET.Element, attr: str, what: str) -> float:
    """The finite number in attribute ``attr`` of ``el`` (``what`` names the element in the error).

    Raises:
        RobotDescriptionError: the attribute is missing, not a number, or not finite.
    """
    raw = el.get(attr)
    if raw is None:
        raise RobotDescriptionError(f"{what}: missing attribute {attr!r}")
    try:
        v = float(raw)
    except ValueError as e:
        raise RobotDescriptionError(f"{what}: {attr}={raw!r} is not a number") from e
    if not math.isfinite(v):
        raise RobotDescriptionError(f"{what}: {attr}={raw!r} must be finite")
    return v


def check_tree(root: ET.Element) -> tuple[set[str], dict[str, ET.Element]]:
    """Links and joints of a URDF tree: unique names, one parent per link, known links, one root.

    Raises:
        RobotDescriptionError: the message names the link or joint and what is wrong with it.
    """
    links: list[str] = [el.get("name", "") for el in root.findall("link")]
    seen: set[str] = set()
    for n in links:
        if not n:
            raise RobotDescriptionError("a <link> has no name")
        if n in seen:
            raise RobotDescriptionError(f"duplicate link name {n!r}: every link needs a unique name")
        seen.add(n)
    joints: dict[str, ET.Element] = {}
    parent_of: dict[str, str] = {}
    for el in root.findall("joint"):
        n = el.get("name", "")
        if not n:
            raise RobotDescriptionError("a <joint> has no name")
        if n in joints:
            raise RobotDescriptionError(f"duplicate joint name {n!r}: every joint needs a unique name")
        joints[n] = el
        par, chi = el.find("parent"), el.find("child")
        if par is None or chi is None:
            raise RobotDescriptionError(f"joint {n!r} needs a <parent> and a <child>")
        for tag, ln in (("parent", par.get("link")), ("child", chi.get("link"))):
            if ln not in seen:
                raise RobotDescriptionError(f"joint {n!r}: {tag} " + did_you_mean("link", str(ln), seen))
        child = str(chi.get("link"))
        if child in parent_of:
            raise RobotDescriptionError(
                f"link {child!r} has two parent joints ({parent_of[child]!r} and {n!r}); URDF is a "
                "tree: close the loop with a <closure tip=... anchor=...> in the pkpmp block instead"
            )
        parent_of[child] = n
    roots = [n for n in seen if n not in parent_of]
    if len(roots) != 1:
        raise RobotDescriptionError(f"the URDF tree needs exactly one root link, found {sorted(roots)}")
    return seen, joints


def joint_link(joint: ET.Element, end: Literal["parent", "child"]) -> str:
    """The link a URDF ``<joint>`` names as its ``<parent>`` or ``<child>`` (present after :func:`check_tree`)."""
    el = joint.find(end)
    return "" if el is None else el.get("link", "")


def root_link(root: ET.Element) -> str:
    """The name of the root link of a URDF tree (checked by :func:`check_tree`)."""
    children = {c.get("link") for j in root.findall("joint") if (c := j.find("child")) is not None}
    return next(str(el.get("name")) for el in root.findall("link") if el.get("name") not in children)


def urdf_limits(joints: dict[str, ET.Element], name: str) -> tuple[float, float] | None:
    """The ``<limit lower upper>`` of URDF joint ``name``, or ``None`` when it has no usable one (missing,
    not numbers, not finite, or ``upper <= lower``)."""
    lim = joints[name].find("limit")
    if lim is None:
        return None
    lower, upper = lim.get("lower"), lim.get("upper")
    if lower is None or upper is None:
        return None
    try:
        lo, hi = float(lower), float(upper)
    except ValueError:
        return None
    if (lo, hi) == (-1e3, 1e3) and lim.get("effort") == "0" and lim.get("velocity") == "0":
        return None  # UNLIMITED_LIMIT
    return (lo, hi) if np.isfinite(lo) and np.isfinite(hi) and hi > lo else None


def frame_names(model: pin.Model) -> list[str]:
    """Every frame name of ``model`` but the universe, sorted."""
    return sorted({f.name for f in model.frames if f.name != "universe"})


def find_frame(model: pin.Model, name: str | None, what: str) -> int:
    """The id of frame ``name`` (:func:`~pkpmp.mechanism.joints.frame_id`), ``what`` naming its role.

    Raises:
        RobotDescriptionError: no such frame (the message lists the frames, or the closest ones).
    """
    fid = frame_id(model, name or "")
    if fid < 0:
        raise RobotDescriptionError(f"{what}: " + did_you_mean("frame", str(name), frame_names(model)))
    return fid


def build_urdf_model(text: str, source: str) -> pin.Model:
    """Pinocchio's model of URDF text, with ``mimic=True`` (a ``<mimic>`` joint follows its primary, no DoF of
    its own).

    urdfdom, under Pinocchio's parser, prints its errors straight to the process's stderr (several lines per
    problem, C++ source locations); they are captured here and the first one goes into the one-line error.

    Raises:
        RobotDescriptionError: Pinocchio cannot build the model (bare ``RuntimeError`` / ``ValueError``).
    """
    with _captured_stderr() as captured:
        try:
            return pin.buildModelFromXML(text, mimic=True)
        except Exception as e:
            error = e
    why = next((ln.strip() for ln in captured["text"].splitlines() if ln.strip().startswith("Error:")), "")
    detail = f" ({why[6:].strip()})" if why else ""
    raise RobotDescriptionError(f"Pinocchio could not build {source}: {error}{detail}") from error


@contextlib.contextmanager
def _captured_stderr() -> Iterator[dict[str, str]]:
    """What native code writes to file descriptor 2 inside the block, in ``box["text"]``."""
    sys.stderr.flush()
    box = {"text": ""}
    saved = os.dup(2)
    with tempfile.TemporaryFile() as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            yield box
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            box["text"] = tmp.read().decode(errors="replace")


def xml_comment(text: str) -> str:
    """Text safe inside an XML comment (which may not contain ``--``)."""
    while "--" in text:
        text = text.replace("--", "- -")
    return text
