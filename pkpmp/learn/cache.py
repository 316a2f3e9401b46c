"""A cache of trained schemas in the user's cache folder, keyed by robot geometry and recipe.

``$PKPMP_CACHE`` overrides the folder (default ``~/.cache/pkpmp``, or ``$XDG_CACHE_HOME/pkpmp``).
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict
from pathlib import Path

from pkpmp.errors import PkpmpError
from pkpmp.learn.checkpoint import load_schema, save_schema
from pkpmp.learn.models import MODELS, LearnedSchema, build_model
from pkpmp.learn.train import RECIPES, Recipe, train_schema, write_curve
from pkpmp.robot.description import Robot
from pkpmp.validation import integer

__all__ = ["cache_folder", "cache_key", "cached_schema"]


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
    if kind not in MODELS:
        raise PkpmpError(f"unknown model {kind!r}; valid: {', '.join(MODELS)}")
    seed = integer("seed", seed, lo=0, hi=2**63 - 1)
    folder = Path(folder) if folder else cache_folder() / "schemas"
    path = folder / f"{cache_key(robot, kind, recipe, seed)}.pt"
    if path.is_file() and not retrain:
        try:
            return load_schema(path, robot), path, False
        except PkpmpError:
            pass  # a stale or damaged cache entry: train again
    if kind == "pinn_geometry":  # the geometry from the labels first, then the residual (pkpmp.learn.geometry)
        from pkpmp.learn.data import self_supervised_dataset
        from pkpmp.learn.geometry import train_geometry_schema

        data = self_supervised_dataset(robot, recipe.n_samples, seed=seed, within_limits=recipe.within_limits)
        result = train_geometry_schema(robot, data, seed=seed, residual_epochs=recipe.epochs)
    else:
        result = train_schema(robot, build_model(robot, kind, seed=seed), recipe, seed=seed, progress=progress)
    # The folder is pkpmp's own: entries are replaced atomically (a concurrent reader sees the old
    # complete file or the new complete one), and two processes training the same entry both succeed.
    save_schema(result, path, force=True)
    write_curve(result, folder, stem=f"{path.stem}_curve", force=True)
    return result.model, path, True


def cache_key(robot: Robot, kind: str, recipe: Recipe, seed: int) -> str:
    """File stem of a cache entry: derived from the geometry hash, the model kind, a hash of every
    recipe field and the seed -- never from a robot name or path a user wrote."""
    recipe_hash = hashlib.sha256(json.dumps(asdict(recipe), sort_keys=True).encode()).hexdigest()[:12]
    return f"{robot.geometry_hash}_{kind}_{recipe_hash}_s{seed}"
