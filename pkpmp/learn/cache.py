"""A cache of trained schemas in the user's cache folder, keyed by robot geometry and recipe.

``$PKPMP_CACHE`` overrides the folder (default ``~/.cache/pkpmp``, or ``$XDG_CACHE_HOME/pkpmp``).
"""

from __future__ import annotations

import os
from pathlib import Path

from pkpmp.errors import PkpmpError
from pkpmp.learn.checkpoint import load_schema, save_schema
from pkpmp.learn.models import LearnedSchema, build_model
from pkpmp.learn.train import RECIPES, Recipe, train_schema, write_curve
from pkpmp.robot.description import Robot

__all__ = ["cache_folder", "cached_schema"]


def cache_folder() -> Path:
    if os.environ.get("PKPMP_CACHE"):
        return Path(os.environ["PKPMP_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "pkpmp"


def cached_schema(
    robot: Robot,
    kind: str,
    recipe: Recipe | str = "quick",
    seed: int = 0,
    retrain: bool = False,
    progress: bool = True,
    folder: Path | None = None,
) -> tuple[LearnedSchema, Path, bool]:
    """A trained schema from the cache, or trained now and cached.

    Returns:
        ``(model, checkpoint path, trained_now)``; the training curve (CSV, PNG) lies next to
        the checkpoint.
    """
    if isinstance(recipe, str):
        if recipe not in RECIPES:
            raise PkpmpError(f"unknown recipe {recipe!r}; valid: {', '.join(RECIPES)}")
        recipe = RECIPES[recipe]
    folder = Path(folder) if folder else cache_folder() / "schemas"
    stem = f"{robot.name}_{robot.geometry_hash}_{kind}_{recipe.name}_{recipe.n_samples}x{recipe.epochs}_s{seed}"
    path = folder / f"{stem}.pt"
    if path.is_file() and not retrain:
        try:
            return load_schema(path, robot), path, False
        except PkpmpError:
            pass  # a stale or damaged cache entry: train again
    result = train_schema(robot, build_model(robot, kind, seed=seed), recipe, seed=seed, progress=progress)
    save_schema(result, path)
    write_curve(result, folder, stem=f"{stem}_curve")
    return result.model, path, True
