"""The exceptions pkpmp raises.

Every error a user can provoke derives from :class:`PkpmpError`, so a caller (and
the CLI) can catch one type. Messages are one line and name the offending thing, its
value, and what would be valid. The family is small on purpose:

- :class:`RobotDescriptionError` -- a robot description is malformed or inconsistent;
- :class:`ConfigError` -- an option or configuration value is invalid (non-finite, out of
  range, an unknown name, the wrong shape);
- :class:`LimitError` -- a pose or actuator value is outside the workspace or stroke;
- :class:`KinematicsError` -- a kinematic computation cannot be carried out;
- :class:`InputFileError` -- a file given to pkpmp is missing, unreadable, or not what it
  claims to be (a trajectory for another robot, a truncated checkpoint, a CSV without data);
- :class:`OutputError` -- an output cannot be written safely (it would replace a file pkpmp
  did not write, the folder is read-only, ``--out`` names a file where a folder is needed);
- :class:`BudgetError` -- a request would need more memory than the stated budget
  (:func:`pkpmp.validation.memory_budget`).

Errors of the layers (``UnstableGainError``, ``StreamError``, ``EncodingError``) subclass one of these.
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable

__all__ = [
    "PkpmpError",
    "RobotDescriptionError",
    "ConfigError",
    "LimitError",
    "KinematicsError",
    "InputFileError",
    "OutputError",
    "BudgetError",
    "PkpmpWarning",
    "did_you_mean",
]


class PkpmpError(Exception):
    """Root of every error pkpmp raises on bad input or an unsolvable request."""


class RobotDescriptionError(PkpmpError):
    """A URDF + ``pkpmp`` block is malformed, inconsistent, or not a URDF at all."""


class ConfigError(PkpmpError, ValueError):
    """An option or configuration value is invalid: non-finite, out of range, unknown, wrong shape."""


class LimitError(PkpmpError, ValueError):
    """A pose or actuator value is outside the robot's workspace or stroke, or is non-finite."""


class KinematicsError(PkpmpError):
    """A kinematic computation could not be carried out (no assembly, no closed form, ...)."""


class InputFileError(PkpmpError):
    """A file given to pkpmp is missing, unreadable, or not what it claims to be."""


class OutputError(PkpmpError):
    """An output cannot be written safely (existing file pkpmp did not write, read-only folder, ...)."""


class BudgetError(PkpmpError):
    """A request would need more memory than the budget (``PKPMP_MEMORY_BUDGET``)."""


class PkpmpWarning(UserWarning):
    """Something is accepted but probably not what the user meant (the CLI prints it on one line)."""


def did_you_mean(kind: str, name: str, valid: Iterable[str], limit: int = 60) -> str:
    """Format ``unknown <kind> 'name'; the robot has: a, b, c`` for boundary error messages.

    With more than ``limit`` valid names, only the closest matches are listed (a CAD export has
    hundreds of frames; nobody reads them all in one line).
    """
    valid = sorted(valid)
    if not valid:
        return f"unknown {kind} {name!r}; the robot has: (none)"
    if len(valid) <= limit:
        return f"unknown {kind} {name!r}; the robot has: {', '.join(valid)}"
    close = difflib.get_close_matches(str(name), valid, n=5, cutoff=0.3)
    hint = f"closest: {', '.join(close)}" if close else f"e.g. {', '.join(valid[:5])}"
    return f"unknown {kind} {name!r}; the robot has {len(valid)} of them ({hint})"
