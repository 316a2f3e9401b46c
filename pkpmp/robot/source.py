"""What an importer read from a description written for another tool, and the user's options for it.

Readers (:mod:`pkpmp.robot.closure_yaml`, :mod:`pkpmp.robot.mjcf`) produce an :class:`ImportSource`;
:func:`pkpmp.robot.importing.build_pkpmp_text` completes it into a pkpmp-format URDF.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from pkpmp.errors import RobotDescriptionError
from pkpmp.mechanism.coordinates import TASK_COORDINATES

__all__ = [
    "ClosurePair",
    "ImportSource",
    "JointValue",
    "LoadOptions",
    "NO_OPTIONS",
    "StrokeSpecs",
    "TaskSpec",
    "load_options",
    "parse_strokes",
    "parse_task",
    "parse_task_spec",
]

#: a loop closure as a reader finds it: ``(frame_a, frame_b, "3d" | "6d")``
ClosurePair = tuple[str, str, Literal["3d", "6d"]]
#: strokes given by the user: ``{joint: (min, max)}`` or ``["JOINT=MIN:MAX", ...]`` [m or rad]
StrokeSpecs = Mapping[str, tuple[float, float]] | Iterable[str]


#: a joint's value in a configuration: a revolute, continuous or prismatic joint's [rad or m], a spherical joint's
#: roll, pitch, yaw [rad]
JointValue = float | tuple[float, float, float]


@dataclass
class ImportSource:
    """What an importer read.

    Attributes:
        name, source: the robot's name and where it was read from.
        urdf_text: the URDF tree (pkpmp may have rewritten joints, see ``inferred``).
        closures: ``(frame_a, frame_b, "3d" | "6d")``.
        motors: the actuated joints, in actuator order.
        sphericals: revolute triples to merge into ball joints.
        inferred: notes ``what -> source`` for ``pkpmp check``.
        header: the first comment of a file ``pkpmp import`` writes.
        limits: the source's stroke of each motor [m or rad], ``None`` for a motor without one (an unlimited
            hinge, a URDF ``continuous`` joint); a motor not listed: its URDF ``<limit>``.
        start: joint values of the configuration the source puts the mechanism in (MJCF: a keyframe or
            ``qpos0``), where assembly starts; ``start_source`` says where they come from.
        fixed: joints the source fixes at a value (MJCF ``<equality><joint>`` without a second joint).
        body_names: the source's name of a body whose link the importer named otherwise (an MJCF body's
            link is named after its joint): outputs inferred on that body carry the source's name.
        offsets: a motor's actuator coordinate minus its joint value [m or rad] where the source defines one
            (an MJCF position servo whose ``ctrl`` is the joint plus a bias); ``limits`` stay joint values.
    """

    name: str
    source: str
    urdf_text: str
    closures: list[ClosurePair]
    motors: list[str]
    sphericals: list[tuple[str, str, str]] = field(default_factory=list)
    inferred: dict[str, str] = field(default_factory=dict)
    header: str = ""
    limits: dict[str, tuple[float, float] | None] = field(default_factory=dict)
    start: dict[str, JointValue] = field(default_factory=dict)
    start_source: str = ""
    fixed: dict[str, float] = field(default_factory=dict)
    body_names: dict[str, str] = field(default_factory=dict)
    offsets: dict[str, float] = field(default_factory=dict)


def parse_task(spec: str | None) -> tuple[str, tuple[str, ...]] | None:
    """``"FRAME:COORDS"`` (coordinates separated by commas or spaces, e.g. ``foot:x,y,z``) -> (frame, coords).

    Raises:
        RobotDescriptionError: not of that form, or coordinates that are not distinct task coordinates.
    """
    if spec is None:
        return None
    if not isinstance(spec, str) or ":" not in spec:
        raise RobotDescriptionError(f"task {spec!r}: give FRAME:COORDS, e.g. effector:y,z or foot:x,y,z,roll,pitch")
    frame, _, coords = spec.rpartition(":")
    names = tuple(c for c in coords.replace(",", " ").split() if c)
    bad = [c for c in names if c not in TASK_COORDINATES]
    if not frame or not names or bad or len(set(names)) != len(names):
        raise RobotDescriptionError(
            f"task {spec!r}: give FRAME:COORDS with distinct coordinates from {' '.join(TASK_COORDINATES)}"
        )
    return frame, tuple(c for c in TASK_COORDINATES if c in names)


def parse_strokes(specs: StrokeSpecs | None) -> dict[str, tuple[float, float]]:
    """Strokes given by the user: a mapping ``joint -> (min, max)`` or strings ``"JOINT=MIN:MAX"`` [m or rad].

    Raises:
        RobotDescriptionError: a string not of that form, values that are not two finite numbers with max > min.
    """
    if specs is None:
        return {}
    items: list[tuple[str, object]] = []
    if isinstance(specs, Mapping):
        items = [(str(k), v) for k, v in specs.items()]
    else:
        for spec in specs:
            name, sep, rng = str(spec).partition("=")
            low, sep2, high = rng.partition(":")
            if not (name and sep and sep2):
                raise RobotDescriptionError(f"stroke {spec!r}: give JOINT=MIN:MAX in m or rad, e.g. mot1=-0.5:0.5")
            items.append((name, (low, high)))
    out: dict[str, tuple[float, float]] = {}
    for name, pair in items:
        try:
            lo, hi = (float(v) for v in pair)  # type: ignore[attr-defined]  # not iterable: the TypeError below
        except (TypeError, ValueError) as e:
            raise RobotDescriptionError(f"stroke of {name!r}: {pair!r} is not two numbers (min, max)") from e
        if not (np.isfinite(lo) and np.isfinite(hi) and hi > lo):
            raise RobotDescriptionError(f"stroke of {name!r}: [{lo}, {hi}] must be finite with max > min")
        out[str(name)] = (lo, hi)
    return out


#: one output given by the user: ``(frame, coordinates)``; ``None`` coordinates: inferred for that frame
TaskSpec = tuple[str, tuple[str, ...] | None]


@dataclass(frozen=True)
class LoadOptions:
    """What a user gives on top of a description, for every format (``docs/robot-format.md``).

    Attributes:
        closures: the closure YAML of a URDF without a ``<pkpmp>`` block.
        tasks: outputs ``(frame, coordinates or None)``; several: a stacked task (the outputs' coordinates
            in this order).
        strokes: ``joint -> (min, max)`` of actuators [m or rad].
        home: ``joint -> value`` of the configuration assembly starts from [m or rad; a spherical joint's
            roll, pitch, yaw].
        hold: ``joint -> value`` of joints held (not moving: a serial joint outside the loops) [m or rad].
        workspace: ``coordinate -> (min, max)`` of the workspace box [m, rad] (a stacked task's coordinates
            are named ``FRAME.COORD``).
        closure_tolerance: ``(m, rad)``: the largest closure gap of an imported description's start
            configuration that is made exact by moving the closure frame (``None``: :data:`CAD_TOLERANCE`).
    """

    closures: str | Path | None = None
    tasks: tuple[TaskSpec, ...] = ()
    strokes: Mapping[str, tuple[float, float]] = field(default_factory=dict)
    home: Mapping[str, JointValue] = field(default_factory=dict)
    hold: Mapping[str, float] = field(default_factory=dict)
    workspace: Mapping[str, tuple[float, float]] = field(default_factory=dict)
    closure_tolerance: tuple[float, float] | None = None


#: the closure gap a CAD export leaves (rounded numbers, a mechanism closed by a solver to its tolerance) that an
#: import makes exact by default: [m, rad]
CAD_TOLERANCE = (1e-4, 1e-3)

#: no options: the description as it is
NO_OPTIONS = LoadOptions()


def load_options(
    closures: str | Path | None = None,
    task: str | Iterable[str] | None = None,
    strokes: StrokeSpecs | None = None,
    home: Mapping[str, JointValue] | Iterable[str] | None = None,
    hold: Mapping[str, float] | Iterable[str] | None = None,
    workspace: Mapping[str, tuple[float, float]] | Iterable[str] | None = None,
    closure_tolerance: str | float | tuple[float, float] | None = None,
) -> LoadOptions:
    """:class:`LoadOptions` from the API's and the command line's forms: strings ``FRAME[:COORDS]``,
    ``JOINT=MIN:MAX``, ``JOINT=VALUE`` (``J=ROLL,PITCH,YAW`` for a spherical joint), ``COORD=MIN:MAX`` (angles
    in degrees, as ``--target-pose``), or mappings in SI units.

    Raises:
        RobotDescriptionError: a value that is not of its form (the message shows the form).
    """
    tasks = () if task is None else tuple(parse_task_spec(t) for t in ([task] if isinstance(task, str) else task))
    return LoadOptions(
        closures=closures,
        tasks=tasks,
        strokes=parse_strokes(strokes),
        home=_parse_joint_values(home, "home", allow_rpy=True),
        hold={k: float(v) for k, v in _parse_joint_values(hold, "hold", allow_rpy=False).items()},  # type: ignore[arg-type]
        workspace=_parse_workspace(workspace),
        closure_tolerance=parse_closure_tolerance(closure_tolerance),
    )


def parse_closure_tolerance(spec: str | float | tuple[float, float] | None) -> tuple[float, float] | None:
    """``"M"`` or ``"M:RAD"`` (the command line), a number [m] or ``(m, rad)`` -> ``(m, rad)``; the angle
    defaults to :data:`CAD_TOLERANCE`'s scaled as the distance is (``0`` closes nothing).

    Raises:
        RobotDescriptionError: not of that form, negative or not finite.
    """
    if spec is None:
        return None
    try:
        if isinstance(spec, str):
            m, _, rad = spec.partition(":")
            values = (float(m), float(rad) if rad else float(m) * CAD_TOLERANCE[1] / CAD_TOLERANCE[0])
        elif isinstance(spec, (int, float)):
            values = (float(spec), float(spec) * CAD_TOLERANCE[1] / CAD_TOLERANCE[0])
        else:
            values = (float(spec[0]), float(spec[1]))
        if not all(np.isfinite(v) and v >= 0 for v in values):
            raise ValueError
    except (ValueError, TypeError, IndexError) as e:
        raise RobotDescriptionError(
            f"closure tolerance {spec!r}: give M or M:RAD, non-negative, e.g. 1e-4:1e-3 (0.1 mm, 1 mrad)"
        ) from e
    return values


def parse_task_spec(spec: str) -> TaskSpec:
    """``FRAME`` or ``FRAME:COORDS`` (coordinates separated by commas or spaces) -> ``(frame, coords or None)``.

    Raises:
        RobotDescriptionError: an empty frame, or coordinates that are not distinct task coordinates.
    """
    if not isinstance(spec, str) or not spec.strip():
        raise RobotDescriptionError(f"task {spec!r}: give FRAME or FRAME:COORDS, e.g. effector or foot:x,y,z")
    if ":" not in spec:
        return spec.strip(), None
    parsed = parse_task(spec)
    assert parsed is not None
    return parsed


def _parse_joint_values(
    given: Mapping[str, JointValue] | Iterable[str] | None, what: str, allow_rpy: bool
) -> dict[str, JointValue]:
    if given is None:
        return {}
    items: list[tuple[str, object]] = []
    if isinstance(given, Mapping):
        items = [(str(k), v) for k, v in given.items()]
    else:
        for spec in given:
            name, sep, text = str(spec).partition("=")
            if not (name and sep and text):
                form = "JOINT=VALUE (m or rad; a spherical joint J=ROLL,PITCH,YAW)" if allow_rpy else "JOINT=VALUE"
                raise RobotDescriptionError(f"{what} {spec!r}: give {form}, e.g. mot1=0.2")
            items.append((name, text.split(",") if "," in text else text))
    out: dict[str, JointValue] = {}
    for name, value in items:
        try:
            if isinstance(value, (list, tuple)):
                v = tuple(float(x) for x in value)
                if len(v) != 3 or not allow_rpy:
                    raise ValueError
                out[name] = (v[0], v[1], v[2])
            else:
                out[name] = float(value)  # type: ignore[arg-type]  # not a number: the ValueError below
        except (TypeError, ValueError) as e:
            raise RobotDescriptionError(
                f"{what} of {name!r}: {value!r} is not a number" + (" (or roll, pitch, yaw)" if allow_rpy else "")
            ) from e
        if not np.all(np.isfinite(out[name])):
            raise RobotDescriptionError(f"{what} of {name!r}: {value!r} must be finite")
    return out


def _parse_workspace(given: Mapping[str, tuple[float, float]] | Iterable[str] | None) -> dict[str, tuple[float, float]]:
    if given is None:
        return {}
    if isinstance(given, Mapping):
        out = {str(k): (float(v[0]), float(v[1])) for k, v in given.items()}
    else:
        out = {}
        for spec in given:
            name, sep, rng = str(spec).partition("=")
            low, sep2, high = rng.partition(":")
            coord = name.rpartition(".")[2]
            try:
                if not (name and sep and sep2) or coord not in TASK_COORDINATES:
                    raise ValueError
                scale = np.pi / 180 if coord in TASK_COORDINATES[3:] else 1.0
                out[name] = (float(low) * scale, float(high) * scale)
            except ValueError as e:
                raise RobotDescriptionError(
                    f"workspace {spec!r}: give COORD=MIN:MAX with COORD one of {' '.join(TASK_COORDINATES)} "
                    "(FRAME.COORD for a stacked task), in m and degrees, e.g. z=0.40:0.50"
                ) from e
    for name, (lo, hi) in out.items():
        if not (np.isfinite(lo) and np.isfinite(hi) and hi > lo):
            raise RobotDescriptionError(f"workspace of {name!r}: [{lo}, {hi}] must be finite with max > min")
    return out
