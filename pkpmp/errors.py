"""The exceptions pkpmp raises.

Every error a user can provoke derives from :class:`PkpmpError`, so a caller (and
the CLI) can catch one type. Messages name the offending thing, its value, and
what would be valid.
"""

from __future__ import annotations

from collections.abc import Iterable

__all__ = [
    "PkpmpError",
    "RobotDescriptionError",
    "LimitError",
    "KinematicsError",
    "did_you_mean",
]


class PkpmpError(Exception):
    """Root of every error pkpmp raises on bad input or an unsolvable request."""


class RobotDescriptionError(PkpmpError):
    """A URDF + ``pkpmp`` block is malformed, inconsistent, or not a URDF at all."""


class LimitError(PkpmpError, ValueError):
    """A pose or actuator value is outside the robot's workspace or stroke, or is non-finite."""


class KinematicsError(PkpmpError):
    """A kinematic computation could not be carried out (no assembly, no closed form, ...)."""


def did_you_mean(kind: str, name: str, valid: Iterable[str]) -> str:
    """Format ``unknown <kind> 'name'; valid: a, b, c`` for boundary error messages."""
    valid = sorted(valid)
    return f"unknown {kind} {name!r}; the robot has: {', '.join(valid) if valid else '(none)'}"
