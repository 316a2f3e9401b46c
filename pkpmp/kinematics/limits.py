"""Stroke and workspace checks, and a conditioning measure of ``J_inv``
(:func:`~pkpmp.mechanism.linalg.inverse_condition_number`, re-exported here).

Checks come in two forms: ``*_violations`` return every violation (for reports and
for kernels that must not raise), ``check_*`` raise :class:`~pkpmp.errors.LimitError`
at the boundary with the first few violations spelled out.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pkpmp.errors import LimitError
from pkpmp.mechanism.coordinates import coordinate_unit
from pkpmp.mechanism.linalg import inverse_condition_number
from pkpmp.robot.description import Robot

__all__ = [
    "LimitViolation",
    "stroke_violations",
    "workspace_violations",
    "check_stroke",
    "check_workspace",
    "inverse_condition_number",
]


@dataclass(frozen=True)
class LimitViolation:
    """One coordinate of one sample outside its range.

    Attributes:
        sample: index of the sample in the batch (``()`` for a single vector).
        name: actuator joint or pose coordinate name.
        value, lower, upper: the value and its valid range [m or rad].
        excess: distance outside the range [m or rad] (``inf`` for non-finite values).
        unit: ``"m"`` or ``"rad"``.
    """

    sample: tuple[int, ...]
    name: str
    value: float
    lower: float
    upper: float
    excess: float
    unit: str = "m"

    def describe(self) -> str:
        scale, unit = (1e3, "mm") if self.unit == "m" else (180 / np.pi, "deg")
        where = f"sample {self.sample}: " if self.sample else ""
        if not np.isfinite(self.value):
            return f"{where}{self.name} = {self.value} is not finite"
        return (
            f"{where}{self.name} = {self.value * scale:.4f} {unit} is outside "
            f"[{self.lower * scale:.4f}, {self.upper * scale:.4f}] {unit} by "
            f"{self.excess * scale:.4f} {unit}"
        )


def _violations(
    given: object, names: list[str], lower: np.ndarray, upper: np.ndarray, units: list[str]
) -> list[LimitViolation]:
    try:
        values = np.asarray(given, dtype=float)
    except (TypeError, ValueError) as e:
        raise LimitError(f"{', '.join(names[:3])}...: values must be numbers, got {type(values).__name__}") from e
    if values.ndim == 0 or values.shape[-1] != len(names):
        raise LimitError(f"values must have shape (..., {len(names)}) ({', '.join(names)}); got {values.shape}")
    bad = ~np.isfinite(values) | (values < lower) | (values > upper)
    out = []
    for idx in zip(*np.nonzero(bad)):
        k = idx[-1]
        v = float(values[idx])
        excess = np.inf if not np.isfinite(v) else max(lower[k] - v, v - upper[k])
        out.append(
            LimitViolation(
                tuple(int(i) for i in idx[:-1]), names[k], v, float(lower[k]), float(upper[k]), float(excess), units[k]
            )
        )
    return out


def stroke_violations(robot: Robot, q_a: np.ndarray) -> list[LimitViolation]:
    """Actuator coordinates ``(..., n_act)`` outside the stroke or non-finite."""
    return _violations(
        q_a,
        [a.joint for a in robot.actuators],
        robot.stroke_lower,
        robot.stroke_upper,
        [a.unit for a in robot.actuators],
    )


def workspace_violations(robot: Robot, pose: np.ndarray, margin: np.ndarray | float = 0.0) -> list[LimitViolation]:
    """Pose coordinates ``(..., n_pose)`` outside the workspace box widened by ``margin``."""
    units = [coordinate_unit(n) for n in robot.pose_names]
    return _violations(
        pose, list(robot.pose_names), robot.workspace_lower - margin, robot.workspace_upper + margin, units
    )


def _raise(kind: str, v: list[LimitViolation], valid: str) -> None:
    if v:
        more = f" (and {len(v) - 3} more)" if len(v) > 3 else ""
        raise LimitError(f"{kind}: " + "; ".join(x.describe() for x in v[:3]) + more + f". {valid}")


def check_stroke(robot: Robot, q_a: np.ndarray) -> None:
    """Raise :class:`LimitError` if any actuator coordinate is non-finite or out of stroke."""
    _raise(
        "actuator coordinates out of stroke",
        stroke_violations(robot, q_a),
        "Valid: each actuator inside its stroke (pkpmp check ROBOT lists them).",
    )


def check_workspace(robot: Robot, pose: np.ndarray) -> None:
    """Raise :class:`LimitError` if any pose coordinate is non-finite or outside the workspace."""
    _raise(
        "pose outside the workspace",
        workspace_violations(robot, pose),
        "Valid: the workspace box of the robot description.",
    )
