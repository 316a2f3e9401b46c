"""Load a robot: which format a file is, and the reader for it (``docs/robot-format.md``).

The formats and their readers: a URDF with a ``<pkpmp>`` block (:mod:`pkpmp.robot.block`); a URDF with a
closure YAML (:mod:`pkpmp.robot.closure_yaml`) and MJCF (:mod:`pkpmp.robot.mjcf`), both read into an
:class:`~pkpmp.robot.source.ImportSource` that :mod:`pkpmp.robot.importing` completes into a pkpmp block;
the bundled robots and examples by name. Adding a format is one reader producing an ``ImportSource`` and
one line in :func:`format_of` / :func:`import_source`.
"""

from __future__ import annotations

import importlib.resources
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Literal

from pkpmp.errors import RobotDescriptionError
from pkpmp.robot import designs, examples
from pkpmp.robot.block import parse_robot
from pkpmp.robot.closure_yaml import find_closures_yaml, read_urdf_yaml
from pkpmp.robot.description import Robot
from pkpmp.robot.importing import build_pkpmp_text
from pkpmp.robot.mjcf import read_mjcf
from pkpmp.robot.source import ImportSource, JointValue, LoadOptions, StrokeSpecs, load_options
from pkpmp.robot.xmltree import parse_xml, read_text

__all__ = ["DescriptionFormat", "example_names", "format_of", "import_source", "load_robot", "parse_robot"]

#: what :func:`format_of` tells a description file to be
DescriptionFormat = Literal["pkpmp", "urdf", "mjcf"]


def load_robot(
    path_or_name: str | Path,
    closures: str | Path | None = None,
    task: str | Iterable[str] | None = None,
    strokes: StrokeSpecs | None = None,
    home: Mapping[str, JointValue] | Iterable[str] | None = None,
    hold: Mapping[str, float] | Iterable[str] | None = None,
    workspace: Mapping[str, tuple[float, float]] | Iterable[str] | None = None,
    closure_tolerance: str | float | tuple[float, float] | None = None,
) -> Robot:
    """Load a robot: a pkpmp-format URDF, a description written for another tool, or a bundled robot by name.

    Formats read (``docs/robot-format.md``):

    - **URDF with a ``<pkpmp>`` block** (pkpmp's own format);
    - **URDF + closure YAML** (the Gepetto convention): a URDF without a block, its closures and motors in
      ``closures``, or else in ``<stem>.yaml`` / ``robot.yaml`` beside it;
    - **MJCF** (``<mujoco>``) with ``<equality><connect>``/``<weld>`` closures and ``<actuator>`` motors, read as
      MuJoCo reads it (root placement, keyframes, several ``<default>`` sections);
    - **SDF** is refused with what to do instead (this Pinocchio has no SDFormat support).

    What an imported description does not say is inferred (:mod:`pkpmp.robot.importing`) and reported by
    :meth:`Robot.summary` (``pkpmp check``); ``pkpmp import`` writes it out as an editable pkpmp file.

    Args:
        path_or_name: a path to a description file, or one of ``pkpmp.robot.designs.bundled_names()``
            (e.g. ``"stewart_sim"``) or :func:`example_names`.
        closures: the closure YAML of a URDF without a ``<pkpmp>`` block.
        task: the output(s): ``"FRAME:COORDS"`` (e.g. ``"foot:x,y,z,roll,pitch"``) or, for an imported
            description, ``"FRAME"`` (its coordinates inferred); several: a stacked task.
        strokes: ``{joint: (min, max)}`` or ``["JOINT=MIN:MAX", ...]`` [m or rad], instead of the description's.
        home: the configuration assembly starts from: ``{joint: value}`` or ``["JOINT=VALUE", ...]`` [m or rad;
            a spherical joint's roll, pitch, yaw], on top of the description's (a pkpmp ``<home>``, an MJCF
            keyframe).
        hold: joints held at a value: ``{joint: value}`` or ``["JOINT=VALUE", ...]`` [m or rad].
        workspace: the workspace box: ``{coordinate: (min, max)}`` [m, rad] or ``["COORD=MIN:MAX", ...]`` [m, deg].
        closure_tolerance: an imported description's largest closure gap made exact at load: ``"M[:RAD]"``, a
            distance [m] or ``(m, rad)`` (default :data:`~pkpmp.robot.source.CAD_TOLERANCE`; ``0``: none).

    Returns:
        The validated :class:`Robot`.

    Raises:
        RobotDescriptionError: the file is missing or is not a description pkpmp reads, or the description
            is inconsistent; the message names the problem and what would be valid.
    """
    options = load_options(closures, task, strokes, home, hold, workspace, closure_tolerance)
    if not isinstance(path_or_name, (str, Path)):
        raise RobotDescriptionError(
            f"a robot is a path to a .urdf file or a bundled name, got {type(path_or_name).__name__}"
        )
    p = Path(path_or_name)
    if p.is_file():
        text = read_text(p, "robot description")
        kind = format_of(p, text)
        if kind == "pkpmp":
            if options.closures is not None:
                raise RobotDescriptionError(f"{p} has a <pkpmp> block: its closures are there; give no closure file")
            _refuse_tolerance(str(p), options)
            return parse_robot(text, source=str(p), options=options)
        return _load_imported(p, text, kind, options)
    if p.is_dir():
        raise RobotDescriptionError(f"{p} is a folder; give the path of a .urdf file in it or a bundled robot name")
    name = str(path_or_name)
    if options.closures is not None and (name in designs.BUNDLED or name in example_names()):
        raise RobotDescriptionError(f"{name!r} is a pkpmp robot: its closures are in its <pkpmp> block; a closure file "
                                    "is for URDF files without one")  # fmt: skip
    if name in examples.RENAMED:
        raise RobotDescriptionError(examples.renamed_message(name))
    if name in designs.BUNDLED or name in example_names():
        _refuse_tolerance(name, options)
    if name in designs.BUNDLED:
        # The committed file, shipped inside the package (tests prove it equals the generator output).
        text = importlib.resources.files("pkpmp.urdf").joinpath(f"{name}.urdf").read_text()
        return parse_robot(text, source=f"bundled:{name}", options=options)
    if name in example_names():
        text = importlib.resources.files("pkpmp.urdf").joinpath("examples").joinpath(f"{name}.urdf").read_text()
        return parse_robot(text, source=f"example:{name}", options=options)
    raise RobotDescriptionError(
        f"no robot file {str(p)!r}; give a path to a .urdf or MJCF .xml file, a bundled robot ("
        + ", ".join(designs.bundled_names())
        + ") or an example mechanism ("
        + ", ".join(example_names())
        + ")"
    )


def format_of(p: Path, text: str) -> DescriptionFormat:
    """``"pkpmp"``, ``"urdf"`` (no block) or ``"mjcf"`` from the root element (not the file name).

    Raises:
        RobotDescriptionError: not XML, SDFormat (this Pinocchio cannot read it: the message says what to do),
            or another root element.
    """
    root = parse_xml(text, str(p), None, "a robot description")
    if root.tag == "robot":
        return "pkpmp" if root.find("pkpmp") is not None else "urdf"
    if root.tag == "mujoco":
        return "mjcf"
    if root.tag == "sdf":
        raise RobotDescriptionError(
            f"{p} is SDFormat: this Pinocchio is built without SDFormat support (pinocchio.WITH_SDFORMAT is False), "
            "so pkpmp cannot read it; convert it to URDF (e.g. gz sdf -p, which writes URDF-compatible XML for a "
            "tree) and give the loop closures in a closure YAML, or write it as MJCF"
        )
    raise RobotDescriptionError(
        f"{p} is not a robot description pkpmp reads: root element <{root.tag}>; expected <robot> (URDF) or "
        "<mujoco> (MJCF)"
    )


def import_source(p: Path, text: str, kind: DescriptionFormat, closures: str | Path | None = None) -> ImportSource:
    """The :class:`~pkpmp.robot.source.ImportSource` of a URDF without a block (with its closure YAML) or
    an MJCF file.

    Raises:
        RobotDescriptionError: a pkpmp file (nothing to import), a closure file given for MJCF, no closure file,
            or what the format's reader refuses.
    """
    if kind == "mjcf":
        if closures is not None:
            raise RobotDescriptionError(f"{p} is MJCF: its closures are its <equality> constraints; give no closure "
                                        "file")  # fmt: skip
        return read_mjcf(p, text)
    if kind == "pkpmp":
        raise RobotDescriptionError(
            f"{p} already has a <pkpmp> block: its closures, task and strokes are there (edit the block); the "
            "closure file and the task and stroke options are for imports"
        )
    yaml_path = Path(closures) if closures is not None else find_closures_yaml(p)
    if yaml_path is None:
        raise RobotDescriptionError(
            f"{p} has no <pkpmp> block and no closure file beside it ({p.with_suffix('.yaml').name} or robot.yaml): "
            "give the closures (--closures FILE, the Gepetto YAML convention) or add a <pkpmp> block "
            "(see docs/robot-format.md)"
        )
    return read_urdf_yaml(p, text, yaml_path)


def _load_imported(p: Path, text: str, kind: DescriptionFormat, options: LoadOptions) -> Robot:
    src = import_source(p, text, kind, options.closures)
    full, inferred = build_pkpmp_text(src, options)
    # the importer has written the outputs, strokes, holds and start into the block: only the workspace remains
    return parse_robot(full, source=src.source, inferred=inferred, options=LoadOptions(workspace=options.workspace))


def example_names() -> tuple[str, ...]:
    """The example mechanisms shipped with pkpmp (``urdf/examples``, written by :mod:`pkpmp.robot.examples`),
    loadable by name, in the generator's order."""
    return tuple(examples.EXAMPLES)


def _refuse_tolerance(what: str, options: LoadOptions) -> None:
    if options.closure_tolerance is not None:
        raise RobotDescriptionError(
            f"{what} is a pkpmp description: its closures are exact as written (pkpmp import writes the closure "
            "frames it moved); --closure-tolerance is for descriptions pkpmp imports"
        )
