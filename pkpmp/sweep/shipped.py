"""The studies that ship with pkpmp (``pkpmp sweep --list``): YAML files in ``pkpmp/sweep/studies/``."""

from __future__ import annotations

from pathlib import Path

from pkpmp.errors import InputFileError

__all__ = ["shipped_studies", "shipped_study_path"]

_FOLDER = Path(__file__).parent / "studies"


def shipped_studies() -> dict[str, Path]:
    """Name -> file of every shipped study, sorted by name."""
    return {p.stem: p for p in sorted(_FOLDER.glob("*.yaml"))}


def shipped_study_path(name: str) -> Path:
    """The file of a shipped study.

    Raises:
        InputFileError: no such study (the message lists them).
    """
    studies = shipped_studies()
    if name not in studies:
        raise InputFileError(f"no study file {name!r} and no shipped study of that name; shipped: "
                             f"{', '.join(studies)} (or give a .yaml file)")  # fmt: skip
    return studies[name]
