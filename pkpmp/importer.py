"""``pkpmp import``: a description written for another tool, written as an editable pkpmp-format URDF.

Above :mod:`pkpmp.kinematics`, because it checks what it writes: the written file must load as the same robot
as its source (``q_a`` and ``J_inv`` at seeded poses, through Pinocchio) before anything is written.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path

import numpy as np

from pkpmp.errors import RobotDescriptionError
from pkpmp.kinematics.pinocchio_backend import PinocchioKinematics
from pkpmp.kinematics.sampling import sample_workspace
from pkpmp.mechanism.joints import joint_values
from pkpmp.outputs import atomic_write, check_writable
from pkpmp.robot.block import parse_robot
from pkpmp.robot.description import Robot
from pkpmp.robot.importing import build_pkpmp_text
from pkpmp.robot.loader import format_of, import_source
from pkpmp.robot.source import JointValue, LoadOptions, StrokeSpecs, load_options
from pkpmp.robot.xmltree import read_text, xml_comment

__all__ = ["import_description", "same_robot_gap"]


def import_description(
    path: str | Path,
    out: str | Path,
    closures: str | Path | None = None,
    task: str | Iterable[str] | None = None,
    strokes: StrokeSpecs | None = None,
    home: Mapping[str, JointValue] | Iterable[str] | None = None,
    hold: Mapping[str, float] | Iterable[str] | None = None,
    workspace: Mapping[str, tuple[float, float]] | Iterable[str] | None = None,
    closure_tolerance: str | float | tuple[float, float] | None = None,
    force: bool = False,
) -> tuple[Path, float]:
    """``pkpmp import``: write a description written for another tool as an editable pkpmp-format URDF.

    The file holds the source's tree (as pkpmp read it) and a ``<pkpmp>`` block with every inferred value,
    each after a comment saying where it came from; the workspace and home found by loading are written
    out too, and the assembled home configuration as the block's start (``<home>``), so that the file assembles
    on the same branch as its source. Loading the file gives the same robot as loading the source (checked
    before writing). The options are :func:`pkpmp.robot.loader.load_robot`'s.

    Returns:
        The path written, and the largest difference of ``q_a`` and ``J_inv`` between the source and the
        written file over seeded workspace poses (``0.0`` when they agree exactly).

    Raises:
        RobotDescriptionError: the source cannot be imported (nothing is written).
        OutputError: ``out`` exists and pkpmp did not write it (unless ``force``).
    """
    path, out = Path(path), Path(out)
    check_writable([out], force=force)
    if not path.is_file():
        raise RobotDescriptionError(f"no description file {path}")
    options = load_options(closures, task, strokes, home, hold, workspace)
    text = read_text(path, "robot description")
    src = import_source(path, text, format_of(path, text), options.closures)
    first, inferred = build_pkpmp_text(src, options)
    robot = parse_robot(first, source=src.source, inferred=inferred, options=LoadOptions(workspace=options.workspace))
    notes = {k: robot.inferred.get(k, "given") for k in ("workspace", "home")}
    ws = (robot.workspace_lower, robot.workspace_upper, robot.home_pose, notes)
    final = build_pkpmp_text(src, options, workspace=ws, home_q=joint_values(robot.model, robot.home_q))[0]
    header = xml_comment(
        f"{src.header or 'imported by pkpmp'} (pkpmp import); every value pkpmp inferred is in the <pkpmp> block at "
        "the end, after a comment saying where it came from: edit them there"
    )
    final = _after_declaration(final, f"<!-- {header} -->\n")
    written = parse_robot(final, source=str(out))
    gap = same_robot_gap(robot, written)
    if not gap <= 1e-9:
        raise RobotDescriptionError(f"the written file would differ from the source by {gap:.3g} in q_a or J_inv: "
                                    "this is a bug in pkpmp import")  # fmt: skip
    with atomic_write(out, force=force) as f:
        f.write(final)
    return out, gap


def same_robot_gap(a: Robot, b: Robot, n: int = 20, seed: int = 0) -> float:
    """Largest difference of ``q_a`` [m or rad] and ``J_inv`` between robots ``a`` and ``b`` at ``n`` seeded
    workspace poses of ``a`` (assembled by Pinocchio in each)."""
    T = sample_workspace(a, n, seed=seed)
    out = 0.0
    results = []
    for r in (a, b):
        pk = PinocchioKinematics(r)
        asm = pk.assemble(T)
        if not asm.converged.all():
            return float("inf")
        results.append((asm.q_a, pk.J_inv_constraints(asm.q)))
    for x, y in zip(results[0], results[1]):
        out = max(out, float(np.abs(x - y).max()))
    return out


def _after_declaration(text: str, comment: str) -> str:
    if text.lstrip().startswith("<?xml"):
        end = text.index("?>") + 2
        return text[:end] + "\n" + comment + text[end:].lstrip("\n")
    return comment + text
