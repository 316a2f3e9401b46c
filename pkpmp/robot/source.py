"""What an importer read from a description written for another tool, and the user's options for it.

Readers (:mod:`pkpmp.robot.closure_yaml`, :mod:`pkpmp.robot.mjcf`) produce an :class:`ImportSource`;
:func:`pkpmp.robot.importing.build_pkpmp_text` completes it into a pkpmp-format URDF.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from pkpmp.errors import RobotDescriptionError
from pkpmp.mechanism.coordinates import TASK_COORDINATES

__all__ = ["ClosurePair", "ImportSource", "StrokeSpecs", "parse_strokes", "parse_task"]

#: a loop closure as a reader finds it: ``(frame_a, frame_b, "3d" | "6d")``
ClosurePair = tuple[str, str, Literal["3d", "6d"]]
#: strokes given by the user: ``{joint: (min, max)}`` or ``["JOINT=MIN:MAX", ...]`` [m or rad]
StrokeSpecs = Mapping[str, tuple[float, float]] | Iterable[str]


@dataclass
class ImportSource:
    """What an importer read: the URDF tree text (pkpmp may have rewritten joints, see ``inferred``), the
    closures ``(frame_a, frame_b, "3d" | "6d")``, the actuated joints, revolute triples to merge into
    ball joints, and notes ``what -> source`` for ``pkpmp check``."""

    name: str
    source: str
    urdf_text: str
    closures: list[ClosurePair]
    motors: list[str]
    sphericals: list[tuple[str, str, str]] = field(default_factory=list)
    inferred: dict[str, str] = field(default_factory=dict)
    header: str = ""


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
