"""The safety limits of a robot description: passive-joint ranges, ball-joint cones, collision geometry,
singularity margins, drive limits and the payload (``docs/limits.md``).

Where each value comes from is kept with it (``source``) and printed by ``pkpmp check``:

- a passive revolute or prismatic joint: its URDF ``<limit lower upper>``, or a ``<limits><joint>`` of the
  ``<pkpmp>`` block; a placeholder range (``0 0``, or a revolute range of +-pi or wider) is reported and not
  trusted (the joint is then unlimited);
- a ball joint (a 3-D closure, a spherical joint): a cone of half-angle :data:`DEFAULT_CONE` about the
  joint's direction at home unless ``<limits><ball>`` says otherwise;
- collision geometry: generated capsules of radius :data:`DEFAULT_RADIUS` around every leg or link and
  plates of half-thickness :data:`DEFAULT_PLATE` (``<limits><collision>``), a minimum clearance
  :data:`DEFAULT_CLEARANCE`;
- drive limits: the actuator joint's URDF ``velocity`` and ``effort`` (0 means not given), or
  ``<limits><drive>`` (velocity, acceleration, effort);
- singularity margins: :data:`DEFAULT_SINGULARITY` on both conditioning numbers unless
  ``<limits><singularity>`` says otherwise; the payload: ``<limits><payload>`` (none by default).

Everything in SI units (m, rad, m/s, rad/s, N, N m, kg), like the rest of the block.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from typing import Literal

import numpy as np

from pkpmp.errors import RobotDescriptionError, did_you_mean

__all__ = [
    "DEFAULT_CLEARANCE",
    "DEFAULT_CONE",
    "DEFAULT_PLATE",
    "DEFAULT_RADIUS",
    "DEFAULT_SINGULARITY",
    "LIMIT_ELEMENTS",
    "BallCone",
    "CollisionSpec",
    "DriveLimit",
    "JointRange",
    "Payload",
    "RobotLimits",
    "SingularityMargins",
    "read_limits",
]

#: half-angle of a ball joint's cone when the description gives none [rad]: 45 deg, a wide-angle ball
#: joint (common rod ends tilt 15-30 deg, high-angle hexapod joints 40-60 deg)
DEFAULT_CONE = math.radians(45.0)
#: radius of a generated capsule around a leg or link [m]
DEFAULT_RADIUS = 0.015
#: half-thickness of a generated base or platform plate [m]
DEFAULT_PLATE = 0.01
#: smallest clearance between two bodies that may not touch [m]
DEFAULT_CLEARANCE = 0.005
#: smallest conditioning (sigma_min / sigma_max) of ``J_inv`` and of the closure Jacobian in the passive joints
DEFAULT_SINGULARITY = 0.01

#: the elements of ``<limits>`` and their attributes (docs/robot-format.md)
LIMIT_ELEMENTS: dict[str, set[str]] = {
    "joint": {"name", "min", "max", "source"},
    "ball": {"name", "cone", "axis", "source"},
    "collision": {"radius", "plate", "clearance", "source"},
    "drive": {"joint", "velocity", "acceleration", "effort", "source"},
    "payload": {"mass", "com", "force", "source"},
    "singularity": {"actuator", "parallel", "source"},
}


@dataclass(frozen=True)
class JointRange:
    """A passive revolute or prismatic joint's range [rad or m]; ``lower = -inf, upper = inf`` when unlimited."""

    joint: str
    kind: Literal["revolute", "prismatic"]
    lower: float
    upper: float
    source: str

    @property
    def limited(self) -> bool:
        return bool(np.isfinite(self.lower) or np.isfinite(self.upper))


@dataclass(frozen=True)
class BallCone:
    """A ball joint's cone: the leg-side link's direction may tilt at most ``half_angle`` [rad] from the
    mounting ``axis`` (a unit vector in the frame of the body that carries the housing; ``None``: the
    joint's direction at home). ``name``: the closure (or spherical joint) it limits."""

    name: str
    half_angle: float
    axis: tuple[float, float, float] | None
    source: str


@dataclass(frozen=True)
class CollisionSpec:
    """Collision geometry: generated capsules of ``radius`` [m] around legs and links, plates of
    half-thickness ``plate`` [m], and the smallest allowed ``clearance`` [m] between bodies that may not touch."""

    radius: float
    plate: float
    clearance: float
    source: str


@dataclass(frozen=True)
class DriveLimit:
    """What one actuator's drive can do: ``velocity`` [m/s or rad/s], ``acceleration`` [m/s^2 or rad/s^2],
    ``effort`` [N or N m]; ``inf`` where not given (not checked)."""

    joint: str
    velocity: float
    acceleration: float
    effort: float
    source: str


@dataclass(frozen=True)
class Payload:
    """What the output carries: ``mass`` [kg] at ``com`` (output frame) [m] under gravity ``-z`` of the base,
    plus a constant external ``force`` [N] (base frame) at the centre of mass."""

    mass: float
    com: tuple[float, float, float]
    force: tuple[float, float, float]
    source: str


@dataclass(frozen=True)
class SingularityMargins:
    """The smallest conditioning allowed: of ``J_inv`` (``actuator``; 0 = an actuator singularity) and of the
    closure Jacobian in the unactuated joints (``parallel``; 0 = the mechanism moves with locked actuators)."""

    actuator: float
    parallel: float
    source: str


@dataclass(frozen=True)
class RobotLimits:
    """Every limit of a description (:func:`read_limits`); ``notes``: what was reported and not used
    (placeholder ranges, limits the description gives in a form pkpmp cannot check)."""

    joints: tuple[JointRange, ...]
    balls: tuple[BallCone, ...]
    collision: CollisionSpec
    drives: tuple[DriveLimit, ...]
    singularity: SingularityMargins
    payload: Payload | None
    notes: tuple[str, ...] = ()

    def ball(self, name: str) -> BallCone:
        return next(b for b in self.balls if b.name == name)


def _number(el: ET.Element, attr: str, default: float, *, lo: float = 0.0, positive: bool = False) -> float:
    text = el.get(attr)
    if text is None:
        return default
    try:
        v = float(text)
    except ValueError:
        raise RobotDescriptionError(f"<limits><{el.tag}> {attr}={text!r} is not a number") from None
    if not math.isfinite(v) or v < lo or (positive and v == 0):
        valid = "> 0" if positive else f">= {lo:g}"
        raise RobotDescriptionError(f"<limits><{el.tag}> {attr}={text!r}: must be a finite number {valid}")
    return v


def _vector(el: ET.Element, attr: str, default: tuple[float, float, float]) -> tuple[float, float, float]:
    text = el.get(attr)
    if text is None:
        return default
    try:
        v = [float(x) for x in text.split()]
    except ValueError:
        v = []
    if len(v) != 3 or not all(math.isfinite(x) for x in v):
        raise RobotDescriptionError(f"<limits><{el.tag}> {attr}={text!r}: give three finite numbers 'x y z'")
    return (v[0], v[1], v[2])


def _source(el: ET.Element, default: str) -> str:
    return el.get("source") or default


def _check_schema(limits: ET.Element) -> None:
    for el in limits:
        if not isinstance(el.tag, str):
            continue
        if el.tag not in LIMIT_ELEMENTS:
            raise RobotDescriptionError(
                f"<limits>: unknown element <{el.tag}>; valid: " + ", ".join(f"<{t}>" for t in LIMIT_ELEMENTS)
            )
        for attr in el.attrib:
            if attr not in LIMIT_ELEMENTS[el.tag]:
                valid = ", ".join(sorted(LIMIT_ELEMENTS[el.tag]))
                raise RobotDescriptionError(f"<limits><{el.tag}>: unknown attribute {attr!r}; valid: {valid}")


def _placeholder(kind: str, lo: float, hi: float) -> bool:
    """A range that says nothing: ``0 0``, or a revolute range of +-pi or wider (the exporters' defaults)."""
    return (lo == 0.0 and hi == 0.0) or (kind == "revolute" and lo <= -math.pi + 1e-3 and hi >= math.pi - 1e-3)


def _urdf_range(joint: ET.Element | None) -> tuple[float, float] | None:
    lim = None if joint is None else joint.find("limit")
    if lim is None or lim.get("lower") is None or lim.get("upper") is None:
        return None
    try:
        return float(lim.get("lower", "")), float(lim.get("upper", ""))
    except ValueError:
        return None


def _urdf_drive(joint: ET.Element | None, attr: str) -> float:
    lim = None if joint is None else joint.find("limit")
    try:
        v = float(lim.get(attr, "0")) if lim is not None else 0.0
    except ValueError:
        v = 0.0
    return v if math.isfinite(v) and v > 0 else math.inf


def read_limits(
    urdf_xml: str,
    passive: tuple[tuple[str, str], ...],
    balls: tuple[str, ...],
    actuators: tuple[str, ...],
    merged: dict[str, str] | None = None,
) -> RobotLimits:
    """The limits of a description.

    Args:
        urdf_xml: the URDF text with its ``<pkpmp>`` block.
        passive: ``(joint name, "revolute" | "prismatic")`` of every moving passive one-DoF joint.
        balls: the names of the ball joints (3-D closures, spherical joints).
        actuators: the actuator joint names.
        merged: revolute joints merged into a spherical joint (``<spherical>``) -> that spherical joint: a range the
            block gives them is noted and not used (the ball's cone limits the joint).

    Raises:
        RobotDescriptionError: a limit that is not valid (negative cone, min > max, not finite, an unknown
            joint or ball); the message names it and what would be valid.
    """
    root = ET.fromstring(urdf_xml)
    urdf_joints = {j.get("name", ""): j for j in root.findall("joint")}
    block = root.find("pkpmp")
    found = [] if block is None else block.findall("limits")
    if len(found) > 1:
        raise RobotDescriptionError("the <pkpmp> block has more than one <limits>; merge them")
    el_limits = found[0] if found else ET.Element("limits")
    _check_schema(el_limits)
    notes: list[str] = []
    kinds = dict(passive)
    given: dict[str, ET.Element] = {}
    for el in el_limits.findall("joint"):
        name = el.get("name", "")
        if merged and name in merged and name not in kinds:
            notes.append(f"<limits><joint name={name!r}>: part of the spherical joint {merged[name]!r}; its cone "
                         "limits it, the range is not used")  # fmt: skip
            continue
        if name in actuators and name not in kinds:
            notes.append(f"<limits><joint name={name!r}>: an actuator; its stroke limits it, the range is not used")
            continue
        if name not in kinds:
            raise RobotDescriptionError(
                f"<limits><joint name={name!r}>: not a passive revolute or prismatic joint; "
                + did_you_mean("passive joint", name, kinds)
            )
        given[name] = el
    joints = []
    for name, kind in passive:
        if name in given:
            el = given[name]
            lo, hi = _number(el, "min", -math.inf, lo=-math.inf), _number(el, "max", math.inf, lo=-math.inf)
            if not lo < hi:
                raise RobotDescriptionError(f"<limits><joint name={name!r}>: min {lo:g} must be below max {hi:g}")
            joints.append(JointRange(name, kind, lo, hi, _source(el, "<limits><joint> of the description")))  # type: ignore[arg-type]
            continue
        rng = _urdf_range(urdf_joints.get(name))
        if rng is None:
            joints.append(JointRange(name, kind, -math.inf, math.inf, "no <limit> in the URDF: unlimited"))  # type: ignore[arg-type]
            continue
        lo, hi = rng
        if not (math.isfinite(lo) and math.isfinite(hi)) or lo > hi:
            raise RobotDescriptionError(
                f"joint {name!r}: URDF <limit lower={lo:g} upper={hi:g}> is not a range (give lower < upper, finite)"
            )
        if _placeholder(kind, lo, hi):
            notes.append(f"joint {name}: URDF range {lo:g}..{hi:g} looks like a placeholder: not trusted (unlimited)")
            joints.append(JointRange(name, kind, -math.inf, math.inf, f"URDF placeholder {lo:g}..{hi:g}: unlimited"))  # type: ignore[arg-type]
            continue
        joints.append(JointRange(name, kind, lo, hi, "URDF <limit>"))  # type: ignore[arg-type]
    default_cone, default_source = DEFAULT_CONE, "pkpmp default (45 deg, a wide-angle ball joint)"
    ball_given: dict[str, ET.Element] = {}
    for el in el_limits.findall("ball"):
        ball_name = el.get("name")
        if ball_name is None:
            default_cone = _number(el, "cone", DEFAULT_CONE, positive=True)
            default_source = _source(el, "<limits><ball> of the description (every ball joint)")
            if default_cone >= math.pi:
                raise RobotDescriptionError(f"<limits><ball> cone {default_cone:g} rad: must be in (0, pi)")
            continue
        if ball_name not in balls:
            raise RobotDescriptionError(
                f"<limits><ball name={ball_name!r}>: not a ball joint; " + did_you_mean("ball joint", ball_name, balls)
            )
        ball_given[ball_name] = el
    cones = []
    for name in balls:
        if name in ball_given:
            el = ball_given[name]
            cone = _number(el, "cone", default_cone, positive=True)
            if cone >= math.pi:
                raise RobotDescriptionError(f"<limits><ball name={name!r}> cone {cone:g} rad: must be in (0, pi)")
            axis = _vector(el, "axis", (0.0, 0.0, 0.0)) if el.get("axis") else None
            if axis is not None:
                norm = float(np.linalg.norm(axis))
                if norm == 0:
                    raise RobotDescriptionError(f"<limits><ball name={name!r}> axis is zero: give a direction")
                axis = (axis[0] / norm, axis[1] / norm, axis[2] / norm)
            cones.append(BallCone(name, cone, axis, _source(el, "<limits><ball> of the description")))
        else:
            cones.append(BallCone(name, default_cone, None, default_source))
    col_el = el_limits.find("collision")
    if col_el is None:
        collision = CollisionSpec(
            DEFAULT_RADIUS, DEFAULT_PLATE, DEFAULT_CLEARANCE, "pkpmp defaults (capsules 15 mm, plates 10 mm, 5 mm)"
        )
    else:
        collision = CollisionSpec(
            _number(col_el, "radius", DEFAULT_RADIUS),
            _number(col_el, "plate", DEFAULT_PLATE),
            _number(col_el, "clearance", DEFAULT_CLEARANCE),
            _source(col_el, "<limits><collision> of the description"),
        )
    drive_given: dict[str, ET.Element] = {}
    drive_default: ET.Element | None = None
    for el in el_limits.findall("drive"):
        joint = el.get("joint")
        if joint is None:
            drive_default = el
        elif joint not in actuators:
            raise RobotDescriptionError(
                f"<limits><drive joint={joint!r}>: not an actuator; " + did_you_mean("actuator", joint, actuators)
            )
        else:
            drive_given[joint] = el
    drives = []
    for name in actuators:
        drive_el = drive_given.get(name, drive_default)
        v_urdf, e_urdf = _urdf_drive(urdf_joints.get(name), "velocity"), _urdf_drive(urdf_joints.get(name), "effort")
        if drive_el is None:
            src = "URDF <limit velocity effort>" if math.isfinite(v_urdf) or math.isfinite(e_urdf) else "not given"
            drives.append(DriveLimit(name, v_urdf, math.inf, e_urdf, src))
        else:
            drives.append(
                DriveLimit(
                    name,
                    _number(drive_el, "velocity", v_urdf, positive=True),
                    _number(drive_el, "acceleration", math.inf, positive=True),
                    _number(drive_el, "effort", e_urdf, positive=True),
                    _source(drive_el, "<limits><drive> of the description"),
                )
            )
    sing_el = el_limits.find("singularity")
    if sing_el is None:
        singularity = SingularityMargins(DEFAULT_SINGULARITY, DEFAULT_SINGULARITY, "pkpmp default (0.01)")
    else:
        singularity = SingularityMargins(
            _number(sing_el, "actuator", DEFAULT_SINGULARITY),
            _number(sing_el, "parallel", DEFAULT_SINGULARITY),
            _source(sing_el, "<limits><singularity> of the description"),
        )
        if singularity.actuator >= 1 or singularity.parallel >= 1:
            raise RobotDescriptionError("<limits><singularity>: conditioning margins must be in [0, 1)")
    pay_el = el_limits.find("payload")
    payload = None
    if pay_el is not None:
        payload = Payload(
            _number(pay_el, "mass", 0.0),
            _vector(pay_el, "com", (0.0, 0.0, 0.0)),
            _vector(pay_el, "force", (0.0, 0.0, 0.0)),
            _source(pay_el, "<limits><payload> of the description"),
        )
    return RobotLimits(tuple(joints), tuple(cones), collision, tuple(drives), singularity, payload, tuple(notes))
